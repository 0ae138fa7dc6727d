"""Fault campaigns over the HIL loop: ``python -m hil faults --campaign NAME|all [--quick] --out DIR``.

Each campaign injects one family of faults into the unmodified flight code on
the simulated clock and counts what happened (``faults.json``, one object per
campaign, see :class:`hil.faults.result.CampaignResult`):

======== ==============================================================================
sensor   MAV_CMD_INJECT_FAILURE (signed, through the App's uplink) at the device-model /
         driver boundary: dropouts, I2C NACK/timeouts, stuck, saturated, drifting, slow,
         delayed axes, magnetometer spikes and slow disturbances, GPS outages, jumps,
         garbage, GPS time jumps both ways, NaN/Inf samples (:mod:`hil.faults.sensor`)
stream   random byte errors, insertions and deletions on the serial NMEA stream
         (:mod:`hil.faults.sensor`)
seu      bit flips in the filter's state / covariance memory and in the loaded parameters,
         inside a frame, against the invariants and an unflipped twin; and outside the
         seal (filter scalars, rate arrays, App scalars, executive) in the App in the
         loop (:mod:`hil.faults.seu`)
power    SIGKILL of a flight process at random points, including inside checkpoint,
         telemetry-store and sensor-log writes, then a restart (:mod:`hil.faults.power`)
media    files damaged at rest: bit flips and truncation of the store, the sensor log and
         the checkpoint, CRC-valid absurd checkpoints at boot (:mod:`hil.faults.power`)
link     the downlink cut for minutes, then the ground's backlog request
         (:mod:`hil.faults.link`)
hostile  unsigned, wrong-key, replayed, truncated, malformed and future-dated uplink at a
         high rate, interleaved with the genuine station's commands (:mod:`hil.faults.link`)
soak     long simulated flight: memory (tracemalloc), covariance PD, slips
         (:mod:`hil.faults.soak`)
======== ==============================================================================

``--quick`` is the short form CI runs (tests/test_hil_faults.py): small trial
counts and a few simulated minutes per campaign. The full form (default) runs
at least 1000 trials per fault class where the class is cheap enough to do so
here and the long soak; ``docs/faults.md`` gives the promises and the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

from hil.faults.breakdown import breakdown_lines
from hil.faults.result import RECOVERY_BOUND_S, CampaignResult

__all__ = ["CAMPAIGNS", "run_campaigns", "register", "main"]


_RUNNERS = {"sensor": ("hil.faults.sensor", "run_sensor"), "stream": ("hil.faults.sensor", "run_stream"),
            "seu": ("hil.faults.seu", "run_seu"), "power": ("hil.faults.power", "run_power"),
            "link": ("hil.faults.link", "run_link"), "hostile": ("hil.faults.link", "run_hostile"),
            "soak": ("hil.faults.soak", "run_soak"), "media": ("hil.faults.power", "run_media")}


def _runner(name: str):
    import importlib

    mod, fn = _RUNNERS[name]
    return getattr(importlib.import_module(mod), fn)


CAMPAIGNS = ("sensor", "stream", "seu", "power", "media", "link", "hostile", "soak")
"""Campaign names, in the order ``all`` runs them."""


def _jobs(name: str, quick: bool, seed: int, trials: int | None) -> list[dict]:
    """The independent pieces of a campaign (keyword arguments of its runner)."""
    if name == "sensor" and not quick:
        from hil.faults.sensor import sensor_plan

        from hil.faults.sensor import FULL_PER_CLASS

        n = len(sensor_plan(trials if trials is not None else FULL_PER_CLASS, seed))
        return [{"batches": [b]} for b in range(n)]
    if name == "soak":
        return [{"parts": ("filter",)}, {"parts": ("app",)}]
    return [{}]


def _run_job(name: str, scn: dict, quick: bool, seed: int, work: str, trials, kw: dict) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        r = _runner(name)(scn, quick=quick, seed=seed, work=Path(work), trials=trials, **kw)
    except Exception as exc:  # noqa: BLE001 - a campaign that dies is a crash, not a stop
        r = CampaignResult(name, crashes=1, details={"exception": repr(exc)})
    r.wall_s = time.perf_counter() - t0
    r.cpu_s = time.process_time() - c0  # this process only (not the power campaign's children)
    return asdict(r)


_ORDER = ("soak_app", "soak_filter", "link", "seu", "power", "media", "stream", "hostile", "soak",
          "sensor")
"""Order in which the parallel runner submits the pieces (longest first)."""

def _rank(job) -> int:
    name, _, kw = job
    parts = kw.get("parts")
    return _ORDER.index(f"soak_{parts[0]}" if name == "soak" and parts else name)


_SAME = {"recovery_bound_s", "max_growth_bytes", "max_rss_growth_bytes", "window_s"}


def _merge_details(a: dict, b: dict) -> dict:
    """Shards of one campaign: counts add, ``*_max`` / bounds keep the largest, lists join."""
    out = dict(a)
    for k, v in b.items():
        if k not in out:
            out[k] = v
        elif isinstance(v, dict) and isinstance(out[k], dict):
            out[k] = _merge_details(out[k], v)
        elif isinstance(v, list) and isinstance(out[k], list):
            out[k] = out[k] + v
        elif k in _SAME:
            pass
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = max(out[k], v) if k.endswith("_max") else out[k] + v
        else:
            out[k] = v
    return out


def _merge(name: str, parts: list[dict]) -> CampaignResult:
    r = CampaignResult(name)
    for p in parts:
        for k in ("trials", "injected", "detected", "recovered", "lost_records",
                  "accepted_hostile", "crashes"):
            setattr(r, k, getattr(r, k) + p[k])
        r.recovery_s = max(r.recovery_s, p["recovery_s"])
        r.wall_s += p["wall_s"]  # summed over shards (they may have run side by side)
        r.cpu_s += p["cpu_s"]
        r.details = _merge_details(r.details, p["details"])
    if len(parts) > 1:
        r.details["shards"] = len(parts)
    return r


def run_campaigns(names, *, quick: bool, out: str | Path, seed: int = 1, scn: dict | None = None,
                  trials: int | None = None, workers: int = 1, log=print) -> dict:
    """Run the named campaigns; write and return ``faults.json`` (``{name: figures}``).

    ``workers`` > 1 spreads the campaigns' independent pieces (sensor batches,
    the two soak parts, every other campaign) over that many processes
    (``concurrent.futures.ProcessPoolExecutor``); every piece is seeded from
    (``seed``, piece), so the figures do not depend on the executor. A
    campaign's ``wall_s`` / ``cpu_s`` are sums over its pieces (run time and
    CPU time of the worker process); the top-level ``wall_s`` is the whole run.
    """
    from concurrent.futures import ProcessPoolExecutor

    from hil.world.scenario import load_scenario

    scn = scn if scn is not None else load_scenario("paper")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res: dict = {"mode": "quick" if quick else "full", "seed": seed, "workers": workers,
                 "recovery_bound_s": RECOVERY_BOUND_S, "campaigns": {}}
    t_all = time.perf_counter()
    jobs = [(n, i, kw) for n in names for i, kw in enumerate(_jobs(n, quick, seed, trials))]
    done: dict = {n: {} for n in names}
    n_jobs = {n: sum(1 for j in jobs if j[0] == n) for n in names}

    def finish(name: str) -> None:
        r = _merge(name, [done[name][i] for i in sorted(done[name])])
        res["campaigns"][name] = r.as_dict()
        log(f"{name:8s} trials {r.trials:6d} injected {r.injected:7d} detected {r.detected:7d} "
            f"recovered {r.recovered:6d} recovery_s {r.recovery_s:7.2f} lost {r.lost_records} "
            f"hostile {r.accepted_hostile} crashes {r.crashes} ({r.wall_s:.1f} s)")
        for line in breakdown_lines(name, res["campaigns"][name]):
            log(line)
        (out / "faults.json").write_text(json.dumps(res, indent=2))

    def work(name: str, i: int) -> str:
        return str(out / f"work-{name}" / f"job{i}") if n_jobs[name] > 1 else str(out / f"work-{name}")

    if workers <= 1:
        for name, i, kw in jobs:
            done[name][i] = _run_job(name, scn, quick, seed, work(name, i), trials, kw)
            if len(done[name]) == n_jobs[name]:
                finish(name)
    else:
        # longest first (the 24 h App and filter soaks, the link outages, ...), the many short sensor
        # batches last, so they fill the other worker while the long pieces run
        jobs.sort(key=_rank)
        with ProcessPoolExecutor(max_workers=workers) as ex:
            futs = {ex.submit(_run_job, name, scn, quick, seed, work(name, i), trials, kw):
                    (name, i) for name, i, kw in jobs}
            from concurrent.futures import as_completed

            for f in as_completed(futs):
                name, i = futs[f]
                done[name][i] = f.result()
                if len(done[name]) == n_jobs[name]:
                    finish(name)
        res["campaigns"] = {n: res["campaigns"][n] for n in names}
    res["wall_s"] = round(time.perf_counter() - t_all, 2)
    (out / "faults.json").write_text(json.dumps(res, indent=2))
    return res


def _cmd(args, scn=None) -> int:
    names = list(CAMPAIGNS) if args.campaign == "all" else [args.campaign]
    workers = args.workers if args.workers is not None else (1 if args.quick else 2)
    res = run_campaigns(names, quick=args.quick, out=args.out, seed=args.seed, scn=scn,
                        trials=args.trials, workers=workers)
    print(f"wrote {Path(args.out) / 'faults.json'} ({res['wall_s']:.1f} s)")
    bad = [n for n, c in res["campaigns"].items()
           if c["crashes"] or c["accepted_hostile"] or c["lost_records"]]
    return 1 if bad else 0


def register(p, common=None) -> None:
    """The arguments of ``python -m hil faults`` (parser ``p``; table in :mod:`hil.cli`)."""
    p.add_argument("--campaign", required=True, choices=[*CAMPAIGNS, "all"])
    p.add_argument("--quick", action="store_true", help="short form (CI)")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--seed", type=int, default=1, help="campaign seed (default 1)")
    p.add_argument("--trials", type=int, default=None,
                   help="override the trials per fault class (default: 1000 full, few quick)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes (default 2 full, 1 quick)")
    p.add_argument("--scenario", default="paper", help="scenario name or path (default paper)")
    p.set_defaults(func=_cmd)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.faults.campaign")
    sub = ap.add_subparsers(dest="cmd", required=True)
    register(sub.add_parser("faults"))
    a = ap.parse_args(["faults", *(argv if argv is not None else sys.argv[1:])])
    from hil.world.scenario import load_scenario

    return a.func(a, load_scenario(a.scenario))


if __name__ == "__main__":
    sys.exit(main())
