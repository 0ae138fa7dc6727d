"""Wall time of the whole-orbit Monte Carlo (issue 20): the shipped ``orbit`` scenario, 3 orbits
(16 700 s), 20 runs on 2 local workers; target 600 s on this 2-core machine.

Prints one JSON object: the median, min and max campaign wall time over ``--repeats``, the CPU
seconds (this process and its workers, much less load-dependent than the wall time), the
1-minute load average at start and end, and the same-run baseline: one run of the scenario in
this process (the per-run cost the campaign parallelises). Also the campaign's attitude figures
(:func:`hil.analysis.orbit_report.orbit_summary`) so a timing is never quoted without its result.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import cpu_s as _cpu_s  # noqa: E402
from hil.analysis.montecarlo import run_monte_carlo  # noqa: E402
from hil.analysis.orbit_report import orbit_summary  # noqa: E402
from hil.world.scenario import load_scenario, resolve, scenario_from_mapping  # noqa: E402
from hil.world.sim import context, simulate  # noqa: E402


def scenario_with(name: str, overrides: list[str]) -> dict:
    """The scenario ``name`` with ``TABLE.KEY=TOML`` overrides applied, validated."""
    if not overrides:
        return load_scenario(name)
    raw = tomllib.loads(resolve(name).read_text(encoding="utf-8"))
    for item in overrides:
        key, value = item.split("=", 1)
        *path, last = key.split(".")
        d = raw
        for p in path:
            d = d.setdefault(p, {})
        d[last] = tomllib.loads(f"v = {value}")["v"]
    return scenario_from_mapping(raw, f"{name} with {overrides}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="orbit")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=TOML",
                    help="override a scenario key, e.g. errors.sun_sensor.albedo=0.0")
    a = ap.parse_args()
    scn = scenario_with(a.scenario, a.set)
    t0 = time.perf_counter()
    context(scn)
    t_ctx = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate(scn, 0)
    t_run = time.perf_counter() - t0
    walls, cpus, loads = [], [], []
    mc = None
    for _ in range(max(1, a.repeats)):
        loads.append(os.getloadavg()[0])
        c0, t0 = _cpu_s(), time.perf_counter()
        mc = run_monte_carlo(scn, a.runs, scn["scenario"]["seed"], a.workers, progress=False)
        walls.append(time.perf_counter() - t0)
        cpus.append(_cpu_s() - c0)
    loads.append(os.getloadavg()[0])
    o = orbit_summary(mc, scn)
    walls_sorted = sorted(walls)
    print(json.dumps({
        "scenario": a.scenario, "overrides": a.set, "duration_s": scn["scenario"]["duration_s"],
        "imu_hz": scn["rates"]["imu_hz"], "runs": a.runs, "workers": a.workers,
        "repeats": len(walls), "wall_s": [round(w, 1) for w in walls],
        "wall_s_median": round(walls_sorted[len(walls) // 2], 1),
        "wall_s_min": round(walls_sorted[0], 1), "wall_s_max": round(walls_sorted[-1], 1),
        "target_s": 600.0, "cpu_s": [round(c, 1) for c in cpus],
        "load_avg_1min": [round(x, 2) for x in loads], "cores": os.cpu_count(),
        "baseline_context_s": round(t_ctx, 2), "baseline_single_run_s": round(t_run, 2),
        "attitude_rms_deg": o["attitude_rms_deg"], "runs_lost": o["runs_lost"],
        "nees_fraction_inside_95": o["nees"]["fraction_of_epochs_inside"],
        "attitude_nees_mean": {k: o["nees_by_block"]["attitude"][k]["mean"]
                               for k in ("sunlight", "eclipse")},
        "reinitializations_total": o["reinitializations"]["total"],
    }))


if __name__ == "__main__":
    main()
