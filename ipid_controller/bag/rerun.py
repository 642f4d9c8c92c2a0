"""
Re-run the controller core on the measurements of a recorded bag (``ipid_bag rerun``).

The recorded ``step`` calls come from ``bag.steps`` (re-exported here for the other bag
modules); the parameters from the bag's metadata or its run folder's scenario file, through
the scenario pipeline (``core.scenario``: preset defaults, the file over them, ``-p`` over
both); the new bag holds the recorded inputs and the re-run's outputs in the node's layout.

An offline re-run cannot change what the robot did: the measurements are the recorded ones,
so with other parameters the result is what the controller would have commanded on them.
"""
from __future__ import annotations

from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

from ipid_controller import topics as node_topics
from ipid_controller.bag.errors import BagError
from ipid_controller.bag.reader import BagReader
from ipid_controller.bag.steps import (apply_delay_ns, APPLY_TOPICS, core_time, MEAS_TOPIC,
                                       recorded_steps, RecordedSteps, stamp_ns, Tick, U_TOPIC)
from ipid_controller.core import scenario as pipeline
from ipid_controller.core.controller import Controller, ControllerConfig, StepOutput
from ipid_controller.core.errors import ConfigError
from ipid_controller.topics import absolute
import numpy as np

#: Recorded inputs copied as they are into a re-run bag.
INPUT_TOPICS = tuple(absolute(t) for t in (node_topics.POSE, node_topics.ODOM,
                                           node_topics.MEASUREMENT, node_topics.GROUND_TRUTH,
                                           node_topics.CLOCK))
#: Outputs the re-run computes and writes (the node's layout; ``/cmd_vel``: Twist, or
#: TwistStamped when the recording has it so).
OUTPUT_TOPICS = {absolute(t): node_topics.TYPES[t]
                 for t in (node_topics.CMD_VEL, node_topics.U, node_topics.REFERENCE,
                           node_topics.ESTIMATE, node_topics.F_HAT, node_topics.ALPHA_INDEX)}
#: ``custom_data`` keys of a re-run bag's metadata.yaml.
PARAMS_KEY = 'ipid_rerun.params'
SOURCE_KEY = 'ipid_rerun.source'
TOLERANCE = 1e-9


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
def output_messages(tick: Tick, out: StepOutput, delay_ns: int,
                    cmd_type: str = node_topics.TWIST, cmd_frame: str = node_topics.BODY_FRAME
                    ) -> list[tuple[str, str, dict]]:
    """
    Return what the node publishes for one step, as ``(topic, type, fields)``.

    ``ipid_controller.topics.step_messages``, the node's layout.
    """
    return node_topics.step_messages(tick.stamp_ns, out, delay_ns, cmd_type, cmd_frame)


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

    delay_ns = node_topics.command_delay_ns(config['delay.command_s'])
    entries: list[tuple[int, int, str, bytes, int]] = []
    order = 0
    copied = [t for t in INPUT_TOPICS if t in reader.topics]
    for message in reader.messages(copied):
        entries.append((message.log_time_ns, order, message.topic, message.data,
                        message.publish_time_ns))
        order += 1
    output_types = dict(OUTPUT_TOPICS)
    cmd_topic = absolute(node_topics.CMD_VEL)
    recorded_cmd = reader.topics.get(cmd_topic)
    if recorded_cmd is not None and recorded_cmd.type in node_topics.CMD_VEL_TYPES:
        output_types[cmd_topic] = recorded_cmd.type  # as recorded: Twist or TwistStamped
    cmd_type = output_types[cmd_topic]
    cmd_frame = str(flat.get('cmd_vel.frame_id', node_topics.BODY_FRAME))
    for tick, out in zip(steps.ticks, outputs):
        for topic, typename, fields in output_messages(tick, out, delay_ns, cmd_type,
                                                       cmd_frame):
            data = serialize(fields, typename)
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
        for name, typename in output_types.items():
            known = reader.topics.get(name)
            profiles = (known.offered_qos_profiles if known and known.type == typename
                        else None) or [qos.make_profile()]
            writer.add_topic(name, typename, profiles)
        for log_ns, _order, topic, data, publish_ns in entries:
            writer.write(topic, log_ns, data, publish_ns)
        counts = {name: info.message_count for name, info in writer.topics.items()}
    return counts


__all__ = ['apply_delay_ns', 'APPLY_TOPICS', 'build_config', 'core_time', 'MEAS_TOPIC',
           'stamp_ns', 'U_TOPIC', 'compare', 'compare_commands', 'custom_data', 'Difference',
           'find_recorded_params', 'output_messages', 'params_from_file', 'parse_override',
           'recorded_steps', 'RecordedSteps', 'rerun_steps', 'Tick', 'TOLERANCE',
           'write_rerun_bag']
