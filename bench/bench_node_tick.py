"""
In-process cost of one tick of the controller node, split by part (CPU time of the thread).

Usage::

    python bench/bench_node_tick.py [SCENARIO] [--ticks 4000] [--repo DIR] [--results FILE]
        [--domain-id 150]

Builds ``IpidControllerNode`` (live, from the scenario file's ``ipid_controller`` section),
stops its step thread and calls its step itself, ``--ticks`` times on a 100 Hz grid of the
system clock (sleeping to each step time, as the node's thread does: the caches are as cold as
in the node), in closed loop with the scenario's simulated unicycle (``core.unicycle``, the
noise model) in the same process; each tick the measurement goes in as the node takes it
live: published on ``pose`` a period before the step, which takes it from its reader
(``ipid_controller.taking``; the take is in the rest of the step), or, for a checkout whose
executor served the pose, through the node's ``pose`` callback (with a DDS source timestamp in
the message info, as live; counted as the callback). A second process
subscribes every topic the node publishes (as the recorder of ``ipid_run`` does), so each
publish is matched and delivered. CPU time of this thread (``time.thread_time_ns``) around the
pose callback, the whole step, ``Controller.step`` and each publisher's ``publish``; the rest
of the step (message fields, stamps, the interfaces, the node's bookkeeping) is the difference.
Medians and means over the ticks after the first 200, in us. ``--repo DIR`` imports another
checkout (to compare before and after in the same minute; the ratio is what a shared machine
keeps). The table goes to stdout and to ``bench/results/node_tick.md``.
"""
from __future__ import annotations

import argparse
from datetime import datetime, timezone
import os
from pathlib import Path
import platform
import statistics
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parents[1]

LISTENER = r"""
import rclpy
from rclpy.executors import SingleThreadedExecutor
from geometry_msgs.msg import PointStamped, Twist, Vector3Stamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Int32
rclpy.init()
node = rclpy.create_node('bench_node_tick_listener')
n = [0]
def cb(_msg):
    n[0] += 1
for name, typ in (('cmd_vel', Twist), ('ipid/u', Vector3Stamped),
                  ('ipid/measurement', PointStamped), ('reference', PointStamped),
                  ('ipid/estimate', Odometry), ('ipid/f_hat', Vector3Stamped),
                  ('ipid/alpha_index', Int32)):
    node.create_subscription(typ, name, cb, 10, raw=True)
print('ready', flush=True)
ex = SingleThreadedExecutor()
ex.add_node(node)
try:
    while rclpy.ok():
        ex.spin_once(timeout_sec=0.2)
except BaseException:
    pass
print(n[0], flush=True)
"""

PUBLISHERS = ('cmd_vel', 'ipid/u', 'ipid/measurement', 'reference', 'ipid/estimate',
              'ipid/f_hat', 'ipid/alpha_index')


class Timed:
    """Wrap a callable, adding the thread CPU time of each call to ``acc[key]``."""

    def __init__(self, fn, acc: dict, key: str) -> None:
        self.fn, self.acc, self.key = fn, acc, key

    def __call__(self, *args, **kwargs):
        t0 = time.thread_time_ns()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.acc[self.key] += time.thread_time_ns() - t0


def measure(scenario: Path, ticks: int, domain: int) -> tuple[dict, dict]:
    """Run the ticks; return per-part costs (ns per tick lists) and counts."""
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from geometry_msgs.msg import Pose2D
    from ipid_controller import controller_node as cn
    from ipid_controller.core.closed_loop import sim_from_params
    from ipid_controller.core.scenario import load_scenario

    listener = subprocess.Popen([sys.executable, '-c', LISTENER], stdout=subprocess.PIPE,
                                text=True, env=dict(os.environ))
    assert listener.stdout.readline().strip() == 'ready'
    rclpy.init(args=['--ros-args', '--params-file', str(scenario)])
    node = cn.IpidControllerNode()
    node.ticker.stop()
    model, noise, _ = sim_from_params(load_scenario(scenario).sim)
    acc = dict.fromkeys(('pose_cb', 'take', 'step', 'core_step') + PUBLISHERS, 0)
    pubs = {'cmd_vel': node.interfaces.cmd.publisher, 'ipid/u': node.pub_u,
            'ipid/measurement': node.pub_meas, 'reference': node.pub_ref,
            'ipid/estimate': node.pub_est, 'ipid/f_hat': node.pub_f,
            'ipid/alpha_index': node.pub_alpha}
    deadline = time.monotonic() + 10.0
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        if time.monotonic() > deadline:
            raise SystemExit('bench_node_tick: the listener did not match every publisher')
        time.sleep(0.05)
    for key, pub in pubs.items():
        pub.publish = Timed(pub.publish, acc, key)
    counts = dict.fromkeys(PUBLISHERS, 0)
    # a node whose step takes its measurements (taking.py): the pose goes to it over DDS,
    # published as the simulator would, a period before the step (not counted: the
    # simulator's cost); the step's take is in the rest of the step. Older nodes: their
    # pose callback is called here (what their executor did), counted as the callback.
    takes = getattr(node, '_meas_sub', None) is not None
    if takes:
        node._take_measurements = Timed(node._take_measurements, acc, 'take')
        from rclpy.qos import qos_profile_sensor_data
        feeder = rclpy.create_node('bench_node_tick_feeder')
        pose_pub = feeder.create_publisher(Pose2D, 'pose', qos_profile_sensor_data)
        while not pose_pub.get_subscription_count():
            if time.monotonic() > deadline:
                raise SystemExit('bench_node_tick: the node did not subscribe to pose')
            time.sleep(0.05)
    period = 10_000_000
    t0_ns = (time.time_ns() // period + 1) * period
    rows = []
    pose = Pose2D()
    for k in range(ticks):
        if k == 0 or node.controller is not getattr(node.controller.step, 'ctl', None):
            step = Timed(type(node.controller).step.__get__(node.controller), acc,
                         'core_step')
            step.ctl = node.controller
            node.controller.step = step
        now_ns = t0_ns + k * period
        t = (now_ns - t0_ns) * 1e-9
        if takes:  # the sample of this step, delivered while the node sleeps
            state = model.advance(t)
            z = noise.sample(state) if noise is not None else state
            pose.x, pose.y, pose.theta = float(z[0]), float(z[1]), float(z[2])
            pose_pub.publish(pose)
        wait = now_ns - time.time_ns()
        if wait > 0:
            time.sleep(wait * 1e-9)
        before = dict(acc)
        c0 = time.thread_time_ns()
        if not takes:
            state = model.advance(t)
            z = noise.sample(state) if noise is not None else state
            pose.x, pose.y, pose.theta = float(z[0]), float(z[1]), float(z[2])
            c0 = time.thread_time_ns()
            node._on_pose(pose, {'source_timestamp': now_ns - 1_000_000,
                                 'received_timestamp': now_ns})
            c1 = time.thread_time_ns()
        else:
            c1 = c0
        node._on_deadline(now_ns, now_ns)
        c2 = time.thread_time_ns()
        cmd = node.interfaces.cmd
        if hasattr(cmd, 'last'):
            model.set_command(*cmd.last)
        else:  # before the node published serialized messages
            twist = cmd._msg.twist if hasattr(cmd._msg, 'twist') else cmd._msg
            model.set_command(twist.linear.x, twist.angular.z)
        row = {key: acc[key] - before[key] for key in acc}
        row['pose_cb'] = c1 - c0
        row['step'] = c2 - c1
        for key in PUBLISHERS:
            if row[key]:
                counts[key] += 1
        rows.append(row)
    if takes:
        feeder.destroy_node()
    node.destroy_node()
    rclpy.try_shutdown()
    listener.terminate()
    got = listener.communicate(timeout=10)[0].split()
    return {'rows': rows[200:], 'counts': counts, 'ticks': ticks,
            'received': int(got[-1]) if got and got[-1].isdigit() else -1}, {}


def table(res: dict) -> str:
    """Markdown table: median and mean us per tick of each part."""
    rows = res['rows']

    def col(key: str) -> list[float]:
        return [r[key] * 1e-3 for r in rows]

    pub_total = [sum(r[k] for k in PUBLISHERS) * 1e-3 for r in rows]
    rest = [(r['step'] - r['core_step'] - r['take'] - sum(r[k] for k in PUBLISHERS)) * 1e-3
            for r in rows]
    total = [(r['step'] + r['pose_cb']) * 1e-3 for r in rows]
    parts = [('pose callback (_on_pose; none when the step takes the pose)', col('pose_cb')),
             ('take of the pose in the step (_take_measurements, with its _on_pose)',
              col('take')), ('Controller.step', col('core_step'))]
    parts += [(f'publish {k} ({res["counts"][k]} of {res["ticks"]} ticks)', col(k))
              for k in PUBLISHERS]
    parts += [('publish, all', pub_total), ('rest of the step (fields, stamps, interfaces)',
                                            rest), ('tick in all (callback + step)', total)]
    lines = ['| part | median (us) | mean (us) |', '|---|---|---|']
    for name, xs in parts:
        lines.append(f'| {name} | {statistics.median(xs):.1f} | {statistics.fmean(xs):.1f} |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the bench; return the exit code."""
    p = argparse.ArgumentParser(prog='bench_node_tick',
                                description=__doc__.strip().splitlines()[0])
    p.add_argument('scenario', nargs='?', default=str(REPO / 'config' / 'paper_tracking.yaml'))
    p.add_argument('--ticks', type=int, default=4000)
    p.add_argument('--repo', default=None, help='checkout to import ipid_controller from')
    p.add_argument('--domain-id', type=int, default=150)
    p.add_argument('--results', default=str(REPO / 'bench' / 'results' / 'node_tick.md'))
    args = p.parse_args(argv)
    repo = Path(args.repo).resolve() if args.repo else REPO
    sys.path.insert(0, str(repo))
    res, _ = measure(Path(args.scenario).resolve(), args.ticks, args.domain_id)
    text = '\n'.join([
        '# Controller node: CPU per tick by part (bench/bench_node_tick.py)',
        '',
        f'{datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}, {platform.node()}, '
        f'{os.cpu_count()} CPUs (shared with other work unless said otherwise), Python '
        f'{platform.python_version()}, ipid_controller of `{repo}`; scenario '
        f'`{Path(args.scenario).name}`, {args.ticks} ticks (the first 200 left out), thread '
        f'CPU time; the listener received {res["received"]} messages.',
        '',
        'Command: `python bench/bench_node_tick.py ' + ' '.join(argv or sys.argv[1:]) + '`',
        '',
        table(res),
        '',
    ])
    Path(args.results).parent.mkdir(parents=True, exist_ok=True)
    Path(args.results).write_text(text, encoding='utf-8')
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
