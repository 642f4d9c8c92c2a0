"""
SIGINT, SIGTERM and SIGKILL at several moments of every executable's life (issue 10).

``sim_unicycle`` and ``ipid_controller`` end with status 0, ``ipid_run`` with 130 (an
interrupted run: no metrics), none with a traceback, whether the signal comes during the
imports (0.2 s), while starting (1 s) or running (3 s, and during ``ipid_run``'s live phase).
A SIGKILLed ``ipid_run`` leaves no child running.
"""
from __future__ import annotations

import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time

from live_env import pid_alive, ros_env
import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / 'config' / 'paper_tracking.yaml'
DOMAIN = random.SystemRandom().randint(100, 139)
ENV = ros_env(DOMAIN)
PY = sys.executable
NODES = {
    'sim_unicycle': [PY, '-m', 'sim_unicycle.sim_node', '--ros-args', '--params-file',
                     str(SCENARIO)],
    'ipid_controller': [PY, '-m', 'ipid_controller.controller_node', '--ros-args',
                        '--params-file', str(SCENARIO)],
}


def _describe(pid: int) -> str:
    """Describe a process and where its threads wait: cmdline, state, signals, each wchan."""
    base = Path(f'/proc/{pid}')
    try:
        cmd = (base / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
        status = dict(line.split(':', 1) for line in (base / 'status').read_text().splitlines()
                      if ':' in line)
        threads = []
        for task in sorted((base / 'task').iterdir()):
            name = (task / 'comm').read_text().strip()
            threads.append(f'{name}@{(task / "wchan").read_text().strip() or "-"}')
    except OSError as exc:
        return f'{pid}: gone ({exc})'
    keys = ('State', 'PPid', 'SigPnd', 'ShdPnd', 'SigBlk', 'SigIgn', 'SigCgt')
    return (f'{pid} {cmd.strip()} | ' + ' '.join(f'{k}={status.get(k, "?").strip()}' for k in keys)
            + ' | ' + ', '.join(threads))


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid``."""
    found = []
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _catches_sigterm(pid: int) -> bool:
    try:
        status = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return True  # gone: nothing to wait for
    mask = next(int(ln.split()[1], 16) for ln in status.splitlines()
                if ln.startswith('SigCgt:'))
    return bool(mask & (1 << (signal.SIGTERM - 1)))


def _signal_after(cmd: list[str], delay_s: float, sig: int, timeout_s: float = 30.0
                  ) -> tuple[int, str, list[int]]:
    """
    Send ``sig`` ``delay_s`` after the start; return the code, the output and the children.

    Not before the program's first line has run, though (its SIGTERM handler is in place):
    until then the interpreter is starting (0.05 s idle, 0.2 s and more beside two CPU hogs)
    and a signal gets Python's default handling, which no program can change.
    """
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True)
    try:
        time.sleep(delay_s)
        deadline = time.monotonic() + 10.0
        while not _catches_sigterm(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.002)
        kids = _children(proc.pid)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out, kids


MOMENTS = [(0.2, signal.SIGINT), (0.2, signal.SIGTERM), (1.0, signal.SIGTERM),
           (3.0, signal.SIGINT), (3.0, signal.SIGTERM)]


@pytest.mark.parametrize('name', sorted(NODES))
@pytest.mark.parametrize('delay_s,sig', MOMENTS,
                         ids=[f'{d:g}s-{signal.Signals(s).name}' for d, s in MOMENTS])
def test_node_stops_cleanly(name, delay_s, sig):
    code, out, _kids = _signal_after(NODES[name], delay_s, sig)
    assert 'Traceback' not in out, out
    assert code == 0, out


RUN_MOMENTS = [(0.2, signal.SIGINT), (1.0, signal.SIGTERM), (3.0, signal.SIGINT),
               (7.0, signal.SIGTERM)]


@pytest.mark.parametrize('delay_s,sig', RUN_MOMENTS,
                         ids=[f'{d:g}s-{signal.Signals(s).name}' for d, s in RUN_MOMENTS])
def test_run_stops_cleanly_with_its_children(tmp_path, delay_s, sig):
    cmd = [PY, '-m', 'ipid_controller.run', str(SCENARIO), '--duration', '20', '--out',
           str(tmp_path / 'run'), '--offline-seeds', '1']
    code, out, kids = _signal_after(cmd, delay_s, sig)
    assert 'Traceback' not in out, out
    assert code == 130 and 'ipid_run: interrupted' in out, out
    assert not any(pid_alive(p) for p in kids), out
    for log in (tmp_path / 'run').glob('*.log'):
        assert 'Traceback' not in log.read_text(errors='replace'), log


def test_sigkill_of_run_leaves_no_child(tmp_path):
    cmd = [PY, '-m', 'ipid_controller.run', str(SCENARIO), '--duration', '30', '--out',
           str(tmp_path / 'run'), '--offline-seeds', '1', '--quiet']
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            stdin=subprocess.DEVNULL)
    kids: list[int] = []
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and len(kids) < 3:  # recorder, controller, sim
            time.sleep(0.1)
            kids = _children(proc.pid)
        assert len(kids) == 3, kids
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and any(pid_alive(p) for p in kids):
            time.sleep(0.05)
        alive = [p for p in kids if pid_alive(p)]
        assert not alive, [_describe(p) for p in alive]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in kids:  # (reparented once run is gone: _children(proc.pid) finds none)
            if pid_alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize('name,heavy', [('sim_unicycle', '_rclpy_pybind11'),
                                        ('ipid_controller', '_rclpy_pybind11'),
                                        ('ipid_run', '_multiarray_umath')])
def test_signal_during_the_imports(tmp_path, name, heavy):
    """
    The stop handlers are in place before the heavy imports, and a signal then ends quietly.

    The test watches the process from its start and, the moment its SIGTERM handler shows in
    ``/proc/<pid>/status``, checks that ``heavy`` (rclpy's or numpy's extension) is not loaded
    yet and sends SIGTERM: that lands in the imports.
    """
    cmd = (NODES[name] if name in NODES else
           [PY, '-m', 'ipid_controller.run', str(SCENARIO), '--out', str(tmp_path / 'run')])
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True)
    try:
        deadline = time.monotonic() + 20.0
        while not _catches_sigterm(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.0005)
        maps = Path(f'/proc/{proc.pid}/maps').read_text()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert heavy not in maps, f'the handler came after {heavy} was loaded'
    assert 'Traceback' not in out, out
    assert proc.returncode == (130 if name == 'ipid_run' else 0), out
