"""
The paper's tracking sinusoid received as a timed nav_msgs/Path, against the same from parameters.

Offline closed loop (paper tracking scenario, 30 dB, 20 s, RMSE over t >= 10 s), the path
injected as the node would set it on receipt (``run_closed_loop(..., reference=path)``): the
sinusoid sampled every 0.1, 0.2 and 0.5 s over 25 s, interpolated by the C2 cubic spline of
``core.path_reference``. Per row: the largest distance of the spline to the sinusoid over the
run, the mean and worst RMSE over ``--seeds`` seeds, and the mean ratio to the parameter
reference on the same seeds. Prints the table and writes it to bench/results/path.md.

Usage: python bench/bench_path.py [--seeds N]
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

from ipid_controller.core.closed_loop import metrics, run_closed_loop
from ipid_controller.core.controller import ControllerConfig
from ipid_controller.core.path_reference import path_from_poses
from ipid_controller.core.scenario import load_scenario
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_S = (0.1, 0.2, 0.5)


def main(argv=None) -> int:
    """Run the parameter reference and the sampled paths, print and write the table."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--seeds', type=int, default=5)
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results'))
    args = p.parse_args(argv)
    sc = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
    seeds = range(1, args.seeds + 1)
    sinusoid = ControllerConfig.from_params(sc.controller).reference
    cpu0 = time.process_time()

    def rmse(reference=None):
        return np.array([metrics(run_closed_loop(sc.controller, sc.sim, sc.duration_s, s,
                                                 reference=reference),
                                 sc.steady_from_s)['rmse_m'] for s in seeds])

    base = rmse()
    dense = np.linspace(0.0, sc.duration_s, 20001)
    exact = sinusoid.position(dense)
    lines = ['| reference | spline max error (m) | RMSE mean (m) | RMSE worst (m) | '
             'ratio to parameters |', '|---|---|---|---|---|',
             f'| sinusoid from parameters | - | {base.mean():.4f} | {base.max():.4f} | 1 |']
    for ts in SAMPLE_S:
        stamps = np.arange(0.0, 25.0 + 1e-9, ts)
        path = path_from_poses(stamps, sinusoid.position(stamps).T, 0.3, 0.5)
        gap = float(np.max(np.linalg.norm(path.position(dense) - exact, axis=0)))
        r = rmse(path)
        lines.append(f'| timed path, a pose every {ts:g} s | {gap:.2g} | {r.mean():.4f} | '
                     f'{r.max():.4f} | {np.mean(r / base):.3f} |')
        print(lines[-1], file=sys.stderr)
    text = (f'Tracking RMSE of the paper sinusoid from parameters and as a timed path, '
            f'{args.seeds} seeds, t >= {sc.steady_from_s:g} s of {sc.duration_s:g} s '
            f'(`python bench/bench_path.py --seeds {args.seeds}`; '
            f'{time.process_time() - cpu0:.0f} CPU-s).\n\n' + '\n'.join(lines) + '\n')
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'path.md').write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
