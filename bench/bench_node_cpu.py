"""
CPU share of each node alone at 100 Hz, interleaved against another checkout.

Usage::

    python bench/bench_node_cpu.py [--against DIR] [--rounds 4] [--seconds 15]
        [--nodes controller sim] [--listener-qos reliable|best_effort] [--results FILE]

Each node runs as its own process (``python -m`` of its module, the package imported from the
checkout measured), with default parameters, on a ROS_DOMAIN_ID of its own beside two helper
processes: a feeder that publishes its input at 100 Hz (``pose`` Pose2D for the controller,
``cmd_vel`` Twist for the simulator, best effort, as the other node does) and a listener
subscribed to every topic it publishes (as ``ipid_run``'s recorder is, so each of its DDS
writes is matched and delivered). After a 4 s warm-up, the node's CPU-seconds per wall-second
(utime + stime of ``/proc/<pid>/stat``) over ``--seconds``. With ``--against DIR`` each round
runs that checkout, then this one, in the same minute, so a busy or slow machine inflates
both alike: the median of the per-round ratios is the figure to compare. Each measurement of
this checkout also splits the node's CPU by thread (``/proc/<pid>/task``: the step thread,
the main thread that spins the executor, Fast DDS's ``dds.ev`` event thread and ``dds.shm``
receive thread); ``--listener-qos best_effort`` makes the listener's readers best effort (a
reliable writer then keeps no reader state to acknowledge). The table goes to stdout and to
``bench/results/node_cpu.md``.
"""
from __future__ import annotations

import argparse
from datetime import datetime, timezone
import os
from pathlib import Path
import platform
import random
import signal
import statistics
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parents[1]

FEEDER = r"""
import sys, time, rclpy
from geometry_msgs.msg import Pose2D, Twist
from rclpy.qos import qos_profile_sensor_data
rclpy.init()
node = rclpy.create_node('bench_node_cpu_feeder')
if sys.argv[1] == 'controller':
    pub, msg = node.create_publisher(Pose2D, 'pose', qos_profile_sensor_data), Pose2D()
else:
    pub, msg = node.create_publisher(Twist, 'cmd_vel', qos_profile_sensor_data), Twist()
t, k = time.monotonic(), 0
while True:
    k += 1
    if sys.argv[1] == 'controller':
        msg.x = 0.001 * k
    else:
        msg.linear.x, msg.angular.z = 0.2, 0.1
    pub.publish(msg)
    t += 0.01
    time.sleep(max(0.0, t - time.monotonic()))
"""

LISTENER = r"""
import sys, rclpy
from rclpy.qos import qos_profile_sensor_data
from geometry_msgs.msg import PointStamped, Pose2D, Twist, Vector3Stamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Int32
from rclpy.executors import SingleThreadedExecutor
rclpy.init()
node = rclpy.create_node('bench_node_cpu_listener')
if sys.argv[1] == 'controller':
    topics = (('cmd_vel', Twist), ('ipid/u', Vector3Stamped), ('ipid/measurement', PointStamped),
              ('reference', PointStamped), ('ipid/estimate', Odometry),
              ('ipid/f_hat', Vector3Stamped), ('ipid/alpha_index', Int32))
else:
    topics = (('pose', Pose2D), ('odom', Odometry), ('ground_truth', Odometry))
for name, typ in topics:
    node.create_subscription(typ, name, lambda _m: None,
                             qos_profile_sensor_data if sys.argv[2] == 'best_effort' else 10,
                             raw=True)
ex = SingleThreadedExecutor()
ex.add_node(node)
while rclpy.ok():
    ex.spin_once(timeout_sec=0.2)
"""

MODULES = {'controller': 'ipid_controller.controller_node', 'sim': 'sim_unicycle.sim_node'}


def cpu_s(pid: int | str) -> float:
    """Return utime + stime (s) of a process (or of ``pid/task/tid``, a thread)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def threads_cpu(pid: int) -> dict[str, float]:
    """Return utime + stime (s) of each thread of a process, by ``tid name``."""
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/comm') as f:
                name = f.read().strip()
            if name.startswith('python'):  # (Python does not name its threads for the OS)
                name = 'main (executor)' if tid == str(pid) else 'other Python threads (step)'
            out[f'{tid} {name}'] = cpu_s(f'{pid}/task/{tid}')
        except OSError:  # (a thread that ended)
            pass
    return out


def measure(repo: Path, node: str, seconds: float, listener_qos: str
            ) -> tuple[float, dict[str, float]]:
    """Run ``node`` from ``repo`` with its feeder and listener; return its CPU share, by thread."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.SystemRandom().randint(20, 59)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONPATH=str(repo))
    quiet = {'stdout': subprocess.DEVNULL, 'stderr': subprocess.DEVNULL, 'env': env}
    helpers = [subprocess.Popen([sys.executable, '-c', code, node, listener_qos], **quiet)
               for code in (LISTENER, FEEDER)]
    proc = subprocess.Popen([sys.executable, '-m', MODULES[node]], **quiet)
    try:
        time.sleep(4.0)
        if proc.poll() is not None:
            raise SystemExit(f'bench_node_cpu: {node} of {repo} ended (status {proc.returncode})')
        c0, t0, w0 = cpu_s(proc.pid), threads_cpu(proc.pid), time.monotonic()
        time.sleep(seconds)
        c1, t1, w1 = cpu_s(proc.pid), threads_cpu(proc.pid), time.monotonic()
        by_thread = {k: (v - t0.get(k, 0.0)) / (w1 - w0) for k, v in t1.items()}
        return (c1 - c0) / (w1 - w0), by_thread
    finally:
        proc.send_signal(signal.SIGINT)
        for p in helpers:
            p.terminate()
        for p in [proc] + helpers:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def _role(key: str) -> str:
    """Name a thread ``tid name`` by its role (``threads_cpu`` marks the main thread)."""
    _tid, name = key.split(' ', 1)
    if name.startswith('dds.'):
        return '.'.join(name.split('.')[:2])  # dds.ev, dds.shm, ... (without the port)
    return name


def main(argv: list[str] | None = None) -> int:
    """Run the bench; return the exit code."""
    p = argparse.ArgumentParser(prog='bench_node_cpu',
                                description=__doc__.strip().splitlines()[0])
    p.add_argument('--against', default=None, help='another checkout, run first in each round')
    p.add_argument('--rounds', type=int, default=4)
    p.add_argument('--seconds', type=float, default=15.0)
    p.add_argument('--nodes', nargs='+', default=['controller', 'sim'], choices=sorted(MODULES))
    p.add_argument('--listener-qos', default='reliable', choices=('reliable', 'best_effort'))
    p.add_argument('--results', default=str(REPO / 'bench' / 'results' / 'node_cpu.md'))
    args = p.parse_args(argv)
    if args.rounds < 1 or args.seconds <= 0:
        p.error('--rounds must be >= 1 and --seconds > 0')
    against = Path(args.against).resolve() if args.against else None
    if against is not None and not (against / 'ipid_controller').is_dir():
        p.error(f'--against {args.against}: not a checkout of ipid_controller')
    lines = ['| node | round | ' + (f'`{against.name}` | ' if against else '') + 'this | '
             + ('ratio |' if against else ''),
             '|---|---|' + ('---|' if against else '') + '---|' + ('---|' if against else '')]
    summary, thread_lines = [], []
    for node in args.nodes:
        new, ratios, threads = [], [], {}
        for r in range(1, args.rounds + 1):
            old = measure(against, node, args.seconds, args.listener_qos)[0] if against else None
            share, by_thread = measure(REPO, node, args.seconds, args.listener_qos)
            new.append(share)
            roles: dict[str, float] = {}
            for key, v in by_thread.items():  # (the thread ids differ between runs)
                roles[_role(key)] = roles.get(_role(key), 0.0) + v
            for role, v in roles.items():
                threads.setdefault(role, []).append(v)
            cells = [node, str(r)] + ([f'{old:.4f}'] if against else []) + [f'{new[-1]:.4f}']
            if against:
                ratios.append(new[-1] / old)
                cells.append(f'{ratios[-1]:.3f}')
            lines.append('| ' + ' | '.join(cells) + ' |')
            print(lines[-1], flush=True)
        for role, vs in sorted(threads.items(), key=lambda kv: -statistics.median(kv[1])):
            if statistics.median(vs) >= 0.0005:
                thread_lines.append(f'| {node} | {role} | {statistics.median(vs):.4f} | '
                                    f'{min(vs):.4f}-{max(vs):.4f} |')
        summary.append(f'- {node}: {min(new):.4f}-{max(new):.4f} of a core (median '
                       f'{statistics.median(new):.4f})'
                       + (f'; this / `{against.name}` median {statistics.median(ratios):.3f} '
                          f'({min(ratios):.3f}-{max(ratios):.3f})' if against else ''))
    text = '\n'.join([
        '# Each node alone at 100 Hz: CPU share (bench/bench_node_cpu.py)', '',
        f'{datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}, {platform.node()}, '
        f'{os.cpu_count()} CPUs (shared with other work unless said otherwise), Python '
        f'{platform.python_version()}; default parameters, a 100 Hz feeder and a listener of '
        f'every output beside each node; {args.seconds:g} s per measurement after 4 s.', '',
        'Command: `python bench/bench_node_cpu.py' + (f' --against {args.against}' if against
                                                      else '')
        + f' --rounds {args.rounds} --seconds {args.seconds:g}'
        + ('' if args.listener_qos == 'reliable' else ' --listener-qos best_effort') + '`', '',
        *lines, '', *summary, '', 'By thread, this checkout (median, range over the rounds; '
        'threads of one kind summed: rclpy starts idle Python threads beside the step thread; '
        'under 0.0005 of a core left out):', '',
        '| node | thread | median | range |', '|---|---|---|---|', *thread_lines, ''])
    print('\n'.join(summary))
    Path(args.results).write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
