"""The process supervisor, the stop signals and the deadline ticker (no ROS)."""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

from ipid_controller.supervisor import ChildExited, stop_process, StopSignals, Supervisor
from ipid_controller.ticker import Ticker
from live_env import pid_alive
import pytest

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable


def test_supervisor_start_check_stop(tmp_path):
    sup = Supervisor(tmp_path)
    sup.start('sleeper', [PY, '-c', 'import time; time.sleep(60)'])
    sup.start('failer', [PY, '-c', 'import sys; print("x: error: bad thing"); sys.exit(3)'])
    deadline = time.monotonic() + 10.0
    with pytest.raises(ChildExited, match='failer exited with status 3: x: error: bad thing'):
        while time.monotonic() < deadline:
            sup.check()
            time.sleep(0.02)
    pid = sup.pids()['sleeper']
    assert os.getpgid(pid) == pid  # a process group of its own: a terminal Ctrl-C spares it
    sup.stop_all()
    assert not pid_alive(pid)
    assert sup.names() == ['sleeper', 'failer']


def test_stop_process_escalates_to_sigkill():
    proc = subprocess.Popen([PY, '-c', 'import signal, time\n'
                             'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
                             'print("ready", flush=True)\ntime.sleep(60)'],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == 'ready'
    t0 = time.monotonic()
    assert stop_process(proc, timeout_s=0.5) == -signal.SIGKILL
    assert time.monotonic() - t0 < 5.0


def test_children_die_with_a_sigkilled_parent(tmp_path):
    """The parent-death signal: SIGKILL of the supervising process ends its children."""
    parent = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(REPO)!r})
        from pathlib import Path
        from ipid_controller.supervisor import Supervisor
        sup = Supervisor(Path({str(tmp_path)!r}))
        for name in ('a', 'b'):
            sup.start(name, [sys.executable, '-c', 'import time; time.sleep(120)'])
        print(' '.join(str(p) for p in sup.pids().values()), flush=True)
        time.sleep(120)
    """)
    proc = subprocess.Popen([PY, '-c', parent], stdout=subprocess.PIPE, text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2 and all(pid_alive(p) for p in pids)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and any(pid_alive(p) for p in pids):
        time.sleep(0.05)
    assert not any(pid_alive(p) for p in pids)


@pytest.mark.parametrize('moment', ['parent gone at the check', 'death signal before exec'])
def test_no_child_runs_on_when_its_parent_dies_before_its_exec(tmp_path, moment):
    """
    The race of a SIGKILL with a child's start, in a parent that catches SIGTERM (``STOP``).

    Between fork and exec the child has the parent's handlers. Either moment, forced here,
    used to end in the exec'd program running orphaned (the signal only set a flag): a CI run
    saw a node outlive its SIGKILLed ``ipid_run``. The child must end before its exec.
    """
    marker = tmp_path / 'ran'
    script = textwrap.dedent(f"""
        import os, signal, subprocess, sys
        sys.path.insert(0, {str(REPO)!r})
        from ipid_controller.supervisor import STOP, parent_death_preexec
        STOP.install()
        pre = parent_death_preexec(signal.SIGTERM)
        if {moment!r} == 'parent gone at the check':
            os.getppid = lambda: 1  # in the child: its parent looks gone (reparented)
            preexec = pre
        else:
            def preexec():
                pre()
                os.kill(os.getpid(), signal.SIGTERM)  # the parent-death signal, before exec
        proc = subprocess.Popen(['/bin/sh', '-c', 'touch ' + {str(marker)!r}],
                                preexec_fn=preexec)
        print(proc.wait())
    """)
    out = subprocess.run([PY, '-c', script], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert not marker.exists()
    assert int(out.stdout.split()[-1]) in (-signal.SIGTERM, 128 + signal.SIGTERM)


def test_stop_signals_flag_deferred_and_raising():
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        stop = StopSignals().install()
        called = []
        stop.on_stop(lambda: called.append(1))
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)  # the handler runs between two bytecodes
        assert stop.requested and stop.signum == signal.SIGTERM and called == [1]
        with pytest.raises(KeyboardInterrupt):
            with stop.raising():  # an earlier signal counts
                pass
        stop = StopSignals().install()
        with pytest.raises(KeyboardInterrupt):
            with stop.raising():
                with stop.deferred():
                    os.kill(os.getpid(), signal.SIGINT)
                    time.sleep(0.01)
                    assert stop.requested  # only the flag in here
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.5)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def test_ticker_grid_cells_and_missed_deadlines():
    """Aligned deadlines; a call that overruns skips deadlines, each call in its own cell."""
    calls = []
    period = 5_000_000

    def fn(deadline: int, now: int) -> None:
        calls.append((deadline, now))
        if len(calls) == 5:
            time.sleep(0.023)  # overrun: 4 more deadlines pass

    t = Ticker(period, fn, clock=time.time_ns, aligned=True, catch_up=False,
               priority=0).start()
    time.sleep(0.2)
    t.stop()
    assert t.error is None and t.n_calls == len(calls) >= 10
    assert t.first_deadline_ns == calls[0][0]  # kept, unlike next_deadline_ns
    assert all(d % period == 0 and now >= d for d, now in calls)
    cells = [now // period for _d, now in calls]
    assert len(set(cells)) == len(cells)
    assert t.n_missed >= 4
    gaps = [b[0] - a[0] for a, b in zip(calls, calls[1:])]
    assert max(gaps) >= 5 * period


def test_ticker_catch_up_keeps_the_count():
    """catch_up=True makes up missed deadlines: calls = deadlines passed."""
    calls = []
    period = 5_000_000

    def fn(deadline: int, now: int) -> None:
        calls.append(deadline)
        if len(calls) == 3:
            time.sleep(0.03)

    t = Ticker(period, fn, clock=time.monotonic_ns, aligned=False, catch_up=True,
               priority=0).start()
    first = t.next_deadline_ns
    time.sleep(0.2)
    t_stop = time.monotonic_ns()
    t.stop()
    assert t.n_missed == 0
    assert calls == [first + k * period for k in range(len(calls))]
    assert calls[-1] >= t_stop - 10 * period  # the 6 periods of the overrun were made up


def test_ticker_reports_the_error_of_its_function():
    def fn(deadline: int, now: int) -> None:
        raise ValueError('boom')

    t = Ticker(1_000_000, fn, priority=0).start()
    time.sleep(0.05)
    assert isinstance(t.error, ValueError) and not t.running
