"""
Live tests of issue 12's interfaces over DDS.

Stamped cmd_vel, path and goal references with their bad input, ~/stop and ~/start,
/diagnostics levels.

``sim_unicycle`` and ``ipid_controller`` run as subprocesses with ``ROS_DOMAIN_ID`` random in
100-230 and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; the test's node runs in a private
``Context`` on the same domain. No wall-clock rate or latency is asserted.
"""
from __future__ import annotations

import math
import os
from pathlib import Path as FsPath
import random
import signal
import subprocess
import sys
import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseStamped, TwistStamped, Vector3Stamped
from ipid_controller.bag.recorder import stop_recorder_process as _stop  # any child
from live_env import ros_env
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

REPO = FsPath(__file__).resolve().parents[1]
SCENARIO = REPO / 'config' / 'paper_tracking.yaml'
DOMAIN = random.SystemRandom().randint(100, 230)
ENV = ros_env(DOMAIN)
PY = sys.executable
SIM = [PY, '-m', 'sim_unicycle.sim_node']
CTRL = [PY, '-m', 'ipid_controller.controller_node']
DELAY_S = 0.01  # delay.command_s default: reference stamps are t_now + this


def _start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True)


def _sec(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _ns(stamp: Any) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class Probe:
    """The test's node: records stamped commands, references, diagnostics, ground truth."""

    def __init__(self) -> None:
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=DOMAIN)
        self.node = Node(f'probe_{os.getpid()}', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.cmd: list[tuple[float, int, float, float, str]] = []
        self.u: list[int] = []
        self.ref: list[tuple[float, float, float, float]] = []
        self.gt: list[tuple[float, float, float, float]] = []
        self.diag: list[tuple[float, DiagnosticStatus]] = []
        n = self.node
        n.create_subscription(TwistStamped, 'cmd_vel', self._on_cmd, 100)
        n.create_subscription(Vector3Stamped, 'ipid/u', lambda m: self.u.append(
            _ns(m.header.stamp)), 100)
        n.create_subscription(PointStamped, 'reference', lambda m: self.ref.append(
            (time.monotonic(), _sec(m.header.stamp), m.point.x, m.point.y)), 100)
        n.create_subscription(Odometry, 'ground_truth', self._on_gt, 100)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.path_pub = n.create_publisher(Path, 'path', 10)
        self.goal_pub = n.create_publisher(PoseStamped, 'goal_pose', 10)
        self.stop_client = n.create_client(Trigger, '/ipid_controller/stop')
        self.start_client = n.create_client(Trigger, '/ipid_controller/start')

    def _on_cmd(self, m: TwistStamped) -> None:
        self.cmd.append((time.monotonic(), _ns(m.header.stamp), m.twist.linear.x,
                         m.twist.angular.z, m.header.frame_id))

    def _on_gt(self, m: Odometry) -> None:
        p = m.pose.pose.position
        self.gt.append((time.monotonic(), p.x, p.y, m.twist.twist.linear.x))

    def _on_diag(self, m: DiagnosticArray) -> None:
        for st in m.status:
            if st.name == 'ipid_controller: loop':
                self.diag.append((time.monotonic(), st))

    def spin(self, seconds: float, until: Callable[[], bool] = lambda: False) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)
            if until():
                return True
        return False

    def call(self, client: Any) -> Any:
        assert client.wait_for_service(timeout_sec=15.0), client.srv_name
        fut = client.call_async(Trigger.Request())
        self.spin(10.0, fut.done)
        assert fut.done(), f'no answer from {client.srv_name}'
        return fut.result()

    def wait_diag(self, level: bytes | None, seconds: float,
                  status: str = '') -> DiagnosticStatus:
        """Wait for a loop status with ``level`` (None: any) and the key ``status``, if given."""
        k = len(self.diag)

        def match(d: DiagnosticStatus) -> bool:
            return ((level is None or d.level == level)
                    and (not status or _kv(d)['status'] == status))

        def found() -> bool:
            return any(match(d) for _t, d in self.diag[k:])
        assert self.spin(seconds, found), (level, status, [
            (d.level, d.message, _kv(d)) for _t, d in self.diag[k:]])
        return [d for _t, d in self.diag[k:] if match(d)][0]

    def at_rest_near(self, x: float, y: float, tol: float) -> bool:
        """Return whether the last 5 ground-truth samples are near (x, y) and at rest."""
        last = self.gt[-5:]
        return len(last) == 5 and all(
            math.hypot(g[1] - x, g[2] - y) < tol and g[3] == 0.0 for g in last)

    def close(self) -> None:
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


def _kv(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


@pytest.fixture
def probe():
    p = Probe()
    yield p
    p.close()


def test_diagnostics_levels_stamped_cmd_vel_and_stop_start(probe):
    """
    Check the diagnostics levels, stamped cmd_vel, ~/stop and ~/start on one pair of nodes.

    Controller alone: diagnostics ERROR (no measurement after 5 s); with the (stamped)
    simulator: OK, stamped commands stamped with the step time drive the robot; ~/stop gives
    zero and the reference at its start; ~/start restarts the reference from now; the
    simulator frozen: WARN (timeout).
    """
    stamped = ['-p', 'cmd_vel.stamped:=true']
    ctrl = _start(CTRL + ['--ros-args', '--params-file', str(SCENARIO)] + stamped)
    sim = None
    try:
        err = probe.wait_diag(DiagnosticStatus.ERROR, 30.0)
        kv = _kv(err)
        assert 'no measurement' in err.message and kv['status'] == 'waiting', kv
        assert err.hardware_id == 'none' and int(kv['steps']) > 0
        assert set(kv) == {'rate_hz', 'measurement_age_ms_p50', 'measurement_age_ms_p99',
                           'steps', 'dropped_measurements', 'status'}
        assert not any(c[2] or c[3] for c in probe.cmd)  # zero until measurements
        sim = _start(SIM + ['--ros-args', '--params-file', str(SCENARIO)] + stamped)
        ok = probe.wait_diag(DiagnosticStatus.OK, 60.0, status='ok')
        age50 = float(_kv(ok)['measurement_age_ms_p50'])
        assert math.isfinite(age50) and age50 >= 0.0

        # stamped commands: frame base_link, stamp = the step time (the ipid/u stamp)
        assert probe.spin(10.0, lambda: any(g[3] != 0.0 for g in probe.gt)), \
            'the simulator did not take the stamped commands'
        moving = [c for c in probe.cmd if c[2] != 0.0]
        probe.spin(0.3)  # the ipid/u of the same steps
        assert moving and {c[4] for c in probe.cmd} == {'base_link'}
        u_stamps = set(probe.u)
        # a wrong stamp (zero, the publish or receive time) would match none; a loaded
        # probe loses some of either topic (41 of 50 matched once at load 11)
        matched = sum(c[1] in u_stamps for c in moving)
        assert matched >= 0.5 * len(moving), (matched, len(moving))
        assert all(b[1] > a[1] for a, b in zip(probe.cmd, probe.cmd[1:]))

        # ~/stop: zero commands and the robot at rest; the reference is still published,
        # at the sinusoid's t = 0 (where start resumes it)
        k = len(probe.cmd)
        res = probe.call(probe.stop_client)
        assert res.success
        probe.spin(1.5)
        zeros = [i for i, c in enumerate(probe.cmd[k:]) if c[2] == 0.0 and c[3] == 0.0]
        assert zeros, 'no zero command after ~/stop'
        after = probe.cmd[k + zeros[0]:]
        assert len(after) >= 5 and all(c[2] == 0.0 and c[3] == 0.0 for c in after)
        assert probe.gt[-1][3] == 0.0
        # references of the stopped steps: stamped t_now + delay from the first zero step on
        stop_ns = after[0][1] + int(DELAY_S * 1e9)
        refs = [r for r in probe.ref if r[1] >= stop_ns * 1e-9 - 1e-4]
        assert len(refs) >= 5 and all(abs(r[2]) < 1e-12 and abs(r[3]) < 1e-12 for r in refs)

        # ~/start: the reference restarts from now: x_r = sin(2 t'), y_r = sin(t'/2) with
        # t' = stamp - (first stamp after start) + delay
        assert probe.call(probe.start_client).success
        t_start = time.monotonic()
        assert probe.spin(5.0, lambda: any(c[0] > t_start and c[2] != 0.0
                                           for c in probe.cmd)), 'no motion after start'
        probe.spin(1.0)
        moved = [r for r in probe.ref if r[0] > t_start and (r[2] or r[3])]
        assert len(moved) >= 5

        # the time origin from the first one received (y_r = sin(t'/2) is monotonic here):
        # within 0.5 s of it (not the tens of seconds of a reference that kept running),
        # and every later reference on the same restarted clock
        s0 = moved[0][1] - 2.0 * math.asin(moved[0][3])
        assert 0.0 < moved[0][1] - s0 < 0.5, moved[:3]
        for _t, s, x, y in moved:
            assert abs(x - math.sin(2.0 * (s - s0))) < 1e-6, (s - s0, x)
            assert abs(y - math.sin(0.5 * (s - s0))) < 1e-6, (s - s0, y)

        # the simulator frozen: WARN with status timeout
        os.kill(sim.pid, signal.SIGSTOP)
        try:
            warn = probe.wait_diag(DiagnosticStatus.WARN, 10.0, status='timeout')
            assert 'timed out' in warn.message
        finally:
            os.kill(sim.pid, signal.SIGCONT)
    finally:
        _stop(ctrl)
        if sim is not None:
            _stop(sim)


def _path(points: list[tuple[float, float]], frame: str = 'odom',
          stamps_ns: list[int] | None = None) -> Path:
    msg = Path()
    msg.header.frame_id = frame
    for k, (x, y) in enumerate(points):
        ps = PoseStamped()
        ps.header.frame_id = frame
        if stamps_ns is not None:
            ps.header.stamp.sec, ps.header.stamp.nanosec = divmod(stamps_ns[k], 1_000_000_000)
        ps.pose.position.x, ps.pose.position.y = float(x), float(y)
        ps.pose.orientation.w = 1.0
        msg.poses.append(ps)
    return msg


def _goal(x: float, y: float, frame: str = 'odom') -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y = x, y
    msg.pose.orientation.w = 1.0
    return msg


def test_path_then_goal_reached_at_rest_and_bad_input_rejected(probe):
    """
    Follow a path, then a goal, to rest; reject bad paths and goals.

    ``reference.type: path``: zero (status no_path) until a path; bad paths and goals are
    rejected naming the fault and change nothing; an arc-length path is followed to rest at
    its last pose; a goal_pose is then reached within 0.03 m at rest.
    """
    sim = _start(SIM + ['--ros-args', '-p', 'noise.std:=[0.005, 0.005]'])
    ctrl = _start(CTRL + ['--ros-args', '-p', 'reference.type:=path'])
    out = ''
    try:
        probe.wait_diag(None, 30.0, status='no_path')  # its level: the other test
        assert probe.spin(10.0, lambda: probe.path_pub.get_subscription_count() > 0
                          and probe.goal_pub.get_subscription_count() > 0)
        n_gt = len(probe.gt)
        # bad input, one of each kind; the same kind again after the 2 s throttle
        probe.path_pub.publish(_path([(1.0, 1.0)]))
        probe.path_pub.publish(_path([(0.0, 0.0), (1.0, 1.0)], frame='map'))
        probe.goal_pub.publish(_goal(math.nan, 1.0))
        probe.goal_pub.publish(_goal(1.0, 1.0, frame='map'))
        probe.spin(2.5)
        for _ in range(5):  # a burst: one warning
            probe.path_pub.publish(_path([(0.0, 0.0), (math.nan, 1.0), (2.0, 2.0)]))
        probe.spin(1.0)
        assert probe.diag[-1][1].level != DiagnosticStatus.ERROR
        assert _kv(probe.diag[-1][1])['status'] == 'no_path'
        assert len(probe.gt) > n_gt and all(g[3] == 0.0 for g in probe.gt)
        assert not any(c[2] or c[3] for c in probe.cmd) and not probe.ref

        # an arc-length path (stamps all zero): followed, then at rest at its last pose
        probe.path_pub.publish(_path([(0.0, 0.0), (0.5, 0.0), (1.0, 0.3)]))
        assert probe.spin(30.0, lambda: probe.at_rest_near(1.0, 0.3, 0.03)), probe.gt[-1]
        assert max(g[3] for g in probe.gt) > 0.1  # it did drive
        assert abs(probe.ref[-1][2] - 1.0) < 1e-9 and abs(probe.ref[-1][3] - 0.3) < 1e-9

        # a goal (empty frame_id: accepted), reached within 0.03 m at rest
        probe.goal_pub.publish(_goal(1.6, 0.6, frame=''))
        assert probe.spin(1.0, lambda: any(g[3] != 0.0 for g in probe.gt[-3:]))
        assert probe.spin(40.0, lambda: probe.at_rest_near(1.6, 0.6, 0.03)), probe.gt[-1]
    finally:
        _stop(ctrl)
        out = ctrl.stdout.read()
        _stop(sim)
    lines = out.splitlines()
    assert any('path rejected: path has 1 pose' in ln for ln in lines), out
    assert any("path rejected: frame_id 'map'" in ln for ln in lines), out
    assert any('goal_pose rejected: goal is not finite: (nan, 1.0)' in ln for ln in lines), out
    assert any("goal_pose rejected: frame_id 'map'" in ln for ln in lines), out
    assert sum('path pose 1 is not finite' in ln for ln in lines) == 1, out
    assert any('path: following 3 poses, along its arc length' in ln for ln in lines), out
    assert any('goal_pose: stabilising at (1.600, 0.600)' in ln for ln in lines), out


def test_in_process_path_conversion_timing_and_read_only_parameters():
    """
    Convert messages in the node, without DDS traffic.

    A timed Path becomes a timed reference from its receipt, on the next step; bad ones are
    rejected; a goal replaces it; the interface parameters are read-only.
    """
    from ipid_controller.controller_node import IpidControllerNode
    from ipid_controller.core.path_reference import PathReference
    from rclpy.parameter import Parameter

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    try:
        node = IpidControllerNode(context=context, parameter_overrides=[
            Parameter('reference.type', Parameter.Type.STRING, 'path')])
        ifc = node.interfaces
        t0 = 1_797_000_000_950_000_000  # epoch-like stamps (ns): only differences count
        msg = _path([(0.0, 0.0), (1.0, 0.0), (2.0, 1.0)],
                    stamps_ns=[t0, t0 + 100_000_000, t0 + 300_000_000])
        ifc._on_path(msg)
        node._tick()
        ref = node.controller.reference
        assert isinstance(ref, PathReference) and ref.timed
        np.testing.assert_allclose(ref.times_s, [0.0, 0.1, 0.3], atol=1e-9)
        origin = node.controller.reference_origin
        assert origin is not None and 0.0 <= node.controller.t_prev - origin < 1.0
        # rejected: another frame; one pose; the reference stays
        n = ifc.n_rejected
        ifc._on_path(_path([(0.0, 0.0), (1.0, 0.0)], frame='map'))
        ifc._on_path(_path([(0.0, 0.0)]))
        ifc._on_goal(_goal(math.inf, 0.0))
        node._tick()
        assert ifc.n_rejected == n + 3 and node.controller.reference is ref
        # a goal replaces the path, whatever the type
        ifc._on_goal(_goal(2.0, -1.0, frame='odom'))
        node._tick()
        assert node.controller.reference.point == (2.0, -1.0)
        for name, value in (('cmd_vel.stamped', True), ('cmd_vel.frame_id', 'x'),
                            ('diagnostics.period_s', 2.0)):
            kind = {bool: Parameter.Type.BOOL, str: Parameter.Type.STRING,
                    float: Parameter.Type.DOUBLE}[type(value)]
            res = node.set_parameters([Parameter(name, kind, value)])[0]
            assert not res.successful, name
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
