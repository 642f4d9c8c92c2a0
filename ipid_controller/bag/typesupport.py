"""
Message definitions, RIHS01 type hashes and CDR (de)serialization through rosbags.

The rosbags typestore for Jazzy knows the standard message packages. A type it does not know
is registered from the concatenated definition text of an MCAP schema
(:func:`register_definition`) or from the ``.msg`` files an installed package ships
(:func:`ensure_type`).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path
import sys
from typing import Any

from ipid_controller.bag.errors import BagError


@lru_cache(maxsize=1)
def typestore() -> Any:
    """Return the process-wide rosbags typestore for ROS 2 Jazzy (extended on demand)."""
    from rosbags.typesys import get_typestore, Stores

    return get_typestore(Stores.ROS2_JAZZY)


def _split_name(typename: str) -> tuple[str, str]:
    parts = typename.split('/')
    if len(parts) == 2:
        parts.insert(1, 'msg')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        msg = f'{typename!r} is not a message type name like pkg/msg/Type.'
        raise BagError(msg)
    return parts[0], parts[2]


def _find_msg_file(package: str, name: str) -> Path | None:
    """Look for ``share/<package>/msg/<name>.msg`` on the ament prefix paths and sys.prefix."""
    import os

    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    for prefix in prefixes:
        path = Path(prefix) / 'share' / package / 'msg' / f'{name}.msg'
        if path.is_file():
            return path
    return None


def ensure_type(typename: str) -> None:
    """
    Make sure the typestore knows ``typename``, loading installed ``.msg`` files if needed.

    Raises
    ------
    BagError
        If the type and its dependencies cannot be found.

    """
    from rosbags.typesys import get_types_from_msg

    store = typestore()
    pending = [typename]
    seen: set[str] = set()
    while pending:
        name = pending.pop()
        if name in store.fielddefs or name in seen:
            continue
        seen.add(name)
        package, short = _split_name(name)
        path = _find_msg_file(package, short)
        if path is None:
            msg = f'message type {name} is unknown (no {package}/msg/{short}.msg found).'
            raise BagError(msg)
        types = get_types_from_msg(path.read_text(encoding='utf-8'), f'{package}/msg/{short}')
        missing = _missing_dependencies(types)
        if missing:
            pending.append(name)
            seen.discard(name)
            pending.extend(missing - seen)
            if missing <= seen:
                msg = f'cannot resolve dependencies {sorted(missing)} of {name}.'
                raise BagError(msg)
            continue
        store.register(types)


def _missing_dependencies(types: dict[str, Any]) -> set[str]:
    from rosbags.typesys.base import Nodetype

    store = typestore()
    missing: set[str] = set()
    for _, fields in types.values():
        for _, desc in fields:
            kind, spec = desc
            if kind == Nodetype.NAME:
                ref = spec
            elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) and spec[0][0] == Nodetype.NAME:
                ref = spec[0][1]
            else:
                continue
            if ref not in store.fielddefs and ref not in types:
                missing.add(ref)
    return missing


def register_definition(typename: str, text: str) -> None:
    """
    Register ``typename`` from a ros2msg definition (with ``MSG:`` dependency sections).

    Types the store knows already are kept as they are.

    Raises
    ------
    BagError
        If the definition does not parse.

    """
    from rosbags.typesys import get_types_from_msg

    store = typestore()
    if typename in store.fielddefs:
        return
    try:
        types = get_types_from_msg(text, typename)
    except Exception as exc:  # rosbags raises several parser error types
        msg = f'message definition of {typename} does not parse: {exc}'.splitlines()[0]
        raise BagError(msg) from None
    store.register({k: v for k, v in types.items() if k not in store.fielddefs})


def message_definition(typename: str) -> str:
    """Return the full ros2msg definition text with its dependencies (rosbag2's schema data)."""
    ensure_type(typename)
    return typestore().generate_msgdef(typename, ros_version=2)[0]


def type_hash(typename: str) -> str:
    """Return the ``RIHS01_<sha256>`` type description hash of ``typename``."""
    ensure_type(typename)
    return typestore().hash_rihs01(typename)


def deserialize(data: bytes | memoryview, typename: str) -> Any:
    """
    Decode CDR bytes into a rosbags message object.

    Raises
    ------
    BagError
        If the bytes do not decode as ``typename``.

    """
    ensure_type(typename)
    try:
        return typestore().deserialize_cdr(data, typename)
    except Exception as exc:  # rosbags raises struct/index/assertion errors on bad data
        msg = f'cannot decode a {typename} message: {type(exc).__name__}: {exc}'
        raise BagError(msg.splitlines()[0]) from None


def serialize(message: Any, typename: str) -> bytes:
    """
    Encode a rosbags message object, or a nested dict of its fields, into CDR bytes.

    Raises
    ------
    BagError
        If a field is missing or has a bad value.

    """
    ensure_type(typename)
    if isinstance(message, dict):
        message = from_dict(message, typename)
    try:
        return bytes(typestore().serialize_cdr(message, typename))
    except Exception as exc:  # rosbags raises struct/attribute errors on bad fields
        msg = f'cannot encode a {typename} message: {type(exc).__name__}: {exc}'
        raise BagError(msg.splitlines()[0]) from None


def _zero(base: str) -> Any:
    if base == 'string':
        return ''
    if base == 'bool':
        return False
    return 0.0 if base in ('float32', 'float64') else 0


def from_dict(values: dict[str, Any], typename: str) -> Any:
    """
    Build a rosbags message of ``typename`` from a nested dict; missing fields are zero.

    Raises
    ------
    BagError
        If a key is not a field of the type.

    """
    from rosbags.typesys.base import Nodetype
    import numpy as np

    ensure_type(typename)
    store = typestore()
    cls = store.types[typename]
    _, fields = store.fielddefs[typename]
    unknown = set(values) - {name for name, _ in fields}
    if unknown:
        msg = f'{typename} has no field {sorted(unknown)[0]!r}.'
        raise BagError(msg)
    kwargs: dict[str, Any] = {}
    for name, (kind, spec) in fields:
        value = values.get(name)
        if kind == Nodetype.NAME:
            if value is None or isinstance(value, dict):
                value = from_dict(value or {}, spec)
        elif kind == Nodetype.BASE:
            if value is None:
                value = _zero(spec[0])
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            (sub_kind, sub_spec), count = spec
            if sub_kind == Nodetype.BASE and sub_spec[0] not in ('string', 'bool'):
                dtype = {'float64': np.float64, 'float32': np.float32, 'double': np.float64,
                         'float': np.float32, 'int8': np.int8, 'uint8': np.uint8,
                         'byte': np.uint8, 'char': np.uint8, 'int16': np.int16,
                         'uint16': np.uint16, 'int32': np.int32, 'uint32': np.uint32,
                         'int64': np.int64, 'uint64': np.uint64}.get(sub_spec[0], np.float64)
                size = count if kind == Nodetype.ARRAY else 0
                value = np.zeros(size, dtype) if value is None else np.asarray(value, dtype)
            elif value is None:
                value = [] if kind == Nodetype.SEQUENCE else [
                    from_dict({}, sub_spec) if sub_kind == Nodetype.NAME else
                    _zero(sub_spec[0]) for _ in range(count)]
            elif sub_kind == Nodetype.NAME:
                value = [from_dict(v, sub_spec) if isinstance(v, dict) else v for v in value]
        kwargs[name] = value
    return cls(**kwargs)
