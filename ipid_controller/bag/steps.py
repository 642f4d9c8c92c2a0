"""
The ``step`` calls of a recorded ``ipid_controller`` run, rebuilt from its bag.

The controller node publishes, every tick, ``/ipid/u`` stamped with the step time and, when a
measurement was passed to the step, ``/ipid/measurement`` (``header.stamp`` = the measurement
stamp, ``point.z`` = the step time as the core saw it). From these two topics the exact
sequence of ``Controller.step(t_now, measurement_or_None)`` calls is rebuilt, with the node's
time conversion (``core.timebase``: ``t = (sec - time_origin) + nanosec * 1e-9``). Ticks whose
``/ipid/u`` the recorder lost are recovered from the other stamped outputs of the same tick
(``/ipid/measurement``, and ``/reference``, ``/ipid/estimate``, ``/ipid/f_hat`` stamped with the
step time plus the command delay). Used by ``ipid_bag rerun``, ``report`` and ``play
--lockstep``.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
import math
from typing import Any, Iterable, Optional, Sequence

from ipid_controller import topics as node_topics
from ipid_controller.bag.errors import BagError
from ipid_controller.bag.reader import BagReader, decode
from ipid_controller.core.controller import Measurement
from ipid_controller.core.timebase import core_time_ns, NS, ns_from_core_time, stamp_ns
from ipid_controller.topics import absolute, decode_measurement, decode_u
import numpy as np

U_TOPIC = absolute(node_topics.U)
MEAS_TOPIC = absolute(node_topics.MEASUREMENT)
#: Outputs stamped with ``t_apply`` = the step time plus ``delay.command_s``.
APPLY_TOPICS = tuple(absolute(t) for t in node_topics.APPLY_TOPICS)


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
        ticks.setdefault(ns, [log_ns, decode_u(msg), None])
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
        z = decode_measurement(msg)[2]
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
        x, y, z = decode_measurement(msg)
        if not math.isfinite(z):
            continue
        ns = ns_from_core_time(z, origin)
        if ns is None:
            msg_ = (f'{reader.path}: {MEAS_TOPIC} step time {z!r} does not come from a '
                    f'whole-second time origin {origin}.')
            raise BagError(msg_)
        entry = ticks.setdefault(ns, [log_ns, None, None])
        m_ns = stamp_ns(msg.header.stamp)
        entry[2] = (Measurement(core_time(m_ns, origin), x, y), m_ns)
    out = [Tick(ns, e[0], core_time(ns, origin), e[2][0] if e[2] else None, e[1],
                e[2][1] if e[2] else None) for ns, e in sorted(ticks.items())]
    return RecordedSteps(ticks=out, time_origin=origin, delay_ns=delay,
                         inferred=len(out) - n_u)


__all__ = ['apply_delay_ns', 'APPLY_TOPICS', 'core_time', 'MEAS_TOPIC', 'recorded_steps',
           'RecordedSteps', 'stamp_ns', 'Tick', 'U_TOPIC']
