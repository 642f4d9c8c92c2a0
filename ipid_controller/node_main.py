"""
The ``main`` of both nodes: start-up, the spin loop, the exit codes, a quiet end on a signal.

``run_node`` is what ``ipid_controller`` and ``sim_unicycle`` do between their command line and
their exit: the SIGINT/SIGTERM handlers (``supervisor.STOP``) first, the process under
SCHED_FIFO when permitted, the arguments and parameters checked, the node spun (``spinner``:
returning to Python at least every 0.1 s, for the node's ``housekeeping`` and because under sim
time with no ``/clock`` nothing else ends a wait and the handlers only run between two waits),
then the node's own last words (``on_exit``) and the shutdown. Exit
status: 0 after SIGINT/SIGTERM; 2 for a bad argument or parameter at start-up (one line naming
it, no traceback), as every executable of the package for bad input.
"""
from __future__ import annotations

import sys
from typing import Any, Callable, Optional, Sequence

from ipid_controller.ros_params import (check_args, one_line_error, PARAMETER_ERRORS,
                                        wants_help)
from ipid_controller.supervisor import STOP
from ipid_controller.ticker import RT_PRIORITY, try_realtime
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

#: Exit status for a bad argument or parameter at start-up.
EXIT_BAD_INPUT = 2
#: The help line on the exit status, for ``--help``.
EXIT_HELP = 'exit status: 0 after SIGINT/SIGTERM, 2 for a bad parameter or argument at start-up'


def make_executor(live: bool) -> Any:
    """
    Return the executor of a node: rclpy's EventsExecutor live, else SingleThreadedExecutor.

    The EventsExecutor (C++) costs about a fifth of the CPU of the Python executor for the
    measurement subscription and the services. Under sim time the rcl timers on the ROS
    clock run on the SingleThreadedExecutor, whose timer semantics ``ipid_bag play
    --lockstep`` relies on.
    """
    if live:
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor()
    return SingleThreadedExecutor()


def spinner(executor: Any) -> Callable[[float], None]:
    """
    Return ``spin(timeout_s)``: serve the executor's events for up to ``timeout_s``, then return.

    The EventsExecutor serves every event of ``timeout_s`` in C++ (``spin_until_future_complete``
    of a future that never completes), so Python runs no loop per message (the controller's
    100 Hz measurement, the simulator's commands); the SingleThreadedExecutor returns after
    each callback (``spin_once``), as ``ipid_bag play --lockstep`` was checked with.
    """
    if isinstance(executor, SingleThreadedExecutor):
        return lambda timeout_s: executor.spin_once(timeout_sec=timeout_s)
    never = Future()
    return lambda timeout_s: executor.spin_until_future_complete(never, timeout_sec=timeout_s)


def run_node(name: str, help_text: Callable[[], str], make_node: Callable[[], Any],
             args: Optional[Sequence[str]] = None,
             on_exit: Optional[Callable[[Any], None]] = None) -> int:
    """
    Run a node until SIGINT/SIGTERM and return the exit code (see the module docstring).

    Parameters
    ----------
    name : str
        The executable's name, the prefix of its error line.
    help_text : callable
        Returns the ``--help`` text (printed, exit 0, with ``-h``/``--help`` before
        ``--ros-args``).
    make_node : callable
        Builds the node (after ``rclpy.init``); it has ``live`` (runs on the system clock) and
        ``housekeeping()`` (called after every wait).
    args : sequence of str, optional
        The command line (``sys.argv`` when None).
    on_exit : callable, optional
        Called with the node before it is destroyed (a final zero command, say).

    """
    if wants_help(args):
        print(help_text())
        return 0
    stop = STOP if STOP.installed else STOP.install()
    if stop.requested:
        return 0
    # the whole process (the threads rclpy and DDS start inherit it) under SCHED_FIFO below
    # the step thread's priority, when permitted: on a busy machine the thread holding the
    # GIL or delivering a message is not preempted by ordinary processes
    try_realtime(RT_PRIORITY - 5)
    try:
        check_args(args)
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: B902 (bad file, rcl argument parse errors)
        print(f'{name}: error: {one_line_error(exc)}', file=sys.stderr)
        return EXIT_BAD_INPUT
    node = None
    code = 0
    try:
        node = make_node()
        executor = make_executor(node.live)
        executor.add_node(node)
        spin = spinner(executor)
        while rclpy.ok() and not stop.requested:
            spin(0.1)
            node.housekeeping()
    except PARAMETER_ERRORS as exc:
        print(f'{name}: error: {one_line_error(exc)}', file=sys.stderr)
        code = EXIT_BAD_INPUT
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        stop.ignore()
        if node is not None:
            if on_exit is not None:
                on_exit(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return code
