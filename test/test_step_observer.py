"""
The observer's and the noise estimator's cheap paths (issue 9) against plain recomputations.

``AxisObserver.update_xy`` and ``predict_xy`` walk the input history themselves instead of
building ``InputHistory.pieces``; ``NoiseEstimator`` brings its sorted window up to date (by
bisection) only when an estimate is due; the controller's three histories share their list of
times and are pushed at once (``push_linked``). Each is compared, bit for bit, with the
straightforward version on random histories (pushes that replace later ones, pushes at the
same time, long gaps, epoch time stamps) or samples (repeated values, infinities, NaNs).
"""
from __future__ import annotations

import collections
import math

from histories import push_time, random_history
from ipid_controller.core.observer import (AxisObserver, InputHistory, link_histories,
                                           NoiseEstimator, push_linked, SNAP_S,
                                           unlink_histories)
import numpy as np
import pytest


def _propagate(obs: AxisObserver, t: float, inputs: InputHistory, snap: float = 0.0):
    """Return ``update_xy``'s prediction to ``t`` (state, covariances) over ``pieces``."""
    x0, x1, x2 = obs.xs
    y0, y1, y2 = obs.ys
    a = list(obs.px)
    b = list(obs.py)
    q_f, q_v = obs.q_f, obs.q_v
    for h, (ux, uy) in inputs.pieces(obs.t, t, snap):
        c = 0.5 * h * h
        acc = x2 + ux
        x0, x1 = x0 + h * x1 + c * acc, x1 + h * acc
        acc = y2 + uy
        y0, y1 = y0 + h * y1 + c * acc, y1 + h * acc
        h2 = h * h
        h3 = h2 * h
        q = (q_f * (h2 * h3 / 20.0) + q_v * (h3 / 3.0), q_f * (h2 * h2 / 8.0) + q_v * (h2 / 2.0),
             q_f * (h3 / 6.0), q_f * (h3 / 3.0) + q_v * h, q_f * (h2 / 2.0), q_f * h)
        for p in (a, b):
            p00, p01, p02, p11, p12, p22 = p
            m02 = p02 + h * p12 + c * p22
            m12 = p12 + h * p22
            m01 = p01 + h * p11 + c * p12
            m00 = p00 + h * p01 + c * p02
            m11 = p11 + h * p12
            p[:] = [m00 + h * m01 + c * m02 + q[0], m01 + h * m02 + q[1], m02 + q[2],
                    m11 + h * m12 + q[3], m12 + q[4], p22 + q[5]]
    return (x0, x1, x2), (y0, y1, y2), a, b


@pytest.mark.parametrize('t0', [0.0, 1.8e9])
def test_linked_push_is_the_three_pushes(t0):
    """``push_linked`` leaves three linked histories as three ``push_xy`` leave three others."""
    rng = np.random.default_rng(int(t0) % 89 + 5)
    for case in range(40):
        linked = (InputHistory(), InputHistory(), InputHistory())
        link_histories(*linked)
        alone = (InputHistory(), InputHistory(), InputHistory())
        t = t0
        for k in range(int(rng.integers(1, 900))):  # past the compaction (256 pruned)
            t_push = push_time(rng, t)
            replaced = t_push <= t
            t = max(t, t_push)
            vals = [float(v) for v in rng.normal(size=6)]
            push_linked(*linked, t_push, *vals)
            for h, i in zip(alone, (0, 2, 4)):
                h.push_xy(t_push, vals[i], vals[i + 1])
            if k % 97 == 0 or replaced:
                for a, b in zip(linked, alone):
                    assert (a._t, a._b, a._i0) == (b._t, b._b, b._i0)
                    t_ask = t_push - rng.random() * 2.5
                    assert a.value_at(t_ask) == b.value_at(t_ask)
                    assert a.pieces(t_ask, t + 0.01) == b.pieces(t_ask, t + 0.01)
        assert linked[0]._t is linked[1]._t is linked[2]._t
        unlink_histories(*linked)  # each its own times, pushed alone from here on
        assert linked[0]._t is not linked[1]._t and linked[1]._t is not linked[2]._t
        for a, b in zip(linked, alone):
            a.push_xy(t + 0.01, 1.0, 2.0)
            b.push_xy(t + 0.01, 1.0, 2.0)
            assert (a._t, a._b, a._i0) == (b._t, b._b, b._i0)
    with pytest.raises(ValueError, match='empty'):
        link_histories(*alone)


@pytest.mark.parametrize('t0', [0.0, 1.8e9])
@pytest.mark.parametrize('q_v', [0.0, 0.5])
def test_update_and_predict_walk_the_same_pieces(t0, q_v):
    """
    ``update_xy`` walks ``pieces(t0, t, SNAP_S)``, ``predict_xy`` ``pieces(t0, t)``.

    Some updates end, or start (the next one), within a rounding of a change: offline a
    command is pushed at ``t_now + delay`` and the next stamp misses it by about 1e-15 s.
    """
    rng = np.random.default_rng(int(t0) % 97 + int(10 * q_v))
    snapped = 0
    for case in range(300):
        hist, t_end = random_history(rng, t0, 400)
        obs = AxisObserver(meas_std=(0.02, 0.03), q_f=50.0, q_v=q_v, gate_sigma=1e9)
        t = t0 + rng.random() * 0.5
        obs.update_xy(t, 0.1, -0.2, hist)  # initialises
        for _ in range(6):
            t_pred = t + rng.random() * 0.3 * (1 + 9 * (rng.random() < 0.1))
            xs, ys, _a, _b = _propagate(obs, t_pred, hist)
            assert obs.predict_xy(t_pred, hist) == (xs[0], ys[0], xs[1], ys[1], xs[2], ys[2])
            t_new = t + (rng.random() * 0.05 if rng.random() < 0.9 else rng.random() * 3.0)
            later = [c for c in hist._t[hist._i0:] if c > t + 1e-9]
            if later and rng.random() < 0.4:  # a rounding off a change (or 2e-12 s: not)
                t_new = later[0] + float(rng.choice([-2e-12, -4e-13, -1e-15, 0.0, 1e-15,
                                                     4e-13, 2e-12]))
            (x0, x1, x2), (y0, y1, y2), a, b = _propagate(obs, t_new, hist, SNAP_S)
            snapped += (hist.pieces(obs.t, t_new, SNAP_S) != hist.pieces(obs.t, t_new))
            mx, my = float(rng.normal()), float(rng.normal())
            assert obs.update_xy(t_new, mx, my, hist), case
            sx, sy = a[0] + obs._rx, b[0] + obs._ry
            k = (a[0] / sx, a[1] / sx, a[2] / sx)
            assert obs.xs == [x0 + k[0] * (mx - x0), x1 + k[1] * (mx - x0),
                              x2 + k[2] * (mx - x0)], case
            assert obs.px == [a[0] - k[0] * a[0], a[1] - k[0] * a[1], a[2] - k[0] * a[2],
                              a[3] - k[1] * a[1], a[4] - k[1] * a[2], a[5] - k[2] * a[2]]
            k = (b[0] / sy, b[1] / sy, b[2] / sy)
            assert obs.ys == [y0 + k[0] * (my - y0), y1 + k[1] * (my - y0),
                              y2 + k[2] * (my - y0)], case
            assert obs.py[0] == b[0] - k[0] * b[0]
            t = t_new
        assert not obs.update_xy(t, 0.0, 0.0, hist)  # not later: rejected, unchanged
        now = (obs.xs[0], obs.ys[0], obs.xs[1], obs.ys[1], obs.xs[2], obs.ys[2])
        assert obs.predict_xy(t - 1.0, hist) == now
    if t0 == 0.0:
        assert snapped > 50, snapped  # (at epoch stamps t + 1e-12 == t: nothing to snap)


def test_pieces_snap_changes_within_a_rounding_of_the_ends():
    """``pieces(t0, t1, snap)``: a change that close to an end is at that end."""
    hist = InputHistory()
    for t, b in ((0.0, 1.0), (0.01 + 1e-15, 2.0), (0.015, 3.0), (0.02 - 1e-15, 4.0)):
        hist.push_xy(t, b, -b)
    plain = hist.pieces(0.01, 0.02)
    assert [b for _h, b in plain] == [(1.0, -1.0), (2.0, -2.0), (3.0, -3.0), (4.0, -4.0)]
    assert plain[0][0] < 1e-14 and plain[-1][0] < 1e-14
    got = hist.pieces(0.01, 0.02, SNAP_S)
    assert [b for _h, b in got] == [(2.0, -2.0), (3.0, -3.0)]
    assert math.isclose(sum(h for h, _b in got), 0.01, rel_tol=1e-12)
    assert hist.pieces(0.01, 0.01 + 1e-12, SNAP_S) == hist.pieces(0.01, 0.01 + 1e-12)


def _noise_reference(samples: np.ndarray, window: int = 200, min_samples: int = 5):
    out = []
    d2 = (samples[2:] - 2.0 * samples[1:-1] + samples[:-2]) ** 2
    for n in range(1, len(samples) + 1):
        if min(n, window) < min_samples or (n >= 30 and n % 10):
            out.append(None)
            continue
        win = d2[max(0, n - 2 - (window - 2)):n - 2]
        med = [float(np.median(win[:, i])) for i in range(2)]
        out.append([max(m / NoiseEstimator.CHI2_1_MEDIAN / 6.0, 1e-10) for m in med])
    return out


def test_noise_estimator_is_the_median_of_its_window():
    rng = np.random.default_rng(3)
    t = np.arange(700) * 0.01
    y = np.stack([np.sin(2 * t), np.cos(0.5 * t)], axis=1)
    y = y + rng.normal(0.0, [0.02, 0.05], y.shape)
    y[rng.integers(0, 700, 20)] += 3.0  # outliers
    est = NoiseEstimator()
    got = [est.update(row) for row in y]
    want = _noise_reference(y)
    assert [g is None for g in got] == [w is None for w in want]
    for g, w in zip(got, want):
        if g is not None:
            assert g.tolist() == w  # bit for bit: the same values, the same median
    r = got[-1]
    assert math.isclose(r[0], 0.02 ** 2, rel_tol=0.3)
    assert math.isclose(r[1], 0.05 ** 2, rel_tol=0.3)
    est.reset()
    assert [est.update_xy(float(a), float(b)) is None for a, b in y[:10]] == [
        w is None for w in want[:10]]


class _SortedNoise:
    """The noise estimator before issue 9's bisections: its window sorted at each estimate."""

    def __init__(self, window: int = 200, min_samples: int = 5) -> None:
        self.window, self.min_samples, self.n, self.prev = window, min_samples, 0, []
        self.d = [collections.deque(maxlen=max(window - 2, 1)) for _ in range(2)]

    def update_xy(self, yx: float, yy: float):
        self.n += 1
        self.prev = (self.prev + [(yx, yy)])[-3:]
        if self.n > 2:
            for a in range(2):
                dd = self.prev[2][a] - 2.0 * self.prev[1][a] + self.prev[0][a]
                self.d[a].append(dd * dd)
        if self.n >= 30 and self.n % 10:
            return None
        if min(self.n, self.window) < self.min_samples:
            return None
        med = []
        for d in self.d:
            s = sorted(d)
            m = len(s)
            med.append(s[m // 2] if m % 2 else (s[m // 2 - 1] + s[m // 2]) / 2.0)
        return np.array([max(v / NoiseEstimator.CHI2_1_MEDIAN / 6.0, 1e-10) for v in med])


@pytest.mark.parametrize('window, min_samples', [(200, 5), (7, 5), (40, 3), (200, 120)])
def test_noise_estimator_bisections_are_the_sorted_window(window, min_samples):
    # issue 9: the sorted window kept up to date by bisection at each estimate (at most 10 new
    # values; more, as with min_samples 120, sort again) gives the medians of sorted(): bit for
    # bit, with repeated values, infinities and NaNs (a window holding a NaN is sorted)
    rng = np.random.default_rng(window + min_samples)
    est, ref = NoiseEstimator(window, min_samples), _SortedNoise(window, min_samples)
    y = rng.normal(0.0, 0.02, (3000, 2)).round(3)  # repeated squared differences
    y[rng.integers(0, 3000, 30)] = np.inf
    y[rng.integers(1500, 3000, 3), 1] = np.nan
    got = [est.update_xy(float(a), float(b)) for a, b in y]
    want = [ref.update_xy(float(a), float(b)) for a, b in y]
    assert [g is None for g in got] == [w is None for w in want]
    assert sum(g is not None for g in got) > 250
    for k, (g, w) in enumerate(zip(got, want)):
        if g is not None:
            assert np.array_equal(g, w, equal_nan=True), k
