"""ament_flake8 on the package, the tests and the benchmarks (ament's own configuration)."""
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_flake8():
    exe = shutil.which('ament_flake8', path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip('ament_flake8 is not installed (requirements-test.txt installs it)')
    r = subprocess.run([exe, 'ipid_controller', 'sim_unicycle', 'test', 'bench', 'setup.py'],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
