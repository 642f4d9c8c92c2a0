"""
ipid_tune on the paper tracking scenario, without and with a fault row: tuned against default.

For every row set (none, ``fault.v_scale=0.7``, ``fault.omega_scale=0.7``,
``fault.lag_s=0.05``) it runs ``ipid_tune config/paper_tracking.yaml --seeds N [--fault F]``
in this process (CPU seconds of the run), then evaluates on ``--extra`` further seeds (from
100, disjoint from the tuning, validation and held-out seeds) the default, the gains
``ipid_tune`` chose and the search's best point on the tuning seeds (what ipid_tune chose
before it validated its candidates). Prints the table and writes it to bench/results/tune.md.

Usage: python bench/bench_tune.py [--seeds N] [--extra N] [--rows SUBSTRING ...]
                                  [--scenario FILE] [--results FILE]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path
import sys
import tempfile
import time

from ipid_controller import tune

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = str(ROOT / 'config' / 'paper_tracking.yaml')
ROWS = ((), ('fault.v_scale=0.7',), ('fault.omega_scale=0.7',), ('fault.lag_s=0.05',))


def main() -> int:
    """Run the bench; print and write the table."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seeds', type=int, default=8, help='tuning seeds (default 8)')
    p.add_argument('--extra', type=int, default=40, help='extra evaluation seeds (default 40)')
    p.add_argument('--rows', nargs='*', default=None, help='only the fault rows containing one '
                   'of these substrings ("none": no fault row)')
    p.add_argument('--scenario', default=SCENARIO, help='scenario to tune (default %(default)s)')
    p.add_argument('--results', default=str(ROOT / 'bench' / 'results' / 'tune.md'),
                   help='table file (default %(default)s)')
    args = p.parse_args()
    scenario = str(Path(args.scenario).resolve())
    if not Path(scenario).is_file():
        print(f'bench_tune: no scenario file {args.scenario!r}', file=sys.stderr)
        return 2
    sets = [f for f in ROWS if args.rows is None
            or any(s in (f[0] if f else 'none') for s in args.rows)]
    import matplotlib  # imported once, outside the timed runs
    matplotlib.use('Agg')
    import matplotlib.pyplot  # noqa: F401
    extra = list(range(100, 100 + args.extra))
    try:
        shown = Path(scenario).relative_to(ROOT)
    except ValueError:
        shown = Path(scenario)
    command = ' '.join(['python bench/bench_tune.py', f'--seeds {args.seeds}',
                        f'--extra {args.extra}']
                       + ([f'--scenario {shown}'] if scenario != SCENARIO else [])
                       + ([f'--rows {" ".join(args.rows)}'] if args.rows is not None else []))
    lines = [f'`{command}`: '
             f'`ipid_tune {shown} --seeds {args.seeds} [--fault F]`; '
             'mean tracking RMSE (m) of the default, of the gains ipid_tune chose and of the '
             "search's best point on the tuning seeds (the previous rule), on the held-out "
             f'seeds ipid_tune reports and on {args.extra} further seeds '
             f'({extra[0]}..{extra[-1]}).', '',
             '| fault row | CPU s | decision | row | held-out: default | tuned | '
             f'seeds {extra[0]}..{extra[-1]}: default | tuned | search best | worst seed: '
             'default | tuned | search best |', '|---' * 12 + '|']
    with tempfile.TemporaryDirectory() as tmp:
        for faults in sets:
            name = faults[0] if faults else 'none'
            out = Path(tmp) / name
            argv = [scenario, '--seeds', str(args.seeds), '--out', str(out)]
            for f in faults:
                argv += ['--fault', f]
            t0 = time.process_time()
            with contextlib.redirect_stdout(io.StringIO()):
                if tune.main(argv) != 0:
                    print(f'bench_tune: ipid_tune failed on {name}', file=sys.stderr)
                    return 1
            cpu = time.process_time() - t0
            doc = json.loads((out / 'tuning.json').read_text(encoding='utf-8'))
            best = min(doc['evaluated'], key=lambda e: e['objective'])['params']
            plan = tune._plan(tune.build_parser().parse_args(
                argv[:1] + [a for f in faults for a in ('--fault', f)]
                + ['--out', str(Path(tmp) / 'unused')]))
            d, t, b = tune.evaluate(plan, [doc['default']['params'], doc['chosen']['params'],
                                           best], extra)
            decision = ('default kept' if doc['kept_default'] else
                        ' / '.join(f'{v:.4g}' for v in doc['chosen']['params'].values()))
            for n, label in enumerate(doc['rows']):
                h = doc['holdout'][label]
                lines.append(
                    f'| {name if n == 0 else ""} | {f"{cpu:.1f}" if n == 0 else ""} | '
                    f'{decision if n == 0 else ""} | {label} | '
                    f'{h["default"]["mean_rmse_m"]:.4f} | {h["tuned"]["mean_rmse_m"]:.4f} | '
                    + ' | '.join(f'{r["rows"][label]["mean_rmse_m"]:.4f}' for r in (d, t, b))
                    + ' | ' + ' | '.join(f'{r["rows"][label]["worst_rmse_m"]:.4f}'
                                         for r in (d, t, b)) + ' |')
            print(lines[-1], file=sys.stderr)
    lines += ['', 'Decision: the tuned k1 / k2 / q_f / delay, or the default kept. Held-out '
              f'seeds: {args.seeds + 33}..{args.seeds + 42} (after {args.seeds} tuning and 32 '
              'validation seeds). CPU s: the whole ipid_tune run (search, validation, held-out, '
              'files).']
    text = '\n'.join(lines) + '\n'
    print(text)
    results = Path(args.results)
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(text, encoding='utf-8')
    return 0


if __name__ == '__main__':
    sys.exit(main())
