"""
QoS profiles as rosbag2 Jazzy stores them, as plain dicts (no rclpy import).

rosbag2 (metadata version 9) writes each profile as a mapping with string enums::

    - history: keep_last
      depth: 10
      reliability: reliable
      durability: volatile
      deadline: {sec: 9223372036, nsec: 854775807}
      ...

The list is a YAML sequence inside ``metadata.yaml`` and a YAML string in the MCAP channel
metadata ``offered_qos_profiles``. Version 8 and older used the rmw integer enums; both are read.
"""
from __future__ import annotations

from typing import Any

from ipid_controller.bag.errors import BagError
import yaml

#: rmw's infinite duration, ``RMW_DURATION_INFINITE`` (2**63 - 1 ns).
INFINITE_NS = 2**63 - 1

HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
RELIABILITY = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
DURABILITY = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
LIVELINESS = ('system_default', 'automatic', 'deprecated', 'manual_by_topic', 'unknown',
              'best_available')
_ENUMS = {'history': HISTORY, 'reliability': RELIABILITY, 'durability': DURABILITY,
          'liveliness': LIVELINESS}
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
#: Foxy-era infinities some RMWs reported, read back as infinite (as rosbag2 does).
_FOXY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF),
                  (INFINITE_NS // 10**9, INFINITE_NS % 10**9)}


def duration_to_dict(nanoseconds: int) -> dict[str, int]:
    """Split nanoseconds into rosbag2's ``{sec, nsec}`` mapping."""
    return {'sec': nanoseconds // 10**9, 'nsec': nanoseconds % 10**9}


def duration_from_dict(value: Any) -> int:
    """Return nanoseconds from a ``{sec, nsec}`` mapping; Foxy infinities become infinite."""
    sec, nsec = int(value['sec']), int(value['nsec'])
    if (sec, nsec) in _FOXY_INFINITE or sec * 10**9 + nsec >= INFINITE_NS:
        return INFINITE_NS
    return sec * 10**9 + nsec


def make_profile(history: str = 'keep_last', depth: int = 10, reliability: str = 'reliable',
                 durability: str = 'volatile', deadline_ns: int = INFINITE_NS,
                 lifespan_ns: int = INFINITE_NS, liveliness: str = 'automatic',
                 liveliness_lease_duration_ns: int = INFINITE_NS,
                 avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """Build one profile dict in rosbag2's key order (defaults: rclcpp's default QoS)."""
    profile = {
        'history': history, 'depth': int(depth), 'reliability': reliability,
        'durability': durability, 'deadline': duration_to_dict(deadline_ns),
        'lifespan': duration_to_dict(lifespan_ns), 'liveliness': liveliness,
        'liveliness_lease_duration': duration_to_dict(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }
    return normalize_profile(profile)


def normalize_profile(profile: Any) -> dict[str, Any]:
    """
    Validate one profile (version 9 strings or version <= 8 integers) into version 9 form.

    Raises
    ------
    BagError
        If a key is missing or a value is out of range.

    """
    if not isinstance(profile, dict):
        msg = f'QoS profile {profile!r} is not a mapping.'
        raise BagError(msg)
    try:
        out: dict[str, Any] = {}
        for key in ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
                    'liveliness', 'liveliness_lease_duration',
                    'avoid_ros_namespace_conventions'):
            value = profile[key]
            if key in _ENUMS:
                names = _ENUMS[key]
                if isinstance(value, bool) or not isinstance(value, (int, str)):
                    raise ValueError(key)
                if isinstance(value, int):
                    value = names[value]
                elif value not in names:
                    raise ValueError(key)
            elif key in _DURATIONS:
                value = duration_to_dict(duration_from_dict(value))
            elif key == 'depth':
                value = int(value)
            else:
                value = bool(value)
            out[key] = value
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        msg = f'QoS profile has a missing or bad {exc.args[0] if exc.args else "value"!s}.'
        raise BagError(msg) from None
    return out


def parse_profiles(value: Any) -> list[dict[str, Any]]:
    """
    Parse ``offered_qos_profiles`` given as a YAML string or an already parsed list.

    Raises
    ------
    BagError
        If the text is not YAML or not a list of profiles.

    """
    if value is None or value == '':
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError:
            msg = 'offered_qos_profiles is not valid YAML.'
            raise BagError(msg) from None
        if value is None:
            return []
    if not isinstance(value, list):
        msg = f'offered_qos_profiles is a {type(value).__name__}, not a list.'
        raise BagError(msg)
    return [normalize_profile(item) for item in value]


def dump_profiles(profiles: list[dict[str, Any]]) -> str:
    """Serialize profiles to the YAML string rosbag2 stores in MCAP channel metadata."""
    if not profiles:
        return '[]'
    text = yaml.safe_dump([normalize_profile(p) for p in profiles], sort_keys=False,
                          default_flow_style=False)
    return text.rstrip('\n')


def request_for_offers(profiles: list[dict[str, Any]], depth: int = 1000) -> dict[str, Any]:
    """
    Choose a subscription profile compatible with every offer (rosbag2's adaptation).

    Reliable only if every publisher offers reliable, transient_local only if every publisher
    offers it; keep_last with ``depth`` so a burst does not overflow the reader.
    """
    reliability = 'reliable'
    durability = 'transient_local'
    for profile in profiles:
        if profile['reliability'] != 'reliable':
            reliability = 'best_effort'
        if profile['durability'] != 'transient_local':
            durability = 'volatile'
    if not profiles:
        reliability, durability = 'reliable', 'volatile'
    return make_profile(depth=depth, reliability=reliability, durability=durability)


def offer_for_playback(profiles: list[dict[str, Any]], depth: int = 100) -> dict[str, Any]:
    """
    Choose a publisher profile for replay from the recorded offers.

    If every recorded publisher offered the same reliability and durability, those are used
    (a best-effort or volatile recording stays so); otherwise reliable and volatile, which
    every subscriber accepts except transient_local ones. Deadline, lifespan and liveliness
    are kept when all offers agree.
    """
    if not profiles:
        return make_profile(depth=depth)
    first = profiles[0]
    same = {key: all(p[key] == first[key] for p in profiles)
            for key in ('reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
                        'liveliness_lease_duration')}

    def pick(key: str, default: Any) -> Any:
        value = first[key]
        if not same[key] or value in ('unknown', 'system_default', 'best_available'):
            return default
        return value

    return make_profile(
        depth=depth, reliability=pick('reliability', 'reliable'),
        durability=pick('durability', 'volatile'),
        deadline_ns=duration_from_dict(pick('deadline', duration_to_dict(INFINITE_NS))),
        lifespan_ns=duration_from_dict(pick('lifespan', duration_to_dict(INFINITE_NS))),
        liveliness=pick('liveliness', 'automatic'),
        liveliness_lease_duration_ns=duration_from_dict(
            pick('liveliness_lease_duration', duration_to_dict(INFINITE_NS))))
