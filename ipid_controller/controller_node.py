"""
``ipid_controller``: the i-PID controller step as a ROS 2 node.

A thin shell over ``ipid_controller.core.controller.Controller``: messages become a
``Measurement``, a timer on the node clock calls ``step``, the ``StepOutput`` becomes messages.

Topics (relative names, so namespaces and remapping work; names, types and the fields of the
step messages are defined once in ``ipid_controller.topics``, which ``ipid_bag`` and
``ipid_run`` read them with):

- subscribes the measurement, kept as the latest one received:

  - ``measurement.type: pose`` (default): ``pose`` (geometry_msgs/Pose2D). Pose2D has no
    header: with ``measurement.pose_stamp: source`` (default) it is stamped with the DDS
    source timestamp (the publisher's write time, i.e. the sample time of the simulator or
    driver) when the node runs on the system clock, else (sim time, or ``receive``) with
    its receive time on the node clock. The receive time carries the executor's scheduling
    jitter into the estimates (about +15 % tracking RMSE on a loaded 2-core machine);
  - ``measurement.type: odom``: ``odom`` (nav_msgs/Odometry), stamped with ``header.stamp``.

  Non-finite or out-of-order measurements are dropped with a throttled warning. Live, the
  step thread takes the measurements that arrived since the last step from the DDS reader
  (``ipid_controller.taking``: the subscription is on a hidden node
  ``_ipid_controller_measurements`` that no executor spins, the topic resolved by this
  node, its remappings included), each with its arrival time (the receive stamp); under
  sim time the executor serves the subscription.
- publishes at ``rate_hz`` (default 100), each step of a timer whose steps lie on the
  clock's grid of its period (each in its own cell ``[k, k + 1) / rate_hz``, live and under
  sim time alike, so that ``ipid_bag play --lockstep`` can repeat every step time of a
  recording). Live (system clock) the timer is a thread of its own on absolute deadlines at
  multiples of the period of CLOCK_REALTIME (``ipid_controller.ticker``), under SCHED_FIFO
  when the system permits it (one line says whether); a step that wakes late uses the real
  time it runs at, one that would fall into the next cell is skipped, and the skipped ones
  are reported (throttled warning). Under sim time it is an rcl timer on the ROS clock
  (rcl puts it on multiples of its period). Topics:

  - ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped stamped with the step time with
    ``cmd_vel.stamped: true``): ``linear.x`` = v, ``angular.z`` = omega;
  - ``ipid/u`` (geometry_msgs/Vector3Stamped): x = xi (m/s^2), y = omega (rad/s),
    z = v (m/s); ``header.stamp`` is the step time ``t_now`` exactly as the controller used it
    (every tick, also while waiting or timed out; with ``ipid/measurement`` turned off by
    ``publish.step_topics: false``);
  - ``ipid/measurement`` (geometry_msgs/PointStamped): the measurement passed to the step in
    this tick (only when one was), ``header.stamp`` = its stamp, x, y = the position (m),
    z = the step time it was passed at, as the core saw it (below), so a re-run from a
    recording can repeat exactly the same ``step`` calls;
  - while the controller is running or stopped (status ``ok`` or ``stopped``:
    ``topics.APPLY_STATUSES``), stamped ``t_apply = t_now +
    delay.command_s``, the time the command is computed for: ``reference`` (geometry_msgs/
    PointStamped: the reference position), ``ipid/estimate`` (nav_msgs/Odometry: estimated
    position, orientation from the estimated heading, ``twist.linear.x`` = v and
    ``twist.angular.z`` = omega commanded), ``ipid/f_hat`` (geometry_msgs/Vector3Stamped:
    x, y = the estimate of F, m/s^2) and ``ipid/alpha_index`` (std_msgs/Int32: the switching
    index i(theta_hat) of eq. (10), 0 for the other alpha modes). These four are published
    every ``publish.estimates_every``-th controlling step (default 1: every step; 0: never).

  ``ipid_bag rerun``, ``report`` and ``play --lockstep`` and ``ipid_run`` need ``ipid/u`` and
  ``ipid/measurement`` every step (keep ``publish.step_topics`` true), and ``report`` and
  ``ipid_run`` need ``reference`` (its RMSE is over the published references).

  The step's messages are published serialized (``ipid_controller.cdr``: one CDR buffer per
  topic, its constant fields written once, the others packed into it each step), which a
  subscriber cannot tell from the message objects and which costs about half their CPU
  (``bench/bench_node_tick.py``).

It warns (throttled) when another node publishes ``cmd_vel`` or the measurement topic has more
than one publisher (a stray simulator or controller on the same domain), and says once that it
is waiting for a first measurement.

Time: the core runs on seconds relative to an integer ``time_origin`` (the ``sec`` of the node
clock at the first step): ``t = (sec - time_origin) + nanosec * 1e-9`` for every stamp, so
``time_origin = ipid/u.header.stamp.sec - floor(ipid/measurement.point.z)`` of the same step.
(Epoch times near 1.8e9 s would leave the core 0.2 us of float resolution.)

Parameters: ``CONTROLLER_PARAMS`` and ``REFERENCE_PARAMS`` of ``ipid_controller.core.params``
plus ``measurement.type`` and ``controller.preset`` (both read-only); ``ipid_controller
--help`` lists them. A preset gives new defaults, which a parameter file or ``-p`` still
overrides. A bad value at start-up exits with status 2 and one line naming the parameter; a
bad dynamic update is rejected with the reason; a good one is applied between two steps.

The reference clock starts at the first valid measurement; no valid measurement for
``timeouts.measurement_s`` gives a zero Twist and an estimator restart when data returns.
SIGINT/SIGTERM (at any moment, also during start-up) end the node with exit status 0, after
a final zero Twist once it is running.

Issue 12 (``ipid_controller.node_interfaces``): ``cmd_vel.stamped`` publishes TwistStamped;
``path`` (nav_msgs/Path, with ``reference.type: path``) and ``goal_pose``
(geometry_msgs/PoseStamped) switch the reference; services ``~/stop`` and ``~/start``;
``/diagnostics`` at 1 Hz. While stopped, ``reference`` and the estimates are still published
(the reference where start resumes it).
"""
from __future__ import annotations

# first of all (the ROS imports below take 0.2-1 s): a stop signal during them ends the node
# quietly
if __name__ == '__main__' or __import__('os').path.basename(
        __import__('sys').argv[0]) == 'ipid_controller':
    from ipid_controller.supervisor import STOP
    STOP.install()

import math
import sys
import threading
import time
from typing import Any, Optional, Sequence

from geometry_msgs.msg import PointStamped, Pose2D, Vector3Stamped
from ipid_controller import cdr, taking
from ipid_controller.core.controller import (Controller, ControllerConfig, Measurement,
                                             PRESETS, StepOutput)
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.modes import Status
from ipid_controller.core.params import (CONTROLLER_INTERFACE_PARAMS, CONTROLLER_OWN_PARAMS,
                                         CONTROLLER_PARAMS, ParamSpec, REFERENCE_PARAMS)
from ipid_controller.core.timebase import core_time, core_time_ns, NS, stamp_ns
from ipid_controller.node_interfaces import ControllerInterfaces
from ipid_controller.node_main import EXIT_HELP, run_node
from ipid_controller.ros_params import (check_declared, check_no_unknown, current_values,
                                        declare_specs, to_python, usage)
from ipid_controller.ticker import Ticker
from ipid_controller.topics import (ALPHA_INDEX, APPLY_STATUSES, BODY_FRAME, command_delay_ns,
                                    ESTIMATE, estimate_values, F_HAT, f_hat_vector,
                                    MEASUREMENT, measurement_point, ODOM, POSE, REFERENCE,
                                    reference_point, U, u_vector, WORLD_FRAME)
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Int32

NODE_NAME = 'ipid_controller'

NODE_PARAMS: tuple[ParamSpec, ...] = CONTROLLER_OWN_PARAMS
CORE_PARAMS: tuple[ParamSpec, ...] = CONTROLLER_PARAMS + REFERENCE_PARAMS
ALL_PARAMS: tuple[ParamSpec, ...] = NODE_PARAMS + CORE_PARAMS + CONTROLLER_INTERFACE_PARAMS
CORE_NAMES = tuple(s.name for s in CORE_PARAMS)


class IpidControllerNode(Node):
    """
    The controller node (see the module docstring).

    Parameters
    ----------
    **kwargs
        Passed to ``rclpy.node.Node`` (``parameter_overrides``, ``context``, ...).

    """

    def _check_undeclared_parameters(self, parameter_list: Any) -> None:
        """Refuse undeclared parameters by name (``ros_params.check_declared``)."""
        check_declared(self, parameter_list)
        super()._check_undeclared_parameters(parameter_list)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        check_no_unknown(self, [s.name for s in ALL_PARAMS])
        node_values = declare_specs(self, NODE_PARAMS,
                                    read_only=[s.name for s in NODE_PARAMS])
        self.preset = node_values['controller.preset']
        self.measurement_type = node_values['measurement.type']
        self.pose_stamp = node_values['measurement.pose_stamp']
        self.estimates_every = int(node_values['publish.estimates_every'])
        self.step_topics = bool(node_values['publish.step_topics'])
        declare_specs(self, CORE_PARAMS, defaults=PRESETS.get(self.preset, {}))
        self.config = ControllerConfig.from_params(current_values(self, CORE_NAMES))
        self.controller = Controller(self.config)

        self._lock = threading.Lock()
        self._latest: Optional[tuple[int, float, float, float]] = None
        self._fresh = False
        self._pending: Optional[ControllerConfig] = None
        self.time_origin: Optional[int] = None
        self._t_prev_sec = 0
        self._status = ''
        self.n_dropped = 0
        self.n_steps = 0
        self._n_ok = 0
        self._waiting_said = False
        self._missed_reported = 0
        self._next_check = 0.0

        # names, types and fields: ipid_controller.topics (also read by ipid_bag, ipid_run)
        self.pub_u = self.create_publisher(Vector3Stamped, U, 10)
        self.pub_meas = self.create_publisher(PointStamped, MEASUREMENT, 10)
        self.pub_ref = self.create_publisher(PointStamped, REFERENCE, 10)
        self.pub_est = self.create_publisher(Odometry, ESTIMATE, 10)
        self.pub_f = self.create_publisher(Vector3Stamped, F_HAT, 10)
        self.pub_alpha = self.create_publisher(Int32, ALPHA_INDEX, 10)
        # published serialized (ipid_controller.cdr): one buffer per topic, the constant
        # fields (frame ids, the estimate's zero covariances) written once, the others packed
        # into it every step; half the CPU of filling and publishing message objects
        self._cdr_u, self._cdr_f = cdr.Vector3Stamped(), cdr.Vector3Stamped()
        self._cdr_meas = cdr.PointStamped(WORLD_FRAME)
        self._cdr_ref = cdr.PointStamped(WORLD_FRAME)
        self._cdr_est = cdr.Odometry(WORLD_FRAME, BODY_FRAME)
        self._cdr_alpha = cdr.Int32()
        self._delay_ns = command_delay_ns(self.config['delay.command_s'])
        self.meas_topic = ODOM if self.measurement_type == 'odom' else POSE
        meas_type = Odometry if self.measurement_type == 'odom' else Pose2D
        self.live = not self._ros_time_active()
        # live, the step thread takes the measurements (taking.py: no executor wake-up and
        # no callback per message); under sim time the executor serves them, as the timer
        self._taker: Any = None
        self._meas_sub: Any = None
        if self.live:
            self._taker = taking.untended_node(self, 'measurements')
            self._meas_sub = taking.subscribe(self, self._taker, meas_type, self.meas_topic,
                                              qos_profile_sensor_data)
        else:
            self.create_subscription(meas_type, self.meas_topic,
                                     self._on_odom if meas_type is Odometry else self._on_pose,
                                     qos_profile_sensor_data)
        # whether the clock runs on /clock, read once here and again when use_sim_time is set
        # (reading it costs about 25 us a measurement in the node)
        self._sim_time = not self.live
        self.timer: Any = None
        self.ticker: Optional[Ticker] = None
        # issue 12: cmd_vel (Twist or TwistStamped), path, goal_pose, ~/stop, ~/start,
        # /diagnostics. Before the step starts: its thread steps (and publishes through
        # these) from its first deadline on; the deadlines are absolute, so the time spent
        # creating them does not move the step off its grid.
        self.interfaces = ControllerInterfaces(self)
        self.pub_cmd = self.interfaces.cmd.publisher
        self._start_step_timer(self.config['rate_hz'])
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.get_logger().info(
            f'i-PID {self.config["controller.law"]} at {self.config["rate_hz"]:g} Hz, '
            f'reference {self.get_parameter("reference.type").value}, '
            f'measurement {self.measurement_type}'
            + (f', preset {self.preset}' if self.preset else ''))
        if self.ticker is not None:
            self.get_logger().info(
                'step timer: own thread on CLOCK_REALTIME deadlines, '
                + ('real-time priority (SCHED_FIFO)' if self.ticker.realtime is None else
                   f'normal priority (SCHED_FIFO not permitted: {self.ticker.realtime})'))

    # ------------------------------------------------------------------ measurements
    def _on_pose(self, msg: Pose2D, info: Any = None) -> None:
        if self._sim_time:
            self._offer(self.get_clock().now().nanoseconds, msg.x, msg.y, msg.theta)
            return
        # the node clock is the system clock (CLOCK_REALTIME), as time.time_ns reads it
        stamp = now = time.time_ns()
        if isinstance(info, dict):
            # taken by the step thread after it arrived: its arrival time (the reader's)
            rec = info.get('received_timestamp')
            if rec and now - 1_000_000_000 < rec <= now:
                stamp = rec
            # the publisher's write time, on the same (system) clock: the sample time
            src = info.get('source_timestamp') if self.pose_stamp == 'source' else None
            if src and now - 1_000_000_000 < src <= now:
                stamp = src
        self._offer(stamp, msg.x, msg.y, msg.theta)

    def _take_measurements(self) -> None:
        """Hand the measurements that arrived since the last step to ``_offer``, oldest first."""
        if self.meas_topic == ODOM:
            for msg, _info in taking.take_all(self._meas_sub):
                self._on_odom(msg)
        else:
            for msg, info in taking.take_all(self._meas_sub):
                self._on_pose(msg, info)

    def _ros_time_active(self) -> bool:
        clock = self.get_clock()
        return bool(getattr(clock, 'ros_time_is_active', False))

    def _on_odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        q = msg.pose.pose.orientation  # yaw; NaN (no heading) if the quaternion is not finite
        yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        if msg.header.frame_id:  # issue 12: paths and goals must be in this frame
            self.interfaces.measurement_frame = msg.header.frame_id
        self._offer(stamp_ns(msg.header.stamp), p.x, p.y, yaw)

    def _offer(self, ns: int, x: float, y: float, theta: float = math.nan) -> None:
        with self._lock:
            prev = self._latest[0] if self._latest is not None else None
            if not (math.isfinite(x) and math.isfinite(y)):
                reason = f'non-finite measurement ({x}, {y})'
            elif prev is not None and ns <= prev:
                reason = (f'out-of-order measurement (stamp {ns * 1e-9:.6f} <= '
                          f'{prev * 1e-9:.6f})')
            else:
                self._latest = (ns, x, y, float(theta))
                self._fresh = True
                return
            self.n_dropped += 1
        self.get_logger().warn(f'dropping {reason}; {self.n_dropped} dropped so far',
                               throttle_duration_sec=2.0)

    def core_time(self, stamp: Any) -> float:
        """
        Time (s) of a stamp as the core sees it: relative to the integer ``time_origin``.

        The core runs on times relative to a whole second near the start, as the offline loop
        does (epoch times near 1.8e9 s leave only 0.2 us of float resolution).
        """
        return core_time(stamp.sec, stamp.nanosec, self.time_origin)

    # ------------------------------------------------------------------ control
    def _start_step_timer(self, rate_hz: float) -> None:
        """
        Start the step timer, its steps on the clock's grid of its period.

        Live: a ``Ticker`` thread on deadlines at multiples of the period of CLOCK_REALTIME
        (the system clock of rcl), each step in its own cell of that grid. Under sim time: an
        rcl timer on the ROS clock; a ROS-time timer created before ``/clock`` runs is created
        at time 0, so its steps fall on whole multiples of the period. A bag played in
        lockstep (``ipid_bag play --lockstep``) can then repeat every recorded step time.
        """
        period_ns = int(float(1.0 / rate_hz) * 1e9)  # as rclpy's create_timer rounds it
        if self.live:
            if self.ticker is not None:
                self.ticker.retime(period_ns)
            else:
                self.ticker = Ticker(period_ns, self._on_deadline, clock=time.time_ns,
                                     aligned=True, catch_up=False, name='ipid_step').start()
        else:
            self.timer = self.create_timer(1.0 / rate_hz, self._tick)

    def _on_deadline(self, _deadline_ns: int, now_ns: int) -> None:
        self._step(now_ns)

    def _tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if now_ns == 0:
            return  # use_sim_time and no /clock yet
        self._step(now_ns)

    def _step(self, now_ns: int) -> None:
        """One step at the node-clock time ``now_ns`` (ns): measurement in, messages out."""
        sec = now_ns // NS
        if self.time_origin is None or (sec - self.time_origin) < self._t_prev_sec:
            if self.time_origin is not None:
                self.get_logger().warn('time jumped back: restarting the controller')
                self.controller = Controller(self.config)
                with self._lock:
                    self._latest, self._fresh = None, False
            self.time_origin = sec
            self._t_prev_sec = 0
            self.get_logger().info(f'time origin {self.time_origin} s')
        origin = self.time_origin
        t_now = core_time_ns(now_ns, origin)
        if self._meas_sub is not None:
            self._take_measurements()
        self._t_prev_sec = sec - origin
        with self._lock:
            pending, self._pending = self._pending, None
            taken = self._latest if self._fresh else None
            self._fresh = False
        if pending is not None:
            self._swap(pending)
        self.interfaces.apply_pending(self.controller, self.core_time)  # issue 12
        m = None
        if taken is not None:
            m = Measurement(core_time_ns(taken[0], origin), taken[1], taken[2], taken[3])
        out = self.controller.step(t_now, m)
        self.n_steps += 1
        self.interfaces.record_step(now_ns, t_now, out,
                                    None if m is None else m.stamp)  # issue 12
        self._publish(now_ns, t_now, out, None if taken is None else taken[0], m)
        if out.status != self._status:
            log = self.get_logger()
            if out.status == Status.TIMEOUT:
                log.warn(f'no valid measurement for {self.config["timeouts.measurement_s"]:g}'
                         ' s: zero command')
            elif out.status == Status.OK:
                log.info('measurements received: controlling')
            elif out.status == Status.RESET:
                log.warn('non-finite command: estimators restarted')
            elif out.status == Status.NO_PATH:  # issue 12
                log.info('reference.type path: zero command until a path arrives on path')
            self._status = out.status
        if not self._waiting_said and self._status != Status.OK and self._latest is None:
            self._waiting_said = True
            self.get_logger().info(f'waiting for a first measurement on {self.meas_topic} '
                                   '(zero command until then)')

    def housekeeping(self) -> None:
        """Report missed steps and stray publishers (call about every 0.1 s)."""
        now = time.monotonic()
        if now < self._next_check:
            return
        self._next_check = now + 1.0
        log = self.get_logger()
        if self.ticker is not None:
            if self.ticker.error is not None:
                raise self.ticker.error
            missed = self.ticker.n_missed
            if missed > self._missed_reported:
                late = max(self.ticker.lateness, default=0)
                log.warn(f'step timer: {missed - self._missed_reported} steps missed (late by '
                         f'more than a period; {missed} in all, worst lateness of the last '
                         f'1000 steps {late * 1e-6:.1f} ms): the machine is overloaded',
                         throttle_duration_sec=5.0)
                self._missed_reported = missed
        n_cmd = self.count_publishers('cmd_vel')
        if n_cmd > 1:
            log.warn(f'cmd_vel has {n_cmd - 1} other publisher(s): another node drives this '
                     'robot (a stray controller on this ROS_DOMAIN_ID?)',
                     throttle_duration_sec=10.0)
        n_meas = self.count_publishers(self.meas_topic)
        if n_meas > 1:
            log.warn(f'{self.meas_topic} has {n_meas} publishers: measurements from several '
                     'sources are mixed (a stray simulator on this ROS_DOMAIN_ID?)',
                     throttle_duration_sec=10.0)

    def destroy_node(self) -> None:
        """Stop the step thread, then destroy the node."""
        if self.ticker is not None:
            self.ticker.stop()
        if self._taker is not None:
            self._taker.destroy_node()
        super().destroy_node()

    def _swap(self, config: ControllerConfig) -> None:
        old_rate = self.config['rate_hz']
        kept = self.controller.reconfigure(config)
        self.config = config
        self._delay_ns = command_delay_ns(config['delay.command_s'])
        if config['rate_hz'] != old_rate:
            if self.timer is not None:
                self.timer.cancel()
                self.destroy_timer(self.timer)
                self.timer = None
            self._start_step_timer(config['rate_hz'])
        self.get_logger().info('parameters applied'
                               + ('' if kept else ' (estimators restarted)'))

    def _publish(self, now_ns: int, t_now: float, out: StepOutput,
                 measurement_ns: Optional[int], m: Optional[Measurement]) -> None:
        """Publish one step's messages: step time ``now_ns``, the measurement's stamp."""
        self.interfaces.cmd.publish(out.v, out.omega, now_ns)  # issue 12: maybe stamped
        self.pub_u.publish(self._cdr_u.pack(now_ns, *u_vector(out)))
        if m is not None and self.step_topics:
            self.pub_meas.publish(self._cdr_meas.pack(measurement_ns,
                                                      *measurement_point(m.x, m.y, t_now)))
        if out.status not in APPLY_STATUSES:  # issue 12: also while stopped
            return
        self._n_ok += 1
        every = self.estimates_every
        if every <= 0 or (self._n_ok - 1) % every:
            return
        # apply_stamp_ns(now_ns, delay.command_s), the delay's ns computed once per config
        apply_ns = now_ns + self._delay_ns
        self.pub_ref.publish(self._cdr_ref.pack(apply_ns, *reference_point(out)))
        self.pub_est.publish(self._cdr_est.pack(apply_ns, *estimate_values(out)))
        self.pub_f.publish(self._cdr_f.pack(apply_ns, *f_hat_vector(out)))
        self.pub_alpha.publish(self._cdr_alpha.pack(int(out.alpha_index)))

    def publish_zero(self) -> None:
        """Publish a zero command (used at shutdown)."""
        self.interfaces.cmd.publish(0.0, 0.0, self.get_clock().now().nanoseconds)  # issue 12

    # ------------------------------------------------------------------ parameters
    def _merged(self, params: Sequence[Any]) -> dict[str, Any]:
        flat = current_values(self, CORE_NAMES)
        for p in params:
            if p.name in flat:
                flat[p.name] = to_python(p.value)
        return flat

    def _validate_parameters(self, params: Sequence[Any]) -> SetParametersResult:
        try:
            ControllerConfig.from_params(self._merged(params))
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: Sequence[Any]) -> None:
        if any(p.name == 'use_sim_time' for p in params):
            self._sim_time = self._ros_time_active()  # the TimeSource has switched it
        if not any(p.name in CORE_NAMES for p in params):
            return
        config = ControllerConfig.from_params(self._merged([]))
        with self._lock:
            self._pending = config


def _publish_final_zero(node: IpidControllerNode) -> None:
    """Stop the step thread, then send the final zero command (twice, 50 ms apart)."""
    if node.ticker is not None:
        node.ticker.stop()
    try:
        node.publish_zero()
        time.sleep(0.05)
        node.publish_zero()
        time.sleep(0.05)
    except Exception:  # noqa: B902 (context already gone: nothing to send)
        pass


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run the controller node until SIGINT/SIGTERM; return the exit code."""
    def help_text() -> str:
        return usage(NODE_NAME, __doc__.strip().splitlines()[0], ALL_PARAMS,
                     'topics: pose or odom, path, goal_pose (in); cmd_vel, reference, ipid/u, '
                     'ipid/measurement, ipid/estimate, ipid/f_hat, ipid/alpha_index, '
                     '/diagnostics (out); services: ~/stop, ~/start\n' + EXIT_HELP)
    return run_node(NODE_NAME, help_text, IpidControllerNode, args, _publish_final_zero)


if __name__ == '__main__':
    sys.exit(main())
