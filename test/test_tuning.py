"""The tuning sweep: gaps, the offline reference, generic axes, determinism, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hev_ems.bag import BagReader
from hev_ems.bag.recorder import METADATA_NAME
from hev_ems.cli import main
from hev_ems.errors import ConfigError
from hev_ems.online import tuning
from hev_ems.results import energy_price


def case(fuel_j: float, final_energy_j: float, horizon: int = 60, tol: float = 0.01
         ) -> tuning.CaseResult:
    return tuning.CaseResult(
        params=(('horizon_steps', horizon), ('threshold_tol', tol)), horizon_steps=horizon,
        preview_steps=300, steps=10, fuel_j=fuel_j, fuel_g=fuel_j / 4e4,
        final_energy_j=final_energy_j, final_energy_frac=final_energy_j / 1e6,
        step_time_p50_s=0.002, step_time_p99_s=0.004, over_budget_steps=0, fallbacks=1,
        lp_solves_mean=7.5, wall_time_s=1.0)


OFFLINE = tuning.Offline(method='milp', fuel_j=1000.0, fuel_g=0.025, initial_energy_j=500.0,
                         price=3.0, tblp_fuel_j=1001.0, milp_status='optimal', milp_gap=1e-5,
                         milp_time_s=0.5)


def test_gap_values_the_final_battery_at_the_offline_price() -> None:
    # 10 J more fuel, but 20 J more left in the battery, worth 60 J of fuel at price 3.
    raw, corrected = tuning.gaps_pct(case(1010.0, 520.0), OFFLINE)
    assert raw == pytest.approx(1.0)
    assert corrected == pytest.approx((1010.0 - 60.0) / 1000.0 * 100.0 - 100.0)
    raw, corrected = tuning.gaps_pct(case(1010.0, 500.0), OFFLINE)
    assert raw == corrected == pytest.approx(1.0)


def test_energy_price_is_the_first_positive_finite_threshold() -> None:
    assert energy_price((math.nan, -1.0, 0.0, 2.5, 3.0)) == 2.5
    assert energy_price(()) == 0.0


def test_table_series_and_report() -> None:
    cases = [case(1010.0 + h, 500.0, h, t) for h in (30, 60) for t in (0.1, 0.01)]
    text = tuning.table(cases, OFFLINE)
    assert text.count('\n') == 10 and 'MILP 0.0 g (MILP optimal' in text
    assert 'horizon_steps threshold_tol' in text and ' 0.1 ' in text and 'price 3 J/J' in text
    x, series = tuning.gap_series(cases, OFFLINE)
    assert x == 'horizon_steps'
    assert sorted(series) == ['threshold_tol 0.01', 'threshold_tol 0.1']
    assert series['threshold_tol 0.1'][0] == [30.0, 60.0]
    assert series['threshold_tol 0.01'][1] == pytest.approx([4.0, 7.0])
    # values that one significant digit would merge stay apart (rows and plot lines)
    close = [case(1010.0, 500.0, 60, t) for t in (1.5e-3, 1e-3, 2.0, 2.4)]
    assert len(tuning.gap_series(close, OFFLINE)[1]) == 4
    assert all(f' {t:g} ' in tuning.table(close, OFFLINE) for t in (1.5e-3, 1e-3, 2.0, 2.4))
    noted = tuning.Offline(**{**tuning.report(cases, OFFLINE)['offline'], 'note': 'MILP timed out',
                              'milp_gap': math.inf})
    assert 'note: MILP timed out' in tuning.table(cases, noted)
    assert tuning.report(cases, noted)['offline']['milp_gap'] is None
    assert tuning.report(cases, noted)['cases'][0]['params'] == {'horizon_steps': 30,
                                                                 'threshold_tol': 0.1}


def test_tune_names_the_best_setting_that_kept_every_deadline() -> None:
    import dataclasses

    kept_a = dataclasses.replace(case(1005.0, 500.0, 30, 0.1), fallbacks=0)
    fallback = case(1001.0, 500.0, 60, 0.1)  # a lower gap, but with a fallback
    kept_b = dataclasses.replace(case(1005.0, 500.0, 60, 0.01), fallbacks=0)
    cases = [kept_a, fallback, kept_b]
    best, alike, kept = tuning.best_case(cases, OFFLINE)
    assert best is kept_a and alike == 1 and kept
    text = tuning.table(cases, OFFLINE)
    assert 'best: horizon_steps 30, threshold_tol 0.1: gap* +0.50 %, final 0.0005 (1 more as ' \
        'good)' in text
    assert tuning.report(cases, OFFLINE)['best'] == {
        'params': {'horizon_steps': 30, 'threshold_tol': 0.1}, 'as_good': 1,
        'kept_every_deadline': True, 'index': 0}
    over = [dataclasses.replace(c, fallbacks=0, over_budget_steps=2) for c in cases]
    best, alike, kept = tuning.best_case(over, OFFLINE)
    assert best is over[1] and alike == 0 and not kept
    assert 'no setting kept every deadline' in tuning.table(over, OFFLINE)
    assert tuning.best_case([], OFFLINE) == (None, 0, False)


def test_axes_take_any_supervisor_parameter_with_its_type() -> None:
    assert tuning.parse_axis('horizon_steps=30,60') == ('horizon_steps', [30, 60])
    assert tuning.parse_axis('threshold_tol=1e-1, 1e-3') == ('threshold_tol', [0.1, 0.001])
    assert tuning.parse_axis('target_mode=fixed,reference') == ('target_mode',
                                                                ['fixed', 'reference'])
    with pytest.raises(ConfigError, match='horizon: not a parameter of the supervisor algorithm'):
        tuning.parse_axis('horizon=30')
    with pytest.raises(ConfigError, match="autostart: .*the node's own autostart"):
        tuning.parse_axis('autostart=true,false')
    with pytest.raises(ConfigError, match="'3.5' is not an integer"):
        tuning.parse_axis('horizon_steps=3.5')
    with pytest.raises(ConfigError, match='must be NAME=V1,V2'):
        tuning.parse_axis('horizon_steps')
    grid = tuning.combinations({'a': [1, 2], 'b': ['x', 'y']})
    assert grid == [{'a': 1, 'b': 'x'}, {'a': 1, 'b': 'y'}, {'a': 2, 'b': 'x'},
                    {'a': 2, 'b': 'y'}]


def test_offline_reference_falls_back_to_tblp_at_the_milp_time_limit(ece_bag: Path) -> None:
    from hev_ems.online.closed_loop import DriveSetup

    setup = DriveSetup.from_metadata(BagReader(ece_bag).metadata()[METADATA_NAME])
    milp = tuning.offline_optimum(setup)
    assert milp.method == 'milp' and milp.note == '' and milp.milp_status == 'optimal'
    assert milp.fuel_j <= milp.tblp_fuel_j * (1 + 1e-6) and milp.price > 0.0
    cut = tuning.offline_optimum(setup, milp_time_limit_s=1e-3)
    assert cut.method == 'tblp' and cut.fuel_j == cut.tblp_fuel_j
    assert 'time_limit' in cut.note and 'offline TB-LP is the reference' in cut.note


def test_sweep_is_the_same_inline_and_on_a_two_worker_cluster(ece_bag: Path) -> None:
    from hev_ems.study.engine import EngineOptions

    meta = BagReader(ece_bag).metadata()[METADATA_NAME]
    axes = {'horizon_steps': [5, 15], 'threshold_tol': [0.1]}
    done: list[tuning.CaseResult] = []
    one = tuning.sweep(meta, axes, on_done=done.append)
    two = tuning.sweep(meta, axes,
                       engine=EngineOptions(scheduler='local', workers=2, timeout_s=120.0))
    assert [c.params for c in one] == [(('horizon_steps', 5), ('threshold_tol', 0.1)),
                                       (('horizon_steps', 15), ('threshold_tol', 0.1))]
    assert sorted(done, key=lambda c: c.horizon_steps) == one
    for a, b in zip(one, two, strict=True):
        assert a.steps == b.steps == 195
        assert (a.fuel_j, a.final_energy_j, a.fallbacks) == (b.fuel_j, b.final_energy_j,
                                                             b.fallbacks)
        assert a.step_time_p50_s > 0.0 and a.lp_solves_mean > 1.0
    # In the default price mode (issue 10) the commanded steps do not depend on the horizon
    # while no battery bound binds, so the two horizons may drive alike.
    assert one[0].horizon_steps != one[1].horizon_steps


def test_sweep_results_do_not_depend_on_the_machine_or_its_load(ece_bag: Path) -> None:
    # The budget runs on the virtual clock: a 1 ms budget, which no solve here meets on the
    # wall clock, drives exactly as a 60 s one (no fallbacks, the same fuel). On the real clock
    # the 1 ms rows would fall back, and how often would depend on the machine's load.
    meta = BagReader(ece_bag).metadata()[METADATA_NAME]
    tight, loose = tuning.sweep(meta, {'horizon_steps': [30], 'time_budget_s': [0.001, 60.0]})
    assert tight.fallbacks == loose.fallbacks == 0
    assert (tight.fuel_j, tight.final_energy_j) == (loose.fuel_j, loose.final_energy_j)
    assert tight.over_budget_steps > 0 and loose.over_budget_steps == 0


def test_check_grid_warns_about_horizons_beyond_the_preview(ece_bag: Path) -> None:
    meta = BagReader(ece_bag).metadata()[METADATA_NAME]
    preview = int(meta['preview_steps'])
    assert tuning.check_grid(meta, {'horizon_steps': [30, preview]}) == []
    (warning,) = tuning.check_grid(meta, {'horizon_steps': [30, preview + 1],
                                          'threshold_tol': [0.1, 0.01]})
    assert f"horizon_steps = {preview + 1} is longer than the bag's preview" in warning
    (warning,) = tuning.check_grid(meta, {'time_budget_s': [0.001, 0.1]})
    assert 'time_budget_s does not change a drive here' in warning


def test_sweep_rejects_bad_grids(ece_bag: Path) -> None:
    meta = BagReader(ece_bag).metadata()[METADATA_NAME]
    with pytest.raises(ConfigError, match='threshold_tol = 2.0 is outside'):
        tuning.sweep(meta, {'horizon_steps': [30], 'threshold_tol': [2.0]})
    with pytest.raises(ConfigError, match='at least one value of horizon_steps'):
        tuning.sweep(meta, {'horizon_steps': [], 'threshold_tol': [0.1]})
    with pytest.raises(ConfigError, match='lists a value twice'):
        tuning.sweep(meta, {'horizon_steps': [30, 30]})
    with pytest.raises(ConfigError,
                       match="target_mode = 'bogus'; allowed: price, fixed, reference"):
        tuning.sweep(meta, {'target_mode': ['bogus']})
    # the terminal mode and the price gains are ordinary axes
    assert tuning.check_grid(meta, {'target_mode': ['fixed', 'price'],
                                    'price_gain_p': [1.0, 2.0]}) == []


def test_tune_cli_writes_table_png_and_json(ece_bag: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    args = ['tune', str(ece_bag), '--horizon', '10,30', '--threshold-tol', '0.1',
            '--axis', 'target_mode=fixed,reference', '--scheduler', 'inline',
            '--out', str(tmp_path)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert 'offline optimum: MILP' in out and out.count(' reference ') == 2
    data = json.loads((tmp_path / 'tune-ece15.json').read_text())
    assert (tmp_path / 'tune-ece15.png').stat().st_size > 1000
    assert [(c['params']['horizon_steps'], c['params']['target_mode']) for c in data['cases']] \
        == [(10, 'fixed'), (10, 'reference'), (30, 'fixed'), (30, 'reference')]
    assert data['offline']['method'] == 'milp' and data['scheduler'] == 'inline'
    assert all(c['gap_corrected_pct'] > -1.0 for c in data['cases'])
    assert main([*args[:4], '--threshold-tol', '1.5', *args[6:]]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'threshold_tol = 1.5 is outside' in err
    blocker = tmp_path / 'file'
    blocker.write_text('')
    assert main([*args[:-1], str(blocker / 'out')]) == 2  # --out checked before the MILP
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'offline optimum' not in err
