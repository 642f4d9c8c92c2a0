"""
The analysis of ``ipid_run`` without ROS (``ipid_controller.run_analysis``), and the layout.

Synthetic recordings with known answers for ``live_metrics`` and ``loop_model_from``; the
``metrics.json`` keys of ``ipid_offline``; no import cycle in the package (imports inside
functions count); the analysis, the topic module and the orchestration's import stay ROS-free.
"""
from __future__ import annotations

import ast
import math
from pathlib import Path
import subprocess
import sys

from ipid_controller.core.closed_loop import LoopModel
from ipid_controller.run_analysis import (format_report, live_metrics, loop_model_from,
                                          metrics_document, RunError)
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _recording(offset_m: float = 0.01, cmd_latency_s: float = 0.002,
               transport_s: float = 0.0005, stall_at: int = 500) -> dict[str, list]:
    """10 s at 100 Hz from t = 100 s: the robot on y = 0 at 1 m/s, the reference offset_m off."""
    t0 = 100.0
    steps = t0 + np.arange(1001) * 0.01
    steps[stall_at:] += 0.01  # one period of 20 ms (a stall of 10 ms)
    gt = [(t, t - t0, 0.0, 1.0, 0.0) for t in steps]
    ref = [(t, t - t0, offset_m) for t in steps]
    u = [(t, t + cmd_latency_s, 0.3, 0.4, 1.0) for t in steps]
    # the controller's time origin is 100 s: z = the step time relative to it
    meas = [(t - 0.001, t - t0, t - t0, 0.0) for t in steps]
    odom = [(t - 0.001, t - 0.001 + transport_s, t - t0, 0.0) for t in steps]
    return {'gt': gt, 'ref': ref, 'u': u, 'meas': meas, 'odom': odom}


def test_live_metrics_on_a_known_run():
    rec = _recording()
    live = live_metrics(rec, t_start=100.0, duration_s=10.0, steady_from_s=5.0, rate_hz=100.0)
    assert live['rmse_m'] == pytest.approx(0.01, abs=1e-12)
    assert live['max_error_m'] == pytest.approx(0.01, abs=1e-12)
    assert live['final_speed_mps'] == 1.0
    assert live['control_effort'] == pytest.approx(0.5, abs=1e-12)  # sqrt(0.3^2 + 0.4^2)
    assert live['stalls'] == 1
    assert live['stall_mean_excess_s'] == pytest.approx(0.01, abs=1e-9)
    assert live['period_s']['max'] == pytest.approx(0.02, abs=1e-9)
    assert live['latency_s']['command']['p50'] == pytest.approx(0.002, abs=1e-9)
    assert live['latency_s']['transport']['p50'] == pytest.approx(0.0005, abs=1e-9)
    assert live['latency_s']['measurement_age']['p50'] == pytest.approx(0.001, abs=1e-6)
    # sim -> controller -> another process: from the sample to the command's receipt
    assert live['latency_s']['loop']['p50'] == pytest.approx(0.003, abs=1e-6)
    # 1000 steps within the 10 s window (the last one falls 10 ms past it), 999 periods
    assert live['samples']['u'] == 1000
    assert live['rate_hz'] == pytest.approx(99.9, rel=1e-9)


def test_live_metrics_steady_window_and_errors():
    rec = _recording()
    # an error of 0.5 m before t = 5 s is outside the steady window, inside with 0
    rec['ref'] = [(t, x, 0.5 if t < 105.0 else y) for t, x, y in rec['ref']]
    steady = live_metrics(rec, 100.0, 10.0, 5.0, 100.0)
    whole = live_metrics(rec, 100.0, 10.0, 0.0, 100.0)
    assert steady['rmse_m'] == pytest.approx(0.01, abs=1e-12)
    assert whole['rmse_m'] > 0.3
    with pytest.raises(RunError, match='never ran'):
        live_metrics({**rec, 'gt': []}, 100.0, 10.0, 5.0, 100.0)
    late = {**rec, 'ref': [(t + 50.0, x, y) for t, x, y in rec['ref']]}
    with pytest.raises(RunError, match='do not overlap'):
        live_metrics(late, 100.0, 10.0, 5.0, 100.0)


def test_loop_model_from_the_live_figures():
    live = live_metrics(_recording(), 100.0, 10.0, 5.0, 100.0)
    loop = loop_model_from(live)
    assert loop.transport_s == pytest.approx(0.0005, abs=1e-9)
    assert loop.cmd_latency_s == pytest.approx(0.002, abs=1e-9)
    assert loop.stall_prob == pytest.approx(1 / 999, rel=1e-9)
    assert loop.stall_max_s == pytest.approx(0.02, abs=1e-8)
    # a NaN percentile (no samples) is a zero in the model, not a NaN
    live['latency_s']['transport']['p50'] = math.nan
    assert loop_model_from(live).transport_s == 0.0


def test_metrics_document_has_the_offline_keys_and_the_live_run():
    live = live_metrics(_recording(), 100.0, 10.0, 5.0, 100.0)
    offline = {k: 0.5 * live[k] for k in ('rmse_m', 'max_error_m', 'final_error_m',
                                          'final_speed_mps', 'control_effort')}
    seeds = {'seeds': [{'seed': 3, **offline}, {'seed': 4, **offline}],
             'mean_rmse_m': 0.004, 'std_rmse_m': 0.001}
    loop = LoopModel(transport_s=0.001)
    doc = metrics_document('s.yaml', 'default', 10.0, 5.0, 3, live, offline, seeds, loop, 61)
    assert doc['runs'][0]['seed'] == 3 and doc['runs'][0]['rmse_m'] == live['rmse_m']
    assert doc['mean_rmse_m'] == live['rmse_m']  # one live run: its own figure
    assert doc['live_over_offline_rmse'] == pytest.approx(2.0)
    assert doc['live_over_offline_mean_rmse'] == pytest.approx(live['rmse_m'] / 0.004)
    assert doc['loop']['transport_s'] == 0.001 and doc['domain_id'] == 61
    text = format_report(live, offline, loop, seeds)
    assert 'live/offline RMSE   2.000 (same seed)' in text
    assert 'offline rmse_m over 2 seeds: 0.0040 +- 0.0010' in text


def _imports(path: Path, package_root: Path) -> set[str]:
    """Modules of the project that ``path`` imports, at any level (inside functions too)."""
    rel = path.relative_to(package_root.parent).with_suffix('')
    parts = list(rel.parts)
    if parts[-1] == '__init__':
        parts = parts[:-1]
    here = parts if path.name == '__init__.py' else parts[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - node.level + 1]
                mod = '.'.join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ''
            found.add(mod)
            found.update(f'{mod}.{a.name}' for a in node.names)
    return found


#: Imports inside functions that would close a cycle: none (add one here only with a reason).
KNOWN_LAZY_EDGES: set[tuple[str, str]] = set()


def test_no_import_cycle_in_the_package():
    root = REPO / 'ipid_controller'
    modules = {}
    for path in root.rglob('*.py'):
        rel = path.relative_to(REPO).with_suffix('')
        name = '.'.join(rel.parts[:-1] if rel.name == '__init__' else rel.parts)
        modules[name] = path
    graph = {name: sorted(m for m in _imports(path, root) if m in modules and m != name
                          and (name, m) not in KNOWN_LAZY_EDGES)
             for name, path in modules.items()}
    state: dict[str, int] = {}

    def visit(name: str, trail: list[str]) -> None:
        state[name] = 1
        for dep in graph[name]:
            if state.get(dep) == 1:
                cycle = trail[trail.index(dep):] + [dep] if dep in trail else [name, dep]
                pytest.fail('import cycle: ' + ' -> '.join(cycle))
            if dep not in state:
                visit(dep, trail + [dep])
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])


@pytest.mark.parametrize('module', ['ipid_controller.run_analysis', 'ipid_controller.topics',
                                    'ipid_controller.bag.topics', 'ipid_controller.run'])
def test_ros_free_modules_do_not_load_rclpy(module):
    code = (f'import sys; import {module}; '
            "bad = [m for m in ('rclpy', 'geometry_msgs', 'nav_msgs') if m in sys.modules]; "
            'print(bad); sys.exit(1 if bad else 0)')
    res = subprocess.run([sys.executable, '-c', code], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
