"""
``ipid_offline``: run a scenario file through the offline closed loop.

Writes ``OUT/metrics.json`` (per seed ``seed``, ``rmse_m``, ``max_error_m``,
``final_error_m``, ``final_speed_mps``, ``control_effort``, and their means) and the figures of
the first seed (the paper's Figs. 2-13 and the XY path) as PNG.
"""
from __future__ import annotations

import argparse
from datetime import datetime
import gc
import json
import math
import os
from pathlib import Path
import sys
import time
from typing import Optional

# Before numpy is first imported (by .core): its BLAS would start a thread per core, which
# costs start-up CPU time (about 0.1 CPU s of a 2 s run here) and serves nothing, the runs
# are vectorised over small arrays. A value the user set is kept.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

# The imports below (numpy, yaml, the package) create some 20 000 objects that live as long
# as the process. The cyclic collector's 50-odd passes over them while they are created free
# nothing, and every full collection after them (those at the interpreter's exit among them)
# would walk them all again: the collector is off during the imports, then they are frozen
# (``gc.freeze``: never collected, never walked) and it is on again for what comes after.
# About 25 ms of CPU here, 2-3 % of a 40-seed run (bench/bench_startup.py).
_GC_WAS_ON = gc.isenabled()
gc.disable()
try:
    from .core.batch import BatchRun, run_many  # noqa: E402
    from .core.closed_loop import LoopModel, metrics, summarize  # noqa: E402
    from .core.controller import PRESETS  # noqa: E402
    from .core.errors import ConfigError  # noqa: E402
    from .core.params import MAX_DURATION_S, MAX_SEED  # noqa: E402
    from .core.scenario import load_scenario, parse_overrides  # noqa: E402
finally:
    gc.freeze()
    if _GC_WAS_ON:
        gc.enable()

PROG = 'ipid_offline'
MAX_SEEDS = 1000
MAX_LATENCY_MS = 1000.0
#: Exit codes of every executable of the package: bad input or usage (argparse's), a failed
#: run, an interrupt.
EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED = 2, 1, 130


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line interface."""
    p = argparse.ArgumentParser(
        prog=PROG, description='Run a scenario (ROS 2 parameter file with '
        'sim_unicycle / ipid_controller sections) through the offline closed loop and write '
        'metrics.json and the paper-style figures.')
    p.add_argument('scenario', help='scenario file, e.g. config/paper_tracking.yaml')
    p.add_argument('--seeds', type=int, default=1,
                   help=f'number of seeds (default 1, at most {MAX_SEEDS})')
    p.add_argument('--first-seed', '--seed', dest='seed', type=int, default=None,
                   metavar='S', help='first seed, >= 0: runs seeds S .. S+N-1 (default: the '
                   'scenario ipid_offline.seed, else sim_unicycle noise.seed, else 0)')
    p.add_argument('--duration', type=float, default=None,
                   help='run length in s, at most 3600 (default: the scenario duration_s, '
                   'else 20)')
    p.add_argument('--controller', default=None, choices=sorted(PRESETS),
                   help="controller preset, in place of the scenario's controller.preset: "
                   "its values are defaults the scenario's own keys and -p override "
                   "(paper = the paper's literal recipe)")
    p.add_argument('--latency-ms', type=float, default=None,
                   help='command latency of the simulated loop in ms, at most 1000 (also told '
                   'to the controller as delay.command_s unless the preset is paper)')
    p.add_argument('-p', '--param', action='append', default=[], metavar='NAME=VALUE',
                   help='override one ipid_controller parameter (over the preset and the '
                   'file), VALUE as YAML, e.g. -p gains.k1=50.0; repeatable')
    p.add_argument('--out', default=None,
                   help='output directory (default runs/offline-SCENARIO-PRESET-TIME); an '
                   'existing non-empty one only with --force')
    p.add_argument('--force', action='store_true',
                   help='write into an existing non-empty --out (replacing its results)')
    p.add_argument('--no-figures', action='store_true', help='write metrics.json only')
    return p


def main(argv: Optional[list[str]] = None) -> int:
    """Entry point; returns the exit code (2 bad input, 1 failed run, 130 interrupted)."""
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except ConfigError as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f'{PROG}: cannot write the results: {exc.strerror or exc}'
              + (f' ({exc.filename})' if exc.filename else ''), file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED


def check_output_dir(out: Path, force: bool = False) -> None:
    """
    Check, before any work, that results can be written into ``out``; create nothing.

    Raises
    ------
    ConfigError
        If ``out`` (or a parent) is a file, ``out`` is a non-empty directory and not
        ``force``, or the place cannot be written (probed by creating and removing a file).

    """
    if out.exists():
        if not out.is_dir():
            raise ConfigError(f'--out {out}: exists and is not a directory')
        if any(out.iterdir()) and not force:
            raise ConfigError(f'--out {out}: exists and is not empty, not replacing an earlier '
                              'result (give another --out, or --force)')
    created = []
    parent = out
    while not parent.exists():
        created.append(parent)
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f'--out {out}: {parent} is a file, not a directory')
    try:
        for d in reversed(created):
            d.mkdir()
        probe = out / f'.{PROG}-probe-{os.getpid()}'
        probe.write_bytes(b'')
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f'--out {out}: cannot write there ({exc.strerror or exc})') from None
    finally:
        for d in created:
            try:
                d.rmdir()
            except OSError:
                pass


def _number(name: str, value: Optional[float], low: float, high: float,
            low_open: bool = False) -> None:
    if value is None:
        return
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bound = f'> {low:g}' if low_open else f'>= {low:g}'
        raise ConfigError(f'{name} must be {bound} and <= {high:g}, got {value!r}')


def _run(args: argparse.Namespace) -> int:
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise ConfigError(f'--seeds must be >= 1 and <= {MAX_SEEDS}, got {args.seeds}')
    _number('--duration', args.duration, 0.0, MAX_DURATION_S, low_open=True)
    _number('--latency-ms', args.latency_ms, 0.0, MAX_LATENCY_MS)
    sc = load_scenario(args.scenario)
    first = args.seed if args.seed is not None else sc.seed
    if not 0 <= first <= MAX_SEED - args.seeds + 1:
        raise ConfigError(f'--seed must be >= 0 and <= {MAX_SEED - args.seeds + 1} with '
                          f'--seeds {args.seeds}, got {first}')
    duration = args.duration if args.duration is not None else sc.duration_s
    steady = min(sc.steady_from_s, 0.5 * duration)
    loop = dict(sc.loop)
    overrides = parse_overrides(args.param)
    setup = sc.controller_setup(args.controller, overrides)
    if args.latency_ms is not None:
        loop['cmd_latency_s'] = args.latency_ms / 1000.0
        if setup.preset != 'paper':
            setup = sc.controller_setup(args.controller, {
                'delay.command_s': args.latency_ms / 1000.0, **overrides})
    loop_model = LoopModel.from_dict(loop)
    on_arrival = setup.stamps_on_arrival(bool(sc.sim.get('publish_clock', False)))
    name = setup.preset or 'default'
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    out = Path(args.out or f'runs/offline-{Path(args.scenario).stem}-{name}-{stamp}')
    check_output_dir(out, args.force)
    runs = []
    t0 = time.monotonic()
    # every seed at once on the batch engine where it supports the configuration
    results = run_many([BatchRun(setup.flat, sc.sim, first + k, loop_model,
                                 stamp_on_arrival=on_arrival) for k in range(args.seeds)],
                       duration, log=lambda why: print(f'{PROG}: {why}', file=sys.stderr))
    for k, res in enumerate(results):
        seed = first + k
        m = {'seed': seed, **metrics(res, steady)}
        runs.append(m)
        print(f'[{k + 1}/{args.seeds}] seed {seed}: rmse {m["rmse_m"]:.4f} m, final error '
              f'{m["final_error_m"]:.4f} m, final |v| {m["final_speed_mps"]:.4f} m/s '
              f'({time.monotonic() - t0:.1f} s)', file=sys.stderr)
        if k == 0 and not args.no_figures:
            from .plots import write_figures
            out.mkdir(parents=True, exist_ok=True)
            stab = setup.flat.get('reference.type') == 'point'
            write_figures(res, out, title=f'{Path(args.scenario).stem}, {name}, seed {seed}',
                          stabilization=stab)
    summary = {'scenario': str(args.scenario), 'controller': name, 'duration_s': duration,
               'steady_from_s': steady, 'loop': loop_model.__dict__,
               'measurement_stamp': 'arrival' if on_arrival else 'sample',
               **summarize(runs)}
    out.mkdir(parents=True, exist_ok=True)
    (out / 'metrics.json').write_text(json.dumps(summary, indent=2) + '\n')
    print(f'mean over {args.seeds} seed(s): rmse {summary["mean_rmse_m"]:.4f} m, final error '
          f'{summary["mean_final_error_m"]:.4f} m, final |v| '
          f'{summary["mean_final_speed_mps"]:.4f} m/s -> {out}/metrics.json')
    return 0


if __name__ == '__main__':
    sys.exit(main())
