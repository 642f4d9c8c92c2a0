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

Heading (``heading.mode``): ``adaptive`` (default, ``heading.AdaptiveHeading``: heading,
turn-rate gain g and bias b, actuator lag L, speed gain s estimated online; while the
reference moves the command sent is ``(v / s, (omega - b) / g)``, so the robot does what the
law asked, L is added to ``delay.command_s`` as the latency predicted over, and the inputs the
observer and the heading integrate are the commands through a first-order lag of L (pushed at
``delay.command_s``: ``observer.lag_push``), L from the speed (``heading.LagIdentifier``,
``heading.lag_source``); with
``heading.use_measured`` the measurement's heading is fused too), ``fused`` (the integrated
commanded omega corrected towards the velocity direction; unchanged) or ``velocity``.

Laws: ``ipid`` (with ``controller.use_f: false`` it is classic feedback linearisation on the
same estimates), ``kanayama`` (Kanayama et al. 1990 tracking law on the same estimates).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Mapping, NamedTuple, Optional

import numpy as np

from .alpha import alpha_entries, AlphaMode
from .errors import ConfigError
from .heading import AdaptiveHeading, LagIdentifier, predict_linked
from .modes import ControlLaw, EstimatorType, HeadingMode, Status
from .observer import (AxisObserver, InputHistory, lag_push, link_histories, NoiseEstimator,
                       predict_xy_theta, push_linked, unlink_histories)
from .params import (check_known, CONTROLLER_NODE_PARAMS, CONTROLLER_PARAMS, is_ros_builtin,
                     REFERENCE_PARAMS, unflatten, validate)
from .references import Reference, reference_from_dict

Pair = tuple[float, float]

#: Named controller settings (names: ``params.PRESET_NAMES``), applied as defaults.
PRESETS: dict[str, dict[str, Any]] = {
    'default': {},
    'paper': {'gains.k1': 100.0, 'gains.k2': 20.0, 'gains.static_k1': 100.0,
              'gains.static_k2': 20.0, 'hold.enabled': False, 'estimator.type': 'algebraic',
              'estimator.f_window_s': 3.0, 'alpha.mode': 'switching',
              'heading.mode': 'velocity', 'delay.command_s': 0.0},
    'paper_fused_heading': {'gains.k1': 100.0, 'gains.k2': 20.0, 'gains.static_k1': 100.0,
                            'gains.static_k2': 20.0, 'hold.enabled': False,
                            'estimator.type': 'algebraic', 'estimator.f_window_s': 3.0,
                            'alpha.mode': 'switching', 'heading.mode': 'fused',
                            'delay.command_s': 0.0},
    'feedback_linearization': {'controller.use_f': False, 'alpha.mode': 'linearizing'},
    # the lag from the speed (heading.lag_source speed) as the default's; the heading filter's
    # own lag went wrong from Kanayama's start-up transients (it was held at 0 here: then 0.72
    # m at a 100 ms lag in bench_faults, 0.033 m with the lag from the speed)
    'kanayama': {'controller.law': 'kanayama'},
}
NODE_NAMES = frozenset(s.name for s in CONTROLLER_NODE_PARAMS)


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Measurement(NamedTuple):
    """A position measurement taken at ``stamp`` (s), with an optional heading (NaN: none)."""

    stamp: float
    x: float
    y: float
    theta: float = math.nan


@dataclass(frozen=True)
class StepOutput:
    """
    What one step decided, and the estimates behind it (all finite).

    ``ref_p``, ``ref_dp``, ``est_p``, ``est_dp`` and ``f_hat`` read as (2,) arrays. A step that
    controls (``Controller._control``) keeps them as ten floats and builds the arrays when one
    of them is first read (issue 9: one array and five views were a tenth of the step, and
    the node and the offline loop want the floats): ``xy()`` gives the floats without them.
    """

    t: float
    v: float
    omega: float
    xi: float
    # a core.modes.Status (a str: 'ok', 'waiting', 'timeout', 'invalid_time', 'reset',
    # 'stopped', 'no_path'; each documented there)
    status: Status
    t_ref: float = 0.0
    ref_p: np.ndarray = field(default_factory=lambda: np.zeros(2))
    ref_dp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    est_p: np.ndarray = field(default_factory=lambda: np.zeros(2))
    est_dp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    theta_hat: float = 0.0
    f_hat: np.ndarray = field(default_factory=lambda: np.zeros(2))
    alpha_index: int = 0
    measurement_accepted: bool = False

    def xy(self) -> tuple[float, float, float, float, float, float, float, float, float,
                          float]:
        """Return ``ref_p``, ``ref_dp``, ``est_p``, ``est_dp`` and ``f_hat`` as ten floats."""
        xy = self.__dict__.get('_xy')
        if xy is None:  # built with the arrays
            return tuple(float(a[i]) for a in (self.ref_p, self.ref_dp, self.est_p, self.est_dp,
                                               self.f_hat) for i in (0, 1))
        return xy

    def __getattr__(self, name: str) -> np.ndarray:
        """Build the five arrays from the ten floats on the first read of one (see above)."""
        d = self.__dict__  # (only attributes not found otherwise come here)
        xy = d.get('_xy')
        if xy is None or name not in _XY_FIELDS or name in d:
            raise AttributeError(f'{type(self).__name__!r} object has no attribute {name!r}')
        buf = np.array(xy)  # views of one array, as they were built before
        d['ref_p'], d['ref_dp'], d['est_p'], d['est_dp'], d['f_hat'] = (
            buf[0:2], buf[2:4], buf[4:6], buf[6:8], buf[8:10])
        return d[name]


_XY_FIELDS = frozenset(('ref_p', 'ref_dp', 'est_p', 'est_dp', 'f_hat'))
_new_object = object.__new__
_PI = math.pi
_TWO_PI = 2.0 * math.pi
_isfinite, _cos, _sin, _exp = math.isfinite, math.cos, math.sin, math.exp
_NEG_INF = -math.inf  # (one global load; ``-math.inf`` is three operations)
# enum members bound once: reading ``AlphaMode.LINEARIZING`` goes through the enum class's
# attribute lookup, 0.15 us each, five or six per step (issue 9); the same objects
_LINEARIZING = AlphaMode.LINEARIZING
_KANAYAMA = ControlLaw.KANAYAMA
_OK = Status.OK
_FUSED = HeadingMode.FUSED
_VELOCITY = HeadingMode.VELOCITY


@dataclass(frozen=True)
class ControllerConfig:
    """Validated controller parameters (see ``params.CONTROLLER_PARAMS``)."""

    values: Mapping[str, Any]
    reference: Reference

    @classmethod
    def from_params(cls, flat: Mapping[str, Any], preset: Optional[str] = None
                    ) -> 'ControllerConfig':
        """
        Build from a flat ``{dotted.name: value}`` dict (a node's parameters or a file section).

        The one rule for presets, the node's: the preset (``preset``, else the
        ``controller.preset`` key of ``flat``; '' or None: none) gives defaults, and the keys of
        ``flat`` override them. The controller node's own keys (``CONTROLLER_NODE_PARAMS``:
        ``measurement.*``, ``controller.preset``) are checked and set aside, rclpy's
        (``use_sim_time``, ...) passed over; any other name is an error. An integer given for
        a float is taken as that float.
        """
        flat = dict(flat)
        node = check_known({k: flat.pop(k) for k in list(flat) if k in NODE_NAMES},
                           CONTROLLER_NODE_PARAMS)
        for k in [k for k in flat if is_ros_builtin(k)]:
            del flat[k]
        name = preset if preset is not None else node.get('controller.preset', '')
        if name:
            if name not in PRESETS:
                raise ConfigError(f'controller preset {name!r} unknown; allowed: '
                                  f'{", ".join(PRESETS)}')
            flat = {**PRESETS[name], **flat}
        ref_flat = {k: v for k, v in flat.items() if k.startswith('reference.')}
        rest = {k: v for k, v in flat.items() if not k.startswith('reference.')}
        values = validate(rest, CONTROLLER_PARAMS)
        ref_values = validate(ref_flat, REFERENCE_PARAMS)
        for n1, n2 in (('gains.k1', 'gains.k2'), ('gains.static_k1', 'gains.static_k2')):
            k1, k2 = values[n1], values[n2]
            if values['controller.law'] == ControlLaw.IPID and not (k1 > 0 and k2 > 0):
                raise ConfigError(f'gains: s^2 + K2 s + K1 must be Hurwitz (K1 > 0 and K2 > 0),'
                                  f' got {n1}={k1}, {n2}={k2}')
        if values['hold.tolerance_out_m'] < values['hold.tolerance_in_m']:
            raise ConfigError('hold.tolerance_out_m must be >= hold.tolerance_in_m, got '
                              f'{values["hold.tolerance_out_m"]} < '
                              f'{values["hold.tolerance_in_m"]}')
        if values['heading.use_measured'] and values['heading.mode'] != HeadingMode.ADAPTIVE:
            raise ConfigError('heading.use_measured needs heading.mode adaptive, got '
                              f'heading.mode={values["heading.mode"]!r}')
        # designs raise ConfigError naming the value
        if values['estimator.type'] == EstimatorType.ALGEBRAIC:
            # (imported here, as __init__ imports the algebraic estimator: the default
            # estimator does without the differentiators module, a 1.3 ms import)
            from .differentiators import JacobiDesign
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
        self.estimator_type = EstimatorType(c['estimator.type'])
        self.ts = 1.0 / c['rate_hz']
        self.observer = AxisObserver(meas_std=c['observer.meas_std'], q_f=c['observer.q_f'],
                                     q_v=c['observer.q_v'],
                                     gate_sigma=c['observer.gate_sigma'])
        self.algebraic = None
        if self.estimator_type == EstimatorType.ALGEBRAIC:
            from .algebraic import AlgebraicEstimator
            self.algebraic = AlgebraicEstimator(
                ts=self.ts, window_s=c['estimator.window_s'],
                f_window_s=c['estimator.f_window_s'], alpha=c['estimator.jacobi_alpha'],
                beta=c['estimator.jacobi_beta'], n_trunc=c['estimator.n_trunc'])
        self.noise = NoiseEstimator() if c['observer.meas_std_auto'] else None
        self.inputs = InputHistory()   # applied alpha*u (for the observer)
        self.commands = InputHistory()  # applied (v, omega) (for the heading)
        self.heading_filter = AdaptiveHeading(
            theta0=c['heading.initial'], v_min=c['heading.v_min'], dir_std=c['heading.dir_std'],
            vel_std=c['heading.vel_std'], q_theta=c['heading.q_theta'],
            q_gain=c['heading.q_gain'], q_bias=c['heading.q_bias'],
            gain_std0=c['heading.gain_std0'], bias_std0=c['heading.bias_std0'],
            speed_window_s=c['heading.speed_window_s'], measured_std=c['heading.measured_std'],
            lag0=c['heading.actuator_lag_s'], lag_std0=c['heading.lag_std0'],
            q_lag=c['heading.q_lag'])
        self.sent = InputHistory()  # (v, omega) sent to the robot (adaptive heading), lagged
        self.lag_id = LagIdentifier(c['heading.lag_samples'], c['heading.lag_forget_s'])
        self.reset()

    _STATEFUL_PREFIXES = ('estimator.', 'observer.', 'rate_hz', 'heading.initial',
                          'heading.dir_std', 'heading.vel_std', 'heading.q_',
                          'heading.gain_std0', 'heading.bias_std0', 'heading.speed_window_s',
                          'heading.measured_std', 'heading.v_min', 'heading.actuator_lag_s',
                          'heading.lag_std0', 'heading.lag_samples', 'heading.lag_forget_s')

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
        self.law = ControlLaw(c['controller.law'])
        self.use_f = bool(c['controller.use_f'])
        self.k1, self.k2 = c['gains.k1'], c['gains.k2']
        self.alpha_mode = AlphaMode(c['alpha.mode'])
        self.heading_mode = HeadingMode(c['heading.mode'])
        self.reference = config.reference
        # the values the step reads, read once here (a dict lookup each was a tenth of a step)
        self._adaptive = self.heading_mode == HeadingMode.ADAPTIVE
        self._use_measured = bool(c['heading.use_measured'])
        self._compensate_on = bool(c['heading.compensate'])
        self._lag_speed = c['heading.lag_source'] == 'speed'
        self._lag_turn_max = c['heading.lag_turn_max']
        self._delay = c['delay.command_s']
        self._timeout = c['timeouts.measurement_s']
        self._max_abs = c['limits.max_abs_position']
        self._v_max, self._w_max = c['limits.v_max'], c['limits.omega_max']
        self._xi_max = c['limits.xi_max']
        self._alpha_v_min = c['alpha.v_min']
        self._static_k = (c['gains.static_k1'], c['gains.static_k2'])
        self._moving_k = (self.k1, self.k2)
        self._is_kanayama = self.law == _KANAYAMA
        # the applied acceleration from G(theta_hat, v) (linearizing alpha, or kanayama's)
        self._g_applied = self.alpha_mode is _LINEARIZING or self._is_kanayama
        self._kanayama_k = (c['kanayama.kx'], c['kanayama.ky'], c['kanayama.ktheta'])
        self._q_f, self._q_f_static = c['observer.q_f'], c['observer.q_f_static']
        self._hold = (bool(c['hold.enabled']), c['hold.tolerance_in_m'],
                      c['hold.tolerance_out_m'])

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the state before the first measurement."""
        self.t_start: Optional[float] = None
        self.t_prev: Optional[float] = None
        self.last_stamp = -math.inf
        self._static = True
        self.v = 0.0
        self.theta = float(self.config['heading.initial'])
        self.theta_t = -math.inf
        self._f_xy = (0.0, 0.0)  # F estimated by the last step that controlled (f_hat)
        self.holding = False
        self.timed_out = False
        self.dropped = 0
        self.heading_filter.reset(self.theta)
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
        self.sent.reset()
        # pushed at the same times (issue 9): one list of times, until a step pushes only
        # inputs and commands (a heading mode other than adaptive)
        link_histories(self.inputs, self.commands, self.sent)
        self._linked = True
        self.lag_id.reset()
        # the first-order lag of the inputs pushed (observer, sent): lag_push's states
        self._lag_in = [-math.inf, 0.0, 0.0, 0.0, 0.0]
        self._lag_sent = [-math.inf, 0.0, 0.0, 0.0, 0.0]
        self.heading_filter.t = -math.inf  # keeps heading, gains and bias
        self.theta_t = -math.inf
        self.v = 0.0

    # ------------------------------------------------------------------ input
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
        stamp, mx, my, m_theta = m
        isfinite = math.isfinite
        lim = self._max_abs  # accept: finite, within the limits, later, not in the future
        if (not (isfinite(stamp + mx + my)  # (finite terms: else look at each)
                 or isfinite(stamp) and isfinite(mx) and isfinite(my))
                or mx > lim or -mx > lim or my > lim or -my > lim  # abs(mx) > lim, ...
                or stamp <= self.last_stamp or stamp > t_now + 1.0):
            self.dropped += 1
            return False
        if self.timed_out:
            self._restart_estimators()
            self.timed_out = False
        if self.algebraic is not None:
            self.algebraic.update(stamp, np.array([mx, my]), self.inputs)
            ok = True
        else:
            ok = self.observer.update_xy(stamp, mx, my, self.inputs)
        if not ok:
            self.dropped += 1
            return False
        if self.noise is not None:
            r = self.noise.update_pair(mx, my)  # (update_xy's floats)
            if r is not None:
                self.observer.r = r
        self.last_stamp = stamp
        if self.t_start is None:
            self.t_start = stamp
        if self._adaptive:
            if self.algebraic is not None:
                dp = self.algebraic.dp
            else:
                obs = self.observer
                dp = (obs.xs[1], obs.ys[1])  # obs.velocity
            hf = self.heading_filter
            moving = not self._static
            theta_m = m_theta if self._use_measured else None
            # hf.update(stamp, dp, vw[0], sent.pieces(hf.t, stamp), theta_m, vw[1], moving)
            # with vw = sent.value_at(stamp), as its predict (which does not read L) and its
            # correct, the lag identifier's update between them (the same bits, issue 9)
            lid = self.lag_id
            # L from the speed (LagIdentifier), over the commands as sent; a chord only while
            # the reference moves and the robot turns slower than heading.lag_turn_max (the
            # chord of a fast turn is shorter than the path: at 10 rad/s over 0.2 s by 16 %)
            t_h, sent = hf.t, self.sent
            if (self._lag_speed and t_h == lid.t and _NEG_INF < t_h < stamp
                    and sent._t is self.commands._t):  # the two walks in one (linked)
                h, vw = predict_linked(hf, lid, stamp, sent, self.commands, moving)
                turn_max = self._lag_turn_max  # abs(vw[1]) < turn_max, as comparisons
                lid._chord(stamp, mx, my, moving and -turn_max < vw[1] < turn_max, lid._u,
                           lid._y)  # (the rest of lid.update_history)
                if lid.lag is not None:
                    hf.x[3] = lid.lag
            else:
                h, vw = hf.predict_history(stamp, sent, moving, theta_m)
                if self._lag_speed:
                    lid.update_history(stamp, mx, my, self.commands,
                                       moving and abs(vw[1]) < self._lag_turn_max)
                    if lid.lag is not None:
                        hf.x[3] = lid.lag
            if h > 0.0:
                hf.correct(stamp, h, dp, vw[0], theta_m, vw[1], moving)
            if self._lag_speed and lid.lag is not None:  # (not the heading filter's own)
                hf.x[3] = lid.lag
            self.theta = float(hf.x[0])  # hf.theta
        elif self.heading_mode == _FUSED:
            dp = (self.algebraic.dp if self.algebraic is not None else self.observer.velocity)
            self._heading_update(stamp, dp)
        return True

    # ------------------------------------------------------------------ step
    def _zero(self, t_now: float, status: str, accepted: bool = False) -> StepOutput:
        self.v = 0.0
        return StepOutput(t=t_now, v=0.0, omega=0.0, xi=0.0, status=status,
                          theta_hat=self.theta, measurement_accepted=accepted)

    def step(self, t_now: float, measurement: Optional[Measurement] = None) -> StepOutput:
        """Fuse ``measurement`` (if any) and return the command to send at ``t_now``."""
        if not _isfinite(t_now) or (self.t_prev is not None and t_now < self.t_prev):
            return StepOutput(t=t_now if math.isfinite(t_now) else 0.0, v=self.v * 0.0,
                              omega=0.0, xi=0.0, status=Status.INVALID_TIME,
                              theta_hat=self.theta)
        accepted = self._ingest(measurement, t_now) if measurement is not None else False
        t_prev = self.t_prev
        if t_prev is None:
            dt = 0.0
        else:  # min(t_now - t_prev, 0.2)
            dt = t_now - t_prev
            dt = 0.2 if 0.2 < dt else dt
        self.t_prev = t_now
        if self.t_start is None:
            return self._zero(t_now, Status.WAITING, accepted)
        if t_now - self.last_stamp > self._timeout:
            self.timed_out = True
            return self._zero(t_now, Status.TIMEOUT, accepted)
        if (self._origin_next_step or self.stopped
                or getattr(self.reference, 'awaiting', False)):
            idle = self._idle_status(t_now)  # issue 12: stopped, or no path yet
            if idle is not None:
                return self._idle(t_now, idle, accepted)
        out = self._control(t_now, dt, accepted)
        if out is None:  # the law's v or omega not finite
            self._restart_estimators()
            return self._zero(t_now, Status.RESET, accepted)
        return out

    def _latency(self) -> float:
        """
        Time from now until a command acts: ``delay.command_s``, plus the estimated lag.

        The lag (``AdaptiveHeading.lag``) is added only while the reference moves (the law then
        acts on the state and the reference ``delay.command_s + lag`` ahead; the step's
        ``t_ref``, ``ref_p`` and ``ref_dp`` stay those at ``delay.command_s``, the time the node
        stamps them with, while ``est_p``, ``est_dp`` and ``theta_hat`` are the estimates the
        law used); at a goal
        the estimates are not used on the command (as with the compensation), so that a lag
        learned wrongly while turning in place does not move the robot away from its goal.
        """
        if self._adaptive and not self._static:
            return self._delay + self.heading_filter.x[3]
        return self._delay

    def _estimate(self, t_apply: float) -> tuple[Pair, Pair, Pair, float]:
        """Position, velocity, F (each ``(x, y)``) and heading estimated at ``t_apply``."""
        if self.algebraic is not None:
            a = self.algebraic
            p, dp, f = ((float(a.p[0]), float(a.p[1])), (float(a.dp[0]), float(a.dp[1])),
                        (float(a.f[0]), float(a.f[1])))
        else:
            px, py, vx, vy, fx, fy = self.observer.predict_xy(t_apply, self.inputs)
            p, dp, f = (px, py), (vx, vy), (fx, fy)
        if self.heading_mode == _VELOCITY:
            theta = math.atan2(dp[1], dp[0])
        elif self._adaptive:
            theta = self.heading_filter.theta_at_history(t_apply, self.sent)
        else:
            theta = self.theta
            if self.theta_t > -math.inf:
                for dur, vw in self.commands.segments(self.theta_t, t_apply):
                    theta += dur * vw[1]
        return p, dp, f, theta

    def _control(self, t_now: float, dt: float, accepted: bool) -> Optional[StepOutput]:
        """Run the law at ``t_now``; None if its v or omega is not finite (nothing changed)."""
        was_static = self._static
        hf = self.heading_filter
        delay, adaptive = self._delay, self._adaptive
        latency = delay + hf.x[3] if adaptive and not was_static else delay  # _latency()
        t_apply = t_now + latency
        t0 = t_now + delay  # when the command is applied: pushed there, lagged by L
        origin = self.t_start if self.t_ref0 is None else self.t_ref0  # issue 12
        t_ref = t_apply - origin
        if adaptive and self.algebraic is None:  # _estimate, inline
            obs, inputs, sent = self.observer, self.inputs, self.sent
            if obs.t == hf.t and inputs._t is sent._t:  # one walk for both (linked)
                px, py, vx, vy, fx, fy, theta = predict_xy_theta(obs, t_apply, inputs, hf, sent)
            else:
                px, py, vx, vy, fx, fy = obs.predict_xy(t_apply, inputs)
                theta = hf.theta_at_history(t_apply, sent)
        else:
            p, dp, f, theta = self._estimate(t_apply)
            px, py = p
            vx, vy = dp
            fx, fy = f
        rp = self.reference.evaluate_xy(t_ref)
        rpx, rpy, rvx, rvy, rax, ray = rp
        v_max, w_max, xi_max = self._v_max, self._w_max, self._xi_max
        v_old = self.v
        static = not (rvx or rvy or rax or ray)
        self._static = static
        self.observer.q_f = self._q_f_static if static else self._q_f
        if static or self.holding:  # else _update_hold sets holding False: it is
            self._update_hold(static, math.hypot(px - rpx, py - rpy))
        mode = self.alpha_mode  # the alpha computed below
        if self.holding:
            v_new, omega = 0.0, 0.0
            xi = (v_new - v_old) / dt if dt > 0 else 0.0
            a, _a_inv, idx = alpha_entries(mode, theta, v_old, self._alpha_v_min)
        elif self._is_kanayama:
            v_cmd, omega = self._kanayama((px, py), theta, rp[0:2], rp[2:4], rp[4:6])
            v_new = -v_max if -v_max > v_cmd else v_cmd  # = min(max(v_cmd, lo), hi)
            v_new = v_max if v_max < v_new else v_new
            if dt > 0:
                lo, hi = v_old - xi_max * dt, v_old + xi_max * dt
                v_new = lo if lo > v_new else v_new
                v_new = hi if hi < v_new else v_new
            xi = (v_new - v_old) / dt if dt > 0 else 0.0
            omega = -w_max if -w_max > omega else omega
            omega = w_max if w_max < omega else omega
            mode = _LINEARIZING
            a, _a_inv, idx = alpha_entries(mode, theta, v_new, self._alpha_v_min)
        else:
            k1, k2 = self._static_k if static else self._moving_k
            ex = rax - k2 * (vx - rvx) - k1 * (px - rpx)
            ey = ray - k2 * (vy - rvy) - k1 * (py - rpy)
            if self.use_f:
                ex, ey = ex - fx, ey - fy
            if mode is _LINEARIZING:  # alpha_entries, inline (the same numbers)
                ct, st = _cos(theta), _sin(theta)
                if ct < 0.0:
                    idx = 3 if st < 0.0 else 2
                else:
                    idx = 4 if st < 0.0 else 1
                v_min = self._alpha_v_min
                # abs(v_old) >= v_min as comparisons (-x is exact: the same decision)
                vf = (v_old if v_old >= v_min or -v_old >= v_min
                      else (v_min if v_old >= 0.0 else -v_min))
                a = (ct, 0.0, st, 0.0)  # (cos, ., sin, .): G below is built from them
                i00, i01, i10, i11 = ct, st, -st / vf, ct / vf
            else:
                a, (i00, i01, i10, i11), idx = alpha_entries(mode, theta, v_old,
                                                             self._alpha_v_min)
            xi = i00 * ex + i01 * ey
            omega = i10 * ex + i11 * ey
            xi = -xi_max if -xi_max > xi else xi  # = min(max(xi, -xi_max), xi_max)
            xi = xi_max if xi_max < xi else xi
            omega = -w_max if -w_max > omega else omega
            omega = w_max if w_max < omega else omega
            v_new = v_old + xi * dt
            v_new = -v_max if -v_max > v_new else v_new  # = min(max(v_new, lo), hi)
            v_new = v_max if v_max < v_new else v_new
            xi = (v_new - v_old) / dt if dt > 0 else 0.0
        # isfinite(v_new) and isfinite(omega): a finite sum has finite terms, else look at each
        if not (_isfinite(v_new + omega) or _isfinite(v_new) and _isfinite(omega)):
            return None
        self.v = v_new
        if self._g_applied:
            if mode is _LINEARIZING:  # a = (cos, ., sin, .) of theta: computed
                ct, st = a[0], a[2]
            else:
                ct, st = math.cos(theta), math.sin(theta)
            # G(theta_hat, v) applied: (ct, -v st; st, v ct) (xi, omega)
            bx, by = ct * xi + -v_new * st * omega, st * xi + v_new * ct * omega
        else:
            bx, by = a[0] * xi + a[1] * omega, a[2] * xi + a[3] * omega
        tau = latency - delay  # the lag L while moving (0 at a goal, or not adaptive)
        # bx, by = lag_push(self._lag_in, t0, bx, by, tau, self.ts), inline, its two
        # exponentials kept for the sent commands' push below (the same t, tau and h, and the
        # same last push time: the same numbers; issue 9)
        li = self._lag_in
        t_last = li[0]
        if tau <= 0.0 or t_last == _NEG_INF:
            li[0], li[1], li[2], li[3], li[4] = t0, bx, by, bx, by
            decay = -1.0  # (none)
        else:
            yx, yy, ux, uy = li[1], li[2], li[3], li[4]
            if t0 > t_last:
                decay = _exp(-(t0 - t_last) / tau)
                yx = ux + (yx - ux) * decay
                yy = uy + (yy - uy) * decay
            else:
                decay = -1.0
            li[0], li[1], li[2], li[3], li[4] = t0, yx, yy, bx, by
            h = self.ts
            mean = tau * (1.0 - _exp(-h / tau)) / h
            bx, by = bx + (yx - bx) * mean, by + (yy - by) * mean
        if t_apply != t0:  # a lag estimate: the law looked further
            t_ref = t0 - origin  # as published
            rpx, rpy, rvx, rvy = self.reference.evaluate_xy(t_ref)[:4]
        if adaptive:  # the command sent: the law's, compensated with s, g, b
            if self._compensate_on and not static and (v_new != 0.0 or omega != 0.0):
                # moving (at a goal: estimate only, README); a stop stays a stop
                x = hf.x
                v_new = v_new / hf.s
                v_new = -v_max if -v_max > v_new else v_new  # = min(max(v, lo), hi)
                v_new = v_max if v_max < v_new else v_new
                omega = (omega - x[2]) / x[1]
                omega = -w_max if -w_max > omega else omega
                omega = w_max if w_max < omega else omega
            ls = self._lag_sent
            if tau <= 0.0 or ls[0] == _NEG_INF:  # lag_push's first case, inline: no lag
                ls[0], ls[1], ls[2], ls[3], ls[4] = t0, v_new, omega, v_new, omega
                sv, sw = v_new, omega
            elif t_last == _NEG_INF or ls[0] != t_last:
                sv, sw = lag_push(ls, t0, v_new, omega, tau, self.ts)
            else:  # lag_push(ls, t0, v_new, omega, tau, self.ts) with the exponentials above
                yx, yy = ls[1], ls[2]
                if decay >= 0.0:
                    ux, uy = ls[3], ls[4]
                    yx = ux + (yx - ux) * decay
                    yy = uy + (yy - uy) * decay
                ls[0], ls[1], ls[2], ls[3], ls[4] = t0, yx, yy, v_new, omega
                sv, sw = v_new + (yx - v_new) * mean, omega + (yy - omega) * mean
            # the commands as sent (the lag identifier's), the sent ones lagged (the heading's)
            if self._linked:  # the three pushes at once (their one list of times)
                push_linked(self.inputs, self.commands, self.sent, t0, bx, by, v_new, omega,
                            sv, sw)
            else:
                self.inputs.push_xy(t0, bx, by)
                self.commands.push_xy(t0, v_new, omega)
                self.sent.push_xy(t0, sv, sw)
        else:
            if self._linked:  # sent not pushed: each its own times from here on
                unlink_histories(self.inputs, self.commands, self.sent)
                self._linked = False
            self.inputs.push_xy(t0, bx, by)
            self.commands.push_xy(t0, v_new, omega)
        self._f_xy = fx, fy
        # StepOutput(...) with every field given, built without the frozen __init__ (which sets
        # each field through object.__setattr__, a tenth of a step): the same object, with
        # ref_p, ref_dp, est_p, est_dp and f_hat as the ten floats its arrays are built from
        # when one is read (StepOutput.__getattr__); its own (empty) __dict__ filled in place
        # (a new dict of ten keys set as its __dict__ cost 0.1 us more)
        out = _new_object(StepOutput)
        d = out.__dict__
        d['t'] = t_now
        d['v'] = float(v_new)
        d['omega'] = float(omega)
        d['xi'] = float(xi)
        d['status'] = _OK
        d['t_ref'] = t_ref
        d['_xy'] = (rpx, rpy, rvx, rvy, px, py, vx, vy, fx, fy)
        d['theta_hat'] = (theta + _PI) % _TWO_PI - _PI
        d['alpha_index'] = idx
        d['measurement_accepted'] = accepted
        return out

    @property
    def f_hat(self) -> np.ndarray:
        """F estimated by the last step that controlled (its ``f_hat``; zeros before one)."""
        return np.array(self._f_xy)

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
            return Status.STOPPED
        if getattr(self.reference, 'awaiting', False):
            return Status.NO_PATH
        return None

    def _idle(self, t_now: float, status: str, accepted: bool) -> StepOutput:
        """Zero command, the estimators running; stopped: the reference where start resumes it."""
        t_apply = t_now + self.config['delay.command_s']
        p, dp, f, theta = self._estimate(t_apply)
        self.v = 0.0
        self.holding = False
        if self._linked:
            push_linked(self.inputs, self.commands, self.sent, t_apply, 0.0, 0.0, 0.0, 0.0,
                        0.0, 0.0)
        else:
            self.inputs.push_xy(t_apply, 0.0, 0.0)
            self.commands.push_xy(t_apply, 0.0, 0.0)
            self.sent.push_xy(t_apply, 0.0, 0.0)
        lag_push(self._lag_in, t_apply, 0.0, 0.0, 0.0, self.ts)  # the lags restart from rest
        lag_push(self._lag_sent, t_apply, 0.0, 0.0, 0.0, self.ts)
        rp = self.reference.evaluate(0.0)[0] if status == Status.STOPPED else np.zeros(2)
        return StepOutput(t=t_now, v=0.0, omega=0.0, xi=0.0, status=status, t_ref=0.0,
                          ref_p=np.asarray(rp, dtype=float), est_p=np.array(p),
                          est_dp=np.array(dp), theta_hat=wrap_angle(theta),
                          f_hat=np.asarray(f, dtype=float), measurement_accepted=accepted)

    def _update_hold(self, static: bool, error_m: float) -> None:
        """Goal hold with hysteresis, only for a stationary reference."""
        enabled, tol_in, tol_out = self._hold
        if not (static and enabled):
            self.holding = False
        elif self.holding and error_m > tol_out:
            self.holding = False
        elif not self.holding and error_m < tol_in:
            self.holding = True

    def _kanayama(self, p: Pair, theta: float, rp: Pair, rdp: Pair,
                  rddp: Pair) -> tuple[float, float]:
        kx, ky, ktheta = self._kanayama_k
        v_r = math.hypot(rdp[0], rdp[1])
        th_r = math.atan2(rdp[1], rdp[0]) if v_r > 1e-9 else theta
        w_r = ((rdp[0] * rddp[1] - rdp[1] * rddp[0]) / (v_r * v_r)) if v_r > 1e-6 else 0.0
        dx, dy = rp[0] - p[0], rp[1] - p[1]
        ct, st = math.cos(theta), math.sin(theta)
        ex, ey = ct * dx + st * dy, -st * dx + ct * dy
        eth = wrap_angle(th_r - theta)
        v = v_r * math.cos(eth) + kx * ex
        omega = w_r + v_r * (ky * ey + ktheta * math.sin(eth))
        return v, omega
