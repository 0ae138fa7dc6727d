"""Consistency diagnosis of the whole-orbit filter (issue 20): NEES by block, in sunlight and
eclipse, for the ``orbit`` scenario with ``--set`` overrides (e.g. one error source off).

Prints one JSON object: the run-averaged NEES of position, velocity and attitude (3 dof each)
and of the 9 states (:func:`hil.analysis.orbit_report.nees_by_block`: mean over the epochs,
fractions inside / above / below the chi-square interval of the averaging), the attitude RMS,
the runs lost, the filter's re-initialisations and the wall time with the load seen.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from orbit_montecarlo import scenario_with  # noqa: E402
from hil.analysis.montecarlo import run_monte_carlo  # noqa: E402
from hil.analysis.orbit_report import orbit_summary  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="orbit")
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=TOML")
    a = ap.parse_args()
    scn = scenario_with(a.scenario, a.set)
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    mc = run_monte_carlo(scn, a.runs, scn["scenario"]["seed"], a.workers, progress=False)
    wall = time.perf_counter() - t0
    o = orbit_summary(mc, scn)
    nb = {b: {"interval_95": [round(x, 2) for x in v["interval_95"]],
              **{k: {kk: round(vv, 3) for kk, vv in v[k].items()} if v[k] else None
                 for k in ("overall", "sunlight", "eclipse")}}
          for b, v in o["nees_by_block"].items()}
    print(json.dumps({
        "overrides": a.set, "runs": a.runs, "duration_s": scn["scenario"]["duration_s"],
        "attitude_rms_deg": {k: [round(x, 3) for x in v]
                             for k, v in o["attitude_rms_deg"].items()},
        "runs_lost": o["runs_lost"], "reinitializations": o["reinitializations"],
        "nees_by_block": nb, "wall_s": round(wall, 1),
        "load_avg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)],
    }, indent=1))


if __name__ == "__main__":
    main()
