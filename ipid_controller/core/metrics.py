"""
The one definition of each metric of a run, used by the offline loop and the bag report.

A run is given as the controlling steps (from the first step with status ``ok``, or the first
``/reference`` of a bag, at ``t = 0``) to the end:

- tracking RMSE and max error: of the true position against the reference over the steps with
  ``t >= steady_from_s`` (all steps if none);
- final error: at the last step; final speed: ``|v|`` of the robot at the last step;
- control effort: the RMS of ``|u| = sqrt(xi^2 + omega^2)`` over the controlling steps.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

#: Keys of ``run_metrics``, in the order the tools print them.
METRIC_KEYS = ('rmse_m', 'max_error_m', 'final_error_m', 'final_speed_mps', 'control_effort')


def tracking_error(truth_xy: np.ndarray, ref_xy: np.ndarray) -> np.ndarray:
    """Distance (m) of the true position to the reference, per step."""
    d = np.asarray(truth_xy, dtype=float)[:, :2] - np.asarray(ref_xy, dtype=float)
    return np.hypot(d[:, 0], d[:, 1])


def steady_mask(t: np.ndarray, steady_from_s: float) -> np.ndarray:
    """Select the steady-state window: ``t >= steady_from_s``, all steps if none is."""
    t = np.asarray(t, dtype=float)
    ss = t >= steady_from_s
    return ss if np.any(ss) else np.ones_like(t, dtype=bool)


def control_effort(xi: Sequence[float], omega: Sequence[float]) -> float:
    """RMS of ``sqrt(xi^2 + omega^2)`` over the given (controlling) steps; nan if none."""
    xi, omega = np.asarray(xi, dtype=float), np.asarray(omega, dtype=float)
    if not len(xi):
        return math.nan
    return float(np.sqrt(np.mean(xi ** 2 + omega ** 2)))


def run_metrics(t: np.ndarray, truth_xy: np.ndarray, ref_xy: np.ndarray, final_speed: float,
                xi: Sequence[float], omega: Sequence[float], steady_from_s: float
                ) -> dict[str, float]:
    """
    Return the metrics of ``METRIC_KEYS`` of one run (see the module docstring).

    Parameters
    ----------
    t, truth_xy, ref_xy : arrays
        Time (s from the first controlling step), true position and reference of each
        controlling step.
    final_speed : float
        The robot's speed (m/s) at the last step.
    xi, omega : sequences
        The commands of the controlling steps.
    steady_from_s : float
        Start of the steady-state window (s).

    """
    err = tracking_error(truth_xy, ref_xy)
    ss = steady_mask(t, steady_from_s)
    return {
        'rmse_m': float(np.sqrt(np.mean(err[ss] ** 2))),
        'max_error_m': float(np.max(err[ss])),
        'final_error_m': float(err[-1]),
        'final_speed_mps': float(abs(final_speed)),
        'control_effort': control_effort(xi, omega),
    }
