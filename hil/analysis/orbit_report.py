"""Whole-orbit Monte Carlo report: attitude in sunlight and eclipse, error budget, sensitivities.

:func:`orbit_summary` adds to a campaign (:class:`hil.analysis.montecarlo.MonteCarlo`)
what a whole-orbit run needs beyond :func:`hil.analysis.montecarlo.summarize`:

* the illumination of the truth at each output epoch (:func:`flight.env.sun.illumination`,
  conical; sunlit when > 0.5);
* the attitude RMS error per axis over runs and epochs in sunlight, in eclipse and
  overall (deg), the largest error, the runs that lost the attitude (any axis beyond
  ``lost_deg``, default 30 deg) and the filter's status counts;
* the attitude RMS and mean sigma at stated epochs (``epochs_s``: by default the end of
  de-tumbling 30 s, 60 s, the middle and the end of the first eclipse, the end).

:func:`source_budget` is the error budget by group for these non-linear, partly
non-Gaussian sources, by Monte Carlo: a small campaign of the baseline (the scenario's IMU
grade, every other source off) and one with each group of :data:`GROUPS` added alone to it,
the attitude RMS at the stated epochs, and the root sum square of the groups' added variances
beside the all-on campaign (they differ where the sources interact, through the innovation
gate or the sun-sensor fit). :func:`sensitivity_sweep` runs the scenario for the field-model
error (none, quiet to severe) and the gyro grade, by default without Earth albedo
(:data:`NO_ALBEDO`).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np

__all__ = ["illumination_at", "nees_by_block", "orbit_summary", "plot_attitude", "GROUPS", "source_budget",
           "sensitivity_sweep", "FIELD_VARIANTS", "GRADE_VARIANTS", "write_orbit_report"]

GROUPS: dict[str, tuple[list[str], dict]] = {
    "field_model": (["field_model"], {}),
    "external_field": (["external_field"], {}),
    "magnetometer_calibration": (["magnetometer"], {}),
    "dipoles": (["dipole"], {}),
    "sun_sensor_misalignment": (["sun_sensor"], {"sun_sensor.albedo": 0.0}),
    "earth_albedo": (["sun_sensor"], {"sun_sensor.misalignment_sigma_rad": 0.0,
                                      "sun_sensor.misalignment_rad": [0.0, 0.0, 0.0]}),
    "lever_arm": (["lever_arm"], {}),
}
"""Error-source groups of the budget: tables of ``[errors]`` switched on, with overrides. Each
is added alone to the baseline, the scenario's IMU grade (``[errors.imu]``) with every other
source off; the baseline itself is the IMU group."""

NO_ALBEDO = {"sun_sensor.albedo": 0.0}
"""Base of the sensitivities by default: with Earth albedo 0.3 today's flight CSS fit fails on
the day side and every run is lost whatever the field or gyro (the budget shows it)."""

FIELD_VARIANTS: dict[str, dict] = {
    "no field error": {"field_model.enabled": False, "external_field.enabled": False},
    "WMM2025 + quiet": {"external_field.level": "quiet"},
    "WMM2025 + moderate": {"external_field.level": "moderate"},
    "WMM2025 + storm": {"external_field.level": "storm"},
    "WMM2025 + severe": {"external_field.level": "severe"},
}
"""The field-model sensitivity (overrides of ``[errors]``), quiet to storm."""

GRADE_VARIANTS: dict[str, dict] = {g: {"imu.grade": g} for g in ("paper", "icm20948",
                                                                   "adis16470")}
"""The gyro-grade sensitivity (the filter follows each grade's noise densities)."""


def illumination_at(scn: dict, t_s: np.ndarray) -> np.ndarray:
    """Illumination (0 umbra .. 1 sunlit) of the scenario's truth at times ``t_s`` (s)."""
    from flight.env.sun import illumination, sun_position_gcrf_m
    from hil.world.sim import context

    tr = context(scn).truth
    k = np.rint(np.asarray(t_s) * scn["rates"]["imu_hz"]).astype(int)
    return np.array([max(illumination(tr.r_eci_m[i], sun_position_gcrf_m(
        tr.jd_tt0 + tr.t_s[i] / 86400.0)), 0.0) for i in k])


def nees_by_block(mc, lit: np.ndarray, after_s: float = 60.0) -> dict:
    """NEES of position, velocity and attitude separately (3 dof each) and of all 9, averaged
    over the R runs per epoch, in sunlight, eclipse and overall after ``after_s``.

    The run-averaged NEES ``(1/R) sum_r e_r^T P_r^-1 e_r`` of a consistent filter is
    chi-square with ``dof R`` degrees of freedom over R, so its two-sided 95 % interval is
    ``chi2.ppf([0.025, 0.975], dof R) / R`` (Bar-Shalom, Li and Kirubarajan 2001, sec. 5.4.2),
    the interval :func:`hil.analysis.montecarlo.summarize` uses for the 9 states. Per block:
    the mean over the epochs (``dof`` when consistent; above: overconfident), the fraction of
    epochs inside, above and below the interval.
    """
    from scipy.stats import chi2

    r = mc.error.shape[0]
    after = mc.t_s > after_s
    sets = {"overall": after, "sunlight": after & (lit >= 0.5), "eclipse": after & (lit < 0.5)}
    out: dict = {}
    for name, sl in (("position", slice(0, 3)), ("velocity", slice(3, 6)),
                     ("attitude", slice(6, 9)), ("all9", slice(0, 9))):
        e = mc.error[..., sl]
        p = mc.cov[..., sl, sl]
        nees = np.einsum("rmi,rmi->rm", e, np.linalg.solve(p, e[..., None])[..., 0]).mean(axis=0)
        dof = e.shape[-1]
        lo, hi = (float(x) for x in chi2.ppf([0.025, 0.975], dof * r) / r)
        blk = {"dof": dof, "interval_95": [lo, hi]}
        for s_name, m in sets.items():
            v = nees[m]
            blk[s_name] = ({"mean": float(v.mean()), "inside": float(((v >= lo) & (v <= hi)).mean()),
                            "above": float((v > hi).mean()), "below": float((v < lo).mean())}
                           if v.size else None)
        out[name] = blk
    return out


def _rms(x: np.ndarray) -> list:
    return np.sqrt(np.mean(x ** 2, axis=tuple(range(x.ndim - 1)))).tolist() if x.size else []


def _default_epochs(t: np.ndarray, lit: np.ndarray) -> list[float]:
    ep = [30.0, 60.0]
    dark = np.nonzero(lit < 0.5)[0]
    if dark.size:
        first = dark[0]
        end = first + int(np.argmax(lit[first:] >= 0.5)) if (lit[first:] >= 0.5).any() else len(t) - 1
        ep += [float(t[(first + end) // 2]), float(t[max(end - 1, first)])]
    ep.append(float(t[-1]))
    return [e for e in ep if e <= t[-1]]


def orbit_summary(mc, scn: dict, epochs_s=None, lost_deg: float = 30.0) -> dict:
    """Sunlit / eclipse / overall attitude statistics of a campaign (module docstring)."""
    from hil.analysis.montecarlo import summarize

    base = summarize(mc)
    lit = illumination_at(scn, mc.t_s)
    att = np.degrees(mc.error[..., 6:9])  # (R, M, 3)
    sig = np.degrees(np.sqrt(np.einsum("rmii->rmi", mc.cov[..., 6:9, 6:9])))
    sun, ecl = lit >= 0.5, lit < 0.5
    after = mc.t_s > 60.0  # after de-tumbling and the first convergence
    lost = np.abs(att).max(axis=(1, 2)) > lost_deg
    epochs = _default_epochs(mc.t_s, lit) if epochs_s is None else list(epochs_s)
    at = []
    for e in epochs:
        j = int(np.argmin(np.abs(mc.t_s - e)))
        at.append({"t_s": float(mc.t_s[j]), "sunlit": bool(sun[j]),
                   "attitude_rms_deg": _rms(att[:, j]),
                   "attitude_mean_sigma_deg": sig[:, j].mean(axis=0).tolist()})
    return {
        "runs": int(mc.error.shape[0]), "duration_s": float(mc.t_s[-1]),
        "eclipse_fraction": float(ecl.mean()),
        "attitude_rms_deg": {"overall": _rms(att[:, after]),
                             "sunlight": _rms(att[:, after & sun]),
                             "eclipse": _rms(att[:, after & ecl])},
        "attitude_max_abs_deg": float(np.abs(att).max()),
        "runs_lost": int(lost.sum()), "lost_threshold_deg": lost_deg,
        "nees": base["nees"],
        "nees_by_block": nees_by_block(mc, lit),
        "reinitializations": base["reinitializations"],
        "fraction_inside_3sigma": base["fraction_inside_3sigma"],
        "at_epochs": at,
        "position_rms_m_final": base["final"]["rms_error"]["position_m"],
        "velocity_rms_m_s_final": base["final"]["rms_error"]["velocity_m_s"],
    }


def plot_attitude(mc, lit: np.ndarray, path: Path, title: str) -> Path:
    """Attitude error per axis of every run with the mean +/-3 sigma, eclipses shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    att = np.degrees(mc.error[..., 6:9])
    sig3 = 3.0 * np.degrees(np.sqrt(np.einsum("rmii->rmi", mc.cov[..., 6:9, 6:9]))).mean(axis=0)
    t = mc.t_s / 60.0
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    dark = lit < 0.5
    for i, ax in enumerate(axes):
        ax.fill_between(t, -1e3, 1e3, where=dark, color="0.85", step="mid", label="eclipse")
        ax.plot(t, att[:, :, i].T, lw=0.4, color="tab:blue", alpha=0.5)
        ax.plot(t, sig3[:, i], "r", lw=1.0, label="mean 3 sigma")
        ax.plot(t, -sig3[:, i], "r", lw=1.0)
        lim = max(1.0, float(np.percentile(np.abs(att[:, :, i]), 99)) * 1.3)
        ax.set_ylim(-lim, lim)
        ax.set_ylabel(f"{'xyz'[i]} error (deg)")
    axes[0].set_title(title)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (min)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _variant(raw: dict, overrides: dict, duration_s: float | None, only: list[str] | None):
    from hil.world.scenario import scenario_from_mapping

    r = copy.deepcopy(raw)
    err = r.setdefault("errors", {})
    if only is not None:  # this group alone: the others off
        for name in ("field_model", "external_field", "magnetometer", "dipole", "sun_sensor"):
            err.setdefault(name, {})["enabled"] = name in only
        if "imu" not in only:
            err.setdefault("imu", {})["grade"] = "none"
        if "lever_arm" not in only:
            err.setdefault("lever_arm", {})["imu_offset_m"] = [0.0, 0.0, 0.0]
    for k, v in overrides.items():
        table, key = k.split(".")
        err.setdefault(table, {})[key] = v
    if duration_s is not None:
        r["scenario"]["duration_s"] = float(duration_s)
    return scenario_from_mapping(r, "<variant>")


def _campaign(scn, runs, seed, workers):
    from hil.analysis.montecarlo import run_monte_carlo

    mc = run_monte_carlo(scn, runs, seed, workers, progress=False)
    return orbit_summary(mc, scn)


def source_budget(raw: dict, runs: int, seed: int, workers: int | None = None,
                  duration_s: float | None = None) -> dict:
    """Attitude statistics of the baseline (IMU grade only) and of each group of
    :data:`GROUPS` added alone to it, then of everything on (module docstring)."""
    out = {"imu_grade (baseline)": _campaign(_variant(raw, {}, duration_s, ["imu"]), runs,
                                             seed, workers)}
    for g, (tables, ov) in GROUPS.items():
        out[g] = _campaign(_variant(raw, ov, duration_s, ["imu"] + tables), runs, seed, workers)
    out["all"] = _campaign(_variant(raw, {}, duration_s, None), runs, seed, workers)
    return out


def sensitivity_sweep(raw: dict, variants: dict, runs: int, seed: int,
                      workers: int | None = None, duration_s: float | None = None,
                      base: dict | None = None) -> dict:
    """Campaign statistics for each variant (overrides of ``[errors]``, over ``base``)."""
    return {name: _campaign(_variant(raw, {**(base or {}), **ov}, duration_s, None), runs,
                            seed, workers) for name, ov in variants.items()}


def _reinit_text(summary: dict) -> str:
    ri = summary.get("reinitializations")
    if not ri:
        return "not recorded"
    return (f"{ri['total']} in total (per run {ri['per_run']}; divergences "
            f"{ri['divergences_total']}, gate restarts {ri['gate_reinits_total']})")


def _nees_block_lines(summary: dict) -> list[str]:
    nb = summary.get("nees_by_block")
    if not nb:
        return []
    md = ["NEES by block, averaged over the runs (mean over the epochs after 60 s, of `dof` "
          "when consistent; fraction of epochs inside the 95 % interval of the averaging):", "",
          "| block | dof | interval | overall mean | inside | sunlight mean | eclipse mean |",
          "|---|---|---|---|---|---|---|"]
    for name, b in nb.items():
        o, s, e = b["overall"], b["sunlight"], b["eclipse"]
        md.append(f"| {name} | {b['dof']} | {b['interval_95'][0]:.2f}..{b['interval_95'][1]:.2f}"
                  f" | {o['mean']:.2f} | {o['inside']:.2f} | "
                  f"{'-' if s is None else round(s['mean'], 2)} | "
                  f"{'-' if e is None else round(e['mean'], 2)} |")
    return md + [""]


def _table(res: dict, title: str) -> list[str]:
    md = [f"### {title}", "", "| case | runs lost | RMS overall (deg, x y z) | RMS sunlight | "
          "RMS eclipse | NEES epochs inside 95 % |", "|---|---|---|---|---|---|"]

    def f(v):
        return " ".join(f"{x:.3g}" for x in v) if v else "-"

    for name, s in res.items():
        a = s["attitude_rms_deg"]
        md.append(f"| {name} | {s['runs_lost']}/{s['runs']} | {f(a['overall'])} | "
                  f"{f(a['sunlight'])} | {f(a['eclipse'])} | "
                  f"{s['nees']['fraction_of_epochs_inside']:.2f} |")
    return md + [""]


def write_orbit_report(out: Path, summary: dict, budget: dict | None = None,
                       field: dict | None = None, grade: dict | None = None,
                       sensitivity_base: dict | None = None) -> Path:
    """``orbit.json`` and ``orbit.md`` from the pieces computed."""
    out.mkdir(parents=True, exist_ok=True)
    js = {"campaign": summary, "budget": budget, "field_sensitivity": field,
          "gyro_grade_sensitivity": grade, "sensitivity_base": sensitivity_base}
    note = (f" (over the scenario with {sensitivity_base})" if sensitivity_base else "")
    (out / "orbit.json").write_text(json.dumps(js, indent=1))
    a = summary["attitude_rms_deg"]
    md = [f"# Whole-orbit Monte Carlo: {summary['runs']} runs, {summary['duration_s']:g} s "
          f"(eclipse {summary['eclipse_fraction']:.0%} of the epochs)", "",
          f"Attitude RMS per axis after 60 s (deg): overall {a['overall']}, sunlight "
          f"{a['sunlight']}, eclipse {a['eclipse']}; largest error "
          f"{summary['attitude_max_abs_deg']:.3g} deg; runs lost (> "
          f"{summary['lost_threshold_deg']:g} deg) {summary['runs_lost']}; NEES inside its "
          f"95 % interval at {summary['nees']['fraction_of_epochs_inside']:.0%} of the epochs; "
          f"filter re-initialisations {_reinit_text(summary)}.",
          "", "| epoch (s) | sunlit | attitude RMS (deg) | mean sigma (deg) |", "|---|---|---|---|"]
    md += [f"| {e['t_s']:g} | {'yes' if e['sunlit'] else 'no'} | "
           f"{' '.join(f'{x:.3g}' for x in e['attitude_rms_deg'])} | "
           f"{' '.join(f'{x:.3g}' for x in e['attitude_mean_sigma_deg'])} |"
           for e in summary["at_epochs"]]
    md.append("")
    md += _nees_block_lines(summary)
    if budget:
        md += _table(budget, "Error budget by group (each added alone to the IMU baseline)")
        md += ["RMS at the stated epochs per group: orbit.json `budget.<group>.at_epochs`.", ""]
        base = budget["imu_grade (baseline)"]["at_epochs"]
        md += ["Root sum square over the groups of each one's added variance "
               "(RMS^2 - baseline RMS^2, floored at 0) plus the baseline's, beside all on:", "",
               "| epoch (s) | RSS of the groups (deg) | all on (deg) |", "|---|---|---|"]
        for j, e in enumerate(budget["all"]["at_epochs"]):
            b0 = np.asarray(base[j]["attitude_rms_deg"]) ** 2
            add = sum(np.maximum(np.asarray(budget[g]["at_epochs"][j]["attitude_rms_deg"]) ** 2
                                 - b0, 0.0) for g in GROUPS)
            v = np.sqrt(b0 + add)
            md.append(f"| {e['t_s']:g} | {' '.join(f'{x:.3g}' for x in v)} | "
                      f"{' '.join(f'{x:.3g}' for x in e['attitude_rms_deg'])} |")
        md.append("")
    if field:
        md += _table(field, f"Sensitivity to the field-model error (quiet to storm){note}")
    if grade:
        md += _table(grade, f"Sensitivity to the gyro grade (the filter follows the grade){note}")
    p = out / "orbit.md"
    p.write_text("\n".join(md) + "\n")
    return p

