"""
Shared helpers of the nodes: declare ROS parameters from the core's ``ParamSpec`` tables.

The tables in ``ipid_controller.core.params`` are the one place that defines each parameter's
default, range and description. These helpers turn a spec into a ``ParameterDescriptor``
(description, ``FloatingPointRange``/``IntegerRange`` when both bounds are finite, the choices in
``additional_constraints``), read the declared values back as a flat ``{dotted.name: value}``
dict the core accepts, and turn every kind of start-up failure into one line of text.

Only this module and the ``*_node.py`` files import rclpy.
"""
from __future__ import annotations

import array
import math
import sys
from typing import Any, Iterable, Mapping, Optional, Sequence

from ipid_controller.core.errors import ConfigError
from ipid_controller.core.params import check_value, ParamSpec, ROS_BUILTIN_PREFIXES
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterAlreadyDeclaredException, ParameterException,
                              ParameterImmutableException, ParameterNotDeclaredException)
from rclpy.node import Node

_TYPES = {
    'float': ParameterType.PARAMETER_DOUBLE,
    'int': ParameterType.PARAMETER_INTEGER,
    'bool': ParameterType.PARAMETER_BOOL,
    'str': ParameterType.PARAMETER_STRING,
    'float_list': ParameterType.PARAMETER_DOUBLE_ARRAY,
}

#: Exceptions rclpy raises for a bad parameter value, type or name.
PARAMETER_ERRORS = (ConfigError, ParameterException, InvalidParameterTypeException,
                    InvalidParameterValueException, ParameterAlreadyDeclaredException,
                    ParameterImmutableException, ParameterNotDeclaredException)


def _finite(x: Optional[float]) -> bool:
    return x is not None and math.isfinite(x)


def descriptor(spec: ParamSpec, read_only: bool = False) -> ParameterDescriptor:
    """
    Return the ``ParameterDescriptor`` of one spec.

    Parameters
    ----------
    spec : ParamSpec
        The parameter's definition.
    read_only : bool
        Declare the parameter read-only (it cannot change after start-up).

    Returns
    -------
    ParameterDescriptor
        Name, type, description, range (numbers with two finite bounds) and the choices or
        list constraints as ``additional_constraints``.

    """
    d = ParameterDescriptor(name=spec.name, type=_TYPES[spec.kind],
                            description=spec.description, read_only=read_only)
    both = _finite(spec.low) and _finite(spec.high)
    if spec.kind == 'float' and both:
        d.floating_point_range = [FloatingPointRange(
            from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
    elif spec.kind == 'int' and both:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                        step=1)]
    notes = []
    if spec.choices:
        notes.append('one of: ' + ', '.join(repr(c) for c in spec.choices))
    if spec.kind == 'float_list':
        if spec.length is not None:
            notes.append(f'{spec.length} numbers')
        if spec.low is not None or spec.high is not None:
            notes.append(f'each within [{spec.low}, {spec.high}]')
    elif spec.kind in ('float', 'int') and not both and (spec.low is not None
                                                         or spec.high is not None):
        notes.append(f'within [{spec.low}, {spec.high}]')
    d.additional_constraints = '; '.join(notes)
    return d


def to_python(value: Any) -> Any:
    """Convert a parameter value as rclpy gives it (``array.array``, numpy) to plain Python."""
    if isinstance(value, (array.array, tuple)) or type(value).__name__ == 'ndarray':
        return [v.item() if hasattr(v, 'item') else v for v in value]
    return value


def declare_specs(node: Node, specs: Iterable[ParamSpec],
                  defaults: Optional[Mapping[str, Any]] = None,
                  read_only: Sequence[str] = ()) -> dict[str, Any]:
    """
    Declare every spec as a node parameter and return the validated flat values.

    Parameters
    ----------
    node : Node
        The node to declare on.
    specs : iterable of ParamSpec
        Parameters to declare.
    defaults : mapping, optional
        Defaults replacing the specs' defaults (e.g. a preset); a parameter override (file or
        ``-p``) still wins.
    read_only : sequence of str
        Names to declare read-only.

    Returns
    -------
    dict
        ``{name: value}`` after the overrides, each checked with ``check_value``: a file or
        ``-p`` value goes through the core's parser, as in the offline tools, so an integer
        given for a float (``gains.k1: 50``, ``reference.point: [4, 1]``) is declared as that
        float (rclpy alone would refuse the type). A dynamic update (``ros2 param set``) is
        typed by rclpy: an integer for a float is refused there with rclpy's reason.

    Raises
    ------
    ConfigError
        A value is of the wrong kind, out of range or not one of the choices (message names
        the parameter). rclpy's own exceptions (wrong type, out of the descriptor's range)
        pass through; ``one_line_error`` formats them.

    """
    defaults = defaults or {}
    overrides = getattr(node, '_parameter_overrides', None) or {}
    out: dict[str, Any] = {}
    for spec in specs:
        if spec.name in overrides:
            value = check_override(spec, to_python(overrides[spec.name].value))
        else:
            value = check_value(spec, defaults.get(spec.name, spec.default))
        # the override is already in ``value``, converted: rclpy must not re-read it
        param = node.declare_parameter(spec.name, value,
                                       descriptor(spec, spec.name in read_only),
                                       ignore_override=True)
        out[spec.name] = check_value(spec, to_python(param.value))
    return out


def check_override(spec: ParamSpec, value: Any) -> Any:
    """
    Check a value from a parameter file or ``-p`` as the offline tools do; return it converted.

    Raises
    ------
    ConfigError
        With a message naming the parameter: wrong type, out of range, not one of the
        choices (``core.params.check_value``).

    """
    return check_value(spec, value)


def check_args(argv: Optional[Sequence[str]]) -> None:
    """
    Check the ``--params-file`` files in ``argv`` before ``rclpy.init`` parses them.

    rcl reports a missing or malformed file with a log line and a long error; this gives one
    line naming the file and the problem instead.

    Raises
    ------
    ConfigError
        A parameter file cannot be read, is not YAML, or is not ``node: ros__parameters:``.

    """
    import yaml

    args = list(sys.argv if argv is None else argv)
    files = [args[i + 1] for i, a in enumerate(args[:-1]) if a == '--params-file']
    if args and args[-1] == '--params-file':
        raise ConfigError('--params-file needs a file name')
    for path in files:
        try:
            with open(path, encoding='utf-8') as f:
                doc = yaml.safe_load(f)
        except OSError as exc:
            raise ConfigError(f'{path}: cannot read ({exc.strerror})') from None
        except yaml.YAMLError as exc:
            mark = getattr(exc, 'problem_mark', None)
            where = f' at line {mark.line + 1}' if mark is not None else ''
            raise ConfigError(f'{path}: not valid YAML{where}') from None
        if not isinstance(doc, dict):
            raise ConfigError(f'{path}: expected a ROS 2 parameter file '
                              '(node_name: ros__parameters: ...)')
        for name, section in doc.items():
            if not isinstance(section, dict) or 'ros__parameters' not in section:
                raise ConfigError(f'{path}: section {name!r} must contain ros__parameters')


def current_values(node: Node, names: Iterable[str]) -> dict[str, Any]:
    """Return the values of the named (declared) parameters, as plain Python."""
    return {n: to_python(node.get_parameter(n).value) for n in names}


def unknown_overrides(node: Node, known: Iterable[str]) -> list[str]:
    """
    Names given in a parameter file or ``-p`` for this node that no spec declares.

    rclpy silently ignores overrides of undeclared parameters, so a misspelt name in a
    parameter file would otherwise go unnoticed.
    """
    overrides = getattr(node, '_parameter_overrides', None) or {}
    known = set(known)
    return sorted(n for n in overrides if n not in known
                  and not any(n == p or n.startswith(p + '.') for p in ROS_BUILTIN_PREFIXES))


def check_no_unknown(node: Node, known: Iterable[str]) -> None:
    """Raise ``ConfigError`` naming the first override that is not a known parameter."""
    known = list(known)
    bad = unknown_overrides(node, known)
    if bad:
        head = bad[0].split('.')[0]
        close = [k for k in known if k.split('.')[0] == head][:6]
        hint = f'; known: {", ".join(close)}' if close else ''
        raise ConfigError(f'unknown parameter {bad[0]!r}{hint}')


def one_line_error(exc: BaseException) -> str:
    """Return a single line describing a start-up failure, with no traceback."""
    text = str(exc).strip() or type(exc).__name__
    text = ' '.join(line.strip() for line in text.splitlines() if line.strip())
    if isinstance(exc, InvalidParameterTypeException):
        text = f'wrong type: {text} (write floats as 1.0, lists as [1.0, 2.0])'
    return text


def wants_help(argv: Optional[Sequence[str]]) -> bool:
    """Tell whether ``-h``/``--help`` appears before ``--ros-args`` in ``argv``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if '--ros-args' in args:
        args = args[:args.index('--ros-args')]
    return '-h' in args or '--help' in args


def usage(executable: str, summary: str, specs: Iterable[ParamSpec],
          extra: str = '') -> str:
    """Return a short ``--help`` text listing the parameters with default and range."""
    lines = [f'usage: {executable} [--ros-args [--params-file FILE] [-p NAME:=VALUE] ...]',
             '', summary, '', 'parameters (name = default  [range or choices]):']
    for s in specs:
        rng = ''
        if s.choices:
            rng = '  [' + '|'.join(str(c) or "''" for c in s.choices) + ']'
        elif s.low is not None or s.high is not None:
            rng = f'  [{s.low}, {s.high}]'
        default = s.default if s.kind != 'str' else repr(s.default)
        lines.append(f'  {s.name} = {default}{rng}')
    if extra:
        lines += ['', extra]
    return '\n'.join(lines)


def check_declared(node: Node, parameter_list: Sequence[Any]) -> None:
    """
    Raise ``ParameterNotDeclaredException`` naming every undeclared parameter of the list.

    rclpy's own check (Jazzy) consumes its generator in ``any()`` before listing it, so its
    reason reads "undeclared parameter(s): []"; the nodes call this first.
    """
    missing = [p.name for p in parameter_list
               if hasattr(p, 'name') and not node.has_parameter(p.name)]
    if missing:
        raise ParameterNotDeclaredException(missing)
