"""
``ipid_run``: one closed-loop run over DDS, next to the offline loop with the same latency.

Starts the ``ipid_bag`` recorder, ``ipid_controller`` and ``sim_unicycle`` (paused until the
recorder has subscribed) as separate processes on a scenario file, prints one progress line
per second, then stops the children in order (SIGTERM: the controller first, which sends its
final zero Twist; the recorder last, which closes the bag), computes the tracking metrics from
ground truth in the bag, the control rate, the period jitter and the latencies (receive times:
the recorder's), runs the offline loop (``run_closed_loop``) for the same scenario and seed
with that latency and jitter in its ``LoopModel``, and prints both side by side. While the
run goes on it takes only the newest ``ipid/u``, ``reference`` and ``ground_truth`` now and
then for the progress line (no callback per message). With ``--no-record`` the bag is a
temporary one, deleted after the metrics.

The run has a ROS domain of its own: a random one in ``RANDOM_DOMAINS`` where nothing publishes
its topics, printed on the first line, or ``--domain-id N``, refused when its topics already
have publishers there. A stray publisher that shows up during the run (another simulator or
controller on that domain) stops it with an error. The children are in process groups of their
own and die with ``ipid_run``, also on SIGKILL (``ipid_controller.supervisor``). SIGINT or
SIGTERM stop the children in order and end ``ipid_run`` with ``interrupted`` and exit status
130 (the run is incomplete; no metrics), without a traceback at any moment.

Written to ``--out DIR``: ``metrics.json`` (the keys of ``ipid_offline``: ``runs`` with per
seed ``seed``, ``rmse_m``, ``final_error_m``, ``final_speed_mps``, ... of the live run, each
with ``live`` and ``offline`` sub-dicts, ``mean_*``, ``loop`` = the offline LoopModel used;
plus rate, jitter, latency and the offline figures over ``--offline-seeds`` seeds), a copy of the
scenario file, the node logs and, when recording, the bag and its report (``report/``). An
existing non-empty ``--out`` is refused (exit 2) unless ``--force``, which first removes the
earlier run's bag, report, metrics.json and live.npz; bad input (arguments, the scenario, an
``--out`` that cannot be written) is refused before anything is created.

Layout: this module is the orchestration; ``ipid_controller.run_analysis`` holds the analysis
(no ROS: metrics from the bag, the fitted loop model, the offline prediction, the report) and
``ipid_controller.run_ros`` the ROS side (domain choice, child processes, the live phase).
"""
from __future__ import annotations

# first of all (the imports below take 0.2-1 s): a stop signal during them ends the run
# quietly (exit status 130)
if __name__ == '__main__' or __import__('os').path.basename(
        __import__('sys').argv[0]) == 'ipid_run':
    from ipid_controller.supervisor import STOP
    STOP.install()

import argparse
from datetime import datetime
import json
import math
from pathlib import Path
import shutil
import sys
from typing import NoReturn, Optional, Sequence

from ipid_controller.core.closed_loop import sim_from_params
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.params import MAX_DURATION_S, MAX_SEED
from ipid_controller.core.scenario import load_scenario
from ipid_controller.offline import check_output_dir
from ipid_controller.run_analysis import (format_report, live_metrics, loop_model_from,
                                          metrics_document, offline_prediction, RunError)
from ipid_controller.run_ros import choose_domain, PROG, RANDOM_DOMAINS, run_live
from ipid_controller.supervisor import STOP

DEFAULT_SCENARIO = 'paper_tracking.yaml'
#: What an earlier run left in its --out folder that ``--force`` removes before a new run (the
#: rest, logs and the scenario copy, is overwritten).
EARLIER_RESULTS = ('bag', 'report', 'metrics.json', 'live.npz')

__all__ = ['build_parser', 'default_scenario', 'format_report', 'live_metrics',
           'loop_model_from', 'main', 'RunError']


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise ConfigError(message)


def default_scenario() -> Path:
    """Return the installed ``config/paper_tracking.yaml``, or the source tree's."""
    try:
        from ament_index_python.packages import (get_package_share_directory,
                                                 PackageNotFoundError)
        try:
            p = Path(get_package_share_directory('ipid_controller')) / 'config'
            if (p / DEFAULT_SCENARIO).is_file():
                return p / DEFAULT_SCENARIO
        except (PackageNotFoundError, ValueError, LookupError, OSError):
            pass
    except ImportError:
        pass
    # a pip install into a venv (no AMENT_PREFIX_PATH): data_files under sys.prefix/share;
    # else the source tree, else the working directory
    candidates = (Path(sys.prefix) / 'share' / 'ipid_controller' / 'config',
                  Path(__file__).resolve().parents[1] / 'config', Path.cwd() / 'config')
    for c in candidates:
        if (c / DEFAULT_SCENARIO).is_file():
            return c / DEFAULT_SCENARIO
    return candidates[0] / DEFAULT_SCENARIO


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f'{text!r} is not a positive number')
    return v


def _nonneg(text: str) -> float:
    v = _positive(text) if text.strip() not in ('0', '0.0') else 0.0
    return v


def _int_in(low: int, high: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f'{v} is not within [{low}, {high}]')
        return v
    return parse


def build_parser() -> argparse.ArgumentParser:
    """Return the ``ipid_run`` argument parser."""
    p = _Parser(prog=PROG, description=__doc__.strip().splitlines()[0],
                epilog='exit status: 0 success, 2 bad input (nothing run or written), 1 a failed '
                       'run, 130 interrupted')
    p.add_argument('scenario', nargs='?', default=None,
                   help=f'scenario file (default: the installed config/{DEFAULT_SCENARIO})')
    p.add_argument('--duration', type=_positive, default=None, metavar='S',
                   help='run length in s from the first measurement (default: the '
                        "scenario's ipid_offline.duration_s, else 20)")
    p.add_argument('--steady-from', type=_nonneg, default=None, metavar='S',
                   help="start of the steady-state RMSE window (default: the scenario's "
                        'ipid_offline.steady_from_s, else 10)')
    p.add_argument('--out', default=None, metavar='DIR',
                   help='output directory (default: runs/<timestamp>); an existing non-empty '
                        'one only with --force')
    p.add_argument('--force', action='store_true',
                   help='run into an existing non-empty --out, replacing its results (bag, '
                        'report, metrics.json, live.npz, logs)')
    p.add_argument('--seed', type=_int_in(0, 2 ** 31 - 1), default=None, metavar='N',
                   help='noise seed of the simulator and the offline loop (default: the '
                        "scenario's ipid_offline.seed, else sim_unicycle noise.seed, else 0)")
    p.add_argument('--offline-seeds', type=_int_in(1, 100), default=5, metavar='N',
                   help='also run the offline loop for N seeds from SEED and report their '
                        'mean as the offline prediction (default 5)')
    p.add_argument('--no-record', action='store_true', help='do not record a bag')
    p.add_argument('--domain-id', type=_int_in(0, 232), default=None, metavar='N',
                   help='ROS_DOMAIN_ID of the run; refused when its topics already have '
                        'publishers there (default: a random free one in '
                        f'{RANDOM_DOMAINS[0]}-{RANDOM_DOMAINS[1]}, printed)')
    p.add_argument('--quiet', action='store_true', help='no progress lines')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``ipid_run``; return the exit code."""
    STOP.install()
    if STOP.requested:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except ConfigError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    # Ctrl-C and SIGTERM stop the run (and its children, in order) cleanly, also when this
    # process was started with SIGINT ignored (a background job of a non-interactive shell):
    # they set a flag the live phase polls, and raise KeyboardInterrupt elsewhere
    try:
        with STOP.raising():
            return _main(args)
    except ConfigError as exc:  # bad input: 2, as argparse and every executable here
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except RunError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 1
    except OSError as exc:  # a full disk while writing the results, say: the run failed
        print(f'{PROG}: error: {exc.strerror or exc}'
              + (f': {exc.filename}' if exc.filename else ''), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        STOP.ignore()
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130


def _main(args: argparse.Namespace) -> int:
    scenario_path = Path(args.scenario) if args.scenario else default_scenario()
    scenario = load_scenario(scenario_path)  # every section checked: one line if bad
    setup = scenario.controller_setup()
    config = setup.config
    _model, _noise, sim_p = sim_from_params(scenario.sim)
    duration = args.duration if args.duration is not None else scenario.duration_s
    steady = (args.steady_from if args.steady_from is not None
              else min(scenario.steady_from_s, 0.5 * duration))  # as ipid_offline
    if not (0 < duration <= MAX_DURATION_S):
        raise ConfigError(f'--duration must be > 0 and <= {MAX_DURATION_S:g} s, got '
                          f'{duration!r}')
    seed = args.seed if args.seed is not None else scenario.seed
    if seed + args.offline_seeds - 1 > MAX_SEED:
        raise ConfigError(f'--seed {seed} with --offline-seeds {args.offline_seeds} goes past '
                          f'the largest seed {MAX_SEED}')
    out = Path(args.out) if args.out else Path('runs') / datetime.now().strftime(
        '%Y%m%d-%H%M%S')
    check_output_dir(out, args.force)  # creates nothing
    use_sim_time = bool(sim_p['publish_clock'])
    with STOP.deferred():
        domain, how = choose_domain(args.domain_id)
    print(f'{PROG}: {scenario_path} for {duration:g} s, seed {seed}, ROS_DOMAIN_ID {domain} '
          f'({how}), output {out}', flush=True)
    scen_copy = _prepare_output(out, scenario_path, args.force)
    stamp_is_sample = not setup.stamps_on_arrival(use_sim_time)
    with STOP.deferred():
        live = run_live(scen_copy, out, duration, steady, seed, domain, not args.no_record,
                        config['rate_hz'], use_sim_time, args.quiet, stamp_is_sample)
    loop = loop_model_from(live)
    offline, offline_seeds = offline_prediction(
        setup.flat, scenario.sim, duration, steady, seed, args.offline_seeds, loop,
        not stamp_is_sample, config['rate_hz'])
    doc = metrics_document(str(scenario_path), setup.preset or 'default', duration, steady,
                           seed, live, offline, offline_seeds, loop, domain)
    (out / 'metrics.json').write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    print(format_report(live, offline, loop, offline_seeds))
    print(f'{PROG}: wrote {out / "metrics.json"}')
    if (out / 'bag').is_dir():
        _report_bag(out)
    return 0


def _prepare_output(out: Path, scenario_path: Path, force: bool) -> Path:
    """
    Create ``out`` (checked by ``check_output_dir``) and copy the scenario into it.

    With ``force``, first remove what an earlier run left there (``EARLIER_RESULTS``), so no
    result of it can pass for one of this run.
    """
    if force:
        for name in EARLIER_RESULTS:
            p = out / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()
    try:
        out.mkdir(parents=True, exist_ok=True)
        scen_copy = out / scenario_path.name
        if scen_copy.resolve() != scenario_path.resolve():
            shutil.copyfile(scenario_path, scen_copy)
    except OSError as exc:
        raise RunError(f'{out}: cannot write ({exc.strerror})') from None
    return scen_copy


def _report_bag(out: Path) -> None:
    """Report from the bag alone (``ipid_bag report``) into ``out/report``."""
    from .bag.errors import BagError
    from .bag.report import write_report
    try:
        report_dir, _metrics = write_report(out / 'bag', out / 'report', force=True)
    except BagError as exc:
        print(f'{PROG}: no report from the bag: {exc}')
        return
    print(f'{PROG}: report from the bag (metrics.json, figures) in {report_dir}')


if __name__ == '__main__':
    sys.exit(main())
