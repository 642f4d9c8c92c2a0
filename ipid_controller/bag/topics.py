"""
Default topic set of the simulator and the controller, the one place that lists it.

The nodes import these names so the recorder and the publishers cannot drift apart.
"""
from __future__ import annotations

from types import MappingProxyType

#: Topic name (absolute, root namespace) -> ROS 2 message type, recorded by default.
DEFAULT_TOPICS: MappingProxyType[str, str] = MappingProxyType({
    '/cmd_vel': 'geometry_msgs/msg/Twist',
    '/pose': 'geometry_msgs/msg/Pose2D',
    '/odom': 'nav_msgs/msg/Odometry',
    '/ground_truth': 'nav_msgs/msg/Odometry',
    '/reference': 'geometry_msgs/msg/PointStamped',
    '/ipid/estimate': 'nav_msgs/msg/Odometry',
    '/ipid/f_hat': 'geometry_msgs/msg/Vector3Stamped',
    '/ipid/alpha_index': 'std_msgs/msg/Int32',
    '/ipid/u': 'geometry_msgs/msg/Vector3Stamped',
    '/ipid/measurement': 'geometry_msgs/msg/PointStamped',
    '/clock': 'rosgraph_msgs/msg/Clock',
})

#: Topics never recorded unless asked for by name.
EXCLUDED_BY_DEFAULT: frozenset[str] = frozenset({'/parameter_events', '/rosout'})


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
