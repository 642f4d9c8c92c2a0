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
QUICK = ['--seeds', '2', '--holdout', '2', '--population', '4', '--duration', '5',
         '--validation', '3', '--candidates', '2']


def test_tracking_outputs_and_tuned_yaml_reproduce_with_ipid_offline(tmp_path, capsys):
    out = tmp_path / 'tune'
    assert tune.main([TRACK, *QUICK, '--budget', '16', '--out', str(out)]) == 0
    doc = json.loads((out / 'tuning.json').read_text())
    for name in ('tuned.yaml', 'tuning.md', 'objective_vs_effort.png', 'rows.png'):
        assert (out / name).is_file(), name
    ev = doc['evaluated']
    assert len(ev) == 16 // 2  # budget / (seeds x rows)
    own = ControllerConfig.from_params(load_scenario(TRACK).controller)
    assert ev[0]['params'] == {k: own[k] for k in tune.MOVING_SPACE}  # the scenario's own first
    # tuning, validation and held-out seeds are consecutive, disjoint blocks
    assert doc['tuning_seeds'] == [1, 2] and doc['validation_seeds'] == [3, 5]
    assert doc['holdout_seeds'] == [6, 7]
    val = doc['validation']
    assert len(val['candidates']) == 2
    assert [c['params'] for c in val['candidates']] == [
        e['params'] for e in sorted(ev[1:], key=lambda e: e['objective'])[:2]]
    assert all(len(r['seed_loss']) == 3 for r in val['default']['rows'].values())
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
    (['--validation', '1'], '--validation must be >= 2'),
    (['--candidates', '0'], '--candidates must be >= 1'),
    (['--margin', '-1'], '--margin must be >= 0'),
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


def _val(losses: dict[str, list[float]], objective: float) -> dict:
    """Return an ``evaluate`` result with these per-seed losses per row (for ``select``)."""
    return {'objective': objective, 'rows': {
        label: {'seed_loss': v, 'objective': float(sum(v) / len(v))}
        for label, v in losses.items()}}


def test_select_needs_a_win_beyond_the_margin_on_every_row():
    base = [0.020, 0.018, 0.022, 0.019, 0.021, 0.020]
    default = _val({'nominal': base, 'fault': base}, 0.030)
    better = [x - 0.002 for x in base]  # better on every seed
    noisy = [x + d for x, d in zip(base, (-0.010, 0.006, -0.008, 0.005, -0.007, 0.004))]
    worse = [x + 0.001 for x in base]
    cands = [_val({'nominal': better, 'fault': worse}, 0.025),  # one row worse
             _val({'nominal': noisy, 'fault': noisy}, 0.020),  # mean -0.0017, se 0.0028
             _val({'nominal': better, 'fault': better}, 0.028)]
    idx, verdicts = tune.select(default, cands, 2.0)
    assert idx == 2 and [v['accepted'] for v in verdicts] == [False, False, True]
    assert verdicts[0]['rows']['nominal']['beats_default']
    assert not verdicts[0]['rows']['fault']['beats_default']
    assert verdicts[1]['rows']['fault']['loss_diff'] == pytest.approx(-0.001 / 6 * 10)
    # without the margin the noisy one (lowest objective) would win; with it, none but #3
    assert tune.select(default, cands, 0.0)[0] == 1
    # nothing beats the default: keep it
    assert tune.select(default, cands[:2], 2.0)[0] is None
    assert tune.select(default, [default], 0.0)[0] is None  # equal is not better


def test_keeps_the_default_when_the_search_best_does_not_hold(tmp_path, capsys):
    # 2 tuning seeds of 5 s: the search's best point is not the default but does not beat it
    # on every row of the validation seeds by the margin; the old rule (the search minimum)
    # wrote it as tuned.yaml. (Until issue 8's lag row its validation mean was above the
    # default's; since, it is 0.0304 against 0.0335 m, better but not by the margin per row.)
    out = tmp_path / 'tune'
    assert tune.main([TRACK, *QUICK, '--budget', '32', '--validation', '4', '--out',
                      str(out)]) == 0
    err = capsys.readouterr().err
    doc = json.loads((out / 'tuning.json').read_text())
    best = min(doc['evaluated'], key=lambda e: e['objective'])
    first = doc['validation']['candidates'][0]
    assert best['params'] != doc['default']['params'] and first['params'] == best['params']
    assert not first['accepted']  # it does not hold on the validation seeds
    assert doc['kept_default'] and doc['chosen']['params'] == doc['default']['params']
    assert 'keeping the default gains' in err
    assert 'the default gains are kept' in (out / 'tuning.md').read_text()
    text = (out / 'tuned.yaml').read_text()
    assert text.startswith('# paper_tracking.yaml with the default gains')
    config = ControllerConfig.from_params(load_scenario(out / 'tuned.yaml').controller)
    assert {k: config[k] for k in tune.MOVING_SPACE} == doc['default']['params']


def _detuned(tmp_path: Path) -> str:
    """Write the tracking scenario with the gains the defaults had before they were tuned."""
    text = Path(TRACK).read_text().replace(
        '    rate_hz: 100.0\n    reference:',
        '    rate_hz: 100.0\n    gains: {k1: 25.0, k2: 10.0}\n    observer: {q_f: 1.0}\n'
        '    reference:')
    assert 'k1: 25.0' in text
    path = tmp_path / 'detuned.yaml'
    path.write_text(text)
    return str(path)


def test_chooses_the_validated_candidate_not_the_search_best(tmp_path):
    out = tmp_path / 'tune'
    assert tune.main([_detuned(tmp_path), '--seeds', '2', '--population', '8', '--budget', '64',
                      '--duration', '5', '--holdout', '4', '--validation', '6',
                      '--candidates', '3', '--out', str(out)]) == 0
    doc = json.loads((out / 'tuning.json').read_text())
    val = doc['validation']
    best = min(doc['evaluated'], key=lambda e: e['objective'])
    assert not doc['kept_default'] and doc['chosen']['params'] != best['params']
    chosen = [c for c in val['candidates'] if c['chosen']]
    assert len(chosen) == 1 and chosen[0]['params'] == doc['chosen']['params']
    assert chosen[0]['objective'] == min(c['objective'] for c in val['candidates']
                                         if c['accepted'])
    for label, r in chosen[0]['rows'].items():  # a win beyond 2 standard errors on each row
        assert r['loss_diff'] + 2 * r['loss_diff_se'] < 0, label
    # and it holds on the held-out seeds
    hold = doc['holdout']['nominal']
    assert hold['tuned']['mean_rmse_m'] < hold['default']['mean_rmse_m']
    assert doc['holdout_worse_rows'] == []
