"""Issue 8: adaptive and measured heading, actuator lag, and the old fused heading unchanged."""
import json
import math
from pathlib import Path

from histories import push_time, random_history
from ipid_controller.core import heading as heading_module
from ipid_controller.core.closed_loop import (LoopModel, metrics, run_closed_loop,
                                              sim_from_params)
from ipid_controller.core.controller import Controller, ControllerConfig, Measurement
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.heading import AdaptiveHeading, LagIdentifier
from ipid_controller.core.observer import (AxisObserver, InputHistory, link_histories,
                                           predict_xy_theta, push_linked)
from ipid_controller.core.scenario import load_scenario
from ipid_controller.core.unicycle import Unicycle, unicycle_step
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TRACK = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
#: the default gains when the fused-heading fixture was recorded (before the tuned defaults)
FIXTURE_GAINS = {'gains.k1': 25.0, 'gains.k2': 10.0, 'observer.q_f': 1.0}


def _mean_rmse(ctrl_over, sim_over, seeds):
    return float(np.mean([
        metrics(run_closed_loop({**TRACK.controller, **ctrl_over}, {**TRACK.sim, **sim_over},
                                TRACK.duration_s, seed), TRACK.steady_from_s)['rmse_m']
        for seed in seeds]))


def test_fused_mode_repeats_the_outputs_recorded_before_issue_8():
    rec = json.loads((ROOT / 'test' / 'data' / 'fused_heading_3s.json').read_text())
    for name, r in rec.items():
        # recorded when the offline loop stamped on arrival (it now stamps the sample time)
        res = run_closed_loop({**TRACK.controller, **FIXTURE_GAINS, **r['ctrl']},
                              {**TRACK.sim, **r['sim']},
                              3.0, 1, LoopModel(**r['loop']), stamp_on_arrival=True)
        for key in ('v', 'omega', 'theta_hat'):
            diff = np.max(np.abs(res[key] - np.array(r[key])))
            assert diff <= 1e-9, (name, key, diff)


def _drive(hf, g, b, s=1.0, seconds=40.0, dt=0.01, noise=0.0, seed=0):
    """Feed the filter a unicycle turning at g * omega + b, moving at s * v."""
    rng = np.random.default_rng(seed)
    th, t = 0.3, 0.0
    hist = []  # (t, v, w) commands, piecewise constant from t on
    hf.reset(th)
    for k in range(int(seconds / dt)):
        v = 1.0 + 0.3 * math.sin(0.7 * t)
        w = 1.5 * math.sin(0.9 * t) + 0.5 * math.sin(2.3 * t)
        hist.append((t, v, w))
        th += dt * (g * w + b)
        t += dt
        d = s * v * np.array([math.cos(th), math.sin(th)]) + noise * rng.standard_normal(2)
        hf.update(t, d, v, [(dt, np.array([v, w]))], None, w)
    return th


def test_filter_learns_a_known_turn_rate_gain_and_bias():
    hf = AdaptiveHeading()
    th = _drive(hf, g=0.7, b=0.2, s=1.3)
    assert abs(hf.gain - 0.7) < 0.03
    assert abs(hf.bias - 0.2) < 0.03
    assert abs(hf.s - 1.3) < 0.02
    assert abs(math.remainder(hf.theta - th, 2 * math.pi)) < 0.02
    hf2 = AdaptiveHeading()
    _drive(hf2, g=1.3, b=-0.3, noise=0.05, seed=3)
    assert abs(hf2.gain - 1.3) < 0.05 and abs(hf2.bias + 0.3) < 0.05


def test_filter_does_nothing_at_rest_and_stays_finite_on_bad_input():
    hf = AdaptiveHeading(theta0=0.5)
    hf.update(0.0, np.zeros(2), 0.0, [])
    for k in range(1, 300):  # at rest, sensor noise only: no correction, no learning
        d = 0.01 * np.array([math.cos(k), math.sin(k)])
        hf.update(0.01 * k, d, 0.0, [(0.01, np.zeros(2))], None, 0.0)
    assert (hf.theta, hf.gain, hf.bias, hf.s) == (0.5, 1.0, 0.0, 1.0)
    for bad in (math.nan, math.inf, -math.inf):
        hf.update(hf.t + 0.01, np.array([bad, 1.0]), bad,
                  [(0.01, np.array([bad, bad]))], bad, bad)
        hf.update(bad, np.array([1.0, bad]), 1.0, [])
        assert np.all(np.isfinite([hf.theta, hf.gain, hf.bias, hf.s]))
        assert math.isfinite(hf.theta_at(hf.t + 1.0, [(1.0, np.array([bad, bad]))]))


def test_omega_x07_is_absorbed_where_the_fused_heading_is_lost():
    seeds = range(1, 6)
    adaptive = _mean_rmse({}, {'fault.omega_scale': 0.7}, seeds)
    assert adaptive <= 0.035
    assert _mean_rmse({'heading.mode': 'fused'}, {'fault.omega_scale': 0.7}, (1,)) > 0.3


def test_speed_gain_is_absorbed():
    assert _mean_rmse({}, {'fault.v_scale': 0.7}, range(1, 4)) <= 0.025
    # without the compensation the same robot ends about 0.06 m
    assert _mean_rmse({'heading.compensate': False}, {'fault.v_scale': 0.7}, (1,)) > 0.04


def test_actuator_lag_is_learned_and_predicted_over():
    # before the lag state (issue 8, h8b) 50 ms gave 0.58 m; 0.020 m with it (seeds 1-3)
    lagged = {'fault.lag_s': 0.05}
    assert _mean_rmse({}, lagged, range(1, 4)) <= 0.03
    # the same filter with its lag held at 0 loses the robot
    held = {'heading.lag_source': 'heading', 'heading.lag_std0': 1e-6, 'heading.q_lag': 0.0}
    assert _mean_rmse(held, lagged, (1,)) > 0.1


def test_a_100ms_lag_is_tracked_with_the_lag_from_the_speed():
    # issue 8's last row: the previous release (the lag learned by the heading filter from
    # the velocity direction, the commands delayed by it) ended 0.053 m here (seeds 1-3; 0.053
    # m over 10 seeds in bench_faults) against the 0.04 m target; with the lag from the speed
    # (LagIdentifier) and the commands through a first-order lag, 0.032 m. The first-order
    # model with the heading filter's lag (lag_source heading) is lost (0.27 m): its L drifts
    lagged = {'fault.lag_s': 0.1}
    assert _mean_rmse({}, lagged, range(1, 4)) <= 0.036
    assert _mean_rmse({'heading.lag_source': 'heading'}, lagged, range(1, 4)) > 0.04


def _drive_identifier(lag_at, seed: int, steps: int) -> list:
    """
    Drive a lagged unicycle open loop by a varying v; return the identifier's lag per step.

    ``lag_at(t)``: the robot's lag at t; positions with 0.02 m noise, at 100 Hz.
    """
    robot = Unicycle(lag_s=lag_at(0.0))
    lid = LagIdentifier()
    rng = np.random.default_rng(seed)
    dt, t = 0.01, 0.0
    est = []
    for _ in range(steps):
        robot.lag_s = lag_at(t)
        v = 1.0 + 0.5 * math.sin(3.0 * t) + 0.1 * rng.standard_normal()
        w = 1.5 * math.sin(0.7 * t)
        robot.set_command(v, w)
        t += dt
        p = robot.advance(t)
        z = p[:2] + 0.02 * rng.standard_normal(2)
        lid.update(t, float(z[0]), float(z[1]), [(dt, (v, w))], True)
        est.append(lid.lag)
    return est


def test_the_lag_identifier_finds_the_time_constant_of_a_lagged_robot():
    """Open loop: a lagged unicycle driven by a varying v; the fit finds its time constant."""
    for tau in (0.0, 0.05, 0.1, 0.2):
        lag = _drive_identifier(lambda t: tau, seed=3, steps=800)[-1]
        assert lag is not None and abs(lag - tau) < 0.015, (tau, lag)
    lid = LagIdentifier()  # at a goal (not moving) it does not estimate
    for k in range(50):
        lid.update(0.01 * k, 0.0, 0.0, [(0.01, (0.0, 0.0))], False)
    assert lid.lag is None


def test_the_lag_identifier_follows_a_lag_that_changes_mid_run():
    """
    A lag that steps from 50 to 150 ms at 20 s is followed within about 10 s (8.4-9.3 s).

    Open loop as above; an identifier frozen once stable (issue 9's probe, 0.248 of the step
    baseline) stays at 50 ms and fails the last assertion.
    """
    for seed in (1, 2, 3):
        est = _drive_identifier(lambda t: 0.15 if t >= 20.0 else 0.05, seed, 4000)
        assert abs(est[1999] - 0.05) < 0.015, (seed, est[1999])
        assert all(abs(e - 0.15) < 0.015 for e in est[3300:]), seed  # from 13 s after


def test_a_commanded_reversal_does_not_flip_the_heading_of_a_robot_still_moving_on():
    """
    A lagging robot keeps moving forward for a while after v_cmd turns negative.

    The direction of its velocity plus pi (the reversal) is then a heading off by about pi,
    inside the gate while the filter is uncertain and turning fast (std 0.5 rad at 10 rad/s):
    it must not be taken (it was: heading and lag dragged away, 100 ms lag seed 10 lost).
    """
    hf = AdaptiveHeading()
    hf.reset(0.0)
    dt, t = 0.01, 0.0
    d = np.array([1.0, 0.0])  # the robot moves along +x
    for _ in range(20):  # moving forward as commanded
        t += dt
        hf.update(t, d, 1.0, [(dt, np.array([1.0, 0.0]))], None, 0.0)
    hf._p[0] = 0.08  # as uncertain as after a fast turn at start-up
    hf.x[3] = 0.1  # a lag of 100 ms learned: the direction is not taken for 0.3 s
    d = np.array([math.cos(0.4), math.sin(0.4)])  # it has turned a little, still forward
    for _ in range(10):  # commanded backwards and turning fast; the robot has not followed yet
        t += dt
        hf.update(t, d, -0.5, [(dt, np.array([-0.5, 0.0]))], None, 10.0)
    assert abs(hf.theta) < 0.1 and abs(hf.lag - 0.1) < 0.02
    # just reversed, a direction 0.2 rad off: skipped while moving with a lag; taken without
    # a lag (no hold: the runs without one as before) and at a goal (lag False)
    back = -np.array([math.cos(0.2), math.sin(0.2)])
    for moving, lag, moved in ((True, 0.1, False), (True, 0.0, True), (False, 0.1, True)):
        hf.reset(0.0)
        hf.update(0.0, -back, 1.0, (), None, 0.0, moving)
        hf._p[0], hf.x[3] = 0.08, lag
        hf.update(0.01, back, -0.5, [(0.01, np.array([-0.5, 0.0]))], None, 0.0, moving)
        assert (abs(hf.theta) > 0.01) == moved


def test_actuator_lag_100ms_loses_no_seed():
    # the bench row (told 0 latency). Before the reversal hold seed 10 was lost (1.82 m; mean
    # 0.224 m over seeds 1-10); with it 0.044-0.069 m, mean 0.051 m (the steady state is
    # limited by the delay model of the lag: README, What does not work)
    lagged = {'fault.lag_s': 0.1}
    ctrl = {**TRACK.controller, 'delay.command_s': 0.0}
    per_seed = [metrics(run_closed_loop(ctrl, {**TRACK.sim, **lagged},
                                        TRACK.duration_s, seed), TRACK.steady_from_s)['rmse_m']
                for seed in range(1, 11)]
    assert max(per_seed) < 0.1 and float(np.mean(per_seed)) < 0.06, per_seed


def test_stabilisation_under_omega_x15_ends_at_rest_at_the_goal():
    # before: a bias learned wrongly while turning at the goal turned the held heading away
    # (0.046 m, still moving at 0.062 m/s); now 0.006 m at rest (seeds 1-3)
    stab = load_scenario(ROOT / 'config' / 'paper_stabilization.yaml')
    ms = [metrics(run_closed_loop({**stab.controller, 'delay.command_s': 0.0},
                                  {**stab.sim, 'fault.omega_scale': 1.5}, stab.duration_s,
                                  seed), stab.steady_from_s) for seed in range(1, 4)]
    assert np.mean([m['final_error_m'] for m in ms]) <= 0.03
    assert np.mean([m['final_speed_mps'] for m in ms]) < 0.02


def test_nominal_robot_is_not_worse_than_the_fused_heading_beyond_the_noise():
    seeds = range(1, 6)
    new = _mean_rmse({}, {}, seeds)
    old = _mean_rmse({'heading.mode': 'fused'}, {}, seeds)
    assert new <= 0.02 and new <= 1.1 * old


def test_measured_heading_is_used_only_when_enabled():
    sim = {**TRACK.sim, 'fault.omega_scale': 0.5, 'noise.theta_std': 0.02}

    def heading_error(over):
        res = run_closed_loop({**TRACK.controller, **over}, sim, 6.0, 1)
        ok = res['status'] == 'ok'
        err = np.abs(np.remainder(res['theta_hat'][ok] - res['truth'][ok, 2] + np.pi,
                                  2 * np.pi) - np.pi)
        return float(np.mean(err[len(err) // 2:]))
    used = heading_error({'heading.use_measured': True, 'heading.measured_std': 0.02})
    assert used < 0.03 and used < 0.7 * heading_error({})
    cfg = ControllerConfig.from_params(dict(TRACK.controller))
    a, b = Controller(cfg), Controller(cfg)
    for k in range(200):  # off: a heading in the measurement changes nothing
        t = 0.01 * k
        x, y = math.sin(2 * t), math.sin(0.5 * t)
        oa = a.step(t, Measurement(t, x, y))
        ob = b.step(t, Measurement(t, x, y, 2.5))
        assert (oa.v, oa.omega, oa.theta_hat) == (ob.v, ob.omega, ob.theta_hat)


def test_heading_parameters_are_checked():
    with pytest.raises(ConfigError, match='heading.use_measured'):
        ControllerConfig.from_params({'heading.use_measured': True, 'heading.mode': 'fused'})
    with pytest.raises(ConfigError, match='heading.dir_std'):
        ControllerConfig.from_params({'heading.dir_std': 0.0})
    with pytest.raises(ConfigError, match='heading.actuator_lag_s'):
        ControllerConfig.from_params({'heading.actuator_lag_s': -0.01})
    with pytest.raises(ConfigError, match='heading.lag_std0'):
        ControllerConfig.from_params({'heading.lag_std0': 0.0})
    with pytest.raises(ConfigError, match='heading.mode'):
        ControllerConfig.from_params({'heading.mode': 'compass'})
    with pytest.raises(ConfigError, match='fault.lag_s'):
        sim_from_params({'fault.lag_s': -0.1})


def test_lag_integrates_like_a_fine_euler_reference():
    tau, v_c, w_c = 0.08, 1.2, 2.0
    m = Unicycle(lag_s=tau)
    m.set_command(v_c, w_c)
    m.advance(0.05)
    m.set_command(-0.5, -1.0)
    got = m.advance(0.3).copy()
    x = np.zeros(3)
    v = w = 0.0
    h = 1e-6
    for k in range(int(round(0.3 / h))):
        vt, wt = (v_c, w_c) if k * h < 0.05 else (-0.5, -1.0)
        x += h * np.array([v * math.cos(x[2]), v * math.sin(x[2]), w])
        v += h * (vt - v) / tau
        w += h * (wt - w) / tau
    assert np.max(np.abs(got - x)) < 1e-5
    assert abs(m.v - v) < 1e-5 and abs(m.omega - w) < 1e-5


def test_no_lag_keeps_the_exact_step():
    m = Unicycle(lag_s=0.0)
    m.set_command(1.0, 0.7)
    got = m.advance(0.37)
    assert np.array_equal(got, unicycle_step(np.zeros(3), 1.0, 0.7, 0.37))


def test_the_published_reference_is_at_the_stamped_time_when_a_lag_is_estimated():
    # the node stamps ref_p with t + delay.command_s; the law looks delay + L ahead: a report
    # comparing the ground truth with the published reference must not see L * speed
    # (the lag held at 50 ms: these measurements do not follow the commands)
    cfg = ControllerConfig.from_params({**TRACK.controller, 'heading.actuator_lag_s': 0.05,
                                        'heading.lag_source': 'heading',
                                        'heading.lag_std0': 1e-6, 'heading.q_lag': 0.0})
    ctrl = Controller(cfg)
    delay = cfg['delay.command_s']
    for k in range(50):
        t = 0.01 * k
        out = ctrl.step(t, Measurement(t, math.sin(2 * t), math.sin(0.5 * t)))
    assert ctrl.heading_filter.lag > 0.04 and out.status == 'ok'
    assert out.t_ref == pytest.approx(t + delay - ctrl.t_start, abs=1e-12)
    assert np.allclose(out.ref_p, cfg.reference.evaluate_xy(out.t_ref)[0:2], atol=1e-12)


@pytest.mark.parametrize('t0', [0.0, 1.8e9])
def test_history_walks_are_the_updates_over_the_pieces(t0):
    # issue 9: AdaptiveHeading.predict_history + correct, theta_at_history and
    # LagIdentifier.update_history walk the history in place; bit for bit the updates over
    # InputHistory.pieces (and value_at), on random histories, moving or not
    rng = np.random.default_rng(int(t0) % 89 + 3)
    lags = 0
    for case in range(150):
        hist, _t_end = random_history(rng, t0, 300, zero_prob=0.1)
        a, b = AdaptiveHeading(lag0=0.05), AdaptiveHeading(lag0=0.05)
        la, lb = LagIdentifier(samples=5), LagIdentifier(samples=5)
        la.MIN_FITS = lb.MIN_FITS = 2
        t = t0 + rng.random() * 0.5
        for k in range(25):
            moving = bool(rng.random() < 0.8)
            dp = np.array([rng.normal(), rng.normal()])
            m = (float(rng.normal()), float(rng.normal()))
            th_m = float(rng.normal()) if rng.random() < 0.3 else None
            t_pred = t + rng.random() * 0.1
            assert a.theta_at_history(t_pred, hist) == a.theta_at(
                t_pred, hist.pieces(a.t, t_pred) if a.t > -math.inf else ()), case
            segs = hist.pieces(a.t, t) if a.t > -math.inf else ()
            vw = hist.value_at(t)
            a.update(t, dp, vw[0], segs, th_m, vw[1], moving)
            h, vw_b = b.predict_history(t, hist, moving, th_m)
            assert vw_b == vw, case
            if h > 0.0:
                b.correct(t, h, dp, vw_b[0], th_m, vw_b[1], moving)
            assert (a.x, a._p, a.t, a.s) == (b.x, b._p, b.t, b.s), (case, k)
            la.update(t, *m, hist.pieces(la.t, t) if la.t > -math.inf else (), moving)
            lb.update_history(t, *m, hist, moving)
            assert (la.lag, la._u, la._y, la._sxy, la._syy) == (
                lb.lag, lb._u, lb._y, lb._sxy, lb._syy), (case, k)
            lags += la.lag is not None
            later = [c for c in hist._t if c > t]
            u = rng.random()
            if u < 0.3 and later:  # a stamp at a change of the history
                t = later[int(rng.integers(0, min(3, len(later))))]
            elif u < 0.4:  # a sliver: rounded to 0 or not (1e-12 s)
                t += float(rng.choice([3e-16, 4e-13, 5.5e-13, 1.6e-12]))
            else:
                t += rng.random() * 0.03 if u < 0.95 else rng.random() * 2.0
        if a.t > -math.inf:  # a stamp not later: nothing to correct, the value there
            h, vw_b = b.predict_history(a.t, hist, True)
            assert (h, vw_b) == (0.0, hist.value_at(a.t))
    assert lags > 100  # the chords were fitted and gave a lag


@pytest.mark.parametrize('taus', [None, tuple(0.04 * i for i in range(8))])
def test_written_out_fit_and_decay_are_the_loops(taus, monkeypatch):
    # issue 9: LagIdentifier's chord fit and its lagged v's step are generated, written out
    # per tau; bit for bit the loop and the comprehension they replace (the same operations)
    if taus is not None:
        monkeypatch.setattr(heading_module, 'LAG_TAUS', taus)
    fast, plain = LagIdentifier(samples=5), LagIdentifier(samples=5)
    assert fast._fit is not None and fast._step is not None
    plain._fit = None
    plain._step = lambda u, ys, dec: [u + (y - u) * a for y, a in zip(ys, dec)]
    fast.MIN_FITS = plain.MIN_FITS = 2
    rng = np.random.default_rng(5)
    t, lags = 0.0, set()
    for k in range(3000):
        dt = float(rng.choice([0.01, 0.013, 0.5e-12, 0.02 * rng.random()]))
        v = float(np.sin(0.01 * k) + 0.3 * rng.normal())
        m = (float(rng.normal()), float(rng.normal()))
        moving = bool(rng.random() < 0.9)
        for lid in (fast, plain):
            lid.update(t + dt, *m, [(dt, (v, 0.0))], moving)
        assert (fast.lag, fast._y, fast._sxy, fast._syy, fast._sxx) == (
            plain.lag, plain._y, plain._sxy, plain._syy, plain._sxx), k
        lags.add(fast.lag)
        t += dt
    assert len(lags) > 100  # the fits gave many different lags (the parabola's too)


@pytest.mark.parametrize('t0', [0.0, 1.8e9])
def test_linked_walks_are_the_separate_walks(t0):
    # issue 9: on linked histories (one list of change times) the controller walks the
    # heading's prediction and the lag identifier's integration to a stamp at once
    # (heading.predict_linked), and the observer's and the heading's predictions to t_apply
    # at once (observer.predict_xy_theta with the heading); bit for bit the walks of each on
    # its own (predict_xy, the same function without it, and theta_at_history)
    rng = np.random.default_rng(int(t0) % 89 + 11)
    fused = 0
    for case in range(60):
        hists = (InputHistory(), InputHistory(), InputHistory())  # inputs, commands, sent
        link_histories(*hists)
        inputs, commands, sent = hists
        t_push = t0
        for _ in range(int(rng.integers(0, 300))):
            t_push = push_time(rng, t_push)
            vals = [0.0 if rng.random() < 0.1 else float(v) for v in rng.normal(size=6)]
            push_linked(inputs, commands, sent, t_push, *vals)
        a, b = AdaptiveHeading(lag0=0.05), AdaptiveHeading(lag0=0.05)
        for f in (a, b):  # a turn-rate gain and bias learned (not the prior's 1 and 0)
            f.x[1], f.x[2] = 1.0 + 0.1 * case / 60, 0.05 - 0.1 * case / 60
        la, lb = LagIdentifier(samples=5), LagIdentifier(samples=5)
        la.MIN_FITS = lb.MIN_FITS = 2
        obs = AxisObserver()
        t = t0 + rng.random() * 0.5
        for k in range(25):
            moving = bool(rng.random() < 0.8)
            dp = (float(rng.normal()), float(rng.normal()))
            m = (float(rng.normal()), float(rng.normal()))
            if a.t == la.t and -math.inf < a.t < t:
                h, vw = heading_module.predict_linked(a, la, t, sent, commands, moving)
                la._chord(t, *m, moving, la._u, la._y)
                fused += 1
            else:
                h, vw = a.predict_history(t, sent, moving)
                la.update_history(t, *m, commands, moving)
            assert (h, vw) == b.predict_history(t, sent, moving), (case, k)
            lb.update_history(t, *m, commands, moving)
            assert (a.x, a._p, a.t, a._w_last) == (b.x, b._p, b.t, b._w_last), (case, k)
            assert (la.t, la.lag, la._u, la._y, la._sxy, la._syy) == (
                lb.t, lb.lag, lb._u, lb._y, lb._sxy, lb._syy), (case, k)
            if h > 0.0:
                for f in (a, b):
                    f.correct(t, h, dp, vw[0], None, vw[1], moving)
            obs.update_xy(t, *m, inputs)
            t_apply = t + rng.random() * 0.05
            if obs.t == a.t:
                got = predict_xy_theta(obs, t_apply, inputs, a, sent)
                assert got == obs.predict_xy(t_apply, inputs) + (
                    a.theta_at_history(t_apply, sent),), (case, k)
            later = [c for c in sent._t if c > t]
            u = rng.random()
            if u < 0.3 and later:  # a stamp at a change of the history
                t = later[int(rng.integers(0, min(3, len(later))))]
            elif u < 0.4:  # a sliver (1e-15 s: the loop's rounding)
                t += float(rng.choice([3e-16, 1e-15, 4e-13]))
            else:
                t += rng.random() * 0.03
    assert fused > 1000
