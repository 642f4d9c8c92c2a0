"""Conversions between rclpy QoS profiles and rosbag2's profile dicts (:mod:`.qos`)."""
from __future__ import annotations

from typing import Any

from ipid_controller.bag import qos
from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)


def _name(policy: Any) -> str:
    return policy.name.lower()


def _nanoseconds(value: Any) -> int:
    return min(int(value.nanoseconds), qos.INFINITE_NS)


def profile_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """Return rosbag2's dict form of an rclpy QoS profile (e.g. a publisher's offer)."""
    liveliness = _name(profile.liveliness)
    if liveliness not in qos.LIVELINESS:
        liveliness = 'unknown'
    return qos.make_profile(
        history=_name(profile.history), depth=profile.depth,
        reliability=_name(profile.reliability), durability=_name(profile.durability),
        deadline_ns=_nanoseconds(profile.deadline), lifespan_ns=_nanoseconds(profile.lifespan),
        liveliness=liveliness,
        liveliness_lease_duration_ns=_nanoseconds(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def dict_to_profile(value: dict[str, Any]) -> QoSProfile:
    """Return an rclpy QoS profile from rosbag2's dict form (``unknown`` becomes a default)."""
    value = qos.normalize_profile(value)
    history = value['history']
    depth = value['depth']
    if history not in ('keep_last', 'keep_all'):
        history = 'keep_last'
    if history == 'keep_last' and depth <= 0:
        depth = 10

    def policy(enum: Any, key: str, default: str) -> Any:
        name = value[key]
        if name in ('unknown', 'deprecated'):
            name = default
        return enum[name.upper()]

    return QoSProfile(
        history=HistoryPolicy[history.upper()], depth=depth,
        reliability=policy(ReliabilityPolicy, 'reliability', 'reliable'),
        durability=policy(DurabilityPolicy, 'durability', 'volatile'),
        deadline=Duration(nanoseconds=qos.duration_from_dict(value['deadline'])),
        lifespan=Duration(nanoseconds=qos.duration_from_dict(value['lifespan'])),
        liveliness=policy(LivelinessPolicy, 'liveliness', 'automatic'),
        liveliness_lease_duration=Duration(
            nanoseconds=qos.duration_from_dict(value['liveliness_lease_duration'])),
        avoid_ros_namespace_conventions=value['avoid_ros_namespace_conventions'])


def message_class(typename: str) -> Any:
    """Import the Python message class of ``pkg/msg/Type``; None if it is not installed."""
    import importlib

    parts = typename.split('/')
    if len(parts) != 3:
        return None
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
    except ImportError:
        return None
    return getattr(module, parts[2], None)
