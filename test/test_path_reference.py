"""
Pure-core tests of issue 12, no ROS.

The path reference, the reference API of the controller, stop and start, and the loop
statistics behind ``/diagnostics``.
"""
from __future__ import annotations

from pathlib import Path
import time

from hypothesis import given, settings, strategies as st
from ipid_controller.core.closed_loop import metrics, run_closed_loop
from ipid_controller.core.controller import Controller, ControllerConfig, Measurement
from ipid_controller.core.diagnostics import ERROR, LoopStats, OK, WARN
from ipid_controller.core.path_reference import (AwaitingPath, check_goal, path_from_poses,
                                                 PathError, SpeedProfile)
from ipid_controller.core.references import Point, reference_from_dict, Sinusoid
import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
SCENARIO = yaml.safe_load((REPO / 'config' / 'paper_tracking.yaml').read_text())
CTRL = SCENARIO['ipid_controller']['ros__parameters']


def _flat(d, prefix=''):
    out = {}
    for k, v in d.items():
        name = f'{prefix}.{k}' if prefix else k
        out.update(_flat(v, name) if isinstance(v, dict) else {name: v})
    return out


SIM = _flat(SCENARIO['sim_unicycle']['ros__parameters'])


def _jumps(ref, knots, eps=1e-7):
    """Largest jump of p, p', p'' across ``knots`` (values just before minus just after)."""
    a = ref.evaluate(np.asarray(knots) - eps)
    b = ref.evaluate(np.asarray(knots) + eps)
    return [float(np.max(np.abs(x - y))) for x, y in zip(a, b)]


# ---------------------------------------------------------------------- the spline
def test_timed_path_is_c2_at_the_knots_and_passes_through_the_poses():
    rng = np.random.default_rng(3)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 0.4, 30))])
    xy = rng.normal(size=(31, 2))
    ref = path_from_poses(t + 1234.5, xy, 0.3, 0.5)  # absolute stamps: relative times used
    assert ref.timed and ref.duration_s == pytest.approx(t[-1])
    p, _dp, _ddp = ref.evaluate(t[:-1])
    np.testing.assert_allclose(p.T, xy[:-1], atol=1e-12)
    # at every interior knot the left segment's polynomial, evaluated at its end, gives the
    # right segment's p, p', p'' at its start
    u = ref._curve.u
    for a, b, c, d in ref._curve.coef:
        h = np.diff(u)[:-1]
        left = (a[:-1] + b[:-1] * h + c[:-1] * h ** 2 + d[:-1] * h ** 3,
                b[:-1] + 2 * c[:-1] * h + 3 * d[:-1] * h ** 2, 2 * c[:-1] + 6 * d[:-1] * h)
        right = (a[1:], b[1:], 2 * c[1:])
        for k, (lv, rv) in enumerate(zip(left, right)):
            np.testing.assert_allclose(lv, rv, rtol=0, atol=1e-9 * np.max(np.abs(rv)),
                                       err_msg=f'derivative {k}')
    # and through evaluate(): values just either side of the knots agree to O(eps)
    jp, jdp, jddp = _jumps(ref, t[1:-1], eps=1e-9)
    assert jp < 1e-6 and jdp < 1e-5 and jddp < 1e-3, (jp, jdp, jddp)
    # the derivatives are those of the position (finite differences inside a segment)
    tm = 0.5 * (t[3] + t[4])
    h = 1e-5
    p0, dp0, ddp0 = ref.evaluate(tm)
    np.testing.assert_allclose((ref.evaluate(tm + h)[0] - ref.evaluate(tm - h)[0]) / (2 * h),
                               dp0, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose((ref.evaluate(tm + h)[1] - ref.evaluate(tm - h)[1]) / (2 * h),
                               ddp0, rtol=1e-5, atol=1e-5)


def test_after_the_end_the_reference_rests_at_the_last_pose():
    for stamps in ([0.0, 1.0, 2.0], [0.0, 0.0, 0.0]):
        ref = path_from_poses(stamps, [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], 0.3, 0.5)
        p, dp, ddp = ref.evaluate(ref.duration_s + np.array([1e-9, 1.0, 100.0]))
        np.testing.assert_allclose(p.T, [[1.0, 1.0]] * 3, atol=1e-12)
        assert not np.any(dp) and not np.any(ddp)  # exactly static: the goal hold applies


def test_arc_length_path_starts_and_ends_at_rest_with_a_smooth_speed_profile():
    pts = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 1.0], [2.0, 2.0]]  # one duplicate
    ref = path_from_poses([0.0] * 5, pts, 0.4, 0.5)
    assert not ref.timed and len(ref.points) == 4
    prof = ref.profile
    assert prof.speed == 0.4 and prof.ramp_s == pytest.approx(1.5 * 0.4 / 0.5)
    assert ref.duration_s == pytest.approx(prof.ramp_s + ref.length_m / 0.4)
    t = np.linspace(-0.5, ref.duration_s + 0.5, 20001)
    p, dp, ddp = ref.evaluate(t)
    speed = np.hypot(*dp)
    # at rest (p' = p'' = 0) at both ends, continuous in between
    _p, dp0, ddp0 = ref.evaluate(0.0)
    _p, dp1, ddp1 = ref.evaluate(ref.duration_s)
    assert max(np.max(np.abs(dp0)), np.max(np.abs(ddp0)), np.max(np.abs(dp1)),
               np.max(np.abs(ddp1))) < 1e-9
    np.testing.assert_allclose(p[:, -1], [2.0, 2.0], atol=1e-12)
    dt = t[1] - t[0]
    assert np.max(np.abs(np.diff(dp, axis=1))) < 20 * dt  # no step in p'
    assert np.max(np.abs(np.diff(ddp, axis=1))) < 200 * dt  # no step in p''
    jumps = _jumps(ref, [prof.ramp_s, ref.duration_s - prof.ramp_s]
                   + list(ref._curve.u[1:-1] / 0.4 + 0.5 * prof.ramp_s))
    assert max(jumps[1:]) < 1e-4, jumps
    # cruise speed near speed_mps (the chord-length spline is not exactly unit speed)
    mid = (t > prof.ramp_s + 0.5) & (t < ref.duration_s - prof.ramp_s - 0.5)
    assert 0.3 < np.median(speed[mid]) < 0.45 and np.max(speed) < 0.6
    # the profile itself: peak s'' is the acceleration asked for
    _s, ds, dds = prof.at(np.linspace(0, prof.duration_s, 100001))
    assert np.max(np.abs(dds)) == pytest.approx(0.5, rel=1e-3) and np.max(ds) == 0.4


def test_short_arc_length_path_slows_down_to_stay_within_the_acceleration():
    prof = SpeedProfile.design(0.1, 1.0, 0.5)
    assert prof.speed < 1.0
    _s, _ds, dds = prof.at(np.linspace(0, prof.duration_s, 20001))
    s_end = prof.at(prof.duration_s)[0]
    assert float(s_end) == pytest.approx(0.1) and np.max(np.abs(dds)) <= 0.5 * (1 + 1e-3)


@pytest.mark.parametrize('stamps,xy,match', [
    ([0.0], [[1.0, 2.0]], '1 pose;'),
    ([], np.zeros((0, 2)), '0 poses'),
    ([0.0, 1.0, 2.0], [[0.0, 0.0], [np.nan, 1.0], [2.0, 2.0]], 'pose 1 is not finite'),
    ([0.0, 1.0], [[0.0, 0.0], [np.inf, 1.0]], 'pose 1 is not finite'),
    ([0.0, 0.0], [[1.0, 1.0], [1.0, 1.0]], 'same point'),
])
def test_bad_paths_are_rejected_naming_the_problem(stamps, xy, match):
    with pytest.raises(PathError, match=match):
        path_from_poses(stamps, xy, 0.3, 0.5)


def test_timing_decides_timed_versus_arc_length():
    xy = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
    assert path_from_poses([0.0, 1.0, 2.0], xy, 0.3, 0.5).timed
    assert not path_from_poses([0.0, 1.0, 1.0], xy, 0.3, 0.5).timed  # not strictly
    assert not path_from_poses([2.0, 1.0, 0.0], xy, 0.3, 0.5).timed
    # timed at 1 m/s: at t = 1 s at the middle pose; arc length at 0.3 m/s: far behind
    assert path_from_poses([0.0, 1.0, 2.0], xy, 0.3, 0.5).evaluate(1.0)[0][0] == 1.0
    assert path_from_poses([0.0, 0.0, 0.0], xy, 0.3, 0.5).evaluate(1.0)[0][0] < 0.3


@settings(max_examples=80, deadline=None)
@given(poses=st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                                st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
                      min_size=0, max_size=12),
       timed=st.booleans())
def test_any_path_is_rejected_or_gives_a_finite_reference(poses, timed):
    """A PathError naming the fault, or p, p', p'' finite everywhere (incl. past the end)."""
    stamps = [p[0] for p in poses] if timed else [0.0] * len(poses)
    xy = np.array([[p[1], p[2]] for p in poses]).reshape(-1, 2)
    try:
        ref = path_from_poses(stamps, xy, 0.3, 0.5)
    except PathError as exc:
        assert 'path' in str(exc)
        return
    t = np.linspace(-1.0, ref.duration_s + 1.0, 501)
    for arr in ref.evaluate(t):
        assert np.all(np.isfinite(arr))
    np.testing.assert_allclose(ref.evaluate(ref.duration_s + 1.0)[0], ref.end)


def test_goal_check():
    np.testing.assert_array_equal(check_goal(1.0, 2.0), [1.0, 2.0])
    with pytest.raises(PathError, match='goal is not finite'):
        check_goal(float('nan'), 1.0)


def test_reference_type_path_is_a_parameter_choice():
    assert isinstance(reference_from_dict({'type': 'path'}), AwaitingPath)
    config = ControllerConfig.from_params({'reference.type': 'path',
                                           'reference.path.speed_mps': 0.5})
    assert isinstance(config.reference, AwaitingPath)


# ---------------------------------------------------------------------- the controller
def _walk(ctrl, t0, t1, x=0.0, y=0.0, rate=100.0):
    out = []
    for k in range(int(round((t1 - t0) * rate))):
        t = t0 + k / rate
        out.append(ctrl.step(t, Measurement(t, x, y)))
    return out


def test_no_path_commands_zero_with_a_distinct_status_until_a_path_arrives():
    ctrl = Controller(ControllerConfig.from_params({'reference.type': 'path'}))
    outs = _walk(ctrl, 0.0, 1.0)
    assert {o.status for o in outs[1:]} == {'no_path'}
    assert all(o.v == 0.0 and o.omega == 0.0 for o in outs)
    ctrl.set_reference(path_from_poses([0.0, 1.0, 2.0], [[0, 0], [1, 0], [2, 0]], 0.3, 0.5),
                       1.0)
    outs = _walk(ctrl, 1.0, 1.5)
    assert {o.status for o in outs} == {'ok'} and outs[-1].v > 0.0
    # the time origin is the receipt (1.0): at t_now = 1.49 the reference is 0.5 s in
    assert outs[-1].t_ref == pytest.approx(0.49 + ctrl.config['delay.command_s'])


def test_stop_holds_zero_and_start_restarts_the_reference_from_now():
    ctrl = Controller(ControllerConfig.from_params(_flat(CTRL)))
    moving = _walk(ctrl, 0.0, 1.0)
    assert moving[-1].status == 'ok' and moving[-1].t_ref > 0.9
    ctrl.stop()
    stopped = _walk(ctrl, 1.0, 2.0)
    assert {o.status for o in stopped} == {'stopped'}
    assert all(o.v == 0.0 and o.omega == 0.0 for o in stopped)
    # the reference is still given: where start resumes it (the sinusoid at t = 0)
    np.testing.assert_allclose(stopped[-1].ref_p, [0.0, 0.0], atol=1e-12)
    ctrl.start()
    again = _walk(ctrl, 2.0, 2.5)
    assert again[0].status == 'ok'
    assert again[0].t_ref == pytest.approx(ctrl.config['delay.command_s'])
    assert again[-1].t_ref == pytest.approx(0.49 + ctrl.config['delay.command_s'])


def test_reconfigure_keeps_a_topic_reference_unless_the_reference_parameters_change():
    flat = _flat(CTRL)
    ctrl = Controller(ControllerConfig.from_params(flat))
    _walk(ctrl, 0.0, 0.5)
    ctrl.set_reference(Point(point=(1.0, 0.5)), 0.5)
    ctrl.stop()
    assert ctrl.reconfigure(ControllerConfig.from_params(dict(flat, **{'gains.k1': 30.0})))
    assert ctrl.reference == Point(point=(1.0, 0.5)) and ctrl.stopped
    assert not ctrl.reconfigure(ControllerConfig.from_params(
        dict(flat, **{'observer.q_f': 2.0})))  # rebuilt, still the goal and stopped
    assert ctrl.reference == Point(point=(1.0, 0.5)) and ctrl.stopped
    ctrl.reconfigure(ControllerConfig.from_params(dict(flat, **{'reference.x.amplitude': 2.0})))
    assert isinstance(ctrl.reference, Sinusoid) and ctrl.reference.amplitude == (2.0, 1.0)


def test_goal_point_stabilises_at_rest_offline():
    """A goal injected as the node does (a Point): static gains and goal hold apply."""
    res = run_closed_loop(_flat(CTRL), SIM, duration_s=20.0, seed=1,
                          reference=Point(point=(1.5, 0.5)))
    m = metrics(res)
    assert m['final_error_m'] < 0.03 and m['final_speed_mps'] < 1e-9, m


def test_path_sampled_at_10_hz_tracks_as_the_parameter_sinusoid():
    """
    Track the paper's sinusoid as a timed path sampled at 10 Hz as from parameters.

    Offline closed loop, the same seeds, the tracking RMSE within 10 % of the sinusoid given
    as parameters.
    """
    stamps = np.arange(0.0, 25.0 + 1e-9, 0.1)
    sinusoid = reference_from_dict(CTRL['reference'])
    xy = sinusoid.position(stamps).T
    path = path_from_poses(stamps + 1.7e9, xy, 0.3, 0.5)
    dense = np.linspace(0.0, 20.0, 4001)
    assert np.max(np.abs(path.position(dense) - sinusoid.position(dense))) < 1e-3
    ratios = []
    for seed in (1, 2):
        base = metrics(run_closed_loop(_flat(CTRL), SIM, 20.0, seed=seed))
        via_path = metrics(run_closed_loop(_flat(CTRL), SIM, 20.0, seed=seed, reference=path))
        ratios.append(via_path['rmse_m'] / base['rmse_m'])
        assert via_path['rmse_m'] < 0.03
    assert all(0.9 <= r <= 1.1 for r in ratios), ratios


# ---------------------------------------------------------------------- diagnostics
def test_loop_stats_levels_and_values():
    stats = LoopStats(0.95, 5.0)
    assert stats.report(0.0, 100.0).level == WARN  # no step yet
    for k in range(100):  # 1 s, no measurement: still OK (waiting), then ERROR after 5 s
        stats.step(10.0 + k * 0.01, 'waiting')
    r = stats.report(11.0, 100.0)
    assert r.level == OK and 'waiting' in r.message
    assert r.value('rate_hz') == '100.00' and r.value('measurement_age_ms_p50') == 'nan'
    for k in range(400):
        stats.step(11.0 + k * 0.01, 'waiting')
    r = stats.report(15.0, 100.0)
    assert r.level == ERROR and 'no measurement' in r.message and r.value('steps') == '500'
    ages = np.linspace(0.001, 0.010, 100)
    for k in range(100):
        stats.step(15.0 + k * 0.01, 'ok', ages[k])
    r = stats.report(16.0, 100.0, dropped=3)
    assert r.level == OK and r.message == 'ok'
    assert float(r.value('measurement_age_ms_p50')) == pytest.approx(5.5, abs=0.01)
    assert float(r.value('measurement_age_ms_p99')) == pytest.approx(9.91, abs=0.01)
    assert r.value('dropped_measurements') == '3' and r.value('status') == 'ok'
    for k in range(100):  # a timeout within the window: WARN, even once data is back
        stats.step(16.0 + k * 0.01, 'timeout' if 20 <= k < 40 else 'ok', 0.002)
    r = stats.report(17.0, 100.0)
    assert r.level == WARN and 'timed out' in r.message
    for k in range(90):  # 90 Hz achieved of 100: below 95 %
        stats.step(17.0 + k / 90.0, 'ok', 0.002)
    r = stats.report(18.0, 100.0)
    assert r.level == WARN and 'rate 90.0 Hz' in r.message and r.value('rate_hz') == '90.00'
    for k in range(96):
        stats.step(18.0 + k / 96.0, 'stopped', 0.002)
    r = stats.report(19.0, 100.0)
    assert r.level == OK and 'stopped' in r.message


def test_loop_stats_is_thread_safe():
    import threading
    stats = LoopStats()
    n = 20000

    def feed():
        for k in range(n):
            stats.step(k * 1e-4, 'ok', 0.001)

    th = threading.Thread(target=feed)
    th.start()
    while th.is_alive():
        stats.report(time.monotonic(), 100.0)
    th.join()
    assert stats.report(3.0, 100.0).value('steps') == str(n)
