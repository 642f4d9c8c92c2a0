"""
``ipid_offline``: run a scenario file through the offline closed loop.

Writes ``OUT/metrics.json`` (per seed ``seed``, ``rmse_m``, ``max_error_m``,
``final_error_m``, ``final_speed_mps``, ``control_effort``, and their means) and the figures of
the first seed (the paper's Figs. 2-13 and the XY path) as PNG.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
import time
from typing import Optional

import yaml

from .core.batch import BatchRun, run_many
from .core.closed_loop import LoopModel, metrics, summarize
from .core.controller import PRESETS
from .core.errors import ConfigError
from .core.scenario import load_scenario


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line interface."""
    p = argparse.ArgumentParser(
        prog='ipid_offline', description='Run a scenario (ROS 2 parameter file with '
        'sim_unicycle / ipid_controller sections) through the offline closed loop and write '
        'metrics.json and the paper-style figures.')
    p.add_argument('scenario', help='scenario file, e.g. config/paper_tracking.yaml')
    p.add_argument('--seeds', type=int, default=1, help='number of seeds (default 1)')
    p.add_argument('--first-seed', '--seed', dest='seed', type=int, default=None,
                   metavar='S', help='first seed: runs seeds S .. S+N-1 (default: the scenario '
                   'noise.seed, else 0)')
    p.add_argument('--duration', type=float, default=None,
                   help='run length in s (default: the scenario duration_s, else 20)')
    p.add_argument('--controller', default=None, choices=sorted(PRESETS),
                   help='controller preset applied over the scenario settings '
                   "(paper = the paper's literal recipe)")
    p.add_argument('--latency-ms', type=float, default=None,
                   help='command latency of the simulated loop in ms (also told to the '
                   'controller as delay.command_s unless the preset is paper)')
    p.add_argument('-p', '--param', action='append', default=[], metavar='NAME=VALUE',
                   help='override one ipid_controller parameter (after the preset), VALUE as '
                   'YAML, e.g. -p gains.k1=50.0; repeatable')
    p.add_argument('--out', default=None, help='output directory (default runs/offline-...)')
    p.add_argument('--no-figures', action='store_true', help='write metrics.json only')
    return p


def main(argv: Optional[list[str]] = None) -> int:
    """Entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except ConfigError as exc:
        print(f'ipid_offline: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('ipid_offline: interrupted', file=sys.stderr)
        return 130


def _run(args: argparse.Namespace) -> int:
    if args.seeds < 1:
        raise ConfigError(f'--seeds must be >= 1, got {args.seeds}')
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f'--duration must be > 0, got {args.duration}')
    if args.latency_ms is not None and not args.latency_ms >= 0:
        raise ConfigError(f'--latency-ms must be >= 0, got {args.latency_ms}')
    sc = load_scenario(args.scenario)
    duration = args.duration if args.duration is not None else sc.duration_s
    steady = min(sc.steady_from_s, 0.5 * duration)
    loop = dict(sc.loop)
    ctrl = dict(sc.controller)
    if args.latency_ms is not None:
        loop['cmd_latency_s'] = args.latency_ms / 1000.0
        if args.controller != 'paper':
            ctrl['delay.command_s'] = args.latency_ms / 1000.0
    if args.controller is not None:
        ctrl.update(PRESETS[args.controller])
    for text in args.param:
        name, sep, value = text.partition('=')
        if not sep or not name:
            raise ConfigError(f'-p expects NAME=VALUE, got {text!r}')
        try:
            ctrl[name.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise ConfigError(f'-p {name}: value {value!r} is not valid YAML') from None
    loop_model = LoopModel.from_dict(loop)
    first = args.seed if args.seed is not None else int(sc.sim.get('noise.seed', 0))
    name = args.controller or 'default'
    out = Path(args.out or f'runs/offline-{Path(args.scenario).stem}-{name}')
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    t0 = time.monotonic()
    # every seed at once on the batch engine where it supports the configuration
    results = run_many([BatchRun(ctrl, sc.sim, first + k, loop_model)
                        for k in range(args.seeds)], duration,
                       log=lambda why: print(f'ipid_offline: {why}', file=sys.stderr))
    for k, res in enumerate(results):
        seed = first + k
        m = {'seed': seed, **metrics(res, steady)}
        runs.append(m)
        print(f'[{k + 1}/{args.seeds}] seed {seed}: rmse {m["rmse_m"]:.4f} m, final error '
              f'{m["final_error_m"]:.4f} m, final |v| {m["final_speed_mps"]:.4f} m/s '
              f'({time.monotonic() - t0:.1f} s)', file=sys.stderr)
        if k == 0 and not args.no_figures:
            from .plots import write_figures
            stab = sc.controller.get('reference.type') == 'point'
            write_figures(res, out, title=f'{Path(args.scenario).stem}, {name}, seed {seed}',
                          stabilization=stab)
    summary = {'scenario': str(args.scenario), 'controller': name, 'duration_s': duration,
               'steady_from_s': steady, 'loop': loop_model.__dict__, **summarize(runs)}
    (out / 'metrics.json').write_text(json.dumps(summary, indent=2) + '\n')
    print(f'mean over {args.seeds} seed(s): rmse {summary["mean_rmse_m"]:.4f} m, final error '
          f'{summary["mean_final_error_m"]:.4f} m, final |v| '
          f'{summary["mean_final_speed_mps"]:.4f} m/s -> {out}/metrics.json')
    return 0


if __name__ == '__main__':
    sys.exit(main())
