"""
Salvage an unfinished MCAP bag (killed recorder: no summary, no footer, no metadata.yaml).

A split bag is recovered file by file (``<bag>_0.mcap``, ``_1``, ... in number order): the
finished files are complete and copied whole, the one being written when the recorder died
is salvaged as below; the new bag has one file per source file that held messages
(uncompressed).

Records are read in file order with mcap's :class:`~mcap.stream_reader.StreamReader`, which
reads one record (a whole chunk at a time) before yielding it; the first incomplete or corrupt
record ends the scan, and every message read before it is kept. The salvaged messages are
written to a new bag; the original is never modified.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
from typing import Any

from ipid_controller.bag.errors import BagError
from ipid_controller.bag.metadata import METADATA_FILE
from ipid_controller.bag.reader import check_mcap_file
from ipid_controller.bag.writer import BagWriter


@dataclass
class RecoverResult:
    """What :func:`recover` kept."""

    source: Path
    output: Path
    counts: dict[str, int] = field(default_factory=dict)
    complete: bool = False
    problem: str = ''
    #: Per storage file: name, messages kept, whether it was complete, why reading stopped.
    files: list[tuple[str, int, bool, str]] = field(default_factory=list)

    @property
    def message_count(self) -> int:
        """Total messages kept."""
        return sum(self.counts.values())


def default_output(path: Path) -> Path:
    """Return ``<bag>_recovered`` next to the bag directory (or next to a bare .mcap file)."""
    base = path.resolve()
    name = base.stem if base.is_file() else base.name
    return base.parent / f'{name}_recovered'


def _source_files(path: Path) -> list[Path]:
    """Return the storage files to recover, in order (``<bag>_0.mcap``, ``_1``, ...)."""
    if not path.exists():
        msg = f'{path} does not exist.'
        raise BagError(msg)
    if path.is_file():
        return [path]
    files = sorted(path.glob('*.mcap'))
    prefix = f'{path.resolve().name}_'
    numbered = {int(f.stem[len(prefix):]): f for f in files
                if f.stem.startswith(prefix) and f.stem[len(prefix):].isdigit()}
    if numbered:
        return [numbered[k] for k in sorted(numbered)]
    if len(files) == 1:
        return files
    if not files:
        msg = f'{path} has no .mcap file to recover.'
    else:
        msg = f'{path} has {len(files)} .mcap files; give the one to recover.'
    raise BagError(msg)


def _describe(exc: Exception) -> str:
    from mcap.exceptions import EndOfFile
    from mcap.stream_reader import CRCValidationError
    import struct

    if isinstance(exc, (EndOfFile, struct.error)):
        return 'the last record is incomplete'
    if isinstance(exc, CRCValidationError):
        return 'a chunk fails its CRC check'
    return f'{type(exc).__name__}: {exc}'.splitlines()[0]


def recover(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None,
            ) -> RecoverResult:
    """
    Copy every complete message of a possibly unfinished MCAP bag into a new valid bag.

    Parameters
    ----------
    path : str or Path
        Bag directory (split or not) or one ``.mcap`` file.
    output : str or Path, optional
        New bag directory; ``<bag>_recovered`` next to the input by default. Must not exist.

    Returns
    -------
    RecoverResult
        Per-topic counts of kept messages, and why the scan stopped if the file was cut.

    Raises
    ------
    BagError
        If the input is not MCAP, holds no schema or channel, or the output exists.

    """
    sources = _source_files(Path(path))
    out = Path(output) if output is not None else default_output(Path(path))
    if out.exists():
        msg = f'{out} exists already, not overwriting.'
        raise BagError(msg)
    bag_dir = sources[0].parent
    if out.resolve() == bag_dir.resolve() and (bag_dir / METADATA_FILE).exists():
        msg = f'{out} is the input bag, not overwriting.'
        raise BagError(msg)
    scans = []
    for index, source in enumerate(sources):
        if index and index == len(sources) - 1 and source.stat().st_size < 8:
            scans.append(_Scan(source, problem='the file is empty'))  # killed as it opened
            continue
        check_mcap_file(source, require_footer=False)
        scans.append(_scan(source))
    if not any(scan.channels for scan in scans):
        msg = f'{sources[0]} holds no complete channel record, nothing to recover.'
        raise BagError(msg)

    problems = [(scan.source.name, scan.problem) for scan in scans if not scan.complete]
    result = RecoverResult(source=sources[0] if len(sources) == 1 else bag_dir, output=out,
                           complete=not problems,
                           problem='; '.join(f'{name}: {text}' if len(sources) > 1 else text
                                             for name, text in problems))
    with BagWriter(out) as writer:
        started = False
        for scan in scans:
            if not scan.messages and started:
                result.files.append((scan.source.name, 0, scan.complete, scan.problem))
                continue
            if started:
                writer.split()
            started = True
            kept = _copy(scan, writer, result.counts)
            result.files.append((scan.source.name, kept, scan.complete, scan.problem))
    return result


@dataclass
class _Scan:
    """What one storage file holds up to its first incomplete or corrupt record."""

    source: Path
    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Any] = field(default_factory=dict)
    messages: list[Any] = field(default_factory=list)
    complete: bool = False
    problem: str = ''


def _scan(source: Path) -> _Scan:
    from mcap.records import Channel, DataEnd, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    scan = _Scan(source)
    with open(source, 'rb') as stream:
        reader = StreamReader(stream, validate_crcs=True,
                              record_size_limit=max(source.stat().st_size, 4096))
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    scan.schemas.setdefault(record.id, record)
                elif isinstance(record, Channel):
                    scan.channels.setdefault(record.id, record)
                elif isinstance(record, Message):
                    scan.messages.append(record)
                elif isinstance(record, (DataEnd, Footer)):
                    scan.complete = True
                    break
        except Exception as exc:  # any read error means: the usable file ends here
            scan.problem = _describe(exc)
    scan.messages.sort(key=lambda m: m.log_time)
    return scan


def _copy(scan: _Scan, writer: BagWriter, counts: dict[str, int]) -> int:
    """Add the topics of ``scan`` and write its messages; return how many were kept."""
    topics: dict[int, str] = {}
    for channel in scan.channels.values():
        schema = scan.schemas.get(channel.schema_id)
        if schema is None:
            continue
        writer.add_topic(channel.topic, schema.name,
                         channel.metadata.get('offered_qos_profiles', ''),
                         type_hash=channel.metadata.get('topic_type_hash') or None,
                         definition=schema.data.decode('utf-8', errors='replace'))
        topics[channel.id] = channel.topic
        counts.setdefault(channel.topic, 0)
    kept = 0
    for message in scan.messages:
        topic = topics.get(message.channel_id)
        if topic is None:
            continue
        writer.write(topic, message.log_time, message.data, message.publish_time)
        counts[topic] += 1
        kept += 1
    return kept


__all__ = ['default_output', 'recover', 'RecoverResult']
