"""
Delay and white-noise gain of the algebraic differentiator designs (ts = 0.01 s).

For each derivative order, Jacobi parameters (alpha = beta) and truncation order N, the
estimation delay and the noise gain (output std per unit of white input noise std, i.e. the
2-norm of the taps) for windows of 0.1 to 3 s. The paper's eq. (19) kernel is order 2 with
alpha = beta = 2, N = 0. Prints the table and writes it to bench/results/differentiators.md.

Usage: python bench/bench_differentiators.py
"""
from __future__ import annotations

from pathlib import Path
import sys

from ipid_controller.core.differentiators import design_summary

ROOT = Path(__file__).resolve().parents[1]
WINDOWS = (0.1, 0.2, 0.5, 1.0, 3.0)


def main() -> int:
    """Print and write the table."""
    cols = ' | '.join(f'T = {w:g} s: delay (s) / gain' for w in WINDOWS)
    head = f'| order | alpha = beta | N | {cols} |'
    lines = [head, '|---' * (3 + len(WINDOWS)) + '|']
    for order, ab in ((1, 1.0), (1, 2.0), (2, 2.0)):
        for n in (0, 1):
            cells = []
            for w in WINDOWS:
                d = design_summary(order, w, 0.01, ab, ab, n)
                cells.append(f'{d["delay_s"]:.4f} / {d["noise_gain"]:.4g}')
            lines.append(f'| {order} | {ab:g} | {n} | ' + ' | '.join(cells) + ' |')
    text = ('Algebraic (Jacobi) differentiators at ts = 0.01 s (`python '
            'bench/bench_differentiators.py`): delay and white-noise gain (std out / std in; '
            'for order n the gain is in (1/s)^n).\n\n' + '\n'.join(lines) + '\n')
    print(text)
    out = ROOT / 'bench' / 'results'
    out.mkdir(parents=True, exist_ok=True)
    (out / 'differentiators.md').write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
