"""
Metrics and figures of a recorded run from the bag alone (``ipid_bag report``).

Needs ``/ground_truth`` (what the robot did), ``/reference`` (what it was asked to do, one per
controlling step, stamped ``t_apply``) and ``/ipid/u`` (every step); uses ``/ipid/alpha_index``,
``/ipid/measurement`` and ``/odom`` or ``/pose`` when present. Works on a live bag and on a
``rerun`` bag alike; in a re-run bag the ground truth is still the recorded motion.

Time ``t = 0`` is the stamp of the first ``/reference`` message (the first controlling step).
The tracking error is ``|true position interpolated at the reference stamp - reference|``.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Optional

from ipid_controller import topics as node_topics
from ipid_controller.bag.errors import BagError
from ipid_controller.bag.reader import BagReader, decode
from ipid_controller.bag.rerun import custom_data, SOURCE_KEY
from ipid_controller.bag.steps import recorded_steps, U_TOPIC
from ipid_controller.core.metrics import run_metrics
from ipid_controller.core.timebase import stamp_ns
from ipid_controller.topics import absolute, decode_reference
import numpy as np

GT_TOPIC = absolute(node_topics.GROUND_TRUTH)
REF_TOPIC = absolute(node_topics.REFERENCE)
ALPHA_TOPIC = absolute(node_topics.ALPHA_INDEX)
ODOM_TOPIC = absolute(node_topics.ODOM)
POSE_TOPIC = absolute(node_topics.POSE)
REQUIRED = (GT_TOPIC, REF_TOPIC, U_TOPIC)
DEFAULT_STEADY_FROM_S = 10.0
GAP_PERIODS = 1.5


def _read(reader: BagReader, topic: str) -> list[tuple[int, Any]]:
    """``(log_time_ns, decoded)`` of ``topic``, empty if absent."""
    if topic not in reader.topics:
        return []
    return [(m.log_time_ns, decode(m)) for m in reader.messages([topic])]


def _percentile_ms(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q) * 1e3) if len(x) else math.nan


def dropped_in(times_s: np.ndarray) -> tuple[int, float]:
    """
    Messages missing from a periodic stream: gaps over 1.5 nominal (median) periods.

    Returns
    -------
    tuple
        The number of missing messages and the nominal period (s).

    """
    t = np.sort(np.asarray(times_s, dtype=float))
    if len(t) < 3:
        return 0, math.nan
    dt = np.diff(t)
    period = float(np.median(dt))
    if not period > 0:
        return 0, period
    gaps = dt[dt > GAP_PERIODS * period]
    return int(np.sum(np.round(gaps / period) - 1)), period


def bag_series(reader: BagReader) -> dict[str, Any]:
    """
    Time series of a recorded run, in the shape of ``plots.write_figures``.

    Returns
    -------
    dict
        ``t`` (s from the first reference), ``truth`` (n, 2) interpolated at the reference
        stamps, ``ref`` (n, 2), ``meas`` (n, 2; last measurement passed, nan before),
        ``alpha_index``, ``v``, ``omega``, ``xi`` (the step of each reference), ``noise_t``,
        ``noise`` (m, 2), plus ``u_t`` (every step), ``u`` (k, 3: xi, omega, v), ``speed``
        (true speed at the last reference), ``measurement_topic``, ``t0_ns``.

    Raises
    ------
    BagError
        Naming the missing topics, or if they hold no overlapping data.

    """
    missing = [t for t in REQUIRED if t not in reader.topics]
    if missing:
        msg = (f'{reader.path} has no {", ".join(missing)}: a report needs '
               f'{", ".join(REQUIRED)} (it has {", ".join(sorted(reader.topics)) or "nothing"}).')
        raise BagError(msg)
    gt = _read(reader, GT_TOPIC)
    ref = _read(reader, REF_TOPIC)
    if len(gt) < 2 or len(ref) < 2:
        msg = (f'{reader.path}: {len(gt)} /ground_truth and {len(ref)} /reference messages; '
               'need at least 2 of each (did the controller ever run?).')
        raise BagError(msg)
    steps = recorded_steps(reader, require_measurements=False)
    gt_ns = np.array([stamp_ns(m.header.stamp) for _, m in gt], dtype=np.int64)
    order = np.argsort(gt_ns, kind='stable')
    gt_ns = gt_ns[order]
    gt_xy = np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in gt])[order]
    gt_v = np.array([m.twist.twist.linear.x for _, m in gt])[order]
    ref_ns = np.array([stamp_ns(m.header.stamp) for _, m in ref], dtype=np.int64)
    ref_log = np.array([log for log, _ in ref], dtype=np.int64)
    ref_xy = np.array([decode_reference(m) for _, m in ref])
    order = np.argsort(ref_ns, kind='stable')
    ref_ns, ref_log, ref_xy = ref_ns[order], ref_log[order], ref_xy[order]
    t0_ns = int(ref_ns[0])

    def rel(ns: np.ndarray) -> np.ndarray:
        return (np.asarray(ns, dtype=np.int64) - t0_ns) * 1e-9

    keep = (ref_ns >= gt_ns[0]) & (ref_ns <= gt_ns[-1])
    if np.count_nonzero(keep) < 2:
        msg = f'{reader.path}: /reference and /ground_truth do not overlap in time.'
        raise BagError(msg)
    ref_ns, ref_log, ref_xy = ref_ns[keep], ref_log[keep], ref_xy[keep]
    t_gt = rel(gt_ns)
    t = rel(ref_ns)
    truth = np.column_stack([np.interp(t, t_gt, gt_xy[:, 0]), np.interp(t, t_gt, gt_xy[:, 1])])
    last_gt = int(np.searchsorted(gt_ns, ref_ns[-1], side='right')) - 1

    # the step of each reference: stamp - delay (exact ns), else the nearest received u
    ticks = steps.ticks
    tick_ns = np.array([k.stamp_ns for k in ticks], dtype=np.int64)
    tick_u = np.array([k.recorded_u if k.recorded_u is not None else (math.nan,) * 3
                       for k in ticks], dtype=float).reshape(-1, 3)
    delay = steps.delay_ns or 0
    j = np.clip(np.searchsorted(tick_ns, ref_ns - delay), 0, len(tick_ns) - 1)
    exact = tick_ns[j] == ref_ns - delay
    u_at = np.where(exact[:, None], tick_u[j], math.nan)

    alpha = np.zeros(len(ref_ns))
    alpha_msgs = _read(reader, ALPHA_TOPIC)
    if alpha_msgs:
        a_log = np.array([log for log, _ in alpha_msgs], dtype=np.int64)
        a_val = np.array([m.data for _, m in alpha_msgs], dtype=float)
        k = np.clip(np.searchsorted(a_log, ref_log), 1, max(len(a_log) - 1, 1))
        k = np.minimum(k, len(a_log) - 1)
        prev = np.maximum(k - 1, 0)
        k = np.where(np.abs(a_log[prev] - ref_log) <= np.abs(a_log[k] - ref_log), prev, k)
        alpha = a_val[k]

    meas = np.full((len(ref_ns), 2), math.nan)
    seen = [(k.stamp_ns, k.measurement) for k in ticks if k.measurement is not None]
    if seen:
        m_ns = np.array([s for s, _ in seen], dtype=np.int64)
        m_xy = np.array([(m.x, m.y) for _, m in seen])
        k = np.searchsorted(m_ns, ref_ns - delay, side='right') - 1
        meas[k >= 0] = m_xy[k[k >= 0]]

    noise_t, noise = np.zeros(0), np.zeros((0, 2))
    topic = next((name for name in (ODOM_TOPIC, POSE_TOPIC) if name in reader.topics), None)
    meas_times = np.zeros(0)
    if topic == ODOM_TOPIC:
        odom = _read(reader, ODOM_TOPIC)
        o_ns = np.array([stamp_ns(m.header.stamp) for _, m in odom], dtype=np.int64)
        o_xy = np.array([(m.pose.pose.position.x, m.pose.pose.position.y)
                         for _, m in odom]).reshape(-1, 2)
        same = np.searchsorted(gt_ns, o_ns).clip(0, len(gt_ns) - 1)
        hit = gt_ns[same] == o_ns
        noise_t, noise = rel(o_ns[hit]), o_xy[hit] - gt_xy[same[hit]]
        meas_times = o_ns * 1e-9
    elif topic == POSE_TOPIC:  # no header: pair with the ground truth received closest
        pose = _read(reader, POSE_TOPIC)
        p_log = np.array([log for log, _ in pose], dtype=np.int64)
        p_xy = np.array([(m.x, m.y) for _, m in pose]).reshape(-1, 2)
        g_log = np.array([log for log, _ in gt], dtype=np.int64)[np.argsort(
            [stamp_ns(m.header.stamp) for _, m in gt], kind='stable')]
        k = np.clip(np.searchsorted(g_log, p_log), 0, len(g_log) - 1)
        noise_t, noise = rel(gt_ns[k]), p_xy - gt_xy[k]
        meas_times = p_log * 1e-9
    u_t = rel(tick_ns)
    has_u = ~np.isnan(tick_u[:, 0])
    return {
        't': t, 'truth': truth, 'ref': ref_xy, 'meas': meas, 'alpha_index': alpha,
        'xi': u_at[:, 0], 'omega': u_at[:, 1], 'v': u_at[:, 2],
        'noise_t': noise_t, 'noise': noise,
        'u_t': u_t[has_u], 'u': tick_u[has_u], 'u_ns': tick_ns[has_u],
        'ticks_measured': np.array([k.measurement is not None for k in ticks])[has_u],
        'speed': float(abs(gt_v[max(last_gt, 0)])), 'measurement_topic': topic,
        'measurement_times_s': meas_times, 'ground_truth_times_s': gt_ns * 1e-9,
        't0_ns': t0_ns, 'delay_s': delay * 1e-9, 'inferred_ticks': steps.inferred,
    }


def default_steady_from(duration_s: float) -> float:
    """10 s, or half the run when it is shorter than 20 s."""
    return min(DEFAULT_STEADY_FROM_S, 0.5 * duration_s)


def report_metrics(series: dict[str, Any], steady_from_s: Optional[float] = None
                   ) -> dict[str, Any]:
    """
    Compute the metrics of a recorded run (ipid_offline's keys plus loop statistics).

    The tracking metrics and the control effort are ``core.metrics.run_metrics``, as offline.

    Raises
    ------
    BagError
        If ``steady_from_s`` is negative or past the last controlling step.

    """
    t = series['t']
    duration = float(t[-1] - t[0])
    steady = default_steady_from(duration) if steady_from_s is None else float(steady_from_s)
    if not 0.0 <= steady <= float(t[-1]):
        msg = (f'--steady-from {steady:g} s is outside the run (0 to {float(t[-1]):.3f} s '
               'from the first controlling step).')
        raise BagError(msg)
    u_t = series['u_t']
    in_run = u_t >= -series['delay_s'] - 1e-9  # from the first controlling step on
    u = series['u'][in_run]
    stamps = u_t[in_run]
    periods = np.diff(stamps)
    tracking = run_metrics(t, series['truth'], series['ref'], series['speed'], u[:, 0],
                           u[:, 1], steady)
    dropped, period = dropped_in(series['measurement_times_s'])
    dropped_gt, _ = dropped_in(series['ground_truth_times_s'])
    measured = series['ticks_measured'][in_run]
    return {
        **tracking,
        'rate_hz': float((len(stamps) - 1) / (stamps[-1] - stamps[0])) if len(stamps) > 2
        else math.nan,
        'period_p50_ms': _percentile_ms(periods, 50),
        'period_p99_ms': _percentile_ms(periods, 99),
        'period_max_ms': float(np.max(periods) * 1e3) if len(periods) else math.nan,
        'ticks': int(len(stamps)),
        'ticks_without_measurement': int(np.count_nonzero(~measured)),
        'dropped_messages': dropped,
        'dropped_ground_truth': dropped_gt,
        'measurement_period_ms': period * 1e3,
        'duration_s': duration,
        'steady_from_s': steady,
    }


def write_report(bag: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None,
                 steady_from_s: Optional[float] = None, figures: bool = True,
                 force: bool = False) -> tuple[Path, dict[str, Any]]:
    """
    Write ``metrics.json`` and the figures of the bag ``bag`` into ``out_dir``.

    Parameters
    ----------
    bag : str or Path
        Bag directory (or ``.mcap`` file); never modified.
    out_dir : str or Path, optional
        Output directory (default: ``BAG_report`` next to the bag); created if needed. It
        may not be inside the bag, nor hold an earlier ``metrics.json`` unless ``force``.
    steady_from_s : float, optional
        Start of the steady-state window (s from the first reference); default 10 s or half
        the run if shorter.
    figures : bool
        Also write the PNG figures.
    force : bool
        Replace an earlier report in ``out_dir``.

    Returns
    -------
    tuple
        The output directory and the metrics document.

    Raises
    ------
    BagError
        For a bad bag, a bag without the needed topics, or a bad output directory.

    """
    bag = Path(bag)
    with BagReader(bag) as reader:
        series = bag_series(reader)
        custom = custom_data(bag) if bag.is_dir() else {}
    out = Path(out_dir) if out_dir is not None else bag.with_name(bag.name + '_report')
    root = (bag if bag.is_dir() else bag.parent).resolve()
    if bag.is_dir() and (out.resolve() == root or root in out.resolve().parents):
        msg = f'{out} is inside the bag {bag}: the input is never modified.'
        raise BagError(msg)
    if out.exists() and not out.is_dir():
        msg = f'{out} exists and is not a directory.'
        raise BagError(msg)
    if (out / 'metrics.json').exists() and not force:
        msg = f'{out} holds an earlier report (metrics.json), not replacing it (--force does).'
        raise BagError(msg)
    run = report_metrics(series, steady_from_s)
    from ipid_controller.core.closed_loop import summarize

    doc = {'bag': str(bag), 'rerun_of': custom.get(SOURCE_KEY),
           'measurement_topic': series['measurement_topic'],
           'inferred_ticks': series['inferred_ticks'],
           'duration_s': run['duration_s'], 'steady_from_s': run['steady_from_s'],
           **summarize([run])}
    try:
        out.mkdir(parents=True, exist_ok=True)
        if figures:
            from ipid_controller.plots import write_figures

            stab = bool(np.ptp(series['ref'], axis=0).max() < 1e-12)
            label = f'{bag.name}' + (' (re-run)' if doc['rerun_of'] else '')
            write_figures(series, out, title=label, stabilization=stab)
        (out / 'metrics.json').write_text(json.dumps(doc, indent=2, default=_json_default)
                                          + '\n', encoding='utf-8')
    except OSError as exc:
        msg = f'cannot write the report into {out}: {exc.strerror or exc}.'
        raise BagError(msg) from None
    return out, doc


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f'{type(value).__name__} is not JSON serializable')


__all__ = ['bag_series', 'default_steady_from', 'dropped_in', 'report_metrics', 'write_report']
