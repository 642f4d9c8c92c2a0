"""
Read rosbag2 MCAP bags (a bag directory, split or not, or a bare ``.mcap`` file).

:class:`BagReader` validates the layout before anything is read: ``metadata.yaml`` present,
parseable, of a known version and of MCAP storage; the MCAP file starts and ends with the
magic, has a summary and the ``ros2`` profile, and its channels are CDR with ros2msg schemas.
Messages come out as :class:`BagMessage` tuples in log-time order, merged over the files of a
split bag (ties in file order); chunks may be compressed (zstd, lz4). :func:`decode` turns one
into a rosbags message object.
"""
from __future__ import annotations

import heapq
import os
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Iterable, Iterator, NamedTuple

from ipid_controller.bag import qos, typesupport
from ipid_controller.bag.errors import BagError
from ipid_controller.bag.metadata import BagMetadata, METADATA_FILE, parse_metadata, TopicInfo

MCAP_MAGIC = b'\x89MCAP0\r\n'


class BagMessage(NamedTuple):
    """One message of a bag, still serialized."""

    topic: str
    type: str  # noqa: A003 - rosbag2's field name
    log_time_ns: int
    data: bytes
    publish_time_ns: int


def check_mcap_file(path: Path, require_footer: bool = True) -> None:
    """
    Check that ``path`` is a readable MCAP file (magic at the start, and at the end).

    Raises
    ------
    BagError
        If the file is missing, not MCAP, or (with ``require_footer``) unfinished.

    """
    if not path.exists():
        msg = f'{path} does not exist.'
        raise BagError(msg)
    if not path.is_file():
        msg = f'{path} is not a file.'
        raise BagError(msg)
    try:
        size = path.stat().st_size
        with open(path, 'rb') as stream:
            head = stream.read(len(MCAP_MAGIC))
            if size >= 2 * len(MCAP_MAGIC):
                stream.seek(-len(MCAP_MAGIC), os.SEEK_END)
            tail = stream.read(len(MCAP_MAGIC))
    except OSError as exc:
        msg = f'{path} cannot be read: {exc.strerror}.'
        raise BagError(msg) from None
    if head[:5] != MCAP_MAGIC[:5] or head[6:] != MCAP_MAGIC[6:]:
        msg = f'{path} is not an MCAP file (bad magic).'
        raise BagError(msg)
    if head != MCAP_MAGIC:
        msg = f'{path} has unknown MCAP major version {head[5:6].decode("latin-1")!r}.'
        raise BagError(msg)
    if require_footer and (size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC):
        msg = (f'{path} is truncated or unfinished (no MCAP footer); '
               f'try: ipid_bag recover {path}')
        raise BagError(msg)


def find_mcap_files(path: Path) -> tuple[list[Path], BagMetadata | None]:
    """
    Locate the MCAP files of a bag directory (in order) or file, and parse ``metadata.yaml``.

    Raises
    ------
    BagError
        If the path is missing, not a bag, or its ``metadata.yaml`` names a missing file.

    """
    if not path.exists():
        msg = f'{path} does not exist.'
        raise BagError(msg)
    if path.is_file():
        return [path], None
    meta_path = path / METADATA_FILE
    if not meta_path.exists():
        candidates = sorted(path.glob('*.mcap'))
        if candidates:
            msg = (f'{path} has no {METADATA_FILE} (unfinished recording?); '
                   f'try: ipid_bag recover {path}')
        else:
            msg = f'{path} is not a bag: no {METADATA_FILE} and no .mcap file.'
        raise BagError(msg)
    meta = parse_metadata(meta_path)
    paths = []
    for name in meta.relative_file_paths:
        if Path(name).is_absolute() or '..' in Path(name).parts:
            msg = f'{meta_path} names a file outside the bag: {name!r}.'
            raise BagError(msg)
        file_path = path / name
        if not file_path.exists():
            msg = f'{file_path} listed in {meta_path} does not exist.'
            raise BagError(msg)
        paths.append(file_path)
    return paths, meta


class _File:
    """One open MCAP storage file of a bag, its summary checked."""

    def __init__(self, path: Path, bag: Path) -> None:
        from mcap.reader import make_reader

        check_mcap_file(path)
        self.path = path
        self.stream: BinaryIO = open(path, 'rb')
        try:
            self.reader = make_reader(self.stream, validate_crcs=True)
            self.header = self.reader.get_header()
            self.summary = self.reader.get_summary()
        except Exception as exc:  # mcap raises many types on corrupt files
            self.stream.close()
            msg = f'{path} is corrupt: {type(exc).__name__}: {exc}'.splitlines()[0]
            raise BagError(msg) from None
        if self.summary is None or self.summary.statistics is None:
            self.stream.close()
            msg = (f'{path} has no summary (unfinished recording?); '
                   f'try: ipid_bag recover {bag}')
            raise BagError(msg)
        if self.header.profile != 'ros2':
            self.stream.close()
            msg = f'{path} has MCAP profile {self.header.profile!r}, not ros2.'
            raise BagError(msg)
        self.stats = self.summary.statistics

    def messages(self, topics: list[str] | None, start_ns: int | None,
                 end_ns: int | None) -> Iterator[tuple[int, str, int, bytes, int]]:
        """Yield ``(log_time, topic, channel id, data, publish_time)`` in log-time order."""
        try:
            for _, channel, message in self.reader.iter_messages(
                    topics=topics, starting_at=start_ns, ending_before=end_ns,
                    log_time_order=True):
                yield (message.log_time, channel.topic, channel.id, message.data,
                       message.publish_time)
        except Exception as exc:  # corrupt chunk in the middle of a finished file
            msg = f'{self.path} is corrupt: {type(exc).__name__}: {exc}'.splitlines()[0]
            raise BagError(msg) from None


class BagReader:
    """
    Open a rosbag2 MCAP bag for reading (one or several storage files).

    Parameters
    ----------
    path : str or Path
        Bag directory (with ``metadata.yaml``) or one ``.mcap`` file (a split file alone).

    Raises
    ------
    BagError
        If the bag is missing, unfinished, corrupt or of a foreign layout.

    Attributes
    ----------
    topics : dict of str to TopicInfo
        Topics with type, offered QoS, type hash and message count (over every file).
    start_ns, end_ns, message_count : int
        First and last log time and total count, from the MCAP statistics.
    mcap_paths : list of Path
        The storage files, in the order of ``metadata.yaml``; ``mcap_path`` is the first.

    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.mcap_paths, self.metadata = find_mcap_files(self.path)
        self.mcap_path = self.mcap_paths[0]
        for file_path in self.mcap_paths:
            check_mcap_file(file_path)
        self.size_bytes = sum(p.stat().st_size for p in
                              (self.mcap_paths + ([self.path / METADATA_FILE]
                                                  if self.metadata else [])))
        self._files: list[_File] = []
        try:
            for file_path in self.mcap_paths:
                self._files.append(_File(file_path, self.path))
            self._summarize()
        except BaseException:
            self.close()
            raise

    def _summarize(self) -> None:
        self.library = self._files[0].header.library
        counted = [f for f in self._files if f.stats.message_count]
        self.message_count = sum(f.stats.message_count for f in self._files)
        self.start_ns = min((f.stats.message_start_time for f in counted), default=0)
        self.end_ns = max((f.stats.message_end_time for f in counted), default=0)
        self.topics: dict[str, TopicInfo] = {}
        self._types: list[dict[int, str]] = []
        yaml_topics = {t.name: t for t in (self.metadata.topics if self.metadata else [])}
        for file in self._files:
            types: dict[int, str] = {}
            self._types.append(types)
            for channel in file.summary.channels.values():
                schema = file.summary.schemas.get(channel.schema_id)
                if schema is None or schema.encoding != 'ros2msg' or \
                        channel.message_encoding != 'cdr':
                    msg = (f'{file.path}: topic {channel.topic} is not a ROS 2 CDR channel '
                           f'(schema {getattr(schema, "encoding", None)!r}, '
                           f'message {channel.message_encoding!r}).')
                    raise BagError(msg)
                types[channel.id] = schema.name
                count = file.stats.channel_message_counts.get(channel.id, 0)
                seen = self.topics.get(channel.topic)
                if seen is not None:
                    if seen.type != schema.name:
                        msg = (f'{file.path}: topic {channel.topic} is {schema.name}, but '
                               f'{seen.type} in an earlier file of the bag.')
                        raise BagError(msg)
                    seen.message_count += count
                    continue
                try:
                    typesupport.register_definition(schema.name, schema.data.decode('utf-8'))
                except (BagError, UnicodeDecodeError):
                    pass  # decoding that type will fail later, reading raw bytes still works
                known = yaml_topics.get(channel.topic)
                qos_text = channel.metadata.get('offered_qos_profiles', '')
                try:
                    profiles = qos.parse_profiles(qos_text)
                except BagError:
                    profiles = known.offered_qos_profiles if known else []
                self.topics[channel.topic] = TopicInfo(
                    name=channel.topic, type=schema.name, offered_qos_profiles=profiles,
                    type_description_hash=channel.metadata.get(
                        'topic_type_hash', known.type_description_hash if known else ''),
                    message_count=count)

    @property
    def duration_ns(self) -> int:
        """Time from the first to the last message, in nanoseconds."""
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    def check_topics(self, topics: Iterable[str]) -> list[str]:
        """
        Return ``topics`` as a list, after checking each is in the bag.

        Raises
        ------
        BagError
            Naming the first topic that is not in the bag.

        """
        wanted = list(topics)
        for name in wanted:
            if name not in self.topics:
                msg = (f'topic {name} is not in {self.path} '
                       f'(it has {", ".join(sorted(self.topics)) or "no topics"}).')
                raise BagError(msg)
        return wanted

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """
        Yield messages in log-time order, optionally filtered by topic and time range.

        Parameters
        ----------
        topics : iterable of str, optional
            Topics to read; all when None. Unknown topics raise :class:`BagError`.
        start_ns, end_ns : int, optional
            Inclusive start and exclusive end of log time.

        """
        wanted = None if topics is None else self.check_topics(topics)
        streams = []
        for index, file in enumerate(self._files):
            stats = file.stats
            if not stats.message_count or (start_ns is not None and
                                           stats.message_end_time < start_ns) or \
                    (end_ns is not None and stats.message_start_time >= end_ns):
                continue
            streams.append(self._tagged(index, file.messages(wanted, start_ns, end_ns)))
        merged = streams[0] if len(streams) == 1 else heapq.merge(*streams)
        for log_time, _, topic, channel_id, data, publish_time, index in merged:
            yield BagMessage(topic, self._types[index][channel_id], log_time, data,
                             publish_time)

    @staticmethod
    def _tagged(index: int, messages: Iterator[tuple[int, str, int, bytes, int]],
                ) -> Iterator[tuple[int, int, str, int, bytes, int, int]]:
        """Key messages by (log time, file index) so the merge never compares data."""
        for log_time, topic, channel_id, data, publish_time in messages:
            yield log_time, index, topic, channel_id, data, publish_time, index

    def decoded(self, topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, Any]]:
        """Yield ``(message, decoded)`` pairs, decoded with the rosbags typestore."""
        for message in self.messages(topics):
            yield message, decode(message)

    def close(self) -> None:
        """Close the files."""
        for file in self._files:
            file.stream.close()

    def __enter__(self) -> BagReader:
        """Return the reader itself."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close the files."""
        self.close()


def decode(message: BagMessage) -> Any:
    """Deserialize a :class:`BagMessage` into a rosbags message object."""
    return typesupport.deserialize(message.data, message.type)


def read_messages(path: str | os.PathLike[str],
                  topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Yield the messages of the bag at ``path`` (see :meth:`BagReader.messages`)."""
    with BagReader(path) as reader:
        yield from reader.messages(topics)


def read_decoded(path: str | os.PathLike[str],
                 topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, decoded message)`` for the bag at ``path``."""
    with BagReader(path) as reader:
        for message in reader.messages(topics):
            yield message.topic, message.log_time_ns, decode(message)


__all__ = ['BagMessage', 'BagReader', 'check_mcap_file', 'decode', 'find_mcap_files',
           'read_decoded', 'read_messages']
