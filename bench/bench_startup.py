"""
The fixed cost of an ``ipid_offline`` process: CPU s of its start-up, its set-up, and a run.

Runs, as child processes, with each interpreter given (``--python``, repeatable: one per
install to compare, e.g. a venv with this tree ``pip install``-ed and one with another
commit's), interleaved pair by pair (the order alternating):

- ``interpreter``: ``python -c pass`` (the interpreter and the environment's site hooks);
- ``imports``: ``python -c 'import ipid_controller.offline'``;
- ``--help``: ``ipid_offline --help`` (the console script next to that python);
- ``no ticks``: ``ipid_offline SCENARIO --seeds 40 --duration 0.01 --no-figures`` (imports,
  scenario, validation, the 40 runs' set-up, metrics.json: all but the tick loop);
- ``40 seeds``: ``ipid_offline SCENARIO --seeds 40 --no-figures`` (the issue's figure,
  800 simulated s) unless ``--no-full``.

CPU s are user + system of the child (``os.wait4``); medians and minima over the pairs and,
with two interpreters, the median over pairs of the second's CPU over the first's. The
children run as from a shell: without ``_ROS_WHEELS_BOOTSTRAP_COMPLETE``, so a venv whose
``ros_wheels_bootstrapper.pth`` re-executes the interpreter at start pays that as a user does.
Prints the table and writes it to bench/results/startup.md.

Usage: python bench/bench_startup.py --python VENV_A/bin/python [--python VENV_B/bin/python]
       [--pairs N] [--no-full] [--out bench/results]
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import shutil
import statistics
import subprocess
import sys
import tempfile

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = str(ROOT / 'config' / 'paper_tracking.yaml')
GUARD = '_ROS_WHEELS_BOOTSTRAP_COMPLETE'


def _cpu(cmd: list[str], cwd: str) -> float:
    env = {k: v for k, v in os.environ.items() if k != GUARD}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=env, cwd=cwd)
    _, status, usage = os.wait4(proc.pid, 0)
    if status != 0:
        raise SystemExit(f'bench_startup: {" ".join(cmd)} failed ({status})')
    return usage.ru_utime + usage.ru_stime


def _commands(python: str, out: str, full: bool) -> dict[str, list[str]]:
    script = str(Path(python).parent / 'ipid_offline')
    if not os.path.isfile(script):
        raise SystemExit(f'bench_startup: no ipid_offline next to {python}')
    run = [script, SCENARIO, '--seeds', '40', '--no-figures', '--force', '--out', out]
    cmds = {'interpreter': [python, '-c', 'pass'],
            'imports': [python, '-c', 'import ipid_controller.offline'],
            '--help': [script, '--help'],
            'no ticks': run + ['--duration', '0.01']}
    if full:
        cmds['40 seeds'] = run
    return cmds


def main() -> int:
    """Run the pairs, print the table, write bench/results/startup.md."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--python', action='append', required=True,
                   help='interpreter of an install (its bin/ has ipid_offline); repeatable')
    p.add_argument('--pairs', type=int, default=10)
    p.add_argument('--no-full', action='store_true', help='leave out the 40-seed run')
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results'))
    args = p.parse_args()
    # absolute (the children run in a temporary folder), not resolved: a venv's python is a
    # symbolic link whose target is not the venv
    args.python = [os.path.abspath(py) for py in args.python]
    with tempfile.TemporaryDirectory() as tmp:
        cmds = [_commands(py, os.path.join(tmp, f'out{i}'), not args.no_full)
                for i, py in enumerate(args.python)]
        cpu = [{k: [] for k in c} for c in cmds]
        for pair in range(args.pairs):
            for name in cmds[0]:
                order = range(len(cmds)) if pair % 2 == 0 else reversed(range(len(cmds)))
                for i in order:
                    cpu[i][name].append(_cpu(cmds[i][name], tmp))
                    shutil.rmtree(os.path.join(tmp, f'out{i}'), ignore_errors=True)
    head = '| what | ' + ' | '.join(f'{py}: median / min CPU s' for py in args.python)
    rule = '|---|' + '---|' * len(args.python)
    if len(args.python) > 1:
        head += ' | second / first (median of pairs)'
        rule += '---|'
    rows = [head + ' |', rule]
    for name in cmds[0]:
        cells = [f'{statistics.median(c[name]):.3f} / {min(c[name]):.3f}' for c in cpu]
        if len(cpu) > 1:
            ratios = [b / a for a, b in zip(cpu[0][name], cpu[1][name])]
            cells.append(f'{statistics.median(ratios):.3f}')
        rows.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    for i, c in enumerate(cpu):
        if '40 seeds' in c:
            rows.append(f'\n{args.python[i]}: 40 seeds, 800 simulated s: '
                        f'{800.0 / statistics.median(c["40 seeds"]):.0f} x real time per CPU s '
                        f'(median), {800.0 / min(c["40 seeds"]):.0f} x (best)')
    load = ', '.join(f'{x:.1f}' for x in os.getloadavg())
    text = '\n'.join(rows) + (f'\n\n{args.pairs} interleaved pairs; load average at the end '
                              f'{load} on {os.cpu_count()} cores.\n')
    print(text)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / 'startup.md').write_text(
        '# ipid_offline start-up (`python bench/bench_startup.py '
        + ' '.join(sys.argv[1:]) + '`)\n\n' + text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
