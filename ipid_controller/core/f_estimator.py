"""
Algebraic estimate of F, eqs. (13)-(19) of the paper.

Over a sliding window of length ``T`` (``delta = tau / T`` in [0, 1])::

    F = 60 / T^2 * int_0^1 (6 delta^2 - 6 delta + 1) Y d delta
        - 30 * int_0^1 (1 - delta)^2 delta^2 (alpha u) d delta                 (19)

``alpha u`` is the input actually applied (after saturation). Both kernels are symmetric about
the window centre, so the estimate is that of F at the centre: a delay of ``T / 2``.

Both kernels are Jacobi kernels with alpha = beta = 2 and N = 0 (see ``differentiators``): the
Y kernel is the second-derivative estimator ``60 / T^3 (6 u^2 - 6 u + 1)``, the input kernel
the order-0 one ``30 u^2 (1 - u)^2 / T``, so their discrete weights come from
``differentiators.design_weights``: exact on cubics for Y (a position offset does not leak into
F, and Y of the local model with a constant or linear ``alpha u`` gives F exactly) and on linear
inputs for ``alpha u``. Samples are on the uniform grid of period ``ts``; the caller resamples
irregular data onto it.
"""
from __future__ import annotations

import numpy as np

from .differentiators import design_weights
from .errors import ConfigError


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
        # oldest sample first (delta = 0 .. 1); design_weights puts the newest first
        self.w_y = design_weights(2, window_s, ts, 2.0, 2.0, 0)[::-1].copy()
        self.w_u = design_weights(0, window_s, ts, 2.0, 2.0, 0)[::-1].copy()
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
