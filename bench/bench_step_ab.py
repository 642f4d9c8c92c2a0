"""
Step cost of this tree against an earlier commit, interleaved in one process (A/B).

On a shared machine two ``bench_step.py`` runs minutes apart differ by more than a change of a
few per cent; this bench times both versions of ``Controller.step`` in the same process,
alternating run by run (the order flipped every other seed), so that a burst of load falls on
both alike. The other version's ``ipid_controller/core`` is taken from git (``git archive``)
into a temporary directory and imported as a package of its own. Each run is the paper tracking
scenario, default preset (or ``--preset``), ``time.process_time_ns`` around every step as in
``bench_step.py`` (the first 100 steps dropped), the reference workload timed before each run.
Reported per version: the median step, the mean below the 99th percentile, the median over the
reference, that over the baseline's (``bench/results/step_baseline.json``, the step before
issue 9), and the paired ratio: for every (round, seed) the run median over the other version's
run median next to it, median and quartiles over the pairs.

Prints a table and writes ``bench/results/step_ab.md`` and ``step_ab.json`` (``--out``: another
stem).

Usage: python bench/bench_step_ab.py --against REV [--rounds N] [--preset NAME] [--out STEM]
"""
from __future__ import annotations

import argparse
from contextlib import contextmanager
import importlib
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_step import machine, RESULTS, time_reference, time_steps, WARMUP  # noqa: E402
from ipid_controller.core.controller import PRESETS  # noqa: E402
import numpy as np  # noqa: E402

SEEDS = (1, 2, 3)


def extract(rev: str, into: Path) -> str:
    """Put ``ipid_controller/core`` of ``rev`` under ``into`` as package ``core_ab``."""
    tar = subprocess.run(['git', '-C', str(ROOT), 'archive', rev, 'ipid_controller/core'],
                         capture_output=True)
    if tar.returncode != 0:
        raise ValueError(f'--against {rev!r}: not a commit of this repository '
                         f'({tar.stderr.decode().strip().splitlines()[-1]})')
    subprocess.run(['tar', '-x', '-C', str(into)], input=tar.stdout, check=True)
    (into / 'ipid_controller' / 'core').rename(into / 'core_ab')
    sha = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', '--short', rev],
                         capture_output=True, text=True, check=True).stdout.strip()
    return sha


@contextmanager
def other_version(rev: str, out: str):
    """
    Check ``--out`` and put ``rev``'s core on the path as ``core_ab`` for the block; its sha.

    A bad ``--out`` (not a file stem in bench/results) or ``rev`` (not a commit): one line on
    stderr and exit status 2.
    """
    if not out or '/' in out:
        print(f'--out must be a file stem without a directory, got {out!r}', file=sys.stderr)
        raise SystemExit(2)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            sha = extract(rev, Path(tmp))
        except ValueError as e:
            print(e, file=sys.stderr)
            raise SystemExit(2)
        sys.path.insert(0, tmp)
        yield sha


def run_once(mods, seed: int, preset: str) -> list[float]:
    """CPU microseconds of every step of one run with the modules ``mods``."""
    closed_loop, scenario, Controller = mods
    sc = scenario.load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
    return time_steps(sc, preset, seed, closed_loop, Controller)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--against', required=True, help='the other version: a commit or branch')
    ap.add_argument('--rounds', type=int, default=3, help='rounds of 3 seeds (default 3)')
    ap.add_argument('--preset', default='default', help='controller preset (default: default)')
    ap.add_argument('--out', default='step_ab', help='stem of the result files in bench/results')
    args = ap.parse_args(argv)
    if args.rounds < 1:
        print(f'--rounds must be >= 1, got {args.rounds}', file=sys.stderr)
        return 2
    if args.preset not in PRESETS:
        print(f'--preset {args.preset!r} unknown; allowed: {", ".join(PRESETS)}',
              file=sys.stderr)
        return 2
    with other_version(args.against, args.out) as sha:
        versions = {
            'this tree': tuple(importlib.import_module(f'ipid_controller.core.{m}')
                               for m in ('closed_loop', 'scenario', 'controller')),
            sha: tuple(importlib.import_module(f'core_ab.{m}')
                       for m in ('closed_loop', 'scenario', 'controller')),
        }
        versions = {k: (m[0], m[1], m[2].Controller) for k, m in versions.items()}
        names = [sha, 'this tree']
        steps: dict[str, list[float]] = {n: [] for n in names}
        runs: list[dict[str, tuple[float, float]]] = []
        refs: list[float] = []
        time_reference(200)  # warm-up
        for rnd in range(args.rounds):
            for seed in SEEDS:
                pair = {}
                for n in (names if (rnd + seed) % 2 else names[::-1]):
                    ref = time_reference(150)
                    us = run_once(versions[n], seed, args.preset)
                    refs += ref
                    steps[n] += us
                    pair[n] = (float(np.median(us)), statistics.median(ref))
                runs.append(pair)
    base_path = RESULTS / 'step_baseline.json'
    base = (json.loads(base_path.read_text())['presets'][args.preset]['ratio_to_reference']
            if base_path.exists() else None)
    ref_med = statistics.median(refs)
    result = {'against': sha, 'preset': args.preset, 'rounds': args.rounds, 'seeds': SEEDS,
              'reference_median_us': ref_med, 'machine': machine(),
              'load_average_1min_at_end': os.getloadavg()[0], 'versions': {}}
    lines = ['| version | median (us) | mean below p99 (us) | median / reference | / baseline |'
             f" paired: run median / {sha}'s (median, quartiles) |",
             '|---|---|---|---|---|---|']
    for n in names:
        a = np.asarray(steps[n])
        med = float(np.median(a))
        mean = float(a[a < np.percentile(a, 99)].mean())
        ratio = float(np.median([r[n][0] / r[n][1] for r in runs]))
        paired = [r[n][0] / r[sha][0] for r in runs]
        q = [float(np.percentile(paired, p)) for p in (50, 25, 75)]
        result['versions'][n] = {'median_us': med, 'mean_below_p99_us': mean,
                                 'ratio_to_reference': ratio, 'paired_ratio': q,
                                 'fraction_of_baseline': ratio / base if base else None}
        lines.append(f'| {n} | {med:.1f} | {mean:.1f} | {ratio:.3f} | '
                     + (f'{ratio / base:.3f}' if base else '-')
                     + f' | {q[0]:.3f} ({q[1]:.3f}-{q[2]:.3f}) |')
    text = (f'`Controller.step` of this tree against commit {sha}, interleaved in one process '
            f'(`python bench/bench_step_ab.py --against {args.against} --rounds {args.rounds}`'
            f'): {args.rounds} rounds x {len(SEEDS)} seeds of 20 s of the paper tracking '
            f'scenario per version, preset {args.preset}, the first {WARMUP} steps of each run '
            f'dropped, `time.process_time_ns`; "median / reference" is the median over the '
            f'runs of the run median over the reference workload timed just before it (median '
            f'{ref_med:.1f} us)'
            + ('; "/ baseline" that over the baseline\'s (bench/results/step_baseline.md)'
               if base else '')
            + f'. Machine: {result["machine"]}, shared with other processes (1-min load '
            f'average {result["load_average_1min_at_end"]:.2f} at the end).\n\n'
            + '\n'.join(lines) + '\n')
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f'{args.out}.md').write_text(text)
    (RESULTS / f'{args.out}.json').write_text(json.dumps(result, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
