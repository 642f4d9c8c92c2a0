"""
A periodic call in a thread of its own, on absolute deadlines (ROS-free).

:class:`Ticker` calls ``fn(deadline_ns, now_ns)`` at deadlines ``k * period`` of a clock
(``time.time_ns``, the clock of rcl's system time, or ``time.monotonic_ns``), sleeping to each
deadline rather than for a period, so the rate holds on average whatever one call costs. It
tries real-time priority (SCHED_FIFO) for its thread and says whether it got it.

Missed deadlines (the thread woke more than a period late) are handled one of two ways:

- ``catch_up=False`` (the controller): the next call is at the first deadline after now, so
  every call lies in its own cell ``[k * period, (k + 1) * period)`` of the clock's grid, as
  an rcl timer does; a bag replayed in lockstep then fires exactly one step per recorded step.
- ``catch_up=True`` (the simulator): the missed calls are made at once, one after the other,
  so the number of calls per second holds (up to ``max_catch_up`` periods; beyond that the
  rest is skipped).

Each call is counted and so is each skipped deadline; ``lateness`` keeps the last lateness
values (ns) for statistics.
"""
from __future__ import annotations

from collections import deque
import os
import threading
import time
from typing import Callable, Optional

RT_PRIORITY = 10


def try_realtime(priority: int = RT_PRIORITY) -> Optional[str]:
    """Put the calling thread under SCHED_FIFO ``priority``; None if done, else the reason."""
    if priority <= 0:
        return 'disabled'
    if not hasattr(os, 'sched_setscheduler'):
        return 'not supported on this system'
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError) as exc:
        return getattr(exc, 'strerror', None) or str(exc)
    return None


class Ticker:
    """
    Call ``fn(deadline_ns, now_ns)`` every ``period_ns`` on absolute deadlines.

    Parameters
    ----------
    period_ns : int
        Period (ns).
    fn : callable
        Called in the ticker's thread; an exception stops the ticker and is kept in ``error``.
    clock : callable
        Returns the time in ns (``time.time_ns`` or ``time.monotonic_ns``).
    aligned : bool
        Deadlines on multiples of the period of that clock (else from the start).
    catch_up : bool, max_catch_up : int
        See the module docstring.
    priority : int
        SCHED_FIFO priority to try (0: do not).
    name : str
        Thread name.

    """

    def __init__(self, period_ns: int, fn: Callable[[int, int], None],
                 clock: Callable[[], int] = time.time_ns, aligned: bool = True,
                 catch_up: bool = False, max_catch_up: int = 10,
                 priority: int = RT_PRIORITY, name: str = 'ticker') -> None:
        if period_ns <= 0:
            raise ValueError(f'period_ns must be > 0, got {period_ns}')
        self.period_ns = int(period_ns)
        self.fn = fn
        self.clock = clock
        self.aligned = aligned
        self.catch_up = catch_up
        self.max_catch_up = max_catch_up
        self.priority = priority
        self.n_calls = 0
        self.n_missed = 0
        self.lateness: deque[int] = deque(maxlen=1000)
        self.next_deadline_ns: Optional[int] = None
        self.first_deadline_ns: Optional[int] = None  # the first call's, once started
        self.realtime: Optional[str] = None  # None: got SCHED_FIFO; else why not
        self.error: Optional[BaseException] = None
        self._new_period: Optional[int] = None
        self._stop = threading.Event()
        self._started = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> 'Ticker':
        """Start the thread; return self once it has set its priority and first deadline."""
        self._thread.start()
        self._started.wait(5.0)
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop calling and wait for the thread (a call in progress finishes)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    def retime(self, period_ns: int) -> None:
        """Change the period from the next deadline on (realigned; also from ``fn``)."""
        if period_ns <= 0:
            raise ValueError(f'period_ns must be > 0, got {period_ns}')
        self._new_period = int(period_ns)

    @property
    def running(self) -> bool:
        """Whether the thread is calling."""
        return self._thread.is_alive() and not self._stop.is_set()

    def _first_deadline(self) -> int:
        now = self.clock()
        if self.aligned:
            return -(-now // self.period_ns) * self.period_ns
        return now + self.period_ns

    def _sleep_until(self, deadline: int) -> bool:
        while not self._stop.is_set():
            left = deadline - self.clock()
            if left <= 0:
                return True
            if left > 50_000_000:
                self._stop.wait(min(left * 1e-9 - 0.02, 0.5))
            else:
                time.sleep(left * 1e-9)
        return False

    def _run(self) -> None:
        self.realtime = try_realtime(self.priority)
        period = self.period_ns
        deadline = self._first_deadline()
        self.next_deadline_ns = self.first_deadline_ns = deadline
        self._started.set()
        try:
            while self._sleep_until(deadline):
                now = self.clock()
                self.lateness.append(now - deadline)
                self.fn(deadline, now)
                self.n_calls += 1
                deadline += period
                now = self.clock()
                if self._new_period is not None:
                    period = self.period_ns = self._new_period
                    self._new_period = None
                    deadline = self._first_deadline()
                elif now >= deadline:
                    behind = (now - deadline) // period + 1  # deadlines already passed
                    if not self.catch_up:
                        deadline += behind * period
                        self.n_missed += behind
                    elif behind > self.max_catch_up:
                        skip = behind - self.max_catch_up
                        deadline += skip * period
                        self.n_missed += skip
                self.next_deadline_ns = deadline
        except BaseException as exc:  # noqa: B902 (kept for the owner to report)
            self.error = exc
        finally:
            self._started.set()


__all__ = ['RT_PRIORITY', 'Ticker', 'try_realtime']
