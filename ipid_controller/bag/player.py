"""
Replay a bag: republish its serialized messages with the recorded timing and QoS.

Each topic gets a publisher with a QoS derived from the recorded offers
(:func:`ipid_controller.bag.qos.offer_for_playback`); messages are published raw, at
``t0_wall + (log_time - t0_bag) / rate``. With ``clock_hz`` the player also publishes
``/clock`` from the bag time, so nodes with ``use_sim_time`` follow the replay. Topics can
be remapped (``FROM:=TO``), and the player can start paused until its node's ``~/resume``
service (``std_srvs/Trigger``) is called, as ``ros2 bag play --remap`` / ``--start-paused``.

A timed replay does not make an ``ipid_controller`` node repeat its live commands (its own
step times and arrival order differ, and in open loop it does not forget a difference); for
that, :mod:`ipid_controller.bag.lockstep` feeds it the recorded steps one at a time.
"""
from __future__ import annotations

import os
import threading
import time
from typing import Any, Callable, Iterable

from ipid_controller.bag import qos
from ipid_controller.bag.errors import BagError, UsageError
from ipid_controller.bag.reader import BagReader
from ipid_controller.bag.rosqos import dict_to_profile, message_class
from ipid_controller.bag.topics import resolve_topic
from rclpy.node import Node


def resolve_remaps(remap: Iterable[tuple[str, str]], reader: BagReader, played: list[str],
                   clock: bool = False) -> dict[str, str]:
    """
    Check ``(FROM, TO)`` remaps against the bag; return bag topic -> published topic.

    Raises
    ------
    UsageError
        If FROM is not in the bag or remapped twice, TO is not a valid topic name, or two
        topics of different types would be published on one topic.

    """
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    mapping: dict[str, str] = {}
    for source, target in remap:
        text = f'{source}:={target}'
        source, target = resolve_topic(source), resolve_topic(target)
        if source not in reader.topics:
            msg = (f'--remap {text}: {source} is not a topic of {reader.path} '
                   f'(it has {", ".join(sorted(reader.topics)) or "no topics"}).')
            raise UsageError(msg)
        if source in mapping:
            msg = f'--remap {text}: {source} is remapped twice.'
            raise UsageError(msg)
        try:
            validate_full_topic_name(target)
        except InvalidTopicNameException:
            msg = f'--remap {text}: {target!r} is not a valid topic name.'
            raise UsageError(msg) from None
        mapping[source] = target
    types: dict[str, tuple[str, str]] = {'/clock': ('rosgraph_msgs/msg/Clock', '--clock')} \
        if clock else {}
    for name in played:
        target = mapping.get(name, name)
        typename = reader.topics[name].type
        seen = types.setdefault(target, (typename, name))
        if seen[0] != typename:
            msg = (f'--remap: {name} [{typename}] and {seen[1]} [{seen[0]}] would both be '
                   f'published on {target}.')
            raise UsageError(msg)
    return {k: v for k, v in mapping.items() if k in played}


class BagPlayer:
    """
    Publish the messages of a bag on ``node``.

    Parameters
    ----------
    node : rclpy.node.Node
        Node to create the publishers on (no spinning is needed).
    path : str or Path
        Bag directory or ``.mcap`` file.
    rate : float
        Playback speed factor (2.0 plays twice as fast); must be > 0.
    topics : iterable of str, optional
        Topics to play; all by default. Unknown topics raise :class:`BagError`.
    start_offset_s : float
        Skip this many seconds of bag time from its start.
    clock_hz : float, optional
        Publish ``/clock`` at this rate from the bag time (``/clock`` in the bag is not replayed
        then).
    loop : bool
        Start again at the end until stopped.
    remap : iterable of (str, str), optional
        ``(FROM, TO)`` pairs: the bag's topic FROM is published on TO (as
        ``ros2 bag play --remap FROM:=TO``; relative names resolve in the root namespace).
    start_paused : bool
        :meth:`play` waits until the node's ``~/resume`` service (``std_srvs/Trigger``) is
        called; someone must spin ``node`` (the CLI spins it in a thread).

    Raises
    ------
    BagError
        If the bag cannot be read, a topic is unknown, or a value is out of range
        (:class:`UsageError` for a bad remap).

    """

    def __init__(self, node: Node, path: str | os.PathLike[str], rate: float = 1.0,
                 topics: Iterable[str] | None = None, start_offset_s: float = 0.0,
                 clock_hz: float | None = None, loop: bool = False,
                 remap: Iterable[tuple[str, str]] | None = None,
                 start_paused: bool = False) -> None:
        if not rate > 0.0 or rate == float('inf'):
            msg = f'rate must be a positive number, not {rate}.'
            raise BagError(msg)
        if not start_offset_s >= 0.0:
            msg = f'start offset must be >= 0 s, not {start_offset_s}.'
            raise BagError(msg)
        if clock_hz is not None and not clock_hz > 0.0:
            msg = f'clock rate must be > 0 Hz, not {clock_hz}.'
            raise BagError(msg)
        self._reader = BagReader(path)
        try:
            wanted = self._reader.check_topics(topics) if topics else list(self._reader.topics)
            if clock_hz is not None:
                wanted = [t for t in wanted if t != '/clock']
            self.remap = resolve_remaps(remap or (), self._reader, wanted, clock_hz is not None)
        except BagError:
            self._reader.close()
            raise
        self._node = node
        self.rate = rate
        self.loop = loop
        self.clock_hz = clock_hz
        self.topics = wanted
        self.start_ns = self._reader.start_ns + int(start_offset_s * 1e9)
        self._publishers: dict[str, Any] = {}
        self._by_target: dict[str, Any] = {}
        for name in wanted:
            info = self._reader.topics[name]
            cls = message_class(info.type)
            if cls is None:
                self.close()
                msg = f'cannot play {name}: message package of {info.type} is not installed.'
                raise BagError(msg)
            target = self.remap.get(name, name)
            if target not in self._by_target:
                profile = dict_to_profile(qos.offer_for_playback(info.offered_qos_profiles))
                self._by_target[target] = node.create_publisher(cls, target, profile)
            self._publishers[name] = self._by_target[target]
        self._clock_pub = None
        if clock_hz is not None:
            from rosgraph_msgs.msg import Clock

            self._clock_pub = node.create_publisher(Clock, '/clock', 10)
        self.published = 0
        self.stopped = False
        self._next_clock = 0.0
        from std_srvs.srv import Trigger

        self._resumed = threading.Event()
        if not start_paused:
            self._resumed.set()
        self._resume_service = node.create_service(Trigger, '~/resume', self._on_resume)
        self.resume_service_name = node.resolve_service_name('~/resume')

    @property
    def paused(self) -> bool:
        """Tell whether the player still waits for ``~/resume`` (started paused)."""
        return not self._resumed.is_set()

    def resume(self) -> bool:
        """Start a paused player; False if it was not paused."""
        if self._resumed.is_set():
            return False
        self._resumed.set()
        return True

    def _on_resume(self, request: Any, response: Any) -> Any:
        response.success = self.resume()
        response.message = 'resumed' if response.success else 'not paused'
        return response

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Wait until every publisher has a matched subscription; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self.stopped:
            if all(p.get_subscription_count() > 0 for p in self._by_target.values()):
                return True
            time.sleep(0.02)
        return False

    def _publish_clock(self, bag_ns: int) -> None:
        from rosgraph_msgs.msg import Clock

        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 10**9)
        self._clock_pub.publish(msg)

    def _wait_until(self, target: float, bag_at: Callable[[float], int]) -> None:
        """Sleep until the wall time ``target``, publishing /clock whenever it is due."""
        period = 1.0 / self.clock_hz if self.clock_hz else 0.05
        while not self.stopped:
            now = time.monotonic()
            if self._clock_pub is not None and now >= self._next_clock:
                self._publish_clock(bag_at(now))
                self._next_clock = max(self._next_clock + period, now)
            remaining = target - now
            if remaining <= 0:
                return
            wake = min(target, self._next_clock) if self._clock_pub is not None else target
            time.sleep(max(0.0, min(wake - now, 0.05)))

    def play(self, progress: Callable[[int, int], None] | None = None,
             should_stop: Callable[[], bool] | None = None) -> int:
        """
        Play the bag (once, or until stopped with ``loop``); return messages published.

        Parameters
        ----------
        progress : callable, optional
            Called as ``progress(published, bag_time_ns)`` about every second.
        should_stop : callable, optional
            Polled between messages and while waiting; playback ends when it returns true.

        """
        def stopped() -> bool:
            if should_stop is not None and should_stop():
                self.stopped = True
            return self.stopped

        while not self._resumed.wait(0.05):
            if stopped():
                return self.published
        last_progress = time.monotonic()
        while not stopped():
            wall0 = time.monotonic()
            bag0 = self.start_ns
            self._next_clock = wall0

            def bag_at(now: float) -> int:
                return bag0 + int((now - wall0) * self.rate * 1e9)

            for message in self._reader.messages(self.topics, start_ns=self.start_ns):
                target = wall0 + (message.log_time_ns - bag0) / 1e9 / self.rate
                if self.clock_hz:
                    self._wait_until(target, bag_at)
                else:
                    while not stopped():
                        remaining = target - time.monotonic()
                        if remaining <= 0:
                            break
                        time.sleep(min(remaining, 0.05))
                if stopped():
                    break
                self._publishers[message.topic].publish(message.data)
                self.published += 1
                if progress is not None and time.monotonic() - last_progress >= 1.0:
                    last_progress = time.monotonic()
                    progress(self.published, message.log_time_ns)
            if not self.loop:
                break
        return self.published

    def stop(self) -> None:
        """Ask a running :meth:`play` to return."""
        self.stopped = True

    def wait_for_acks(self, timeout_s: float = 2.0) -> bool:
        """
        Wait until reliable subscribers acknowledged everything published (or timeout).

        Without it the last messages can be lost when the process exits right after
        publishing them.
        """
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        done = True
        for publisher in self._by_target.values():
            left = max(0.0, deadline - time.monotonic())
            done = publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and done
        return done

    def close(self) -> None:
        """Wait briefly for acknowledgements, destroy the publishers and close the bag."""
        self.wait_for_acks()
        for publisher in self._by_target.values():
            self._node.destroy_publisher(publisher)
        if getattr(self, '_clock_pub', None) is not None:
            self._node.destroy_publisher(self._clock_pub)
        if getattr(self, '_resume_service', None) is not None:
            self._node.destroy_service(self._resume_service)
            self._resume_service = None
        self._publishers.clear()
        self._by_target.clear()
        self._reader.close()


__all__ = ['BagPlayer', 'resolve_remaps']
