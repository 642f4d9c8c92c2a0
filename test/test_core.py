"""Tests of the numpy core: references, model, noise, alpha, F estimate, observer."""
import math

from ipid_controller.core.alpha import ALPHA_MATRICES, alpha_matrix, AlphaMode, \
    switching_index
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.f_estimator import AlgebraicFEstimator
from ipid_controller.core.observer import AxisObserver, InputHistory
from ipid_controller.core.references import reference_from_dict
from ipid_controller.core.unicycle import NoiseModel, snr_to_std, Unicycle, unicycle_step
import numpy as np
import pytest

REFS = [
    {'type': 'sinusoid', 'x': {'amplitude': 1.0, 'frequency': 2.0},
     'y': {'amplitude': 1.0, 'frequency': 0.5, 'phase': 0.3, 'offset': 0.2}},
    {'type': 'point', 'point': [4.0, 1.0]},
    {'type': 'circle', 'circle': {'center': [1.0, -1.0], 'radius': 2.0,
                                  'angular_speed': 0.7}},
    {'type': 'lemniscate', 'lemniscate': {'scale': 1.5, 'frequency': 0.4}},
    {'type': 'waypoints', 'waypoints': {'points': [0.0, 0.0, 1.0, 0.5, 2.0, 0.0, 3.0, 1.0],
                                        'speed': 0.4}},
]


@pytest.mark.parametrize('d', REFS, ids=lambda d: d['type'])
def test_reference_derivatives_match_finite_differences(d):
    ref = reference_from_dict(d)
    t = np.linspace(0.3, 6.0, 200)
    h = 1e-5
    p, dp, ddp = ref.evaluate(t)
    assert p.shape == (2, 200)
    num_dp = (ref.position(t + h) - ref.position(t - h)) / (2 * h)
    num_ddp = (ref.position(t + h) - 2 * p + ref.position(t - h)) / h ** 2
    np.testing.assert_allclose(dp, num_dp, atol=1e-6)
    np.testing.assert_allclose(ddp, num_ddp, atol=2e-3)


def test_paper_sinusoid_and_waypoint_ends():
    ref = reference_from_dict({'type': 'sinusoid'})
    p, dp, _ = ref.evaluate(1.3)
    np.testing.assert_allclose(p, [math.sin(2.6), math.sin(0.65)])
    np.testing.assert_allclose(dp, [2 * math.cos(2.6), 0.5 * math.cos(0.65)])
    wp = reference_from_dict(REFS[-1])
    np.testing.assert_allclose(wp.position(0.0), [0.0, 0.0], atol=1e-12)
    p_end, dp_end, _ = wp.evaluate(1000.0)
    np.testing.assert_allclose(p_end, [3.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(dp_end, [0.0, 0.0])


@pytest.mark.parametrize('d, match', [
    ({'type': 'spiral'}, r"reference.type is 'spiral'; allowed: sinusoid, point"),
    ({'type': 'point', 'point': [1.0]}, r'reference.point must be a list of two'),
    ({'type': 'sinusoid', 'x': {'amplitud': 1.0}}, r'reference.x.amplitud is not a sinusoid'),
    ({'type': 'circle', 'circle': {'radius': -1.0}}, r'reference.circle.radius must be > 0'),
    ({'type': 'waypoints', 'waypoints': {'points': [0.0, 0.0, 1.0]}},
     r'reference.waypoints.points must be a flat list'),
    ({'type': 'sinusoid', 'x': {'frequency': float('nan')}},
     r'reference.x.frequency must be finite'),
])
def test_bad_reference_dict_names_the_key(d, match):
    with pytest.raises(ConfigError, match=match):
        reference_from_dict(d)


def test_unicycle_exact_step_matches_fine_euler():
    x0 = np.array([0.5, -0.2, 0.3])
    exact = unicycle_step(x0, 1.2, 0.8, 0.5)
    s = x0.copy()
    n = 200000
    for _ in range(n):
        s = s + 0.5 / n * np.array([1.2 * math.cos(s[2]), 1.2 * math.sin(s[2]), 0.8])
    np.testing.assert_allclose(exact, s, atol=1e-5)
    np.testing.assert_allclose(unicycle_step(x0, 1.0, 0.0, 2.0),
                               [0.5 + 2 * math.cos(0.3), -0.2 + 2 * math.sin(0.3), 0.3])


def test_unicycle_command_acts_from_its_arrival():
    m = Unicycle()
    m.set_command(1.0, 0.0)
    m.advance(0.25)
    m.set_command(0.0, 0.0)
    m.advance(1.0)
    np.testing.assert_allclose(m.state, [0.25, 0.0, 0.0])
    assert not m.set_command(float('nan'), 0.0)
    assert m.v == 0.0


def test_unicycle_reapplied_command_is_scaled_once():
    # the simulator re-applies the last command when its limits change: the faults must act
    # on the command as sent, once, not on the already scaled (or lagged) velocity
    m = Unicycle(v_scale=0.7, omega_scale=0.5, omega_bias=0.3, omega_max=1.0)
    m.set_command(2.0, 4.0)
    assert (m.v, m.omega) == pytest.approx((1.4, 0.8))
    m.omega_max = 10.0
    m.reapply_command()
    assert (m.v, m.omega) == pytest.approx((1.4, 2.3))
    lagged = Unicycle(v_scale=0.7, lag_s=0.1)
    lagged.set_command(1.0, 0.0)
    lagged.advance(0.05)
    lagged.reapply_command()
    assert lagged.v_target == pytest.approx(0.7)


def test_noise_from_snr_follows_awgn_measured_definition():
    # awgn(x, 30, 'measured'): noise power = mean(x^2) / 10^(30/10)
    assert snr_to_std(0.5, 30.0) == pytest.approx(math.sqrt(0.5e-3))
    nm = NoiseModel(snr_db=30.0, signal_power=[0.5, 16.0], seed=3)
    samples = np.array([nm.sample(np.zeros(3))[:2] for _ in range(20000)])
    np.testing.assert_allclose(samples.std(axis=0), [math.sqrt(0.5e-3), math.sqrt(16e-3)],
                               rtol=0.03)
    np.testing.assert_allclose(samples.mean(axis=0), 0.0, atol=3e-3)
    again = NoiseModel(snr_db=30.0, signal_power=[0.5, 16.0], seed=3)
    np.testing.assert_array_equal(again.sample(np.zeros(3)), samples[0].tolist() + [0.0])
    running = NoiseModel(snr_db=20.0, seed=1)  # measured causally from the signal
    for _ in range(100):
        running.sample(np.array([2.0, 1.0, 0.0]))
    np.testing.assert_allclose(running.std(), [0.2, 0.1])


@pytest.mark.parametrize('theta, index', [
    (0.3, 1), (2.0, 2), (3.5, 3), (5.5, 4), (-0.3, 4), (0.3 + 2 * math.pi, 1),
    (0.0, 1),           # sig(0) = 1: sin = 0 counts as positive
    (math.pi, 2),       # cos < 0, sin(pi) = 1.2e-16 > 0
])
def test_switching_index_eq10(theta, index):
    assert switching_index(theta) == index
    a, a_inv, idx = alpha_matrix(AlphaMode.SWITCHING, theta)
    assert idx == index
    np.testing.assert_array_equal(a, ALPHA_MATRICES[index])
    np.testing.assert_allclose(a @ a_inv, np.eye(2), atol=1e-15)


def test_alpha_matrices_are_sign_patterns_of_g():
    for theta in np.linspace(-3.1, 3.1, 37):
        a, _, _ = alpha_matrix(AlphaMode.SWITCHING, theta)
        g, _, _ = alpha_matrix(AlphaMode.LINEARIZING, theta, 1.0)
        assert np.all(np.sign(g[np.abs(g) > 1e-9]) == a[np.abs(g) > 1e-9])


def test_linearizing_alpha_stays_invertible_at_zero_speed():
    a, a_inv, _ = alpha_matrix(AlphaMode.LINEARIZING, 0.7, 0.0, v_min=0.1)
    assert abs(np.linalg.det(a)) == pytest.approx(0.1)
    np.testing.assert_allclose(a @ a_inv, np.eye(2), atol=1e-12)
    r, r_inv, _ = alpha_matrix(AlphaMode.ROTATION, 0.7)
    np.testing.assert_allclose(r @ r_inv, np.eye(2), atol=1e-12)


def _local_model(f, alpha_u, t):
    """Y(t) = 0.3 + 0.2 t + (F + alpha u) t^2 / 2 for constant alpha u (Y'' = F + alpha u)."""
    return 0.3 + 0.2 * t + 0.5 * (f + alpha_u) * t ** 2


@pytest.mark.parametrize('window_s', [0.05, 0.3, 1.0, 3.0])
def test_f_estimate_recovers_constant_f_exactly(window_s):
    ts = 0.01
    est = AlgebraicFEstimator(window_s, ts)
    f = np.array([1.7, -0.4])
    au = np.array([0.5, 2.0])
    t = np.arange(0, window_s + 0.2, ts)
    for tk in t:
        out = est.update(_local_model(f, au, tk), au)
    np.testing.assert_allclose(out, f, atol=1e-8)
    assert est.delay_s == pytest.approx(window_s / 2, abs=ts)


def test_f_estimate_with_varying_input_and_offset():
    ts, win = 0.01, 0.5
    est = AlgebraicFEstimator(win, ts)
    # alpha u linear in time: Y is cubic, still inside the exactness of the weights
    f = np.array([0.8, 0.8])
    t = np.arange(0, 2.0, ts)
    for tk in t:
        au = np.array([0.4 * tk, -0.2 * tk])
        y = 100.0 + f * tk ** 2 / 2 + np.array([0.4, -0.2]) * tk ** 3 / 6
        out = est.update(y, au)
    np.testing.assert_allclose(out, f, atol=1e-7)
    assert abs(np.sum(est.w_y)) < 1e-9  # a position offset does not leak into F


def test_f_estimate_unbiased_under_noise():
    ts, win = 0.01, 1.0
    rng = np.random.default_rng(5)
    est = AlgebraicFEstimator(win, ts)
    f = np.array([0.5, -1.0])
    t = np.arange(0, 40.0, ts)
    vals = []
    for k, tk in enumerate(t):
        y = _local_model(f, np.zeros(2), tk) + rng.normal(0, 0.01, 2)
        out = est.update(y, np.zeros(2))
        if tk > win:
            vals.append(out)
    vals = np.array(vals)
    gain = math.sqrt(np.sum(est.w_y ** 2))
    # independent estimates are one window apart: standard error ~ 0.01 * gain / sqrt(n)
    se = 0.01 * gain / math.sqrt(len(vals) / (win / ts))
    np.testing.assert_allclose(vals.mean(axis=0), f, atol=4 * se)
    np.testing.assert_allclose(vals.std(axis=0), 0.01 * gain, rtol=0.1)


def test_observer_tracks_constant_f_and_predicts_with_inputs():
    obs = AxisObserver(meas_std=0.001, q_f=10.0)
    hist = InputHistory()
    hist.push(0.0, np.array([0.3, -0.1]))
    f = np.array([0.5, 0.2])
    for k in range(400):
        t = k * 0.01
        obs.update(t, 0.5 * (f + np.array([0.3, -0.1])) * t ** 2, hist)
    np.testing.assert_allclose(obs.z[2], f, atol=2e-3)
    # prediction: a step of the input at t = 4.05 is taken into account
    hist.push(4.05, np.array([1.3, 0.9]))
    z = obs.predict(4.1, hist)
    acc1, acc2 = f + [0.3, -0.1], f + [1.3, 0.9]
    p0, v0 = obs.z[0], obs.z[1]
    p1 = p0 + v0 * 0.06 + 0.5 * acc1 * 0.06 ** 2
    v1 = v0 + acc1 * 0.06
    np.testing.assert_allclose(z[0], p1 + v1 * 0.05 + 0.5 * acc2 * 0.05 ** 2, atol=1e-12)


def test_observer_rejects_outlier_and_restarts_after_a_real_jump():
    obs = AxisObserver(meas_std=0.01, max_rejects=5)
    hist = InputHistory()
    for k in range(50):
        obs.update(k * 0.01, np.zeros(2), hist)
    z = obs.z.copy()
    assert not obs.update(0.5, np.array([50.0, 0.0]), hist)
    np.testing.assert_array_equal(obs.z, z)
    for k in range(6):
        obs.update(0.51 + 0.01 * k, np.array([3.0, 3.0]), hist)
    np.testing.assert_allclose(obs.z[0], [3.0, 3.0])


def test_input_history_lookup_works_at_epoch_times():
    """At t ~ 1.8e9 s, t + 1e-12 == t: lookups must not depend on tiny offsets."""
    hist = InputHistory()
    t0 = 1.8e9
    hist.push(t0, np.array([1.0, 2.0]))
    hist.push(t0 + 0.01, np.array([-3.0, 4.0]))
    np.testing.assert_array_equal(hist.value_at(t0 + 0.005), [1.0, 2.0])
    np.testing.assert_array_equal(hist.value_at(t0 + 0.01), [-3.0, 4.0])
    np.testing.assert_array_equal(hist.value_at(t0 - 1.0), [0.0, 0.0])
    pieces = list(hist.segments(t0 + 0.005, t0 + 0.02))
    assert [list(b) for _h, b in pieces] == [[1.0, 2.0], [-3.0, 4.0]]
    assert sum(h for h, _b in pieces) == pytest.approx(0.015, abs=1e-6)
