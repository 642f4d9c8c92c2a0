"""
The paper's tracking sinusoid received as a timed nav_msgs/Path, against the same from parameters.

Offline closed loop (paper tracking scenario, 30 dB, 20 s, RMSE over t >= 10 s), the path
injected as the node would set it on receipt (``run_closed_loop(..., reference=path)``): the
sinusoid sampled every 0.1, 0.2 and 0.5 s over 25 s, interpolated by the C2 cubic spline of
``core.path_reference``. Per row: the largest distance of the spline to the sinusoid over the
run, the mean and worst RMSE over ``--seeds`` seeds, and the mean ratio to the parameter
reference on the same seeds.

Live (``--live N``, default 3; 0 skips): N pairs of live runs over DDS (``sim_unicycle`` and
``ipid_controller`` as in ``test/test_path_live.py``, whose ``live_run`` and ``score`` this
uses; they run this source tree), each pair a run on the timed path (a pose every 0.1 s)
then one on the sinusoid from parameters, beside ``--hogs`` CPU-bound processes (one block
of pairs per value). Per path run, the RMSE of the one robot motion against the tracked path
and against the analytic sinusoid started at the receipt of the path (the origin fitted to
the tracked reference, between the publication and the logged receipt) and their ratio;
the ratio with the sinusoid started at the logged receipt instead (1-3 ms late); per pair,
the path run's RMSE over the parameter run's (two runs: the live loop's run-to-run spread).
ROS domains ``--domain D`` .. D + 9 (default random in 140-220), localhost discovery.

Prints the tables and writes them to bench/results/path.md.

Usage: python bench/bench_path.py [--seeds N] [--live N] [--hogs 0 2] [--domain D]
"""
from __future__ import annotations

import argparse
from pathlib import Path
import random
import subprocess
import sys
import time

from ipid_controller.core.closed_loop import metrics, run_closed_loop
from ipid_controller.core.controller import ControllerConfig
from ipid_controller.core.path_reference import path_from_poses
from ipid_controller.core.scenario import load_scenario
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_S = (0.1, 0.2, 0.5)
#: a CPU-bound process that ends with this bench (as bench_live.HOG)
HOG = ('import os\np = os.getppid()\n'
       'while os.getppid() == p:\n    for _ in range(10 ** 6):\n        pass')


def live_table(pairs: int, hogs: list[int], domain: int) -> str:
    """Run the live pairs (path run, parameter run) beside each hog count; return the table."""
    sys.path.insert(0, str(ROOT / 'test'))
    import test_path_live as live

    rows, single, paired, param = [], [], [], []
    k = 0
    for n_hogs in hogs:
        procs = [subprocess.Popen([sys.executable, '-c', HOG]) for _ in range(n_hogs)]
        try:
            for i in range(pairs):
                runs = []
                for path in (True, False):
                    run = live.live_run(domain + k % 10, path=path)
                    k += 1
                    origin = live.fitted_origin(run['ref'])
                    runs.append((run, origin, live.score(run, origin)))
                (prun, porigin, ps), (_r, _o, qs) = runs
                at_log = live.score(prun, prun['t_log'])['ratio']
                single.append(ps['ratio'])
                paired.append(ps['rmse_path_m'] / qs['rmse_path_m'])
                param.append(qs['rmse_path_m'])
                rows.append(
                    f'| {n_hogs} | {i + 1} | {ps["rmse_path_m"]:.4f} | '
                    f'{ps["rmse_param_m"]:.4f} | {ps["ratio"]:.4f} | {ps["ref_gap_m"]:.1e} | '
                    f'{(porigin - prun["t_pub"]) * 1e3:.1f} | '
                    f'{(prun["t_log"] - porigin) * 1e3:.2f} | {at_log:.3f} | '
                    f'{qs["rmse_path_m"]:.4f} | {paired[-1]:.3f} |')
                print(rows[-1], file=sys.stderr, flush=True)
        finally:
            for h in procs:
                h.kill()
                h.wait()
    head = ['| hogs | pair | path run: RMSE vs tracked path (m) | same run: RMSE vs sinusoid '
            'at receipt (m) | ratio (one run) | largest gap path - sinusoid (m) | receipt - '
            'publication (ms) | logged receipt - receipt (ms) | ratio vs sinusoid at the '
            'logged receipt | parameter run: RMSE (m) | path / parameters (two runs) |',
            '|' + '---|' * 11]
    return ('\n'.join(head + rows) + '\n\n'
            f'One run: ratio {min(single):.4f}-{max(single):.4f}. Two runs (path run over the '
            f'next parameter run): mean {np.mean(paired):.3f}, {min(paired):.3f}-'
            f'{max(paired):.3f}; parameter runs {min(param):.4f}-{max(param):.4f} m.\n')


def main(argv=None) -> int:
    """Run the parameter reference and the sampled paths, print and write the table."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--seeds', type=int, default=5)
    p.add_argument('--live', type=int, default=3, metavar='PAIRS')
    p.add_argument('--hogs', type=int, nargs='+', default=[0], metavar='N')
    p.add_argument('--domain', type=int, default=random.SystemRandom().randint(140, 220))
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
    cmd = (f'python bench/bench_path.py --seeds {args.seeds} --live {args.live}'
           + (f' --hogs {" ".join(map(str, args.hogs))}' if args.live else ''))
    text = (f'Offline: tracking RMSE of the paper sinusoid from parameters and as a timed '
            f'path, {args.seeds} seeds, t >= {sc.steady_from_s:g} s of {sc.duration_s:g} s '
            f'(`{cmd}`; {time.process_time() - cpu0:.0f} CPU-s offline).\n\n'
            + '\n'.join(lines) + '\n')
    if args.live:
        text += (f'\nLive over DDS, {args.live} pairs of runs per hog count (a timed path, a '
                 f'pose every 0.1 s, then the sinusoid from parameters), RMSE over '
                 f'[10 s, 20 s] after the receipt (the first measurement for parameters); '
                 f'2 cores, shared with other work:\n\n'
                 + live_table(args.live, args.hogs, args.domain))
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'path.md').write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
