"""
The ROS side of ``ipid_run``: its domain, its children, the live phase.

- ``choose_domain``: the run's ROS_DOMAIN_ID (a random free one, or the one asked for unless
  the run's topics already have publishers there);
- ``run_live``: the recorder, the controller and the simulator (paused until the recorder has
  subscribed) as child processes (``Children``, a ``supervisor.Supervisor``), the simulator
  unpaused through its ``set_parameters`` service (``set_parameter``), a progress line per
  second from the newest messages (``Watch``: no callback per message), a stray publisher on
  the domain stopping the run, then the children stopped in order and the metrics from the bag
  (``run_analysis``).

rclpy is imported inside the functions, so ``ipid_run --help`` and a bad input do not load it.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
import random
import shutil
import sys
import tempfile
import time
from typing import Any, Optional

from ipid_controller import topics
from ipid_controller.bag.topics import DEFAULT_TOPICS
from ipid_controller.run_analysis import live_metrics, rec_from_bag, RunError
from ipid_controller.supervisor import ChildExited, last_line, STOP, Supervisor
from ipid_controller.taking import take_all
import numpy as np

PROG = 'ipid_run'
START_TIMEOUT_S = 20.0
RANDOM_DOMAINS = (140, 229)

#: Topics ``Watch`` takes the newest message of.
WATCHED = (topics.U, topics.MEASUREMENT, topics.REFERENCE, topics.GROUND_TRUTH)
# topics that one node each publishes in a run: another publisher is a stray node
SINGLE_PUBLISHER = (topics.CMD_VEL, topics.POSE, topics.ODOM, topics.GROUND_TRUTH, topics.U,
                    topics.REFERENCE)


class Watch:
    """
    The latest message of a few topics, taken when asked: no callback per message.

    Its subscriptions (best effort, depth 1) live on a node that no executor spins: the DDS
    reader keeps the newest sample, :meth:`latest` takes it. That is all ``ipid_run`` needs
    while the run goes on (the progress line, the end of the run); the metrics come from the
    bag afterwards.
    """

    def __init__(self, context: Any, use_sim_time: bool) -> None:
        import importlib

        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy

        self.node = Node('ipid_run_watch', context=context, parameter_overrides=[
            Parameter('use_sim_time', Parameter.Type.BOOL, use_sim_time)])
        qos = QoSProfile(depth=1, history=QoSHistoryPolicy.KEEP_LAST,
                         reliability=QoSReliabilityPolicy.BEST_EFFORT)
        self.subs = {}
        for topic in WATCHED:
            package, _msg, name = topics.TYPES[topic].split('/')
            cls = getattr(importlib.import_module(f'{package}.msg'), name)
            self.subs[topic] = self.node.create_subscription(cls, topic, lambda m: None, qos)
        self.last: dict[str, Any] = {}

    def latest(self, topic: str) -> Any:
        """Return the newest message of ``topic`` received since the last call, or None."""
        got = take_all(self.subs[topic])
        msg = got[-1][0] if got else None
        if msg is not None:
            self.last[topic] = msg
        return msg

    def destroy(self) -> None:
        """Destroy the node."""
        self.node.destroy_node()


def child_env(domain_id: int) -> dict[str, str]:
    env = os.environ.copy()
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    root = str(Path(__file__).resolve().parents[1])
    env['PYTHONPATH'] = os.pathsep.join(
        [root] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env['PYTHONUNBUFFERED'] = '1'
    return env


class Children(Supervisor):
    """The child processes of a run (``Supervisor``; a child's end is a ``RunError``)."""

    def check(self) -> None:
        """Raise ``RunError`` if a child has ended, or a stop signal has arrived."""
        if STOP.requested:
            raise KeyboardInterrupt
        try:
            super().check()
        except ChildExited as exc:
            raise RunError(str(exc)) from None


def set_parameter(node: Any, executor: Any, children: Children, target: str, name: str,
                  value: Any, timeout_s: float = 15.0) -> None:
    """Set one parameter of the node ``target`` through its set_parameters service."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    client = node.create_client(SetParameters, f'/{target}/set_parameters')
    try:
        if not spin_until(executor, client.service_is_ready, timeout_s, children):
            raise RunError(f'{target} offers no set_parameters service within {timeout_s:g} s')
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])
        future = client.call_async(request)
        if not spin_until(executor, future.done, timeout_s, children):
            raise RunError(f'{target} did not answer setting {name} within {timeout_s:g} s')
        result = future.result().results[0]
        if not result.successful:
            raise RunError(f'{target} refused {name}={value!r}: {result.reason}')
    finally:
        node.destroy_client(client)


def spin_until(executor: Any, cond: Any, timeout_s: float, children: Children) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        if cond():
            return True
        children.check()
    return False


def wait_until(cond: Any, timeout_s: float, children: Children, period_s: float = 0.02
               ) -> bool:
    """Poll ``cond`` (no executor) until true or ``timeout_s``; check the children."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        children.check()
        STOP.event.wait(period_s)
    return False


def stray_publishers(node: Any, own: int = 0) -> list[str]:
    """Return ``topic (n publishers)`` for run topics with more than ``own`` publishers."""
    found = []
    for topic in SINGLE_PUBLISHER:
        n = node.count_publishers(topic)
        if n > own:
            found.append(f'{topic} ({n} publisher{"s" if n > 1 else ""})')
    return found


def domain_in_use(domain_id: int, settle_s: float) -> list[str]:
    """Return what already publishes the run's topics on ``domain_id`` (within ``settle_s``)."""
    import rclpy
    from rclpy.node import Node

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = None
    try:
        node = Node(f'ipid_run_probe_{os.getpid()}', context=context)
        end = time.monotonic() + settle_s
        found: list[str] = []
        while time.monotonic() < end and not found:
            STOP.event.wait(0.05)
            if STOP.requested:
                raise KeyboardInterrupt
            found = stray_publishers(node)
        return found
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def choose_domain(requested: Optional[int], settle_s: float = 1.0,
                  tries: int = 8) -> tuple[int, str]:
    """
    Return the run's ROS_DOMAIN_ID and how it was chosen.

    With ``requested`` (``--domain-id``), that domain, unless the run's topics already have
    publishers there (then ``RunError``). Else a random domain in ``RANDOM_DOMAINS`` where
    nothing publishes them.
    """
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if requested is not None:
        found = domain_in_use(requested, settle_s)
        if found:
            raise RunError(f'domain {requested} is in use: {", ".join(found)} already '
                           'published by other nodes (stop them, or leave --domain-id out '
                           'for a free domain)')
        return requested, 'from --domain-id'
    rng = random.SystemRandom()
    for _ in range(tries):
        domain = rng.randint(*RANDOM_DOMAINS)
        if not domain_in_use(domain, settle_s):
            return domain, (f'random in {RANDOM_DOMAINS[0]}-{RANDOM_DOMAINS[1]}, free; '
                            '--domain-id N to choose')
    raise RunError(f'no free ROS domain found in {tries} random tries within '
                   f'{RANDOM_DOMAINS[0]}-{RANDOM_DOMAINS[1]}; give one with --domain-id')


def run_live(scenario_path: Path, out: Path, duration_s: float, steady_from_s: float,
             seed: int, domain_id: int, record: bool, rate_hz: float, use_sim_time: bool,
             quiet: bool, stamp_is_sample: bool = True) -> dict[str, Any]:
    """Run the two nodes over DDS and return ``live_metrics`` (plus ``t_start``)."""
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    # without --no-record the bag is kept in out/bag; with it, it is a temporary one
    bag = out / 'bag' if record else Path(tempfile.mkdtemp(prefix='.live-bag-', dir=out))
    if not record:
        bag.rmdir()  # the recorder creates it
    env = child_env(domain_id)
    children = Children(out, env)
    py = sys.executable
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO, domain_id=domain_id)
    node = watch = None
    try:
        node = Node('ipid_run', parameter_overrides=[
            Parameter('use_sim_time', Parameter.Type.BOOL, use_sim_time)])
        executor = SingleThreadedExecutor()
        executor.add_node(node)  # only for the service call below
        watch = Watch(node.context, use_sim_time)
        rec_cmd = [py, '-m', 'ipid_controller.bag.cli', 'record', '-o', str(bag)]
        if use_sim_time:
            rec_cmd.append('--use-sim-time')
        children.start('recorder', rec_cmd + list(DEFAULT_TOPICS))
        # The controller first (it publishes zero commands while it waits for a measurement),
        # then the simulator, whose first pose starts the controller and the reference clock.
        ctrl_cmd = [py, '-m', 'ipid_controller.controller_node', '--ros-args',
                    '--params-file', str(scenario_path)]
        if use_sim_time:
            ctrl_cmd += ['-p', 'use_sim_time:=true']
        children.start('ipid_controller', ctrl_cmd)

        def controller_seen() -> bool:
            return (node.count_publishers(topics.U) > 0
                    and node.count_publishers(topics.MEASUREMENT) > 0)

        if not wait_until(controller_seen, START_TIMEOUT_S, children):
            raise RunError(f'no ipid/u from the controller within {START_TIMEOUT_S:g} s '
                           '(DDS discovery failed?)')

        # the recorder must see the controller's first step with a measurement too
        # (a bag re-run needs them all): it subscribes besides the watch
        def recorder_ready() -> bool:
            return (node.count_subscribers(topics.MEASUREMENT) >= 2
                    and node.count_subscribers(topics.U) >= 2)

        if not wait_until(recorder_ready, 10.0, children) and not quiet:
            print(f'{PROG}: the recorder has not subscribed yet; starting anyway')
        sim_topics = (topics.POSE, topics.ODOM, topics.GROUND_TRUTH)
        before = {t: node.count_subscribers(t) for t in sim_topics}
        # The simulator starts paused: DDS discovery of a new process takes 0.3 s or, often,
        # about 3 s, and a bag that starts after the controller's first measurements cannot
        # be played back. It is started once the recorder subscribed.
        children.start('sim_unicycle', [py, '-m', 'sim_unicycle.sim_node', '--ros-args',
                                        '--params-file', str(scenario_path),
                                        '-p', f'noise.seed:={seed}', '-p', 'paused:=true'])

        def recorder_on_sim() -> bool:
            return all(node.count_subscribers(t) > before[t] for t in sim_topics)

        if not wait_until(recorder_on_sim, 15.0, children) and not quiet:
            print(f'{PROG}: the recorder has not subscribed to the simulator yet; '
                  'starting anyway')
        wait_until(lambda: False, 0.3, children)  # its readers match
        strays = stray_publishers(node, own=1)
        if strays:
            raise RunError(f'domain {domain_id} is in use: other nodes publish '
                           f'{", ".join(strays)}; not starting')
        set_parameter(node, executor, children, 'sim_unicycle', 'paused', False)
        if not wait_until(lambda: watch.latest(topics.MEASUREMENT) is not None,
                          START_TIMEOUT_S, children):
            raise RunError(f'no measurement reached the controller within {START_TIMEOUT_S:g} '
                           's (DDS discovery failed?)')
        first = watch.last[topics.MEASUREMENT].header.stamp
        t_first = first.sec + first.nanosec * 1e-9  # the latest at the time: >= the first
        next_print = 1.0
        next_check = time.monotonic() + 1.0
        last_progress = time.monotonic()
        t_u = -math.inf
        while True:
            STOP.event.wait(0.05)
            children.check()
            msg = watch.latest(topics.U)
            if msg is not None:
                t_u = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 - t_first
                last_progress = time.monotonic()
            elif time.monotonic() - last_progress > 5.0:
                raise RunError('the controller stopped publishing ipid/u for 5 s')
            if time.monotonic() >= next_check:
                next_check += 1.0
                strays = stray_publishers(node, own=1)
                if strays:
                    raise RunError(f'domain {domain_id} is in use: other nodes publish '
                                   f'{", ".join(strays)}; the run is not valid')
            if t_u >= next_print and not quiet:
                print(progress(t_u, watch), flush=True)
                next_print = math.floor(t_u) + 1.0
            if t_u >= duration_s:
                break
        # Let the last messages arrive, then stop the controller first (final zero Twist),
        # the simulator, and the recorder last (it closes the bag).
        wait_until(lambda: False, 0.2, children)
        children.stop('ipid_controller')
        time.sleep(0.2)
        children.stop('sim_unicycle')
        code = children.stop('recorder', timeout_s=15.0)
        if code != 0:
            raise RunError(f'the recorder exited with status {code}: '
                           f'{last_line(out / "recorder.log")}')
        with STOP.raising():
            rec = rec_from_bag(bag)
        if not rec['meas']:
            raise RunError(f'the bag {bag} holds no ipid/measurement: the loop never ran')
        t_start = min(r[0] for r in rec['meas'])
        np.savez_compressed(out / 'live.npz', t_start=t_start,
                            **{k: np.asarray(v, dtype=float) for k, v in rec.items()})
        live = live_metrics(rec, t_start, duration_s, steady_from_s, rate_hz,
                            stamp_is_sample)
        live['t_start'] = t_start
        return live
    finally:
        STOP.ignore()  # the children are stopped in order, whatever comes now
        children.stop_all()
        if watch is not None:
            watch.destroy()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if not record:
            shutil.rmtree(bag, ignore_errors=True)
        STOP.install()


def progress(t: float, watch: Watch) -> str:
    watch.latest(topics.REFERENCE)
    watch.latest(topics.GROUND_TRUTH)
    ref, gt = watch.last.get(topics.REFERENCE), watch.last.get(topics.GROUND_TRUTH)
    if ref is None or gt is None:
        return f't={t:5.1f} s  (waiting for the reference)'
    p = gt.pose.pose.position
    return (f't={t:5.1f} s  error={math.hypot(p.x - ref.point.x, p.y - ref.point.y):.3f} m  '
            f'v={gt.twist.twist.linear.x:+.2f} m/s')
