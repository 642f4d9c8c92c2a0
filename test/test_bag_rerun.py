"""
``ipid_bag rerun`` and ``ipid_bag report`` on a bag recorded from the real nodes.

One module fixture records a live run with ``ipid_run`` (the recorder, the ``ipid_controller``
node and ``sim_unicycle`` as subprocesses on ``config/paper_tracking.yaml``, in an isolated DDS
domain, the scenario file copied next to the bag). The simulator runs only once the recorder
has subscribed to both nodes' topics, so the bag holds every step and every sample.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
import random
import subprocess
import sys

from ipid_controller.bag.check import cross_check
from ipid_controller.bag.cli import main
from ipid_controller.bag.lockstep import first_unreachable_tick, timer_period_ns
from ipid_controller.bag.reader import BagReader, decode, read_decoded
from ipid_controller.bag.recorder import stop_recorder_process as _stop  # any child
from ipid_controller.bag.rerun import (build_config, compare, find_recorded_params,
                                       recorded_steps, rerun_steps)
from ipid_controller.bag.writer import BagWriter
from ipid_controller.core.timebase import stamp_ns
from ipid_controller.plots import FIGURES
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / 'config' / 'paper_tracking.yaml'
# 8 s: the report scores the second half, past the start-up transient. Over [2, 4] s of a 4 s
# run the offline loop alone spans 0.017-0.059 m over 10 seeds (the heading still learning),
# and one live run in CI gave 0.052 m; over [4, 8] s 20 seeds give 0.014-0.039 m.
RUN_S = 8.0
METRIC_KEYS = ('rmse_m', 'max_error_m', 'final_error_m', 'final_speed_mps', 'control_effort',
               'rate_hz', 'period_p50_ms', 'period_p99_ms', 'ticks',
               'ticks_without_measurement', 'dropped_messages')


def _env() -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.SystemRandom().randint(100, 230)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + [p for p in env.get(
        'PYTHONPATH', '').split(os.pathsep) if p])
    return env


def digest(path: Path) -> str:
    """SHA-256 over every file below ``path`` (names and bytes)."""
    h = hashlib.sha256()
    for p in sorted(path.rglob('*')) if path.is_dir() else [path]:
        if p.is_file():
            h.update(str(p.relative_to(path) if path.is_dir() else p.name).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope='module')
def live_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp('run') / 'run'
    env = _env()
    done = subprocess.run(
        [sys.executable, '-m', 'ipid_controller.run', str(SCENARIO), '--out', str(run),
         '--duration', str(RUN_S), '--offline-seeds', '1', '--quiet',
         '--domain-id', env['ROS_DOMAIN_ID']],
        env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stdout[-500:] + done.stderr[-500:]
    assert (run / SCENARIO.name).is_file()
    return run / 'bag'


def test_the_bag_holds_every_sample_from_the_first_measurement_on(live_bag: Path) -> None:
    # ipid_run starts the simulator paused until the recorder subscribed to it: the bag's
    # /odom and /ground_truth start no later than the controller's first measurement
    with BagReader(live_bag) as reader:
        steps = recorded_steps(reader)
        first = next(k.measurement_stamp_ns for k in steps.ticks if k.measurement is not None)
        for topic in ('/odom', '/ground_truth'):
            stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                      for _, _, m in read_decoded(live_bag, [topic])]
            assert stamps[0] <= first, (topic, (stamps[0] - first) * 1e-9)
            # and nothing in between was lost: 100 Hz samples, no gap over 3 periods
            assert max(b - a for a, b in zip(stamps, stamps[1:])) < 30_000_000, topic


def test_rerun_with_recorded_parameters_reproduces_commands(live_bag: Path,
                                                            capsys: pytest.CaptureFixture
                                                            ) -> None:
    before = digest(live_bag)
    with BagReader(live_bag) as reader:
        steps = recorded_steps(reader)
    flat, source = find_recorded_params(live_bag)
    assert Path(source).name == SCENARIO.name
    config, _ = build_config(flat)
    diff = compare(steps, rerun_steps(steps, config))
    # about 100 steps/s over RUN_S s of control, and most steps take a fresh measurement
    assert diff.compared > 200 and steps.n_measurements > 100
    # the same float operations on the same inputs: exact in practice, 1e-9 is the contract
    assert diff.max <= 1e-9, diff
    assert main(['rerun', str(live_bag)]) == 0
    out = capsys.readouterr().out
    assert 'max |difference|' in out and 'parameters from' in out
    assert not live_bag.with_name('bag_rerun').exists()  # nothing written with recorded params
    assert digest(live_bag) == before


def test_rerun_with_other_gains_writes_a_new_bag(live_bag: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture) -> None:
    before = digest(live_bag)
    out = tmp_path / 'k1_50'
    assert main(['rerun', str(live_bag), '-p', 'gains.k1=50.0', '-o', str(out)]) == 0
    assert 'would have commanded' in capsys.readouterr().out
    counts = cross_check(out)  # rosbags and mcap_ros2 decode every message
    with BagReader(live_bag) as reader:
        recorded = {name: t.message_count for name, t in reader.topics.items()}
    for name in ('/odom', '/pose', '/ground_truth', '/ipid/measurement', '/ipid/u'):
        assert counts[name] == recorded[name], name
    for name in ('/cmd_vel', '/reference', '/ipid/estimate', '/ipid/f_hat',
                 '/ipid/alpha_index'):
        assert counts[name] > 0, name

    def commands(bag: Path) -> dict[int, tuple[float, float, float]]:
        return {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec:
                (m.vector.x, m.vector.y, m.vector.z)
                for _, _, m in read_decoded(bag, ['/ipid/u'])}

    old, new = commands(live_bag), commands(out)
    assert set(old) == set(new)
    gap = max(abs(a - b) for k in old for a, b in zip(old[k], new[k]))
    assert gap > 1e-3  # halving K1 changes the commands well beyond float noise
    # the new bag carries its parameters: re-running it reproduces its own commands
    assert main(['rerun', str(out)]) == 0
    assert digest(live_bag) == before


def test_rerun_of_a_stamped_cmd_vel_recording_writes_twist_stamped(
        live_bag: Path, tmp_path: Path) -> None:
    """Re-run a run recorded with ``cmd_vel.stamped: true``: /cmd_vel is TwistStamped too."""
    from ipid_controller.bag.typesupport import serialize

    run = tmp_path / 'run'
    run.mkdir()
    (run / SCENARIO.name).write_bytes((live_bag.parent / SCENARIO.name).read_bytes())
    stamped = run / 'bag'
    with BagReader(live_bag) as reader, BagWriter(stamped) as writer:
        for name, info in reader.topics.items():
            typename = 'geometry_msgs/msg/TwistStamped' if name == '/cmd_vel' else info.type
            writer.add_topic(name, typename)
        for message in reader.messages():
            data = message.data
            if message.topic == '/cmd_vel':
                t = decode(message)
                ns = message.log_time_ns
                data = serialize({'header': {'stamp': {'sec': ns // 10**9,
                                                       'nanosec': ns % 10**9},
                                             'frame_id': 'base_link'},
                                  'twist': {'linear': {'x': t.linear.x},
                                            'angular': {'z': t.angular.z}}},
                                 'geometry_msgs/msg/TwistStamped')
            writer.write(message.topic, message.log_time_ns, data, message.publish_time_ns)
    out = tmp_path / 'rerun'
    assert main(['rerun', str(stamped), '-p', 'gains.k1=50.0', '-o', str(out)]) == 0
    with BagReader(out) as reader:
        assert reader.topics['/cmd_vel'].type == 'geometry_msgs/msg/TwistStamped'
    u = {stamp_ns(m.header.stamp): (m.vector.z, m.vector.y)
         for _, _, m in read_decoded(out, ['/ipid/u'])}
    cmd = {stamp_ns(m.header.stamp): (m.twist.linear.x, m.twist.angular.z, m.header.frame_id)
           for _, _, m in read_decoded(out, ['/cmd_vel'])}
    # stamped with the step time (the ipid/u stamp), the command of that step
    assert set(cmd) == set(u) and len(u) > 200
    assert all(cmd[k][:2] == u[k] and cmd[k][2] == 'base_link' for k in u)


@pytest.mark.parametrize('which', ['live', 'rerun'])
def test_report_writes_metrics_and_figures(live_bag: Path, tmp_path: Path, which: str) -> None:
    bag = live_bag
    if which == 'rerun':
        bag = tmp_path / 'paper'
        assert main(['rerun', str(live_bag), '--controller', 'paper', '-o', str(bag)]) == 0
    before = digest(bag)
    out = tmp_path / 'report'
    assert main(['report', str(bag), '-o', str(out)]) == 0
    doc = json.loads((out / 'metrics.json').read_text())
    run = doc['runs'][0]
    for key in METRIC_KEYS:
        assert key in run and f'mean_{key}' in doc, key
    # rate and median period are those of the bag's own /ipid/u step times from the first
    # controlling step on (recomputed here), and the 100 Hz timer can only fall short of its
    # rate (rcl skips a missed period, never doubles a tick): 0.5 % margin for the float span
    with BagReader(bag) as reader:
        steps = recorded_steps(reader, require_measurements=False)
        first_ref = min(stamp_ns(decode(m).header.stamp) for m in reader.messages(['/reference']))
    u_ns = np.array([k.stamp_ns for k in steps.ticks if k.recorded_u is not None])
    u_ns = u_ns[u_ns >= first_ref - (steps.delay_ns or 0)]
    assert run['ticks'] == len(u_ns) > 200
    assert run['rate_hz'] == pytest.approx((len(u_ns) - 1) / ((u_ns[-1] - u_ns[0]) * 1e-9),
                                           rel=1e-9)
    assert run['period_p50_ms'] == pytest.approx(np.median(np.diff(u_ns)) * 1e-6, rel=1e-9)
    assert run['rate_hz'] <= 100.5
    assert 0 <= run['ticks_without_measurement'] < run['ticks']
    # the default controller's live tracking RMSE over the second half of this run: about
    # 0.02 m (0.014-0.039 m offline over 20 seeds); 0.05 m catches a controller or a report
    # that lost its accuracy
    assert np.isfinite(run['rmse_m']) and run['rmse_m'] < 0.05
    assert run['max_error_m'] >= run['rmse_m']
    assert (doc['rerun_of'] is not None) == (which == 'rerun')
    for stem in FIGURES:
        assert (out / f'{stem}.png').stat().st_size > 1000, stem
    assert digest(bag) == before


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'ipid_controller.bag.cli', *args],
                          capture_output=True, text=True, timeout=60, env=_env())


def test_bad_inputs_give_one_line(live_bag: Path, tmp_path: Path) -> None:
    no_u = tmp_path / 'no_u'
    with BagWriter(no_u) as writer:
        writer.write_msg('/pose', 10**9, 'geometry_msgs/msg/Pose2D', {'x': 1.0})
    existing = tmp_path / 'exists'
    existing.mkdir()
    before = {p: digest(p) for p in (live_bag, no_u, existing)}
    cases = [
        (('rerun', str(tmp_path / 'missing')), 'does not exist'),
        (('report', str(tmp_path / 'missing')), 'does not exist'),
        (('rerun', str(no_u)), '/ipid/u'),
        (('report', str(no_u), '-o', str(tmp_path / 'r')), '/ground_truth'),
        (('rerun', str(live_bag), '-p', 'gains.k1=50.0', '-o', str(existing)), 'exists'),
        (('rerun', str(live_bag), '-p', 'gains.k1=-1.0', '-o', str(tmp_path / 'x')),
         'gains'),
        (('rerun', str(live_bag), '-p', 'no.such=1', '-o', str(tmp_path / 'y')), 'no.such'),
    ]
    for args, needle in cases:
        done = _cli(*args)
        assert done.returncode == 2, (args, done.stderr)  # bad input
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, done.stderr)
        assert 'Traceback' not in done.stderr
    assert not (tmp_path / 'x').exists() and not (tmp_path / 'y').exists()
    assert {p: digest(p) for p in before} == before


def test_report_and_play_values_are_checked_before_any_work(live_bag: Path,
                                                            tmp_path: Path) -> None:
    """Failed on main: the report replaced metrics.json, used another window, play exit 0/3."""
    out = tmp_path / 'report'
    assert main(['report', str(live_bag), '-o', str(out), '--no-figures']) == 0
    first = (out / 'metrics.json').read_bytes()
    cases = [
        (('report', str(live_bag), '-o', str(out), '--no-figures'), 'earlier report'),
        (('report', str(live_bag), '-o', str(tmp_path / 'r2'), '--steady-from', '1000'),
         '--steady-from 1000 s is outside the run'),
        (('play', str(live_bag), '--start-offset', '1e300'), 'past the end'),
        (('play', str(live_bag), '--start-offset', '3600'), 'past the end'),
        (('play', str(live_bag), '--rate', '1e-300'), 'is below 0.01'),
    ]
    for args, needle in cases:
        done = _cli(*args)
        assert done.returncode == 2, (args, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, done.stderr)
    assert (out / 'metrics.json').read_bytes() == first
    assert not (tmp_path / 'r2').exists()
    assert main(['report', str(live_bag), '-o', str(out), '--no-figures', '--force']) == 0


# ---------------------------------------------------------------------- lockstep play
def _lockstep(bag: Path, *controller_args: str, wait_s: float = 30.0
              ) -> subprocess.CompletedProcess:
    """Play ``bag`` in lockstep to a fresh controller node started with ``controller_args``."""
    env = _env()
    scenario = bag.parent / SCENARIO.name
    controller = subprocess.Popen(
        [sys.executable, '-m', 'ipid_controller.controller_node', '--ros-args',
         '--params-file', str(scenario), *controller_args],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        return subprocess.run(
            [sys.executable, '-m', 'ipid_controller.bag.cli', 'play', str(bag), '--lockstep',
             '-q', '--wait-for-controller', str(wait_s)],
            capture_output=True, text=True, timeout=120, env=env)
    finally:
        _stop(controller)


def test_lockstep_play_repeats_the_live_commands(live_bag: Path) -> None:
    # The live controller read /pose (stamped with the DDS source time); a fresh node fed
    # the same stamps on /odom, with /clock at the recorded step times, must command
    # exactly what the live one did, step for step.
    before = digest(live_bag)
    with BagReader(live_bag) as reader:
        steps = recorded_steps(reader)
    done = _lockstep(live_bag, '-p', 'use_sim_time:=true', '-p', 'measurement.type:=odom')
    assert done.returncode == 0, done.stderr
    text = done.stdout
    # every measurement built from /ipid/measurement: /odom carries the sample time, not the
    # DDS source time the live node stamped its /pose with
    assert (f'lockstep: {len(steps.ticks)} steps ({steps.n_measurements} with a measurement, '
            f'{steps.n_measurements} built from /ipid/measurement)') in text, text
    assert 'max |difference| xi 0, omega 0, v 0' in text, text
    assert 'measurements not as recorded: 0' in text, text
    assert digest(live_bag) == before


def test_lockstep_play_tells_when_the_controller_differs(live_bag: Path) -> None:
    # the same replay against other gains: the comparison must see it and fail
    done = _lockstep(live_bag, '-p', 'use_sim_time:=true', '-p', 'measurement.type:=odom',
                     '-p', 'gains.k1:=50.0')
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and 'did not repeat the recorded run' in lines[0], done.stderr
    assert 'measurements not as recorded: 0' in done.stdout  # only the commands differ


def test_lockstep_play_refuses_a_pose_controller(live_bag: Path) -> None:
    done = _lockstep(live_bag, '-p', 'use_sim_time:=true', wait_s=4.0)
    assert done.returncode == 2  # bad input: a controller that cannot be fed its stamps
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and 'measurement.type:=odom' in lines[0], done.stderr
    assert 'Traceback' not in done.stderr


def test_lockstep_bad_inputs_give_one_line(live_bag: Path, tmp_path: Path) -> None:
    no_u = tmp_path / 'no_u'
    with BagWriter(no_u) as writer:
        writer.write_msg('/pose', 10**9, 'geometry_msgs/msg/Pose2D', {'x': 1.0})
    before = digest(live_bag)
    for args, needle in [((str(live_bag), '--lockstep', '--rate', '2'), '--rate'),
                         ((str(live_bag), '--lockstep', '--clock'), '--clock'),
                         ((str(no_u), '--lockstep'), '/ipid/u'),
                         ((str(tmp_path / 'missing'), '--lockstep'), 'does not exist')]:
        done = _cli('play', *args)
        assert done.returncode == 2, (args, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, done.stderr)
    assert digest(live_bag) == before


def test_live_step_times_are_on_the_sim_time_timer_grid(live_bag: Path) -> None:
    # what lockstep relies on: every live step time is one a sim-time rcl timer fires at
    with BagReader(live_bag) as reader:
        stamps = [k.stamp_ns for k in recorded_steps(reader).ticks]
    assert first_unreachable_tick(stamps, timer_period_ns(100.0)) is None


def test_first_unreachable_tick_follows_rcl() -> None:
    p = 10_000_000
    assert timer_period_ns(100.0) == p and timer_period_ns(30.0) == 33_333_333
    on_grid = [k * p + 300_000 for k in range(100, 110)]
    assert first_unreachable_tick(on_grid, p) is None
    # a late step (a stall of 2.5 periods) skips the missed periods, as rcl does
    stalled = on_grid[:3] + [on_grid[3] + 2 * p + 500_000] + [t + 3 * p for t in on_grid[5:]]
    assert first_unreachable_tick(stalled, p) is None
    # a step before the next period boundary cannot be fired by a /clock at that time
    early = on_grid[:4] + [on_grid[4] - 400_000] + on_grid[5:]
    assert first_unreachable_tick(early, p) == 4
    # an unaligned live timer: phase wanders across the grid boundary
    wander = [k * p + 9_990_000 + (20_000 if k % 2 else 0) for k in range(100, 110)]
    assert first_unreachable_tick(wander, p) is not None
