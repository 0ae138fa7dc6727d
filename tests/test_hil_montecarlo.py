"""Monte Carlo: reproducible per run whatever executes it (this process, local processes,
a Dask cluster on loopback), consistency statistics, outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import chi2

from hil.analysis.budget import budget
from hil.analysis.montecarlo import run_monte_carlo, summarize, write_monte_carlo
from hil.world.scenario import SCENARIO_DIR, load_scenario, scenario_from_mapping


def _scn(duration):
    import tomllib

    raw = tomllib.loads((SCENARIO_DIR / "paper.toml").read_text())
    raw["scenario"]["duration_s"] = duration
    return scenario_from_mapping(raw, "short")


def test_local_processes_equal_serial_and_dask():
    distributed = pytest.importorskip("distributed")
    scn = _scn(1.0)
    a = run_monte_carlo(scn, 4, seed=5, workers=1, progress=False)
    b = run_monte_carlo(scn, 4, seed=5, workers=2, progress=False)
    with distributed.LocalCluster(n_workers=2, processes=True, host="127.0.0.1",
                                  threads_per_worker=1, dashboard_address=None) as cluster:
        c = run_monte_carlo(scn, 4, seed=5, scheduler=cluster.scheduler_address, progress=False)
    for x in (b, c):
        assert np.array_equal(a.error, x.error) and np.array_equal(a.cov, x.cov)
    d = run_monte_carlo(scn, 4, seed=6, workers=1, progress=False)
    assert not np.array_equal(a.error, d.error)


def test_short_campaign_consistent(tmp_path):
    """15 runs of 10 s: NEES and RMS/sigma statistics of a consistent filter."""
    scn = _scn(10.0)
    mc = run_monte_carlo(scn, 15, seed=3, workers=2, progress=False)
    s = write_monte_carlo(mc, tmp_path)
    lo, hi = chi2.ppf([0.025, 0.975], 9 * 15) / 15
    assert s["nees"]["interval_95"] == pytest.approx([lo, hi])
    # loose bounds (15 runs): a filter wrong by a factor 2 in sigma would fail them
    assert 0.8 * lo < s["nees"]["mean_over_time"] < 1.2 * hi
    for b in ("position", "velocity", "attitude"):
        assert all(0.5 < r < 1.6 for r in s["final"]["rms_over_sigma"][b])
        assert all(0.9 < f <= 1.0 for f in s["fraction_inside_3sigma"][b])
    js = json.loads((tmp_path / "summary.json").read_text())
    assert len(js["over_time"]["nees_mean"]) == 51
    for f in ("montecarlo_position.png", "montecarlo_velocity.png", "montecarlo_attitude.png"):
        assert (tmp_path / f).stat().st_size > 0


@pytest.fixture(scope="module")
def reference():
    """The reference campaign exactly as ``python -m hil montecarlo --scenario paper --runs
    100`` draws it (the scenario's own seed; ~6 s on two workers)."""
    scn = load_scenario("paper")
    return scn, summarize(run_monte_carlo(scn, 100, seed=scn["scenario"]["seed"], workers=2,
                                          progress=False))


def test_reference_campaign_acceptance(reference):
    """Issue 6's acceptance on the reference campaign: NEES inside its 95 % interval for at
    least 95 % of the epochs, and RMS within 20 % of the filter sigma at 60 s, every axis."""
    _, s = reference
    assert s["time_s"] == pytest.approx(60.0) and s["runs"] == 100
    assert s["nees"]["fraction_of_epochs_inside"] >= 0.95, s["nees"]
    for b in ("position", "velocity", "attitude"):
        assert all(abs(r - 1.0) < 0.2 for r in s["final"]["rms_over_sigma"][b]), \
            (b, s["final"]["rms_over_sigma"][b])


def test_reference_campaign_rms_agrees_with_budget_rss(reference):
    """The Monte Carlo RMS at 60 s agrees with the error budget's RSS (linear covariance
    analysis, hil.analysis.budget) within sampling error: with R = 100 runs and a consistent model
    R * rms^2 / rss^2 ~ chi2(R) per axis; the 9 axes are tested at a family-wise 95 %
    (Bonferroni, 0.05 / 9 per axis). A budget off by 20 % on any axis fails it."""
    scn, s = reference
    b = budget(scn, time_s=s["time_s"])
    r = s["runs"]
    lo, hi = np.sqrt(chi2.ppf([0.025 / 9, 1 - 0.025 / 9], r) / r)
    assert 0.80 < lo and hi < 1.20  # the interval is narrow enough to mean something
    ratios = {k: np.array(s["final"]["rms_error"][k]) / np.array(b["rss"][k])
              for k in ("position_m", "velocity_m_s", "attitude_deg")}
    for k, x in ratios.items():
        assert np.all((lo <= x) & (x <= hi)), (k, x.tolist(), (lo, hi))


@pytest.mark.slow
def test_campaign_fraction_across_seeds():
    """One campaign's epochs share its 100 GPS-bias and b_q draws, so its NEES fraction is
    itself a random number whose mean is ~0.95 for a consistent filter; ten more campaigns
    (seeds 1..10) must average at least 0.95 with none below 0.90, so that no single lucky
    seed carries the acceptance (docs/analysis.md "Monte Carlo consistency"). ~50 s;
    ``python bench/montecarlo.py`` reports the same sweep (``nees_fraction_seed_sweep``)."""
    scn = load_scenario("paper")
    fractions = [summarize(run_monte_carlo(scn, 100, seed=k, workers=2, progress=False))
                 ["nees"]["fraction_of_epochs_inside"] for k in range(1, 11)]
    assert np.mean(fractions) >= 0.95 and min(fractions) >= 0.90, fractions


def test_reinitializations_are_counted_per_run_and_in_total():
    """The campaign output counts the filter's re-initialisations (issue 20 acceptance: none):
    none in a nominal run; a run whose filter is commanded to restart once shows one."""
    from hil.analysis.montecarlo import MonteCarlo, reinitializations
    from hil.world.sim import simulate
    from flight.nav.mekf import Mekf

    class RestartOnce(Mekf):
        def update_gps_position(self, t_s, r_ecef_m, sigma_m=None):
            if 2.0 <= t_s and not self.counters["reinit_requests"]:
                self.request_reinit()
            return super().update_gps_position(t_s, r_ecef_m, sigma_m)

    scn = _scn(4.0)
    nominal = simulate(scn, 0)
    restarted = simulate(scn, 1, mekf_cls=RestartOnce)
    mc = MonteCarlo(5, nominal.t_s, np.stack([nominal.error, restarted.error]),
                    np.stack([nominal.cov, restarted.cov]), [], [nominal.counts, restarted.counts])
    ri = reinitializations(mc)
    assert ri["per_run"] == [0, 1] and ri["total"] == 1 and ri["runs"] == 2
    s = summarize(run_monte_carlo(scn, 2, seed=5, workers=1, progress=False))
    assert s["reinitializations"]["per_run"] == [0, 0] and s["reinitializations"]["total"] == 0
