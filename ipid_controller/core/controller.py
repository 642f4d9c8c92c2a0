"""
The controller step: the i-PID law (eq. 9) on the extended system, and two baselines.

One object, ``Controller``, is what the ROS node, the offline closed loop and the bag re-run
all call: ``step(t_now, measurement_or_None) -> StepOutput``. Everything it uses is time
stamped: the measurement carries the time it was taken, the step the time it runs; the
estimators, the v integrator and the reference clock use the real elapsed times.

Per step:

1. A new measurement (if any) is checked (finite, within ``limits.max_abs_position``, later
   than the previous one) and fused by the estimator; a rejected one changes nothing.
2. The state is estimated at ``t_apply = t_now + delay.command_s``, the time the command will
   act: the observer extrapolates over the measurement age and the command latency with the
   inputs already issued (the algebraic estimator uses its latest values as they are).
3. ``e = Y''_ref - K2 (Y'_hat - Y'_ref) - K1 (Y_hat - Y_ref)`` at ``t_apply``, and
   ``u = alpha^-1 (e - F_hat)`` (eq. 9) with ``u = [xi, omega]``; ``v`` is integrated from
   ``xi`` over the real elapsed time. Limits on xi, v and omega; the estimators are fed the
   input actually applied (anti-windup by construction). With the linearizing alpha the
   observer is fed the acceleration the applied input gives with the estimated heading and the
   true (integrated) v, ``G(theta_hat, v) u``, rather than ``alpha u`` whose ``v_min`` floor
   claims a sideways acceleration a unicycle at rest cannot have; F then holds what that
   model does not know. With the other alphas ``b = alpha u`` as in the paper.
4. For a stationary reference (a point), the gains ``gains.static_k1/k2`` and the observer
   bandwidth ``observer.q_f_static`` apply and, with
   ``hold.enabled``, a goal hold stops the robot within ``hold.tolerance_in_m`` until the
   estimate leaves ``hold.tolerance_out_m`` (as a goal checker does).

Laws: ``ipid`` (with ``controller.use_f: false`` it is classic feedback linearisation on the
same estimates), ``kanayama`` (Kanayama et al. 1990 tracking law on the same estimates).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Mapping, NamedTuple, Optional

import numpy as np

from .alpha import alpha_matrix, AlphaMode
from .differentiators import JacobiDesign
from .errors import ConfigError
from .observer import AxisObserver, InputHistory, NoiseEstimator
from .params import CONTROLLER_PARAMS, REFERENCE_PARAMS, unflatten, validate
from .references import Reference, reference_from_dict

PRESETS: dict[str, dict[str, Any]] = {
    'default': {},
    'paper': {'gains.k1': 100.0, 'gains.k2': 20.0, 'gains.static_k1': 100.0,
              'gains.static_k2': 20.0, 'hold.enabled': False, 'estimator.type': 'algebraic',
              'estimator.f_window_s': 3.0, 'alpha.mode': 'switching',
              'heading.mode': 'velocity', 'delay.command_s': 0.0},
    'feedback_linearization': {'controller.use_f': False, 'alpha.mode': 'linearizing'},
    'kanayama': {'controller.law': 'kanayama'},
}


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Measurement(NamedTuple):
    """A position measurement taken at ``stamp`` (s)."""

    stamp: float
    x: float
    y: float


@dataclass(frozen=True)
class StepOutput:
    """What one step decided, and the estimates behind it (all finite)."""

    t: float
    v: float
    omega: float
    xi: float
    # 'ok', 'waiting' (no measurement yet), 'timeout', 'invalid_time', 'reset', and (issue 12)
    # 'stopped' (stop() until start()), 'no_path' (reference.type path, no path received yet)
    status: str
    t_ref: float = 0.0
    ref_p: np.ndarray = field(default_factory=lambda: np.zeros(2))
    ref_dp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    est_p: np.ndarray = field(default_factory=lambda: np.zeros(2))
    est_dp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    theta_hat: float = 0.0
    f_hat: np.ndarray = field(default_factory=lambda: np.zeros(2))
    alpha_index: int = 0
    measurement_accepted: bool = False


@dataclass(frozen=True)
class ControllerConfig:
    """Validated controller parameters (see ``params.CONTROLLER_PARAMS``)."""

    values: Mapping[str, Any]
    reference: Reference

    @classmethod
    def from_params(cls, flat: Mapping[str, Any], preset: Optional[str] = None,
                    ignore_unknown: tuple[str, ...] = ('use_sim_time', 'measurement', 'qos',
                                                       'frame_id', 'cmd_vel', 'diagnostics')
                    ) -> 'ControllerConfig':
        """Build from a flat ``{dotted.name: value}`` dict (a node's parameters)."""
        flat = dict(flat)
        if preset is not None:
            if preset not in PRESETS:
                raise ConfigError(f'controller preset {preset!r} unknown; allowed: '
                                  f'{", ".join(PRESETS)}')
            flat.update(PRESETS[preset])
        ref_flat = {k: v for k, v in flat.items() if k.startswith('reference.')}
        rest = {k: v for k, v in flat.items() if not k.startswith('reference.')}
        values = validate(rest, CONTROLLER_PARAMS, ignore_unknown)
        ref_values = validate(ref_flat, REFERENCE_PARAMS)
        for n1, n2 in (('gains.k1', 'gains.k2'), ('gains.static_k1', 'gains.static_k2')):
            k1, k2 = values[n1], values[n2]
            if values['controller.law'] == 'ipid' and not (k1 > 0 and k2 > 0):
                raise ConfigError(f'gains: s^2 + K2 s + K1 must be Hurwitz (K1 > 0 and K2 > 0),'
                                  f' got {n1}={k1}, {n2}={k2}')
        if values['hold.tolerance_out_m'] < values['hold.tolerance_in_m']:
            raise ConfigError('hold.tolerance_out_m must be >= hold.tolerance_in_m, got '
                              f'{values["hold.tolerance_out_m"]} < '
                              f'{values["hold.tolerance_in_m"]}')
        if values['estimator.type'] == 'algebraic':  # designs raise ConfigError naming the value
            ts = 1.0 / values['rate_hz']
            JacobiDesign(1, values['estimator.window_s'], ts, values['estimator.jacobi_alpha'],
                         values['estimator.jacobi_beta'], values['estimator.n_trunc'])
            JacobiDesign(2, values['estimator.f_window_s'], ts, 2.0, 2.0, 0)
        reference = reference_from_dict(unflatten(ref_values)['reference'])
        return cls(values=values, reference=reference)

    def __getitem__(self, name: str) -> Any:
        """Parameter value by dotted name."""
        return self.values[name]


def same_reference(a: Reference, b: Reference) -> bool:
    """Whether two references are the same trajectory (same type and parameters)."""
    if type(a) is not type(b):
        return False
    va = {k: v for k, v in vars(a).items() if not k.startswith('_')}
    vb = {k: v for k, v in vars(b).items() if not k.startswith('_')}
    if va.keys() != vb.keys():
        return False
    return all(np.array_equal(np.asarray(va[k]), np.asarray(vb[k])) for k in va)


class Controller:
    """The streaming controller step (see module docstring)."""

    def __init__(self, config: ControllerConfig) -> None:
        self._read_config(config)
        c = config.values
        self.estimator_type = c['estimator.type']
        self.ts = 1.0 / c['rate_hz']
        self.observer = AxisObserver(meas_std=c['observer.meas_std'], q_f=c['observer.q_f'],
                                     q_v=c['observer.q_v'],
                                     gate_sigma=c['observer.gate_sigma'])
        self.algebraic = None
        if self.estimator_type == 'algebraic':
            from .algebraic import AlgebraicEstimator
            self.algebraic = AlgebraicEstimator(
                ts=self.ts, window_s=c['estimator.window_s'],
                f_window_s=c['estimator.f_window_s'], alpha=c['estimator.jacobi_alpha'],
                beta=c['estimator.jacobi_beta'], n_trunc=c['estimator.n_trunc'])
        self.noise = NoiseEstimator() if c['observer.meas_std_auto'] else None
        self.inputs = InputHistory()   # applied alpha*u (for the observer)
        self.commands = InputHistory()  # applied (v, omega) (for the heading)
        self.reset()

    _STATEFUL_PREFIXES = ('estimator.', 'observer.', 'rate_hz', 'heading.initial')

    def reconfigure(self, config: ControllerConfig) -> bool:
        """
        Switch to ``config`` between two steps; return True if the state was kept.

        Gains, limits, alpha and heading modes, delays and the reference take effect at the
        next step with the estimates kept. A change of an estimator setting (``estimator.*``,
        ``observer.*``, ``rate_hz``, ``heading.initial``) rebuilds the controller, which then
        restarts from its next measurement.
        """
        old = self.config.values
        kept = self._interface_state(config)  # issue 12: topic reference, stop
        stateful = any(old[k] != config.values[k] for k in old
                       if k.startswith(self._STATEFUL_PREFIXES))
        if stateful:
            self.__init__(config)
            self._restore_interface_state(kept)  # issue 12
            return False
        self._read_config(config)
        self._restore_interface_state(kept)  # issue 12
        return True

    def _read_config(self, config: ControllerConfig) -> None:
        """Take the settings that apply from the next step on, without touching the state."""
        c = config.values
        self.config = config
        self.law = c['controller.law']
        self.use_f = bool(c['controller.use_f'])
        self.k1, self.k2 = c['gains.k1'], c['gains.k2']
        self.alpha_mode = AlphaMode(c['alpha.mode'])
        self.heading_mode = c['heading.mode']
        self.reference = config.reference

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the state before the first measurement."""
        self.t_start: Optional[float] = None
        self.t_prev: Optional[float] = None
        self.last_stamp = -math.inf
        self.v = 0.0
        self.theta = float(self.config['heading.initial'])
        self.theta_t = -math.inf
        self.f_hat = np.zeros(2)
        self.holding = False
        self.timed_out = False
        self.dropped = 0
        self._init_interface_state()  # issue 12
        self._restart_estimators()

    def _restart_estimators(self) -> None:
        self.observer.reset()
        if self.noise is not None:
            self.noise.reset()
        if self.algebraic is not None:
            self.algebraic.reset()
        self.inputs.reset()
        self.commands.reset()
        self.theta_t = -math.inf
        self.v = 0.0

    # ------------------------------------------------------------------ input
    def _accept(self, m: Measurement, t_now: float) -> bool:
        c = self.config.values
        lim = c['limits.max_abs_position']
        if not (math.isfinite(m.stamp) and math.isfinite(m.x) and math.isfinite(m.y)):
            return False
        if abs(m.x) > lim or abs(m.y) > lim:
            return False
        if m.stamp <= self.last_stamp or m.stamp > t_now + 1.0:
            return False
        return True

    def _heading_update(self, stamp: float, dp: np.ndarray) -> None:
        """Fused heading: integrate the applied omega up to ``stamp``, then correct."""
        if self.theta_t == -math.inf:
            self.theta_t = stamp
            return
        h = stamp - self.theta_t
        for dur, vw in self.commands.segments(self.theta_t, stamp):
            self.theta += dur * vw[1]
        self.theta_t = stamp
        speed = math.hypot(dp[0], dp[1])
        if speed > self.config['heading.v_min']:
            v_applied = self.commands.value_at(stamp)[0]
            th_vel = math.atan2(dp[1], dp[0]) + (math.pi if v_applied < 0.0 else 0.0)
            gain = min(1.0, self.config['heading.gain'] * h)
            self.theta += gain * wrap_angle(th_vel - self.theta)
        self.theta = wrap_angle(self.theta)

    def _ingest(self, m: Measurement, t_now: float) -> bool:
        if not self._accept(m, t_now):
            self.dropped += 1
            return False
        y = np.array([m.x, m.y])
        if self.timed_out:
            self._restart_estimators()
            self.timed_out = False
        if self.algebraic is not None:
            self.algebraic.update(m.stamp, y, self.inputs)
            ok = True
        else:
            ok = self.observer.update(m.stamp, y, self.inputs)
        if not ok:
            self.dropped += 1
            return False
        if self.noise is not None:
            r = self.noise.update(y)
            if r is not None:
                self.observer.r = r
        self.last_stamp = m.stamp
        if self.t_start is None:
            self.t_start = m.stamp
        if self.heading_mode == 'fused':
            dp = (self.algebraic.dp if self.algebraic is not None else self.observer.z[1])
            self._heading_update(m.stamp, dp)
        return True

    # ------------------------------------------------------------------ step
    def _zero(self, t_now: float, status: str, accepted: bool = False) -> StepOutput:
        self.v = 0.0
        return StepOutput(t=t_now, v=0.0, omega=0.0, xi=0.0, status=status,
                          theta_hat=self.theta, measurement_accepted=accepted)

    def step(self, t_now: float, measurement: Optional[Measurement] = None) -> StepOutput:
        """Fuse ``measurement`` (if any) and return the command to send at ``t_now``."""
        if not math.isfinite(t_now) or (self.t_prev is not None and t_now < self.t_prev):
            return StepOutput(t=t_now if math.isfinite(t_now) else 0.0, v=self.v * 0.0,
                              omega=0.0, xi=0.0, status='invalid_time',
                              theta_hat=self.theta)
        accepted = self._ingest(measurement, t_now) if measurement is not None else False
        dt = 0.0 if self.t_prev is None else min(t_now - self.t_prev, 0.2)
        self.t_prev = t_now
        if self.t_start is None:
            return self._zero(t_now, 'waiting', accepted)
        if t_now - self.last_stamp > self.config['timeouts.measurement_s']:
            self.timed_out = True
            return self._zero(t_now, 'timeout', accepted)
        idle = self._idle_status(t_now)  # issue 12: stopped, or no path yet
        if idle is not None:
            return self._idle(t_now, idle, accepted)
        out = self._control(t_now, dt, accepted)
        if not (math.isfinite(out.v) and math.isfinite(out.omega)):
            self._restart_estimators()
            return self._zero(t_now, 'reset', accepted)
        return out

    def _estimate(self, t_apply: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Position, velocity, F and heading estimated at ``t_apply``."""
        if self.algebraic is not None:
            p, dp, f = self.algebraic.p, self.algebraic.dp, self.algebraic.f
        else:
            z = self.observer.predict(t_apply, self.inputs)
            p, dp, f = z[0], z[1], z[2]
        if self.heading_mode == 'velocity':
            theta = math.atan2(dp[1], dp[0])
        else:
            theta = self.theta
            if self.theta_t > -math.inf:
                for dur, vw in self.commands.segments(self.theta_t, t_apply):
                    theta += dur * vw[1]
        return p, dp, f, theta

    def _control(self, t_now: float, dt: float, accepted: bool) -> StepOutput:
        c = self.config.values
        t_apply = t_now + c['delay.command_s']
        t_ref = t_apply - (self.t_start if self.t_ref0 is None else self.t_ref0)  # issue 12
        p, dp, f, theta = self._estimate(t_apply)
        rp, rdp, rddp = self.reference.evaluate(t_ref)
        v_max, w_max, xi_max = c['limits.v_max'], c['limits.omega_max'], c['limits.xi_max']
        v_old = self.v
        static = not (np.any(rdp) or np.any(rddp))
        self.observer.q_f = c['observer.q_f_static'] if static else c['observer.q_f']
        self._update_hold(static, float(np.hypot(*(p - rp))))
        if self.holding:
            v_new, omega = 0.0, 0.0
            xi = (v_new - v_old) / dt if dt > 0 else 0.0
            a, _a_inv, idx = alpha_matrix(self.alpha_mode, theta, v_old, c['alpha.v_min'])
        elif self.law == 'kanayama':
            v_cmd, omega = self._kanayama(p, theta, rp, rdp, rddp)
            v_new = min(max(v_cmd, -v_max), v_max)
            if dt > 0:
                v_new = min(max(v_new, v_old - xi_max * dt), v_old + xi_max * dt)
            xi = (v_new - v_old) / dt if dt > 0 else 0.0
            omega = min(max(omega, -w_max), w_max)
            a, _a_inv, idx = alpha_matrix(AlphaMode.LINEARIZING, theta, v_new, c['alpha.v_min'])
        else:
            k1, k2 = ((c['gains.static_k1'], c['gains.static_k2']) if static
                      else (self.k1, self.k2))
            e = rddp - k2 * (dp - rdp) - k1 * (p - rp)
            f_used = f if self.use_f else np.zeros(2)
            a, a_inv, idx = alpha_matrix(self.alpha_mode, theta, v_old, c['alpha.v_min'])
            xi, omega = a_inv @ (e - f_used)
            xi = min(max(xi, -xi_max), xi_max)
            omega = min(max(omega, -w_max), w_max)
            v_new = min(max(v_old + xi * dt, -v_max), v_max)
            xi = (v_new - v_old) / dt if dt > 0 else 0.0
        if not (math.isfinite(v_new) and math.isfinite(omega)):
            return StepOutput(t=t_now, v=math.nan, omega=math.nan, xi=0.0, status='reset')
        self.v = v_new
        if self.alpha_mode is AlphaMode.LINEARIZING or self.law == 'kanayama':
            ct, st = math.cos(theta), math.sin(theta)
            a = np.array([[ct, -v_new * st], [st, v_new * ct]])  # G(theta_hat, v) applied
        b = a @ np.array([xi, omega])
        self.inputs.push(t_apply, b)
        self.commands.push(t_apply, np.array([v_new, omega]))
        self.f_hat = np.asarray(f, dtype=float)
        return StepOutput(t=t_now, v=float(v_new), omega=float(omega), xi=float(xi),
                          status='ok', t_ref=t_ref, ref_p=rp, ref_dp=rdp, est_p=np.array(p),
                          est_dp=np.array(dp), theta_hat=wrap_angle(theta), f_hat=self.f_hat,
                          alpha_index=idx, measurement_accepted=accepted)

    # ------------------------------------------------------------------ issue 12: references
    # from topics, stop and start. The node calls these between two steps (never during one).
    def set_reference(self, reference: Reference, t0: Optional[float] = None) -> None:
        """
        Track ``reference`` from core time ``t0`` on (None: from the next step's ``t_now``).

        It replaces the parameters' reference (a path or goal received by the node) until
        another ``set_reference`` or a change of the ``reference.*`` parameters; other
        parameter changes keep it. The estimates are kept.
        """
        self.reference = reference
        self.t_ref0 = t0
        self._origin_next_step = t0 is None
        self._topic_reference = True
        self.holding = False

    def stop(self) -> None:
        """Command zero from the next step on (status ``stopped``) until ``start``."""
        self.stopped = True

    def start(self, t0: Optional[float] = None) -> None:
        """Leave ``stop``; restart the current reference from ``t0`` (None: the next step)."""
        self.stopped = False
        self.t_ref0 = t0
        self._origin_next_step = t0 is None
        self.holding = False

    @property
    def reference_origin(self) -> Optional[float]:
        """Core time at which the reference's time is 0 (None before it is known)."""
        return self.t_start if self.t_ref0 is None else self.t_ref0

    def _init_interface_state(self) -> None:
        self.t_ref0: Optional[float] = None
        self._origin_next_step = False
        self._topic_reference = False
        self.stopped = False

    def _interface_state(self, config: ControllerConfig) -> tuple:
        """Return what ``reconfigure`` to ``config`` keeps: the topic reference, the stop."""
        keep_ref = self._topic_reference and same_reference(self.config.reference,
                                                            config.reference)
        return (keep_ref, self.reference, self.t_ref0, self._origin_next_step, self.stopped,
                self._topic_reference)

    def _restore_interface_state(self, kept: tuple) -> None:
        keep_ref, reference, t_ref0, next_step, stopped, _topic = kept
        self.stopped = stopped
        if keep_ref:
            self.reference, self.t_ref0, self._origin_next_step = reference, t_ref0, next_step
            self._topic_reference = True
        elif _topic:  # the reference parameters changed: theirs, from the next step
            self.t_ref0, self._origin_next_step, self._topic_reference = None, True, False

    def _idle_status(self, t_now: float) -> Optional[str]:
        if self._origin_next_step:
            self.t_ref0, self._origin_next_step = t_now, False
        if self.stopped:
            return 'stopped'
        if getattr(self.reference, 'awaiting', False):
            return 'no_path'
        return None

    def _idle(self, t_now: float, status: str, accepted: bool) -> StepOutput:
        """Zero command, the estimators running; stopped: the reference where start resumes it."""
        t_apply = t_now + self.config['delay.command_s']
        p, dp, f, theta = self._estimate(t_apply)
        self.v = 0.0
        self.holding = False
        self.inputs.push(t_apply, np.zeros(2))
        self.commands.push(t_apply, np.zeros(2))
        rp = self.reference.evaluate(0.0)[0] if status == 'stopped' else np.zeros(2)
        return StepOutput(t=t_now, v=0.0, omega=0.0, xi=0.0, status=status, t_ref=0.0,
                          ref_p=np.asarray(rp, dtype=float), est_p=np.array(p),
                          est_dp=np.array(dp), theta_hat=wrap_angle(theta),
                          f_hat=np.asarray(f, dtype=float), measurement_accepted=accepted)

    def _update_hold(self, static: bool, error_m: float) -> None:
        """Goal hold with hysteresis, only for a stationary reference."""
        c = self.config.values
        if not (static and c['hold.enabled']):
            self.holding = False
        elif self.holding and error_m > c['hold.tolerance_out_m']:
            self.holding = False
        elif not self.holding and error_m < c['hold.tolerance_in_m']:
            self.holding = True

    def _kanayama(self, p: np.ndarray, theta: float, rp: np.ndarray, rdp: np.ndarray,
                  rddp: np.ndarray) -> tuple[float, float]:
        c = self.config.values
        v_r = math.hypot(rdp[0], rdp[1])
        th_r = math.atan2(rdp[1], rdp[0]) if v_r > 1e-9 else theta
        w_r = ((rdp[0] * rddp[1] - rdp[1] * rddp[0]) / (v_r * v_r)) if v_r > 1e-6 else 0.0
        dx, dy = rp[0] - p[0], rp[1] - p[1]
        ct, st = math.cos(theta), math.sin(theta)
        ex, ey = ct * dx + st * dy, -st * dx + ct * dy
        eth = wrap_angle(th_r - theta)
        v = v_r * math.cos(eth) + c['kanayama.kx'] * ex
        omega = w_r + v_r * (c['kanayama.ky'] * ey + c['kanayama.ktheta'] * math.sin(eth))
        return v, omega
