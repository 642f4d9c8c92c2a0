"""Shared by the history-walk tests: random input histories with every kind of push."""
from __future__ import annotations

from ipid_controller.core.observer import InputHistory


def push_time(rng, t: float) -> float:
    """
    Return a random push time after a latest push at ``t``.

    Earlier, replacing the later pushes (10 %), at ``t``, replacing the last (5 %), after a
    gap past the horizon (3 %), or within 20 ms.
    """
    u = rng.random()
    if u < 0.1:
        return t - rng.random() * 0.05  # replaces the later pushes
    if u < 0.15:
        return t  # the same time: replaces the last
    if u < 0.18:
        return t + rng.random() * 3.0  # a gap past the horizon
    return t + rng.random() * 0.02


def random_history(rng, t0: float, max_pushes: int, zero_prob: float = 0.0
                   ) -> tuple[InputHistory, float]:
    """
    Return a history of random pushes from ``t0`` and the latest push time.

    Pushes replace later ones (10 %), come at the same time as the last (5 %), leave a gap
    past the horizon (3 %) or follow within 20 ms; with ``zero_prob`` > 0 each value is 0.0
    with that probability (one more draw per value; none when 0, so seeded sequences stay).
    """
    hist = InputHistory()
    t = t0

    def value() -> float:
        if zero_prob > 0.0 and rng.random() < zero_prob:
            return 0.0
        return float(rng.normal())

    for _ in range(int(rng.integers(0, max_pushes))):
        t_push = push_time(rng, t)
        v = value()
        hist.push_xy(t_push, v, value())
        t = max(t, t_push)
    return hist, t
