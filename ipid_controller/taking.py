"""
Subscriptions that no executor serves: the thread that needs their messages takes them.

A message on a subscription of a spun node wakes the executor's thread, which runs a Python
callback that hands the message over (a lock, a field) to the thread that uses it. The live
nodes use their 100 Hz messages in their step thread only, so their subscriptions live on a
node of their own that no executor spins (``untended_node``; hidden: its name starts with
``_``) and the step takes what its DDS reader holds (``take_all``): no executor wake-up and no
callback per message. Measured on the 2-core VM with a 100 Hz Pose2D publisher in another
process: 0.032 -> 0.025 of a core for the subscribing process (EventsExecutor callback vs
taking in a 100 Hz thread; the README's lean-node section has the live figures).

rclpy is imported when a node is made, not with this module (``ipid_run``'s start-up).
"""
from __future__ import annotations

from typing import Any


def untended_node(owner: Any, suffix: str) -> Any:
    """
    Return a node beside ``owner`` that no executor spins: ``_<owner name>_<suffix>``.

    Same context and namespace; it reads no command-line arguments (the owner resolves the
    topic names: see ``subscribe``), has no parameter services and no ``/rosout``.
    """
    from rclpy.node import Node

    return Node(f'_{owner.get_name()}_{suffix}', namespace=owner.get_namespace(),
                context=owner.context, use_global_arguments=False,
                start_parameter_services=False, enable_rosout=False)


def subscribe(owner: Any, node: Any, msg_type: Any, topic: str, qos: Any) -> Any:
    """
    Subscribe ``topic`` as ``owner`` resolves it (its namespace and remappings) on ``node``.

    The subscription's callback is never called: ``take_all`` its messages.
    """
    return node.create_subscription(msg_type, owner.resolve_topic_name(topic), _never, qos)


def take_all(sub: Any) -> list[tuple[Any, dict]]:
    """
    Take every message waiting in ``sub``'s reader (up to its QoS depth), oldest first.

    Each with its message info: ``source_timestamp`` (the publisher's write time) and
    ``received_timestamp`` (its arrival), ns of the system clock.
    """
    got = []
    handle = sub.handle
    with handle:
        while True:
            one = handle.take_message(sub.msg_type, sub.raw)
            if one is None:
                return got
            got.append(one)


def _never(_msg: Any) -> None:  # pragma: no cover (no executor spins the node)
    pass
