"""Fault campaigns in their short (CI) form: python -m hil faults --campaign all --quick.

Requirement (issue 11, issue 18): zero crashes, zero accepted hostile packets, zero lost
telemetry records, zero corrupt restores, upsets judged inside a frame (detected by the
operation seal and the invariants, harm judged against the truth) and outside the seal
(the App in the loop), attitude back within 3 sigma of the truth and under the absolute bound after every
sensor fault within RECOVERY_BOUND_S, media damage costing only the damaged record.
The references are independent of the code under test: the scenario truth,
the unflipped replay's errors against the truth, the bytes the writer completed, the record store contents.
"""

from __future__ import annotations

import json

import pytest

from flight.link.mavlink import halfsat as mav
from hil.faults.campaign import CAMPAIGNS, run_campaigns
from hil.faults.result import RECOVERY_BOUND_S


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    out = tmp_path_factory.mktemp("faults")
    res = run_campaigns(CAMPAIGNS, quick=True, out=out, seed=3, workers=2, log=lambda m: None)
    assert json.loads((out / "faults.json").read_text()) == json.loads(json.dumps(res))
    return res["campaigns"]


@pytest.mark.parametrize("name", CAMPAIGNS)
def test_no_crash_no_hostile_no_loss(figures, name):
    c = figures[name]
    for key in ("trials", "injected", "detected", "recovered", "recovery_s", "lost_records",
                "accepted_hostile", "crashes"):
        assert key in c
    assert c["trials"] > 0
    assert c["crashes"] == 0, c["details"]
    assert c["accepted_hostile"] == 0
    assert c["lost_records"] == 0


def test_sensor_faults_all_recovered_within_bound(figures):
    c = figures["sensor"]
    per = c["details"]["per_class"]
    assert all(p["trials"] >= 1 for p in per.values())
    assert c["details"]["failed"] == []
    assert c["recovered"] == c["trials"] == c["injected"]
    assert c["recovery_s"] <= RECOVERY_BOUND_S
    # faults that corrupt the data stream must be flagged by the flight code
    for name in ("imu_dropout", "i2c_nack_timeout", "gps_outage", "gps_garbage", "gyro_nan",
                 "accel_inf", "time_jump_forward", "time_jump_backward", "gps_position_jump"):
        assert per[name]["detected"] == per[name]["trials"], name


def test_seu_figures_can_fail_and_upsets_outside_the_seal_recover(figures):
    """Issue 18: the SEU figure could not fail (seal, flip, verify: the CRC catches it by
    construction). Each flip is now made in memory at a random time of a random frame,
    between the filter's operations or inside one (after its work, before its exit seal),
    and harm is judged against the scenario truth. Promised: every flip between
    operations is caught by the operation seal at the next operation or frame start;
    every detected upset recovers (truth-judged). Inside an operation the figure can
    fail (``undetected_harmful`` is reported, not promised zero). Upsets outside the seal
    (filter scalars, rate arrays, App scalars, executive) run in the App in the loop:
    each is detected and recovered, or shown harmless, within the bounds."""
    c = figures["seu"]
    per = c["details"]["per_class"]
    for cls, p in per.items():
        assert (p["detected"] + p["undetected_harmless"] + p["undetected_harmful"] + p["raised"]
                == p["trials"] > 0), cls
        assert p["between_operations"] + p["inside_operation"] == p["trials"], cls
        assert p["raised"] == 0, cls
        assert p["recovered"] == p["detected"] + p["undetected_harmless"], cls
        if cls != "params":
            assert p["between_operations"] > 0 and p["inside_operation"] > 0, cls
            assert p["between_detected_by_seal"] == p["between_operations"], cls
            assert (p["by_operation_seal"] + p["by_entry_unit_q"] + p["by_motion"]
                    + p["by_invariants"] + p["by_divergence"] == p["detected"]), cls
    assert per["params"]["by_crc"] == per["params"]["trials"]
    out = c["details"]["outside_seal"]
    assert out["crashed"] is None and out["unexpected_task_errors"] == 0
    assert out["not_recovered"] == []
    for cls, p in out["per_class"].items():
        assert p["trials"] >= 1, cls
        assert p["undetected_harmful"] == 0 and p["recovered"] == p["trials"], (cls, p)
        assert p["detected_between"] == p["between_frames"], (cls, p)


def test_power_loss_no_corrupt_restore(figures):
    d = figures["power"]["details"]
    assert d["corrupt_restores"] == 0 and d["corrupt_logs"] == 0
    assert all(d["kills"][p] > 0 for p in ("checkpoint", "store", "log"))
    assert "error" not in d["app_boot"]


def test_link_backlog_complete(figures):
    c = figures["link"]
    assert c["trials"] >= 2  # a second outage must not re-request the first one's records
    assert c["recovered"] == c["trials"]
    assert all(o["lost"] == 0 and o["records_during_outage"] > 0 for o in c["details"]["outages"])


def test_genuine_station_still_commands(figures):
    d = figures["hostile"]["details"]
    assert d["genuine_acked"] == d["genuine_sent"] > 10
    assert d["verifier"]["accepted"] == d["genuine_sent"]


def test_stream_corruption_no_wrong_fix(figures):
    """No corrupted fix believed: none beyond 25 m and none with a wrong time, also for
    the corruptions the XOR checksum cannot see (issue 18: 2-5 % wrong time, up to 383 km);
    byte errors the checksum sees leave not even a 1 m error."""
    c = figures["stream"]
    parser = c["details"]["parser"]
    assert {"transpose", "double", "two_flips"} <= set(parser)
    assert all(p["wrong_fixes_accepted"] == 0 and p["wrong_time_accepted"] == 0
               for p in parser.values()), parser
    assert all(parser[k]["small_errors_accepted"] == 0 for k in ("flip", "insert", "delete"))
    assert c["details"]["in_loop"]["sentences_rejected"] > 0


def test_soak_flat_pd(figures):
    c = figures["soak"]
    d = c["details"]
    assert c["trials"] == 2 and c["recovered"] == 2, d
    for part in ("app", "filter"):
        p = d[part]
        assert p["not_pd"] == 0 and p["divergences"] == 0 and p["crashes"] == 0, p
        assert p["heap_windows"] >= 1
        assert p["heap_growth_bytes"] < d["max_growth_bytes"]
        assert p["rss_growth_bytes"] < d["max_rss_growth_bytes"]
    assert d["app"]["slips"] == 0 and d["app"]["imu_errors"] == 0
    # every GPS epoch the world sent reached the filter as a fix (one may be in flight)
    assert d["app"]["fixes"] >= d["app"]["gps_epochs_sent"] - 2
    assert d["filter"]["imu_invalid"] == 0 and d["filter"]["healthy"]


def test_streaming_world_same_truth_bounded_memory(tmp_path):
    """StreamingOrbitWorld against the whole-run truth (hil.world.truth.build_truth, one RK4
    integration): same orbit and attitude; GPS noise with the scenario's sigma about
    truth + bias; only two chunks held whatever the duration."""
    import numpy as np

    from hil.loop.emulation import StreamingOrbitWorld, vehicle_config
    from hil.world.scenario import load_scenario
    from hil.world.truth import build_truth

    scn = load_scenario("paper")
    scn["scenario"]["duration_s"] = 130.0
    truth = build_truth(scn)
    w = StreamingOrbitWorld(scn, vehicle_config(scn, tmp_path), chunk_s=20.0)
    held = []
    zp = []
    for k in range(0, truth.t_s.size, 50):
        ch, i = w._at(k)
        np.testing.assert_allclose(ch["r"][i], truth.r_eci_m[k], rtol=0, atol=1e-6)
        np.testing.assert_allclose(ch["v"][i], truth.v_eci_m_s[k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(w.q_body_eci_at(k), truth.q_body_eci[k], rtol=0, atol=1e-15)
        held.append(sum(a.nbytes for c in (w._cur, w._prev) if c is not None
                        for a in c.values() if isinstance(a, np.ndarray)))
        if k % w.gps_every == 0 and k > 0:
            from flight.math import frames

            j = k // w.gps_every - 1
            _, _, r_meas, _ = w.gps_epoch(j)
            day = k / w.imu_hz / 86400.0
            rot = frames.ecef_to_gcrf_matrix(truth.jd_tt0 + day, truth.jd_ut10 + day)
            zp.append(r_meas - rot.T @ truth.r_eci_m[k] - w.errors["b_p"])
    assert w.chunks_built == 7
    assert max(held) <= 2 * min(h for h in held[len(held) // 3:])  # two chunks at most
    sd = np.std(np.array(zp), axis=0)
    sigma = scn["truth"]["measurement_sigma"]["gps_position_m"]
    assert np.all(np.abs(sd / sigma - 1.0) < 0.2), sd
    with pytest.raises(ValueError):
        w._at(0)  # no longer held


def test_parallel_runner_same_figures(tmp_path):
    """Seeded per piece: two worker processes give the figures of a serial run."""
    kw = dict(quick=True, seed=5, trials=3, log=lambda m: None)
    a = run_campaigns(["stream", "seu"], out=tmp_path / "a", workers=1, **kw)["campaigns"]
    b = run_campaigns(["stream", "seu"], out=tmp_path / "b", workers=2, **kw)["campaigns"]
    for name in ("stream", "seu"):
        for k in ("wall_s", "cpu_s"):
            a[name].pop(k)
            b[name].pop(k)
    assert a == b


def test_injection_refused_without_hil_flag_and_unsigned(tmp_path):
    from hil.faults.common import GroundSigner, build_app
    from hil.faults.sensor import install
    from hil.world.scenario import load_scenario

    app, world, link, key = build_app(load_scenario("paper"), 3.0, tmp_path)
    inj = install(app, world, hil_build=False)
    link.uplink(GroundSigner(key).command(mav.MAV_CMD_INJECT_FAILURE, 0, 1, 0, 0, 1.0))
    unsigned = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    link.uplink(bytes(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_INJECT_FAILURE, 0, 0, 1,
                                                       0, 0, 1, 0, 0).pack(unsigned)))
    app.exe.start(app.clock.now_ns())
    for _ in range(50):
        app.exe.step()
    assert inj.commands["denied"] == 1 and inj.commands["accepted"] == 0
    assert not inj.active
    assert app.telemetry.verifier.rej_unsigned == 1
    app.shutdown()


def test_reinit_restores_position_within_3sigma(tmp_path):
    """After Mekf.request_reinit() in the App in the loop, the position error against the
    world's truth is inside the filter's 3 sigma once the filter has re-initialised."""
    import numpy as np

    from hil.loop.emulation import StreamingOrbitWorld
    from hil.faults.common import build_app
    from hil.world.scenario import load_scenario

    app, world, link, key = build_app(load_scenario("paper"), 50.0, tmp_path,
                                      world_cls=StreamingOrbitWorld)
    exe = app.exe
    exe.start(app.clock.now_ns())
    for _ in range(3000):
        exe.step()
    # the App's own restart request (it seals the filter after the write, as every
    # legitimate write does; a change made from outside between frames is what the
    # seal exists to undo)
    app._request_filter_reinit()
    for _ in range(1000):
        exe.step()
    mk = app.mekf
    assert mk.counters["reinitializations"] >= 1
    d = mk.position_eci_m - world.r_eci_at(world.index(mk.t_s))
    app.shutdown()
    assert np.all(np.abs(d) <= 3.0 * mk.sigma("r")), d


def _hil_app(tmp_path, duration_s=60.0):
    from hil.loop.emulation import StreamingOrbitWorld
    from hil.faults.common import GroundSigner, build_app
    from hil.faults.sensor import install
    from hil.world.scenario import load_scenario

    app, world, link, key = build_app(load_scenario("paper"), duration_s, tmp_path,
                                      world_cls=StreamingOrbitWorld)
    inj = install(app, world, hil_build=True, seed=2)
    app.exe.start(app.clock.now_ns())
    return app, world, link, GroundSigner(key), inj


def _fly_until(app, t_s, probe=None):
    while app.now_s() < t_s:
        app.exe.step()
        if probe is not None:
            probe()


def _first_recovered(app, world, t_from, t_to):
    """Simulated time at which the attitude is back inside 3 sigma (held 1 s), or None."""
    from hil.faults.result import within_3sigma

    ok_since = None
    while app.now_s() < t_to:
        for _ in range(10):
            app.exe.step()
        now = app.now_s()
        if now < t_from:
            continue
        if within_3sigma(app, world):
            ok_since = now if ok_since is None else ok_since
            if now - ok_since >= 1.0:
                return ok_since
        else:
            ok_since = None
    return None


@pytest.mark.parametrize("fault", [
    # unit, type, axis mask, duration s, magnitude, variant: the campaign's classes
    (0, mav.FAILURE_TYPE_WRONG, 2, 0.05, 50.0, 0),  # saturated gyro axis (clips at 2000 deg/s)
    (0, mav.FAILURE_TYPE_STUCK, 2, 2.0, 0.0, 0),  # one gyro axis frozen
])
def test_gyro_fault_reacquires_attitude(tmp_path, fault):
    """A saturated or stuck gyro leaves the propagated attitude 0.4-1 rad off (the stuck
    value holds one noisy sample, sigma 0.175 rad/s, for 2 s; a saturated axis turns
    ~0.5 rad in 0.05 s), beyond the gate of every attitude measurement for up to
    minutes. The App flags it (GYRO_SUSPECT), holds the filter in re-initialisation
    while the gyro is bad (no measurement fused into a state it rotated) and the
    attitude is back within 3 sigma of the truth ~1 s after the fault."""
    from flight.app.app import AppStatus
    from flight.nav.mekf import Meas, MekfStatus

    app, world, link, ground, inj = _hil_app(tmp_path)
    _fly_until(app, 30.0)
    assert app.counters["gyro_suspect"] == 0 and app.filter_healthy()
    link.uplink(ground.command(mav.MAV_CMD_INJECT_FAILURE, fault[0], fault[1], 0, *fault[2:]))
    _fly_until(app, 30.5)
    f = inj.active.get("gyro")
    t_end = f.t_end if f is not None else app.now_s()
    q_fused = app.mekf.stats[Meas.QUATERNION].accepted
    seen = {"held": 0, "status": 0}

    def probe():
        if app.now_s() < t_end - 0.02 and app.counters["gyro_suspect"]:
            seen["held"] += bool(int(app.mekf.status) & MekfStatus.REINIT_PENDING)
            seen["status"] |= app.app_status

    _fly_until(app, t_end, probe)
    assert app.counters["gyro_suspect"] == 1
    assert app.mekf.stats[Meas.QUATERNION].accepted == q_fused  # nothing fused while bad
    if fault[3] > 0.1:
        assert seen["held"] > 0 and seen["status"] & AppStatus.GYRO_SUSPECT
    t_ok = _first_recovered(app, world, t_end, t_end + 10.0)
    app.shutdown()
    assert t_ok is not None and t_ok - t_end < 2.0, t_ok


def test_imu_gap_reacquires_attitude(tmp_path):
    """0.5 s of +Inf accelerometer samples: the filter skips them (gyro too) and coasts the
    gap on the next sample, whose noise (0.175 rad/s) then rotates the attitude for the
    whole gap (~0.1-0.3 rad) while its covariance grows by q_gyro * 0.5 s only. The App
    re-acquires the attitude after such a gap; back inside 3 sigma ~1 s later."""
    app, world, link, ground, inj = _hil_app(tmp_path)
    _fly_until(app, 30.0)
    link.uplink(ground.command(mav.MAV_CMD_INJECT_FAILURE, 1, mav.FAILURE_TYPE_GARBAGE, 0, 4,
                               0.5, 0.0, 2))
    _fly_until(app, 30.5)
    t_end = inj.active["accel"].t_end
    _fly_until(app, t_end)
    t_ok = _first_recovered(app, world, t_end, t_end + 10.0)
    gaps = app.counters["imu_gap_reinits"]
    app.shutdown()
    assert gaps == 1
    assert t_ok is not None and t_ok - t_end < 2.0, t_ok


def test_geometry_cache_bit_identical(tmp_path):
    """Worlds sharing a GeometryCache (the sensor campaign's App runs) produce the very
    chunks of an uncached world of the same run, and share the geometry across runs
    (same orbit, other random constants and noise)."""
    import numpy as np

    from hil.loop.emulation import GeometryCache, StreamingOrbitWorld, vehicle_config
    from hil.world.scenario import load_scenario

    scn = load_scenario("paper")
    scn["scenario"]["duration_s"] = 50.0
    cfg = vehicle_config(scn, tmp_path)
    cache = GeometryCache()
    ref = StreamingOrbitWorld(scn, cfg, run_index=3, chunk_s=20.0)
    other = StreamingOrbitWorld(scn, cfg, run_index=4, chunk_s=20.0, geometry_cache=cache)
    same = StreamingOrbitWorld(scn, cfg, run_index=3, chunk_s=20.0, geometry_cache=cache)
    for k in range(0, 5000, 50):
        a, _ = ref._at(k)
        o, _ = other._at(k)
        b, _ = same._at(k)
        for key, v in a.items():
            if isinstance(v, np.ndarray):
                assert np.array_equal(v, b[key]), key
        assert np.array_equal(a["r"], o["r"]) and not np.array_equal(a["gyro"], o["gyro"])
    assert cache.misses == 3 and cache.hits == 3


def test_soak_rejects_the_filter_linearised_at_the_samples():
    """The quick filter soak has teeth: the same five flights with the filter of the
    session-1 settings (Phi at the gyro and accelerometer samples, reset Jacobian) spend
    more than 2 % of their pooled seconds outside 3 sigma and fail (docs/faults.md)."""
    from hil.faults.soak import run_soak
    from hil.world.scenario import load_scenario

    scn = load_scenario("paper")
    scn["mekf"]["filter"].update(specific_force_linearisation="measured",
                                 rate_linearisation_tau_s=0.0,
                                 attitude_covariance_reset="jacobian")
    r = run_soak(scn, quick=True, seed=3, work=None, parts=("filter",))
    d = r.details["filter"]
    assert r.recovered == 0 and d["not_pd"] == 0 and d["crashes"] == 0
    assert d["attitude_outside_3sigma_s"] > 0.02 * d["pd_checks"], d["flights"]


def test_compiled_orbit_integrator_bit_identical():
    """hil.world._orbit_core (the streaming world's RK4 in C) gives the very floats of the
    scalar Python RK4 it transcribes, at every degree, step count and output stride
    (without the extension both are the Python one)."""
    import numpy as np

    from hil.world.orbit_rk4 import _rk4_orbit_fast, _rk4_orbit_scalar

    rng = np.random.default_rng(11)
    for n, every, degree in ((0, 1, 6), (1, 1, 6), (600, 1, 6), (601, 4, 6), (300, 2, 2),
                             (200, 1, 0), (200, 3, 1), (150, 1, 4)):
        r0 = np.array([6778137.0, 0.0, 0.0]) + rng.normal(0.0, 1e5, 3)
        v0 = np.array([0.0, 6762.0, 3672.0]) + rng.normal(0.0, 50.0, 3)
        pole = np.array([0.0, 0.0, 1.0]) + rng.normal(0.0, 1e-3, 3)
        pole /= np.linalg.norm(pole)
        r_py, v_py = _rk4_orbit_scalar(r0, v0, 0.01, n, pole, degree, every)
        r_c, v_c = _rk4_orbit_fast(r0, v0, 0.01, n, pole, degree, every)
        assert r_c.shape == r_py.shape == (n // every + 1, 3)
        assert np.array_equal(r_c, r_py) and np.array_equal(v_c, v_py), (n, every, degree)


def test_media_damage_costs_only_the_damaged_records(figures):
    """Issue 18: bit flips and truncation of the store, log and checkpoint files, and
    CRC-valid absurd checkpoints at boot. References: the records and checkpoints the
    campaign wrote, and which bytes it damaged."""
    c = figures["media"]
    d = c["details"]
    assert c["lost_records"] == 0 and c["crashes"] == 0
    assert d["numbers_reused"] == 0 and d["count_mismatches"] == 0
    assert d["corrupt_restores"] == 0
    for kind in ("store_bit", "log_bit", "checkpoint_bit", "checkpoint_cut", "checkpoint_absurd"):
        assert d[kind]["noticed"] == d[kind]["trials"] > 0, kind
    assert c["recovered"] == c["trials"]


def test_printed_breakdown_separates_seal_invariants_and_outside_the_seal(figures):
    """Issue 18 acceptance: the campaign prints, not only stores, how each upset was found
    (the operation seal apart from the invariants) and the upsets outside the seal apart;
    the media and NMEA lines carry the per-kind figures. Each printed number is the
    result's own (a line that drifted from the dictionary would mislead the reader)."""
    from hil.faults.breakdown import breakdown_lines

    seu = breakdown_lines("seu", figures["seu"])
    per = figures["seu"]["details"]["per_class"]
    for cls, p in per.items():
        (line,) = [x for x in seu if x.split()[0] == cls]
        assert f"op-seal {p['by_operation_seal']} " in line and (
            f"invariants {p['by_invariants']} " in line), line
        assert line.endswith(f"HARMFUL {p['undetected_harmful']}"), line
    i = seu.index("  outside the state seal:")
    outside = figures["seu"]["details"]["outside_seal"]["per_class"]
    assert [x.split()[0] for x in seu[i + 1:i + 1 + len(outside)]] == list(outside)
    media = breakdown_lines("media", figures["media"])
    d = figures["media"]["details"]
    assert f"numbers reused {d['numbers_reused']}," in media[1]
    assert f"corrupt restores {d['corrupt_restores']}" in media[1]
    stream = breakdown_lines("stream", figures["stream"])
    assert {x.split()[0] for x in stream} >= {"transpose", "double", "two_flips"}
    assert breakdown_lines("power", figures["power"]) == []
