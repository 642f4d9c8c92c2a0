"""
Offline closed loop: the controller step against the unicycle model, with a live loop's faults.

Event driven, in the time order a live ROS loop would see things:

- the simulator samples the true pose every ``1 / sim_rate_hz`` and adds noise; the sample
  reaches the controller ``transport_s`` later, unless dropped (``drop_prob``), stamped with
  its arrival time (as the node stamps a Pose2D, which has no header);
- the controller timer fires at ``1 / rate_hz`` plus timer jitter (``jitter_s``, half-normal)
  and occasional stalls (``stall_prob`` per tick, up to ``stall_max_s``); each tick steps the
  controller with the newest measurement that arrived since the previous tick;
- each command acts on the robot ``cmd_latency_s`` after it was issued, from that instant on
  (the simulator integrates eq. (1) exactly between events).
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping, Optional

import numpy as np

from .controller import Controller, ControllerConfig, Measurement
from .errors import ConfigError
from .params import SIM_PARAMS, validate
from .schedule import APPLY, ARRIVE, build_schedule, SAMPLE
from .unicycle import NoiseModel, Unicycle


@dataclass(frozen=True)
class LoopModel:
    """What the live loop adds (all in seconds unless named otherwise)."""

    transport_s: float = 0.0
    cmd_latency_s: float = 0.0
    jitter_s: float = 0.0
    stall_prob: float = 0.0
    stall_max_s: float = 0.0
    drop_prob: float = 0.0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> 'LoopModel':
        """Build from a dict, rejecting unknown keys and negative values."""
        names = {f.name for f in fields(cls)}
        out = {}
        for k, v in d.items():
            if k not in names:
                raise ConfigError(f'loop model: unknown key {k!r}; allowed: {", ".join(names)}')
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                raise ConfigError(f'loop model: {k} must be a number >= 0, got {v!r}')
            out[k] = float(v)
        if out.get('drop_prob', 0.0) >= 1.0 or out.get('stall_prob', 0.0) >= 1.0:
            raise ConfigError('loop model: probabilities must be < 1')
        return cls(**out)


def sim_from_params(flat: Mapping[str, Any], seed: Optional[int] = None
                    ) -> tuple[Unicycle, Optional[NoiseModel], dict[str, Any]]:
    """Model and noise from the simulator's flat parameters (``SIM_PARAMS``)."""
    p = validate(flat, SIM_PARAMS, ignore_unknown=('use_sim_time',))
    model = Unicycle(p['initial_pose'], v_max=p['limits.v_max'],
                     omega_max=p['limits.omega_max'], v_scale=p['fault.v_scale'],
                     omega_scale=p['fault.omega_scale'], omega_bias=p['fault.omega_bias'])
    noise = None
    if p['noise.enabled']:
        std = p['noise.std'] if min(p['noise.std']) >= 0 else None
        power = p['noise.signal_power'] if max(p['noise.signal_power']) > 0 else None
        noise = NoiseModel(snr_db=p['noise.snr_db'], signal_power=power, std=std,
                           theta_std=p['noise.theta_std'],
                           seed=p['noise.seed'] if seed is None else seed)
    return model, noise, p


def run_closed_loop(controller_params: Mapping[str, Any], sim_params: Mapping[str, Any],
                    duration_s: float = 20.0, seed: int = 0,
                    loop: LoopModel = LoopModel(), preset: Optional[str] = None
                    ) -> dict[str, np.ndarray]:
    """
    Run the loop; return time series (one row per controller tick) and the noise samples.

    Keys: ``t``, ``truth`` (n, 3), ``meas`` (n, 2, last measurement used, nan before the
    first), ``ref`` (n, 2), ``est_p``, ``est_dp`` (n, 2), ``theta_hat``, ``f_hat`` (n, 2),
    ``alpha_index``, ``v``, ``omega``, ``xi``, ``status`` (str), ``applied_v`` (the v acting
    on the robot at the tick), ``noise_t``, ``noise`` (m, 2: measurement minus truth).
    """
    if not duration_s > 0:
        raise ConfigError(f'duration must be > 0, got {duration_s!r}')
    config = ControllerConfig.from_params(controller_params, preset=preset)
    ctrl = Controller(config)
    model, noise, sp = sim_from_params(sim_params, seed=seed)
    ts_ctrl = 1.0 / config['rate_hz']
    ts_sim = 1.0 / sp['rate_hz']
    # tick, sample and drop times, noise draws and the event order: shared with the batch engine
    sched = build_schedule(seed, loop, ts_ctrl, ts_sim, duration_s, noise is not None)
    rows: dict[str, list] = {k: [] for k in (
        't', 'truth', 'meas', 'ref', 'est_p', 'est_dp', 'theta_hat', 'f_hat', 'alpha_index',
        'v', 'omega', 'xi', 'status', 'applied_v')}
    noise_t, noise_v = [], []
    pending: Optional[Measurement] = None
    last_meas = np.full(2, np.nan)
    t_start: Optional[float] = None
    reference = config.reference
    commands: list[tuple[float, float]] = []
    samples: dict[int, np.ndarray] = {}
    for t, kind, index in zip(sched.events_t.tolist(), sched.events_kind.tolist(),
                              sched.events_index.tolist()):
        state = model.advance(t)
        if kind == APPLY:
            model.set_command(*commands[index])
        elif kind == SAMPLE:
            z = (noise.sample(state, sched.noise_draws[index]) if noise is not None
                 else state.copy())
            noise_t.append(t)
            noise_v.append(z[:2] - state[:2])
            if sched.delivered[index]:
                samples[index] = z
        elif kind == ARRIVE:
            z = samples.pop(index)
            pending = Measurement(t, float(z[0]), float(z[1]))
        else:
            m, pending = pending, None
            if m is not None:
                last_meas = np.array([m.x, m.y])
            out = ctrl.step(t, m)
            if t_start is None and ctrl.t_start is not None:
                t_start = ctrl.t_start
            commands.append((out.v, out.omega))
            ref_t = 0.0 if t_start is None else t - t_start
            rows['t'].append(t)
            rows['truth'].append(state.copy())
            rows['meas'].append(last_meas.copy())
            rows['ref'].append(reference.position(ref_t))
            rows['est_p'].append(out.est_p)
            rows['est_dp'].append(out.est_dp)
            rows['theta_hat'].append(out.theta_hat)
            rows['f_hat'].append(out.f_hat)
            rows['alpha_index'].append(out.alpha_index)
            rows['v'].append(out.v)
            rows['omega'].append(out.omega)
            rows['xi'].append(out.xi)
            rows['status'].append(out.status)
            rows['applied_v'].append(model.v)
    res = {k: np.asarray(v) for k, v in rows.items()}
    res['noise_t'] = np.asarray(noise_t)
    res['noise'] = np.asarray(noise_v).reshape(-1, 2)
    res['dropped'] = np.asarray(ctrl.dropped)
    return res


def metrics(res: Mapping[str, np.ndarray], steady_from_s: float = 10.0) -> dict[str, float]:
    """Tracking metrics from the truth: RMSE over ``t >= steady_from_s``, max, final."""
    t = res['t']
    err = np.linalg.norm(res['truth'][:, :2] - res['ref'], axis=1)
    ss = t >= steady_from_s
    if not np.any(ss):
        ss = np.ones_like(t, dtype=bool)
    effort = float(np.sqrt(np.mean(np.asarray(res['xi']) ** 2 + np.asarray(res['omega']) ** 2)))
    return {
        'rmse_m': float(np.sqrt(np.mean(err[ss] ** 2))),
        'max_error_m': float(np.max(err[ss])),
        'final_error_m': float(err[-1]),
        'final_speed_mps': float(abs(res['applied_v'][-1])),
        'control_effort': effort,
    }


def summarize(per_seed: list[dict[str, float]]) -> dict[str, Any]:
    """Return ``{'runs': per_seed, 'mean_<key>': ...}`` for every numeric key of the runs."""
    out: dict[str, Any] = {'runs': per_seed}
    if per_seed:
        for k in per_seed[0]:
            if k != 'seed' and isinstance(per_seed[0][k], (int, float)):
                out[f'mean_{k}'] = float(np.mean([r[k] for r in per_seed]))
    return out
