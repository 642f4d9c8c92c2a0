"""
Read rosbag2 MCAP bags (a bag directory or a bare ``.mcap`` file).

:class:`BagReader` validates the layout before anything is read: ``metadata.yaml`` present,
parseable, of a known version and of MCAP storage; the MCAP file starts and ends with the
magic, has a summary and the ``ros2`` profile, and its channels are CDR with ros2msg schemas.
Messages come out as :class:`BagMessage` tuples in log-time order; :func:`decode` turns one
into a rosbags message object.
"""
from __future__ import annotations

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


def find_mcap_file(path: Path) -> tuple[Path, BagMetadata | None]:
    """
    Locate the MCAP file of a bag directory or file, and parse ``metadata.yaml`` if any.

    Raises
    ------
    BagError
        If the path is missing or does not look like a single-file MCAP bag.

    """
    if not path.exists():
        msg = f'{path} does not exist.'
        raise BagError(msg)
    if path.is_file():
        return path, None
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
    if len(meta.relative_file_paths) != 1:
        msg = (f'{meta_path} lists {len(meta.relative_file_paths)} files; '
               f'only single-file bags are supported.')
        raise BagError(msg)
    name = meta.relative_file_paths[0]
    file_path = path / name
    if Path(name).is_absolute() or '..' in Path(name).parts:
        msg = f'{meta_path} names a file outside the bag: {name!r}.'
        raise BagError(msg)
    if not file_path.exists():
        msg = f'{file_path} listed in {meta_path} does not exist.'
        raise BagError(msg)
    return file_path, meta


class BagReader:
    """
    Open a rosbag2 MCAP bag for reading.

    Parameters
    ----------
    path : str or Path
        Bag directory (with ``metadata.yaml``) or a ``.mcap`` file.

    Raises
    ------
    BagError
        If the bag is missing, unfinished, corrupt or of a foreign layout.

    Attributes
    ----------
    topics : dict of str to TopicInfo
        Topics with type, offered QoS, type hash and message count.
    start_ns, end_ns, message_count : int
        First and last log time and total count, from the MCAP statistics.

    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        from mcap.reader import make_reader

        self.path = Path(path)
        self.mcap_path, self.metadata = find_mcap_file(self.path)
        check_mcap_file(self.mcap_path)
        self.size_bytes = sum(p.stat().st_size for p in
                              ([self.mcap_path] + ([self.path / METADATA_FILE]
                                                   if self.metadata else [])))
        self._stream: BinaryIO = open(self.mcap_path, 'rb')
        try:
            self._reader = make_reader(self._stream, validate_crcs=True)
            header = self._reader.get_header()
            summary = self._reader.get_summary()
        except Exception as exc:  # mcap raises many types on corrupt files
            self._stream.close()
            msg = f'{self.mcap_path} is corrupt: {type(exc).__name__}: {exc}'.splitlines()[0]
            raise BagError(msg) from None
        if summary is None or summary.statistics is None:
            self._stream.close()
            msg = (f'{self.mcap_path} has no summary (unfinished recording?); '
                   f'try: ipid_bag recover {self.path}')
            raise BagError(msg)
        if header.profile != 'ros2':
            self._stream.close()
            msg = f'{self.mcap_path} has MCAP profile {header.profile!r}, not ros2.'
            raise BagError(msg)
        self.library = header.library
        self._summary = summary
        stats = summary.statistics
        self.message_count = stats.message_count
        self.start_ns = stats.message_start_time
        self.end_ns = stats.message_end_time
        self.topics: dict[str, TopicInfo] = {}
        self._types: dict[int, str] = {}
        yaml_topics = {t.name: t for t in (self.metadata.topics if self.metadata else [])}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            if schema is None or schema.encoding != 'ros2msg' or \
                    channel.message_encoding != 'cdr':
                self._stream.close()
                msg = (f'{self.mcap_path}: topic {channel.topic} is not a ROS 2 CDR channel '
                       f'(schema {getattr(schema, "encoding", None)!r}, '
                       f'message {channel.message_encoding!r}).')
                raise BagError(msg)
            try:
                typesupport.register_definition(schema.name, schema.data.decode('utf-8'))
            except (BagError, UnicodeDecodeError):
                pass  # decoding that type will fail later, reading raw bytes still works
            self._types[channel.id] = schema.name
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
                message_count=stats.channel_message_counts.get(channel.id, 0))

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
        try:
            for _, channel, message in self._reader.iter_messages(
                    topics=wanted, start_time=start_ns, end_time=end_ns,
                    log_time_order=True):
                yield BagMessage(channel.topic, self._types[channel.id], message.log_time,
                                 message.data, message.publish_time)
        except BagError:
            raise
        except Exception as exc:  # corrupt chunk in the middle of a finished file
            msg = f'{self.mcap_path} is corrupt: {type(exc).__name__}: {exc}'.splitlines()[0]
            raise BagError(msg) from None

    def decoded(self, topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, Any]]:
        """Yield ``(message, decoded)`` pairs, decoded with the rosbags typestore."""
        for message in self.messages(topics):
            yield message, decode(message)

    def close(self) -> None:
        """Close the file."""
        self._stream.close()

    def __enter__(self) -> BagReader:
        """Return the reader itself."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close the file."""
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


__all__ = ['BagMessage', 'BagReader', 'check_mcap_file', 'decode', 'find_mcap_file',
           'read_decoded', 'read_messages']
