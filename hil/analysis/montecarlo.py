"""Monte Carlo campaigns: seeded, reproducible runs on local processes or a Dask cluster.

Run ``i`` of a campaign with base seed ``S`` draws everything from
``numpy.random.SeedSequence([S, i])`` (:func:`hil.world.sensors.run_seed_sequence`)
and the deterministic truth, so its result depends on (scenario, S, i) only,
not on which process or machine computes it: local worker processes
(``concurrent.futures``), a Dask ``distributed`` cluster (``scheduler``) or
this process give bit-identical results.

Statistics (:func:`summarize`), per output epoch and at the final time:

* sample RMS error per axis over the runs, and the mean filter sigma per axis
  (position m, velocity m/s, attitude deg);
* NEES of the 9 states (r, v, attitude): ``e^T P^-1 e``, averaged over the R
  runs; for a consistent filter ``R * mean`` is chi-square with ``9 R``
  degrees of freedom, so its two-sided 95% interval is
  ``chi2.ppf([0.025, 0.975], 9 R) / R`` (Bar-Shalom, Li and Kirubarajan,
  *Estimation with Applications to Tracking and Navigation*, 2001, sec.
  5.4.2); reported: the fraction of epochs inside it;
* fraction of samples (runs x epochs) with ``|e| <= 3 sigma`` per axis;
* the filter's re-initialisations per run and in total (:func:`reinitializations`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["MonteCarlo", "run_one", "run_monte_carlo", "reinitializations", "summarize",
           "write_monte_carlo"]


@dataclass
class MonteCarlo:
    """Stacked results of a campaign (run index order)."""

    seed: int
    t_s: np.ndarray  # (M,)
    error: np.ndarray  # (R, M, 9)
    cov: np.ndarray  # (R, M, 9, 9)
    errors: list  # drawn random constants per run
    counts: list = field(default_factory=list)  # per run: hil.world.sim.RunResult.counts


def reinitializations(mc: MonteCarlo) -> dict:
    """The filter's re-initialisations per run and in total (acceptance: none), with its
    divergence declarations and gate-caused restarts (``Mekf.counters``)."""
    keys = ("reinitializations", "divergences", "gate_reinits")
    per = {k: [int(c.get("filter", {}).get(k, 0)) for c in mc.counts] for k in keys}
    return {"per_run": per["reinitializations"], "total": sum(per["reinitializations"]),
            "divergences_total": sum(per["divergences"]),
            "gate_reinits_total": sum(per["gate_reinits"]), "runs": len(mc.counts)}


def run_one(scn: dict, seed: int, run_index: int) -> tuple:
    """One run, as plain arrays (what a worker returns)."""
    from hil.world.sim import simulate

    r = simulate(scn, run_index, seed=seed)
    return run_index, r.t_s, r.error, r.cov, r.errors, r.counts


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, unit="run", desc="montecarlo")


def run_monte_carlo(scn: dict, runs: int, seed: int, workers: int | None = None,
                    scheduler: str | None = None, progress: bool = True) -> MonteCarlo:
    """``runs`` runs with base ``seed``; ``workers`` local processes (1: this process),
    or the Dask cluster at ``scheduler`` (``tcp://HOST:PORT``)."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    out: list = []
    bar = _progress(runs, progress)
    if scheduler is not None:
        from distributed import Client, as_completed

        with Client(scheduler) as client:
            futs = client.map(run_one, [scn] * runs, [seed] * runs, range(runs), pure=False)
            for fut in as_completed(futs):
                out.append(fut.result())
                bar.update()
    elif workers == 1:
        for i in range(runs):
            out.append(run_one(scn, seed, i))
            bar.update()
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        from hil.world.sim import context

        # The truth (RK4 orbit) and frame rotations once, here: forked workers
        # inherit this process's cache instead of each rebuilding it (~0.3 s CPU).
        context(scn)
        with ProcessPoolExecutor(max_workers=workers) as ex:
            futs = [ex.submit(run_one, scn, seed, i) for i in range(runs)]
            for fut in as_completed(futs):
                out.append(fut.result())
                bar.update()
    bar.close()
    out.sort(key=lambda r: r[0])
    return MonteCarlo(seed, out[0][1], np.stack([r[2] for r in out]),
                      np.stack([r[3] for r in out]), [r[4] for r in out], [r[5] for r in out])


def _axes(x: np.ndarray) -> dict:
    from hil.analysis.plots import to_display

    d = to_display(x)
    return {"position_m": d[..., 0:3].tolist(), "velocity_m_s": d[..., 3:6].tolist(),
            "attitude_deg": d[..., 6:9].tolist()}


def _blocks(x: np.ndarray) -> dict:
    return {"position": x[0:3].tolist(), "velocity": x[3:6].tolist(), "attitude": x[6:9].tolist()}


def summarize(mc: MonteCarlo) -> dict:
    """The campaign statistics of the module docstring (JSON-ready)."""
    from scipy.stats import chi2

    r = mc.error.shape[0]
    rms = np.sqrt(np.mean(mc.error ** 2, axis=0))  # (M, 9)
    sig = np.sqrt(np.einsum("rmii->rmi", mc.cov))  # (R, M, 9)
    mean_sig = sig.mean(axis=0)
    nees = np.einsum("rmi,rmi->rm", mc.error,
                     np.linalg.solve(mc.cov, mc.error[..., None])[..., 0])
    nees_mean = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 9 * r) / r
    inside = (nees_mean >= lo) & (nees_mean <= hi)
    in3 = np.abs(mc.error) <= 3.0 * sig
    ratio = rms[-1] / mean_sig[-1]
    return {
        "runs": r, "seed": mc.seed, "time_s": float(mc.t_s[-1]),
        "reinitializations": reinitializations(mc),
        "final": {"rms_error": _axes(rms[-1]), "mean_sigma": _axes(mean_sig[-1]),
                  "rms_over_sigma": _blocks(ratio),
                  "nees_mean": float(nees_mean[-1])},
        "nees": {"dof": 9, "interval_95": [float(lo), float(hi)],
                 "fraction_of_epochs_inside": float(inside.mean()),
                 "mean_over_time": float(nees_mean.mean())},
        "fraction_inside_3sigma": _blocks(in3.mean(axis=(0, 1))),
        "over_time": {"t_s": mc.t_s.tolist(), "rms_error": _axes(rms),
                      "mean_sigma": _axes(mean_sig), "nees_mean": nees_mean.tolist()},
    }


def write_monte_carlo(mc: MonteCarlo, out: Path, title: str = "Monte Carlo") -> dict:
    """``summary.json``, ``montecarlo.npz`` and the Figures 2-4 style plots."""
    from hil.analysis.plots import plot_errors

    out.mkdir(parents=True, exist_ok=True)
    s = summarize(mc)
    sig0 = np.sqrt(np.einsum("mii->mi", mc.cov[0]))
    s["plots"] = [p.name for p in plot_errors(out / "montecarlo", mc.t_s, mc.error[0], sig0,
                                              f"{title} ({mc.error.shape[0]} runs)",
                                              all_err9=mc.error)]
    (out / "summary.json").write_text(json.dumps(s, indent=1))
    np.savez_compressed(out / "montecarlo.npz", t_s=mc.t_s, error=mc.error,
                        sigma=np.sqrt(np.einsum("rmii->rmi", mc.cov)))
    return s
