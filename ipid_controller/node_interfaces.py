"""
The ROS 2 interfaces a Jazzy user's stack expects (issue 12), as pieces the nodes call.

For the controller node, ``ControllerInterfaces(node)`` creates:

- ``cmd_vel``: ``CmdVelPublisher``, geometry_msgs/Twist or, with ``cmd_vel.stamped: true``,
  geometry_msgs/TwistStamped (``header.stamp`` = the step time, ``header.frame_id`` =
  ``cmd_vel.frame_id``), as nav2_util's ``TwistPublisher`` does for ``enable_stamped_cmd_vel``;
  published serialized (``ipid_controller.cdr``);
- subscription ``path`` (nav_msgs/Path): with ``reference.type: path`` each valid path becomes
  the reference (``ipid_controller.core.path_reference``: timed if the pose stamps strictly
  increase, else at ``reference.path.speed_mps`` along its arc length), its time origin the
  receipt; a new path replaces the current one;
- subscription ``goal_pose`` (geometry_msgs/PoseStamped, as RViz's "2D Goal Pose" publishes
  it): whatever the reference type, stabilisation at that point (the orientation is not
  used: the controller stabilises a position);
- services ``~/stop`` and ``~/start`` (std_srvs/Trigger): zero command until start; start
  restarts the current reference from now;
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every ``diagnostics.period_s``: one
  status ``<node name>: loop`` (as diagnostic_updater names a task), hardware_id ``none``
  (diagnostic_updater's advice for a device without one), from ``core.diagnostics.LoopStats``.

A path with a non-finite pose or fewer than 2 poses, a non-finite goal, or either in another
frame than the measurement's (a non-empty ``frame_id`` that differs) is rejected with a
warning naming it (throttled per topic and reason), and the current reference is kept.

Thread safety: the callbacks only queue requests; the node applies them between two steps
(``apply_pending``) and reports each step (``record_step``), whatever executor runs it.

For the simulator, ``create_cmd_vel_subscription`` subscribes Twist or TwistStamped.
"""
from __future__ import annotations

import threading
import time
from typing import Any, Callable, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from ipid_controller import cdr
from ipid_controller.core.controller import Controller, StepOutput
from ipid_controller.core.diagnostics import LoopReport, LoopStats
from ipid_controller.core.params import CONTROLLER_INTERFACE_PARAMS
from ipid_controller.core.path_reference import check_goal, path_from_poses, PathError
from ipid_controller.core.references import Point
from ipid_controller.ros_params import declare_specs
from ipid_controller.topics import APPLY_STATUSES
from nav_msgs.msg import Path
import numpy as np
from rclpy.node import Node
from std_srvs.srv import Trigger

#: Statuses for which the node still publishes ``reference`` (and the estimates).
REFERENCE_STATUSES = APPLY_STATUSES
_LEVELS = {0: DiagnosticStatus.OK, 1: DiagnosticStatus.WARN, 2: DiagnosticStatus.ERROR}
_THROTTLE_S = 2.0


class CmdVelPublisher:
    """
    ``cmd_vel`` as Twist or TwistStamped, chosen once at start (nav2_util::TwistPublisher).

    Parameters
    ----------
    node : Node
        The publishing node.
    stamped : bool
        Publish geometry_msgs/TwistStamped (else geometry_msgs/Twist).
    frame_id : str
        ``header.frame_id`` of a stamped command.
    qos : int or QoSProfile
        Publisher QoS.

    """

    def __init__(self, node: Node, stamped: bool, frame_id: str = 'base_link',
                 qos: Any = 10, topic: str = 'cmd_vel') -> None:
        self.stamped = bool(stamped)
        self.frame_id = frame_id
        self.publisher = node.create_publisher(TwistStamped if self.stamped else Twist, topic,
                                               qos)
        # published serialized (ipid_controller.cdr), the frame id written once
        self._stamped_cdr = cdr.TwistStamped(frame_id)
        self._twist_cdr = cdr.Twist()
        #: The last command published (v, omega).
        self.last = (0.0, 0.0)

    def publish(self, v: float, omega: float, stamp_ns: int = 0) -> None:
        """Publish ``linear.x = v``, ``angular.z = omega``; ``stamp_ns`` stamps a TwistStamped."""
        v, omega = float(v), float(omega)
        self.last = (v, omega)
        self.publisher.publish(self._stamped_cdr.pack(stamp_ns, v, omega) if self.stamped
                               else self._twist_cdr.pack(v, omega))


def create_cmd_vel_subscription(node: Node, stamped: bool, callback: Callable[[Twist], None],
                                qos: Any, topic: str = 'cmd_vel') -> Any:
    """Subscribe ``cmd_vel`` as Twist or TwistStamped; ``callback`` always gets the Twist."""
    if stamped:
        return node.create_subscription(TwistStamped, topic, lambda m: callback(m.twist), qos)
    return node.create_subscription(Twist, topic, callback, qos)


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class ControllerInterfaces:
    """
    The controller node's issue-12 interfaces (see the module docstring).

    Parameters
    ----------
    node : Node
        The controller node; its ``reference.*`` and ``rate_hz`` parameters are read from it.
        Declares the read-only ``CONTROLLER_INTERFACE_PARAMS`` on it.

    """

    def __init__(self, node: Node) -> None:
        self.node = node
        names = [s.name for s in CONTROLLER_INTERFACE_PARAMS]
        self.params = declare_specs(node, CONTROLLER_INTERFACE_PARAMS, read_only=names)
        self.cmd = CmdVelPublisher(node, self.params['cmd_vel.stamped'],
                                   self.params['cmd_vel.frame_id'])
        #: Frame of the measurements; the node sets it from an Odometry's header.
        self.measurement_frame = 'odom'
        self.stats = LoopStats(self.params['diagnostics.rate_warn_ratio'],
                               self.params['diagnostics.no_measurement_error_s'])
        self._lock = threading.Lock()
        self._requests: list[tuple] = []
        self._last_warn: dict[tuple[str, str], float] = {}
        self._suppressed: dict[tuple[str, str], int] = {}
        self.n_rejected = 0
        self.last_report: Optional[LoopReport] = None
        node.create_subscription(Path, 'path', self._on_path, 10)
        node.create_subscription(PoseStamped, 'goal_pose', self._on_goal, 10)
        node.create_service(Trigger, '~/stop', self._on_stop)
        node.create_service(Trigger, '~/start', self._on_start)
        self.pub_diag = node.create_publisher(DiagnosticArray, '/diagnostics', 1)
        self.diag_timer = node.create_timer(self.params['diagnostics.period_s'],
                                            self.publish_diagnostics)

    # ------------------------------------------------------------------ inputs
    def _reject(self, topic: str, kind: str, reason: str) -> None:
        """Warn (at most every 2 s per topic and kind of fault) that a message was rejected."""
        self.n_rejected += 1
        key = (topic, kind)
        now = time.monotonic()
        if now - self._last_warn.get(key, -1e9) < _THROTTLE_S:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        more = self._suppressed.pop(key, 0)
        self._last_warn[key] = now
        self.node.get_logger().warn(
            f'{topic} rejected: {reason}; keeping the current reference'
            + (f' ({more} more like it rejected since the last warning)' if more else ''))

    def _frame_ok(self, topic: str, frame_ids: list[str]) -> bool:
        for f in frame_ids:
            if f and f != self.measurement_frame:
                self._reject(topic, 'frame', f'frame_id {f!r} is not the measurement '
                             f'frame {self.measurement_frame!r}')
                return False
        return True

    def _on_path(self, msg: Path) -> None:
        # the time origin of a timed path: its receipt, read before the conversion and the
        # spline, which would delay it (about 3 us a pose: 30 ms for 10000 poses)
        recv = self.node.get_clock().now().to_msg()
        kind = self.node.get_parameter('reference.type').value
        if kind != 'path':
            self._reject('path', 'type', f'reference.type is {kind!r} (set reference.type '
                         'to path to follow paths)')
            return
        if not self._frame_ok('path', [msg.header.frame_id]
                              + [p.header.frame_id for p in msg.poses]):
            return
        ns = np.array([_stamp_ns(p.header.stamp) for p in msg.poses], dtype=np.int64)
        stamps = (ns - ns[0]) * 1e-9 if len(ns) else ns.astype(float)
        xy = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses],
                      dtype=float).reshape(-1, 2)
        try:
            ref = path_from_poses(stamps, xy,
                                  self.node.get_parameter('reference.path.speed_mps').value,
                                  self.node.get_parameter('reference.path.accel_mps2').value)
        except PathError as exc:
            self._reject('path', 'invalid', str(exc))
            return
        with self._lock:
            self._requests.append(('reference', ref, recv))
        self.node.get_logger().info(f'path: following {ref.describe()}')

    def _on_goal(self, msg: PoseStamped) -> None:
        if not self._frame_ok('goal_pose', [msg.header.frame_id]):
            return
        p = msg.pose.position
        try:
            goal = check_goal(p.x, p.y)
        except PathError as exc:
            self._reject('goal_pose', 'invalid', str(exc))
            return
        recv = self.node.get_clock().now().to_msg()
        with self._lock:
            self._requests.append(('reference', Point(point=(goal[0], goal[1])), recv))
        self.node.get_logger().info(
            f'goal_pose: stabilising at ({goal[0]:.3f}, {goal[1]:.3f})')

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response
                 ) -> Trigger.Response:
        with self._lock:
            self._requests.append(('stop',))
        response.success = True
        response.message = 'stopping: zero command until ~/start'
        self.node.get_logger().info(response.message)
        return response

    def _on_start(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        with self._lock:
            self._requests.append(('start',))
        response.success = True
        response.message = 'starting: the current reference restarts from now'
        self.node.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ the node's step
    def apply_pending(self, controller: Controller, core_time: Callable[[Any], float]) -> None:
        """Apply the queued requests to ``controller`` (call between two steps)."""
        if not self._requests:  # the usual case, without the lock (a list's truth is atomic)
            return
        with self._lock:
            requests, self._requests = self._requests, []
        for req in requests:
            if req[0] == 'reference':
                controller.set_reference(req[1], core_time(req[2]))
            elif req[0] == 'stop':
                controller.stop()
            else:
                controller.start()

    def record_step(self, now_ns: int, t_now: float, out: StepOutput,
                    measurement_stamp: Optional[float]) -> None:
        """Count one step: its stamp (ns), core time and output, the measurement's core time."""
        age = None if measurement_stamp is None else t_now - measurement_stamp
        self.stats.step(now_ns * 1e-9, out.status, age)

    def publish_diagnostics(self) -> None:
        """Publish the loop's status on /diagnostics (the diagnostics timer calls it)."""
        now = self.node.get_clock().now()
        if now.nanoseconds == 0:
            return  # use_sim_time and no /clock yet
        dropped = int(getattr(self.node, 'n_dropped', 0))
        controller = getattr(self.node, 'controller', None)
        dropped += int(getattr(controller, 'dropped', 0))
        report = self.stats.report(now.nanoseconds * 1e-9,
                                   float(self.node.get_parameter('rate_hz').value), dropped)
        self.last_report = report
        status = DiagnosticStatus()
        status.level = _LEVELS[report.level]
        status.name = f'{self.node.get_name()}: loop'
        status.message = report.message
        status.hardware_id = 'none'
        status.values = [KeyValue(key=k, value=v) for k, v in report.values]
        msg = DiagnosticArray()
        msg.header.stamp = now.to_msg()
        msg.status = [status]
        self.pub_diag.publish(msg)
