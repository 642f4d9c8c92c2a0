"""The batch engine against the streaming loop, run by run, and the shared event schedule."""
from __future__ import annotations

import heapq
import math
from pathlib import Path

from histories import random_history
from ipid_controller.core import batch
from ipid_controller.core.batch import BatchRun, BatchUnsupported, check_supported, run_batch
from ipid_controller.core.closed_loop import LoopModel, run_closed_loop
from ipid_controller.core.observer import InputHistory, NoiseEstimator, SNAP_S
from ipid_controller.core.scenario import load_scenario
from ipid_controller.core.schedule import APPLY, ARRIVE, build_schedule, SAMPLE, TICK
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TRACK = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
STAB = load_scenario(ROOT / 'config' / 'paper_stabilization.yaml')
TOL = 1e-9
SERIES = ('t', 'truth', 'meas', 'ref', 'est_p', 'est_dp', 'theta_hat', 'f_hat', 'v', 'omega',
          'xi', 'applied_v', 'noise_t', 'noise')


def assert_same(stream: dict, got: dict, label: str) -> None:
    """Every recorded series within TOL, statuses, alpha indices and drop counts equal."""
    for key in SERIES:
        a, b = np.asarray(stream[key], dtype=float), np.asarray(got[key], dtype=float)
        assert a.shape == b.shape, f'{label}: {key} shape {a.shape} != {b.shape}'
        assert np.array_equal(np.isnan(a), np.isnan(b)), f'{label}: {key} nan pattern'
        d = float(np.nanmax(np.abs(a - b))) if a.size else 0.0
        assert d <= TOL, f'{label}: {key} differs by {d:.3g}'
    for key in ('status', 'alpha_index', 'dropped'):
        assert np.array_equal(np.asarray(stream[key]), np.asarray(got[key])), f'{label}: {key}'


def check_runs(runs: list[BatchRun], duration_s: float = 20.0) -> list[dict]:
    """Run ``runs`` through both engines and compare each; return the streaming results."""
    got = run_batch(runs, duration_s)
    streams = []
    for r, g in zip(runs, got):
        s = batch.stream_run(r, duration_s)  # run_closed_loop with the run's arguments
        assert_same(s, g, f'{r.preset} seed {r.seed} {r.loop} {dict(r.sim)}')
        streams.append(s)
    return streams


@pytest.mark.parametrize('preset', [None, 'feedback_linearization', 'kanayama'])
@pytest.mark.parametrize('heading', ['adaptive', 'fused'])
def test_presets_on_both_scenarios_equal_the_streaming_loop(preset, heading):
    runs = []
    for sc in (TRACK, STAB):
        ctrl = {**sc.controller, 'heading.mode': heading, 'delay.command_s': 0.01}
        for seed in (1, 2):
            runs.append(BatchRun(ctrl, dict(sc.sim), seed, LoopModel(cmd_latency_s=0.01),
                                 preset))
    streams = check_runs(runs)
    if preset is None:  # the stabilisation runs went through the goal hold (in and out)
        assert any(np.any(s['v'][-100:] == 0.0) for s in streams[2:])


# the fault rows of bench/bench_faults.py: (sim overrides, loop model, controller overrides)
FAULTS = [
    ({}, LoopModel(jitter_s=0.002, stall_prob=0.01, stall_max_s=0.1), {}),
    ({}, LoopModel(drop_prob=0.1), {}),
    ({}, LoopModel(cmd_latency_s=0.02), {'delay.command_s': 0.0}),
    ({}, LoopModel(cmd_latency_s=0.02), {'delay.command_s': 0.04}),
    ({}, LoopModel(transport_s=0.005, cmd_latency_s=0.02), {'delay.command_s': 0.02}),
    ({'fault.v_scale': 0.7}, LoopModel(), {}),
    ({'fault.v_scale': 1.3}, LoopModel(), {}),
    ({'fault.omega_scale': 0.7}, LoopModel(), {}),
    ({'fault.omega_bias': 0.3}, LoopModel(), {}),
    ({'fault.lag_s': 0.05}, LoopModel(), {}),
    ({'fault.lag_s': 0.1}, LoopModel(cmd_latency_s=0.01), {'delay.command_s': 0.01}),
    ({'fault.omega_scale': 0.7}, LoopModel(), {'heading.mode': 'fused'}),
]


def test_fault_rows_equal_the_streaming_loop_in_one_batch():
    runs = [BatchRun({**TRACK.controller, 'delay.command_s': loop.cmd_latency_s, **over},
                     {**TRACK.sim, **sim}, 3, loop)
            for sim, loop, over in FAULTS]
    runs.append(BatchRun(dict(TRACK.controller), {**TRACK.sim, 'fault.omega_scale': 0.7}, 3,
                         LoopModel(), 'kanayama'))
    streams = check_runs(runs)
    # the branches these rows exist for were taken: stalls, drops, gate rejections, timeouts
    jitter, drops, omega = streams[0], streams[1], streams[11]
    assert np.max(np.diff(jitter['t'])) > 0.05
    assert len(drops['t']) == 2001 and int(drops['dropped']) == 0
    assert int(omega['dropped']) > 25 and 'timeout' in set(omega['status'].tolist())
    # the lag rows: the robot's v trails the command (the lagged integration was used)
    lag = streams[9]
    assert np.max(np.abs(lag['applied_v'][1:] - lag['v'][:-1])) > 0.01
    # with the lag state the 100 ms row tracks (it diverged before the lag was estimated);
    # the adaptive heading's rejection/timeout/restart path: test_lag_state_paths_...
    assert metrics_rmse(streams[10]) < 0.1


WAYPOINTS = {**{k: v for k, v in TRACK.controller.items()
                if not k.startswith(('reference.x', 'reference.y'))},
             'reference.type': 'waypoints'}


def test_lag_state_paths_equal_the_streaming_loop(monkeypatch):
    """
    The adaptive heading's lag L where its timing matters, run by run within 1e-9.

    A path that ends (the reference stops: the law's latency drops L; since the lag from the
    speed the inputs are pushed at delay.command_s through a first-order lag of L, not at delay
    + L, so the sent history keeps the change times of the others and no push replaces an
    entry), a prior lag (``heading.actuator_lag_s``, its std and random walk), a robot the
    filter cannot follow (100 ms lag and omega x 0.3, below the gain limit 0.5) with a stop
    (gate rejections, timeouts and restarts), and the stabilisation runs (L neither used nor
    learned, the bias at rest).
    """
    popped = []
    push_pos = batch._Group._push_pos

    def spy(self, h, count, t):
        pos = push_pos(self, h, count, t)
        popped.append(int(np.count_nonzero(pos <= count)))
        return pos

    monkeypatch.setattr(batch._Group, '_push_pos', spy)
    prior = {**WAYPOINTS, 'heading.actuator_lag_s': 0.05, 'heading.lag_std0': 0.02,
             'heading.q_lag': 1e-4}
    runs = [BatchRun(WAYPOINTS, {**TRACK.sim, 'fault.lag_s': 0.1, 'fault.omega_scale': 0.3}, 3,
                     LoopModel(cmd_latency_s=0.01)),
            BatchRun(prior, {**TRACK.sim, 'fault.lag_s': 0.05}, 4),
            BatchRun(WAYPOINTS, {**TRACK.sim, 'fault.lag_s': 0.05}, 4, LoopModel(), 'kanayama'),
            BatchRun(dict(STAB.controller), {**STAB.sim, 'fault.omega_bias': 0.2}, 4),
            BatchRun(dict(STAB.controller), {**STAB.sim, 'fault.lag_s': 0.1}, 4)]
    streams = check_runs(runs, duration_s=10.0)
    assert popped and sum(popped) == 0  # pushes at t_now + delay only: appended
    assert int(streams[0]['dropped']) > 25 and 'timeout' in set(streams[0]['status'].tolist())
    assert np.all(streams[1]['v'][-50:] == 0.0) or np.all(np.abs(streams[1]['v'][-50:]) < 0.05)


def test_default_runs_go_through_the_batch_engine():
    """The default configuration (adaptive heading) and the fault rows are not refused."""
    check_supported([BatchRun({**sc.controller, 'delay.command_s': loop.cmd_latency_s, **over},
                              {**sc.sim, **sim}, 1, loop, preset)
                     for sc in (TRACK, STAB) for sim, loop, over in FAULTS
                     for preset in (None, 'feedback_linearization', 'kanayama', 'paper',
                                    'paper_fused_heading')])


def test_adaptive_heading_variants_and_both_stampings_equal_the_streaming_loop():
    base = dict(TRACK.controller)
    transport = LoopModel(transport_s=0.005, cmd_latency_s=0.02)
    told = {**base, 'delay.command_s': 0.02}
    runs = [
        BatchRun({**base, 'heading.compensate': False}, {**TRACK.sim, 'fault.omega_scale': 0.7},
                 5),
        BatchRun({**base, 'heading.use_measured': True}, {**TRACK.sim, 'fault.v_scale': 0.7},
                 5),
        BatchRun({**base, 'heading.mode': 'adaptive'}, dict(TRACK.sim), 5, LoopModel(), 'paper'),
        BatchRun(dict(STAB.controller), {**STAB.sim, 'fault.omega_bias': -0.3}, 5,
                 LoopModel(), 'kanayama'),
        BatchRun(told, dict(TRACK.sim), 5, transport, stamp_on_arrival=True),
        BatchRun(told, dict(TRACK.sim), 5, transport, stamp_on_arrival=False),
        BatchRun({**told, 'measurement.pose_stamp': 'receive'}, dict(TRACK.sim), 5, transport),
    ]
    streams = check_runs(runs, duration_s=8.0)
    # the two stampings differ (so the comparison above checked each of them)
    assert not np.array_equal(streams[4]['v'], streams[5]['v'])
    assert np.array_equal(streams[4]['v'], streams[6]['v'])


def test_ablations_and_noise_modes_equal_the_streaming_loop():
    base = dict(TRACK.controller)
    runs = [
        BatchRun({**base, 'heading.mode': 'velocity'}, dict(TRACK.sim), 4),
        BatchRun({**base, 'alpha.mode': 'switching'}, dict(TRACK.sim), 4),
        BatchRun({**base, 'alpha.mode': 'rotation', 'observer.q_v': 0.5}, dict(TRACK.sim), 4),
        BatchRun({**base, 'observer.meas_std_auto': False, 'observer.q_f': 0.01},
                 dict(TRACK.sim), 4),
        BatchRun({**STAB.controller, 'hold.enabled': False}, dict(STAB.sim), 4),
        BatchRun(base, {**TRACK.sim, 'noise.signal_power': [0.0, 0.0]}, 4),  # causal power
        BatchRun(base, {**TRACK.sim, 'noise.enabled': False}, 4),
        BatchRun(base, {**TRACK.sim, 'noise.std': [0.05, 0.01], 'limits.v_max': 1.0}, 4),
    ]
    check_runs(runs, duration_s=8.0)


def test_paper_recipe_and_algebraic_estimators_equal_the_streaming_loop():
    runs = [BatchRun(dict(sc.controller), dict(sc.sim), 2, LoopModel(cmd_latency_s=0.02),
                     'paper') for sc in (TRACK, STAB)]
    runs += [BatchRun(dict(sc.controller), dict(sc.sim), 2, LoopModel(), 'paper_fused_heading')
             for sc in (TRACK, STAB)]
    runs += [BatchRun({**sc.controller, 'estimator.type': 'algebraic'}, dict(sc.sim), 2,
                      LoopModel(jitter_s=0.002, stall_prob=0.02, stall_max_s=0.05))
             for sc in (TRACK, STAB)]
    streams = check_runs(runs)
    assert metrics_rmse(streams[0]) > 0.5  # the recipe diverges, and the batch with it
    assert metrics_rmse(streams[2]) < metrics_rmse(streams[0])  # the fused heading helps


def metrics_rmse(res: dict) -> float:
    """Steady-state tracking RMSE (t >= 10 s)."""
    ss = res['t'] >= 10.0
    return float(np.sqrt(np.mean(np.sum((res['truth'][ss, :2] - res['ref'][ss]) ** 2, 1))))


def test_runs_of_mixed_structure_come_back_in_order():
    runs = [BatchRun(dict(TRACK.controller), dict(TRACK.sim), s, LoopModel(), p)
            for s, p in ((1, 'kanayama'), (2, None), (3, 'kanayama'), (4, None))]
    got = run_batch(runs, 3.0)
    for r, g in zip(runs, got):
        s = run_closed_loop(r.controller, r.sim, 3.0, r.seed, r.loop, preset=r.preset)
        assert_same(s, g, f'{r.preset} {r.seed}')


def test_unsupported_configurations_are_refused_with_the_reason(monkeypatch):
    with pytest.raises(BatchUnsupported, match='horizon'):
        check_supported([BatchRun({**TRACK.controller, 'timeouts.measurement_s': 1.995},
                                  dict(TRACK.sim), 1)])
    # a parameter the engine does not implement, set away from its default, is refused
    monkeypatch.setattr(batch, 'KNOWN_CONTROLLER', batch.KNOWN_CONTROLLER - {'observer.q_v'})
    with pytest.raises(BatchUnsupported, match='observer.q_v'):
        check_supported([BatchRun({**TRACK.controller, 'observer.q_v': 0.1}, dict(TRACK.sim))])
    check_supported([BatchRun(dict(TRACK.controller), dict(TRACK.sim))])  # at default: fine
    monkeypatch.setattr(batch, 'KNOWN_SIM', batch.KNOWN_SIM - {'fault.v_scale'})
    with pytest.raises(BatchUnsupported, match='fault.v_scale'):
        check_supported([BatchRun(dict(TRACK.controller), {**TRACK.sim, 'fault.v_scale': 0.5})])


def _heap_order(seed: int, loop: LoopModel, ts_ctrl: float, ts_sim: float, duration: float):
    """Event order of the streaming loop before the schedule was extracted (heap of events)."""
    rng = np.random.default_rng(seed + 7919)
    events, seq = [], 0

    def push(t, prio, payload):
        nonlocal seq
        heapq.heappush(events, (t, prio, seq, payload))
        seq += 1

    for j in range(int(math.floor(duration / ts_sim)) + 1):
        push(j * ts_sim, 1, ('sample', j))
    t, k = 0.0, 0
    while t <= duration + 1e-9:
        push(t, 3, ('tick', k))
        period = ts_ctrl + abs(rng.normal(0.0, loop.jitter_s)) if loop.jitter_s else ts_ctrl
        if loop.stall_prob and rng.random() < loop.stall_prob:
            period += rng.uniform(0.0, loop.stall_max_s)
        t += period
        k += 1
    out = []
    while events:
        t, _p, _s, (kind, i) = heapq.heappop(events)
        out.append((t, kind, i))
        if kind == 'sample' and not (loop.drop_prob and rng.random() < loop.drop_prob):
            push(t + loop.transport_s, 2, ('arrive', i))
        elif kind == 'tick':
            push(t + loop.cmd_latency_s, 0, ('apply', i))
    return out


@pytest.mark.parametrize('loop', [
    LoopModel(), LoopModel(cmd_latency_s=0.02, transport_s=0.005),
    LoopModel(jitter_s=0.002, stall_prob=0.05, stall_max_s=0.1, drop_prob=0.2),
    LoopModel(transport_s=0.01, cmd_latency_s=0.01)])
def test_schedule_is_the_event_order_of_the_heap_loop(loop):
    names = {APPLY: 'apply', SAMPLE: 'sample', ARRIVE: 'arrive', TICK: 'tick'}
    s = build_schedule(5, loop, 0.01, 0.01, 3.0)
    got = [(t, names[k], i) for t, k, i in zip(s.events_t.tolist(),
                                               s.events_kind.tolist(),
                                               s.events_index.tolist())]
    assert got == _heap_order(5, loop, 0.01, 0.01, 3.0)
    draws = np.random.default_rng(5)
    assert np.array_equal(s.noise_draws, np.array([draws.standard_normal(3)
                                                   for _ in s.sample_t]))


def test_run_many_sends_refused_runs_to_the_streaming_loop_and_says_why(monkeypatch):
    monkeypatch.setattr(batch, 'KNOWN_CONTROLLER', batch.KNOWN_CONTROLLER - {'observer.q_v'})
    monkeypatch.setattr(batch, 'MIN_BATCH', 1)  # the one supported run on the engine
    runs = [BatchRun({**TRACK.controller, 'observer.q_v': 0.1}, dict(TRACK.sim), 1),
            BatchRun(dict(TRACK.controller), dict(TRACK.sim), 2),
            BatchRun({**TRACK.controller, 'observer.q_v': 0.2}, dict(TRACK.sim), 3)]
    said, mapped = [], []

    def map_fn(fn, jobs):  # what a Pool's map gets: only the refused runs
        mapped.extend(job[0].seed for job in jobs)
        return [fn(job) for job in jobs]

    got = batch.run_many(runs, 2.0, log=said.append, map_fn=map_fn)
    assert said == ['batch engine: controller parameter observer.q_v is not supported away '
                    'from its default: 2 run(s) on the streaming loop']
    assert mapped == [1, 3]
    for r, g in zip(runs, got):
        assert_same(run_closed_loop(r.controller, r.sim, 2.0, r.seed, r.loop), g, str(r.seed))


def test_run_many_sends_groups_smaller_than_min_batch_to_the_streaming_loop(monkeypatch):
    # a group of fewer than MIN_BATCH runs of one structure costs less on the streaming loop
    monkeypatch.setattr(batch, 'MIN_BATCH', 3)
    runs = ([BatchRun(dict(TRACK.controller), dict(TRACK.sim), s) for s in (1, 2, 3)]
            + [BatchRun({**TRACK.controller, 'heading.mode': 'fused'}, dict(TRACK.sim), s)
               for s in (4, 5)])
    mapped, engine = [], []
    orig = batch._run_prepared

    def run_prepared(rs, prepared, duration_s):
        engine.extend(r.seed for r in rs)
        return orig(rs, prepared, duration_s)

    monkeypatch.setattr(batch, '_run_prepared', run_prepared)

    def map_fn(fn, jobs):
        mapped.extend(job[0].seed for job in jobs)
        return [fn(job) for job in jobs]

    said = []
    got = batch.run_many(runs, 1.0, log=said.append, map_fn=map_fn)
    assert engine == [1, 2, 3] and mapped == [4, 5] and said == []  # not a refusal: silent
    for r, g in zip(runs, got):
        assert_same(run_closed_loop(r.controller, r.sim, 1.0, r.seed, r.loop), g, str(r.seed))


def test_random_configurations_in_one_call_equal_the_streaming_loop():
    """Seeded random gains, loop models, faults and presets, mixed in one call (grouped)."""
    rng = np.random.default_rng(13)
    presets = [None, None, 'feedback_linearization', 'kanayama', 'paper']
    runs = []
    for i in range(14):
        sc = TRACK if rng.random() < 0.6 else STAB
        ctrl = {**sc.controller, 'gains.k1': float(rng.uniform(4.0, 200.0)),
                'gains.k2': float(rng.uniform(2.0, 30.0)),
                'observer.q_f': float(10.0 ** rng.uniform(-3, 2)),
                'delay.command_s': float(rng.uniform(0.0, 0.05))}
        loop = LoopModel(transport_s=float(rng.choice([0.0, 0.003])),
                         cmd_latency_s=float(rng.choice([0.0, 0.01, 0.025])),
                         jitter_s=float(rng.choice([0.0, 0.001])),
                         stall_prob=float(rng.choice([0.0, 0.03])), stall_max_s=0.08,
                         drop_prob=float(rng.choice([0.0, 0.15])))
        sim = {**sc.sim, 'fault.v_scale': float(rng.uniform(0.6, 1.4)),
               'fault.omega_bias': float(rng.uniform(-0.3, 0.3))}
        runs.append(BatchRun(ctrl, sim, int(rng.integers(0, 1000)), loop,
                             presets[int(rng.integers(len(presets)))]))
    check_runs(runs, duration_s=4.0)


def _series_equal(a: dict, b: dict) -> bool:
    """Every series of two batch results bit for bit (NaN where NaN)."""
    return all(np.array_equal(a[k], b[k], equal_nan=np.asarray(a[k]).dtype.kind == 'f')
               for k in a)


def test_streak_checkpoints_change_nothing(monkeypatch):
    """
    Rejection streaks resumed from checkpoints: the same series as propagating every piece.

    The omega x 0.6 and actuator lag rows reject measurements for many ticks in a row; the
    batch then resumes those runs from their checkpoint (``_propagate_resumed``). Run once as
    is and once with the checkpoints off (every propagation over every piece): bit-identical,
    and the first equals the streaming loop within 1e-9.
    """
    skipped = []
    resumed = batch._Group._propagate_resumed

    def spy(self, pieces, m, with_p, jv):
        ok = m & (self.ck_n > 0) & (self.ck_obs == self.obs_t) & (self.ck_lo == pieces.lo)
        skipped.append(int(self.ck_n[ok].max()) if np.any(ok) else 0)
        return resumed(self, pieces, m, with_p, jv)

    monkeypatch.setattr(batch._Group, '_propagate_resumed', spy)
    runs = [BatchRun({**TRACK.controller, **over}, {**TRACK.sim, **sim}, seed)
            for seed in (1, 2)
            for sim, over in (({'fault.omega_scale': 0.6}, {'heading.mode': 'fused'}),
                              ({'fault.omega_scale': 0.6}, {}), ({}, {}))]
    runs += [BatchRun(dict(TRACK.controller), {**TRACK.sim, 'fault.lag_s': 0.1}, 5)]
    got = run_batch(runs, 8.0)
    assert max(skipped) >= 5  # a streak long enough was resumed: pieces were skipped
    for r, g in zip(runs, got):
        assert_same(batch.stream_run(r, 8.0), g, f'seed {r.seed} {dict(r.sim)}')
    monkeypatch.setattr(batch, 'CK_MIN', 10 ** 9)  # checkpoints off
    skipped.clear()
    without = run_batch(runs, 8.0)
    assert not skipped
    for a, b in zip(got, without):
        assert _series_equal(a, b)


def test_uniform_and_mixed_lag_sub_steps_equal_the_streaming_loop():
    """
    Actuator lag: a group whose runs all sub-step alike (one unmasked loop) and a mixed one.

    Three seeds of one lag and loop model share every event time: every sub-step of the group
    is taken by every run (the unmasked path). Lags of 30 and 100 ms with another latency
    and jitter sub-step differently (masked). Both equal the streaming loop run by run.
    """
    sim = {**TRACK.sim, 'fault.lag_s': 0.05}
    uniform = [BatchRun(dict(TRACK.controller), sim, seed) for seed in (1, 2, 3)]
    scheds = [build_schedule(r.seed, r.loop, 0.01, 0.01, 5.0) for r in uniform]
    assert all(np.array_equal(s.events_t, scheds[0].events_t) for s in scheds)
    check_runs(uniform, duration_s=5.0)
    mixed = [BatchRun({**TRACK.controller, 'delay.command_s': 0.01},
                      {**TRACK.sim, 'fault.lag_s': 0.03}, 1, LoopModel(cmd_latency_s=0.01)),
             BatchRun(dict(TRACK.controller), {**TRACK.sim, 'fault.lag_s': 0.1}, 2,
                      LoopModel(jitter_s=0.002)),
             BatchRun(dict(TRACK.controller), sim, 3)]
    check_runs(mixed, duration_s=5.0)


def test_windows_are_the_gathered_windows():
    """``_windows`` (one slice, or a sliding view) equals a gather with index arrays."""
    rng = np.random.default_rng(3)
    buf = rng.standard_normal((5, 2 * 7, 2))
    for rows, start in ((np.arange(5), np.full(5, 3)), (np.arange(5), np.array([0, 6, 2, 2, 5])),
                        (np.array([1, 3]), np.array([4, 4]))):
        want = buf[rows[:, None], start[:, None] + np.arange(7)]
        got = batch._windows(buf, rows, start, 7)
        assert got.flags.c_contiguous and np.array_equal(got, want)


def test_wrap_in_place_is_wrap_bit_for_bit():
    """``_wrap_in_place`` (np.mod only outside (0, 2 pi) after + pi) gives ``_wrap``'s bits."""
    rng = np.random.default_rng(5)
    tp = 2.0 * math.pi
    edge = [0.0, -0.0, math.pi, -math.pi, tp, -tp, 3.0 * math.pi, -3.0 * math.pi, math.nan,
            math.inf, -math.inf, 5e-324, -5e-324, 1e300, -1e300,
            np.nextafter(math.pi, 0.0), np.nextafter(math.pi, 4.0),
            np.nextafter(-math.pi, 0.0), np.nextafter(-math.pi, -4.0)]
    a = np.concatenate([edge, rng.uniform(-4.0, 4.0, 4000), rng.uniform(-1e4, 1e4, 400),
                        math.pi + 1e-12 * rng.standard_normal(400),
                        -math.pi + 1e-12 * rng.standard_normal(400)])
    a = np.concatenate([a, np.zeros(-len(a) % 8)]).reshape(8, -1)
    with np.errstate(all='ignore'):
        want = batch._wrap(a).view(np.int64)
        assert np.array_equal(batch._wrap_in_place(a.copy()).view(np.int64), want)
        cols = list(range(0, a.shape[1], 3))  # a column gather: not C-contiguous
        part = a[:, cols]
        assert not part.flags.c_contiguous
        assert np.array_equal(batch._wrap_in_place(part).view(np.int64), want[:, cols])


def test_lag_and_use_of_f_are_values_one_group_equals_the_streaming_loop(monkeypatch):
    """
    Runs with and without an actuator lag and with and without F share one group.

    The lagged run's sub-steps gather only that run; the feedback-linearisation preset differs
    from the default only by ``controller.use_f``. A 100 ms latency makes more input pieces than
    one window of ``_pieces`` holds. Each run equals the streaming loop within 1e-9.
    """
    groups, longest = [], []
    init, pieces = batch._Group.__init__, batch._Group._pieces

    def spy_init(self, runs, *args, **kwargs):
        groups.append(len(runs))
        init(self, runs, *args, **kwargs)

    def spy_pieces(self, *args, **kwargs):
        out = pieces(self, *args, **kwargs)
        longest.append(len(out[0]))
        return out

    monkeypatch.setattr(batch._Group, '__init__', spy_init)
    monkeypatch.setattr(batch._Group, '_pieces', spy_pieces)
    ctrl = dict(TRACK.controller)
    runs = [BatchRun(ctrl, dict(TRACK.sim), 1),
            BatchRun(ctrl, {**TRACK.sim, 'fault.lag_s': 0.05}, 2),
            BatchRun(ctrl, dict(TRACK.sim), 3, preset='feedback_linearization'),
            BatchRun({**ctrl, 'delay.command_s': 0.1}, dict(TRACK.sim), 4,
                     LoopModel(cmd_latency_s=0.1))]
    check_runs(runs, duration_s=6.0)
    assert groups == [4]
    assert max(longest) > batch._WIN_N  # a propagation over more than one window of pieces


def test_shared_schedule_pieces_in_floats_are_the_general_path_bit_for_bit(monkeypatch):
    """
    Runs that share their schedule find their input pieces once (``_pieces_same``).

    Forty seeds of the default tracking run (an observer rejects a measurement, so the
    search pointers part and meet again): nearly every search takes the shared path, the
    heading filter predicts over the shared pieces, most observer updates walk one snapped
    piece (``_obs_pieces``: the command pushed at ``t_now + delay`` misses the next stamp by
    about 1e-15 s, and the plain pieces have two or three), and the results are
    bit-identical to the same runs with the shared path (and the shared Q) switched off,
    which the streaming loop checks elsewhere.
    """
    runs = [BatchRun(dict(TRACK.controller), dict(TRACK.sim), seed) for seed in range(1, 41)]
    searches, shared, heading = [], [], []
    pieces, same = batch._Group._pieces, batch._Group._pieces_same
    predict_same = batch._AdaptiveHeadings._predict_same
    reused = []  # heading predictions that started from theta_at's first piece
    walked = []  # (observer pieces, plain pieces) of each update with P
    obs_pieces = batch._Group._obs_pieces

    def spy_predict(self, pieces, sent, th_c=None):  # the heading filter over shared pieces
        out = predict_same(self, pieces, sent, th_c)
        heading.append(out)
        if th_c is not None and (th_c[0], th_c[1]) == (pieces.hf[0], pieces.jf[0]):
            reused.append('heading')
        return out

    def spy_obs(self, t0, t1, m, t1_same=False, plain=None):  # (plain: the heading's)
        out = obs_pieces(self, t0, t1, m, t1_same, plain)
        walked.append((len(out[0]), len(plain[0]), out[0].hf is not None))
        return out

    def spy_pieces(self, *args, **kwargs):
        searches.append(self._same_hist and not self._lo_same)  # pointers parted
        return pieces(self, *args, **kwargs)

    def spy_same(self, *args, **kwargs):
        shared.append(1)
        return same(self, *args, **kwargs)

    monkeypatch.setattr(batch._Group, '_pieces', spy_pieces)
    monkeypatch.setattr(batch._Group, '_pieces_same', spy_same)
    monkeypatch.setattr(batch._AdaptiveHeadings, '_predict_same', spy_predict)
    monkeypatch.setattr(batch._Group, '_obs_pieces', spy_obs)
    fast = run_batch(runs, 3.0)
    assert len(shared) > 0.9 * len(searches) and any(searches)
    assert sum(heading) > 250  # of about 300 updates
    assert reused.count('heading') > 200  # 244
    fewer = [w for w in walked if w[2] and w[0] == 1 and w[1] > 1]  # snapped, shared path
    assert len(fewer) > 0.8 * len(walked), (len(fewer), len(walked))
    reset = batch._Group._reset_state

    def general(self):
        reset(self)
        self._same_hist, self._qf0 = False, None

    monkeypatch.setattr(batch._Group, '_reset_state', general)
    shared.clear()
    heading.clear()
    reused.clear()
    walked.clear()
    slow = run_batch(runs, 3.0)
    assert not shared and not heading and not reused
    assert sum(w[0] == 1 and w[1] > 1 for w in walked) > 0.8 * len(walked)  # arrays: the same
    for a, b in zip(fast, slow):
        for key, val in a.items():
            assert np.asarray(val).tobytes() == np.asarray(b[key]).tobytes(), key


def _bare_group(hists: list[InputHistory], same: bool) -> batch._Group:
    """Make a ``_Group`` of only what ``_pieces`` reads: the histories ``hists``, one a run."""
    g = object.__new__(batch._Group)
    n = len(hists)
    cap = max(len(h._t) - h._i0 for h in hists) + 3
    g.n, g.j_cap = n, cap - 2
    g.H_t = np.full((n, cap), np.inf)
    g.H_t[:, 0] = -np.inf  # (position 0: b = 0 since -inf)
    g.H_b = np.zeros((cap, n, 2))
    for r, h in enumerate(hists):
        ts, bs = h._t[h._i0:], h._b[h._i0:]
        g.H_t[r, 1:1 + len(ts)] = ts
        g.H_b[1:1 + len(ts), r] = bs
    g._Htf, g.ar, g._base = g.H_t.reshape(-1), np.arange(n), np.arange(n) * cap
    g.lo = np.ones(n, dtype=np.int64)
    g._same_hist, g._lo_same = same, True
    g.obs_t, g.last_stamp = np.full(n, -np.inf), np.full(n, -np.inf)  # (not one array)
    return g


def _near(rng, hist: InputHistory, t: float) -> float:
    """Draw a time after ``t``: often a rounding (or 4e-13, 2e-12 s) off a later change."""
    later = [c for c in hist._t[hist._i0:] if c > t + 1e-9]
    if later and rng.random() < 0.7:
        return later[min(int(rng.integers(0, 3)), len(later) - 1)] + float(rng.choice(
            [-2e-12, -4e-13, -1e-15, 0.0, 1e-15, 4e-13, 2e-12]))
    return t + (rng.random() * 0.05 if rng.random() < 0.8 else rng.random() * 1e-12)


@pytest.mark.parametrize('same', [False, True])
def test_observer_pieces_are_the_streaming_histories_snapped_pieces(same):
    """
    ``_obs_pieces`` is ``InputHistory.pieces(t0, t1, SNAP_S)`` of each run, bit for bit.

    Random histories (a run each, or one for all: the float path ``_pieces_same``), updates
    from times at or a rounding off a change to times at or a rounding off a later one (and
    intervals of 2e-12 s or less: nothing snapped), each run's ``t0`` never decreasing; some
    runs left out. The durations, values, start pointer and the position of the value at
    ``t1 - SNAP_S`` are the streaming history's, also when made from the plain pieces
    (kept where no change is that close to an end, changed where one is close to ``t1``
    only); the plain pieces (``_pieces``) are ``pieces(t0, t1)``, and the snap changed some.
    """
    rng = np.random.default_rng(7 + same)
    snapped = kept = derived = 0
    for case in range(60):
        n = 1 if same else 4
        hists = [random_history(rng, 0.0, 300)[0] for _ in range(n)]
        if same:
            hists = hists * 3
        ar = np.arange(len(hists))
        g = _bare_group(hists, same)
        calls = []
        pieces = g._pieces

        def counted(*args, calls=calls, pieces=pieces):
            calls.append(1)
            return pieces(*args)

        g._pieces = counted
        t0 = np.zeros(len(hists))
        for _k in range(25):
            t1 = np.array([_near(rng, h, t) for h, t in zip(hists, t0)])
            if same:
                t1[:] = t1[0]
            m = rng.random(len(hists)) < 0.8 if not same else np.ones(len(hists), dtype=bool)
            for mode in ('snap', 'given', 'plain'):
                snap = mode != 'plain'
                with np.errstate(all='ignore'):  # (as _Group.run: the runs left out)
                    if mode == 'snap':
                        ps, jv = g._obs_pieces(t0, t1, m)
                    elif mode == 'given':  # from the plain pieces (arrays), or searched
                        plain = g._pieces(t0, t1, m)
                        searches = calls[:]
                        ps, jv = g._obs_pieces(t0, t1, m, False, plain)
                        kept += ps is plain[0]
                        derived += ps is not plain[0] and calls == searches
                    else:
                        ps, jv = g._pieces(t0, t1, m)
                assert (ps.hf is not None) == (same and len(ps) > 0)
                h, j = (ps.h, ps.j) if len(ps) else (np.zeros((0, len(hists))),) * 2
                for r in ar[m]:
                    hist = hists[r]
                    want = hist.pieces(t0[r], t1[r], SNAP_S if snap else 0.0)
                    k = len(want)
                    assert np.all(h[k:, r] == 0.0), case
                    got = [(float(h[i, r]), tuple(g.H_b[int(j[i, r]), r])) for i in range(k)]
                    assert got == [(d, tuple(b)) for d, b in want], (case, r, snap)
                    sn = SNAP_S if snap and t1[r] - t0[r] > 2.0 * SNAP_S else 0.0
                    ts = np.array(hist._t[hist._i0:])
                    jr = jv if isinstance(jv, int) else jv[r]
                    assert jr == np.count_nonzero(ts <= t1[r] - sn), (case, r)
                    lo = ps.lo if isinstance(ps.lo, int) else ps.lo[r]
                    assert lo == 1 + np.count_nonzero(ts <= t0[r] + sn), (case, r)
                    if mode == 'snap':
                        snapped += want != hist.pieces(t0[r], t1[r])
            t0 = np.where(m, t1, t0)  # (the observer's obs_t after a fused measurement)
    assert snapped > 100, snapped
    assert same or (kept > 100 and derived > 100), (kept, derived)  # (floats: searched)


@pytest.mark.parametrize('loop', [LoopModel(), LoopModel(cmd_latency_s=0.02, transport_s=0.005),
                                  LoopModel(jitter_s=0.002, stall_prob=0.01),
                                  LoopModel(drop_prob=0.1)])
def test_schedules_shared_between_seeds_are_build_schedule_s(loop):
    """``_schedule`` (events shared while the loop draws nothing) equals ``build_schedule``."""
    cache: dict = {}
    for seed in (3, 4, 11, 3):
        for noise in (True, False):
            got = batch._schedule(cache, seed, loop, 0.01, 0.01, 2.0, noise)
            want = build_schedule(seed, loop, 0.01, 0.01, 2.0, noise)
            for name in want.__dataclass_fields__:
                a, b = getattr(got, name), getattr(want, name)
                assert a.dtype == b.dtype and np.array_equal(a, b), (seed, noise, name)


def test_noise_estimate_squares_a_bounded_range_while_a_run_falls_behind(monkeypatch):
    # a run that fuses half the samples of the others (half its samples dropped) in the same
    # group: the squared second differences are done incrementally from the slowest run's
    # count, so while that run falls behind the range done at an estimate grows with the
    # gap (the fault rows' groups took 1.3 x longer so); past two windows each window is
    # taken from its samples instead, and the results stay the streaming loop's
    spans, direct = [], []
    orig, orig_windows = batch._Group._ne_squares, batch._windows

    def squares(self, lo, hi):
        spans.append(hi - lo)
        orig(self, lo, hi)

    def windows(buf, rows, start, n, views):
        direct.append(n)
        return orig_windows(buf, rows, start, n, views)

    monkeypatch.setattr(batch._Group, '_ne_squares', squares)
    monkeypatch.setattr(batch, '_windows', windows)
    runs = [BatchRun(TRACK.controller, dict(TRACK.sim), seed, LoopModel()) for seed in (1, 2, 3)]
    runs.append(BatchRun(TRACK.controller, dict(TRACK.sim), 4, LoopModel(drop_prob=0.5)))
    check_runs(runs, 12.0)  # the slow run 600 samples behind at the end
    window = NoiseEstimator().window
    assert spans, 'the squares were never done incrementally'
    assert max(spans) <= 2 * window, f'a range of {max(spans)} samples squared at once'
    assert direct, 'no window was taken from its samples while the run was behind'


def test_restart_forgets_the_observer_time_and_keeps_the_last_stamp():
    # after a tick every run fused, the observer's time and the last accepted stamp are one
    # array; a restart (the law's output not finite) must forget the first only, as the
    # streaming Controller does, or the run times out at its next tick without a sample
    runs = [BatchRun(dict(TRACK.controller), dict(TRACK.sim), s) for s in range(1, 6)]
    cache: dict = {}
    group = batch._Group(runs, [batch._prepare(r, cache) for r in runs], 0.5, {})
    group.run()
    last = group.last_stamp.copy()
    m = np.zeros(5, dtype=bool)
    m[1] = True
    group._restart(m)
    assert np.array_equal(group.last_stamp, last) and np.all(np.isfinite(last))
    assert group.obs_t[1] == -np.inf and np.array_equal(group.obs_t[~m], last[~m])
    if group.hd is not None:  # the heading filter forgets its time too, not the stamp's
        assert group.hd.t[1] == -np.inf and np.array_equal(group.last_stamp, last)
