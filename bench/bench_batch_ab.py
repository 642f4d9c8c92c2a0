"""
Batch engine of this tree against an earlier commit, interleaved in one process (A/B).

This VM's speed drifts by 20-35 % within minutes, more than a round of work on the engine
gives, so two ``bench_batch.py`` runs minutes apart say little about a change. This bench
runs both versions of ``run_batch`` in the same process, alternating call by call (the order
flipped every other pair), so that a slow phase falls on both alike. The other version's
``ipid_controller/core`` is taken from git into a temporary directory and imported as a
package of its own (as ``bench_step_ab.py`` does). Each call is the issue's case: ``--seeds``
seeds (40) of the paper tracking scenario, default controller, 20 s, ``time.process_time``
around ``run_batch``; one call of each version first, untimed (warm-up). Reported per version:
the median and the minimum CPU s of a call and the simulated s per CPU s at the median; and
the paired ratio, this tree's CPU over the other's in each pair, median and quartiles. Both
versions' results are compared array by array (``np.array_equal``, NaN equal): the table says
whether they are bit-identical.

Prints a table and writes ``bench/results/batch_ab.md`` (``--out``: another stem).

Usage: python bench/bench_batch_ab.py --against REV [--pairs N] [--seeds N] [--out STEM]
"""
from __future__ import annotations

import argparse
import importlib
import os
from pathlib import Path
import statistics
import sys
import time

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_step import machine, RESULTS  # noqa: E402
from bench.bench_step_ab import other_version  # noqa: E402
import numpy as np  # noqa: E402

DURATION_S = 20.0


def make_runs(batch, closed_loop, scenario, seeds: int) -> list:
    """Build the ``seeds`` runs of the default tracking case as ``ipid_offline`` does."""
    sc = scenario.load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
    setup = sc.controller_setup(None, {})
    loop = closed_loop.LoopModel.from_dict(dict(sc.loop))
    on_arrival = setup.stamps_on_arrival(bool(sc.sim.get('publish_clock', False)))
    return [batch.BatchRun(setup.flat, sc.sim, 1 + k, loop, stamp_on_arrival=on_arrival)
            for k in range(seeds)]


def same_results(a: list[dict], b: list[dict]) -> bool:
    """Every array of every run equal (NaN equal), the same keys."""
    for ra, rb in zip(a, b):
        if set(ra) != set(rb):
            return False
        for key, va in ra.items():
            va, vb = np.asarray(va), np.asarray(rb[key])
            nan = va.dtype.kind == 'f'
            if va.shape != vb.shape or not np.array_equal(va, vb, equal_nan=nan):
                return False
    return len(a) == len(b)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--against', required=True, help='the other version: a commit or branch')
    ap.add_argument('--pairs', type=int, default=8, help='interleaved pairs (default 8)')
    ap.add_argument('--seeds', type=int, default=40, help='runs per call (default 40)')
    ap.add_argument('--out', default='batch_ab', help='stem of the result file in bench/results')
    args = ap.parse_args(argv)
    if args.pairs < 1 or args.seeds < 1:
        print(f'--pairs and --seeds must be >= 1, got {args.pairs} and {args.seeds}',
              file=sys.stderr)
        return 2
    with other_version(args.against, args.out) as sha:
        names = [sha, 'this tree']
        packages = {sha: 'core_ab', 'this tree': 'ipid_controller.core'}
        versions = {}
        for name, pkg in packages.items():
            batch, closed_loop, scenario = (importlib.import_module(f'{pkg}.{m}')
                                            for m in ('batch', 'closed_loop', 'scenario'))
            versions[name] = (batch, make_runs(batch, closed_loop, scenario, args.seeds))
        results = {n: b.run_batch(r, DURATION_S) for n, (b, r) in versions.items()}  # warm-up
        identical = same_results(results[sha], results['this tree'])
        del results
        cpu: dict[str, list[float]] = {n: [] for n in names}
        for i in range(args.pairs):
            for n in (names if i % 2 == 0 else names[::-1]):
                b, runs = versions[n]
                t0 = time.process_time()
                b.run_batch(runs, DURATION_S)
                cpu[n].append(time.process_time() - t0)
            print(f'pair {i + 1}/{args.pairs}: {sha} {cpu[sha][-1]:.3f} CPU s, this tree '
                  f'{cpu["this tree"][-1]:.3f}', file=sys.stderr)
    sim_s = args.seeds * DURATION_S
    paired = [a / b for a, b in zip(cpu['this tree'], cpu[sha])]
    q = [float(np.percentile(paired, p)) for p in (50, 25, 75)]
    lines = ['| version | median CPU s | min CPU s | simulated s per CPU s (median) |',
             '|---|---|---|---|']
    for n in names:
        med = statistics.median(cpu[n])
        lines.append(f'| {n} | {med:.3f} | {min(cpu[n]):.3f} | {sim_s / med:.0f} |')
    cmd = (f'python bench/bench_batch_ab.py --against {args.against} --pairs {args.pairs}'
           + (f' --seeds {args.seeds}' if args.seeds != 40 else ''))
    text = (f'`run_batch` of this tree against commit {sha}, interleaved in one process '
            f'(`{cmd}`): {args.seeds} seeds of 20 s of the paper tracking scenario, default '
            f'controller, per call; {args.pairs} pairs, `time.process_time`. Paired: this '
            f"tree's CPU over {sha}'s in each pair, median {q[0]:.3f} (quartiles "
            f'{q[1]:.3f}-{q[2]:.3f}). Results of the two versions '
            + ('bit-identical' if identical else 'DIFFERENT (not bit-identical)')
            + f'. Machine: {machine()} (1-min load average {os.getloadavg()[0]:.2f} at the '
            f'end).\n\n' + '\n'.join(lines) + '\n')
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f'{args.out}.md').write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
