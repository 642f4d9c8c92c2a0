"""
Cross-check a bag with two independent readers (rosbags and mcap_ros2).

Used by the tests and handy after writing a bag from Python: every message must decode with
both, and the per-topic counts must agree with ``metadata.yaml`` and the MCAP statistics, as
must its per-file entries (count, start, duration) with each storage file's statistics.
"""
from __future__ import annotations

from collections import Counter
import os
from pathlib import Path
from typing import Any

from ipid_controller.bag.errors import BagError
from ipid_controller.bag.reader import BagReader


def cross_check(path: str | os.PathLike[str]) -> dict[str, int]:
    """
    Decode every message of the bag directory ``path`` with rosbags and with mcap_ros2.

    Returns
    -------
    dict of str to int
        Messages per topic, the same for ``metadata.yaml``, both readers and our reader.

    Raises
    ------
    BagError
        Naming the first disagreement.

    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores

    path = Path(path)
    with BagReader(path) as ours:
        expected = {name: t.message_count for name, t in ours.topics.items()}
        meta = ours.metadata
        hashes = {name: t.type_description_hash for name, t in ours.topics.items()}
        mcap_paths = list(ours.mcap_paths)
    if meta is not None:
        listed = {t.name: t.message_count for t in meta.topics}
        if listed != expected:
            msg = f'metadata.yaml counts {listed} differ from the MCAP statistics {expected}.'
            raise BagError(msg)
        if meta.message_count != sum(expected.values()):
            msg = f'metadata.yaml message_count {meta.message_count} is not the sum.'
            raise BagError(msg)
        _check_files(meta, mcap_paths)

    store = get_typestore(Stores.ROS2_JAZZY)
    counted: Counter[str] = Counter()
    with Reader(path) as reader:
        for connection in reader.connections:
            if connection.msgtype not in store.fielddefs:
                from rosbags.typesys import get_types_from_msg

                store.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
            if hashes.get(connection.topic) != store.hash_rihs01(connection.msgtype):
                msg = (f'type hash of {connection.topic} is {hashes.get(connection.topic)}, '
                       f'rosbags computes {store.hash_rihs01(connection.msgtype)}.')
                raise BagError(msg)
        for connection, _, raw in reader.messages():
            store.deserialize_cdr(raw, connection.msgtype)
            counted[connection.topic] += 1
    if dict(counted) != {k: v for k, v in expected.items() if v}:
        msg = f'rosbags read {dict(counted)}, expected {expected}.'
        raise BagError(msg)

    counted.clear()
    for mcap_path in mcap_paths:
        with open(mcap_path, 'rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _, channel, _, _ in reader.iter_decoded_messages():
                counted[channel.topic] += 1
    if dict(counted) != {k: v for k, v in expected.items() if v}:
        msg = f'mcap_ros2 read {dict(counted)}, expected {expected}.'
        raise BagError(msg)
    return expected


def _check_files(meta: Any, mcap_paths: list[Path]) -> None:
    """Check metadata.yaml's ``files`` entries against each file's MCAP statistics."""
    from mcap.reader import make_reader

    names = [p.name for p in mcap_paths]
    if [f.path for f in meta.files] != names:
        msg = f'metadata.yaml files {[f.path for f in meta.files]} are not {names}.'
        raise BagError(msg)
    for entry, mcap_path in zip(meta.files, mcap_paths):
        with open(mcap_path, 'rb') as stream:
            stats = make_reader(stream).get_summary().statistics
        duration = stats.message_end_time - stats.message_start_time if \
            stats.message_count else 0
        got = (entry.message_count, entry.starting_time_ns if stats.message_count else 0,
               entry.duration_ns)
        want = (stats.message_count, stats.message_start_time if stats.message_count else 0,
                duration)
        if got != want:
            msg = (f'metadata.yaml entry of {entry.path} (count, start, duration) {got} '
                   f'differs from its MCAP statistics {want}.')
            raise BagError(msg)


__all__ = ['cross_check']
