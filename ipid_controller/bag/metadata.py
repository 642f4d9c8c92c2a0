"""
rosbag2 ``metadata.yaml`` (version 9, as ``ros2 bag record -s mcap`` writes on Jazzy).

:func:`build_metadata` makes the ``rosbag2_bagfile_information`` mapping, :func:`dump_yaml`
writes it in yaml-cpp's block style, and :func:`parse_metadata` validates one that was read.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipid_controller.bag import qos
from ipid_controller.bag.errors import BagError
import yaml

METADATA_FILE = 'metadata.yaml'
METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
#: Oldest and newest rosbag2 metadata versions this reader understands.
KNOWN_VERSIONS = range(1, METADATA_VERSION + 1)


@dataclass
class TopicInfo:
    """One topic of a bag: rosbag2's ``topic_metadata`` plus its message count."""

    name: str
    type: str  # noqa: A003 - rosbag2's field name
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ''
    serialization_format: str = 'cdr'
    message_count: int = 0


class _BlockDumper(yaml.SafeDumper):
    """Indent sequences inside mappings, as yaml-cpp (and so rosbag2) does."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


_BlockDumper.add_representer(
    type(None), lambda dumper, _: dumper.represent_scalar('tag:yaml.org,2002:null', '~'))


def dump_yaml(data: Any) -> str:
    """Serialize to block-style YAML with indented sequences, keys in insertion order."""
    return yaml.dump(data, Dumper=_BlockDumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=4096)


def topic_metadata(topic: TopicInfo) -> dict[str, Any]:
    """Return rosbag2's ``topic_metadata`` mapping (version 9: QoS as a YAML sequence)."""
    return {
        'name': topic.name,
        'type': topic.type,
        'serialization_format': topic.serialization_format,
        'offered_qos_profiles': [qos.normalize_profile(p) for p in topic.offered_qos_profiles],
        'type_description_hash': topic.type_description_hash,
    }


@dataclass
class FileEntry:
    """One storage file of a bag: rosbag2's ``files`` entry (version >= 5)."""

    path: str
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


def file_entry(entry: FileEntry) -> dict[str, Any]:
    """Return rosbag2's ``files`` mapping of one storage file."""
    return {
        'path': entry.path,
        'starting_time': {'nanoseconds_since_epoch': int(entry.starting_time_ns)},
        'duration': {'nanoseconds': int(entry.duration_ns)},
        'message_count': int(entry.message_count),
    }


def build_metadata(files: str | list[FileEntry], topics: list[TopicInfo],
                   starting_time_ns: int, duration_ns: int,
                   custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """
    Build the ``rosbag2_bagfile_information`` mapping of an MCAP bag.

    ``files`` lists the storage files in order (a single name stands for a one-file bag
    holding every message). MCAP chunk compression is a storage option: rosbag2 leaves
    ``compression_format`` and ``compression_mode`` (its own compressor's) empty for it.
    """
    count = sum(t.message_count for t in topics)
    if isinstance(files, str):
        files = [FileEntry(files, starting_time_ns, duration_ns, count)]
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': int(duration_ns)},
        'starting_time': {'nanoseconds_since_epoch': int(starting_time_ns)},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': topic_metadata(t), 'message_count': t.message_count}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': [file_entry(f) for f in files],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ROS_DISTRO,
    }


def write_metadata_file(directory: Path, info: dict[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, then rename) and return its path."""
    path = directory / METADATA_FILE
    tmp = directory / (METADATA_FILE + '.tmp')
    tmp.write_text(dump_yaml({'rosbag2_bagfile_information': info}), encoding='utf-8')
    tmp.replace(path)
    return path


@dataclass
class BagMetadata:
    """The parts of a ``metadata.yaml`` the reader uses."""

    version: int
    storage_identifier: str
    relative_file_paths: list[str]
    starting_time_ns: int
    duration_ns: int
    message_count: int
    topics: list[TopicInfo]
    ros_distro: str = ''
    #: rosbag2's per-file entries (empty before metadata version 5).
    files: list[FileEntry] = field(default_factory=list)


def _get(mapping: Any, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(mapping, dict) or key not in mapping:
        msg = f'{where} has no {key!r} key.'
        raise BagError(msg)
    value = mapping[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is int:
        msg = f'{where}: {key!r} has a bad value {value!r}.'
        raise BagError(msg)
    return value


def parse_metadata(path: Path) -> BagMetadata:
    """
    Read and validate a rosbag2 ``metadata.yaml``.

    Raises
    ------
    BagError
        If the file is missing, not YAML, not a rosbag2 metadata file, of an unknown version,
        or of another storage than MCAP.

    """
    where = str(path)
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        msg = f'{where} does not exist.'
        raise BagError(msg) from None
    except (OSError, UnicodeDecodeError) as exc:
        msg = f'{where} cannot be read: {exc}'
        raise BagError(msg) from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        msg = f'{where} is not valid YAML.'
        raise BagError(msg) from None
    if not isinstance(doc, dict) or 'rosbag2_bagfile_information' not in doc:
        msg = f'{where} is not a rosbag2 metadata file (no rosbag2_bagfile_information).'
        raise BagError(msg)
    info = doc['rosbag2_bagfile_information']
    version = _get(info, 'version', int, where)
    if version not in KNOWN_VERSIONS:
        msg = f'{where} has unknown rosbag2 metadata version {version}.'
        raise BagError(msg)
    storage = _get(info, 'storage_identifier', str, where)
    if storage != 'mcap':
        msg = f'{where}: storage {storage!r} is not supported, only mcap.'
        raise BagError(msg)
    files = _get(info, 'relative_file_paths', list, where)
    if not files or not all(isinstance(f, str) for f in files):
        msg = f'{where}: relative_file_paths is empty or not a list of names.'
        raise BagError(msg)
    starting = _get(_get(info, 'starting_time', dict, where), 'nanoseconds_since_epoch', int,
                    where)
    duration = _get(_get(info, 'duration', dict, where), 'nanoseconds', int, where)
    count = _get(info, 'message_count', int, where)
    topics = []
    for item in _get(info, 'topics_with_message_count', list, where) or []:
        meta = _get(item, 'topic_metadata', dict, where)
        try:
            profiles = qos.parse_profiles(meta.get('offered_qos_profiles', []))
        except BagError as exc:
            msg = f'{where}: topic {meta.get("name")!r}: {exc}'
            raise BagError(msg) from None
        topics.append(TopicInfo(
            name=_get(meta, 'name', str, where), type=_get(meta, 'type', str, where),
            serialization_format=str(meta.get('serialization_format', 'cdr')),
            offered_qos_profiles=profiles,
            type_description_hash=str(meta.get('type_description_hash', '') or ''),
            message_count=_get(item, 'message_count', int, where)))
    entries = []
    for item in info.get('files') or []:
        entries.append(FileEntry(
            path=_get(item, 'path', str, where),
            starting_time_ns=_get(_get(item, 'starting_time', dict, where),
                                  'nanoseconds_since_epoch', int, where),
            duration_ns=_get(_get(item, 'duration', dict, where), 'nanoseconds', int, where),
            message_count=_get(item, 'message_count', int, where)))
    return BagMetadata(version=version, storage_identifier=storage, relative_file_paths=files,
                       starting_time_ns=starting, duration_ns=duration, message_count=count,
                       topics=topics, ros_distro=str(info.get('ros_distro', '') or ''),
                       files=entries)
