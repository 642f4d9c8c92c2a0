"""
Scenario files: standard ROS 2 parameter files with one section per node.

``sim_unicycle: ros__parameters: ...`` and ``ipid_controller: ros__parameters: ...`` feed the
nodes (``--ros-args --params-file``) and the offline loop alike; an optional
``ipid_offline: ros__parameters:`` section holds what only the offline loop reads
(``duration_s``, ``steady_from_s``, ``seed`` and the ``loop.*`` model of a live loop).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

from .errors import ConfigError
from .params import flatten

NODE_SECTIONS = ('sim_unicycle', 'ipid_controller', 'ipid_offline')
OFFLINE_KEYS = ('duration_s', 'steady_from_s', 'seed')


@dataclass(frozen=True)
class Scenario:
    """The flat parameters of each section of a scenario file."""

    path: str
    sim: Mapping[str, Any]
    controller: Mapping[str, Any]
    offline: Mapping[str, Any]

    @property
    def duration_s(self) -> float:
        """Run length (s), default 20."""
        return float(self.offline.get('duration_s', 20.0))

    @property
    def steady_from_s(self) -> float:
        """Start of the steady-state window for the RMSE (s), default 10."""
        return float(self.offline.get('steady_from_s', 10.0))

    @property
    def loop(self) -> dict[str, float]:
        """Return the ``loop.*`` keys without the prefix."""
        return {k[5:]: v for k, v in self.offline.items() if k.startswith('loop.')}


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


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario file; raise ``ConfigError`` with one line saying what is wrong."""
    p = Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except FileNotFoundError:
        raise ConfigError(f'{path}: no such scenario file') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f'{path}: cannot read ({exc})') from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise ConfigError(f'{path}: not valid YAML{where}') from None
    if not isinstance(doc, Mapping):
        raise ConfigError(f'{path}: expected a ROS 2 parameter file (node: ros__parameters:)')
    known = set(NODE_SECTIONS) | {'/' + n for n in NODE_SECTIONS} | {'/**'}
    unknown = [k for k in doc if k not in known]
    if unknown:
        raise ConfigError(f'{path}: unknown section {unknown[0]!r}; allowed: '
                          f'{", ".join(NODE_SECTIONS)}')
    return Scenario(path=str(p), sim=_section(doc, 'sim_unicycle', str(p)),
                    controller=_section(doc, 'ipid_controller', str(p)),
                    offline=_section(doc, 'ipid_offline', str(p)))
