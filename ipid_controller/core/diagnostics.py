"""
Loop health statistics for ``/diagnostics``: pure numbers, the node only converts them.

``LoopStats`` is fed every controller step (its time, the status, the age of the measurement
passed to it) and, once per diagnostics period, returns a ``LoopReport``: a level with the
``diagnostic_msgs/DiagnosticStatus`` meaning (0 OK, 1 WARN, 2 ERROR), a message and the
key-values ``rate_hz`` (the step rate achieved since the previous report),
``measurement_age_ms_p50`` / ``_p99`` (step time minus measurement stamp, over the same
window; ``nan`` without measurements), ``steps`` (total), ``dropped_measurements`` (total, as
the caller counts them) and ``status`` (the last step's).

Levels:

- ERROR: no measurement has reached a step ``no_measurement_error_s`` after the first step;
- WARN: the achieved rate is below ``rate_warn_ratio * rate_hz``, or a step of the window
  (or the last one) had timed out (no valid measurement for ``timeouts.measurement_s``);
- OK otherwise (also while stopped, waiting for a path, or in the first seconds without a
  measurement: the message says which).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import threading
from typing import Optional

import numpy as np

OK, WARN, ERROR = 0, 1, 2


@dataclass(frozen=True)
class LoopReport:
    """One diagnostics status: level (0 OK, 1 WARN, 2 ERROR), message, ordered key-values."""

    level: int
    message: str
    values: tuple[tuple[str, str], ...]

    def value(self, key: str) -> str:
        """Return the value of ``key``."""
        return dict(self.values)[key]


class LoopStats:
    """
    Step statistics between two reports (thread-safe: steps and reports may run concurrently).

    Parameters
    ----------
    rate_warn_ratio : float
        WARN below this fraction of the configured rate.
    no_measurement_error_s : float
        ERROR when no measurement has reached a step this long after the first step.

    """

    def __init__(self, rate_warn_ratio: float = 0.95,
                 no_measurement_error_s: float = 5.0) -> None:
        self.rate_warn_ratio = float(rate_warn_ratio)
        self.no_measurement_error_s = float(no_measurement_error_s)
        self._lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        """Forget everything (as at start-up)."""
        with self._lock:
            self.steps = 0
            self.t_first: Optional[float] = None
            self.t_window: Optional[float] = None  # start of the current window
            self.window_steps = 0
            self.window_ages: list[float] = []
            self.window_timeout = False
            self.measurements = 0
            self.status = ''

    def step(self, t: float, status: str, measurement_age_s: Optional[float] = None) -> None:
        """Record one step at time ``t`` (s) and, if one was passed, its measurement's age."""
        with self._lock:
            if self.t_first is None:
                self.t_first = t
                self.t_window = t
            self.steps += 1
            self.window_steps += 1
            self.status = status
            if status == 'timeout':
                self.window_timeout = True
            if measurement_age_s is not None and math.isfinite(measurement_age_s):
                self.measurements += 1
                self.window_ages.append(measurement_age_s)

    def report(self, t: float, rate_hz: float, dropped: int = 0) -> LoopReport:
        """Close the window at ``t`` (s); return its report for the configured ``rate_hz``."""
        with self._lock:
            span = t - self.t_window if self.t_window is not None else 0.0
            achieved = self.window_steps / span if span > 0.0 else 0.0
            ages = np.asarray(self.window_ages) * 1e3
            p50, p99 = ((float(np.percentile(ages, 50)), float(np.percentile(ages, 99)))
                        if ages.size else (math.nan, math.nan))
            timeout = self.window_timeout or self.status == 'timeout'
            level, message = OK, 'ok'
            since = t - self.t_first if self.t_first is not None else 0.0
            if self.steps == 0:
                level, message = WARN, 'no step yet'
            elif self.measurements == 0:
                if since >= self.no_measurement_error_s:
                    level, message = ERROR, f'no measurement {since:.1f} s after start'
                else:
                    message = 'waiting for the first measurement'
            elif timeout:
                level, message = WARN, 'measurement timed out: zero command'
            short = span < 0.2  # too short a window to judge the rate
            if (level != ERROR and self.steps and not short
                    and achieved < self.rate_warn_ratio * rate_hz):
                level = WARN
                low = (f'rate {achieved:.1f} Hz below {100 * self.rate_warn_ratio:g} % of '
                       f'{rate_hz:g} Hz')
                message = low if message in ('ok', 'waiting for the first measurement') \
                    else f'{message}; {low}'
            if level == OK and self.status in ('stopped', 'no_path'):
                message = {'stopped': 'stopped (zero command until ~/start)',
                           'no_path': 'waiting for a path (zero command)'}[self.status]
            values = (('rate_hz', f'{achieved:.2f}'),
                      ('measurement_age_ms_p50', f'{p50:.3f}'),
                      ('measurement_age_ms_p99', f'{p99:.3f}'),
                      ('steps', str(self.steps)),
                      ('dropped_measurements', str(int(dropped))),
                      ('status', self.status))
            self.t_window = t if self.t_first is not None else None
            self.window_steps = 0
            self.window_ages = []
            self.window_timeout = False
        return LoopReport(level, message, values)
