r"""
Install the package into a prefix the way colcon's ament_python build does; check it.

colcon (colcon-core's python build task, used for ``build_type: ament_python``) runs, in the
package's source directory::

    python setup.py egg_info --egg-base BUILD build --build-base BUILD/build \\
        install --prefix PREFIX --record BUILD/install.log --single-version-externally-managed

``setup.cfg``'s ``install_scripts=$base/lib/ipid_controller`` puts the executables where
``ros2 run`` looks for them, and ``data_files`` put the ament index marker, package.xml and
config under ``share``. The checks use ament_index_python with ``AMENT_PREFIX_PATH=PREFIX``.
"""
from __future__ import annotations

import ast
import os
from pathlib import Path
import subprocess
import sys

from ament_index_python.packages import get_package_prefix, get_package_share_directory
import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'ipid_controller'


def console_scripts() -> dict[str, str]:
    """Return ``{executable: 'module:function'}`` from setup.py's ``console_scripts``."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = [e.value for e in value.elts]
                    return {e.split('=')[0].strip(): e.split('=')[1].strip() for e in entries}
    raise AssertionError('no console_scripts in setup.py')


@pytest.fixture(scope='module')
def prefix(tmp_path_factory):
    root = tmp_path_factory.mktemp('colcon')
    build, install = root / 'build' / PACKAGE, root / 'install' / PACKAGE
    build.mkdir(parents=True)
    cmd = [sys.executable, 'setup.py', 'egg_info', '--egg-base', str(build),
           'build', '--build-base', str(build / 'build'),
           'install', '--prefix', str(install), '--record', str(build / 'install.log'),
           '--single-version-externally-managed']
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    return install


def _site_packages(prefix: Path) -> Path:
    found = sorted(prefix.glob('lib/python3*/site-packages'))
    assert found, f'no site-packages under {prefix}'
    return found[0]


def _env(prefix: Path) -> dict[str, str]:
    return dict(os.environ, AMENT_PREFIX_PATH=str(prefix),
                PYTHONPATH=str(_site_packages(prefix)))


def test_ament_index(prefix, monkeypatch):
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert Path(get_package_prefix(PACKAGE)) == prefix
    share = Path(get_package_share_directory(PACKAGE))
    assert share == prefix / 'share' / PACKAGE
    assert (share / 'package.xml').is_file()
    configs = {p.name for p in (share / 'config').glob('*.yaml')}
    assert {'paper_tracking.yaml', 'paper_stabilization.yaml'} <= configs
    assert {p.name for p in (REPO / 'config').glob('*.yaml')} <= configs
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()


def test_executables_in_lib(prefix):
    scripts = console_scripts()
    assert {'sim_unicycle', 'ipid_controller', 'ipid_run'} <= set(scripts)
    for name in scripts:
        exe = prefix / 'lib' / PACKAGE / name
        assert exe.is_file(), f'{exe} missing'
        assert os.access(exe, os.X_OK), f'{exe} not executable'


def test_executables_import_their_function_directly(prefix):
    """
    Each executable imports its function as pip's scripts do, with the interpreter's shebang.

    setuptools' ``setup.py install`` scripts look the function up through
    ``importlib.metadata`` (every path entry searched for the distribution): about 25 ms of
    CPU at every start; ``setup.py``'s ``InstallScripts`` writes the plain form instead.
    """
    for name, target in console_scripts().items():
        module, function = target.split(':')
        text = (prefix / 'lib' / PACKAGE / name).read_text()
        assert text.startswith('#!') and 'python' in text.splitlines()[0], text[:200]
        assert f'from {module} import {function}\n' in text, text
        assert f'sys.exit({function}())' in text, text
        for slow in ('importlib', 'pkg_resources', 'load_entry_point', 'EASY-INSTALL'):
            assert slow not in text, f'{name}: {slow}'


@pytest.mark.parametrize('name', sorted(console_scripts()))
def test_installed_executable_help(prefix, tmp_path, name):
    module = console_scripts()[name].split(':')[0]
    rel = Path(*module.split('.')).with_suffix('.py')
    assert (_site_packages(prefix) / rel).is_file(), f'{module} is not installed'
    res = subprocess.run([str(prefix / 'lib' / PACKAGE / name), '--help'], cwd=tmp_path,
                         env=_env(prefix), capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    assert 'usage' in res.stdout.lower()


def test_installed_code_and_default_scenario(prefix, tmp_path):
    """The executables run the installed code, and ipid_run finds the installed config."""
    code = ('import ipid_controller.run as r, sim_unicycle.sim_node as s; '
            'print(r.__file__); print(s.__file__); print(r.default_scenario())')
    res = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, env=_env(prefix),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    run_file, sim_file, scenario = res.stdout.split()
    site = str(_site_packages(prefix))
    assert run_file.startswith(site) and sim_file.startswith(site)
    assert Path(scenario) == prefix / 'share' / PACKAGE / 'config' / 'paper_tracking.yaml'


def test_default_scenario_found_in_a_venv_install(prefix, tmp_path):
    """
    ``ipid_run`` with no argument finds the installed scenario (share/ under ``sys.prefix``).

    A pip install into a venv has no ament index and puts ``data_files`` under the venv's
    prefix: run the installed code (not this checkout, whose source tree also has config/)
    with no ``AMENT_PREFIX_PATH`` and ``sys.prefix`` set to the install prefix.
    """
    code = ('import sys; sys.prefix = sys.argv[1]; import ipid_controller.run as r; '
            'print(r.__file__); print(r.default_scenario())')
    env = {k: v for k, v in _env(prefix).items() if k != 'AMENT_PREFIX_PATH'}
    res = subprocess.run([sys.executable, '-c', code, str(prefix)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    run_file, scenario = res.stdout.split()
    assert run_file.startswith(str(_site_packages(prefix)))
    assert Path(scenario) == prefix / 'share' / PACKAGE / 'config' / 'paper_tracking.yaml'
    assert Path(scenario).is_file()
