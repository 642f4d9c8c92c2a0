"""
Salvage an unfinished MCAP bag (killed recorder: no summary, no footer, no metadata.yaml).

Records are read in file order with mcap's :class:`~mcap.stream_reader.StreamReader`, which
reads one record (a whole chunk at a time) before yielding it; the first incomplete or corrupt
record ends the scan, and every message read before it is kept. The salvaged messages are
written to a new bag; the original is never modified.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path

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

    @property
    def message_count(self) -> int:
        """Total messages kept."""
        return sum(self.counts.values())


def default_output(path: Path) -> Path:
    """Return ``<bag>_recovered`` next to the bag directory (or next to a bare .mcap file)."""
    base = path.resolve()
    name = base.stem if base.is_file() else base.name
    return base.parent / f'{name}_recovered'


def _source_file(path: Path) -> Path:
    if not path.exists():
        msg = f'{path} does not exist.'
        raise BagError(msg)
    if path.is_file():
        return path
    files = sorted(path.glob('*.mcap'))
    expected = path / f'{path.resolve().name}_0.mcap'
    if expected in files:
        return expected
    if len(files) == 1:
        return files[0]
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
        Bag directory or ``.mcap`` file.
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
    from mcap.records import Channel, DataEnd, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    source = _source_file(Path(path))
    check_mcap_file(source, require_footer=False)
    out = Path(output) if output is not None else default_output(Path(path))
    if out.exists():
        msg = f'{out} exists already, not overwriting.'
        raise BagError(msg)
    if out.resolve() == source.parent.resolve() and (source.parent / METADATA_FILE).exists():
        msg = f'{out} is the input bag, not overwriting.'
        raise BagError(msg)

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    complete = False
    problem = ''
    with open(source, 'rb') as stream:
        reader = StreamReader(stream, validate_crcs=True,
                              record_size_limit=source.stat().st_size)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas.setdefault(record.id, record)
                elif isinstance(record, Channel):
                    channels.setdefault(record.id, record)
                elif isinstance(record, Message):
                    messages.append(record)
                elif isinstance(record, (DataEnd, Footer)):
                    complete = True
                    break
        except Exception as exc:  # any read error means: the usable file ends here
            problem = _describe(exc)
    if not channels:
        msg = f'{source} holds no complete channel record, nothing to recover.'
        raise BagError(msg)

    result = RecoverResult(source=source, output=out, complete=complete, problem=problem)
    messages.sort(key=lambda m: m.log_time)
    with BagWriter(out) as writer:
        for channel in channels.values():
            schema = schemas.get(channel.schema_id)
            if schema is None:
                continue
            writer.add_topic(channel.topic, schema.name,
                             channel.metadata.get('offered_qos_profiles', ''),
                             type_hash=channel.metadata.get('topic_type_hash') or None,
                             definition=schema.data.decode('utf-8', errors='replace'))
            result.counts[channel.topic] = 0
        for message in messages:
            channel = channels.get(message.channel_id)
            if channel is None or channel.topic not in result.counts:
                continue
            writer.write(channel.topic, message.log_time, message.data, message.publish_time)
            result.counts[channel.topic] += 1
    return result


__all__ = ['default_output', 'recover', 'RecoverResult']
