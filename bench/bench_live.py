"""
Live-loop bench: ``ipid_run`` N times over DDS; rate, jitter, latency, live vs offline RMSE.

Usage::

    python bench/bench_live.py [SCENARIO] [--runs 3] [--duration 20] [--offline-seeds 5]

Each run uses its own random ROS_DOMAIN_ID (100-230) and seed ``SEED + i``; the table goes to
stdout and to ``bench/results/live.md``, each run's output (metrics.json, logs, live.npz)
under ``runs/bench_live/``.
"""
from __future__ import annotations

import argparse
from datetime import datetime, timezone
import json
import os
from pathlib import Path
import platform
import random
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results'

NOTES = """\
Columns: rate and period jitter (|period - 10 ms|) from the `ipid/u` stamps (the step times);
transport = receipt of `odom` by another process minus its stamp (the sample time); command =
receipt of `ipid/u` minus its stamp (step time -> a Twist published in the same tick reaches
another process); sim->ctrl->sim = sample time of the measurement a step used -> that step's
command received (measurement waiting for the tick + step + transport). All best-effort
subscriptions, as the nodes use.

What mattered to get the live loop to the offline figures (measured while developing):

- The core must not see epoch times: at 1.8e9 s, `t + 1e-12 == t`, and the controller's
  applied-command lookup (`Controller._applied`, used by the fused heading to flip the
  velocity direction when v < 0) then returns zero: the heading estimate drifted whenever the
  robot reversed and the live loop diverged (RMSE 0.3-10 m). The node now passes times
  relative to an integer `time_origin` (as the offline loop, which starts at 0).
- Pose2D stamped on receipt carries the executor's scheduling jitter into the estimates: about
  1.4 x the offline RMSE on a loaded machine; stamping with the DDS source timestamp (the
  simulator's write time) brought it to 0.8-1.2 x. Offline, an exponential 3 ms arrival jitter
  reproduces the +15 %.
- A reliable `cmd_vel` reader holds every later command while a lost sample is repaired:
  command latency p99 went to 210 ms and the RMSE to 0.046 m in one run; the simulator's
  `cmd_vel` subscription is best effort.
- CPU starvation by other processes on this 2-core machine (load average 3) still shows: one
  run with 0.6 s of 20-40 ms periods and measurement gaps gave 0.066 m (offline 0.026 m).
"""


def _ms(x: float) -> str:
    return f'{x * 1e3:.2f}'


def run_once(scenario: Path, duration: float, seed: int, offline_seeds: int, out: Path
             ) -> dict:
    """One ``ipid_run``; return its metrics.json."""
    domain = random.SystemRandom().randint(100, 230)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=os.pathsep.join([str(REPO)] + [
                   p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
    cmd = [sys.executable, '-m', 'ipid_controller.run', str(scenario), '--duration',
           str(duration), '--seed', str(seed), '--out', str(out), '--no-record', '--quiet',
           '--domain-id', str(domain), '--offline-seeds', str(offline_seeds)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f'bench_live: run failed: {(res.stderr or res.stdout).strip()}')
    return json.loads((out / 'metrics.json').read_text())


def table(rows: list[dict]) -> str:
    """Markdown table of the runs."""
    head = ('| run | seed | rate (Hz) | jitter p50 / p99 (ms) | max period (ms) | '
            'transport p50 / p99 (ms) | command p50 / p99 (ms) | sim->ctrl->sim p50 / p99 '
            '(ms) | live RMSE (m) | offline RMSE same seed (m) | offline mean (m) | '
            'live / offline mean |')
    lines = [head, '|' + '|'.join(['---'] * (head.count('|') - 1)) + '|']
    for i, m in enumerate(rows, 1):
        s = m['runs'][0]
        lat = m['latency_s']
        off_mean = m['offline_seeds']['mean_rmse_m']
        lines.append(
            f'| {i} | {s["seed"]} | {m["rate_hz"]:.2f} | {_ms(m["jitter_p50_s"])} / '
            f'{_ms(m["jitter_p99_s"])} | {_ms(s["live"]["period_s"]["max"])} | '
            f'{_ms(lat["transport"]["p50"])} / {_ms(lat["transport"]["p99"])} | '
            f'{_ms(lat["command"]["p50"])} / {_ms(lat["command"]["p99"])} | '
            f'{_ms(lat["loop"]["p50"])} / {_ms(lat["loop"]["p99"])} | '
            f'{s["rmse_m"]:.4f} | {m["offline"]["rmse_m"]:.4f} | {off_mean:.4f} | '
            f'{s["rmse_m"] / off_mean:.2f} |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the bench; return the exit code."""
    p = argparse.ArgumentParser(prog='bench_live', description=__doc__.strip().splitlines()[0])
    p.add_argument('scenario', nargs='?', default=str(REPO / 'config' / 'paper_tracking.yaml'))
    p.add_argument('--runs', type=int, default=3)
    p.add_argument('--duration', type=float, default=20.0)
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--offline-seeds', type=int, default=5)
    args = p.parse_args(argv)
    scenario = Path(args.scenario)
    runs_dir = REPO / 'runs' / 'bench_live'
    rows = []
    for i in range(args.runs):
        out = runs_dir / f'run{i + 1}'
        rows.append(run_once(scenario, args.duration, args.seed + i, args.offline_seeds, out))
        print(f'run {i + 1}: live RMSE {rows[-1]["runs"][0]["rmse_m"]:.4f} m', flush=True)
    lm = [r['loop'] for r in rows]
    text = '\n'.join([
        '# Live loop over DDS (bench/bench_live.py)',
        '',
        f'{datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}, {platform.node()}, '
        f'{os.cpu_count()} CPUs, Python {platform.python_version()}; scenario '
        f'`{scenario.name}`, {args.duration:g} s per run, steady-state RMSE of the true '
        f'position over t >= {rows[0]["steady_from_s"]:g} s. Offline: `run_closed_loop` with '
        'the LoopModel fitted to each live run (transport '
        + ', '.join(_ms(m['transport_s']) for m in lm) + ' ms; command '
        + ', '.join(_ms(m['cmd_latency_s']) for m in lm) + ' ms), for the same seed and the '
        f'mean over {args.offline_seeds} seeds from it.',
        '',
        'Command: `python bench/bench_live.py ' + ' '.join(argv or sys.argv[1:]) + '`',
        '',
        table(rows),
        '',
        NOTES,
    ])
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / 'live.md').write_text(text, encoding='utf-8')
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
