"""
Batch engine: the offline closed loop for many runs at once, vectorised over runs.

``run_batch(runs, duration_s)`` returns, for every ``BatchRun`` (controller and simulator
parameters, seed, ``LoopModel``, preset), the same time series as ``run_closed_loop`` of that
run, within float rounding (the tests hold every series to 1e-9 of the streaming loop). Runs
may differ in any value (seeds, gains, ``observer.q_f``, delays, loop model, fault scales
and the actuator lag, limits, use of F); runs that differ in structure (law, alpha or
heading mode, goal hold, automatic noise estimate, reference) are split into groups, each
group run vectorised.

How: each state quantity of the streaming ``Controller`` (observer state and covariance,
heading, v, goal hold, input histories, noise-variance window, timeout and restart flags) and
of the ``Unicycle`` is an array over runs, and each tick applies the streaming step's
arithmetic to all runs at once, with masks where the step branches (waiting, timeout,
measurement rejected by the gate or invalid, observer restart after ``max_rejects``,
restart after a non-finite command, goal hold in and out, static reference gains). The events
between two ticks (command applied, sample, arrival) come from ``schedule.build_schedule``,
the function the streaming loop uses too, and are handled slot by slot in the same order.
When every run of a group has the same schedule (the default: runs of other seeds differ only
in their noise draws) and every run pushes its input at every tick, their input histories have
one set of change times: the pieces of a propagation are then found once, from run 0's history
in floats (``_pieces_same``), and propagated over with a shared h (a float times an array
rounds as that array of the float does); the general path with per-run pieces stays for the
rest (jitter, stalls, drops, faults that part the runs, restarts).

Both estimators are vectorised: the observer (Kalman filter with delay prediction, innovation
gate and restart, the median-based noise-variance estimate), written out entry by entry in the
order of the scalar ``AxisObserver``, and the paper's algebraic chain (stamped resampling onto
the grid, the Jacobi differentiator window, eq. (19)). The three heading modes: ``velocity``,
``fused`` and ``adaptive`` (``_AdaptiveHeadings`` mirrors ``heading.AdaptiveHeading`` method
by method: the state ``[theta, g, b, L]`` with the actuator lag, its covariance entry by entry
in the scalar updates' order, the learning order (L first, g and b once L settles), L neither
used nor learned at a goal, the rest bias; with the controller's latency ``delay.command_s +
L`` while the reference moves (``t_apply`` per run, the reference looked up there), the
compensation ``v / s``, ``(omega - b) / g``, the ``sent`` history (since issue 8's lag row
every push is at ``t_now + delay.command_s``, so it keeps the other histories' change times,
``H_t``), the inputs through the first-order lag of L
(``_lag_push``), the lag from the speed (``_LagIdentifiers``), and ``heading.use_measured``).
The simulator's faults, actuator lag included (the sub-steps of ``Unicycle._advance_lagged``).
A measurement is stamped with its sample or its arrival time as ``run_closed_loop`` stamps it.
The reference is evaluated on arrays as the step's scalar ``evaluate_xy`` computes it
(``_evaluate``: the waypoints' cube). So far the batch runs have come out bit-identical to the
streaming ones, or within a few ulps (1e-14 at a waypoints stop). When ``heading.py`` or the
step changes, mirror it here: ``test_batch.py`` compares both engines run by run.

Refused (``BatchUnsupported``, a ``ConfigError``; ``run_many`` then runs those runs on
``run_closed_loop`` and says why): an injected reference (``BatchRun.reference``) or one
awaiting a path, any controller or simulator parameter this engine does not know set away
from its default (a feature added after it), and ``delay.command_s + timeouts.measurement_s``
(+ the adaptive heading's largest lag, 0.3 s) reaching the input history's horizon (2 s,
where its pruning would show).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import repeat
import math
from typing import Any, Callable, Mapping, Optional, Sequence

import numpy as np

from .alpha import ALPHA_MATRICES
from .closed_loop import LoopModel, run_closed_loop, sim_from_params, stamps_on_arrival
from .controller import Controller, ControllerConfig
from .errors import ConfigError
from .heading import AdaptiveHeading, LAG_TAUS, LagIdentifier
from .observer import AxisObserver, InputHistory, NoiseEstimator, SNAP_S
from .params import CONTROLLER_PARAMS, REFERENCE_PARAMS, SIM_PARAMS, validate
from .references import Reference, Waypoints
from .schedule import APPLY, ARRIVE, build_schedule, SAMPLE, TICK

# the parameters this engine implements; any other set away from its default is refused
KNOWN_CONTROLLER = frozenset((
    'rate_hz', 'controller.law', 'controller.use_f', 'gains.k1', 'gains.k2',
    'gains.static_k1', 'gains.static_k2', 'hold.enabled', 'hold.tolerance_in_m',
    'hold.tolerance_out_m', 'kanayama.kx', 'kanayama.ky', 'kanayama.ktheta', 'estimator.type',
    'estimator.window_s', 'estimator.f_window_s', 'estimator.jacobi_alpha',
    'estimator.jacobi_beta', 'estimator.n_trunc', 'observer.meas_std', 'observer.meas_std_auto',
    'observer.q_f', 'observer.q_f_static', 'observer.q_v', 'observer.gate_sigma',
    'heading.mode', 'heading.gain', 'heading.v_min', 'heading.initial', 'heading.compensate',
    'heading.dir_std', 'heading.vel_std', 'heading.q_theta', 'heading.q_gain', 'heading.q_bias',
    'heading.gain_std0', 'heading.bias_std0', 'heading.speed_window_s', 'heading.use_measured',
    'heading.measured_std', 'heading.actuator_lag_s', 'heading.lag_std0', 'heading.q_lag',
    'heading.lag_source', 'heading.lag_samples', 'heading.lag_forget_s',
    'heading.lag_turn_max', 'alpha.mode',
    'alpha.v_min', 'limits.v_max', 'limits.omega_max', 'limits.xi_max',
    'limits.max_abs_position', 'timeouts.measurement_s', 'delay.command_s'))
KNOWN_SIM = frozenset((
    'rate_hz', 'initial_pose', 'noise.snr_db', 'noise.signal_power', 'noise.std',
    'noise.theta_std', 'noise.enabled', 'noise.seed', 'cmd_timeout_s', 'limits.v_max',
    'limits.omega_max', 'fault.v_scale', 'fault.omega_scale', 'fault.omega_bias', 'fault.lag_s',
    'publish_clock', 'paused', 'time_scale'))
# structure: runs that differ here are run in separate groups
STRUCTURE = ('estimator.type', 'controller.law', 'alpha.mode', 'heading.mode',
             'hold.enabled', 'observer.meas_std_auto', 'heading.use_measured',
             'heading.lag_samples')
HEADING_MODES = ('fused', 'velocity', 'adaptive')
ALGEBRAIC_DESIGN = ('rate_hz', 'estimator.window_s', 'estimator.f_window_s',
                    'estimator.jacobi_alpha', 'estimator.jacobi_beta', 'estimator.n_trunc')
STATUS = ('ok', 'waiting', 'timeout', 'reset')
MAX_GROUP = 640  # runs per vectorised group (memory grows linearly: about 0.5 GB at 360)
#: run_many sends a group of fewer runs to the streaming loop: the same results (test_batch), and
#: cheaper there (a tick of the engine costs about 300 us whatever the group's size, one
#: streaming run about 55 us; idle 2-core Xeon, 20 s tracking: 1 run 0.64 CPU s batch against
#: 0.14 streaming, 4 runs 0.74 / 0.45, 6 runs 0.57 / 0.66)
MIN_BATCH = 5
CK_MIN = 6  # pieces in one propagation from which the observer resumes from checkpoints
_OK, _WAITING, _TIMEOUT, _RESET = range(4)


class BatchUnsupported(ConfigError):
    """A run uses a feature the batch engine does not implement (use ``run_closed_loop``)."""


@dataclass(frozen=True)
class BatchRun:
    """One run: the arguments ``run_closed_loop`` takes for it."""

    controller: Mapping[str, Any]
    sim: Mapping[str, Any]
    seed: int = 0
    loop: LoopModel = LoopModel()
    preset: Optional[str] = None
    stamp_on_arrival: Optional[bool] = None  # None: from the sections, as run_closed_loop
    reference: Optional[Reference] = None  # injected (issue 12): refused, streaming loop


def stream_run(run: BatchRun, duration_s: float) -> dict[str, np.ndarray]:
    """Run ``run`` on the streaming loop (``run_closed_loop``): the fallback of ``run_many``."""
    return run_closed_loop(run.controller, run.sim, duration_s, run.seed, run.loop,
                           preset=run.preset, stamp_on_arrival=run.stamp_on_arrival,
                           reference=run.reference)


def _stream_job(job: tuple) -> dict[str, np.ndarray]:
    return stream_run(*job)


@dataclass
class _Prepared:
    config: ControllerConfig
    sim: dict[str, Any]
    noise: Any
    key: tuple
    on_arrival: bool


def _prepare(run: BatchRun, cache: Optional[dict] = None) -> _Prepared:
    """
    Validate one run and check that the engine supports it (raises ``BatchUnsupported``).

    ``cache`` (a dict kept over one call's runs): runs given the same section objects, preset
    and stamping share one ``_Prepared`` (validated once; nothing in it depends on the seed,
    ``noise`` is read for its parameters only, the draws come from the schedule).
    """
    if cache is not None:
        key = (id(run.controller), id(run.sim), run.preset, run.stamp_on_arrival,
               run.reference is None)
        hit = cache.get(key)
        if hit is not None and hit[0] is run.controller and hit[1] is run.sim:
            return hit[2]
        out = _prepare(run)
        cache[key] = (run.controller, run.sim, out)
        return out
    config = ControllerConfig.from_params(run.controller, preset=run.preset)
    _model, noise, sp = sim_from_params(run.sim, seed=run.seed)
    on_arrival = (stamps_on_arrival(run.controller, sp['publish_clock'])
                  if run.stamp_on_arrival is None else bool(run.stamp_on_arrival))
    c = config.values
    if run.reference is not None:
        raise BatchUnsupported('batch engine: an injected reference is not supported')
    if getattr(config.reference, 'awaiting', False):
        raise BatchUnsupported('batch engine: a reference awaiting a path is not supported')
    if c['heading.mode'] not in HEADING_MODES:
        raise BatchUnsupported(f'batch engine: heading.mode {c["heading.mode"]!r} is not '
                               f'supported (only {", ".join(HEADING_MODES)})')
    for spec in CONTROLLER_PARAMS:
        if spec.name not in KNOWN_CONTROLLER and c[spec.name] != spec.default:
            raise BatchUnsupported(f'batch engine: controller parameter {spec.name} is not '
                                   'supported away from its default')
    for spec in SIM_PARAMS:
        if spec.name not in KNOWN_SIM and sp[spec.name] != spec.default:
            raise BatchUnsupported(f'batch engine: simulator parameter {spec.name} is not '
                                   'supported away from its default')
    horizon = InputHistory().horizon_s
    lag_max = AdaptiveHeading().lag_max if c['heading.mode'] == 'adaptive' else 0.0
    if c['delay.command_s'] + lag_max + c['timeouts.measurement_s'] >= horizon:
        raise BatchUnsupported('batch engine: delay.command_s + timeouts.measurement_s (+ the '
                               f"adaptive heading's largest lag, {lag_max} s) must be < "
                               f'{horizon} s (the input history horizon)')
    ref = validate({k: v for k, v in dict(run.controller).items()
                    if k.startswith('reference.')}, REFERENCE_PARAMS)
    ref_key = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in ref.items()))
    key = tuple(c[k] for k in STRUCTURE) + (ref_key,)
    if c['estimator.type'] == 'algebraic':  # the window lengths set the array shapes
        key += tuple(c[k] for k in ALGEBRAIC_DESIGN)
    return _Prepared(config=config, sim=sp, noise=noise, key=key, on_arrival=on_arrival)


def check_supported(runs: Sequence[BatchRun]) -> None:
    """Raise ``BatchUnsupported`` (or ``ConfigError``) if any run cannot go through the engine."""
    cache: dict = {}
    for r in runs:
        _prepare(r, cache)


def run_batch(runs: Sequence[BatchRun], duration_s: float = 20.0
              ) -> list[dict[str, np.ndarray]]:
    """Run every run; return their time series in order (the keys of ``run_closed_loop``)."""
    if not duration_s > 0:
        raise ConfigError(f'duration must be > 0, got {duration_s!r}')
    cache: dict = {}
    return _run_prepared(runs, [_prepare(r, cache) for r in runs], duration_s)


def _run_prepared(runs: Sequence[BatchRun], prepared: list[_Prepared], duration_s: float
                  ) -> list[dict[str, np.ndarray]]:
    groups: dict[tuple, list[int]] = {}
    for i, p in enumerate(prepared):
        groups.setdefault(p.key, []).append(i)
    out: list[Optional[dict[str, np.ndarray]]] = [None] * len(runs)
    schedules: dict[tuple, Any] = {}  # runs of one seed and loop model share their schedule
    for idx_all in groups.values():
        for c in range(0, len(idx_all), MAX_GROUP):
            idx = idx_all[c:c + MAX_GROUP]
            res = _Group([runs[i] for i in idx], [prepared[i] for i in idx], duration_s,
                         schedules).run()
            for i, r in zip(idx, res):
                out[i] = r
    return out  # type: ignore[return-value]


def run_many(runs: Sequence[BatchRun], duration_s: float = 20.0,
             log: Optional[Callable[[str], None]] = None,
             map_fn: Optional[Callable] = None) -> list[dict[str, np.ndarray]]:
    """
    Run every run: through the batch engine where supported, else ``run_closed_loop``.

    Runs the engine would group in fewer than ``MIN_BATCH`` (of the same structure) go to
    ``run_closed_loop`` as well: the same results, cheaper there. ``log`` (e.g. ``print``
    to stderr) is told once per reason why runs fall back to the streaming loop (not for the
    small groups). ``map_fn`` (e.g. a ``multiprocessing.Pool``'s ``map``) runs those
    fallback runs; default: one after the other here. Results come back in the order of
    ``runs``.
    """
    if not duration_s > 0:
        raise ConfigError(f'duration must be > 0, got {duration_s!r}')
    fast, prepared, slow = [], [], []
    reasons: dict[str, int] = {}
    cache: dict = {}
    for i, r in enumerate(runs):
        try:
            prepared.append(_prepare(r, cache))
            fast.append(i)
        except BatchUnsupported as exc:
            slow.append(i)
            reasons[str(exc)] = reasons.get(str(exc), 0) + 1
    sizes: dict[tuple, int] = {}
    for p in prepared:
        sizes[p.key] = sizes.get(p.key, 0) + 1
    if any(c < MIN_BATCH for c in sizes.values()):  # small groups: the streaming loop
        keep = [sizes[p.key] >= MIN_BATCH for p in prepared]
        slow = sorted(slow + [i for i, k in zip(fast, keep) if not k])
        prepared = [p for p, k in zip(prepared, keep) if k]
        fast = [i for i, k in zip(fast, keep) if k]
    if log is not None:
        for why, count in reasons.items():
            log(f'{why}: {count} run(s) on the streaming loop')
    out: list[Optional[dict[str, np.ndarray]]] = [None] * len(runs)
    if fast:
        for i, res in zip(fast, _run_prepared([runs[i] for i in fast], prepared, duration_s)):
            out[i] = res
    if slow:
        mapper = map_fn if map_fn is not None else map
        for i, res in zip(slow, mapper(_stream_job, [(runs[i], duration_s) for i in slow])):
            out[i] = res
    return out  # type: ignore[return-value]


# reductions along an axis as the ufuncs' own (ndarray.any/all/sum wrap them in Python)
_or_rows, _and_rows, _add_rows = np.logical_or.reduce, np.logical_and.reduce, np.add.reduce
_min_rows, _max_rows = np.minimum.reduce, np.maximum.reduce


def _any(m: np.ndarray) -> bool:
    """``m.any()`` of a boolean array (``count_nonzero`` is the cheaper call)."""
    return _count(m) > 0


def _all(m: np.ndarray) -> bool:
    """``m.all()`` of a boolean array."""
    return _count(m) == m.size


try:  # the C function itself (np.count_nonzero wraps it in Python: a third of its cost)
    from numpy._core.multiarray import count_nonzero as _count
except ImportError:  # pragma: no cover - numpy < 2
    _count = np.count_nonzero
_AXES = np.arange(2)  # the x and y columns of a flat (run, position, axis) index
# the covariance step's terms as rows of (6, n, 2) arrays (see _Group._cov_step)
_Q_DIV = np.array([20.0, 8.0, 6.0, 3.0, 2.0, 1.0])[:, None, None]
_QV_AT = np.array([0, 1, 3])
_M_H, _M_C = np.array([1, 3, 4, 4, 5]), np.array([2, 4, 5])
_N_H = np.array([1, 2, 6, 4, 6, 6])
_K_K, _K_P = np.array([0, 0, 0, 1, 1, 2]), np.array([0, 1, 2, 1, 2, 2])


_WIN_N = 6  # pieces computed at once by _Group._pieces
_ONE_I = np.array(1)  # (a 0-d operand: cheaper than the int, the same sum)
_WIN = np.arange(_WIN_N)[:, None]


class _Pieces:
    """
    The pieces ``(h, j)`` of ``_Group._pieces``: a sequence of pairs of (n,) arrays.

    Held as two (pieces, n) arrays ``h`` and ``j`` whose rows are the pairs (the pairs are
    made only when iterated or indexed). Pieces every run shares (``_Group._pieces``' uniform
    case) are held as Python lists ``hf`` (floats) and ``jf`` (ints), the arrays made from
    them only when asked for (a float times an array rounds as that array of the float does).
    ``lo``: the search pointer the pieces start from (the first change after their start, or
    after ``start + SNAP_S`` for the observer's, ``_Group._obs_pieces``).
    """

    __slots__ = ('_h', '_j', 'hf', 'jf', 'n', 'lo')

    def __init__(self, hs: list, js: list, n: int = 0, hf: Optional[list] = None,
                 jf: Optional[list] = None, lo: Any = None) -> None:
        self.hf, self.jf, self.n, self.lo = hf, jf, n, lo
        if hf is not None:
            self._h = self._j = None
        elif len(hs) == 1:
            self._h, self._j = hs[0], js[0]
        elif hs:
            self._h, self._j = np.concatenate(hs), np.concatenate(js)
        else:
            self._h = self._j = np.zeros((0, 0))

    @property
    def h(self) -> np.ndarray:
        if self._h is None:
            self._h = np.empty((len(self.hf), self.n))
            self._h[...] = np.array(self.hf)[:, None]
        return self._h

    @property
    def j(self) -> np.ndarray:
        if self._j is None:
            self._j = np.empty((len(self.jf), self.n), dtype=np.int64)
            self._j[...] = np.array(self.jf, dtype=np.int64)[:, None]
        return self._j

    def __len__(self) -> int:
        return len(self.hf) if self.hf is not None else len(self._h)

    def __iter__(self):
        return zip(self.h, self.j)

    def __getitem__(self, i: int) -> tuple:
        return self.h[i], self.j[i]


def _atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``math.atan2`` per element (numpy's arctan2 differs from it in the last bit)."""
    return np.fromiter(map(math.atan2, y.tolist(), x.tolist()), float, len(y))


def _hypot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``math.hypot`` per element (numpy's hypot differs from it in the last bit)."""
    return np.fromiter(map(math.hypot, x.tolist(), y.tolist()), float, len(x))


def _hypot_above(x: np.ndarray, y: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """``math.hypot(x, y) > limit`` per element (``math.hypot`` only where it is close)."""
    h = np.hypot(x, y)
    out = h > limit
    near = np.abs(h - limit) <= 1e-12 * np.maximum(limit, 1e-300)
    if _count(near):
        out[near] = _hypot(x[near], y[near]) > limit[near]
    return out


def _median(x: np.ndarray, last: bool = False) -> np.ndarray:
    """
    ``np.median(x, axis=1)`` of finite (g, m, 2) data, sorting along a contiguous axis.

    The same order statistics as a partition (so the same values); at the estimator's window
    (m = 198) a sort is about 4x faster than ``np.partition`` at two positions. ``last``: ``x``
    is (g, 2, m) instead, a copy of the caller's (sorted in place when C-contiguous).
    """
    xt = np.ascontiguousarray(x) if last else np.ascontiguousarray(x.transpose(0, 2, 1))
    xt.sort(axis=-1)
    m = xt.shape[-1]
    half = m // 2
    if m % 2:
        return xt[..., half]
    return (xt[..., half - 1] + xt[..., half]) / 2.0


def _lag_row_terms(P: np.ndarray, hvs: tuple, w, h, neg_g, dw, n: int):
    """
    ``u = P h`` and ``h^T P h`` of the heading EKF's prediction over one piece, every run.

    ``F = I + e0 h^T`` with ``h = (0, h w, h, -g dw)``; ``hvs``: ``_lag_scratch``'s
    buffers, ``hv`` (3, n) receiving ``h`` without its 0. Shared by
    ``_AdaptiveHeadings._predict`` and ``_predict_same`` (the same operations).
    """
    hv, hv0, hv2, hv3, tk, t3, t, t2 = hvs
    np.multiply(w, h, hv0)
    hv[1] = h
    np.multiply(neg_g, dw, hv2)
    P.take(_U_ABC, axis=0, out=tk, mode='clip')  # (t3: its (3, 4, n) view; in range)
    t3 *= hv3
    u = t[0] + t[1]
    u += t[2]
    np.multiply(u[1:], hv, out=t2[3])
    hph = t2[0] + t2[1]
    hph += t2[2]
    return u, hph


def _lag_scratch(n: int) -> tuple:
    """
    Return ``_lag_row_terms``' buffers for ``n`` runs, with their views made once.

    ``(hv, hv[0], hv[2], hv[:, None], tk, t3, t3's rows, (t2's rows, t2))``: ``hv`` (3, n)
    the row h' without its 0, ``tk`` (12, n) the entries of P it takes (``t3`` their
    (3, 4, n) view), ``t2`` (3, n) the products of ``u[1:]`` and ``hv``.
    """
    hv, tk, t2 = np.zeros((3, n)), np.zeros((12, n)), np.zeros((3, n))
    t3 = tk.reshape(3, 4, n)
    return hv, hv[0], hv[2], hv[:, None], tk, t3, tuple(t3), tuple(t2) + (t2,)


def _windows(buf: np.ndarray, rows: np.ndarray, start: np.ndarray, n: int,
             views: Optional[dict] = None) -> np.ndarray:
    """
    ``buf[rows[i], start[i]:start[i] + n]`` stacked, C-contiguous: (len(rows), n, channels).

    ``buf`` (runs, length, channels) holds a ring twice over; ``rows`` are ascending run
    indices. The same values, in the same layout, as a gather with index arrays, without
    building those; one slice when every run's window starts at the same place. ``views``:
    a cache of the sliding-window views of ``buf`` (a buffer the caller keeps and writes only
    in place: the view stays valid), keyed by ``n``.
    """
    s0 = int(start[0])
    if len(rows) == len(buf) and _all(start == s0):  # every run, in order
        return np.ascontiguousarray(buf[:, s0:s0 + n])
    win = None if views is None else views.get(n)
    if win is None:
        win = np.lib.stride_tricks.sliding_window_view(buf, n, axis=1)  # (runs, L-n+1, ch, n)
        if views is not None:
            views[n] = win
    return np.ascontiguousarray(win[rows, start].transpose(0, 2, 1))


# 0-d arrays: as operands cheaper than the floats (numpy converts a float at every call),
# the same arithmetic
_PI_0D, _TWO_PI_0D = np.array(math.pi), np.array(2.0 * math.pi)
_ZERO, _TWO = np.zeros(()), np.array(2.0)
_TINY_W = np.array(1e-9)  # unicycle_step's straight-line threshold


def _schedule(cache: dict, seed: int, loop: LoopModel, ts_ctrl: float, ts_sim: float,
              duration_s: float, noise: bool):
    """
    Return the schedule ``build_schedule`` builds, from ``cache`` (by its arguments) if there.

    A loop model with no jitter, stalls or drops draws nothing from the seed's generator: the
    events of every seed are the same, only the noise draws (``default_rng(seed)``) differ,
    so another seed's schedule is that one's with its own draws (its events the same arrays,
    which ``_build_slots`` then compares by identity).
    """
    args = (seed, loop, ts_ctrl, ts_sim, duration_s, noise)
    out = cache.get(args)
    if out is not None:
        return out
    seedless = not (loop.jitter_s or loop.stall_prob or loop.drop_prob)
    base = cache.get(('any seed',) + args[1:]) if seedless else None
    if base is None:
        out = build_schedule(*args)
        if seedless:
            cache[('any seed',) + args[1:]] = out
    elif noise:
        out = replace(base, noise_draws=np.random.default_rng(seed).standard_normal(
            base.noise_draws.shape))
    else:
        out = base
    cache[args] = out
    return out


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.mod(a + _PI_0D, _TWO_PI_0D) - _PI_0D


def _wrap_in_place(a: np.ndarray) -> np.ndarray:
    """
    Wrap ``a`` in place, bit for bit as ``_wrap`` does; return it.

    ``np.mod(x, 2 pi)`` of an ``x`` strictly between 0 and 2 pi is ``x`` itself (``fmod`` is
    exact there and corrects no sign), so the modulo, a costly call (tens of ns an element),
    runs on the other elements only (0, NaN and beyond: a few in a thousand of the headings).
    """
    np.add(a, _PI_0D, out=a)
    far = ~((a > 0.0) & (a < _TWO_PI_0D))
    if _count(far):
        a[far] = np.mod(a[far], _TWO_PI_0D)
    return np.subtract(a, _PI_0D, out=a)


try:  # the clip ufunc, one call: np.minimum(np.maximum(x, lo), hi), bit for bit while lo < 0 <
    # hi (the limits are validated >= 1e-3; only a limit of -0.0 or 0.0 would differ, in a
    # zero's sign) and NaN stays NaN (np.clip wraps the ufunc in Python: twice its cost)
    from numpy._core.umath import clip as _clip
except ImportError:  # pragma: no cover - numpy < 2
    def _clip(x: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              out: Optional[np.ndarray] = None) -> np.ndarray:
        return np.minimum(np.maximum(x, lo, out=out), hi, out=out)


class _Group:
    """Runs of one structure, vectorised (see module docstring)."""

    def __init__(self, runs: list[BatchRun], prep: list[_Prepared], duration_s: float,
                 schedules: Optional[dict] = None) -> None:
        self.n = n = len(runs)
        self.ar = np.arange(n)
        c0 = prep[0].config.values
        self.law = c0['controller.law']
        # use of F: per run (the law subtracts F or 0.0), one branch when the group agrees
        use_f = np.array([bool(p.config.values['controller.use_f']) for p in prep])
        self.use_f = bool(use_f.all()) if use_f.all() or not use_f.any() else use_f[:, None]
        self.alpha_mode = c0['alpha.mode']
        self.heading_fused = c0['heading.mode'] == 'fused'
        self.heading_adaptive = c0['heading.mode'] == 'adaptive'
        self.use_measured = bool(c0['heading.use_measured'])
        # the adaptive heading filters as the streaming Controller builds them (their settings)
        filters: dict[int, Any] = {}  # one Controller per config object (runs share them)
        for p in prep:
            if self.heading_adaptive and id(p.config) not in filters:
                filters[id(p.config)] = Controller(p.config).heading_filter
        self.hd = (_AdaptiveHeadings([filters[id(p.config)] for p in prep])
                   if self.heading_adaptive else None)
        self.h_comp = np.array([bool(p.config.values['heading.compensate']) for p in prep])
        self.all_comp = bool(self.h_comp.all())
        # the lag from the speed (Controller.lag_id, heading.LagIdentifier) and the lags pushed
        self.lag_speed = np.array([p.config.values['heading.lag_source'] == 'speed'
                                   for p in prep])
        self.all_lag_speed = bool(self.lag_speed.all())
        self.lid = (_LagIdentifiers(int(c0['heading.lag_samples']),
                                    np.array([float(p.config.values['heading.lag_forget_s'])
                                              for p in prep]), n)
                    if self.heading_adaptive else None)
        self.ts = np.array([1.0 / p.config.values['rate_hz'] for p in prep])
        self.lag_turn = np.array([float(p.config.values['heading.lag_turn_max'])
                                  for p in prep])
        self.hold_enabled = bool(c0['hold.enabled'])
        self.noise_auto = bool(c0['observer.meas_std_auto'])
        self.reference = prep[0].config.reference
        self.algebraic = c0['estimator.type'] == 'algebraic'
        if self.algebraic:
            from .algebraic import AlgebraicEstimator
            est = AlgebraicEstimator(
                ts=1.0 / c0['rate_hz'], window_s=c0['estimator.window_s'],
                f_window_s=c0['estimator.f_window_s'], alpha=c0['estimator.jacobi_alpha'],
                beta=c0['estimator.jacobi_beta'], n_trunc=c0['estimator.n_trunc'])
            self.alg_ts = est.ts
            self.alg_w_rev = est.bank._w_rev  # (1, n1), newest sample last
            self.alg_n1 = est.bank.n_samples
            self.alg_wy, self.alg_wu = est.f_est.w_y, est.f_est.w_u
            self.alg_n2 = est.f_est.n
            self.alg_fill = est.resampler._max_fill

        def col(name: str) -> np.ndarray:
            return np.array([float(p.config.values[name]) for p in prep])

        def scol(name: str) -> np.ndarray:
            return np.array([float(p.sim[name]) for p in prep])

        self.k1, self.k2 = col('gains.k1'), col('gains.k2')
        self.sk1, self.sk2 = col('gains.static_k1'), col('gains.static_k2')
        self.hold_in, self.hold_out = col('hold.tolerance_in_m'), col('hold.tolerance_out_m')
        self.kx, self.ky, self.kth = col('kanayama.kx'), col('kanayama.ky'), col('kanayama.ktheta')
        self.q_f, self.q_f_static, self.q_v = col('observer.q_f'), col('observer.q_f_static'), \
            col('observer.q_v')
        self.gate = col('observer.gate_sigma')
        self.any_qv = bool(np.any(self.q_v != 0.0))
        # per-run values repeated for both axes, (n, 2): an operand of the same shape (numpy
        # broadcasting a (n, 1) column costs a few hundred ns a call more on 40 runs)
        self.gate2 = np.repeat(self.gate[:, None], 2, 1)
        self.h_gain, self.h_vmin = col('heading.gain'), col('heading.v_min')
        self.a_vmin = col('alpha.v_min')
        self.v_max, self.w_max, self.xi_max = (col('limits.v_max'), col('limits.omega_max'),
                                               col('limits.xi_max'))
        self.lim = col('limits.max_abs_position')
        self.lim2 = np.repeat(self.lim[:, None], 2, 1)
        self.k1c, self.k2c = np.repeat(self.k1[:, None], 2, 1), np.repeat(self.k2[:, None], 2, 1)
        self.timeout = col('timeouts.measurement_s')
        self.delay = col('delay.command_s')
        self.s_vmax, self.s_wmax = scol('limits.v_max'), scol('limits.omega_max')
        # the lower limits, negated once
        self.n_vmax, self.n_wmax, self.n_ximax = -self.v_max, -self.w_max, -self.xi_max
        self.n_svmax, self.n_swmax, self.n_avmin = -self.s_vmax, -self.s_wmax, -self.a_vmin
        self.v_scale, self.w_scale = scol('fault.v_scale'), scol('fault.omega_scale')
        self.w_bias = scol('fault.omega_bias')
        self.lag = scol('fault.lag_s')
        self.lagged = self.lag > 0.0
        self.any_lag = bool(_count(self.lagged))
        obs = AxisObserver()
        self.max_rejects = obs.max_rejects
        ne = NoiseEstimator()
        self.ne_window, self.ne_min, self.ne_chi2 = ne.window, ne.min_samples, ne.CHI2_1_MEDIAN
        self.r0 = np.array([np.broadcast_to(np.asarray(p.config.values['observer.meas_std'],
                                                       dtype=float) ** 2, (2,)) for p in prep])
        # noise: a fixed std per run, or the causal running power (signal_power not given)
        std = np.zeros((n, 2))
        self.causal = np.zeros(n, dtype=bool)
        self.snr_factor = np.ones(n)
        for i, p in enumerate(prep):
            nm = p.noise
            if nm is None:
                continue
            if nm.fixed_std is None and nm.snr_db is not None and nm.signal_power is None:
                self.causal[i] = True
                self.snr_factor[i] = 10.0 ** (nm.snr_db / 10.0)
            else:
                std[i] = nm.std()
        self.std = std
        self.theta_std = np.array([0.0 if p.noise is None else float(p.noise.theta_std)
                                   for p in prep])
        self.any_causal = bool(_count(self.causal))
        self.on_arrival = np.array([p.on_arrival for p in prep])
        # schedules (built once per seed, loop model and rates: read only here)
        cache = {} if schedules is None else schedules
        scheds = [_schedule(cache, r.seed, r.loop, 1.0 / p.config.values['rate_hz'],
                            1.0 / p.sim['rate_hz'], duration_s, p.noise is not None)
                  for r, p in zip(runs, prep)]
        self.scheds = scheds
        self.n_ticks = np.array([len(s.tick_t) for s in scheds])
        self.k_max = int(self.n_ticks.max())
        self.j_max = max(len(s.sample_t) for s in scheds)
        self.tick_t = np.empty((self.k_max, n))
        for i, s in enumerate(scheds):
            self.tick_t[:len(s.tick_t), i] = s.tick_t
            self.tick_t[len(s.tick_t):, i] = s.tick_t[-1]
        # the samples' arrays are sample-major, (samples, n, ...): a sample's runs contiguous
        self.draws = np.zeros((self.j_max, n, 3))
        for i, s in enumerate(scheds):
            self.draws[:len(s.sample_t), i] = s.noise_draws
        self._build_slots()
        self.pose0 = np.array([p.sim['initial_pose'] for p in prep], dtype=float)
        self.h_initial = col('heading.initial')

    def _build_slots(self) -> None:
        """
        Per interval k (before tick k; k = K: after the last tick) and slot m, the events.

        Stored compactly: interval k has as many slots as its busiest run has events, slot m
        of interval k is row ``slot_off[k] + m`` of the (rows, n) arrays.
        """
        per_run = []
        counts = np.zeros(self.k_max + 1, dtype=np.int64)
        # runs of other seeds mostly have the same events (only the noise differs): once each
        layouts: dict[tuple, tuple] = {}
        n_layouts = 0
        for i, s in enumerate(self.scheds):
            hit = layouts.get((bool(self.on_arrival[i]), id(s.events_t)))  # (_schedule's)
            if hit is not None and all(a is b for a, b in zip(hit[0], (
                    s.events_t, s.events_kind, s.events_index, s.sample_t))):
                per_run.append(hit[1])
                continue
            key = (bool(self.on_arrival[i]), hash(s.events_t.tobytes()),
                   hash(s.events_kind.tobytes()), hash(s.events_index.tobytes()),
                   hash(s.sample_t.tobytes()))
            hit = layouts.get(key)
            if hit is not None and all(np.array_equal(a, b) for a, b in zip(hit[0], (
                    s.events_t, s.events_kind, s.events_index, s.sample_t))):
                per_run.append(hit[1])
                continue
            is_tick = s.events_kind == TICK
            interval = np.cumsum(is_tick) - is_tick  # ticks before each event
            other = ~is_tick
            iv = interval[other]
            # slot number within the interval
            starts = np.searchsorted(iv, iv, side='left')
            slot = np.arange(len(iv)) - starts
            kind, t, index = s.events_kind[other], s.events_t[other], s.events_index[other]
            stamp = t
            if not self.on_arrival[i]:  # stamped with the sample time
                stamp = np.where(kind == ARRIVE, s.sample_t[index], t)
            # the unicycle moves at an event iff its time is past every earlier one (its clock
            # is their running maximum, from 0): known before the run
            t_ev = s.events_t
            clock = np.maximum(np.concatenate(([0.0], np.maximum.accumulate(t_ev)[:-1])), 0.0)
            moves = t_ev > clock
            per_run.append((iv, slot, kind, t, index, stamp, moves[other], moves[is_tick]))
            n_layouts += 1
            layouts[key] = layouts[key[0], id(s.events_t)] = (
                (s.events_t, s.events_kind, s.events_index, s.sample_t), per_run[-1])
            if len(iv):
                np.maximum(counts, np.bincount(iv, minlength=self.k_max + 1), out=counts)
        self.same_sched = n_layouts == 1  # every run has the same events and stamps
        self.slot_off = np.concatenate([[0], np.cumsum(counts)]).tolist()
        # one layout: the slots' arrays are built as one column, then broadcast to the runs
        shape = (self.slot_off[-1], 1 if self.same_sched else self.n)
        self.slot_kind = np.full(shape, -1, dtype=np.int64)
        self.slot_t = np.zeros(shape)
        self.slot_stamp = np.zeros(shape)  # an arrival's measurement stamp (else slot_t)
        self.slot_idx = np.zeros(shape, dtype=np.int64)
        off = np.asarray(self.slot_off[:-1], dtype=np.int64)
        slot_moves = np.zeros(shape, dtype=bool)
        tick_moves = np.zeros((self.k_max + 1, self.n), dtype=bool)
        cols: dict[int, list] = {}  # the runs (the columns) of each layout
        for i, lay in enumerate(per_run if not self.same_sched else per_run[:1]):
            cols.setdefault(id(lay), []).append(i)
        for c in cols.values():
            iv, slot, kind, t, index, stamp, mv, mv_tick = per_run[c[0]]
            row = (off[iv] + slot)[:, None]
            c = np.array(c)
            self.slot_kind[row, c] = kind[:, None]
            self.slot_t[row, c] = t[:, None]
            self.slot_stamp[row, c] = stamp[:, None]
            self.slot_idx[row, c] = index[:, None]
            slot_moves[row, c] = mv[:, None]
            tick_moves[:len(mv_tick), c] = mv_tick[:, None]
        # whether any run's unicycle moves at a slot, at a tick (else _advance is not called)
        self.slot_moves = slot_moves.any(axis=1).tolist()
        self.tick_moves = tick_moves.any(axis=1).tolist()
        # the tick index every run's slot refers to, or -1 (an APPLY: one row of cmd)
        self.slot_idx_same = np.where((self.slot_idx == self.slot_idx[:, :1]).all(axis=1),
                                      self.slot_idx[:, 0], -1).tolist()
        self.slot_count = counts.tolist()
        self.slot_present = {kd: (self.slot_kind == kd).any(axis=1).tolist()
                             for kd in (APPLY, SAMPLE, ARRIVE)}
        self.slot_all = (self.slot_kind >= 0).all(axis=1).tolist()
        first = self.slot_kind[:, :1]
        self.slot_uniform = np.where((self.slot_kind == first).all(axis=1), first[:, 0],
                                     -1).tolist()
        if self.same_sched:  # the column for every run: kinds and indices as read-only
            # views (read a row at a time, never written), the times as (n,) rows
            full = (shape[0], self.n)
            self.slot_kind = np.broadcast_to(self.slot_kind, full)
            self.slot_idx = np.broadcast_to(self.slot_idx, full)
            same_stamp = np.array_equal(self.slot_stamp.view(np.int64),
                                        self.slot_t.view(np.int64))  # (bit for bit)
            self.slot_t = np.repeat(self.slot_t, self.n, 1)
            self.slot_stamp = (self.slot_t if same_stamp
                               else np.repeat(self.slot_stamp, self.n, 1))
        self._pos = np.zeros((self.n, 2))
        self._b = np.zeros((self.n, 2))
        self._cov_m = None  # _cov_step's scratch rows
        self._none = np.zeros(self.n, dtype=bool)  # no run (never written)
        self._zeros = np.zeros(self.n)  # (never written)
        self._ones = np.ones(self.n, dtype=bool)  # every run (never written)

    # ---------------------------------------------------------------- state
    def _reset_state(self) -> None:
        n = self.n
        self.t_start = np.full(n, np.nan)
        self._need_start = True
        # every run's input history has the same change times and search pointer (the runs
        # share their schedule and latency, and every tick every run pushed): see _pieces
        self._same_hist = self.same_sched and _all(self.delay == self.delay[0])
        self._lo_same = True  # and the same search pointer
        # the last push's position (None: not one for all runs)
        self._push_at = None
        self._qf_static_set = False
        self._any_timed_out = False
        self._ne_same = True
        self._ne_d2_n = 2  # ne_d2 is done up to this entry for every run
        self.t_prev = np.zeros(n)
        self.last_stamp = np.full(n, -np.inf)
        self.v = np.zeros(n)
        self.theta = self.h_initial.copy()
        self.holding = np.zeros(n, dtype=bool)
        self.timed_out = np.zeros(n, dtype=bool)
        self.dropped = np.zeros(n, dtype=np.int64)
        # observer: z rows p, dp, f (n, 2); covariance entries (n, 2) per axis
        self.zp = np.zeros((n, 2))
        self.zd = np.zeros((n, 2))
        self.zf = np.zeros((n, 2))
        # covariance entries P00 P01 P02 P11 P12 P22: (6, n, 2), entry, run, axis
        self.P = np.zeros((6, n, 2))
        self.obs_t = np.full(n, -np.inf)
        self.init = np.zeros(n, dtype=bool)
        self.rejects = np.zeros(n, dtype=np.int64)
        self.r = self.r0.copy()
        self.qf_cur = self.q_f.copy()
        # q_f when every run has the same (then Q of a shared h is one (6, 1, 1) array, cached)
        self._qf0 = float(self.q_f[0]) if _all(self.q_f == self.q_f[0]) else None
        self._q_cache: dict[float, tuple] = {}
        self._hc_cache: dict[float, tuple] = {}  # h and h^2 / 2 as 0-d arrays (_propagate)
        # noise-variance estimator: every fused sample since its last reset
        self.ne_n = np.zeros(n, dtype=np.int64)
        self.ne_seq = np.zeros((n, self.k_max + 1, 2)) if self.noise_auto else None
        if self.noise_auto:
            # the squared second differences of ne_seq (entry i from samples i - 2 .. i),
            # computed up to _ne_d2_n for every run (see _ingest)
            self.ne_d2 = np.zeros((n, 2, self.k_max + 1))  # (run, axis, sample)
            self._ne_base = self.ar * (self.k_max + 1)
            cnt = np.arange(self.k_max + 2)  # whether a count re-estimates
            self._ne_need = ((np.minimum(cnt, self.ne_window) >= self.ne_min)
                             & ((cnt < 30) | (cnt % 10 == 0)))
        # sliding-window views of the buffers above and below (written in place only)
        self._views: dict[str, dict] = {'ne': {}, 'w': {}, 'fy': {}, 'fu': {}}
        # input histories (position 0: b = 0 since -inf; entry i at position i + 1)
        cap = self.k_max + 3
        self.H_t = np.full((n, cap), np.inf)
        self.H_t[:, 0] = -np.inf
        # the inputs b, the commands (v, omega) as sent and the sent ones (the adaptive
        # heading's history) position-major, (cap, n, 2): one position's runs contiguous
        self.H_b = np.zeros((cap, n, 2))
        self.H_c = np.zeros((cap, n, 2))
        self.H_s = np.zeros((cap, n, 2))
        # flat views for gathers by flat index (cheaper than a gather with two index arrays)
        self._base = self.ar * cap
        self._ar2 = 2 * self.ar  # flat index of (position 0, run, 0) in H_b, H_c, H_s
        self._Htf = self.H_t.reshape(-1)
        self._Hbf = self.H_b.reshape(-1)
        self._Hcf = self.H_c.reshape(-1)
        self.h_count = np.zeros(n, dtype=np.int64)
        self.j_cap = cap - 2
        self.lo = np.ones(n, dtype=np.int64)
        self.static_prev = np.ones(n, dtype=bool)  # Controller._static (True before a step)
        # lag_push's states of the observer's inputs and of the sent commands (Controller)
        self.lg_t = np.full(n, -np.inf)  # the time of their last push (the same for both)
        self.lg_in = _lag_state(n)
        self.lg_sent = _lag_state(n)
        if self.lid is not None:
            self.lid.reset(np.ones(n, dtype=bool))
        # the observer's propagation checkpoint (see _propagate_resumed)
        self.ck_n = np.zeros(n, dtype=np.int64)
        self.ck_obs = np.full(n, np.nan)
        self.ck_lo = np.zeros(n, dtype=np.int64)
        self.ck_qf = np.full(n, np.nan)
        self.ck_z = (np.zeros((n, 2)), np.zeros((n, 2)))
        self.ck_P = np.zeros((6, n, 2))
        if self.algebraic:  # StampedResampler, the dY window and the F window, per run
            self.rs_has = np.zeros(n, dtype=bool)
            self.rs_t0 = np.full(n, np.nan)
            self.rs_index = np.zeros(n, dtype=np.int64)
            self.rs_last_t = np.full(n, np.nan)
            self.rs_last = np.zeros((n, 2))
            self.w_buf = np.zeros((n, 2 * self.alg_n1, 2))
            self.w_pos = np.zeros(n, dtype=np.int64)
            self.w_count = np.zeros(n, dtype=np.int64)
            self.w_off = np.zeros((n, 2))
            # the F windows as rings stored twice (entry i at i and i + n2): each run's window
            # is one contiguous slice
            self.f_y = np.zeros((n, 2 * self.alg_n2, 2))
            self.f_u = np.zeros((n, 2 * self.alg_n2, 2))
            self.f_i = np.zeros(n, dtype=np.int64)
            self.f_count = np.zeros(n, dtype=np.int64)
        # unicycle
        self.ux, self.uy, self.uth = (self.pose0[:, 0].copy(), self.pose0[:, 1].copy(),
                                      self.pose0[:, 2].copy())
        self._ucs = None  # (uth, its cos and sin) after a step (see _step)
        self._ur = None  # (uv, uw, uv / uw or None) (see _step)
        self.ut = np.zeros(n)
        self.uv = np.zeros(n)
        self.uw = np.zeros(n)
        self.uv_t = np.zeros(n)  # the command v and omega approach (actuator lag)
        self.uw_t = np.zeros(n)
        self.cmd_v = np.zeros((self.k_max, n))  # the commands as applied, per tick
        self.cmd_w = np.zeros((self.k_max, n))
        self.Z = np.zeros((self.j_max, n, 2))
        self.Zth = np.zeros((self.j_max, n))  # the measured heading (heading.use_measured)
        self.sample_pos = np.zeros((self.j_max, n, 2))  # the true positions sampled
        self.sum_sq = np.zeros((n, 2))
        self.n_samp = np.zeros(n)
        self.pend = np.full(n, -1, dtype=np.int64)
        self.pend_j0 = -1
        # x, y noise of every sample (the draws times the std) where the std is fixed
        self.noise_xy = None if self.any_causal else self.draws[:, :, :2] * self.std
        self.pend_t = np.zeros(n)
        self.last_meas = np.full((n, 2), np.nan)

    def _restart(self, m: np.ndarray) -> None:
        """``Controller._restart_estimators`` for the runs in mask ``m``."""
        if not _count(m):
            return
        if not _all(m):
            self._same_hist = False
        self.init[m] = False
        self.zp[m] = 0.0
        self.zd[m] = 0.0
        self.zf[m] = 0.0
        self.P = np.where(m[:, None], 0.0, self.P)
        # a new array: after a tick every run fused, obs_t is last_stamp (the same array),
        # which a restart keeps (the streaming Controller's last_stamp)
        self.obs_t = np.where(m, -np.inf, self.obs_t)
        self.rejects[m] = 0
        self.ne_n[m] = 0
        self._ne_put = None
        self._ne_d2_n = 2
        self._ne_same = False
        self.H_t[m, 1:] = np.inf
        self.h_count[m] = 0
        self.lo[m] = 1
        self.ck_n[m] = 0
        self.v[m] = 0.0
        if self.hd is not None:
            self.hd.forget_time(m)  # keeps heading, gains and bias
            self.lid.reset(m)
        self.lg_t[m] = -np.inf
        for st in (self.lg_in, self.lg_sent):
            for a in st:
                a[m] = 0.0
        if self.algebraic:
            self.rs_has[m] = False
            self.rs_t0[m] = np.nan
            self.rs_index[m] = 0
            self.rs_last_t[m] = np.nan
            self.w_pos[m] = 0
            self.w_count[m] = 0
            self.w_off[m] = 0.0
            self.f_i[m] = 0
            self.f_count[m] = 0
            self.f_u[m] = 0.0

    # ---------------------------------------------------------------- unicycle
    def _advance(self, t: np.ndarray, m: Optional[np.ndarray],
                 out: Optional[np.ndarray] = None) -> bool:
        """
        Advance the unicycles of the runs in ``m`` (None: all) to ``t`` where it is later.

        With one schedule for every run (``same_sched``) the callers call it where every
        run's unicycle moves (``slot_moves``, ``tick_moves``: from the event times, as its
        clock is their running maximum), so ``dt > 0`` for all: no masks computed. ``out``:
        a (3, n) array the new x, y and theta may be computed into (the poses are then its
        rows, never written after); returns whether they were.
        """
        dt = t - self.ut
        if m is None and self.same_sched:
            adv, n_adv = self._ones, self.n
        else:
            adv = dt > _ZERO if m is None else m & (dt > _ZERO)
            n_adv = _count(adv)
            if not n_adv:
                return False
        if self.any_lag:
            lagged = adv & self.lagged
            if _count(lagged):
                self._advance_lagged(dt, lagged)
            adv = adv & ~self.lagged
            self.ut = np.where(lagged, t, self.ut)
            if not _count(adv):
                return False
            n_adv = _count(adv)
        every = n_adv == self.n  # the usual case: every run moves (no masks)
        self.ux, self.uy, self.uth, into = self._step(None if every else adv, self.uv, self.uw,
                                                      dt, out)
        self.ut = t if every else np.where(adv, t, self.ut)
        return into

    def _step(self, adv: Optional[np.ndarray], v: np.ndarray, w: np.ndarray, dt: np.ndarray,
              out: Optional[np.ndarray] = None):
        """
        ``unicycle_step`` over ``dt`` with ``(v, w)`` for the runs in ``adv`` (None: all).

        The cos and sin of the new heading, when computed, are kept with it for the next step
        from that heading (the same array object: ``uth`` is never written in place). Returns
        the poses and whether they were computed into ``out``'s rows (every run on its arc).
        """
        th = self.uth
        cs = self._ucs[1] if self._ucs is not None and self._ucs[0] is th else None
        # v / w while the commands are the same objects and every |w| is above the threshold
        rc = self._ur
        if rc is None or rc[0] is not v or rc[1] is not w:
            r = v / w if not _count(np.abs(w) < _TINY_W) else None
            rc = self._ur = (v, w, r)
        into = out is not None and adv is None and rc[2] is not None
        x, y, th, cs = _unicycle_step(self.ux, self.uy, th, adv, v, w, dt, cs, rc[2],
                                      out if into else None)
        self._ucs = None if cs is None else (th, cs)
        return x, y, th, into

    def _advance_lagged(self, dt: np.ndarray, m: np.ndarray) -> None:
        """
        ``Unicycle._advance_lagged``: first-order lag of v and omega, pose in sub-steps.

        Only the runs in ``m`` are gathered and sub-stepped (a group may mix lagged runs with
        runs without a lag); v and omega are stacked in one (2, r) array so that each operation
        serves both (the same expressions element by element); the sub-steps of runs that need
        fewer are masked.
        """
        rows = np.flatnonzero(m)
        tau = self.lag[rows]
        dtm = dt[rows]
        n_sub = np.maximum(1, np.ceil(dtm / np.minimum(tau / 50.0, 1e-3))).astype(np.int64)
        h = dtm / n_sub
        a = _exp(-h / tau)
        mean_frac = tau * (1.0 - a) / h
        n_max = int(n_sub.max())
        uniform = _all(n_sub == n_max)  # no masks in any sub-step
        x, y, th = self.ux[rows], self.uy[rows], self.uth[rows]
        vw = np.array((self.uv[rows], self.uw[rows]))
        vw_t = np.array((self.uv_t[rows], self.uw_t[rows]))
        if uniform:  # every run n_max sub-steps: their mean v and omega first, then the poses
            vm = np.empty((n_max, 2, len(rows)))  # (the same expressions as the loop below)
            for i in range(n_max):
                d = vw - vw_t
                np.add(vw_t, d * mean_frac, vm[i])
                d *= a
                vw = vw_t + d
            poses = _unicycle_walk(x, y, th, vm[:, 0], vm[:, 1], h)
            if poses is not None:
                x, y, th = poses
                n_max = 0  # (done)
            else:  # some |omega| below the arc's threshold: the sub-steps one by one
                vw = np.array((self.uv[rows], self.uw[rows]))
        cs = None  # cos and sin of th when the sub-step before computed them
        for i in range(n_max):
            live = None if uniform else i < n_sub
            d = vw - vw_t
            vw_mean = vw_t + d * mean_frac
            x, y, th, cs = _unicycle_step(x, y, th, live, vw_mean[0], vw_mean[1], h, cs)
            nxt = vw_t + d * a
            vw = nxt if live is None else np.where(live, nxt, vw)
        for name, val in (('ux', x), ('uy', y), ('uth', th), ('uv', vw[0]), ('uw', vw[1])):
            arr = getattr(self, name).copy()  # never written in place (may be shared)
            arr[rows] = val
            setattr(self, name, arr)

    def _events(self, k: int) -> None:
        """Handle the events before tick ``k`` (after the last tick for ``k = K``), by slot."""
        ar = self.ar
        r0 = self.slot_off[k]
        for r in range(r0, r0 + self.slot_count[k]):  # the rows of this interval's slots
            same = self.slot_uniform[r]  # the kind every run has in this slot, or -1
            if self.slot_moves[r]:
                self._advance(self.slot_t[r], None if same >= 0 or self.slot_all[r]
                              else self.slot_kind[r] >= 0)
            if same == APPLY:
                i0 = self.slot_idx_same[r]
                if i0 >= 0:
                    self._apply(self.cmd_v[i0], self.cmd_w[i0], None)
                else:
                    idx = self.slot_idx[r]
                    self._apply(self.cmd_v[idx, ar], self.cmd_w[idx, ar], None)
            elif same == ARRIVE:
                self.pend = self.slot_idx[r]
                self.pend_j0 = self.slot_idx_same[r]
                self.pend_t = self.slot_stamp[r]
            elif same == SAMPLE:  # (every run's sample j0 >= 0 with a fixed std: no indices)
                j0 = self.slot_idx_same[r]
                self._sample(ar, None if j0 >= 0 and self.noise_xy is not None
                             else self.slot_idx[r], None, j0)
            else:
                kind, stamp, idx = self.slot_kind[r], self.slot_stamp[r], self.slot_idx[r]
                if self.slot_present[APPLY][r]:
                    a = kind == APPLY
                    ic = np.minimum(idx, self.k_max - 1)
                    self._apply(self.cmd_v[ic, ar], self.cmd_w[ic, ar], a)
                if self.slot_present[SAMPLE][r]:
                    s = kind == SAMPLE
                    self._sample(ar[s], idx[s], s)
                if self.slot_present[ARRIVE][r]:
                    self.pend_j0 = -1
                    a = kind == ARRIVE
                    self.pend = np.where(a, idx, self.pend)
                    self.pend_t = np.where(a, stamp, self.pend_t)

    def _apply(self, v: np.ndarray, w: np.ndarray, m: Optional[np.ndarray]) -> None:
        """``Unicycle.set_command`` (already clipped and scaled) for the runs in ``m``."""
        if not self.any_lag:  # v and omega jump to the command
            self.uv = v if m is None else np.where(m, v, self.uv)
            self.uw = w if m is None else np.where(m, w, self.uw)
            return
        self.uv_t = v if m is None else np.where(m, v, self.uv_t)
        self.uw_t = w if m is None else np.where(m, w, self.uw_t)
        now = ~self.lagged if m is None else m & ~self.lagged
        self.uv = np.where(now, self.uv_t, self.uv)
        self.uw = np.where(now, self.uw_t, self.uw)

    def _sample(self, rows: np.ndarray, js: Optional[np.ndarray], s: Optional[np.ndarray],
                j0: int = -1) -> None:
        """
        ``NoiseModel.sample`` of the true position for the runs ``rows`` (mask ``s``).

        ``j0`` >= 0: every run takes its sample ``j0`` (columns, no gathers; ``js`` may then
        be None where the std is fixed).
        """
        if j0 >= 0 and s is None and self.noise_xy is not None:
            pos = self.sample_pos[j0]
            pos[:, 0] = self.ux
            pos[:, 1] = self.uy
            np.add(pos, self.noise_xy[j0], self.Z[j0])  # the draws times the std
            if self.use_measured:
                self.Zth[j0] = self.uth + self.draws[j0, :, 2] * self.theta_std
            return
        if s is None:
            pos = self._pos
            pos[:, 0] = self.ux
            pos[:, 1] = self.uy
            std = self.std
            s = slice(None)
        else:
            pos = np.empty((len(rows), 2))
            pos[:, 0] = self.ux[s]
            pos[:, 1] = self.uy[s]
            std = self.std[s]
        if self.any_causal:
            self.sum_sq[s] += pos ** 2
            self.n_samp[s] += 1.0
            power = self.sum_sq[s] / np.maximum(self.n_samp[s], 1.0)[:, None]
            cstd = np.sqrt(power / self.snr_factor[s][:, None])
            std = np.where(self.causal[s][:, None], cstd, std)
        z = pos + self.draws[js, rows, :2] * std
        self.Z[js, rows] = z
        if self.use_measured:
            self.Zth[js, rows] = self.uth[s] + self.draws[js, rows, 2] * self.theta_std[s]
        self.sample_pos[js, rows] = pos  # (the noise recorded: Z - sample_pos, in _run)

    # ---------------------------------------------------------------- histories
    def _pieces(self, t0: np.ndarray, t1: np.ndarray, m: np.ndarray, t1_same: bool = False,
                snap: bool = False) -> tuple[_Pieces, np.ndarray]:
        """
        Pieces ``(h, value position)`` of the input histories over ``[t0, t1]``, runs in ``m``.

        ``InputHistory.segments`` for every run: the value acting at ``t0``, then one piece per
        change inside ``(t0, t1)``; ``h`` is 0 for a run with fewer pieces or not in ``m``.
        Returns the pieces and the position of the value at ``t1``. ``snap``: the observer's
        update's pieces, ``InputHistory.pieces(t0, t1, SNAP_S)`` (see ``_obs_pieces``): the
        value at ``t0 + SNAP_S``, a piece per change in ``(t0 + SNAP_S, t1 - SNAP_S]``, and the
        position returned that of the value at ``t1 - SNAP_S``.
        The search pointer only moves forward (``t0`` never decreases between restarts).
        The pieces are
        computed ``_WIN`` at a time (rows of (W, n) arrays; the change times of a run ascend,
        so the pieces that count are the leading rows). While every run has the same history
        (``_same_hist``) and the same interval, they are one run's (``_pieces_same``);
        ``t1_same``: the caller knows that every run has the same ``t1``.
        """
        n_m = _count(m)
        if not n_m:  # no run: no piece, the pointer stays
            return _Pieces([], [], lo=self.lo), self.lo - 1
        if self._same_hist:
            # (obs_t is last_stamp after a tick every run fused: the shared schedule's stamp)
            common = n_m == self.n and (t0 is self.obs_t is self.last_stamp
                                        or _count(t0 == t0[:1]) == n_m)
            if common and (t1_same or _count(t1 == t1[:1]) == n_m):
                return self._pieces_same(t0.item(0), t1.item(0), snap)
            # the search below leaves every run's pointer at the same place iff one t0 (see
            # _pieces_same)
            self._lo_same = common
        H, base = self._Htf, self._base
        lo = self.lo
        while True:
            mv = m & (H.take(base + lo) <= t0)
            if not _count(mv):
                break
            lo = lo + mv
        self.lo = lo
        if snap:  # AxisObserver.update_xy's t0s, t1s, the value from the last change <= t0s
            sn = np.where(t1 - t0 > 2.0 * SNAP_S, SNAP_S, 0.0)
            t0s, t1s = t0 + sn, t1 - sn
            while True:
                mv = m & (H.take(base + lo) <= t0s)
                if not _count(mv):
                    break
                lo = lo + mv
        else:
            t1s = t1
        # a run not in m gets start = +inf, end = -inf: h = fmax(-inf or nan, 0) = 0 throughout
        if _all(m):
            start, t1m, t1sm = t0, t1, t1s
        else:
            start = np.where(m, t0, np.inf)
            t1m = np.where(m, t1, -np.inf)
            t1sm = np.where(m, t1s, -np.inf)
        j0 = lo - 1
        hs, js = [], []
        cnt = 0
        while True:
            j = np.minimum(j0 + _WIN, self.j_cap)  # past a run's last change H_t is inf anyway
            t_next = H.take(base + (j + 1))  # (W, n)
            # min(t_next, t1), or t1 from the first change after t1 - SNAP_S on
            end = (np.where(t_next <= t1sm, t_next, t1m) if snap
                   else np.minimum(t_next, t1m))
            st = np.empty_like(end)
            st[0] = start
            st[1:] = end[:-1]  # a run past t1 keeps end = t1 = start: h = 0
            h = np.fmax(end - st, 0.0)
            n_live = _count(_or_rows(h > 0.0, 1))  # the pieces with some h > 0: leading rows
            if n_live:
                hs.append(h[:n_live])
                js.append(j[:n_live])
                cnt = cnt + _add_rows(t_next[:n_live] <= t1s, 0, np.int64)
            if n_live < _WIN_N:
                break
            start, j0 = end[-1], j0 + _WIN_N
        pieces = _Pieces(hs, js, lo=lo)
        return pieces, (lo - 1) + cnt

    def _pieces_same(self, t0: float, t1: float, snap: bool = False) -> tuple[_Pieces, int]:
        """
        ``_pieces`` when every run has the same history and interval: run 0's, in floats.

        The same comparisons and differences as the arrays' (so the same pieces, bit for bit);
        the position of the value at ``t1`` (``t1 - SNAP_S`` with ``snap``) is an int. The
        search pointers may differ (a run
        whose observer rejected a measurement has an older ``obs_t``), but not past the change
        after ``t0`` (each ``t0`` is a run's ``obs_t``, which never decreases): every run's
        ends at that one, found from run 0's.
        """
        H = self._Htf  # run 0's change times are its first entries
        lo = lo0 = self.lo.item(0)
        while H.item(lo) <= t0:
            lo += 1
        if not self._lo_same:
            self.lo = np.full(self.n, lo, dtype=np.int64)
            self._lo_same = True
        elif lo != lo0:  # (one change passed: the usual tick, a 0-d operand)
            self.lo = self.lo + (_ONE_I if lo == lo0 + 1 else lo - lo0)
        t1s = t1
        if snap and t1 - t0 > 2.0 * SNAP_S:  # (as _pieces' arrays)
            t0s, t1s = t0 + SNAP_S, t1 - SNAP_S
            while H.item(lo) <= t0s:
                lo += 1
        hs, js = [], []
        st, j, j_cap, cnt = t0, lo - 1, self.j_cap, 0
        while True:
            jj = j if j < j_cap else j_cap
            t_next = H.item(jj + 1)
            if snap:  # (np.where(t_next <= t1s, t_next, t1))
                end = t_next if t_next <= t1s else t1
            else:
                end = t1 if t1 < t_next else t_next  # min(t_next, t1)
            h = end - st
            if not h > 0.0:
                break
            hs.append(h)
            js.append(jj)
            cnt += t_next <= t1s
            if end == t1:  # the next piece would start and end at t1: h = 0, the last
                break
            st, j = end, j + 1
        return _Pieces(hs, js, self.n, hs, js, lo), lo - 1 + cnt

    def _obs_pieces(self, t0: np.ndarray, t1: np.ndarray, m: np.ndarray, t1_same: bool = False,
                    plain: Optional[tuple] = None) -> tuple[_Pieces, np.ndarray]:
        """
        Return the pieces the observer's update walks: ``InputHistory.pieces(t0, t1, SNAP_S)``.

        ``AxisObserver.update_xy``'s rule: when ``t1 - t0 > 2 SNAP_S``, an input change
        within ``SNAP_S`` of ``t0`` is taken at ``t0`` (the first piece has the value at
        ``t0 + SNAP_S``) and one within ``SNAP_S`` of ``t1`` at ``t1`` (no piece ends there: the
        last ends at ``t1`` with the value before it). The durations are ``end - start`` of
        the same floats as the streaming walk's, so the same bits. Offline the command pushed
        at ``t_now + delay.command_s`` falls about 1e-15 s off the next stamp: this drops that
        second piece of the covariance. The control step's extrapolation and the headings
        walk the plain pieces (``_pieces``). Returns the pieces (``lo``: the first change after
        ``t0 + SNAP_S``) and the position of the value at ``t1 - SNAP_S``.

        ``plain``: ``_pieces(t0, t1, m)`` of the same arguments, in arrays (runs that do not
        share the schedule): when no run in ``m`` has a change within ``SNAP_S`` after ``t0``,
        the observer's pieces are made from them (two gathers and a few scatters, against a
        second search): a change ``c`` within ``SNAP_S`` before ``t1`` ends no piece, so the
        piece that ended at ``c`` runs to ``t1`` (``h = t1 - start``, its start the change
        before ``c`` or ``t0``: the streaming walk's difference) and the one from ``c`` goes.
        Plain pieces every run shares (``_pieces_same``'s): so are these, from it directly.
        """
        if plain is not None and plain[0].hf is not None:  # from _pieces_same: so are these
            return self._pieces_same(t0.item(0), t1.item(0), True)
        if plain is not None and plain[0].hf is None and len(plain[0]):
            ps, jv = plain
            H, base, lo = self._Htf, self._base, ps.lo
            sn = np.where(t1 - t0 > 2.0 * SNAP_S, SNAP_S, 0.0)  # (as update_xy's)
            # (with sn = 0 neither is near: H[lo] > t0, and H[jv] <= t1)
            if not _count(m & (H.take(base + lo) <= t0 + sn)):  # the first change after t0
                c = H.take(base + jv)  # the last change at or before t1
                near = m & (c > t1 - sn)
                if not _count(near):
                    return plain
                rows = self.ar[near]
                jr = jv[rows]
                a = jr - lo[rows]  # the row of the piece that ends at c
                h = ps.h.copy()
                h[a, rows] = t1[rows] - np.where(a == 0, t0[rows], H.take(base[rows] + jr - 1))
                after = a + 1 < len(h)  # (c == t1: that piece was not there, h 0 if the row is)
                h[a[after] + 1, rows[after]] = 0.0
                n_live = _count(_or_rows(h > 0.0, 1))  # (still the leading rows)
                return _Pieces([h[:n_live]], [ps.j[:n_live]], lo=lo), jv - near
        return self._pieces(t0, t1, m, t1_same, True)

    def _propagate(self, pieces: _Pieces, with_p: bool, theta: Optional[np.ndarray]):
        """
        Propagate the observer's state (and ``P`` when ``with_p``) over ``pieces``.

        (The control step's extrapolation walks the plain pieces, the update the observer's,
        ``_obs_pieces``: their first pieces differ at nearly every sample offline, so the
        update does not start from the extrapolation's state after its first piece.)
        """
        zp, zd, zf = self.zp, self.zd, self.zf
        P = self.P if with_p else None
        hf = pieces.hf
        if not (pieces if hf is None else hf):  # no piece
            return zp, zd, zf, P, theta
        if hf is not None:  # pieces every run shares: h a float, the inputs columns
            H_b, hc_cache = self.H_b, self._hc_cache
            q_cache = self._q_cache if self._qf0 is not None else None  # (_h_powers_f's)
            for h, j in zip(hf, pieces.jf):
                acc = H_b[j] + zf
                if P is not None:
                    hp = q_cache.get(h) if q_cache is not None else None
                    if hp is None:
                        hp = self._h_powers_f(h, 0.5 * h * h)
                    ha, ca = hp[0], hp[1]
                else:  # (0-d arrays: cheaper operands than floats, the same products)
                    hit = hc_cache.get(h)
                    if hit is None:
                        if len(hc_cache) >= 4096:  # a jittery clock
                            hc_cache.clear()
                        hit = hc_cache[h] = np.array(h), np.array(0.5 * h * h)
                    ha, ca = hit
                zp = zp + zd * ha + acc * ca
                zd = zd + acc * ha
                if theta is not None:
                    theta = theta + self.H_c[j, :, 1] * ha
                if P is not None:
                    P = self._cov_step(P, h, hp)
            return zp, zd, zf, P, theta
        # every piece's input, and the powers of its h, at once (rows of (pieces, n) arrays)
        fb = (2 * self.n) * pieces.j + self._ar2  # flat index of (j, run, 0) in H_b
        acc = self._Hbf.take(fb[:, :, None] + _AXES)  # the inputs b, then zf + b
        acc += zf
        hs = pieces.h
        if P is not None:
            hp = self._h_powers(hs)
            hc, c = hp[0], hp[1]
        else:
            hc = hs[..., None]
            c = 0.5 * hc * hc
        # _piece's zp + h zd + (0.5 h h) acc and zd + h acc, the terms without the state at once
        c_acc = c * acc
        h_acc = hc * acc
        # (flat index of (j, run, 1) in H_c)
        w = (self._Hcf.take((2 * self.n) * pieces.j + self._ar2 + 1) if theta is not None
             else None)
        for i in range(len(hs)):
            zp = zp + hc[i] * zd + c_acc[i]
            zd = zd + h_acc[i]
            if theta is not None:
                theta = theta + hs[i] * w[i]
            if P is not None:
                P = self._cov_step(P, hs[i], (hc[i], c[i], hp[2][i]))
        return zp, zd, zf, P, theta

    def _piece(self, zp, zd, zf, P, theta, h: np.ndarray, j: np.ndarray):
        """
        Propagate the observer (and the heading) over one input piece of length ``h``.

        The input and the turn rate at position ``j``; the same expressions as ``_propagate``
        (which computes the terms without the state for every piece at once).
        """
        b = self._Hbf.take(((2 * self.n) * j + self._ar2)[:, None] + _AXES)  # H_b[j, run]
        w = self._Hcf.take((2 * self.n) * j + self._ar2 + 1) if theta is not None else None
        hc = h[:, None]
        acc = zf + b
        zp = zp + hc * zd + 0.5 * hc * hc * acc
        zd = zd + hc * acc
        if theta is not None:
            theta = theta + h * w
        if P is not None:
            P = self._cov_step(P, h)
        return zp, zd, P, theta

    def _propagate_resumed(self, pieces: _Pieces, m: np.ndarray, with_p: bool,
                           jv: Optional[np.ndarray]):
        """
        Run ``_propagate`` (without the heading) for the runs ``m``, each from its checkpoint.

        The same operations on the same values as ``_propagate`` over the pieces from
        ``obs_t``, the pieces already folded skipped. While a run's observer rejects
        measurements its state, ``obs_t`` and the history up to its last measurement stay as
        they are, so every tick propagates it again over the same complete pieces (those that
        end at a change time, not at the tick) before the new ones; the group waits for its
        longest streak. The state after the complete pieces
        is kept (``ck_*``, saved when propagating with the covariance, ``jv`` given) with the
        ``obs_t``, search pointer ``pieces.lo`` and ``q_f`` it was computed from, and used while
        those are unchanged: pushes land at ``t_now + latency`` or later, after every complete
        piece, so those pieces cannot change meanwhile. The observer's update saves them over
        its pieces (``_obs_pieces``), the control step's extrapolation uses them over the
        plain ones: from the same pointer (no change within ``SNAP_S`` after ``obs_t``) their
        complete pieces are the same (they end before ``stamp - SNAP_S``). A skipped piece is
        propagated with h = 0 for that run (no change) when another run needs it; one nobody
        needs is not computed.
        """
        lo = pieces.lo
        ok = m & (self.ck_n > 0) & (self.ck_obs == self.obs_t) & (self.ck_lo == lo)
        if with_p:
            ok &= self.ck_qf == self.qf_cur
        zp, zd, zf = self.zp, self.zd, self.zf
        P = self.P if with_p else None
        any_skip = _count(ok)
        if any_skip:
            skip = np.where(ok, self.ck_n, 0)
            o2 = ok[:, None]
            zp = np.where(o2, self.ck_z[0], zp)
            zd = np.where(o2, self.ck_z[1], zd)
            if P is not None:
                P = np.where(o2, self.ck_P, P)
        ncomp = None
        if jv is not None and with_p:  # complete pieces per run; checkpoint streaks (>= 3)
            ncomp = np.where(m, jv - lo + 1, 0)
            ncomp = np.where(ncomp >= 3, ncomp, 0)
            if not _count(ncomp):
                ncomp = None
        for i, (h, j) in enumerate(pieces):
            if any_skip:
                live = skip <= i
                if not _count(live & (h > 0.0)):
                    continue  # every run that has this piece has folded it already
                if not _all(live):
                    h = np.where(live, h, 0.0)
            zp, zd, P, _th = self._piece(zp, zd, zf, P, None, h, j)
            if ncomp is not None:
                sv = ncomp == i + 1
                if _count(sv):
                    s2 = sv[:, None]
                    self.ck_z = (np.where(s2, zp, self.ck_z[0]), np.where(s2, zd, self.ck_z[1]))
                    self.ck_P = np.where(s2, P, self.ck_P)
                    self.ck_n = np.where(sv, i + 1, self.ck_n)
                    self.ck_obs = np.where(sv, self.obs_t, self.ck_obs)
                    self.ck_lo = np.where(sv, lo, self.ck_lo)
                    self.ck_qf = np.where(sv, self.qf_cur, self.ck_qf)
        return zp, zd, zf, P

    def _theta_over(self, pieces: _Pieces, theta: np.ndarray) -> np.ndarray:
        """
        Integrate the fused heading over ``pieces``: ``theta + h w`` piece by piece.

        ``Controller._heading_update``'s (and ``_estimate``'s) sum over the commands'
        segments, as ``_propagate`` computes it beside the observer over the same pieces.
        """
        if not pieces:
            return theta
        if pieces.hf is not None:
            for h, j in zip(pieces.hf, pieces.jf):
                theta = theta + self.H_c[j, :, 1] * h
            return theta
        hs = pieces.h
        w = self._Hcf.take((2 * self.n) * pieces.j + self._ar2 + 1)  # (j, run, 1) in H_c
        for i in range(len(hs)):
            theta = theta + hs[i] * w[i]
        return theta

    def _ne_squares(self, lo: int, hi: int) -> None:
        """
        Store the squared second differences of every run's noise samples ``lo..hi - 1``.

        Into ``ne_d2`` (run, axis, sample), for the medians of the noise estimate; the range
        is the samples not yet done (a test holds its sum over a run to the samples fused).
        """
        seq = self.ne_seq
        d2 = seq[:, lo:hi] - 2.0 * seq[:, lo - 1:hi - 1] + seq[:, lo - 2:hi - 2]
        self.ne_d2[:, :, lo:hi] = (d2 ** 2).transpose(0, 2, 1)

    def _h_powers(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``h`` as a column, ``c = h^2 / 2`` and the process noise ``Q`` of a step ``h``."""
        hc = h[..., None]
        c = 0.5 * hc * hc
        h2 = hc * hc
        h3 = h2 * hc
        # q_f * (h^5 / 20, h^4 / 8, h^3 / 6, h^3 / 3, h^2 / 2, h), each h power as written
        div = _Q_DIV if h.ndim == 1 else _Q_DIV[:, None]
        q = self.qf_cur[:, None] * (np.array((h2 * h3, h2 * h2, h3, h3, h2, hc)) / div)
        if self.any_qv:  # q00 + q_v * (h3 / 3), q01 + q_v * (h2 / 2), q11 + q_v * h
            qv = self.q_v[:, None] * np.array((h3 / 3.0, h2 / 2.0, hc))
            q[_QV_AT] += qv
        if h.ndim == 2:  # pieces first: (pieces, 6, n, 1)
            q = q.swapaxes(0, 1)
        return hc, c, q

    def _h_powers_f(self, h: float, c: float) -> tuple:
        """
        ``_h_powers`` of a float ``h`` every run shares (``c = h^2 / 2``), as 0-d arrays.

        With one ``q_f`` for all runs (and no ``q_v``) ``Q`` is computed in floats, the same
        products, and cached by ``h`` (the loop's grid repeats a few durations).
        """
        hit = self._q_cache.get(h) if self._qf0 is not None else None
        if hit is not None:
            return hit
        h2 = h * h
        h3 = h2 * h
        pw = (h2 * h3 / 20.0, h2 * h2 / 8.0, h3 / 6.0, h3 / 3.0, h2 / 2.0, h / 1.0)
        if self._qf0 is not None and not self.any_qv:
            qf = self._qf0
            q = np.empty((6, self.n, 2))  # (the full shape: no broadcasting where added)
            q[...] = np.array([qf * v for v in pw])[:, None, None]
            out = np.array(h), np.array(c), q
            if len(self._q_cache) >= 4096:  # a jittery clock
                self._q_cache.clear()
            self._q_cache[h] = out
            return out
        q = self.qf_cur[:, None] * np.array(pw)[:, None, None]
        if self.any_qv:
            q[_QV_AT] += self.q_v[:, None] * np.array((h3 / 3.0, h2 / 2.0, h))[:, None, None]
        return np.array(h), np.array(c), q

    def _cov_step(self, P: np.ndarray, h: np.ndarray, hp: Optional[tuple] = None
                  ) -> np.ndarray:
        """
        Propagate the covariance: ``AxisObserver.update_xy``'s ``A P A^T + Q``, written out.

        ``P`` is (6, n, 2): the entries ``P00, P01, P02, P11, P12, P22`` per run and axis; the
        expressions and their order are the streaming filter's, so the rounding is the same.
        The entries are computed together, one operation per term: a term an entry lacks is
        a product with 0 (adding +0.0 changes no value).
        """
        hc, c, q = self._h_powers(h) if hp is None else hp
        # m00 = a00 + h a01 + c a02, m01 = a01 + h a11 + c a12, m02 = a02 + h a12 + c a22,
        # m11 = a11 + h a12, m12 = a12 + h a22; then a22 as the sixth and a zero row (the
        # products into temporaries, the sums in place: the same operands, in the same order)
        # the scratch rows and their views (m, m[:5], m[:3], m[5], m[:6], m[2]), for P's shape
        cm = self._cov_m
        if cm is None or cm[6] != P.shape:
            m = np.zeros((7,) + P.shape[1:])  # row 6 stays 0
            cm = self._cov_m = (m, m[:5], m[:3], m[5], m[:6], m[2], P.shape)
        m, m5, m3, m_5, m6, m_2, _shape = cm
        t = P.take(_M_H, 0)
        t *= hc
        np.add(P[:5], t, m5)
        t = P.take(_M_C, 0)
        t *= c
        m3 += t
        m_5[...] = P[5]
        # m00 + h m01 + c m02 + q00, m01 + h m02 + q01, m02 + q02, m11 + h m12 + q11,
        # m12 + q12, a22 + q22
        out = m.take(_N_H, 0)
        out *= hc
        out += m6
        out[0] += c * m_2
        out += q
        return out

    # ---------------------------------------------------------------- step
    # the flat indices into ne_seq of every run's next noise sample, (n, 2) (x and y: 2 (base
    # + ne_n) + axis), as (ne_n, indices): valid while its ne_n is self.ne_n (the array
    # itself; _reset_state makes another) and every write to ne_n since kept them (a tick
    # every run fused adds 2 to both; the other writes, in _ingest and _restart, drop them)
    _ne_put: Optional[tuple] = None

    def _ingest(self, t_now: np.ndarray, has_m: np.ndarray, stamp: np.ndarray,
                y: np.ndarray, th_m: Optional[np.ndarray]) -> None:
        # Controller._accept: schedule stamps are finite and never after the tick, and a
        # comparison with NaN is False, so this is finite, within the limit and later
        inside = np.abs(y) <= self.lim2
        acc = later = stamp > self.last_stamp  # (later: stamp > obs_t, see below)
        if has_m is not self._ones and _count(has_m) < self.n:  # (_run's every run)
            acc = acc & has_m
        if _count(inside) < inside.size:
            acc = acc & (inside[:, 0] & inside[:, 1])
        n_acc = _count(acc)
        if n_acc < self.n:
            self.dropped += has_m & ~acc
        if not n_acc:
            return
        if self._any_timed_out:  # restart from this measurement after a timeout
            self._restart(acc & self.timed_out)
            self.timed_out &= ~acc
            self._any_timed_out = bool(_count(self.timed_out))
            later = None
        if self.algebraic:
            self._ingest_algebraic(acc, stamp, y, th_m)
            return
        # obs_t is last_stamp (the same array) since a tick every run fused: the same test
        if later is None or self.obs_t is not self.last_stamp:
            later = stamp > self.obs_t
        if n_acc == self.n and _count(self.init) == n_acc:  # the usual tick: no masks
            init_m = self._none
            upd = later
            t0 = (self.obs_t if later is acc or _count(later) == n_acc
                  else np.where(later, self.obs_t, stamp))
        else:
            init_m = acc & ~self.init
            upd = acc & self.init & later
            t0 = np.where(upd, self.obs_t, stamp)
        # (the runs share their stamps when they share their schedule) the observer's pieces,
        # and the headings' (the plain ones: the commands' segments from obs_t to the stamp)
        plain = None
        if self.heading_fused or self.heading_adaptive:
            pieces, jv = plain = self._pieces(t0, stamp, upd, self.same_sched)
        ops, ojv = self._obs_pieces(t0, stamp, upd, self.same_sched, plain)
        if len(ops) >= CK_MIN:  # some run in a streak of rejections: resume, checkpoint
            zp, zd, zf, P = self._propagate_resumed(ops, upd, True, ojv)
        else:
            zp, zd, zf, P, _th = self._propagate(ops, True, None)
        s = P[0] + self.r
        innov = y - zp
        out = np.abs(innov) > self.gate2 * np.sqrt(s)
        if _count(out):
            fail = out[:, 0] | out[:, 1]
            rej = upd & fail
            self.rejects += rej
            reinit = rej & (self.rejects > self.max_rejects)
            good = upd & ~fail
        else:  # no innovation outside the gate
            reinit = self._none
            good = upd
        n_good = n_acc if good is acc else _count(good)
        full = n_good == self.n  # the usual tick: every run fuses its measurement
        if n_good:
            kk = P[:3] / s  # k0, k1, k2 (n, axis) each
            k0, k1, k2 = kk[0], kk[1], kk[2]
            # a00 - k0 a00, a01 - k0 a01, a02 - k0 a02, a11 - k1 a01, a12 - k1 a02, a22 - k2 a02
            pn = P - kk.take(_K_K, axis=0) * P.take(_K_P, axis=0)
            if full:
                self.zp = zp + k0 * innov
                self.zd = zd + k1 * innov
                self.zf = zf + k2 * innov
                self.P = pn
            else:
                g = good[:, None]
                self.zp = np.where(g, zp + k0 * innov, self.zp)
                self.zd = np.where(g, zd + k1 * innov, self.zd)
                self.zf = np.where(g, zf + k2 * innov, self.zf)
                self.P = np.where(g, pn, self.P)
        fresh = None if full else init_m | reinit  # (none when every run fused)
        if not full and _count(fresh):
            f2 = fresh[:, None]
            self.zp = np.where(f2, y, self.zp)
            self.zd = np.where(f2, 0.0, self.zd)
            self.zf = np.where(f2, 0.0, self.zf)
            p0 = np.zeros_like(self.P)
            p0[0], p0[3], p0[5] = self.r, 0.05 ** 2, 4.0
            self.P = np.where(f2, p0, self.P)
            self.init |= fresh
        if full:
            ok = good
            self.obs_t = stamp
            if _count(self.rejects):
                self.rejects[:] = 0
        else:
            ok = fresh | good
            self.obs_t = np.where(ok, stamp, self.obs_t)
            self.rejects = np.where(ok, 0, self.rejects)
            self.dropped += acc & ~ok
        if self.noise_auto and (full or _count(ok)):
            same = full and self._ne_same  # every run has fused as many samples: one count
            if same:  # the entries are a column (no gather)
                cnt = self.ne_n.item(0)
                self.ne_seq[:, cnt] = y
                self.ne_n += 1
                self._ne_put = None
                cnt += 1
            elif full:  # (put at the flat indices: a fancy assignment of rows costs 3 times)
                nk = self._ne_put
                if nk is None or nk[0] is not self.ne_n:
                    nk = self._ne_put = (self.ne_n,
                                         2 * (self._ne_base + self.ne_n)[:, None] + _AXES)
                idx = nk[1]
                self.ne_seq.put(idx, y)
                idx += 2
                self.ne_n += 1
            else:
                rows = self.ar[ok]
                self.ne_seq[rows, self.ne_n[ok]] = y[ok]
                self.ne_n += ok
                self._ne_put = None
            if same:
                need = (min(cnt, self.ne_window) >= self.ne_min and (cnt < 30 or cnt % 10 == 0))
                need = ok if need else None
            else:
                if not full:  # (a tick every run fused keeps the counts' differences)
                    self._ne_same = _all(self.ne_n == self.ne_n[0])
                need = self._ne_need.take(self.ne_n)
                if not full:
                    need &= ok
                need = need if _count(need) else None
            if need is not None:  # the estimate of the runs in need, each from its window
                # the squared second differences of the samples not yet done, every run at
                # once (a run's entries past its count are done again next time); while some
                # run is far behind the others (it fuses fewer samples: drops, rejections),
                # that range would grow with the run: each window from its samples instead,
                # the same arithmetic (the fault rows' groups: bench_faults 1.3 x slower else)
                if same:
                    hi = c_one = cnt
                else:
                    cn = self.ne_n[need]
                    hi = int(_max_rows(cn))
                    c_one = hi if int(_min_rows(cn)) == hi else None  # one count: one slice
                lo = self._ne_d2_n
                direct = hi - lo > 2 * self.ne_window
                if hi > lo and not direct:
                    self._ne_squares(lo, hi)
                    self._ne_d2_n = hi if same else max(lo, int(_min_rows(self.ne_n)))
                if c_one is not None and not direct:  # the same window of every run in need
                    w = min(c_one, self.ne_window)
                    if same:
                        d2 = self.ne_d2[:, :, c_one - (w - 2):c_one].copy()
                        np.maximum(_median(d2, True) / self.ne_chi2 / 6.0, 1e-10, out=self.r)
                    else:
                        rows = self.ar[need]
                        d2 = self.ne_d2[rows, :, c_one - (w - 2):c_one]  # (a copy)
                        self.r[rows] = np.maximum(_median(d2, True) / self.ne_chi2 / 6.0,
                                                  1e-10)
                    need = None
            if need is not None:  # one median call per window length
                wn = np.minimum(self.ne_n, self.ne_window)
                for w in sorted(set(wn[need].tolist())):  # (np.unique imports numpy.ma)
                    sel = need & (wn == w)
                    rows = self.ar[sel]
                    if direct:
                        ys = _windows(self.ne_seq, rows, self.ne_n[sel] - w, w,
                                      self._views.setdefault('ne_seq', {}))
                        d2 = ys[:, 2:] - 2.0 * ys[:, 1:-1] + ys[:, :-2]
                        med = _median(d2 ** 2)
                    else:  # each run's window of ne_d2: (runs, axis, w - 2)
                        win = self._views['ne'].get(w)
                        if win is None:
                            win = self._views['ne'][w] = np.lib.stride_tricks.sliding_window_view(
                                self.ne_d2, w - 2, axis=2)
                        med = _median(win[rows, :, self.ne_n[sel] - (w - 2)], True)
                    self.r[sel] = np.maximum(med / self.ne_chi2 / 6.0, 1e-10)
        self.last_stamp = stamp if full else np.where(ok, stamp, self.last_stamp)
        if self._need_start:
            self.t_start = np.where(ok & np.isnan(self.t_start), stamp, self.t_start)
            self._need_start = bool(np.isnan(self.t_start).any())
        if self.heading_fused:
            normal = good | reinit  # the heading had a time: integrate, then correct
            theta_int = self._theta_over(pieces, self.theta)
            th = theta_int if full else np.where(normal, theta_int, self.theta)
            corr = normal & _hypot_above(self.zd[:, 0], self.zd[:, 1], self.h_vmin)
            if _count(corr):
                h = stamp - t0
                v_app = self.H_c[jv, self.ar, 0]
                flip = np.where(v_app < 0.0, math.pi, 0.0)
                th_vel = _atan2(self.zd[:, 1], self.zd[:, 0]) + flip
                gain = np.minimum(1.0, self.h_gain * h)
                th = np.where(corr, th + gain * _wrap(th_vel - th), th)
            self.theta = _wrap(th) if full else np.where(normal, _wrap(th), th)
        elif self.heading_adaptive:  # Controller._ingest: hf.update over the sent commands
            jv = min(jv, self.j_cap) if isinstance(jv, int) else np.minimum(jv, self.j_cap)
            self._heading_update(ok, stamp, pieces, jv, th_m, y, full)

    def _heading_update(self, ok: np.ndarray, stamp: np.ndarray, pieces: list, jv: np.ndarray,
                        th_m: Optional[np.ndarray], y: np.ndarray,
                        every: Optional[bool] = None) -> None:
        """
        Run the adaptive heading's ``update`` for the runs ``ok`` that fused a measurement.

        ``every``: whether ``ok`` is every run, if the caller knows (None: counted here).
        """
        ar, hd = self.ar, self.hd
        if isinstance(jv, int):  # one position for all (_pieces_same): columns
            v_cmd, w_cmd = self.H_s[jv, :, 0], self.H_s[jv, :, 1]  # sent.value_at(stamp)
        else:
            v_cmd, w_cmd = self.H_s[jv, ar, 0], self.H_s[jv, ar, 1]
        if every is None:
            every = _count(ok) == self.n
        moving = ~self.static_prev if _count(self.static_prev) else self._ones  # ref. moving
        # the lag from the speed, over the commands as sent (H_c: the same change times)
        lid = self.lid
        use = ok if every and self.all_lag_speed else ok & self.lag_speed
        n_use = self.n if use is ok and every else _count(use)
        if n_use:
            straight = np.abs(w_cmd) < self.lag_turn
            lid.update(use, stamp, y, pieces, self.H_c,
                       straight if moving is self._ones else moving & straight,
                       every and use is ok)
            unknown = lid.unknown()
            if unknown is not None:
                use = use & ~unknown
                n_use = _count(use)
            all_use = n_use == self.n
            if all_use:
                hd.x[3] = lid.lag
            else:
                np.copyto(hd.x[3], lid.lag, where=use)
        hd.update(ok, stamp, self.zd, v_cmd, w_cmd, pieces, self.H_s, th_m, moving, every)
        if n_use:
            if all_use:
                hd.x[3] = lid.lag
            else:
                np.copyto(hd.x[3], lid.lag, where=use)
        self.theta = hd.x[0].copy() if every else np.where(ok, hd.x[0], self.theta)

    def _ingest_algebraic(self, acc: np.ndarray, stamp: np.ndarray, y: np.ndarray,
                          th_m: Optional[np.ndarray]) -> None:
        """``AlgebraicEstimator.update`` and the fused heading for the accepted runs."""
        ar, ts = self.ar, self.alg_ts
        # StampedResampler.update: k grid points since the last one, the newest m returned
        first = acc & ~self.rs_has
        grid_time = self.rs_t0 + self.rs_index * ts
        with np.errstate(invalid='ignore'):
            k = np.floor((stamp - grid_time) / ts + 0.5)
        k = np.where(np.isfinite(k), k, 0.0).astype(np.int64)
        later = acc & self.rs_has & (stamp > self.rs_last_t) & (k >= 1)
        k = np.where(first, 1, np.where(later, k, 0))
        m = np.minimum(k, self.alg_fill)
        self.rs_t0 = np.where(first, stamp, self.rs_t0)
        self.rs_index = np.where(first, 0, self.rs_index + np.where(later, k, 0))
        last = np.where(first[:, None], y, self.rs_last)
        t_last = self.rs_t0 + self.rs_index * ts
        moved = first | later
        kf = np.maximum(k, 1).astype(float)
        for g in range(int(m.max()) if _count(moved) else 0):
            sel = moved & (g < m)
            rows = ar[sel]
            # grid sample g of m (oldest first): the last sample itself for the newest
            frac = (k[sel] - m[sel] + 1 + g).astype(float) / kf[sel]
            sample = last[sel] + frac[:, None] * (y[sel] - last[sel])
            newest = g == m[sel] - 1
            sample[newest] = y[sel][newest]
            tg = t_last[sel] - (m[sel] - 1 - g) * ts
            # InputHistory.value_at(tg): the last change at or before tg
            j = self.h_count[sel].copy()
            while True:
                back = self.H_t[rows, j] > tg
                if not _count(back):
                    break
                j -= back
            b = self.H_b[j, rows]
            # DifferentiatorBank.update (one order, two channels) on the ring window
            n1 = self.alg_n1
            fresh = self.w_count[rows] == 0
            if _count(fresh):
                self.w_off[rows[fresh]] = sample[fresh]
                self.w_buf[rows[fresh]] = 0.0
            val = sample - self.w_off[rows]
            pos = self.w_pos[rows]
            self.w_buf[rows, pos] = val
            self.w_buf[rows, pos + n1] = val
            pos = np.where(pos + 1 < n1, pos + 1, 0)
            self.w_pos[rows] = pos
            self.w_count[rows] += 1
            view = _windows(self.w_buf, rows, pos, n1, self._views['w'])
            self.zd[rows] = (self.alg_w_rev @ view)[:, 0]
            # AlgebraicFEstimator.update
            n2 = self.alg_n2
            pad = self.f_count[rows] == 0
            if _count(pad):
                self.f_y[rows[pad]] = sample[pad][:, None, :]
            fi = self.f_i[rows]
            self.f_y[rows, fi] = sample
            self.f_y[rows, fi + n2] = sample
            self.f_u[rows, fi] = b
            self.f_u[rows, fi + n2] = b
            fi = (fi + 1) % n2
            self.f_i[rows] = fi
            self.f_count[rows] += 1
            self.zf[rows] = (self.alg_wy @ _windows(self.f_y, rows, fi, n2, self._views['fy'])
                             - self.alg_wu @ _windows(self.f_u, rows, fi, n2,
                                                      self._views['fu']))
        self.zp = np.where(moved[:, None], y, self.zp)
        self.rs_last = np.where(moved[:, None], y, self.rs_last)
        self.rs_last_t = np.where(moved, stamp, self.rs_last_t)
        self.rs_has |= first
        # the controller: accepted, so stamped; the fused heading as with the observer
        self.last_stamp = np.where(acc, stamp, self.last_stamp)
        if self._need_start:
            self.t_start = np.where(acc & np.isnan(self.t_start), stamp, self.t_start)
            self._need_start = bool(np.isnan(self.t_start).any())
        if self.heading_fused:
            normal = acc & self.init  # obs_t (the heading's time) was set
            t0 = np.where(normal, self.obs_t, stamp)
            pieces, jv = self._pieces(t0, stamp, normal)
            _zp, _zd, _zf, _P, th = self._propagate(pieces, False, self.theta)
            th = np.where(normal, th, self.theta)
            corr = normal & _hypot_above(self.zd[:, 0], self.zd[:, 1], self.h_vmin)
            if _count(corr):
                v_app = self.H_c[jv, ar, 0]
                th_vel = _atan2(self.zd[:, 1], self.zd[:, 0]) + np.where(v_app < 0.0,
                                                                         math.pi, 0.0)
                gain = np.minimum(1.0, self.h_gain * (stamp - t0))
                th = np.where(corr, th + gain * _wrap(th_vel - th), th)
            self.theta = np.where(normal, _wrap(th), th)
        elif self.heading_adaptive:
            normal = acc & self.init  # obs_t (the heading's time) was set
            t0 = np.where(normal, self.obs_t, stamp)
            pieces, jv = self._pieces(t0, stamp, normal)
            self._heading_update(acc, stamp, pieces, np.minimum(jv, self.j_cap), th_m, y)
        self.obs_t = np.where(acc, stamp, self.obs_t)
        self.init |= acc

    def _alpha(self, theta: np.ndarray, v: np.ndarray):
        """
        ``alpha_matrix`` of the group's mode for every run: a, a_inv, index, cos, sin.

        ``a`` as its entries ``(m00, -m01, m10, m11)`` and ``a_inv`` as ``(m00, m01, -m10,
        m11)``, each (n,): one off-diagonal entry negated, so that the products with them
        are ``m00 x - (-m01) y`` and ``m11 y - (-m10) x``, the sums ``m00 x + m01 y`` and
        ``m10 x + m11 y`` bit for bit (``u - v`` is ``u + (-v)``, ``(-m) x`` is ``-(m x)``),
        without the negations of the modes' ``-s`` (``-s / v``, ``-v s``). Cos and sin
        are computed into this tick's rows of ``_cos`` and ``_sin`` (never written after):
        ``_run`` records the index from their signs at the end; the index is None but with
        the switching alpha.
        """
        k = self._k
        c, s = np.cos(theta, out=self._cos[k]), np.sin(theta, out=self._sin[k])
        idx = None
        if self.alpha_mode == 'switching':  # 1 .. 4 (c >= 0 or NaN: 1 or 4)
            idx = _QUADRANT.take(2 * np.less(c, _ZERO) + np.less(s, _ZERO))
            return (tuple(e.take(idx) for e in _ALPHA_EN), tuple(e.take(idx) for e in _INV_EN),
                    idx, c, s)
        if self.alpha_mode == 'rotation':
            return (c, s, s, c), (c, s, s, c), idx, c, s
        vmin = self.a_vmin
        big = np.abs(v) >= vmin
        if _count(big) == self.n:
            vf = v
        else:
            vf = np.where(big, v, np.where(v >= 0.0, vmin, self.n_avmin))
        # alpha itself is not needed: the applied input goes through G(theta, v_new)
        return None, (c, s, s / vf, c / vf), idx, c, s

    def _reference(self, t_apply: np.ndarray, direct: bool = False):
        """
        Evaluate the reference at ``t_apply - t_start`` (n,): p, dp, ddp (n, 2), stationary (n,).

        ``direct``: some run looks ahead by a lag estimate, ``t_apply`` is not the precomputed
        ``tick + delay.command_s`` grid: evaluate it as given. Returns also whether any run's
        reference is stationary (a bool).
        """
        k = self._k
        if direct:
            pass
        elif self._ref_from is None and not np.isnan(self.t_start).any():
            # t_start is fixed from now on: evaluate the rest of the run in one call
            self._ref_from = k
            t_all = (self.tick_t[k:] + self.delay) - self.t_start
            ev = [np.asarray(a, dtype=float) for a in _evaluate(self.reference, t_all)]
            self._ref_all = [np.ascontiguousarray(a.transpose(1, 2, 0)) for a in ev]  # (K-k, n, 2)
            self._ref_static = ~((ev[1] != 0.0).any(axis=0) | (ev[2] != 0.0).any(axis=0))
            self._ref_any = self._ref_static.any(axis=1).tolist()  # per tick, any run's
        if self._ref_from is not None and not direct:
            i = k - self._ref_from
            return (self._ref_all[0][i], self._ref_all[1][i], self._ref_all[2][i],
                    self._ref_static[i], self._ref_any[i])
        rp, rdp, rddp = (np.asarray(a, dtype=float).T
                         for a in _evaluate(self.reference, t_apply - self.t_start))
        static = ~(_or_rows(rdp != 0.0, 1) | _or_rows(rddp != 0.0, 1))
        return rp, rdp, rddp, static, bool(_count(static))

    def _push_pos(self, H: np.ndarray, count: np.ndarray, t: np.ndarray) -> np.ndarray:
        """
        Position of a push at ``t`` into the history with change times ``H`` and ``count``.

        ``InputHistory.push_xy``: a push replaces the entries at or after ``t`` (a lag estimate
        that fell, or dropped when the reference stops); those are set to +inf here.
        """
        ar = self.ar
        pos = count + 1
        back = H[ar, count] >= t
        if not _count(back):
            return pos
        while _count(back):
            pos = pos - back
            back = back & (H[ar, pos - 1] >= t)
        for r in ar[pos <= count].tolist():
            H[r, pos[r] + 1:count[r] + 1] = np.inf
        return pos

    def _push_pos_same(self, count: int, t: float) -> int:
        """``_push_pos`` when every run has the same history (run 0's, in floats)."""
        H = self._Htf  # run 0's change times are its first entries
        pos = count + 1
        while H.item(pos - 1) >= t:
            pos -= 1
        if pos <= count:
            self.H_t[:, pos + 1:count + 1] = np.inf
        return pos

    def _control(self, t_now: np.ndarray, t0: np.ndarray, dt: np.ndarray, all_dt: bool,
                 ctl: np.ndarray):
        """
        ``Controller.step``'s law for the runs in ``ctl``, at ``t_now`` after ``dt``.

        ``t0``: ``t_now + delay.command_s``, where the inputs are pushed (lagged by tau);
        ``all_dt``: every run's ``dt`` is > 0 (every tick but the first).
        """
        lagged = False
        if self.heading_adaptive and not _count(self.hd.x[3]):  # no lag: delay.command_s
            t_apply, tau = t0, self._zeros  # (delay + 0 is delay, delay - delay is 0)
        elif self.heading_adaptive:  # Controller._latency: plus the lag while the ref. moves
            lat = self.delay + self.hd.x[3]
            if _count(self.static_prev):
                lat = np.where(self.static_prev, self.delay, lat)
            t_apply = t_now + lat
            lagged = bool(_count(t_apply != t0))
            tau = lat - self.delay  # the lag the inputs pushed go through (0 at a goal)
        else:
            t_apply = t0
            tau = None
        pre = t_apply > self.obs_t
        every = ctl is self._ones  # (_run's every run)
        all_init = _count(self.init) == self.n
        if not (every or _count(ctl) == self.n) or not all_init:
            pre &= ctl & self.init
        # (t0: the tick plus delay.command_s, one time for all while the histories are one)
        pieces, _jv = self._pieces(self.obs_t, t_apply, pre, t_apply is t0)
        th_in = self.theta if self.heading_fused else None
        if len(pieces) >= CK_MIN and not self.algebraic:
            p, dp, f, _P = self._propagate_resumed(pieces, pre, False, None)
            if th_in is not None:
                theta = self._theta_over(pieces, th_in)
        else:
            p, dp, f, _P, theta = self._propagate(pieces, False, th_in)
        if self.algebraic:  # the latest estimates as they are (theta: as propagated)
            p, dp, f = self.zp, self.zd, self.zf
        if self.heading_adaptive:  # hf.theta_at(t_apply, sent.segments(hf.t, t_apply))
            theta = self.hd.theta_at(pieces, self.H_s, pre)
        elif not self.heading_fused:
            theta = _atan2(dp[:, 1], dp[:, 0])
        rp, rdp, rddp, static, any_static = self._reference(t_apply, lagged)
        d = p - rp
        if any_static or self._qf_static_set:
            self.qf_cur = np.where(ctl, np.where(static, self.q_f_static, self.q_f),
                                   self.qf_cur)
            self._qf0 = None
            self._qf_static_set = any_static
        if self.hold_enabled and any_static:
            err = np.hypot(d[:, 0], d[:, 1])
            hold = np.where(~static, False,
                            np.where(self.holding, ~(err > self.hold_out), err < self.hold_in))
            self.holding = np.where(ctl, hold, self.holding)
            any_hold = bool(_count(hold))
        else:  # not static: no hold
            if _count(self.holding):
                self.holding &= ~ctl
            hold = self.holding
            any_hold = False
        v_old = self.v
        pos_dt = None if all_dt else dt > _ZERO
        sdt = dt if all_dt else np.where(pos_dt, dt, 1.0)
        a, a_inv, _idx, ct, st = self._alpha(theta, v_old)
        if self.law == 'kanayama':
            v_cmd, omega = self._kanayama(p, theta, ct, st, rp, rdp, rddp)
            v_new = _clip(v_cmd, self.n_vmax, self.v_max)
            lim = self.xi_max * dt
            # (not _clip: at the first tick dt is 0, both limits v_old, maybe a zero)
            v_lim = np.minimum(np.maximum(v_new, v_old - lim), v_old + lim)
            v_new = v_lim if all_dt else np.where(pos_dt, v_lim, v_new)
            omega = _clip(omega, self.n_wmax, self.w_max)
        else:
            if any_static:
                k1 = np.where(static, self.sk1, self.k1)[:, None]
                k2 = np.where(static, self.sk2, self.k2)[:, None]
            else:
                k1, k2 = self.k1c, self.k2c
            e = rddp - k2 * (dp - rdp) - k1 * d
            if isinstance(self.use_f, bool):
                w = e - f if self.use_f else e - 0.0
            else:  # runs with and without F in one group
                w = e - np.where(self.use_f, f, 0.0)
            ex, ey = w[:, 0], w[:, 1]
            # (as the streaming step writes it: m00 ex + m01 ey, m10 ex + m11 ey; see _alpha)
            xi = a_inv[0] * ex + a_inv[1] * ey
            omega = a_inv[3] * ey - a_inv[2] * ex
            xi = _clip(xi, self.n_ximax, self.xi_max)
            omega = _clip(omega, self.n_wmax, self.w_max)
            v_new = _clip(v_old + xi * dt, self.n_vmax, self.v_max)
        if any_hold:
            v_new = np.where(hold, 0.0, v_new)
            omega = np.where(hold, 0.0, omega)
        xi = (v_new - v_old) / sdt
        if not all_dt:
            xi = np.where(pos_dt, xi, 0.0)
        fin = np.isfinite(v_new + omega)  # NaN or inf in either (both are clipped)
        if not self.algebraic and not all_init:  # empty observer: NaN
            fin &= ~(ctl & ~self.init & ~(t_apply <= self.obs_t))
        ok = fin if every else ctl & fin  # (neither written in place)
        full = _count(ok) == self.n
        if self.alpha_mode == 'linearizing' or self.law == 'kanayama':
            a = (ct, v_new * st, st, v_new * ct)  # (m01 = -v s negated: see _alpha)
        one = full and self._same_hist  # one history: one position, columns (no gathers)
        if one:  # (the push's position first: b is computed into its row of H_b)
            c0 = self.h_count.item(0)
            at = self._push_pos_same(c0, t0.item(0))
            b = b_at = self.H_b[at]
        else:
            b = self._b
        b[:, 0] = a[0] * xi - a[1] * omega
        b[:, 1] = a[2] * xi + a[3] * omega
        if tau is not None:  # (the sent commands' push, in _compensate, shares lag)
            # (tau the zeros of no lag: _lag_coef's none lagged)
            lag = ((full, False, None, None, None) if tau is self._zeros
                   else _lag_coef(self.lg_t, ok, t0, tau, self.ts))
            self.lg_t = t0.copy() if full else np.where(ok, t0, self.lg_t)
            b = _lag_push(self.lg_in, ok, b, lag)  # (b itself where no run is lagged)
        # the commands (H_c): as sent, by _compensate with the adaptive heading
        self._push_at = None
        if one:
            self.H_t[:, at] = t0
            if b is not b_at:
                self.H_b[at] = b
            if not self.heading_adaptive:
                self.H_c[at, :, 0] = v_new
                self.H_c[at, :, 1] = omega
            self.h_count = (self.h_count + 1 if at == c0 + 1
                            else np.full(self.n, at, dtype=np.int64))
            self._push_at = at
            self.v = v_new
        elif full:
            pos = self._push_pos(self.H_t, self.h_count, t0)
            ar = self.ar
            self.H_t[ar, pos] = t0
            self.H_b[pos, ar] = b
            if not self.heading_adaptive:
                self.H_c[pos, ar, 0] = v_new
                self.H_c[pos, ar, 1] = omega
            self.h_count = pos
            self.v = v_new
        else:
            pos = self._push_pos(self.H_t, np.where(ok, self.h_count, 0), t0)
            pos = np.where(ok, pos, self.h_count + 1)
            rows, pk = self.ar[ok], pos[ok]
            self.H_t[rows, pk] = t0[ok]
            self.H_b[pk, rows] = b[ok]
            if not self.heading_adaptive:
                self.H_c[pk, rows, 0] = v_new[ok]
                self.H_c[pk, rows, 1] = omega[ok]
            self.h_count = np.where(ok, pos, self.h_count)
            self.v = np.where(ok, v_new, self.v)
            if self._same_hist and _count(ok):  # some runs pushed, others not
                self._same_hist = False
        if self.heading_adaptive:
            self.static_prev = (static if every or _all(ctl)
                                else np.where(ctl, static, self.static_prev))
            v_new, omega = self._compensate(ok, static, any_static, v_new, omega, lag)
            th_c = self.hd._th_c  # (theta_at's, valid while its position was not pushed to)
            if th_c is not None and not (self._push_at is not None and self._push_at > th_c[1]):
                self.hd._th_c = None
        # (theta as estimated: _run records it wrapped)
        return full, ok, None if full else ctl & ~fin, v_new, omega, xi, p, dp, f, theta

    def _compensate(self, ok: np.ndarray, static: np.ndarray, any_static: bool, v: np.ndarray,
                    w: np.ndarray, lag: tuple):
        """
        ``Controller._compensate``: send ``v / s``, ``(omega - b) / g`` while moving.

        ``lag``: ``_lag_coef``'s of the input histories' push (the sent one's: the same).
        """
        hd = self.hd
        n = self.n
        if _count(v) == n or _count(w) == n:  # a stop stays (NaN counts as not 0, as !=)
            comp = self._ones
        else:
            comp = (v != _ZERO) | (w != _ZERO)
        if not (self.all_comp and not any_static):
            comp = comp & self.h_comp & ~static
        every = comp is self._ones  # (no counts)
        if every or _count(comp):
            vs = _clip(v / hd.s, self.n_vmax, self.v_max)
            ws = _clip((w - hd.x[2]) / hd.x[1], self.n_wmax, self.w_max)
            if every or _all(comp):
                v, w = vs, ws
            else:
                v = np.where(comp, vs, v)
                w = np.where(comp, ws, w)
        # commands.push_xy(t0, v, w) as sent and sent.push_xy(t0, lag_push(v, w)): the
        # Controller pushes all three histories at t0, so H_c and H_s share H_t's change
        # times: at the position _control pushed
        vw = np.empty((self.n, 2))
        vw[:, 0] = v
        vw[:, 1] = w
        svw = _lag_push(self.lg_sent, ok, vw, lag, True)  # (vw: copied into H_c, H_s)
        if self._push_at is not None or _all(ok):
            if hd.sent_finite and _count(np.isfinite(svw)) < 2 * n:  # (see its invariant)
                hd.sent_finite = False
            if self._push_at is not None:  # _control pushed at one position for all
                self.H_c[self._push_at] = vw
                self.H_s[self._push_at] = svw
            else:
                ar, pk = self.ar, self.h_count
                self.H_c[pk, ar] = vw
                self.H_s[pk, ar] = svw
        else:
            rows, pk = self.ar[ok], self.h_count[ok]
            pushed = svw[ok]
            if hd.sent_finite and _count(np.isfinite(pushed)) < pushed.size:
                hd.sent_finite = False
            self.H_c[pk, rows] = vw[ok]
            self.H_s[pk, rows] = pushed
        return v, w

    def _kanayama(self, p, theta, ct, st, rp, rdp, rddp):
        v_r = _hypot(rdp[:, 0], rdp[:, 1])
        th_r = np.where(v_r > 1e-9, _atan2(rdp[:, 1], rdp[:, 0]), theta)
        vr2 = np.where(v_r > 1e-6, v_r * v_r, 1.0)
        w_r = np.where(v_r > 1e-6, (rdp[:, 0] * rddp[:, 1] - rdp[:, 1] * rddp[:, 0]) / vr2, 0.0)
        dx, dy = rp[:, 0] - p[:, 0], rp[:, 1] - p[:, 1]
        ex, ey = ct * dx + st * dy, -st * dx + ct * dy
        eth = _wrap(th_r - theta)
        v = v_r * np.cos(eth) + self.kx * ex
        omega = w_r + v_r * (self.ky * ey + self.kth * np.sin(eth))
        return v, omega

    # ---------------------------------------------------------------- run
    def run(self) -> list[dict[str, np.ndarray]]:
        with np.errstate(all='ignore'):
            return self._run()

    def _run(self) -> list[dict[str, np.ndarray]]:
        self._reset_state()
        n, K = self.n, self.k_max
        # the records run-major, (n, K) and (n, K, 2): each run's series one contiguous
        # block, returned as it is (a view), written a tick at a time through the (K, n) and
        # (K, n, 2) views rec and rec2; the truth tick-major (its rows of x, y and theta
        # contiguous: three times cheaper to write), made run-major at the end
        runs1 = {k: np.zeros((n, K)) for k in ('v', 'omega', 'xi', 'theta_hat', 'applied_v')}
        runs2 = {k: np.zeros((n, K, 2)) for k in ('meas', 'est_p', 'est_dp', 'f_hat')}
        rec = {k: a.T for k, a in runs1.items()}
        rec2 = {k: a.transpose(1, 0, 2) for k, a in runs2.items()}
        truth = np.zeros((K, 3, n))
        status = np.zeros((K, n), dtype=np.int8)  # STATUS's index
        # cos and sin of the heading, by _alpha at every tick (the alpha index of the runs
        # that issued a command from their signs, at the end)
        self._cos = np.empty((K, n))
        self._sin = np.empty((K, n))
        ar = self.ar
        ref_t = np.zeros((K, n))
        self._ref_from = None
        no_wait = np.zeros(n, dtype=bool)
        every_run = self._ones  # (never written in place; _control knows it)
        unit_v, unit_w = bool(np.all(self.v_scale == 1.0)), bool(np.all(self.w_scale == 1.0))
        # the robot's clip of a command is the identity where the controller's limits are
        # within the robot's: every command the law issues is clipped to them (or 0)
        robot_clips = not (_all(self.v_max <= self.s_vmax) and _all(self.w_max <= self.s_wmax))
        # then with a unit v_scale the commands' rows are v as issued: recorded at the end
        v_is_cmd = unit_v and not robot_clips
        no_pend = np.full(n, -1, dtype=np.int64)
        # the law's dt: the tick period, at most 0.2 s (0 at the first tick)
        dts = np.zeros((K, n))
        np.minimum(np.subtract(self.tick_t[1:], self.tick_t[:-1], out=dts[1:]), 0.2,
                   out=dts[1:])
        dt_all = (dts > 0.0).all(axis=1).tolist()  # every run's dt > 0
        t0s = self.tick_t + self.delay  # the ticks plus delay.command_s
        # one schedule: a tick's time and a measurement's stamp are one number for every run
        # (the slots' stamps are one column repeated), bit for bit; the smallest timeout
        tb = self.tick_t.view(np.int64)
        one_t = self.same_sched and _all(tb == tb[:, :1])
        t_min = float(_min_rows(self.timeout))
        one_t = one_t and not math.isnan(t_min)
        k_ref = K  # from this tick on t_start is fixed (ref_t filled in at the end)
        wrap: list[int] = []  # the ticks whose theta_hat is recorded unwrapped
        # (what the loop reads at every tick, bound once)
        rec_xi, rec_th, rec_v, rec_w, rec_av = (rec[key] for key in (
            'xi', 'theta_hat', 'v', 'omega', 'applied_v'))
        rec_p, rec_dp, rec_f, rec_meas = (rec2[key] for key in (
            'est_p', 'est_dp', 'f_hat', 'meas'))
        events, advance, ingest, control = self._events, self._advance, self._ingest, self._control
        tick_t, tick_moves, Z, cmd_v, cmd_w = (self.tick_t, self.tick_moves, self.Z, self.cmd_v,
                                               self.cmd_w)
        for k in range(K + 1):
            self._k = k
            events(k)
            if k == K:
                break
            t_now = tick_t[k]
            tk = truth[k]  # (the poses, computed into its rows where every run takes its arc)
            into = tick_moves[k] and advance(t_now, None, tk)
            j0 = self.pend_j0  # every run's measurement is its sample j0 (a row of Z)
            if j0 >= 0:
                has_m, y = every_run, Z[j0]
            else:
                has_m, y = self.pend >= 0, self.Z[np.maximum(self.pend, 0), ar]
            self.pend_j0 = -1
            self.pend_used = self.pend
            stamp = self.pend_t
            self.pend = no_pend  # never written in place (it may be a view of slot_idx)
            if has_m is every_run or _count(has_m) == n:
                self.last_meas = y
            else:
                self.last_meas = np.where(has_m[:, None], y, self.last_meas)
            th_m = self.Zth[np.maximum(self.pend_used, 0), ar] if self.use_measured else None
            ingest(t_now, has_m, stamp, y, th_m)
            dt = dts[k]
            if self._need_start:
                tout = t_now - self.last_stamp > self.timeout
                waiting = np.isnan(self.t_start)
                tout &= ~waiting
                ctl = ~waiting & ~tout
                n_tout = _count(tout)
            elif (one_t and self.last_stamp is stamp
                  and not t_now.item(0) - stamp.item(0) > t_min):
                # every run fused this stamp: t_now - last_stamp is one number for all, and
                # no run's timeout is below it
                waiting, n_tout, ctl = no_wait, 0, every_run
            else:
                tout = t_now - self.last_stamp > self.timeout
                waiting = no_wait
                n_tout = _count(tout)
                ctl = ~tout if n_tout else every_run
            if n_tout:
                self.timed_out |= tout
                self._any_timed_out = True
            full, ok, reset, v, omega, xi, p, dp, f, theta = control(
                t_now, t0s[k], dt, dt_all[k], ctl)
            if full:  # every run issued a command: no masks
                rec_xi[k] = xi
                rec_th[k] = theta  # (wrapped at the end)
                wrap.append(k)
                rec_p[k] = p
                rec_dp[k] = dp
                rec_f[k] = f
            else:
                self._restart(reset)
                zero = ~ok
                self.v = np.where(zero, 0.0, self.v)
                status[k] = np.where(waiting, _WAITING, np.where(tout, _TIMEOUT,
                                                                 np.where(reset, _RESET, _OK)))
                v = np.where(ok, v, 0.0)
                omega = np.where(ok, omega, 0.0)
                z1 = ok[:, None]
                rec_xi[k] = np.where(ok, xi, 0.0)
                rec_th[k] = np.where(ok, _wrap(theta), self.theta)
                rec_p[k] = np.where(z1, p, 0.0)
                rec_dp[k] = np.where(z1, dp, 0.0)
                rec_f[k] = np.where(z1, f, 0.0)
            if not v_is_cmd:
                rec_v[k] = v
            rec_w[k] = omega
            # the command acts from its application time (clipped and scaled by the robot)
            # (into the rows: v_scale * clip(v), w_scale * clip(omega) + w_bias)
            cv, cw = cmd_v[k], cmd_w[k]
            if robot_clips:
                _clip(v, self.n_svmax, self.s_vmax, out=cv)  # (the limits validated >= 1e-3)
                _clip(omega, self.n_swmax, self.s_wmax, out=cw)
                if not unit_v:  # (x * 1.0 is x, bit for bit)
                    cv *= self.v_scale
                if not unit_w:
                    cw *= self.w_scale
                cw += self.w_bias
            else:  # (the same products and sum)
                if unit_v:
                    cv[...] = v
                else:
                    np.multiply(v, self.v_scale, out=cv)
                np.add(omega if unit_w else np.multiply(omega, self.w_scale, out=cw),
                       self.w_bias, out=cw)
            if not into:
                tk[0], tk[1], tk[2] = self.ux, self.uy, self.uth
            rec_meas[k] = self.last_meas
            if self._need_start:
                ref_t[k] = np.where(np.isnan(self.t_start), 0.0, t_now - self.t_start)
            elif k_ref == K:
                k_ref = k
            rec_av[k] = self.uv
        np.subtract(self.tick_t[k_ref:K], self.t_start, out=ref_t[k_ref:])
        if v_is_cmd:  # (the rows of cmd_v are written at their tick only)
            rec['v'][...] = self.cmd_v
        # the alpha matrix index (n, K): the quadrant of the runs that issued a command (status
        # ok), else 0, gathered at once by 2 (cos < 0) + (sin < 0), or 4 (not ok)
        code = (2 * np.less(self._cos, _ZERO).view(np.uint8)
                + np.less(self._sin, _ZERO).view(np.uint8))
        if len(wrap) < K:  # (else every run commanded at every tick)
            code[status != _OK] = 4
        alpha_index = _QUADRANT_OK.take(code.T)  # (n, K), C-contiguous
        if len(wrap) == K:  # the headings of the ticks every run commanded, wrapped at once
            _wrap_in_place(runs1['theta_hat'])
        elif wrap:
            th = runs1['theta_hat']
            th[:, wrap] = _wrap_in_place(th[:, wrap])
        runs2['ref'] = _run_major(np.asarray(_evaluate(self.reference, ref_t)[0], dtype=float),
                                  (2, 1, 0))
        truth_runs = _run_major(truth, (2, 0, 1))  # (n, K, 3)
        # the noise of every sample, z - pos (as the streaming loop records it), (n, J, 2)
        noise_runs = np.empty((n, self.j_max, 2))
        np.subtract(self.Z, self.sample_pos, noise_runs.transpose(1, 0, 2))
        out = []
        names = np.array(STATUS).take(status.T)  # (n, K), C-contiguous
        for i, s in enumerate(self.scheds):
            kk = len(s.tick_t)
            jj = len(s.sample_t)
            # (the records' rows are this call's arrays: views, each run's its own block)
            res = {'t': s.tick_t.copy(), 'truth': truth_runs[i, :kk]}
            for key in ('meas', 'ref', 'est_p', 'est_dp'):
                res[key] = runs2[key][i, :kk]
            res['theta_hat'] = runs1['theta_hat'][i, :kk]
            res['f_hat'] = runs2['f_hat'][i, :kk]
            res['alpha_index'] = alpha_index[i, :kk]
            for key in ('v', 'omega', 'xi'):
                res[key] = runs1[key][i, :kk]
            res['status'] = names[i, :kk]
            res['applied_v'] = runs1['applied_v'][i, :kk]
            res['noise_t'] = s.sample_t.copy()
            res['noise'] = noise_runs[i, :jj]
            res['dropped'] = np.asarray(int(self.dropped[i]))
            out.append(res)
        return out


def _run_major(a: np.ndarray, order: tuple) -> np.ndarray:
    """
    Return ``a.transpose(order)`` as a new C-contiguous array (the records, by run).

    The copy runs in ``a``'s own order, into the transposed view of the new array: a few
    times cheaper than ``np.ascontiguousarray`` of the transpose.
    """
    out = np.empty(tuple(a.shape[i] for i in order), dtype=a.dtype)
    out.transpose(tuple(np.argsort(order)))[...] = a
    return out


def _evaluate(ref: Reference, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    ``ref.evaluate(t)`` on an array, each element as the streaming step's ``evaluate_xy``.

    ``Waypoints.evaluate`` on an array computes ``h ** 3`` with numpy's array power, which
    differs in the last bit from the scalar ``pow`` of ``evaluate_xy`` (the tracking law and
    the hold amplify that); here that cube is the scalar ``pow`` of each element, the rest is
    the same expressions. Other references: ``ref.evaluate``.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim == 2 and t.shape[1] > 1:
        # times (ticks, runs) of runs on one schedule: the columns are the same numbers (bit
        # for bit), so evaluate one and broadcast it (each element the same expressions)
        bits = t.view(np.int64)
        if _all(bits == bits[:, :1]):
            return tuple(np.broadcast_to(a, a.shape[:-1] + t.shape[1:])
                         for a in _evaluate(ref, t[:, :1]))
    if not isinstance(ref, Waypoints):
        return ref.evaluate(t)
    knots = ref._s
    s = np.clip(ref.speed * t, 0.0, knots[-1])
    moving = (ref.speed * t < knots[-1]) & (t >= 0.0)
    idx = np.clip(np.searchsorted(knots, s, side='right') - 1, 0, len(knots) - 2)
    h = s - knots[idx]
    h3 = np.array([v ** 3 for v in h.ravel().tolist()]).reshape(h.shape)
    p, dp, ddp = [], [], []
    for a, b, c, d in ref._coef:
        p.append(a[idx] + b[idx] * h + c[idx] * h ** 2 + d[idx] * h3)
        dp.append((b[idx] + 2 * c[idx] * h + 3 * d[idx] * h ** 2) * ref.speed * moving)
        ddp.append((2 * c[idx] + 6 * d[idx] * h) * ref.speed ** 2 * moving)
    return np.stack(p), np.stack(dp), np.stack(ddp)


def _unicycle_step(x: np.ndarray, y: np.ndarray, th: np.ndarray, adv: Optional[np.ndarray],
                   v: np.ndarray, w: np.ndarray, dt: np.ndarray, cs: Optional[tuple] = None,
                   r: Optional[np.ndarray] = None, out: Optional[np.ndarray] = None):
    """
    ``unicycle_step`` of the poses ``(x, y, th)`` over ``dt``, for the runs in ``adv``.

    Returns the new poses and, when every run took the arc, ``(cos, sin)`` of the new
    heading (else None): ``cs`` of the next step from the same poses. ``r``: ``v / w``
    when known that every run takes the arc (no ``|w|`` below the threshold); then with
    ``adv`` None the new x, y and theta may be computed into the rows of ``out`` (3, n).
    """
    ct, st = (np.cos(th), np.sin(th)) if cs is None else cs
    th1 = th + w * dt if out is None else np.add(th, w * dt, out=out[2])
    if r is None:
        small = np.abs(w) < _TINY_W
        if not _count(small):
            r = v / w
    if r is not None:  # the usual case: the arc of every run (no masks)
        s1, c1 = np.sin(th1), np.cos(th1)
        if out is not None:
            return (np.add(x, r * (s1 - st), out=out[0]),
                    np.subtract(y, r * (c1 - ct), out=out[1]), th1, (c1, s1))
        xn = x + r * (s1 - st)
        yn = y - r * (c1 - ct)
        thn = th1
        if adv is None:
            return xn, yn, thn, (c1, s1)
    else:
        r = v / np.where(small, 1.0, w)
        vdt = v * dt
        xn = np.where(small, x + vdt * ct, x + r * (np.sin(th1) - st))
        yn = np.where(small, y + vdt * st, y - r * (np.cos(th1) - ct))
        thn = np.where(small, th, th1)
    if adv is None:
        return xn, yn, thn, None
    return np.where(adv, xn, x), np.where(adv, yn, y), np.where(adv, thn, th), None


def _unicycle_walk(x: np.ndarray, y: np.ndarray, th: np.ndarray, v: np.ndarray, w: np.ndarray,
                   h: np.ndarray) -> Optional[tuple]:
    """
    ``_unicycle_step`` of every run over the sub-steps ``v[i], w[i]`` (rows) of length ``h``.

    The sub-steps all at once: the headings ``th + w[0] h + w[1] h ...`` as a running sum
    (``np.add.accumulate`` adds in order: the loop's sums), then the sines, cosines and arcs
    of every sub-step in one call each, and the positions as running sums of the arcs, the
    same operations element by element as sub-stepping ``_unicycle_step``. Returns the poses
    after the last sub-step, or None where some ``|w|`` is below the arc's threshold.
    """
    if _count(np.abs(w) < _TINY_W):
        return None
    k = len(w)
    acc = np.empty((k + 1,) + th.shape)
    acc[0] = th
    np.multiply(w, h, acc[1:])
    ths = np.add.accumulate(acc, 0)  # th and the heading after each sub-step
    r = v / w
    sn, cn = np.sin(ths), np.cos(ths)
    acc[0] = x
    np.multiply(r, np.subtract(sn[1:], sn[:-1]), acc[1:])  # x + r (sin th1 - sin th)
    xs = np.add.accumulate(acc, 0)
    acc[0] = y
    np.multiply(r, np.subtract(cn[1:], cn[:-1]), acc[1:])  # y - r (cos th1 - cos th)
    ys = np.subtract.accumulate(acc, 0)
    return xs[-1], ys[-1], ths[-1]


_ALPHA = np.zeros((5, 2, 2))
_INV = np.zeros((5, 2, 2))
for _k, _a in ALPHA_MATRICES.items():
    _ALPHA[_k] = _a
    _INV[_k] = np.linalg.inv(_a)  # as alpha.py computes its inverses
# their entries m00, m01, m10, m11 as (5,) arrays, by index; the index by quadrant
_ALPHA_E = tuple(np.ascontiguousarray(_ALPHA[:, i, j]) for i in (0, 1) for j in (0, 1))
_INV_E = tuple(np.ascontiguousarray(_INV[:, i, j]) for i in (0, 1) for j in (0, 1))
# as _Group._alpha returns them: a's m01 and a_inv's m10 negated
_ALPHA_EN = (_ALPHA_E[0], -_ALPHA_E[1], _ALPHA_E[2], _ALPHA_E[3])
_INV_EN = (_INV_E[0], _INV_E[1], -_INV_E[2], _INV_E[3])
_QUADRANT = np.array([1, 4, 2, 3])  # by 2 (cos < 0) + (sin < 0)
_QUADRANT_OK = np.append(_QUADRANT, 0)  # and 0 at 4 (no command)


# the covariance entries (i, j), i <= j, of _AdaptiveHeadings in their order, and i and j
# (the rows of _AdaptiveHeadings.P: P11 P22 P33 P00 P01 P02 P03 P12 P13 P23, so that the
# diagonal, rows 0-3 (the process noise), and the first column, rows 3-6, are slices)
_PKEYS = ((1, 1), (2, 2), (3, 3), (0, 0), (0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
_PI, _PJ = np.array([i for i, _ in _PKEYS]), np.array([j for _, j in _PKEYS])
_P_ROW = {key: r for r, key in enumerate(_PKEYS)}
# _AdaptiveHeadings._xpk's rows (x, P, the gain k) of the correction's operands, by key (i, j):
# [k_i; p0_i] and [p0_j; k_j] (p0 = P[:, 0], at P's rows 3-6, its rows 7-10)
_KP_I = np.concatenate((14 + _PI, 7 + _PI))
_KP_J = np.concatenate((7 + _PJ, 14 + _PJ))
_P_DIAG = np.array([_P_ROW[(i, i)] for i in range(4)])  # P00 P11 P22 P33
_P00, _P22 = _P_ROW[(0, 0)], _P_ROW[(2, 2)]
_P_D = slice(0, 4)  # the diagonal rows: states 1, 2, 3, 0
_P_C0 = slice(3, 7)  # the first column: P00 P01 P02 P03
_P_C01 = slice(4, 7)  # P01 P02 P03
_D_STATE = [1, 2, 3, 0]  # the state of each diagonal row
# the rows P[i][1], P[i][2], P[i][3] for i = 0 .. 3 (_AdaptiveHeadings._predict's u = P h)
_U_ABC = np.array([_P_ROW[(min(i, c), max(i, c))] for c in (1, 2, 3) for i in range(4)])


_TWOS, _TWOS_F = repeat(2), repeat(2.0)


def _sq(x: np.ndarray) -> np.ndarray:
    """``x ** 2`` per element as Python computes it for a float (``pow``)."""
    return np.fromiter(map(pow, x.tolist(), _TWOS), float, len(x))  # pow(a, 2) is a ** 2


def _exp(x: np.ndarray) -> np.ndarray:
    """``math.exp`` per element (numpy's exp may differ from it in the last bit)."""
    return np.fromiter(map(math.exp, x.tolist()), float, len(x))


def _lag_state(n: int) -> list:
    """``observer.lag_push``'s state for ``n`` runs but the time: ``[y, u]``, (n, 2) arrays."""
    return [np.zeros((n, 2)), np.zeros((n, 2))]


def _lag_coef(t_last: np.ndarray, m: np.ndarray, t: np.ndarray, tau: np.ndarray,
              h: np.ndarray) -> tuple:
    """
    ``observer.lag_push``'s decays for the runs in ``m``, pushing at ``t`` after ``t_last``.

    The Controller pushes the observer's inputs and the sent commands at the same times
    through the same lag: their ``t_last`` is one array (the caller's, updated after this
    call) and the two exponentials of a push are computed once for both ``_lag_push``
    calls. Returns ``(every, lagged, adv, a, f)``: ``every`` all runs in ``m``; ``lagged``
    the runs lagged (None: all, False: none), ``adv`` those advanced (None: all lagged),
    ``a`` and ``f`` (n, 1): the decay since ``t_last`` and the mean over the next ``h``.
    """
    every = _all(m)
    lagged = tau > 0.0
    lagged &= t_last != -np.inf
    if not every:
        lagged &= m
    n_lag = _count(lagged)
    if not n_lag:
        return every, False, None, None, None
    if n_lag == len(lagged):
        adv = t > t_last
        if _all(adv):
            a = _exp(-(t - t_last) / tau)
            adv = None
        else:
            a = _exp(np.where(adv, -(t - t_last) / tau, 0.0))
        f = tau * (1.0 - _exp(-h / tau)) / h
        return every, None, adv, a[:, None], f[:, None]
    safe = np.where(lagged, tau, 1.0)
    adv = lagged & (t > t_last)
    a = _exp(np.where(adv, -(t - t_last) / safe, 0.0))
    f = safe * (1.0 - _exp(np.where(lagged, -h / safe, 0.0))) / h
    return every, lagged, adv, a[:, None], f[:, None]


def _lag_push(st: list, m: np.ndarray, u: np.ndarray, c: tuple, own: bool = False
              ) -> np.ndarray:
    """
    ``observer.lag_push`` of ``u`` (n, 2) for the runs in ``m`` (the others: ``u``).

    ``c``: ``_lag_coef``'s for this push; ``st`` the history's ``_lag_state`` (updated).
    ``own``: ``u`` is the caller's, written in place by nothing but ``_restart`` (which zeroes
    the state's rows): kept in the state as it is, not copied.
    """
    every, lagged, adv, a, f = c
    y0, p0 = st
    if lagged is False:  # no run lagged: the inputs themselves, the lags start from them
        if every:  # (one array for both: only _restart writes them in place, both to 0)
            st[0] = st[1] = u if own else u.copy()
        else:
            mc = m[:, None]
            st[0], st[1] = np.where(mc, u, y0), np.where(mc, u, p0)
        return u
    y = y0 - p0
    y *= a
    y += p0  # p + (y - p) a
    if adv is not None:
        y = np.where(adv[:, None], y, y0)
    if lagged is not None:
        y = np.where(lagged[:, None], y, u)  # a run not lagged starts from its input
    out = y - u
    out *= f
    out += u  # u + (y - u) f
    if lagged is not None:
        out = np.where(lagged[:, None], out, u)
    if every:
        st[0], st[1] = y, u if own else u.copy()
    else:
        mc = m[:, None]
        st[0], st[1] = np.where(mc, y, y0), np.where(mc, u, p0)
    return out


_PM1 = np.array([-1, 0, 1])[:, None]  # a residual and its neighbours


class _LagIdentifiers:
    """
    ``heading.LagIdentifier`` of every run of a group, arrays over runs (the same steps).

    ``ring`` (K + 1, n, 3 + T): per run its last ``samples + 1`` measurements ``(x, y)``
    with the integral ``U`` of the sent v and the lagged v per candidate ``tau``
    (``LAG_TAUS``; column 3, tau = 0, unused: 0) there, whose integral is ``U - tau y`` up to
    a constant (U and the lagged v's integrated in ``lu`` and ``ly``, contiguous, and copied
    into the ring at a measurement). Run r's i-th last (0: the newest) is at
    ``ring[(c - 1 - i) % (K + 1), r]``, ``c`` (an int) the count of updates: one index for
    all runs, an update writes at ``c % (K + 1)``, the oldest entry, and the chords start at
    the next; a run not in an update has its entries moved one on. ``cnt`` the runs' counts
    of measurements, counted until each has K + 1 (``full``). ``lag`` NaN where the
    streaming estimate is None; ``fitted``: every run has fitted ``MIN_FITS`` chords (the
    counts ``fits`` are then left). The decays of a piece duration
    that all runs share (the loop's grid) are cached by it, as the streaming identifier
    caches them.
    """

    def __init__(self, samples: int, forget_s: np.ndarray, n: int) -> None:
        self.k = samples
        self.forget_s = forget_s
        self.forget0 = float(forget_s[0]) if _all(forget_s == forget_s[0]) else None
        self.taus = np.array(LAG_TAUS)
        self.taus1 = self.taus[1:]
        self.dtau = self.taus[1] - self.taus[0]
        self.nt = nt = len(LAG_TAUS)
        self.n = n
        self.taus_n = np.tile(self.taus, (n, 1))  # a row per run (a cheaper operand)
        self.ar = np.arange(n)
        # U and the lagged v's after tau 0 integrated contiguous, copied into the ring at an
        # update
        self.lu, self.ly = np.zeros(n), np.zeros((n, nt - 1))
        self.ring = np.zeros((samples + 1, n, 3 + nt))
        # (written in place only) per entry: itself, its x y, U and lagged v's columns
        self._entries = [(e, e[:, :2], e[:, 2], e[:, 4:]) for e in self.ring]
        # the chords (cur - start) and their columns x, y, U (as a column), the taus'
        self._dif = dif = np.zeros((n, 3 + nt))
        self._dif_v = (dif[:, 0], dif[:, 1], dif[:, 2:3], dif[:, 3:])
        self._r3 = np.zeros((3, n))  # the least residual and its neighbours, by row
        self._r3_v = tuple(self._r3)
        self.c = 0  # the updates (the ring's entry written next: c % (K + 1))
        self.t = np.full(n, -np.inf)
        self.started = False  # every run has a time (t > -inf)
        self.full = False  # every run has K + 1 measurements (cnt > K; cnt then left)
        self.cnt = np.zeros(n, dtype=np.int64)
        # the flat index of a run's row of residuals, minus one, itself and plus one
        self.row0 = nt * self.ar + _PM1
        self.inner = np.arange(nt) % (nt - 1) > 0  # the taus with two neighbours
        self.sxy, self.syy = np.zeros((n, nt)), np.zeros((n, nt))
        self.sxx = np.zeros(n)
        self.lag = np.full(n, np.nan)
        self.known = False  # every run's lag known (see unknown)
        self.fits = np.zeros(n, dtype=np.int64)
        self.fitted = False  # every run fitted MIN_FITS chords (fits no longer counted)
        self._decay: dict[float, np.ndarray] = {}
        self._lam: dict[float, np.ndarray] = {}  # dt: the forgetting factor, cached by dt
        self._ar2 = 2 * self.ar  # the flat index of (position 0, run, 0) in a history

    def reset(self, m: np.ndarray) -> None:
        """``reset`` for the runs in ``m``."""
        self.lu[m] = 0.0
        self.ly[m] = 0.0
        self.sxy[m] = 0.0
        self.syy[m] = 0.0
        self.t[m] = -np.inf
        self.started = self.full = False
        self.cnt[m] = 0  # (its entries in the ring: unused until it has K + 1 again)
        self.sxx[m] = 0.0
        self.lag[m] = np.nan
        self.known = False
        self.fits[m] = 0
        self.fitted = False

    def unknown(self) -> Optional[np.ndarray]:
        """Return the runs whose lag is None (NaN), None if there is none."""
        if self.known:  # (a lag is only written from the taus, finite, but at a vertex)
            return None
        unknown = np.isnan(self.lag)
        if _count(unknown):
            return unknown
        self.known = True  # (until a reset or a vertex)
        return None

    def _decays(self, q: float) -> np.ndarray:
        """
        ``exp(-q / tau)`` for the taus after 0 (``LagIdentifier._decays``), cached by ``q``.

        As a row per run, (n, taus): the lagged v's operand without broadcasting (cheaper).
        """
        out = self._decay.get(q)
        if out is None:
            if len(self._decay) >= 64:  # a jittery clock (as the streaming identifier)
                self._decay.clear()
            out = self._decay[q] = np.tile(_exp(-q / self.taus1), (self.n, 1))
        return out

    def _integrate(self, known: Optional[np.ndarray], pieces: _Pieces, hist: np.ndarray
                   ) -> None:
        """
        Integrate v and the lagged v's of the runs ``known`` (None: all) over ``pieces``.

        ``hist`` (positions, n, 2): the sent commands, v at ``[j, :, 0]``.
        """
        if known is None and pieces.hf is not None:
            # pieces every run shares (_pieces_same): h a float (> 0), v a row of hist; the
            # same products as the arrays' below
            u, y = self.lu, self.ly
            for h, j in zip(pieces.hf, pieces.jf):
                u += hist[j, :, 0] * h
                v = hist[j, :, 0:1]
                q = h * 1e12
                if q > 0.5:  # (else rounded to 0) the rounding of LagIdentifier, np.rint's
                    a = self._decays(round(q) / 1e12 if h < 1e3 else h)
                    y -= v
                    y *= a
                    y += v
            return
        hs = pieces.h
        us = hist.reshape(-1).take((2 * self.n) * pieces.j + self._ar2)  # v at [j, :, 0]
        live = hs > 0.0
        if known is not None:
            live &= known
        if _count(live) == live.size:  # every run, every piece (the usual tick)
            uh = us * hs
            # the lag over the duration rounded to 1e-12 s below 1000 s (LagIdentifier's)
            hq = np.rint(hs * 1e12)
            hq /= 1e12
            if not _all(hs < 1e3):
                hq = np.where(hs < 1e3, hq, hs)
            u = self.lu
            for i, q in enumerate(hq[:, 0].tolist()):
                u += uh[i]
                row = hq[i]
                if _all(row == q):  # one duration for all (the loop's grid): one decay row
                    if not q > 0.0:
                        continue
                    a = self._decays(q)
                    uc = us[i][:, None]
                    y = self.ly
                    y -= uc
                    y *= a
                    y += uc
                else:
                    self._lagged(self.ar, row, us[i])
            return
        for h, u, lv in zip(hs, us, live):
            lv = self.ar[lv]
            if not len(lv):
                continue
            hl, ul = h[lv], u[lv]
            self.lu[lv] += ul * hl
            hq = np.where(hl < 1e3, np.rint(hl * 1e12) / 1e12, hl)
            self._lagged(lv, hq, ul)

    def _lagged(self, lv: np.ndarray, hq: np.ndarray, ul: np.ndarray) -> None:
        """Step the lagged v's of the runs ``lv`` over a piece of rounded durations ``hq``."""
        ok = hq > 0.0
        if not _all(ok):
            if not _any(ok):
                return
            lv, hq, ul = lv[ok], hq[ok], ul[ok]
        uc = ul[:, None]
        a = _exp((-hq[:, None] / self.taus1).reshape(-1)).reshape(len(lv), -1)
        y = self.ly[lv]
        y -= uc
        y *= a
        y += uc
        self.ly[lv] = y

    def update(self, m: np.ndarray, stamp: np.ndarray, pos: np.ndarray, pieces: _Pieces,
               hist: np.ndarray, moving: np.ndarray, every: bool = False) -> None:
        """
        ``update`` for the runs in ``m``: ``pieces`` over ``hist`` (v at ``[j, :, 0]``).

        ``every``: the caller knows that ``m`` holds every run (else counted).
        """
        every = every or _all(m)
        if every and self.started:  # the usual tick: every run, each with a time
            known = None
        else:
            known = self.t > -np.inf
            if not every:
                known &= m
        if len(pieces) and (known is None or _any(known)):
            self._integrate(known, pieces, hist)
        k1 = self.k + 1
        ring, c = self.ring, self.c % k1
        # the newest entries (the oldest written over), their x y, U and lagged v's
        cur, cur_p, cur_u, cur_y = self._entries[c]
        if every:
            dt = stamp - self.t
            if known is not None:
                dt = np.where(known, dt, 0.0)
            self.t = stamp.copy()
            self.started = True
            cur_p[...] = pos
            cur_u[...] = self.lu
            cur_y[...] = self.ly
            if not self.full:
                self.cnt += 1
        else:
            dt = np.where(known, stamp - self.t, 0.0)
            self.t = np.where(m, stamp, self.t)
            rows = self.ar[m]
            cur[rows, :2] = pos[rows]
            cur[rows, 2] = self.lu[rows]
            cur[rows, 4:] = self.ly[rows]
            rest = self.ar[~m]  # their entries one on (the newest at c, written next c + 1)
            moved = ring[:, rest]
            ring[1:, rest] = moved[:-1]
            ring[0, rest] = moved[-1]
            self.cnt += m
            self.started = _all(self.t > -np.inf)
        self.c += 1
        start = ring[self.c % k1]  # the entry written next: the oldest, a chord's start
        if self.full and every:  # every run has K + 1 measurements: those moving fit
            fit = moving
        else:
            fit = self.cnt > self.k
            if every:
                self.full = _all(fit)
            fit &= moving
            if not every:
                fit &= m
        n_fit = _count(fit)
        if not n_fit:
            return
        # every run's chord at once (those not fitted: their sums and lag kept below)
        every = n_fit == self.n  # (a run not fitted: its lam not used)
        np.subtract(cur, start, out=self._dif)  # the chords: x, y, U and the lagged v's
        dif_x, dif_y, dif_u, dif_l = self._dif_v
        d = _hypot(dif_x, dif_y)
        dt0 = dt.item(0)
        if self.forget0 is not None and _all(dt == dt0):  # one tick for all: one exp
            lam = self._lam.get(dt0)
            if lam is None:  # (as 0-d: a cheaper operand than the float, the same products)
                if len(self._lam) >= 64:
                    self._lam.clear()
                lam = self._lam[dt0] = np.array(math.exp(-dt0 / self.forget0))
            lam_c = lam
        else:
            lam = _exp(-dt / self.forget_s)
            lam_c = lam[:, None]
        sxx = lam * self.sxx
        sxx += d * d
        # the chord of the tau's integral, du - tau dy (tau = 0: du; y's column 0 stays 0)
        dc = self.taus_n * dif_l
        np.subtract(dif_u, dc, dc)
        np.abs(dc, dc)
        sxy = lam_c * self.sxy
        sxy += d[:, None] * dc
        dc *= dc
        syy = lam_c * self.syy
        syy += dc
        if every:
            self.sxx, self.sxy, self.syy = sxx, sxy, syy
        else:
            np.copyto(self.sxx, sxx, where=fit)
            fit_c = fit[:, None]
            np.copyto(self.sxy, sxy, where=fit_c)
            np.copyto(self.syy, syy, where=fit_c)
        # the residuals (run.run ignores the floating-point errors)
        res = sxy * sxy
        res /= syy
        np.subtract(sxx[:, None], res, res)
        pos_y = syy > _ZERO
        if not _all(pos_y):
            res[~pos_y] = np.inf
        bi = res.argmin(axis=1)  # the first least (as the streaming strict <)
        # the least residual and its neighbours (at an end: not used)
        res.take(self.row0 + bi, mode='clip', out=self._r3)  # (flat)
        r0, best, r2 = self._r3_v
        has = np.isfinite(best)
        lag = self.taus.take(bi)
        # the parabola's vertex through them
        inner = self.inner.take(bi)
        inner &= has
        if _any(inner):
            den = r0 - 2.0 * best
            den += r2
            inner &= den > 0.0
            off = r0 - r2
            off *= 0.5
            off /= den
            off *= self.dtau
            off += lag
            lag = np.where(inner, off, lag)
            self.known = False  # (NaN where r0 and r2 are infinite)
        if self.fitted:  # every run has fitted MIN_FITS chords (no more counted)
            give = has if every else has & fit
        else:
            fits = self.fits + has
            give = fits >= LagIdentifier.MIN_FITS
            if every:
                self.fits = fits
                self.fitted = _all(give)
            else:
                np.copyto(self.fits, fits, where=fit)
                give &= fit
            give &= has
        if _count(give) == self.n:
            self.lag = lag
        else:
            np.copyto(self.lag, lag, where=give)


class _AdaptiveHeadings:
    """
    ``heading.AdaptiveHeading`` of every run of a group: the same steps, arrays over runs.

    ``x`` (4, n) is ``[theta, g, b, L]``; the covariance ``P`` (10, n) holds its ten distinct
    entries (rows in ``_PKEYS``' order), each step computing all of them at once with the
    scalar filter's expressions, element by element in their order (the same rounding). Each
    method mirrors the streaming method of the same name, with a mask of the runs it applies
    to and ``lag`` (n,) the controller's ``not _static``. Input pieces are those of the
    ``sent`` history: ``(h, position)`` from ``_Group._pieces`` and the sent ``(v, omega)`` at
    those positions (``sent`` is (positions, n, 2)).
    """

    def __init__(self, filters: Sequence[AdaptiveHeading]) -> None:
        def col(name: str) -> np.ndarray:
            return np.array([float(getattr(f, name)) for f in filters])

        self.n = n = len(filters)
        self.theta0 = col('theta0')
        self.v_min, self.dir_std, self.vel_std = col('v_min'), col('dir_std'), col('vel_std')
        self.half_v_min = 0.5 * self.v_min
        self.dir_std2 = np.array([f.dir_std ** 2 for f in filters])
        # the process noise of the diagonal rows (4, n)
        self.q = np.array([[float(f.q[i]) for f in filters] for i in _D_STATE])
        self.p_prior = np.zeros((10, n))  # the prior covariance (diagonal)
        self.p_prior[_P_DIAG] = [[float(f.p0[i]) for f in filters] for i in range(4)]
        self.lag0, self.lag_max = col('lag0'), col('lag_max')
        self.lag_settle, self.lag_settle_s = col('lag_settle'), col('lag_settle_s')
        s0 = self.lag_settle_s[0]
        self.settle0 = float(s0) if bool((self.lag_settle_s == s0).all()) else None
        self._lam: dict[float, tuple] = {}  # h: the 0-d decay over h of settle0 and 1 - it
        self.rest2 = np.array([f.rest_bias_sigma ** 2 for f in filters])
        self.speed_window_s, self.measured_std = col('speed_window_s'), col('measured_std')
        self.same_window = bool(np.all(self.speed_window_s == self.lag_settle_s))
        self.g_lo = np.array([float(f.gain_limits[0]) for f in filters])
        self.g_hi = np.array([float(f.gain_limits[1]) for f in filters])
        self.gl_lo = np.array([self.g_lo, np.zeros(n)])  # the limits of g and L
        self.gl_hi = np.array([self.g_hi, self.lag_max])
        self.turn_lag_s, self.v_learn = col('turn_lag_s'), col('v_learn')
        self.lost_var, self.gate_sigma = col('lost_var'), col('gate_sigma')
        self.gate_min_rad = col('gate_min_rad')
        self.to_reacquire = np.array([int(f.outliers_to_reacquire) for f in filters])
        self.lock_updates = np.array([int(f.lock_updates) for f in filters])
        # the state and the covariance as views of one buffer (one finiteness test for both;
        # both are only ever written in place), and after them _correct's gain k (one take
        # of the correction's operands)
        self._xpk = np.zeros((18, n))
        self._xp, self._k = self._xpk[:14], self._xpk[14:]
        self.x, self.P = self._xp[:4], self._xp[4:]
        # the rows of x and P the steps read, as views made once: theta, g, b, L; P00, the
        # diagonal rows, the first column
        self._xr = tuple(self.x)
        self._p00, self._pd, self._pc0 = self.P[_P00], self.P[_P_D], self.P[_P_C0]
        self._gl = self.x[1::2]  # g and L (their limits at once)
        # _correct's operands [k_i; p0_i], [p0_j; k_j] and their products, buffers with
        # the halves' views: (a, a[:10], b, b[10:], ab, ab[:10], ab[10:])
        a, b, ab = np.zeros((20, n)), np.zeros((20, n)), np.zeros((20, n))
        self._kp = (a, a[:10], b, b[10:], ab, ab[:10], ab[10:])
        self._hv = _lag_scratch(n)  # _lag_row_terms' rows h' and buffers
        self._fb = None  # the flat offsets of the runs in a position of sent, for _pieces_w
        self.t = np.full(n, -np.inf)
        self.num, self.den, self.s = np.zeros(n), np.zeros(n), np.ones(n)
        self.outliers = np.zeros(n, dtype=np.int64)
        self._any_out = False  # a run's outliers may be > 0 (False: every run's are 0)
        self.locked = np.zeros(n, dtype=np.int64)
        self._all_locked = False  # every run's locked at lock_updates
        self.w_last = np.full(n, np.nan)
        # the sent history (the group's H_s, the sent argument) holds finite values only:
        # it starts at 0 and _Group._compensate tests each push, clearing this for good at
        # one that is not; while it holds, the tests of the sent inputs are skipped
        self.sent_finite = True
        self.lag_slow = self.lag0.copy()
        self.reverse_hold_lags = col('reverse_hold_lags')
        # (finite: the hold is 0 where L is, see update)
        self._hold_fin = bool(np.isfinite(self.reverse_hold_lags).all())
        self.v_pos = np.ones(n, dtype=bool)
        self.rev_t = np.full(n, -np.inf)
        self.reset(np.ones(n, dtype=bool), self.theta0)

    def e(self, i: int, j: int) -> np.ndarray:
        """Covariance entry ``P[i][j]`` (n,) (symmetric: one row for both)."""
        return self.P[_P_ROW[(i, j) if i <= j else (j, i)]]

    def forget_time(self, m: np.ndarray) -> None:
        """Forget the time of the runs in ``m`` (their next update starts it again)."""
        self.t = np.where(m, -np.inf, self.t)  # (not in place: t may be the caller's stamp)
        self._all_t = False
        self._th_c = None

    def reset(self, m: np.ndarray, theta0: np.ndarray) -> None:
        """Reset the runs in ``m`` to the prior (``AdaptiveHeading.reset``)."""
        self.x[0, m] = theta0[m]
        self.x[1, m] = 1.0
        self.x[2, m] = 0.0
        self.x[3, m] = self.lag0[m]
        self.P[:, m] = self.p_prior[:, m]
        # (not in place: update keeps its stamp as t, an array the group also keeps as its
        # last stamp)
        self.t = np.where(m, -np.inf, self.t)
        self._all_t = False  # every run has its time
        # theta_at's heading after the first of its shared pieces (h, position, theta): see
        # _predict_same
        self._th_c = None
        self.num[m] = 0.5
        self.den[m] = 0.5
        self.s[m] = 1.0
        self.outliers[m] = 0
        self.locked[m] = 0
        self._all_locked = False
        self.w_last[m] = np.nan
        # w_last is finite (no run's NaN): set by a prediction that took every run over a
        # piece (a finite omega since), cleared here
        self._w_fin = False
        self.lag_slow[m] = self.lag0[m]
        self.v_pos[m] = True
        self._fwd = _all(self.v_pos)  # every v_pos True
        self.rev_t[m] = -np.inf
        self._any_rev = bool(_count(self.rev_t != -np.inf))  # a run's v changed sign

    def _pieces_w(self, pieces: _Pieces, sent: np.ndarray, m: np.ndarray, vs: bool = False):
        """
        Gather the pieces' h, the sent omega (and v) and the runs each counts for (pieces, n).

        Pieces every run shares (``_Pieces.hf``): h as floats, the inputs by column.
        """
        if pieces.hf is not None:
            jf = pieces.jf
            j0, j1 = jf[0], jf[-1] + 1
            # consecutive positions (unless past the history's end): a view of the columns
            sel = slice(j0, j1) if j1 - j0 == len(jf) else jf
            w = sent[sel, :, 1]  # (every h > 0)
            live = np.isfinite(w)
            if _count(m) < self.n:
                live &= m
            counts = ([self.n] * len(live) if _count(live) == live.size
                      else _add_rows(live, 1, np.int64).tolist())
            hs = [np.array(h) for h in pieces.hf]  # (0-d: cheaper operands than floats)
            return hs, w, (sent[sel, :, 0] if vs else None), live, counts
        if self._fb is None:
            self._fb = 2 * np.arange(self.n)
        f2 = (2 * self.n) * pieces.j + self._fb  # sent[j, ar, 0] by flat index
        sf = sent.reshape(-1)
        w = sf.take(f2 + 1)
        h = pieces.h
        live = np.isfinite(w)
        live &= h > 0.0  # (h is finite)
        live &= m
        counts = ([self.n] * len(live) if _count(live) == live.size
                  else _add_rows(live, 1, np.int64).tolist())
        return h, w, (sf.take(f2) if vs else None), live, counts

    def _predict(self, pieces: _Pieces, sent: np.ndarray, m: np.ndarray, lag: np.ndarray
                 ) -> None:
        if not pieces:
            return
        x, P = self.x, self.P
        w_prev = self.w_last
        any_rest = not _all(lag)
        all_lag = not any_rest
        n = self.n
        hs, ws, vss, lives, counts = self._pieces_w(pieces, sent, m, any_rest)
        prev_every = self._w_fin  # w_prev finite
        g, b = x[1], x[2]  # (only the heading changes here)
        neg_g = -g
        for i, cnt in enumerate(counts):
            if not cnt:
                continue
            every = cnt == n
            h, w, live = hs[i], ws[i], lives[i]
            turned = (g * w + b) * h
            if any_rest:  # at a goal a zero command does not turn by an insignificant bias
                turn = lag | (w != 0.0) | (vss[i] != 0.0) | (b * b > self.rest2 * P[_P22])
                x[0] = np.where(live & turn, x[0] + turned, x[0])
            elif every:
                x[0] += turned
            else:
                x[0] = np.where(live, x[0] + turned, x[0])
            # (w may be a view of sent: copied when kept); after a piece every run took, w_prev
            # is finite (and stays: a run takes only a finite omega)
            fin_prev = True if prev_every else np.isfinite(w_prev)
            if all_lag and (prev_every or _all(fin_prev)):
                dw = w - w_prev
            else:
                dw = np.where(lag & fin_prev, w - w_prev, 0.0)
            w_prev = w if every else np.where(live, w, w_prev)
            prev_every = prev_every or every
            u, hph = _lag_row_terms(P, self._hv, w, h, neg_g, dw, n)
            new = P if every else P.copy()
            new[_P00] += u[0] * _TWO
            new[_P00] += hph
            new[_P_C01] += u[1:]
            new[_P_D] += self.q * h  # p00 += q0 h (after the above), p11, p22, p33
            if not every:
                P[...] = np.where(live, new, P)
        self.w_last = w_prev.copy()
        self._w_fin = prev_every

    def _predict_same(self, pieces: _Pieces, sent: np.ndarray, th_c: Optional[tuple] = None
                      ) -> bool:
        """
        ``_predict`` of every run, lagged, over pieces every run shares (``_Pieces.hf``).

        No masks, h a float (as a 0-d array), ``P0j += uj`` and ``P00 += 2 u0`` one call:
        the same operations on every element as ``_predict``'s. False (nothing done) when a
        sent omega is not finite. ``th_c``: ``theta_at``'s ``(h, position, theta)`` after its
        first piece, from the state as it is (the group drops it when a push wrote that
        position): when that is also the first piece here, its heading is that theta (the
        same sum).
        """
        hf, jf = pieces.hf, pieces.jf
        k = len(hf)
        j0, j1 = jf[0], jf[-1] + 1
        ws = sent[slice(j0, j1) if j1 - j0 == k else jf, :, 1]  # (k, n)
        if not self.sent_finite and _count(np.isfinite(ws)) < ws.size:
            return False
        P, n, q = self.P, self.n, self.q
        th, g, b, _lag = self._xr
        neg_g = -g
        w_prev = self.w_last
        hv = self._hv  # h' without its 0: (h w, h, -g dw), and the other buffers
        p00, pd, pc0 = self._p00, self._pd, self._pc0
        if th_c is not None and th_c[0] == hf[0] and th_c[1] == jf[0]:
            i0 = 1
            th[...] = th_c[2]
        else:
            i0 = 0
        for i in range(k):
            h, w = np.array(hf[i]), ws[i]
            if i >= i0:
                turned = g * w
                turned += b
                turned *= h
                th += turned
            if i or self._w_fin or _count(np.isfinite(w_prev)) == n:
                dw = w - w_prev
            else:
                dw = np.where(np.isfinite(w_prev), w - w_prev, 0.0)
            w_prev = w
            u, hph = _lag_row_terms(P, hv, w, h, neg_g, dw, n)
            u[0] *= _TWO
            pc0 += u  # P00 += 2 u0, P0j += uj
            p00 += hph
            pd += q * h  # (after the above)
        self.w_last = w_prev.copy()
        self._w_fin = True  # (the omegas are finite)
        return True

    def _reacquire(self, m: np.ndarray, z: np.ndarray, std: np.ndarray) -> None:
        if not _count(m):
            return
        self.x[0, m] = _wrap(z[m])
        self.P[_P_C0, m] = 0.0
        self.P[_P00, m] = std[m] * std[m]
        self.outliers[m] = 0
        self.locked[m] = 0
        self._all_locked = False

    def _correct(self, m: np.ndarray, n_m: int, z: np.ndarray, std: np.ndarray,
                 learn: np.ndarray, lag: np.ndarray, all_lag: bool, no_lag: bool = False
                 ) -> None:
        """``correct`` for the runs in ``m`` (``n_m`` of them; ``no_lag``: every L is 0)."""
        x, P, p00 = self.x, self.P, self._p00
        innov = _wrap(z - self._xr[0])
        s = p00 + std * std
        lost = p00 > self.lost_var  # e.g. after turning at rest
        if _count(lost) and _count(lost & m):
            lost &= m
            self._reacquire(lost, z, std)
            rest = m & ~lost
        else:
            rest = m
        gate = np.maximum(self.gate_sigma * np.sqrt(s), self.gate_min_rad)
        out = np.abs(innov) > gate
        if _count(out) and _count(out & rest):  # a reversal, a cusp: skip, unless it persists
            out &= rest
            self.outliers += out
            self._any_out = True
            self._reacquire(out & (self.outliers >= self.to_reacquire), z, std)
            inl = rest & ~out
        else:
            inl = rest
        n_inl = n_m if inl is m else _count(inl)
        if not n_inl:
            return
        every = n_inl == self.n  # the usual case: no masks
        if not every:
            self.outliers[inl] = 0
        elif self._any_out:
            self.outliers[:] = 0
            self._any_out = False
        all_learn = _all(learn)
        if not (self._all_locked and all_learn):  # (else the counts stay at lock_updates)
            locked = np.minimum(self.locked + 1, self.lock_updates)
            if not all_learn:
                locked = np.where(learn, locked, 0)
            self.locked = locked if every else np.where(inl, locked, self.locked)
            self._all_locked = _count(self.locked == self.lock_updates) == self.n
        k = np.divide(self._pc0, s, out=self._k)  # P[:, 0] / s
        # (L 0: |0 - lag_slow| is |lag_slow|)
        settled = (np.abs(self.lag_slow if no_lag else self._xr[3] - self.lag_slow)
                   < self.lag_settle)
        # g, b keep their P
        if self._all_locked:
            hold = None  # (~settled)
            n_hold = self.n - _count(settled)
        else:
            hold = (self.locked < self.lock_updates) | ~settled
            n_hold = _count(hold)
        if n_hold == self.n:
            k[1:3] = 0.0
        elif n_hold:
            k[1:3] = np.where(~settled if hold is None else hold, 0.0, k[1:3])
        if not all_lag:
            k[3] = np.where(lag, k[3], 0.0)
        # x + k innov; P[(i, j)] - k[i] * p0[j] - p0[i] * k[j] + k[i] * k[j] * s, the ten
        # entries at once (in place when every run corrects: p0's rows taken first); the
        # products k[i] p0[j] and p0[i] k[j] in one call, [k_i; p0_i] [p0_j; k_j]
        dx = k * innov
        a, a_k, b, b_k, ab, ab_kp, ab_pk = self._kp
        self._xpk.take(_KP_I, axis=0, out=a, mode='clip')  # (in range)
        self._xpk.take(_KP_J, axis=0, out=b, mode='clip')
        np.multiply(a, b, out=ab)
        if every:
            x += dx
            xn = x
            P -= ab_kp
            new = P
        else:
            xn = x + dx
            new = P - ab_kp
        new -= ab_pk
        kk = a_k * b_k
        kk *= s
        new += kk
        # (in place: the same operations as min(max(.)) and _wrap)
        # g and L (rows 1 and 3) into their limits at once, th wrapped
        gl, th_new = (self._gl, self._xr[0]) if every else (xn[1::2], xn[0])
        np.minimum(np.maximum(gl, self.gl_lo, out=gl), self.gl_hi, out=gl)
        np.subtract(np.mod(np.add(th_new, _PI_0D, out=th_new), _TWO_PI_0D, out=th_new),
                    _PI_0D, out=th_new)
        if not every:
            x[...] = np.where(inl, xn, x)
            P[...] = np.where(inl, new, P)

    def theta_at(self, pieces: list, sent: np.ndarray, m: np.ndarray) -> np.ndarray:
        """``theta_at``: the heading extrapolated over ``pieces`` for the runs in ``m``."""
        x = self.x
        self._th_c = None
        if not pieces:
            return x[0].copy()
        if pieces.hf is not None and self._all_t and _count(m) == self.n:
            # every run over pieces every run shares, their omegas finite: no masks
            hf, jf = pieces.hf, pieces.jf
            k = len(hf)
            j0, j1 = jf[0], jf[-1] + 1
            ws = sent[slice(j0, j1) if j1 - j0 == k else jf, :, 1]
            if self.sent_finite or _count(np.isfinite(ws)) == ws.size:
                th, g, b, _lag = self._xr
                for i in range(k):
                    th = th + (g * ws[i] + b) * np.array(hf[i])
                    if not i:  # for the next prediction, whose first piece it may be
                        self._th_c = (hf[0], jf[0], th)
                return th
        th = x[0].copy()
        hs, ws, _vs, lives, counts = self._pieces_w(pieces, sent, m & (self.t > -np.inf))
        g, b = x[1], x[2]
        for i, cnt in enumerate(counts):
            if cnt:
                nxt = th + (g * ws[i] + b) * hs[i]
                th = nxt if cnt == self.n else np.where(lives[i], nxt, th)
        return th

    def update(self, m: np.ndarray, stamp: np.ndarray, dp: np.ndarray, v_cmd: np.ndarray,
               omega_cmd: np.ndarray, pieces: list, sent: np.ndarray,
               theta_measured: Optional[np.ndarray], lag: np.ndarray, all_m: bool = False
               ) -> None:
        """
        ``update`` for the runs in ``m`` (``pieces``: the sent inputs since ``t``).

        ``all_m``: the caller knows that ``m`` holds every run (else counted). ``stamp`` is
        finite (the schedule's times) and, for the runs in ``m``, after their last update's
        (``_ingest`` takes only a stamp after the last it took): the streaming filter's tests
        of both are left out where the runs have a time.
        """
        n = self.n
        th_c, self._th_c = self._th_c, None  # (valid until the state changes)
        unset = None if self._all_t else self.t == -np.inf
        if unset is not None and _count(unset):
            first = m & unset
            if _count(first):
                self.t = np.where(first, stamp, self.t)
                if theta_measured is not None:
                    fin = first & np.isfinite(theta_measured)
                    self.x[0, fin] = _wrap(theta_measured[fin])
            h = stamp - self.t
            u = m & ~first & (h > 0.0)
            n_u = _count(u)
        else:  # every run has its time (no first update): h > 0 in m (see above)
            self._all_t = True
            h = stamp - self.t
            u = m
            n_u = n if all_m else _count(m)
        if not n_u:
            return
        every = n_u == n
        all_lag = _count(lag) == n
        if not (every and all_lag and pieces and pieces.hf is not None
                and self._predict_same(pieces, sent, th_c)):
            self._predict(pieces, sent, u, lag)
        x = self.x
        self.t = stamp if every else np.where(u, stamp, self.t)
        if every and self.settle0 is not None and _count(h == h[:1]) == n:  # one h, one window
            h0 = h.item(0)
            lam = self._lam.get(h0)
            if lam is None:  # (one float as 0-d: the same products), cached by h
                if len(self._lam) >= 64:
                    self._lam.clear()
                lam_f = math.exp(-h0 / self.settle0)
                lam = self._lam[h0] = np.array(lam_f), np.array(1.0 - lam_f)
            lam_l, lam_c = lam
        else:
            lam_l = _exp(-h / self.lag_settle_s if every
                         else np.where(u, -h / self.lag_settle_s, 0.0))
            lam_c = 1.0 - lam_l
        _th, g, b, L = self._xr
        # every L 0 (the usual case, the lag identified as the first tau): the terms of L are 0
        no_lag = not _count(L)
        slow = self.lag_slow * lam_l
        if not no_lag:  # (+ 0 L keeps the sum: |L - lag_slow|, its one use, the same)
            slow += L * lam_c
        self.lag_slow = slow if every else np.where(u, slow, self.lag_slow)
        dpx, dpy = dp.T.tolist()  # (for math.hypot and math.atan2)
        speed = np.fromiter(map(math.hypot, dpx, dpy), float, n)
        abs_v = np.abs(v_cmd)
        pos = v_cmd >= _ZERO
        n_pos = _count(pos)
        fwd = n_pos == n  # every v >= 0 (none NaN)
        # the usual case: no masks (a sum is finite only where both are: one test, an
        # overflow taking the masked path; v_cmd, a sent v, is finite while the sent history is)
        if every and _count(np.isfinite(speed if self.sent_finite else abs_v + speed)) == n:
            moving = None  # every run (u)
            rev = None if fwd and self._fwd else pos != self.v_pos
        else:
            fin_v = np.isfinite(v_cmd)
            moving = u & np.isfinite(speed) & fin_v  # u and ok_v
            # a commanded reversal (none while every v and every v_pos are forward)
            rev = None if fwd and self._fwd else u & (pos != self.v_pos) & fin_v
        if rev is not None and _count(rev):
            self.v_pos = np.where(rev, pos, self.v_pos)
            self._fwd = _all(self.v_pos)
            self.rev_t = np.where(rev, stamp, self.rev_t)
            self._any_rev = True
        # (no reversal yet: stamp - rev_t is +inf, and L is finite here: held everywhere; L 0:
        # a stamp of u is after its run's rev_t, a finite hold times 0 is 0: held there too)
        held = (stamp - self.rev_t >= self.reverse_hold_lags * L
                if self._any_rev and not (no_lag and self._hold_fin) else None)
        cv = (speed > self.v_min) & (abs_v > self.half_v_min)
        if moving is not None:
            cv &= moving
        if held is not None:
            cv &= held if all_lag else ~lag | held
        n_cv = _count(cv)
        if n_cv:
            z = np.fromiter(map(math.atan2, dpy, dpx), float, n)
            if not fwd:  # (every v >= 0: none negative; v finite: negative where not >= 0)
                if self.sent_finite:
                    neg, n_neg = ~pos, n - n_pos
                else:
                    neg = v_cmd < _ZERO
                    n_neg = _count(neg)
                if n_neg:  # (without: z's -0.0 as the streaming +0.0, the same innovation)
                    z += np.where(neg, _PI_0D, _ZERO)
            w = g * omega_cmd + b
            if not self.sent_finite and _count(np.isfinite(omega_cmd)) < n:
                w = np.where(np.isfinite(omega_cmd), w, 0.0)
            # (both squares in one pass: math.pow(a, 2.0) per element as the streaming filter,
            # the libm pow that a ** 2 calls too, as _sq, without the operator's dispatch)
            sq = np.fromiter(map(math.pow, (self.vel_std / speed).tolist()
                                 + (self.turn_lag_s * w).tolist(), _TWOS_F), float, 2 * n)
            std = np.sqrt(self.dir_std2 + sq[:n] + sq[n:])
            self._correct(cv, n_cv, z, std, speed > self.v_learn, lag, all_lag, no_lag)
        if theta_measured is not None:
            cm = u & np.isfinite(theta_measured)
            n_cm = _count(cm)
            if n_cm:
                self._correct(cm, n_cm, theta_measured, self.measured_std,
                              np.ones(self.n, bool), lag, all_lag)
        sv = abs_v > self.v_min
        if moving is not None:
            sv &= moving
        n_sv = _count(sv)
        if n_sv:
            # the streaming filter's lam_l where the windows are equal (the same value)
            lam = lam_l if self.same_window else np.where(
                self.speed_window_s == self.lag_settle_s, lam_l,
                _exp(-h / self.speed_window_s))
            num = lam * self.num + h * speed
            den = lam * self.den + h * abs_v
            s = np.minimum(np.maximum(num / den, self.g_lo), self.g_hi)
            if n_sv == n:
                self.num, self.den, self.s = num, den, s
            else:
                self.num = np.where(sv, num, self.num)
                self.den = np.where(sv, den, self.den)
                self.s = np.where(sv, s, self.s)
        if _count(np.isfinite(self._xp)) == self._xp.size:
            return  # (the usual case: x and P finite)
        fin = np.isfinite(x).all(axis=0) & np.isfinite(self.P).all(axis=0)
        bad = u & ~fin
        if _count(bad):
            th = np.where(np.isfinite(x[0]), x[0], self.theta0)
            self.reset(bad, th)
            self.t = np.where(bad, stamp, self.t)
