"""
``ipid_run``: one closed-loop run over DDS, next to the offline loop with the same latency.

Starts ``sim_unicycle`` and ``ipid_controller`` as separate processes on a scenario file (and
the ``ipid_bag`` recorder when it is available), watches ``ground_truth``, ``reference``,
``odom``, ``ipid/u`` and ``ipid/measurement`` with a monitor node, prints one progress line per
second, then stops the children (SIGINT: the controller sends its final zero Twist), computes
the tracking metrics from ground truth, measures the control rate, the period jitter and the
latencies, runs the offline loop (``run_closed_loop``) for the same scenario and seed with
that latency and jitter in its ``LoopModel``, and prints both side by side.

Written to ``--out DIR``: ``metrics.json`` (the keys of ``ipid_offline``: ``runs`` with per
seed ``seed``, ``rmse_m``, ``final_error_m``, ``final_speed_mps``, ... of the live run, each
with ``live`` and ``offline`` sub-dicts, ``mean_*``, ``loop`` = the offline LoopModel used;
plus rate, jitter, latency and the offline figures over ``--offline-seeds`` seeds), a copy of the
scenario file, the node logs and, when recording, the bag.
"""
from __future__ import annotations

import argparse
from datetime import datetime
import json
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Any, NoReturn, Optional, Sequence

from ipid_controller.core.closed_loop import (LoopModel, metrics, run_closed_loop,
                                              sim_from_params, summarize)
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.params import MAX_DURATION_S, MAX_SEED
from ipid_controller.core.scenario import load_scenario
import numpy as np

PROG = 'ipid_run'
DEFAULT_SCENARIO = 'paper_tracking.yaml'
START_TIMEOUT_S = 20.0
STALL_EXCESS_S = 0.003


class RunError(Exception):
    """A bad input or a failed run; the message is the one line shown to the user."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise RunError(message)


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
    p = _Parser(prog=PROG, description=__doc__.strip().splitlines()[0])
    p.add_argument('scenario', nargs='?', default=None,
                   help=f'scenario file (default: the installed config/{DEFAULT_SCENARIO})')
    p.add_argument('--duration', type=_positive, default=None, metavar='S',
                   help='run length in s from the first measurement (default: the '
                        "scenario's ipid_offline.duration_s, else 20)")
    p.add_argument('--steady-from', type=_nonneg, default=None, metavar='S',
                   help="start of the steady-state RMSE window (default: the scenario's "
                        'ipid_offline.steady_from_s, else 10)')
    p.add_argument('--out', default=None, metavar='DIR',
                   help='output directory (default: runs/<timestamp>)')
    p.add_argument('--seed', type=_int_in(0, 2 ** 31 - 1), default=None, metavar='N',
                   help='noise seed of the simulator and the offline loop (default: the '
                        "scenario's ipid_offline.seed, else sim_unicycle noise.seed, else 0)")
    p.add_argument('--offline-seeds', type=_int_in(1, 100), default=5, metavar='N',
                   help='also run the offline loop for N seeds from SEED and report their '
                        'mean as the offline prediction (default 5)')
    p.add_argument('--no-record', action='store_true', help='do not record a bag')
    p.add_argument('--domain-id', type=_int_in(0, 232), default=None, metavar='N',
                   help='ROS_DOMAIN_ID of the run (default: $ROS_DOMAIN_ID, else 0)')
    p.add_argument('--quiet', action='store_true', help='no progress lines')
    return p


def _percentiles(x: Sequence[float]) -> dict[str, float]:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return {'p50': math.nan, 'p99': math.nan, 'max': math.nan}
    return {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
            'max': float(np.max(a))}


# ---------------------------------------------------------------------- analysis (no ROS)
def live_metrics(rec: dict[str, list], t_start: float, duration_s: float,
                 steady_from_s: float, rate_hz: float, stamp_is_sample: bool = True
                 ) -> dict[str, Any]:
    """
    Metrics of a live run from the monitored messages (see ``Monitor``).

    Parameters
    ----------
    rec : dict
        ``gt`` rows (stamp, x, y, v, theta), ``ref`` rows (stamp, x, y), ``u`` rows (stamp, recv,
        xi, omega, v), ``meas`` rows (stamp, t_step, x, y), ``odom`` rows (stamp, recv, x, y).
    t_start : float
        Time of the first measurement passed to the controller (s): t = 0 of the run.
    duration_s, steady_from_s : float
        Analysis window ``[0, duration_s]`` and start of the steady-state window (s).
    rate_hz : float
        Nominal control rate (Hz).
    stamp_is_sample : bool
        The measurement stamps are the sample times (Odometry header, Pose2D source
        timestamp); else they are receive times and the median transport is added to the
        loop latency.

    Returns
    -------
    dict
        ``rmse_m``, ``max_error_m``, ``final_error_m``, ``final_speed_mps`` (as
        ``closed_loop.metrics``), ``control_effort``, ``rate_hz``, ``period_s`` and
        ``jitter_s`` percentiles, ``latency_s`` (``transport``, ``command``,
        ``measurement_age``, ``loop``) percentiles, sample counts.

    """
    gt = np.asarray(rec['gt'], dtype=float).reshape(-1, 5)
    ref = np.asarray(rec['ref'], dtype=float).reshape(-1, 3)
    u = np.asarray(rec['u'], dtype=float).reshape(-1, 5)
    meas = np.asarray(rec['meas'], dtype=float).reshape(-1, 4)[:, :2]
    odom = np.asarray(rec['odom'], dtype=float).reshape(-1, 4)[:, :2]
    t_end = t_start + duration_s
    if len(gt) < 2 or len(ref) < 2:
        raise RunError('no ground truth or reference received: the loop never ran')
    order = np.argsort(gt[:, 0])
    gt = gt[order]
    ref = ref[(ref[:, 0] >= gt[0, 0]) & (ref[:, 0] <= min(gt[-1, 0], t_end + 1e-9))]
    if len(ref) < 2:
        raise RunError('reference and ground truth do not overlap in time')
    tx = np.interp(ref[:, 0], gt[:, 0], gt[:, 1])
    ty = np.interp(ref[:, 0], gt[:, 0], gt[:, 2])
    err = np.hypot(tx - ref[:, 1], ty - ref[:, 2])
    t_rel = ref[:, 0] - t_start
    ss = t_rel >= steady_from_s
    if not np.any(ss):
        ss = np.ones_like(t_rel, dtype=bool)
    gt_in = gt[gt[:, 0] <= t_end + 1e-9]
    u_in = u[(u[:, 0] >= t_start) & (u[:, 0] <= t_end + 1e-9)]
    stamps = np.sort(u_in[:, 0])
    periods = np.diff(stamps)
    ts = 1.0 / rate_hz
    achieved = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 else 0.0
    in_win = (odom[:, 0] >= t_start) & (odom[:, 0] <= t_end)
    transport = odom[in_win, 1] - odom[in_win, 0]
    transport_p50 = float(np.median(transport)) if len(transport) else 0.0
    meas = meas[(meas[:, 0] >= t_start) & (meas[:, 0] <= t_end)]
    # ipid/measurement z is the step time relative to the controller's integer time origin
    origin = np.round(meas[:, 0] - meas[:, 1])
    step_abs = meas[:, 1] + origin
    age = step_abs - meas[:, 0]
    loop = []
    if len(u_in) and len(meas):
        order_u = np.argsort(u_in[:, 0])
        us, ur = u_in[order_u, 0], u_in[order_u, 1]
        j = np.clip(np.searchsorted(us, step_abs), 1, len(us) - 1)
        j = np.where(np.abs(us[j - 1] - step_abs) < np.abs(us[j] - step_abs), j - 1, j)
        hit = np.abs(us[j] - step_abs) < 1e-5
        extra = 0.0 if stamp_is_sample else transport_p50
        loop = (ur[j] - meas[:, 0] + extra)[hit]
    effort = float(np.sqrt(np.mean(u_in[:, 2] ** 2 + u_in[:, 3] ** 2))) if len(u_in) else 0.0
    return {
        'rmse_m': float(np.sqrt(np.mean(err[ss] ** 2))),
        'max_error_m': float(np.max(err[ss])),
        'final_error_m': float(err[-1]),
        'final_speed_mps': float(abs(gt_in[-1, 3])) if len(gt_in) else math.nan,
        'control_effort': effort,
        'rate_hz': float(achieved),
        'period_s': _percentiles(periods),
        'jitter_s': _percentiles(np.abs(periods - ts)),
        'stalls': int(np.sum(periods > ts + STALL_EXCESS_S)),
        'stall_mean_excess_s': (float(np.mean(periods[periods > ts + STALL_EXCESS_S] - ts))
                                if np.any(periods > ts + STALL_EXCESS_S) else 0.0),
        'latency_s': {
            'transport': _percentiles(transport),
            'command': _percentiles(u_in[:, 1] - u_in[:, 0]),
            'measurement_age': _percentiles(age),
            'loop': _percentiles(loop),
        },
        'samples': {'ground_truth': int(len(gt)), 'reference': int(len(ref)),
                    'u': int(len(u_in)), 'measurement': int(len(meas))},
    }


def loop_model_from(live: dict[str, Any], rate_hz: float) -> LoopModel:
    """
    Fit the offline ``LoopModel`` to the latency, jitter and stalls the live loop had.

    ``transport_s`` and ``cmd_latency_s`` are the medians of the measured transport (sim ->
    another process) and command (step -> Twist at another process) latencies. The offline
    jitter is half-normal with scale ``jitter_s`` (median ``0.674 jitter_s``), fitted to the
    median period jitter; periods longer than nominal by more than 3 ms are stalls, uniform
    on ``[0, stall_max_s]`` with the measured frequency and twice the mean excess.
    """
    lat = live['latency_s']
    jit = live['jitter_s']['p50']
    n = max(live['samples']['u'] - 1, 1)
    stall_prob = min(live['stalls'] / n, 0.5)
    stall_max = 2.0 * live['stall_mean_excess_s'] if live['stalls'] else 0.0

    def ok(x: float) -> float:
        return float(x) if math.isfinite(x) and x > 0 else 0.0
    return LoopModel(transport_s=ok(lat['transport']['p50']),
                     cmd_latency_s=ok(lat['command']['p50']),
                     jitter_s=ok(jit / 0.674), stall_prob=ok(stall_prob),
                     stall_max_s=ok(stall_max))


# ---------------------------------------------------------------------- ROS side
def _make_monitor(use_sim_time: bool) -> Any:
    from geometry_msgs.msg import PointStamped, Vector3Stamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data

    def s(stamp: Any) -> float:
        return stamp.sec + stamp.nanosec * 1e-9

    class Monitor(Node):
        """Collects what the metrics need, with receive times on the node clock."""

        def __init__(self) -> None:
            super().__init__('ipid_run_monitor', parameter_overrides=[
                Parameter('use_sim_time', Parameter.Type.BOOL, use_sim_time)])
            self.rec: dict[str, list] = {k: [] for k in ('gt', 'ref', 'u', 'meas', 'odom')}
            self.create_subscription(Odometry, 'ground_truth', self._gt, 100)
            # odom and ipid/u with the QoS the controller and the simulator use (best effort),
            # so the latencies are what they see
            self.create_subscription(Odometry, 'odom', self._odom, qos_profile_sensor_data)
            self.create_subscription(PointStamped, 'reference', self._ref, 100)
            self.create_subscription(Vector3Stamped, 'ipid/u', self._u,
                                     qos_profile_sensor_data)
            self.create_subscription(PointStamped, 'ipid/measurement', self._meas, 100)

        def now_s(self) -> float:
            return self.get_clock().now().nanoseconds * 1e-9

        def _gt(self, m: Odometry) -> None:
            p = m.pose.pose.position
            q = m.pose.pose.orientation
            self.rec['gt'].append((s(m.header.stamp), p.x, p.y, m.twist.twist.linear.x,
                                   2.0 * math.atan2(q.z, q.w)))

        def _odom(self, m: Odometry) -> None:
            p = m.pose.pose.position
            self.rec['odom'].append((s(m.header.stamp), self.now_s(), p.x, p.y))

        def _ref(self, m: PointStamped) -> None:
            self.rec['ref'].append((s(m.header.stamp), m.point.x, m.point.y))

        def _u(self, m: Vector3Stamped) -> None:
            v = m.vector
            self.rec['u'].append((s(m.header.stamp), self.now_s(), v.x, v.y, v.z))

        def _meas(self, m: PointStamped) -> None:
            self.rec['meas'].append((s(m.header.stamp), m.point.z, m.point.x, m.point.y))

    return Monitor()


def _child_env(domain_id: int) -> dict[str, str]:
    env = os.environ.copy()
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    root = str(Path(__file__).resolve().parents[1])
    env['PYTHONPATH'] = os.pathsep.join(
        [root] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _last_line(path: Path) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text(errors='replace').splitlines()
                 if ln.strip()]
    except OSError:
        return ''
    errors = [ln for ln in lines if ': error: ' in ln]
    return (errors or lines or [''])[-1]


class Children:
    """The child processes of a run, stopped in order with SIGINT (then SIGKILL)."""

    def __init__(self, out: Path, env: dict[str, str]) -> None:
        self.out = out
        self.env = env
        self.procs: list[tuple[str, subprocess.Popen, Any]] = []

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(self.out / f'{name}.log', 'wb')
        proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        self.procs.append((name, proc, log))
        return proc

    def check(self) -> None:
        for name, proc, _log in self.procs:
            code = proc.poll()
            if code is not None:
                line = _last_line(self.out / f'{name}.log')
                raise RunError(f'{name} exited with status {code}'
                               + (f': {line}' if line else ''))

    def stop(self, name: str, timeout_s: float = 5.0) -> None:
        for n, proc, log in self.procs:
            if n != name:
                continue
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            log.close()

    def stop_all(self) -> None:
        for name, _p, _l in list(reversed(self.procs)):
            self.stop(name)


def _set_parameter(node: Any, executor: Any, children: Children, target: str, name: str,
                   value: Any, timeout_s: float = 15.0) -> None:
    """Set one parameter of the node ``target`` through its set_parameters service."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    client = node.create_client(SetParameters, f'/{target}/set_parameters')
    try:
        if not _spin_until(executor, client.service_is_ready, timeout_s, children):
            raise RunError(f'{target} offers no set_parameters service within {timeout_s:g} s')
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])
        future = client.call_async(request)
        if not _spin_until(executor, future.done, timeout_s, children):
            raise RunError(f'{target} did not answer setting {name} within {timeout_s:g} s')
        result = future.result().results[0]
        if not result.successful:
            raise RunError(f'{target} refused {name}={value!r}: {result.reason}')
    finally:
        node.destroy_client(client)


def _spin_until(executor: Any, cond: Any, timeout_s: float, children: Children) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        if cond():
            return True
        children.check()
    return False


def run_live(scenario_path: Path, out: Path, duration_s: float, steady_from_s: float,
             seed: int, domain_id: int, record: bool, rate_hz: float, use_sim_time: bool,
             quiet: bool, stamp_is_sample: bool = True) -> dict[str, Any]:
    """Run the two nodes over DDS and return ``live_metrics`` (plus ``t_start``)."""
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    env = _child_env(domain_id)
    children = Children(out, env)
    py = sys.executable
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO, domain_id=domain_id)
    monitor = None
    try:
        monitor = _make_monitor(use_sim_time)
        executor = SingleThreadedExecutor()
        executor.add_node(monitor)
        if record:
            topics = _record_topics()
            if topics is not None:
                children.start('recorder', [py, '-m', 'ipid_controller.bag.cli', 'record',
                                            '-o', str(out / 'bag')] + topics)
            elif not quiet:
                print(f'{PROG}: the bag recorder is not available: not recording')
        # The controller first: once its ipid/u reaches the monitor (it publishes zero
        # commands while it waits for a measurement) the monitor sees every step; then the
        # simulator, whose first pose starts the controller and the reference clock.
        ctrl_cmd = [py, '-m', 'ipid_controller.controller_node', '--ros-args',
                    '--params-file', str(scenario_path)]
        if use_sim_time:
            ctrl_cmd += ['-p', 'use_sim_time:=true']
        children.start('ipid_controller', ctrl_cmd)
        rec = monitor.rec

        def controller_seen() -> bool:
            # under sim time the controller does not step before the simulator's /clock
            found = bool(rec['u']) or (use_sim_time and monitor.count_publishers('ipid/u') > 0)
            return found and monitor.count_publishers('ipid/measurement') > 0

        if not _spin_until(executor, controller_seen, START_TIMEOUT_S, children):
            raise RunError(f'no ipid/u from the controller within {START_TIMEOUT_S:g} s '
                           '(DDS discovery failed?)')
        recording = any(name == 'recorder' for name, _p, _l in children.procs)
        if recording:
            # the recorder must see the controller's first step with a measurement too
            # (a bag re-run needs them all)
            def recorder_ready() -> bool:
                return (monitor.count_subscribers('ipid/measurement') >= 2
                        and monitor.count_subscribers('ipid/u') >= 2)

            if not _spin_until(executor, recorder_ready, 10.0, children) and not quiet:
                print(f'{PROG}: the recorder has not subscribed yet; starting anyway')
        sim_topics = ('pose', 'odom', 'ground_truth')
        before = {t: monitor.count_subscribers(t) for t in sim_topics}
        # With a recorder the simulator starts paused: DDS discovery of a new process takes
        # 0.3 s or, often, about 3 s, and a bag that starts after the controller's first
        # measurements cannot be played back. It is started once the recorder subscribed.
        children.start('sim_unicycle', [py, '-m', 'sim_unicycle.sim_node', '--ros-args',
                                        '--params-file', str(scenario_path),
                                        '-p', f'noise.seed:={seed}',
                                        '-p', f'paused:={str(recording).lower()}'])
        if recording:
            def recorder_on_sim() -> bool:
                return all(monitor.count_subscribers(t) > before[t] for t in sim_topics)

            if not _spin_until(executor, recorder_on_sim, 15.0, children) and not quiet:
                print(f'{PROG}: the recorder has not subscribed to the simulator yet; '
                      'starting anyway')
            _spin_until(executor, lambda: False, 0.3, children)  # its readers match
            _set_parameter(monitor, executor, children, 'sim_unicycle', 'paused', False)
        if not _spin_until(executor, lambda: bool(rec['meas']), START_TIMEOUT_S, children):
            raise RunError(f'no measurement reached the controller within {START_TIMEOUT_S:g} '
                           's (DDS discovery failed?)')
        t_start = rec['meas'][0][0]
        next_print = 1.0
        last_progress = time.monotonic()
        n_u = 0
        while True:
            executor.spin_once(timeout_sec=0.02)
            children.check()
            t = rec['u'][-1][0] - t_start if rec['u'] else 0.0
            if len(rec['u']) != n_u:
                n_u, last_progress = len(rec['u']), time.monotonic()
            elif time.monotonic() - last_progress > 5.0:
                raise RunError('the controller stopped publishing ipid/u for 5 s')
            if t >= next_print and not quiet:
                print(_progress(t, rec), flush=True)
                next_print += 1.0
            if t >= duration_s:
                break
        # Let the last messages arrive, then stop the controller first (final zero Twist).
        _spin_until(executor, lambda: False, 0.2, children)
        children.stop('ipid_controller')
        _spin_until(executor, lambda: False, 0.2, _NoChildren())
        np.savez_compressed(out / 'live.npz', t_start=t_start,
                            **{k: np.asarray(v, dtype=float) for k, v in rec.items()})
        live = live_metrics(rec, t_start, duration_s, steady_from_s, rate_hz,
                            stamp_is_sample)
        live['t_start'] = t_start
        return live
    finally:
        children.stop_all()
        if monitor is not None:
            monitor.destroy_node()
        rclpy.try_shutdown()


class _NoChildren:
    def check(self) -> None:
        pass


def _record_topics() -> Optional[list[str]]:
    try:
        import ipid_controller.bag.cli  # noqa: F401
        from ipid_controller.bag.topics import DEFAULT_TOPICS
    except Exception:  # noqa: B902 (any failure means: recorder not usable)
        return None
    return list(dict.fromkeys(list(DEFAULT_TOPICS) + ['/ipid/measurement']))


def _progress(t: float, rec: dict[str, list]) -> str:
    if not rec['ref'] or not rec['gt']:
        return f't={t:5.1f} s  (waiting for the reference)'
    _s, rx, ry = rec['ref'][-1]
    gt = rec['gt'][-1]
    return (f't={t:5.1f} s  error={math.hypot(gt[1] - rx, gt[2] - ry):.3f} m  '
            f'v={gt[3]:+.2f} m/s')


def _fmt(x: Any) -> str:
    return f'{x:.4f}' if isinstance(x, float) else str(x)


def report(live: dict[str, Any], offline: dict[str, Any], loop: LoopModel,
           offline_seeds: Optional[dict[str, Any]] = None) -> str:
    """Format the side-by-side table printed at the end of a run."""
    rows = ['                      live      offline']
    for k in ('rmse_m', 'max_error_m', 'final_error_m', 'final_speed_mps', 'control_effort'):
        rows.append(f'{k:<18} {_fmt(live[k]):>9} {_fmt(offline[k]):>12}')
    ratio = live['rmse_m'] / offline['rmse_m'] if offline['rmse_m'] > 0 else math.inf
    lat = live['latency_s']
    ms = 1e3
    rows += [
        f'live/offline RMSE   {ratio:.3f} (same seed)',
        f'control rate        {live["rate_hz"]:.2f} Hz  (period jitter p50 '
        f'{live["jitter_s"]["p50"] * ms:.3f} ms, p99 {live["jitter_s"]["p99"] * ms:.3f} ms, '
        f'max period {live["period_s"]["max"] * ms:.1f} ms)',
        f'latency p50/p99     transport {lat["transport"]["p50"] * ms:.2f}/'
        f'{lat["transport"]["p99"] * ms:.2f} ms, command {lat["command"]["p50"] * ms:.2f}/'
        f'{lat["command"]["p99"] * ms:.2f} ms, sim->ctrl->sim {lat["loop"]["p50"] * ms:.2f}/'
        f'{lat["loop"]["p99"] * ms:.2f} ms',
        f'offline loop model  transport {loop.transport_s * ms:.2f} ms, command '
        f'{loop.cmd_latency_s * ms:.2f} ms, jitter {loop.jitter_s * ms:.3f} ms, stalls '
        f'{loop.stall_prob:.4f} x {loop.stall_max_s * ms:.1f} ms',
    ]
    if offline_seeds is not None and len(offline_seeds['seeds']) > 1:
        n = len(offline_seeds['seeds'])
        mean = offline_seeds['mean_rmse_m']
        rows.insert(7, f'offline rmse_m over {n} seeds: {mean:.4f} +- '
                       f'{offline_seeds["std_rmse_m"]:.4f} '
                       f'(live/mean {live["rmse_m"] / mean:.3f})')
    return '\n'.join(rows)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``ipid_run``; return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except RunError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    # Ctrl-C and SIGTERM stop the run (and its children) cleanly, also when this process was
    # started with SIGINT ignored (a background job of a non-interactive shell)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        return _main(args)
    except ConfigError as exc:  # bad input: 2, as argparse and every executable here
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except RunError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130


def _main(args: argparse.Namespace) -> int:
    scenario_path = Path(args.scenario) if args.scenario else default_scenario()
    scenario = load_scenario(scenario_path)  # every section checked: one line if bad
    setup = scenario.controller_setup()
    ctrl_flat, config = setup.flat, setup.config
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
    if args.domain_id is not None:
        domain = args.domain_id
    else:
        try:
            domain = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
        except ValueError:
            raise RunError(f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]!r} is not an '
                           'integer') from None
    out = Path(args.out) if args.out else Path('runs') / datetime.now().strftime(
        '%Y%m%d-%H%M%S')
    if not args.no_record and (out / 'bag').exists():
        raise RunError(f'{out / "bag"} exists already, not overwriting (choose another --out '
                       'or --no-record)')
    try:
        out.mkdir(parents=True, exist_ok=True)
        scen_copy = out / scenario_path.name
        if scen_copy.resolve() != scenario_path.resolve():
            shutil.copyfile(scenario_path, scen_copy)
    except OSError as exc:
        raise RunError(f'{out}: cannot write ({exc.strerror})') from None
    use_sim_time = bool(sim_p['publish_clock'])
    if not args.quiet:
        print(f'{PROG}: {scenario_path} for {duration:g} s, seed {seed}, domain {domain}, '
              f'output {out}', flush=True)
    stamp_is_sample = not setup.stamps_on_arrival(use_sim_time)
    live = run_live(scen_copy, out, duration, steady, seed, domain, not args.no_record,
                    config['rate_hz'], use_sim_time, args.quiet, stamp_is_sample)
    loop = loop_model_from(live, config['rate_hz'])
    runs = []
    for k in range(args.offline_seeds):
        res = run_closed_loop(ctrl_flat, scenario.sim, duration_s=duration, seed=seed + k,
                              loop=loop, stamp_on_arrival=not stamp_is_sample)
        runs.append({'seed': seed + k, **metrics(res, steady_from_s=steady)})
    offline = dict(runs[0])
    offline.pop('seed')
    offline['rate_hz'] = float(config['rate_hz'])
    rmses = np.array([r['rmse_m'] for r in runs])
    offline_seeds = {'seeds': runs, 'mean_rmse_m': float(np.mean(rmses)),
                     'std_rmse_m': float(np.std(rmses))}
    keys = ('rmse_m', 'max_error_m', 'final_error_m', 'final_speed_mps', 'control_effort')
    run = {'seed': seed, **{k: live[k] for k in keys}, 'live': live, 'offline': offline}
    ratio = live['rmse_m'] / offline['rmse_m'] if offline['rmse_m'] > 0 else None
    preset = setup.preset or 'default'
    doc = {
        # the keys of ipid_offline's metrics.json (per run: the live figures)
        'scenario': str(scenario_path), 'controller': preset, 'duration_s': duration,
        'steady_from_s': steady, 'loop': {f: getattr(loop, f) for f in loop.__dataclass_fields__},
        **summarize([{k: run[k] for k in ('seed',) + keys}]),
        # and the live run's own
        'live': {k: live[k] for k in keys},
        'offline': offline,
        'offline_seeds': offline_seeds,
        'live_over_offline_rmse': ratio,
        'live_over_offline_mean_rmse': live['rmse_m'] / offline_seeds['mean_rmse_m'],
        'rate_hz': live['rate_hz'],
        'jitter_p50_s': live['jitter_s']['p50'],
        'jitter_p99_s': live['jitter_s']['p99'],
        'latency_s': live['latency_s'],
        'domain_id': domain,
    }
    doc['runs'] = [run]
    (out / 'metrics.json').write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    print(report(live, offline, loop, offline_seeds))
    print(f'{PROG}: wrote {out / "metrics.json"}')
    if (out / 'bag').is_dir():
        _report_bag(out)
    return 0


def _report_bag(out: Path) -> None:
    """Report from the bag alone (``ipid_bag report``) into ``out/report``."""
    from .bag.errors import BagError
    from .bag.report import write_report
    try:
        report_dir, _metrics = write_report(out / 'bag', out / 'report')
    except BagError as exc:
        print(f'{PROG}: no report from the bag: {exc}')
        return
    print(f'{PROG}: report from the bag (metrics.json, figures) in {report_dir}')


if __name__ == '__main__':
    sys.exit(main())
