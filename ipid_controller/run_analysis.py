"""
The analysis of an ``ipid_run`` (no ROS): live metrics from its bag, the offline prediction.

- ``rec_from_bag``: the rows of the recorded run (ground truth, reference, ``ipid/u``,
  ``ipid/measurement``, ``odom``) with the recorder's receive times;
- ``live_metrics``: the metrics of ``core.metrics`` over the run, plus the control rate, the
  period jitter and stalls, and the latencies (transport, command, measurement age, loop);
- ``loop_model_from``: the offline ``LoopModel`` fitted to those latencies and that jitter;
- ``offline_prediction``: the offline loop for the same scenario and seeds with that model;
- ``metrics_document`` and ``format_report``: ``metrics.json`` and the table printed at the end.

``ipid_controller.run`` (orchestration) and ``ipid_controller.run_ros`` (the ROS side) use it;
it imports neither.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

from ipid_controller import topics
from ipid_controller.core.closed_loop import LoopModel, metrics, run_closed_loop, summarize
from ipid_controller.core.metrics import METRIC_KEYS, run_metrics
import numpy as np

#: A period longer than nominal by more than this is a stall (s).
STALL_EXCESS_S = 0.003
#: Topics ``rec_from_bag`` reads.
BAG_TOPICS = tuple(topics.absolute(t) for t in (
    topics.GROUND_TRUTH, topics.REFERENCE, topics.U, topics.MEASUREMENT, topics.ODOM))


class RunError(RuntimeError):
    """
    A run that failed (a node died, no data came, a domain in use): ``ipid_run`` exits 1.

    The message is the one line shown to the user. Bad input is a ``core.errors.ConfigError``
    (exit 2).
    """


def _percentiles(x: Sequence[float]) -> dict[str, float]:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return {'p50': math.nan, 'p99': math.nan, 'max': math.nan}
    return {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
            'max': float(np.max(a))}


def live_metrics(rec: Mapping[str, Sequence], t_start: float, duration_s: float,
                 steady_from_s: float, rate_hz: float, stamp_is_sample: bool = True
                 ) -> dict[str, Any]:
    """
    Metrics of a live run from its recorded rows (``rec_from_bag``).

    Parameters
    ----------
    rec : dict
        ``gt`` rows (stamp, x, y, v, theta), ``ref`` rows (stamp, x, y), ``u`` rows (stamp, recv,
        xi, omega, v), ``meas`` rows (stamp, t_step, x, y), ``odom`` rows (stamp, recv, x, y).
    t_start : float
        Time of the first measurement passed to the controller (s): t = 0 of the run.
    duration_s, steady_from_s : float
        Analysis window ``[0, duration_s]`` and start of the steady-state window (s).
    rate_hz : float
        Nominal control rate (Hz).
    stamp_is_sample : bool
        The measurement stamps are the sample times (Odometry header, Pose2D source
        timestamp); else they are receive times and the median transport is added to the
        loop latency.

    Returns
    -------
    dict
        ``rmse_m``, ``max_error_m``, ``final_error_m``, ``final_speed_mps`` and
        ``control_effort`` (``core.metrics.run_metrics`` over the references in the window,
        t from ``t_start``), ``rate_hz``, ``period_s`` and ``jitter_s`` percentiles,
        ``stalls``, ``latency_s`` (``transport``, ``command``, ``measurement_age``, ``loop``)
        percentiles, sample counts.

    Raises
    ------
    RunError
        Without ground truth or references, or if they do not overlap in time.

    """
    gt = np.asarray(rec['gt'], dtype=float).reshape(-1, 5)
    ref = np.asarray(rec['ref'], dtype=float).reshape(-1, 3)
    u = np.asarray(rec['u'], dtype=float).reshape(-1, 5)
    meas = np.asarray(rec['meas'], dtype=float).reshape(-1, 4)[:, :2]
    odom = np.asarray(rec['odom'], dtype=float).reshape(-1, 4)[:, :2]
    t_end = t_start + duration_s
    if len(gt) < 2 or len(ref) < 2:
        raise RunError('no ground truth or reference received: the loop never ran')
    order = np.argsort(gt[:, 0])
    gt = gt[order]
    ref = ref[(ref[:, 0] >= gt[0, 0]) & (ref[:, 0] <= min(gt[-1, 0], t_end + 1e-9))]
    if len(ref) < 2:
        raise RunError('reference and ground truth do not overlap in time')
    truth = np.column_stack([np.interp(ref[:, 0], gt[:, 0], gt[:, 1]),
                             np.interp(ref[:, 0], gt[:, 0], gt[:, 2])])
    gt_in = gt[gt[:, 0] <= t_end + 1e-9]
    u_in = u[(u[:, 0] >= t_start) & (u[:, 0] <= t_end + 1e-9)]
    final_speed = gt_in[-1, 3] if len(gt_in) else math.nan
    tracking = run_metrics(ref[:, 0] - t_start, truth, ref[:, 1:3], final_speed,
                           u_in[:, 2], u_in[:, 3], steady_from_s)
    stamps = np.sort(u_in[:, 0])
    periods = np.diff(stamps)
    ts = 1.0 / rate_hz
    achieved = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 else 0.0
    in_win = (odom[:, 0] >= t_start) & (odom[:, 0] <= t_end)
    transport = odom[in_win, 1] - odom[in_win, 0]
    transport_p50 = float(np.median(transport)) if len(transport) else 0.0
    meas = meas[(meas[:, 0] >= t_start) & (meas[:, 0] <= t_end)]
    # ipid/measurement z is the step time relative to the controller's integer time origin
    origin = np.round(meas[:, 0] - meas[:, 1])
    step_abs = meas[:, 1] + origin
    age = step_abs - meas[:, 0]
    loop: Any = []
    if len(u_in) and len(meas):
        order_u = np.argsort(u_in[:, 0])
        us, ur = u_in[order_u, 0], u_in[order_u, 1]
        j = np.clip(np.searchsorted(us, step_abs), 1, len(us) - 1)
        j = np.where(np.abs(us[j - 1] - step_abs) < np.abs(us[j] - step_abs), j - 1, j)
        hit = np.abs(us[j] - step_abs) < 1e-5
        extra = 0.0 if stamp_is_sample else transport_p50
        loop = (ur[j] - meas[:, 0] + extra)[hit]
    stalled = periods > ts + STALL_EXCESS_S
    return {
        **tracking,
        'rate_hz': float(achieved),
        'period_s': _percentiles(periods),
        'jitter_s': _percentiles(np.abs(periods - ts)),
        'stalls': int(np.sum(stalled)),
        'stall_mean_excess_s': float(np.mean(periods[stalled] - ts)) if np.any(stalled) else 0.0,
        'latency_s': {
            'transport': _percentiles(transport),
            'command': _percentiles(u_in[:, 1] - u_in[:, 0]),
            'measurement_age': _percentiles(age),
            'loop': _percentiles(loop),
        },
        'samples': {'ground_truth': int(len(gt)), 'reference': int(len(ref)),
                    'u': int(len(u_in)), 'measurement': int(len(meas))},
    }


def loop_model_from(live: Mapping[str, Any]) -> LoopModel:
    """
    Fit the offline ``LoopModel`` to the latency, jitter and stalls the live loop had.

    ``transport_s`` and ``cmd_latency_s`` are the medians of the measured transport (sim ->
    another process) and command (step -> Twist at another process) latencies. The offline
    jitter is half-normal with scale ``jitter_s`` (median ``0.674 jitter_s``), fitted to the
    median period jitter; periods longer than nominal by more than ``STALL_EXCESS_S`` are
    stalls, uniform on ``[0, stall_max_s]`` with the measured frequency and twice the mean
    excess. A value that is not finite and positive is 0.
    """
    lat = live['latency_s']
    jit = live['jitter_s']['p50']
    n = max(live['samples']['u'] - 1, 1)
    stall_prob = min(live['stalls'] / n, 0.5)
    stall_max = 2.0 * live['stall_mean_excess_s'] if live['stalls'] else 0.0

    def ok(x: float) -> float:
        return float(x) if math.isfinite(x) and x > 0 else 0.0
    return LoopModel(transport_s=ok(lat['transport']['p50']),
                     cmd_latency_s=ok(lat['command']['p50']),
                     jitter_s=ok(jit / 0.674), stall_prob=ok(stall_prob),
                     stall_max_s=ok(stall_max))


def rec_from_bag(bag: Path) -> dict[str, list]:
    """
    Return the rows ``live_metrics`` needs, from the bag the recorder wrote.

    Receive times are the recorder's (the bag's log times, on its node clock); ``odom`` and
    ``ipid/u`` are received by another process, as the simulator and the controller see them.

    Raises
    ------
    RunError
        If the bag cannot be read (the run failed: the recorder wrote it).

    """
    from ipid_controller.bag.errors import BagError

    try:
        return _rows(bag)
    except BagError as exc:
        raise RunError(f'the bag of the run cannot be read: {exc}') from None


def _rows(bag: Path) -> dict[str, list]:
    from ipid_controller.bag.reader import BagReader, decode

    gt_topic, odom_topic, ref_topic, u_topic = (
        topics.absolute(t) for t in (topics.GROUND_TRUTH, topics.ODOM, topics.REFERENCE,
                                     topics.U))
    rec: dict[str, list] = {k: [] for k in ('gt', 'ref', 'u', 'meas', 'odom')}
    with BagReader(bag) as reader:
        wanted = [t for t in BAG_TOPICS if t in reader.topics]
        for m in reader.messages(wanted):
            msg = decode(m)
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            recv = m.log_time_ns * 1e-9
            if m.topic == gt_topic:
                x, y, theta, v = topics.decode_odometry(msg)
                rec['gt'].append((stamp, x, y, v, theta))
            elif m.topic == odom_topic:
                x, y, _theta, _v = topics.decode_odometry(msg)
                rec['odom'].append((stamp, recv, x, y))
            elif m.topic == ref_topic:
                rec['ref'].append((stamp, *topics.decode_reference(msg)))
            elif m.topic == u_topic:
                rec['u'].append((stamp, recv, *topics.decode_u(msg)))
            else:
                x, y, t_step = topics.decode_measurement(msg)
                rec['meas'].append((stamp, t_step, x, y))
    return rec


def offline_prediction(ctrl_flat: Mapping[str, Any], sim_params: Mapping[str, Any],
                       duration_s: float, steady_from_s: float, seed: int, n_seeds: int,
                       loop: LoopModel, stamp_on_arrival: bool, rate_hz: float
                       ) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    Run the offline loop for seeds ``seed .. seed + n_seeds - 1`` with the live loop's model.

    Returns
    -------
    offline : dict
        The metrics of the first seed (the live run's) plus ``rate_hz`` (nominal).
    offline_seeds : dict
        ``seeds`` (per seed metrics), ``mean_rmse_m`` and ``std_rmse_m`` over them.

    """
    runs = []
    for k in range(n_seeds):
        res = run_closed_loop(ctrl_flat, sim_params, duration_s=duration_s, seed=seed + k,
                              loop=loop, stamp_on_arrival=stamp_on_arrival)
        runs.append({'seed': seed + k, **metrics(res, steady_from_s=steady_from_s)})
    offline = dict(runs[0])
    offline.pop('seed')
    offline['rate_hz'] = float(rate_hz)
    rmses = np.array([r['rmse_m'] for r in runs])
    offline_seeds = {'seeds': runs, 'mean_rmse_m': float(np.mean(rmses)),
                     'std_rmse_m': float(np.std(rmses))}
    return offline, offline_seeds


def metrics_document(scenario: str, preset: str, duration_s: float, steady_from_s: float,
                     seed: int, live: Mapping[str, Any], offline: Mapping[str, Any],
                     offline_seeds: Mapping[str, Any], loop: LoopModel, domain_id: int
                     ) -> dict[str, Any]:
    """
    Return the ``metrics.json`` of a run.

    The keys of ``ipid_offline``'s (``runs`` with the live figures per seed, ``mean_*``,
    ``loop``), then the live run's own: ``live``, ``offline``, ``offline_seeds``, the
    live/offline ratios, rate, jitter, latencies and the domain.
    """
    run = {'seed': seed, **{k: live[k] for k in METRIC_KEYS}, 'live': dict(live),
           'offline': dict(offline)}
    ratio = live['rmse_m'] / offline['rmse_m'] if offline['rmse_m'] > 0 else None
    doc = {
        'scenario': scenario, 'controller': preset, 'duration_s': duration_s,
        'steady_from_s': steady_from_s,
        'loop': {f: getattr(loop, f) for f in loop.__dataclass_fields__},
        **summarize([{k: run[k] for k in ('seed',) + METRIC_KEYS}]),
        'live': {k: live[k] for k in METRIC_KEYS},
        'offline': dict(offline),
        'offline_seeds': dict(offline_seeds),
        'live_over_offline_rmse': ratio,
        'live_over_offline_mean_rmse': live['rmse_m'] / offline_seeds['mean_rmse_m'],
        'rate_hz': live['rate_hz'],
        'jitter_p50_s': live['jitter_s']['p50'],
        'jitter_p99_s': live['jitter_s']['p99'],
        'latency_s': live['latency_s'],
        'domain_id': domain_id,
    }
    doc['runs'] = [run]
    return doc


def _fmt(x: Any) -> str:
    return f'{x:.4f}' if isinstance(x, float) else str(x)


def format_report(live: Mapping[str, Any], offline: Mapping[str, Any], loop: LoopModel,
                  offline_seeds: Optional[Mapping[str, Any]] = None) -> str:
    """Format the side-by-side table printed at the end of a run."""
    rows = ['                      live      offline']
    for k in METRIC_KEYS:
        rows.append(f'{k:<18} {_fmt(live[k]):>9} {_fmt(offline[k]):>12}')
    ratio = live['rmse_m'] / offline['rmse_m'] if offline['rmse_m'] > 0 else math.inf
    lat = live['latency_s']
    ms = 1e3
    rows += [
        f'live/offline RMSE   {ratio:.3f} (same seed)',
        f'control rate        {live["rate_hz"]:.2f} Hz  (period jitter p50 '
        f'{live["jitter_s"]["p50"] * ms:.3f} ms, p99 {live["jitter_s"]["p99"] * ms:.3f} ms, '
        f'max period {live["period_s"]["max"] * ms:.1f} ms)',
        f'latency p50/p99     transport {lat["transport"]["p50"] * ms:.2f}/'
        f'{lat["transport"]["p99"] * ms:.2f} ms, command {lat["command"]["p50"] * ms:.2f}/'
        f'{lat["command"]["p99"] * ms:.2f} ms, sim->ctrl->sim {lat["loop"]["p50"] * ms:.2f}/'
        f'{lat["loop"]["p99"] * ms:.2f} ms',
        f'offline loop model  transport {loop.transport_s * ms:.2f} ms, command '
        f'{loop.cmd_latency_s * ms:.2f} ms, jitter {loop.jitter_s * ms:.3f} ms, stalls '
        f'{loop.stall_prob:.4f} x {loop.stall_max_s * ms:.1f} ms',
    ]
    if offline_seeds is not None and len(offline_seeds['seeds']) > 1:
        n = len(offline_seeds['seeds'])
        mean = offline_seeds['mean_rmse_m']
        rows.insert(7, f'offline rmse_m over {n} seeds: {mean:.4f} +- '
                       f'{offline_seeds["std_rmse_m"]:.4f} '
                       f'(live/mean {live["rmse_m"] / mean:.3f})')
    return '\n'.join(rows)
