"""
The one place that defines every parameter: name, default, range, description.

The ROS nodes declare their parameters from these tables (``ParameterDescriptor`` with the
range and description), and the core validates a flat ``{dotted.name: value}`` dict against
the same tables, so a default or a range is written once. ``CONTROLLER_NODE_PARAMS`` are the
controller node's own keys, ``ROS_BUILTIN_PREFIXES`` rclpy's, ``OFFLINE_PARAMS`` the
``ipid_offline:`` section of a scenario; ``check_value`` is the one converter of a value from
a file or ``-p`` (``core.scenario`` reads them).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Mapping, Optional, Sequence

from .errors import ConfigError


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: ``kind`` is 'float', 'int', 'bool', 'str' or 'float_list'."""

    name: str
    default: Any
    description: str
    kind: str = 'float'
    low: Optional[float] = None
    high: Optional[float] = None
    choices: Optional[Sequence[str]] = None
    length: Optional[int] = None  # for float_list: required length (None: any, even count)


def _f(name, default, desc, low=None, high=None):
    return ParamSpec(name, float(default), desc, 'float', low, high)


CONTROLLER_PARAMS: tuple[ParamSpec, ...] = (
    _f('rate_hz', 100.0, 'Control rate (Hz) of the timer that steps the controller.', 1.0,
       1000.0),
    ParamSpec('controller.law', 'ipid', 'Control law: ipid (eq. 9 on the extended system) or '
              'kanayama (tracking baseline).', 'str', choices=('ipid', 'kanayama')),
    ParamSpec('controller.use_f', True, 'Use the estimate of F in eq. (9). false turns the '
              'i-PID into classic feedback linearisation on the same estimates (baseline).',
              'bool'),
    _f('gains.k1', 90.0, 'K1 of eq. (9) (1/s^2); s^2 + K2 s + K1 must be Hurwitz.', 0.0, 1e6),
    _f('gains.k2', 22.0, 'K2 of eq. (9) (1/s).', 0.0, 1e4),
    _f('gains.static_k1', 1.0, 'K1 used while the reference is stationary (a point): a lower '
       'bandwidth for a noisy goal where the unicycle cannot move sideways.', 0.0, 1e6),
    _f('gains.static_k2', 2.0, 'K2 used while the reference is stationary.', 0.0, 1e4),
    ParamSpec('hold.enabled', True, 'Goal hold for stationary references: stop (v = omega = 0) '
              'once the estimated position is within hold.tolerance_in_m, resume beyond '
              'hold.tolerance_out_m (like a goal checker). false: the plain i-PID law.',
              'bool'),
    _f('hold.tolerance_in_m', 0.02, 'Goal hold: enter within this distance (m).', 0.0, 100.0),
    _f('hold.tolerance_out_m', 0.05, 'Goal hold: leave beyond this distance (m).', 0.0, 100.0),
    _f('kanayama.kx', 3.0, 'Kanayama longitudinal gain (1/s).', 0.0, 1e3),
    _f('kanayama.ky', 25.0, 'Kanayama lateral gain (1/m^2).', 0.0, 1e4),
    _f('kanayama.ktheta', 8.0, 'Kanayama heading gain (1/m).', 0.0, 1e3),
    ParamSpec('estimator.type', 'observer', 'State and F estimator: observer (Kalman filter on '
              '[Y, dY, F] driven by the applied alpha*u, with delay prediction) or algebraic '
              '(Jacobi differentiators and eq. (19), as in the paper).', 'str',
              choices=('observer', 'algebraic')),
    _f('estimator.window_s', 0.2, 'Window (s) of the algebraic differentiator of dY.', 0.04,
       10.0),
    _f('estimator.f_window_s', 3.0, 'Window T (s) of the algebraic estimate of F (eq. 19).',
       0.04, 10.0),
    _f('estimator.jacobi_alpha', 2.0, 'Jacobi parameter alpha (> 0) of the dY differentiator '
       '(shapes the newest end of the window).', 0.01, 10.0),
    _f('estimator.jacobi_beta', 2.0, 'Jacobi parameter beta (> 0) of the dY differentiator '
       '(shapes the oldest end).', 0.01, 10.0),
    ParamSpec('estimator.n_trunc', 0, 'Truncation order N of the differentiators (0: minimal, '
              'delayed; 1: less delay, more noise).', 'int', 0, 3),
    ParamSpec('observer.meas_std', [0.02, 0.02], 'Position noise std (m) on x and y assumed '
              'by the observer.', 'float_list', 1e-6, 100.0, length=2),
    ParamSpec('observer.meas_std_auto', True, 'Estimate the position noise std from the data '
              '(robust second differences of the last 200 samples) instead of '
              'observer.meas_std.', 'bool'),
    _f('observer.q_f', 0.5, 'Random-walk intensity of F (m^2/s^5): the observer bandwidth; '
       'larger follows faster what the model does not know (faults), smaller is smoother.',
       1e-9, 1e9),
    _f('observer.q_f_static', 0.01, 'observer.q_f while the reference is stationary (the '
       'robot should come to rest: a smoother estimate at the goal).', 1e-9, 1e9),
    _f('observer.q_v', 0.0, 'Extra acceleration noise on dY (m^2/s^3).', 0.0, 1e6),
    _f('observer.gate_sigma', 8.0, 'Reject measurements whose innovation exceeds this many '
       'standard deviations.', 1.0, 1e3),
    ParamSpec('heading.mode', 'adaptive', 'Heading estimate: velocity (atan2 of the estimated '
              'velocity, as the paper), fused (integrated commanded omega, corrected by the '
              'velocity direction with the sign of v) or adaptive (fused, with the turn-rate '
              'gain and bias and the speed gain of the robot estimated online: core/heading.py).',
              'str', choices=('velocity', 'fused', 'adaptive')),
    _f('heading.gain', 1.0, 'Correction rate (1/s) of the fused heading towards the velocity '
       'direction.', 0.0, 100.0),
    _f('heading.v_min', 0.1, 'Speed (m/s) below which the velocity direction is not trusted.',
       0.0, 10.0),
    _f('heading.initial', 0.0, 'Heading (rad) assumed at start.', -math.pi, math.pi),
    ParamSpec('heading.compensate', True, 'Adaptive heading: send v / s and (omega - b) / g, '
              'the command that makes the robot do what the law asked, with the estimated '
              'speed gain s, turn-rate gain g and bias b. false: estimate only.', 'bool'),
    _f('heading.dir_std', 0.2, 'Adaptive heading: std (rad) of the velocity direction as a '
       'heading measurement at high speed.', 1e-4, 10.0),
    _f('heading.vel_std', 0.05, 'Adaptive heading: std (m/s) of the estimated velocity; the '
       'direction std grows as vel_std / speed at low speed.', 1e-4, 10.0),
    _f('heading.q_theta', 1e-5, 'Adaptive heading: heading random walk (rad^2/s).', 0.0, 100.0),
    _f('heading.q_gain', 1e-4, 'Adaptive heading: random walk of the turn-rate gain (1/s).',
       0.0, 100.0),
    _f('heading.q_bias', 1e-4, 'Adaptive heading: random walk of the turn-rate bias '
       '(rad^2/s^3).', 0.0, 100.0),
    _f('heading.gain_std0', 0.3, 'Adaptive heading: prior std of the turn-rate gain (1 = '
       'nominal).', 1e-6, 10.0),
    _f('heading.bias_std0', 0.3, 'Adaptive heading: prior std (rad/s) of the turn-rate bias.',
       1e-6, 10.0),
    _f('heading.actuator_lag_s', 0.0, 'Adaptive heading: actuator lag (s) assumed at start '
       '(e.g. the time constant of a step test); estimated online from there (heading.lag_std0)'
       ' and added to the command latency the controller predicts over.', 0.0, 0.3),
    _f('heading.lag_std0', 0.1, 'Adaptive heading: prior std (s) of the actuator lag; 1e-6: '
       'keep heading.actuator_lag_s.', 1e-6, 1.0),
    _f('heading.q_lag', 1e-5, 'Adaptive heading: random walk of the actuator lag (s^2/s).',
       0.0, 1.0),
    ParamSpec('heading.lag_source', 'speed', 'Adaptive heading: where the actuator lag L comes '
              'from: speed (the time constant that makes the sent v explain the measured path '
              'length, core/heading.py LagIdentifier) or heading (learned by the heading '
              'filter from the velocity direction, as before the lag row of issue 8; with '
              'heading.lag_std0 1e-6 it stays heading.actuator_lag_s).', 'str',
              choices=('speed', 'heading')),
    ParamSpec('heading.lag_samples', 20, 'Lag from the speed: measurements per chord (20 at '
              '100 Hz: 0.2 s).', 'int', 2, 1000),
    _f('heading.lag_forget_s', 5.0, 'Lag from the speed: forgetting time (s) of its fit.',
       0.1, 1000.0),
    _f('heading.lag_turn_max', 2.5, 'Lag from the speed: no chord while the sent turn rate '
       'exceeds this (rad/s): the chord of a turn is shorter than the path (by 1 % at 0.5 rad '
       'over the chord).', 0.01, 1000.0),
    _f('heading.speed_window_s', 2.0, 'Adaptive heading: forgetting time (s) of the speed-gain '
       'estimate |dY| / |v|.', 0.01, 1000.0),
    ParamSpec('heading.use_measured', False, 'Adaptive heading: fuse the heading carried by the '
              'measurement (Pose2D theta, Odometry yaw) when present. Off by default: a '
              'wheel-odometry heading shares the wheel model error.', 'bool'),
    _f('heading.measured_std', 0.05, 'Std (rad) of a measured heading (heading.use_measured).',
       1e-6, 10.0),
    ParamSpec('alpha.mode', 'linearizing', 'Choice of alpha (section III-B): switching (eq. '
              '10), rotation or linearizing (G with the estimated heading and speed).', 'str',
              choices=('switching', 'rotation', 'linearizing')),
    _f('alpha.v_min', 0.1, 'Floor (m/s) on |v| in the linearizing alpha.', 1e-3, 10.0),
    _f('limits.v_max', 3.0, 'Linear velocity limit (m/s).', 1e-3, 100.0),
    _f('limits.omega_max', 10.0, 'Angular velocity limit (rad/s).', 1e-3, 1000.0),
    _f('limits.xi_max', 20.0, 'Linear acceleration limit (m/s^2) on xi.', 1e-3, 1e4),
    _f('limits.max_abs_position', 1e4, 'Measurements with |x| or |y| above this (m) are '
       'dropped.', 1.0, 1e9),
    _f('timeouts.measurement_s', 0.25, 'No valid measurement for this long (s): zero command '
       'and estimator restart when data returns.', 0.01, 100.0),
    _f('delay.command_s', 0.01, 'Latency (s) from command to effect, predicted over by the '
       'observer (the measurement age is taken from the time stamps).', 0.0, 1.0),
)

REFERENCE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('reference.type', 'sinusoid', 'Reference type.', 'str',
              choices=('sinusoid', 'point', 'circle', 'lemniscate', 'waypoints', 'path')),
    _f('reference.x.offset', 0.0, 'Sinusoid: x offset (m).'),
    _f('reference.x.amplitude', 1.0, 'Sinusoid: x amplitude (m).'),
    _f('reference.x.frequency', 2.0, 'Sinusoid: x angular frequency (rad/s).'),
    _f('reference.x.phase', 0.0, 'Sinusoid: x phase (rad).'),
    _f('reference.y.offset', 0.0, 'Sinusoid: y offset (m).'),
    _f('reference.y.amplitude', 1.0, 'Sinusoid: y amplitude (m).'),
    _f('reference.y.frequency', 0.5, 'Sinusoid: y angular frequency (rad/s).'),
    _f('reference.y.phase', 0.0, 'Sinusoid: y phase (rad).'),
    ParamSpec('reference.point', [4.0, 1.0], 'Point: target [x, y] (m).', 'float_list',
              length=2),
    ParamSpec('reference.circle.center', [0.0, 0.0], 'Circle: centre [x, y] (m).',
              'float_list', length=2),
    _f('reference.circle.radius', 1.0, 'Circle: radius (m).', 1e-6),
    _f('reference.circle.angular_speed', 0.5, 'Circle: angular speed (rad/s).'),
    _f('reference.circle.phase', 0.0, 'Circle: phase (rad).'),
    ParamSpec('reference.lemniscate.center', [0.0, 0.0], 'Figure eight: centre [x, y] (m).',
              'float_list', length=2),
    _f('reference.lemniscate.scale', 1.0, 'Figure eight: half width (m).', 1e-6),
    _f('reference.lemniscate.frequency', 0.5, 'Figure eight: angular frequency (rad/s).', 1e-6),
    ParamSpec('reference.waypoints.points', [0.0, 0.0, 1.0, 0.0, 1.0, 1.0],
              'Waypoints: flat list [x0, y0, x1, y1, ...] (m).', 'float_list'),
    _f('reference.waypoints.speed', 0.3, 'Waypoints: speed along the path (m/s).', 1e-6),
    # issue 12: reference.type path follows nav_msgs/Path on the topic path
    _f('reference.path.speed_mps', 0.3, 'Path: cruise speed (m/s) along a path whose pose '
       'stamps do not strictly increase (a timed path keeps its own timing). Applies to the '
       'next path received.', 1e-3, 10.0),
    _f('reference.path.accel_mps2', 0.5, 'Path: peak acceleration (m/s^2) of the smooth '
       'speed ramps from rest and back to rest along such a path.', 1e-3, 100.0),
)

#: The controller node's interface parameters (issue 12), all read-only: not the core's.
CONTROLLER_INTERFACE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('cmd_vel.stamped', False, 'Publish cmd_vel as geometry_msgs/TwistStamped '
              '(header.stamp = the step time, frame_id = cmd_vel.frame_id), as the Jazzy '
              'diff_drive_controller takes it; false: geometry_msgs/Twist. Read-only.', 'bool'),
    ParamSpec('cmd_vel.frame_id', 'base_link', 'header.frame_id of a stamped cmd_vel. '
              'Read-only.', 'str'),
    _f('diagnostics.period_s', 1.0, 'Period (s) of the diagnostic_msgs/DiagnosticArray on '
       '/diagnostics. Read-only.', 0.1, 60.0),
    _f('diagnostics.rate_warn_ratio', 0.95, 'Diagnostics WARN when the achieved step rate '
       'falls below this fraction of rate_hz. Read-only.', 0.0, 1.0),
    _f('diagnostics.no_measurement_error_s', 5.0, 'Diagnostics ERROR when no measurement has '
       'arrived this long (s) after the first step. Read-only.', 0.1, 3600.0),
)

SIM_PARAMS: tuple[ParamSpec, ...] = (
    _f('rate_hz', 100.0, 'Simulation and publishing rate (Hz).', 1.0, 2000.0),
    ParamSpec('initial_pose', [0.0, 0.0, 0.0], 'Initial pose [x, y, theta] (m, m, rad).',
              'float_list', length=3),
    _f('noise.snr_db', 30.0, 'Signal-to-noise ratio (dB) of the position measurement '
       '(awgn measured definition).', -50.0, 200.0),
    ParamSpec('noise.signal_power', [0.0, 0.0], 'Mean square (m^2) of the x and y signals for '
              'the SNR; [0.0, 0.0] measures it causally from the true position.', 'float_list',
              length=2),
    ParamSpec('noise.std', [-1.0, -1.0], 'Explicit noise std (m) on x and y; negative: use '
              'the SNR.', 'float_list', length=2),
    _f('noise.theta_std', 0.0, 'Noise std (rad) on the published heading.', 0.0, 10.0),
    ParamSpec('noise.enabled', True, 'Add measurement noise.', 'bool'),
    ParamSpec('noise.seed', 0, 'Seed of the noise generator.', 'int', 0, 2 ** 31 - 1),
    _f('cmd_timeout_s', 0.5, 'A command older than this (s) means stop.', 0.0, 100.0),
    _f('limits.v_max', 3.0, 'Linear velocity limit (m/s).', 1e-3, 100.0),
    _f('limits.omega_max', 10.0, 'Angular velocity limit (rad/s).', 1e-3, 1000.0),
    _f('fault.v_scale', 1.0, 'Actuator fault: the robot moves at v_scale times the commanded v.',
       0.0, 10.0),
    _f('fault.omega_scale', 1.0, 'Actuator fault: the robot turns at omega_scale times the '
       'commanded omega.', 0.0, 10.0),
    _f('fault.omega_bias', 0.0, 'Actuator fault: added to the commanded omega (rad/s).', -10.0,
       10.0),
    _f('fault.lag_s', 0.0, 'Actuator fault: time constant (s) of a first-order lag of v and '
       'omega behind the (scaled) command; 0: none.', 0.0, 10.0),
    ParamSpec('publish_clock', False, 'Publish /clock from the simulation time.', 'bool'),
    ParamSpec('paused', False, 'Hold the robot still and publish nothing (no pose, odom, '
              'ground_truth or /clock) while true; cmd_vel is ignored. Setting it false '
              'starts the run, e.g. once a recorder has subscribed.', 'bool'),
    _f('time_scale', 1.0, 'Simulated seconds per wall-clock second when publish_clock is true.',
       0.01, 100.0),
    ParamSpec('cmd_vel.stamped', False, 'Subscribe cmd_vel as geometry_msgs/TwistStamped '
              '(as a Jazzy diff_drive_controller) instead of geometry_msgs/Twist.', 'bool'),
)


#: The controller presets by name (their values: ``PRESETS`` in ``core/controller.py``).
PRESET_NAMES: tuple[str, ...] = ('default', 'paper', 'paper_fused_heading',
                                 'feedback_linearization', 'kanayama')

#: Parameters only the controller node has (how it takes its measurements, which preset it
#: starts from); every consumer of a scenario file checks them against these specs and sets
#: them aside, so a file one accepts the others accept.
CONTROLLER_OWN_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('measurement.type', 'pose', 'Measurement: pose (geometry_msgs/Pose2D on pose, '
              'no header: see measurement.pose_stamp) or odom (nav_msgs/Odometry on odom, '
              'header stamp). Read-only.', 'str', choices=('pose', 'odom')),
    ParamSpec('measurement.pose_stamp', 'source', 'Stamp of a Pose2D (no header): source '
              '(the DDS write time of the publisher, i.e. the sample time, when the node runs '
              'on the system clock; else the receive time) or receive (the receive time). '
              'Read-only.', 'str', choices=('source', 'receive')),
    ParamSpec('controller.preset', '', 'Preset of controller settings used as defaults, which '
              "the file's own keys and -p override ('' none). Read-only.", 'str',
              choices=('',) + PRESET_NAMES),
    ParamSpec('publish.estimates_every', 1, 'Publish reference, ipid/estimate, ipid/f_hat and '
              'ipid/alpha_index every N-th controlling step (1: every step, 0: never; '
              'ipid_run and ipid_bag report need reference). Read-only.', 'int', 0, 1000000),
    ParamSpec('publish.step_topics', True, 'Publish ipid/measurement every step (ipid_bag '
              'rerun, report, play --lockstep and ipid_run need it). Read-only.', 'bool'),
)
#: Every parameter of the controller node that is not the core's (its own and its interfaces').
CONTROLLER_NODE_PARAMS: tuple[ParamSpec, ...] = CONTROLLER_OWN_PARAMS + CONTROLLER_INTERFACE_PARAMS

#: Parameters rclpy gives every node, not in the tables: passed through, never refused.
ROS_BUILTIN_PREFIXES: tuple[str, ...] = ('use_sim_time', 'qos_overrides',
                                         'start_type_description_service')

#: The ``ipid_offline:`` section: what only the offline loop (and ipid_run's offline
#: prediction) reads. ``loop.*`` is the model of a live loop (``LoopModel``).
MAX_DURATION_S = 3600.0
MAX_SEED = 2 ** 31 - 1
OFFLINE_PARAMS: tuple[ParamSpec, ...] = (
    _f('duration_s', 20.0, 'Run length (s); at most 3600 s: the offline loop keeps every '
       'tick in memory, about 0.18 MB per simulated second at 100 Hz (0.7 GB and about 70 '
       'CPU-s per seed for 3600 s).', 1e-3, MAX_DURATION_S),
    _f('steady_from_s', 10.0, 'Start (s) of the steady-state window of the tracking RMSE '
       '(at most half the run).', 0.0, MAX_DURATION_S),
    ParamSpec('seed', 0, 'First noise seed (default: sim_unicycle noise.seed).', 'int', 0,
              MAX_SEED),
    _f('loop.transport_s', 0.0, 'Measurement transport delay (s).', 0.0, 1.0),
    _f('loop.cmd_latency_s', 0.0, 'Command latency (s) from issue to effect.', 0.0, 1.0),
    _f('loop.jitter_s', 0.0, 'Timer jitter (s, half-normal scale).', 0.0, 1.0),
    _f('loop.stall_prob', 0.0, 'Probability per tick of a timer stall.', 0.0, 0.999),
    _f('loop.stall_max_s', 0.0, 'Longest stall (s, uniform).', 0.0, 10.0),
    _f('loop.drop_prob', 0.0, 'Probability that a measurement is lost.', 0.0, 0.999),
)


def spec_table(specs: Sequence[ParamSpec]) -> dict[str, ParamSpec]:
    """Specs by name."""
    return {s.name: s for s in specs}


def check_value(spec: ParamSpec, value: Any) -> Any:
    """Return ``value`` converted to the spec's type; raise ``ConfigError`` naming the key."""
    n = spec.name
    if spec.kind == 'bool':
        if not isinstance(value, bool):
            raise ConfigError(f'{n} must be true or false, got {value!r}')
        return value
    if spec.kind == 'str':
        if not isinstance(value, str):
            raise ConfigError(f'{n} must be a string, got {value!r}')
        if spec.choices and value not in spec.choices:
            raise ConfigError(f'{n} is {value!r}; allowed: {", ".join(spec.choices)}')
        return value
    if spec.kind == 'float_list':
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ConfigError(f'{n} must be a list of numbers, got {value!r}')
        try:
            vals = [float(v) for v in value]
        except OverflowError:
            raise ConfigError(f'{n} must be finite, got {value!r}') from None
        if not all(math.isfinite(v) for v in vals):
            raise ConfigError(f'{n} must be finite, got {value!r}')
        if spec.length is not None and len(vals) != spec.length:
            raise ConfigError(f'{n} must have {spec.length} numbers, got {len(vals)}')
        for v in vals:
            too_low = spec.low is not None and v < spec.low
            if too_low or (spec.high is not None and v > spec.high):
                raise ConfigError(f'{n} = {value!r}: each value must be within '
                                  f'[{spec.low}, {spec.high}]')
        return vals
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{n} must be a number, got {value!r}')
    if spec.kind == 'int':
        if isinstance(value, float) and not value.is_integer():
            raise ConfigError(f'{n} must be an integer, got {value!r}')
        value = int(value)
    else:
        try:
            value = float(value)
        except OverflowError:
            raise ConfigError(f'{n} must be finite, got {value!r}') from None
        if not math.isfinite(value):
            raise ConfigError(f'{n} must be finite, got {value!r}')
    if spec.low is not None and value < spec.low:
        raise ConfigError(f'{n} = {value!r} is below the minimum {spec.low!r}')
    if spec.high is not None and value > spec.high:
        raise ConfigError(f'{n} = {value!r} is above the maximum {spec.high!r}')
    return value


def flatten(d: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested dict (as YAML gives) to ``{dotted.name: value}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        name = f'{prefix}.{k}' if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten(v, name))
        else:
            out[name] = v
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{dotted.name: value}`` to a nested dict."""
    out: dict[str, Any] = {}
    for name, v in flat.items():
        node = out
        parts = name.split('.')
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return out


def _unknown(name: str, table: Mapping[str, ParamSpec]) -> ConfigError:
    close = [s for s in table if s.split('.')[0] == name.split('.')[0]]
    hint = f'; known: {", ".join(close[:8])}' if close else ''
    return ConfigError(f'unknown parameter {name!r}{hint}')


def is_ros_builtin(name: str) -> bool:
    """Tell whether ``name`` is one of the parameters rclpy gives every node."""
    return any(name == p or name.startswith(p + '.') for p in ROS_BUILTIN_PREFIXES)


def check_known(flat: Mapping[str, Any], specs: Sequence[ParamSpec],
                ignore_unknown: Sequence[str] = ()) -> dict[str, Any]:
    """
    Check every value of ``flat`` against its spec; return them converted (no defaults).

    An integer given for a float (``k1: 50``, or ``[4, 1]`` for a list of floats) becomes a
    float, an integral float given for an integer an int; unknown names are an error, except
    the names starting with one of ``ignore_unknown``, which are left out of the result.
    """
    table = spec_table(specs)
    out: dict[str, Any] = {}
    for name, value in flat.items():
        if name in table:
            out[name] = check_value(table[name], value)
        elif not any(name == p or name.startswith(p + '.') for p in ignore_unknown):
            raise _unknown(name, table)
    return out


def validate(flat: Mapping[str, Any], specs: Sequence[ParamSpec],
             ignore_unknown: Sequence[str] = ()) -> dict[str, Any]:
    """
    Defaults overlaid with ``flat``, every value checked; unknown names are an error.

    Names starting with one of ``ignore_unknown`` (e.g. ``ROS_BUILTIN_PREFIXES``) pass
    through.
    """
    out = {s.name: s.default for s in specs}
    out.update(check_known(flat, specs, ignore_unknown))
    return out
