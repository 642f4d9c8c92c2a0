"""
Adaptive heading: heading, turn-rate gain and bias, actuator lag and speed gain, online.

The paper measures position only; the heading of a unicycle is then the direction of its
velocity (with the sign of v). The fused heading of ``heading.mode: fused`` integrates the
commanded omega between velocity corrections, so a robot that turns at 70 % of what it is told
drifts away between corrections. This filter assumes instead that the robot turns at

    omega_true(t) = g * omega_cmd(t - L) + b   (g: turn-rate gain, b: bias, L: actuator lag)

with g, b, L unknown and slow, and moves at ``v_true = s * v_cmd`` (s: speed gain), and
estimates ``[theta, g, b, L]`` with an extended Kalman filter. Since issue 8's lag row the
controller models the actuator lag as what it is, a first-order lag of time constant L: the
commands this filter integrates (the ``sent`` history) and the observer's inputs are the sent
commands through that lag (``observer.lag_push``), applied when sent, and the law acts on the
state L later (the lead the lag needs); with ``heading.lag_source: speed`` (default) L itself
comes from ``LagIdentifier`` (the speed), written over this filter's L at every update
(its covariance entries still carry the lag's uncertainty). The pure delay of before (the
commands timed L later) gave 0.040 m at a 100 ms lag with L, g and b held at the truth, the
first-order lag 0.030 m; learned here the first-order lag's L drifts (0.27 m), from the speed
0.032 m. The filter, as scalar updates:

- predict, per command segment ``(dur, w)`` (lagged with the L of the moment):
  ``theta += (g w + b) dur``; Jacobian row ``h = (dur w, dur, -g dw)`` for (g, b, L), ``dw``
  the change of w at the segment start (a shift dL of the command time line changes the
  heading integral by ``-g dw dL``); ``P <- F P F' + Q dur`` with ``F = I + e0 h'``;
- correct (H = e0, Joseph form), when the estimated speed exceeds ``v_min`` and the commanded
  v is not ~0: the direction of the estimated velocity, plus pi when v < 0, with a standard
  deviation ``dir_std`` + ``vel_std / speed`` (+ ``turn_lag_s`` times the turn rate), but
  not for ``reverse_hold_lags`` times L after the commanded v changed sign while the
  reference moves (a robot with a lag L still moves the old way for a few L: the direction
  plus pi is then a heading off by about pi that the gate, wide at a fast turn, lets
  through, and it drags the heading and L away); when enabled and present, a measured
  heading (``measured_std``);
- L is learned from the first inlier correction at speed; g and b only after ``lock_updates``
  consecutive inliers above ``v_learn`` and while L is within ``lag_settle`` of its
  ``lag_settle_s`` forgotten mean (a lag not yet learned looks like a smaller g: learn it
  first);
- at a goal (``lag`` False, the controller's stationary reference) L is neither used nor
  learned (the three-state filter on ``[theta, g, b]``), and a zero command does not turn the
  estimate by a bias that is within ``rest_bias_sigma`` standard deviations of 0.

``s`` is a ratio of exponentially forgotten means, ``mean(|dp|) / mean(|v_cmd|)``, over the
samples where ``|v_cmd| > v_min`` (a ratio of means, not a regression, so that a lag between
command and motion biases it less). With this, the controller computes the input it wants
the robot to realise and sends ``v / s`` and ``(omega - b) / g``.

It cannot work where the velocity carries no heading: at rest and at low speed it integrates
the corrected omega only (any error in g, b stays as it was), at a reversal of v the direction
flips and is skipped below ``v_min``, and without turning (omega_cmd ~ constant) g and b are not
separable (their covariance keeps them at the prior, the sum g * omega + b is still learned).
The Jacobian's lag column is that of a delay (a shift of the lagged command), a first-order
approximation of the lag's. Pure: math only (numpy for the input arrays).

Written out on local floats (issue 9: the step's cost): the covariance, exactly symmetric, is
kept as its upper triangle ``_p = [P00, P01, P02, P03, P11, P12, P13, P22, P23, P33]`` (``p``
gives the 4 x 4), and each update is the same sequence of floating-point operations as the
loops over the 4 x 4 it replaced, so the results are bit-identical.
"""
from __future__ import annotations

from collections import deque
import math
from typing import Iterable, Optional

import numpy as np


_PI = math.pi
_ZERO = (0.0, 0.0)
_exp, _hypot, _atan2, _sqrt, _pow = math.exp, math.hypot, math.atan2, math.sqrt, math.pow
_TWO_PI = 2.0 * math.pi
_NEG_INF = -math.inf  # (one global load; ``-math.inf`` is three operations)


def _wrap(a: float) -> float:
    return (a + _PI) % _TWO_PI - _PI


class AdaptiveHeading:
    """EKF on ``[theta, g, b, L]`` plus a speed-gain ratio (see module docstring)."""

    def __init__(self, theta0: float = 0.0, v_min: float = 0.1, dir_std: float = 0.2,
                 vel_std: float = 0.05, q_theta: float = 1e-5, q_gain: float = 1e-4,
                 q_bias: float = 1e-4, gain_std0: float = 0.3, bias_std0: float = 0.3,
                 speed_window_s: float = 2.0, measured_std: float = 0.05,
                 gain_limits: tuple[float, float] = (0.5, 2.0), turn_lag_s: float = 0.05,
                 v_learn: float = 0.3, lock_updates: int = 50, lag0: float = 0.0,
                 lag_std0: float = 0.1, q_lag: float = 1e-5, lag_max: float = 0.3,
                 lag_settle: float = 0.01, lag_settle_s: float = 2.0,
                 rest_bias_sigma: float = 2.0, reverse_hold_lags: float = 3.0) -> None:
        self.theta0 = float(theta0)
        self.v_min = float(v_min)
        self.dir_std = float(dir_std)
        self.vel_std = float(vel_std)
        self.q = (float(q_theta), float(q_gain), float(q_bias), float(q_lag))
        self.p0 = (1e-4, gain_std0 ** 2, bias_std0 ** 2, lag_std0 ** 2)  # diagonal
        self.lag0 = min(max(float(lag0), 0.0), float(lag_max))
        self.lag_max = float(lag_max)
        self.lag_settle = float(lag_settle)
        self.lag_settle_s = float(lag_settle_s)
        self.rest_bias_sigma = float(rest_bias_sigma)
        self.reverse_hold_lags = float(reverse_hold_lags)
        self.speed_window_s = float(speed_window_s)
        self.measured_std = float(measured_std)
        self.gain_limits = gain_limits
        self.turn_lag_s = turn_lag_s
        self.v_learn = v_learn
        self.lost_var = 0.5 ** 2
        self.gate_sigma = 5.0
        self.gate_min_rad = 0.5
        self.outliers_to_reacquire = 25
        self.lock_updates = lock_updates
        self.reset()

    def reset(self, theta0: Optional[float] = None) -> None:
        """Back to the prior: heading ``theta0``, g = 1, b = 0, s = 1, no time yet."""
        th = self.theta0 if theta0 is None else float(theta0)
        self.x = [th, 1.0, 0.0, self.lag0]  # [theta, g, b, L]
        # P, symmetric, as its upper triangle: P00 P01 P02 P03 P11 P12 P13 P22 P23 P33
        p0 = self.p0
        self._p = [p0[0], 0.0, 0.0, 0.0, p0[1], 0.0, 0.0, p0[2], 0.0, p0[3]]
        self.t = -math.inf
        self._num = self._den = 0.5  # prior weight of s = 1: 0.5 m
        self.s = 1.0
        self._outliers = 0
        self._locked = 0
        self._w_last = math.nan
        self._lag_slow = self.lag0
        self._v_pos = True  # the sign of the last commanded v (v >= 0)
        self._rev_t = -math.inf  # when it last changed

    @property
    def dir_std(self) -> float:
        """Return the std (rad) of a velocity direction at high speed (its square is kept)."""
        return self._dir_std

    @dir_std.setter
    def dir_std(self, value: float) -> None:
        self._dir_std = value
        self._dir_var = value ** 2

    @property
    def p(self) -> list[list[float]]:
        """Covariance of ``[theta, g, b, L]`` as a 4 x 4 nested list (a copy)."""
        p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = self._p
        return [[p00, p01, p02, p03], [p01, p11, p12, p13], [p02, p12, p22, p23],
                [p03, p13, p23, p33]]

    @property
    def theta(self) -> float:
        """Heading estimate (rad) at ``self.t``."""
        return float(self.x[0])

    @property
    def gain(self) -> float:
        """Turn-rate gain g."""
        return float(self.x[1])

    @property
    def bias(self) -> float:
        """Turn-rate bias b (rad/s)."""
        return float(self.x[2])

    @property
    def lag_settled(self) -> bool:
        """Whether the lag estimate is within ``lag_settle`` of its forgotten mean."""
        return abs(self.x[3] - self._lag_slow) < self.lag_settle

    @property
    def lag(self) -> float:
        """Actuator lag L (s): the commands act as if ``L`` later than sent."""
        return float(self.x[3])

    def _reacquire(self, z: float, std: float) -> None:
        """Take ``z`` as the heading, keep g and b: the heading was lost, not informative."""
        self.x[0] = _wrap(z)
        p = self._p
        p[0] = std * std
        p[1] = p[2] = p[3] = 0.0
        self._outliers = 0
        self._locked = 0

    def _correct(self, z: float, std: float, learn: bool = True, lag: bool = True) -> None:
        """
        Correct with a heading measurement ``z`` of std ``std`` (H = e0, the Joseph form).

        ``k = P[:, 0] / S`` with ``S = P[0][0] + std^2``, with the entries of the states that
        are not learned now set to 0 (g, b before the lock and while the lag settles; L
        when ``lag`` is False); ``x += k innov``; ``P <- (I - k e0') P (I - k e0')' + std^2 k k'``,
        which for any k is ``P[i][j] - k_i P[0][j] - P[i][0] k_j + k_i k_j S``.
        """
        x = self.x
        p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = self._p
        innov = (z - x[0] + _PI) % _TWO_PI - _PI  # _wrap, inline
        r = std * std
        s = p00 + r
        if p00 > self.lost_var:  # e.g. after turning at rest: 2 pi ambiguous
            self._reacquire(z, std)
            return
        gate = self.gate_sigma * _sqrt(s)
        gate_min = self.gate_min_rad
        gate = gate_min if gate_min > gate else gate  # max(gate, gate_min)
        if innov > gate or -innov > gate:  # abs(innov) > gate (-x is exact: the same, NaN too)
            self._outliers += 1  # a reversal, a cusp: skip, unless it persists
            if self._outliers >= self.outliers_to_reacquire:
                self._reacquire(z, std)
            return
        self._outliers = 0
        # learn g and b only after lock_updates consecutive inliers at speed (not at start-up)
        lock = self.lock_updates
        if learn:  # min(self._locked + 1, lock_updates) if learn else 0
            locked = self._locked + 1
            if lock < locked:
                locked = lock
        else:
            locked = 0
        self._locked = locked
        k0, k1, k2, k3 = p00 / s, p01 / s, p02 / s, p03 / s  # k = P[:, 0] / S
        if (locked < lock  # g, b keep their P; the second: lag_settled
                or not -self.lag_settle < x[3] - self._lag_slow < self.lag_settle):  # abs
            k1 = k2 = 0.0
        if not lag:
            k3 = 0.0
        x0 = x[0] + k0 * innov
        x1 = x[1] + k1 * innov
        x2 = x[2] + k2 * innov
        x3 = x[3] + k3 * innov
        # P[i][j] - k_i P0[j] - P0[i] k_j + k_i k_j S, i <= j, P0 = P[:, 0] before
        self._p = [p00 - k0 * p00 - p00 * k0 + k0 * k0 * s,
                   p01 - k0 * p01 - p00 * k1 + k0 * k1 * s,
                   p02 - k0 * p02 - p00 * k2 + k0 * k2 * s,
                   p03 - k0 * p03 - p00 * k3 + k0 * k3 * s,
                   p11 - k1 * p01 - p01 * k1 + k1 * k1 * s,
                   p12 - k1 * p02 - p01 * k2 + k1 * k2 * s,
                   p13 - k1 * p03 - p01 * k3 + k1 * k3 * s,
                   p22 - k2 * p02 - p02 * k2 + k2 * k2 * s,
                   p23 - k2 * p03 - p02 * k3 + k2 * k3 * s,
                   p33 - k3 * p03 - p03 * k3 + k3 * k3 * s]
        lo, hi = self.gain_limits
        x1 = lo if lo > x1 else x1  # min(max(x1, lo), hi), as conditionals (cheaper, the same)
        x[1] = hi if hi < x1 else x1
        x[2] = x2
        x3 = 0.0 if 0.0 > x3 else x3  # min(max(x3, 0.0), lag_max)
        lag_max = self.lag_max
        x[3] = lag_max if lag_max < x3 else x3
        x[0] = (x0 + _PI) % _TWO_PI - _PI  # _wrap

    def theta_at(self, t: float, segments: Iterable[tuple[float, np.ndarray]]) -> float:
        """Heading extrapolated from ``self.t`` to ``t`` over ``segments`` (state unchanged)."""
        x = self.x
        th = float(x[0])
        if self.t == -math.inf:
            return th
        g, b = x[1], x[2]
        isfinite = math.isfinite
        for dur, vw in segments:
            w = float(vw[1])
            if isfinite(w) and isfinite(dur) and dur > 0.0:
                th += dur * (g * w + b)
        return th

    def theta_at_history(self, t: float, hist) -> float:
        """
        Return ``theta_at(t, hist.pieces(self.t, t))``, walking ``hist`` in place.

        ``hist``: an ``observer.InputHistory`` of ``(v, omega)``; the same pieces in the same
        order, so the same sum (issue 9: building the pieces cost more).
        """
        x = self.x
        th = float(x[0])
        t0 = self.t
        if t0 == -math.inf or not t0 < t:
            return th
        g, b = x[1], x[2]
        ts, bs, i0 = hist._t, hist._b, hist._i0
        n = len(ts)
        j = n - 1  # the last change at or before t0 (from the newest, as pieces)
        while j >= i0 and ts[j] > t0:
            j -= 1
        w = float(bs[j][1]) if j >= i0 else 0.0  # the value from t0 on
        j += 1
        isfinite = math.isfinite
        while True:  # the pieces up to each change after t0, then up to t
            last = not (j < n and ts[j] <= t)
            end = t if last else ts[j]
            if end > t0:
                dur = end - t0
                if isfinite(w + dur) or isfinite(w) and isfinite(dur):  # (as predict_history)
                    th += dur * (g * w + b)
            if last or not end < t:
                return th
            t0 = end
            w = float(bs[j][1])
            j += 1

    def update(self, stamp: float, dp: np.ndarray, v_cmd: float,
               segments: Iterable[tuple[float, np.ndarray]],
               theta_measured: Optional[float] = None, omega_cmd: float = 0.0,
               lag: bool = True) -> None:
        """
        Propagate to ``stamp`` over ``segments`` (the commands applied since ``self.t``), correct.

        ``dp``: estimated velocity at ``stamp``; ``v_cmd``: commanded v acting at ``stamp``;
        ``theta_measured``: a measured heading to fuse, or None; ``omega_cmd``: the commanded
        omega acting at ``stamp`` (the velocity direction lags the heading by about
        ``turn_lag_s`` times the turn rate); ``lag``: the segments are shifted by the lag
        estimate (the controller uses it), learn it; False: keep it. Non-finite input is
        ignored.
        """
        isfinite = math.isfinite
        if not isfinite(stamp):
            return
        if self.t == -math.inf:
            self.t = stamp
            if theta_measured is not None and isfinite(theta_measured):
                self.x[0] = _wrap(theta_measured)
            return
        h = stamp - self.t
        if h <= 0.0:
            return
        # predict: theta += (g w + b) dur per segment; the Jacobian carries the lag's column.
        # The segments are the commands as the controller timed them, already shifted by the
        # lag estimate of the moment. A change of the lag L by dL shifts the command time line
        # by dL, so the heading integral over a step changes by -g dw dL, dw the change of the
        # turn rate at the step's start: the (theta, L) entry of the step's Jacobian. lag False
        # (at a goal): the commands are not shifted by L (entry 0), the filter is the
        # three-state one on [theta, g, b], and a zero command does not turn the heading by an
        # insignificant bias (|b| within rest_bias_sigma std of 0).
        x = self.x
        x0, g, b = x[0], x[1], x[2]  # g, b do not change over the prediction
        p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = self._p
        q0, q1, q2, q3 = self.q
        w_prev = self._w_last
        isfinite = math.isfinite
        for dur, vw in segments:
            w = float(vw[1])
            if not (isfinite(w) and isfinite(dur)) or dur <= 0.0:
                continue
            if lag or w != 0.0 or vw[0] != 0.0 or b * b > self.rest_bias_sigma ** 2 * p22:
                x0 += dur * (g * w + b)
            dw = w - w_prev if lag and isfinite(w_prev) else 0.0
            w_prev = w
            # F = I + e0 h', h = (0, dur w, dur, -g dw): P <- F P F' + Q dur, i.e. with
            # u = P h: P[0][j] += u[j], P[i][0] += u[i], P[0][0] += h' P h (= h' u)
            h1, h3 = dur * w, -g * dw  # h2 = dur
            u0 = p01 * h1 + p02 * dur + p03 * h3
            u1 = p11 * h1 + p12 * dur + p13 * h3
            u2 = p12 * h1 + p22 * dur + p23 * h3
            u3 = p13 * h1 + p23 * dur + p33 * h3
            hph = u1 * h1 + u2 * dur + u3 * h3
            p00 = p00 + 2.0 * u0 + hph
            p01 = p01 + u1
            p02 = p02 + u2
            p03 = p03 + u3
            p00 += q0 * dur
            p11 += q1 * dur
            p22 += q2 * dur
            p33 += q3 * dur
        x[0] = x0
        self._p = [p00, p01, p02, p03, p11, p12, p13, p22, p23, p33]
        self._w_last = w_prev
        self.correct(stamp, h, dp, v_cmd, theta_measured, omega_cmd, lag)

    def predict_history(self, stamp: float, hist, lag: bool = True,
                        theta_measured: Optional[float] = None
                        ) -> tuple[float, tuple[float, float]]:
        """
        Propagate to ``stamp`` over ``hist`` from ``self.t``: the predict of ``update``.

        ``hist``: the ``observer.InputHistory`` of the sent ``(v, omega)``, walked in place
        (the pieces of ``hist.pieces(self.t, stamp)`` in the same order: the same bits as
        ``update`` over them; issue 9: building the pieces cost more). Returns ``(h, vw)``:
        the time since ``self.t`` (0.0 when there is nothing to correct: the first stamp,
        which starts the time, or one not later) and ``hist.value_at(stamp)``; then
        ``correct(stamp, h, dp, vw[0], theta_measured, vw[1], lag)`` when ``h > 0``
        completes ``update``. ``stamp`` must be finite.
        """
        t0 = self.t
        if t0 == -math.inf or not t0 < stamp:
            if t0 == -math.inf:
                self.t = stamp
                if theta_measured is not None and math.isfinite(theta_measured):
                    self.x[0] = _wrap(theta_measured)
            return 0.0, hist.value_at(stamp)
        return predict_linked(self, None, stamp, hist, None, lag)

    def correct(self, stamp: float, h: float, dp, v_cmd: float,
                theta_measured: Optional[float] = None, omega_cmd: float = 0.0,
                lag: bool = True) -> None:
        """Correct at ``stamp``, ``h`` after the last: the rest of ``update`` after a predict."""
        x = self.x
        isfinite = math.isfinite
        self.t = stamp
        lam_l = _exp(-h / self.lag_settle_s)
        self._lag_slow = lam_l * self._lag_slow + (1.0 - lam_l) * x[3]
        dx, dy = dp[0], dp[1]
        speed = _hypot(dx, dy)  # a float (and atan2's) for numpy scalars too
        # isfinite(speed) and isfinite(v_cmd): a finite sum has finite terms, else look at each
        ok_v = isfinite(speed + v_cmd) or isfinite(speed) and isfinite(v_cmd)
        av = abs(v_cmd)
        v_min = self.v_min
        pos = v_cmd >= 0.0
        if pos != self._v_pos and isfinite(v_cmd):  # a commanded reversal (see the docstring)
            self._v_pos = pos
            self._rev_t = stamp
        if (ok_v and speed > v_min and av > 0.5 * v_min
                and (not lag or stamp - self._rev_t >= self.reverse_hold_lags * x[3])):
            z = _atan2(dy, dx) + (_PI if v_cmd < 0.0 else 0.0)
            w = x[1] * omega_cmd + x[2] if isfinite(omega_cmd) else 0.0
            # dir_std ** 2 kept by its setter; math.pow is what ** calls for floats (the same
            # libm pow, the same bits) without the operator's dispatch (issue 9)
            std = _sqrt(self._dir_var + _pow(self.vel_std / speed, 2.0)
                        + _pow(self.turn_lag_s * w, 2.0))
            self._correct(z, std, speed > self.v_learn, lag)
        if theta_measured is not None and isfinite(theta_measured):
            self._correct(float(theta_measured), self.measured_std, lag=lag)
        if ok_v and av > v_min:
            sw = self.speed_window_s
            lam = lam_l if sw == self.lag_settle_s else _exp(-h / sw)  # the same: once
            self._num = lam * self._num + h * speed
            self._den = lam * self._den + h * av
            s, (lo, hi) = self._num / self._den, self.gain_limits
            s = lo if lo > s else s  # min(max(s, lo), hi)
            self.s = hi if hi < s else s
        # one sum is finite iff every term is (or it overflowed: then look at each term)
        if not isfinite(sum(self._p, sum(x))) and not all(
                isfinite(v) for v in x + self._p):
            th = x[0] if isfinite(x[0]) else self.theta0
            self.reset(th)
            self.t = stamp


def predict_linked(hf: AdaptiveHeading, lid: Optional['LagIdentifier'], stamp: float, sent,
                   commands, lag: bool = True) -> tuple[float, tuple[float, float]]:
    """
    Do ``hf.predict_history(stamp, sent, lag)`` and the walk of ``lid.update_history``.

    For histories of one list of change times (``sent._t is commands._t``: the controller's,
    linked) walked from one time (``hf.t == lid.t``), finite and before ``stamp``: their
    pieces are the same, so they are walked once, each filter's sums with the operations of
    its own method in the same order (the same bits; issue 9). Returns ``predict_history``'s
    ``(h, vw)``; ``lid._u`` and ``lid._y`` are brought to ``stamp``, and the caller does
    ``lid._chord(stamp, mx, my, moving, lid._u, lid._y)`` (the rest of ``update_history``).
    With ``lid`` None (``commands`` unused) it is the walk of ``predict_history`` alone.
    """
    t0 = hf.t
    with_lid = lid is not None
    ts, bs, i0 = sent._t, sent._b, sent._i0
    cs = commands._b if with_lid else None
    n = len(ts)
    j = n - 1  # the last change at or before t0 (from the newest, as pieces)
    while j >= i0 and ts[j] > t0:
        j -= 1
    if j >= i0:  # the values from t0 on
        vw = bs[j]
        u = cs[j][0] if with_lid else 0.0
    else:
        vw = _ZERO
        u = 0.0
    j += 1
    h = stamp - t0
    u_sum, ys = (lid._u, lid._y) if with_lid else (0.0, None)
    x = hf.x
    x0, g, b = x[0], x[1], x[2]  # g, b do not change over the prediction
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = hf._p
    q0, q1, q2, q3 = hf.q
    w_prev = hf._w_last
    isfinite = math.isfinite
    prev_ok = isfinite(w_prev)
    while True:  # the pieces up to each change after t0, then up to stamp
        last = not (j < n and ts[j] <= stamp)
        end = stamp if last else ts[j]
        dur = end - t0
        if end > t0:
            if with_lid:  # the lag identifier's (update_history)
                u_sum += u * dur
                q = dur * 1e12
                if q > 0.5:  # (else rounded to 0)
                    q = ((q + _RINT) - _RINT) / 1e12 if dur < 1e3 else dur
                    ql, dec = lid._last
                    if q != ql:
                        dec = lid._decays(q)
                    ys = lid._step(u, ys, dec)  # a new list
            # the heading's (predict_history); isfinite(w) and isfinite(dur): a finite sum
            # has finite terms, else look at each
            w = float(vw[1])
            if isfinite(w + dur) or isfinite(w) and isfinite(dur):
                if lag or w != 0.0 or vw[0] != 0.0 or b * b > hf.rest_bias_sigma ** 2 * p22:
                    x0 += dur * (g * w + b)
                dw = w - w_prev if lag and prev_ok else 0.0
                w_prev = w
                prev_ok = True
                h1, h3 = dur * w, -g * dw  # h2 = dur (see AdaptiveHeading.update)
                v0 = p01 * h1 + p02 * dur + p03 * h3
                v1 = p11 * h1 + p12 * dur + p13 * h3
                v2 = p12 * h1 + p22 * dur + p23 * h3
                v3 = p13 * h1 + p23 * dur + p33 * h3
                hph = v1 * h1 + v2 * dur + v3 * h3
                p00 = p00 + 2.0 * v0 + hph
                p01 = p01 + v1
                p02 = p02 + v2
                p03 = p03 + v3
                p00 += q0 * dur
                p11 += q1 * dur
                p22 += q2 * dur
                p33 += q3 * dur
        if last:
            break
        t0 = end
        vw = bs[j]
        if with_lid:
            u = cs[j][0]
        j += 1
        if not end < stamp:  # a change at stamp: its value acts there (the heading's vw)
            break
    x[0] = x0
    hf._p = [p00, p01, p02, p03, p11, p12, p13, p22, p23, p33]
    hf._w_last = w_prev
    if with_lid:
        lid._u, lid._y = u_sum, ys
    return h, vw


#: The time constants (s) the lag identifier compares: 0 to ``lag_max`` (0.3 s) by 0.02 s.
LAG_TAUS = tuple(0.02 * i for i in range(16))


#: ``(x + _RINT) - _RINT`` rounds x to an integer, half to even (as ``np.rint``), |x| < 2**51
_RINT = 6755399441055744.0


def _unrolled_fit(taus: tuple[float, ...]):
    """
    Return the chord fit's loop over ``taus`` written out (tau = 0 first), or None.

    ``fit(du, d, lam, sxx, ys, ys0, sxy, syy) -> (best, bi)``: for each tau ``i``,
    ``dc = |du - tau (y - y1)|`` (``|du|`` at tau = 0), the sums ``sxy[i] = lam sxy[i] + d dc``,
    ``syy[i] = lam syy[i] + dc^2`` updated in place, and the least ``sxx - sxy^2 / syy``
    (where ``syy > 0``) with its index, the first at a tie: the loop of ``LagIdentifier._chord``
    with the same operations in the same order (the same bits), without its per-tau
    interpretation overhead (issue 9: 3.3 -> 2.5 us of the step). Built once per set of taus.
    """
    if taus[0] != 0.0:
        return None
    fit = _FITS.get(taus)
    if fit is not None:
        return fit
    m = len(taus) - 1
    ys = ', '.join(f'y{i}' for i in range(1, m + 1)) + ','
    zs = ', '.join(f'z{i}' for i in range(1, m + 1)) + ','
    # the sums read into locals at once (a subscript per read cost more; a slice store of the
    # new ones at the end cost more than one store each: issue 9)
    ss = ', '.join(f's{i}' for i in range(m + 1)) + ','
    cs = ', '.join(f'c{i}' for i in range(m + 1)) + ','
    body = ['def fit(du, d, lam, sxx, ys, ys0, sxy, syy):',
            f'    {ys} = ys', f'    {zs} = ys0', f'    {ss} = sxy', f'    {cs} = syy',
            '    best, bi = _INF, -1', '    dc = du']
    # dc = abs(dc) only where dc is not >= 0 (a negative or a NaN): a call less at each tau,
    # the same bits (a -0.0 kept adds and squares as 0.0 does: a, b and r are the same)
    absolute = ['    if not dc >= 0.0:', '        dc = abs(dc)']
    for i in range(m + 1):
        if i:
            # the tau as a literal (repr gives the same float back)
            body.append(f'    dc = du - {taus[i]!r} * (y{i} - z{i})')
        body += absolute
        body += [f'    a = lam * s{i} + d * dc', f'    b = lam * c{i} + dc * dc',
                 f'    sxy[{i}] = a', f'    syy[{i}] = b', '    if b > 0.0:',
                 '        r = sxx - a * a / b', '        if r < best:',
                 f'            best, bi = r, {i}']
    body.append('    return best, bi')
    scope = {'_INF': math.inf}
    exec('\n'.join(body), scope)  # (generated from the template above only)
    fit = _FITS[taus] = scope['fit']
    return fit


_FITS: dict = {}


def _unrolled_decay(m: int):
    """
    Return ``step(u, ys, dec) -> [u + (y - u) * a for y, a in zip(ys, dec)]`` written out.

    For ``m`` lagged values: the same operations (the same bits) without the comprehension's
    per-element overhead (issue 9: 0.9 -> 0.5 us a piece). Built once per ``m``.
    """
    step = _DECAYS.get(m)
    if step is None:
        ys = ', '.join(f'y{i}' for i in range(m)) + ','
        dec = ', '.join(f'a{i}' for i in range(m)) + ','
        out = ', '.join(f'u + (y{i} - u) * a{i}' for i in range(m))
        scope: dict = {}
        exec(f'def step(u, ys, dec):\n    {ys} = ys\n    {dec} = dec\n    return [{out}]',
             scope)  # (generated from the template above only)
        step = _DECAYS[m] = scope['step']
    return step


_DECAYS: dict = {}


class LagIdentifier:
    """
    First-order actuator lag from the speed: which lag makes the sent v explain the motion.

    Issue 8 (a lag of 100 ms): the heading filter learns L from the direction of the estimated
    velocity, but that velocity comes from the observer, which integrates the commands through
    the same L, so a wrong L is nearly self-consistent and the heading filter's L drifts (and
    an L learned too small in the start-up transient is ruinous). This estimate uses the
    measured positions and the sent v only. For every candidate time constant ``tau`` in
    ``LAG_TAUS`` the sent v (as sent, unshifted) is passed through the first-order lag
    (exactly, per piece) and integrated; the path length the model gives over the last
    ``samples`` measurements, ``D_tau = |C_tau(t) - C_tau(t_k)|``, is compared with the
    measured chord ``D = |p(t) - p(t_k)|`` by a least-squares fit ``D ~ s_tau D_tau`` (the
    scale free: it is the speed gain) with sums forgotten over ``forget_s``; the lag is the
    ``tau`` of the least residual, refined by the parabola through it and its neighbours.
    A chord is fitted only while the reference moves and the robot turns slowly (``moving``,
    the controller's: ``heading.lag_turn_max``); the estimate is given after ``MIN_FITS``
    chords. A chord is shorter than the path by the turn over it (1 % at 0.5 rad) and the
    noise on it lengthens it on average (0.03 m on 0.2-0.6 m): both small at the default 20
    samples (0.2 s at 100 Hz). It needs the speed to change (a constant speed carries no lag);
    the start-up transient and the tracking of a curved reference make it change; it assumes
    the same lag on v and omega (the simulator's ``fault.lag_s``). Pure floats.
    """

    #: chords fitted before the estimate is given (the first few can put it at either end of
    #: ``LAG_TAUS``: 0.3 s from the first 5 chords of a start-up, a robot with no lag lost;
    #: 10 to 30 are the same on issue 8's rows; 50 is too late for a 100 ms lag's start-up)
    MIN_FITS = 20

    def __init__(self, samples: int = 20, forget_s: float = 5.0) -> None:
        self.samples = int(samples)
        self.forget_s = float(forget_s)
        self.taus = LAG_TAUS
        self._taus1 = LAG_TAUS[1:]
        self._dtau = LAG_TAUS[1] - LAG_TAUS[0]
        self._fit = _unrolled_fit(self.taus)
        self._step = _unrolled_decay(len(self._taus1))
        self.reset()

    def reset(self) -> None:
        """Forget every sample and the estimate."""
        n = len(self.taus)
        self._u = 0.0  # the integral of the sent v (the tau = 0 integral), at self.t
        self._y = [0.0] * (n - 1)  # the lagged v per tau after 0, at self.t
        self.t = -math.inf
        # (x, y, U, lagged v) of the last samples + 1 measurements, oldest first (a bounded
        # deque: the oldest dropped by the append)
        self._hist: deque[tuple[float, float, float, list[float]]] = deque(
            maxlen=self.samples + 1)
        self._sxy = [0.0] * n
        self._syy = [0.0] * n
        self._sxx = 0.0
        self.lag: Optional[float] = None
        self._fits = 0  # chords fitted since the reset
        self._last = (-1.0, [])  # the last rounded duration and its decays
        self._decay: dict[float, list[float]] = {}

    def _decays(self, q: float) -> list[float]:
        """
        Return ``exp(-q / tau)`` for the taus after 0, cached by ``q``.

        The loop steps on a grid, so a few rounded durations recur (issue 9: the exponentials
        were most of this filter's cost); a jittery clock clears the cache past 64 entries.
        """
        out = self._decay.get(q)
        if out is None:
            if len(self._decay) >= 64:
                self._decay.clear()
            out = self._decay[q] = [_exp(-q / tau) for tau in self._taus1]
        self._last = q, out
        return out

    def update(self, stamp: float, mx: float, my: float,
               segments: Iterable[tuple[float, tuple[float, float]]], moving: bool) -> None:
        """
        Integrate the sent v over ``segments`` (from ``self.t`` to ``stamp``), fit the chord.

        The integral of the lagged v is not kept: for ``y' = (u - y) / tau`` it is
        ``U - tau y`` up to a constant (``U`` the integral of ``u``), so a chord's is
        ``dU - tau dy``. For the lag (not for ``U``) a piece's duration is rounded to 1e-12 s
        (below 1000 s; the loop's clock gives 1e-15 s pieces and jitter of that size): that
        moves a chord's integral by at most ``|u - y| 5e-13`` m (not summed: ``U`` is exact
        and ``y`` forgets). The batch engine rounds the same (``np.rint``: the same bits).
        """
        u_sum, ys = self._u, self._y
        if self.t > -math.inf:
            for dur, vw in segments:
                u = vw[0]
                u_sum += u * dur
                q = dur * 1e12
                if q > 0.5:  # (else rounded to 0)
                    q = ((q + _RINT) - _RINT) / 1e12 if dur < 1e3 else dur
                    q1, dec = self._last
                    if q != q1:
                        dec = self._decays(q)
                    ys = self._step(u, ys, dec)  # a new list (as the comprehension)
            self._u, self._y = u_sum, ys
        self._chord(stamp, mx, my, moving, u_sum, ys)

    def update_history(self, stamp: float, mx: float, my: float, hist, moving: bool) -> None:
        """
        Do ``update(stamp, mx, my, hist.pieces(self.t, stamp), moving)``, walking ``hist``.

        ``hist``: an ``observer.InputHistory`` of the sent ``(v, omega)``. The same pieces in
        the same order, so the same bits (issue 9: building the pieces cost more).
        """
        u_sum, ys = self._u, self._y
        t0 = self.t
        if t0 > -math.inf and t0 < stamp:
            ts, bs, i0 = hist._t, hist._b, hist._i0
            n = len(ts)
            j = n - 1  # the last change at or before t0 (from the newest, as pieces)
            while j >= i0 and ts[j] > t0:
                j -= 1
            u = bs[j][0] if j >= i0 else 0.0  # the value from t0 on
            j += 1
            while True:  # the pieces up to each change after t0, then up to stamp
                last = not (j < n and ts[j] <= stamp)
                end = stamp if last else ts[j]
                if end > t0:
                    dur = end - t0
                    u_sum += u * dur
                    q = dur * 1e12
                    if q > 0.5:  # (else rounded to 0)
                        q = ((q + _RINT) - _RINT) / 1e12 if dur < 1e3 else dur
                        q1, dec = self._last
                        if q != q1:
                            dec = self._decays(q)
                        ys = self._step(u, ys, dec)  # a new list
                if last or not end < stamp:
                    break
                t0 = end
                u = bs[j][0]
                j += 1
            self._u, self._y = u_sum, ys
        self._chord(stamp, mx, my, moving, u_sum, ys)

    def _chord(self, stamp: float, mx: float, my: float, moving: bool, u_sum: float,
               ys: list[float]) -> None:
        """Keep the measurement at ``stamp`` with the integrals there; fit its chord if due."""
        t_last = self.t
        dt = stamp - t_last if t_last > _NEG_INF else 0.0
        self.t = stamp
        hist = self._hist
        hist.append((mx, my, u_sum, ys))  # (self._y is replaced, never changed in place)
        if len(hist) <= self.samples or not moving:
            return
        x0, y0, u0, ys0 = hist[0]
        d = _hypot(mx - x0, my - y0)
        lam = _exp(-dt / self.forget_s)
        self._sxx = sxx = lam * self._sxx + d * d
        sxy, syy = self._sxy, self._syy
        du = u_sum - u0
        if self._fit is not None:
            best, bi = self._fit(du, d, lam, sxx, ys, ys0, sxy, syy)
            i = len(sxy)
        else:
            dc = abs(du)  # tau = 0
            a = lam * sxy[0] + d * dc
            b = lam * syy[0] + dc * dc
            sxy[0] = a
            syy[0] = b
            best, bi = math.inf, -1
            if b > 0.0:
                r = sxx - a * a / b
                if r < best:
                    best, bi = r, 0
            i = 1
            for tau, y, y1 in zip(self._taus1, ys, ys0):  # one loop: cheaper than comprehensions
                dc = abs(du - tau * (y - y1))  # the chord of the tau's integral, U - tau y
                a = lam * sxy[i] + d * dc
                b = lam * syy[i] + dc * dc
                sxy[i] = a
                syy[i] = b
                if b > 0.0:
                    r = sxx - a * a / b
                    if r < best:
                        best, bi = r, i
                i += 1
        if bi < 0:
            return
        lag = self.taus[bi]
        if 0 < bi < i - 1:  # the parabola's vertex through the least residual and its neighbours
            # their residuals as in the loop (the same bits; inf where b is not > 0)
            b = syy[bi - 1]
            r0 = sxx - sxy[bi - 1] * sxy[bi - 1] / b if b > 0.0 else math.inf
            b = syy[bi + 1]
            r2 = sxx - sxy[bi + 1] * sxy[bi + 1] / b if b > 0.0 else math.inf
            den = r0 - 2.0 * best + r2
            if den > 0.0:
                lag += 0.5 * (r0 - r2) / den * self._dtau
        self._fits += 1
        if self._fits >= self.MIN_FITS:
            self.lag = lag
