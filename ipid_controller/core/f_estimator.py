"""
Algebraic estimate of F, eqs. (13)-(19) of the paper.

Over a sliding window of length ``T`` (``delta = tau / T`` in [0, 1])::

    F = 60 / T^2 * int_0^1 (6 delta^2 - 6 delta + 1) Y d delta
        - 30 * int_0^1 (1 - delta)^2 delta^2 (alpha u) d delta                 (19)

``alpha u`` is the input actually applied (after saturation). Both kernels are symmetric about
the window centre, so the estimate is that of F at the centre: a delay of ``T / 2``.

Discretisation: trapezoidal weights, then the minimum-norm correction that makes the discrete
moments equal the continuous ones exactly (degrees 0..3 for the Y kernel, 0..2 for the input
kernel). Hence a constant, linear or quadratic Y gives exactly its second derivative (a
position offset does not leak into F), and a constant F is recovered exactly from noise-free
data of the local model. Samples are on the uniform grid of period ``ts``; the caller resamples
irregular data onto it.
"""
from __future__ import annotations

import numpy as np

from .errors import ConfigError


def exact_moment_weights(nodes: np.ndarray, weights: np.ndarray,
                         moments: np.ndarray) -> np.ndarray:
    """Minimum-norm change of ``weights`` so that ``sum w_j nodes_j**m == moments[m]``."""
    v = np.vander(nodes, len(moments), increasing=True).T
    resid = moments - v @ weights
    return weights + v.T @ np.linalg.solve(v @ v.T, resid)


def _kernel_weights(window_s: float, ts: float, coeffs: np.ndarray,
                    n_moments: int) -> np.ndarray:
    """Weights of ``int_0^1 k(delta) s(delta T) d delta`` for polynomial ``k`` (increasing)."""
    m = int(round(window_s / ts))
    delta = np.linspace(0.0, 1.0, m + 1)
    k = np.polynomial.polynomial.polyval(delta, coeffs)
    w = k / m
    w[0] *= 0.5
    w[-1] *= 0.5
    # exact moments int_0^1 k(d) d^j dd
    moments = np.array([sum(c / (i + j + 1) for i, c in enumerate(coeffs))
                        for j in range(n_moments)])
    return exact_moment_weights(delta, w, moments)


class AlgebraicFEstimator:
    """
    Streaming eq. (19) for both axes.

    Parameters
    ----------
    window_s : float
        Window length T (s); the paper uses 3 s.
    ts : float
        Grid period (s).

    """

    def __init__(self, window_s: float = 3.0, ts: float = 0.01) -> None:
        if not ts > 0:
            raise ConfigError(f'estimator ts must be > 0, got {ts!r}')
        if not window_s >= 4 * ts:
            raise ConfigError(f'F window must be at least 4 samples, got {window_s!r} s')
        self.window_s = float(window_s)
        self.ts = float(ts)
        # Y kernel: 60/T^2 (6 d^2 - 6 d + 1); input kernel: 30 (1 - d)^2 d^2
        self.w_y = _kernel_weights(window_s, ts, np.array([1.0, -6.0, 6.0]), 4)
        self.w_y *= 60.0 / window_s ** 2
        self.w_u = _kernel_weights(window_s, ts, 30.0 * np.array([0.0, 0.0, 1.0, -2.0, 1.0]), 3)
        self.n = len(self.w_y)
        self.delay_s = 0.5 * (self.n - 1) * ts
        self.reset()

    def reset(self) -> None:
        """Empty the window."""
        self._y = np.zeros((self.n, 2))
        self._u = np.zeros((self.n, 2))
        self._i = 0
        self.count = 0
        self.value = np.zeros(2)

    @property
    def ready(self) -> bool:
        """Tell whether the window is full."""
        return self.count >= self.n

    def update(self, y: np.ndarray, alpha_u: np.ndarray) -> np.ndarray:
        """
        Push one grid sample of Y and of the applied ``alpha u``; return F (zeros until full).

        If the window is not full yet, the missing history is padded with the first sample
        (robot at rest before the start), so the estimate is defined from the first sample.
        """
        if self.count == 0:
            self._y[:] = y
        self._y[self._i] = y
        self._u[self._i] = alpha_u
        self._i = (self._i + 1) % self.n
        self.count += 1
        # oldest sample is at index self._i (delta = 0), newest at self._i - 1 (delta = 1)
        idx = (self._i + np.arange(self.n)) % self.n
        self.value = self.w_y @ self._y[idx] - self.w_u @ self._u[idx]
        return self.value
