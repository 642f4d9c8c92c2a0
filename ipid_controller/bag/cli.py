"""
``ipid_bag``: record, play, inspect, recover, re-run and report rosbag2 MCAP bags.

Every failure is one line on stderr (``ipid_bag VERB: error: ...``) and a non-zero exit code,
the rule of every executable of the package: 2 for bad input (arguments, a bad or unsuitable
bag, file or value: nothing was done), 1 for a run that failed (a re-run or lockstep replay
that does not repeat the recorded commands), 130 when interrupted, 3 for an unexpected
internal error (set ``IPID_BAG_DEBUG=1`` to get its traceback).
"""
from __future__ import annotations

import argparse
import contextlib
from datetime import datetime, timezone
import os
import sys
from typing import Any, Iterator, NoReturn, Sequence

from ipid_controller.bag.errors import BagError, UsageError
from ipid_controller.bag.options import COMPRESSIONS, MIN_SPLIT_SIZE
from ipid_controller.bag.topics import DEFAULT_TOPICS


#: Node name of ``ipid_bag play`` (its service: ``/ipid_bag_player/resume``).
PLAYER_NODE = 'ipid_bag_player'


class _OneLineError(Exception):
    """An argparse error, raised instead of argparse's usage-and-exit."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise _OneLineError(f'{self.prog}: error: {message}')


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not value > 0.0 or value == float('inf'):
        raise argparse.ArgumentTypeError(f'{text!r} is not a positive number')
    return value


def _nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not value >= 0.0 or value == float('inf'):
        raise argparse.ArgumentTypeError(f'{text!r} is not a number >= 0')
    return value


MIN_RATE = 0.01  # a 20 s bag then takes 33 min; slower is more likely a typo than a wish


def _rate(text: str) -> float:
    value = _positive_float(text)
    if value < MIN_RATE:
        raise argparse.ArgumentTypeError(f'{text!r} is below {MIN_RATE:g} (a 1 s gap of the bag '
                                         f'would take more than {1 / MIN_RATE:g} s)')
    return value


def _byte_count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a whole number of bytes') from None
    if value < 0 or 0 < value < MIN_SPLIT_SIZE:
        raise argparse.ArgumentTypeError(
            f'{text!r} is not 0 (no split) or a size of at least {MIN_SPLIT_SIZE} bytes')
    return value


def _remap(text: str) -> tuple[str, str]:
    source, sep, target = text.partition(':=')
    if not sep or not source.strip() or not target.strip() or ':=' in target:
        raise argparse.ArgumentTypeError(f'{text!r} is not FROM:=TO')
    return source.strip(), target.strip()


def build_parser() -> argparse.ArgumentParser:
    """Return the ``ipid_bag`` argument parser with its subcommands."""
    parser = _Parser(prog='ipid_bag', description=__doc__.strip().splitlines()[0])
    verbs = parser.add_subparsers(dest='verb', metavar='VERB', parser_class=_Parser)
    verbs.required = True

    rec = verbs.add_parser(
        'record', help='record topics into a new bag',
        description='Record topics into a new rosbag2 MCAP bag until SIGINT/SIGTERM. '
                    'Default topics: ' + ' '.join(DEFAULT_TOPICS))
    rec.add_argument('-o', '--output', required=True, metavar='BAG',
                     help='bag directory to create (must not exist)')
    rec.add_argument('topics', nargs='*', metavar='TOPIC',
                     help='topics to record (default: the simulator and controller topics)')
    rec.add_argument('-e', '--regex', metavar='R', help='also record topics matching R')
    rec.add_argument('-a', '--all', action='store_true', dest='all_topics',
                     help='record every topic except /parameter_events and /rosout')
    rec.add_argument('-x', '--exclude-regex', metavar='R',
                     help='do not record topics matching R, on top of the topics, --regex '
                          'and --all (as ros2 bag record --exclude-regex)')
    rec.add_argument('--compression', choices=COMPRESSIONS, default='none',
                     help='MCAP chunk compression (default none, as rosbag2; zstd is what '
                          'ros2 bag record -s mcap --storage-preset-profile zstd_fast writes, '
                          'metadata.yaml is the same)')
    rec.add_argument('-b', '--max-bag-size', type=_byte_count, default=0, metavar='BYTES',
                     help='split into BAG_0.mcap, BAG_1.mcap, ... when a file reaches BYTES '
                          f'(>= {MIN_SPLIT_SIZE}; default 0: no split)')
    rec.add_argument('--max-bag-duration', type=_nonnegative_float, default=0.0, metavar='S',
                     help='split when a message comes more than S seconds after the first '
                          'one of its file (default 0: no split); with both limits the '
                          'first one reached splits')
    rec.add_argument('-d', '--duration', type=_positive_float, metavar='S',
                     help='stop after S seconds')
    rec.add_argument('--use-sim-time', action='store_true',
                     help='stamp messages with /clock time')
    rec.add_argument('-q', '--quiet', action='store_true', help='no progress lines')

    play = verbs.add_parser('play', help='replay a bag',
                            description='Republish the messages of a bag with their timing.')
    play.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    play.add_argument('-r', '--rate', type=_rate, default=1.0,
                      help=f'speed factor, at least {MIN_RATE:g} (default 1.0)')
    play.add_argument('-l', '--loop', action='store_true', help='play again at the end')
    play.add_argument('--topics', nargs='+', metavar='T', help='only these topics')
    play.add_argument('--start-offset', type=_nonnegative_float, default=0.0, metavar='S',
                      help='skip the first S seconds')
    play.add_argument('--clock', nargs='?', type=_positive_float, const=100.0, default=None,
                      metavar='HZ', help='publish /clock at HZ (default 100) from bag time')
    play.add_argument('--delay', type=_nonnegative_float, default=0.0, metavar='S',
                      help='wait S seconds after creating the publishers')
    play.add_argument('--wait-for-subscribers', type=_nonnegative_float, default=0.0,
                      metavar='S', help='wait up to S seconds until every topic is subscribed')
    play.add_argument('-m', '--remap', type=_remap, action='append', default=[],
                      metavar='FROM:=TO', help='publish the bag topic FROM on TO (as ros2 bag '
                                               'play --remap); repeatable')
    play.add_argument('-p', '--start-paused', action='store_true',
                      help='wait for the resume service before playing: ros2 service call '
                           f'/{PLAYER_NODE}/resume std_srvs/srv/Trigger (the node is '
                           '/NAME with --node-name NAME)')
    play.add_argument('--node-name', default=PLAYER_NODE, metavar='NAME',
                      help=f'name of the player node (default {PLAYER_NODE}); its '
                           '~/resume service (std_srvs/Trigger) starts a --start-paused play')
    play.add_argument('--lockstep', action='store_true',
                      help='feed a recorded ipid_controller run step by step to a controller '
                           'started with -p use_sim_time:=true -p measurement.type:=odom: '
                           "publish each step's measurement on /odom and its time on /clock, "
                           'wait for its /ipid/u, and compare with the recorded commands '
                           '(exit 1 if they differ); plays no other topic')
    play.add_argument('--settle', type=_nonnegative_float, default=0.002, metavar='S',
                      help='with --lockstep: wait S seconds between a measurement and the '
                           '/clock of its step (default 0.002)')
    play.add_argument('--wait-for-controller', type=_positive_float, default=30.0,
                      metavar='S', help='with --lockstep: wait up to S seconds for the '
                                        'controller (default 30)')
    play.add_argument('-q', '--quiet', action='store_true', help='no progress lines')

    info = verbs.add_parser('info', help='describe a bag',
                            description='Print what a bag holds, like ros2 bag info.')
    info.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')

    rcv = verbs.add_parser(
        'recover', help='salvage an unfinished bag',
        description='Copy every complete message of an unfinished bag (killed recorder) into '
                    'a new valid bag. The input is never modified.')
    rcv.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    rcv.add_argument('-o', '--output', metavar='OUT',
                     help='new bag directory (default: BAG_recovered next to BAG)')

    rr = verbs.add_parser(
        'rerun', help='run the controller core again on the recorded measurements',
        description='Rebuild the step(t_now, measurement) calls of a recorded run from '
                    '/ipid/u and /ipid/measurement and run the controller core on them. With '
                    'the recorded parameters (default: the scenario file next to the bag, as '
                    'ipid_run leaves it) the commands must reproduce the recorded /ipid/u; '
                    'with other parameters (--params-file, --controller, -p) it writes a new '
                    'bag with the recorded inputs and what the controller would have '
                    'commanded. An offline re-run cannot change what the robot did: the '
                    'measurements and the ground truth stay the recorded ones. The input is '
                    'never modified.')
    rr.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    rr.add_argument('--params-file', metavar='F',
                    help='scenario or ipid_controller parameter file to use instead of the '
                         'recorded parameters')
    rr.add_argument('--controller', metavar='PRESET',
                    help='controller preset applied over the parameters (e.g. paper)')
    rr.add_argument('-p', '--param', action='append', default=[], metavar='NAME=VALUE',
                    dest='params', help='override one parameter, VALUE as YAML '
                                        '(e.g. -p gains.k1=50.0); repeatable')
    rr.add_argument('-o', '--output', metavar='OUT',
                    help='new bag to write (default with other parameters: BAG_rerun next '
                         'to BAG); must not exist')
    rr.add_argument('--tolerance', type=_nonnegative_float, default=1e-9, metavar='TOL',
                    help='largest |difference| to the recorded commands accepted with the '
                         'recorded parameters (default 1e-9)')

    rp = verbs.add_parser(
        'report', help='metrics and figures of a recorded run',
        description='From the bag alone: metrics.json (the keys of ipid_offline: rmse_m, '
                    'max_error_m, final_error_m, final_speed_mps, control_effort, plus the '
                    'achieved rate, step period percentiles, ticks without measurement and '
                    'dropped messages) and the paper-style PNG figures. Needs /ground_truth, '
                    '/reference and /ipid/u. The input is never modified.')
    rp.add_argument('bag', metavar='BAG', help='bag directory or .mcap file (live or re-run)')
    rp.add_argument('-o', '--output', metavar='DIR',
                    help='output directory (default: BAG_report next to BAG)')
    rp.add_argument('--steady-from', type=_nonnegative_float, default=None, metavar='S',
                    help='start of the steady-state RMSE window, s after the first reference '
                         '(default 10, or half the run if shorter)')
    rp.add_argument('--no-figures', action='store_true', help='write metrics.json only')
    rp.add_argument('--force', action='store_true',
                    help='replace an earlier report (metrics.json) in the output directory')
    return parser


def _size(count: float) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if count < 1024 or unit == 'GiB':
            return f'{count:.1f} {unit}' if unit != 'B' else f'{int(count)} B'
        count /= 1024
    return f'{count:.1f} GiB'


def _stamp(ns: int) -> str:
    moment = datetime.fromtimestamp(ns // 10**9, tz=timezone.utc)
    return f'{moment:%b %d %Y %H:%M:%S}.{ns % 10**9:09d} ({ns // 10**9}.{ns % 10**9:09d})'


def format_info(reader: Any) -> str:
    """Return the ``ros2 bag info`` style description of an open :class:`BagReader`."""
    meta = reader.metadata
    files = meta.relative_file_paths if meta else [reader.mcap_path.name]
    rows = [('Files', ('\n' + ' ' * 19).join(files)), ('Bag size', _size(reader.size_bytes)),
            ('Storage id', 'mcap'), ('ROS Distro', (meta.ros_distro if meta else '') or '-'),
            ('Duration', f'{reader.duration_ns / 1e9:.9f}s'),
            ('Start', _stamp(reader.start_ns)), ('End', _stamp(reader.end_ns)),
            ('Messages', str(reader.message_count))]
    lines = [f'{key + ":":<19}{value}' for key, value in rows]
    topics = sorted(reader.topics.values(), key=lambda t: t.name)
    for index, topic in enumerate(topics):
        label = 'Topic information: ' if index == 0 else ' ' * 19
        lines.append(f'{label}Topic: {topic.name} | Type: {topic.type} | '
                     f'Count: {topic.message_count} | '
                     f'Serialization Format: {topic.serialization_format}')
    if not topics:
        lines.append('Topic information: ')
    return '\n'.join(lines)


def _cmd_info(args: argparse.Namespace) -> int:
    from ipid_controller.bag.reader import BagReader

    with BagReader(args.bag) as reader:
        print(format_info(reader))
    return 0


def _cmd_recover(args: argparse.Namespace) -> int:
    from ipid_controller.bag.recover import recover

    result = recover(args.bag, args.output)
    if result.complete:
        state = 'the file was complete'
    elif result.problem == 'the last record is incomplete' or not result.problem:
        state = ('no footer (an unfinished recording); reading stopped where '
                 f'{result.problem or "the file ends"}')
    else:  # damaged, not merely cut short: say what and that the rest is lost
        state = (f'the file is damaged: {result.problem}; what follows it was not '
                 'recovered')
    print(f'recovered {result.message_count} messages from {result.source} ({state}) '
          f'into {result.output}')
    if len(result.files) > 1:
        for name, kept, complete, problem in result.files:
            print(f'  {name}: {kept} messages, '
                  + ('complete' if complete else f'unfinished ({problem or "no footer"})'))
    for topic, count in sorted(result.counts.items()):
        print(f'  {topic}: {count}')
    return 0


def _outside(bag: Any, out: Any) -> None:
    """Refuse an output inside the input bag directory."""
    root = bag.resolve() if bag.is_dir() else bag.resolve().parent
    target = out.resolve()
    if bag.is_dir() and (target == root or root in target.parents):
        msg = f'{out} is inside the bag {bag}: the input is never modified.'
        raise BagError(msg)


def _cmd_rerun(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ipid_controller.bag import rerun
    from ipid_controller.bag.reader import BagReader

    bag = Path(args.bag)
    changed = bool(args.params_file or args.controller or args.params)
    out = None
    if args.output or changed:
        out = Path(args.output) if args.output else bag.with_name(bag.name + '_rerun')
        if out.exists() or out.is_symlink():
            msg = f'{out} exists already, not overwriting.'
            raise BagError(msg)
        _outside(bag, out)
    with BagReader(bag) as reader:
        steps = rerun.recorded_steps(reader)
        if args.params_file:
            flat, source = rerun.params_from_file(args.params_file), args.params_file
        else:
            flat, source = rerun.find_recorded_params(bag)
        config, flat = rerun.build_config(flat, args.controller, args.params)
        outputs = rerun.rerun_steps(steps, config)
        diff = rerun.compare(steps, outputs)
        print(f'ipid_bag rerun: {len(steps.ticks)} steps ({steps.n_measurements} with a '
              f'measurement, {steps.inferred} recovered from other topics), time origin '
              f'{steps.time_origin} s, parameters from {source}'
              + (f' with {", ".join(filter(None, [args.controller] + args.params))}'
                 if args.controller or args.params else ''))
        first = next((k.recorded_u for k in steps.ticks if k.recorded_u is not None), None)
        if first is not None and any(first):
            print('ipid_bag rerun: note: the recording starts after the controller started '
                  'commanding: the re-run starts from a fresh controller', file=sys.stderr)
        what = ('re-run with the recorded parameters, compared with' if not changed else
                'what the controller would have commanded on the recorded measurements '
                '(the robot motion stays the recorded one), compared with')
        print(f'ipid_bag rerun: {what} the recorded /ipid/u over {diff.compared} steps: max '
              f'|difference| xi {diff.xi:.3g}, omega {diff.omega:.3g}, v {diff.v:.3g} '
              f'(max {diff.max:.3g}' + (f' at t={diff.worst_t:.3f} s)' if diff.max > 0
                                        else ')'))
        if out is not None:
            counts = rerun.write_rerun_bag(reader, steps, outputs, config, flat, out)
            print(f'ipid_bag rerun: wrote {sum(counts.values())} messages on {len(counts)} '
                  f'topics to {out}')
    if not changed and not diff.max <= args.tolerance:
        print(f'ipid_bag rerun: error: the recorded parameters do not reproduce the recorded '
              f'commands (max |difference| {diff.max:.3g} > {args.tolerance:g})',
              file=sys.stderr)
        return 1
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from ipid_controller.bag.report import write_report

    out, doc = write_report(args.bag, args.output, args.steady_from, not args.no_figures,
                            force=args.force)
    m = doc['runs'][0]
    print(f'ipid_bag report: rmse {m["rmse_m"]:.4f} m (t >= {m["steady_from_s"]:g} s), max '
          f'{m["max_error_m"]:.4f} m, final {m["final_error_m"]:.4f} m, effort '
          f'{m["control_effort"]:.3f}, {m["rate_hz"]:.2f} Hz (period p50/p99 '
          f'{m["period_p50_ms"]:.2f}/{m["period_p99_ms"]:.2f} ms), {m["ticks"]} ticks, '
          f'{m["ticks_without_measurement"]} without measurement, {m["dropped_messages"]} '
          'dropped measurements')
    if doc.get('rerun_of'):
        print(f'ipid_bag report: re-run bag of {doc["rerun_of"]}: the ground truth is the '
              'recorded motion, not a response to the re-run commands')
    print(f'ipid_bag report: wrote {out / "metrics.json"}')
    return 0


def _stop_on_signals() -> Any:
    """Turn SIGINT/SIGTERM into a flag from now on; return the flag's reader."""
    import signal

    stop = {'flag': False}

    def on_signal(signum: int, frame: Any) -> None:
        stop['flag'] = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    return lambda: stop['flag']


def _cmd_record(args: argparse.Namespace) -> int:
    should_stop = _stop_on_signals()  # before the slow imports: an early Ctrl-C exits 0
    from ipid_controller.bag.recorder import run_recorder

    run_recorder(args.output, args.topics or None, args.regex, args.all_topics,
                 args.duration, args.use_sim_time, args.quiet, should_stop=should_stop,
                 exclude_regex=args.exclude_regex, compression=args.compression,
                 max_bag_size=args.max_bag_size, max_bag_duration_s=args.max_bag_duration)
    return 0


def _cmd_play(args: argparse.Namespace) -> int:
    if args.lockstep:
        return _cmd_lockstep(args)
    should_stop = _stop_on_signals()
    import time

    from ipid_controller.bag.player import BagPlayer, resolve_remaps
    from ipid_controller.bag.reader import BagReader

    with BagReader(args.bag) as reader:  # fail on a bad bag or topic before starting ROS
        played = reader.check_topics(args.topics) if args.topics else list(reader.topics)
        length_s = reader.duration_ns * 1e-9
        if args.start_offset > length_s:
            msg = (f'--start-offset {args.start_offset:g} s is past the end of {args.bag} '
                   f'({length_s:.3f} s of messages): nothing to play.')
            raise BagError(msg)
        if args.clock is not None:
            played = [t for t in played if t != '/clock']
        resolve_remaps(args.remap, reader, played, args.clock is not None)

    say = _sayer('ipid_bag play', args.quiet)
    _check_node_name(args.node_name)
    with _player_node(args.node_name) as node, _spinning(node):
        player = BagPlayer(node, args.bag, args.rate, args.topics, args.start_offset,
                           args.clock, args.loop, remap=args.remap,
                           start_paused=args.start_paused)
        try:
            if args.wait_for_subscribers > 0 and not player.wait_for_subscribers(
                    args.wait_for_subscribers):
                say(f'not every topic had a subscriber after {args.wait_for_subscribers} s')
            deadline = time.monotonic() + args.delay
            while time.monotonic() < deadline and not should_stop():
                time.sleep(0.01)
            if player.paused:
                say(f'paused; resume with: ros2 service call {player.resume_service_name} '
                    'std_srvs/srv/Trigger')
            say(f'playing {len(player.topics)} topics from {args.bag} at rate {args.rate}'
                + (' once resumed' if player.paused else ''))
            count = player.play(
                progress=lambda n, t: say(f'{n} messages published, bag time {t / 1e9:.3f}'),
                should_stop=should_stop)
            say(f'done: {count} messages published')
        finally:
            player.close()
    return 0


def _sayer(prog: str, quiet: bool) -> Any:
    """Return a function printing progress lines to stderr (nothing when quiet)."""
    def say(text: str) -> None:
        if not quiet:
            print(f'{prog}: {text}', file=sys.stderr, flush=True)

    return say


def _check_node_name(name: str) -> None:
    from rclpy.exceptions import InvalidNodeNameException
    from rclpy.validate_node_name import validate_node_name

    try:
        validate_node_name(name)
    except InvalidNodeNameException:
        msg = f'--node-name {name!r} is not a valid node name.'
        raise UsageError(msg) from None


@contextlib.contextmanager
def _spinning(node: Any) -> Iterator[None]:
    """Spin ``node`` in a background thread (services) while the main thread publishes."""
    import threading

    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, name='ipid_bag_play_spin', daemon=True)
    thread.start()
    try:
        yield
    finally:
        executor.shutdown(timeout_sec=1.0)
        thread.join(timeout=2.0)


@contextlib.contextmanager
def _player_node(name: str | None = None) -> Iterator[Any]:
    """Give a node of the player's own rclpy context (our signal handling, not rclpy's)."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.context.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = Node(name or f'ipid_bag_player_{os.getpid()}', context=context)
        yield node
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def _cmd_lockstep(args: argparse.Namespace) -> int:
    clash = [flag for flag, used in (('--rate', args.rate != 1.0), ('--loop', args.loop),
                                     ('--topics', bool(args.topics)),
                                     ('--start-offset', args.start_offset > 0),
                                     ('--clock', args.clock is not None),
                                     ('--remap', bool(args.remap)),
                                     ('--start-paused', args.start_paused)) if used]
    if clash:
        msg = (f'--lockstep sets the timing and the topics itself; drop {", ".join(clash)}.')
        raise UsageError(msg)
    should_stop = _stop_on_signals()
    from rclpy.executors import SingleThreadedExecutor

    from ipid_controller.bag.lockstep import LockstepPlayer, TOLERANCE

    say = _sayer('ipid_bag play', args.quiet)
    with _player_node() as node:
        player = LockstepPlayer(node, args.bag, settle_s=args.settle)
        try:
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
            say(f'lockstep: {len(player.steps.ticks)} steps of {args.bag}; waiting for the '
                'controller')
            player.wait_for_controller(executor, args.wait_for_controller, should_stop)
            result = player.play(executor,
                                 progress=lambda n, total: say(f'step {n}/{total}'),
                                 should_stop=should_stop)
        finally:
            player.close()
    if should_stop():
        print(f'ipid_bag play: stopped after {result.steps} steps', file=sys.stderr)
        return 130
    diff = result.difference
    print(f'ipid_bag play: lockstep: {result.steps} steps ({result.measurements} with a '
          f'measurement, {result.synthesized} built from /ipid/measurement) in '
          f"{result.seconds:.1f} s; the controller's /ipid/u against the recorded one over "
          f'{diff.compared} steps: max |difference| xi {diff.xi:.3g}, omega {diff.omega:.3g}, '
          f'v {diff.v:.3g}' + (f' (max at t={diff.worst_t:.3f} s)' if diff.max > 0 else '')
          + f'; measurements not as recorded: {result.measurement_mismatches}')
    if not result.identical:
        print(f'ipid_bag play: error: the controller did not repeat the recorded run (max '
              f'|difference| {diff.max:.3g}, tolerance {TOLERANCE:g}; other parameters, or '
              f'a measurement that missed its step?)', file=sys.stderr)
        return 1
    return 0


def _ignore_late_signals() -> None:
    """
    Ignore SIGINT/SIGTERM after a clean stop.

    A second Ctrl-C while the interpreter exits must not turn exit 0 into a KeyboardInterrupt.
    """
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


_COMMANDS = {'record': _cmd_record, 'play': _cmd_play, 'info': _cmd_info,
             'recover': _cmd_recover, 'rerun': _cmd_rerun, 'report': _cmd_report}


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``ipid_bag`` with ``argv`` (default: ``sys.argv[1:]``); return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _OneLineError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    prog = f'ipid_bag {args.verb}'
    try:
        code = _COMMANDS[args.verb](args)
        if args.verb in ('record', 'play'):
            _ignore_late_signals()
        return code
    except BagError as exc:  # the input cannot be used (EXIT_CODES)
        print(f'{prog}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'{prog}: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    except Exception as exc:  # never a traceback for the user, unless asked for
        if os.environ.get('IPID_BAG_DEBUG'):
            raise
        text = f'{type(exc).__name__}: {exc}'.splitlines()[0]
        print(f'{prog}: internal error: {text}', file=sys.stderr)
        return 3


if __name__ == '__main__':
    sys.exit(main())
