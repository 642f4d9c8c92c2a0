"""
Figures of a run, equivalent to the paper's Figs. 2-13, plus the XY path (matplotlib Agg).

Input is a dict of time series, the shape both the offline loop and a recorded bag give:
``t`` (n,), ``truth`` (n, >=2), ``ref`` (n, 2), ``alpha_index`` (n,), ``v`` (n,),
``omega`` (n,), optionally ``meas`` (n, 2), ``noise_t`` (m,), ``noise`` (m, 2).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# file stem -> (paper figure for tracking, for stabilisation, title)
FIGURES = {
    'noise_x': ('Fig. 2', 'Fig. 2', 'Noise imposed in X'),
    'noise_y': ('Fig. 3', 'Fig. 3', 'Noise imposed in Y'),
    'position_x': ('Fig. 4', 'Fig. 9', 'Tracking of position X'),
    'position_y': ('Fig. 5', 'Fig. 10', 'Tracking of position Y'),
    'alpha_index': ('Fig. 6', 'Fig. 11', 'Switching index i(theta_hat)'),
    'linear_velocity': ('Fig. 7', 'Fig. 12', 'Linear velocity control v'),
    'angular_velocity': ('Fig. 8', 'Fig. 13', 'Angular velocity control omega'),
    'xy_path': ('-', '-', 'Path in the plane'),
}


def write_figures(series: Mapping[str, np.ndarray], out_dir: str | Path, title: str = '',
                  stabilization: bool = False) -> list[Path]:
    """Write one PNG per entry of ``FIGURES`` into ``out_dir``; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(series['t'])
    truth = np.asarray(series['truth'])
    ref = np.asarray(series['ref'])
    meas = np.asarray(series['meas']) if 'meas' in series else None
    paths = []
    col = 1 if stabilization else 0

    def fig(stem: str):
        f, ax = plt.subplots(figsize=(7, 3.2), dpi=100)
        num = FIGURES[stem][col]
        ax.set_title(f'{FIGURES[stem][2]} ({num} of the paper){" - " + title if title else ""}',
                     fontsize=9)
        ax.grid(True, alpha=0.3)
        return f, ax

    def save(f, stem: str) -> None:
        f.tight_layout()
        p = out / f'{stem}.png'
        f.savefig(p)
        plt.close(f)
        paths.append(p)

    if 'noise' in series and len(series['noise']):
        for k, stem in enumerate(('noise_x', 'noise_y')):
            f, ax = fig(stem)
            ax.plot(series['noise_t'], np.asarray(series['noise'])[:, k], lw=0.5)
            ax.set_xlabel('t (s)')
            ax.set_ylabel('noise (m)')
            save(f, stem)
    for k, stem in enumerate(('position_x', 'position_y')):
        f, ax = fig(stem)
        if meas is not None:
            ax.plot(t, meas[:, k], color='0.75', lw=0.5, label='measured')
        ax.plot(t, ref[:, k], 'r--', lw=1.0, label='reference')
        ax.plot(t, truth[:, k], 'b', lw=1.0, label='true')
        ax.set_xlabel('t (s)')
        ax.set_ylabel('xy'[k] + ' (m)')
        ax.legend(fontsize=7, loc='best')
        save(f, stem)
    f, ax = fig('alpha_index')
    ax.step(t, series['alpha_index'], where='post', lw=0.8)
    ax.set_yticks([1, 2, 3, 4])
    ax.set_xlabel('t (s)')
    ax.set_ylabel('i')
    save(f, 'alpha_index')
    for key, stem, unit in (('v', 'linear_velocity', 'v (m/s)'),
                            ('omega', 'angular_velocity', 'omega (rad/s)')):
        f, ax = fig(stem)
        ax.plot(t, series[key], lw=0.7)
        ax.set_xlabel('t (s)')
        ax.set_ylabel(unit)
        save(f, stem)
    f, ax = plt.subplots(figsize=(5, 5), dpi=100)
    ax.set_title(f'{FIGURES["xy_path"][2]}{" - " + title if title else ""}', fontsize=9)
    ax.plot(ref[:, 0], ref[:, 1], 'r--', lw=1.0, label='reference')
    ax.plot(truth[:, 0], truth[:, 1], 'b', lw=1.0, label='true')
    ax.plot(truth[0, 0], truth[0, 1], 'ko', ms=4, label='start')
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    save(f, 'xy_path')
    return paths
