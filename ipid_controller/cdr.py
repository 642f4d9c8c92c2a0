"""
The nodes' messages serialized by hand: CDR templates refilled with ``struct`` (ROS-free).

rclpy's ``Publisher.publish`` takes a message or its serialized bytes. A message costs a
Python property setter with type checks per field set, then the C conversion of every field
(an Odometry has 72 covariance doubles) and the serialization; the bytes go to the DDS writer
as they are. Measured in the controller node (``bench/bench_node_tick.py``), its seven
messages a tick cost about half as much CPU as bytes as they did as messages.

Each class below holds the serialized form of one message type (ROS 2's CDR encoding, little
endian, as rmw_fastrtps and rmw_cyclonedds write it: a 4-byte encapsulation header, then the
fields in order, each aligned to its size counted from the end of that header, strings as a
uint32 length including the NUL, then the bytes and the NUL) with the fields that never change
(frame ids, zero covariances, unused components) written once, and writes the others into it
with ``struct.pack_into`` on every call, returning ``bytes``. ``test/test_cdr.py`` checks every
class against ``rclpy.serialization.serialize_message`` of the same message, field for field,
for several frame ids.
"""
from __future__ import annotations

import struct
import sys
from typing import Sequence

#: CDR little endian, no options (what the rmw writes on a little-endian machine).
ENCAPSULATION = b'\x00\x01\x00\x00'
NS = 1_000_000_000

_STAMP = struct.Struct('<iI')
_D1 = struct.Struct('<d')
_D2 = struct.Struct('<2d')
_D3 = struct.Struct('<3d')
_I32 = struct.Struct('<i')
_D36 = struct.Struct('<36d')
_POSE2D = struct.Struct('<3d')


class _Layout:
    """The offsets of a CDR payload's fields, laid out one after the other."""

    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION)

    @property
    def _pos(self) -> int:
        return len(self.buf) - len(ENCAPSULATION)

    def field(self, size: int, count: int = 1) -> int:
        """Append ``count`` zeroed primitives of ``size`` bytes; return the buffer offset."""
        self.buf += bytes(-self._pos % size)
        at = len(self.buf)
        self.buf += bytes(size * count)
        return at

    def string(self, text: str) -> None:
        """Append a constant string."""
        data = text.encode('utf-8') + b'\0'
        struct.pack_into('<I', self.buf, self.field(4), len(data))
        self.buf += data

    def header(self, frame_id: str) -> int:
        """Append a std_msgs/Header with a constant ``frame_id``; return the stamp's offset."""
        at = self.field(4, 2)
        self.string(frame_id)
        return at


class Twist:
    """geometry_msgs/Twist: ``pack(v, omega)`` -> ``linear.x = v``, ``angular.z = omega``."""

    def __init__(self) -> None:
        lay = _Layout()
        self._lin = lay.field(8, 3)
        self._ang = lay.field(8, 3) + 16
        self._buf = lay.buf

    def pack(self, v: float, omega: float) -> bytes:
        """Return the serialized message."""
        buf = self._buf
        _D1.pack_into(buf, self._lin, v)
        _D1.pack_into(buf, self._ang, omega)
        return bytes(buf)


class TwistStamped:
    """geometry_msgs/TwistStamped: ``pack(stamp_ns, v, omega)``, a constant ``frame_id``."""

    def __init__(self, frame_id: str) -> None:
        lay = _Layout()
        self._stamp = lay.header(frame_id)
        self._lin = lay.field(8, 3)
        self._ang = lay.field(8, 3) + 16
        self._buf = lay.buf

    def pack(self, stamp_ns: int, v: float, omega: float) -> bytes:
        """Return the serialized message."""
        buf = self._buf
        _STAMP.pack_into(buf, self._stamp, *divmod(stamp_ns, NS))
        _D1.pack_into(buf, self._lin, v)
        _D1.pack_into(buf, self._ang, omega)
        return bytes(buf)


class Vector3Stamped:
    """
    geometry_msgs/Vector3Stamped, or PointStamped (the same layout): ``pack(stamp_ns, x, y, z)``.

    A constant ``frame_id``.
    """

    def __init__(self, frame_id: str = '') -> None:
        lay = _Layout()
        self._stamp = lay.header(frame_id)
        self._xyz = lay.field(8, 3)
        self._buf = lay.buf

    def pack(self, stamp_ns: int, x: float, y: float, z: float = 0.0) -> bytes:
        """Return the serialized message."""
        buf = self._buf
        _STAMP.pack_into(buf, self._stamp, *divmod(stamp_ns, NS))
        _D3.pack_into(buf, self._xyz, x, y, z)
        return bytes(buf)


#: geometry_msgs/PointStamped is laid out as Vector3Stamped (a header, three doubles).
PointStamped = Vector3Stamped


class Odometry:
    """
    nav_msgs/Odometry of a planar pose: ``pack(stamp_ns, x, y, qz, qw, v, omega)``.

    ``pose.pose.position`` x, y (z = 0), ``orientation`` (0, 0, qz, qw), ``twist.twist``
    ``linear.x = v``, ``angular.z = omega``; constant frame ids; the covariances zero until
    ``set_pose_covariance`` / ``set_twist_covariance`` write them (kept for every later
    message).
    """

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        lay = _Layout()
        self._stamp = lay.header(frame_id)
        lay.string(child_frame_id)
        pose = lay.field(8, 7)
        self._xy, self._q = pose, pose + 40
        self._pose_cov = lay.field(8, 36)
        twist = lay.field(8, 6)
        self._v, self._omega = twist, twist + 40
        self._twist_cov = lay.field(8, 36)
        self._buf = lay.buf

    def set_pose_covariance(self, values: Sequence[float]) -> None:
        """Write ``pose.covariance`` (36 values, row-major) into every later message."""
        _D36.pack_into(self._buf, self._pose_cov, *values)

    def set_twist_covariance(self, values: Sequence[float]) -> None:
        """Write ``twist.covariance`` (36 values, row-major) into every later message."""
        _D36.pack_into(self._buf, self._twist_cov, *values)

    def pack(self, stamp_ns: int, x: float, y: float, qz: float, qw: float, v: float,
             omega: float) -> bytes:
        """Return the serialized message."""
        buf = self._buf
        _STAMP.pack_into(buf, self._stamp, *divmod(stamp_ns, NS))
        _D2.pack_into(buf, self._xy, x, y)
        _D2.pack_into(buf, self._q, qz, qw)
        _D1.pack_into(buf, self._v, v)
        _D1.pack_into(buf, self._omega, omega)
        return bytes(buf)


class Int32:
    """std_msgs/Int32: ``pack(data)``."""

    def __init__(self) -> None:
        lay = _Layout()
        self._data = lay.field(4)
        self._buf = lay.buf

    def pack(self, data: int) -> bytes:
        """Return the serialized message."""
        _I32.pack_into(self._buf, self._data, data)
        return bytes(self._buf)


class Pose2D:
    """geometry_msgs/Pose2D: ``pack(x, y, theta)``."""

    def __init__(self) -> None:
        lay = _Layout()
        self._xyt = lay.field(8, 3)
        self._buf = lay.buf

    def pack(self, x: float, y: float, theta: float) -> bytes:
        """Return the serialized message."""
        _POSE2D.pack_into(self._buf, self._xyt, x, y, theta)
        return bytes(self._buf)


class Clock:
    """rosgraph_msgs/Clock: ``pack(stamp_ns)``."""

    def __init__(self) -> None:
        lay = _Layout()
        self._stamp = lay.field(4, 2)
        self._buf = lay.buf

    def pack(self, stamp_ns: int) -> bytes:
        """Return the serialized message."""
        _STAMP.pack_into(self._buf, self._stamp, *divmod(stamp_ns, NS))
        return bytes(self._buf)


def native_little_endian() -> bool:
    """Tell whether this machine is little endian (the rmw then writes what these do)."""
    return sys.byteorder == 'little'


__all__ = ['Clock', 'ENCAPSULATION', 'Int32', 'native_little_endian', 'Odometry',
           'PointStamped', 'Pose2D', 'Twist', 'TwistStamped', 'Vector3Stamped']
