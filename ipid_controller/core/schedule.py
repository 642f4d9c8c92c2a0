"""
The event schedule of one offline closed-loop run, from its seed and loop model.

Everything about a run's events that does not depend on what the controller commands is
decided here, once, and shared by the streaming loop (``closed_loop.run_closed_loop``) and the
batch engine (``batch.run_batch``), so the two cannot drift apart:

- tick times: ``t = 0``, then ``t += period`` while ``t <= duration + 1e-9``, the period being
  ``1 / rate_hz`` plus half-normal timer jitter and, with probability ``stall_prob``, a stall
  uniform in ``[0, stall_max_s]`` (generator ``default_rng(seed + 7919)``, draws in tick order);
- sample times ``j / sim_rate_hz`` for ``j = 0 .. floor(duration * sim_rate_hz)``, and whether
  each sample is dropped (the same generator, one draw per sample after the ticks);
- the noise draws (``default_rng(seed)``, three standard normals per sample, the generator the
  simulator's ``NoiseModel`` of that seed uses);
- arrival times (sample + ``transport_s``) and command application times (tick +
  ``cmd_latency_s``);
- the order of all events: by time, and at equal times apply < sample < arrive < tick; a
  command with no latency is applied right after its tick.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np

APPLY, SAMPLE, ARRIVE, TICK = 0, 1, 2, 3
JITTER_SEED_OFFSET = 7919


@dataclass(frozen=True)
class Schedule:
    """The events of one run (see module docstring); ``events_*`` are in processing order."""

    tick_t: np.ndarray      # (K,)
    apply_t: np.ndarray     # (K,) when the command of tick k acts
    sample_t: np.ndarray    # (J,)
    delivered: np.ndarray   # (J,) bool: False for a dropped sample
    arrive_t: np.ndarray    # (J,) sample_t + transport_s (meaningful where delivered)
    noise_draws: np.ndarray  # (J, 3) standard normals (zeros if the noise is off)
    events_t: np.ndarray    # (E,) event times
    events_kind: np.ndarray  # (E,) APPLY, SAMPLE, ARRIVE or TICK
    events_index: np.ndarray  # (E,) tick index (APPLY, TICK) or sample index (SAMPLE, ARRIVE)


def tick_times(loop: Any, ts_ctrl: float, duration_s: float,
               rng: np.random.Generator) -> np.ndarray:
    """Return the tick times (jitter and stall draws from ``rng``, in tick order)."""
    if not loop.jitter_s and not loop.stall_prob:  # t += period, as np.add.accumulate does it
        n = int(math.floor((duration_s + 1e-9) / ts_ctrl)) + 3
        t_all = np.cumsum(np.concatenate([[0.0], np.full(n, ts_ctrl)]))
        return t_all[t_all <= duration_s + 1e-9]
    ticks = []
    t = 0.0
    while t <= duration_s + 1e-9:
        ticks.append(t)
        period = ts_ctrl + abs(rng.normal(0.0, loop.jitter_s)) if loop.jitter_s else ts_ctrl
        if loop.stall_prob and rng.random() < loop.stall_prob:
            period += rng.uniform(0.0, loop.stall_max_s)
        t += period
    return np.asarray(ticks, dtype=float)


def build_schedule(seed: int, loop: Any, ts_ctrl: float, ts_sim: float, duration_s: float,
                   noise: bool = True) -> Schedule:
    """Build the schedule of the run of ``seed`` with ``loop`` (a ``LoopModel``)."""
    rng = np.random.default_rng(seed + JITTER_SEED_OFFSET)
    tick_t = tick_times(loop, ts_ctrl, duration_s, rng)
    n_samples = int(math.floor(duration_s / ts_sim)) + 1
    sample_t = np.arange(n_samples) * ts_sim  # j * ts_sim, as the loop has always computed it
    if loop.drop_prob:
        delivered = ~(rng.random(n_samples) < loop.drop_prob)
    else:
        delivered = np.ones(n_samples, dtype=bool)
    draws = (np.random.default_rng(seed).standard_normal((n_samples, 3)) if noise
             else np.zeros((n_samples, 3)))
    arrive_t = sample_t + loop.transport_s
    apply_t = tick_t + loop.cmd_latency_s
    k = np.arange(len(tick_t))
    j = np.arange(n_samples)
    jd = j[delivered]
    # sort keys (time, priority); a command applied at its own tick's time (no latency) is
    # pushed after that tick has been handled, so it comes right after it (priority 4)
    apply_prio = np.where(apply_t > tick_t, APPLY, 4)
    times = np.concatenate([apply_t, sample_t, arrive_t[delivered], tick_t])
    prio = np.concatenate([apply_prio, np.full(n_samples, SAMPLE), np.full(len(jd), ARRIVE),
                           np.full(len(tick_t), TICK)])
    kind = np.concatenate([np.full(len(k), APPLY), np.full(n_samples, SAMPLE),
                           np.full(len(jd), ARRIVE), np.full(len(tick_t), TICK)])
    index = np.concatenate([k, j, jd, k])
    order = np.lexsort((prio, times))
    return Schedule(tick_t=tick_t, apply_t=apply_t, sample_t=sample_t, delivered=delivered,
                    arrive_t=arrive_t, noise_draws=draws, events_t=times[order],
                    events_kind=kind[order], events_index=index[order])
