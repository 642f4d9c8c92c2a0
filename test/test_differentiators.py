"""Tests of the algebraic Jacobi differentiators (ipid_controller.core.differentiators)."""
from __future__ import annotations

from functools import cached_property
import inspect
import math
import warnings

from hypothesis import given, settings
from hypothesis import strategies as st
from ipid_controller.core import differentiators as dm
from ipid_controller.core.differentiators import (
    AlgebraicDifferentiator,
    design_summary,
    design_weights,
    DifferentiatorBank,
    DifferentiatorError,
    JacobiDesign,
    StampedResampler,
)
import numpy as np
import pytest

TS = 0.01

# (order, window_s, alpha, beta, n_trunc): orders 0..2, N = 0..2, symmetric and skewed kernels,
# and Jacobi parameters between n - 1 and n where the derivative kernel is unbounded at an end.
DESIGNS = [
    (0, 0.2, 1.0, 1.0, 0),
    (0, 0.5, 0.5, 2.0, 1),
    (0, 0.3, 2.0, 2.0, 2),
    (1, 0.1, 1.0, 1.0, 0),
    (1, 0.5, 1.0, 1.0, 1),
    (1, 1.0, 2.0, 3.0, 0),
    (1, 0.4, 0.5, 0.7, 2),
    (2, 0.5, 2.0, 2.0, 0),
    (2, 1.0, 2.0, 2.0, 1),
    (2, 3.0, 2.0, 2.0, 0),
    (2, 0.5, 1.3, 1.7, 0),
    (2, 1.0, 2.5, 1.5, 1),
]


def _design_id(design: tuple) -> str:
    order, window_s, alpha, beta, n_trunc = design
    return f'n{order}-T{window_s}-a{alpha}-b{beta}-N{n_trunc}'


def _poly_derivative(coeffs: np.ndarray, order: int) -> np.ndarray:
    """Coefficients (increasing powers) of the order-th derivative."""
    return np.polynomial.polynomial.polyder(coeffs, order) if order else coeffs


def _stream(diff: AlgebraicDifferentiator | DifferentiatorBank, samples) -> np.ndarray:
    return np.array([diff.update(x) for x in samples])


# ---- exactness and delay ----------------------------------------------------------------------

@pytest.mark.parametrize('design', DESIGNS, ids=_design_id)
def test_polynomial_of_exactness_degree_is_differentiated_at_t_minus_delay(design):
    order, window_s, alpha, beta, n_trunc = design
    diff = AlgebraicDifferentiator(order, window_s, TS, alpha, beta, n_trunc)
    degree = order + n_trunc + 1
    assert diff.design.exactness_degree == degree
    rng = np.random.default_rng(1234)
    # p(t) = sum c_k (t / T)^k, so every term matters over one window.
    coeffs = rng.normal(size=degree + 1) / window_s ** np.arange(degree + 1)
    times = np.arange(2 * diff.n_samples) * TS + 0.37
    samples = np.polynomial.polynomial.polyval(times, coeffs)
    estimates = _stream(diff, samples)
    assert diff.ready
    dcoeffs = _poly_derivative(coeffs, order)
    late = slice(diff.n_samples - 1, None)  # window filled with real samples
    expected = np.polynomial.polynomial.polyval(times[late] - diff.delay_s, dcoeffs)
    scale = np.sum(np.abs(coeffs) * window_s ** np.arange(degree + 1)) / window_s ** order
    np.testing.assert_allclose(estimates[late], expected, rtol=0, atol=1e-8 * scale)
    # The same input one sample later in time would differ by ~ p^(n+1) ts: the delay matters.
    shifted = np.polynomial.polynomial.polyval(times[late] - diff.delay_s - TS, dcoeffs)
    assert np.max(np.abs(shifted - expected)) > 1e-5 * scale


@pytest.mark.parametrize('design', DESIGNS, ids=_design_id)
def test_discrete_moments_equal_the_continuous_kernel_moments(design):
    """sum_j w_j t_j^k / k! equals int g^(n)(tau) (-tau)^k / k! dtau for k <= n + N + 1."""
    order, window_s, alpha, beta, n_trunc = design
    d = JacobiDesign(order, window_s, TS, alpha, beta, n_trunc)
    t_j = -np.arange(d.n_samples) * TS
    # Continuous moments by integration by parts: int g(tau) (-tau)^(k-n) / (k-n)! of the base
    # kernel, on a fine Gauss-Legendre grid over the window (the base kernel is bounded).
    x, lam = np.polynomial.legendre.leggauss(200)
    tau = 0.5 * window_s * (x + 1.0)
    lam = 0.5 * window_s * lam
    g = d.kernel(tau, derivative=0)
    for k in range(d.exactness_degree + 1):
        discrete = np.dot(d.weights, t_j ** k) / math.factorial(k)
        if k < order:
            continuous = 0.0
        else:
            continuous = np.dot(lam, g * (-tau) ** (k - order)) / math.factorial(k - order)
        scale = d.delay_s ** max(k - order, 0) + window_s ** max(k - order, 0)
        assert discrete == pytest.approx(continuous, abs=1e-6 * scale)


@pytest.mark.parametrize('design', DESIGNS, ids=_design_id)
def test_derivative_taps_sum_to_zero_and_filter_taps_to_one(design):
    order, window_s, alpha, beta, n_trunc = design
    w = design_weights(order, window_s, TS, alpha, beta, n_trunc)
    assert not w.flags.writeable
    if order == 0:
        assert abs(np.sum(w) - 1.0) < 1e-12
    else:
        assert abs(np.sum(w)) < 1e-12
        # A large constant position offset does not leak into the derivative estimate.
        diff = AlgebraicDifferentiator(order, window_s, TS, alpha, beta, n_trunc)
        est = _stream(diff, np.full(diff.n_samples + 5, 4.0e5))
        assert np.all(est == 0.0)
        est = _stream(diff, 4.0e5 + 1e-3 * np.arange(diff.n_samples))
        assert abs(est[-1] - (0.1 if order == 1 else 0.0)) < 1e-8


@pytest.mark.parametrize('alpha, beta', [(1.0, 1.0), (2.0, 2.0), (0.5, 3.0), (3.0, 0.5)])
@pytest.mark.parametrize('window_s', [0.1, 1.0, 3.0])
def test_delay_of_minimal_estimator_is_the_kernel_mean(alpha, beta, window_s):
    # Closed form for N = 0: the mean of the Beta(alpha + 1, beta + 1) kernel.
    d = JacobiDesign(1, window_s, TS, alpha, beta, 0)
    assert d.delay_s == pytest.approx((alpha + 1.0) / (alpha + beta + 2.0) * window_s, rel=1e-14)


def test_delay_with_truncation_order_one_uses_the_jacobi_zero():
    # P_2^(1,1) is proportional to 5 x^2 - 1, so vartheta = 1 / sqrt(5).
    d = JacobiDesign(1, 1.0, TS, 1.0, 1.0, 1)
    assert d.vartheta == pytest.approx(1.0 / math.sqrt(5.0), rel=1e-13)
    assert d.delay_s == pytest.approx(0.5 * (1.0 - 1.0 / math.sqrt(5.0)), rel=1e-13)
    assert d.delay_s < JacobiDesign(1, 1.0, TS, 1.0, 1.0, 0).delay_s


# ---- noise gain -------------------------------------------------------------------------------

@pytest.mark.parametrize('design', [(0, 0.5, 1.0, 1.0, 0), (1, 0.5, 1.0, 1.0, 0),
                                    (1, 0.5, 2.0, 2.0, 1), (2, 1.0, 2.0, 2.0, 0)],
                         ids=_design_id)
def test_noise_gain_matches_measured_output_std(design):
    order, window_s, alpha, beta, n_trunc = design
    d = JacobiDesign(order, window_s, TS, alpha, beta, n_trunc)
    rng = np.random.default_rng(20240607)
    sigma = 0.05
    noise = sigma * rng.standard_normal(400_000)
    out = np.convolve(noise, d.weights, mode='valid')
    # ~4000 independent windows: the std estimate is good to ~1 %.
    assert np.std(out) == pytest.approx(sigma * d.noise_gain, rel=0.03)
    assert d.noise_gain == pytest.approx(float(np.sqrt(np.sum(d.weights ** 2))), rel=1e-12)


def test_noise_gain_of_paper_kernel_matches_closed_form():
    # Eq. (19): g''(tau) = 60 / T^3 (6 u^2 - 6 u + 1), u = tau / T, so
    # ts * int_0^T g''^2 dtau = 720 ts / T^5 (the square of P_2 on [0, 1] integrates to 1/5).
    for window_s in (1.0, 3.0):
        d = JacobiDesign(2, window_s, TS, 2.0, 2.0, 0)
        closed = math.sqrt(720.0 * TS / window_s ** 5)
        assert d.continuous_noise_gain == pytest.approx(closed, rel=1e-12)
        assert d.noise_gain == pytest.approx(closed, rel=0.02)


@pytest.mark.parametrize('design', [(0, 0.5, 1.0, 1.0, 0), (1, 0.5, 1.0, 1.0, 0),
                                    (1, 1.0, 2.0, 3.0, 1), (2, 1.0, 2.0, 2.0, 1),
                                    (2, 0.5, 3.0, 2.5, 0)], ids=_design_id)
def test_noise_gain_approaches_continuous_value_on_fine_grid(design):
    order, window_s, alpha, beta, n_trunc = design
    d = JacobiDesign(order, window_s, 0.001, alpha, beta, n_trunc)
    # Independent check of continuous_noise_gain: trapezoid on a very fine grid.
    tau = np.linspace(0.0, window_s, 200_001)
    g2 = d.kernel(tau) ** 2
    integral = np.sum(0.5 * (g2[1:] + g2[:-1])) * (tau[1] - tau[0])
    assert d.continuous_noise_gain == pytest.approx(math.sqrt(0.001 * integral), rel=1e-4)
    assert d.noise_gain == pytest.approx(d.continuous_noise_gain, rel=0.02)


def test_continuous_noise_gain_is_infinite_when_kernel_square_diverges():
    assert math.isinf(JacobiDesign(2, 0.5, TS, 1.3, 2.0, 0).continuous_noise_gain)


# ---- the paper's eq. (19) and AlgDiff -----------------------------------------------------------

def test_second_derivative_weights_are_the_paper_kernel():
    window_s = 3.0
    d = JacobiDesign(2, window_s, TS, 2.0, 2.0, 0)
    u = np.arange(d.n_samples) * TS / window_s
    expected = TS * 60.0 / window_s ** 3 * (6.0 * u ** 2 - 6.0 * u + 1.0)
    expected[[0, -1]] *= 0.5  # the end samples carry half a period
    scale = np.max(np.abs(expected))
    np.testing.assert_allclose(d.weights[1:-1], expected[1:-1], rtol=0, atol=1e-4 * scale)
    np.testing.assert_allclose(d.weights[[0, -1]], expected[[0, -1]], rtol=0, atol=1e-2 * scale)


def _algdiff(design: JacobiDesign):
    algdiff = pytest.importorskip('AlgDiff')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        return algdiff.AlgebraicDifferentiator(
            ts=design.ts, alpha=design.alpha, beta=design.beta, N=design.n_trunc,
            T=design.window_s, display=False, corr=False)


ALGDIFF_DESIGNS = [
    (0, 0.5, 1.0, 1.0, 0),
    (0, 0.2, 0.5, 2.0, 2),
    (1, 0.5, 1.0, 1.0, 0),
    (1, 1.0, 2.0, 3.0, 1),
    (1, 0.2, 0.5, 0.7, 0),
    (2, 0.5, 2.0, 2.0, 0),
    (2, 1.0, 2.5, 1.5, 1),
    (2, 0.5, 1.3, 1.7, 0),
]


@pytest.mark.parametrize('design', ALGDIFF_DESIGNS, ids=_design_id)
def test_quadrature_weights_equal_algdiff_analytic_trapezoidal(design):
    """
    Our product integration is AlgDiff's 'analytic trapezoidal' scheme.

    AlgDiff's own ``discretize(der, 'analytic trapezoidal')`` fails under numpy 2 for der >= 1
    (it stores 1-element arrays into array slots), so the scheme is rebuilt here from AlgDiff's
    kernel primitives: ``w_j = (G(tau_{j+1}) - 2 G(tau_j) + G(tau_{j-1})) / ts`` with ``G`` the
    base kernel (der 2), its integral (der 1, incomplete beta) or double integral (der 0).
    This checks the kernel, its normalisation and our cell integrals at once.
    """
    order, window_s, alpha, beta, n_trunc = design
    d = JacobiDesign(order, window_s, TS, alpha, beta, n_trunc)
    ad = _algdiff(d)
    n_int = d.n_intervals
    tau = np.clip(np.arange(-1, n_int + 2) * TS, 0.0, window_s)
    if order == 2:
        prim = np.asarray(ad.evalKernel(tau.copy()), dtype=float)
        prim[[0, -1]] = 0.0
    elif order == 1:
        prim = np.array([float(ad.get_integralKernel(t, nested=1)) for t in tau])
        prim[0], prim[-1] = 0.0, 1.0
    else:
        prim = np.array([float(ad.get_integralKernel(t, nested=2)) for t in tau])
        prim[0] = 0.0
        prim[-1] = prim[-2] + TS * float(ad.get_integralKernel(window_s, nested=1))
    expected = (prim[:-2] - 2.0 * prim[1:-1] + prim[2:]) / TS
    scale = np.max(np.abs(expected))
    np.testing.assert_allclose(d.quadrature_weights, expected, rtol=0, atol=1e-10 * scale)
    if order == 0:
        direct = ad.discretize(0, method='analytic trapezoidal')[0]['analytic trapezoidal']
        np.testing.assert_allclose(d.quadrature_weights, direct, rtol=0, atol=1e-10 * scale)
    # The moment correction is small: it fixes O((ts / T)^2) quadrature errors only.
    np.testing.assert_allclose(d.weights, d.quadrature_weights, rtol=0, atol=2e-2 * scale)


@pytest.mark.parametrize('design', [(0, 0.5, 2.0, 3.0, 0), (1, 1.0, 2.0, 3.0, 1),
                                    (1, 0.5, 3.0, 2.0, 0), (2, 1.0, 3.0, 4.0, 0),
                                    (2, 1.0, 3.0, 3.5, 1)], ids=_design_id)
def test_weights_are_algdiff_kernel_samples_times_ts(design):
    """
    Final weights against ``ts * g^(n)(j ts)`` from AlgDiff's ``evalKernelDer``.

    Our taps sit on the sample grid (no half-sample shift, unlike AlgDiff's 'mid-point'), so the
    trapezoidal reading of the continuous kernel (ends halved) is the right reference. Designs
    with ``alpha, beta >= n + 1`` keep ``g^(n)`` bounded and smooth so the interior taps agree to
    O((ts / T)^2); 1 % of the peak tap still flags a wrong kernel (alpha and beta swapped, a
    wrong normalisation or a wrong Jacobi term; the swap is checked to exceed 5 %).
    """
    order, window_s, alpha, beta, n_trunc = design
    d = JacobiDesign(order, window_s, TS, alpha, beta, n_trunc)
    ad = _algdiff(d)
    tau = np.arange(d.n_samples) * TS
    expected = TS * np.asarray(ad.evalKernelDer(tau.copy(), order), dtype=float)
    expected[[0, -1]] *= 0.5
    scale = np.max(np.abs(expected))
    np.testing.assert_allclose(d.weights[1:-1], expected[1:-1], rtol=0, atol=1e-2 * scale)
    # The two end taps integrate g^(n) against half a hat function, ~ ts g^(n)(ts) / 6 where
    # the trapezoidal reading has ts g^(n)(0) / 2: they agree only to ~ ts / T.
    np.testing.assert_allclose(d.weights[[0, -1]], expected[[0, -1]], rtol=0, atol=0.1 * scale)
    if alpha != beta:
        swapped = JacobiDesign(order, window_s, TS, beta, alpha, n_trunc)
        assert np.max(np.abs(swapped.weights - expected)) > 5e-2 * scale
    np.testing.assert_allclose(d.kernel(tau[1:-1]), expected[1:-1] / TS, rtol=1e-10,
                               atol=1e-12 * scale / TS)


@pytest.mark.parametrize('design', ALGDIFF_DESIGNS, ids=_design_id)
def test_delay_equals_algdiff_get_delay(design):
    order, window_s, alpha, beta, n_trunc = design
    d = JacobiDesign(order, window_s, TS, alpha, beta, n_trunc)
    assert d.delay_s == pytest.approx(_algdiff(d).get_delay(), rel=1e-12)


# ---- validation -------------------------------------------------------------------------------

@pytest.mark.parametrize('kwargs, match', [
    ({'order': 3}, 'order'),
    ({'order': True}, 'order'),
    ({'order': 1.0}, 'order'),
    ({'ts': 0.0}, 'ts'),
    ({'ts': math.nan}, 'ts'),
    ({'window_s': -1.0}, 'window_s'),
    ({'window_s': 0.255}, 'window_s'),
    ({'window_s': 0.03, 'order': 2}, 'window_s = 0.03'),
    ({'alpha': 1.0, 'order': 2}, 'alpha'),
    ({'beta': 0.0, 'order': 1}, 'beta'),
    ({'alpha': -1.0, 'order': 0}, 'alpha'),
    ({'beta': math.inf}, 'beta'),
    ({'n_trunc': -1}, 'n_trunc'),
    ({'n_trunc': 0.5}, 'n_trunc'),
])
def test_bad_design_parameters_raise_value_error_naming_them(kwargs, match):
    params = {'order': 1, 'window_s': 0.5, 'ts': TS, 'alpha': 2.0, 'beta': 2.0, 'n_trunc': 0}
    params.update(kwargs)
    with pytest.raises(ValueError, match=match):
        AlgebraicDifferentiator(**params)
    with pytest.raises(DifferentiatorError, match=match):
        JacobiDesign(**params)


def test_bank_rejects_bad_per_order_parameters_and_sample_shape():
    with pytest.raises(DifferentiatorError, match='alpha'):
        DifferentiatorBank(0.5, TS, alpha=(2.0, 2.0))
    with pytest.raises(DifferentiatorError, match='beta'):
        DifferentiatorBank(0.5, TS, beta=(2.0, 2.0, 1.0))
    bank = DifferentiatorBank(0.5, TS, n_channels=2)
    with pytest.raises(DifferentiatorError, match='shape'):
        bank.update([1.0, 2.0, 3.0])


def test_describe_and_design_summary():
    summary = design_summary(2, 3.0, TS)
    assert set(summary) == {'order', 'window_s', 'ts', 'alpha', 'beta', 'n_trunc', 'delay_s',
                            'noise_gain', 'n_samples'}
    assert (summary['order'], summary['window_s'], summary['ts'], summary['alpha'],
            summary['beta'], summary['n_trunc']) == (2, 3.0, TS, 2.0, 2.0, 0)
    # the streaming differentiator describes the design it runs: other parameters, other
    # figures, each matching its own weights (white-noise gain = ||w||_2)
    other = AlgebraicDifferentiator(1, 0.5, TS, alpha=1.0, beta=1.0, n_trunc=1).describe()
    assert (other['order'], other['window_s'], other['alpha'], other['n_trunc']) == \
        (1, 0.5, 1.0, 1)
    for d in (summary, other):
        w = design_weights(d['order'], d['window_s'], TS, d['alpha'], d['beta'], d['n_trunc'])
        assert d['n_samples'] == len(w)
        assert d['noise_gain'] == pytest.approx(float(np.sqrt(np.dot(w, w))), rel=1e-12)
    assert summary['n_samples'] == 301
    assert summary['delay_s'] == pytest.approx(1.5)
    assert summary['noise_gain'] == pytest.approx(math.sqrt(720.0 * TS / 3.0 ** 5), rel=0.02)


# ---- streaming --------------------------------------------------------------------------------

def _reference_filter(weights: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Direct convolution with the window padded by the first sample."""
    padded = np.concatenate((np.full(len(weights) - 1, samples[0]), samples))
    return np.convolve(padded, weights, mode='valid')


@pytest.mark.parametrize('order', [0, 1, 2])
def test_update_equals_direct_convolution(order):
    diff = AlgebraicDifferentiator(order, 0.3, TS, 2.0, 3.0, 1)
    rng = np.random.default_rng(7)
    samples = 3.0 + np.cumsum(rng.normal(size=200)) * 0.1
    est = _stream(diff, samples)
    atol = 1e-13 * np.sum(np.abs(diff.weights)) * np.max(np.abs(samples))
    np.testing.assert_allclose(est, _reference_filter(diff.weights, samples), rtol=0, atol=atol)
    if order >= 1:
        assert est[0] == 0.0
    else:
        assert est[0] == samples[0]


def test_ready_and_reset():
    diff = AlgebraicDifferentiator(1, 0.1, TS)
    assert math.isnan(diff.update(math.nan))
    rng = np.random.default_rng(3)
    samples = rng.normal(size=40)
    first = []
    for i, x in enumerate(samples):
        first.append(diff.update(x))
        assert diff.ready == (i + 1 >= diff.n_samples)
    diff.reset()
    assert not diff.ready
    np.testing.assert_array_equal(_stream(diff, samples), first)


def test_non_finite_samples_are_ignored():
    diff = AlgebraicDifferentiator(2, 0.2, TS)
    clean = AlgebraicDifferentiator(2, 0.2, TS)
    rng = np.random.default_rng(11)
    samples = rng.normal(size=60)
    dirty = list(samples)
    for pos, bad in ((5, math.nan), (17, math.inf), (30, -math.inf)):
        dirty.insert(pos, bad)
    out_clean = iter(_stream(clean, samples))
    previous = math.nan
    for x in dirty:
        est = diff.update(x)
        if math.isfinite(x):
            assert est == next(out_clean)
        else:
            assert est == previous
        previous = est


@pytest.mark.filterwarnings('ignore:overflow encountered')  # |x| ~ 1e308 overflows the sum
@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.floats(min_value=-1e6, max_value=1e6),
                          st.floats(allow_nan=True, allow_infinity=True)), max_size=40))
def test_property_rejected_samples_leave_state_untouched(samples):
    kwargs = {'alpha': (1.0, 1.0, 2.0), 'beta': (1.0, 1.0, 2.0)}
    diff = DifferentiatorBank(0.1, TS, **kwargs)
    clean = DifferentiatorBank(0.1, TS, **kwargs)
    finite = [x for x in samples if math.isfinite(x)]
    expected = iter([clean.update(x) for x in finite])
    previous = np.full(3, math.nan)
    for x in samples:
        got = diff.update(x)
        np.testing.assert_array_equal(got, next(expected) if math.isfinite(x) else previous)
        if finite and all(abs(v) <= 1e6 for v in finite):
            assert np.all(np.isfinite(got)) or not math.isfinite(x) and np.all(np.isnan(got))
        previous = got


def test_bank_rows_equal_single_differentiators_and_channels_are_independent():
    kwargs = {'alpha': (1.0, 1.5, 2.5), 'beta': (1.0, 2.0, 2.5), 'n_trunc': (0, 1, 0)}
    bank = DifferentiatorBank(0.5, TS, **kwargs)
    bank2 = DifferentiatorBank(0.5, TS, n_channels=2, **kwargs)
    singles = [AlgebraicDifferentiator(o, 0.5, TS, a, b, n) for o, a, b, n in
               zip((0, 1, 2), kwargs['alpha'], kwargs['beta'], kwargs['n_trunc'])]
    np.testing.assert_array_equal(bank.delays_s, [s.delay_s for s in singles])
    np.testing.assert_array_equal(bank.noise_gains, [s.noise_gain for s in singles])
    assert bank.weights.shape == (3, bank.n_samples)
    rng = np.random.default_rng(5)
    xy = np.column_stack((np.sin(np.arange(120) * 0.05), 10.0 + rng.normal(size=120)))
    for x, y in xy:
        est = bank.update(x)
        est2 = bank2.update([x, y])
        assert est.shape == (3,) and est2.shape == (3, 2)
        ref = [s.update(x) for s in singles]
        np.testing.assert_allclose(est, ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(est2[:, 0], est, rtol=1e-12, atol=1e-12)
    ref_y = _reference_filter(bank.weights[1], xy[:, 1])[-1]
    assert est2[1, 1] == pytest.approx(ref_y, abs=1e-10)


def test_bank_rejects_vector_sample_with_one_bad_component():
    bank = DifferentiatorBank(0.1, TS, alpha=1.5, beta=1.5, n_channels=2)
    a = bank.update([1.0, 2.0])
    b = bank.update([math.nan, 3.0])
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(bank.update([1.0, 2.0]), a)


# ---- time stamps ------------------------------------------------------------------------------

def test_resampler_fills_gaps_snaps_jitter_and_ignores_stale_stamps():
    rs = StampedResampler(TS)
    np.testing.assert_array_equal(rs.update(0.0, 0.0), [0.0])
    np.testing.assert_allclose(rs.update(0.03, 3.0), [1.0, 2.0, 3.0], rtol=1e-15)
    assert rs.grid_time == pytest.approx(0.03)
    assert rs.update(0.03, 5.0).shape == (0,)      # duplicate
    assert rs.update(0.02, 5.0).shape == (0,)      # out of order
    assert rs.update(0.0349, 5.0).shape == (0,)    # snaps to the filled point 0.03
    np.testing.assert_array_equal(rs.update(0.0449, 4.0), [4.0])   # late jitter -> 0.04
    np.testing.assert_array_equal(rs.update(0.0461, 5.0), [5.0])   # early jitter -> 0.05
    assert rs.grid_time == pytest.approx(0.05)
    assert rs.update(math.nan, 1.0).shape == (0,)
    assert rs.update(0.07, math.inf).shape == (0,)
    np.testing.assert_allclose(rs.update(0.07, 7.0), [6.0, 7.0], rtol=1e-15)
    vec = StampedResampler(TS)
    vec.update(1.0, [0.0, 10.0])
    np.testing.assert_allclose(vec.update(1.02, [2.0, 8.0]), [[1.0, 9.0], [2.0, 8.0]])


def test_resampler_limits_fill_to_the_newest_points():
    rs = StampedResampler(TS, max_fill=3)
    rs.update(0.0, 0.0)
    np.testing.assert_allclose(rs.update(1.0, 100.0), [98.0, 99.0, 100.0], rtol=1e-14)
    assert rs.grid_time == pytest.approx(1.0)


def test_update_stamped_with_gaps_equals_uniform_stream_on_a_ramp():
    # Linear interpolation is exact on a ramp, so dropped samples must not change anything.
    bank = DifferentiatorBank(0.2, TS, n_channels=2)
    uniform = DifferentiatorBank(0.2, TS, n_channels=2)
    times = np.arange(100) * TS + 12.0
    xy = np.column_stack((1.5 * times - 3.0, -0.5 * times + 1.0))
    rng = np.random.default_rng(9)
    keep = rng.random(100) > 0.3
    keep[[0, -1]] = True
    for t, x, y, k in zip(times, xy[:, 0], xy[:, 1], keep):
        ref = uniform.update([x, y])
        if k:
            est = bank.update_stamped(t, [x, y])
            np.testing.assert_allclose(est, ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(est[1], [1.5, -0.5], rtol=1e-9)
    assert bank.grid_time == pytest.approx(times[-1])


def test_update_stamped_absorbs_jitter_and_duplicates():
    diff = AlgebraicDifferentiator(1, 0.2, TS, 1.0, 1.0)
    ref = AlgebraicDifferentiator(1, 0.2, TS, 1.0, 1.0)
    rng = np.random.default_rng(21)
    times = np.arange(80) * TS
    values = np.sin(times)
    # The grid is anchored at the first stamp: jitter relative to it stays below ts / 2.
    jitter = rng.uniform(-0.24, 0.24, size=80) * TS
    for i, (t, x) in enumerate(zip(times + jitter, values)):
        expected = ref.update(x)
        assert diff.update_stamped(t, x) == expected
        if i % 7 == 3:  # a duplicated message changes nothing
            assert diff.update_stamped(t, x + 1.0) == expected
    assert diff.grid_time == pytest.approx(times[-1] + jitter[0])


# ---- documentation ----------------------------------------------------------------------------

def test_every_public_name_is_documented():
    assert dm.__doc__ and 'Discretization' in dm.__doc__
    for name, obj in vars(dm).items():
        if name.startswith('_') or not (inspect.isfunction(obj) or inspect.isclass(obj)):
            continue
        if getattr(obj, '__module__', None) != dm.__name__:
            continue
        assert inspect.getdoc(obj), name
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith('_'):
                    continue
                if isinstance(member, property):
                    member = member.fget
                elif isinstance(member, cached_property):
                    member = member.func
                if callable(member):
                    assert inspect.getdoc(member), f'{name}.{attr}'
