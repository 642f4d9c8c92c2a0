"""
Integration tests of the nodes: the real executables over DDS in an isolated domain.

Each test starts ``sim_unicycle``, ``ipid_controller`` or ``ipid_run`` as subprocesses with
``ROS_DOMAIN_ID`` random in 100-230 (for this module) and ``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST``; the test's own node runs in a private ``Context`` on the same domain.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time
from typing import Any, Callable

from geometry_msgs.msg import Pose2D, Twist, Vector3Stamped
from ipid_controller.bag.recorder import stop_recorder_process as _stop  # any child
from ipid_controller.controller_node import IpidControllerNode
from ipid_controller.core.params import CONTROLLER_PARAMS
from live_env import ros_env
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger
import yaml

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / 'config' / 'paper_tracking.yaml'
#: gains.k1 of SCENARIO (the default: the file does not set it)
SCENARIO_K1 = next(s.default for s in CONTROLLER_PARAMS if s.name == 'gains.k1')
DOMAIN = random.SystemRandom().randint(100, 230)
ENV = ros_env(DOMAIN)
PY = sys.executable
SIM = [PY, '-m', 'sim_unicycle.sim_node']
CTRL = [PY, '-m', 'ipid_controller.controller_node']
RUN = [PY, '-m', 'ipid_controller.run']


def _start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True)


class Probe:
    """The test's node: records cmd_vel and ipid/u with receive times, publishes poses."""

    def __init__(self) -> None:
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=DOMAIN)
        self.node = Node(f'probe_{os.getpid()}', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.cmd: list[tuple[float, float, float]] = []
        self.u: list[tuple[float, float, float, float]] = []
        self.gt: list[tuple[float, float, float, float, float]] = []
        self.node.create_subscription(Twist, 'cmd_vel', self._on_cmd, 100)
        self.node.create_subscription(Vector3Stamped, 'ipid/u', self._on_u, 100)
        self.node.create_subscription(Odometry, 'ground_truth', self._on_gt, 100)
        self.pose_pub = self.node.create_publisher(Pose2D, 'pose', 10)
        self.cmd_pub = self.node.create_publisher(Twist, 'cmd_vel', 10)
        self.reset_client = self.node.create_client(Trigger, 'reset')
        self.set_client = self.node.create_client(SetParameters,
                                                  '/ipid_controller/set_parameters')

    def _on_cmd(self, m: Twist) -> None:
        self.cmd.append((time.monotonic(), m.linear.x, m.angular.z))

    def _on_u(self, m: Vector3Stamped) -> None:
        s = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        self.u.append((s, m.vector.x, m.vector.y, m.vector.z))

    def _on_gt(self, m: Odometry) -> None:
        p = m.pose.pose.position
        s = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        self.gt.append((time.monotonic(), p.x, p.y, m.twist.twist.linear.x, s))

    def spin(self, seconds: float, until: Callable[[], bool] = lambda: False) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)
            if until():
                return True
        return False

    def set_parameter(self, name: str, value: float) -> Any:
        assert self.set_client.wait_for_service(timeout_sec=10.0)
        req = SetParameters.Request()
        req.parameters = [ParameterMsg(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))]
        fut = self.set_client.call_async(req)
        self.spin(10.0, fut.done)
        assert fut.done(), f'no answer to set_parameters {name}'
        return fut.result().results[0]

    def close(self) -> None:
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def probe():
    p = Probe()
    yield p
    p.close()


# ---------------------------------------------------------------------- without DDS traffic
@pytest.mark.parametrize('cmd', [SIM, CTRL, RUN], ids=['sim_unicycle', 'ipid_controller',
                                                       'ipid_run'])
def test_help(cmd):
    res = subprocess.run(cmd + ['--help'], env=ENV, capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    assert 'usage' in res.stdout
    if cmd is not RUN:
        assert 'rate_hz' in res.stdout  # the parameters are listed
        assert '2 for a bad parameter' in res.stdout  # the exit-code rule


BAD_FILES = [
    ('ipid_controller', {'gains': {'k1': -5.0}}, 'gains.k1'),
    ('ipid_controller', {'gains': {'k1': '5'}}, 'gains.k1'),  # string (an int is a float)
    ('ipid_controller', {'gains': {'k1': 0.0}}, 'gains.k1'),  # not Hurwitz
    ('ipid_controller', {'reference': {'type': 'spiral'}}, 'reference.type'),
    ('ipid_controller', {'gains': {'kl': 1.0}}, 'gains.kl'),  # misspelt
    ('ipid_controller', {'observer': {'meas_std': [0.02]}}, 'observer.meas_std'),
    ('sim_unicycle', {'rate_hz': 0.5}, 'rate_hz'),
    ('sim_unicycle', {'initial_pose': [0.0, 0.0]}, 'initial_pose'),
]


@pytest.mark.parametrize('node,params,name', BAD_FILES,
                         ids=[f'{n}-{k}' for n, _p, k in BAD_FILES])
def test_bad_parameter_file(tmp_path, node, params, name):
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump({node: {'ros__parameters': params}}))
    cmd = SIM if node == 'sim_unicycle' else CTRL
    res = subprocess.run(cmd + ['--ros-args', '--params-file', str(path)], env=ENV,
                         capture_output=True, text=True, timeout=30)
    lines = [ln for ln in (res.stdout + res.stderr).splitlines() if ln.strip()]
    assert res.returncode == 2, lines  # bad input (the README's exit-code rule)
    assert len(lines) == 1, lines
    assert name in lines[0] and 'Traceback' not in lines[0]


@pytest.mark.parametrize('content', ['gains: [1, 2', 'not a parameter file'])
def test_malformed_parameter_file(tmp_path, content):
    path = tmp_path / 'bad.yaml'
    path.write_text(content)
    res = subprocess.run(CTRL + ['--ros-args', '--params-file', str(path)], env=ENV,
                         capture_output=True, text=True, timeout=30)
    lines = [ln for ln in (res.stdout + res.stderr).splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1 and str(path) in lines[0], lines


def test_run_bad_input(tmp_path):
    res = subprocess.run(RUN + [str(tmp_path / 'missing.yaml'), '--out', str(tmp_path)],
                         env=ENV, capture_output=True, text=True, timeout=30)
    lines = [ln for ln in (res.stdout + res.stderr).splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1 and 'missing.yaml' in lines[0], lines
    res = subprocess.run(RUN + ['--duration', '-1'], env=ENV, capture_output=True, text=True,
                         timeout=30)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1


def test_run_never_replaces_an_earlier_run(tmp_path):
    """Refuse an --out holding results (exit 2) without --force; bad input creates nothing."""
    out = tmp_path / 'earlier'
    out.mkdir()
    (out / 'metrics.json').write_text('{"earlier": true}')
    res = subprocess.run(RUN + [str(SCENARIO), '--duration', '1', '--out', str(out)], env=ENV,
                         capture_output=True, text=True, timeout=60)
    lines = [ln for ln in (res.stdout + res.stderr).splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1, lines
    assert str(out) in lines[0] and '--force' in lines[0], lines
    assert (out / 'metrics.json').read_text() == '{"earlier": true}'
    assert sorted(p.name for p in out.iterdir()) == ['metrics.json']
    # bad input: refused before the output folder (nor its parents) is created
    bad = tmp_path / 'bad.yaml'
    doc = yaml.safe_load(SCENARIO.read_text())
    doc['ipid_offline'] = {'ros__parameters': {'duration_s': 'long'}}
    bad.write_text(yaml.safe_dump(doc))
    fresh = tmp_path / 'new' / 'run'
    for args in ([str(bad)], [str(SCENARIO), '--seed', str(2 ** 31 - 2)]):
        res = subprocess.run(RUN + args + ['--out', str(fresh)], env=ENV, capture_output=True,
                             text=True, timeout=60)
        lines = [ln for ln in (res.stdout + res.stderr).splitlines() if ln.strip()]
        assert res.returncode == 2 and len(lines) == 1, (args, lines)
        assert not (tmp_path / 'new').exists(), args
    # --out onto a file: refused before anything runs
    res = subprocess.run(RUN + [str(SCENARIO), '--out', str(out / 'metrics.json')], env=ENV,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and 'not a directory' in res.stderr, res.stderr


def test_descriptors_from_the_spec_tables():
    """In-process, private context: ranges and descriptions come from CONTROLLER_PARAMS."""
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    try:
        node = IpidControllerNode(context=context, parameter_overrides=[
            Parameter('gains.k1', Parameter.Type.DOUBLE, 30.0)])
        d = node.describe_parameter('gains.k1')
        assert d.floating_point_range[0].from_value == 0.0
        assert 'K1' in d.description
        assert node.get_parameter('gains.k1').value == 30.0
        assert node.describe_parameter('measurement.type').read_only
        assert 'pose' in node.describe_parameter('measurement.type').additional_constraints
        res = node.set_parameters([Parameter('gains.k2', Parameter.Type.DOUBLE, 0.0)])[0]
        assert not res.successful and 'Hurwitz' in res.reason
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_live_step_timer_is_on_the_clock_grid_of_its_period():
    """
    On the system clock every step lies in its own cell of the grid of its period.

    That is what lets ``ipid_bag play --lockstep`` repeat the live step times under sim time,
    where rcl puts the timer on multiples of its period. The step thread's deadlines are
    whole multiples of the period of CLOCK_REALTIME (an unaligned timer's are not: each check
    below would pass with probability 1e-7), each recorded step time is at or after its
    deadline and before the next multiple (however late the machine makes it), and a
    dynamic rate change realigns the grid.
    """
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    nodes = []  # destroyed whatever happens: a node left running disturbs the later tests
    try:
        for rate_hz in (100.0, 30.0):
            node = IpidControllerNode(context=context, parameter_overrides=[
                Parameter('rate_hz', Parameter.Type.DOUBLE, rate_hz)])
            nodes.append(node)
            stamps = []
            node.create_subscription(Vector3Stamped, 'ipid/u', lambda m: stamps.append(
                m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec), 100)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            period_ns = node.ticker.period_ns
            # the first deadline, not the next: on a busy machine the step thread may have
            # stepped before this line
            first = node.ticker.first_deadline_ns
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.01)
            assert period_ns == int(float(1.0 / rate_hz) * 1e9)
            assert first % period_ns == 0 and node.ticker.next_deadline_ns % period_ns == 0
            assert len(stamps) >= 3, stamps
            cells = [t // period_ns for t in stamps]
            assert all(t >= first for t in stamps)
            assert len(set(cells)) == len(cells), 'two steps in one period of the grid'
            if rate_hz == 100.0:
                res = node.set_parameters([Parameter('rate_hz', Parameter.Type.DOUBLE, 40.0)])
                assert res[0].successful
                end = time.monotonic() + 0.5
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.01)
                assert node.ticker.period_ns == 25_000_000
                assert node.ticker.next_deadline_ns % 25_000_000 == 0
            executor.remove_node(node)
            node.destroy_node()
            nodes.remove(node)
            assert not node.ticker.running
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


# ---------------------------------------------------------------------- over DDS
def test_live_tracking_matches_offline(tmp_path):
    """
    20 s of the paper tracking scenario over DDS: steady-state RMSE (t >= 6 s).

    Bounds: 0.04 m (issue 3) and 1.5 x the offline loop's mean over 5 seeds with the
    measured latency and jitter (the offline per-seed spread is about +-25 %). Over a 6 s
    window (12 s runs) single live runs measured 0.84-1.33 x in 10 runs and once 1.61 x (a
    fresh-clone CI run: omega saturating where v crosses 0 at a turn, 0.09 m for a moment);
    over 14 s (20 s runs) 0.90-1.15 x in 6 runs, so the run is 20 s long.
    """
    doc = yaml.safe_load(SCENARIO.read_text())
    doc['ipid_offline'] = {'ros__parameters': {'duration_s': 20.0, 'steady_from_s': 6.0}}
    scen = tmp_path / 'tracking20.yaml'
    scen.write_text(yaml.safe_dump(doc))

    def run(out: Path) -> tuple[dict, str]:
        res = subprocess.run(RUN + [str(scen), '--out', str(out), '--no-record', '--quiet',
                                    '--domain-id', str(DOMAIN), '--offline-seeds', '5',
                                    '--force'],
                             env=ENV, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr
        return json.loads((out / 'metrics.json').read_text()), res.stdout

    out = tmp_path / 'run'
    # an earlier run's results there: --force replaces them (its bag and report would pass
    # for this run's otherwise)
    (out / 'bag').mkdir(parents=True)
    (out / 'bag' / 'stale.mcap').write_bytes(b'')
    (out / 'report').mkdir()
    (out / 'metrics.json').write_text('{"stale": true}')
    m, text = run(out)
    assert 'stale' not in m and not (out / 'report').exists()
    live = m['runs'][0]
    good = live['rmse_m'] <= min(0.04, 1.5 * m['offline_seeds']['mean_rmse_m'])
    starved = live['live']['stalls'] > 0.02 * live['live']['samples']['u']
    if not good and starved:
        # Other processes starved this 2-core machine (> 2 % of the periods late by more
        # than 3 ms): that measures the machine, not the loop. Once more.
        out = tmp_path / 'run_again'
        m, text = run(out)
    assert (out / 'tracking20.yaml').is_file()
    live = m['runs'][0]
    for key in ('seed', 'rmse_m', 'final_error_m', 'final_speed_mps'):
        assert key in live
    # the steps in the window, against the periods in it (the timer ran all along; its rate
    # on a busy machine is bench/bench_live.py's business, not a test's)
    n_u = live['live']['samples']['u']
    assert n_u >= 0.5 * 20.0 * 100.0, n_u
    assert not (out / 'bag').exists() and not list(out.glob('.live-bag-*'))
    assert live['rmse_m'] <= 0.04, text
    assert live['rmse_m'] <= 1.5 * m['offline_seeds']['mean_rmse_m'], text
    assert m['loop']['transport_s'] > 0.0 and m['loop']['cmd_latency_s'] > 0.0
    # the RMSE recomputed here from the rows ipid_run kept (live.npz), independently of
    # run_analysis: the references within [t_start, t_start + 20 s] and the ground truth
    # interpolated at their stamps, over t >= 6 s
    rows = np.load(out / 'live.npz')
    t0, gt, ref = float(rows['t_start']), rows['gt'], rows['ref']
    gt = gt[np.argsort(gt[:, 0])]
    ref = ref[(ref[:, 0] >= gt[0, 0]) & (ref[:, 0] <= min(gt[-1, 0], t0 + 20.0 + 1e-9))]
    err = np.hypot(np.interp(ref[:, 0], gt[:, 0], gt[:, 1]) - ref[:, 1],
                   np.interp(ref[:, 0], gt[:, 0], gt[:, 2]) - ref[:, 2])
    steady = ref[:, 0] - t0 >= 6.0
    assert live['rmse_m'] == pytest.approx(float(np.sqrt(np.mean(err[steady] ** 2))),
                                           rel=1e-9)


def test_run_refuses_a_domain_in_use_and_picks_a_free_one(tmp_path):
    """A stray simulator on the domain asked for: one line, non-zero; by default another."""
    sim = _start(SIM + ['--ros-args', '-p', 'noise.enabled:=false'])
    try:
        time.sleep(1.0)
        res = subprocess.run(RUN + [str(SCENARIO), '--duration', '1', '--domain-id',
                                    str(DOMAIN), '--out', str(tmp_path / 'a'), '--no-record'],
                             env=ENV, capture_output=True, text=True, timeout=60)
        # found before the children start, or (DDS discovery can take seconds) before the
        # simulator is unpaused: one error line either way
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert res.returncode == 1 and len(lines) == 1, res.stdout + res.stderr
        assert f'domain {DOMAIN} is in use' in lines[0] and 'ground_truth' in lines[0], lines
        assert 'Traceback' not in res.stdout
        res = subprocess.run(RUN + [str(SCENARIO), '--duration', '2', '--out',
                                    str(tmp_path / 'b'), '--offline-seeds', '1', '--quiet'],
                             env=ENV, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr
        first = res.stdout.splitlines()[0]
        domain = json.loads((tmp_path / 'b' / 'metrics.json').read_text())['domain_id']
        assert domain != DOMAIN and f'ROS_DOMAIN_ID {domain} (random' in first, first
    finally:
        _stop(sim)


def test_sim_commands_stale_nonfinite_and_reset(probe):
    """The simulator alone: commands act, NaN is ignored, stale means stop, reset."""
    sim = _start(SIM + ['--ros-args', '-p', 'noise.enabled:=false', '-p', 'cmd_timeout_s:=0.3'])
    try:
        assert probe.spin(15.0, lambda: len(probe.gt) > 5), 'no ground truth'
        drive = Twist()
        drive.linear.x = 1.0
        nan = Twist()
        nan.linear.x = math.nan
        for _ in range(30):  # 1 m/s for 0.6 s
            probe.cmd_pub.publish(drive)
            probe.spin(0.02)
        assert probe.gt[-1][3] == 1.0
        k = len(probe.gt)
        for _ in range(10):  # NaN commands are ignored: still 1 m/s
            probe.cmd_pub.publish(nan)
            probe.spin(0.02)
        assert all(g[3] == 1.0 for g in probe.gt[k:])
        t_last = time.monotonic()  # last valid command ~0.2 s ago; timeout 0.3 s
        probe.spin(0.6)
        stopped = [g for g in probe.gt if g[0] > t_last and g[3] == 0.0]
        assert stopped and stopped[0][0] - t_last <= 0.3 + 0.1
        x_moved = probe.gt[-1][1]
        assert x_moved > 0.4
        assert probe.reset_client.wait_for_service(timeout_sec=10.0)
        fut = probe.reset_client.call_async(Trigger.Request())
        probe.spin(5.0, fut.done)
        assert fut.result().success
        k = len(probe.gt)
        probe.spin(0.1)
        assert probe.gt[k:] and abs(probe.gt[-1][1]) < 1e-9 and abs(probe.gt[-1][2]) < 1e-9
    finally:
        _stop(sim)


def test_sim_paused_publishes_nothing_until_started(probe):
    """``paused:=true``: no samples and no motion, however driven; ``paused:=false`` starts."""
    sim = _start(SIM + ['--ros-args', '-p', 'noise.enabled:=false', '-p', 'paused:=true'])
    client = probe.node.create_client(SetParameters, '/sim_unicycle/set_parameters')
    try:
        assert client.wait_for_service(timeout_sec=15.0)
        drive = Twist()
        drive.linear.x = 1.0
        for _ in range(50):  # 1 s of commands to a paused robot
            probe.cmd_pub.publish(drive)
            probe.spin(0.02)
        assert probe.gt == []
        req = SetParameters.Request()
        req.parameters = [ParameterMsg(name='paused', value=ParameterValue(
            type=ParameterType.PARAMETER_BOOL, bool_value=False))]
        fut = client.call_async(req)
        assert probe.spin(10.0, fut.done) and fut.result().results[0].successful
        assert probe.spin(5.0, lambda: len(probe.gt) > 10), 'no ground truth after start'
        # the commands sent while paused did not act: still at the initial pose, at rest
        assert all(g[1] == 0.0 and g[2] == 0.0 and g[3] == 0.0 for g in probe.gt)
        for _ in range(20):
            probe.cmd_pub.publish(drive)
            probe.spin(0.02)
        assert probe.gt[-1][3] == 1.0 and probe.gt[-1][1] > 0.0
    finally:
        probe.node.destroy_client(client)
        _stop(sim)


def test_rate_nan_timeout_gains_and_shutdown(probe):
    sim = _start(SIM + ['--ros-args', '--params-file', str(SCENARIO)])
    ctrl = _start(CTRL + ['--ros-args', '--params-file', str(SCENARIO)])
    try:
        moving = probe.spin(20.0, lambda: len([c for c in probe.cmd if c[1] != 0.0]) > 20)
        assert moving, 'the controller never commanded the robot'

        # steps: ipid/u stamps over ~3 s, each in its own 10 ms cell of the clock's grid,
        # and most cells have one (a loaded machine may make the timer skip some)
        n0 = len(probe.u)
        probe.spin(3.0)
        stamps_ns = [int(round(u[0] * 1e9)) for u in probe.u[n0:]]
        cells = [t // 10_000_000 for t in stamps_ns]
        assert len(set(cells)) == len(cells) and cells == sorted(cells)
        assert len(cells) >= 0.5 * (cells[-1] - cells[0] + 1), (len(cells), cells[-1] - cells[0])

        # NaN measurements are dropped: the commands stay finite and keep coming
        k = len(probe.cmd)
        for _ in range(20):
            probe.pose_pub.publish(Pose2D(x=math.nan, y=math.nan, theta=0.0))
            probe.spin(0.01)
        probe.spin(0.5)
        after = probe.cmd[k:]
        assert len(after) > 40
        assert all(math.isfinite(v) and math.isfinite(w) for _t, v, w in after)
        assert any(v != 0.0 for _t, v, _w in after[-20:])

        # dynamic gain change, in the steady tracking (not in the transient after the freeze
        # below, whose xi 2 s after the restart was at times still near what k1 = 1e5 gives,
        # with the code before too: 1 run in 10): a valid gains.k1 is applied and changes
        # the behaviour; invalid values are rejected with the reason; then back to the file's
        n0 = len(probe.u)
        probe.spin(1.0)
        xi_before = np.array([u[1] for u in probe.u[n0:]])
        res = probe.set_parameter('gains.k1', 1e5)
        assert res.successful, res.reason
        n0 = len(probe.u)
        probe.spin(1.0)
        xi_after = np.array([u[1] for u in probe.u[n0:]])
        rms_before, rms_after = (float(np.sqrt(np.mean(x ** 2)))
                                 for x in (xi_before, xi_after))
        assert rms_after > 1.5 * rms_before, (rms_before, rms_after)
        res = probe.set_parameter('gains.k1', -1.0)
        assert not res.successful and 'gains.k1' in res.reason
        res = probe.set_parameter('gains.k1', 0.0)
        assert not res.successful and 'Hurwitz' in res.reason
        assert probe.set_parameter('gains.k1', SCENARIO_K1).successful
        probe.spin(1.0)  # (the 1e5 transient decays before the freeze)

        # timeout: the simulator freezes -> the first zero step comes timeouts.measurement_s
        # (0.25 s) after the last sample, within one period (0.01 s) and 10 ms of lateness,
        # on the controller's own step times; from then on every command is zero
        k, j = len(probe.cmd), len(probe.u)
        os.kill(sim.pid, signal.SIGSTOP)
        probe.spin(0.8)
        last_sample = max(g[4] for g in probe.gt)
        zero_steps = [u[0] for u in probe.u[j:] if u[2] == 0.0 and u[3] == 0.0]
        assert zero_steps, 'no zero command after the measurements stopped'
        assert 0.25 - 0.002 <= zero_steps[0] - last_sample <= 0.25 + 0.01 + 0.01, \
            zero_steps[0] - last_sample
        assert all(u[2] == 0.0 and u[3] == 0.0 for u in probe.u[j:] if u[0] >= zero_steps[0])
        frozen = probe.cmd[k:]
        zeros = [i for i, (_t, v, w) in enumerate(frozen) if v == 0.0 and w == 0.0]
        assert zeros and all(v == 0.0 and w == 0.0 for _t, v, w in frozen[zeros[0]:])
        os.kill(sim.pid, signal.SIGCONT)
        k = len(probe.cmd)
        assert probe.spin(3.0, lambda: any(c[1] != 0.0 for c in probe.cmd[k:])), \
            'no restart after the measurements came back'

        # SIGTERM: a final zero Twist, exit status 0
        probe.spin(0.5)
        ctrl.send_signal(signal.SIGTERM)
        assert ctrl.wait(5.0) == 0
        probe.spin(0.3)
        assert probe.cmd[-1][1:] == (0.0, 0.0)
        log = ctrl.stdout.read()
        assert 'Traceback' not in log
        # the probe's cmd_vel publisher is a second one: warned about
        assert 'cmd_vel has 1 other publisher' in log, log
    finally:
        if sim.poll() is None:
            os.kill(sim.pid, signal.SIGCONT)
        _stop(ctrl)
        _stop(sim)
