"""
Bit-identity check of the batch engine between two versions: record every output, compare.

``record OUT.npz`` runs this tree's ``run_many`` on the cases a round of work on the engine
must keep bit for bit, and saves every array of every run: the 40 default tracking seeds
(``ipid_offline``'s run), every ``bench_faults.py`` row x column on both scenarios (2 seeds),
every ``bench_table.py`` cell (2 seeds) and the ``bench_batch.py`` cases (6 seeds), about
13 500 arrays over some 800 batch runs (about 75 CPU s). ``compare A.npz B.npz`` says how many
arrays differ (``np.array_equal``, NaN equal) and names the first ones; exit status 1 if any.
Record with the other version checked out (or ``PYTHONPATH`` at its tree), then with this one.

Usage: python bench/batch_identity.py record OUT.npz
       python bench/batch_identity.py compare A.npz B.npz
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402


def record(out: str) -> int:
    """Run every case on this tree's batch engine and save every output array to ``out``."""
    from bench import bench_batch, bench_faults, bench_table
    from ipid_controller.core.batch import BatchRun, run_many
    from ipid_controller.core.closed_loop import LoopModel
    from ipid_controller.core.scenario import load_scenario

    data: dict[str, np.ndarray] = {}

    def keep(tag: str, results: list[dict]) -> None:
        for i, res in enumerate(results):
            for key, value in res.items():
                data[f'{tag}/{i}/{key}'] = np.asarray(value)

    t0 = time.process_time()
    track = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
    stab = load_scenario(ROOT / 'config' / 'paper_stabilization.yaml')
    setup = track.controller_setup(None, {})
    loop = LoopModel.from_dict(dict(track.loop))
    keep('offline40', run_many([BatchRun(setup.flat, track.sim, 1 + k, loop,
                                         stamp_on_arrival=setup.stamps_on_arrival(False))
                                for k in range(40)], track.duration_s))
    for scen in bench_faults.SCENARIOS:
        jobs = [(scen, i, j, s) for i in range(len(bench_faults.FAULTS))
                for j in range(len(bench_faults.CONTROLLERS)) for s in (1, 2)]
        keep(f'faults-{scen}', run_many([bench_faults.batch_run(job) for job in jobs],
                                        bench_faults._scenario(scen).duration_s))
    for name, sc in (('track', track), ('stab', stab)):
        runs = [r for _label, preset, over in bench_table.CONTROLLERS
                for lat in bench_table.LATENCIES_MS
                for r in bench_table.cell_runs(sc, preset, over, lat, 2)]
        keep(f'table-{name}', run_many(runs, sc.duration_s))
    for c, (_label, scen, preset, sim_over, lp, ctrl_over) in enumerate(bench_batch.CASES):
        sc = load_scenario(ROOT / 'config' / scen)
        ctrl = {**sc.controller, **ctrl_over}
        keep(f'case{c}', run_many([BatchRun(ctrl, {**sc.sim, **sim_over}, seed, lp, preset)
                                   for seed in range(1, 7)], sc.duration_s))
    np.savez_compressed(out, **data)
    print(f'{len(data)} arrays -> {out} ({time.process_time() - t0:.0f} CPU s)')
    return 0


def compare(a_path: str, b_path: str) -> int:
    """Count the arrays of two recordings that differ; 1 if any does (or the keys differ)."""
    a, b = np.load(a_path), np.load(b_path)
    if set(a.files) != set(b.files):
        print(f'the recordings hold different arrays: {len(set(a.files) ^ set(b.files))} '
              'keys in one only')
        return 1
    bad = []
    for key in a.files:
        x, y = a[key], b[key]
        nan = x.dtype.kind == 'f'
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=nan):
            bad.append(key)
    print(f'{len(a.files)} arrays compared; {len(bad)} differ')
    for key in bad[:20]:
        print(f'  {key}')
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    sub = ap.add_subparsers(dest='cmd', required=True)
    rec = sub.add_parser('record', help='run the cases, save every output array')
    rec.add_argument('out', help='the .npz file to write')
    cmp_ = sub.add_parser('compare', help='compare two recordings array by array')
    cmp_.add_argument('a')
    cmp_.add_argument('b')
    args = ap.parse_args(argv)
    if args.cmd == 'record':
        if not args.out.endswith('.npz'):
            print(f'record: the output must be a .npz file, got {args.out!r}', file=sys.stderr)
            return 2
        return record(args.out)
    for path in (args.a, args.b):
        if not Path(path).is_file():
            print(f'compare: no such recording: {path}', file=sys.stderr)
            return 2
    return compare(args.a, args.b)


if __name__ == '__main__':
    sys.exit(main())
