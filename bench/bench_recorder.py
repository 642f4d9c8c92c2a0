"""
Benchmark: highest Twist rate ``ipid_bag record`` sustains with zero loss, per compression.

For each target rate and chunk compression (``--compression none``, ``zstd``, ``lz4``, run
one after the other at each rate so machine load hits them alike) a fresh recorder
subprocess records ``/cmd_vel`` while this process publishes Twist for ``--seconds``
(reliable, keep_last ``--depths``: 10 like the project's nodes, and a deep history that takes
DDS burst losses out of the picture), then the recorder is stopped with SIGINT and the bag's
count is compared with what was published. The recorder's CPU-seconds (user + system, from
/proc) over the publishing time plus 1 s are the load-independent figure: the summary gives
CPU-seconds per 10k messages of each compression and its ratio to ``none``.
Prints a Markdown table and writes it to ``bench/results/recorder.md``.

Run: ``python bench/bench_recorder.py [--rates 1000 2000 5000] [--seconds 3]
[--compressions none zstd lz4]``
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

os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(100, 200)))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # this tree's ipid_controller, as the recorder subprocess uses

from ipid_controller.bag.reader import BagReader  # noqa: E402
from ipid_controller.bag.recorder import start_recorder_process  # noqa: E402
from ipid_controller.bag.recorder import stop_recorder_process  # noqa: E402
import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, from /proc (0.0 where unavailable)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run_one(node: Node, rate_hz: int, depth: int, seconds: float, workdir: Path,
            compression: str = 'none') -> dict:
    """Record one rate; return published/recorded counts and timings."""
    from geometry_msgs.msg import Twist

    bag = workdir / f'bench_{rate_hz}_{depth}_{compression}'
    topic = f'/bench_cmd_vel_{rate_hz}_{depth}_{compression}'
    pub = node.create_publisher(Twist, topic, depth)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    recorder = start_recorder_process(bag, [topic], env=env,
                                      extra_args=['--compression', compression])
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
    return {'rate': rate_hz, 'depth': depth, 'compression': compression,
            'achieved': sent / elapsed, 'published': sent, 'recorded': recorded,
            'lost': sent - recorded, 'cpu': cpu / (elapsed + 1.0), 'cpu_s': cpu,
            'size': (bag / f'{bag.name}_0.mcap').stat().st_size, 'code': code}


def writer_cost(compression: str, workdir: Path, count: int = 100_000,
                flush_every: int = 2500, repeats: int = 3) -> dict:
    """
    CPU time of the recorder's write path alone (no DDS), per message.

    Writes ``count`` serialized Twists with :class:`BagWriter` (a chunk ended every
    ``flush_every`` messages, as the 0.25 s flush timer does at 10k msg/s) and closes the
    bag; the least ``time.process_time`` of ``repeats`` runs.
    """
    from ipid_controller.bag import typesupport
    from ipid_controller.bag.writer import BagWriter

    data = [typesupport.serialize(typesupport.from_dict(
        {'linear': {'x': float(i)}, 'angular': {'z': 0.5 * i}}, 'geometry_msgs/msg/Twist'),
        'geometry_msgs/msg/Twist') for i in range(1000)]
    best = float('inf')
    size = 0
    for k in range(repeats):
        bag = workdir / f'writer_{compression}_{k}'
        cpu0 = time.process_time()
        with BagWriter(bag, compression=compression) as writer:
            writer.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
            for i in range(count):
                writer.write('/cmd_vel', 10**18 + i * 100_000, data[i % 1000])
                if (i + 1) % flush_every == 0:
                    writer.flush()
        best = min(best, time.process_time() - cpu0)
        size = (bag / f'{bag.name}_0.mcap').stat().st_size
    return {'compression': compression, 'us_per_msg': 1e6 * best / count, 'size': size,
            'count': count}


def writer_table(costs: list[dict]) -> str:
    """Format the write-path costs as Markdown."""
    base = next((c for c in costs if c['compression'] == 'none'), costs[0])
    lines = ['## Write path alone (BagWriter, no DDS)', '',
             f'{base["count"]} serialized Twists, a chunk every 2500 (the 0.25 s flush at '
             '10k msg/s), least process CPU time of 3 runs.', '',
             '| compression | CPU us per message | vs none | bag size | vs none |',
             '|:---|---:|---:|---:|---:|']
    for c in costs:
        lines.append(f'| {c["compression"]} | {c["us_per_msg"]:.2f} | '
                     f'{c["us_per_msg"] / base["us_per_msg"]:.2f} | '
                     f'{c["size"] / 1024:.0f} KiB | {c["size"] / base["size"]:.2f} |')
    lines.append('')
    return '\n'.join(lines)


def table(rows: list[dict], seconds: float) -> str:
    """Format the results as Markdown."""
    lines = [
        f'# ipid_bag record throughput (Twist on one topic, {seconds:g} s per rate)',
        '',
        'Publisher: rclpy, reliable, keep_last DEPTH, same machine (Fast DDS, localhost), '
        'publishing in 1 ms batches.',
        'Recorder: `ipid_bag record --compression C` subprocess, raw subscription, keep_last '
        '1000, chunk flush every 0.25 s, executor: '
        f'{os.environ.get("IPID_BAG_EXECUTOR", "events")}'
        ' (IPID_BAG_EXECUTOR=single for the Python SingleThreadedExecutor).',
        '2-core machine shared with other jobs: rows near the limit vary run to run; the '
        'CPU-seconds are the figure to compare.',
        '',
        '| publisher depth | target msg/s | compression | achieved msg/s | published | '
        'recorded | lost | recorder CPU-s | recorder CPU | bag size | exit |',
        '|---:|---:|:---|---:|---:|---:|---:|---:|---:|---:|---:|',
    ]
    for r in rows:
        lines.append(f'| {r["depth"]} | {r["rate"]} | {r["compression"]} | '
                     f'{r["achieved"]:.0f} | {r["published"]} | {r["recorded"]} | '
                     f'{r["lost"]} | {r["cpu_s"]:.2f} | {100 * r["cpu"]:.0f} % | '
                     f'{r["size"] / 1024:.0f} KiB | {r["code"]} |')
    lines.append('')
    compressions = list(dict.fromkeys(r['compression'] for r in rows))
    for depth in sorted({r['depth'] for r in rows}):
        for compression in compressions:
            lossless = [r['rate'] for r in rows if r['depth'] == depth and r['lost'] == 0
                        and r['code'] == 0 and r['compression'] == compression]
            best = max(lossless) if lossless else 0
            lines.append(f'Highest rate recorded with zero loss, publisher depth {depth}, '
                         f'compression {compression}: {best} msg/s.  ')
    lines.append('')
    # CPU per message over the (depth, rate) cells every compression recorded without loss.
    cells = {(r['depth'], r['rate']) for r in rows}
    clean = [c for c in sorted(cells) if all(
        r['lost'] == 0 and r['code'] == 0 for r in rows if (r['depth'], r['rate']) == c)]
    if clean:
        per = {}
        for compression in compressions:
            chosen = [r for r in rows if r['compression'] == compression
                      and (r['depth'], r['rate']) in clean]
            per[compression] = (sum(r['cpu_s'] for r in chosen),
                                sum(r['recorded'] for r in chosen),
                                sum(r['size'] for r in chosen))
        base_cpu, base_n, base_size = per.get('none', next(iter(per.values())))
        lines += ['Over the cells every compression recorded without loss '
                  f'({len(clean)} of {len(cells)}):', '',
                  '| compression | recorder CPU-s per 10k msgs | CPU vs none | bag size vs none |',
                  '|:---|---:|---:|---:|']
        for compression, (cpu_s, count, size) in per.items():
            per10k = 1e4 * cpu_s / count if count else float('nan')
            base = 1e4 * base_cpu / base_n if base_n else float('nan')
            lines.append(f'| {compression} | {per10k:.3f} | {per10k / base:.2f} | '
                         f'{size / base_size:.2f} |')
        lines.append('')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write ``bench/results/recorder.md``."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--rates', type=int, nargs='+', default=[1000, 2000, 5000, 10000, 20000])
    parser.add_argument('--depths', type=int, nargs='+', default=[10, 1000])
    parser.add_argument('--seconds', type=float, default=3.0)
    parser.add_argument('--compressions', nargs='+', default=['none', 'zstd', 'lz4'],
                        choices=['none', 'zstd', 'lz4'])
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
                    for compression in args.compressions:
                        rows.append(run_one(node, rate, depth, args.seconds, Path(workdir),
                                            compression))
                        print(f'depth {depth}, {rate} msg/s, {compression}: lost '
                              f'{rows[-1]["lost"]}, CPU {rows[-1]["cpu_s"]:.2f} s',
                              file=sys.stderr, flush=True)
            costs = [writer_cost(c, Path(workdir)) for c in args.compressions]
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    text = table(rows, args.seconds) + '\n' + writer_table(costs)
    print(text)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text + '\n', encoding='utf-8')
    return 0


if __name__ == '__main__':
    sys.exit(main())
