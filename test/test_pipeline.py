"""
One scenario pipeline, one value parser: every consumer accepts and refuses the same files.

The consumers: ``ipid_offline`` (in process), ``ipid_bag rerun``'s parameter path
(``params_from_file`` / ``build_config``), ``ipid_run``'s (``load_scenario`` +
``controller_setup``) and the controller node's config-building path (a node built in a
private ``Context`` from ``--params-file``; no other process, nothing published to).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import random

from ipid_controller import offline
from ipid_controller.bag.errors import BagError
from ipid_controller.bag.rerun import build_config, params_from_file
from ipid_controller.controller_node import IpidControllerNode
from ipid_controller.core.controller import PRESETS
from ipid_controller.core.errors import ConfigError
from ipid_controller.core.params import CONTROLLER_PARAMS, PRESET_NAMES, spec_table
from ipid_controller.core.scenario import load_scenario, parse_override
import pytest
import rclpy
import rclpy.parameter

K1_DEFAULT = spec_table(CONTROLLER_PARAMS)['gains.k1'].default

ROOT = Path(__file__).resolve().parents[1]
TRACKING = ROOT / 'config' / 'paper_tracking.yaml'
DOMAIN = random.SystemRandom().randint(100, 230)
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def scenario_file(tmp_path: Path, controller: str, offline_section: str = '') -> Path:
    """Return the tracking scenario with ``controller`` lines added to its controller section."""
    text = TRACKING.read_text()
    head = 'ipid_controller:\n  ros__parameters:\n'
    assert head in text
    text = text.replace(head, head + ''.join(f'    {line}\n' for line in
                                             controller.splitlines()))
    if offline_section:
        text = text.replace('    steady_from_s: 10.0\n', '    steady_from_s: 10.0\n'
                            + ''.join(f'    {line}\n' for line in offline_section.splitlines()))
    p = tmp_path / 'scenario.yaml'
    p.write_text(text)
    return p


def node_config(path: Path, *extra: str) -> dict:
    """Build the controller node from ``--params-file path`` and return its core values."""
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=DOMAIN,
               args=['ipid_controller', '--ros-args', '--params-file', str(path), *extra])
    try:
        node = IpidControllerNode(context=context)
        try:
            return {**node.config.values, 'preset': node.preset}
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def offline_run(tmp_path: Path, path: Path, *args: str) -> tuple[int, dict]:
    out = tmp_path / 'out'
    code = offline.main([str(path), '--duration', '0.5', '--no-figures', '--out', str(out),
                         *args])
    doc = json.loads((out / 'metrics.json').read_text()) if code == 0 else {}
    return code, doc


def test_preset_names_are_the_presets():
    assert tuple(PRESETS) == PRESET_NAMES


def test_a_preset_in_the_controller_section_runs_everywhere(tmp_path, capsys):
    """Failed on main: ipid_offline said "unknown parameter 'controller.preset'"."""
    path = scenario_file(tmp_path, 'controller:\n  preset: paper\ngains:\n  k2: 30.0')
    code, doc = offline_run(tmp_path, path)
    assert code == 0, capsys.readouterr().err
    assert doc['controller'] == 'paper'
    expected = {**PRESETS['paper'], 'gains.k2': 30.0}  # the file's key over the preset
    setup = load_scenario(path).controller_setup()
    for consumer in (setup.config.values, build_config(params_from_file(path))[0].values,
                     node_config(path)):
        for name, value in expected.items():
            assert consumer[name] == value, name
    # a preset named on the command line replaces the file's, under the file's keys
    fl = load_scenario(path).controller_setup('feedback_linearization').config
    assert fl['controller.use_f'] is False and fl['gains.k2'] == 30.0
    assert fl['gains.k1'] == K1_DEFAULT


@pytest.mark.parametrize('text, value', [
    ('1.0e-1', 0.1), ('1e-1', 0.1), ('1.', 1.0), ('.5', 0.5), ('-1E-3', -0.001),
    ('+2.5E+0', 2.5), ('1', 1.0), ('-2', -2.0),
])
def test_every_float_spelling_is_read_alike(tmp_path, text, value):
    """YAML 1.1 and 1.2 floats and integers for a float: main refused 1e-1 offline, 1 online."""
    path = scenario_file(tmp_path, f'heading:\n  initial: {text}')
    for got in (load_scenario(path).controller_setup().config['heading.initial'],
                build_config(params_from_file(path))[0]['heading.initial'],
                build_config({}, overrides=[f'heading.initial={text}'])[0]['heading.initial'],
                node_config(path)['heading.initial'],
                node_config(TRACKING, '-p', f'heading.initial:={text}')['heading.initial']):
        assert got == value and isinstance(got, float)
    assert parse_override(f'heading.initial={text}') == ('heading.initial', value)
    code, doc = offline_run(tmp_path, TRACKING, '-p', f'heading.initial={text}')
    assert code == 0


def test_integer_list_for_floats_is_read_as_floats(tmp_path):
    text = TRACKING.read_text().replace('signal_power: [0.50609673, 0.47701204]',
                                        'signal_power: [1, 1]')
    path = tmp_path / 's.yaml'
    path.write_text(text)
    assert load_scenario(path).sim['noise.signal_power'] == [1.0, 1.0]
    path2 = scenario_file(tmp_path, 'observer:\n  meas_std: [1, 2]')
    assert node_config(path2)['observer.meas_std'] == [1.0, 2.0]
    assert load_scenario(path2).controller_setup().flat['observer.meas_std'] == [1.0, 2.0]


@pytest.mark.parametrize('lines, match', [
    ('measurement:\n  bogus: 1', "unknown parameter 'measurement.bogus'"),
    ('measurement:\n  type: lidar', "measurement.type is 'lidar'"),
    ('gains:\n  k1: fifty', 'gains.k1 must be a number'),
    ('controller:\n  preset: magic', "controller.preset is 'magic'"),
])
def test_bad_controller_keys_are_refused_alike(tmp_path, lines, match, capsys):
    path = scenario_file(tmp_path, lines)
    code, _doc = offline_run(tmp_path, path)
    err = capsys.readouterr().err
    assert code == 2 and match in err and len(err.strip().splitlines()) == 1
    with pytest.raises(BagError, match=match):
        params_from_file(path)
    with pytest.raises(Exception, match=match.split("'")[0].split(' is')[0]):
        node_config(path)


def test_p_measurement_bogus_is_refused_offline(tmp_path, capsys):
    """Failed on main: accepted offline (the node refuses it)."""
    code, _doc = offline_run(tmp_path, TRACKING, '-p', 'measurement.bogus=1')
    assert code == 2
    assert "unknown parameter 'measurement.bogus'" in capsys.readouterr().err
    with pytest.raises(BagError, match='measurement.bogus'):
        build_config({}, overrides=['measurement.bogus=1'])


def test_offline_section_unknown_key_and_bad_values(tmp_path, capsys):
    """Failed on main: unknown keys ignored, 'long' a traceback."""
    for lines, match in (('sede: 3', "unknown parameter 'sede'"),
                         ('duration_s: long', 'duration_s must be a number'),
                         ('seed: abc', 'seed must be a number'),
                         ('duration_s: 1.0e9', 'above the maximum')):
        path = scenario_file(tmp_path, '', lines)
        with pytest.raises(ConfigError, match=match):
            load_scenario(path)
        code, _doc = offline_run(tmp_path, path)
        err = capsys.readouterr().err
        assert code == 2 and match in err and 'Traceback' not in err
        assert not (tmp_path / 'out').exists()  # a failed start leaves nothing


def test_offline_section_seed_is_honoured(tmp_path):
    """Failed on main: ipid_offline started from sim_unicycle noise.seed (1)."""
    path = scenario_file(tmp_path, '', 'seed: 7')
    code, doc = offline_run(tmp_path, path, '--seeds', '2')
    assert code == 0 and [r['seed'] for r in doc['runs']] == [7, 8]


def test_node_refuses_a_dynamic_integer_as_rclpy_types_it(tmp_path):
    """What stays different: ros2 param set gains.k1 50 is refused by rclpy's typing."""
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=DOMAIN, args=['ipid_controller'])
    try:
        node = IpidControllerNode(context=context)
        try:
            result, = node.set_parameters([rclpy.parameter.Parameter('gains.k1', value=50)])
            assert not result.successful and 'type' in result.reason.lower()
            assert node.get_parameter('gains.k1').value == K1_DEFAULT
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


@pytest.mark.parametrize('lines, needle', [('duration_s: long', 'duration_s must be a number'),
                                           ('seed: abc', 'seed must be a number')])
def test_ipid_run_refuses_bad_scenario_values_before_starting(tmp_path, lines, needle):
    """Failed on main: a traceback (duration_s), or seed: abc accepted until int() failed."""
    import subprocess
    import sys

    path = scenario_file(tmp_path, '', lines)
    out = tmp_path / 'run'
    done = subprocess.run([sys.executable, '-m', 'ipid_controller.run', str(path), '--out',
                           str(out), '--quiet'], capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert done.returncode == 2, done.stderr
    lines_out = done.stderr.strip().splitlines()
    assert len(lines_out) == 1 and needle in lines_out[0], done.stderr
    assert not out.exists()
