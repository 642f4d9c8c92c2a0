"""The core's metric definitions, time base and the offline loop's measurement stamping."""
from __future__ import annotations

import math
from pathlib import Path

from ipid_controller.core import metrics as core_metrics
from ipid_controller.core.closed_loop import (LoopModel, metrics, run_closed_loop,
                                              stamps_on_arrival)
from ipid_controller.core.scenario import load_scenario
from ipid_controller.core.timebase import core_time, core_time_ns, NS, ns_from_core_time
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TRACKING = ROOT / 'config' / 'paper_tracking.yaml'


def test_run_metrics_definitions():
    t = np.arange(0.0, 20.0, 0.01)
    ref = np.zeros((len(t), 2))
    truth = np.zeros((len(t), 3))
    truth[:, 0] = np.where(t >= 10.0, 0.03, 1.0)  # 1 m off before the window, 3 cm in it
    truth[-1, 1] = 0.04                            # last step: |(0.03, 0.04)| = 0.05
    xi, omega = np.full(len(t), 3.0), np.full(len(t), 4.0)
    m = core_metrics.run_metrics(t, truth, ref, -0.25, xi, omega, 10.0)
    n = np.count_nonzero(t >= 10.0)
    assert m['rmse_m'] == pytest.approx(math.sqrt(((n - 1) * 0.03 ** 2 + 0.05 ** 2) / n))
    assert m['max_error_m'] == pytest.approx(0.05)
    assert m['final_error_m'] == pytest.approx(0.05)
    assert m['final_speed_mps'] == 0.25
    assert m['control_effort'] == pytest.approx(5.0)
    assert tuple(m) == core_metrics.METRIC_KEYS
    # a window past the end falls back to the whole run
    assert core_metrics.steady_mask(t, 100.0).all()


def test_offline_metrics_start_at_the_first_controlling_step():
    sc = load_scenario(TRACKING)
    res = run_closed_loop(sc.controller, sc.sim, 2.0, seed=1,
                          loop=LoopModel(transport_s=0.015))  # first tick has no measurement
    assert res['status'][0] == 'waiting' and res['status'][2] == 'ok'
    ok = int(np.flatnonzero(res['status'] == 'ok')[0])
    t = res['t'][ok:] - res['t'][ok]
    expected = core_metrics.run_metrics(t, res['truth'][ok:], res['ref'][ok:],
                                        res['applied_v'][-1], res['xi'][ok:],
                                        res['omega'][ok:], 1.0)
    assert metrics(res, 1.0) == expected


def test_time_base_round_trip():
    origin = 1_797_400_000
    for ns in (origin * NS, origin * NS + 1, (origin + 86_400) * NS + 999_999_999):
        t = core_time_ns(ns, origin)
        assert t == core_time(ns // NS, ns % NS, origin)
        assert ns_from_core_time(t, origin) == ns
    assert ns_from_core_time(math.nan, origin) is None
    # at epoch times a float second cannot hold 1 ns; relative to the origin it can
    assert core_time_ns(origin * NS + 1, origin) == 1e-9
    assert float(origin * NS + 1) / NS == float(origin * NS) / NS


@pytest.mark.parametrize('section, sim_time, arrival', [
    ({}, False, False),
    ({'measurement.pose_stamp': 'receive'}, False, True),
    ({}, True, True),
    ({'measurement.type': 'odom'}, True, False),
    ({'measurement.type': 'odom', 'measurement.pose_stamp': 'receive'}, False, False),
])
def test_stamping_follows_the_node(section, sim_time, arrival):
    assert stamps_on_arrival(section, sim_time) is arrival
    assert load_scenario(TRACKING).controller_setup(overrides=section).stamps_on_arrival(
        sim_time) is arrival


def test_offline_loop_stamps_with_the_sample_time_by_default():
    """Failed on main: the offline loop stamped every measurement with its arrival time."""
    sc = load_scenario(TRACKING)
    loop = LoopModel(transport_s=0.004)
    seen = {}
    from ipid_controller.core import closed_loop

    class Spy(closed_loop.Controller):
        def step(self, t_now, m=None):
            if m is not None:
                seen.setdefault(self.tag, []).append((t_now, m.stamp))
            return super().step(t_now, m)

    original = closed_loop.Controller
    try:
        closed_loop.Controller = Spy
        for tag, kw in (('default', {}), ('receive', {'stamp_on_arrival': True})):
            Spy.tag = tag
            run_closed_loop(sc.controller, sc.sim, 0.5, seed=1, loop=loop, **kw)
    finally:
        closed_loop.Controller = original
    sample = np.array([s for _t, s in seen['default']])
    arrival = np.array([s for _t, s in seen['receive']])
    # the simulator samples at k / 100 Hz: sample stamps on that grid, arrival 4 ms later
    np.testing.assert_allclose(sample, np.round(sample * 100.0) / 100.0, atol=1e-12)
    np.testing.assert_allclose(arrival - np.round(arrival * 100.0) / 100.0, 0.004, atol=1e-12)
    assert all(s < t for t, s in seen['default'])
