"""
Write rosbag2 MCAP bags: ``<dir>/metadata.yaml`` plus ``<dir>/<dir name>_0.mcap``.

The layout follows ``ros2 bag record -s mcap`` on Jazzy: profile ``ros2``, one schema per type
(encoding ``ros2msg``, the full definition with its ``MSG:`` dependencies), one channel per
topic (encoding ``cdr``, metadata ``offered_qos_profiles`` and ``topic_type_hash``), a
``rosbag2`` metadata record with ``serialized_metadata`` and, once closed, ``metadata.yaml``.
"""
from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from ipid_controller.bag import qos, typesupport
from ipid_controller.bag.errors import BagError
from ipid_controller.bag.metadata import (build_metadata, dump_yaml, METADATA_FILE, TopicInfo,
                                          write_metadata_file)

LIBRARY = 'ipid_controller.bag 0.1.0'


def mcap_file_name(bag_dir: Path) -> str:
    """Return the name rosbag2 gives the first storage file of ``bag_dir``."""
    return f'{bag_dir.resolve().name}_0.mcap'


class BagWriter:
    """
    Write a new rosbag2 MCAP bag directory.

    Parameters
    ----------
    path : str or Path
        Bag directory to create; it must not exist (its parent must).
    chunk_size : int
        Bytes of messages per MCAP chunk before a chunk is closed on its own.
    fsync : bool
        If true, :meth:`flush` also fsyncs the file.
    custom_data : dict, optional
        rosbag2 ``custom_data`` string mapping stored in the metadata.

    Raises
    ------
    BagError
        If ``path`` exists or cannot be created.

    Examples
    --------
    >>> with BagWriter(tmp / 'bag') as bag:                            # doctest: +SKIP
    ...     bag.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
    ...     bag.write_msg('/cmd_vel', 10**9, 'geometry_msgs/msg/Twist', {'linear': {'x': 1.0}})

    """

    def __init__(self, path: str | os.PathLike[str], chunk_size: int = 768 * 1024,
                 fsync: bool = False, custom_data: dict[str, str] | None = None) -> None:
        from mcap.writer import CompressionType, Writer
        import mcap

        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            msg = f'{self.path} exists already, not overwriting.'
            raise BagError(msg)
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            msg = f'cannot create bag directory {self.path}: {exc.strerror}.'
            raise BagError(msg) from None
        self.file_name = mcap_file_name(self.path)
        self.mcap_path = self.path / self.file_name
        self._fsync = fsync
        self._custom_data = dict(custom_data or {})
        self._stream: BinaryIO = open(self.mcap_path, 'xb')
        self._writer = Writer(self._stream, chunk_size=chunk_size,
                              compression=CompressionType.NONE)
        self._writer.start(profile='ros2',
                           library=f'{LIBRARY}; mcap python {mcap.__version__}')
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, TopicInfo] = {}
        self._sequence: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._dirty = False
        self.closed = False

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
        if type not in self._schemas:
            self._schemas[type] = self._writer.register_schema(
                name=type, encoding='ros2msg', data=definition.encode('utf-8'))
        self._channels[name] = self._writer.register_channel(
            topic=name, message_encoding='cdr', schema_id=self._schemas[type],
            metadata={'offered_qos_profiles': qos.dump_profiles(profiles),
                      'topic_type_hash': type_hash})
        self._topics[name] = TopicInfo(name=name, type=type, offered_qos_profiles=profiles,
                                       type_description_hash=type_hash)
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
        self._check_open()
        channel = self._channels.get(topic)
        if channel is None:
            msg = f'topic {topic} was not added to the bag.'
            raise BagError(msg)
        log_time_ns = int(log_time_ns)
        sequence = self._sequence[topic]
        self._sequence[topic] = sequence + 1
        self._writer.add_message(
            channel_id=channel, log_time=log_time_ns, data=bytes(raw),
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=sequence & 0xFFFFFFFF)
        self._topics[topic].message_count += 1
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if self._end_ns is None or log_time_ns > self._end_ns:
            self._end_ns = log_time_ns
        self._dirty = True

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
        self._writer.flush()
        self._stream.flush()
        if self._fsync:
            os.fsync(self._stream.fileno())
        self._dirty = False

    def metadata(self) -> dict[str, Any]:
        """Return the ``rosbag2_bagfile_information`` mapping for what was written so far."""
        start = self._start_ns or 0
        duration = (self._end_ns - start) if self._end_ns is not None else 0
        return build_metadata(self.file_name, list(self._topics.values()), start, duration,
                              self._custom_data)

    def close(self) -> None:
        """
        Write the rosbag2 metadata record, the MCAP summary and footer, then metadata.yaml.

        Closing twice is harmless.
        """
        if self.closed:
            return
        self.closed = True
        info = self.metadata()
        try:
            self._writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(info)})
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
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


__all__ = ['BagWriter', 'METADATA_FILE', 'mcap_file_name']
