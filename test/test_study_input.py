"""Bad study specs end before any case runs, with one line naming the spec key and the value."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from hev_ems.cli import main
from hev_ems.errors import ConfigError
from hev_ems.study import summary
from hev_ems.study.spec import build_study, load_spec
from hev_ems.study.store import read_results

RATIOS = [[3.6, 2.05, 1.37, 1.03, 0.83], [3.8, 2.1, 1.4, 1.05, 0.85]]
HUGE = '1' + '0' * 400


def study_cli(tmp_path: Path, text: str, *extra: str) -> int:
    spec = tmp_path / 'spec.yaml'
    spec.write_text(text)
    return main(['study', str(spec), '--out', str(tmp_path / 'out'), '--scheduler', 'inline',
                 '--no-plots', *extra])


def rejected(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str) -> str:
    """The one error line of a spec the CLI refuses (exit 2, no results folder)."""
    assert study_cli(tmp_path, text) == 2
    err = capsys.readouterr().err
    assert err.startswith('hev-ems: error: ') and err.count('\n') == 1, err
    assert not (tmp_path / 'out').exists()
    return err


def error(spec: Any, base_dir: Path = Path()) -> str:
    with pytest.raises(ConfigError) as err:
        build_study(spec, base_dir=base_dir)
    return str(err.value)


# --- 1: varied keys that are not numbers ------------------------------------------------------
def test_varied_gear_ratios_are_a_json_column_and_resume_reads_them(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = f'cycles: [ece15]\nvehicle: {{vary: {{gearbox.ratios: {json.dumps(RATIOS)}}}}}\n'
    assert study_cli(tmp_path, text) == 0
    assert '2 cases run (0 already done)' in capsys.readouterr().out
    rows = read_results(tmp_path / 'out')
    assert [json.loads(r['vehicle.gearbox.ratios']) for r in rows] == RATIOS
    assert all(r['error'] is None and r['fuel_g'] > 0 for r in rows)
    assert summary.pareto(rows)['keys'] == []  # gear ratios are not a component size
    assert study_cli(tmp_path, text, '--resume') == 0
    assert '0 cases run (2 already done)' in capsys.readouterr().out


def test_a_varied_vehicle_name_is_a_text_column() -> None:
    from hev_ems.study.runner import columns

    study = build_study({'cycles': ['ece15'], 'vehicle': {'vary': {'name': ['a', 'b']}}})
    cols = columns(study)
    assert cols['vehicle.name'] == 'str' and len(study.cases) == 2
    mixed = build_study({'cycles': ['ece15'], 'vehicle': {'vary': {
        'chassis.mass_kg': [1500, '1.6e3']}}})
    assert columns(mixed)['vehicle.chassis.mass_kg'] == 'float'


# --- 2: online integers ---------------------------------------------------------------------
@pytest.mark.parametrize(('setting', 'message'), [
    ('seed: .inf', 'online.seed = inf must be a finite number'),
    ('preview_steps: .nan', 'online.preview_steps = nan must be a finite number'),
    ('seed: 1.5', 'online.seed = 1.5 must be an integer'),
    ('preview_steps: 10.7', 'online.preview_steps = 10.7 must be an integer'),
    (f'seed: {HUGE}', 'online.seed'),
])
def test_online_seed_and_preview_steps_must_be_integers(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], setting: str, message: str) -> None:
    assert message in rejected(tmp_path, capsys, f'online: {{cycle: ece15, {setting}}}\n')


def test_whole_numbers_are_kept_for_online_integers() -> None:
    study = build_study({'online': {'cycle': 'ece15', 'preview_steps': 60.0, 'seed': '1e1'}})
    drive = dict(study.cases[0].drive)
    assert (drive['preview_steps'], drive['seed']) == (60, 10)
    assert all(isinstance(drive[k], int) for k in ('preview_steps', 'seed'))


# --- 3: numbers beyond a float --------------------------------------------------------------
@pytest.mark.parametrize(('value', 'message'), [
    (HUGE, 'vehicle.set.chassis.mass_kg'),
    ("'1e400'", "vehicle.set.chassis.mass_kg = '1e400' is not a finite number"),
])
def test_a_number_beyond_a_float_is_a_named_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str, message: str) -> None:
    text = f'cycles: [ece15]\nvehicle: {{set: {{chassis.mass_kg: {value}}}}}\n'
    assert message in rejected(tmp_path, capsys, text)


def test_a_huge_integer_in_a_vary_list_or_the_battery_is_named() -> None:
    assert 'vehicle.vary.chassis.mass_kg[1]' in error(
        {'cycles': ['ece15'], 'vehicle': {'vary': {'chassis.mass_kg': [1500, int(HUGE)]}}})
    assert 'battery.start' in error({'cycles': ['ece15'], 'battery': {'start': int(HUGE)}})


# --- 4: method options ----------------------------------------------------------------------
@pytest.mark.parametrize(('options', 'message'), [
    ({'relaxed': {'k_eps': -1}}, 'method_options.relaxed: k_eps = -1.0 is outside [50, 1e+06]'),
    ({'relaxed': {'k_eps': math.nan}}, 'method_options.relaxed.k_eps = nan must be a finite'),
    ({'milp': {'k_eps': math.nan}}, 'method_options.milp.k_eps = nan must be a finite'),
    ({'milp': {'time_limit_s': -5}}, 'method_options.milp: time_limit_s = -5.0 must be'),
    ({'milp': {'time_limit_s': math.nan}}, 'method_options.milp.time_limit_s = nan must be'),
    ({'milp': {'gap': -1}}, 'method_options.milp: gap = -1.0 is outside the allowed range'),
    ({'milp': {'gap': math.nan}}, 'method_options.milp.gap = nan must be a finite number'),
    ({'dp': {'grid_points': 10.5}}, 'method_options.dp.grid_points = 10.5 must be an integer'),
    ({'tblp': {'backend': 3}}, 'method_options.tblp.backend = 3 must be a string'),
    ({'tblp': {'threshold_rule': 'prize'}},
     "method_options.tblp.threshold_rule = 'prize' is not one of ['paper', 'price']"),
    ({'ecms': {'mode': 'adaptiv'}},
     "method_options.ecms.mode = 'adaptiv' is not one of ['best', 'constant', 'adaptive']"),
])
def test_method_options_are_checked_at_spec_load(options: dict[str, Any], message: str) -> None:
    spec = {'cycles': ['ece15'], 'methods': list(options), 'method_options': options}
    assert message in error(spec)


def test_options_written_as_yaml_1_1_strings_are_numbers(tmp_path: Path) -> None:
    (tmp_path / 'spec.yaml').write_text(
        'cycles: [ece15]\nmethods: [tblp, dp]\n'
        'method_options: {tblp: {threshold_tol: 1e-3, k_eps: 1e3}, dp: {grid_points: 2e2}}\n')
    study = load_spec(tmp_path / 'spec.yaml')
    options = {c.method: dict(c.options) for c in study.cases}
    assert options == {'tblp': {'threshold_tol': 1e-3, 'k_eps': 1e3}, 'dp': {'grid_points': 200}}


def test_options_of_a_method_the_spec_does_not_run_are_an_error() -> None:
    assert "method_options.dp: the spec runs no dp case (its methods: ['tblp'])" in error(
        {'cycles': ['ece15'], 'method_options': {'dp': {'grid_points': 11}}})
    assert 'method_options.milp: the spec runs no milp case' in error(
        {'online': {'cycle': 'ece15'}, 'method_options': {'milp': {'gap': 0.01}}})


@pytest.mark.parametrize(('kwargs', 'message'), [
    ({'time_limit_s': -5.0}, 'time_limit_s = -5.0 must be a finite number > 0'),
    ({'time_limit_s': math.nan}, 'time_limit_s = nan'),
    ({'time_limit_s': math.inf}, 'time_limit_s = inf'),
    ({'mip_rel_gap': -1.0}, 'mip_rel_gap = -1.0 is outside the allowed range [0, 1)'),
    ({'mip_rel_gap': 1.0}, 'mip_rel_gap = 1.0 is outside'),
    ({'mip_rel_gap': math.nan}, 'mip_rel_gap = nan is outside'),
])
def test_the_highs_backend_refuses_limits_highs_would_ignore(
        kwargs: dict[str, float], message: str) -> None:
    from hev_ems.backends.highs import HighsBackend

    with pytest.raises(ConfigError, match=message.replace('[', r'\[').replace(')', r'\)')):
        HighsBackend(**kwargs)  # type: ignore[arg-type]
    assert HighsBackend(time_limit_s=None, mip_rel_gap=0.0).time_limit_s is None


# --- 5: duplicate cases ---------------------------------------------------------------------
def test_a_cycle_listed_twice_is_an_error_naming_both(tmp_path: Path) -> None:
    trips = tmp_path / 'trips'
    trips.mkdir()
    for name, top in (('a', 5), ('b', 6)):
        (trips / f'{name}.csv').write_text(f'time_s,speed_m_s\n0,0\n1,{top}\n2,8\n3,4\n4,0\n')
    assert ("cycles[1] = 'ECE15' is the same cycle as cycles[0] = 'ece15'"
            in error({'cycles': ['ece15', 'ECE15']}))
    assert ("cycles[1] = './trips/a.csv' is the same cycle as cycles[0] = 'trips/a.csv'"
            in error({'cycles': ['trips/a.csv', './trips/a.csv']}, tmp_path))
    assert ("cycles[1] = 'trips/b.csv' is the same cycle as cycles[0] = 'trips' (trips/b.csv)"
            in error({'cycles': ['trips', 'trips/b.csv']}, tmp_path))


def test_the_cli_refuses_a_repeated_cycle_before_any_case(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert 'is the same cycle as' in rejected(tmp_path, capsys, 'cycles: [ece15, ECE15]\n')


def test_numerically_equal_values_are_the_same_value(tmp_path: Path) -> None:
    (tmp_path / 'spec.yaml').write_text(
        'cycles: [ece15]\nvehicle: {vary: {battery.energy_capacity_j: [2.88e6, 2880000]}}\n')
    with pytest.raises(ConfigError, match=r'energy_capacity_j\[1\] = 2880000 is the same value '
                                          r'as vehicle.vary.battery.energy_capacity_j\[0\]'):
        load_spec(tmp_path / 'spec.yaml')
    assert 'online.vary.horizon_steps[1] = 10.0 is the same value' in error(
        {'online': {'cycle': 'ece15', 'vary': {'horizon_steps': [10, 10.0]}}})


def test_explicit_cases_that_solve_the_same_thing_are_an_error() -> None:
    (plain,) = build_study({'cycles': ['ece15']}).vehicles.values()
    same = {'cycle': 'ECE15', 'vehicle': {'chassis.mass_kg': plain['chassis']['mass_kg']}}
    assert 'cases[1] is the same case as cases[0]' in error(
        {'cases': [{'cycle': 'ece15'}, same]})


# --- 6: vehicle.set is named ----------------------------------------------------------------
def test_a_bad_fixed_override_is_put_on_vehicle_set(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = rejected(tmp_path, capsys, 'cycles: [ece15]\nvehicle: {set: {chassis.mass_kg: -1}}\n')
    assert 'hev-ems: error: vehicle.set: chassis.mass_kg = -1.0 is outside' in err
    assert error({'cycles': ['ece15'], 'vehicle': {
        'set': {'chassis.mass_kg': -1},
        'vary': {'battery.energy_capacity_j': [2.88e6, 5.76e6]}}}).startswith('vehicle.set: ')
    assert error({'cycles': ['ece15'], 'vehicle': {
        'vary': {'chassis.mass_kg': [-1]}}}).startswith('vehicle.vary chassis.mass_kg = -1')


@pytest.mark.parametrize(('battery', 'message'), [
    ({'start': [0.5, 0.95], 'max': 0.9},
     'battery.start = 0.95 is outside the bounds [battery.min, battery.max] = [0, 0.9]'),
    ({'min': [0.5, 0.6], 'max': 0.55}, 'battery.min = 0.6 is not below battery.max = 0.55'),
    ({'target': 1.5}, 'battery.target = 1.5 is outside [0, 1]'),
])
def test_battery_errors_name_the_spec_keys_not_the_cli_flags(
        battery: dict[str, Any], message: str) -> None:
    text = error({'cycles': ['ece15'], 'battery': battery})
    assert message in text and '--eb' not in text, text


def test_a_case_battery_error_names_the_case() -> None:
    text = error({'cases': [{'cycle': 'ece15', 'method': 'tblp', 'battery': {'start': 1.5}}]})
    assert 'cases[0].battery.start = 1.5 is outside [0, 1]' in text and '--eb' not in text, text


def test_the_study_says_its_rough_cpu_time_and_warns_when_it_is_large(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from hev_ems.cli import study as study_cmd
    from hev_ems.study.runner import COST_S, rough_cpu_s

    cases = build_study({'cycles': ['nedc', 'ece15'], 'methods': ['tblp', 'milp']})
    nedc, ece = 1180, 195
    assert rough_cpu_s(cases) == pytest.approx(
        (COST_S['tblp'] + COST_S['milp']) * (nedc + ece) / nedc)
    monkeypatch.setattr(study_cmd, 'LARGE_CPU_S', 0.0)
    assert study_cli(tmp_path, 'cycles: [ece15]\nmethods: [tblp]\n') == 0
    err = capsys.readouterr().err
    assert 'spec.yaml: 1 case, 1 cycle, 1 vehicle; roughly 0.0 s of CPU' in err
    assert 'warning: this study is roughly 0.0 s of CPU time: check the axes of' in err
