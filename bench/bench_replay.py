"""
Replay bench: how closely a controller fed a recorded run repeats its live commands.

Usage::

    python bench/bench_replay.py [--bag BAG] [--duration 20] [--no-dds]

Without ``--bag`` it records one live run with ``ipid_run`` (default scenario) under
``runs/bench_replay/``. Then, on that bag:

1. offline (the controller core, ``ipid_bag rerun`` machinery): the recorded step calls with
   small perturbations of their inputs: the step times moved by Gaussian jitter, one step time
   moved by 1 us, one step without its measurement (as if it came late), the whole run shifted by
   5 ms (times and stamps alike: float rounding only);
2. over DDS (unless ``--no-dds``): a fresh ``ipid_controller`` node (sim time, ``odom``) fed
   the bag by ``ipid_bag play --lockstep``, and by a plain timed ``ipid_bag play --clock 1000``
   of ``/odom`` (the recorded sample stamps, the player's own timing).

For each: the RMS difference of the commands (omega, v) to the recorded ones, relative to
their RMS, over the first 1 s, 4 s and the whole run after the first measurement. The table
goes to stdout and to ``bench/results/replay.md``.
"""
from __future__ import annotations

import argparse
import dataclasses
from datetime import datetime, timezone
import os
from pathlib import Path
import platform
import random
import subprocess
import sys
import time
from typing import Callable, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results'
HORIZONS = (1.0, 4.0, None)

NOTES = """\
Relative difference = RMS(replayed - recorded) / RMS(recorded) of omega and v, over the steps
from the first measurement to the horizon. 0 means bit-identical commands.

With the robot out of the loop, the i-PID repeats its live commands only if it gets exactly its
live inputs: v is integrated from xi, and the F estimate is built from the controller's own
past inputs, so a difference in one step is not corrected by the robot's response and grows
over the run. Moving the step times by microseconds is enough (rows 1-3). A plain timed replay
has its own step times and its own arrival order of the measurements, so its commands drift
away from the live ones within a few seconds. `ipid_bag play --lockstep` hands the node its
recorded step times (on /clock) and measurements (on /odom, with their stamps) one step at a
time, and the node repeats the live commands exactly.
"""


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + [p for p in env.get(
        'PYTHONPATH', '').split(os.pathsep) if p])
    return env


def record_run(out: Path, duration: float) -> Path:
    """Record one live run with ``ipid_run``; return its bag."""
    cmd = [sys.executable, '-m', 'ipid_controller.run', '--out', str(out), '--duration',
           str(duration), '--offline-seeds', '1', '--quiet',
           '--domain-id', str(random.SystemRandom().randint(100, 230))]
    print(f'recording a live run: {" ".join(cmd[1:])}', file=sys.stderr, flush=True)
    subprocess.run(cmd, check=True, env=_env(0))
    return out / 'bag'


class Recording:
    """The recorded step calls of a bag, its parameters and recorded commands."""

    def __init__(self, bag: Path) -> None:
        from ipid_controller.bag import rerun
        from ipid_controller.bag.reader import BagReader

        with BagReader(bag) as reader:
            self.steps = rerun.recorded_steps(reader)
        flat, _source = rerun.find_recorded_params(bag)
        self.config, _flat = rerun.build_config(flat)
        self.ticks = self.steps.ticks
        self.t = np.array([k.t for k in self.ticks])
        self.t0 = next(k.t for k in self.ticks if k.measurement is not None)
        self.recorded = np.array([k.recorded_u if k.recorded_u is not None
                                  else (np.nan,) * 3 for k in self.ticks])

    def run(self, ticks: list) -> np.ndarray:
        """Commands (xi, omega, v) of a fresh controller stepped through ``ticks``."""
        from ipid_controller.core.controller import Controller

        controller = Controller(self.config)
        return np.array([[o.xi, o.omega, o.v] for o in
                         (controller.step(k.t, k.measurement) for k in ticks)])

    def relative(self, new: np.ndarray, horizon: Optional[float]) -> tuple[float, float]:
        """Relative RMS difference of (omega, v) to the recorded commands up to ``horizon``."""
        m = (self.t >= self.t0) & np.all(np.isfinite(self.recorded), axis=1)
        if horizon is not None:
            m &= self.t < self.t0 + horizon
        m &= np.all(np.isfinite(new), axis=1)  # a replay with steps of its own may end early
        d = new[m] - self.recorded[m]
        out = []
        for j in (1, 2):
            scale = float(np.sqrt(np.mean(self.recorded[m, j] ** 2)))
            out.append(float(np.sqrt(np.mean(d[:, j] ** 2))) / scale if scale > 0 else np.nan)
        return out[0], out[1]


def offline_cases(rec: Recording, seed: int) -> list[tuple[str, Callable[[], list]]]:
    """Perturbed step sequences: (label, builder)."""
    rng = np.random.default_rng(seed)
    ticks = rec.ticks
    first = next(i for i, k in enumerate(ticks) if k.measurement is not None)

    def jitter(sigma: float) -> list:
        return [dataclasses.replace(k, t=k.t + float(rng.normal(0.0, sigma))) for k in ticks]

    def one_step(dt: float) -> list:
        out = list(ticks)
        i = first + 50
        out[i] = dataclasses.replace(out[i], t=out[i].t + dt)
        return out

    def dropped_measurement() -> list:
        out = list(ticks)
        i = next(i for i in range(first + 50, len(out)) if out[i].measurement is not None)
        out[i] = dataclasses.replace(out[i], measurement=None)
        return out

    def shifted(delta: float) -> list:
        out = []
        for k in ticks:
            m = k.measurement
            if m is not None:
                m = m._replace(stamp=m.stamp + delta)
            out.append(dataclasses.replace(k, t=k.t + delta, measurement=m))
        return out

    return [('step times + N(0, 1 us)', lambda: jitter(1e-6)),
            ('step times + N(0, 10 us)', lambda: jitter(1e-5)),
            ('one step time + 1 us', lambda: one_step(1e-6)),
            ('one measurement missing (the step after 0.5 s)', dropped_measurement),
            ('whole run shifted by 5 ms', lambda: shifted(5e-3))]


def _start_controller(bag: Path, env: dict[str, str], log: Path) -> subprocess.Popen:
    scenario = next(p for p in sorted(bag.parent.glob('*.yaml')) if p.name != 'metadata.yaml')
    return subprocess.Popen(
        [sys.executable, '-m', 'ipid_controller.controller_node', '--ros-args',
         '--params-file', str(scenario), '-p', 'use_sim_time:=true',
         '-p', 'measurement.type:=odom'],
        env=env, stdout=log.open('wb'), stderr=subprocess.STDOUT)


def _stop(proc: subprocess.Popen) -> None:
    from ipid_controller.bag.recorder import stop_recorder_process

    stop_recorder_process(proc)


def dds_lockstep(bag: Path, rec: Recording, work: Path) -> np.ndarray:
    """Replayed commands of a fresh node fed by ``ipid_bag play --lockstep`` (in process)."""
    domain = random.SystemRandom().randint(100, 230)
    env = _env(domain)
    controller = _start_controller(bag, env, work / 'lockstep_controller.log')
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from ipid_controller.bag.lockstep import LockstepPlayer

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=domain)
    node = player = None
    try:
        node = Node('bench_replay_player', context=context)
        player = LockstepPlayer(node, bag)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        player.wait_for_controller(executor, 30.0)
        result = player.play(executor)
        print(f'lockstep: {result}', file=sys.stderr)
    finally:
        if player is not None:
            player.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        _stop(controller)
    return np.array([result.replayed_u.get(k.stamp_ns, (np.nan,) * 3) for k in rec.ticks])


def _plain_start_offset(bag: Path, rec: Recording) -> float:
    """Seconds of bag time to skip so that the first /odom played is the live first sample."""
    from ipid_controller.bag.reader import BagReader, decode
    from ipid_controller.bag.rerun import stamp_ns

    first = next(k.measurement_stamp_ns for k in rec.ticks if k.measurement is not None)
    with BagReader(bag) as reader:
        for message in reader.messages(['/odom']):
            # the simulator stamps /pose (DDS write time) and /odom (sample time) in one tick
            if stamp_ns(decode(message).header.stamp) >= first - 2_000_000:
                return max(0.0, (message.log_time_ns - reader.start_ns - 1000) / 1e9)
    msg = f'{bag}: no /odom at or after the first measurement'
    raise SystemExit(msg)


def dds_plain(bag: Path, rec: Recording, work: Path) -> tuple[np.ndarray, float]:
    """
    Commands of a fresh node fed by a plain timed ``ipid_bag play --clock 1000 --topics /odom``.

    Played from the live controller's first sample on, so both start their reference at the
    same measurement; step k after the first measurement is compared with recorded step k.
    Returns the aligned commands and the offset used.
    """
    from ipid_controller.bag.reader import BagReader
    from ipid_controller.bag.rerun import recorded_steps

    env = _env(random.SystemRandom().randint(100, 230))
    out = work / f'plain_{datetime.now(timezone.utc).strftime("%H%M%S")}'
    offset = _plain_start_offset(bag, rec)
    controller = _start_controller(bag, env, work / 'plain_controller.log')
    recorder = None
    try:
        recorder = subprocess.Popen(
            [sys.executable, '-m', 'ipid_controller.bag.cli', 'record', '-o', str(out),
             '--use-sim-time', '-q', '--', '/ipid/u', '/ipid/measurement'], env=env)
        subprocess.run(
            [sys.executable, '-m', 'ipid_controller.bag.cli', 'play', str(bag), '--topics',
             '/odom', '--clock', '1000', '--start-offset', f'{offset:.9f}',
             '--wait-for-subscribers', '20', '--delay', '2', '-q'], env=env, check=True)
        time.sleep(0.5)
    finally:
        _stop(controller)
        if recorder is not None:
            _stop(recorder)
    with BagReader(out) as reader:
        replay = recorded_steps(reader).ticks
    new = np.full_like(rec.recorded, np.nan)
    i0 = next(i for i, k in enumerate(replay) if k.measurement is not None)
    j0 = next(j for j, k in enumerate(rec.ticks) if k.measurement is not None)
    for i in range(i0, len(replay)):
        j = j0 + i - i0
        if j < len(new) and replay[i].recorded_u is not None:
            new[j] = replay[i].recorded_u
    return new, offset


def main(argv: Optional[list[str]] = None) -> int:
    """Run the bench; print and write the table."""
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--bag', type=Path, help='bag of an ipid_run (default: record one)')
    ap.add_argument('--duration', type=float, default=20.0, help='length of the recorded run')
    ap.add_argument('--no-dds', action='store_true', help='only the offline perturbations')
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args(argv)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    work = REPO / 'runs' / 'bench_replay'
    bag = args.bag
    if bag is None:
        stamp = datetime.now(timezone.utc).strftime('%Y%m%d-%H%M%S')
        bag = record_run(work / stamp, args.duration)
    work = bag.parent
    rec = Recording(bag)
    rows = []
    for label, build in offline_cases(rec, args.seed):
        print(f'offline: {label}', file=sys.stderr, flush=True)
        rows.append(('core', label, rec.run(build())))
    if not args.no_dds:
        print('DDS: lockstep play', file=sys.stderr, flush=True)
        rows.append(('node', 'ipid_bag play --lockstep', dds_lockstep(bag, rec, work)))
        print('DDS: plain play --clock 1000', file=sys.stderr, flush=True)
        plain, offset = dds_plain(bag, rec, work)
        rows.append(('node', f'ipid_bag play --clock 1000 --topics /odom --start-offset '
                             f'{offset:.3f}', plain))
    span = rec.t[-1] - rec.t0
    head = ('| replay | perturbation | omega 1 s | v 1 s | omega 4 s | v 4 s | '
            f'omega {span:.0f} s | v {span:.0f} s |')
    lines = [head, '|' + '---|' * 8]
    for where, label, new in rows:
        cells = []
        for h in HORIZONS:
            w, v = rec.relative(new, h)
            cells += [f'{w:.2g}', f'{v:.2g}']
        lines.append(f'| {where} | {label} | ' + ' | '.join(cells) + ' |')
    table = '\n'.join(lines)
    print(table)
    RESULTS.mkdir(parents=True, exist_ok=True)
    command = ' '.join(['python', 'bench/bench_replay.py'] + list(argv or sys.argv[1:]))
    meta = (f'bag: `{bag.relative_to(REPO) if bag.is_relative_to(REPO) else bag}` '
            f'({len(rec.ticks)} steps, {rec.steps.n_measurements} with a measurement); '
            f'{platform.node()}, {os.cpu_count()} cores, '
            f'{datetime.now(timezone.utc).isoformat(timespec="seconds")}; '
            f'command: `{command}`')
    (RESULTS / 'replay.md').write_text(f'# Replay of a recorded run\n\n{meta}\n\n{table}\n\n'
                                       f'{NOTES}')
    print(f'wrote {RESULTS / "replay.md"}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
