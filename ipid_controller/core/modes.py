"""
The modes and statuses of the controller, as string enums.

Each member is a ``str`` equal to its value (``Status.OK == 'ok'``, ``str(Status.OK) == 'ok'``),
so comparisons with plain strings, parameter values, JSON and numpy arrays of statuses keep
working; the parameter tables (``params.py``) list the same values as choices (checked by the
tests). ``AlphaMode`` (``alpha.mode``) is defined here and re-exported by ``core.alpha``; this
module imports nothing heavy (no numpy), so command-line tools can import it before they
install their signal handlers.
"""
from __future__ import annotations

from enum import StrEnum


class AlphaMode(StrEnum):
    """``alpha.mode``: how alpha is chosen (a ``str`` equal to its value)."""

    SWITCHING = 'switching'
    ROTATION = 'rotation'
    LINEARIZING = 'linearizing'


class Status(StrEnum):
    """
    ``StepOutput.status``: what one ``Controller.step`` did.

    Only ``OK`` computes a command from the law; every other status commands zero.
    """

    #: Controlling: the command of the law (eq. (9)) for the estimates of this step.
    OK = 'ok'
    #: No valid measurement yet (the reference clock starts at the first one).
    WAITING = 'waiting'
    #: No valid measurement for ``timeouts.measurement_s``: zero command, the estimators
    #: restart when data returns.
    TIMEOUT = 'timeout'
    #: ``t_now`` not finite or before the previous step: the step is ignored (zero command,
    #: the state unchanged).
    INVALID_TIME = 'invalid_time'
    #: The law gave a non-finite command: the estimators were restarted in this step, zero
    #: command.
    RESET = 'reset'
    #: ``stop()`` until ``start()`` (the node's ``~/stop`` service): zero command, the
    #: reference and the estimates are still published.
    STOPPED = 'stopped'
    #: ``reference.type: path`` and no path received yet: zero command.
    NO_PATH = 'no_path'


class ControlLaw(StrEnum):
    """``controller.law``."""

    #: The i-PID of eq. (9) on the extended system.
    IPID = 'ipid'
    #: Kanayama's tracking law (a baseline; cannot stabilise at a point).
    KANAYAMA = 'kanayama'


class EstimatorType(StrEnum):
    """``estimator.type``: how the state and F are estimated."""

    #: Kalman filter on [Y, Y', F] per axis (``core.observer``).
    OBSERVER = 'observer'
    #: The paper's algebraic differentiators and eq. (19) (``core.differentiators``).
    ALGEBRAIC = 'algebraic'


class HeadingMode(StrEnum):
    """``heading.mode``: how the heading is estimated."""

    #: atan2 of the estimated velocity (the paper).
    VELOCITY = 'velocity'
    #: The commanded omega integrated, corrected by the velocity direction.
    FUSED = 'fused'
    #: ``core.heading.AdaptiveHeading``: also learns the robot's turn-rate gain and bias.
    ADAPTIVE = 'adaptive'


__all__ = ['AlphaMode', 'ControlLaw', 'EstimatorType', 'HeadingMode', 'Status']
