"""
Reference trajectories with analytic first and second derivatives.

Built from a plain dict, the shape a ROS 2 parameter YAML gives (``reference:`` section)::

    type: sinusoid          # sinusoid | point | circle | lemniscate | waypoints | path
    x: {offset: 0.0, amplitude: 1.0, frequency: 2.0, phase: 0.0}   # frequency in rad/s
    y: {offset: 0.0, amplitude: 1.0, frequency: 0.5, phase: 0.0}
    point: [4.0, 1.0]
    circle: {center: [0.0, 0.0], radius: 1.0, angular_speed: 0.5, phase: 0.0}
    lemniscate: {center: [0.0, 0.0], scale: 1.0, frequency: 0.5}
    waypoints: {points: [x0, y0, x1, y1, ...], speed: 0.3}

Only the section named by ``type`` is read. Every evaluation returns position, velocity and
acceleration as arrays of shape ``(2,)`` (or ``(2, n)`` for an array of times).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Mapping

import numpy as np

from .errors import ConfigError

_sin, _cos = math.sin, math.cos
REFERENCE_TYPES = ('sinusoid', 'point', 'circle', 'lemniscate', 'waypoints', 'path')


class Reference:
    """Base class: ``evaluate(t) -> (p, dp, ddp)`` in the world frame."""

    #: no trajectory yet (``AwaitingPath``); here, so that the step's check finds it at once
    awaiting = False

    def evaluate(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return position, velocity and acceleration at time ``t`` (s)."""
        raise NotImplementedError

    def evaluate_xy(self, t: float) -> tuple[float, float, float, float, float, float]:
        """Return ``(x, y, dx, dy, ddx, ddy)`` at one time ``t`` as plain floats."""
        p, dp, ddp = self.evaluate(float(t))
        return (float(p[0]), float(p[1]), float(dp[0]), float(dp[1]), float(ddp[0]),
                float(ddp[1]))

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Return the reference position at ``t``."""
        if isinstance(t, (float, int)):
            x, y = self.evaluate_xy(t)[:2]
            return np.array([x, y])
        return self.evaluate(t)[0]

    def signal_power(self, duration_s: float, ts: float = 0.01) -> np.ndarray:
        """Mean square of x and y over ``[0, duration_s]`` (MATLAB awgn 'measured' power)."""
        t = np.arange(0.0, duration_s + 0.5 * ts, ts)
        p = self.position(t)
        return np.mean(np.asarray(p) ** 2, axis=1)


@dataclass(frozen=True)
class AwaitingPath(Reference):
    """
    No path yet: the controller commands zero (``Controller`` checks ``awaiting``).

    A ``path_reference.PathReference`` replaces it when a path arrives.
    """

    awaiting = True

    def evaluate(self, t):
        """Return zeros (nothing to track)."""
        t = np.asarray(t, dtype=float)
        z = np.zeros((2,) + t.shape)
        return z, z.copy(), z.copy()


@dataclass(frozen=True)
class Sinusoid(Reference):
    """``x = ox + ax sin(wx t + phx)``, ``y = oy + ay sin(wy t + phy)`` (the paper's IV)."""

    offset: tuple[float, float] = (0.0, 0.0)
    amplitude: tuple[float, float] = (1.0, 1.0)
    frequency: tuple[float, float] = (2.0, 0.5)
    phase: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        """Keep the parameters as floats for the scalar path, with the products it takes."""
        # (a w and -a w w, as the left-to-right products a * w * c and -a * w * w * s of before
        # take them: the same bits)
        object.__setattr__(self, '_axes', tuple(
            (o, a, w, ph, a * w, -a * w * w) for o, a, w, ph in
            ((float(o), float(a), float(w), float(ph)) for o, a, w, ph in
             zip(self.offset, self.amplitude, self.frequency, self.phase))))

    def evaluate_xy(self, t):
        """Return ``(x, y, dx, dy, ddx, ddy)`` at one time ``t``."""
        (ox, ax, wx, phx, awx, aawx), (oy, ay, wy, phy, awy, aawy) = self._axes
        arg = wx * t + phx  # (once: the same number for sin and cos)
        sx = _sin(arg)
        cx = _cos(arg)
        arg = wy * t + phy
        sy = _sin(arg)
        cy = _cos(arg)
        return ox + ax * sx, oy + ay * sy, awx * cx, awy * cy, aawx * sx, aawy * sy

    def evaluate(self, t):
        """Return position, velocity and acceleration at ``t``."""
        t = np.asarray(t, dtype=float)
        o = np.asarray(self.offset).reshape((2,) + (1,) * t.ndim)
        a = np.asarray(self.amplitude).reshape((2,) + (1,) * t.ndim)
        w = np.asarray(self.frequency).reshape((2,) + (1,) * t.ndim)
        ph = np.asarray(self.phase).reshape((2,) + (1,) * t.ndim)
        arg = w * t + ph
        s, c = np.sin(arg), np.cos(arg)
        return o + a * s, a * w * c, -a * w * w * s


@dataclass(frozen=True)
class Point(Reference):
    """A fixed point (the paper's stabilisation at (4, 1))."""

    point: tuple[float, float] = (4.0, 1.0)

    def evaluate_xy(self, t):
        """Return the point with zero velocity and acceleration."""
        return float(self.point[0]), float(self.point[1]), 0.0, 0.0, 0.0, 0.0

    def evaluate(self, t):
        """Return the point with zero velocity and acceleration."""
        t = np.asarray(t, dtype=float)
        p = np.asarray(self.point, dtype=float).reshape((2,) + (1,) * t.ndim)
        p = p * np.ones((2,) + t.shape)
        return p, np.zeros_like(p), np.zeros_like(p)


@dataclass(frozen=True)
class Circle(Reference):
    """A circle of ``radius`` about ``center`` at ``angular_speed`` rad/s (counter-clockwise)."""

    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 1.0
    angular_speed: float = 0.5
    phase: float = 0.0

    def evaluate(self, t):
        """Return position, velocity and acceleration at ``t``."""
        t = np.asarray(t, dtype=float)
        w, r = self.angular_speed, self.radius
        arg = w * t + self.phase
        c, s = np.cos(arg), np.sin(arg)
        p = np.stack([self.center[0] + r * c, self.center[1] + r * s])
        dp = np.stack([-r * w * s, r * w * c])
        ddp = np.stack([-r * w * w * c, -r * w * w * s])
        return p, dp, ddp


@dataclass(frozen=True)
class Lemniscate(Reference):
    """A figure eight (Gerono): ``x = c + a sin(w t)``, ``y = c + a sin(w t) cos(w t)``."""

    center: tuple[float, float] = (0.0, 0.0)
    scale: float = 1.0
    frequency: float = 0.5

    def evaluate(self, t):
        """Return position, velocity and acceleration at ``t``."""
        t = np.asarray(t, dtype=float)
        a, w = self.scale, self.frequency
        s, c = np.sin(w * t), np.cos(w * t)
        s2, c2 = np.sin(2 * w * t), np.cos(2 * w * t)
        p = np.stack([self.center[0] + a * s, self.center[1] + 0.5 * a * s2])
        dp = np.stack([a * w * c, a * w * c2])
        ddp = np.stack([-a * w * w * s, -2.0 * a * w * w * s2])
        return p, dp, ddp


class Waypoints(Reference):
    """
    A smooth path through points: a natural cubic spline in chord length, run at ``speed``.

    The spline parameter is the cumulative chord length, so the speed along the path is close
    to ``speed`` (exactly ``speed`` on straight segments). After the last point the reference
    holds it with zero velocity.
    """

    def __init__(self, points: np.ndarray, speed: float) -> None:
        pts = np.asarray(points, dtype=float)
        self.points = pts
        self.speed = float(speed)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(seg <= 0.0):
            raise ConfigError('reference.waypoints.points: consecutive points must differ')
        self._s = np.concatenate([[0.0], np.cumsum(seg)])
        self._coef = [_natural_spline(self._s, pts[:, k]) for k in range(2)]

    @property
    def length_m(self) -> float:
        """Total chord length of the path."""
        return float(self._s[-1])

    def evaluate(self, t):
        """Return position, velocity and acceleration at ``t``."""
        t = np.asarray(t, dtype=float)
        s = np.clip(self.speed * t, 0.0, self._s[-1])
        moving = (self.speed * t < self._s[-1]) & (t >= 0.0)
        idx = np.clip(np.searchsorted(self._s, s, side='right') - 1, 0, len(self._s) - 2)
        h = s - self._s[idx]
        p, dp, ddp = [], [], []
        for a, b, c, d in self._coef:
            p.append(a[idx] + b[idx] * h + c[idx] * h ** 2 + d[idx] * h ** 3)
            dp.append((b[idx] + 2 * c[idx] * h + 3 * d[idx] * h ** 2) * self.speed * moving)
            ddp.append((2 * c[idx] + 6 * d[idx] * h) * self.speed ** 2 * moving)
        return np.stack(p), np.stack(dp), np.stack(ddp)


def _natural_spline(s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """Coefficients (a, b, c, d) per segment of the natural cubic spline through (s, y)."""
    n = len(s) - 1
    h = np.diff(s)
    m = np.zeros(n + 1)  # second derivatives; natural: zero at both ends
    if n > 1:
        a_mat = np.zeros((n - 1, n - 1))
        rhs = np.zeros(n - 1)
        for i in range(1, n):
            if i - 1 > 0:
                a_mat[i - 1, i - 2] = h[i - 1]
            a_mat[i - 1, i - 1] = 2.0 * (h[i - 1] + h[i])
            if i < n - 1:
                a_mat[i - 1, i] = h[i]
            rhs[i - 1] = 6.0 * ((y[i + 1] - y[i]) / h[i] - (y[i] - y[i - 1]) / h[i - 1])
        m[1:n] = np.linalg.solve(a_mat, rhs)
    a = y[:-1]
    b = (y[1:] - y[:-1]) / h - h * (2 * m[:-1] + m[1:]) / 6.0
    c = m[:-1] / 2.0
    d = (m[1:] - m[:-1]) / (6.0 * h)
    return a, b, c, d


def _get(d: Mapping[str, Any], key: str, prefix: str, default: Any = None) -> Any:
    if key in d:
        return d[key]
    if default is None:
        raise ConfigError(f'{prefix}.{key} is missing')
    return default


def _num(value: Any, name: str, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{name} must be a number, got {value!r}')
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f'{name} must be finite, got {value!r}')
    if positive and x <= 0.0:
        raise ConfigError(f'{name} must be > 0, got {value!r}')
    if nonneg and x < 0.0:
        raise ConfigError(f'{name} must be >= 0, got {value!r}')
    return x


def _pair(value: Any, name: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ConfigError(f'{name} must be a list of two numbers [x, y], got {value!r}')
    return (_num(value[0], name), _num(value[1], name))


def reference_from_dict(d: Mapping[str, Any], prefix: str = 'reference') -> Reference:
    """Build a reference from its parameter dict; raise ``ConfigError`` naming a bad key."""
    if not isinstance(d, Mapping):
        raise ConfigError(f'{prefix} must be a mapping, got {d!r}')
    kind = d.get('type', 'sinusoid')
    if kind not in REFERENCE_TYPES:
        raise ConfigError(
            f'{prefix}.type is {kind!r}; allowed: {", ".join(REFERENCE_TYPES)}')
    sub = d.get(kind, {}) if kind != 'sinusoid' else d
    if kind == 'sinusoid':
        axes = []
        for ax in ('x', 'y'):
            a = d.get(ax, {})
            if not isinstance(a, Mapping):
                raise ConfigError(f'{prefix}.{ax} must be a mapping, got {a!r}')
            unknown = set(a) - {'offset', 'amplitude', 'frequency', 'phase'}
            if unknown:
                raise ConfigError(f'{prefix}.{ax}.{sorted(unknown)[0]} is not a sinusoid key; '
                                  'allowed: offset, amplitude, frequency, phase')
            n = f'{prefix}.{ax}'
            axes.append((_num(a.get('offset', 0.0), n + '.offset'),
                         _num(a.get('amplitude', 1.0), n + '.amplitude'),
                         _num(a.get('frequency', 2.0 if ax == 'x' else 0.5), n + '.frequency'),
                         _num(a.get('phase', 0.0), n + '.phase')))
        o, a, w, ph = zip(*axes)
        return Sinusoid(offset=tuple(o), amplitude=tuple(a), frequency=tuple(w),
                        phase=tuple(ph))
    if kind == 'point':
        return Point(point=_pair(d.get('point', [4.0, 1.0]), f'{prefix}.point'))
    if kind == 'path':  # issue 12: nav_msgs/Path on a topic; zero command until the first one
        return AwaitingPath()
    if not isinstance(sub, Mapping):
        raise ConfigError(f'{prefix}.{kind} must be a mapping, got {sub!r}')
    n = f'{prefix}.{kind}'
    if kind == 'circle':
        return Circle(center=_pair(sub.get('center', [0.0, 0.0]), n + '.center'),
                      radius=_num(sub.get('radius', 1.0), n + '.radius', positive=True),
                      angular_speed=_num(sub.get('angular_speed', 0.5), n + '.angular_speed'),
                      phase=_num(sub.get('phase', 0.0), n + '.phase'))
    if kind == 'lemniscate':
        return Lemniscate(center=_pair(sub.get('center', [0.0, 0.0]), n + '.center'),
                          scale=_num(sub.get('scale', 1.0), n + '.scale', positive=True),
                          frequency=_num(sub.get('frequency', 0.5), n + '.frequency',
                                         positive=True))
    pts = _get(sub, 'points', n)
    if (not isinstance(pts, (list, tuple)) or len(pts) < 4 or len(pts) % 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pts)):
        raise ConfigError(f'{n}.points must be a flat list [x0, y0, x1, y1, ...] of at least '
                          f'two points, got {pts!r}')
    arr = np.asarray(pts, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f'{n}.points must be finite, got {pts!r}')
    return Waypoints(arr, _num(sub.get('speed', 0.3), n + '.speed', positive=True))
