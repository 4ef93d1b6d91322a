"""The tuning sweep: gaps, the offline reference, parallel and sequential drives, the CLI."""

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
        horizon_steps=horizon, threshold_tol=tol, steps=10, fuel_j=fuel_j, fuel_g=fuel_j / 4e4,
        final_energy_j=final_energy_j, final_energy_frac=final_energy_j / 1e6,
        solve_time_p50_s=0.002, solve_time_p99_s=0.004, deadline_misses=0, fallbacks=1,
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


def test_table_grid_and_report() -> None:
    cases = [case(1010.0, 500.0, h, t) for h in (30, 60) for t in (0.1, 0.01)]
    text = tuning.table(cases, OFFLINE)
    assert text.count('\n') == 8 and 'MILP 0.0 g (MILP optimal' in text
    assert '     30   1e-01' in text and '+1.00' in text and 'price 3 J/J' in text
    gap, p99 = tuning.grid_arrays(cases, OFFLINE, [30, 60], [0.1, 0.01])
    assert gap.shape == p99.shape == (2, 2)
    assert gap[1, 0] == pytest.approx(1.0) and p99[0, 1] == pytest.approx(4.0)
    noted = tuning.Offline(**{**tuning.report(cases, OFFLINE)['offline'], 'note': 'MILP timed out',
                              'milp_gap': math.inf})
    assert 'note: MILP timed out' in tuning.table(cases, noted)
    assert tuning.report(cases, noted)['offline']['milp_gap'] is None


def test_offline_reference_falls_back_to_tblp_at_the_milp_time_limit(ece_bag: Path) -> None:
    from hev_ems.online.closed_loop import DriveSetup

    setup = DriveSetup.from_metadata(BagReader(ece_bag).metadata()[METADATA_NAME])
    milp = tuning.offline_optimum(setup)
    assert milp.method == 'milp' and milp.note == '' and milp.milp_status == 'optimal'
    assert milp.fuel_j <= milp.tblp_fuel_j * (1 + 1e-6) and milp.price > 0.0
    cut = tuning.offline_optimum(setup, milp_time_limit_s=1e-3)
    assert cut.method == 'tblp' and cut.fuel_j == cut.tblp_fuel_j
    assert 'time_limit' in cut.note and 'offline TB-LP is the reference' in cut.note


def test_sweep_sequential_and_parallel_agree(ece_bag: Path) -> None:
    meta = BagReader(ece_bag).metadata()[METADATA_NAME]
    done: list[tuning.CaseResult] = []
    one = tuning.sweep(meta, [10, 30], [0.1], jobs=1, on_done=done.append)
    two = tuning.sweep(meta, [10, 30], [0.1], jobs=2)
    assert [(c.horizon_steps, c.threshold_tol) for c in one] == [(10, 0.1), (30, 0.1)]
    assert sorted(done, key=lambda c: c.horizon_steps) == one
    for a, b in zip(one, two, strict=True):
        assert a.steps == b.steps == 195
        assert a.fuel_j == b.fuel_j and a.final_energy_j == b.final_energy_j
        assert a.solve_time_p50_s > 0.0 and a.lp_solves_mean > 1.0
    # In the default price mode (issue 10) the commanded steps do not depend on the horizon
    # while no battery bound binds, so the two horizons may drive alike.
    assert one[0].horizon_steps != one[1].horizon_steps


def test_sweep_rejects_bad_grids(ece_bag: Path) -> None:
    meta = BagReader(ece_bag).metadata()[METADATA_NAME]
    with pytest.raises(ConfigError, match='threshold_tol = 2.0 is outside'):
        tuning.sweep(meta, [30], [2.0])
    with pytest.raises(ConfigError, match='at least one horizon'):
        tuning.sweep(meta, [], [0.1])
    with pytest.raises(ConfigError, match='jobs = 0'):
        tuning.sweep(meta, [30], [0.1], jobs=0)


def test_tune_cli_writes_table_png_and_json(ece_bag: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    args = ['tune', str(ece_bag), '--horizon', '10,30', '--threshold-tol', '0.1',
            '--jobs', '1', '--out', str(tmp_path)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert 'offline optimum: MILP' in out and out.count('  1e-01 ') == 2
    data = json.loads((tmp_path / 'tune-ece15.json').read_text())
    assert (tmp_path / 'tune-ece15.png').stat().st_size > 1000
    assert [c['horizon_steps'] for c in data['cases']] == [10, 30]
    assert data['offline']['method'] == 'milp' and data['jobs'] == 1
    assert all(c['gap_corrected_pct'] > -1.0 for c in data['cases'])
    assert main([*args[:-2], '--threshold-tol', '1.5']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'threshold_tol = 1.5 is outside' in err
