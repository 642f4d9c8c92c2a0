"""ipid_tune: its outputs, their consistency with ipid_offline, and bad input."""
from __future__ import annotations

import json
from pathlib import Path

from ipid_controller import offline, tune
from ipid_controller.core.controller import ControllerConfig
from ipid_controller.core.scenario import load_scenario
import pytest

ROOT = Path(__file__).resolve().parents[1]
TRACK = str(ROOT / 'config' / 'paper_tracking.yaml')
STAB = str(ROOT / 'config' / 'paper_stabilization.yaml')
QUICK = ['--seeds', '2', '--holdout', '2', '--population', '4', '--duration', '5']


def test_tracking_outputs_and_tuned_yaml_reproduce_with_ipid_offline(tmp_path, capsys):
    out = tmp_path / 'tune'
    assert tune.main([TRACK, *QUICK, '--budget', '16', '--out', str(out)]) == 0
    doc = json.loads((out / 'tuning.json').read_text())
    for name in ('tuned.yaml', 'tuning.md', 'objective_vs_effort.png', 'rows.png'):
        assert (out / name).is_file(), name
    ev = doc['evaluated']
    assert len(ev) == 16 // 2  # budget / (seeds x rows)
    assert ev[0]['params'] == {'gains.k1': 25.0, 'gains.k2': 10.0, 'observer.q_f': 1.0,
                               'delay.command_s': 0.01}  # the scenario's own settings first
    assert doc['chosen']['objective'] == min(e['objective'] for e in ev)
    assert set(doc['chosen']['params']) == set(tune.MOVING_SPACE)
    # tuned.yaml is a scenario whose controller section holds the chosen values
    sc = load_scenario(out / 'tuned.yaml')
    config = ControllerConfig.from_params(sc.controller)
    for k, v in doc['chosen']['params'].items():
        assert config[k] == v
    # and ipid_offline on it, on the held-out seeds, gives the held-out figure
    capsys.readouterr()
    first = doc['holdout_seeds'][0]
    assert offline.main([str(out / 'tuned.yaml'), '--first-seed', str(first), '--seeds', '2',
                         '--duration', '5', '--no-figures', '--out', str(tmp_path / 'off')]) == 0
    m = json.loads((tmp_path / 'off' / 'metrics.json').read_text())
    assert [r['seed'] for r in m['runs']] == [first, first + 1]
    assert m['mean_rmse_m'] == pytest.approx(
        doc['holdout']['nominal']['tuned']['mean_rmse_m'], rel=1e-12)


def test_fault_rows_loop_from_and_a_point(tmp_path):
    run = tmp_path / 'run'
    run.mkdir()
    loop = {'transport_s': 0.0015, 'cmd_latency_s': 0.002, 'jitter_s': 0.0001,
            'stall_prob': 0.0, 'stall_max_s': 0.0, 'drop_prob': 0.0}
    (run / 'metrics.json').write_text(json.dumps({'loop': loop, 'runs': []}))
    out = tmp_path / 'tune'
    assert tune.main([STAB, *QUICK, '--budget', '16', '--loop-from', str(run),
                      '--fault', 'fault.v_scale=0.7', '--out', str(out)]) == 0
    doc = json.loads((out / 'tuning.json').read_text())
    assert doc['point'] and doc['loop'] == loop
    assert doc['rows'] == ['nominal', 'fault.v_scale=0.7']
    assert set(doc['chosen']['params']) == set(tune.POINT_SPACE)
    assert len(doc['evaluated']) == 16 // (2 * 2)
    assert set(doc['holdout']) == {'nominal', 'fault.v_scale=0.7'}
    assert 'mean_final_error_m' in doc['holdout']['nominal']['tuned']


@pytest.mark.parametrize('extra, needle', [
    (['--fault', 'fault.nope=1'], "unknown fault 'fault.nope'"),
    (['--fault', 'gains.k1=1'], "unknown fault 'gains.k1'"),
    (['--fault', 'fault.v_scale=abc'], "'abc' is not a number"),
    (['--fault', 'fault.v_scale=50'], 'fault.v_scale'),
    (['--budget', '0'], '--budget must be >= 1'),
    (['--budget', '1'], 'below one point'),
    (['--loop-from', 'NOWHERE'], 'no metrics.json'),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, extra, needle):
    out = tmp_path / 'out'
    extra = [e.replace('NOWHERE', str(tmp_path)) for e in extra]
    assert tune.main([TRACK, *QUICK, '--out', str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('ipid_tune: ') and needle in err[0], err
    assert not out.exists()


def test_a_bad_option_value_is_one_line_too(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        tune.main([TRACK, '--seeds', 'many', '--out', str(tmp_path / 'o')])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'many' in err[0] and err[0].startswith('ipid_tune: '), err
    assert not (tmp_path / 'o').exists()


def test_refuses_a_non_empty_out_without_force(tmp_path, capsys):
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    assert tune.main([STAB, *QUICK, '--budget', '4', '--out', str(out)]) == 2
    assert 'not overwriting' in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ['keep.txt']
    assert tune.main([STAB, *QUICK, '--budget', '4', '--out', str(out), '--force']) == 0
    assert (out / 'tuned.yaml').is_file() and (out / 'keep.txt').read_text() == 'mine'
