"""
Record ROS 2 topics into a rosbag2 MCAP bag (the ROS shell around :class:`BagWriter`).

:class:`BagRecorder` adds raw (serialized) subscriptions to a node the caller spins: topics are
discovered by polling the graph, typed from the graph, subscribed with a QoS compatible with
every publisher's offer, and stamped with the node clock at receipt (ROS time, so it follows
``use_sim_time``). A timer ends the MCAP chunk and flushes the file every ``flush_period_s``,
so a killed recorder loses at most that much (then run ``ipid_bag recover``).

:func:`start_recorder_process` / :func:`stop_recorder_process` run ``ipid_bag record`` in a
subprocess, the way the run command uses it.
"""
from __future__ import annotations

import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Iterable

from ipid_controller.bag import qos
from ipid_controller.bag.errors import BagError, UsageError
from ipid_controller.bag.rosqos import dict_to_profile, message_class, profile_to_dict
from ipid_controller.bag.topics import (DEFAULT_TOPICS, EXCLUDED_BY_DEFAULT, expected_types,
                                        resolve_topic)
from ipid_controller.bag.writer import BagWriter, check_split_options
from ipid_controller.supervisor import stop_process
from rclpy.clock import Clock, ClockType
from rclpy.node import Node


def compile_regex(flag: str, pattern: str | None) -> re.Pattern[str] | None:
    """
    Compile a topic regex given with ``flag`` (None for none).

    Raises
    ------
    UsageError
        Naming the flag and the pattern if it is not a valid regex.

    """
    if not pattern:
        return None
    try:
        return re.compile(pattern)
    except re.error as exc:
        msg = f'bad {flag} {pattern!r}: {exc}.'
        raise UsageError(msg) from None


def duration_ns(seconds: float) -> int:
    """
    Return a split duration in integer nanoseconds.

    Raises
    ------
    UsageError
        If ``seconds`` is negative or not finite.

    """
    if not 0.0 <= seconds < float('inf'):
        msg = f'max bag duration {seconds!r} s must be a number >= 0 (0: no split).'
        raise UsageError(msg)
    return int(round(seconds * 1e9))


class BagRecorder:
    """
    Record topics seen by ``node`` into a new bag at ``path``.

    Parameters
    ----------
    node : rclpy.node.Node
        Node to create subscriptions and timers on; the caller spins it (single-threaded).
    path : str or Path
        Bag directory to create; must not exist.
    topics : iterable of str, optional
        Topic names (relative ones resolved in the root namespace). Default: ``DEFAULT_TOPICS``
        unless ``regex`` or ``all_topics`` is given.
    regex : str, optional
        Also record every topic whose absolute name matches (``re.search``).
    all_topics : bool
        Record every topic except ``/parameter_events`` and ``/rosout``.
    exclude_regex : str, optional
        Never record a topic whose absolute name matches, on top of the others (as
        ``ros2 bag record --exclude-regex``); a listed topic it matches is an error.
    compression, max_bag_size, max_bag_duration_s :
        MCAP chunk compression (``none``, ``zstd``, ``lz4``) and the split limits in bytes
        and seconds (0: no split), see :class:`BagWriter`.
    poll_period_s, flush_period_s : float
        Graph polling period, and the longest time a message stays only in memory.
    depth : int
        keep_last depth of the recorder's subscriptions.
    log : callable, optional
        Called with one-line notices (new topic, skipped topic).

    Raises
    ------
    BagError
        If ``path`` exists; :class:`UsageError` for a bad regex or storage option.

    """

    def __init__(self, node: Node, path: str | os.PathLike[str],
                 topics: Iterable[str] | None = None, regex: str | None = None,
                 all_topics: bool = False, poll_period_s: float = 0.2,
                 flush_period_s: float = 0.25, depth: int = 1000,
                 log: Callable[[str], None] | None = None, exclude_regex: str | None = None,
                 compression: str = 'none', max_bag_size: int = 0,
                 max_bag_duration_s: float = 0.0) -> None:
        self._regex = compile_regex('--regex', regex)
        self._exclude = compile_regex('--exclude-regex', exclude_regex)
        explicit = [resolve_topic(t) for t in topics] if topics else []
        if not explicit and self._regex is None and not all_topics:
            explicit = list(DEFAULT_TOPICS)
        if self._exclude is not None and topics:
            clash = [t for t in explicit if self._exclude.search(t)]
            if clash:
                msg = (f'topic {clash[0]} is listed and excluded by --exclude-regex '
                       f'{exclude_regex!r}.')
                raise UsageError(msg)
        self._explicit = set(explicit)
        self._all = all_topics
        self._node = node
        self._depth = depth
        self._poll_period_s = poll_period_s
        self._flush_period_s = flush_period_s
        self._log = log or (lambda text: None)
        self._writer = BagWriter(path, compression=compression, max_file_size=max_bag_size,
                                 max_file_duration_ns=duration_ns(max_bag_duration_s))
        self.path = self._writer.path
        self._subscriptions: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._timers: list[Any] = []
        self.running = False

    def wanted(self, topic: str) -> bool:
        """Tell whether ``topic`` (absolute) is to be recorded."""
        if self._exclude is not None and self._exclude.search(topic):
            return False
        if topic in self._explicit:
            return True
        if topic in EXCLUDED_BY_DEFAULT:
            return False
        if self._all:
            return True
        return bool(self._regex and self._regex.search(topic))

    def start(self) -> None:
        """Subscribe to the topics already there and start the discovery and flush timers."""
        if self.running:
            return
        self.running = True
        self.discover()
        # Wall-clock (steady) timers: with use_sim_time a ROS-time timer would not fire
        # before /clock runs, and topics published before it would be missed.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timers.append(self._node.create_timer(self._poll_period_s, self.discover,
                                                    clock=steady))
        self._timers.append(self._node.create_timer(self._flush_period_s, self.flush,
                                                    clock=steady))

    def discover(self) -> None:
        """Subscribe to wanted topics that have appeared, typed and QoS'd from the graph."""
        if not self.running:
            return
        for name, types in self._node.get_topic_names_and_types():
            if name in self._subscriptions or name in self._skipped or not self.wanted(name):
                continue
            infos = self._node.get_publishers_info_by_topic(name)
            if not infos:
                continue  # only subscribers so far: wait for a publisher and its QoS offer
            self._subscribe(name, types, infos)

    def _subscribe(self, name: str, types: list[str], infos: list[Any]) -> None:
        typename = types[0]
        if len(types) > 1:
            self._log(f'topic {name} has several types {types}; recording {typename}.')
        expected = expected_types(name)
        if expected and typename not in expected:
            self._log(f'topic {name} is {typename}, not the expected {" or ".join(expected)}.')
        cls = message_class(typename)
        if cls is None:
            self._skip(name, f'message package of {typename} is not installed')
            return
        infos = [i for i in infos if i.topic_type == typename] or infos
        offers = [profile_to_dict(i.qos_profile) for i in infos]
        type_hash = str(infos[0].topic_type_hash)
        if not type_hash.startswith('RIHS01_'):
            type_hash = None
        try:
            self._writer.add_topic(name, typename, offers, type_hash=type_hash)
        except BagError as exc:
            self._skip(name, str(exc))
            return
        request = dict_to_profile(qos.request_for_offers(offers, self._depth))
        self._subscriptions[name] = self._node.create_subscription(
            cls, name, self._callback(name), request, raw=True)
        self._log(f'subscribed to {name} [{typename}]')

    def _skip(self, name: str, reason: str) -> None:
        self._skipped.add(name)
        self._log(f'not recording {name}: {reason}.')

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        clock = self._node.get_clock()
        write = self._writer.write

        def on_message(data: bytes) -> None:
            write(topic, clock.now().nanoseconds, data)

        return on_message

    def flush(self) -> None:
        """End the current chunk and write it out (called by the timer)."""
        if self.running:
            self._writer.flush()

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._writer.message_count

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {name: t.message_count for name, t in self._writer.topics.items()}

    @property
    def current_file(self) -> str:
        """Name of the storage file being written."""
        return self._writer.file_name

    @property
    def subscribed(self) -> list[str]:
        """Topics subscribed to so far."""
        return sorted(self._subscriptions)

    def stop(self) -> dict[str, int]:
        """Stop recording, close the bag (summary, footer, metadata.yaml); return counts."""
        if self.running:
            self.running = False
            for timer in self._timers:
                self._node.destroy_timer(timer)
            for subscription in self._subscriptions.values():
                self._node.destroy_subscription(subscription)
            self._timers.clear()
        self._writer.close()
        return self.counts


def _make_executor(context: Any) -> Any:
    """
    Return rclpy's C++ EventsExecutor if there is one, else the SingleThreadedExecutor.

    The EventsExecutor costs about a third of the CPU per message (bench/bench_recorder.py).
    ``IPID_BAG_EXECUTOR=single`` forces the Python executor.
    """
    from rclpy.executors import SingleThreadedExecutor

    if os.environ.get('IPID_BAG_EXECUTOR', 'events') == 'events':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def run_recorder(path: str | os.PathLike[str], topics: Iterable[str] | None = None,
                 regex: str | None = None, all_topics: bool = False,
                 duration_s: float | None = None, use_sim_time: bool = False,
                 quiet: bool = False, progress_period_s: float = 3.0,
                 node_name: str | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 **options: Any) -> dict[str, int]:
    """
    Record until SIGINT/SIGTERM or ``duration_s``, in this process; return the counts.

    Initializes and shuts down rclpy itself, so it is meant for a process of its own, e.g.
    ``ipid_bag record``. Without ``should_stop`` it handles SIGINT/SIGTERM itself (and restores
    the previous handlers at the end); with it, it polls ``should_stop()`` and leaves signals
    to the caller. ``options`` go to :class:`BagRecorder` (``exclude_regex``, ``compression``,
    ``max_bag_size``, ``max_bag_duration_s``); they are checked before ROS starts.
    """
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    if Path(path).exists() or Path(path).is_symlink():
        msg = f'{path} exists already, not overwriting.'
        raise BagError(msg)
    compile_regex('--regex', regex)
    compile_regex('--exclude-regex', options.get('exclude_regex'))
    check_split_options(options.get('compression', 'none'), options.get('max_bag_size', 0),
                        duration_ns(options.get('max_bag_duration_s', 0.0)))
    stop = {'flag': False}

    def on_signal(signum: int, frame: Any) -> None:
        stop['flag'] = True

    old = {}
    if should_stop is None:
        old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}

        def should_stop() -> bool:
            return stop['flag']

    def say(text: str) -> None:
        if not quiet:
            print(f'ipid_bag record: {text}', file=sys.stderr, flush=True)

    context = rclpy.context.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = recorder = None
    try:
        node = Node(node_name or f'ipid_bag_recorder_{os.getpid()}', context=context,
                    parameter_overrides=[Parameter('use_sim_time', value=use_sim_time)])
        recorder = BagRecorder(node, path, topics, regex, all_topics, log=say, **options)
        executor = _make_executor(context)
        executor.add_node(node)
        recorder.start()
        say(f'recording to {recorder.path}')
        started = time.monotonic()
        next_progress = started + progress_period_s
        current = recorder.current_file
        while not should_stop() and context.ok():
            executor.spin_once(timeout_sec=0.05)
            if recorder.current_file != current:
                say(f'split: {current} is complete, now writing {recorder.current_file}')
                current = recorder.current_file
            now = time.monotonic()
            if duration_s is not None and now - started >= duration_s:
                break
            if now >= next_progress:
                next_progress = now + progress_period_s
                say(f'{recorder.message_count} messages on {len(recorder.subscribed)} topics')
        counts = recorder.stop()
        say(f'stopped: {sum(counts.values())} messages written to {recorder.path}')
        return counts
    finally:
        if recorder is not None and recorder.running:
            recorder.stop()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for sig, handler in old.items():
            signal.signal(sig, handler)


def recorder_command(path: str | os.PathLike[str], topics: Iterable[str] | None = None,
                     regex: str | None = None, quiet: bool = True,
                     extra_args: Iterable[str] = ()) -> list[str]:
    """Return the argv that runs ``ipid_bag record`` with this interpreter."""
    cmd = [sys.executable, '-m', 'ipid_controller.bag.cli', 'record', '-o', str(path)]
    if regex:
        cmd += ['--regex', regex]
    if quiet:
        cmd.append('--quiet')
    cmd += list(extra_args)
    if topics:
        cmd += ['--', *topics]
    return cmd


def start_recorder_process(path: str | os.PathLike[str], topics: Iterable[str] | None = None,
                           regex: str | None = None, quiet: bool = True,
                           env: dict[str, str] | None = None,
                           extra_args: Iterable[str] = (), **popen_kwargs: Any,
                           ) -> subprocess.Popen[bytes]:
    """Start ``ipid_bag record -o path`` in a subprocess (inherits ROS_DOMAIN_ID via env)."""
    return subprocess.Popen(recorder_command(path, topics, regex, quiet, extra_args),
                            env=env, **popen_kwargs)


def stop_recorder_process(process: subprocess.Popen[Any], timeout_s: float = 10.0) -> int:
    """Stop a recorder subprocess with SIGINT (SIGKILL after ``timeout_s``); return its code."""
    return stop_process(process, timeout_s, signal.SIGINT)


__all__ = ['BagRecorder', 'compile_regex', 'duration_ns', 'recorder_command', 'run_recorder',
           'start_recorder_process', 'stop_recorder_process']
