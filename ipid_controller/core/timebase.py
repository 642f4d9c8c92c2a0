"""
The node's time base: ROS stamps (integer ns) to the seconds the core runs on, and back.

The core runs on seconds relative to an integer time origin (the ``sec`` of the node clock
at its first step): ``t = (sec - time_origin) + nanosec * 1e-9``. At epoch times (1.8e9 s)
float seconds have only 0.2 us of resolution and ``t + 1e-12 == t``; relative to a whole
second near the start they keep sub-nanosecond resolution for days. The controller node, the
bag re-run and the lockstep player all convert with these functions, so a re-run repeats the
node's ``step`` calls bit for bit.
"""
from __future__ import annotations

import math
from typing import Any, Optional

NS = 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time`` (anything with ``sec`` and ``nanosec``)."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def core_time(sec: int, nanosec: int, time_origin: int) -> float:
    """Seconds of the stamp ``(sec, nanosec)`` as the core sees it (relative to the origin)."""
    return float(int(sec) - int(time_origin)) + int(nanosec) * 1e-9


def core_time_ns(ns: int, time_origin: int) -> float:
    """``core_time`` of a stamp given in nanoseconds."""
    return core_time(ns // NS, ns % NS, time_origin)


def ns_from_core_time(t: float, time_origin: int) -> Optional[int]:
    """
    Return the stamp (ns) whose ``core_time`` is exactly ``t``, or None if there is none.

    The inverse of ``core_time_ns`` for the values it produces (a recorded step time), used to
    rebuild a node's stamps from the core times it published.
    """
    if not math.isfinite(t):
        return None
    whole = math.floor(t)
    ns = (int(time_origin) + whole) * NS + int(round((t - whole) * NS))
    return ns if core_time_ns(ns, time_origin) == t else None
