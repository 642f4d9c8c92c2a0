"""
Benchmark: highest Twist rate ``ipid_bag record`` sustains with zero loss.

For each target rate a fresh recorder subprocess records ``/cmd_vel`` while this process
publishes Twist for ``--seconds`` (reliable, keep_last ``--depths``: 10 like the project's
nodes, and a deep history that takes DDS burst losses out of the picture), then the
recorder is stopped with SIGINT and the bag's count is compared with what was published.
Prints a Markdown table and writes it to ``bench/results/recorder.md``.

Run: ``python bench/bench_recorder.py [--rates 1000 2000 5000] [--seconds 3]``
(``IPID_BAG_EXECUTOR=single`` benchmarks the recorder on rclpy's Python executor).
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import random
import sys
import tempfile
import time

os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(100, 200))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from ipid_controller.bag.reader import BagReader  # noqa: E402
from ipid_controller.bag.recorder import start_recorder_process  # noqa: E402
from ipid_controller.bag.recorder import stop_recorder_process  # noqa: E402
import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, from /proc (0.0 where unavailable)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run_one(node: Node, rate_hz: int, depth: int, seconds: float, workdir: Path) -> dict:
    """Record one rate; return published/recorded counts and timings."""
    from geometry_msgs.msg import Twist

    bag = workdir / f'bench_{rate_hz}_{depth}'
    topic = f'/bench_cmd_vel_{rate_hz}_{depth}'
    pub = node.create_publisher(Twist, topic, depth)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    recorder = start_recorder_process(bag, [topic], env=env)
    try:
        deadline = time.monotonic() + 20.0
        while pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise RuntimeError('recorder did not subscribe within 20 s')
            time.sleep(0.01)
        total = int(rate_hz * seconds)
        msg = Twist()
        cpu0 = cpu_seconds(recorder.pid)
        start = time.monotonic()
        tick = 0.001
        sent = 0
        while sent < total:
            due = min(total, int((time.monotonic() - start) * rate_hz) + 1)
            while sent < due:
                msg.linear.x = float(sent)
                pub.publish(msg)
                sent += 1
            time.sleep(tick)
        elapsed = time.monotonic() - start
        time.sleep(1.0)
        cpu = cpu_seconds(recorder.pid) - cpu0
    finally:
        code = stop_recorder_process(recorder)
    node.destroy_publisher(pub)
    with BagReader(bag) as reader:
        recorded = reader.topics[topic].message_count if topic in reader.topics else 0
    return {'rate': rate_hz, 'depth': depth, 'achieved': sent / elapsed, 'published': sent,
            'recorded': recorded, 'lost': sent - recorded, 'cpu': cpu / (elapsed + 1.0),
            'size': (bag / f'{bag.name}_0.mcap').stat().st_size, 'code': code}


def table(rows: list[dict], seconds: float) -> str:
    """Format the results as Markdown."""
    lines = [
        f'# ipid_bag record throughput (Twist on one topic, {seconds:g} s per rate)',
        '',
        'Publisher: rclpy, reliable, keep_last DEPTH, same machine (Fast DDS, localhost), '
        'publishing in 1 ms batches.',
        'Recorder: `ipid_bag record` subprocess, raw subscription, keep_last 1000, '
        f'chunk flush every 0.25 s, executor: {os.environ.get("IPID_BAG_EXECUTOR", "events")}'
        ' (IPID_BAG_EXECUTOR=single for the Python SingleThreadedExecutor).',
        '2-core machine shared with other jobs: rows near the limit vary run to run.',
        '',
        '| publisher depth | target msg/s | achieved msg/s | published | recorded | lost | '
        'recorder CPU | bag size | exit |',
        '|---:|---:|---:|---:|---:|---:|---:|---:|---:|',
    ]
    for r in rows:
        lines.append(f'| {r["depth"]} | {r["rate"]} | {r["achieved"]:.0f} | {r["published"]} | '
                     f'{r["recorded"]} | {r["lost"]} | {100 * r["cpu"]:.0f} % | '
                     f'{r["size"] / 1024:.0f} KiB | {r["code"]} |')
    lines.append('')
    for depth in sorted({r['depth'] for r in rows}):
        lossless = [r['rate'] for r in rows
                    if r['depth'] == depth and r['lost'] == 0 and r['code'] == 0]
        best = max(lossless) if lossless else 0
        lines.append(f'Highest rate recorded with zero loss, publisher depth {depth}: '
                     f'{best} msg/s.  ')
    lines.append('')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write ``bench/results/recorder.md``."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--rates', type=int, nargs='+', default=[1000, 2000, 5000, 10000, 20000])
    parser.add_argument('--depths', type=int, nargs='+', default=[10, 1000])
    parser.add_argument('--seconds', type=float, default=3.0)
    parser.add_argument('--output', type=Path, default=REPO / 'bench' / 'results' /
                        'recorder.md')
    args = parser.parse_args(argv)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = Node('bench_recorder_publisher', context=context)
    rows = []
    try:
        with tempfile.TemporaryDirectory() as workdir:
            for depth in args.depths:
                for rate in args.rates:
                    rows.append(run_one(node, rate, depth, args.seconds, Path(workdir)))
                    print(f'depth {depth}, {rate} msg/s: lost {rows[-1]["lost"]}',
                          file=sys.stderr, flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    text = table(rows, args.seconds)
    print(text)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text + '\n', encoding='utf-8')
    return 0


if __name__ == '__main__':
    sys.exit(main())
