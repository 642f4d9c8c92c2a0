"""
Extended-state observer for the local model, one Kalman filter per axis.

For each output axis the state is ``z = [p, p', F]`` with ``p'' = F + b`` where ``b`` is the
component of ``alpha u`` actually applied to the robot (after saturation, and delayed by the
command latency), and ``F`` a random walk of intensity ``q_f`` (m^2/s^5). The measurement is
``p`` plus white noise of standard deviation ``meas_std``. Both axes share the model and the
sample times, so they share the transition; each axis has its own covariance (3 x 3,
symmetric: six numbers) since the noise may differ per axis. The filter is written out on
plain floats (the transition is upper triangular and the measurement picks ``p``, so
``A P A^T + Q`` and the update are a few dozen multiplications): a numpy call on a 3 x 3 array
costs more than the arithmetic it does.

Measurements carry their own time stamps; the filter propagates over the real elapsed time,
through every change of the applied input in between (``InputHistory``), so a late or missing
sample does not bend the estimate. ``predict(t)`` extrapolates the state to any later time
with the inputs already issued, which is how the controller compensates the loop delay.
"""
from __future__ import annotations

from bisect import bisect_left as _bisect_left
from collections import deque
from itertools import islice as _islice
import math
from typing import Any, Iterator, Optional, Sequence

import numpy as np

_ZERO = (0.0, 0.0)
_sqrt = math.sqrt
#: An input change within this many seconds of an end of ``AxisObserver.update_xy``'s interval
#: is taken at that end (``InputHistory.pieces(t0, t1, SNAP_S)``): offline, a command pushed
#: at ``t_now + delay.command_s`` falls a rounding (about 1e-15 s) off the next measurement's
#: stamp, and its piece of 1e-15 s was a second walk of the filter at every sample (issue 9).
#: Live stamps are whole nanoseconds, 1000 times more than this apart.
SNAP_S = 1e-12


class InputHistory:
    """
    The applied input ``b(t)`` as a piecewise-constant signal with change times.

    Values are kept and returned as tuples of floats (``(bx, by)``, or ``(v, omega)``). The
    change times and values are two lists of which the entries from ``_i0`` on are live (the
    pruned ones are dropped in bulk, now and then): list indexing is cheaper than a deque's.
    """

    _COMPACT = 256  # drop the pruned entries once there are this many

    def __init__(self, horizon_s: float = 2.0) -> None:
        self.horizon_s = horizon_s
        self.reset()

    def reset(self) -> None:
        """Forget every input: ``b = 0`` everywhere."""
        self._t: list[float] = []
        self._b: list[tuple[float, float]] = []
        self._i0 = 0

    def push(self, t_apply: float, b: Sequence[float]) -> None:
        """``b`` acts from ``t_apply`` on (until the next push). Older entries are pruned."""
        self.push_xy(t_apply, float(b[0]), float(b[1]))

    def push_xy(self, t_apply: float, bx: float, by: float) -> None:
        """Push ``(bx, by)`` from ``t_apply`` on (as ``push``, on two floats)."""
        ts, bs, i0 = self._t, self._b, self._i0
        if ts and ts[-1] >= t_apply:  # (a live entry: one always is if ts is not empty)
            while len(ts) > i0 and ts[-1] >= t_apply:  # a later push replaces overlapping ones
                ts.pop()
                bs.pop()
        ts.append(t_apply)
        bs.append((bx, by))
        old = t_apply - self.horizon_s
        n = len(ts) - 2
        while i0 < n and ts[i0 + 1] < old:  # keep the change at or before the horizon
            i0 += 1
        if i0 >= self._COMPACT:
            del ts[:i0]
            del bs[:i0]
            i0 = 0
        self._i0 = i0

    def value_at(self, t: float) -> tuple[float, float]:
        """Return the input acting at time ``t`` (zeros before the first push)."""
        ts = self._t
        k = len(ts) - 1
        i0 = self._i0
        while k >= i0:  # from the newest: the time asked for is near the end
            if ts[k] <= t:
                return self._b[k]
            k -= 1
        return _ZERO

    def pieces(self, t0: float, t1: float, snap: float = 0.0
               ) -> list[tuple[float, tuple[float, float]]]:
        """
        Return the ``(duration, b)`` pieces covering ``[t0, t1]`` (as ``segments``).

        With ``snap``, a change within ``snap`` of ``t0`` is taken at ``t0`` and one within
        ``snap`` of ``t1`` at ``t1`` (so after the interval), when ``t1 - t0 > 2 snap``.
        """
        ts, bs, i0 = self._t, self._b, self._i0
        n = len(ts)
        if not t1 - t0 > 2.0 * snap:
            snap = 0.0
        t0s, t1s = t0 + snap, t1 - snap
        i = n - 1  # index of the last change at or before t0 (or t0 + snap)
        while i >= i0 and ts[i] > t0s:
            i -= 1
        if not t0 < t1:
            return []
        b = bs[i] if i >= i0 else _ZERO  # the value from t0 on
        out = []
        t = t0
        j = i + 1
        while j < n:  # the changes after t0: a piece ends at each one up to t1
            end = ts[j]
            if end > t1s:
                break
            if end > t:
                out.append((end - t, b))
            t = end
            if not t < t1:
                return out
            b = bs[j]
            j += 1
        if t1 > t:  # the last piece, up to t1
            out.append((t1 - t, b))
        return out

    def segments(self, t0: float, t1: float) -> Iterator[tuple[float, tuple[float, float]]]:
        """Iterate over the ``(duration, b)`` pieces covering ``[t0, t1]``."""
        return iter(self.pieces(t0, t1))


_COMPACT = InputHistory._COMPACT


def link_histories(*hists: InputHistory) -> None:
    """
    Let empty histories of one horizon share one list of change times (for ``push_linked``).

    The controller's three histories (the observer's inputs, the commands, the sent commands)
    are pushed at the same times, so their change times are the same list: one list and one
    ``_i0`` kept for all (issue 9: three pushes were three times the same work on the times).
    While linked they are pushed by ``push_linked`` only (a ``push_xy`` of one would push a
    time the others have no value for); ``unlink_histories`` gives each its own list again,
    ``reset`` one its own empty one.
    """
    first = hists[0]
    for h in hists:
        if h._t or h.horizon_s != first.horizon_s:
            raise ValueError('link_histories: the histories must be empty, of one horizon')
    for h in hists:
        h._t, h._i0 = first._t, 0


def unlink_histories(*hists: InputHistory) -> None:
    """Give each of linked histories its own list of change times (the same times)."""
    for h in hists:
        h._t = list(h._t)


def push_linked(a: InputHistory, b: InputHistory, c: InputHistory, t_apply: float,
                ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> None:
    """
    Push ``(ax, ay)`` into ``a``, ``(bx, by)`` into ``b``, ``(cx, cy)`` into ``c`` at ``t_apply``.

    For three histories linked by ``link_histories``: ``a.push_xy(t_apply, ax, ay)``, then
    ``b``'s and ``c``'s, with the work on their one list of times done once (the same entries
    replaced, appended and pruned as by the three pushes: ``test_step_observer.py`` holds it
    to them).
    """
    ts, i0 = a._t, a._i0
    ba, bb, bc = a._b, b._b, c._b
    if ts and ts[-1] >= t_apply:  # as push_xy
        while len(ts) > i0 and ts[-1] >= t_apply:
            ts.pop()
            ba.pop()
            bb.pop()
            bc.pop()
    ts.append(t_apply)
    ba.append((ax, ay))
    bb.append((bx, by))
    bc.append((cx, cy))
    old = t_apply - a.horizon_s
    n = len(ts) - 2
    while i0 < n and ts[i0 + 1] < old:
        i0 += 1
    if i0 >= _COMPACT:
        del ts[:i0]
        del ba[:i0]
        del bb[:i0]
        del bc[:i0]
        i0 = 0
    a._i0 = b._i0 = c._i0 = i0


def lag_push(state: list, t: float, ux: float, uy: float, tau: float, h: float
             ) -> tuple[float, float]:
    """
    Push ``(ux, uy)`` at ``t`` through a first-order lag of time constant ``tau``.

    ``state`` is ``[t_last, yx, yy, ux_last, uy_last]``: the lagged value at the last push and
    the input pushed then (a list, updated here). Returns the value to push into an
    ``InputHistory`` at ``t``: the mean of the lagged input over the next ``h`` (the nominal
    tick) if ``(ux, uy)`` is held, ``u + (y(t) - u) tau (1 - exp(-h / tau)) / h``, with
    ``y(t)`` the lagged value at ``t`` (exact for the piecewise-constant input pushed so far).
    ``tau`` <= 0 (or the first push): ``(ux, uy)`` itself, and the lag starts from it.
    """
    t_last = state[0]
    if tau <= 0.0 or t_last == -math.inf:
        state[0], state[1], state[2], state[3], state[4] = t, ux, uy, ux, uy
        return ux, uy
    yx, yy, px, py = state[1], state[2], state[3], state[4]
    if t > t_last:
        a = math.exp(-(t - t_last) / tau)
        yx = px + (yx - px) * a
        yy = py + (yy - py) * a
    state[0], state[1], state[2], state[3], state[4] = t, yx, yy, ux, uy
    m = tau * (1.0 - math.exp(-h / tau)) / h
    return ux + (yx - ux) * m, uy + (yy - uy) * m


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

    The state is ``xs`` and ``ys`` (``[p, p', F]`` of each axis, lists of floats) with the
    covariances ``px`` and ``py`` (``[P00, P01, P02, P11, P12, P22]``); ``z`` gives it as the
    3 x 2 array (rows p, p', F; columns x, y).

    """

    def __init__(self, meas_std: float | tuple[float, float] = 0.02, q_f: float = 50.0,
                 q_v: float = 0.0, gate_sigma: float = 8.0, max_rejects: int = 25) -> None:
        self.r = np.broadcast_to(np.asarray(meas_std, dtype=float) ** 2, (2,))
        self.q_f = q_f
        self.q_v = q_v
        self.gate_sigma = gate_sigma
        self.max_rejects = max_rejects
        self.reset()

    @property
    def r(self) -> np.ndarray:
        """Measurement noise variance per axis (m^2)."""
        return np.array([self._rx, self._ry])

    @r.setter
    def r(self, value: Sequence[float]) -> None:
        self._rx, self._ry = float(value[0]), float(value[1])

    @property
    def z(self) -> np.ndarray:
        """State ``[p, p', F]`` as a 3 x 2 array (a copy)."""
        return np.array([self.xs, self.ys]).T

    @property
    def p(self) -> np.ndarray:
        """Covariances as a (2, 3, 3) array (a copy)."""
        def full(c):
            return [[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]]
        return np.array([full(self.px), full(self.py)])

    @property
    def velocity(self) -> tuple[float, float]:
        """Estimated ``p'`` of both axes at the last measurement."""
        return self.xs[1], self.ys[1]

    def reset(self) -> None:
        """Uninitialised: the next measurement initialises the state."""
        self.xs = [0.0, 0.0, 0.0]
        self.ys = [0.0, 0.0, 0.0]
        self.px = [0.0] * 6
        self.py = [0.0] * 6
        self.t = -math.inf
        self.initialized = False
        self.rejects = 0

    def _init(self, t: float, x: float, y: float) -> None:
        self.xs = [x, 0.0, 0.0]
        self.ys = [y, 0.0, 0.0]
        self.px = [self._rx, 0.0, 0.0, 0.05 ** 2, 0.0, 4.0]
        self.py = [self._ry, 0.0, 0.0, 0.05 ** 2, 0.0, 4.0]
        self.t = t
        self.initialized = True
        self.rejects = 0

    def update(self, t: float, y: Sequence[float], inputs: InputHistory) -> bool:
        """Fuse the measurement ``y = (x, y)`` taken at ``t``; False if rejected."""
        return self.update_xy(t, float(y[0]), float(y[1]), inputs)

    def update_xy(self, t: float, mx: float, my: float, inputs: InputHistory) -> bool:
        """Fuse the measurement ``(mx, my)`` taken at ``t``; False if rejected."""
        if not self.initialized:
            self._init(t, mx, my)
            return True
        if t <= self.t:
            return False
        x0, x1, x2 = self.xs
        y0, y1, y2 = self.ys
        a00, a01, a02, a11, a12, a22 = self.px
        b00, b01, b02, b11, b12, b22 = self.py
        q_f, q_v = self.q_f, self.q_v
        # the pieces of inputs.pieces(self.t, t, SNAP_S), walked here without building them
        # (issue 9)
        t0 = self.t
        snap = SNAP_S if t - t0 > 2.0 * SNAP_S else 0.0
        t0s, t1s = t0 + snap, t - snap
        ts, bs, i0 = inputs._t, inputs._b, inputs._i0
        n = len(ts)
        j = n - 1  # the last change at or before t0 (t0s), then the first after it
        while j >= i0 and ts[j] > t0s:
            j -= 1
        ux, uy = bs[j] if j >= i0 else _ZERO
        j += 1
        while True:
            last = not (j < n and ts[j] <= t1s)  # the last piece ends at t, the others at ts[j]
            end = t if last else ts[j]
            if not end > t0:
                if last:
                    break
                t0 = end
                ux, uy = bs[j]
                j += 1
                continue
            h = end - t0
            c = 0.5 * h * h
            acc = x2 + ux
            x0, x1 = x0 + h * x1 + c * acc, x1 + h * acc
            acc = y2 + uy
            y0, y1 = y0 + h * y1 + c * acc, y1 + h * acc
            # (one step over the whole interval would give the same covariance to rounding, but
            # not bit for bit, and the batch engine's step per piece must stay within 1e-9)
            h2 = h * h
            h3 = h2 * h
            q00 = q_f * (h2 * h3 / 20.0)
            q01 = q_f * (h2 * h2 / 8.0)
            q02 = q_f * (h3 / 6.0)
            q11 = q_f * (h3 / 3.0)
            q12 = q_f * (h2 / 2.0)
            q22 = q_f * h
            if q_v:  # (+ 0.0 * ... adds exactly 0.0: skipped without changing a bit)
                q00 += q_v * (h3 / 3.0)
                q01 += q_v * (h2 / 2.0)
                q11 += q_v * h
            # A P A^T + Q with A = [[1, h, c], [0, 1, h], [0, 0, 1]], per axis
            m02 = a02 + h * a12 + c * a22
            m12 = a12 + h * a22
            m01 = a01 + h * a11 + c * a12
            m00 = a00 + h * a01 + c * a02
            m11 = a11 + h * a12
            a00 = m00 + h * m01 + c * m02 + q00
            a01 = m01 + h * m02 + q01
            a02 = m02 + q02
            a11 = m11 + h * m12 + q11
            a12 = m12 + q12
            a22 = a22 + q22
            m02 = b02 + h * b12 + c * b22
            m12 = b12 + h * b22
            m01 = b01 + h * b11 + c * b12
            m00 = b00 + h * b01 + c * b02
            m11 = b11 + h * b12
            b00 = m00 + h * m01 + c * m02 + q00
            b01 = m01 + h * m02 + q01
            b02 = m02 + q02
            b11 = m11 + h * m12 + q11
            b12 = m12 + q12
            b22 = b22 + q22
            if last or not end < t:
                break
            t0 = end
            ux, uy = bs[j]
            j += 1
        sx = a00 + self._rx
        sy = b00 + self._ry
        ix = mx - x0
        iy = my - y0
        g = self.gate_sigma
        # abs(ix) > g sqrt(sx) or abs(iy) > g sqrt(sy), as comparisons (-x is exact: the same
        # decisions, NaN too; a call less each)
        gx = g * _sqrt(sx)
        if ix > gx or -ix > gx or iy > (gy := g * _sqrt(sy)) or -iy > gy:
            self.rejects += 1
            if self.rejects > self.max_rejects:
                self._init(t, mx, my)
                return True
            return False
        k0, k1, k2 = a00 / sx, a01 / sx, a02 / sx
        self.xs = [x0 + k0 * ix, x1 + k1 * ix, x2 + k2 * ix]
        self.px = [a00 - k0 * a00, a01 - k0 * a01, a02 - k0 * a02,
                   a11 - k1 * a01, a12 - k1 * a02, a22 - k2 * a02]
        k0, k1, k2 = b00 / sy, b01 / sy, b02 / sy
        self.ys = [y0 + k0 * iy, y1 + k1 * iy, y2 + k2 * iy]
        self.py = [b00 - k0 * b00, b01 - k0 * b01, b02 - k0 * b02,
                   b11 - k1 * b01, b12 - k1 * b02, b22 - k2 * b02]
        self.t = t
        self.rejects = 0
        return True

    def predict_xy(self, t: float, inputs: InputHistory
                   ) -> tuple[float, float, float, float, float, float]:
        """State extrapolated to ``t``: ``(px, py, vx, vy, fx, fy)`` (no change to the filter)."""
        return predict_xy_theta(self, t, inputs)

    def predict(self, t: float, inputs: InputHistory) -> np.ndarray:
        """State ``[p, p', F]`` (3 x 2) extrapolated to time ``t`` (no change to the filter)."""
        x0, y0, x1, y1, x2, y2 = self.predict_xy(t, inputs)
        return np.array([[x0, y0], [x1, y1], [x2, y2]])


def predict_xy_theta(obs: AxisObserver, t: float, inputs: InputHistory, hf: Any = None,
                     sent: Optional[InputHistory] = None) -> tuple[float, ...]:
    """
    Return ``obs.predict_xy(t, inputs)``, with ``hf`` also ``hf.theta_at_history(t, sent)``.

    Over the pieces of ``inputs.pieces(obs.t, t)``, walked as in ``update_xy``. With a heading
    filter ``hf`` (``heading.AdaptiveHeading``) the histories must be linked (``inputs._t is
    sent._t``) and walked from one time (``obs.t == hf.t``): the pieces of both are the same,
    so they are walked once, each sum with the operations of its own function in the same
    order (the same bits; issue 9: the two walks were a tenth of the step); the heading's
    ``theta`` is then the seventh value.
    """
    x0, x1, x2 = obs.xs
    y0, y1, y2 = obs.ys
    t0 = obs.t
    with_hf = hf is not None
    if with_hf:
        x = hf.x
        th = float(x[0])
        if t0 == -math.inf:  # (predict_xy walks from there, theta_at_history does not)
            return predict_xy_theta(obs, t, inputs) + (hf.theta_at_history(t, sent),)
        if not t0 < t:  # nothing to add to either
            return x0, y0, x1, y1, x2, y2, th
        g, b = x[1], x[2]
        ws = sent._b
    elif not t > t0:
        return x0, y0, x1, y1, x2, y2
    ts, bs, i0 = inputs._t, inputs._b, inputs._i0
    n = len(ts)
    j = n - 1  # the last change at or before t0 (from the newest, as pieces)
    while j >= i0 and ts[j] > t0:
        j -= 1
    if j >= i0:
        ux, uy = bs[j]
        w = float(ws[j][1]) if with_hf else 0.0
    else:
        ux, uy = _ZERO
        w = 0.0
    j += 1
    isfinite = math.isfinite
    while True:  # the pieces up to each change after t0, then up to t
        last = not (j < n and ts[j] <= t)
        end = t if last else ts[j]
        if end > t0:
            h = end - t0
            c = 0.5 * h * h
            acc = x2 + ux
            x0, x1 = x0 + h * x1 + c * acc, x1 + h * acc
            acc = y2 + uy
            y0, y1 = y0 + h * y1 + c * acc, y1 + h * acc
            # (as theta_at_history)
            if with_hf and (isfinite(w + h) or isfinite(w) and isfinite(h)):
                th += h * (g * w + b)
        if last or not end < t:
            break
        t0 = end
        ux, uy = bs[j]
        if with_hf:
            w = float(ws[j][1])
        j += 1
    return (x0, y0, x1, y1, x2, y2, th) if with_hf else (x0, y0, x1, y1, x2, y2)


class NoiseEstimator:
    """
    Robust running estimate of the white measurement noise variance per axis.

    The second difference ``y[k+1] - 2 y[k] + y[k-1]`` of white noise of variance R has
    variance 6 R, while a smooth signal sampled at 100 Hz contributes almost nothing to it.
    The estimate is the median of the squared second differences over the last ``window``
    samples divided by the median of chi-square(1) (0.45494) and by 6, so outliers barely move
    it. Recomputed on every sample for the first 30, then every 10th. The squared differences
    are kept in two bounded deques, oldest first, and the window as it was at the last
    estimate in two sorted lists, brought up to date only when an estimate is due: the (at
    most 10) new ones appended and the list sorted (a merge of its sorted run and them), the
    ones that left the window removed by bisection (issue 9: keeping them sorted as they came
    cost more per sample, ``sorted()`` of the two windows of 198 cost 27 us in the loop at
    every 10th sample, the bisections 12 us). The median is of the same values, so the same
    numbers; a window holding a NaN is sorted as before.
    """

    CHI2_1_MEDIAN = 0.45494

    def __init__(self, window: int = 200, min_samples: int = 5) -> None:
        self.window = window
        self.min_samples = min_samples
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self._n = 0
        self._ax = self._ay = self._bx = self._by = 0.0  # the sample before last, the last
        self._m = m = max(self.window - 2, 1)
        # squared differences, oldest first: the window's m and the (at most 10) since the last
        # estimate; and the window as it was then, sorted
        self._dx: deque[float] = deque(maxlen=m + 10)
        self._dy: deque[float] = deque(maxlen=m + 10)
        self._sx: list[float] = []
        self._sy: list[float] = []
        self._k = 0  # squared differences since the last estimate
        self._nan = [False, False]  # the sorted window of an axis holds a NaN

    def update(self, y: Sequence[float]) -> np.ndarray | None:
        """Add a sample; return the new variance estimate (2,) when one was computed."""
        return self.update_xy(float(y[0]), float(y[1]))

    def update_xy(self, yx: float, yy: float) -> np.ndarray | None:
        """Add the sample ``(yx, yy)`` (floats); as ``update``."""
        r = self.update_pair(yx, yy)
        return None if r is None else np.array(r)

    def update_pair(self, yx: float, yy: float) -> tuple[float, float] | None:
        """
        Add the sample ``(yx, yy)`` (floats); return the new estimate as two floats, or None.

        ``update_xy`` without the array (the controller's: issue 9).
        """
        n = self._n + 1
        self._n = n
        if n > 2:
            dx = yx - 2.0 * self._bx + self._ax
            dy = yy - 2.0 * self._by + self._ay
            self._dx.append(dx * dx)
            self._dy.append(dy * dy)
            self._k += 1
        self._ax, self._ay, self._bx, self._by = self._bx, self._by, yx, yy
        if n >= 30 and n % 10:  # (the common case first)
            return None
        if (n if n < self.window else self.window) < self.min_samples:
            return None
        k, self._k = self._k, 0
        m = self._m
        med = []
        for a, (d, srt) in enumerate(((self._dx, self._sx), (self._dy, self._sy))):
            if k <= 10 and not self._nan[a]:
                # the sorted window brought up to date: the k new ones in (appended and
                # sorted: the sorted run and the new ones merged), the oldest out
                new = list(_islice(reversed(d), k))
                s = sum(new)  # (NaN iff one is: they are squares, never -inf)
                if s == s:  # else a NaN: sorted(), as before, while the window holds one
                    srt += new
                    srt.sort()
                    popleft = d.popleft
                    for _ in range(len(d) - m):
                        del srt[_bisect_left(srt, popleft())]
                    med.append(_median(srt))
                    continue
            while len(d) > m:  # more new ones than kept beyond the window, or a NaN: sort
                d.popleft()
            srt[:] = sorted(d)
            self._nan[a] = any(v != v for v in srt)
            med.append(_median(srt))
        c = self.CHI2_1_MEDIAN
        return max(med[0] / c / 6.0, 1e-10), max(med[1] / c / 6.0, 1e-10)


def _median(s: list[float]) -> float:
    m = len(s)
    if m % 2:
        return s[m // 2]
    return (s[m // 2 - 1] + s[m // 2]) / 2.0
