"""
``ipid_offline`` input checks (issue 10 items 4, 6, 7, 9): one line, exit 2, nothing written.

Each case failed on main: a traceback (``--seed -1``, ``--duration inf``, ``--out`` onto or
under a file, onto a read-only place after simulating), a MemoryError after minutes
(``--duration 1e9``), or a silent replacement of an earlier result (``--out`` onto one).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys

from ipid_controller import offline
import pytest

ROOT = Path(__file__).resolve().parents[1]
TRACKING = ROOT / 'config' / 'paper_tracking.yaml'


def run(*args: str) -> int:
    return offline.main([str(TRACKING), '--no-figures', '--duration', '0.3', *args])


def test_exit_codes_are_the_documented_ones():
    assert (offline.EXIT_BAD_INPUT, offline.EXIT_FAILED, offline.EXIT_INTERRUPTED) == (2, 1, 130)


@pytest.mark.parametrize('args, needle', [
    (['--seed', '-1'], '--seed must be >= 0'),
    (['--seed', str(2 ** 31 - 1), '--seeds', '2'], '--seed must be >= 0 and <= 2147483646'),
    (['--seeds', '1000000'], '--seeds must be >= 1 and <= 1000'),
    (['--duration', 'inf'], '--duration must be > 0 and <= 3600'),
    (['--duration', 'nan'], '--duration must be > 0 and <= 3600'),
    (['--duration', '1e9'], '--duration must be > 0 and <= 3600'),
    (['--latency-ms', '1e300'], '--latency-ms must be >= 0 and <= 1000'),
    (['-p', 'gains.k1=1e400'], 'gains.k1 must be finite'),
])
def test_bad_values_one_line_nothing_written(tmp_path, capsys, args, needle):
    out = tmp_path / 'new' / 'out'
    assert run(*args, '--out', str(out)) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / 'new').exists()


def test_out_never_replaces_an_earlier_result(tmp_path, capsys):
    out = tmp_path / 'out'
    assert run('--out', str(out)) == 0
    first = (out / 'metrics.json').read_text()
    capsys.readouterr()
    assert run('--out', str(out), '--seed', '5') == 2
    err = capsys.readouterr().err
    assert 'exists and is not empty' in err and '--force' in err
    assert '[1/1]' not in err  # refused before simulating
    assert (out / 'metrics.json').read_text() == first
    assert run('--out', str(out), '--seed', '5', '--force') == 0
    assert json.loads((out / 'metrics.json').read_text())['runs'][0]['seed'] == 5


def test_out_onto_or_under_a_file_or_unwritable_is_refused_before_simulating(tmp_path, capsys):
    a_file = tmp_path / 'f.txt'
    a_file.write_text('keep')
    for out, needle in ((a_file, 'exists and is not a directory'),
                        (a_file / 'sub' / 'out', 'is a file, not a directory'),
                        (Path('/proc/ipid_offline_test/out'), 'cannot write there')):
        assert run('--out', str(out)) == 2
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1, err
        assert '[1/1]' not in err
    assert a_file.read_text() == 'keep'


def test_a_config_error_leaves_no_output_folder(tmp_path, capsys):
    out = tmp_path / 'out'
    assert run('--out', str(out), '-p', 'gains.k1=-1.0') == 2
    assert 'gains.k1' in capsys.readouterr().err
    assert not out.exists()


# What the --no-figures path must not import (issue 13's start-up): figures, bags, ROS, the
# Legendre polynomials of the Jacobi differentiators (made by few presets). Checked as the
# modules this package's import and run add: the environment's site hooks may import some.
NOT_IMPORTED = ('matplotlib', 'ipid_controller.plots', 'ipid_controller.bag', 'rclpy', 'scipy',
                'mcap', 'rosbags', 'subprocess', 'numpy.polynomial')
_PROBE = """
import gc, json, sys
was = set(sys.modules)
from ipid_controller import offline
state = {"gc_on": gc.isenabled(), "frozen": gc.get_freeze_count()}
code = offline.main(sys.argv[1:])
new = sorted(set(sys.modules) - was)
print(json.dumps({"code": code, "new": new, **state}))
"""


def _probe(*args: str) -> dict:
    proc = subprocess.run([sys.executable, '-c', _PROBE, *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=120,
                          env={**os.environ, 'PYTHONPATH': str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_no_figures_run_imports_nothing_it_does_not_use(tmp_path):
    got = _probe(str(TRACKING), '--seeds', '2', '--duration', '0.3', '--no-figures',
                 '--out', str(tmp_path / 'out'))
    assert got['code'] == 0 and (tmp_path / 'out' / 'metrics.json').is_file()
    assert 'ipid_controller.core.batch' in got['new'] and 'yaml' in got['new']  # it did run
    assert [m for m in NOT_IMPORTED if m in got['new']] == []
    # the collector is on again after the imports, which it froze (gc.freeze)
    assert got['gc_on'] and got['frozen'] > 10000


def test_bad_input_exits_alike_without_the_lazy_imports(tmp_path):
    got = _probe(str(TRACKING), '-p', 'gains.k1=-1.0', '--out', str(tmp_path / 'out'))
    assert got['code'] == 2 and not (tmp_path / 'out').exists()
    assert [m for m in NOT_IMPORTED if m in got['new']] == []
