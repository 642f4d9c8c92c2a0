"""
Re-run the controller core on the measurements of a recorded bag (``ipid_bag rerun``).

The controller node publishes, every tick, ``/ipid/u`` stamped with the step time and, when a
measurement was passed to the step, ``/ipid/measurement`` (``header.stamp`` = the measurement
stamp, ``point.z`` = the step time as the core saw it). From these two topics the exact
sequence of ``Controller.step(t_now, measurement_or_None)`` calls is rebuilt, with the node's
time conversion ``t = (sec - time_origin) + nanosec * 1e-9``. Ticks whose ``/ipid/u`` the
recorder lost are recovered from the other stamped outputs of the same tick
(``/ipid/measurement``, and ``/reference``, ``/ipid/estimate``, ``/ipid/f_hat`` stamped with the
step time plus the command delay).

An offline re-run cannot change what the robot did: the measurements are the recorded ones,
so with other parameters the result is what the controller would have commanded on them.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence

from ipid_controller.bag.errors import BagError
from ipid_controller.bag.reader import BagReader, decode
from ipid_controller.core import scenario as pipeline
from ipid_controller.core.controller import (Controller, ControllerConfig, Measurement,
                                             StepOutput)
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.timebase import core_time_ns, NS, ns_from_core_time, stamp_ns
import numpy as np

U_TOPIC = '/ipid/u'
MEAS_TOPIC = '/ipid/measurement'
#: Outputs stamped with ``t_apply`` = the step time plus ``delay.command_s``.
APPLY_TOPICS = ('/reference', '/ipid/estimate', '/ipid/f_hat')
#: Recorded inputs copied as they are into a re-run bag.
INPUT_TOPICS = ('/pose', '/odom', '/ipid/measurement', '/ground_truth', '/clock')
#: Outputs the re-run computes and writes (the node's layout).
OUTPUT_TOPICS = {
    '/cmd_vel': 'geometry_msgs/msg/Twist',
    '/ipid/u': 'geometry_msgs/msg/Vector3Stamped',
    '/reference': 'geometry_msgs/msg/PointStamped',
    '/ipid/estimate': 'nav_msgs/msg/Odometry',
    '/ipid/f_hat': 'geometry_msgs/msg/Vector3Stamped',
    '/ipid/alpha_index': 'std_msgs/msg/Int32',
}
#: ``custom_data`` keys of a re-run bag's metadata.yaml.
PARAMS_KEY = 'ipid_rerun.params'
SOURCE_KEY = 'ipid_rerun.source'
TOLERANCE = 1e-9


def core_time(ns: int, time_origin: int) -> float:
    """Seconds of a stamp as the node passes them to the core (``timebase.core_time_ns``)."""
    return core_time_ns(ns, time_origin)


@dataclass(frozen=True)
class Tick:
    """
    One controller step of the recording.

    Attributes
    ----------
    stamp_ns : int
        Step time ``t_now`` (ROS time, ns).
    log_time_ns : int
        When the recorder received the tick's ``/ipid/u`` (or the first other output of it).
    t : float
        Step time as the core saw it (s).
    measurement : Measurement or None
        What was passed to ``step`` in this tick.
    recorded_u : tuple of float or None
        Recorded ``(xi, omega, v)`` of ``/ipid/u``, None if the recorder lost it.
    measurement_stamp_ns : int or None
        The measurement's stamp (ROS time, ns) as the node received it.

    """

    stamp_ns: int
    log_time_ns: int
    t: float
    measurement: Optional[Measurement]
    recorded_u: Optional[tuple[float, float, float]]
    measurement_stamp_ns: Optional[int] = None


@dataclass(frozen=True)
class RecordedSteps:
    """
    The ``step`` calls of a recording, in time order.

    Attributes
    ----------
    ticks : list of Tick
    time_origin : int
        The node's integer time origin (s).
    delay_ns : int or None
        Recorded ``t_apply - t_now`` (ns), None without ``/reference`` messages.
    inferred : int
        Ticks recovered from other topics because their ``/ipid/u`` was not recorded.

    """

    ticks: list[Tick]
    time_origin: int
    delay_ns: Optional[int]
    inferred: int

    @property
    def n_measurements(self) -> int:
        """Ticks that were passed a measurement."""
        return sum(1 for k in self.ticks if k.measurement is not None)


def _stamped(reader: BagReader, topic: str) -> list[tuple[int, int, Any]]:
    """``(log_time_ns, stamp_ns, decoded)`` of a stamped topic, empty if absent."""
    if topic not in reader.topics:
        return []
    out = []
    for message in reader.messages([topic]):
        msg = decode(message)
        out.append((message.log_time_ns, stamp_ns(msg.header.stamp), msg))
    return out


def _mode(values: Iterable[int]) -> Optional[int]:
    counts = Counter(values)
    return counts.most_common(1)[0][0] if counts else None


def apply_delay_ns(u_log: np.ndarray, u_stamp: np.ndarray,
                   applied: Sequence[tuple[int, int, Any]]) -> Optional[int]:
    """Estimate ``t_apply - t_now`` (ns): the most common offset to the nearest-received u."""
    if not len(applied) or not len(u_log):
        return None
    logs = np.array([a[0] for a in applied], dtype=np.int64)
    j = np.clip(np.searchsorted(u_log, logs), 1, max(len(u_log) - 1, 1))
    j = np.minimum(j, len(u_log) - 1)
    prev = np.maximum(j - 1, 0)
    j = np.where(np.abs(u_log[prev] - logs) <= np.abs(u_log[j] - logs), prev, j)
    return _mode(int(a[1]) - int(u_stamp[k]) for a, k in zip(applied, j))


def recorded_steps(reader: BagReader, require_measurements: bool = True) -> RecordedSteps:
    """
    Rebuild the ``step`` calls of the run recorded in ``reader``.

    Parameters
    ----------
    reader : BagReader
        An open bag with ``/ipid/u`` (and ``/ipid/measurement``).
    require_measurements : bool
        Raise if ``/ipid/measurement`` is missing (a re-run needs it; a report does not).

    Raises
    ------
    BagError
        If a needed topic is missing or empty, or the step times go back (a restarted clock).

    """
    needed = [U_TOPIC] + ([MEAS_TOPIC] if require_measurements else [])
    missing = [t for t in needed if t not in reader.topics]
    if missing:
        msg = (f'{reader.path} has no {" and no ".join(missing)} (topics of the ipid_controller '
               f'node); it has {", ".join(sorted(reader.topics)) or "no topics"}.')
        raise BagError(msg)
    u = _stamped(reader, U_TOPIC)
    if not u:
        msg = f'{reader.path}: {U_TOPIC} has no messages.'
        raise BagError(msg)
    u_log = np.array([r[0] for r in u], dtype=np.int64)
    u_stamp = np.array([r[1] for r in u], dtype=np.int64)
    back = np.flatnonzero(np.diff(u_stamp) < 0)
    if len(back):
        msg = (f'{reader.path}: the step time of {U_TOPIC} goes back at message {back[0] + 1} '
               '(restarted or sim clock): only one continuous run can be re-run.')
        raise BagError(msg)
    ticks: dict[int, list[Any]] = {}
    for log_ns, ns, msg in u:
        v = msg.vector
        ticks.setdefault(ns, [log_ns, (float(v.x), float(v.y), float(v.z)), None])
    applied = [r for topic in APPLY_TOPICS for r in _stamped(reader, topic)]
    delay = apply_delay_ns(u_log, u_stamp, sorted(applied, key=lambda r: r[0]))
    n_u = len(ticks)
    if delay is not None:
        for log_ns, ns, _msg in applied:
            entry = ticks.setdefault(ns - delay, [log_ns, None, None])
            entry[0] = min(entry[0], log_ns)
    meas = _stamped(reader, MEAS_TOPIC)
    by_log = sorted((e[0], ns) for ns, e in ticks.items())
    logs = np.array([r[0] for r in by_log], dtype=np.int64)
    origins = []
    for log_ns, _ns, msg in meas:
        z = float(msg.point.z)
        if not math.isfinite(z):
            continue
        whole = math.floor(z)
        frac = int(round((z - whole) * NS)) % NS
        j = int(np.searchsorted(logs, log_ns))
        near = sorted(range(max(j - 4, 0), min(j + 4, len(by_log))),
                      key=lambda k: abs(int(logs[k]) - log_ns))
        for k in near:  # the same tick's /ipid/u is received close by
            if by_log[k][1] % NS == frac:
                origins.append(by_log[k][1] // NS - whole)
                break
    origin = _mode(origins)
    if origin is None:
        origin = int(u_stamp[0] // NS)
    for log_ns, _ns, msg in meas:
        z = float(msg.point.z)
        if not math.isfinite(z):
            continue
        ns = ns_from_core_time(z, origin)
        if ns is None:
            msg_ = (f'{reader.path}: {MEAS_TOPIC} step time {z!r} does not come from a '
                    f'whole-second time origin {origin}.')
            raise BagError(msg_)
        entry = ticks.setdefault(ns, [log_ns, None, None])
        m_ns = stamp_ns(msg.header.stamp)
        entry[2] = (Measurement(core_time(m_ns, origin), float(msg.point.x),
                                float(msg.point.y)), m_ns)
    out = [Tick(ns, e[0], core_time(ns, origin), e[2][0] if e[2] else None, e[1],
                e[2][1] if e[2] else None) for ns, e in sorted(ticks.items())]
    return RecordedSteps(ticks=out, time_origin=origin, delay_ns=delay,
                         inferred=len(out) - n_u)


def rerun_steps(steps: RecordedSteps, config: ControllerConfig) -> list[StepOutput]:
    """Step a fresh ``Controller(config)`` through the recorded ticks."""
    controller = Controller(config)
    return [controller.step(tick.t, tick.measurement) for tick in steps.ticks]


@dataclass(frozen=True)
class Difference:
    """Largest absolute difference of the re-run to the recorded ``/ipid/u``."""

    xi: float
    omega: float
    v: float
    compared: int
    worst_t: float

    @property
    def max(self) -> float:  # noqa: A003 - the natural name
        """Largest of the three."""
        return max(self.xi, self.omega, self.v)


def compare(steps: RecordedSteps, outputs: Sequence[StepOutput]) -> Difference:
    """Compare the re-run commands with the recorded ones, tick by tick."""
    return compare_commands(steps.ticks, [(o.xi, o.omega, o.v) for o in outputs])


def compare_commands(ticks: Sequence[Tick],
                     commands: Sequence[Optional[tuple[float, float, float]]]) -> Difference:
    """Compare ``(xi, omega, v)`` per tick (None: no command to compare) with the recorded."""
    rows = [(k.recorded_u, c, k.t) for k, c in zip(ticks, commands)
            if k.recorded_u is not None and c is not None]
    if not rows:
        return Difference(0.0, 0.0, 0.0, 0, math.nan)
    rec = np.array([r[0] for r in rows])
    new = np.array([r[1] for r in rows])
    diff = np.abs(new - rec)
    diff[np.isnan(diff)] = math.inf
    worst = int(np.argmax(diff.max(axis=1)))
    return Difference(float(diff[:, 0].max()), float(diff[:, 1].max()),
                      float(diff[:, 2].max()), len(rows), rows[worst][2])


# ---------------------------------------------------------------------- parameters
def custom_data(bag: Path) -> dict[str, str]:
    """Get the ``custom_data`` mapping of a bag directory's ``metadata.yaml`` (empty if none)."""
    import yaml

    meta = bag / 'metadata.yaml'
    if not meta.is_file():
        return {}
    try:
        doc = yaml.safe_load(meta.read_text(encoding='utf-8'))
        data = doc['rosbag2_bagfile_information'].get('custom_data') or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return {}
    return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}


def params_from_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """
    Read the controller's flat parameters from a scenario or ``ipid_controller`` file.

    The node's view, from the scenario pipeline (``core.scenario.controller_setup``): the
    ``controller.preset`` values as defaults, the file on top, the node-only keys checked and
    removed.

    Raises
    ------
    BagError
        If the file is missing, bad, or has no ``ipid_controller`` section.

    """
    try:
        scenario = pipeline.load_scenario(path)
        if not scenario.controller:
            msg = f'{path} has no ipid_controller: ros__parameters: section.'
            raise BagError(msg)
        return scenario.controller_setup().flat
    except ConfigError as exc:
        raise BagError(str(exc)) from None


def _has_controller_section(path: Path) -> bool:
    import yaml

    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    return isinstance(doc, dict) and any(k in doc for k in ('ipid_controller',
                                                            '/ipid_controller'))


def find_recorded_params(bag: str | os.PathLike[str]) -> tuple[dict[str, Any], str]:
    """
    Find the parameters a bag was recorded (or re-run) with, and where they came from.

    A re-run bag carries them in its metadata ``custom_data``; a bag of ``ipid_run`` sits in
    its run folder next to the copy of the scenario file (``DIR/bag`` and ``DIR/*.yaml``).

    Raises
    ------
    BagError
        If none or several candidate files are found.

    """
    bag = Path(bag)
    data = custom_data(bag) if bag.is_dir() else {}
    if PARAMS_KEY in data:
        try:
            flat = json.loads(data[PARAMS_KEY])
        except ValueError:
            msg = f'{bag}/metadata.yaml: custom_data {PARAMS_KEY} is not JSON.'
            raise BagError(msg) from None
        return dict(flat), f'{bag}/metadata.yaml ({PARAMS_KEY})'
    folder = bag.resolve().parent
    preferred = folder / 'scenario.yaml'
    candidates = [preferred] if preferred.is_file() else sorted(
        p for p in list(folder.glob('*.yaml')) + list(folder.glob('*.yml'))
        if p.name != 'metadata.yaml' and _has_controller_section(p))
    if len(candidates) != 1:
        found = (f'found {", ".join(p.name for p in candidates)}' if candidates
                 else 'found none')
        msg = (f'cannot tell the parameters of {bag}: expected one scenario file with an '
               f'ipid_controller section in {folder} ({found}); give --params-file.')
        raise BagError(msg)
    return params_from_file(candidates[0]), str(candidates[0])


def parse_override(text: str) -> tuple[str, Any]:
    """
    ``NAME=VALUE`` (also ``NAME:=VALUE``), VALUE parsed as a parameter file's values.

    Raises
    ------
    BagError
        If there is no ``=`` or the value is not YAML.

    """
    try:
        return pipeline.parse_override(text)
    except ConfigError as exc:
        raise BagError(str(exc)) from None


def build_config(flat: Mapping[str, Any], preset: Optional[str] = None,
                 overrides: Sequence[str] = ()) -> tuple[ControllerConfig, dict[str, Any]]:
    """
    Run recorded parameters, a preset and ``-p`` overrides through the scenario pipeline.

    The one rule (``core.scenario``): the preset gives defaults, the keys of ``flat``
    override them, the overrides override both.

    Returns
    -------
    tuple
        The config and the flat parameters it was built from.

    Raises
    ------
    BagError
        With the one-line reason of a bad value or name.

    """
    try:
        setup = pipeline.controller_setup(flat, preset, [str(t) for t in overrides])
    except ConfigError as exc:
        raise BagError(str(exc)) from None
    return setup.config, setup.flat


# ---------------------------------------------------------------------- writing
def _header(ns: int, frame_id: str = '') -> dict[str, Any]:
    return {'stamp': {'sec': ns // NS, 'nanosec': ns % NS}, 'frame_id': frame_id}


def output_messages(tick: Tick, out: StepOutput, delay_ns: int) -> list[tuple[str, dict]]:
    """Return the messages the node publishes for one step, as ``(topic, fields)``."""
    msgs: list[tuple[str, dict]] = [
        ('/cmd_vel', {'linear': {'x': out.v}, 'angular': {'z': out.omega}}),
        ('/ipid/u', {'header': _header(tick.stamp_ns),
                     'vector': {'x': out.xi, 'y': out.omega, 'z': out.v}}),
    ]
    if out.status != 'ok':
        return msgs
    ns = tick.stamp_ns + delay_ns
    theta = out.theta_hat
    msgs += [
        ('/reference', {'header': _header(ns, 'odom'),
                        'point': {'x': float(out.ref_p[0]), 'y': float(out.ref_p[1])}}),
        ('/ipid/estimate', {
            'header': _header(ns, 'odom'), 'child_frame_id': 'base_link',
            'pose': {'pose': {'position': {'x': float(out.est_p[0]),
                                           'y': float(out.est_p[1])},
                              'orientation': {'z': math.sin(0.5 * theta),
                                              'w': math.cos(0.5 * theta)}}},
            'twist': {'twist': {'linear': {'x': out.v}, 'angular': {'z': out.omega}}}}),
        ('/ipid/f_hat', {'header': _header(ns),
                         'vector': {'x': float(out.f_hat[0]), 'y': float(out.f_hat[1])}}),
        ('/ipid/alpha_index', {'data': int(out.alpha_index)}),
    ]
    return msgs


def write_rerun_bag(reader: BagReader, steps: RecordedSteps, outputs: Sequence[StepOutput],
                    config: ControllerConfig, flat: Mapping[str, Any],
                    out_path: str | os.PathLike[str]) -> dict[str, int]:
    """
    Write the recorded inputs plus the re-run's outputs into the new bag ``out_path``.

    Returns
    -------
    dict of str to int
        Messages per topic written.

    Raises
    ------
    BagError
        If ``out_path`` exists.

    """
    from ipid_controller.bag import qos
    from ipid_controller.bag.typesupport import serialize
    from ipid_controller.bag.writer import BagWriter

    delay_ns = int(round(config['delay.command_s'] * 1e9))
    entries: list[tuple[int, int, str, bytes, int]] = []
    order = 0
    copied = [t for t in INPUT_TOPICS if t in reader.topics]
    for message in reader.messages(copied):
        entries.append((message.log_time_ns, order, message.topic, message.data,
                        message.publish_time_ns))
        order += 1
    for tick, out in zip(steps.ticks, outputs):
        for topic, fields in output_messages(tick, out, delay_ns):
            data = serialize(fields, OUTPUT_TOPICS[topic])
            entries.append((tick.log_time_ns, order, topic, data, tick.log_time_ns))
            order += 1
    entries.sort()
    custom = {PARAMS_KEY: json.dumps(dict(flat), sort_keys=True, default=str),
              SOURCE_KEY: str(reader.path)}
    with BagWriter(out_path, custom_data=custom) as writer:
        for name in copied:
            info = reader.topics[name]
            writer.add_topic(name, info.type, info.offered_qos_profiles or None,
                             info.type_description_hash or None)
        for name, typename in OUTPUT_TOPICS.items():
            known = reader.topics.get(name)
            profiles = (known.offered_qos_profiles if known and known.type == typename
                        else None) or [qos.make_profile()]
            writer.add_topic(name, typename, profiles)
        for log_ns, _order, topic, data, publish_ns in entries:
            writer.write(topic, log_ns, data, publish_ns)
        counts = {name: info.message_count for name, info in writer.topics.items()}
    return counts


__all__ = ['build_config', 'compare', 'compare_commands', 'custom_data', 'Difference',
           'find_recorded_params', 'output_messages', 'params_from_file', 'parse_override',
           'recorded_steps', 'RecordedSteps', 'rerun_steps', 'Tick', 'TOLERANCE',
           'write_rerun_bag']
