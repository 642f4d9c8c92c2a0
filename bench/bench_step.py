"""
Per-step cost of the controller, per preset, against a fixed pure-Python reference workload.

Steps each controller through the paper tracking scenario in the offline loop (``--seeds``
runs of 20 s), timing only ``Controller.step`` with ``time.process_time_ns`` (CPU time of this
process, so other processes on a shared machine count less than in wall-clock time). In the
same run it times ``reference_workload()``, a fixed piece of pure-Python arithmetic, before
and after every run (presets in turn, seed by seed), and gives each preset's median as a
multiple of the median of the reference calls next to its runs: that ratio compares machines
(and loaded and idle runs) where microseconds do not. It also times the offline closed loop
itself (simulated seconds per CPU second, default preset).

Prints a table and writes ``bench/results/step.md`` and ``step.json``; with ``--baseline``
``step_baseline.md`` / ``.json`` instead. If a baseline file exists, the table also gives each
preset's ratio as a fraction of the baseline's.

Usage: python bench/bench_step.py [--seeds N] [--baseline] [--note TEXT]
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import platform
import sys
import time

from ipid_controller.core import closed_loop
from ipid_controller.core.controller import Controller
from ipid_controller.core.scenario import load_scenario
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / 'bench' / 'results'
PRESETS = ('default', 'paper', 'feedback_linearization', 'kanayama')
WARMUP = 100


def reference_workload() -> float:
    """Do fixed pure-Python work (float arithmetic, calls, a list, a dict): never change it."""
    acc = 0.0
    x = 0.3
    vals = []
    table = {}
    for i in range(100):
        x = math.sin(x) * 0.9 + 0.1 * (i % 7)
        vals.append(x * x)
        table[i % 13] = x
        acc += abs(x - 0.5) ** 0.5
    return acc + sum(vals) + sum(table.values())


def time_reference(n: int) -> list[float]:
    """CPU microseconds of ``n`` calls of the reference workload, one per call."""
    out = []
    for _ in range(n):
        t0 = time.process_time_ns()
        reference_workload()
        out.append((time.process_time_ns() - t0) / 1000.0)
    return out


def time_steps(sc, preset: str, seed: int, loop=closed_loop, ctrl=Controller) -> list[float]:
    """
    CPU microseconds of every ``Controller.step`` of one run after the warm-up.

    ``loop`` and ``ctrl``: the closed-loop module and Controller class of the version timed
    (another version's, imported from git by ``bench_step_ab.py``).
    """
    orig = ctrl.step
    times: list[float] = []

    def timed(self, t, m=None):
        t0 = time.process_time_ns()
        out = orig(self, t, m)
        times.append(time.process_time_ns() - t0)
        return out

    ctrl.step = timed
    try:
        loop.run_closed_loop(sc.controller, sc.sim, sc.duration_s, seed,
                             preset=None if preset == 'default' else preset)
    finally:
        ctrl.step = orig
    return [t / 1000.0 for t in times[WARMUP:]]


def loop_speed(sc, seeds: int) -> float:
    """Return the simulated seconds per CPU second of the offline loop (default preset)."""
    t0 = time.process_time()
    for seed in range(1, seeds + 1):
        closed_loop.run_closed_loop(sc.controller, sc.sim, sc.duration_s, seed)
    return seeds * sc.duration_s / (time.process_time() - t0)


def machine() -> str:
    """CPU model, core count and Python version."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return f'{model}, {os.cpu_count()} cores, Python {platform.python_version()}'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--seeds', type=int, default=3, help='20 s runs per preset (default 3)')
    ap.add_argument('--baseline', action='store_true',
                    help='write step_baseline.md/.json (the code before a change)')
    ap.add_argument('--note', default='', help='a sentence added to the table text')
    args = ap.parse_args(argv)
    if args.seeds < 1:
        print(f'--seeds must be >= 1, got {args.seeds}', file=sys.stderr)
        return 2
    sc = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
    time_reference(200)  # warm-up
    # round robin over seeds, the reference timed just before and after each run: a burst of
    # load on the shared machine then falls on a preset and on its reference alike
    rows: dict[str, list[float]] = {p: [] for p in PRESETS}
    near: dict[str, list[float]] = {p: [] for p in PRESETS}
    for seed in range(1, args.seeds + 1):
        for preset in PRESETS:
            near[preset].extend(time_reference(250))
            rows[preset].extend(time_steps(sc, preset, seed))
            near[preset].extend(time_reference(250))
    speed = loop_speed(sc, 2)
    ref = [x for p in PRESETS for x in near[p]]
    ref_med = float(np.median(ref))
    base = None
    base_path = RESULTS / 'step_baseline.json'
    if not args.baseline and base_path.exists():
        base = json.loads(base_path.read_text())
    result = {'reference_median_us': ref_med, 'reference_calls': len(ref),
              'machine': machine(), 'load_average_1min_at_end': os.getloadavg()[0],
              'offline_sim_s_per_cpu_s': speed, 'presets': {}}
    head = '| controller | median (us) | p99 (us) | median / reference | steps |'
    sep = '|---|---|---|---|---|'
    if base:
        head += ' / baseline |'
        sep += '---|'
    lines = [head, sep]
    for preset, us in rows.items():
        a = np.asarray(us)
        med = float(np.median(a))
        r = {'median_us': med, 'p99_us': float(np.percentile(a, 99)), 'steps': len(a),
             'reference_median_us': float(np.median(near[preset])),
             'ratio_to_reference': med / float(np.median(near[preset]))}
        result['presets'][preset] = r
        line = (f'| {preset} | {med:.1f} | {r["p99_us"]:.1f} | {r["ratio_to_reference"]:.2f} |'
                f' {len(a)} |')
        if base:
            b = base['presets'][preset]['ratio_to_reference']
            r['fraction_of_baseline'] = r['ratio_to_reference'] / b
            line += f' {r["fraction_of_baseline"]:.3f} |'
        lines.append(line)
    text = (f'Controller.step CPU time per call (`python bench/bench_step.py --seeds '
            f'{args.seeds}`): {args.seeds} x 20 s of the paper tracking scenario per preset, '
            f'the first {WARMUP} steps of each run dropped, `time.process_time_ns`. Reference '
            f'workload (fixed pure Python, `reference_workload()`) median {ref_med:.1f} us over '
            f'{len(ref)} calls in the same run, timed before and after each run (presets in '
            f'turn, seed by seed); "median / reference" is the step median over the median of '
            f'the reference calls next to the runs of that preset, the figure to compare across '
            f'machines'
            + ('; "/ baseline" is that ratio over that of the baseline (bench/results/'
               'step_baseline.md, the step before issue 9)' if base else '')
            + f'. Offline closed loop (default preset): {speed:.1f} simulated s per CPU s. '
            f'Machine: {result["machine"]}, shared with other processes (1-min load average '
            f'{result["load_average_1min_at_end"]:.2f} at the end of the run).'
            + (f' {args.note}' if args.note else '') + '\n\n'
            + '\n'.join(lines) + '\n')
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = 'step_baseline' if args.baseline else 'step'
    (RESULTS / f'{stem}.md').write_text(text)
    (RESULTS / f'{stem}.json').write_text(json.dumps(result, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
