"""
Write rosbag2 MCAP bags: ``<dir>/metadata.yaml`` plus ``<dir>/<dir name>_0.mcap``, ``_1``, ...

The layout follows ``ros2 bag record -s mcap`` on Jazzy: profile ``ros2``, one schema per type
(encoding ``ros2msg``, the full definition with its ``MSG:`` dependencies), one channel per
topic (encoding ``cdr``, metadata ``offered_qos_profiles`` and ``topic_type_hash``), a
``rosbag2`` metadata record with ``serialized_metadata`` and, once closed, ``metadata.yaml``.

Chunks can be compressed (``zstd``, ``lz4``: an MCAP storage option, as rosbag2's storage
presets; ``metadata.yaml`` does not change). With a size or duration limit the bag is split
as rosbag2's SequentialWriter does: a message that finds the current file at or above the
size limit, or more than the duration limit after the file's first message, goes to a new
file. Each file is a complete MCAP on its own (header, every schema and channel so far,
summary, footer and a ``rosbag2`` record with the bag's metadata up to that file), closed and
fsynced when the next one starts.
"""
from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from ipid_controller.bag import qos, typesupport
from ipid_controller.bag.errors import BagError, UsageError
from ipid_controller.bag.metadata import (build_metadata, dump_yaml, FileEntry, METADATA_FILE,
                                          TopicInfo, write_metadata_file)
from ipid_controller.bag.options import COMPRESSIONS, MIN_SPLIT_SIZE

LIBRARY = 'ipid_controller.bag 0.1.0'
#: Bytes a message adds to a file besides its data: its record (opcode, length, channel,
#: sequence, 2 times) and its message index entry (time, offset).
_MESSAGE_OVERHEAD = 31 + 16


def storage_file_name(bag_dir: Path, index: int) -> str:
    """Return the name rosbag2 gives storage file ``index`` of ``bag_dir``."""
    return f'{bag_dir.resolve().name}_{index}.mcap'


def mcap_file_name(bag_dir: Path) -> str:
    """Return the name rosbag2 gives the first storage file of ``bag_dir``."""
    return storage_file_name(bag_dir, 0)


def check_split_options(compression: str, max_file_size: int,
                        max_file_duration_ns: int) -> None:
    """
    Check the storage options of :class:`BagWriter`.

    Raises
    ------
    UsageError
        Naming the bad value.

    """
    if compression not in COMPRESSIONS:
        msg = f'unknown compression {compression!r} (one of {", ".join(COMPRESSIONS)}).'
        raise UsageError(msg)
    if isinstance(max_file_size, bool) or not isinstance(max_file_size, int) or \
            max_file_size < 0 or 0 < max_file_size < MIN_SPLIT_SIZE:
        msg = (f'max bag size {max_file_size!r} must be 0 (no split) or at least '
               f'{MIN_SPLIT_SIZE} bytes.')
        raise UsageError(msg)
    if isinstance(max_file_duration_ns, bool) or not isinstance(max_file_duration_ns, int) \
            or max_file_duration_ns < 0:
        msg = f'max bag duration {max_file_duration_ns!r} ns must be >= 0 (0: no split).'
        raise UsageError(msg)


class BagWriter:
    """
    Write a new rosbag2 MCAP bag directory.

    Parameters
    ----------
    path : str or Path
        Bag directory to create; it must not exist (its parent must).
    chunk_size : int
        Bytes of messages per MCAP chunk before a chunk is closed on its own (at most
        ``max_file_size`` when splitting by size).
    fsync : bool
        If true, :meth:`flush` also fsyncs the file.
    custom_data : dict, optional
        rosbag2 ``custom_data`` string mapping stored in the metadata.
    compression : str
        MCAP chunk compression: ``none`` (rosbag2's default), ``zstd`` or ``lz4``.
    max_file_size : int
        Split when the current file has this many bytes (0: never; else >= 1024).
    max_file_duration_ns : int
        Split when a message comes more than this after the file's first one (0: never).

    Raises
    ------
    BagError
        If ``path`` exists or cannot be created (:class:`UsageError` for a bad option).

    Examples
    --------
    >>> with BagWriter(tmp / 'bag') as bag:                            # doctest: +SKIP
    ...     bag.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
    ...     bag.write_msg('/cmd_vel', 10**9, 'geometry_msgs/msg/Twist', {'linear': {'x': 1.0}})

    """

    def __init__(self, path: str | os.PathLike[str], chunk_size: int = 768 * 1024,
                 fsync: bool = False, custom_data: dict[str, str] | None = None,
                 compression: str = 'none', max_file_size: int = 0,
                 max_file_duration_ns: int = 0) -> None:
        check_split_options(compression, max_file_size, max_file_duration_ns)
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            msg = f'{self.path} exists already, not overwriting.'
            raise BagError(msg)
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            msg = f'cannot create bag directory {self.path}: {exc.strerror}.'
            raise BagError(msg) from None
        self.compression = compression
        self.max_file_size = max_file_size
        self.max_file_duration_ns = max_file_duration_ns
        self._splitting = bool(max_file_size or max_file_duration_ns)
        self._chunk_size = min(chunk_size, max_file_size) if max_file_size else chunk_size
        self._fsync = fsync
        self._custom_data = dict(custom_data or {})
        self._schemas: dict[str, int] = {}
        self._definitions: dict[str, bytes] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, TopicInfo] = {}
        self._sequence: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._files: list[FileEntry] = []
        self.closed = False
        self._open_file()

    def _open_file(self) -> None:
        """Start storage file number ``len(self._files)`` with every topic known so far."""
        from mcap.writer import CompressionType, Writer
        import mcap

        self.file_name = storage_file_name(self.path, len(self._files))
        self.mcap_path = self.path / self.file_name
        self._stream: BinaryIO = open(self.mcap_path, 'xb')
        kind = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
                'lz4': CompressionType.LZ4}[self.compression]
        # Chunks are ended here (by size in write, by time in flush), never by mcap itself.
        self._writer = Writer(self._stream, chunk_size=2**62, compression=kind)
        self._writer.start(profile='ros2',
                           library=f'{LIBRARY}; mcap python {mcap.__version__}')
        self._files.append(FileEntry(self.file_name))
        self._file_start: int | None = None
        self._file_end: int | None = None
        self._file_bytes = self._stream.tell()
        self._pending = 0
        self._dirty = False
        topics = list(self._topics.values())
        self._schemas.clear()
        self._channels.clear()
        for topic in topics:
            self._register(topic)

    def _register(self, topic: TopicInfo) -> None:
        if topic.type not in self._schemas:
            self._schemas[topic.type] = self._writer.register_schema(
                name=topic.type, encoding='ros2msg', data=self._definitions[topic.type])
        self._channels[topic.name] = self._writer.register_channel(
            topic=topic.name, message_encoding='cdr', schema_id=self._schemas[topic.type],
            metadata={'offered_qos_profiles': qos.dump_profiles(topic.offered_qos_profiles),
                      'topic_type_hash': topic.type_description_hash})

    # -- topics ------------------------------------------------------------------------------

    def add_topic(self, name: str, type: str,  # noqa: A002 - rosbag2's field name
                  qos_yaml: str | list[dict[str, Any]] | None = None,
                  type_hash: str | None = None, definition: str | None = None) -> None:
        """
        Declare a topic (and its type's schema) before writing to it.

        Parameters
        ----------
        name : str
            Absolute topic name.
        type : str
            Message type, ``pkg/msg/Type``.
        qos_yaml : str or list of dict, optional
            Offered QoS profiles, as rosbag2's YAML string or as parsed profiles.
        type_hash : str, optional
            ``RIHS01_...`` hash; computed with rosbags when not given.
        definition : str, optional
            ros2msg definition text; generated with rosbags when not given.

        Raises
        ------
        BagError
            If the topic exists with another type, or the type is unknown.

        """
        self._check_open()
        if name in self._topics:
            if self._topics[name].type != type:
                msg = (f'topic {name} was added as {self._topics[name].type}, '
                       f'not {type}.')
                raise BagError(msg)
            return
        profiles = qos.parse_profiles(qos_yaml)
        if definition is None:
            definition = typesupport.message_definition(type)
        else:
            typesupport.register_definition(type, definition)
        if type_hash is None:
            type_hash = typesupport.type_hash(type)
        self._definitions.setdefault(type, definition.encode('utf-8'))
        info = TopicInfo(name=name, type=type, offered_qos_profiles=profiles,
                         type_description_hash=type_hash)
        self._register(info)
        self._topics[name] = info
        self._sequence[name] = 0

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topics added so far, with their message counts."""
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        """Return the number of messages written so far."""
        return sum(t.message_count for t in self._topics.values())

    # -- messages ----------------------------------------------------------------------------

    def write(self, topic: str, log_time_ns: int, raw: bytes | memoryview,
              publish_time_ns: int | None = None) -> None:
        """
        Write one serialized (CDR) message received at ``log_time_ns``.

        Raises
        ------
        BagError
            If the topic was not added or the writer is closed.

        """
        if self.closed:
            self._check_open()
        channel = self._channels.get(topic)
        if channel is None:
            msg = f'topic {topic} was not added to the bag.'
            raise BagError(msg)
        log_time_ns = int(log_time_ns)
        if self._splitting and self._split_due(log_time_ns):
            self.split()
            channel = self._channels[topic]
        data = bytes(raw)
        sequence = self._sequence[topic]
        self._sequence[topic] = sequence + 1
        self._writer.add_message(
            channel_id=channel, log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=sequence & 0xFFFFFFFF)
        self._topics[topic].message_count += 1
        self._files[-1].message_count += 1
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if self._end_ns is None or log_time_ns > self._end_ns:
            self._end_ns = log_time_ns
        if self._file_start is None or log_time_ns < self._file_start:
            self._file_start = log_time_ns
        if self._file_end is None or log_time_ns > self._file_end:
            self._file_end = log_time_ns
        self._dirty = True
        self._pending += len(data) + _MESSAGE_OVERHEAD
        if self._pending >= self._chunk_size:
            self._end_chunk()

    def _split_due(self, log_time_ns: int) -> bool:
        """Tell whether the next message goes to a new file (rosbag2's should_split_bagfile)."""
        if self.max_file_size and self._file_bytes >= self.max_file_size:
            return True
        return bool(self.max_file_duration_ns and self._file_start is not None
                    and log_time_ns - self._file_start > self.max_file_duration_ns)

    def _end_chunk(self) -> None:
        """Compress and write out the current chunk (the stream is flushed too)."""
        self._writer.flush()
        self._file_bytes = self._stream.tell()
        self._pending = 0
        self._dirty = False

    def write_msg(self, topic: str, log_time_ns: int, typename: str, message: Any,
                  qos_yaml: str | list[dict[str, Any]] | None = None) -> None:
        """
        Serialize a rosbags message (or nested dict) with the typestore and write it.

        The topic is added on first use with ``qos_yaml`` (default: rclcpp's default QoS).
        """
        if topic not in self._topics:
            if qos_yaml is None:
                qos_yaml = [qos.make_profile()]
            self.add_topic(topic, typename, qos_yaml)
        elif self._topics[topic].type != typename:
            msg = f'topic {topic} has type {self._topics[topic].type}, not {typename}.'
            raise BagError(msg)
        self.write(topic, log_time_ns, typesupport.serialize(message, typename))

    # -- durability --------------------------------------------------------------------------

    def flush(self) -> None:
        """End the current chunk and push it to the file, so a crash loses nothing before it."""
        self._check_open()
        if not self._dirty:
            return
        self._end_chunk()
        if self._fsync:
            os.fsync(self._stream.fileno())

    @property
    def files(self) -> list[FileEntry]:
        """Storage files so far (the last one is being written), with their message counts."""
        self._update_file_entry()
        return [FileEntry(f.path, f.starting_time_ns, f.duration_ns, f.message_count)
                for f in self._files]

    def _update_file_entry(self) -> None:
        entry = self._files[-1]
        if self._file_start is not None:
            entry.starting_time_ns = self._file_start
            entry.duration_ns = self._file_end - self._file_start

    def metadata(self) -> dict[str, Any]:
        """Return the ``rosbag2_bagfile_information`` mapping for what was written so far."""
        start = self._start_ns or 0
        duration = (self._end_ns - start) if self._end_ns is not None else 0
        return build_metadata(self.files, list(self._topics.values()), start, duration,
                              self._custom_data)

    def _close_file(self) -> dict[str, Any]:
        """Finish the current file (rosbag2 record, summary, footer), fsync and close it."""
        info = self.metadata()
        try:
            self._writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(info)})
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
        return info

    def split(self) -> None:
        """Close the current storage file and continue in the next one (``_<n+1>.mcap``)."""
        self._check_open()
        self._close_file()
        self._open_file()

    def close(self) -> None:
        """
        Write the rosbag2 metadata record, the MCAP summary and footer, then metadata.yaml.

        Closing twice is harmless.
        """
        if self.closed:
            return
        self.closed = True
        info = self._close_file()
        write_metadata_file(self.path, info)

    def _check_open(self) -> None:
        if self.closed:
            msg = f'bag {self.path} is closed.'
            raise BagError(msg)

    def __enter__(self) -> BagWriter:
        """Return the writer itself."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close the bag, also when the block raised."""
        self.close()


__all__ = ['BagWriter', 'check_split_options', 'COMPRESSIONS', 'METADATA_FILE',
           'mcap_file_name', 'MIN_SPLIT_SIZE', 'storage_file_name']
