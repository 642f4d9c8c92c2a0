"""Tests of the controller step, the scenario files and the offline closed loop."""
import json
import math
from pathlib import Path
import subprocess
import sys

from hypothesis import given, settings, strategies as st
from ipid_controller.core.closed_loop import LoopModel, metrics, run_closed_loop
from ipid_controller.core.controller import Controller, ControllerConfig, Measurement
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.references import reference_from_dict
from ipid_controller.core.scenario import load_scenario
from ipid_controller.core.unicycle import Unicycle
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TRACKING = ROOT / 'config' / 'paper_tracking.yaml'
STABILIZATION = ROOT / 'config' / 'paper_stabilization.yaml'


def make(preset=None, **over):
    flat = dict(load_scenario(TRACKING).controller)
    flat.update(over)
    return Controller(ControllerConfig.from_params(flat, preset=preset))


@pytest.mark.parametrize('over, match', [
    ({'gains.k1': -1.0}, r'gains.k1 = -1.0 is below the minimum'),
    ({'gains.k2': 0.0}, r'Hurwitz'),
    ({'alpha.mode': 'diagonal'}, r"alpha.mode is 'diagonal'; allowed: switching"),
    ({'gains.k3': 1.0}, r"unknown parameter 'gains.k3'"),
    ({'rate_hz': 'fast'}, r'rate_hz must be a number'),
    ({'reference.type': 'spiral'}, r'reference.type'),
])
def test_bad_parameters_name_the_parameter(over, match):
    with pytest.raises(ConfigError, match=match):
        make(**over)


def test_unknown_preset_is_rejected():
    with pytest.raises(ConfigError, match='preset'):
        make(preset='magic')


def test_waits_for_first_measurement_then_reference_clock_starts_there():
    c = make()
    out = c.step(5.0, None)
    assert out.status == 'waiting' and out.v == 0.0 and out.omega == 0.0
    out = c.step(5.01, Measurement(5.005, 0.0, 0.0))
    assert out.status == 'ok'
    ref = reference_from_dict({'type': 'sinusoid'})
    t_apply = 5.01 + c.config['delay.command_s']
    np.testing.assert_allclose(out.ref_p, ref.position(t_apply - 5.005))


def test_timeout_gives_zero_and_restarts_estimators():
    c = make()
    for k in range(50):
        out = c.step(k * 0.01, Measurement(k * 0.01, 0.01 * k, 0.0))
    assert out.status == 'ok'
    out = c.step(0.49 + 0.3, None)
    assert out.status == 'timeout' and out.v == 0.0 and out.omega == 0.0
    out = c.step(0.81, Measurement(0.805, 0.5, 0.0))
    assert out.status == 'ok' and out.measurement_accepted
    # restarted: the observer is initialised on the new sample alone
    np.testing.assert_allclose(c.observer.z[0], [0.5, 0.0])


def test_limits_and_anti_windup():
    c = make(**{'limits.v_max': 0.2, 'limits.omega_max': 0.5, 'limits.xi_max': 1.0})
    for k in range(300):
        t = k * 0.01
        out = c.step(t, Measurement(t, -10.0, -10.0))  # far away: saturating demand
        assert abs(out.v) <= 0.2 + 1e-12 and abs(out.omega) <= 0.5 + 1e-12
        assert abs(out.xi) <= 1.0 + 1e-12
    # the integrator holds at the limit and xi reports what was applied (zero once saturated)
    assert abs(out.v) == pytest.approx(0.2)
    assert out.xi == pytest.approx(0.0)


def _drive(c, events):
    outs = []
    for t, m in events:
        outs.append(c.step(t, m))
    return outs


bad_floats = st.one_of(st.just(math.nan), st.just(math.inf), st.just(-math.inf),
                       st.floats(min_value=1e5, max_value=1e300),
                       st.floats(min_value=-1e300, max_value=-1e5))


@settings(max_examples=60, deadline=None)
@given(garbage=st.lists(st.tuples(st.integers(0, 199), bad_floats, st.floats(-1.0, 1.0),
                                  st.booleans()), min_size=1, max_size=25))
def test_garbage_measurements_never_change_the_commands(garbage):
    """NaN/Inf/huge samples give finite commands and leave the state as if never received."""
    truth = [(k * 0.01, Measurement(k * 0.01, 0.1 * math.sin(0.02 * k), 0.002 * k))
             for k in range(200)]
    spoiled = list(truth)
    for k, bad, ok, in_x in garbage:
        t, m = truth[k]
        x, y = (bad, ok) if in_x else (ok, bad)
        spoiled[k] = (t, Measurement(m.stamp, x, y))
    c = make()
    outs = _drive(c, spoiled)
    for o in outs:
        assert math.isfinite(o.v) and math.isfinite(o.omega) and math.isfinite(o.xi)
    bad_ticks = {k for k, *_ in garbage}
    clean = make()
    expected = _drive(clean, [(t, None if k in bad_ticks else m)
                              for k, (t, m) in enumerate(truth)])
    for o, e in zip(outs, expected):
        assert (o.v, o.omega, o.status) == (e.v, e.omega, e.status)


@settings(max_examples=40, deadline=None)
@given(stamps=st.lists(st.one_of(st.floats(-10.0, 10.0), st.floats(allow_nan=True)),
                       min_size=1, max_size=20))
def test_bad_stamps_and_times_keep_commands_finite(stamps):
    c = make()
    for k in range(100):
        c.step(k * 0.01, Measurement(k * 0.01, 0.0, 0.0))
    for k, s in enumerate(stamps):
        out = c.step(1.0 + 0.01 * k, Measurement(s, 0.0, 0.0))
        assert math.isfinite(out.v) and math.isfinite(out.omega)
    out = c.step(float('nan'), None)
    assert out.status == 'invalid_time' and out.v == 0.0


def test_reconfigure_keeps_state_for_gains_and_rebuilds_for_estimator():
    c = make()
    for k in range(100):
        c.step(k * 0.01, Measurement(k * 0.01, 0.0, 0.0))
    z = c.observer.z.copy()
    flat = dict(load_scenario(TRACKING).controller)
    assert c.reconfigure(ControllerConfig.from_params({**flat, 'gains.k1': 50.0}))
    assert c.k1 == 50.0
    np.testing.assert_array_equal(c.observer.z, z)
    assert not c.reconfigure(ControllerConfig.from_params({**flat, 'observer.q_f': 5.0}))
    assert c.t_start is None


def test_scenario_noise_power_is_the_reference_mean_square():
    for path in (TRACKING, STABILIZATION):
        sc = load_scenario(path)
        ref = ControllerConfig.from_params(sc.controller).reference
        np.testing.assert_allclose(sc.sim['noise.signal_power'],
                                   ref.signal_power(sc.duration_s), rtol=1e-6)
        assert sc.sim['noise.snr_db'] == 30.0
        assert sc.sim['initial_pose'] == [0.0, 0.0, 0.0]


def test_closed_loop_is_reproducible_and_uses_the_model():
    sc = load_scenario(TRACKING)
    a = run_closed_loop(sc.controller, sc.sim, 3.0, seed=4)
    b = run_closed_loop(sc.controller, sc.sim, 3.0, seed=4)
    np.testing.assert_array_equal(a['truth'], b['truth'])
    # replaying the commands on the model reproduces the recorded truth
    m = Unicycle()
    for k in range(len(a['t']) - 1):
        m.advance(a['t'][k])
        np.testing.assert_allclose(m.state, a['truth'][k], atol=1e-9)
        m.set_command(a['v'][k], a['omega'][k])
    noise = a['noise']
    assert noise.shape[1] == 2 and 0.01 < noise.std() < 0.04


def test_default_tracks_paper_reference_within_target():
    """Target of the core issue: <= 0.03 m steady-state RMSE at 30 dB (20 s, t >= 10 s)."""
    sc = load_scenario(TRACKING)
    for latency in (0.0, 0.02):
        res = run_closed_loop({**sc.controller, 'delay.command_s': latency}, sc.sim, 20.0,
                              seed=1, loop=LoopModel(cmd_latency_s=latency))
        assert metrics(res)['rmse_m'] < 0.03


def test_offline_cli_writes_metrics_and_figures(tmp_path):
    out = tmp_path / 'run'
    r = subprocess.run([sys.executable, '-m', 'ipid_controller.offline', str(TRACKING),
                        '--seeds', '2', '--duration', '4', '--out', str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / 'metrics.json').read_text())
    assert [r['seed'] for r in m['runs']] == [1, 2]
    for key in ('rmse_m', 'final_error_m', 'final_speed_mps'):
        assert m[f'mean_{key}'] == pytest.approx(np.mean([r[key] for r in m['runs']]))
    for stem in ('noise_x', 'position_x', 'position_y', 'alpha_index', 'linear_velocity',
                 'angular_velocity', 'xy_path'):
        assert (out / f'{stem}.png').stat().st_size > 5000


@pytest.mark.parametrize('args, match', [
    (['/nonexistent.yaml'], 'no such scenario file'),
    ([str(TRACKING), '--seeds', '0'], '--seeds must be >= 1'),
    ([str(TRACKING), '--duration', '-3'], '--duration must be > 0'),
    ([str(TRACKING), '-p', 'gains.k3=1.0'], "unknown parameter 'gains.k3'"),
    ([str(TRACKING), '-p', 'gains.k1'], 'expected NAME=VALUE'),
])
def test_offline_cli_bad_input_one_line(args, match, tmp_path):
    r = subprocess.run([sys.executable, '-m', 'ipid_controller.offline', *args,
                        '--out', str(tmp_path / 'o')], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert match in r.stderr and 'Traceback' not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_bad_scenario_yaml(tmp_path):
    p = tmp_path / 's.yaml'
    p.write_text('ipid_controller:\n  ros__parameters:\n    gains: {k1: [1\n')
    with pytest.raises(ConfigError, match='not valid YAML at line'):
        load_scenario(p)
    p.write_text('ipid_controler:\n  ros__parameters: {}\n')
    with pytest.raises(ConfigError, match="unknown section 'ipid_controler'"):
        load_scenario(p)


def test_paper_preset_uses_the_algebraic_chain():
    c = make(preset='paper')
    assert c.algebraic is not None and c.k1 == 100.0 and c.k2 == 20.0
    assert c.algebraic.f_est.window_s == 3.0
    # a constant position: the derivative estimate is exactly zero (taps sum to zero)
    for k in range(5):
        out = c.step(k * 0.01, Measurement(k * 0.01, 0.25, -0.5))
    np.testing.assert_allclose(c.algebraic.dp, 0.0, atol=1e-12)
    assert out.theta_hat == 0.0 and out.alpha_index == 1  # heading 0: cos > 0, sig(0) = 1


@pytest.mark.parametrize('heading, index', [(0.5, 1), (2.0, 2), (-2.0, 3), (-1.0, 4)])
def test_paper_switching_index_is_the_quadrant_of_the_heading(heading, index):
    # a straight line at 1 m/s: the algebraic derivative is exact on it once its 0.2 s window
    # is full, so the velocity heading is the line's, and eq. (10)'s index its quadrant
    # (signs of cos, sin: 1 ++, 2 -+, 3 --, 4 +-)
    c = make(preset='paper')
    for k in range(40):
        t = k * 0.01
        out = c.step(t, Measurement(t, math.cos(heading) * t, math.sin(heading) * t))
    assert out.theta_hat == pytest.approx(heading, abs=1e-6)
    assert out.alpha_index == index


def test_default_stabilizes_at_the_paper_point_within_target():
    """
    Target of the core issue, as means over seeds: final error <= 0.03 m, |v| < 0.02 m/s.

    Single seeds can miss (seed 1 is still moving at 20 s), so like the benchmark this checks
    the mean, here over 6 seeds (bench/bench_table.py uses 20).
    """
    sc = load_scenario(STABILIZATION)
    for latency in (0.0, 0.02):
        ms = [metrics(run_closed_loop({**sc.controller, 'delay.command_s': latency}, sc.sim,
                                      20.0, seed=seed, loop=LoopModel(cmd_latency_s=latency)))
              for seed in range(1, 7)]
        assert np.mean([m['final_error_m'] for m in ms]) <= 0.03
        assert np.mean([m['final_speed_mps'] for m in ms]) < 0.02


def test_goal_hold_stops_within_tolerance_and_resumes_beyond():
    c = make(**{'reference.type': 'point', 'reference.point': [0.0, 0.0]})
    for k in range(50):
        out = c.step(k * 0.01, Measurement(k * 0.01, 0.002, 0.0))
    assert c.holding and out.v == 0.0 and out.omega == 0.0
    for k in range(50, 200):  # pushed 0.3 m away: the observer follows, the hold lets go
        out = c.step(k * 0.01, Measurement(k * 0.01, 0.3, 0.0))
    assert not c.holding and out.v != 0.0
    moving = make()
    for k in range(50):
        moving.step(k * 0.01, Measurement(k * 0.01, 0.0, 0.0))
    assert not moving.holding  # never for a moving reference


def test_noise_std_is_estimated_from_the_data():
    rng = np.random.default_rng(2)
    c = make(**{'observer.meas_std_auto': True})
    for k in range(300):
        t = k * 0.01
        c.step(t, Measurement(t, math.sin(t) + rng.normal(0, 0.05), rng.normal(0, 0.01)))
    np.testing.assert_allclose(np.sqrt(c.observer.r), [0.05, 0.01], rtol=0.2)


def test_estimator_window_not_on_the_grid_is_a_config_error():
    flat = {**load_scenario(TRACKING).controller, 'estimator.type': 'algebraic',
            'estimator.f_window_s': 0.333}
    with pytest.raises(ConfigError, match='window_s'):  # at validation, before any step
        ControllerConfig.from_params(flat)


def test_step_output_arrays_read_as_before_from_its_floats():
    # issue 9: a step that controls keeps ref_p, ref_dp, est_p, est_dp and f_hat as ten floats
    # and builds the (2,) arrays on the first read of one; every field reads as an eagerly
    # built StepOutput's would, and xy() gives the floats
    import copy
    import dataclasses
    import pickle
    from ipid_controller.core.controller import StepOutput
    from ipid_controller.core.modes import Status
    c = make()
    robot = Unicycle()
    outs = []
    for k in range(300):
        t = 0.01 * k
        s = robot.advance(t)
        outs.append(c.step(t, Measurement(t, float(s[0]), float(s[1]))))
        robot.set_command(outs[-1].v, outs[-1].omega)
    ok = [o for o in outs if o.status == Status.OK]
    assert len(ok) > 250
    names = ('ref_p', 'ref_dp', 'est_p', 'est_dp', 'f_hat')
    for o in ok:
        xy = o.xy()
        assert len(xy) == 10 and all(type(v) is float for v in xy)
        arrays = [getattr(o, n) for n in names]
        for n, a in zip(names, arrays):
            assert isinstance(a, np.ndarray) and a.shape == (2,) and a.dtype == np.float64, n
            assert getattr(o, n) is a  # built once
        assert np.concatenate(arrays).tolist() == list(xy)
        assert o.xy() == xy
        eager = StepOutput(**{f.name: getattr(o, f.name) for f in dataclasses.fields(o)})
        assert eager.xy() == xy and repr(eager) == repr(o)
    assert c.f_hat.tolist() == list(ok[-1].xy()[8:10])
    assert np.linalg.norm(np.array([o.est_dp for o in ok[-50:]]), axis=1).max() > 0.1
    # read before any array: copies, pickles and replace keep every field
    s = robot.advance(3.0)
    fresh = c.step(3.0, Measurement(3.0, float(s[0]), float(s[1])))
    assert fresh.status == Status.OK and 'est_p' not in vars(fresh)
    for other in (copy.copy(fresh), pickle.loads(pickle.dumps(fresh)),
                  dataclasses.replace(fresh, v=fresh.v)):
        for n in names:
            assert getattr(other, n).tolist() == getattr(fresh, n).tolist(), n
        assert other.xy() == fresh.xy()
    assert dataclasses.asdict(fresh)['est_p'].tolist() == list(fresh.xy()[4:6])
    assert not hasattr(fresh, 'no_such_field') and not hasattr(StepOutput(0.0, 0.0, 0.0, 0.0,
                                                                          Status.OK), 'nope')
    # an output built with its arrays: xy() of them
    z = StepOutput(t=1.0, v=0.0, omega=0.0, xi=0.0, status=Status.WAITING,
                   est_p=np.array([1.5, -2.0]), f_hat=np.array([0.25, 3.0]))
    assert z.xy() == (0.0, 0.0, 0.0, 0.0, 1.5, -2.0, 0.0, 0.0, 0.25, 3.0)


def test_linked_histories_give_the_three_pushes(monkeypatch):
    # issue 9: the three histories share their list of times and are pushed at once
    # (push_linked) while every step pushes all three; a controller whose histories are pushed
    # one by one (the code before) gives the same outputs bit for bit, through a timeout, a
    # stop and a start, and a switch to the fused heading (which pushes two: unlinked) and back
    import ipid_controller.core.controller as ctl
    from ipid_controller.core.modes import Status

    def drive(c):
        robot = Unicycle()
        flat = dict(load_scenario(TRACKING).controller)
        outs = []
        for k in range(700):
            t = 0.01 * k
            s = robot.advance(t)
            m = None if 200 <= k < 240 else Measurement(t, float(s[0]), float(s[1]))
            if k == 300:
                c.stop()
            if k == 330:
                c.start()
            if k in (400, 550):
                c.reconfigure(ControllerConfig.from_params(
                    {**flat, 'heading.mode': 'fused' if k == 400 else 'adaptive'}))
            outs.append(c.step(t, m))
            robot.set_command(outs[-1].v, outs[-1].omega)
        return outs

    linked = make()
    fast = drive(linked)
    assert linked.inputs._t is not linked.commands._t  # unlinked at the fused heading
    linked.reset()
    assert linked.inputs._t is linked.commands._t is linked.sent._t

    def three(a, b, c, t, ax, ay, bx, by, cx, cy):
        a.push_xy(t, ax, ay)
        b.push_xy(t, bx, by)
        c.push_xy(t, cx, cy)

    monkeypatch.setattr(ctl, 'link_histories', lambda *h: None)
    monkeypatch.setattr(ctl, 'unlink_histories', lambda *h: None)
    monkeypatch.setattr(ctl, 'push_linked', three)
    slow = drive(make())
    statuses = {o.status for o in fast}
    assert {Status.OK, Status.TIMEOUT, Status.STOPPED} <= statuses
    for a, b in zip(fast, slow):
        assert repr(a) == repr(b) and a.xy() == b.xy()
