"""
Algebraic (Mboup-Join-Fliess) differentiators with Jacobi kernels, for streaming use.

Section III-C of the paper estimates derivatives of the measured output with the algebraic
method of Fliess et al., and eq. (19) of III-D is such an estimator of the second derivative.
This module designs these estimators the way the AlgDiff toolbox (Othmane, Kiltz, Rudolph) does
and runs them sample by sample. It imports numpy only.

Continuous kernel
-----------------
With ``tau`` the time into the past (``tau = 0`` is the newest sample), the window length ``T``,
``theta(tau) = 1 - 2 tau / T`` and the Jacobi polynomials ``P_i^(alpha, beta)`` with norms
``h_i``, the estimate of the ``n``-th derivative is ``int_0^T g^(n)(tau) x(t - tau) dtau`` with ::

    g(tau) = 2 / T * sum_{i=0}^{N} P_i(vartheta) / h_i * w(theta(tau)) * P_i(theta(tau)),
    w(theta) = (1 - theta)^alpha * (1 + theta)^beta.

``alpha`` shapes the kernel at the newest end of the window, ``beta`` at the oldest end; both
must exceed ``n - 1`` (so that ``n - 1`` integrations by parts have no boundary terms) and the
stop-band slope is ``20 * (min(alpha, beta) + 1)`` dB per decade. ``N`` (``n_trunc``) is the
truncation order of the Jacobi series. For ``N = 0`` the estimator is exact on polynomials of
degree ``n`` and, on polynomials of degree ``n + 1``, returns the true derivative at
``t - delay_s`` with ``delay_s = (alpha + 1) / (alpha + beta + 2) * T``. For ``N >= 1``,
``vartheta`` is the largest zero of ``P_{N+1}^(alpha, beta)`` (AlgDiff's default, the smallest
delay among the choices that keep one more degree of exactness): the estimate equals the true
derivative at ``t - delay_s`` with ``delay_s = (1 - vartheta) / 2 * T`` for every polynomial of
degree ``n + N + 1``, a shorter delay than with ``N = 0``, bought with a larger noise gain. In both
cases the estimator, restricted to polynomials of degree ``<= n + N + 1`` (its exactness
degree), is the functional ``x -> x^(n)(t - delay_s)``. The paper's eq. (19) is the case
``n = 2``, ``alpha = beta = 2``, ``N = 0``: ``g''(tau) = 60 / T^3 (6 u^2 - 6 u + 1)`` with
``u = tau / T``.

Discretization
--------------
The window holds ``n_samples = T / ts + 1`` samples ``x_j = x(t - j ts)``, ``j = 0`` the newest,
and the estimate is ``sum_j weights[j] * x_j``. The weights are computed in two steps.

1. Product integration (AlgDiff's ``'analytic trapezoidal'`` scheme): the signal is replaced by
   its piecewise linear interpolant through the samples, and the continuous kernel is applied to
   that interpolant exactly, ``weights[j] = int g^(n)(tau) phi_j(tau) dtau`` with the hat
   functions ``phi_j``. Integrating by parts moves the derivatives onto ``phi_j``: for ``n = 2``
   the weights are the second differences of ``g`` at the grid divided by ``ts``, for ``n = 1``
   differences of the cell integrals of ``g``, for ``n = 0`` hat-weighted cell integrals. The cell
   integrals use Gauss-Legendre rules on interior cells and Gauss-Jacobi rules (which absorb the
   ``tau^alpha`` and ``(T - tau)^beta`` end singularities) on the two end cells, so they are exact
   to rounding. Unlike point (mid-point or trapezoidal) sampling of ``g^(n)``, this never
   evaluates the kernel where it is unbounded (``n - 1 < alpha < n``), sits on the sample grid
   (the delay is the continuous one, no half-sample shift), and is exact on linear signals: the
   taps of a derivative filter sum to zero and those of the order-0 filter to one.
2. Moment correction: the interpolant is not exact on quadratics, so the weights miss the
   continuous moments by ``O((ts / T)^2)``. A minimum-norm (least-squares) correction then makes
   the discrete estimator reproduce the continuous one exactly on every polynomial of degree
   ``<= n + N + 1``: ``sum_j weights[j] * p(-j ts) = p^(n)(-delay_s)`` for ``p`` in a basis of
   that space. The Legendre polynomials of ``theta`` are used as the basis because their
   constraint matrix is well conditioned; in monomials this is
   ``sum_j weights[j] * t_j^k / k! = [k >= n] (-delay_s)^(k - n) / (k - n)!`` with
   ``t_j = -j ts`` for ``k = 0 .. n + N + 1``. Hence a constant offset never leaks into a
   derivative estimate, the order-0 weights sum to one, and the exactness and delay of the
   continuous design hold for the discrete filter to rounding.

Streaming
---------
:class:`AlgebraicDifferentiator` (one order) and :class:`DifferentiatorBank` (orders 0, 1 and 2
from one shared ring buffer, scalar or vector samples) run the filter with fixed cost per sample:
a doubled ring buffer gives a contiguous window view and the estimate is one dot product.

- Start-up: the first accepted sample fills the whole window (padding), so a controller can start
  at once: derivative estimates start at exactly 0 and the order-0 estimate at the first sample.
  ``ready`` tells when the window holds only real samples. Samples are stored relative to the
  first one, which keeps the padding exact and the dot product accurate for large offsets.
- Non-finite samples (nan, inf; for vector samples any non-finite component) are rejected: the
  state is left untouched and the previous estimate is returned (nan before the first sample).
- Time stamps: ``update_stamped(t, sample)`` keeps the uniform grid of period ``ts`` with a
  :class:`StampedResampler`: the grid is anchored at the first stamp, a stamp is snapped to the
  nearest grid point (so jitter below ``ts / 2`` does not matter), a gap of ``k`` periods is
  filled by linear interpolation between the last and the new sample, and a stamp that is not
  later than the last accepted one, or that snaps to an already filled grid point, is ignored.
  Mix ``update`` and ``update_stamped`` on one object only across a ``reset()``.

"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
import math
import numbers
from typing import Sequence, Union

import numpy as np

from .errors import ConfigError

DEFAULT_ALPHA = 2.0
DEFAULT_BETA = 2.0
DEFAULT_N_TRUNC = 0
SUPPORTED_ORDERS = (0, 1, 2)

_N_GAUSS = 24
_WINDOW_MULTIPLE_RTOL = 1e-6

PerOrder = Union[float, Sequence[float]]


class DifferentiatorError(ConfigError):
    """
    A differentiator design parameter or a sample has a bad value.

    The message names the offending parameter and its value.
    """


# --------------------------------------------------------------------------------------------
# Jacobi polynomials and Gauss rules (numpy only)
# --------------------------------------------------------------------------------------------

def _binom(z: float, k: int) -> float:
    """Return the generalised binomial coefficient ``z choose k`` for real ``z``."""
    out = 1.0
    for i in range(k):
        out *= (z - i) / (i + 1)
    return out


def jacobi_polynomial(degree: int, a: float, b: float, x: np.ndarray | float) -> np.ndarray:
    """
    Evaluate the Jacobi polynomial ``P_degree^(a, b)`` at ``x``.

    Parameters
    ----------
    degree : int
        Polynomial degree, ``>= 0``.
    a, b : float
        Jacobi parameters (any real values; the explicit sum has no singular cases).
    x : array_like
        Evaluation points.

    Returns
    -------
    numpy.ndarray
        ``P_degree^(a, b)(x)`` with the shape of ``x``.

    """
    x = np.asarray(x, dtype=float)
    xm = 0.5 * (x - 1.0)
    xp = 0.5 * (x + 1.0)
    out = np.zeros_like(x)
    for s in range(degree + 1):
        out = out + _binom(degree + a, degree - s) * _binom(degree + b, s) * xm**s * xp**(
            degree - s)
    return out


def _log_jacobi_norm(i: int, a: float, b: float) -> float:
    """Return ``log h_i``, ``h_i = int_{-1}^{1} (1-x)^a (1+x)^b P_i^(a,b)(x)^2 dx``."""
    if i == 0:
        return ((a + b + 1.0) * math.log(2.0) + math.lgamma(a + 1.0) + math.lgamma(b + 1.0)
                - math.lgamma(a + b + 2.0))
    return ((a + b + 1.0) * math.log(2.0) + math.lgamma(i + a + 1.0) + math.lgamma(i + b + 1.0)
            - math.lgamma(i + 1.0) - math.log(2.0 * i + a + b + 1.0)
            - math.lgamma(i + a + b + 1.0))


def gauss_jacobi(n_nodes: int, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Gauss-Jacobi rule on ``[-1, 1]`` for the weight ``(1 - x)^a (1 + x)^b``.

    Golub-Welsch: the nodes are the eigenvalues of the Jacobi matrix of the three-term
    recurrence, hence also the zeros of ``P_{n_nodes}^(a, b)``.

    Parameters
    ----------
    n_nodes : int
        Number of nodes, ``>= 1``; the rule is exact for polynomials of degree
        ``2 n_nodes - 1`` times the weight.
    a, b : float
        Jacobi parameters, both ``> -1``.

    Returns
    -------
    nodes, weights : numpy.ndarray
        Nodes in increasing order and the matching positive weights.

    """
    k = np.arange(n_nodes, dtype=float)
    diag = np.empty(n_nodes)
    diag[0] = (b - a) / (a + b + 2.0)
    s = 2.0 * k[1:] + a + b
    diag[1:] = (b * b - a * a) / (s * (s + 2.0))
    kk = k[1:]
    s = 2.0 * kk + a + b
    with np.errstate(invalid='ignore', divide='ignore'):
        off2 = 4.0 * kk * (kk + a) * (kk + b) * (kk + a + b) / (s * s * (s + 1.0) * (s - 1.0))
    if n_nodes > 1:
        # k = 1 has the removable 0/0 (1 + a + b) / (1 + a + b) when a + b = -1.
        off2[0] = 4.0 * (1.0 + a) * (1.0 + b) / ((2.0 + a + b) ** 2 * (3.0 + a + b))
    off = np.sqrt(off2)
    matrix = np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)
    nodes, vectors = np.linalg.eigh(matrix)
    log_mu0 = ((a + b + 1.0) * math.log(2.0) + math.lgamma(a + 1.0) + math.lgamma(b + 1.0)
               - math.lgamma(a + b + 2.0))
    weights = math.exp(log_mu0) * vectors[0] ** 2
    return nodes, weights


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------

def _check_int(name: str, value: object, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        msg = f'{name} must be an integer, got {value!r}.'
        raise DifferentiatorError(msg)
    value = int(value)
    if value < low or (high is not None and value > high):
        bounds = f'>= {low}' if high is None else f'in [{low}, {high}]'
        msg = f'{name} must be {bounds}, got {value!r}.'
        raise DifferentiatorError(msg)
    return value


def _check_float(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        msg = f'{name} must be a real number, got {value!r}.'
        raise DifferentiatorError(msg)
    value = float(value)
    if not math.isfinite(value):
        msg = f'{name} must be finite, got {value!r}.'
        raise DifferentiatorError(msg)
    return value


def _check_positive(name: str, value: object) -> float:
    value = _check_float(name, value)
    if value <= 0.0:
        msg = f'{name} must be > 0, got {value!r}.'
        raise DifferentiatorError(msg)
    return value


# --------------------------------------------------------------------------------------------
# Design
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class JacobiDesign:
    """
    Design of one algebraic differentiator with a Jacobi kernel (validated on creation).

    Parameters
    ----------
    order : int
        Derivative order ``n`` in {0, 1, 2}.
    window_s : float
        Window length ``T`` in seconds; an integer multiple of ``ts``.
    ts : float
        Sample period in seconds.
    alpha : float
        Jacobi parameter at the newest end of the window, ``> n - 1`` (and ``> -1``).
    beta : float
        Jacobi parameter at the oldest end of the window, ``> n - 1`` (and ``> -1``).
    n_trunc : int
        Truncation order ``N >= 0`` of the Jacobi series; ``0`` is the minimal estimator.

    Raises
    ------
    DifferentiatorError
        If a parameter is out of range; the message names it.

    """

    order: int
    window_s: float
    ts: float
    alpha: float = DEFAULT_ALPHA
    beta: float = DEFAULT_BETA
    n_trunc: int = DEFAULT_N_TRUNC

    def __post_init__(self) -> None:
        """Validate and normalise the parameters."""
        order = _check_int('order', self.order, 0, max(SUPPORTED_ORDERS))
        ts = _check_positive('ts', self.ts)
        window_s = _check_positive('window_s', self.window_s)
        alpha = _check_float('alpha', self.alpha)
        beta = _check_float('beta', self.beta)
        n_trunc = _check_int('n_trunc', self.n_trunc, 0)
        lower = max(order - 1.0, -1.0)
        for name, value in (('alpha', alpha), ('beta', beta)):
            if not value > lower:
                msg = (f'{name} must be > {lower:g} (order - 1) for a derivative of order '
                       f'{order}, got {value!r}.')
                raise DifferentiatorError(msg)
        ratio = window_s / ts
        n_intervals = int(round(ratio))
        if n_intervals < 1 or abs(ratio - n_intervals) > _WINDOW_MULTIPLE_RTOL * ratio:
            msg = (f'window_s must be an integer multiple of ts = {ts!r}, got '
                   f'window_s = {window_s!r} ({ratio:.6g} periods).')
            raise DifferentiatorError(msg)
        n_constraints = order + n_trunc + 2
        if n_intervals + 1 <= n_constraints:
            msg = (f'window_s = {window_s!r} gives {n_intervals + 1} samples, too few for order '
                   f'{order} with n_trunc = {n_trunc}: need at least {n_constraints + 1} '
                   f'(window_s >= {n_constraints * ts:g} s).')
            raise DifferentiatorError(msg)
        object.__setattr__(self, 'order', order)
        object.__setattr__(self, 'ts', ts)
        object.__setattr__(self, 'window_s', n_intervals * ts)
        object.__setattr__(self, 'alpha', alpha)
        object.__setattr__(self, 'beta', beta)
        object.__setattr__(self, 'n_trunc', n_trunc)

    # ---- scalar characteristics ------------------------------------------------------------

    @property
    def n_intervals(self) -> int:
        """Return the number of sample periods in the window, ``T / ts``."""
        return int(round(self.window_s / self.ts))

    @property
    def n_samples(self) -> int:
        """Return the number of taps (samples in the window), ``T / ts + 1``."""
        return self.n_intervals + 1

    @property
    def exactness_degree(self) -> int:
        """Highest polynomial degree ``n + N + 1`` differentiated exactly up to the delay."""
        return self.order + self.n_trunc + 1

    @cached_property
    def vartheta(self) -> float:
        """
        Point of the Jacobi interval where the estimate is taken, ``1 - 2 delay_s / T``.

        The largest zero of ``P_{N+1}^(alpha, beta)``; for ``N = 0`` its only zero
        ``(beta - alpha) / (alpha + beta + 2)``.
        """
        if self.n_trunc == 0:
            return (self.beta - self.alpha) / (self.alpha + self.beta + 2.0)
        nodes, _ = gauss_jacobi(self.n_trunc + 1, self.alpha, self.beta)
        return float(nodes[-1])

    @cached_property
    def delay_s(self) -> float:
        """
        Estimation delay in seconds.

        For polynomial inputs up to :attr:`exactness_degree` the estimate equals the true
        derivative at ``t - delay_s``: ``(alpha + 1) / (alpha + beta + 2) * T`` for ``N = 0``,
        ``(1 - vartheta) / 2 * T`` for ``N >= 1`` (AlgDiff's ``get_delay``).
        """
        if self.n_trunc == 0:
            return (self.alpha + 1.0) / (self.alpha + self.beta + 2.0) * self.window_s
        return 0.5 * (1.0 - self.vartheta) * self.window_s

    @cached_property
    def noise_gain(self) -> float:
        """White-noise gain ``sqrt(sum weights^2)``: output std per unit input noise std."""
        return float(np.sqrt(np.dot(self.weights, self.weights)))

    @cached_property
    def continuous_noise_gain(self) -> float:
        """
        Noise gain of the continuous kernel, ``sqrt(ts * int_0^T g^(n)(tau)^2 dtau)``.

        ``inf`` when the integral diverges (``min(alpha, beta) <= n - 1/2``). The discrete
        :attr:`noise_gain` approaches it as ``ts / T -> 0``.
        """
        n = self.order
        a = 2.0 * (self.alpha - n)
        b = 2.0 * (self.beta - n)
        if a <= -1.0 or b <= -1.0:
            return math.inf
        nodes, weights = gauss_jacobi(self.n_trunc + n + 2, a, b)
        poly = self._derivative_poly(nodes, n)
        scale = 2.0 ** (2 * n + 1) / self.window_s ** (n + 1)
        integral = 0.5 * self.window_s * scale ** 2 * float(np.dot(weights, poly ** 2))
        return math.sqrt(self.ts * integral)

    # ---- continuous kernel -----------------------------------------------------------------

    @cached_property
    def _series(self) -> np.ndarray:
        """Coefficients ``P_i(vartheta) / h_i`` of the Jacobi series, ``i = 0 .. N``."""
        return np.array([
            float(jacobi_polynomial(i, self.alpha, self.beta, self.vartheta))
            * math.exp(-_log_jacobi_norm(i, self.alpha, self.beta))
            for i in range(self.n_trunc + 1)])

    def _derivative_poly(self, theta: np.ndarray, k: int) -> np.ndarray:
        """Polynomial factor of ``g^(k)`` in ``theta``: ``sum_i c_i (i+1)_k P_{i+k}^(a-k,b-k)``."""
        out = np.zeros_like(np.asarray(theta, dtype=float))
        for i, coeff in enumerate(self._series):
            rising = math.gamma(i + 1 + k) / math.gamma(i + 1)
            out = out + coeff * rising * jacobi_polynomial(
                i + k, self.alpha - k, self.beta - k, theta)
        return out

    def kernel(self, tau: np.ndarray | float, derivative: int | None = None) -> np.ndarray:
        """
        Evaluate the continuous kernel ``g^(k)(tau)`` (AlgDiff's ``evalKernelDer``).

        Parameters
        ----------
        tau : array_like
            Time into the past in seconds; the kernel is zero outside ``[0, T]``.
        derivative : int, optional
            Derivative ``k`` of the base kernel ``g``; defaults to :attr:`order`. At the window
            ends the value is ``inf`` where ``alpha < k`` or ``beta < k``.

        Returns
        -------
        numpy.ndarray
            Kernel values with the shape of ``tau``.

        """
        k = self.order if derivative is None else _check_int('derivative', derivative, 0)
        tau = np.asarray(tau, dtype=float)
        theta = 1.0 - 2.0 * tau / self.window_s
        inside = (tau >= 0.0) & (tau <= self.window_s)
        th = np.where(inside, theta, 0.0)
        with np.errstate(divide='ignore', invalid='ignore'):
            weight = (1.0 - th) ** (self.alpha - k) * (1.0 + th) ** (self.beta - k)
        scale = 2.0 ** (2 * k + 1) / self.window_s ** (k + 1)
        value = scale * weight * self._derivative_poly(th, k)
        return np.where(inside, value, 0.0)

    # ---- discretization --------------------------------------------------------------------

    def _kernel_factor(self, tau: np.ndarray) -> np.ndarray:
        """Smooth factor ``q`` of ``g(tau) = q(tau) * (tau/T)^alpha * (1 - tau/T)^beta``."""
        theta = 1.0 - 2.0 * tau / self.window_s
        scale = 2.0 / self.window_s * 2.0 ** (self.alpha + self.beta)
        return scale * self._derivative_poly(theta, 0)

    def _cell_integrals(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Return ``I0[c] = int_cell g`` and ``I1[c] = int_cell g * v`` for every cell ``c``.

        ``v in [0, 1]`` is the position inside cell ``[c ts, (c + 1) ts]``. Interior cells use
        Gauss-Legendre; the first and last cells Gauss-Jacobi for ``tau^alpha``,
        ``(T - tau)^beta``.
        """
        ts, window, a, b = self.ts, self.window_s, self.alpha, self.beta
        n_cells = self.n_intervals
        i0 = np.zeros(n_cells)
        i1 = np.zeros(n_cells)
        x, lam = np.polynomial.legendre.leggauss(_N_GAUSS)
        v = 0.5 * (x + 1.0)
        lam = 0.5 * lam
        if n_cells > 2:
            cells = np.arange(1, n_cells - 1, dtype=float)[:, np.newaxis]
            tau = (cells + v) * ts
            u = tau / window
            g = self._kernel_factor(tau) * u ** a * (1.0 - u) ** b
            i0[1:-1] = ts * (g @ lam)
            i1[1:-1] = ts * (g @ (lam * v))
        # First cell: tau = v ts, weight v^alpha.
        x, mu = gauss_jacobi(_N_GAUSS, 0.0, a)
        v = 0.5 * (x + 1.0)
        mu = mu / 2.0 ** (a + 1.0)
        tau = v * ts
        g = self._kernel_factor(tau) * (ts / window) ** a * (1.0 - tau / window) ** b
        i0[0] = ts * np.dot(mu, g)
        i1[0] = ts * np.dot(mu, g * v)
        # Last cell: tau = T - v ts, weight v^beta.
        x, mu = gauss_jacobi(_N_GAUSS, 0.0, b)
        v = 0.5 * (x + 1.0)
        mu = mu / 2.0 ** (b + 1.0)
        tau = window - v * ts
        g = self._kernel_factor(tau) * (tau / window) ** a * (ts / window) ** b
        i0[-1] = ts * np.dot(mu, g)
        i1[-1] = ts * np.dot(mu, g * (1.0 - v))
        return i0, i1

    @cached_property
    def quadrature_weights(self) -> np.ndarray:
        """
        Product-integration weights before the moment correction (read-only).

        The kernel applied exactly to the piecewise linear interpolant of the samples; equal to
        AlgDiff's ``discretize(order, 'analytic trapezoidal')`` with ``corr=False``.
        """
        n_taps = self.n_samples
        if self.order == 2:
            tau = np.arange(n_taps) * self.ts
            g = np.zeros(n_taps + 2)
            g[1:-1] = self.kernel(tau, derivative=0)
            g[1] = 0.0
            g[-2] = 0.0
            w = (g[:-2] - 2.0 * g[1:-1] + g[2:]) / self.ts
        else:
            i0, i1 = self._cell_integrals()
            zero = np.zeros(1)
            i0p = np.concatenate((zero, i0, zero))
            i1p = np.concatenate((zero, i1, zero))
            if self.order == 1:
                w = (i0p[1:] - i0p[:-1]) / self.ts
            else:
                w = i1p[:-1] + (i0p[1:] - i1p[1:])
        w.flags.writeable = False
        return w

    def moment_system(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Return ``(A, b)`` of the exactness conditions ``A @ weights = b``.

        Row ``m`` is the Legendre polynomial ``P_m(theta_j)``, ``theta_j = 1 - 2 j ts / T``,
        ``m = 0 .. exactness_degree``; ``b_m = (2 / T)^n P_m^(n)(1 - 2 delay_s / T)``, the exact
        ``n``-th derivative of that polynomial (as a function of time) at ``t - delay_s``.
        """
        from numpy.polynomial import legendre  # here: 4 ms of every start, used by few runs

        theta = 1.0 - 2.0 * np.arange(self.n_samples) / self.n_intervals
        degree = self.exactness_degree
        matrix = legendre.legvander(theta, degree).T
        target_theta = 1.0 - 2.0 * self.delay_s / self.window_s
        rhs = np.empty(degree + 1)
        for m in range(degree + 1):
            coeffs = np.zeros(m + 1)
            coeffs[m] = 1.0
            rhs[m] = legendre.legval(target_theta, legendre.legder(coeffs, self.order))
        rhs *= (2.0 / self.window_s) ** self.order
        return matrix, rhs

    @cached_property
    def weights(self) -> np.ndarray:
        """Filter taps (read-only); ``weights[0]`` applies to the newest sample."""
        matrix, rhs = self.moment_system()
        w = np.array(self.quadrature_weights, dtype=float)
        for _ in range(2):  # one correction and one refinement sweep
            residual = rhs - matrix @ w
            w += np.linalg.lstsq(matrix, residual, rcond=None)[0]
        # Put the last rounding error of the zeroth moment on the largest tap.
        target_sum = 1.0 if self.order == 0 else 0.0
        w[int(np.argmax(np.abs(w)))] += target_sum - math.fsum(w)
        w.flags.writeable = False
        return w

    def describe(self) -> dict[str, float | int]:
        """
        Summary of the design: order, window_s, ts, alpha, beta, n_trunc and characteristics.

        Returns
        -------
        dict
            Keys ``order, window_s, ts, alpha, beta, n_trunc, delay_s, noise_gain, n_samples``.

        """
        return {
            'order': self.order,
            'window_s': self.window_s,
            'ts': self.ts,
            'alpha': self.alpha,
            'beta': self.beta,
            'n_trunc': self.n_trunc,
            'delay_s': float(self.delay_s),
            'noise_gain': float(self.noise_gain),
            'n_samples': self.n_samples,
        }


def design_weights(order: int, window_s: float, ts: float, alpha: float = DEFAULT_ALPHA,
                   beta: float = DEFAULT_BETA, n_trunc: int = DEFAULT_N_TRUNC) -> np.ndarray:
    """
    Return the taps of a Jacobi differentiator (``weights[0]`` for the newest sample).

    Parameters
    ----------
    order, window_s, ts, alpha, beta, n_trunc
        As in :class:`JacobiDesign`.

    Returns
    -------
    numpy.ndarray
        Read-only array of ``window_s / ts + 1`` taps.

    """
    return JacobiDesign(order, window_s, ts, alpha, beta, n_trunc).weights


def design_summary(order: int, window_s: float, ts: float, alpha: float = DEFAULT_ALPHA,
                   beta: float = DEFAULT_BETA,
                   n_trunc: int = DEFAULT_N_TRUNC) -> dict[str, float | int]:
    """
    Return :meth:`JacobiDesign.describe` of a design.

    Parameters
    ----------
    order, window_s, ts, alpha, beta, n_trunc
        As in :class:`JacobiDesign`.

    Returns
    -------
    dict
        Keys ``order, window_s, ts, alpha, beta, n_trunc, delay_s, noise_gain, n_samples``.

    """
    return JacobiDesign(order, window_s, ts, alpha, beta, n_trunc).describe()


# --------------------------------------------------------------------------------------------
# Streaming
# --------------------------------------------------------------------------------------------

class StampedResampler:
    """
    Turn irregularly stamped samples into samples on a uniform grid of period ``ts``.

    The grid is anchored at the first accepted stamp ``t0``: grid points ``t0 + i ts``. A new
    stamp is snapped to the nearest grid point ``k`` periods after the last filled one (so jitter
    below ``ts / 2`` is absorbed). Then

    - ``k >= 1``: the ``k`` grid points are filled by linear interpolation between the last and
      the new sample (``k = 1`` is the regular case: just the new sample);
    - ``k < 1`` (the stamp snaps to an already filled grid point) or ``t <= `` the last accepted
      stamp (duplicate, out of order), or a non-finite stamp or sample: the sample is ignored
      and the state is untouched.

    Parameters
    ----------
    ts : float
        Grid period in seconds.
    max_fill : int, optional
        At most this many grid samples are returned per call (the newest ones); a consumer with
        a window of ``n`` samples loses nothing with ``max_fill = n``. The grid still advances by
        the full gap. ``None``: no limit.

    """

    def __init__(self, ts: float, max_fill: int | None = None) -> None:
        self._ts = _check_positive('ts', ts)
        self._max_fill = None if max_fill is None else _check_int('max_fill', max_fill, 1)
        self.reset()

    def reset(self) -> None:
        """Forget the grid; the next accepted sample anchors a new one."""
        self._t0 = math.nan
        self._index = 0
        self._last_t = math.nan
        self._last: np.ndarray | None = None

    @property
    def ts(self) -> float:
        """Grid period in seconds."""
        return self._ts

    @property
    def grid_time(self) -> float:
        """Stamp of the newest filled grid point (nan before the first sample)."""
        return self._t0 + self._index * self._ts

    def update(self, t: float, sample: float | np.ndarray) -> np.ndarray:
        """
        Accept a stamped sample and return the new grid samples, oldest first.

        Parameters
        ----------
        t : float
            Stamp in seconds.
        sample : float or array_like
            Sample; all samples must have the same shape.

        Returns
        -------
        numpy.ndarray
            Shape ``(k,) + shape(sample)``; ``k = 0`` when the sample is ignored.

        """
        x = np.array(sample, dtype=float)
        t = float(t)
        if self._last is not None and x.shape != self._last.shape:
            msg = f'sample shape {x.shape} differs from the first sample shape {self._last.shape}.'
            raise DifferentiatorError(msg)
        empty = np.empty((0,) + x.shape)
        if not math.isfinite(t) or not np.isfinite(x).all():
            return empty
        if self._last is None:
            self._t0 = t
            self._index = 0
            self._last_t = t
            self._last = x
            return x[np.newaxis]
        if t <= self._last_t:
            return empty
        k = int(math.floor((t - self.grid_time) / self._ts + 0.5))
        if k < 1:
            return empty
        m = k if self._max_fill is None else min(k, self._max_fill)
        fractions = np.arange(k - m + 1, k + 1, dtype=float) / k
        out = self._last + np.multiply.outer(fractions, x - self._last)
        out[-1] = x
        self._index += k
        self._last_t = t
        self._last = x
        return out


class _RingWindow:
    """Doubled ring buffer of the last ``n`` samples, stored relative to the first sample."""

    __slots__ = ('_n', '_buf', '_pos', '_count', 'offset')

    def __init__(self, n_samples: int, shape: tuple[int, ...]) -> None:
        self._n = n_samples
        self._buf = np.zeros((2 * n_samples,) + shape)
        self.reset()

    def reset(self) -> None:
        self._pos = 0
        self._count = 0
        self.offset: float | np.ndarray = 0.0

    @property
    def count(self) -> int:
        return self._count

    def push(self, x: float | np.ndarray) -> None:
        """Append a finite sample; the first one after reset pads the whole window."""
        if self._count == 0:
            self.offset = x.copy() if isinstance(x, np.ndarray) else x
            self._buf.fill(0.0)
        value = x - self.offset
        p = self._pos
        self._buf[p] = value
        self._buf[p + self._n] = value
        self._pos = p + 1 if p + 1 < self._n else 0
        self._count += 1

    def view(self) -> np.ndarray:
        """Window oldest to newest (a view, valid until the next push)."""
        return self._buf[self._pos:self._pos + self._n]


class AlgebraicDifferentiator:
    """
    Streaming estimate of one derivative of a scalar signal sampled with period ``ts``.

    Parameters
    ----------
    order : int
        Derivative order in {0, 1, 2}.
    window_s : float
        Window length in seconds (integer multiple of ``ts``).
    ts : float
        Sample period in seconds.
    alpha, beta : float
        Jacobi parameters, ``> order - 1``.
    n_trunc : int
        Truncation order ``N >= 0``.

    Notes
    -----
    See the module docstring for the padding at start-up, the rejection of non-finite samples and
    the stamped interface. An estimate refers to time ``t - delay_s``.

    """

    def __init__(self, order: int, window_s: float, ts: float, alpha: float = DEFAULT_ALPHA,
                 beta: float = DEFAULT_BETA, n_trunc: int = DEFAULT_N_TRUNC) -> None:
        self._design = JacobiDesign(order, window_s, ts, alpha, beta, n_trunc)
        self._w_rev = np.ascontiguousarray(self._design.weights[::-1])
        self._window = _RingWindow(self._design.n_samples, ())
        self._resampler = StampedResampler(self._design.ts, max_fill=self._design.n_samples)
        self.reset()

    def reset(self) -> None:
        """Forget all samples (and the stamped grid)."""
        self._window.reset()
        self._resampler.reset()
        self._last = math.nan

    # ---- design properties -----------------------------------------------------------------

    @property
    def design(self) -> JacobiDesign:
        """Return the validated design."""
        return self._design

    @property
    def order(self) -> int:
        """Return the derivative order."""
        return self._design.order

    @property
    def weights(self) -> np.ndarray:
        """Filter taps (read-only); ``weights[0]`` applies to the newest sample."""
        return self._design.weights

    @property
    def delay_s(self) -> float:
        """Estimation delay in seconds (see :attr:`JacobiDesign.delay_s`)."""
        return self._design.delay_s

    @property
    def noise_gain(self) -> float:
        """White-noise gain ``sqrt(sum weights^2)``."""
        return self._design.noise_gain

    @property
    def n_samples(self) -> int:
        """Return the number of taps."""
        return self._design.n_samples

    @property
    def ready(self) -> bool:
        """Return True once the window holds ``n_samples`` real samples (no padding left)."""
        return self._window.count >= self._design.n_samples

    @property
    def grid_time(self) -> float:
        """Stamp of the newest grid sample of :meth:`update_stamped` (nan otherwise)."""
        return self._resampler.grid_time

    def describe(self) -> dict[str, float | int]:
        """Return :meth:`JacobiDesign.describe`."""
        return self._design.describe()

    # ---- streaming -------------------------------------------------------------------------

    def _estimate(self) -> float:
        est = float(np.dot(self._w_rev, self._window.view()))
        if self._design.order == 0:
            est += self._window.offset
        self._last = est
        return est

    def update(self, sample: float) -> float:
        """
        Push the next uniformly spaced sample and return the estimate.

        Parameters
        ----------
        sample : float
            New sample; a non-finite one is ignored.

        Returns
        -------
        float
            Estimate of the derivative at ``t - delay_s`` (the previous estimate if ``sample`` was
            rejected; nan before the first accepted sample).

        """
        x = float(sample)
        if not math.isfinite(x):
            return self._last
        self._window.push(x)
        return self._estimate()

    def update_stamped(self, t: float, sample: float) -> float:
        """
        Push a stamped sample, resampled onto the grid (see :class:`StampedResampler`).

        Parameters
        ----------
        t : float
            Stamp in seconds.
        sample : float
            New sample.

        Returns
        -------
        float
            Estimate at ``grid_time - delay_s`` (the previous one if the sample was ignored).

        """
        values = self._resampler.update(t, float(sample))
        if values.shape[0] == 0:
            return self._last
        for value in values:
            self._window.push(float(value))
        return self._estimate()


def _per_order(name: str, value: PerOrder, n_orders: int) -> list:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        return [value] * n_orders
    if len(value) != n_orders:
        msg = f'{name} must be a scalar or have one value per order ({n_orders}), got {value!r}.'
        raise DifferentiatorError(msg)
    return list(value)


class DifferentiatorBank:
    """
    Streaming estimates of several derivative orders of one signal from one ring buffer.

    Parameters
    ----------
    window_s : float
        Window length in seconds, shared by all orders.
    ts : float
        Sample period in seconds.
    orders : sequence of int
        Derivative orders to estimate, each in {0, 1, 2}; default ``(0, 1, 2)``.
    alpha, beta : float or sequence of float
        Jacobi parameters, one for all orders or one per order.
    n_trunc : int or sequence of int
        Truncation orders, one for all orders or one per order.
    n_channels : int, optional
        ``None``: scalar samples, :meth:`update` returns shape ``(len(orders),)``. An integer
        ``c``: samples of shape ``(c,)`` (e.g. ``x, y``), estimates of shape ``(len(orders), c)``.

    """

    def __init__(self, window_s: float, ts: float, orders: Sequence[int] = SUPPORTED_ORDERS,
                 alpha: PerOrder = DEFAULT_ALPHA, beta: PerOrder = DEFAULT_BETA,
                 n_trunc: int | Sequence[int] = DEFAULT_N_TRUNC,
                 n_channels: int | None = None) -> None:
        orders = tuple(orders)
        if not orders:
            msg = 'orders must name at least one derivative order, got ().'
            raise DifferentiatorError(msg)
        n = len(orders)
        alphas = _per_order('alpha', alpha, n)
        betas = _per_order('beta', beta, n)
        truncs = _per_order('n_trunc', n_trunc, n)
        self._designs = tuple(
            JacobiDesign(o, window_s, ts, a, b, nt)
            for o, a, b, nt in zip(orders, alphas, betas, truncs))
        self._shape: tuple[int, ...] = (
            () if n_channels is None else (_check_int('n_channels', n_channels, 1),))
        weights = np.array([d.weights for d in self._designs])
        weights.flags.writeable = False
        self._weights = weights
        self._w_rev = np.ascontiguousarray(weights[:, ::-1])
        self._zero_rows = tuple(i for i, d in enumerate(self._designs) if d.order == 0)
        n_samples = self._designs[0].n_samples
        self._window = _RingWindow(n_samples, self._shape)
        self._resampler = StampedResampler(self._designs[0].ts, max_fill=n_samples)
        self.reset()

    def reset(self) -> None:
        """Forget all samples (and the stamped grid)."""
        self._window.reset()
        self._resampler.reset()
        self._last = np.full((len(self._designs),) + self._shape, math.nan)

    # ---- design properties -----------------------------------------------------------------

    @property
    def designs(self) -> tuple[JacobiDesign, ...]:
        """Return the validated design of every order, in the order of :attr:`orders`."""
        return self._designs

    @property
    def orders(self) -> tuple[int, ...]:
        """Return the derivative orders, one per output row."""
        return tuple(d.order for d in self._designs)

    @property
    def weights(self) -> np.ndarray:
        """Taps, shape ``(len(orders), n_samples)``, read-only; column 0 is the newest sample."""
        return self._weights

    @property
    def delays_s(self) -> np.ndarray:
        """Estimation delay of every order in seconds."""
        return np.array([d.delay_s for d in self._designs])

    @property
    def noise_gains(self) -> np.ndarray:
        """White-noise gain of every order."""
        return np.array([d.noise_gain for d in self._designs])

    @property
    def n_samples(self) -> int:
        """Return the number of taps (shared by all orders)."""
        return self._designs[0].n_samples

    @property
    def ready(self) -> bool:
        """Return True once the window holds ``n_samples`` real samples (no padding left)."""
        return self._window.count >= self.n_samples

    @property
    def grid_time(self) -> float:
        """Stamp of the newest grid sample of :meth:`update_stamped` (nan otherwise)."""
        return self._resampler.grid_time

    def describe(self) -> tuple[dict[str, float | int], ...]:
        """Return :meth:`JacobiDesign.describe` of every order."""
        return tuple(d.describe() for d in self._designs)

    # ---- streaming -------------------------------------------------------------------------

    def _estimate(self) -> np.ndarray:
        est = self._w_rev @ self._window.view()
        for row in self._zero_rows:
            est[row] += self._window.offset
        self._last = est
        return est.copy()

    def _as_sample(self, sample: float | np.ndarray) -> float | np.ndarray | None:
        if not self._shape:
            x = float(sample)
            return x if math.isfinite(x) else None
        x = np.array(sample, dtype=float)
        if x.shape != self._shape:
            msg = f'sample must have shape {self._shape}, got {x.shape}.'
            raise DifferentiatorError(msg)
        return x if np.isfinite(x).all() else None

    def update(self, sample: float | np.ndarray) -> np.ndarray:
        """
        Push the next uniformly spaced sample and return the estimates of all orders.

        Parameters
        ----------
        sample : float or array_like
            Scalar, or shape ``(n_channels,)``; rejected if any component is non-finite.

        Returns
        -------
        numpy.ndarray
            Row ``i`` estimates derivative ``orders[i]`` at ``t - delays_s[i]``; the previous
            estimates if the sample was rejected (nan before the first accepted sample).

        """
        x = self._as_sample(sample)
        if x is None:
            return self._last.copy()
        self._window.push(x)
        return self._estimate()

    def update_stamped(self, t: float, sample: float | np.ndarray) -> np.ndarray:
        """
        Push a stamped sample, resampled onto the grid (see :class:`StampedResampler`).

        Parameters
        ----------
        t : float
            Stamp in seconds.
        sample : float or array_like
            Scalar, or shape ``(n_channels,)``.

        Returns
        -------
        numpy.ndarray
            Estimates at ``grid_time - delays_s`` (the previous ones if the sample was ignored).

        """
        x = self._as_sample(sample)
        if x is None:
            return self._last.copy()
        values = self._resampler.update(t, x)
        if values.shape[0] == 0:
            return self._last.copy()
        for value in values:
            self._window.push(value if self._shape else float(value))
        return self._estimate()
