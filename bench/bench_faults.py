"""
Robustness under faults: the default i-PID and the baselines, offline, paper tracking scenario.

Faults of the live loop (timer jitter and stalls, dropped samples, a latency the controller
is told wrongly, transport delay) and of the robot (actuator gain errors and an angular bias
that no model in the controller knows about: the case the estimate of F is there for).
Mean steady-state tracking RMSE over ``--seeds`` seeds (t >= 10 s of 20 s). Prints the table and
writes it to bench/results/faults.md.

Usage: python bench/bench_faults.py [--seeds N]
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

from ipid_controller.core.batch import BatchRun, run_many
from ipid_controller.core.closed_loop import LoopModel, metrics
from ipid_controller.core.scenario import load_scenario
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# (column, preset, controller overrides)
CONTROLLERS = (('default (ours)', None, {}),
               ('feedback linearisation', 'feedback_linearization', {}),
               ('Kanayama', 'kanayama', {}),
               ('default with q_f 0.01', None, {'observer.q_f': 0.01}))
# (label, sim overrides, loop model, controller overrides)
FAULTS = (
    ('none', {}, LoopModel(), {}),
    ('timer jitter 2 ms + 1 % stalls up to 100 ms', {},
     LoopModel(jitter_s=0.002, stall_prob=0.01, stall_max_s=0.1), {}),
    ('10 % of samples dropped', {}, LoopModel(drop_prob=0.1), {}),
    ('20 ms latency, told 0 ms', {}, LoopModel(cmd_latency_s=0.02), {'delay.command_s': 0.0}),
    ('20 ms latency, told 40 ms', {}, LoopModel(cmd_latency_s=0.02), {'delay.command_s': 0.04}),
    ('5 ms transport + 20 ms latency (told)', {},
     LoopModel(transport_s=0.005, cmd_latency_s=0.02), {'delay.command_s': 0.02}),
    ('robot does 70 % of v', {'fault.v_scale': 0.7}, LoopModel(), {}),
    ('robot does 130 % of v', {'fault.v_scale': 1.3}, LoopModel(), {}),
    ('robot does 70 % of omega', {'fault.omega_scale': 0.7}, LoopModel(), {}),
    ('omega bias +0.3 rad/s', {'fault.omega_bias': 0.3}, LoopModel(), {}),
)


def main(argv=None) -> int:
    """Run every fault for every controller, print and write the table."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--seeds', type=int, default=10)
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results'))
    args = p.parse_args(argv)
    sc = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
    head = '| fault | ' + ' | '.join(c[0] for c in CONTROLLERS) + ' |'
    lines = [head, '|---' * (len(CONTROLLERS) + 1) + '|']
    t0 = time.monotonic()
    # every run of every cell at once (the batch engine vectorises over them)
    runs = [BatchRun({**sc.controller, 'delay.command_s': loop.cmd_latency_s, **col_over,
                      **ctrl_over}, {**sc.sim, **sim_over}, seed, loop, preset)
            for _label, sim_over, loop, ctrl_over in FAULTS
            for _name, preset, col_over in CONTROLLERS for seed in range(1, args.seeds + 1)]
    results = iter(run_many(runs, sc.duration_s, log=lambda why: print(why, file=sys.stderr)))
    for k, (label, sim_over, loop, ctrl_over) in enumerate(FAULTS):
        cells = []
        for _name, preset, col_over in CONTROLLERS:
            r = [metrics(next(results), sc.steady_from_s)['rmse_m']
                 for seed in range(1, args.seeds + 1)]
            cells.append(float(np.mean(r)))
        lines.append(f'| {label} | ' + ' | '.join(f'{c:.4f}' for c in cells) + ' |')
        print(f'[{k + 1}/{len(FAULTS)}] {label}: ' + ', '.join(f'{c:.4f}' for c in cells)
              + f' ({time.monotonic() - t0:.0f} s)', file=sys.stderr)
    text = (f'Mean tracking RMSE (m) of the paper tracking scenario at 30 dB, {args.seeds} '
            f'seeds, t >= 10 s of 20 s (`python bench/bench_faults.py --seeds {args.seeds}`).'
            '\n\n' + '\n'.join(lines) + '\n')
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'faults.md').write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
