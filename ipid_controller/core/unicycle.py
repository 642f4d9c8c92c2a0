"""
Unicycle kinematics, eq. (1) of the paper, and the measurement noise model.

``Unicycle`` holds the state ``(x, y, theta)`` and a piecewise-constant command ``(v, omega)``.
``advance(t)`` integrates exactly up to time ``t`` (closed form for constant v and omega), and
``set_command(v, omega)`` changes the command from the current time on, so a command that
arrives between two simulator ticks acts from its arrival time, not from the next tick.
With an actuator lag (``lag_s`` > 0) the robot's v and omega follow the (scaled) command
through a first-order lag, ``dv/dt = (v_cmd - v) / lag_s`` (same for omega): v and omega are
then integrated exactly, the pose in sub-steps of at most ``lag_s / 50`` (and 1 ms), each with
the exact mean v and omega over the sub-step.

Noise (``NoiseModel``): white Gaussian, independent per axis, either from an explicit standard
deviation or from a signal-to-noise ratio in dB with the definition of MATLAB's
``awgn(x, snr, 'measured')``::

    noise_power = signal_power / 10 ** (snr_db / 10),   std = sqrt(noise_power)

where ``signal_power`` is the mean square of the clean signal (DC included). It is either given
per axis (the scenario files give the mean square of the reference over the run, see
``Reference.signal_power``), or, if not given, measured causally as the running mean square of
the true position seen so far.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from .errors import ConfigError


def unicycle_step(state: np.ndarray, v: float, omega: float, dt: float) -> np.ndarray:
    """Exact solution of eq. (1) over ``dt`` for constant ``(v, omega)``."""
    x, y, th = state
    if abs(omega) < 1e-9:
        return np.array([x + v * dt * math.cos(th), y + v * dt * math.sin(th), th])
    th1 = th + omega * dt
    r = v / omega
    return np.array([x + r * (math.sin(th1) - math.sin(th)),
                     y - r * (math.cos(th1) - math.cos(th)), th1])


class Unicycle:
    """Unicycle with exact piecewise-constant command integration and velocity limits."""

    def __init__(self, x0: Sequence[float] = (0.0, 0.0, 0.0), t0: float = 0.0,
                 v_max: float = math.inf, omega_max: float = math.inf, v_scale: float = 1.0,
                 omega_scale: float = 1.0, omega_bias: float = 0.0, lag_s: float = 0.0) -> None:
        if v_max <= 0 or omega_max <= 0:
            raise ConfigError(f'limits must be > 0, got v_max={v_max}, omega_max={omega_max}')
        if not (math.isfinite(lag_s) and lag_s >= 0.0):
            raise ConfigError(f'fault.lag_s must be a finite number >= 0, got {lag_s!r}')
        self.lag_s = float(lag_s)
        self.x0 = np.asarray(x0, dtype=float).copy()
        self.v_max = float(v_max)
        self.omega_max = float(omega_max)
        # actuator faults: the robot does v_scale * v and omega_scale * omega + omega_bias
        self.v_scale = float(v_scale)
        self.omega_scale = float(omega_scale)
        self.omega_bias = float(omega_bias)
        self.reset(t0)

    def reset(self, t0: float = 0.0) -> None:
        """Back to the initial pose, at rest, at time ``t0``."""
        self.state = self.x0.copy()
        self.t = float(t0)
        self.v = 0.0
        self.omega = 0.0
        self.v_target = 0.0
        self.omega_target = 0.0
        self.v_cmd = 0.0
        self.omega_cmd = 0.0

    def set_command(self, v: float, omega: float) -> bool:
        """Apply ``(v, omega)`` from now on (clipped to the limits). Non-finite is ignored."""
        if not (math.isfinite(v) and math.isfinite(omega)):
            return False
        self.v_cmd, self.omega_cmd = float(v), float(omega)
        v = min(max(float(v), -self.v_max), self.v_max)
        omega = min(max(float(omega), -self.omega_max), self.omega_max)
        v_t = self.v_scale * v
        w_t = self.omega_scale * omega + self.omega_bias
        self.v_target, self.omega_target = v_t, w_t
        if self.lag_s == 0.0:
            self.v, self.omega = v_t, w_t
        return True

    def reapply_command(self) -> None:
        """Apply the last command again, e.g. after the limits changed (faults applied once)."""
        self.set_command(self.v_cmd, self.omega_cmd)

    def advance(self, t: float) -> np.ndarray:
        """Integrate up to time ``t`` (no-op if ``t`` is not later than the state time)."""
        dt = t - self.t
        if dt > 0.0:
            if self.lag_s == 0.0:
                self.state = unicycle_step(self.state, self.v, self.omega, dt)
            else:
                self._advance_lagged(dt)
            self.t = float(t)
        return self.state

    def _advance_lagged(self, dt: float) -> None:
        tau = self.lag_s
        n = max(1, int(math.ceil(dt / min(tau / 50.0, 1e-3))))
        h = dt / n
        a = math.exp(-h / tau)
        mean_frac = tau * (1.0 - a) / h  # mean of exp(-s / tau) over [0, h], over h
        for _ in range(n):
            v_mean = self.v_target + (self.v - self.v_target) * mean_frac
            w_mean = self.omega_target + (self.omega - self.omega_target) * mean_frac
            self.state = unicycle_step(self.state, v_mean, w_mean, h)
            self.v = self.v_target + (self.v - self.v_target) * a
            self.omega = self.omega_target + (self.omega - self.omega_target) * a


def snr_to_std(signal_power: float, snr_db: float) -> float:
    """Noise std for a signal of mean square ``signal_power`` at ``snr_db`` (awgn 'measured')."""
    return math.sqrt(max(signal_power, 0.0) / 10.0 ** (snr_db / 10.0))


class NoiseModel:
    """
    White Gaussian measurement noise on (x, y), seeded and reproducible.

    Parameters
    ----------
    snr_db : float or None
        Signal-to-noise ratio in dB; ``None`` (or ``std`` given) disables the SNR mode.
    signal_power : sequence of two floats or None
        Mean square of the clean x and y signals. ``None``: measured causally (running mean
        square of the true position passed to ``sample``).
    std : sequence of two floats or None
        Explicit standard deviations (m); overrides ``snr_db``.
    theta_std : float
        Standard deviation of the noise added to the heading (rad).
    seed : int
        Seed of the generator.

    """

    def __init__(self, snr_db: Optional[float] = 30.0,
                 signal_power: Optional[Sequence[float]] = None,
                 std: Optional[Sequence[float]] = None, theta_std: float = 0.0,
                 seed: int = 0) -> None:
        if std is not None:
            s = np.asarray(std, dtype=float)
            if s.shape != (2,) or not np.all(np.isfinite(s)) or np.any(s < 0):
                raise ConfigError(f'noise.std must be two finite numbers >= 0, got {std!r}')
        if signal_power is not None:
            p = np.asarray(signal_power, dtype=float)
            if p.shape != (2,) or not np.all(np.isfinite(p)) or np.any(p < 0):
                raise ConfigError('noise.signal_power must be two finite numbers >= 0, '
                                  f'got {signal_power!r}')
        if snr_db is not None and not math.isfinite(snr_db):
            raise ConfigError(f'noise.snr_db must be finite, got {snr_db!r}')
        if not math.isfinite(theta_std) or theta_std < 0:
            raise ConfigError(f'noise.theta_std must be >= 0, got {theta_std!r}')
        self.snr_db = snr_db
        self.signal_power = None if signal_power is None else np.asarray(signal_power, float)
        self.fixed_std = None if std is None else np.asarray(std, dtype=float)
        self.theta_std = float(theta_std)
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        """Restart the generator and the running power estimate."""
        self.rng = np.random.default_rng(self.seed)
        self._sum_sq = np.zeros(2)
        self._n = 0

    def std(self) -> np.ndarray:
        """Return the current standard deviation per axis."""
        if self.fixed_std is not None:
            return self.fixed_std
        if self.snr_db is None:
            return np.zeros(2)
        power = self.signal_power
        if power is None:
            power = self._sum_sq / max(self._n, 1)
        return np.sqrt(power / 10.0 ** (self.snr_db / 10.0))

    def sample(self, pose: np.ndarray, draw: Optional[np.ndarray] = None) -> np.ndarray:
        """Noisy copy of ``pose = (x, y, theta)`` (``draw``: 3 standard normals to use)."""
        self._sum_sq += pose[:2] ** 2
        self._n += 1
        n = self.rng.standard_normal(3) if draw is None else draw
        out = np.array(pose, dtype=float)
        out[:2] += n[:2] * self.std()
        out[2] += n[2] * self.theta_std
        return out
