"""
The topics of the two nodes and the layout of the controller's step messages, defined once.

ROS-free (no rclpy, no message classes): names, ROS 2 type names and pure functions from a
``StepOutput`` to the field values the controller node publishes, and back from recorded
messages. The controller node fills its messages with these functions; ``ipid_bag`` (recorder
defaults, ``rerun``, ``report``, ``play --lockstep``) and ``ipid_run`` read and write the same
topics through them, so a name or a field cannot drift between a publisher and its readers.

Names are relative, as the nodes create them (namespaces and remapping work); a bag holds the
absolute ones (``absolute``). ``cmd_vel`` is geometry_msgs/Twist, or TwistStamped with
``cmd_vel.stamped: true`` (``CMD_VEL_TYPES``); ``twist_of`` reads either.

The step messages (see ``ipid_controller/controller_node.py`` for what each means):

- ``ipid/u`` (Vector3Stamped), stamped with the step time ``t_now``: ``u_vector``;
- ``ipid/measurement`` (PointStamped, frame ``odom``), stamped with the measurement's stamp:
  ``measurement_point`` (x, y = the position, z = the step time as the core saw it);
- while the status is one of ``APPLY_STATUSES``, stamped with ``apply_stamp_ns`` (the step
  time plus ``delay.command_s``): ``reference`` (PointStamped, frame ``odom``:
  ``reference_point``), ``ipid/estimate`` (Odometry, frame ``odom``, child ``base_link``:
  ``estimate_values``), ``ipid/f_hat`` (Vector3Stamped: ``f_hat_vector``) and
  ``ipid/alpha_index`` (Int32: ``StepOutput.alpha_index``).
"""
from __future__ import annotations

import math
from types import MappingProxyType
from typing import Any

from ipid_controller.core.modes import Status
from ipid_controller.core.timebase import NS

CMD_VEL = 'cmd_vel'
POSE = 'pose'
ODOM = 'odom'
GROUND_TRUTH = 'ground_truth'
REFERENCE = 'reference'
U = 'ipid/u'
MEASUREMENT = 'ipid/measurement'
ESTIMATE = 'ipid/estimate'
F_HAT = 'ipid/f_hat'
ALPHA_INDEX = 'ipid/alpha_index'
CLOCK = '/clock'

TWIST = 'geometry_msgs/msg/Twist'
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'
#: The types ``cmd_vel`` may have (``cmd_vel.stamped`` false / true).
CMD_VEL_TYPES = (TWIST, TWIST_STAMPED)

#: Relative topic name -> ROS 2 message type (``cmd_vel``: its default, Twist).
TYPES: MappingProxyType[str, str] = MappingProxyType({
    CMD_VEL: TWIST,
    POSE: 'geometry_msgs/msg/Pose2D',
    ODOM: 'nav_msgs/msg/Odometry',
    GROUND_TRUTH: 'nav_msgs/msg/Odometry',
    REFERENCE: 'geometry_msgs/msg/PointStamped',
    ESTIMATE: 'nav_msgs/msg/Odometry',
    F_HAT: 'geometry_msgs/msg/Vector3Stamped',
    ALPHA_INDEX: 'std_msgs/msg/Int32',
    U: 'geometry_msgs/msg/Vector3Stamped',
    MEASUREMENT: 'geometry_msgs/msg/PointStamped',
    CLOCK: 'rosgraph_msgs/msg/Clock',
})

#: The controller's outputs stamped with the apply time (step time + ``delay.command_s``).
APPLY_TOPICS = (REFERENCE, ESTIMATE, F_HAT)
#: Statuses in which those (and ``ipid/alpha_index``) are published.
APPLY_STATUSES = (Status.OK, Status.STOPPED)
#: Frames of the published messages.
WORLD_FRAME = 'odom'
BODY_FRAME = 'base_link'


def absolute(name: str) -> str:
    """Return the name in the root namespace (``ipid/u`` -> ``/ipid/u``)."""
    return name if name.startswith('/') else '/' + name


def allowed_types(name: str) -> tuple[str, ...]:
    """Return the message types a topic of the nodes may have (absolute or relative name)."""
    rel = name.lstrip('/') if name != CLOCK else CLOCK
    if rel == CMD_VEL:
        return CMD_VEL_TYPES
    typename = TYPES.get(rel)
    return (typename,) if typename else ()


def cmd_vel_type(stamped: bool) -> str:
    """Return the type of ``cmd_vel`` for ``cmd_vel.stamped``."""
    return TWIST_STAMPED if stamped else TWIST


# ---------------------------------------------------------------------- encoding
def u_vector(out: Any) -> tuple[float, float, float]:
    """Return the ``ipid/u`` vector (x, y, z) = (xi m/s^2, omega rad/s, v m/s) of a step."""
    return out.xi, out.omega, out.v


def measurement_point(x: float, y: float, t_step: float) -> tuple[float, float, float]:
    """Return the ``ipid/measurement`` point: the position passed, the step time (core s)."""
    return x, y, t_step


def command_delay_ns(delay_s: float) -> int:
    """Return ``delay.command_s`` in ns, as the stamps of the apply-time outputs add it."""
    return int(round(delay_s * NS))


def apply_stamp_ns(step_ns: int, delay_s: float) -> int:
    """Return the stamp (ns) of the apply-time outputs: step time + ``delay.command_s``."""
    return int(step_ns) + command_delay_ns(delay_s)


def reference_point(out: Any) -> tuple[float, float]:
    """Return the ``reference`` point (x, y) of a ``StepOutput`` (m)."""
    xy = out.xy()  # (issue 9: the floats, no arrays)
    return float(xy[0]), float(xy[1])


def estimate_values(out: Any) -> tuple[float, float, float, float, float, float]:
    """
    Return the ``ipid/estimate`` fields of a ``StepOutput``: ``(x, y, qz, qw, v, omega)``.

    ``pose.pose.position`` x, y = the estimated position, ``orientation`` the estimated heading
    as a quaternion about z, ``twist.twist.linear.x`` = v and ``angular.z`` = omega commanded.
    """
    half = 0.5 * out.theta_hat
    xy = out.xy()
    return float(xy[4]), float(xy[5]), math.sin(half), math.cos(half), out.v, out.omega


def f_hat_vector(out: Any) -> tuple[float, float]:
    """Return the ``ipid/f_hat`` vector (x, y) of a ``StepOutput``: F estimated (m/s^2)."""
    xy = out.xy()
    return float(xy[8]), float(xy[9])


def header_fields(ns: int, frame_id: str = '') -> dict[str, Any]:
    """Return a ``std_msgs/Header`` as a field dict (for the bag writer)."""
    return {'stamp': {'sec': int(ns) // NS, 'nanosec': int(ns) % NS}, 'frame_id': frame_id}


def step_messages(step_ns: int, out: Any, delay_ns: int, cmd_type: str = TWIST,
                  cmd_frame: str = BODY_FRAME) -> list[tuple[str, str, dict[str, Any]]]:
    """
    Return what the controller node publishes for one step (except ``ipid/measurement``).

    As ``(absolute topic, type, fields)`` for the bag writer, in the node's layout (the
    functions above). ``cmd_type`` is one of ``CMD_VEL_TYPES``; a TwistStamped is stamped
    with the step time and ``cmd_frame``, as the node does.
    """
    twist = {'linear': {'x': out.v}, 'angular': {'z': out.omega}}
    cmd = ({'header': header_fields(step_ns, cmd_frame), 'twist': twist}
           if cmd_type == TWIST_STAMPED else twist)
    xi, omega, v = u_vector(out)
    msgs = [
        (absolute(CMD_VEL), cmd_type, cmd),
        (absolute(U), TYPES[U], {'header': header_fields(step_ns),
                                 'vector': {'x': xi, 'y': omega, 'z': v}}),
    ]
    if out.status not in APPLY_STATUSES:
        return msgs
    ns = int(step_ns) + int(delay_ns)
    rx, ry = reference_point(out)
    ex, ey, qz, qw, ev, ew = estimate_values(out)
    fx, fy = f_hat_vector(out)
    msgs += [
        (absolute(REFERENCE), TYPES[REFERENCE], {'header': header_fields(ns, WORLD_FRAME),
                                                 'point': {'x': rx, 'y': ry}}),
        (absolute(ESTIMATE), TYPES[ESTIMATE], {
            'header': header_fields(ns, WORLD_FRAME), 'child_frame_id': BODY_FRAME,
            'pose': {'pose': {'position': {'x': ex, 'y': ey},
                              'orientation': {'z': qz, 'w': qw}}},
            'twist': {'twist': {'linear': {'x': ev}, 'angular': {'z': ew}}}}),
        (absolute(F_HAT), TYPES[F_HAT], {'header': header_fields(ns),
                                         'vector': {'x': fx, 'y': fy}}),
        (absolute(ALPHA_INDEX), TYPES[ALPHA_INDEX], {'data': int(out.alpha_index)}),
    ]
    return msgs


# ---------------------------------------------------------------------- decoding
def decode_u(msg: Any) -> tuple[float, float, float]:
    """Return ``(xi, omega, v)`` of a recorded ``ipid/u``."""
    v = msg.vector
    return float(v.x), float(v.y), float(v.z)


def decode_measurement(msg: Any) -> tuple[float, float, float]:
    """Return ``(x, y, t_step)`` of a recorded ``ipid/measurement`` (t_step: core s)."""
    p = msg.point
    return float(p.x), float(p.y), float(p.z)


def decode_reference(msg: Any) -> tuple[float, float]:
    """Return ``(x, y)`` of a recorded ``reference``."""
    return float(msg.point.x), float(msg.point.y)


def twist_of(msg: Any) -> Any:
    """Return the Twist of a ``cmd_vel`` message, Twist or TwistStamped."""
    return msg.twist if hasattr(msg, 'header') and hasattr(msg, 'twist') else msg


def decode_cmd_vel(msg: Any) -> tuple[float, float]:
    """Return ``(v, omega)`` of a ``cmd_vel`` message, Twist or TwistStamped."""
    t = twist_of(msg)
    return float(t.linear.x), float(t.angular.z)


def decode_odometry(msg: Any) -> tuple[float, float, float, float]:
    """Return ``(x, y, theta, v)`` of an Odometry (``ground_truth``, ``odom``, estimate)."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return (float(p.x), float(p.y), 2.0 * math.atan2(q.z, q.w),
            float(msg.twist.twist.linear.x))
