"""
Live-loop bench: ``ipid_run`` over DDS beside N CPU hogs; rate, timing, CPU, live vs offline.

Usage::

    python bench/bench_live.py [SCENARIO] [--hogs 0 2] [--runs 3] [--duration 20]
        [--offline-seeds 5] [--repo DIR] [--domains LO HI]

For each hog count N, N CPU-bound processes (``HOG``: a busy loop that ends with the bench)
run beside ``ipid_run`` (recording, as ``make run`` does) for ``--runs`` runs with seeds
``SEED + i``, each in its own
random ROS_DOMAIN_ID (140-229; ``--domains LO HI`` another range). The CPU share of every
process of the run (CPU-seconds per wall-second, utime + stime from ``/proc/<pid>/stat``) is
measured from the first progress line (t = 1 s) to the last but one, i.e. over the live
phase. ``--repo DIR`` runs another
checkout's ``ipid_run`` (to compare before and after). The table goes to stdout and to
``bench/results/live.md`` (``--results`` another file), each run's output (metrics.json, logs,
bag) under ``runs/bench_live/``.
"""
from __future__ import annotations

import argparse
from datetime import datetime, timezone
import json
import os
from pathlib import Path
import platform
import random
import shutil
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results'

NOTES = """\
Columns: hogs = CPU-bound processes beside the run; CPU = CPU-seconds per wall-second of each
process of the run (utime + stime from /proc) over its live phase (t = 1 s to the end);
rate and period jitter (|period - 10 ms|) from the `ipid/u` stamps (the step times);
transport = receipt of `odom` by another process minus its stamp (the sample time); command =
receipt of `ipid/u` minus its stamp (step time -> a Twist published in the same tick reaches
another process, the recorder's receipt); sim->ctrl->sim = sample time of the measurement a
step used -> that step's command received (measurement waiting for the tick + step +
transport).

What mattered to get the live loop to the offline figures (measured while developing):

- The core must not see epoch times: at 1.8e9 s, `t + 1e-12 == t`, and the controller's
  applied-command lookup (`Controller.commands.value_at`, an `observer.InputHistory` of the
  applied (v, omega), used by the fused heading to flip the velocity direction when v < 0)
  then returns zero: the heading estimate drifted whenever the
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


HZ = os.sysconf('SC_CLK_TCK')
ROLES = (('ipid_run', 'ipid_controller.run'), ('recorder', 'bag.cli'),
         ('controller', 'controller_node'), ('simulator', 'sim_node'))


def _ms(x: float) -> str:
    return f'{x * 1e3:.2f}'


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of ``pid`` so far; nan if it is gone."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    return (int(fields[11]) + int(fields[12])) / HZ


def _family(pid: int) -> dict[str, int]:
    """Return the run's processes by role: ipid_run and its children."""
    found = {'ipid_run': pid}
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            ppid = int(stat.read_text().rsplit(')', 1)[1].split()[1])
            if ppid != pid:
                continue
            cmd = (stat.parent / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except (OSError, ValueError):
            continue
        for role, key in ROLES[1:]:
            if key in cmd:
                found[role] = int(stat.parent.name)
    return found


def run_once(scenario: Path, duration: float, seed: int, offline_seeds: int, out: Path,
             repo: Path, domains: tuple[int, int] = (140, 229)) -> dict:
    """One ``ipid_run``; return its metrics.json plus ``cpu`` (share per process)."""
    domain = random.SystemRandom().randint(*domains)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1',
               PYTHONPATH=os.pathsep.join([str(repo)] + [
                   p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
    if out.exists():
        shutil.rmtree(out)
    cmd = [sys.executable, '-m', 'ipid_controller.run', str(scenario), '--duration',
           str(duration), '--seed', str(seed), '--out', str(out), '--domain-id', str(domain),
           '--offline-seeds', str(offline_seeds)]
    proc = subprocess.Popen(cmd, env=env, cwd=repo, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    start = end = None
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith('t='):
            t = float(line.split()[0][2:] or line.split()[1])
            if start is None:
                fam = _family(proc.pid)
                start = (time.monotonic(), {r: _cpu_s(p) for r, p in fam.items()})
            elif t <= duration - 1.0 + 1e-6:
                end = (time.monotonic(), {r: _cpu_s(p) for r, p in fam.items()})
    proc.wait()
    if proc.returncode != 0:
        raise SystemExit(f'bench_live: run failed: {"".join(lines[-5:]).strip()}')
    doc = json.loads((out / 'metrics.json').read_text())
    if start and end and end[0] > start[0]:
        wall = end[0] - start[0]
        doc['cpu'] = {r: (end[1][r] - start[1][r]) / wall for r in start[1]}
        doc['cpu']['total'] = sum(doc['cpu'].values())
        doc['cpu_window_s'] = wall
    else:
        doc['cpu'] = {}
    return doc


#: a CPU-bound process that ends with this bench (a killed bench left its hogs spinning)
HOG = ('import os\np = os.getppid()\n'
       'while os.getppid() == p:\n    for _ in range(10 ** 6):\n        pass')


def _hogs(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, '-c', HOG]) for _ in range(n)]


def table(rows: list[dict]) -> str:
    """Markdown table of the runs."""
    head = ('| hogs | run | seed | rate (Hz) | jitter p50 / p99 (ms) | max period (ms) | '
            'transport p50 / p99 (ms) | command p50 / p99 (ms) | sim->ctrl->sim p50 / p99 '
            '(ms) | CPU ipid_run / recorder / controller / simulator / total (cores) | '
            'live RMSE (m) | offline RMSE same seed (m) | offline mean (m) | '
            'live / offline mean |')
    lines = [head, '|' + '|'.join(['---'] * (head.count('|') - 1)) + '|']
    for m in rows:
        s = m['runs'][0]
        cpu = m.get('cpu', {})
        cpu_text = ' / '.join(f'{cpu[r]:.3f}' if r in cpu else '-'
                              for r in ('ipid_run', 'recorder', 'controller', 'simulator',
                                        'total'))
        lat = m['latency_s']
        off_mean = m['offline_seeds']['mean_rmse_m']
        lines.append(
            f'| {m["hogs"]} | {m["run"]} | {s["seed"]} | {m["rate_hz"]:.2f} | '
            f'{_ms(m["jitter_p50_s"])} / '
            f'{_ms(m["jitter_p99_s"])} | {_ms(s["live"]["period_s"]["max"])} | '
            f'{_ms(lat["transport"]["p50"])} / {_ms(lat["transport"]["p99"])} | '
            f'{_ms(lat["command"]["p50"])} / {_ms(lat["command"]["p99"])} | '
            f'{_ms(lat["loop"]["p50"])} / {_ms(lat["loop"]["p99"])} | {cpu_text} | '
            f'{s["rmse_m"]:.4f} | {m["offline"]["rmse_m"]:.4f} | {off_mean:.4f} | '
            f'{s["rmse_m"] / off_mean:.2f} |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the bench; return the exit code."""
    p = argparse.ArgumentParser(prog='bench_live', description=__doc__.strip().splitlines()[0])
    p.add_argument('scenario', nargs='?', default=str(REPO / 'config' / 'paper_tracking.yaml'))
    p.add_argument('--runs', type=int, default=3)
    p.add_argument('--hogs', type=int, nargs='+', default=[0], metavar='N',
                   help='CPU-bound processes beside the run (one block of runs per value)')
    p.add_argument('--duration', type=float, default=20.0)
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--offline-seeds', type=int, default=5)
    p.add_argument('--repo', default=str(REPO), help='checkout whose ipid_run to run')
    p.add_argument('--results', default=str(RESULTS / 'live.md'), help='table file')
    p.add_argument('--domains', type=int, nargs=2, default=[140, 229], metavar=('LO', 'HI'),
                   help='range of the random ROS_DOMAIN_ID of each run (default 140 229)')
    args = p.parse_args(argv)
    scenario = Path(args.scenario).resolve()
    repo = Path(args.repo).resolve()
    runs_dir = REPO / 'runs' / 'bench_live'
    rows = []
    for n_hogs in args.hogs:
        hogs = _hogs(n_hogs)
        try:
            for i in range(args.runs):
                out = runs_dir / f'hogs{n_hogs}_run{i + 1}'
                row = run_once(scenario, args.duration, args.seed + i, args.offline_seeds,
                               out, repo, tuple(args.domains))
                row['hogs'], row['run'] = n_hogs, i + 1
                rows.append(row)
                cpu = row['cpu'].get('total', float('nan'))
                print(f'hogs {n_hogs} run {i + 1}: {row["rate_hz"]:.2f} Hz, live RMSE '
                      f'{row["runs"][0]["rmse_m"]:.4f} m, CPU {cpu:.3f} cores', flush=True)
        finally:
            for h in hogs:
                h.kill()
                h.wait()
    lm = [r['loop'] for r in rows]
    text = '\n'.join([
        '# Live loop over DDS (bench/bench_live.py)',
        '',
        f'{datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}, {platform.node()}, '
        f'{os.cpu_count()} CPUs (shared with other work unless said otherwise), Python '
        f'{platform.python_version()}, ipid_run of `{repo}`; scenario '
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
    results = Path(args.results)
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(text, encoding='utf-8')
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
