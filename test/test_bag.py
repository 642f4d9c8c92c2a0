"""Bag writer/reader/recover tests without ROS running (rosbags and mcap_ros2 as oracles)."""
from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path
import random
import subprocess
import sys
import tempfile

from hypothesis import given, settings, strategies as st
from ipid_controller.bag import qos, typesupport
from ipid_controller.bag.check import cross_check
from ipid_controller.bag.errors import BagError
from ipid_controller.bag.reader import BagReader, decode
from ipid_controller.bag.recover import recover
from ipid_controller.bag.topics import DEFAULT_TOPICS, resolve_topic
from ipid_controller.bag.writer import BagWriter
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
#: From `ros2 interface` / rosbag2 Jazzy bags (and the brief): the RIHS01 hash of Twist.
TWIST_HASH = 'RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a'
T0 = 1_700_000_000_000_000_000


def _random_fields(rng: random.Random, typename: str) -> dict:
    """Seeded field values for the default topic types."""
    value = rng.uniform(-10.0, 10.0)
    if typename == 'geometry_msgs/msg/Twist':
        return {'linear': {'x': value}, 'angular': {'z': -value}}
    if typename == 'geometry_msgs/msg/Pose2D':
        return {'x': value, 'y': 2 * value, 'theta': 0.5}
    if typename == 'nav_msgs/msg/Odometry':
        return {'header': {'frame_id': 'odom', 'stamp': {'sec': 3, 'nanosec': 4}},
                'child_frame_id': 'base_link', 'pose': {'pose': {'position': {'x': value}}},
                'twist': {'covariance': [value] * 36}}
    if typename in ('geometry_msgs/msg/PointStamped', 'geometry_msgs/msg/Vector3Stamped'):
        key = 'point' if 'Point' in typename else 'vector'
        return {'header': {'frame_id': 'map'}, key: {'x': value, 'y': 1.0, 'z': 0.0}}
    if typename == 'std_msgs/msg/Int32':
        return {'data': rng.randint(-5, 5)}
    if typename == 'rosgraph_msgs/msg/Clock':
        return {'clock': {'sec': rng.randint(0, 100), 'nanosec': rng.randint(0, 999)}}
    raise AssertionError(typename)


def _first_float(msg: object, typename: str) -> float:
    if typename == 'geometry_msgs/msg/Twist':
        return msg.linear.x
    if typename == 'geometry_msgs/msg/Pose2D':
        return msg.x
    if typename == 'nav_msgs/msg/Odometry':
        return msg.pose.pose.position.x
    if typename == 'geometry_msgs/msg/PointStamped':
        return msg.point.x
    if typename == 'geometry_msgs/msg/Vector3Stamped':
        return msg.vector.x
    if typename == 'std_msgs/msg/Int32':
        return float(msg.data)
    return float(msg.clock.sec)


def write_default_bag(path: Path, per_topic: int = 20, seed: int = 1) -> dict[str, list]:
    """Write every default topic with seeded values; return the first field per topic."""
    rng = random.Random(seed)
    sent: dict[str, list] = {name: [] for name in DEFAULT_TOPICS}
    with BagWriter(path) as writer:
        for i in range(per_topic):
            for j, (name, typename) in enumerate(DEFAULT_TOPICS.items()):
                fields = _random_fields(rng, typename)
                writer.write_msg(name, T0 + i * 10_000_000 + j, typename, fields)
                msg = typesupport.from_dict(fields, typename)
                sent[name].append(_first_float(msg, typename))
    return sent


def file_hashes(root: Path) -> dict[str, str]:
    """Return sha256 of every file under ``root``."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob('*')) if p.is_file()}


def run_cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``ipid_bag`` in a subprocess (isolated DDS domain in case it starts ROS)."""
    full_env = dict(os.environ, PYTHONPATH=str(REPO), ROS_DOMAIN_ID=str(random.randint(100, 200)),
                    ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    full_env.update(env or {})
    return subprocess.run([sys.executable, '-m', 'ipid_controller.bag.cli', *args],
                          capture_output=True, text=True, timeout=60, env=full_env)


# -- round trip --------------------------------------------------------------------------------

def test_round_trip_two_independent_readers(tmp_path: Path) -> None:
    bag = tmp_path / 'run1'
    sent = write_default_bag(bag)
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'run1_0.mcap']
    # rosbags and mcap_ros2 both decode everything; counts agree with metadata.yaml.
    counts = cross_check(bag)
    assert counts == dict.fromkeys(DEFAULT_TOPICS, 20)
    with BagReader(bag) as reader:
        got: dict[str, list] = {name: [] for name in DEFAULT_TOPICS}
        last = 0
        for message in reader.messages():
            assert message.log_time_ns >= last
            last = message.log_time_ns
            got[message.topic].append(_first_float(decode(message), message.type))
        assert reader.topics['/cmd_vel'].type_description_hash == TWIST_HASH
    for name in DEFAULT_TOPICS:
        assert got[name] == pytest.approx(sent[name], abs=0.0), name


@settings(max_examples=25, deadline=None)
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1,
                       max_size=20),
       step_ns=st.integers(min_value=0, max_value=10**12))
def test_round_trip_any_float_and_spacing(values: list[float], step_ns: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'prop'
        with BagWriter(bag) as writer:
            for i, value in enumerate(values):
                writer.write_msg('/pose', T0 + i * step_ns, 'geometry_msgs/msg/Pose2D',
                                 {'x': value, 'theta': -value})
        with BagReader(bag) as reader:
            got = [(m.log_time_ns, decode(m)) for m in reader.messages()]
            assert reader.duration_ns == (len(values) - 1) * step_ns
    assert [t for t, _ in got] == [T0 + i * step_ns for i in range(len(values))]
    for value, (_, msg) in zip(values, got):
        for field, expected in ((msg.x, value), (msg.theta, -value)):
            assert field == expected or (math.isnan(field) and math.isnan(expected))


def test_mcap_layout_matches_rosbag2(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    bag = tmp_path / 'layout'
    write_default_bag(bag, per_topic=2)
    with open(bag / 'layout_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == 'ros2'
    assert header.library
    twist = next(s for s in summary.schemas.values() if s.name == 'geometry_msgs/msg/Twist')
    assert twist.encoding == 'ros2msg'
    text = twist.data.decode()
    assert text.startswith('geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n')
    assert '=' * 80 + '\nMSG: geometry_msgs/Vector3\nfloat64 x' in text
    channel = next(c for c in summary.channels.values() if c.topic == '/cmd_vel')
    assert channel.message_encoding == 'cdr'
    assert channel.metadata['topic_type_hash'] == TWIST_HASH
    offered = yaml.safe_load(channel.metadata['offered_qos_profiles'])
    assert offered[0]['reliability'] == 'reliable' and offered[0]['history'] == 'keep_last'
    assert summary.chunk_indexes, 'chunked with indexes'
    inner = yaml.safe_load(metadata['rosbag2']['serialized_metadata'])
    assert inner['version'] == 9 and inner['message_count'] == 2 * len(DEFAULT_TOPICS)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    assert info['relative_file_paths'] == ['layout_0.mcap']
    assert info['starting_time']['nanoseconds_since_epoch'] == T0
    assert info['duration']['nanoseconds'] == 10_000_000 + len(DEFAULT_TOPICS) - 1
    topic = info['topics_with_message_count'][0]['topic_metadata']
    assert list(topic) == ['name', 'type', 'serialization_format', 'offered_qos_profiles',
                           'type_description_hash']
    assert isinstance(topic['offered_qos_profiles'], list)  # version 9: a sequence, not a string


def test_type_hashes_from_rosbags() -> None:
    assert typesupport.type_hash('geometry_msgs/msg/Twist') == TWIST_HASH
    for typename in set(DEFAULT_TOPICS.values()):
        assert typesupport.type_hash(typename).startswith('RIHS01_')
        assert len(typesupport.type_hash(typename)) == 7 + 64


def test_qos_yaml_round_trip_and_version8_integers() -> None:
    offered = [qos.make_profile(history='unknown', depth=0, reliability='best_effort',
                                durability='transient_local', deadline_ns=1_500_000_000)]
    text = qos.dump_profiles(offered)
    assert text.startswith('- history: unknown\n  depth: 0\n  reliability: best_effort\n')
    assert qos.parse_profiles(text) == offered
    v8 = ('- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n'
          '  deadline: {sec: 2147483647, nsec: 4294967295}\n  lifespan: {sec: 0, nsec: 0}\n'
          '  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n'
          '  avoid_ros_namespace_conventions: false\n')
    parsed = qos.parse_profiles(v8)[0]
    assert (parsed['history'], parsed['reliability'], parsed['durability']) == (
        'keep_last', 'best_effort', 'transient_local')
    assert qos.duration_from_dict(parsed['deadline']) == qos.INFINITE_NS  # Foxy infinity
    playback = qos.offer_for_playback(offered)
    assert playback['reliability'] == 'best_effort'
    assert playback['durability'] == 'transient_local'
    mixed = offered + [qos.make_profile()]
    assert qos.request_for_offers(mixed)['reliability'] == 'best_effort'
    assert qos.request_for_offers(mixed)['durability'] == 'volatile'
    with pytest.raises(BagError, match='history'):
        qos.parse_profiles('- history: sometimes\n')


def test_writer_refuses_existing_path_and_type_change(tmp_path: Path) -> None:
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path)
    with BagWriter(tmp_path / 'b') as writer:
        writer.add_topic('/x', 'std_msgs/msg/Int32')
        with pytest.raises(BagError, match='/x'):
            writer.add_topic('/x', 'geometry_msgs/msg/Twist')
        with pytest.raises(BagError, match='no field'):
            writer.write_msg('/x', T0, 'std_msgs/msg/Int32', {'value': 1})
        with pytest.raises(BagError, match='not added'):
            writer.write('/y', T0, b'\x00\x01\x00\x00')
    assert cross_check(tmp_path / 'b') == {'/x': 0}


def test_resolve_topic() -> None:
    assert resolve_topic('cmd_vel') == '/cmd_vel'
    assert resolve_topic('ipid/u/') == '/ipid/u'
    assert resolve_topic('/pose') == '/pose'


# -- recover -----------------------------------------------------------------------------------

def _unfinished_bag(tmp_path: Path, flushes: int, per_flush: int, cut: int) -> Path:
    """Write flushed chunks, then abandon the writer and cut ``cut`` bytes off the end."""
    bag = tmp_path / 'crash'
    writer = BagWriter(bag)
    for k in range(flushes * per_flush):
        writer.write_msg('/cmd_vel', T0 + k * 10_000_000, 'geometry_msgs/msg/Twist',
                         {'linear': {'x': float(k)}})
        if (k + 1) % per_flush == 0:
            writer.flush()
    # Abandoned as a kill -9 leaves it: flushed chunks, no summary, no metadata.yaml.
    path = bag / 'crash_0.mcap'
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - cut])
    return bag


@pytest.mark.parametrize(('cut', 'expected'), [
    (0, 100),    # file ends after the last message index: everything is kept
    (1, 100),    # only the last message index is cut: its chunk is complete
    (600, 80),   # the last chunk (~1.7 kB for 20 Twists) is cut: it is lost whole
])
def test_recover_keeps_every_complete_chunk(tmp_path: Path, cut: int, expected: int) -> None:
    bag = _unfinished_bag(tmp_path, flushes=5, per_flush=20, cut=cut)
    before = file_hashes(bag)
    result = recover(bag)
    assert file_hashes(bag) == before, 'the input is never modified'
    assert result.output == tmp_path / 'crash_recovered'
    assert result.counts == {'/cmd_vel': expected}
    assert cross_check(result.output) == {'/cmd_vel': expected}
    with BagReader(result.output) as reader:
        values = [decode(m).linear.x for m in reader.messages()]
    assert values == [float(k) for k in range(expected)]


def test_recover_cli_reports_counts(tmp_path: Path) -> None:
    bag = _unfinished_bag(tmp_path, flushes=2, per_flush=10, cut=500)
    out = tmp_path / 'fixed'
    done = run_cli('recover', str(bag), '-o', str(out))
    assert done.returncode == 0, done.stderr
    assert '/cmd_vel: 10' in done.stdout
    info = run_cli('info', str(out))
    assert info.returncode == 0, info.stderr
    assert 'Topic: /cmd_vel | Type: geometry_msgs/msg/Twist | Count: 10 | ' \
           'Serialization Format: cdr' in info.stdout
    again = run_cli('recover', str(bag), '-o', str(out))
    assert again.returncode == 2 and 'exists already' in again.stderr
    assert 'no footer (an unfinished recording)' in done.stdout


def test_recover_cli_names_a_crc_failure(tmp_path: Path) -> None:
    """Failed on main: a CRC-damaged chunk was reported as 'no footer'."""
    bag = _unfinished_bag(tmp_path, flushes=4, per_flush=20, cut=0)
    path = bag / 'crash_0.mcap'
    data = bytearray(path.read_bytes())
    offset = len(data) - 1200  # inside the last chunk, as the test below
    data[offset:offset + 8] = b'\xff' * 8
    path.write_bytes(bytes(data))
    done = run_cli('recover', str(bag), '-o', str(tmp_path / 'fixed'))
    assert done.returncode == 0, done.stderr
    assert 'the file is damaged: a chunk fails its CRC check' in done.stdout
    assert 'no footer' not in done.stdout


def test_corrupt_chunk_is_an_error_and_recover_stops_there(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    bag = _unfinished_bag(tmp_path, flushes=4, per_flush=20, cut=0)
    path = bag / 'crash_0.mcap'
    data = bytearray(path.read_bytes())
    offset = len(data) - 1200  # inside the last chunk (~1.7 kB + ~0.3 kB index)
    data[offset:offset + 8] = b'\xff' * 8
    path.write_bytes(bytes(data))
    result = recover(bag)
    assert result.counts == {'/cmd_vel': 60}
    assert 'CRC' in result.problem
    # A finished bag whose chunk was damaged: reading it is an error, not garbage.
    good = tmp_path / 'good'
    write_default_bag(good, per_topic=30)
    mcap_file = good / 'good_0.mcap'
    with open(mcap_file, 'rb') as stream:
        chunk = make_reader(stream).get_summary().chunk_indexes[0]
    data = bytearray(mcap_file.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle:middle + 8] = b'\xff' * 8
    mcap_file.write_bytes(bytes(data))
    with BagReader(good) as reader, pytest.raises(BagError, match='corrupt'):
        list(reader.messages())


def test_info_on_bag_dir_and_mcap_file(tmp_path: Path) -> None:
    bag = tmp_path / 'b'
    write_default_bag(bag, per_topic=3)
    for target in (bag, bag / 'b_0.mcap'):
        done = run_cli('info', str(target))
        assert done.returncode == 0, done.stderr
        assert f'Messages:          {3 * len(DEFAULT_TOPICS)}' in done.stdout
        assert 'Storage id:        mcap' in done.stdout
        duration_ns = 20_000_000 + len(DEFAULT_TOPICS) - 1
        assert f'Duration:          {duration_ns / 1e9:.9f}s' in done.stdout
        assert done.stdout.count('| Serialization Format: cdr') == len(DEFAULT_TOPICS)


# -- bad input ---------------------------------------------------------------------------------

def _make_bad(kind: str, tmp_path: Path) -> tuple[list[str], str]:
    """Build a bad input; return the CLI args and a string the error must name."""
    good = tmp_path / 'good'
    write_default_bag(good, per_topic=3)
    mcap_file = good / 'good_0.mcap'
    if kind == 'missing':
        return ['info', str(tmp_path / 'nope')], 'nope'
    if kind == 'truncated':
        mcap_file.write_bytes(mcap_file.read_bytes()[:-100])
        return ['info', str(good)], 'good_0.mcap'
    if kind == 'random':
        junk = tmp_path / 'junk.mcap'
        junk.write_bytes(random.Random(3).randbytes(5000))
        return ['info', str(junk)], 'junk.mcap'
    if kind == 'random_recover':
        junk = tmp_path / 'junk.mcap'
        junk.write_bytes(random.Random(4).randbytes(5000))
        return ['recover', str(junk)], 'junk.mcap'
    if kind == 'foreign_yaml':
        foreign = tmp_path / 'foreign'
        foreign.mkdir()
        (foreign / 'metadata.yaml').write_text('name: my_robot\nversion: 3\n')
        return ['info', str(foreign)], 'metadata.yaml'
    if kind == 'sqlite_bag':
        (good / 'metadata.yaml').write_text(
            (good / 'metadata.yaml').read_text().replace('storage_identifier: mcap',
                                                         'storage_identifier: sqlite3'))
        return ['info', str(good)], 'sqlite3'
    if kind == 'future_version':
        (good / 'metadata.yaml').write_text(
            (good / 'metadata.yaml').read_text().replace('version: 9', 'version: 99'))
        return ['info', str(good)], '99'
    if kind == 'not_yaml':
        (good / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
        return ['info', str(good)], 'metadata.yaml'
    if kind == 'unfinished':
        (good / 'metadata.yaml').unlink()
        return ['info', str(good)], 'recover'
    if kind == 'play_unknown_topic':
        return ['play', str(good), '--topics', '/no_such_topic'], '/no_such_topic'
    if kind == 'play_bad_rate':
        return ['play', str(good), '--rate', '-2'], '-2'
    if kind == 'record_existing':
        return ['record', '-o', str(good), '--quiet'], 'good'
    if kind == 'record_bad_regex':
        return ['record', '-o', str(tmp_path / 'new'), '--regex', '(', '--quiet'], '('
    raise AssertionError(kind)


@pytest.mark.parametrize('kind', [
    'missing', 'truncated', 'random', 'random_recover', 'foreign_yaml', 'sqlite_bag',
    'future_version', 'not_yaml', 'unfinished', 'play_unknown_topic',
    'play_bad_rate', 'record_existing', 'record_bad_regex'])
def test_bad_input_one_line_no_traceback_input_unchanged(tmp_path: Path, kind: str) -> None:
    args, named = _make_bad(kind, tmp_path)
    before = file_hashes(tmp_path)
    done = run_cli(*args)
    assert done.returncode == 2  # bad input (the package's exit-code rule)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert 'Traceback' not in done.stderr and 'internal error' not in done.stderr
    assert named in lines[0]
    assert file_hashes(tmp_path) == before
    assert not (tmp_path / 'new').exists()


def test_the_command_line_imports_nothing_heavy_before_its_signal_handlers() -> None:
    # ipid_bag installs its SIGINT/SIGTERM handlers once its module is imported; a Ctrl-C
    # before that is a KeyboardInterrupt traceback and no bag. Importing numpy, yaml or mcap
    # on the way took 0.2-0.4 s on a loaded 2-core machine and made an early stop fail there
    # (test_bag_live.py::test_early_sigint_still_leaves_a_valid_bag, 4 of 5 runs at load 7).
    code = ('import sys; import ipid_controller.bag.cli; '
            "print(' '.join(m for m in ('numpy', 'yaml', 'mcap', 'rclpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1]).stdout.strip()
    assert out == '', f'ipid_controller.bag.cli imports {out} at module level'
