"""The hev-ems command line: outputs, documented JSON keys, and one-line errors for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from hev_ems.cli import main
from hev_ems.powertrain.config import default_config_path

JSON_KEYS = {'status', 'objective', 'fuel_g', 'fuel_l_per_100km', 'solve_time_s', 'lp_solves',
             'engine_starts', 'eb_final_frac', 'mip_gap'}


PAPER = str(Path(__file__).resolve().parents[1] / 'config' / 'vehicle-paper.yaml')


def run(capsys, *argv: str) -> tuple[int, str, str]:  # noqa: ANN001
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_solve_json_and_files(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--json', '--out', str(tmp_path),
                       '--write-model', str(tmp_path / 'm.lp'))
    assert code == 0
    data = json.loads(out)
    assert set(data) >= JSON_KEYS
    assert data['status'] == 'optimal'
    assert data['fuel_g'] > 0 and data['eb_final_frac'] == pytest.approx(0.5, abs=1e-6)
    for name in ('ece-15-tblp.csv', 'ece-15-tblp.png', 'ece-15-tblp.json', 'm.lp'):
        assert (tmp_path / name).stat().st_size > 0
    header = (tmp_path / 'ece-15-tblp.csv').read_text().splitlines()[0].split(',')
    assert {'time_s', 'speed_m_s', 'gear', 'power_request_w', 'engine_power_w', 'motor_power_w',
            'engine_on', 'fuel_power_w', 'battery_energy_j'} <= set(header)
    assert len((tmp_path / 'ece-15-tblp.csv').read_text().splitlines()) == 196


# The default car's starts cost fuel: a scheduled LP's file carries them as its offset.
@pytest.mark.parametrize('vehicle', [[], ['--vehicle', PAPER]],
                         ids=['default', 'paper'])
def test_objective_is_that_of_the_written_model(capsys, tmp_path: Path,  # noqa: ANN001
                                                vehicle: list[str]) -> None:
    import highspy

    for method in ('tblp', 'milp', 'relaxed'):
        model = tmp_path / f'{method}.mps'
        code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--method', method, '--json',
                           '--no-files', '--write-model', str(model), *vehicle)
        assert code == 0
        h = highspy.Highs()
        h.setOptionValue('output_flag', False)
        h.readModel(str(model))
        h.run()
        assert h.getInfo().objective_function_value == pytest.approx(
            json.loads(out)['objective'], rel=2e-4)


def test_milp_summary_text(capsys) -> None:  # noqa: ANN001
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--method', 'milp', '--no-files')
    assert code == 0
    assert 'MILP gap' in out and 'l/100 km' in out and 'engine starts' in out


def write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


def weak_vehicle(tmp_path: Path) -> str:
    data = yaml.safe_load(default_config_path().read_text())
    data['motor']['max_power_w'] = 500.0
    data['chassis']['mass_kg'] = 30000.0
    return write(tmp_path / 'weak.yaml', yaml.safe_dump(data))


@pytest.mark.parametrize(
    ('args', 'message'),
    [
        (['--cycle', 'wltp'], "unknown cycle 'wltp'"),
        (['--cycle', 'wltp'], 'or fastsim:NAME (a FASTSim cycle, e.g. fastsim:udds'),
        (['--cycle', '{tmp}/empty.csv'], 'is empty'),
        (['--cycle', '{tmp}/nan.csv'], "holds 'nan'"),
        (['--cycle', '{tmp}/neg.csv'], 'negative speed'),
        (['--cycle', '{tmp}/garbage.csv'], 'no time column'),
        (['--eb-start', '0.3', '--eb-min', '0.4'], '--eb-start = 0.3 is outside the bounds'),
        (['--eb-target', '1.2'], '--eb-target = 1.2 is outside [0, 1]'),
        (['--vehicle', '{weak}'], 'too weak for the cycle'),
        (['--vehicle', '{tmp}/missing.yaml'], 'cannot read'),
        (['--write-model', '{tmp}/model.txt'], 'must end in'),
        (['--threshold-tol', '5'], 'argument --threshold-tol: 5 is outside [1e-09, 0.5]'),
        (['--k-eps', '10'], 'argument --k-eps: 10 is outside [50, 1e+06]'),
        (['--method', 'milp', '--k-eps', '1e308'], 'argument --k-eps: 1e308 is outside'),
        (['--cycle', 'ece15', '--eb-start', '0.05', '--eb-target', '0.95'],
         'the target or bounds cannot be met'),
    ],
)
def test_bad_input_gives_one_line_error(capsys, tmp_path: Path, args, message) -> None:  # noqa: ANN001
    write(tmp_path / 'empty.csv', '')
    write(tmp_path / 'nan.csv', 'time_s,speed_m_s\n0,0\n1,nan\n')
    write(tmp_path / 'neg.csv', 'time_s,speed_m_s\n0,0\n1,-1\n')
    write(tmp_path / 'garbage.csv', '\x00\x01binary,stuff\n1,2\n3,4\n')
    weak = weak_vehicle(tmp_path)
    argv = [a.format(tmp=tmp_path, weak=weak) for a in args]
    code, out, err = run(capsys, 'solve', '--no-files', *argv)
    assert code == 2
    assert err.startswith('hev-ems: error: ')
    assert message in err
    assert 'Traceback' not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize('how', ['module', 'script'])
def test_console_script_runs(how: str) -> None:
    script = Path(sys.executable).parent / 'hev-ems'
    cmd = [sys.executable, '-m', 'hev_ems.cli'] if how == 'module' else [str(script)]
    proc = subprocess.run([*cmd, 'solve', '--cycle', 'nosuch'],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert proc.stderr.startswith('hev-ems: error: unknown cycle')


def test_scan_and_compare(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    code, out, err = run(capsys, 'scan', '--cycle', 'ece15', '--targets=-0.05,0,0.05',
                         '--with-milp', '--out', str(tmp_path))
    assert code == 0
    assert 'TB-LP total' in out and (tmp_path / 'ece-15-scan.png').stat().st_size > 0
    assert 'scan [' in err  # the progress bar
    code, out, _ = run(capsys, 'compare', '--cycle', 'ece15', '--json', '--out', str(tmp_path))
    data = json.loads(out)
    assert set(data['cases']) == {'inactive', 'active'}
    assert data['cycle'] == 'ECE-15'  # the cycle's name, as in compare --all (not the spec)
    for case in data['cases'].values():
        assert case['methods']['tblp-price']['fuel_diff_pct'] >= -0.02
    # the files are named after the cycle, and the JSON file holds what was printed
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        'ece-15-compare.json', 'ece-15-scan.json', 'ece-15-scan.png']
    assert json.loads((tmp_path / 'ece-15-compare.json').read_text()) == data


def test_solve_json_states_the_problem(capsys) -> None:  # noqa: ANN001
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--json', '--no-files',
                       '--eb-start', '0.45', '--eb-target', '0.5', '--eb-min', '0.3',
                       '--eb-max', '0.9', '--final-energy', 'exact')
    assert code == 0
    data = json.loads(out)
    assert (data['eb_start_frac'], data['eb_target_frac'], data['eb_min_frac'],
            data['eb_max_frac'], data['final_energy']) == (0.45, 0.5, 0.3, 0.9, 'exact')
    assert data['eb_final_frac'] == pytest.approx(0.5, abs=1e-6)


def test_a_full_battery_downhill_is_driven_by_every_method(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    """QA 2026-12-24: TB-LP and the MILP were not_realizable here (a 1 MW dump in one step);
    with each step's P_i bounded by what its motor can draw, all plan it on the plant."""
    csv = tmp_path / 'downhill.csv'
    csv.write_text('time_s,speed_kmh,grade_pct\n' + ''.join(f'{t},50,-6\n' for t in range(201)))
    for method in ('tblp', 'milp', 'dp'):
        code, out, err = run(capsys, 'solve', '--cycle', str(csv), '--eb-start', '0.9',
                             '--no-files', '--method', method, '--json')
        data = json.loads(out)
        assert code == 0, (method, err)
        assert data['plant_check']['ok'] and data['fuel_g'] == 0.0, method
        assert data['eb_final_frac'] >= 0.9 - 1e-9, method


def test_energy_braked_away_is_named_in_the_summary(capsys) -> None:  # noqa: ANN001
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--eb-start', '0.9', '--eb-target',
                       '0.1', '--final-energy', 'exact', '--no-files')
    assert code == 0 and 'final battery   0.1000' in out
    line = next(x for x in out.splitlines() if x.startswith('braked away'))
    assert float(line.split()[2]) > 3000.0  # kJ: most of 0.8 of the capacity
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--no-files')
    assert code == 0 and 'braked away' not in out


def test_a_plan_off_the_plant_names_the_cause_and_the_way_out(capsys, monkeypatch) -> None:  # noqa: ANN001
    """A plan that fails the plant check (here made to: 2 kW more P_i at a standstill) is an
    error that names the check's reason and DP."""
    import hev_ems.results as results
    from hev_ems.results import STRICT_PLANT_CHECK_ENV

    monkeypatch.delenv(STRICT_PLANT_CHECK_ENV, raising=False)
    real = results.realise

    def off_the_plant(maps, values, **kwargs):  # noqa: ANN001, ANN202
        out = {k: np.array(v, dtype=float) for k, v in values.items()}
        k = int(np.flatnonzero(maps.speed_m_s < 1e-6)[3])
        out['internal_power_w'][k] += 2000.0
        out['battery_energy_j'][k + 1:] -= 2000.0 * maps.time_step_s
        return real(maps, out, **kwargs)

    monkeypatch.setattr(results, 'realise', off_the_plant)
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--no-files')
    assert code == 2 and 'not a vehicle trajectory' in err and 'a power differs by 2000' in err
    # at-least is the default: the hint names the full battery, not --final-energy at-least
    assert 'or raise --eb-max' in err and '--method dp' in err


@pytest.mark.parametrize('method', ['tblp', 'milp', 'relaxed', 'dp', 'ecms'])
def test_an_infeasible_target_prints_its_json_with_every_method(capsys, method: str) -> None:  # noqa: ANN001
    code, out, err = run(capsys, 'solve', '--cycle', 'ece15', '--eb-start', '0.2',
                         '--eb-target', '0.7', '--method', method, '--json', '--no-files')
    assert code == 2 and err.startswith('hev-ems: error: ')
    assert json.loads(out)['status'] == 'infeasible'  # the MILP printed nothing


def test_relaxed_csv_keeps_the_fractional_engine(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    import csv

    code, _, _ = run(capsys, 'solve', '--cycle', 'ece15', '--method', 'relaxed', '--out',
                     str(tmp_path))
    rows = list(csv.DictReader((tmp_path / 'ece-15-relaxed.csv').open()))
    levels = {float(r['engine_on']) for r in rows}
    assert code == 0 and any(0.0 < b < 1.0 for b in levels)  # not rounded at 0.5
    code, _, _ = run(capsys, 'solve', '--cycle', 'ece15', '--out', str(tmp_path))
    assert {r['engine_on'] for r in csv.DictReader((tmp_path / 'ece-15-tblp.csv').open())} \
        <= {'0', '1'}


def test_dp_names_a_bound_it_cannot_hold(capsys) -> None:  # noqa: ANN001
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--method', 'dp', '--eb-min',
                       '0.499', '--eb-max', '0.501', '--no-files',
                       '--vehicle', PAPER)
    assert code == 2 and 'keeps the battery within its bounds (it leaves them by' in err
    assert '0.0 kJ short' not in err  # the cause used to read as a missed target


@pytest.mark.parametrize('method', ['dp', 'ecms'])
def test_solve_baselines(capsys, method: str) -> None:  # noqa: ANN001
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--method', method, '--json',
                       '--no-files')
    assert code == 0
    data = json.loads(out)
    assert data['method'] == method and data['fuel_g'] > 0
    assert set(data) >= JSON_KEYS


def test_compare_all(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    code, out, _ = run(capsys, 'compare', '--all', '--cycle', 'ece15', '--json', '--out',
                       str(tmp_path))
    assert code == 0
    assert json.loads(out)['cycle'] == 'ECE-15'
    rows = {r['method']: r for r in json.loads(out)['rows']}
    assert set(rows) == {'MILP', 'TB-LP (price rule)', 'TB-LP (paper rule)', 'DP',
                         'ECMS (best constant factor)', 'ECMS (adaptive, causal)',
                         'relaxed LP (lower bound)'}
    milp = rows['MILP']['fuel_g']
    assert rows['relaxed LP (lower bound)']['fuel_g'] <= milp
    for name in ('TB-LP (price rule)', 'DP'):
        assert milp * (1 - 2e-4) <= rows[name]['fuel_g'] <= milp * 1.01
    assert (tmp_path / 'ece-15-compare-all.png').stat().st_size > 0


def test_unwritable_output_folder_is_a_one_line_error(capsys) -> None:  # noqa: ANN001
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--out', '/proc/hev-ems-test')
    assert code == 2
    assert err.strip() == ('hev-ems: error: --out /proc/hev-ems-test: cannot write in the '
                           'folder: No such file or directory')
