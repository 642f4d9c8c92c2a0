"""Compressed and split bags without ROS running (rosbags and mcap_ros2 as oracles)."""
from __future__ import annotations

import os
from pathlib import Path
import random
import subprocess
import sys

from ipid_controller.bag.check import cross_check
from ipid_controller.bag.errors import BagError, UsageError
from ipid_controller.bag.reader import BagReader, decode
from ipid_controller.bag.recover import recover
from ipid_controller.bag.writer import BagWriter
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000
STEP_NS = 10_000_000  # 100 Hz


def write_bag(path: Path, count: int = 2000, **options: object) -> list[tuple[str, int, float]]:
    """Write Twist at 100 Hz plus an Int32 every third step; return (topic, time, value)."""
    sent = []
    with BagWriter(path, **options) as writer:
        for i in range(count):
            stamp = T0 + i * STEP_NS
            writer.write_msg('/cmd_vel', stamp, 'geometry_msgs/msg/Twist',
                             {'linear': {'x': float(i)}})
            sent.append(('/cmd_vel', stamp, float(i)))
            if i % 3 == 0:
                writer.write_msg('/n', stamp + 1, 'std_msgs/msg/Int32', {'data': i})
                sent.append(('/n', stamp + 1, float(i)))
    return sent


def read_back(path: Path) -> list[tuple[str, int, float]]:
    """Read (topic, time, value) in log-time order with our reader."""
    with BagReader(path) as reader:
        out = []
        for message in reader.messages():
            msg = decode(message)
            value = msg.linear.x if message.topic == '/cmd_vel' else float(msg.data)
            out.append((message.topic, message.log_time_ns, value))
    return out


def read_alone(mcap_file: Path) -> dict[str, int]:
    """Read one storage file alone with rosbags and with mcap_ros2; return their counts."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    by_rosbags: dict[str, int] = {}
    with Reader(mcap_file) as reader:
        for connection, _, raw in reader.messages():
            store.deserialize_cdr(raw, connection.msgtype)
            by_rosbags[connection.topic] = by_rosbags.get(connection.topic, 0) + 1
    by_mcap: dict[str, int] = {}
    with open(mcap_file, 'rb') as stream:
        for _, channel, _, _ in make_reader(
                stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            by_mcap[channel.topic] = by_mcap.get(channel.topic, 0) + 1
    assert by_rosbags == by_mcap
    with BagReader(mcap_file) as ours:
        assert {k: v.message_count for k, v in ours.topics.items() if v.message_count} == \
            by_mcap
        assert set(ours.topics) == {'/cmd_vel', '/n'}, 'every channel so far in every file'
    return by_mcap


def rosbag2_record(mcap_file: Path) -> dict:
    from mcap.reader import make_reader

    with open(mcap_file, 'rb') as stream:
        records = [m for m in make_reader(stream).iter_metadata() if m.name == 'rosbag2']
    assert len(records) == 1
    return yaml.safe_load(records[0].metadata['serialized_metadata'])


def chunk_compressions(mcap_file: Path) -> set[str]:
    from mcap.reader import make_reader

    with open(mcap_file, 'rb') as stream:
        return {c.compression for c in make_reader(stream).get_summary().chunk_indexes}


def run_cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO),
               ROS_DOMAIN_ID=str(random.SystemRandom().randint(100, 230)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.run([sys.executable, '-m', 'ipid_controller.bag.cli', *args],
                          capture_output=True, text=True, timeout=60, env=env)


@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
def test_compressed_bag_read_by_both_readers(tmp_path: Path, compression: str) -> None:
    plain, packed = tmp_path / 'plain', tmp_path / 'packed'
    write_bag(plain)
    sent = write_bag(packed, compression=compression)
    assert cross_check(packed) == {'/cmd_vel': 2000, '/n': 667}
    assert read_back(packed) == sent
    assert chunk_compressions(packed / 'packed_0.mcap') == {compression}
    assert chunk_compressions(plain / 'plain_0.mcap') == {''}
    assert (packed / 'packed_0.mcap').stat().st_size < 0.5 * (
        plain / 'plain_0.mcap').stat().st_size
    # As rosbag2's mcap storage presets: chunk compression leaves metadata.yaml unchanged.
    meta = {name: yaml.safe_load((bag / 'metadata.yaml').read_text())
            for name, bag in (('plain', plain), ('packed', packed))}
    for info in (m['rosbag2_bagfile_information'] for m in meta.values()):
        assert info['compression_format'] == '' and info['compression_mode'] == ''
        for entry in info['files']:
            entry['path'] = entry['path'].split('_')[-1]
        info['relative_file_paths'] = [p.split('_')[-1] for p in info['relative_file_paths']]
    assert meta['plain'] == meta['packed']


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_split_by_size(tmp_path: Path, compression: str) -> None:
    bag = tmp_path / 'sized'
    limit = 20_000
    sent = write_bag(bag, compression=compression, max_file_size=limit)
    files = sorted(bag.glob('*.mcap'), key=lambda p: int(p.stem.split('_')[-1]))
    assert len(files) >= 3
    assert [p.name for p in files] == [f'sized_{k}.mcap' for k in range(len(files))]
    counts = cross_check(bag)
    assert counts == {'/cmd_vel': 2000, '/n': 667}
    assert read_back(bag) == sent
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == [p.name for p in files]
    assert sum(f['message_count'] for f in info['files']) == info['message_count'] == 2667
    for path in files[:-1]:
        # Split once a file reaches the limit (rosbag2: size >= max before a message).
        assert limit <= path.stat().st_size < 2 * limit + 4096, path
    # Each file's rosbag2 record holds the bag's metadata up to that file (as rosbag2 writes
    # it when it splits); the last one's is metadata.yaml.
    for k, path in enumerate(files):
        record = rosbag2_record(path)
        assert record['relative_file_paths'] == [p.name for p in files[:k + 1]]
        assert record['files'] == info['files'][:k + 1]
    assert rosbag2_record(files[-1]) == info
    alone = [read_alone(p) for p in files]
    assert sum(c.get('/cmd_vel', 0) for c in alone) == 2000
    assert [c['/cmd_vel'] + c.get('/n', 0) for c in alone] == \
        [f['message_count'] for f in info['files']]


def test_split_by_duration(tmp_path: Path) -> None:
    bag = tmp_path / 'timed'
    sent = write_bag(bag, max_file_duration_ns=5 * 10**9)
    assert cross_check(bag) == {'/cmd_vel': 2000, '/n': 667}
    assert read_back(bag) == sent
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    entries = info['files']
    assert [e['path'] for e in entries] == [f'timed_{k}.mcap' for k in range(4)]
    starts = [e['starting_time']['nanoseconds_since_epoch'] for e in entries]
    # rosbag2: a message more than the limit after the file's first one starts a new file.
    assert starts == [T0, T0 + 501 * STEP_NS, T0 + 1002 * STEP_NS, T0 + 1503 * STEP_NS]
    assert all(e['duration']['nanoseconds'] <= 5 * 10**9 for e in entries)
    for entry in entries:
        assert read_alone(bag / entry['path'])['/cmd_vel'] > 0


def test_split_files_are_merged_in_time_order(tmp_path: Path) -> None:
    # Sim time restarted: the second file starts earlier than the first one ends.
    bag = tmp_path / 'overlap'
    with BagWriter(bag) as writer:
        for i in range(10):
            writer.write_msg('/n', T0 + 2 * i, 'std_msgs/msg/Int32', {'data': 2 * i})
        writer.split()
        for i in range(10):
            writer.write_msg('/n', T0 + 2 * i + 1, 'std_msgs/msg/Int32', {'data': 2 * i + 1})
    assert cross_check(bag) == {'/n': 20}
    with BagReader(bag) as reader:
        assert [decode(m).data for m in reader.messages()] == list(range(20))
        assert [decode(m).data for m in reader.messages(start_ns=T0 + 5, end_ns=T0 + 9)] == \
            [5, 6, 7, 8]
        assert (reader.start_ns, reader.end_ns, reader.message_count) == (T0, T0 + 19, 20)


def test_recover_split_bag_keeps_finished_files_whole(tmp_path: Path) -> None:
    bag = tmp_path / 'crash'
    writer = BagWriter(bag, compression='zstd', max_file_size=8192)
    for i in range(3050):
        writer.write_msg('/cmd_vel', T0 + i * STEP_NS, 'geometry_msgs/msg/Twist',
                         {'linear': {'x': float(i)}})
        if i == 2999:
            writer.flush()  # the last 50 stay in memory (less than a chunk)
    # Abandoned as kill -9 leaves it: finished files, the current one without a footer.
    finished = writer.files[:-1]
    current = writer.files[-1]
    assert len(finished) >= 2 and not (bag / 'metadata.yaml').exists()
    for entry in finished:
        with BagReader(bag / entry.path) as reader:
            assert reader.message_count == entry.message_count
    with pytest.raises(BagError, match='recover'):
        BagReader(bag / current.path)
    result = recover(bag)
    kept = 3000
    assert sum(e.message_count for e in finished) + current.message_count == 3050
    assert result.counts == {'/cmd_vel': kept} and not result.complete
    assert [f[2] for f in result.files] == [True] * len(finished) + [False]
    assert cross_check(result.output) == {'/cmd_vel': kept}
    with BagReader(result.output) as reader:
        assert [decode(m).linear.x for m in reader.messages()] == [float(i) for i in range(kept)]
        assert len(reader.mcap_paths) == len(finished) + 1
    done = run_cli('info', str(result.output))
    assert done.returncode == 0 and f'Messages:          {kept}' in done.stdout


def test_writer_rejects_bad_options(tmp_path: Path) -> None:
    for options, named in (({'compression': 'gzip'}, 'gzip'),
                           ({'max_file_size': -1}, '-1'), ({'max_file_size': 1023}, '1023'),
                           ({'max_file_duration_ns': -5}, '-5')):
        with pytest.raises(UsageError, match=named):
            BagWriter(tmp_path / 'x', **options)
        assert not (tmp_path / 'x').exists()


@pytest.mark.parametrize(('args', 'named'), [
    (['record', '-o', 'NEW', '--compression', 'gzip', '-q'], 'gzip'),
    (['record', '-o', 'NEW', '--max-bag-size', '-10', '-q'], '-10'),
    (['record', '-o', 'NEW', '--max-bag-size', '100', '-q'], '100'),
    (['record', '-o', 'NEW', '--max-bag-duration', '-1', '-q'], '-1'),
    (['record', '-o', 'NEW', '--exclude-regex', '[a', '-q'], '[a'),
    (['record', '-o', 'NEW', '--regex', '(', '-q'], '('),
    (['record', '-o', 'NEW', '-x', '^/cmd', '-q', '--', '/cmd_vel'], '/cmd_vel'),
    (['play', 'BAG', '--remap', '/cmd_vel'], '/cmd_vel'),
    (['play', 'BAG', '--remap', '/cmd_vel:='], '/cmd_vel:='),
    (['play', 'BAG', '--remap', '/nope:=/x'], '/nope'),
    (['play', 'BAG', '--remap', '/n:=/cmd_vel'], '/cmd_vel'),
    (['play', 'BAG', '--remap', '/n:=a//b'], 'a//b'),
    (['play', 'BAG', '--node-name', 'bad-name'], 'bad-name'),
    (['play', 'BAG', '--lockstep', '--start-paused'], '--start-paused'),
])
def test_bad_usage_exits_2_with_one_line(tmp_path: Path, args: list[str], named: str) -> None:
    bag = tmp_path / 'bag'
    write_bag(bag, count=30, max_file_size=1024)
    args = [str(tmp_path / 'new') if a == 'NEW' else str(bag) if a == 'BAG' else a
            for a in args]
    done = run_cli(*args)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and named in lines[0], done.stderr
    assert 'Traceback' not in done.stderr
    assert not (tmp_path / 'new').exists()
