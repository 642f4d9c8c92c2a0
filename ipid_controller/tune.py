"""
``ipid_tune``: search the controller gains that fit a scenario, a measured loop and faults.

On the batch engine (``core/batch.py``), offline, ROS-free::

    ipid_tune SCENARIO [--seeds N] [--first-seed S] [--loop-from RUN_DIR]
              [--fault NAME=VALUE ...] [--budget RUNS] [--validation V] [--candidates K]
              [--margin Z] [--out DIR] [--force]

What is searched: ``gains.k1``, ``gains.k2``, ``observer.q_f`` and ``delay.command_s`` for a
moving reference; ``gains.static_k1``, ``gains.static_k2`` and ``delay.command_s`` for a point
(``reference.type: point``). Gains and q_f are searched on a log scale, the delay linearly.

Rows: the scenario as it is (with the loop model of ``--loop-from``, the ``loop`` of an
``ipid_run`` metrics.json: latency, jitter, stalls; else the scenario's ``loop.*``), plus one row
per ``--fault NAME=VALUE``, a simulator ``fault.*`` parameter or a ``loop.*`` key set on top.

Objective (smaller is better), per row over the tuning seeds, then averaged over the rows::

    moving reference: mean(rmse_m) + 0.5 (max(rmse_m) - mean(rmse_m)) + W mean(control_effort)
    point:            mean(final_error_m) + 0.5 (max - mean) + mean(final_speed_mps)
                      + W mean(control_effort)

with ``W = --effort-weight`` (default 0.002 m per unit of effort; ``control_effort`` is the RMS
of xi (m/s^2) and omega (rad/s) over the run, about 4.5 for the paper tracking run).

Search: generation 0 is the scenario's own settings plus random points (log-uniform in the
bounds); every later generation samples around the best point so far, with a spread that
shrinks by 0.7 per generation. ``--budget`` counts simulated runs (points x seeds x rows); the
search stops when the next generation would exceed it. The generator is seeded: the same
command gives the same result.

Seeds: ``--seeds`` tuning seeds from ``--first-seed`` S, then ``--validation`` seeds, then
``--holdout`` seeds; the three sets are disjoint. Every point is run on the same seeds of its
set (common random numbers: the same noise), so differences between points are not noise
differences.

Selection (why: with 8 tuning seeds the best of 64 points is mostly the luckiest one; with
``fault.v_scale=0.7`` the fastest gains track better on most seeds but now and then lose the
reference for seconds, a tail 8 seeds often miss): the ``--candidates`` best distinct points of
the search and the scenario's own settings are re-run on the validation seeds. A candidate may
replace the default only if on every row, with the per-seed loss ``rmse_m + W control_effort``
(point: ``final_error_m + final_speed_mps + W control_effort``) and ``d`` its per-seed
difference to the default's (paired by seed), ``mean(d) + Z se(d) < 0`` (``Z = --margin``,
default 2; ``se`` the standard error of the mean over the validation seeds), and its row
objective on the validation seeds is below the default's. Of those, the one with the lowest
validation objective is chosen; if none qualifies the default is kept, said on the terminal
and in tuning.md, and tuned.yaml holds the default values. The validation runs are outside
``--budget`` ((K + 1) x V x rows runs).

Then the chosen point and the scenario's own settings are run on the held-out seeds for every
row; a row where the chosen point is worse there is reported (never used to choose).

Writes to ``--out DIR`` (refused if it exists and is not empty, unless ``--force``):
``tuned.yaml`` (the scenario with the tuned ``ipid_controller`` section, for ``--params-file``
or ``ipid_offline``), ``tuning.json`` (every evaluated point, the validation comparison, the
chosen one, the held-out results), ``tuning.md`` (the decision, the validation and held-out
tables), ``objective_vs_effort.png`` (every evaluated point, the validated candidates and the
chosen one marked) and ``rows.png`` (per row, default against tuned on the held-out seeds).
"""
from __future__ import annotations

import argparse
from dataclasses import fields
import json
import math
from pathlib import Path
import sys
import time
from typing import Any, NoReturn, Optional, Sequence

import numpy as np
import yaml

from .core.batch import BatchRun, run_many
from .core.closed_loop import LoopModel, metrics
from .core.controller import ControllerConfig
from .core.errors import ConfigError
from .core.params import SIM_PARAMS, spec_table, validate
from .core.scenario import load_scenario, Scenario

PROG = 'ipid_tune'
# name -> (low, high, log scale)
MOVING_SPACE = {'gains.k1': (1.0, 400.0, True), 'gains.k2': (1.0, 60.0, True),
                'observer.q_f': (1e-3, 1e3, True), 'delay.command_s': (0.0, 0.1, False)}
POINT_SPACE = {'gains.static_k1': (0.1, 30.0, True), 'gains.static_k2': (0.2, 30.0, True),
               'delay.command_s': (0.0, 0.1, False)}
LOOP_KEYS = tuple(f.name for f in fields(LoopModel))


class _Parser(argparse.ArgumentParser):
    """Argument errors as one line (``ipid_tune: ...``, exit 2), not usage plus message."""

    def error(self, message: str) -> NoReturn:
        print(f'{PROG}: {message}', file=sys.stderr)
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line interface."""
    p = _Parser(
        prog=PROG, description='Search gains.k1/k2, observer.q_f and delay.command_s (static '
        'gains for a point) of a scenario on the batch engine; write tuned.yaml.')
    p.add_argument('scenario', help='scenario file, e.g. config/paper_tracking.yaml')
    p.add_argument('--seeds', type=int, default=8, help='tuning seeds (default 8)')
    p.add_argument('--first-seed', type=int, default=1, metavar='S',
                   help='first tuning seed (default 1); validation seeds follow the tuning '
                   'ones, then the held-out seeds')
    p.add_argument('--holdout', type=int, default=10, help='held-out seeds (default 10)')
    p.add_argument('--loop-from', default=None, metavar='RUN_DIR',
                   help='an ipid_run output directory: its metrics.json loop model (latency, '
                   'jitter, stalls) is the loop tuned for')
    p.add_argument('--fault', action='append', default=[], metavar='NAME=VALUE',
                   help='an extra row tuned for, a simulator fault.* parameter or loop.* key, '
                   'e.g. fault.v_scale=0.7; repeatable')
    p.add_argument('--budget', type=int, default=1024,
                   help='simulated runs to spend on the search (points x seeds x rows, '
                   'default 1024)')
    p.add_argument('--population', type=int, default=16, help='points per generation')
    p.add_argument('--validation', type=int, default=32, metavar='V',
                   help='validation seeds the best candidates and the default are compared on '
                   '(default 32)')
    p.add_argument('--candidates', type=int, default=8, metavar='K',
                   help='best search points re-run on the validation seeds (default 8)')
    p.add_argument('--margin', type=float, default=2.0, metavar='Z',
                   help='a candidate replaces the default only if it beats it on every row by '
                   'more than Z standard errors of the paired per-seed difference (default 2)')
    p.add_argument('--effort-weight', type=float, default=0.002,
                   help='objective weight of the control effort (m per unit, default 0.002)')
    p.add_argument('--duration', type=float, default=None, help='run length in s (default: '
                   'the scenario duration_s)')
    p.add_argument('--out', default=None, help='output directory (default runs/tune-STEM)')
    p.add_argument('--force', action='store_true', help='write into a non-empty --out')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        plan = _plan(args)
        plan['argv'] = argv
    except ConfigError as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return 2
    try:
        return _run(plan)
    except ConfigError as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130


# ------------------------------------------------------------------ input
def _number(text: str, what: str) -> float:
    try:
        v = yaml.safe_load(text)
    except yaml.YAMLError:
        v = None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f'{what}: {text!r} is not a number')
    return float(v)


def read_loop(run_dir: str) -> LoopModel:
    """Read the loop model an ``ipid_run`` measured (``RUN_DIR/metrics.json``, ``loop``)."""
    path = Path(run_dir) / 'metrics.json'
    if not path.is_file():
        raise ConfigError(f'--loop-from {run_dir}: no metrics.json there (an ipid_run output '
                          'directory has one)')
    try:
        doc = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f'--loop-from {path}: cannot read ({exc})') from None
    if not isinstance(doc, dict) or not isinstance(doc.get('loop'), dict):
        raise ConfigError(f'--loop-from {path}: no "loop" object (the loop model ipid_run '
                          'writes)')
    return LoopModel.from_dict(doc['loop'])


def _rows(faults: list[str], sim: dict, loop: LoopModel) -> list[tuple[str, dict, LoopModel]]:
    """(label, simulator parameters, loop model) of the nominal row and each fault row."""
    rows = [('nominal', dict(sim), loop)]
    sim_specs = spec_table(SIM_PARAMS)
    for text in faults:
        name, sep, value = text.partition('=')
        name = name.strip()
        if not sep or not name:
            raise ConfigError(f'--fault expects NAME=VALUE, got {text!r}')
        v = _number(value, f'--fault {name}')
        if name.startswith('loop.') and name[5:] in LOOP_KEYS:
            row_loop = LoopModel.from_dict({**loop.__dict__, name[5:]: v})
            rows.append((f'{name}={v:g}', dict(sim), row_loop))
        elif name.startswith('fault.') and name in sim_specs:
            row_sim = {**sim, name: v}
            validate(row_sim, SIM_PARAMS, ignore_unknown=('use_sim_time',))
            rows.append((f'{name}={v:g}', row_sim, loop))
        else:
            known = [n for n in sim_specs if n.startswith('fault.')] + [
                f'loop.{k}' for k in LOOP_KEYS]
            raise ConfigError(f'--fault: unknown fault {name!r}; known: {", ".join(known)}')
    return rows


def _plan(args: argparse.Namespace) -> dict[str, Any]:
    """Check every input before anything is written; return what the run needs."""
    for name, low in (('--seeds', 1), ('--budget', 1), ('--population', 2), ('--holdout', 1),
                      ('--validation', 2), ('--candidates', 1)):
        value = getattr(args, name[2:].replace('-', '_'))
        if value < low:
            raise ConfigError(f'{name} must be >= {low}, got {value}')
    if args.first_seed < 0:
        raise ConfigError(f'--first-seed must be >= 0, got {args.first_seed}')
    if not (args.margin >= 0 and math.isfinite(args.margin)):
        raise ConfigError(f'--margin must be >= 0, got {args.margin}')
    if not (args.effort_weight >= 0 and math.isfinite(args.effort_weight)):
        raise ConfigError(f'--effort-weight must be >= 0, got {args.effort_weight}')
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f'--duration must be > 0, got {args.duration}')
    sc = load_scenario(args.scenario)
    config = ControllerConfig.from_params(sc.controller)  # a bad scenario fails here
    point = config.reference.__class__.__name__ == 'Point'
    space = POINT_SPACE if point else MOVING_SPACE
    loop = read_loop(args.loop_from) if args.loop_from else LoopModel.from_dict(sc.loop)
    rows = _rows(args.fault, dict(sc.sim), loop)
    per_point = args.seeds * len(rows)
    if args.budget < per_point:
        raise ConfigError(f'--budget {args.budget} is below one point ({args.seeds} seeds x '
                          f'{len(rows)} rows = {per_point} runs)')
    out = Path(args.out or f'runs/tune-{Path(args.scenario).stem}')
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.force:
        raise ConfigError(f'{out} exists and is not empty, not overwriting (--force to write '
                          'into it)')
    duration = args.duration if args.duration is not None else sc.duration_s
    return {'args': args, 'scenario': sc, 'point': point, 'space': space, 'loop': loop,
            'rows': rows, 'out': out, 'duration': duration,
            'steady': min(sc.steady_from_s, 0.5 * duration),
            'default': {k: float(config.values[k]) for k in space}}


# ------------------------------------------------------------------ search
def _to_unit(space: dict, point: dict[str, float]) -> np.ndarray:
    u = []
    for k, (lo, hi, log) in space.items():
        v = min(max(point[k], lo), hi)
        u.append((math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo)) if log
                 else (v - lo) / (hi - lo))
    return np.array(u)


def _from_unit(space: dict, u: np.ndarray) -> dict[str, float]:
    """Point of the unit cube, rounded (4 significant digits, delays to 0.1 ms) as written."""
    out = {}
    for (k, (lo, hi, log)), x in zip(space.items(), np.clip(u, 0.0, 1.0)):
        if log:
            out[k] = float(f'{math.exp(math.log(lo) + x * (math.log(hi) - math.log(lo))):.4g}')
        else:
            out[k] = round(lo + x * (hi - lo), 4)
    return out


def _score(ms: list[dict[str, float]], point: bool, w_effort: float) -> dict[str, Any]:
    key = 'final_error_m' if point else 'rmse_m'
    v = np.array([m[key] for m in ms])
    eff = np.array([m['control_effort'] for m in ms])
    j = float(v.mean() + 0.5 * (v.max() - v.mean()) + w_effort * eff.mean())
    loss = v + w_effort * eff  # per seed: what the paired comparison with the default uses
    if point:
        speed = np.array([m['final_speed_mps'] for m in ms])
        j += float(speed.mean())
        loss = loss + speed
    return {'objective': j, f'mean_{key}': float(v.mean()), f'worst_{key}': float(v.max()),
            'mean_control_effort': float(eff.mean()), 'seed_loss': [float(x) for x in loss]}


def evaluate(plan: dict, points: list[dict[str, float]], seeds: Sequence[int]
             ) -> list[dict[str, Any]]:
    """Run every point on every row and seed at once; return the per-point scores."""
    sc: Scenario = plan['scenario']
    runs = [BatchRun({**sc.controller, **pt}, sim, seed, loop)
            for pt in points for _label, sim, loop in plan['rows'] for seed in seeds]
    res = iter(run_many(runs, plan['duration'],
                        log=lambda why: print(f'{PROG}: {why}', file=sys.stderr)))
    out = []
    w = plan['args'].effort_weight
    for pt in points:
        rows = {}
        for label, _sim, _loop in plan['rows']:
            ms = [metrics(next(res), plan['steady']) for _ in seeds]
            rows[label] = _score(ms, plan['point'], w)
        j = float(np.mean([r['objective'] for r in rows.values()]))
        out.append({'params': pt, 'objective': j, 'rows': rows})
    return out


def search(plan: dict) -> list[dict[str, Any]]:
    """Evaluate generations of points within the budget (see module docstring)."""
    args, space = plan['args'], plan['space']
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    per_point = args.seeds * len(plan['rows'])
    n_points = args.budget // per_point
    rng = np.random.default_rng(20240611)
    dim = len(space)
    evaluated: list[dict[str, Any]] = []
    spread = 0.25
    gen = 0
    t0 = time.process_time()
    while len(evaluated) < n_points:
        size = min(args.population, n_points - len(evaluated))
        if gen == 0:  # the scenario's own settings first (evaluated[0] is the default)
            points = [dict(plan['default'])] + [_from_unit(space, rng.random(dim))
                                                for _ in range(size - 1)]
        else:
            best = _to_unit(space, min(evaluated, key=lambda e: e['objective'])['params'])
            points = [_from_unit(space, best + spread * rng.standard_normal(dim))
                      for _ in range(size)]
            spread *= 0.7
        batch = evaluate(plan, points, seeds)
        for e in batch:
            e['generation'] = gen
        evaluated.extend(batch)
        best = min(evaluated, key=lambda e: e['objective'])
        print(f'{PROG}: generation {gen}: {len(evaluated)}/{n_points} points '
              f'({len(evaluated) * per_point} runs), best objective {best["objective"]:.5f} '
              f'at {_fmt(best["params"])} ({time.process_time() - t0:.0f} CPU s)',
              file=sys.stderr)
        gen += 1
    return evaluated


def candidates(evaluated: list[dict[str, Any]], default: dict[str, float], k: int
               ) -> list[dict[str, Any]]:
    """Return the ``k`` best distinct points of the search, the default excluded."""
    out: list[dict[str, Any]] = []
    for e in sorted(evaluated, key=lambda e: e['objective']):
        if len(out) == k:
            break
        if e['params'] != default and all(e['params'] != c['params'] for c in out):
            out.append(e)
    return out


def select(default: dict[str, Any], cands: Sequence[dict[str, Any]], z: float
           ) -> tuple[Optional[int], list[dict[str, Any]]]:
    """
    Choose among candidates evaluated on the validation seeds, or keep the default.

    ``default`` and each of ``cands`` are ``evaluate`` results on the same seeds. A candidate
    qualifies if on every row the per-seed loss difference to the default, ``d``, has
    ``mean(d) + z se(d) < 0`` and its row objective is below the default's. Returns the index
    of the qualifying candidate with the lowest objective (``None``: none qualifies, keep the
    default) and, per candidate, ``{'accepted': bool, 'rows': {label: {'loss_diff',
    'loss_diff_se', 'beats_default'}}}``.
    """
    verdicts = []
    for c in cands:
        rows = {}
        for label, d_row in default['rows'].items():
            c_row = c['rows'][label]
            d = np.array(c_row['seed_loss']) - np.array(d_row['seed_loss'])
            mean = float(d.mean())
            se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.inf
            rows[label] = {'loss_diff': mean, 'loss_diff_se': se,
                           'beats_default': bool(mean + z * se < 0
                                                 and c_row['objective'] < d_row['objective'])}
        verdicts.append({'accepted': all(r['beats_default'] for r in rows.values()),
                         'rows': rows})
    ok = [i for i, v in enumerate(verdicts) if v['accepted']]
    return (min(ok, key=lambda i: cands[i]['objective']) if ok else None), verdicts


def _fmt(params: dict[str, float]) -> str:
    return ', '.join(f'{k}={v:.4g}' for k, v in params.items())


# ------------------------------------------------------------------ output
def tuned_yaml(scenario_path: str, params: dict[str, float], kept: bool = False) -> str:
    """Return the scenario file with ``params`` set in its ``ipid_controller`` section."""
    doc = yaml.safe_load(Path(scenario_path).read_text(encoding='utf-8')) or {}
    key = next((k for k in ('ipid_controller', '/ipid_controller') if k in doc),
               'ipid_controller')
    section = doc.setdefault(key, {}).setdefault('ros__parameters', {})
    for name, value in params.items():
        node = section
        parts = name.split('.')
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = float(value)
    what = ('the default gains: ipid_tune found none that beat them' if kept
            else 'the gains ipid_tune chose')
    head = (f'# {Path(scenario_path).name} with {what} ({_fmt(params)}).\n'
            f'# Use: ipid_offline THIS_FILE, ipid_controller --ros-args --params-file THIS_FILE\n')
    return head + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def _plots(out: Path, evaluated: list, chosen: dict, default_eval: dict, cands: list,
           holdout: dict, point: bool) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    key = 'mean_final_error_m' if point else 'mean_rmse_m'
    label = 'final error (m)' if point else 'tracking RMSE (m)'
    f, ax = plt.subplots(figsize=(6, 4), dpi=100)
    x = [e['rows']['nominal']['mean_control_effort'] for e in evaluated]
    y = [e['rows']['nominal'][key] for e in evaluated]
    ax.scatter(x, y, s=10, c=[e['generation'] for e in evaluated], cmap='viridis',
               label='evaluated (colour: generation)')
    ax.plot(default_eval['rows']['nominal']['mean_control_effort'],
            default_eval['rows']['nominal'][key], 'ks', ms=8, label='scenario default')
    ax.plot(chosen['rows']['nominal']['mean_control_effort'], chosen['rows']['nominal'][key],
            'r*', ms=14, label='chosen (the default if kept)')
    ax.plot([c['rows']['nominal']['mean_control_effort'] for c in cands],
            [c['rows']['nominal'][key] for c in cands], 'o', mfc='none', mec='r', ms=9,
            label='validated candidates')
    ax.set_yscale('log')
    ax.set_xlabel('control effort (RMS of xi and omega)')
    ax.set_ylabel(f'mean {label}, nominal row, tuning seeds', fontsize=8)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    f.tight_layout()
    f.savefig(out / 'objective_vs_effort.png')
    plt.close(f)
    f, ax = plt.subplots(figsize=(max(5, 1.6 * len(holdout)), 3.5), dpi=100)
    labels = list(holdout)
    pos = np.arange(len(labels))
    ax.bar(pos - 0.2, [holdout[r]['default'][key] for r in labels], 0.4, label='default')
    ax.bar(pos + 0.2, [holdout[r]['tuned'][key] for r in labels], 0.4, label='tuned')
    ax.set_xticks(pos)
    ax.set_xticklabels(labels, fontsize=7)
    ax.set_ylabel(f'mean {label}, held-out seeds')
    ax.legend(fontsize=7)
    ax.grid(True, axis='y', alpha=0.3)
    f.tight_layout()
    f.savefig(out / 'rows.png')
    plt.close(f)


def _validate(plan: dict, evaluated: list, seeds: list[int]
              ) -> tuple[dict[str, Any], dict[str, Any], list[dict[str, Any]]]:
    """Re-run the best candidates and the default on the validation seeds; choose (``select``)."""
    args = plan['args']
    cands = candidates(evaluated, plan['default'], args.candidates)
    print(f'{PROG}: validation seeds {seeds[0]}..{seeds[-1]}: the default and the {len(cands)} '
          'best points of the search', file=sys.stderr)
    val = evaluate(plan, [plan['default']] + [c['params'] for c in cands], seeds)
    idx, verdicts = select(val[0], val[1:], args.margin)
    table = []
    for n, (c, v, verdict) in enumerate(zip(cands, val[1:], verdicts), 1):
        table.append({'params': c['params'], 'search_objective': c['objective'],
                      'objective': v['objective'], 'rows': v['rows'], **verdict,
                      'chosen': n - 1 == idx})
        diffs = ', '.join(f'{label} {r["loss_diff"]:+.4f} +- {r["loss_diff_se"]:.4f}'
                          for label, r in verdict['rows'].items())
        print(f'{PROG}:   {n}: {_fmt(c["params"])}: objective {c["objective"]:.5f} tuning, '
              f'{v["objective"]:.5f} validation (default {val[0]["objective"]:.5f}); loss - '
              f'default {diffs}: {"beats the default" if verdict["accepted"] else "no"}',
              file=sys.stderr)
    if idx is None:
        print(f'{PROG}: no candidate beats the default on every row by more than '
              f'{args.margin:g} standard errors on the validation seeds: keeping the default '
              'gains (tuned.yaml holds them)', file=sys.stderr)
        chosen = dict(evaluated[0], source='default')
    else:
        chosen = dict(cands[idx], source='search')
        print(f'{PROG}: chose candidate {idx + 1}: {_fmt(chosen["params"])}', file=sys.stderr)
    return chosen, {'seeds': [seeds[0], seeds[-1]], 'margin_z': args.margin,
                    'default': val[0], 'candidates': table}, cands


def _run(plan: dict) -> int:
    args = plan['args']
    evaluated = search(plan)
    default_eval = evaluated[0]  # generation 0 starts with the scenario's own settings
    first_val = args.first_seed + args.seeds
    first_hold = first_val + args.validation
    chosen, validation, cands = _validate(
        plan, evaluated, list(range(first_val, first_hold)))
    kept = chosen['source'] == 'default'
    hold_seeds = list(range(first_hold, first_hold + args.holdout))
    print(f'{PROG}: held-out seeds {hold_seeds[0]}..{hold_seeds[-1]}: default and chosen',
          file=sys.stderr)
    if kept:
        d_hold = t_hold = evaluate(plan, [plan['default']], hold_seeds)[0]
    else:
        d_hold, t_hold = evaluate(plan, [plan['default'], chosen['params']], hold_seeds)
    holdout = {label: {'default': d_hold['rows'][label], 'tuned': t_hold['rows'][label]}
               for label, _s, _l in plan['rows']}
    key = 'mean_final_error_m' if plan['point'] else 'mean_rmse_m'
    worse = [label for label, r in holdout.items() if r['tuned'][key] > r['default'][key]]
    out: Path = plan['out']
    out.mkdir(parents=True, exist_ok=True)
    (out / 'tuned.yaml').write_text(tuned_yaml(args.scenario, chosen['params'], kept),
                                    encoding='utf-8')
    doc = {'scenario': str(args.scenario), 'point': plan['point'],
           'searched': {k: list(v[:2]) + ['log' if v[2] else 'linear']
                        for k, v in plan['space'].items()},
           'loop': plan['loop'].__dict__, 'rows': [r[0] for r in plan['rows']],
           'faults': list(args.fault), 'tuning_seeds': [args.first_seed, first_val - 1],
           'validation_seeds': validation['seeds'],
           'holdout_seeds': [hold_seeds[0], hold_seeds[-1]], 'budget_runs': args.budget,
           'effort_weight': args.effort_weight, 'duration_s': plan['duration'],
           'kept_default': kept, 'default': default_eval, 'chosen': chosen,
           'validation': validation, 'holdout': holdout,
           'holdout_worse_rows': worse, 'evaluated': evaluated}
    (out / 'tuning.json').write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')
    text = _table(plan, doc, key)
    (out / 'tuning.md').write_text(text, encoding='utf-8')
    _plots(out, evaluated, chosen, default_eval, cands, holdout, plan['point'])
    print(text)
    for label in worse:
        r = holdout[label]
        print(f'{PROG}: note: on the held-out seeds the tuned gains are worse than the default '
              f'on row {label} ({r["tuned"][key]:.4f} against {r["default"][key]:.4f}); check '
              'on more seeds before using them', file=sys.stderr)
    print(f'{PROG}: wrote {out}/tuned.yaml ({"the default gains, kept" if kept else "tuned"}), '
          'tuning.json, tuning.md, objective_vs_effort.png, rows.png')
    return 0


def _table(plan: dict, doc: dict, key: str) -> str:
    """Return tuning.md: the decision, the validation table, the held-out table."""
    args, val, hold = plan['args'], doc['validation'], doc['holdout_seeds']
    labels = doc['rows']
    lines = [f'`{PROG} {" ".join(plan["argv"])}` on {args.scenario}: tuning seeds '
             f'{doc["tuning_seeds"][0]}..{doc["tuning_seeds"][1]}, validation seeds '
             f'{val["seeds"][0]}..{val["seeds"][1]}, held-out seeds {hold[0]}..{hold[1]}.', '']
    if doc['kept_default']:
        lines += [f'**No candidate beat the default on every row by more than {args.margin:g} '
                  'standard errors on the validation seeds: the default gains are kept** '
                  '(tuned.yaml holds them).', '']
    else:
        lines += [f'Chosen: {_fmt(doc["chosen"]["params"])}.', '']
    lines += ['Validation (loss - default: mean per-seed difference +- standard error):', '',
              '| # | ' + ' | '.join(plan['space']) + ' | tuning objective | validation '
              'objective | ' + ' | '.join(f'{label} loss - default' for label in labels) +
              ' | beats default |',
              '|---' * (len(plan['space']) + 4 + len(labels)) + '|',
              '| default | ' + ' | '.join(f'{plan["default"][k]:.4g}' for k in plan['space']) +
              f' | {doc["default"]["objective"]:.4f} | {val["default"]["objective"]:.4f} | ' +
              ' | '.join('0' for _ in labels) + ' | |']
    for n, c in enumerate(val['candidates'], 1):
        lines.append(
            f'| {n} | ' + ' | '.join(f'{c["params"][k]:.4g}' for k in plan['space']) +
            f' | {c["search_objective"]:.4f} | {c["objective"]:.4f} | ' +
            ' | '.join(f'{c["rows"][lb]["loss_diff"]:+.4f} +- {c["rows"][lb]["loss_diff_se"]:.4f}'
                       for lb in labels) +
            f' | {"**chosen**" if c["chosen"] else ("yes" if c["accepted"] else "no")} |')
    lines += ['', f'Held-out seeds {hold[0]}..{hold[1]}:', '',
              '| row | default ' + key + ' | tuned ' + key + ' | default objective | '
              'tuned objective |', '|---|---|---|---|---|']
    for label, r in doc['holdout'].items():
        mark = ' (tuned worse)' if label in doc['holdout_worse_rows'] else ''
        lines.append(f'| {label}{mark} | {r["default"][key]:.4f} | {r["tuned"][key]:.4f} | '
                     f'{r["default"]["objective"]:.4f} | {r["tuned"]["objective"]:.4f} |')
    lines += ['', '| parameter | default | tuned |', '|---|---|---|']
    lines += [f'| {k} | {plan["default"][k]:.4g} | {doc["chosen"]["params"][k]:.4g} |'
              for k in plan['space']]
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    sys.exit(main())
