"""
Offline closed loop: the controller step against the unicycle model, with a live loop's faults.

Event driven, in the time order a live ROS loop would see things:

- the simulator samples the true pose every ``1 / sim_rate_hz`` and adds noise; the sample
  reaches the controller ``transport_s`` later, unless dropped (``drop_prob``), stamped as
  the node stamps it (``stamp_on_arrival``): by default with its sample time, as the node
  does with its default ``measurement.pose_stamp: source`` (a Pose2D has no header: the DDS
  source timestamp, the simulator's publish time, which is the sample time) and with an
  Odometry (``header.stamp``); with ``measurement.pose_stamp: receive`` (or under sim time)
  with its arrival time. Until this release the offline loop always stamped on arrival, which
  only differs when ``transport_s > 0`` (as ``ipid_run``'s fitted model has);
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
from .metrics import run_metrics
from .params import (CONTROLLER_NODE_PARAMS, ROS_BUILTIN_PREFIXES, SIM_PARAMS, spec_table,
                     validate)
from .references import Reference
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
    p = validate(flat, SIM_PARAMS, ignore_unknown=ROS_BUILTIN_PREFIXES)
    model = Unicycle(p['initial_pose'], v_max=p['limits.v_max'],
                     omega_max=p['limits.omega_max'], v_scale=p['fault.v_scale'],
                     omega_scale=p['fault.omega_scale'], omega_bias=p['fault.omega_bias'],
                     lag_s=p['fault.lag_s'])
    noise = None
    if p['noise.enabled']:
        std = p['noise.std'] if min(p['noise.std']) >= 0 else None
        power = p['noise.signal_power'] if max(p['noise.signal_power']) > 0 else None
        noise = NoiseModel(snr_db=p['noise.snr_db'], signal_power=power, std=std,
                           theta_std=p['noise.theta_std'],
                           seed=p['noise.seed'] if seed is None else seed)
    return model, noise, p


def stamps_on_arrival(controller_params: Mapping[str, Any], use_sim_time: bool = False
                      ) -> bool:
    """
    Tell whether the controller node stamps a measurement with its arrival time.

    From the node's own keys of a controller section (``measurement.type``,
    ``measurement.pose_stamp``): an Odometry carries its sample time; a Pose2D gets the DDS
    source time (the sample time) with ``pose_stamp: source`` on the system clock, else
    (``receive``, or under sim time) its receive time.
    """
    table = spec_table(CONTROLLER_NODE_PARAMS)
    node = validate({k: v for k, v in controller_params.items() if k in table},
                    CONTROLLER_NODE_PARAMS)
    if node['measurement.type'] == 'odom':
        return False
    return node['measurement.pose_stamp'] == 'receive' or bool(use_sim_time)


def run_closed_loop(controller_params: Mapping[str, Any], sim_params: Mapping[str, Any],
                    duration_s: float = 20.0, seed: int = 0,
                    loop: LoopModel = LoopModel(), preset: Optional[str] = None,
                    stamp_on_arrival: Optional[bool] = None,
                    reference: Optional[Reference] = None) -> dict[str, np.ndarray]:
    """
    Run the loop; return time series (one row per controller tick) and the noise samples.

    ``controller_params`` is a controller section (``ControllerConfig.from_params``: the
    preset, this argument or its ``controller.preset``, gives defaults). ``stamp_on_arrival``
    None takes the node's stamping from the section (``stamps_on_arrival``; the sim section's
    ``publish_clock`` means sim time).

    Keys: ``t``, ``truth`` (n, 3), ``meas`` (n, 2, last measurement used, nan before the
    first), ``ref`` (n, 2), ``est_p``, ``est_dp`` (n, 2), ``theta_hat``, ``f_hat`` (n, 2),
    ``alpha_index``, ``v``, ``omega``, ``xi``, ``status`` (str), ``applied_v`` (the v acting
    on the robot at the tick), ``noise_t``, ``noise`` (m, 2: measurement minus truth).
    ``reference`` replaces the parameters' reference from t = 0 (as a path the node receives).
    """
    if not duration_s > 0:
        raise ConfigError(f'duration must be > 0, got {duration_s!r}')
    config = ControllerConfig.from_params(controller_params, preset=preset)
    ctrl = Controller(config)
    if reference is not None:  # issue 12
        ctrl.set_reference(reference, 0.0)
    model, noise, sp = sim_from_params(sim_params, seed=seed)
    if stamp_on_arrival is None:
        stamp_on_arrival = stamps_on_arrival(controller_params, sp['publish_clock'])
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
    commands: list[tuple[float, float]] = []
    samples: dict[int, np.ndarray] = {}
    sample_t = sched.sample_t.tolist()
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
            pending = Measurement(t if stamp_on_arrival else sample_t[index], float(z[0]),
                                  float(z[1]), float(z[2]))
        else:
            m, pending = pending, None
            if m is not None:
                last_meas = np.array([m.x, m.y])
            out = ctrl.step(t, m)
            commands.append((out.v, out.omega))
            origin = ctrl.reference_origin  # the first measurement, or the injected t = 0
            ref_t = 0.0 if origin is None else t - origin
            rows['t'].append(t)
            rows['truth'].append(state.copy())
            rows['meas'].append(last_meas.copy())
            rows['ref'].append(ctrl.reference.position(ref_t))
            xy = out.xy()  # the floats (issue 9: no arrays per tick; np.asarray below)
            rows['est_p'].append(xy[4:6])
            rows['est_dp'].append(xy[6:8])
            rows['theta_hat'].append(out.theta_hat)
            rows['f_hat'].append(xy[8:10])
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
    """
    Compute the run's metrics from the truth, as ``core.metrics.run_metrics`` defines them.

    Over the controlling steps: from the first tick with status ``ok`` (``t = 0`` there) on.
    """
    ok = np.flatnonzero(np.asarray(res['status']) == 'ok')
    first = int(ok[0]) if len(ok) else 0
    t = np.asarray(res['t'][first:], dtype=float)
    return run_metrics(t - t[0], res['truth'][first:], res['ref'][first:],
                       res['applied_v'][-1], res['xi'][first:], res['omega'][first:],
                       steady_from_s)


def summarize(per_seed: list[dict[str, float]]) -> dict[str, Any]:
    """Return ``{'runs': per_seed, 'mean_<key>': ...}`` for every numeric key of the runs."""
    out: dict[str, Any] = {'runs': per_seed}
    if per_seed:
        for k in per_seed[0]:
            if k != 'seed' and isinstance(per_seed[0][k], (int, float)):
                out[f'mean_{k}'] = float(np.mean([r[k] for r in per_seed]))
    return out
