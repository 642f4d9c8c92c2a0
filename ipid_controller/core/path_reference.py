"""
A path received as a message (``nav_msgs/Path``) as a ``Reference`` with continuous p, p', p''.

Two kinds, chosen by the poses' stamps (the node converts the message to arrays):

- **timed**: the stamps strictly increase (by at least 1 ns). Pose i is due
  ``stamp_i - stamp_0`` after the time origin (the receipt of the path). The reference is
  the natural cubic spline through ``(stamp_i - stamp_0, x_i)`` and ``(.., y_i)``: C2 in
  time (continuous position, velocity and acceleration at every knot), exactly the poses at
  their times.
- **arc length**: any other stamps (all zero, as most planners leave them). The points (each
  within 1 um of the previous one dropped) are joined by the natural cubic spline in their
  cumulative chord length ``s`` (C2 in ``s``), run along ``s(t)``: a speed profile that
  starts and ends at rest, ``speed_mps`` in between, with ramps whose acceleration rises and
  falls smoothly
  (``s'`` is the cubic smoothstep, so ``s''`` is continuous and zero at both ends and the
  peak ``|s''|`` is ``accel_mps2``). ``p' = c'(s) s'`` and ``p'' = c''(s) s'^2 + c'(s) s''``
  are then continuous too, and zero at the start. A path too short to reach ``speed_mps``
  gets the highest speed its length allows at that acceleration.

After its end (either kind) the reference is the last point with zero velocity and
acceleration: a stationary reference, so the controller's static gains and goal hold apply.
A timed path that does not end at rest has a velocity step there (the stamps said so).

``AwaitingPath`` is the reference of ``reference.type: path`` before the first path: the
controller commands zero while it is active (status ``no_path``).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional, Sequence

import numpy as np

from .references import AwaitingPath, Reference  # noqa: F401 (AwaitingPath: re-exported)


#: Longest timed path accepted (s): beyond it the spline's powers of time overflow.
MAX_DURATION_S = 1e6
#: Smallest stamp step of a timed path (s): the resolution of a ROS stamp.
MIN_STEP_S = 0.5e-9
#: Points of an arc-length path closer than this (m) to the previous one are dropped.
MIN_SPACING_M = 1e-6


class PathError(ValueError):
    """A path or goal message that cannot be followed; the message names what is wrong."""


def _spline_c2(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """
    Natural cubic spline through ``(x, y)`` (x strictly increasing): per-segment coefficients.

    Returns ``(a, b, c, d)`` with ``y = a + b h + c h^2 + d h^3`` on ``[x_i, x_{i+1}]``,
    ``h = x - x_i``. Solved with the Thomas algorithm (O(n)); natural ends (y'' = 0).
    """
    n = len(x) - 1
    h = np.diff(x)
    m = np.zeros(n + 1)  # second derivatives at the knots
    if n > 1:
        sub = h[1:n - 1].copy()  # below the diagonal, rows 1..n-2
        diag = 2.0 * (h[:-1] + h[1:])
        sup = h[1:n - 1].copy()
        rhs = 6.0 * ((y[2:] - y[1:-1]) / h[1:] - (y[1:-1] - y[:-2]) / h[:-1])
        k = n - 1
        cp = np.zeros(k)
        dp = np.zeros(k)
        cp[0] = sup[0] / diag[0] if k > 1 else 0.0
        dp[0] = rhs[0] / diag[0]
        for i in range(1, k):
            den = diag[i] - sub[i - 1] * cp[i - 1]
            cp[i] = sup[i] / den if i < k - 1 else 0.0
            dp[i] = (rhs[i] - sub[i - 1] * dp[i - 1]) / den
        sol = np.zeros(k)
        sol[-1] = dp[-1]
        for i in range(k - 2, -1, -1):
            sol[i] = dp[i] - cp[i] * sol[i + 1]
        m[1:n] = sol
    a = y[:-1].copy()
    b = (y[1:] - y[:-1]) / h - h * (2.0 * m[:-1] + m[1:]) / 6.0
    c = m[:-1] / 2.0
    d = (m[1:] - m[:-1]) / (6.0 * h)
    return a, b, c, d


class _Curve:
    """A planar C2 spline ``c(u)`` through points at parameters ``u`` (both axes)."""

    def __init__(self, u: np.ndarray, points: np.ndarray) -> None:
        self.u = u
        self.coef = [_spline_c2(u, points[:, k]) for k in range(2)]

    def at(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return c, c', c'' at ``u`` (clipped to the knot range), each of shape (2,) + u.shape."""
        u = np.clip(u, self.u[0], self.u[-1])
        idx = np.clip(np.searchsorted(self.u, u, side='right') - 1, 0, len(self.u) - 2)
        h = u - self.u[idx]
        p, dp, ddp = [], [], []
        for a, b, c, d in self.coef:
            p.append(a[idx] + b[idx] * h + c[idx] * h ** 2 + d[idx] * h ** 3)
            dp.append(b[idx] + 2.0 * c[idx] * h + 3.0 * d[idx] * h ** 2)
            ddp.append(2.0 * c[idx] + 6.0 * d[idx] * h)
        return np.stack(p), np.stack(dp), np.stack(ddp)


@dataclass(frozen=True)
class SpeedProfile:
    """
    ``s(t)`` from rest to rest over ``length_m``: smooth ramps of ``ramp_s``, cruise at ``speed``.

    On a ramp ``s' = speed * (3 tau^2 - 2 tau^3)`` with ``tau = t / ramp_s`` (mirrored at the
    end): ``s'`` and ``s''`` are continuous, zero at both ends, ``max |s''| = 1.5 speed / ramp_s``.
    """

    length_m: float
    speed: float
    ramp_s: float

    @classmethod
    def design(cls, length_m: float, speed_mps: float, accel_mps2: float) -> 'SpeedProfile':
        """Design the profile: peak speed ``speed_mps`` (less on a short path), peak |s''|."""
        ramp = 1.5 * speed_mps / accel_mps2
        if speed_mps * ramp > length_m:  # the two ramps alone would overshoot: slower
            speed_mps = math.sqrt(accel_mps2 * length_m / 1.5)
            ramp = 1.5 * speed_mps / accel_mps2
        return cls(float(length_m), float(speed_mps), float(ramp))

    @property
    def duration_s(self) -> float:
        """Time from the start to rest at the end."""
        return self.ramp_s + self.length_m / self.speed

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return s, s', s'' at ``t`` (0 before the start, the length after the end)."""
        t = np.asarray(t, dtype=float)
        v, tr, total = self.speed, self.ramp_s, self.duration_s
        up = np.clip(t / tr, 0.0, 1.0)
        down = np.clip((total - t) / tr, 0.0, 1.0)
        s_up = v * tr * (up ** 3 - 0.5 * up ** 4)
        s_down = self.length_m - v * tr * (down ** 3 - 0.5 * down ** 4)
        s_mid = 0.5 * v * tr + v * (t - tr)
        s = np.where(t <= tr, s_up, np.where(t >= total - tr, s_down, s_mid))
        ds = np.where(t <= tr, v * (3 * up ** 2 - 2 * up ** 3),
                      np.where(t >= total - tr, v * (3 * down ** 2 - 2 * down ** 3), v))
        dds = np.where(t <= tr, v / tr * (6 * up - 6 * up ** 2),
                       np.where(t >= total - tr, -v / tr * (6 * down - 6 * down ** 2), 0.0))
        outside = (t <= 0.0) | (t >= total)
        s = np.where(t <= 0.0, 0.0, np.where(t >= total, self.length_m, s))
        return s, np.where(outside, 0.0, ds), np.where(outside, 0.0, dds)


class PathReference(Reference):
    """
    A received path as a reference (see the module docstring).

    Parameters
    ----------
    points : array (n, 2)
        The poses' positions (m), n >= 2, finite.
    times_s : array (n,), optional
        Times of the poses relative to the first (strictly increasing, first 0): a timed
        path. None: followed along its arc length with ``speed_mps`` and ``accel_mps2``.
    speed_mps, accel_mps2 : float
        Cruise speed and peak acceleration along an arc-length path.

    """

    def __init__(self, points: np.ndarray, times_s: Optional[np.ndarray] = None,
                 speed_mps: float = 0.3, accel_mps2: float = 0.5) -> None:
        pts = np.asarray(points, dtype=float)
        self.timed = times_s is not None
        if self.timed:
            self.points = pts
            self.times_s = np.asarray(times_s, dtype=float)
            self._curve = _Curve(self.times_s, pts)
            self.profile: Optional[SpeedProfile] = None
            self.length_m = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
            self.duration_s = float(self.times_s[-1])
        else:
            self.points = _spaced(pts)
            self.times_s = None
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.points, axis=0),
                                                                axis=1))])
            self._curve = _Curve(s, self.points)
            self.length_m = float(s[-1])
            self.profile = SpeedProfile.design(self.length_m, speed_mps, accel_mps2)
            self.duration_s = self.profile.duration_s
        self.end = self.points[-1].copy()

    def evaluate(self, t):
        """Return position, velocity and acceleration at ``t`` (s after the time origin)."""
        t = np.asarray(t, dtype=float)
        done = t >= self.duration_s
        end = self.end.reshape((2,) + (1,) * t.ndim)
        if self.timed:
            c, dc, ddc = self._curve.at(t)
            moving = (t >= 0.0) & ~done
            return np.where(done, end, c), dc * moving, ddc * moving
        s, ds, dds = self.profile.at(t)
        c, dc, ddc = self._curve.at(s)
        return np.where(done, end, c), dc * ds, ddc * ds ** 2 + dc * dds

    def describe(self) -> str:
        """One line for the log: kind, poses, length, duration and the end point."""
        kind = ('timed' if self.timed
                else f'along its arc length at {self.profile.speed:.3g} m/s')
        return (f'{len(self.points)} poses, {kind}, {self.length_m:.2f} m in '
                f'{self.duration_s:.2f} s, ending at ({self.end[0]:.3f}, {self.end[1]:.3f})')


def _spaced(pts: np.ndarray) -> np.ndarray:
    """Drop each point within ``MIN_SPACING_M`` (per axis) of the last one kept."""
    kept = [pts[0]]
    for q in pts[1:]:
        if float(np.max(np.abs(q - kept[-1]))) > MIN_SPACING_M:
            kept.append(q)
    return np.asarray(kept)


def path_from_poses(stamps_s: Sequence[float], xy: np.ndarray, speed_mps: float,
                    accel_mps2: float) -> PathReference:
    """
    Validate a received path and build its reference; raise ``PathError`` naming the problem.

    Parameters
    ----------
    stamps_s : sequence of float
        The poses' header stamps (s); strictly increasing makes a timed path.
    xy : array (n, 2)
        The poses' positions (m).
    speed_mps, accel_mps2 : float
        For a path without increasing stamps (``reference.path.*``).

    Returns
    -------
    PathReference
        The reference, its time origin being the receipt of the path.

    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    stamps = np.asarray(stamps_s, dtype=float).reshape(-1)
    if len(xy) < 2:
        raise PathError(f'path has {len(xy)} pose{"s" if len(xy) != 1 else ""}; at least 2 '
                        'are needed')
    bad = np.flatnonzero(~np.all(np.isfinite(xy), axis=1))
    if bad.size:
        i = int(bad[0])
        raise PathError(f'path pose {i} is not finite: ({xy[i, 0]}, {xy[i, 1]})')
    timed = len(stamps) == len(xy) and np.all(np.isfinite(stamps)) and np.all(
        np.diff(stamps) >= MIN_STEP_S)
    if timed:
        span = stamps[-1] - stamps[0]
        if span > MAX_DURATION_S:
            raise PathError(f'path stamps span {span:.6g} s; a timed path may last at most '
                            f'{MAX_DURATION_S:g} s')
        return PathReference(xy, stamps - stamps[0])
    if len(_spaced(xy)) < 2:
        raise PathError(f'path poses are all within {MIN_SPACING_M:g} m of the same point and '
                        'not timed: nothing to follow')
    return PathReference(xy, None, speed_mps, accel_mps2)


def check_goal(x: float, y: float) -> np.ndarray:
    """Return the goal ``[x, y]``; raise ``PathError`` if it is not finite."""
    if not (math.isfinite(x) and math.isfinite(y)):
        raise PathError(f'goal is not finite: ({x}, {y})')
    return np.array([float(x), float(y)])
