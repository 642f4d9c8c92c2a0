"""
Offline loop: measurements stamped with their sample time (the node's default) or on arrival.

The node stamps a Pose2D with the DDS source time, the simulator's publish time (its sample
time), by default (``measurement.pose_stamp: source``), and with its arrival time with
``receive`` or under sim time. The offline loop models both (``run_closed_loop(...,
stamp_on_arrival=)``); they differ only with a transport delay. Mean over seeds 1..N of the
two paper scenarios, without transport and with about what ``ipid_run`` measures live.

    python bench/bench_stamping.py [--seeds 10]
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

from ipid_controller.core.closed_loop import LoopModel, metrics, run_closed_loop
from ipid_controller.core.scenario import load_scenario
import numpy as np

ROOT = Path(__file__).resolve().parents[1]

LOOPS = [('no transport, no latency', LoopModel()),
         ('1.5 ms transport, 1.6 ms command latency',
          LoopModel(transport_s=0.0015, cmd_latency_s=0.0016)),
         ('5 ms transport, 20 ms command latency',
          LoopModel(transport_s=0.005, cmd_latency_s=0.02))]


def main(argv=None) -> int:
    """Run every cell, print and write the table."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--seeds', type=int, default=10)
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results'))
    args = p.parse_args(argv)
    track = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
    stab = load_scenario(ROOT / 'config' / 'paper_stabilization.yaml')
    lines = [f'Offline loop, default controller, mean over seeds 1..{args.seeds} '
             f'(`python bench/bench_stamping.py --seeds {args.seeds}`).', '',
             '| loop | stamp | tracking RMSE mean (m) | stab. final error mean (m) | '
             'stab. final abs(v) mean (m/s) |', '|---|---|---|---|---|']
    cpu0 = time.process_time()
    for label, loop in LOOPS:
        for stamp, arrival in (('sample (node default)', False), ('arrival', True)):
            cells = []
            for sc, key in ((track, 'rmse_m'), (stab, 'final_error_m'),
                            (stab, 'final_speed_mps')):
                cells.append(np.mean([
                    metrics(run_closed_loop(sc.controller, sc.sim, sc.duration_s, seed, loop,
                                            stamp_on_arrival=arrival),
                            sc.steady_from_s)[key] for seed in range(1, args.seeds + 1)]))
            lines.append(f'| {label} | {stamp} | {cells[0]:.4f} | {cells[1]:.4f} | '
                         f'{cells[2]:.4f} |')
            print(lines[-1], flush=True)
    lines += ['', f'{time.process_time() - cpu0:.0f} CPU-s (shared 2-core machine).']
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'stamping.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
