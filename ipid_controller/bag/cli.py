"""``ipid_bag``: record, play, inspect and recover rosbag2 MCAP bags without ros2cli.

Every failure is one line on stderr (``ipid_bag VERB: error: ...``) and a non-zero exit code:
1 for a bad bag or value, 2 for bad arguments, 3 for an unexpected internal error.
Set ``IPID_BAG_DEBUG=1`` to get the traceback of an internal error.
"""
from __future__ import annotations

import argparse
from datetime import datetime, timezone
import os
import sys
from typing import Any, NoReturn, Sequence

from ipid_controller.bag.errors import BagError
from ipid_controller.bag.topics import DEFAULT_TOPICS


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


def build_parser() -> argparse.ArgumentParser:
    """Return the ``ipid_bag`` argument parser with its subcommands."""
    parser = _Parser(prog='ipid_bag', description=__doc__.splitlines()[0])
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
    rec.add_argument('-d', '--duration', type=_positive_float, metavar='S',
                     help='stop after S seconds')
    rec.add_argument('--use-sim-time', action='store_true',
                     help='stamp messages with /clock time')
    rec.add_argument('-q', '--quiet', action='store_true', help='no progress lines')

    play = verbs.add_parser('play', help='replay a bag',
                            description='Republish the messages of a bag with their timing.')
    play.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    play.add_argument('-r', '--rate', type=_positive_float, default=1.0,
                      help='speed factor (default 1.0)')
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
    rows = [('Files', '  '.join(files)), ('Bag size', _size(reader.size_bytes)),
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
    else:
        state = f'no footer; reading stopped where {result.problem or "the file ends"}'
    print(f'recovered {result.message_count} messages from {result.source} ({state}) '
          f'into {result.output}')
    for topic, count in sorted(result.counts.items()):
        print(f'  {topic}: {count}')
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
                 args.duration, args.use_sim_time, args.quiet, should_stop=should_stop)
    return 0


def _cmd_play(args: argparse.Namespace) -> int:
    should_stop = _stop_on_signals()
    import time

    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from ipid_controller.bag.player import BagPlayer
    from ipid_controller.bag.reader import BagReader

    with BagReader(args.bag) as reader:  # fail on a bad bag or topic before starting ROS
        if args.topics:
            reader.check_topics(args.topics)

    def say(text: str) -> None:
        if not args.quiet:
            print(f'ipid_bag play: {text}', file=sys.stderr, flush=True)

    context = rclpy.context.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = player = None
    try:
        node = Node(f'ipid_bag_player_{os.getpid()}', context=context)
        player = BagPlayer(node, args.bag, args.rate, args.topics, args.start_offset,
                           args.clock, args.loop)
        if args.wait_for_subscribers > 0 and not player.wait_for_subscribers(
                args.wait_for_subscribers):
            say(f'not every topic had a subscriber after {args.wait_for_subscribers} s')
        deadline = time.monotonic() + args.delay
        while time.monotonic() < deadline and not should_stop():
            time.sleep(0.01)
        say(f'playing {len(player.topics)} topics from {args.bag} at rate {args.rate}')
        count = player.play(
            progress=lambda n, t: say(f'{n} messages published, bag time {t / 1e9:.3f}'),
            should_stop=should_stop)
        say(f'done: {count} messages published')
    finally:
        if player is not None:
            player.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0


def _ignore_late_signals() -> None:
    """Ignore SIGINT/SIGTERM after a clean stop.

    A second Ctrl-C while the interpreter exits must not turn exit 0 into a KeyboardInterrupt.
    """
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


_COMMANDS = {'record': _cmd_record, 'play': _cmd_play, 'info': _cmd_info,
             'recover': _cmd_recover}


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
    except BagError as exc:
        print(f'{prog}: error: {exc}', file=sys.stderr)
        return 1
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
