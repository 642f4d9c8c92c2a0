"""
The hand-serialized messages of ``ipid_controller.cdr`` against rclpy's own serialization.

Each class must give what ``rclpy.serialization.serialize_message`` gives for the same message:
the same length and, deserialized by rclpy, the same message (the padding bytes, which the rmw
leaves uninitialised, are the only bytes allowed to differ), for frame ids of every length
modulo the alignment and values of every sign, including infinities and NaN.
"""
from __future__ import annotations

import math
import random

from ipid_controller import cdr
import pytest

rclpy_serialization = pytest.importorskip('rclpy.serialization')
serialize_message = rclpy_serialization.serialize_message
deserialize_message = rclpy_serialization.deserialize_message

FRAMES = ('', 'a', 'ab', 'abc', 'odom', 'base_link', 'robot_1/odom', 'éü')
STAMPS = (0, 1, 1_700_000_000 * 10**9 + 999_999_999, -3 * 10**9 + 7, 2**31 * 10**9 - 1)


def _values(rng: random.Random, n: int) -> list[float]:
    pool = [0.0, -0.0, 1.5, -2.25, 1e-300, -1e300, math.inf, -math.inf, math.nan]
    return [rng.choice(pool) if rng.random() < 0.3 else rng.uniform(-1e3, 1e3)
            for _ in range(n)]


def _same(msg, data: bytes) -> None:
    """Check that ``data`` is ``msg`` serialized: same length, the same fields back."""
    assert isinstance(data, bytes)
    assert data[:4] == cdr.ENCAPSULATION
    assert len(data) == len(serialize_message(msg))
    back = deserialize_message(data, type(msg))
    assert _fields(back) == _fields(msg)


def _fields(msg):
    """Return a message's fields as nested tuples, NaN as a string (NaN != NaN)."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return tuple((name, _fields(getattr(msg, name)))
                     for name in msg.get_fields_and_field_types())
    if hasattr(msg, 'tolist'):
        return tuple(_fields(v) for v in msg.tolist())
    if isinstance(msg, (list, tuple)):
        return tuple(_fields(v) for v in msg)
    if isinstance(msg, float) and math.isnan(msg):
        return 'nan'
    return msg


def _stamp(header, ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(ns, 10**9)


def test_stamped_vectors_and_points():
    from geometry_msgs.msg import PointStamped, Vector3Stamped
    rng = random.Random(1)
    for frame in FRAMES:
        for ns in STAMPS:
            x, y, z = _values(rng, 3)
            m = Vector3Stamped()
            m.header.frame_id = frame
            _stamp(m.header, ns)
            m.vector.x, m.vector.y, m.vector.z = x, y, z
            _same(m, cdr.Vector3Stamped(frame).pack(ns, x, y, z))
            p = PointStamped()
            p.header.frame_id = frame
            _stamp(p.header, ns)
            p.point.x, p.point.y = x, y  # z left at its default, as pack's
            _same(p, cdr.PointStamped(frame).pack(ns, x, y))


def test_twists():
    from geometry_msgs.msg import Twist, TwistStamped
    rng = random.Random(2)
    for frame in FRAMES:
        for ns in STAMPS:
            v, w = _values(rng, 2)
            m = TwistStamped()
            m.header.frame_id = frame
            _stamp(m.header, ns)
            m.twist.linear.x, m.twist.angular.z = v, w
            _same(m, cdr.TwistStamped(frame).pack(ns, v, w))
            t = Twist()
            t.linear.x, t.angular.z = v, w
            _same(t, cdr.Twist().pack(v, w))


def test_odometry_with_and_without_covariances():
    from nav_msgs.msg import Odometry
    rng = random.Random(3)
    for frame in FRAMES:
        for child in FRAMES[::-1]:
            ns = rng.choice(STAMPS)
            x, y, qz, qw, v, w = _values(rng, 6)
            m = Odometry()
            m.header.frame_id, m.child_frame_id = frame, child
            _stamp(m.header, ns)
            pose = m.pose.pose
            pose.position.x, pose.position.y = x, y
            pose.orientation.z, pose.orientation.w = qz, qw
            m.twist.twist.linear.x, m.twist.twist.angular.z = v, w
            packer = cdr.Odometry(frame, child)
            _same(m, packer.pack(ns, x, y, qz, qw, v, w))
            pose_cov, twist_cov = _values(rng, 36), _values(rng, 36)
            m.pose.covariance, m.twist.covariance = pose_cov, twist_cov
            packer.set_pose_covariance(pose_cov)
            packer.set_twist_covariance(twist_cov)
            _same(m, packer.pack(ns, x, y, qz, qw, v, w))
            # kept for the next message
            m.header.stamp.nanosec = 5
            _same(m, packer.pack(ns // 10**9 * 10**9 + 5, x, y, qz, qw, v, w))


def test_small_messages():
    from geometry_msgs.msg import Pose2D
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Int32
    rng = random.Random(4)
    for data in (0, 1, -1, 2**31 - 1, -2**31):
        _same(Int32(data=data), cdr.Int32().pack(data))
    for _ in range(20):
        x, y, theta = _values(rng, 3)
        _same(Pose2D(x=x, y=y, theta=theta), cdr.Pose2D().pack(x, y, theta))
    for ns in STAMPS:
        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(ns, 10**9)
        _same(c, cdr.Clock().pack(ns))


def test_a_packer_reused_writes_only_its_fields():
    """Packing twice into the same buffer leaves no trace of the first message."""
    from geometry_msgs.msg import Vector3Stamped
    packer = cdr.Vector3Stamped('odom')
    packer.pack(10**9 + 1, 1.0, 2.0, 3.0)
    m = Vector3Stamped()
    m.header.frame_id = 'odom'
    m.header.stamp.sec = 4
    m.vector.y = -1.0
    _same(m, packer.pack(4 * 10**9, 0.0, -1.0, 0.0))
