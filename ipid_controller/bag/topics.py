"""
Default topic set of ``ipid_bag record``: every topic of the simulator and the controller.

Built from ``ipid_controller.topics``, which the nodes use to create their publishers, so the
recorder and the publishers cannot drift apart.
"""
from __future__ import annotations

from types import MappingProxyType

from ipid_controller import topics as node_topics

#: Topic name (absolute, root namespace) -> ROS 2 message type, recorded by default
#: (``/cmd_vel``: Twist, or TwistStamped with ``cmd_vel.stamped``; see ``expected_types``).
DEFAULT_TOPICS: MappingProxyType[str, str] = MappingProxyType({
    node_topics.absolute(name): typename for name, typename in node_topics.TYPES.items()})

#: Topics never recorded unless asked for by name.
EXCLUDED_BY_DEFAULT: frozenset[str] = frozenset({'/parameter_events', '/rosout'})


def expected_types(name: str) -> tuple[str, ...]:
    """Return the types a default topic may have (empty for any other topic)."""
    return node_topics.allowed_types(name) if name in DEFAULT_TOPICS else ()


def resolve_topic(name: str, namespace: str = '/') -> str:
    """
    Return the absolute form of a topic name.

    Parameters
    ----------
    name : str
        Topic name, absolute (``/a/b``) or relative (``a/b``); ``~`` is not supported.
    namespace : str
        Namespace relative names are resolved in, the root namespace by default.

    Returns
    -------
    str
        The absolute name, without a trailing slash.

    """
    name = name.strip()
    if name.startswith('/'):
        return '/' + name.strip('/')
    prefix = namespace.rstrip('/')
    return f'{prefix}/{name.strip("/")}'
