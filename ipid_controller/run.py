"""
``ipid_run``: one closed-loop run over DDS, next to the offline loop with the same latency.

Starts the ``ipid_bag`` recorder, ``ipid_controller`` and ``sim_unicycle`` (paused until the
recorder has subscribed) as separate processes on a scenario file, prints one progress line
per second, then stops the children in order (SIGTERM: the controller first, which sends its
final zero Twist; the recorder last, which closes the bag), computes the tracking metrics from
ground truth in the bag, the control rate, the period jitter and the latencies (receive times:
the recorder's), runs the offline loop (``run_closed_loop``) for the same scenario and seed
with that latency and jitter in its ``LoopModel``, and prints both side by side. While the
run goes on it takes only the newest ``ipid/u``, ``reference`` and ``ground_truth`` now and
then for the progress line (no callback per message). With ``--no-record`` the bag is a
temporary one, deleted after the metrics.

The run has a ROS domain of its own: a random one in ``RANDOM_DOMAINS`` where nothing publishes
its topics, printed on the first line, or ``--domain-id N``, refused when its topics already
have publishers there. A stray publisher that shows up during the run (another simulator or
controller on that domain) stops it with an error. The children are in process groups of their
own and die with ``ipid_run``, also on SIGKILL (``ipid_controller.supervisor``). SIGINT or
SIGTERM stop the children in order and end ``ipid_run`` with ``interrupted`` and exit status
130 (the run is incomplete; no metrics), without a traceback at any moment.

Written to ``--out DIR``: ``metrics.json`` (the keys of ``ipid_offline``: ``runs`` with per
seed ``seed``, ``rmse_m``, ``final_error_m``, ``final_speed_mps``, ... of the live run, each
with ``live`` and ``offline`` sub-dicts, ``mean_*``, ``loop`` = the offline LoopModel used;
plus rate, jitter, latency and the offline figures over ``--offline-seeds`` seeds), a copy of the
scenario file, the node logs and, when recording, the bag.
"""
from __future__ import annotations

# first of all (the imports below take 0.2-1 s): a stop signal during them ends the run
# quietly (exit status 130)
if __name__ == '__main__' or __import__('os').path.basename(
        __import__('sys').argv[0]) == 'ipid_run':
    from ipid_controller.supervisor import STOP
    STOP.install()

import argparse
from datetime import datetime
import json
import math
import os
from pathlib import Path
import random
import shutil
import sys
import tempfile
import time
from typing import Any, NoReturn, Optional, Sequence

from ipid_controller.core.closed_loop import (LoopModel, metrics, run_closed_loop,
                                              sim_from_params, summarize)
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.params import MAX_DURATION_S, MAX_SEED
from ipid_controller.core.scenario import load_scenario
from ipid_controller.supervisor import ChildExited, last_line, STOP, Supervisor
import numpy as np

PROG = 'ipid_run'
DEFAULT_SCENARIO = 'paper_tracking.yaml'
START_TIMEOUT_S = 20.0
RANDOM_DOMAINS = (140, 229)
STALL_EXCESS_S = 0.003


class RunError(Exception):
    """A bad input or a failed run; the message is the one line shown to the user."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise RunError(message)


def default_scenario() -> Path:
    """Return the installed ``config/paper_tracking.yaml``, or the source tree's."""
    try:
        from ament_index_python.packages import (get_package_share_directory,
                                                 PackageNotFoundError)
        try:
            p = Path(get_package_share_directory('ipid_controller')) / 'config'
            if (p / DEFAULT_SCENARIO).is_file():
                return p / DEFAULT_SCENARIO
        except (PackageNotFoundError, ValueError, LookupError, OSError):
            pass
    except ImportError:
        pass
    # a pip install into a venv (no AMENT_PREFIX_PATH): data_files under sys.prefix/share;
    # else the source tree, else the working directory
    candidates = (Path(sys.prefix) / 'share' / 'ipid_controller' / 'config',
                  Path(__file__).resolve().parents[1] / 'config', Path.cwd() / 'config')
    for c in candidates:
        if (c / DEFAULT_SCENARIO).is_file():
            return c / DEFAULT_SCENARIO
    return candidates[0] / DEFAULT_SCENARIO


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f'{text!r} is not a positive number')
    return v


def _nonneg(text: str) -> float:
    v = _positive(text) if text.strip() not in ('0', '0.0') else 0.0
    return v


def _int_in(low: int, high: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f'{v} is not within [{low}, {high}]')
        return v
    return parse


def build_parser() -> argparse.ArgumentParser:
    """Return the ``ipid_run`` argument parser."""
    p = _Parser(prog=PROG, description=__doc__.strip().splitlines()[0])
    p.add_argument('scenario', nargs='?', default=None,
                   help=f'scenario file (default: the installed config/{DEFAULT_SCENARIO})')
    p.add_argument('--duration', type=_positive, default=None, metavar='S',
                   help='run length in s from the first measurement (default: the '
                        "scenario's ipid_offline.duration_s, else 20)")
    p.add_argument('--steady-from', type=_nonneg, default=None, metavar='S',
                   help="start of the steady-state RMSE window (default: the scenario's "
                        'ipid_offline.steady_from_s, else 10)')
    p.add_argument('--out', default=None, metavar='DIR',
                   help='output directory (default: runs/<timestamp>)')
    p.add_argument('--seed', type=_int_in(0, 2 ** 31 - 1), default=None, metavar='N',
                   help='noise seed of the simulator and the offline loop (default: the '
                        "scenario's ipid_offline.seed, else sim_unicycle noise.seed, else 0)")
    p.add_argument('--offline-seeds', type=_int_in(1, 100), default=5, metavar='N',
                   help='also run the offline loop for N seeds from SEED and report their '
                        'mean as the offline prediction (default 5)')
    p.add_argument('--no-record', action='store_true', help='do not record a bag')
    p.add_argument('--domain-id', type=_int_in(0, 232), default=None, metavar='N',
                   help='ROS_DOMAIN_ID of the run; refused when its topics already have '
                        'publishers there (default: a random free one in '
                        f'{RANDOM_DOMAINS[0]}-{RANDOM_DOMAINS[1]}, printed)')
    p.add_argument('--quiet', action='store_true', help='no progress lines')
    return p


def _percentiles(x: Sequence[float]) -> dict[str, float]:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return {'p50': math.nan, 'p99': math.nan, 'max': math.nan}
    return {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
            'max': float(np.max(a))}


# ---------------------------------------------------------------------- analysis (no ROS)
def live_metrics(rec: dict[str, list], t_start: float, duration_s: float,
                 steady_from_s: float, rate_hz: float, stamp_is_sample: bool = True
                 ) -> dict[str, Any]:
    """
    Metrics of a live run from the monitored messages (see ``Monitor``).

    Parameters
    ----------
    rec : dict
        ``gt`` rows (stamp, x, y, v, theta), ``ref`` rows (stamp, x, y), ``u`` rows (stamp, recv,
        xi, omega, v), ``meas`` rows (stamp, t_step, x, y), ``odom`` rows (stamp, recv, x, y).
    t_start : float
        Time of the first measurement passed to the controller (s): t = 0 of the run.
    duration_s, steady_from_s : float
        Analysis window ``[0, duration_s]`` and start of the steady-state window (s).
    rate_hz : float
        Nominal control rate (Hz).
    stamp_is_sample : bool
        The measurement stamps are the sample times (Odometry header, Pose2D source
        timestamp); else they are receive times and the median transport is added to the
        loop latency.

    Returns
    -------
    dict
        ``rmse_m``, ``max_error_m``, ``final_error_m``, ``final_speed_mps`` (as
        ``closed_loop.metrics``), ``control_effort``, ``rate_hz``, ``period_s`` and
        ``jitter_s`` percentiles, ``latency_s`` (``transport``, ``command``,
        ``measurement_age``, ``loop``) percentiles, sample counts.

    """
    gt = np.asarray(rec['gt'], dtype=float).reshape(-1, 5)
    ref = np.asarray(rec['ref'], dtype=float).reshape(-1, 3)
    u = np.asarray(rec['u'], dtype=float).reshape(-1, 5)
    meas = np.asarray(rec['meas'], dtype=float).reshape(-1, 4)[:, :2]
    odom = np.asarray(rec['odom'], dtype=float).reshape(-1, 4)[:, :2]
    t_end = t_start + duration_s
    if len(gt) < 2 or len(ref) < 2:
        raise RunError('no ground truth or reference received: the loop never ran')
    order = np.argsort(gt[:, 0])
    gt = gt[order]
    ref = ref[(ref[:, 0] >= gt[0, 0]) & (ref[:, 0] <= min(gt[-1, 0], t_end + 1e-9))]
    if len(ref) < 2:
        raise RunError('reference and ground truth do not overlap in time')
    tx = np.interp(ref[:, 0], gt[:, 0], gt[:, 1])
    ty = np.interp(ref[:, 0], gt[:, 0], gt[:, 2])
    err = np.hypot(tx - ref[:, 1], ty - ref[:, 2])
    t_rel = ref[:, 0] - t_start
    ss = t_rel >= steady_from_s
    if not np.any(ss):
        ss = np.ones_like(t_rel, dtype=bool)
    gt_in = gt[gt[:, 0] <= t_end + 1e-9]
    u_in = u[(u[:, 0] >= t_start) & (u[:, 0] <= t_end + 1e-9)]
    stamps = np.sort(u_in[:, 0])
    periods = np.diff(stamps)
    ts = 1.0 / rate_hz
    achieved = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 else 0.0
    in_win = (odom[:, 0] >= t_start) & (odom[:, 0] <= t_end)
    transport = odom[in_win, 1] - odom[in_win, 0]
    transport_p50 = float(np.median(transport)) if len(transport) else 0.0
    meas = meas[(meas[:, 0] >= t_start) & (meas[:, 0] <= t_end)]
    # ipid/measurement z is the step time relative to the controller's integer time origin
    origin = np.round(meas[:, 0] - meas[:, 1])
    step_abs = meas[:, 1] + origin
    age = step_abs - meas[:, 0]
    loop = []
    if len(u_in) and len(meas):
        order_u = np.argsort(u_in[:, 0])
        us, ur = u_in[order_u, 0], u_in[order_u, 1]
        j = np.clip(np.searchsorted(us, step_abs), 1, len(us) - 1)
        j = np.where(np.abs(us[j - 1] - step_abs) < np.abs(us[j] - step_abs), j - 1, j)
        hit = np.abs(us[j] - step_abs) < 1e-5
        extra = 0.0 if stamp_is_sample else transport_p50
        loop = (ur[j] - meas[:, 0] + extra)[hit]
    effort = float(np.sqrt(np.mean(u_in[:, 2] ** 2 + u_in[:, 3] ** 2))) if len(u_in) else 0.0
    return {
        'rmse_m': float(np.sqrt(np.mean(err[ss] ** 2))),
        'max_error_m': float(np.max(err[ss])),
        'final_error_m': float(err[-1]),
        'final_speed_mps': float(abs(gt_in[-1, 3])) if len(gt_in) else math.nan,
        'control_effort': effort,
        'rate_hz': float(achieved),
        'period_s': _percentiles(periods),
        'jitter_s': _percentiles(np.abs(periods - ts)),
        'stalls': int(np.sum(periods > ts + STALL_EXCESS_S)),
        'stall_mean_excess_s': (float(np.mean(periods[periods > ts + STALL_EXCESS_S] - ts))
                                if np.any(periods > ts + STALL_EXCESS_S) else 0.0),
        'latency_s': {
            'transport': _percentiles(transport),
            'command': _percentiles(u_in[:, 1] - u_in[:, 0]),
            'measurement_age': _percentiles(age),
            'loop': _percentiles(loop),
        },
        'samples': {'ground_truth': int(len(gt)), 'reference': int(len(ref)),
                    'u': int(len(u_in)), 'measurement': int(len(meas))},
    }


def loop_model_from(live: dict[str, Any], rate_hz: float) -> LoopModel:
    """
    Fit the offline ``LoopModel`` to the latency, jitter and stalls the live loop had.

    ``transport_s`` and ``cmd_latency_s`` are the medians of the measured transport (sim ->
    another process) and command (step -> Twist at another process) latencies. The offline
    jitter is half-normal with scale ``jitter_s`` (median ``0.674 jitter_s``), fitted to the
    median period jitter; periods longer than nominal by more than 3 ms are stalls, uniform
    on ``[0, stall_max_s]`` with the measured frequency and twice the mean excess.
    """
    lat = live['latency_s']
    jit = live['jitter_s']['p50']
    n = max(live['samples']['u'] - 1, 1)
    stall_prob = min(live['stalls'] / n, 0.5)
    stall_max = 2.0 * live['stall_mean_excess_s'] if live['stalls'] else 0.0

    def ok(x: float) -> float:
        return float(x) if math.isfinite(x) and x > 0 else 0.0
    return LoopModel(transport_s=ok(lat['transport']['p50']),
                     cmd_latency_s=ok(lat['command']['p50']),
                     jitter_s=ok(jit / 0.674), stall_prob=ok(stall_prob),
                     stall_max_s=ok(stall_max))


# ---------------------------------------------------------------------- the bag as the monitor
BAG_TOPICS = ('/ground_truth', '/reference', '/ipid/u', '/ipid/measurement', '/odom')


def rec_from_bag(bag: Path) -> dict[str, list]:
    """
    Return the rows ``live_metrics`` needs, from the bag the recorder wrote.

    Receive times are the recorder's (the bag's log times, on its node clock); ``odom`` and
    ``ipid/u`` are received by another process, as the simulator and the controller see them.
    """
    from .bag.reader import BagReader, decode

    def s(stamp: Any) -> float:
        return stamp.sec + stamp.nanosec * 1e-9

    rec: dict[str, list] = {k: [] for k in ('gt', 'ref', 'u', 'meas', 'odom')}
    with BagReader(bag) as reader:
        topics = [t for t in BAG_TOPICS if t in reader.topics]
        for m in reader.messages(topics):
            msg = decode(m)
            recv = m.log_time_ns * 1e-9
            if m.topic == '/ground_truth':
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                rec['gt'].append((s(msg.header.stamp), p.x, p.y, msg.twist.twist.linear.x,
                                  2.0 * math.atan2(q.z, q.w)))
            elif m.topic == '/odom':
                p = msg.pose.pose.position
                rec['odom'].append((s(msg.header.stamp), recv, p.x, p.y))
            elif m.topic == '/reference':
                rec['ref'].append((s(msg.header.stamp), msg.point.x, msg.point.y))
            elif m.topic == '/ipid/u':
                v = msg.vector
                rec['u'].append((s(msg.header.stamp), recv, v.x, v.y, v.z))
            else:
                rec['meas'].append((s(msg.header.stamp), msg.point.z, msg.point.x,
                                    msg.point.y))
    return rec


# ---------------------------------------------------------------------- ROS side
WATCHED = {'ipid/u': 'geometry_msgs.msg.Vector3Stamped',
           'ipid/measurement': 'geometry_msgs.msg.PointStamped',
           'reference': 'geometry_msgs.msg.PointStamped',
           'ground_truth': 'nav_msgs.msg.Odometry'}
# topics that one node each publishes in a run: another publisher is a stray node
SINGLE_PUBLISHER = ('cmd_vel', 'pose', 'odom', 'ground_truth', 'ipid/u', 'reference')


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
        for topic, path in WATCHED.items():
            module, name = path.rsplit('.', 1)
            cls = getattr(importlib.import_module(module), name)
            self.subs[topic] = self.node.create_subscription(cls, topic, lambda m: None, qos)
        self.last: dict[str, Any] = {}

    def latest(self, topic: str) -> Any:
        """Return the newest message of ``topic`` received since the last call, or None."""
        sub = self.subs[topic]
        msg = None
        with sub.handle:
            while True:
                info = sub.handle.take_message(sub.msg_type, sub.raw)
                if info is None:
                    break
                msg = info[0]
        if msg is not None:
            self.last[topic] = msg
        return msg

    def destroy(self) -> None:
        """Destroy the node."""
        self.node.destroy_node()


def _child_env(domain_id: int) -> dict[str, str]:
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


def _set_parameter(node: Any, executor: Any, children: Children, target: str, name: str,
                   value: Any, timeout_s: float = 15.0) -> None:
    """Set one parameter of the node ``target`` through its set_parameters service."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    client = node.create_client(SetParameters, f'/{target}/set_parameters')
    try:
        if not _spin_until(executor, client.service_is_ready, timeout_s, children):
            raise RunError(f'{target} offers no set_parameters service within {timeout_s:g} s')
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])
        future = client.call_async(request)
        if not _spin_until(executor, future.done, timeout_s, children):
            raise RunError(f'{target} did not answer setting {name} within {timeout_s:g} s')
        result = future.result().results[0]
        if not result.successful:
            raise RunError(f'{target} refused {name}={value!r}: {result.reason}')
    finally:
        node.destroy_client(client)


def _spin_until(executor: Any, cond: Any, timeout_s: float, children: Children) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        if cond():
            return True
        children.check()
    return False


def _wait_until(cond: Any, timeout_s: float, children: Children, period_s: float = 0.02
                ) -> bool:
    """Poll ``cond`` (no executor) until true or ``timeout_s``; check the children."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        children.check()
        STOP.event.wait(period_s)
    return False


def _strays(node: Any, own: int = 0) -> list[str]:
    """Return ``topic (n publishers)`` for run topics with more than ``own`` publishers."""
    found = []
    for topic in SINGLE_PUBLISHER:
        n = node.count_publishers(topic)
        if n > own:
            found.append(f'{topic} ({n} publisher{"s" if n > 1 else ""})')
    return found


def _domain_in_use(domain_id: int, settle_s: float) -> list[str]:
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
            found = _strays(node)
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
        found = _domain_in_use(requested, settle_s)
        if found:
            raise RunError(f'domain {requested} is in use: {", ".join(found)} already '
                           'published by other nodes (stop them, or leave --domain-id out '
                           'for a free domain)')
        return requested, 'from --domain-id'
    rng = random.SystemRandom()
    for _ in range(tries):
        domain = rng.randint(*RANDOM_DOMAINS)
        if not _domain_in_use(domain, settle_s):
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

    if _record_topics() is None:
        raise RunError('the bag recorder (ipid_controller.bag) is not usable: its metrics '
                       'come from the bag')
    # without --no-record the bag is kept in out/bag; with it, it is a temporary one
    bag = out / 'bag' if record else Path(tempfile.mkdtemp(prefix='.live-bag-', dir=out))
    if not record:
        bag.rmdir()  # the recorder creates it
    env = _child_env(domain_id)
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
        children.start('recorder', rec_cmd + _record_topics())
        # The controller first (it publishes zero commands while it waits for a measurement),
        # then the simulator, whose first pose starts the controller and the reference clock.
        ctrl_cmd = [py, '-m', 'ipid_controller.controller_node', '--ros-args',
                    '--params-file', str(scenario_path)]
        if use_sim_time:
            ctrl_cmd += ['-p', 'use_sim_time:=true']
        children.start('ipid_controller', ctrl_cmd)

        def controller_seen() -> bool:
            return (node.count_publishers('ipid/u') > 0
                    and node.count_publishers('ipid/measurement') > 0)

        if not _wait_until(controller_seen, START_TIMEOUT_S, children):
            raise RunError(f'no ipid/u from the controller within {START_TIMEOUT_S:g} s '
                           '(DDS discovery failed?)')

        # the recorder must see the controller's first step with a measurement too
        # (a bag re-run needs them all): it subscribes besides the watch
        def recorder_ready() -> bool:
            return (node.count_subscribers('ipid/measurement') >= 2
                    and node.count_subscribers('ipid/u') >= 2)

        if not _wait_until(recorder_ready, 10.0, children) and not quiet:
            print(f'{PROG}: the recorder has not subscribed yet; starting anyway')
        sim_topics = ('pose', 'odom', 'ground_truth')
        before = {t: node.count_subscribers(t) for t in sim_topics}
        # The simulator starts paused: DDS discovery of a new process takes 0.3 s or, often,
        # about 3 s, and a bag that starts after the controller's first measurements cannot
        # be played back. It is started once the recorder subscribed.
        children.start('sim_unicycle', [py, '-m', 'sim_unicycle.sim_node', '--ros-args',
                                        '--params-file', str(scenario_path),
                                        '-p', f'noise.seed:={seed}', '-p', 'paused:=true'])

        def recorder_on_sim() -> bool:
            return all(node.count_subscribers(t) > before[t] for t in sim_topics)

        if not _wait_until(recorder_on_sim, 15.0, children) and not quiet:
            print(f'{PROG}: the recorder has not subscribed to the simulator yet; '
                  'starting anyway')
        _wait_until(lambda: False, 0.3, children)  # its readers match
        strays = _strays(node, own=1)
        if strays:
            raise RunError(f'domain {domain_id} is in use: other nodes publish '
                           f'{", ".join(strays)}; not starting')
        _set_parameter(node, executor, children, 'sim_unicycle', 'paused', False)
        if not _wait_until(lambda: watch.latest('ipid/measurement') is not None,
                           START_TIMEOUT_S, children):
            raise RunError(f'no measurement reached the controller within {START_TIMEOUT_S:g} '
                           's (DDS discovery failed?)')
        first = watch.last['ipid/measurement'].header.stamp
        t_first = first.sec + first.nanosec * 1e-9  # the latest at the time: >= the first
        next_print = 1.0
        next_check = time.monotonic() + 1.0
        last_progress = time.monotonic()
        t_u = -math.inf
        while True:
            STOP.event.wait(0.05)
            children.check()
            msg = watch.latest('ipid/u')
            if msg is not None:
                t_u = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 - t_first
                last_progress = time.monotonic()
            elif time.monotonic() - last_progress > 5.0:
                raise RunError('the controller stopped publishing ipid/u for 5 s')
            if time.monotonic() >= next_check:
                next_check += 1.0
                strays = _strays(node, own=1)
                if strays:
                    raise RunError(f'domain {domain_id} is in use: other nodes publish '
                                   f'{", ".join(strays)}; the run is not valid')
            if t_u >= next_print and not quiet:
                print(_progress(t_u, watch), flush=True)
                next_print = math.floor(t_u) + 1.0
            if t_u >= duration_s:
                break
        # Let the last messages arrive, then stop the controller first (final zero Twist),
        # the simulator, and the recorder last (it closes the bag).
        _wait_until(lambda: False, 0.2, children)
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


def _record_topics() -> Optional[list[str]]:
    try:
        import ipid_controller.bag.cli  # noqa: F401
        from ipid_controller.bag.topics import DEFAULT_TOPICS
    except Exception:  # noqa: B902 (any failure means: recorder not usable)
        return None
    return list(dict.fromkeys(list(DEFAULT_TOPICS) + ['/ipid/measurement']))


def _progress(t: float, watch: Watch) -> str:
    watch.latest('reference')
    watch.latest('ground_truth')
    ref, gt = watch.last.get('reference'), watch.last.get('ground_truth')
    if ref is None or gt is None:
        return f't={t:5.1f} s  (waiting for the reference)'
    p = gt.pose.pose.position
    return (f't={t:5.1f} s  error={math.hypot(p.x - ref.point.x, p.y - ref.point.y):.3f} m  '
            f'v={gt.twist.twist.linear.x:+.2f} m/s')


def _fmt(x: Any) -> str:
    return f'{x:.4f}' if isinstance(x, float) else str(x)


def report(live: dict[str, Any], offline: dict[str, Any], loop: LoopModel,
           offline_seeds: Optional[dict[str, Any]] = None) -> str:
    """Format the side-by-side table printed at the end of a run."""
    rows = ['                      live      offline']
    for k in ('rmse_m', 'max_error_m', 'final_error_m', 'final_speed_mps', 'control_effort'):
        rows.append(f'{k:<18} {_fmt(live[k]):>9} {_fmt(offline[k]):>12}')
    ratio = live['rmse_m'] / offline['rmse_m'] if offline['rmse_m'] > 0 else math.inf
    lat = live['latency_s']
    ms = 1e3
    rows += [
        f'live/offline RMSE   {ratio:.3f} (same seed)',
        f'control rate        {live["rate_hz"]:.2f} Hz  (period jitter p50 '
        f'{live["jitter_s"]["p50"] * ms:.3f} ms, p99 {live["jitter_s"]["p99"] * ms:.3f} ms, '
        f'max period {live["period_s"]["max"] * ms:.1f} ms)',
        f'latency p50/p99     transport {lat["transport"]["p50"] * ms:.2f}/'
        f'{lat["transport"]["p99"] * ms:.2f} ms, command {lat["command"]["p50"] * ms:.2f}/'
        f'{lat["command"]["p99"] * ms:.2f} ms, sim->ctrl->sim {lat["loop"]["p50"] * ms:.2f}/'
        f'{lat["loop"]["p99"] * ms:.2f} ms',
        f'offline loop model  transport {loop.transport_s * ms:.2f} ms, command '
        f'{loop.cmd_latency_s * ms:.2f} ms, jitter {loop.jitter_s * ms:.3f} ms, stalls '
        f'{loop.stall_prob:.4f} x {loop.stall_max_s * ms:.1f} ms',
    ]
    if offline_seeds is not None and len(offline_seeds['seeds']) > 1:
        n = len(offline_seeds['seeds'])
        mean = offline_seeds['mean_rmse_m']
        rows.insert(7, f'offline rmse_m over {n} seeds: {mean:.4f} +- '
                       f'{offline_seeds["std_rmse_m"]:.4f} '
                       f'(live/mean {live["rmse_m"] / mean:.3f})')
    return '\n'.join(rows)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``ipid_run``; return the exit code."""
    STOP.install()
    if STOP.requested:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except RunError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    # Ctrl-C and SIGTERM stop the run (and its children, in order) cleanly, also when this
    # process was started with SIGINT ignored (a background job of a non-interactive shell):
    # they set a flag the live phase polls, and raise KeyboardInterrupt elsewhere
    try:
        with STOP.raising():
            return _main(args)
    except ConfigError as exc:  # bad input: 2, as argparse and every executable here
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except RunError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        STOP.ignore()
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130


def _main(args: argparse.Namespace) -> int:
    scenario_path = Path(args.scenario) if args.scenario else default_scenario()
    scenario = load_scenario(scenario_path)  # every section checked: one line if bad
    setup = scenario.controller_setup()
    ctrl_flat, config = setup.flat, setup.config
    _model, _noise, sim_p = sim_from_params(scenario.sim)
    duration = args.duration if args.duration is not None else scenario.duration_s
    steady = (args.steady_from if args.steady_from is not None
              else min(scenario.steady_from_s, 0.5 * duration))  # as ipid_offline
    if not (0 < duration <= MAX_DURATION_S):
        raise ConfigError(f'--duration must be > 0 and <= {MAX_DURATION_S:g} s, got '
                          f'{duration!r}')
    seed = args.seed if args.seed is not None else scenario.seed
    if seed + args.offline_seeds - 1 > MAX_SEED:
        raise ConfigError(f'--seed {seed} with --offline-seeds {args.offline_seeds} goes past '
                          f'the largest seed {MAX_SEED}')
    out = Path(args.out) if args.out else Path('runs') / datetime.now().strftime(
        '%Y%m%d-%H%M%S')
    if not args.no_record and (out / 'bag').exists():
        raise RunError(f'{out / "bag"} exists already, not overwriting (choose another --out '
                       'or --no-record)')
    try:
        out.mkdir(parents=True, exist_ok=True)
        scen_copy = out / scenario_path.name
        if scen_copy.resolve() != scenario_path.resolve():
            shutil.copyfile(scenario_path, scen_copy)
    except OSError as exc:
        raise RunError(f'{out}: cannot write ({exc.strerror})') from None
    use_sim_time = bool(sim_p['publish_clock'])
    with STOP.deferred():
        domain, how = choose_domain(args.domain_id)
    print(f'{PROG}: {scenario_path} for {duration:g} s, seed {seed}, ROS_DOMAIN_ID {domain} '
          f'({how}), output {out}', flush=True)
    stamp_is_sample = not setup.stamps_on_arrival(use_sim_time)
    with STOP.deferred():
        live = run_live(scen_copy, out, duration, steady, seed, domain, not args.no_record,
                        config['rate_hz'], use_sim_time, args.quiet, stamp_is_sample)
    loop = loop_model_from(live, config['rate_hz'])
    runs = []
    for k in range(args.offline_seeds):
        res = run_closed_loop(ctrl_flat, scenario.sim, duration_s=duration, seed=seed + k,
                              loop=loop, stamp_on_arrival=not stamp_is_sample)
        runs.append({'seed': seed + k, **metrics(res, steady_from_s=steady)})
    offline = dict(runs[0])
    offline.pop('seed')
    offline['rate_hz'] = float(config['rate_hz'])
    rmses = np.array([r['rmse_m'] for r in runs])
    offline_seeds = {'seeds': runs, 'mean_rmse_m': float(np.mean(rmses)),
                     'std_rmse_m': float(np.std(rmses))}
    keys = ('rmse_m', 'max_error_m', 'final_error_m', 'final_speed_mps', 'control_effort')
    run = {'seed': seed, **{k: live[k] for k in keys}, 'live': live, 'offline': offline}
    ratio = live['rmse_m'] / offline['rmse_m'] if offline['rmse_m'] > 0 else None
    preset = setup.preset or 'default'
    doc = {
        # the keys of ipid_offline's metrics.json (per run: the live figures)
        'scenario': str(scenario_path), 'controller': preset, 'duration_s': duration,
        'steady_from_s': steady, 'loop': {f: getattr(loop, f) for f in loop.__dataclass_fields__},
        **summarize([{k: run[k] for k in ('seed',) + keys}]),
        # and the live run's own
        'live': {k: live[k] for k in keys},
        'offline': offline,
        'offline_seeds': offline_seeds,
        'live_over_offline_rmse': ratio,
        'live_over_offline_mean_rmse': live['rmse_m'] / offline_seeds['mean_rmse_m'],
        'rate_hz': live['rate_hz'],
        'jitter_p50_s': live['jitter_s']['p50'],
        'jitter_p99_s': live['jitter_s']['p99'],
        'latency_s': live['latency_s'],
        'domain_id': domain,
    }
    doc['runs'] = [run]
    (out / 'metrics.json').write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    print(report(live, offline, loop, offline_seeds))
    print(f'{PROG}: wrote {out / "metrics.json"}')
    if (out / 'bag').is_dir():
        _report_bag(out)
    return 0


def _report_bag(out: Path) -> None:
    """Report from the bag alone (``ipid_bag report``) into ``out/report``."""
    from .bag.errors import BagError
    from .bag.report import write_report
    try:
        report_dir, _metrics = write_report(out / 'bag', out / 'report')
    except BagError as exc:
        print(f'{PROG}: no report from the bag: {exc}')
        return
    print(f'{PROG}: report from the bag (metrics.json, figures) in {report_dir}')


if __name__ == '__main__':
    sys.exit(main())
