"""
Scenario files and the one pipeline from a file (and the command line) to each consumer.

A scenario file is a standard ROS 2 parameter file with one section per node:
``sim_unicycle: ros__parameters: ...`` and ``ipid_controller: ros__parameters: ...`` feed the
nodes (``--ros-args --params-file``) and the offline tools alike; an optional
``ipid_offline: ros__parameters:`` section holds what only the offline loop reads
(``OFFLINE_PARAMS``: ``duration_s``, ``steady_from_s``, ``seed`` and the ``loop.*`` model of a
live loop).

Every consumer (the two nodes, ``ipid_offline``, ``ipid_run``, ``ipid_bag rerun``) reads a file
through ``load_scenario`` and a controller section through ``controller_setup``, so they accept
and refuse the same files:

- values: YAML as rcl reads a parameter file, so the YAML 1.2 float spellings (``1e3``,
  ``1.0e2``, ``-1E-3``) are floats as are the 1.1 ones (``1.``, ``.5``, ``1.0e+2``); an integer
  given for a float is that float (``k1: 50``), an integral float given for an integer that
  integer; ``-p NAME=VALUE`` values are parsed the same way (``parse_override``);
- presets, one rule (the node's): the preset named by ``--controller`` (command line), else by
  the section's ``controller.preset``, gives defaults; the section's keys override them, and
  ``-p`` overrides override both;
- the controller node's own keys (``params.CONTROLLER_NODE_PARAMS``: ``measurement.*``,
  ``controller.preset``) are checked against their specs (``-p measurement.bogus=1`` is an
  error offline as on the node) and given to the consumer apart; rclpy's
  (``params.ROS_BUILTIN_PREFIXES``: ``use_sim_time``, ...) are passed over; any other unknown
  name, in any section, is an error naming it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import re
from typing import Any, Iterable, Mapping, Optional

import yaml

from .controller import ControllerConfig, PRESETS
from .errors import ConfigError
from .params import (check_known, CONTROLLER_NODE_PARAMS, CONTROLLER_PARAMS, flatten,
                     is_ros_builtin, OFFLINE_PARAMS, REFERENCE_PARAMS, ROS_BUILTIN_PREFIXES,
                     SIM_PARAMS, validate)

NODE_SECTIONS = ('sim_unicycle', 'ipid_controller', 'ipid_offline')
OFFLINE_KEYS = tuple(s.name for s in OFFLINE_PARAMS if not s.name.startswith('loop.'))
NODE_NAMES = frozenset(s.name for s in CONTROLLER_NODE_PARAMS)


class ParamLoader(yaml.SafeLoader):
    """PyYAML's safe loader, with the YAML 1.2 float spellings that rcl also reads."""


# YAML 1.1 (PyYAML) needs a dot and a signed exponent: 1e3, 1.0e2 and -1E-3 would be strings,
# while rcl's parameter parser (strtod) reads them as doubles. Integers stay integers.
ParamLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)?
                    |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+)$""", re.X),
    list('-+0123456789.'))


def load_yaml(text: str) -> Any:
    """Parse YAML text as a parameter file's values are parsed (``ParamLoader``)."""
    return yaml.load(text, Loader=ParamLoader)  # noqa: S506 (a SafeLoader subclass)


def parse_override(text: str) -> tuple[str, Any]:
    """
    Split ``NAME=VALUE`` (also ``NAME:=VALUE``, as ``--ros-args -p``); parse VALUE as YAML.

    Raises
    ------
    ConfigError
        If there is no ``=``, no name, or the value is not YAML.

    """
    name, sep, value = text.partition('=')
    name = name.rstrip(':').strip()
    if not sep or not name:
        raise ConfigError(f'-p {text!r}: expected NAME=VALUE, e.g. -p gains.k1=50.0')
    try:
        return name, load_yaml(value)
    except yaml.YAMLError:
        raise ConfigError(f'-p {text!r}: the value is not valid YAML') from None


def parse_overrides(texts: Iterable[str]) -> dict[str, Any]:
    """Return ``{name: value}`` of ``-p`` texts, later ones winning (``parse_override``)."""
    return dict(parse_override(t) for t in texts)


@dataclass(frozen=True)
class ControllerSetup:
    """
    A controller section after the pipeline: what a consumer of it needs, all validated.

    Attributes
    ----------
    preset : str
        The preset applied ('' none).
    flat : dict
        The core parameters it was built from (preset defaults, the section's keys over
        them, the overrides over both), converted (integers given for floats are floats).
    node : dict
        The node's own parameters (``CONTROLLER_NODE_PARAMS``) with their defaults.
    config : ControllerConfig
        The controller's configuration.

    """

    preset: str
    flat: dict[str, Any]
    node: dict[str, Any]
    config: ControllerConfig

    def stamps_on_arrival(self, use_sim_time: bool = False) -> bool:
        """
        Tell whether the node stamps a measurement with its arrival time (else: sample time).

        An Odometry carries its sample time; a Pose2D is stamped with the DDS source time (the
        simulator's publish time, i.e. the sample time) with ``measurement.pose_stamp:
        source`` on the system clock, with the receive time under sim time or ``receive``.
        """
        if self.node['measurement.type'] == 'odom':
            return False
        return self.node['measurement.pose_stamp'] == 'receive' or use_sim_time


def controller_setup(section: Mapping[str, Any], preset: Optional[str] = None,
                     overrides: Mapping[str, Any] | Iterable[str] = ()) -> ControllerSetup:
    """
    Run an ``ipid_controller`` section through the pipeline (see the module docstring).

    Parameters
    ----------
    section : mapping
        Flat ``{dotted.name: value}`` of the section (node keys and rclpy's allowed).
    preset : str, optional
        A preset named on the command line; replaces the section's ``controller.preset``.
    overrides : mapping or iterable of str
        ``-p`` overrides, as ``{name: value}`` or as ``NAME=VALUE`` texts.

    Raises
    ------
    ConfigError
        One line naming the bad name or value.

    """
    if not isinstance(overrides, Mapping):
        overrides = parse_overrides(overrides)
    merged = {**section, **overrides}
    node = validate({k: v for k, v in merged.items() if k in NODE_NAMES},
                    CONTROLLER_NODE_PARAMS)
    name = node['controller.preset'] if preset is None else preset
    if name and name not in PRESETS:
        raise ConfigError(f'controller preset {name!r} unknown; allowed: {", ".join(PRESETS)}')
    core = {k: v for k, v in merged.items() if k not in NODE_NAMES and not is_ros_builtin(k)}
    flat = check_known({**PRESETS.get(name, {}), **core}, CONTROLLER_PARAMS + REFERENCE_PARAMS)
    return ControllerSetup(preset=name or '', flat=flat, node=node,
                           config=ControllerConfig.from_params(flat))


@dataclass(frozen=True)
class Scenario:
    """
    The flat parameters of each section of a scenario file, checked.

    ``sim`` and ``offline`` hold the section's keys converted to their specs' types (rclpy's
    keys left out); ``controller`` the section's keys as written (converted), node keys
    included, for ``controller_setup``.
    """

    path: str
    sim: Mapping[str, Any]
    controller: Mapping[str, Any]
    offline: Mapping[str, Any] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Run length (s), default 20."""
        return float(self.offline.get('duration_s', 20.0))

    @property
    def steady_from_s(self) -> float:
        """Start of the steady-state window for the RMSE (s), default 10."""
        return float(self.offline.get('steady_from_s', 10.0))

    @property
    def seed(self) -> int:
        """First noise seed: ``ipid_offline.seed``, else ``sim_unicycle.noise.seed``, else 0."""
        return int(self.offline.get('seed', self.sim.get('noise.seed', 0)))

    @property
    def loop(self) -> dict[str, float]:
        """Return the ``loop.*`` keys without the prefix."""
        return {k[5:]: v for k, v in self.offline.items() if k.startswith('loop.')}

    def controller_setup(self, preset: Optional[str] = None,
                         overrides: Mapping[str, Any] | Iterable[str] = ()
                         ) -> ControllerSetup:
        """Return ``controller_setup`` of this file's controller section."""
        return controller_setup(self.controller, preset, overrides)


def _section(doc: Mapping[str, Any], name: str, path: str) -> dict[str, Any]:
    sec = None
    for key in (name, '/' + name, '/**'):
        if key in doc:
            sec = doc[key]
            break
    if sec is None:
        return {}
    if not isinstance(sec, Mapping) or 'ros__parameters' not in sec:
        raise ConfigError(f'{path}: section {name!r} must contain ros__parameters')
    params = sec['ros__parameters'] or {}
    if not isinstance(params, Mapping):
        raise ConfigError(f'{path}: {name}.ros__parameters must be a mapping')
    return flatten(params)


def read_parameter_file(path: str | Path) -> Mapping[str, Any]:
    """
    Read a ROS 2 parameter file (``ParamLoader``); raise ``ConfigError`` with one line.

    Returns
    -------
    mapping
        The document: ``{node_name: {'ros__parameters': {...}}}``.

    """
    p = Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except FileNotFoundError:
        raise ConfigError(f'{path}: no such scenario file') from None
    except IsADirectoryError:
        raise ConfigError(f'{path}: is a directory, not a scenario file') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f'{path}: cannot read ({exc})') from None
    try:
        doc = load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise ConfigError(f'{path}: not valid YAML{where}') from None
    if not isinstance(doc, Mapping):
        raise ConfigError(f'{path}: expected a ROS 2 parameter file (node: ros__parameters:)')
    return doc


def load_scenario(path: str | Path) -> Scenario:
    """
    Read and check a scenario file; raise ``ConfigError`` with one line saying what is wrong.

    Every section is checked against its specs here (the controller section through
    ``controller_setup`` with its own preset), so a consumer fails before it starts anything.
    """
    p = Path(path)
    doc = read_parameter_file(p)
    known = set(NODE_SECTIONS) | {'/' + n for n in NODE_SECTIONS} | {'/**'}
    unknown = [k for k in doc if k not in known]
    if unknown:
        raise ConfigError(f'{path}: unknown section {unknown[0]!r}; allowed: '
                          f'{", ".join(NODE_SECTIONS)}')
    where = str(p)
    try:
        sim = check_known(_section(doc, 'sim_unicycle', where), SIM_PARAMS,
                          ROS_BUILTIN_PREFIXES)
    except ConfigError as exc:
        raise ConfigError(f'{where}: sim_unicycle: {exc}') from None
    try:
        offline = check_known(_section(doc, 'ipid_offline', where), OFFLINE_PARAMS,
                              ROS_BUILTIN_PREFIXES)
    except ConfigError as exc:
        raise ConfigError(f'{where}: ipid_offline: {exc}') from None
    raw = _section(doc, 'ipid_controller', where)
    try:
        controller = {**check_known({k: v for k, v in raw.items() if k in NODE_NAMES},
                                    CONTROLLER_NODE_PARAMS),
                      **controller_setup(raw).flat}
        controller = {k: controller[k] for k in raw if k in controller}
    except ConfigError as exc:
        raise ConfigError(f'{where}: ipid_controller: {exc}') from None
    return Scenario(path=where, sim=sim, controller=controller, offline=offline)
