"""
Batch engine against the streaming loop: speed (simulated s per CPU s) and largest difference.

For each case, runs ``--seeds`` seeds of a 20 s scenario through ``run_closed_loop`` one by
one and through ``run_batch`` at once, in this process, and reports the CPU time of each
(``time.process_time``, so a busy machine inflates both alike), the simulated seconds per CPU
second, their ratio, the largest absolute difference of v, omega and the true pose between the
two over all runs and ticks, and both mean RMSEs. Prints the table and writes it to
bench/results/batch.md.

Also runs ``ipid_offline config/paper_tracking.yaml --seeds N --no-figures`` as a child
process (``--offline N``, the issue's figure) and reports its CPU time, start-up included
(``getrusage`` of the children), and its simulated seconds per CPU second.

Usage: python bench/bench_batch.py [--seeds N] [--many N] [--offline N] [--out bench/results]
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import resource
import subprocess
import sys
import tempfile
import time

import ipid_controller
from ipid_controller.core.batch import BatchRun, run_batch, stream_run
from ipid_controller.core.closed_loop import LoopModel, metrics
from ipid_controller.core.scenario import load_scenario
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# the child runs the same ipid_controller as this process (installed, or the source tree)
PACKAGE_ROOT = str(Path(ipid_controller.__file__).resolve().parents[1])
# (label, scenario file, preset, sim overrides, loop model, controller overrides)
CASES = (
    ('tracking, default (adaptive heading)', 'paper_tracking.yaml', None, {}, LoopModel(), {}),
    ('tracking, default, old fused heading', 'paper_tracking.yaml', None, {}, LoopModel(),
     {'heading.mode': 'fused'}),
    ('tracking, Kanayama', 'paper_tracking.yaml', 'kanayama', {}, LoopModel(), {}),
    ('tracking, paper (algebraic estimators)', 'paper_tracking.yaml', 'paper', {},
     LoopModel(), {}),
    ('stabilisation, default, 10 ms latency', 'paper_stabilization.yaml', None, {},
     LoopModel(cmd_latency_s=0.01), {}),
    ('tracking, jitter 2 ms + 1 % stalls', 'paper_tracking.yaml', None, {},
     LoopModel(jitter_s=0.002, stall_prob=0.01, stall_max_s=0.1), {}),
    ('tracking, 5 ms transport (sample stamps) + 20 ms latency', 'paper_tracking.yaml', None,
     {}, LoopModel(transport_s=0.005, cmd_latency_s=0.02), {}),
    ('tracking, robot does 70 % of omega', 'paper_tracking.yaml', None,
     {'fault.omega_scale': 0.7}, LoopModel(), {}),
    ('tracking, actuator lag 50 ms', 'paper_tracking.yaml', None, {'fault.lag_s': 0.05},
     LoopModel(), {}),
)


def main(argv=None) -> int:
    """Run every case both ways, print and write the table."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--seeds', type=int, default=40)
    p.add_argument('--many', type=int, default=200,
                   help='also time the default case with this many runs in one call (0: no)')
    p.add_argument('--offline', type=int, default=40,
                   help='also time ipid_offline --seeds N --no-figures as a process (0: no)')
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results'))
    args = p.parse_args(argv)
    lines = ['| case | runs | streaming (sim s / CPU s) | batch (sim s / CPU s) | speed-up | '
             'max abs diff v, omega, pose | mean RMSE streaming (m) | mean RMSE batch (m) |',
             '|---|---|---|---|---|---|---|---|']
    for label, fname, preset, sim_over, loop, ctrl_over in CASES:
        sc = load_scenario(ROOT / 'config' / fname)
        ctrl = {**sc.controller, 'delay.command_s': loop.cmd_latency_s, **ctrl_over}
        runs = [BatchRun(ctrl, {**sc.sim, **sim_over}, seed, loop, preset)
                for seed in range(1, args.seeds + 1)]
        simulated = args.seeds * sc.duration_s
        t0 = time.process_time()
        stream = [stream_run(r, sc.duration_s) for r in runs]
        t_stream = time.process_time() - t0
        t0 = time.process_time()
        got = run_batch(runs, sc.duration_s)
        t_batch = time.process_time() - t0
        diff = max(float(np.max(np.abs(np.asarray(s[k]) - np.asarray(g[k]))))
                   for s, g in zip(stream, got) for k in ('v', 'omega', 'truth'))
        rm_s = np.mean([metrics(s, sc.steady_from_s)['rmse_m'] for s in stream])
        rm_b = np.mean([metrics(g, sc.steady_from_s)['rmse_m'] for g in got])
        lines.append(f'| {label} | {args.seeds} | {simulated / t_stream:.0f} | '
                     f'{simulated / t_batch:.0f} | {t_stream / t_batch:.1f} | {diff:.2g} | '
                     f'{rm_s:.6f} | {rm_b:.6f} |')
        print(lines[-1], file=sys.stderr)
    many = ''
    if args.many:
        sc = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
        runs = [BatchRun(dict(sc.controller), dict(sc.sim), seed)
                for seed in range(1, args.many + 1)]
        t0 = time.process_time()
        run_batch(runs, sc.duration_s)
        t_many = time.process_time() - t0
        many = (f'\n{args.many} runs of the default tracking case in one call: '
                f'{args.many * sc.duration_s / t_many:.0f} simulated s per CPU s '
                f'({t_many:.1f} CPU s).\n')
        print(many, file=sys.stderr)
    if args.offline:
        line = offline_process(args.offline)
        print(line, file=sys.stderr)
        many += line
    text = (f'Batch engine against the streaming loop, {args.seeds} seeds of 20 s per case, '
            'CPU time of this process (`python bench/bench_batch.py --seeds '
            f'{args.seeds}`).\n\n' + '\n'.join(lines) + '\n' + many)
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'batch.md').write_text(text)
    return 0


def offline_process(seeds: int) -> str:
    """Run ``ipid_offline`` on the tracking scenario as a child; its CPU time and rate."""
    with tempfile.TemporaryDirectory() as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run([sys.executable, '-m', 'ipid_controller.offline',
                        str(ROOT / 'config' / 'paper_tracking.yaml'), '--seeds', str(seeds),
                        '--no-figures', '--out', tmp, '--force'], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       env={**os.environ, 'PYTHONPATH': PACKAGE_ROOT})
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        summary = json.loads((Path(tmp) / 'metrics.json').read_text())
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    simulated = seeds * summary['duration_s']
    return (f'\n`ipid_offline config/paper_tracking.yaml --seeds {seeds} --no-figures` as a '
            f'process: {cpu:.2f} CPU s including start-up, {simulated / cpu:.0f} simulated s '
            f'per CPU s, mean RMSE {summary["mean_rmse_m"]:.6f} m.\n')


if __name__ == '__main__':
    sys.exit(main())
