"""
Live test of the timed path over DDS: the paper's sinusoid as a nav_msgs/Path against itself.

``sim_unicycle`` and ``ipid_controller`` (``config/paper_tracking.yaml``, ``reference.type:
path``) run as subprocesses in a random ROS domain with localhost discovery; the test's node
publishes the paper's tracking sinusoid (x = sin 2t, y = sin t/2) sampled every 0.1 s as a
timed ``nav_msgs/Path`` (stamps of another epoch: only their differences count) and records
``reference`` (what the controller tracks, stamped with the time it is due) and
``ground_truth``.

One run, two scores of the same robot motion, so the run-to-run spread of the live loop
(about +-25 % between idle runs) cancels: the tracking RMSE against the path's reference as
the controller tracked it, and against the analytic sinusoid started when the path was
received (the parameter reference, with its time origin at the receipt). Their ratio is the
claim of issue 12 (a timed path within 10 % of the same reference given as parameters).

The receipt time: the origin of the sinusoid fitted to the tracked reference, which must lie
between the publication of the path and the controller's ``path: following`` log line (the
receipt is read before it). The log line's own time cannot be the origin: it comes a few ms
after the receipt (the conversion, the spline, the logging), and the ratio moves by about
3 % per ms of origin (the robot lags the reference by about 5 ms, so a sinusoid started
later fits it better). So the ratio itself is about 1 whenever the tracked reference is the
sinusoid; what catches a broken path reference is the window and the 0.1 mm check of the
tracked reference against the sinusoid. Injected locally (not kept), each failed: a pose due
one sample early or late (fitted origin 87-91 ms before, 108-114 ms after the publication;
the ratio with the sinusoid started at the logged receipt 0.12-0.13), the origin at the first
pose's stamp (3 s off), at the next step (1-2 ms after the logged receipt) or 20 ms late
(the window); positions interpolated linearly (5.0 mm off the sinusoid: the 0.1 mm check;
the ratio, 1.05, passed). The receipt read after the conversion (0.8 ms late) passes here;
the in-process test below fails it.

``live_run`` is also used by ``bench/bench_path.py --live``. No wall-clock rate or latency is
asserted. In process (no DDS): the receipt is read before the path is converted.
"""
from __future__ import annotations

import math
import os
from pathlib import Path as FsPath
import random
import re
import subprocess
import sys
import time
from typing import Any

from geometry_msgs.msg import PointStamped, PoseStamped
from ipid_controller.bag.recorder import stop_recorder_process as _stop  # any child
from ipid_controller.core.metrics import tracking_error
from live_env import ros_env
from nav_msgs.msg import Odometry, Path
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

REPO = FsPath(__file__).resolve().parents[1]
SCENARIO = REPO / 'config' / 'paper_tracking.yaml'
PY = sys.executable
SAMPLE_S = 0.1  # the path's pose spacing (10 Hz)
PATH_S = 25.0  # the path's duration (beyond the scored window: no end effect)
DURATION_S = 20.0  # scored as the scenario: RMSE over [10 s, 20 s] after the receipt
STEADY_FROM_S = 10.0
RATIO_TOL = 0.10
#: the console format the receipt is read from (rcutils' default, set so that no user
#: setting changes it)
LOG_FORMAT = '[{severity}] [{time}] [{name}]: {message}'
_RECEIPT = re.compile(r'\[INFO\] \[(\d+\.\d+)\] \[ipid_controller\]: path: following')


def sinusoid(t: np.ndarray) -> np.ndarray:
    """Return the paper's tracking reference (x = sin 2t, y = sin t/2) at ``t``, shape (n, 2)."""
    t = np.asarray(t, dtype=float)
    return np.column_stack([np.sin(2.0 * t), np.sin(0.5 * t)])


def sinusoid_path(stamp0_ns: int) -> Path:
    """Return the sinusoid sampled every ``SAMPLE_S`` over ``PATH_S`` as a timed Path."""
    msg = Path()
    msg.header.frame_id = 'odom'
    n = int(round(PATH_S / SAMPLE_S)) + 1
    xy = sinusoid(np.arange(n) * SAMPLE_S)
    for i in range(n):
        ps = PoseStamped()
        ps.header.frame_id = 'odom'
        ns = stamp0_ns + i * int(round(SAMPLE_S * 1e9))
        ps.header.stamp.sec, ps.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        ps.pose.position.x, ps.pose.position.y = float(xy[i, 0]), float(xy[i, 1])
        ps.pose.orientation.w = 1.0
        msg.poses.append(ps)
    return msg


def _sec(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def live_run(domain: int, path: bool = True, duration_s: float = DURATION_S
             ) -> dict[str, Any]:
    """
    Run both nodes in ``domain`` for ``duration_s`` of tracking; return the recorded rows.

    ``path``: ``reference.type: path`` and the sinusoid sent as a timed path once the robot
    is up; else the scenario's sinusoid from parameters (started at the first measurement).
    Returns a dict: ``ref`` (n, 3) stamp, x, y of ``reference``; ``gt`` (m, 3) stamp, x, y
    of ``ground_truth``; ``t_pub`` (the time just before the path was published, NaN
    without a path), ``t_log`` (the time of the controller's one ``path: following`` log
    line, else None), ``log`` (the controller's output).
    """
    env = dict(ros_env(domain), RCUTILS_CONSOLE_OUTPUT_FORMAT=LOG_FORMAT)

    def start(module: str, *extra: str) -> subprocess.Popen:
        return subprocess.Popen([PY, '-m', module, '--ros-args', '--params-file',
                                 str(SCENARIO), *extra], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True)

    sim = start('sim_unicycle.sim_node')
    ctrl = start('ipid_controller.controller_node',
                 *(['-p', 'reference.type:=path'] if path else []))
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node(f'path_probe_{os.getpid()}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    ref: list[tuple[float, float, float]] = []
    gt: list[tuple[float, float, float]] = []
    node.create_subscription(PointStamped, 'reference', lambda m: ref.append(
        (_sec(m.header.stamp), m.point.x, m.point.y)), 100)
    node.create_subscription(Odometry, 'ground_truth', lambda m: gt.append(
        (_sec(m.header.stamp), m.pose.pose.position.x, m.pose.pose.position.y)), 100)
    pub = node.create_publisher(Path, 'path', 10)

    def spin(seconds: float, until=lambda: False) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.005)
            if until():
                return True
        return False

    t_pub = math.nan
    log = ''
    try:
        # the controller has the path subscription and the simulator runs: the robot at rest
        ready = spin(60.0, lambda: pub.get_subscription_count() > 0 and len(gt) > 10)
        assert ready, 'the nodes did not come up'
        if path:
            spin(1.0)  # the controller receives measurements (status no_path)
            assert not ref, 'reference published before any path'
            t_pub = time.time()
            # stamps of another epoch than now (3 s ago): only their differences count
            pub.publish(sinusoid_path(int((t_pub - 3.0) * 1e9)))
        else:
            assert spin(30.0, lambda: bool(ref)), 'no reference published'
        spin(duration_s + 0.5)
    finally:
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        _stop(ctrl)
        log = ctrl.stdout.read()
        _stop(sim)
        sim.stdout.read()
    found = _RECEIPT.findall(log)
    return {'ref': np.asarray(ref, dtype=float).reshape(-1, 3),
            'gt': np.asarray(gt, dtype=float).reshape(-1, 3), 't_pub': t_pub,
            't_log': float(found[0]) if len(found) == 1 else None, 'log': log}


def fitted_origin(ref: np.ndarray) -> float:
    """
    Time origin of the sinusoid fitted to the first second of tracked references.

    ``y = sin((s - o) / 2)`` is monotonic there: ``o = s - 2 asin(y)`` per sample, the median.
    """
    s0 = ref[0, 0]
    first = ref[ref[:, 0] < s0 + 1.0]
    return float(np.median(first[:, 0] - 2.0 * np.arcsin(np.clip(first[:, 2], -1.0, 1.0))))


def score(run: dict[str, Any], origin: float, duration_s: float = DURATION_S,
          steady_from_s: float = STEADY_FROM_S) -> dict[str, float]:
    """
    Tracking RMSE of the ground truth against the tracked path and the analytic sinusoid.

    At every ``reference`` stamp ``s`` with ``s - origin`` in ``[steady_from_s, duration_s]``
    (the time a command is due, as ``ipid_run`` scores): the true position (interpolated)
    against the published reference (``rmse_path_m``) and against ``sinusoid(s - origin)``
    (``rmse_param_m``); ``ratio`` is the first over the second. ``ref_gap_m``: the largest
    distance between the two references over ``[0, duration_s]``.
    """
    ref, gt = run['ref'], run['gt']
    gt = gt[np.argsort(gt[:, 0])]
    t = ref[:, 0] - origin
    tracked = ref[(t >= 0.0) & (t <= duration_s)]
    gap = float(np.max(tracking_error(tracked[:, 1:3], sinusoid(tracked[:, 0] - origin))))
    win = ref[(t >= steady_from_s) & (t <= duration_s) & (ref[:, 0] >= gt[0, 0])
              & (ref[:, 0] <= gt[-1, 0])]
    truth = np.column_stack([np.interp(win[:, 0], gt[:, 0], gt[:, 1]),
                             np.interp(win[:, 0], gt[:, 0], gt[:, 2])])
    analytic = sinusoid(win[:, 0] - origin)
    rmse_path = float(np.sqrt(np.mean(tracking_error(truth, win[:, 1:3]) ** 2)))
    rmse_param = float(np.sqrt(np.mean(tracking_error(truth, analytic) ** 2)))
    return {'rmse_path_m': rmse_path, 'rmse_param_m': rmse_param,
            'ratio': rmse_path / rmse_param, 'samples': int(len(win)),
            'ref_gap_m': gap}


def test_timed_path_tracks_as_the_parameter_sinusoid_live():
    """
    Check that a timed path of the paper's sinusoid is tracked as the sinusoid from parameters.

    One live run: the tracked reference is the sinusoid to 0.1 mm, started between the
    publication of the path and its logged receipt; the RMSE of the robot against the
    tracked path is within 10 % of its RMSE against that sinusoid.
    """
    run = live_run(random.SystemRandom().randint(100, 230))
    log = run['log']
    assert run['t_log'] is not None, log  # exactly one 'path: following' line
    assert 'path: following 251 poses, timed, ' in log, log
    ref, gt = run['ref'], run['gt']
    expected = DURATION_S * 100.0  # steps and ground-truth samples, at 100 Hz
    assert len(ref) > 0.5 * expected and len(gt) > 0.5 * expected, (len(ref), len(gt))
    t_pub, t_log = run['t_pub'], run['t_log']
    origin = fitted_origin(ref)
    # the receipt: after the publication, read just before the log line (0.1 ms of slack:
    # float stamps near 1.8e9 s, the fit)
    assert t_pub - 1e-4 <= origin <= t_log + 1e-4, (
        f'tracked sinusoid starts {(origin - t_pub) * 1e3:.1f} ms after the publication, '
        f'the receipt was logged {(t_log - t_pub) * 1e3:.1f} ms after it; ratio with the '
        f'sinusoid started at the logged receipt {score(run, t_log)["ratio"]:.3f}')
    s = score(run, origin)
    assert s['ref_gap_m'] < 1e-4, s  # the 10 Hz spline is within 4.2e-6 m of the sinusoid
    assert s['samples'] > 0.5 * (DURATION_S - STEADY_FROM_S) * 100.0, s
    assert abs(s['ratio'] - 1.0) <= RATIO_TOL, s
    assert s['rmse_path_m'] < 0.1, s  # it tracks (0.016-0.022 m idle)


def test_receipt_is_read_before_the_path_is_converted(monkeypatch):
    """
    Check that the time origin of a path is its receipt, not the end of its conversion.

    In process, no DDS traffic: the node clock read when the path is validated and splined
    (``path_from_poses``) is not earlier than the receipt queued with it. Read after the
    conversion, the origin was late by the conversion (about 3 us a pose with the message
    conversion and the spline: 0.8 ms for these 251 poses, 30 ms for 10000).
    """
    from ipid_controller import node_interfaces
    from ipid_controller.controller_node import IpidControllerNode
    from rclpy.parameter import Parameter

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=random.SystemRandom().randint(100, 230))
    try:
        node = IpidControllerNode(context=context, parameter_overrides=[
            Parameter('reference.type', Parameter.Type.STRING, 'path')])
        convert = node_interfaces.path_from_poses
        seen: list[int] = []

        def recording(*args: Any, **kwargs: Any) -> Any:
            seen.append(node.get_clock().now().nanoseconds)
            return convert(*args, **kwargs)

        monkeypatch.setattr(node_interfaces, 'path_from_poses', recording)
        # the node's step thread would apply (and take) the request
        monkeypatch.setattr(node.interfaces, 'apply_pending', lambda *_args: None)
        node.interfaces._on_path(sinusoid_path(1_797_000_000_000_000_000))
        (kind, ref, recv), = node.interfaces._requests
        assert kind == 'reference' and ref.timed and len(seen) == 1
        recv_ns = recv.sec * 1_000_000_000 + recv.nanosec
        assert recv_ns <= seen[0], (
            f'receipt read {(recv_ns - seen[0]) * 1e-6:.3f} ms after the conversion began')
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
