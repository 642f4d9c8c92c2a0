"""
Per-step cost of the controller (median and p99, microseconds), per preset.

Steps each controller 20 s of the paper tracking scenario in the offline loop, timing only
``Controller.step`` with ``time.perf_counter_ns``. Prints a table and writes it to
bench/results/step_cost.md.

Usage: python bench/bench_step.py
"""
from __future__ import annotations

from pathlib import Path
import sys
import time

from ipid_controller.core import closed_loop
from ipid_controller.core.controller import Controller
from ipid_controller.core.scenario import load_scenario
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    sc = load_scenario(ROOT / 'config' / 'paper_tracking.yaml')
    lines = ['| controller | median (us) | p99 (us) | steps |', '|---|---|---|---|']
    orig = Controller.step
    for preset in ('default', 'paper', 'feedback_linearization', 'kanayama'):
        times: list[int] = []

        def timed(self, t, m=None, _orig=orig, _times=times):
            t0 = time.perf_counter_ns()
            out = _orig(self, t, m)
            _times.append(time.perf_counter_ns() - t0)
            return out

        Controller.step = timed
        try:
            closed_loop.run_closed_loop(sc.controller, sc.sim, 20.0, 1,
                                        preset=None if preset == 'default' else preset)
        finally:
            Controller.step = orig
        us = np.array(times[100:]) / 1000.0
        lines.append(f'| {preset} | {np.median(us):.1f} | {np.percentile(us, 99):.1f} | '
                     f'{len(us)} |')
    text = ('Controller.step cost on this machine (`python bench/bench_step.py`), 2000 steps '
            'of the paper tracking scenario after 100 warm-up steps.\n\n' + '\n'.join(lines)
            + '\n')
    print(text)
    out = ROOT / 'bench' / 'results'
    out.mkdir(parents=True, exist_ok=True)
    (out / 'step_cost.md').write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
