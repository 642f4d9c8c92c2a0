"""Live ROS 2 tests of ``ipid_bag record`` / ``recover`` / ``play`` in an isolated DDS domain."""
from __future__ import annotations

import os
from pathlib import Path
import random
import signal
import statistics
import subprocess
import sys
import time
from typing import Any, Callable

os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(100, 200))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from ipid_controller.bag import typesupport  # noqa: E402
from ipid_controller.bag.check import cross_check  # noqa: E402
from ipid_controller.bag.reader import BagReader, decode  # noqa: E402
from ipid_controller.bag.recorder import (BagRecorder, start_recorder_process,  # noqa: E402
                                          stop_recorder_process)
from ipid_controller.bag.rosqos import message_class  # noqa: E402
from ipid_controller.bag.topics import DEFAULT_TOPICS  # noqa: E402
from ipid_controller.bag.writer import BagWriter  # noqa: E402
import pytest  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(REPO))


@pytest.fixture
def node():
    context = rclpy.context.Context()
    rclpy.init(context=context)
    test_node = Node(f'bag_test_{os.getpid()}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(test_node)  # test_node.executor now spins in this context
    yield test_node
    executor.shutdown()
    test_node.destroy_node()
    rclpy.try_shutdown(context=context)


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str,
             spin: Node | None = None) -> None:
    """Poll ``condition`` (spinning ``spin`` if given) or fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f'timed out after {timeout_s} s waiting for {what}')
        if spin is not None:
            spin.executor.spin_once(timeout_sec=0.01)
        else:
            time.sleep(0.01)


def twist(i: int) -> Any:
    from geometry_msgs.msg import Twist

    msg = Twist()
    msg.linear.x = float(i)
    return msg


def pose(i: int) -> Any:
    from geometry_msgs.msg import Pose2D

    msg = Pose2D()
    msg.x = float(i)
    return msg


def publish_at(rate_hz: float, count: int, publish: Callable[[int], None],
               stop_after: Callable[[int], bool] = lambda i: False) -> int:
    """Publish ``count`` samples on a fixed wall-clock grid; return how many were sent."""
    period = 1.0 / rate_hz
    start = time.monotonic()
    for i in range(count):
        delay = start + i * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        publish(i)
        if stop_after(i):
            return i + 1
    return count


def test_type_hashes_match_ros_type_support(node: Node) -> None:
    # The RMW reports the hash rosidl generated for the installed package; ours come from
    # rosbags' typestore. They must agree or a rosbag2 player would refuse our topics.
    for index, typename in enumerate(sorted(set(DEFAULT_TOPICS.values()))):
        node.create_publisher(message_class(typename), f'/hash_probe_{index}', 1)
    for index, typename in enumerate(sorted(set(DEFAULT_TOPICS.values()))):
        topic = f'/hash_probe_{index}'
        wait_for(lambda: node.get_publishers_info_by_topic(topic), 5.0, topic)
        reported = str(node.get_publishers_info_by_topic(topic)[0].topic_type_hash)
        assert reported == typesupport.type_hash(typename), typename


def test_live_record_gets_every_message(node: Node, tmp_path: Path) -> None:
    from geometry_msgs.msg import Pose2D, Twist

    bag = tmp_path / 'live'
    cmd_pub = node.create_publisher(Twist, 'cmd_vel', 10)
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    pose_pub = node.create_publisher(Pose2D, 'pose', best_effort)
    recorder = start_recorder_process(bag, env=ENV, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: cmd_pub.get_subscription_count() and pose_pub.get_subscription_count(),
                 15.0, 'the recorder to subscribe')

        def send(i: int) -> None:
            cmd_pub.publish(twist(i))
            pose_pub.publish(pose(i))

        publish_at(100.0, 200, send)
        time.sleep(0.3)
    finally:
        code = stop_recorder_process(recorder)
    stderr = recorder.stderr.read().decode()
    assert code == 0, stderr
    assert 'Traceback' not in stderr
    assert cross_check(bag) == {'/cmd_vel': 200, '/pose': 200}
    with BagReader(bag) as reader:
        topics = reader.topics
        values = {'/cmd_vel': [], '/pose': []}
        for message in reader.messages():
            decoded = decode(message)
            values[message.topic].append(decoded.linear.x if message.topic == '/cmd_vel'
                                         else decoded.x)
    assert values['/cmd_vel'] == [float(i) for i in range(200)]
    assert values['/pose'] == [float(i) for i in range(200)]
    # The offered QoS of each publisher is what gets recorded (as rosbag2 does).
    assert topics['/cmd_vel'].offered_qos_profiles[0]['reliability'] == 'reliable'
    assert topics['/pose'].offered_qos_profiles[0]['reliability'] == 'best_effort'
    assert topics['/cmd_vel'].type_description_hash == typesupport.type_hash(
        'geometry_msgs/msg/Twist')


def test_sigkill_then_recover_loses_at_most_one_second(node: Node, tmp_path: Path) -> None:
    from geometry_msgs.msg import Twist

    bag = tmp_path / 'killed'
    pub = node.create_publisher(Twist, 'cmd_vel', 10)
    recorder = start_recorder_process(bag, ['/cmd_vel'], env=ENV)
    try:
        wait_for(lambda: pub.get_subscription_count() > 0, 15.0, 'the recorder to subscribe')

        def kill_at(i: int) -> bool:
            if i == 149:
                os.kill(recorder.pid, signal.SIGKILL)
                return True
            return False

        sent = publish_at(100.0, 300, lambda i: pub.publish(twist(i)), kill_at)
    finally:
        recorder.kill()
        recorder.wait()
    assert sent == 150
    assert not (bag / 'metadata.yaml').exists()
    done = subprocess.run([sys.executable, '-m', 'ipid_controller.bag.cli', 'recover',
                           str(bag)], capture_output=True, text=True, env=ENV, timeout=30)
    assert done.returncode == 0, done.stderr
    out = tmp_path / 'killed_recovered'
    counts = cross_check(out)
    with BagReader(out) as reader:
        kept = [decode(m).linear.x for m in reader.messages()]
    assert kept == [float(i) for i in range(len(kept))], 'a prefix of what was published'
    assert sent - len(kept) <= 100, f'lost {sent - len(kept)} messages (> 1 s at 100 Hz)'
    assert counts == {'/cmd_vel': len(kept)}
    assert f'/cmd_vel: {len(kept)}' in done.stdout


def test_recorder_api_in_process(node: Node, tmp_path: Path) -> None:
    from std_msgs.msg import Int32

    late = node.create_publisher(Int32, '/ipid/alpha_index', 10)
    other = node.create_publisher(Int32, '/not_recorded', 10)
    recorder = BagRecorder(node, tmp_path / 'api', regex=r'^/ipid/')
    recorder.start()
    wait_for(lambda: late.get_subscription_count() > 0, 10.0, 'discovery', spin=node)
    for i in range(20):
        late.publish(Int32(data=i))
        other.publish(Int32(data=i))
        node.executor.spin_once(timeout_sec=0.01)
    wait_for(lambda: recorder.message_count >= 20, 5.0, 'messages', spin=node)
    assert recorder.stop() == {'/ipid/alpha_index': 20}
    assert cross_check(tmp_path / 'api') == {'/ipid/alpha_index': 20}


def _receive(node: Node, topic: str, cls: Any, arrivals: list, qos: Any = 100) -> Any:
    return node.create_subscription(
        cls, topic, lambda msg: arrivals.append((time.monotonic(), msg)), qos)


def test_play_keeps_order_spacing_and_rate(node: Node, tmp_path: Path) -> None:
    from geometry_msgs.msg import Twist
    from rosgraph_msgs.msg import Clock

    bag = tmp_path / 'replay'
    t0 = 1_700_000_000 * 10**9
    gaps_ms = [20 if i % 2 else 40 for i in range(40)]  # uneven on purpose: 1.2 s in all
    with BagWriter(bag) as writer:
        stamp = t0
        for i, gap in enumerate(gaps_ms):
            writer.write_msg('/cmd_vel', stamp, 'geometry_msgs/msg/Twist',
                             {'linear': {'x': float(i)}})
            writer.write_msg('/other', stamp, 'std_msgs/msg/Int32', {'data': i})
            stamp += gap * 10**6
    arrivals: list = []
    clocks: list = []
    # the player's send times (the DDS source timestamps, s): what the player did, without the
    # delay of this process's own executor on a loaded machine
    node.create_subscription(Twist, '/cmd_vel', lambda msg, info: arrivals.append(
        (info['source_timestamp'] * 1e-9, msg)), 100)
    _receive(node, '/clock', Clock, clocks)
    player = subprocess.Popen(
        [sys.executable, '-m', 'ipid_controller.bag.cli', 'play', str(bag), '--rate', '2',
         '--topics', '/cmd_vel', '--clock', '50', '--wait-for-subscribers', '10', '-q'],
        env=ENV, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: player.poll() is not None, 20.0, 'the replay to end', spin=node)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            node.executor.spin_once(timeout_sec=0.01)
    finally:
        if player.poll() is None:
            player.kill()
        player.wait(timeout=10)
    assert player.returncode == 0, player.stderr.read()
    assert [m.linear.x for _, m in arrivals] == [float(i) for i in range(40)]
    times = [t for t, _ in arrivals]
    span = times[-1] - times[0]
    recorded_span = sum(gaps_ms[:-1]) / 1000.0
    assert span == pytest.approx(recorded_span / 2.0, abs=0.08), 'rate 2 halves the time'
    measured = [b - a for a, b in zip(times, times[1:])]
    # each gap kept: the long gaps (40 ms recorded, 20 ms at rate 2) must stay longer than the
    # short ones (20 ms, 10 ms at rate 2) by about 10 ms; an evenly spacing player gives 0. On a
    # loaded machine the message after a long sleep leaves late and the next gap is shorter (it
    # is an absolute deadline): 14-15 ms beside 2 CPU-bound processes, hence the range.
    long_gaps = [m for m, g in zip(measured, gaps_ms) if g == 40]
    short_gaps = [m for m, g in zip(measured, gaps_ms) if g == 20]
    difference = statistics.mean(long_gaps) - statistics.mean(short_gaps)
    assert 0.005 < difference < 0.020, f'gaps not kept: long {long_gaps}, short {short_gaps}'
    # /clock follows bag time at twice wall speed, starting at the first message.
    stamps = [c.clock.sec * 10**9 + c.clock.nanosec for _, c in clocks]
    assert len(stamps) > 10 and stamps == sorted(stamps)
    assert t0 <= stamps[0] and stamps[-1] <= t0 + int(1.3e9)


def test_play_ctrl_c_stops_cleanly(tmp_path: Path) -> None:
    bag = tmp_path / 'long'
    with BagWriter(bag) as writer:
        for i in range(100):
            writer.write_msg('/cmd_vel', 10**18 + i * 10**8, 'geometry_msgs/msg/Twist', {})
    player = subprocess.Popen([sys.executable, '-m', 'ipid_controller.bag.cli', 'play',
                               str(bag), '--loop'], env=ENV, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    player.send_signal(signal.SIGINT)
    player.wait(timeout=10)
    stderr = player.stderr.read()
    assert player.returncode == 0, stderr
    assert 'Traceback' not in stderr and 'published' in stderr


def test_sigterm_closes_the_bag(node: Node, tmp_path: Path) -> None:
    from geometry_msgs.msg import Twist

    bag = tmp_path / 'term'
    pub = node.create_publisher(Twist, '/ipid/anything', 10)
    recorder = start_recorder_process(bag, regex='^/ipid/', env=ENV)
    try:
        wait_for(lambda: pub.get_subscription_count() > 0, 15.0, 'the recorder to subscribe')
        publish_at(100.0, 10, lambda i: pub.publish(twist(i)))
        time.sleep(0.3)
        recorder.send_signal(signal.SIGTERM)
        assert recorder.wait(timeout=10) == 0
    finally:
        recorder.kill()
        recorder.wait()
    assert cross_check(bag) == {'/ipid/anything': 10}


def test_record_with_sim_time_follows_played_clock(tmp_path: Path) -> None:
    # Regression: with use_sim_time the discovery timer must run on wall time, or nothing
    # is subscribed before /clock starts and the first messages of a replay are lost.
    source = tmp_path / 'source'
    t0 = 1_600_000_000 * 10**9
    with BagWriter(source) as writer:
        for i in range(30):
            writer.write_msg('/pose', t0 + i * 20_000_000, 'geometry_msgs/msg/Pose2D',
                             {'x': float(i)})
    bag = tmp_path / 'sim'
    recorder = start_recorder_process(bag, ['/pose'], env=ENV, extra_args=['--use-sim-time'])
    try:
        time.sleep(0.5)
        played = subprocess.run(
            [sys.executable, '-m', 'ipid_controller.bag.cli', 'play', str(source), '--clock',
             '--wait-for-subscribers', '10', '-q'], env=ENV, capture_output=True, text=True,
            timeout=30)
        assert played.returncode == 0, played.stderr
        time.sleep(0.3)
    finally:
        assert stop_recorder_process(recorder) == 0
    with BagReader(bag) as reader:
        messages = list(reader.messages(['/pose']))
    stamps = [m.log_time_ns for m in messages]
    assert [decode(m).x for m in messages] == [float(i) for i in range(30)]
    # Stamped with bag time (from /clock at 100 Hz: within a tick or two), not wall time.
    assert all(abs(s - (t0 + i * 20_000_000)) < 30_000_000 for i, s in enumerate(stamps))


def test_early_sigint_still_leaves_a_valid_bag(tmp_path: Path) -> None:
    # The run command may stop the recorder right after starting it: exit 0, valid bag.
    bag = tmp_path / 'parent' / 'early'
    recorder = start_recorder_process(bag, env=ENV, stderr=subprocess.PIPE)
    time.sleep(0.4)
    code = stop_recorder_process(recorder)
    assert code == 0, recorder.stderr.read().decode()
    assert cross_check(bag) == {}


# -- split, compressed and filtered recordings; remap and start-paused play -------------------

def _storage_files(bag: Path) -> list[Path]:
    return sorted(bag.glob('*.mcap'), key=lambda p: int(p.stem.rsplit('_', 1)[1]))


def _read_alone(mcap_file: Path) -> dict[str, list[float]]:
    """Read one storage file alone with rosbags and mcap_ros2 (they must agree)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    by_rosbags: dict[str, list[float]] = {}
    with Reader(mcap_file) as reader:
        for connection, _, raw in reader.messages():
            msg = store.deserialize_cdr(raw, connection.msgtype)
            by_rosbags.setdefault(connection.topic, []).append(msg.linear.x)
    by_mcap: dict[str, list[float]] = {}
    with open(mcap_file, 'rb') as stream:
        for _, channel, _, msg in make_reader(
                stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            by_mcap.setdefault(channel.topic, []).append(msg.linear.x)
    assert by_rosbags == by_mcap, mcap_file
    return by_mcap


def test_split_zstd_recording_survives_sigkill(node: Node, tmp_path: Path) -> None:
    from geometry_msgs.msg import Twist

    bag = tmp_path / 'split'
    kept_pub = node.create_publisher(Twist, '/t/kept', 10)
    skip_pub = node.create_publisher(Twist, '/t/skip', 10)
    recorder = start_recorder_process(
        bag, regex='^/t/', env=ENV,
        extra_args=['--exclude-regex', 'skip', '--compression', 'zstd',
                    '--max-bag-size', '4096'])
    try:
        wait_for(lambda: kept_pub.get_subscription_count() > 0, 15.0,
                 'the recorder to subscribe')

        def send(i: int) -> None:
            kept_pub.publish(twist(i))
            skip_pub.publish(twist(-i))

        def kill_at(i: int) -> bool:
            if i == 399:
                os.kill(recorder.pid, signal.SIGKILL)
                return True
            return False

        sent = publish_at(200.0, 1000, send, kill_at)
    finally:
        recorder.kill()
        recorder.wait()
    assert sent == 400
    assert not (bag / 'metadata.yaml').exists()
    files = _storage_files(bag)
    assert len(files) >= 3, 'split by size'
    finished: list[float] = []
    for path in files[:-1]:  # every finished file is a complete MCAP, readable alone
        with BagReader(path) as reader:
            assert list(reader.topics) == ['/t/kept'], 'excluded topic never subscribed'
        finished += _read_alone(path)['/t/kept']
    assert finished == [float(i) for i in range(len(finished))]
    done = subprocess.run([sys.executable, '-m', 'ipid_controller.bag.cli', 'recover',
                           str(bag)], capture_output=True, text=True, env=ENV, timeout=30)
    assert done.returncode == 0, done.stderr
    out = tmp_path / 'split_recovered'
    counts = cross_check(out)
    with BagReader(out) as reader:
        kept = [decode(m).linear.x for m in reader.messages()]
    assert kept[:len(finished)] == finished
    assert kept == [float(i) for i in range(len(kept))], 'a prefix of what was published'
    assert sent - len(kept) <= 200, f'lost {sent - len(kept)} messages (> 1 s at 200 Hz)'
    assert counts == {'/t/kept': len(kept)}


def test_split_lz4_recording_then_remapped_play(node: Node, tmp_path: Path) -> None:
    from geometry_msgs.msg import Twist

    bag = tmp_path / 'parts'
    a_pub = node.create_publisher(Twist, '/t/a', 10)
    b_pub = node.create_publisher(Twist, '/t/b', 10)
    skip_pub = node.create_publisher(Twist, '/t/skip_me', 10)
    recorder = start_recorder_process(
        bag, regex='^/t/', env=ENV, stderr=subprocess.PIPE,
        extra_args=['-x', 'skip', '--compression', 'lz4', '--max-bag-duration', '0.4'])
    try:
        wait_for(lambda: a_pub.get_subscription_count() and b_pub.get_subscription_count(),
                 15.0, 'the recorder to subscribe')

        def send(i: int) -> None:
            a_pub.publish(twist(i))
            b_pub.publish(twist(1000 + i))
            skip_pub.publish(twist(i))

        publish_at(100.0, 150, send)
        time.sleep(0.3)
    finally:
        code = stop_recorder_process(recorder)
    assert code == 0, recorder.stderr.read().decode()
    assert cross_check(bag) == {'/t/a': 150, '/t/b': 150}
    files = _storage_files(bag)
    assert len(files) >= 3, 'split by duration (1.5 s in 0.4 s files)'
    for path in files:
        _read_alone(path)

    arrivals: list = []
    _receive(node, '/renamed', Twist, arrivals, 1000)
    _receive(node, '/t/b', Twist, arrivals, 1000)
    original: list = []
    _receive(node, '/t/a', Twist, original, 1000)
    node.destroy_publisher(a_pub)
    node.destroy_publisher(b_pub)
    player = subprocess.Popen(
        [sys.executable, '-m', 'ipid_controller.bag.cli', 'play', str(bag), '--remap',
         '/t/a:=renamed', '--wait-for-subscribers', '10', '--rate', '3', '-q'],
        env=ENV, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: player.poll() is not None, 30.0, 'the replay to end', spin=node)
    finally:
        if player.poll() is None:
            player.kill()
        player.wait(timeout=10)
    assert player.returncode == 0, player.stderr.read()
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        node.executor.spin_once(timeout_sec=0.01)
    with BagReader(bag) as reader:
        recorded = [(m.topic, decode(m).linear.x) for m in reader.messages()]
    # Each topic in recorded order (across two topics DDS does not keep the order).
    for topic, kept in (('/t/a', lambda x: x < 1000), ('/t/b', lambda x: x >= 1000)):
        got = [m.linear.x for _, m in arrivals if kept(m.linear.x)]
        assert got == [x for t, x in recorded if t == topic], topic
    assert len(recorded) == 300
    assert not original, 'the remapped topic is not published under its old name'


def test_start_paused_waits_for_resume_service(node: Node, tmp_path: Path) -> None:
    from geometry_msgs.msg import Twist
    from std_srvs.srv import Trigger

    bag = tmp_path / 'paused'
    with BagWriter(bag, max_file_size=1024) as writer:
        for i in range(40):
            writer.write_msg('/cmd_vel', 10**18 + i * 25_000_000, 'geometry_msgs/msg/Twist',
                             {'linear': {'x': float(i)}})
    assert len(_storage_files(bag)) > 1
    arrivals: list = []
    _receive(node, '/cmd_vel', Twist, arrivals)
    client = node.create_client(Trigger, '/ipid_bag_player/resume')
    player = subprocess.Popen(
        [sys.executable, '-m', 'ipid_controller.bag.cli', 'play', str(bag), '--start-paused',
         '--wait-for-subscribers', '10'], env=ENV, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: client.service_is_ready(), 15.0, 'the resume service', spin=node)
        hold = time.monotonic() + 1.0
        while time.monotonic() < hold:
            node.executor.spin_once(timeout_sec=0.01)
        assert not arrivals, 'nothing is played before resume'
        assert player.poll() is None

        def call() -> Any:
            future = client.call_async(Trigger.Request())
            wait_for(future.done, 10.0, 'the resume response', spin=node)
            return future.result()

        first = call()
        second = call()  # while playing (1 s of bag)
        wait_for(lambda: player.poll() is not None, 20.0, 'the replay to end', spin=node)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            node.executor.spin_once(timeout_sec=0.01)
    finally:
        if player.poll() is None:
            player.kill()
        player.wait(timeout=10)
    stderr = player.stderr.read()
    assert player.returncode == 0, stderr
    assert (first.success, second.success) == (True, False), (first, second)
    assert second.message == 'not paused'
    assert '/ipid_bag_player/resume' in stderr, 'tells how to resume'
    assert [m.linear.x for _, m in arrivals] == [float(i) for i in range(40)]


def test_rerun_and_report_read_a_split_compressed_bag(tmp_path: Path) -> None:
    import json

    run = tmp_path / 'run'
    scenario = REPO / 'config' / 'paper_tracking.yaml'
    done = subprocess.run(
        [sys.executable, '-m', 'ipid_controller.run', str(scenario), '--out', str(run),
         '--duration', '3', '--offline-seeds', '1', '--quiet',
         '--domain-id', os.environ['ROS_DOMAIN_ID']],
        env=ENV, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stdout[-500:] + done.stderr[-500:]
    whole, split = run / 'bag', run / 'bag_split'
    with BagReader(whole) as reader, BagWriter(split, compression='zstd',
                                               max_file_size=16384) as writer:
        for name, info in reader.topics.items():
            writer.add_topic(name, info.type, info.offered_qos_profiles,
                             type_hash=info.type_description_hash)
        for message in reader.messages():
            writer.write(message.topic, message.log_time_ns, message.data,
                         message.publish_time_ns)
    assert len(_storage_files(split)) >= 3
    assert cross_check(split) == cross_check(whole)
    outputs = {}
    for bag in (whole, split):
        rerun = subprocess.run([sys.executable, '-m', 'ipid_controller.bag.cli', 'rerun',
                                str(bag)], capture_output=True, text=True, env=ENV, timeout=60)
        assert rerun.returncode == 0, rerun.stderr
        report = subprocess.run([sys.executable, '-m', 'ipid_controller.bag.cli', 'report',
                                 str(bag), '-o', str(tmp_path / f'{bag.name}_report'),
                                 '--no-figures'], capture_output=True, text=True, env=ENV,
                                timeout=60)
        assert report.returncode == 0, report.stderr
        metrics = json.loads((tmp_path / f'{bag.name}_report' / 'metrics.json').read_text())
        outputs[bag.name] = (rerun.stdout.replace(str(bag), 'BAG'), metrics['runs'])
    assert outputs['bag_split'] == outputs['bag']
