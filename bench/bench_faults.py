"""
Robustness under faults: the default i-PID, the baselines and the paper's recipe, offline.

Faults of the live loop (timer jitter and stalls, dropped samples, a latency the controller
is told wrongly, transport delay) and of the robot (turn-rate and speed gain errors, an angular
bias, a wheel radius error that scales v and omega alike, a first-order actuator lag), none of
which any model in the controller knows about. For every fault and controller: the mean
steady-state tracking RMSE over ``--seeds`` seeds (paper tracking scenario, t >= 10 s of 20 s)
and the stabilisation at (4, 1) (mean final error and final |v| at t = 20 s). Prints both
tables and writes them to bench/results/faults.md, the per-seed numbers to faults.json.

Usage: python bench/bench_faults.py [--seeds N] [--jobs N] [--rows SUBSTRING ...]
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
from pathlib import Path
import sys
import time

from ipid_controller.core.batch import BatchRun, run_many
from ipid_controller.core.closed_loop import LoopModel, metrics
from ipid_controller.core.scenario import load_scenario
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# (column, preset, controller overrides)
CONTROLLERS = (
    ('default (ours)', None, {}),
    ('feedback linearisation', 'feedback_linearization', {}),
    ('Kanayama', 'kanayama', {}),
    ('paper (literal)', 'paper', {}),
    ('paper + fused heading', 'paper_fused_heading', {}),
    ('default, old fused heading', None, {'heading.mode': 'fused'}),
    ('default, adaptive heading without compensation', None, {'heading.compensate': False}),
)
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
    ('omega x 0.6', {'fault.omega_scale': 0.6}, LoopModel(), {}),
    ('omega x 0.7', {'fault.omega_scale': 0.7}, LoopModel(), {}),
    ('omega x 0.85', {'fault.omega_scale': 0.85}, LoopModel(), {}),
    ('omega x 1.15', {'fault.omega_scale': 1.15}, LoopModel(), {}),
    ('omega x 1.3', {'fault.omega_scale': 1.3}, LoopModel(), {}),
    ('omega x 1.5', {'fault.omega_scale': 1.5}, LoopModel(), {}),
    ('v x 0.7', {'fault.v_scale': 0.7}, LoopModel(), {}),
    ('v x 1.3', {'fault.v_scale': 1.3}, LoopModel(), {}),
    ('omega bias +0.3 rad/s', {'fault.omega_bias': 0.3}, LoopModel(), {}),
    ('omega bias -0.3 rad/s', {'fault.omega_bias': -0.3}, LoopModel(), {}),
    ('wheel radius -15 % (v, omega x 0.85)',
     {'fault.v_scale': 0.85, 'fault.omega_scale': 0.85}, LoopModel(), {}),
    ('wheel radius +15 % (v, omega x 1.15)',
     {'fault.v_scale': 1.15, 'fault.omega_scale': 1.15}, LoopModel(), {}),
    ('actuator lag 50 ms', {'fault.lag_s': 0.05}, LoopModel(), {}),
    ('actuator lag 100 ms', {'fault.lag_s': 0.1}, LoopModel(), {}),
)
SCENARIOS = {'tracking': ROOT / 'config' / 'paper_tracking.yaml',
             'stabilization': ROOT / 'config' / 'paper_stabilization.yaml'}
_CACHE: dict = {}


def _scenario(name: str):
    if name not in _CACHE:
        _CACHE[name] = load_scenario(SCENARIOS[name])
    return _CACHE[name]


def batch_run(job: tuple) -> BatchRun:
    """One run: ``(scenario, fault index, controller index, seed)`` as a ``BatchRun``."""
    scen, i, j, seed = job
    sc = _scenario(scen)
    _label, sim_over, loop, ctrl_over = FAULTS[i]
    _name, preset, col_over = CONTROLLERS[j]
    # told the latency unless the row says otherwise (the paper's preset sets its own 0)
    ctrl = {**sc.controller, 'delay.command_s': loop.cmd_latency_s, **col_over, **ctrl_over}
    return BatchRun(ctrl, {**sc.sim, **sim_over}, seed, loop, preset)


def main(argv=None) -> int:
    """Run every fault for every controller, print and write the tables."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--seeds', type=int, default=10)
    p.add_argument('--jobs', type=int, default=1,
                   help='worker processes for the runs the batch engine refuses (default 1)')
    p.add_argument('--rows', nargs='*', default=None,
                   help='only the faults whose label contains one of these')
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results'))
    args = p.parse_args(argv)
    if args.seeds < 1 or args.jobs < 1:
        print('bench_faults: --seeds and --jobs must be >= 1', file=sys.stderr)
        return 2
    rows = [i for i, f in enumerate(FAULTS)
            if not args.rows or any(r in f[0] for r in args.rows)]
    jobs = [(scen, i, j, seed) for scen in SCENARIOS for i in rows
            for j in range(len(CONTROLLERS)) for seed in range(1, args.seeds + 1)]
    t0, c0 = time.monotonic(), time.process_time()
    res: dict = {}
    # every run of a scenario at once on the batch engine (vectorised over runs); runs it
    # refuses go through the streaming loop, in --jobs worker processes if asked
    pool = multiprocessing.Pool(args.jobs) if args.jobs > 1 else None
    try:
        for scen in SCENARIOS:
            mine = [job for job in jobs if job[0] == scen]
            sc = _scenario(scen)
            results = run_many([batch_run(job) for job in mine], sc.duration_s,
                               log=lambda why: print(why, file=sys.stderr),
                               map_fn=pool.map if pool is not None else None)
            for job, r in zip(mine, results):
                res[job] = metrics(r, sc.steady_from_s)
            print(f'{scen}: {len(mine)} runs ({time.monotonic() - t0:.0f} s)', file=sys.stderr)
    finally:
        if pool is not None:
            pool.close()
    seeds = range(1, args.seeds + 1)

    def cell(scen, i, j, key):
        return float(np.mean([res[(scen, i, j, s)][key] for s in seeds]))

    cols = ' | '.join(c[0] for c in CONTROLLERS)
    sep = '|---' * (len(CONTROLLERS) + 1) + '|'
    tr = [f'| fault | {cols} |', sep]
    st = [f'| fault | {cols} |', sep]
    for i in rows:
        tr.append(f'| {FAULTS[i][0]} | ' + ' | '.join(
            f'{cell("tracking", i, j, "rmse_m"):.4f}' for j in range(len(CONTROLLERS))) + ' |')
        st.append(f'| {FAULTS[i][0]} | ' + ' | '.join(
            f'{cell("stabilization", i, j, "final_error_m"):.4f} / '
            f'{cell("stabilization", i, j, "final_speed_mps"):.4f}'
            for j in range(len(CONTROLLERS))) + ' |')
    cmd = f'python bench/bench_faults.py --seeds {args.seeds}'
    text = (f'Mean tracking RMSE (m) of the paper tracking scenario at 30 dB, {args.seeds} '
            f'seeds, t >= 10 s of 20 s (`{cmd}`).\n\n' + '\n'.join(tr) + '\n\n'
            'Stabilisation at (4, 1), same faults and seeds: mean final error (m) / mean '
            'final abs(v) (m/s) at t = 20 s.\n\n' + '\n'.join(st) + '\n')
    print(text)
    print(f'{len(jobs)} runs, {time.monotonic() - t0:.0f} s wall, '
          f'{time.process_time() - c0:.0f} CPU-s in this process', file=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'faults.md').write_text(text)
    raw = {f'{scen}|{FAULTS[i][0]}|{CONTROLLERS[j][0]}|{s}': m
           for (scen, i, j, s), m in sorted(res.items())}
    (out / 'faults.json').write_text(json.dumps(raw, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
