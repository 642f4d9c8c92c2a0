"""
Results table: paper recipe, project default and two baselines, 0/10/20 ms of latency.

For each controller preset and command latency, runs the paper's two scenarios for ``--seeds``
seeds (default 20) through the offline closed loop and reports

- tracking (config/paper_tracking.yaml): mean and worst steady-state RMSE of the true position
  against the reference (t >= 10 s of a 20 s run);
- stabilisation (config/paper_stabilization.yaml): mean final position error and mean final
  |v| at t = 20 s.

The controller is told the latency (``delay.command_s``) except for the paper's literal recipe,
which has no delay compensation. Prints the table and writes it to bench/results/table.md
(and the raw numbers to bench/results/table.json).

Usage: python bench/bench_table.py [--seeds N] [--out bench/results]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
import time

from ipid_controller.core.batch import BatchRun, run_many
from ipid_controller.core.closed_loop import LoopModel, metrics
from ipid_controller.core.scenario import load_scenario
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# (label, preset, overrides): the four of the issue, then ablations of the default
CONTROLLERS = [
    ('(a) paper (literal recipe)', 'paper', {}),
    ('(b) default (ours)', 'default', {}),
    ('(c) feedback linearisation', 'feedback_linearization', {}),
    ('(d) Kanayama', 'kanayama', {}),
    ('paper + fused heading (smallest change that helps)', 'paper_fused_heading', {}),
    ('default, old fused heading', 'default', {'heading.mode': 'fused'}),
    ('default, heading from velocity only', 'default', {'heading.mode': 'velocity'}),
    ('default, switching alpha (eq. 10)', 'default', {'alpha.mode': 'switching'}),
    ('default, algebraic estimators', 'default', {'estimator.type': 'algebraic'}),
    ('default, no delay compensation', 'default', {'delay.command_s': 0.0}),
    ('default, no goal hold', 'default', {'hold.enabled': False}),
    ('default, q_f 0.01 (smoother, less robust)', 'default', {'observer.q_f': 0.01}),
]
LATENCIES_MS = (0.0, 10.0, 20.0)
TARGET_RMSE, TARGET_FINAL, TARGET_SPEED = 0.03, 0.03, 0.02


def cell_runs(scenario, preset: str, overrides: dict, latency_ms: float,
              seeds: int) -> list[BatchRun]:
    """Build the ``seeds`` runs of one scenario with one controller and latency."""
    ctrl = dict(scenario.controller)
    if preset != 'paper':
        ctrl['delay.command_s'] = latency_ms / 1000.0
    ctrl.update(overrides)  # after: the no-compensation row keeps delay.command_s = 0
    loop = LoopModel(cmd_latency_s=latency_ms / 1000.0)
    return [BatchRun(ctrl, scenario.sim, seed, loop, None if preset == 'default' else preset)
            for seed in range(1, seeds + 1)]


def run_cell(scenario, preset: str, overrides: dict, latency_ms: float,
             seeds: int) -> list[dict]:
    """Metrics of ``seeds`` runs of one scenario with one controller and latency."""
    runs = cell_runs(scenario, preset, overrides, latency_ms, seeds)
    return [metrics(res, scenario.steady_from_s)
            for res in run_many(runs, scenario.duration_s)]


def main(argv=None) -> int:
    """Run every cell, print and write the table."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--seeds', type=int, default=20)
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results'))
    args = p.parse_args(argv)
    track = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
    stab = load_scenario(ROOT / 'config' / 'paper_stabilization.yaml')
    rows, raw = [], {}
    t0 = time.monotonic()
    n_cells = len(CONTROLLERS) * len(LATENCIES_MS)
    # every run of every cell at once (the batch engine vectorises over them)
    cells = [(sc, preset, over, lat) for _label, preset, over in CONTROLLERS
             for lat in LATENCIES_MS for sc in (track, stab)]
    done = {}
    for scenario in (track, stab):
        mine = [c for c in cells if c[0] is scenario]
        runs = [r for sc, preset, over, lat in mine
                for r in cell_runs(sc, preset, over, lat, args.seeds)]
        results = iter(run_many(runs, scenario.duration_s,
                                log=lambda why: print(why, file=sys.stderr)))
        for sc, preset, over, lat in mine:
            done[id(sc), preset, repr(over), lat] = [metrics(next(results), sc.steady_from_s)
                                                     for _ in range(args.seeds)]
    for i, (label, preset, over) in enumerate(CONTROLLERS):
        for j, lat in enumerate(LATENCIES_MS):
            tr = done[id(track), preset, repr(over), lat]
            st = done[id(stab), preset, repr(over), lat]
            rmse = np.array([m['rmse_m'] for m in tr])
            fin = np.array([m['final_error_m'] for m in st])
            spd = np.array([m['final_speed_mps'] for m in st])
            raw[f'{label}@{lat:g}ms'] = {'tracking': tr, 'stabilization': st}
            ok_t = rmse.mean() <= TARGET_RMSE
            ok_s = fin.mean() <= TARGET_FINAL and spd.mean() < TARGET_SPEED
            rows.append((label, lat, rmse.mean(), rmse.max(), fin.mean(), spd.mean(),
                         'yes' if ok_t else 'no', 'yes' if ok_s else 'no'))
            k = i * len(LATENCIES_MS) + j + 1
            print(f'[{k}/{n_cells}] {label} @ {lat:g} ms: rmse {rmse.mean():.4f} m, final '
                  f'{fin.mean():.4f} m, |v| {spd.mean():.4f} m/s '
                  f'({time.monotonic() - t0:.0f} s)', file=sys.stderr)
    head = ('| controller | latency (ms) | tracking RMSE mean (m) | tracking RMSE worst (m) '
            '| stab. final error (m) | stab. final abs(v) (m/s) | tracking target | '
            'stab. target |\n|---|---|---|---|---|---|---|---|')
    lines = [head] + [f'| {r[0]} | {r[1]:g} | {r[2]:.4f} | {r[3]:.4f} | {r[4]:.4f} | '
                      f'{r[5]:.4f} | {r[6]} | {r[7]} |' for r in rows]
    text = (f'Offline closed loop, 30 dB, {args.seeds} seeds per cell, 20 s runs '
            f'(`python bench/bench_table.py --seeds {args.seeds}`). Targets: tracking RMSE <= '
            f'{TARGET_RMSE} m; stabilisation final error <= {TARGET_FINAL} m with abs(v) < '
            f'{TARGET_SPEED} m/s.\n\n' + '\n'.join(lines) + '\n')
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'table.md').write_text(text)
    (out / 'table.json').write_text(json.dumps(raw, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
