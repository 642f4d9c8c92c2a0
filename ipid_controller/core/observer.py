"""
Extended-state observer for the local model, one Kalman filter per axis.

For each output axis the state is ``z = [p, p', F]`` with ``p'' = F + b`` where ``b`` is the
component of ``alpha u`` actually applied to the robot (after saturation, and delayed by the
command latency), and ``F`` a random walk of intensity ``q_f`` (m^2/s^5). The measurement is
``p`` plus white noise of standard deviation ``meas_std``. Because both axes share the model,
the sample times, the state is a 3 x 2 array (rows p, p', F; columns x, y); each axis has its
own covariance (3 x 3) since the noise may differ per axis, so the per-step cost is a handful
of 3 x 3 products.

Measurements carry their own time stamps; the filter propagates over the real elapsed time,
through every change of the applied input in between (``InputHistory``), so a late or missing
sample does not bend the estimate. ``predict(t)`` extrapolates the state to any later time
with the inputs already issued, which is how the controller compensates the loop delay.
"""
from __future__ import annotations

from collections import deque
import math
from typing import Iterator

import numpy as np


class InputHistory:
    """The applied input ``b(t)`` as a piecewise-constant signal with change times."""

    def __init__(self, horizon_s: float = 2.0) -> None:
        self.horizon_s = horizon_s
        self.reset()

    def reset(self) -> None:
        """Forget every input: ``b = 0`` everywhere."""
        self._t: deque[float] = deque()
        self._b: deque[np.ndarray] = deque()

    def push(self, t_apply: float, b: np.ndarray) -> None:
        """``b`` acts from ``t_apply`` on (until the next push). Older entries are pruned."""
        while self._t and self._t[-1] >= t_apply:  # a later push replaces overlapping ones
            self._t.pop()
            self._b.pop()
        self._t.append(t_apply)
        self._b.append(np.asarray(b, dtype=float).copy())
        while len(self._t) > 2 and self._t[1] < t_apply - self.horizon_s:
            self._t.popleft()
            self._b.popleft()

    def value_at(self, t: float) -> np.ndarray:
        """Return the input acting at time ``t`` (zeros before the first push)."""
        for k in range(len(self._t) - 1, -1, -1):
            if self._t[k] <= t:
                return self._b[k]
        return np.zeros(2)

    def segments(self, t0: float, t1: float) -> Iterator[tuple[float, np.ndarray]]:
        """Yield ``(duration, b)`` pieces covering ``[t0, t1]``."""
        zero = np.zeros(2)
        t = t0
        n = len(self._t)
        # index of the last change at or before t0
        i = -1
        for k in range(n - 1, -1, -1):
            if self._t[k] <= t0:
                i = k
                break
        while t < t1:
            b = self._b[i] if i >= 0 else zero
            t_next = self._t[i + 1] if i + 1 < n else math.inf
            end = min(t_next, t1)
            if end > t:
                yield end - t, b
            t = end
            i += 1


class AxisObserver:
    """
    Kalman filter on ``[p, p', F]`` for both axes at once (see module docstring).

    Parameters
    ----------
    meas_std : float or sequence of two floats
        Standard deviation of the position noise (m), for both axes or per axis.
    q_f : float
        Intensity of the random walk of F (m^2/s^5); larger tracks a faster-changing F.
    q_v : float
        Intensity of an extra white acceleration noise on p' (m^2/s^3), for model mismatch.
    gate_sigma : float
        Innovations larger than this many standard deviations are rejected as outliers.
    max_rejects : int
        After this many consecutive rejections the filter restarts on the new data.

    """

    def __init__(self, meas_std: float | tuple[float, float] = 0.02, q_f: float = 50.0,
                 q_v: float = 0.0, gate_sigma: float = 8.0, max_rejects: int = 25) -> None:
        self.r = np.broadcast_to(np.asarray(meas_std, dtype=float) ** 2, (2,)).copy()
        self.q_f = q_f
        self.q_v = q_v
        self.gate_sigma = gate_sigma
        self.max_rejects = max_rejects
        self.reset()

    def reset(self) -> None:
        """Uninitialised: the next measurement initialises the state."""
        self.z = np.zeros((3, 2))
        self.p = np.zeros((2, 3, 3))
        self.t = -math.inf
        self.initialized = False
        self.rejects = 0

    def _init(self, t: float, y: np.ndarray) -> None:
        self.z = np.zeros((3, 2))
        self.z[0] = y
        self.p = np.stack([np.diag([r, 0.05 ** 2, 4.0]) for r in self.r])
        self.t = t
        self.initialized = True
        self.rejects = 0

    def _propagate(self, z: np.ndarray, p: np.ndarray | None, h: float,
                   b: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        acc = z[2] + b
        z = np.stack([z[0] + h * z[1] + 0.5 * h * h * acc, z[1] + h * acc, z[2]])
        if p is None:
            return z, None
        a = np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
        h2, h3 = h * h, h * h * h
        q = self.q_f * np.array([[h2 * h3 / 20.0, h2 * h2 / 8.0, h3 / 6.0],
                                 [h2 * h2 / 8.0, h3 / 3.0, h2 / 2.0],
                                 [h3 / 6.0, h2 / 2.0, h]])
        q[:2, :2] += self.q_v * np.array([[h3 / 3.0, h2 / 2.0], [h2 / 2.0, h]])
        return z, a @ p @ a.T + q  # (2, 3, 3): a and q broadcast over the axes

    def propagate(self, z: np.ndarray, p: np.ndarray | None, t0: float, t1: float,
                  inputs: InputHistory) -> tuple[np.ndarray, np.ndarray | None]:
        """Propagate ``(z, P)`` from ``t0`` to ``t1`` through the applied inputs."""
        for h, b in inputs.segments(t0, t1):
            z, p = self._propagate(z, p, h, b)
        return z, p

    def update(self, t: float, y: np.ndarray, inputs: InputHistory) -> bool:
        """Fuse the measurement ``y = (x, y)`` taken at ``t``; False if rejected."""
        if not self.initialized:
            self._init(t, y)
            return True
        if t <= self.t:
            return False
        z, p = self.propagate(self.z, self.p, self.t, t, inputs)
        s = p[:, 0, 0] + self.r
        innov = y - z[0]
        if np.any(np.abs(innov) > self.gate_sigma * np.sqrt(s)):
            self.rejects += 1
            if self.rejects > self.max_rejects:
                self._init(t, y)
                return True
            return False
        k = p[:, :, 0] / s[:, None]  # (2, 3): gain per axis
        self.z = z + (k * innov[:, None]).T
        self.p = p - k[:, :, None] * p[:, 0, None, :]
        self.p = 0.5 * (self.p + self.p.transpose(0, 2, 1))
        self.t = t
        self.rejects = 0
        return True

    def predict(self, t: float, inputs: InputHistory) -> np.ndarray:
        """State ``[p, p', F]`` (3 x 2) extrapolated to time ``t`` (no change to the filter)."""
        if t <= self.t:
            return self.z.copy()
        return self.propagate(self.z, None, self.t, t, inputs)[0]


class NoiseEstimator:
    """
    Robust running estimate of the white measurement noise variance per axis.

    The second difference ``y[k+1] - 2 y[k] + y[k-1]`` of white noise of variance R has
    variance 6 R, while a smooth signal sampled at 100 Hz contributes almost nothing to it.
    The estimate is the median of the squared second differences over the last ``window``
    samples divided by the median of chi-square(1) (0.45494) and by 6, so outliers barely move
    it. Recomputed on every sample for the first 30, then every 10th.
    """

    CHI2_1_MEDIAN = 0.45494

    def __init__(self, window: int = 200, min_samples: int = 5) -> None:
        self.window = window
        self.min_samples = min_samples
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self._buf = np.zeros((self.window, 2))
        self._n = 0

    def update(self, y: np.ndarray) -> np.ndarray | None:
        """Add a sample; return the new variance estimate (2,) when one was computed."""
        self._buf[self._n % self.window] = y
        self._n += 1
        n = min(self._n, self.window)
        if n < self.min_samples or (self._n >= 30 and self._n % 10):
            return None
        idx = (self._n - n + np.arange(n)) % self.window  # oldest first
        y_seq = self._buf[idx]
        d2 = y_seq[2:] - 2.0 * y_seq[1:-1] + y_seq[:-2]
        return np.maximum(np.median(d2 ** 2, axis=0) / self.CHI2_1_MEDIAN / 6.0, 1e-10)
