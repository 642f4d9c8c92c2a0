"""
``sim_unicycle``: the unicycle of eq. (1) as a ROS 2 node, in the manner of turtlesim.

Topics (relative names, so namespaces and remapping work):

- subscribes ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``cmd_vel.stamped``,
  best-effort QoS, which matches reliable and
  best-effort publishers): ``linear.x`` = v (m/s), ``angular.z`` = omega (rad/s). The model
  is integrated exactly up to the arrival time of each command, which then acts from that
  instant on (live, the tick thread takes the commands that arrived since the last tick from
  the DDS reader, each with its arrival time: ``ipid_controller.taking``, a hidden node
  ``_sim_unicycle_commands`` that no executor spins; under sim time the executor serves
  them, on arrival). Non-finite commands are ignored (throttled warning); the command is
  clipped to ``limits.*``; a command older than ``cmd_timeout_s`` stops the robot (0 disables).
- publishes at ``rate_hz``: ``pose`` (geometry_msgs/Pose2D, the noisy measurement), ``odom``
  (nav_msgs/Odometry, frame ``odom``, child ``base_link``, stamped with the sample time: the same
  noisy pose with its covariance from the noise std, twist = the applied command) and
  ``ground_truth`` (nav_msgs/Odometry: the true state, twist = the applied v and omega),
  published serialized (``ipid_controller.cdr``: constant fields written once).
- ``publish_clock: true``: the simulator owns time. It publishes ``/clock`` and advances the
  simulated time by ``1 / rate_hz`` per wall tick of ``1 / (rate_hz * time_scale)`` s, so
  ``time_scale > 1`` runs faster than real time (start the controller with
  ``-p use_sim_time:=true``).
- service ``reset`` (std_srvs/Trigger): back to the initial pose, at rest, noise restarted.

Parameters: ``SIM_PARAMS`` of ``ipid_controller.core.params`` (``sim_unicycle --help`` lists
them). ``initial_pose``, ``cmd_timeout_s`` and ``limits.*`` can change at run time
(``initial_pose`` takes effect at the next reset), and so can ``paused``: while it is true the
robot holds still and nothing is published, so a run can be started (``paused:=false``) once
every subscriber, e.g. a recorder, is in place; the others are read-only.

Timing: on the system clock (and with ``publish_clock``) the ticks come from a thread of its
own on absolute CLOCK_MONOTONIC deadlines (``ipid_controller.ticker``, under SCHED_FIFO when
the system permits it; one line says whether); a tick that wakes late samples the state at
the time it runs, and ticks missed by up to 10 periods are made up at once, so the rate holds
on average (more are skipped and reported). Under ``use_sim_time`` the tick is an rcl timer
on the ROS clock. SIGINT/SIGTERM end the node with exit status 0 at any moment; a bad
parameter at start-up (file, ``-p``) ends it with status 2 and one line naming it.
"""
from __future__ import annotations

# first of all (the ROS imports below take 0.2-1 s): a stop signal during them ends the node
# quietly
if __name__ == '__main__' or __import__('os').path.basename(
        __import__('sys').argv[0]) == 'sim_unicycle':
    from ipid_controller.supervisor import STOP
    STOP.install()

import math
import sys
import threading
import time
from typing import Any, Optional, Sequence

from geometry_msgs.msg import Pose2D, Twist, TwistStamped
from ipid_controller import cdr, taking, topics
from ipid_controller.core.closed_loop import sim_from_params
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.params import SIM_PARAMS
from ipid_controller.node_interfaces import create_cmd_vel_subscription
from ipid_controller.node_main import EXIT_HELP, run_node
from ipid_controller.ros_params import (check_declared, check_no_unknown, current_values,
                                        declare_specs, to_python, usage)
from ipid_controller.ticker import Ticker
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock as ClockMsg
from std_srvs.srv import Trigger

NODE_NAME = 'sim_unicycle'
DYNAMIC = ('initial_pose', 'cmd_timeout_s', 'limits.v_max', 'limits.omega_max', 'paused')


def _yaw_quaternion(theta: float) -> tuple[float, float]:
    """(z, w) of the quaternion of a rotation by ``theta`` about z."""
    return math.sin(0.5 * theta), math.cos(0.5 * theta)


def _stamp_ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


class SimUnicycle(Node):
    """
    The simulator node (see the module docstring).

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
        names = [s.name for s in SIM_PARAMS]
        check_no_unknown(self, names)
        read_only = [n for n in names if n not in DYNAMIC]
        self._params = declare_specs(self, SIM_PARAMS, read_only=read_only)
        self.model, self.noise, p = sim_from_params(self._params)
        self.cmd_timeout_s = p['cmd_timeout_s']
        self.rate_hz = p['rate_hz']
        self.own_clock = bool(p['publish_clock'])
        self.time_scale = p['time_scale']
        self.paused = bool(p['paused'])
        self.last_cmd_t: Optional[float] = None
        self.n_cmd = 0
        self.n_ignored = 0
        self.n_stale_stops = 0

        self._lock = threading.Lock()  # the model: ticks, commands, parameters, reset
        self.pub_pose = self.create_publisher(Pose2D, topics.POSE, 10)
        self.pub_odom = self.create_publisher(Odometry, topics.ODOM, 10)
        self.pub_truth = self.create_publisher(Odometry, topics.GROUND_TRUTH, 10)
        # published serialized (ipid_controller.cdr): one buffer per topic, the constant
        # fields (frame ids, the truth's zero covariance) written once
        self._cdr_pose = cdr.Pose2D()
        self._cdr_odom = cdr.Odometry(topics.WORLD_FRAME, topics.BODY_FRAME)
        self._cdr_truth = cdr.Odometry(topics.WORLD_FRAME, topics.BODY_FRAME)
        self._cov_std: Optional[tuple[float, float, float]] = None
        self._cdr_clock = cdr.Clock()
        # best effort: a lost command is superseded 10 ms later, whereas a reliable reader
        # holds every later command until the lost one is resent (~0.2 s measured)
        # issue 12: Twist or, with cmd_vel.stamped, TwistStamped
        self.live = self.own_clock or not self.get_parameter('use_sim_time').value
        self._stamped = bool(p['cmd_vel.stamped'])
        self._taker: Any = None
        self._cmd_sub: Any = None
        if self.live:  # the tick thread takes the commands (taking.py), each at its arrival
            self._taker = taking.untended_node(self, 'commands')
            self._cmd_sub = taking.subscribe(self, self._taker,
                                             TwistStamped if self._stamped else Twist,
                                             topics.CMD_VEL, qos_profile_sensor_data)
        else:
            create_cmd_vel_subscription(self, self._stamped, self._on_cmd,
                                        qos_profile_sensor_data)
        self.create_service(Trigger, 'reset', self._on_reset)

        self.timer: Any = None
        self.ticker: Optional[Ticker] = None
        if self.own_clock:
            if self.get_parameter('use_sim_time').value:
                self.get_logger().warn('publish_clock is true: the simulator owns time and '
                                       'ignores use_sim_time')
            self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, 10)
            self.sim_t = 0.0
            self.model.reset(self.sim_t)
            period_s = 1.0 / (self.rate_hz * self.time_scale)
        else:
            self.pub_clock = None
            self.sim_t = self._clock_now()
            self.model.reset(self.sim_t)
            period_s = 1.0 / self.rate_hz
        if self.live:
            self.ticker = Ticker(int(period_s * 1e9), lambda _d, _n: self._tick(),
                                 clock=time.monotonic_ns, aligned=False, catch_up=True,
                                 name='sim_tick').start()
        else:
            self.timer = self.create_timer(period_s, self._tick)
        self._missed_reported = 0
        self._next_check = 0.0
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.get_logger().info(
            f'unicycle at {self.model.x0.tolist()}, {self.rate_hz:g} Hz, noise std '
            f'{self._noise_std().round(4).tolist()} m'
            + (f', publishing /clock x{self.time_scale:g}' if self.own_clock else '')
            + (', paused' if self.paused else ''))
        if self.ticker is not None:
            self.get_logger().info(
                'tick timer: own thread on CLOCK_MONOTONIC deadlines, '
                + ('real-time priority (SCHED_FIFO)' if self.ticker.realtime is None else
                   f'normal priority (SCHED_FIFO not permitted: {self.ticker.realtime})'))

    def housekeeping(self) -> None:
        """Report missed ticks (call about every 0.1 s)."""
        now = time.monotonic()
        if self.ticker is None or now < self._next_check:
            return
        self._next_check = now + 1.0
        if self.ticker.error is not None:
            raise self.ticker.error
        missed = self.ticker.n_missed
        if missed > self._missed_reported:
            self.get_logger().warn(f'tick timer: {missed - self._missed_reported} ticks '
                                   f'skipped ({missed} in all): the machine is overloaded',
                                   throttle_duration_sec=5.0)
            self._missed_reported = missed

    def destroy_node(self) -> None:
        """Stop the tick thread, then destroy the node."""
        if self.ticker is not None:
            self.ticker.stop()
        if self._taker is not None:
            self._taker.destroy_node()
        super().destroy_node()

    # ------------------------------------------------------------------ time
    def _clock_now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def now_s(self) -> float:
        """Return the current simulation time (s)."""
        return self.sim_t if self.own_clock else self._clock_now()

    def _noise_std(self) -> np.ndarray:
        return self.noise.std() if self.noise is not None else np.zeros(2)

    # ------------------------------------------------------------------ callbacks
    def _on_cmd(self, msg: Twist, arrived_ns: Optional[int] = None) -> None:
        """Apply a command from now on, or from ``arrived_ns`` (system clock) if earlier."""
        if self.paused:
            return
        v, omega = msg.linear.x, msg.angular.z
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.n_ignored += 1
            self.get_logger().warn(f'ignoring non-finite cmd_vel (v={v}, omega={omega}); '
                                   f'{self.n_ignored} so far', throttle_duration_sec=2.0)
            return
        with self._lock:
            t = self.now_s()
            if arrived_ns and not self.own_clock:
                # taken at a tick: from its arrival on (advance is a no-op before the state)
                t = min(t, arrived_ns * 1e-9)
            # a command after a silence longer than cmd_timeout_s (the simulator was stopped,
            # say): the robot stopped at the timeout first, as a tick in between would have
            stale = self._stop_if_stale(t)
            self.model.advance(t)
            self.model.set_command(v, omega)
            self.last_cmd_t = t
            self.n_cmd += 1
        if stale:
            self._warn_stale()

    def _stop_if_stale(self, t: float) -> bool:
        """Stop the robot at ``last_cmd_t + cmd_timeout_s`` if that is before ``t`` (locked)."""
        if not (self.cmd_timeout_s > 0.0 and self.last_cmd_t is not None
                and t - self.last_cmd_t > self.cmd_timeout_s
                and (self.model.v_target != 0.0 or self.model.omega_target != 0.0)):
            return False
        self.model.advance(self.last_cmd_t + self.cmd_timeout_s)
        self.model.set_command(0.0, 0.0)
        self.n_stale_stops += 1
        return True

    def _warn_stale(self) -> None:
        self.get_logger().warn(f'no cmd_vel for {self.cmd_timeout_s:g} s: stopping',
                               throttle_duration_sec=2.0)

    def _take_commands(self) -> None:
        """Apply the commands that arrived since the last tick, oldest first."""
        for msg, info in taking.take_all(self._cmd_sub):
            self._on_cmd(msg.twist if self._stamped else msg, info.get('received_timestamp'))

    def _tick(self) -> None:
        if self._cmd_sub is not None:
            self._take_commands()  # (with publish_clock: at the time of the last tick)
        if self.paused:
            return
        with self._lock:
            if self.own_clock:
                self.sim_t += 1.0 / self.rate_hz
                self.pub_clock.publish(self._cdr_clock.pack(_stamp_ns(self.sim_t)))
            t = self.now_s()
            stale = self._stop_if_stale(t)
            state = self.model.advance(t).copy()
            z = self.noise.sample(state) if self.noise is not None else state.copy()
            v, omega = float(self.model.v), float(self.model.omega)
        if stale:
            self._warn_stale()
        self._publish(t, state, z, v, omega)

    def _publish(self, t: float, state: np.ndarray, z: np.ndarray, v: float,
                 omega: float) -> None:
        zx, zy, zt = float(z[0]), float(z[1]), float(z[2])
        self.pub_pose.publish(self._cdr_pose.pack(zx, zy, zt))
        ns = _stamp_ns(t)
        std = self._noise_std()
        theta_std = self.noise.theta_std if self.noise is not None else 0.0
        key = (float(std[0]), float(std[1]), float(theta_std))
        if key != self._cov_std:  # the std changes only with a measured signal power
            cov = [0.0] * 36
            cov[0], cov[7], cov[35] = key[0] ** 2, key[1] ** 2, key[2] ** 2
            self._cdr_odom.set_pose_covariance(cov)
            self._cov_std = key
        self.pub_odom.publish(self._cdr_odom.pack(ns, zx, zy, *_yaw_quaternion(zt), v, omega))
        sx, sy, st = float(state[0]), float(state[1]), float(state[2])
        self.pub_truth.publish(self._cdr_truth.pack(ns, sx, sy, *_yaw_quaternion(st), v,
                                                    omega))

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        with self._lock:
            t = self.now_s()
            self.model.reset(t)
            if self.noise is not None:
                self.noise.reset()
            self.last_cmd_t = None
        response.success = True
        response.message = f'reset to {self.model.x0.tolist()} at t={t:.3f} s'
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ parameters
    def _merged(self, params: Sequence[Any]) -> dict[str, Any]:
        flat = current_values(self, [s.name for s in SIM_PARAMS])
        for p in params:
            if p.name in flat:
                flat[p.name] = to_python(p.value)
        return flat

    def _validate_parameters(self, params: Sequence[Any]) -> SetParametersResult:
        try:
            sim_from_params(self._merged(params))
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: Sequence[Any]) -> None:
        _model, _noise, p = sim_from_params(self._merged([]))
        with self._lock:
            self._apply_locked(p)

    def _apply_locked(self, p: dict[str, Any]) -> None:
        self.model.x0 = np.asarray(p['initial_pose'], dtype=float)
        self.model.v_max = p['limits.v_max']
        self.model.omega_max = p['limits.omega_max']
        self.model.reapply_command()  # re-clip the last command to the new limits
        self.cmd_timeout_s = p['cmd_timeout_s']
        if bool(p['paused']) != self.paused:
            t = self.now_s()
            self.model.advance(t)  # up to now with the old command, then hold still
            self.model.set_command(0.0, 0.0)
            self.last_cmd_t = None
            self.paused = bool(p['paused'])
            self.get_logger().info(('paused' if self.paused else 'running')
                                   + f' at t={t:.3f} s')


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run the simulator node until SIGINT/SIGTERM; return the exit code."""
    def help_text() -> str:
        return usage(NODE_NAME, __doc__.strip().splitlines()[0], SIM_PARAMS,
                     'topics: cmd_vel (in), pose, odom, ground_truth, /clock (out); '
                     'service: reset\n' + EXIT_HELP)
    return run_node(NODE_NAME, help_text, SimUnicycle, args)


if __name__ == '__main__':
    sys.exit(main())
