"""
Child processes and stop signals, without ROS (used by ``ipid_run``, the recorder and the nodes).

- :class:`Supervisor` starts named children, each in a process group of its own (a Ctrl-C in
  the terminal reaches only the parent, which stops them in order) and with a parent-death
  signal (``prctl(PR_SET_PDEATHSIG, SIGTERM)``), so they end even when the parent is killed
  with SIGKILL. :meth:`Supervisor.check` raises :class:`ChildExited` when one has ended;
  :meth:`Supervisor.stop` stops one with SIGTERM (which, unlike SIGINT, also ends a Python
  child still in its start-up without a traceback), then SIGKILL after a timeout.
- :func:`stop_process` is that stop for any ``Popen``.
- :class:`StopSignals` turns SIGINT/SIGTERM into a flag (and an event to wait on), so a
  program ends at a point of its choosing instead of wherever a ``KeyboardInterrupt`` lands.
  ``STOP`` is the process's instance; the node modules install it before their ROS imports,
  so a signal during start-up ends them quietly too.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
import signal
import threading
from typing import Any, Callable, Iterator, Optional, Sequence, TYPE_CHECKING

if TYPE_CHECKING:  # subprocess and ctypes are imported when used: the executables import
    import subprocess  # this module first of all, to catch a stop signal during start-up

PR_SET_PDEATHSIG = 1


class ChildExited(Exception):
    """A supervised child ended before it was asked to; the message names it and why."""


def _libc() -> Optional[Any]:
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl, libc.signal  # both looked up here: the child only calls them
        return libc
    except (OSError, AttributeError):
        return None


SIG_DFL = 0


def parent_death_preexec(sig: int = signal.SIGTERM) -> Callable[[], None]:
    """
    Return a ``preexec_fn`` that makes the child receive ``sig`` when this process dies.

    The child also puts itself in a process group of its own. If this process is already gone
    when the child runs it (a race with SIGKILL), the child exits at once, before its exec.

    Until its exec the child is a copy of this process, with this process's handlers: if this
    process catches ``sig`` (``STOP``), a parent-death signal arriving then would only set a
    flag and the exec'd program would run on, orphaned. So the child first gives ``sig`` its
    default action (the exec'd program installs its own), through libc: Python's
    ``signal.signal`` works only in the main thread.
    """
    parent = os.getpid()
    libc = _libc()  # resolved here: the child only calls it

    def preexec() -> None:
        if libc is not None:
            libc.signal(int(sig), SIG_DFL)
        os.setpgid(0, 0)
        if libc is not None:
            libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:
            os._exit(128 + int(sig))

    return preexec


def stop_process(process: subprocess.Popen[Any], timeout_s: float = 10.0,
                 sig: int = signal.SIGINT) -> int:
    """Stop ``process`` with ``sig`` (SIGKILL after ``timeout_s``); return its exit code."""
    import subprocess

    if process.poll() is None:
        try:
            process.send_signal(sig)
        except ProcessLookupError:
            pass
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


def last_line(path: Path) -> str:
    """Return the last ``... : error: ...`` line of a log, else its last non-empty line."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors='replace').splitlines()
                 if ln.strip()]
    except OSError:
        return ''
    errors = [ln for ln in lines if ': error: ' in ln]
    return (errors or lines or [''])[-1]


class Supervisor:
    """
    Named child processes, logged to ``log_dir/<name>.log``, stopped in reverse order.

    Parameters
    ----------
    log_dir : Path
        Directory of the logs (exists).
    env : dict, optional
        Environment of the children (default: this process's).

    """

    def __init__(self, log_dir: Path, env: Optional[dict[str, str]] = None) -> None:
        self.log_dir = Path(log_dir)
        self.env = env
        self.procs: list[tuple[str, subprocess.Popen[Any], Any]] = []

    def start(self, name: str, cmd: Sequence[str]) -> subprocess.Popen[Any]:
        """Start ``cmd`` as the child ``name`` (own process group, dies with this process)."""
        import subprocess

        log = open(self.log_dir / f'{name}.log', 'wb')
        try:
            proc = subprocess.Popen(list(cmd), env=self.env, stdout=log,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    preexec_fn=parent_death_preexec(signal.SIGTERM))
        except OSError:
            log.close()
            raise
        self.procs.append((name, proc, log))
        return proc

    def names(self) -> list[str]:
        """Names of the children started so far."""
        return [n for n, _p, _l in self.procs]

    def pids(self) -> dict[str, int]:
        """Process ids of the children started so far, by name."""
        return {n: p.pid for n, p, _l in self.procs}

    def check(self) -> None:
        """Raise :class:`ChildExited` if a child has ended."""
        for name, proc, _log in self.procs:
            code = proc.poll()
            if code is not None:
                line = last_line(self.log_dir / f'{name}.log')
                raise ChildExited(f'{name} exited with status {code}'
                                  + (f': {line}' if line else ''))

    def stop(self, name: str, timeout_s: float = 5.0) -> Optional[int]:
        """Stop the child ``name`` with SIGTERM (SIGKILL after ``timeout_s``); its code."""
        code = None
        for n, proc, log in self.procs:
            if n == name:
                code = stop_process(proc, timeout_s, signal.SIGTERM)
                log.close()
        return code

    def stop_all(self, timeout_s: float = 5.0) -> None:
        """Stop every child, the last started first."""
        for name in reversed(self.names()):
            self.stop(name, timeout_s)


class StopSignals:
    """
    SIGINT and SIGTERM as a flag: ``requested``, ``event`` (to wait on) and ``signum``.

    Inside ``raising()`` a signal also raises ``KeyboardInterrupt`` (for long pure-Python work
    that has no point to check the flag at); elsewhere it only sets the flag and calls the
    functions given to ``on_stop``.
    """

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum: Optional[int] = None
        self._raise = False
        self._callbacks: list[Callable[[], None]] = []
        self.installed = False

    def install(self) -> 'StopSignals':
        """Install the handlers (main thread only); return self."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        self.installed = True
        return self

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.signum = signum
        self.event.set()
        for callback in list(self._callbacks):
            callback()
        if self._raise:
            raise KeyboardInterrupt

    @property
    def requested(self) -> bool:
        """Whether a stop signal has arrived."""
        return self.event.is_set()

    def on_stop(self, callback: Callable[[], None]) -> None:
        """Call ``callback`` (from the signal handler) when a stop signal arrives."""
        self._callbacks.append(callback)

    @contextlib.contextmanager
    def raising(self) -> Iterator[None]:
        """Within this block a stop signal (also an earlier one) raises KeyboardInterrupt."""
        if self.requested:
            raise KeyboardInterrupt
        old, self._raise = self._raise, True
        try:
            yield
        finally:
            self._raise = old

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """Within this block a stop signal only sets the flag (the code polls it)."""
        old, self._raise = self._raise, False
        try:
            yield
        finally:
            self._raise = old

    def ignore(self) -> None:
        """Ignore further SIGINT/SIGTERM (while shutting down)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)


#: This process's stop signals (installed by the executables, not on import).
STOP = StopSignals()


__all__ = ['ChildExited', 'last_line', 'parent_death_preexec', 'STOP', 'StopSignals',
           'stop_process', 'Supervisor']
