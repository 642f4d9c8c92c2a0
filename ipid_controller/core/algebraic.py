"""
The paper's estimator chain: algebraic differentiators of Y and eq. (19) for F.

Stamped measurements are put on the uniform grid of period ``ts`` (``StampedResampler``:
gaps filled by linear interpolation, duplicates and out-of-order samples ignored), then

- ``dp``: Jacobi first-derivative estimate of Y (window ``window_s``; delayed by its
  ``delay_s``, which the paper does not compensate, and neither does this estimator);
- ``f``: eq. (19) over ``f_window_s`` with the applied ``alpha u`` at each grid time;
- ``p``: the latest measurement itself (the paper uses the measured ``Y_k`` in ``e_k``).
"""
from __future__ import annotations

import numpy as np

from .differentiators import DifferentiatorBank, StampedResampler
from .f_estimator import AlgebraicFEstimator
from .observer import InputHistory


class AlgebraicEstimator:
    """Grid resampling, Jacobi differentiator of Y and eq. (19), for both axes."""

    def __init__(self, ts: float, window_s: float, f_window_s: float, alpha: float = 2.0,
                 beta: float = 2.0, n_trunc: int = 0) -> None:
        self.ts = ts
        self.bank = DifferentiatorBank(window_s, ts, orders=(1,), alpha=alpha, beta=beta,
                                       n_trunc=n_trunc, n_channels=2)
        self.f_est = AlgebraicFEstimator(f_window_s, ts)
        self.resampler = StampedResampler(ts, max_fill=max(self.bank.n_samples,
                                                           self.f_est.n))
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self.bank.reset()
        self.f_est.reset()
        self.resampler.reset()
        self.p = np.zeros(2)
        self.dp = np.zeros(2)
        self.f = np.zeros(2)

    @property
    def delay_s(self) -> float:
        """Delay of the derivative estimate (s)."""
        return float(self.bank.delays_s[0])

    def update(self, stamp: float, y: np.ndarray, inputs: InputHistory) -> None:
        """Fuse a measurement taken at ``stamp``; ``inputs`` gives the applied alpha u."""
        grid = self.resampler.update(stamp, y)
        if grid.shape[0] == 0:
            return
        t_last = self.resampler.grid_time
        n = grid.shape[0]
        for k, sample in enumerate(grid):
            tg = t_last - (n - 1 - k) * self.ts
            b = inputs.value_at(tg)
            self.dp = self.bank.update(sample)[0]
            self.f = self.f_est.update(sample, b)
        self.p = np.asarray(y, dtype=float)
