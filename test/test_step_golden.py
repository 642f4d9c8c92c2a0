"""
Golden test of ``Controller.step``: the same step calls give the recorded outputs.

``test/data/step_golden.npz`` holds, per case, every step call of an offline closed-loop run
(the step time and the measurement handed to the step, or none) and every field of the
``StepOutput`` it returned, recorded with the controller as it was before the step was made
cheaper (issue 9, item 2). The test replays the same calls, open loop, into a fresh controller
built from the same fully explicit parameters (every controller and reference parameter is
stored with the case, so a later change of a default cannot change the case) and compares
every field: numbers within 1e-9 (absolute, or relative for values above 1), strings, indices
and flags exactly. The scalar step of issue 9 is within 3e-12 of the recording (the paper
preset bit-identical): it sums the 3 x 3 and 2 x 2 products in its own order where numpy's
matmul used BLAS, and keeps the covariance exactly symmetric where the old one was symmetrised
after each update; nothing else differs.

Cases: the paper tracking and stabilisation scenarios for each preset (the default with
``heading.mode: fused`` set explicitly), a live loop's faults (``LoopModel``: latency,
transport, jitter, stalls, drops), an observer variant (rotation alpha, ``q_v``, fixed noise,
heading from the velocity), and bad input: NaN, inf, huge, out-of-order, duplicate and future
stamps, a burst of outliers that restarts the filter, a measurement gap past the timeout, and
step times that are NaN or go backwards.

``test/data/step_golden_adaptive.npz`` holds the same for the adaptive heading (issue 8's
default, ``ADAPTIVE_CASES``), recorded before its step was made cheaper (issue 9), with the
measurement's heading: tracking, an actuator lag of 50 ms and a turn-rate gain of 0.7 in the
simulator (``SIM_EXTRA``), the measured heading fused (``noise.theta_std``), stabilisation (the
three-state filter at the goal), the loop faults, kanayama with a lag, and the bad input. The
cheaper step reproduces them bit for bit (the filter does the same operations in the same
order; see ``core/heading.py``). The cases ``adaptive_tracking_omega_scale`` and
``adaptive_tracking_bad_input`` were re-recorded (those two only) for the adaptive heading's
reversal hold (issue 8), which changes their outputs on purpose; then all of them (the moving
ones change, the stabilisation case is the same) for the lag from the speed and the commands
through a first-order lag (issue 8's 100 ms lag row), which change the adaptive step's
inputs and its lag on purpose.

Re-record (only on purpose, with the code whose outputs are the contract):
``PYTHONPATH=. python test/test_step_golden.py --record`` (``--record-adaptive`` for the
adaptive cases).
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
import sys

from ipid_controller.core import closed_loop
from ipid_controller.core.alpha import alpha_entries, alpha_matrix, AlphaMode
from ipid_controller.core.controller import Controller, ControllerConfig, Measurement, PRESETS
from ipid_controller.core.params import CONTROLLER_PARAMS, REFERENCE_PARAMS
from ipid_controller.core.references import reference_from_dict
from ipid_controller.core.scenario import load_scenario
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / 'test' / 'data' / 'step_golden.npz'
GOLDEN_ADAPTIVE = ROOT / 'test' / 'data' / 'step_golden_adaptive.npz'
TOL = 1e-9

FAULTS = {'transport_s': 0.004, 'cmd_latency_s': 0.02, 'jitter_s': 0.002, 'stall_prob': 0.02,
          'stall_max_s': 0.08, 'drop_prob': 0.1}

# name: (scenario, preset, extra parameters, duration (s), loop model, bad input)
CASES = {
    'tracking_default': ('paper_tracking', 'default', {}, 10.0, {}, False),
    'tracking_paper': ('paper_tracking', 'paper', {}, 10.0, {}, False),
    'tracking_feedback_linearization': ('paper_tracking', 'feedback_linearization', {}, 10.0,
                                        {}, False),
    'tracking_kanayama': ('paper_tracking', 'kanayama', {}, 10.0, {}, False),
    'stabilization_default': ('paper_stabilization', 'default', {}, 20.0, {}, False),
    'stabilization_paper': ('paper_stabilization', 'paper', {}, 6.0, {}, False),
    'stabilization_feedback_linearization': ('paper_stabilization', 'feedback_linearization',
                                             {}, 20.0, {}, False),
    'stabilization_kanayama': ('paper_stabilization', 'kanayama', {}, 10.0, {}, False),
    'tracking_default_faults': ('paper_tracking', 'default', {'delay.command_s': 0.02}, 10.0,
                                FAULTS, False),
    'stabilization_kanayama_faults': ('paper_stabilization', 'kanayama', {}, 8.0, FAULTS,
                                      False),
    'tracking_observer_variant': ('paper_tracking', 'default',
                                  {'alpha.mode': 'rotation', 'observer.q_v': 0.5,
                                   'observer.meas_std_auto': False,
                                   'observer.meas_std': [0.03, 0.02],
                                   'heading.mode': 'velocity'}, 6.0, {}, False),
    'tracking_default_bad_input': ('paper_tracking', 'default', {}, 8.0, {}, True),
    'tracking_paper_bad_input': ('paper_tracking', 'paper', {}, 8.0, {}, True),
}
# issue 9: the adaptive heading (issue 8's default), recorded before its step was made cheaper,
# in GOLDEN_ADAPTIVE (the measurement's heading kept too); the simulator's faults in SIM_EXTRA
ADAPTIVE = {'heading.mode': 'adaptive'}
ADAPTIVE_CASES = {
    'adaptive_tracking': ('paper_tracking', 'default', ADAPTIVE, 10.0, {}, False),
    'adaptive_tracking_lag': ('paper_tracking', 'default', ADAPTIVE, 10.0, {}, False),
    'adaptive_tracking_omega_scale': ('paper_tracking', 'default', ADAPTIVE, 10.0, {}, False),
    'adaptive_tracking_measured': ('paper_tracking', 'default',
                                   {**ADAPTIVE, 'heading.use_measured': True}, 10.0, {}, False),
    'adaptive_stabilization': ('paper_stabilization', 'default', ADAPTIVE, 15.0, {}, False),
    'adaptive_tracking_faults': ('paper_tracking', 'default',
                                 {**ADAPTIVE, 'delay.command_s': 0.02}, 10.0, FAULTS, False),
    'adaptive_kanayama_lag': ('paper_tracking', 'kanayama', ADAPTIVE, 8.0, {}, False),
    'adaptive_tracking_bad_input': ('paper_tracking', 'default', ADAPTIVE, 8.0, {}, True),
}
SIM_EXTRA = {'adaptive_tracking_lag': {'fault.lag_s': 0.05},
             'adaptive_tracking_omega_scale': {'fault.omega_scale': 0.7},
             'adaptive_tracking_measured': {'noise.theta_std': 0.02, 'fault.omega_scale': 0.8},
             'adaptive_kanayama_lag': {'fault.lag_s': 0.05}}
CASES.update(ADAPTIVE_CASES)


def case_params(name: str) -> dict:
    """Every controller and reference parameter of a case, explicitly (preset merged in)."""
    scenario, preset, extra, _dur, _loop, _bad = CASES[name]
    flat = {s.name: s.default for s in CONTROLLER_PARAMS}
    flat.update({s.name: s.default for s in REFERENCE_PARAMS})
    flat['heading.mode'] = 'fused'  # today's default, pinned (issue 8 changes the default)
    sc = load_scenario(ROOT / 'config' / f'{scenario}.yaml')
    flat.update(sc.controller)
    flat.update(PRESETS[preset])
    flat.update(extra)
    return flat


def _corrupt(k: int, t: float, m, prev):
    """Bad input schedule by step index: returns the (possibly changed) step time and input."""
    if 500 <= k < 540:  # 0.4 s without measurements: past timeouts.measurement_s
        return t, None
    if k == 600:
        return math.nan, m
    if k == 610:
        return t - 0.05, m
    if m is None:
        return t, m
    bad = {300: lambda: m._replace(x=math.nan), 310: lambda: m._replace(y=math.inf),
           320: lambda: m._replace(stamp=math.nan), 330: lambda: m._replace(x=1e12),
           340: lambda: m._replace(x=m.x + 5e3), 350: lambda: m._replace(stamp=m.stamp - 0.05),
           355: lambda: m._replace(stamp=prev.stamp) if prev is not None else m,
           360: lambda: m._replace(stamp=m.stamp + 5.0), 620: lambda: m._replace(x=-math.inf),
           630: lambda: m._replace(y=-1e300)}
    if k in bad:
        return t, bad[k]()
    if 370 <= k < 400:  # a burst of outliers: rejected, then the filter restarts on them
        return t, m._replace(x=m.x + 1.0)
    return t, m


def record_case(name: str) -> dict[str, np.ndarray]:
    """Run the case's closed loop; return its step calls and outputs as arrays."""
    scenario, _preset, _extra, duration, loop, bad = CASES[name]
    sc = load_scenario(ROOT / 'config' / f'{scenario}.yaml')
    flat = case_params(name)
    sim = {**sc.sim, **SIM_EXTRA.get(name, {})}
    calls: list = []
    outs: list = []
    orig = Controller.step
    state = {'k': 0, 'prev': None}

    def step(self, t, m=None):
        k = state['k']
        state['k'] += 1
        if bad:
            t, m = _corrupt(k, t, m, state['prev'])
        if m is not None:
            state['prev'] = m
        calls.append((t, m))
        out = orig(self, t, m)
        outs.append(out)
        return out

    Controller.step = step
    try:
        closed_loop.run_closed_loop(flat, sim, duration, 1, closed_loop.LoopModel(**loop))
    finally:
        Controller.step = orig
    data = {'params': np.array(json.dumps(flat, sort_keys=True)),
            't': np.array([c[0] for c in calls]),
            'has_m': np.array([c[1] is not None for c in calls]),
            'm': np.array([tuple(c[1][:4]) if c[1] is not None
                           else (0.0, 0.0, 0.0, math.nan) for c in calls])}
    for f in dataclasses.fields(outs[0]):
        vals = [getattr(o, f.name) for o in outs]
        if f.name == 'status':
            data['out.' + f.name] = np.array(vals, dtype=str)
        else:
            data['out.' + f.name] = np.array([np.asarray(v, dtype=float) for v in vals])
    return data


def record(adaptive: bool = False) -> None:
    """Write the golden file (``adaptive``: the adaptive heading's) from the current code."""
    path = GOLDEN_ADAPTIVE if adaptive else GOLDEN
    names = [n for n in CASES if (n in ADAPTIVE_CASES) == adaptive]
    arrays = {}
    for name in names:
        for key, val in record_case(name).items():
            arrays[f'{name}/{key}'] = val
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    print(f'wrote {path} ({path.stat().st_size} bytes, {len(names)} cases)')


def _load(name: str) -> dict[str, np.ndarray]:
    with np.load(GOLDEN_ADAPTIVE if name in ADAPTIVE_CASES else GOLDEN) as z:
        return {k.split('/', 1)[1]: z[k] for k in z.files if k.startswith(name + '/')}


def replay(g: dict[str, np.ndarray]) -> list:
    """Step a fresh controller through the recorded calls; return its outputs."""
    ctrl = Controller(ControllerConfig.from_params(json.loads(str(g['params']))))
    outs = []
    for t, has_m, m in zip(g['t'], g['has_m'], g['m']):
        meas = Measurement(*(float(e) for e in m)) if has_m else None
        outs.append(ctrl.step(float(t), meas))
    return outs


@pytest.mark.parametrize('name', list(CASES))
def test_step_repeats_the_recorded_outputs(name):
    g = _load(name)
    assert g, f'case {name} missing from {GOLDEN}: re-record on purpose only'
    outs = replay(g)
    assert len(outs) == len(g['t'])
    for key in (k for k in g if k.startswith('out.')):
        field = key[4:]
        new = [getattr(o, field) for o in outs]
        if field == 'status':
            bad = [i for i, (a, b) in enumerate(zip(new, g[key])) if a != b]
            assert not bad, f'{field} differs first at step {bad[0]}: {new[bad[0]]!r}'
            continue
        new_a = np.array([np.asarray(v, dtype=float) for v in new])
        old = g[key]
        assert new_a.shape == old.shape, field
        err = np.abs(new_a - old) / np.maximum(1.0, np.abs(old))
        err = np.where(np.isnan(new_a) & np.isnan(old), 0.0, err)
        worst = float(np.max(err)) if err.size else 0.0
        assert worst <= TOL, (f'{field}: {worst:.3g} at step '
                              f'{np.unravel_index(np.argmax(err), err.shape)[0]}')


def test_cases_cover_what_they_claim():
    """The fixture exercises the paths it is for (statuses, hold, rejections, faults)."""
    bad = _load('tracking_default_bad_input')
    status = list(bad['out.status'])
    assert 'timeout' in status and 'invalid_time' in status
    rejected = bad['has_m'] & (bad['out.measurement_accepted'] == 0)
    assert rejected.sum() >= 20  # NaN, inf, huge, out of order, future, the outlier burst
    stab = _load('stabilization_default')
    assert np.any(stab['out.v'][-200:] == 0.0) and np.any(stab['out.v'][:500] != 0.0)
    faults = _load('tracking_default_faults')
    assert np.any(np.diff(faults['t']) > 0.015)  # stalls
    assert (~faults['has_m']).sum() > 50  # drops
    alpha = _load('tracking_paper')['out.alpha_index']
    assert len(set(alpha.tolist())) >= 3


@pytest.mark.parametrize('kind', ['sinusoid', 'point', 'circle', 'lemniscate', 'waypoints'])
def test_reference_scalar_path_matches_the_array_path(kind):
    ref = reference_from_dict({'type': kind, 'x': {'phase': 0.3}, 'circle': {'radius': 2.0},
                               'waypoints': {'points': [0.0, 0.0, 1.0, 0.0, 1.0, 1.0]}})
    ts = np.linspace(-1.0, 12.0, 53)
    arr = np.concatenate(ref.evaluate(ts))  # (6, n): x, y, dx, dy, ddx, ddy
    scalar = np.array([ref.evaluate_xy(float(t)) for t in ts]).T
    np.testing.assert_allclose(scalar, arr, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array([ref.position(float(t)) for t in ts]).T, arr[:2],
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize('mode', list(AlphaMode))
def test_alpha_entries_are_alpha_matrix(mode):
    for theta in np.linspace(-4.0, 4.0, 41).tolist() + [0.0, math.pi, -math.pi / 2]:
        for v in (-1.0, -0.05, 0.0, 0.03, 0.7):
            a, a_inv, idx = alpha_matrix(mode, theta, v, 0.1)
            fa, fi, fidx = alpha_entries(mode, theta, v, 0.1)
            assert fidx == idx
            np.testing.assert_array_equal(np.reshape(fa, (2, 2)), a)
            np.testing.assert_array_equal(np.reshape(fi, (2, 2)), a_inv)


if __name__ == '__main__':
    if sys.argv[1:] == ['--record']:
        record()
    elif sys.argv[1:] == ['--record-adaptive']:
        record(adaptive=True)
    else:
        print(__doc__)
