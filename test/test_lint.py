"""ament_flake8 and ament_pep257 on the package, the tests and the benchmarks (ament's config)."""
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
PATHS = ['ipid_controller', 'sim_unicycle', 'test', 'bench', 'setup.py']


@pytest.mark.parametrize('linter', ['ament_flake8', 'ament_pep257'])
def test_ament_linter(linter):
    exe = shutil.which(linter, path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip(f'{linter} is not installed (requirements-test.txt installs it)')
    r = subprocess.run([exe, *PATHS], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
