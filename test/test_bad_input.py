"""Bad input to the hev-ems command line (issue 9): one test per case.

Each case must end in one line ``hev-ems: error: ...`` and exit status 2 (or a correct result
where the input is valid), and leave no half-written or mismatched output files behind.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from hev_ems.algorithms.tblp import TblpOptions
from hev_ems.bag import BagReader
from hev_ems.bag.recorder import Recorder
from hev_ems.cli import main
from hev_ems.cli.common import finite, json_text
from hev_ems.errors import ConfigError, CycleError, HevEmsError
from hev_ems.online.closed_loop import DriveSetup, VirtualClock, drive
from hev_ems.online.supervisor import SupervisorParams
from hev_ems.powertrain.config import default_config_path, load_vehicle
from hev_ems.powertrain.cycles import Cycle, load_cycle, resample_samples


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(code: int, err: str, message: str) -> None:
    """Exit 2 and exactly one error line (progress notes may precede it), holding ``message``."""
    assert code == 2, err
    errors = [line for line in err.splitlines() if line.startswith('hev-ems: error: ')]
    assert len(errors) == 1 and err.strip().splitlines()[-1] == errors[0], err
    assert message in errors[0], errors[0]
    assert 'Traceback' not in err and 'usage:' not in err


def strict_json(text: str) -> Any:
    """Parse JSON as strict parsers do: NaN and Infinity are errors."""
    def reject(token: str) -> None:
        raise ValueError(f'{token} is not JSON')

    return json.loads(text, parse_constant=reject)


def no_partial_files(folder: Path) -> None:
    assert not [p for p in folder.rglob('*') if 'partial' in p.name], list(folder.rglob('*'))


@pytest.fixture
def zero_cycle(tmp_path: Path) -> str:
    """100 rows at standstill, clutch open: no distance, and the battery target is unreachable."""
    path = tmp_path / 'zero.csv'
    path.write_text('time_s,speed_m_s,gear\n' + ''.join(f'{k},0,0\n' for k in range(100)))
    return str(path)


@pytest.fixture
def slow_cycle(tmp_path: Path) -> str:
    """60 rows at 1 m/s in gear 5: the engine cannot run, the MILP is infeasible."""
    path = tmp_path / 'slow.csv'
    path.write_text('time_s,speed_m_s,gear\n' + ''.join(f'{k},1,5\n' for k in range(60)))
    return str(path)


def vehicle_file(tmp_path: Path, name: str, change: Any) -> str:
    data = yaml.safe_load(default_config_path().read_text())
    change(data)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return str(path)


# --- a cycle with no distance, files on ---------------------------------------------------
def test_zero_distance_cycle_writes_one_consistent_set(capsys, tmp_path: Path,  # noqa: ANN001
                                                       zero_cycle: str) -> None:
    out = tmp_path / 'out'
    out.mkdir()
    for suffix in ('json', 'png'):  # files of an older run, same names
        (out / f'zero-tblp.{suffix}').write_text('old')
    code, stdout, err = run(capsys, 'solve', '--cycle', zero_cycle, '--out', str(out))
    one_error_line(code, err, 'tblp: no engine schedule meets the request')
    assert 'n/a l/100 km' in stdout
    data = strict_json((out / 'zero-tblp.json').read_text())
    assert data['status'] == 'infeasible' and data['fuel_l_per_100km'] is None
    assert set(data['files']) == {'csv', 'png', 'json'}
    assert (out / 'zero-tblp.png').read_bytes()[:4] == b'\x89PNG'
    assert len((out / 'zero-tblp.csv').read_text().splitlines()) == 100
    no_partial_files(out)


def test_a_failure_while_writing_replaces_none_of_the_set(monkeypatch, tmp_path: Path) -> None:  # noqa: ANN001
    import hev_ems.plotting

    def broken(path: Path, *args: object) -> Path:
        path.write_bytes(b'half a png')
        raise RuntimeError('disk full')

    monkeypatch.setattr(hev_ems.plotting, 'plot_solution', broken)
    for suffix in ('csv', 'json', 'png'):
        (tmp_path / f'ece-15-tblp.{suffix}').write_text('old')
    with pytest.raises(RuntimeError, match='disk full'):
        main(['solve', '--cycle', 'ece15', '--out', str(tmp_path)])
    for suffix in ('csv', 'json', 'png'):
        assert (tmp_path / f'ece-15-tblp.{suffix}').read_text() == 'old'
    no_partial_files(tmp_path)


def test_scan_of_a_cycle_that_burns_no_fuel(capsys, tmp_path: Path,  # noqa: ANN001
                                           zero_cycle: str) -> None:
    code, out, _ = run(capsys, 'scan', '--cycle', zero_cycle, '--targets=-0.01,0', '--with-milp',
                       '--json', '--out', str(tmp_path))
    assert code == 0
    for text in (out, (tmp_path / 'zero-scan.json').read_text()):
        rows = strict_json(text)['rows']
        assert rows[0]['milp']['fuel_g'] == 0.0 and rows[0]['fuel_diff_pct'] == 0.0
        assert rows[1]['milp']['status'] == 'infeasible' and rows[1]['fuel_diff_pct'] is None


# --- compare when the MILP is infeasible --------------------------------------------------
@pytest.mark.parametrize('cycle', ['zero', 'slow'])
@pytest.mark.parametrize('extra', [[], ['--json'], ['--all'], ['--all', '--json']],
                         ids=['table', 'json', 'all', 'all-json'])
def test_compare_without_a_milp_solution_is_an_error(capsys, request, tmp_path: Path,  # noqa: ANN001
                                                     cycle: str, extra: list[str]) -> None:
    path = request.getfixturevalue(f'{cycle}_cycle')
    out = tmp_path / 'out'
    code, stdout, err = run(capsys, 'compare', '--cycle', path, '--out', str(out), *extra)
    one_error_line(code, err, 'nothing to compare against: milp: the problem is infeasible')
    assert stdout == ''
    assert list(out.iterdir()) == []


# --- --threshold-tol below the float spacing ----------------------------------------------
@pytest.mark.parametrize('command', [['solve'], ['scan'], ['jcurve'], ['compare'],
                                     ['compare', '--all']])
@pytest.mark.parametrize('tol', ['1e-17', '0', '0.6'])
def test_threshold_tol_outside_the_node_range(capsys, tmp_path: Path, command: list[str],  # noqa: ANN001
                                              tol: str) -> None:
    code, _, err = run(capsys, *command, '--cycle', 'ece15', '--threshold-tol', tol,
                       '--out', str(tmp_path / 'out'))
    one_error_line(code, err, f'argument --threshold-tol: {tol} is outside [1e-09, 0.5]')
    assert not (tmp_path / 'out').exists()


def test_threshold_tol_at_the_ends_of_the_range_solves(capsys) -> None:  # noqa: ANN001
    for tol in ('1e-9', '0.5'):
        for rule in ('price', 'paper'):
            code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', '--json',
                               '--threshold-tol', tol, '--threshold-rule', rule)
            assert code == 0 and json.loads(out)['status'] == 'optimal'


def test_threshold_tol_of_a_drive_uses_the_same_range(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    code, _, err = run(capsys, 'record', '--transport', 'none', '--cycle', 'ece15',
                       '--set', 'threshold_tol=1e-17', '--out', str(tmp_path / 'x.mcap'))
    one_error_line(code, err, 'threshold_tol = 1e-17 is outside [1e-09, 0.5]')


# --- --dt 1e-9 ------------------------------------------------------------------------------
@pytest.mark.parametrize('dt', ['1e-9', '100'])
def test_time_step_is_checked_before_resampling(capsys, slow_cycle: str, dt: str) -> None:  # noqa: ANN001
    for cycle in ('nedc', slow_cycle):
        code, _, err = run(capsys, 'solve', '--cycle', cycle, '--dt', dt, '--no-files')
        one_error_line(code, err, f'argument --dt: {dt} is outside [0.001, 60] s')


def test_cycle_functions_check_the_time_step_before_allocating(slow_cycle: str) -> None:
    for make in (lambda: load_cycle('nedc', 1e-9), lambda: load_cycle(slow_cycle, 1e-9),
                 lambda: load_cycle('synthetic-1', 1e-12)):
        with pytest.raises(CycleError, match='time_step_s = 1e-'):
            make()
    # A valid step over a long recording: too many steps is an error, not gigabytes.
    with pytest.raises(CycleError, match='more than'):
        resample_samples('long', np.array([0.0, 1e8]), np.zeros(2), None, np.zeros(2), 1e-3)


# --- a vehicle file that is not UTF-8 -----------------------------------------------------
def test_vehicle_file_not_utf8(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    path = tmp_path / 'latin1.yaml'
    path.write_bytes(default_config_path().read_bytes() + '# Gewicht in kg, Fahrzeug Nr. 1 '
                     '\u00a7\n'.encode('latin-1'))
    code, _, err = run(capsys, 'solve', '--no-files', '--vehicle', str(path))
    one_error_line(code, err, 'latin1.yaml is not UTF-8 text')


# --- jcurve: NaN in JSON, and an infeasible cycle -------------------------------------------
def test_jcurve_writes_strict_json_without_a_milp_solution(capsys, monkeypatch,  # noqa: ANN001
                                                           tmp_path: Path,
                                                           zero_cycle: str) -> None:
    from hev_ems.algorithms import reference
    from hev_ems.backends.highs import HighsBackend
    from hev_ems.cli import studies
    from hev_ems.powertrain.model import step_maps

    # A real MILP result without a solution (objective NaN), as at a time limit.
    maps = step_maps(load_vehicle(), load_cycle(zero_cycle))
    cap = load_vehicle().battery.energy_capacity_j
    none = reference.solve_milp(maps, HighsBackend(), initial_energy_j=0.5 * cap,
                                target_energy_j=0.5 * cap, min_energy_j=0.0, max_energy_j=cap)
    assert not none.has_solution and math.isnan(none.objective_j)
    monkeypatch.setattr(studies, 'solve_milp', lambda *args, **kwargs: none)
    code, out, _ = run(capsys, 'jcurve', '--cycle', 'ece15', '--points', '3', '--with-milp',
                       '--json', '--out', str(tmp_path))
    assert code == 0
    for text in (out, (tmp_path / 'ece-15-jcurve.json').read_text()):
        data = strict_json(text)
        assert data['marks']['MILP'] is None
        assert math.isfinite(data['marks']['TB-LP price rule'])
    code, out, _ = run(capsys, 'jcurve', '--cycle', 'ece15', '--points', '3', '--with-milp',
                       '--out', str(tmp_path))
    assert code == 0 and 'MILP: no solution' in out


def test_json_writer_never_writes_nan() -> None:
    data = {'a': math.nan, 'b': [1.0, math.inf, np.float64(-math.inf)], 'c': np.float64(2.5),
            'd': (np.int64(3), True, None, 'x')}
    assert finite(data) == {'a': None, 'b': [1.0, None, None], 'c': 2.5,
                            'd': [3, True, None, 'x']}
    assert strict_json(json_text(data))['c'] == 2.5


def test_jcurve_on_an_infeasible_cycle_is_an_error(capsys, tmp_path: Path,  # noqa: ANN001
                                                   zero_cycle: str) -> None:
    out = tmp_path / 'out'
    code, _, err = run(capsys, 'jcurve', '--cycle', zero_cycle, '--points', '3', '--out',
                       str(out))
    one_error_line(code, err, 'jcurve: none of the 3 thresholds and 3 prices')
    assert list(out.iterdir()) == []


@pytest.mark.parametrize('points', ['1', '1000000000'])
def test_jcurve_points_outside_the_range(capsys, tmp_path: Path, points: str) -> None:  # noqa: ANN001
    code, _, err = run(capsys, 'jcurve', '--points', points, '--out', str(tmp_path / 'out'))
    one_error_line(code, err, f'--points = {points} is outside [2, 10001]')
    assert not (tmp_path / 'out').exists()


# --- replay of an empty bag, and of a bag with an impossible start ------------------------
def short_setup() -> DriveSetup:
    return DriveSetup(vehicle=load_vehicle(), cycle=load_cycle('ece15').window(0, 40),
                      params=SupervisorParams())


def test_replay_of_a_bag_without_messages(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    path = tmp_path / 'empty.mcap'
    with Recorder(path, short_setup().metadata(transport='none', timing='virtual')):
        pass
    code, out, err = run(capsys, 'replay', str(path))
    one_error_line(code, err, 'holds no recorded steps')
    assert 'MATCH' not in out


def test_replay_of_a_bag_with_a_start_outside_the_battery(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    setup = short_setup()
    path = tmp_path / 'seven.mcap'
    meta = {**setup.metadata(transport='none', timing='virtual'), 'initial_energy_frac': '7'}
    with Recorder(path, meta) as recorder:
        drive(setup, tap=recorder.tap, clock=VirtualClock())
    code, out, err = run(capsys, 'replay', str(path))
    one_error_line(code, err, 'initial_energy_frac = 7.0 is outside [0, 1]')
    assert 'MATCH' not in out
    with pytest.raises(ConfigError, match='initial_energy_frac'):
        DriveSetup.from_metadata(meta)


# --- record with a vehicle too weak for the cycle -----------------------------------------
def test_record_rejects_a_vehicle_solve_rejects(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    def weaken(data: dict[str, Any]) -> None:
        data['motor']['max_power_w'] = 500.0
        data['chassis']['mass_kg'] = 30000.0

    weak = vehicle_file(tmp_path, 'weak.yaml', weaken)
    bag = tmp_path / 'weak.mcap'
    for argv in (['solve', '--no-files'],
                 ['record', '--transport', 'none', '--out', str(bag)]):
        code, _, err = run(capsys, *argv, '--cycle', 'ece15', '--vehicle', weak)
        one_error_line(code, err, 'the vehicle is too weak for the cycle')
    assert not bag.exists()
    no_partial_files(tmp_path)


# --- a list given for a number in the vehicle file ----------------------------------------
@pytest.mark.parametrize(('section', 'field', 'value', 'message'), [
    ('chassis', 'mass_kg', [1600.0], 'chassis.mass_kg = [1600.0] must be a number, not a list'),
    ('battery', 'auxiliary_power_w', {'w': 400}, 'must be a number, not a mapping'),
    ('gearbox', 'ratios', 3.5, 'gearbox.ratios = 3.5 must be a list of numbers'),
])
def test_vehicle_field_of_the_wrong_shape(capsys, tmp_path: Path, section: str, field: str,  # noqa: ANN001
                                          value: Any, message: str) -> None:
    path = vehicle_file(tmp_path, 'v.yaml', lambda d: d[section].__setitem__(field, value))
    code, _, err = run(capsys, 'solve', '--no-files', '--vehicle', path)
    one_error_line(code, err, message)


# --- numbers in messages: 50.0, not np.float64(50.0) --------------------------------------
@pytest.mark.parametrize(('make', 'shown'), [
    (lambda: SupervisorParams(k_eps=np.float64(10.0)), 'k_eps = 10.0 is outside'),
    (lambda: TblpOptions(threshold_tol=np.float64(5.0)), 'threshold_tol = 5.0 is outside'),
    (lambda: Cycle(name='c', time_step_s=1.0, speed_m_s=np.array([0.0, 150.0]), gear=None,
                   grade_rad=np.zeros(1)), 'speed 150.0 m/s'),
    (lambda: Cycle(name='c', time_step_s=np.float64(1e-6), speed_m_s=np.zeros(2), gear=None,
                   grade_rad=np.zeros(1)), 'time_step_s = 1e-06 is outside'),
])
def test_numbers_in_messages_are_plain(make: Any, shown: str) -> None:
    with pytest.raises(HevEmsError) as caught:
        make()
    assert shown in str(caught.value) and 'np.' not in str(caught.value)


def test_numbers_from_a_csv_are_plain_in_cli_errors(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    path = tmp_path / 'fast.csv'
    path.write_text('time_s,speed_kmh\n0,0\n1,500\n')
    code, _, err = run(capsys, 'solve', '--no-files', '--cycle', str(path))
    one_error_line(code, err, 'speed 138.8')
    assert 'np.' not in err


# --- argparse errors: one line ------------------------------------------------------------
@pytest.mark.parametrize(('argv', 'message'), [
    ([], 'the following arguments are required: COMMAND'),
    (['nosuch'], "invalid choice: 'nosuch'"),
    (['solve', '--bogus'], 'unrecognized arguments: --bogus (see hev-ems solve --help)'),
    (['vehicle', 'import-fastsim', 'x', '--out', 'y', '-z'],
     'unrecognized arguments: -z (see hev-ems vehicle import-fastsim --help)'),
    (['solve', '--eb-start', 'abc'], "argument --eb-start: 'abc' is not a number"),
    (['solve', '--method', 'x'], "argument --method: invalid choice: 'x'"),
    (['bag'], 'the following arguments are required: COMMAND (see hev-ems bag --help)'),
    (['replay'], 'the following arguments are required: file'),
])
def test_argparse_errors_are_one_line(capsys, argv: list[str], message: str) -> None:  # noqa: ANN001
    code, out, err = run(capsys, *argv)
    one_error_line(code, err, message)
    assert out == '' and len(err.splitlines()) == 1


@pytest.mark.parametrize('argv', [['--help'], ['solve', '--help'], ['bag', 'info', '--help'],
                                  ['--version']])
def test_help_still_works(capsys, argv: list[str]) -> None:  # noqa: ANN001
    code, out, err = run(capsys, *argv)
    assert code == 0 and err == ''
    assert 'usage: hev-ems' in out or out.startswith('hev-ems ')


# --- --out checked before computing; an interrupted record keeps the older bag ------------
@pytest.mark.parametrize('argv', [
    ['solve', '--out', '{file}/out'],
    ['solve', '--no-files', '--write-model', '{file}/m.lp'],
    ['compare', '--out', '{file}/out'],
    ['compare', '--all', '--out', '{file}/out'],
    ['scan', '--out', '{file}/out'],
    ['jcurve', '--out', '{file}/out'],
    ['record', '--transport', 'none', '--out', '{file}/b.mcap'],
    ['demo', '--out', '{file}/out'],
    ['demo', '--out', '{tmp}/ok', '--bag', '{file}/b.mcap'],
], ids=lambda argv: '-'.join(a.strip('-') for a in argv if '{' not in a))
def test_output_is_checked_before_computing(capsys, monkeypatch, tmp_path: Path,  # noqa: ANN001
                                            argv: list[str]) -> None:
    from hev_ems.cli import offline, online, studies

    def computing(*args: object, **kwargs: object) -> None:
        raise AssertionError('computed before checking the output')

    for module, name in ((offline, 'load_inputs'), (studies, 'load_inputs'),
                         (online, 'run_drive')):
        monkeypatch.setattr(module, name, computing)
    file = tmp_path / 'a-file'
    file.write_text('')
    code, _, err = run(capsys, *[a.format(file=file, tmp=tmp_path) for a in argv],
                       '--cycle', 'ece15')
    one_error_line(code, err, f'{file} is a file, not a folder')


def test_record_bag_name_and_suffix_are_checked_first(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    (tmp_path / 'folder.mcap').mkdir()
    for out, message in ((tmp_path / 'b.txt', 'must end in .mcap'),
                         (tmp_path / 'folder.mcap', 'is a folder, expected a file name')):
        code, _, err = run(capsys, 'record', '--transport', 'none', '--cycle', 'ece15',
                           '--out', str(out))
        one_error_line(code, err, message)


def test_interrupted_record_keeps_the_older_bag(capsys, monkeypatch, tmp_path: Path) -> None:  # noqa: ANN001
    from hev_ems.cli import online

    real_drive = online.drive
    cycle = tmp_path / 'short.csv'
    cycle.write_text('time_s,speed_m_s\n' + ''.join(f'{k},{min(k, 30 - k, 8)}\n'
                                                     for k in range(31)))

    def interrupted(setup: DriveSetup, tap: Any, **kwargs: Any) -> Any:
        seen = [0]

        def counting(topic: str, plain: dict[str, Any], log_time_ns: int) -> None:
            tap(topic, plain, log_time_ns)
            seen[0] += 1
            if seen[0] == 40:
                raise KeyboardInterrupt

        return real_drive(setup, tap=counting, **kwargs)

    bag = tmp_path / 'drive.mcap'
    bag.write_bytes(b'an older bag')
    argv = ['record', '--transport', 'none', '--virtual-clock', '--cycle', str(cycle),
            '--out', str(bag), '--overwrite']
    monkeypatch.setattr(online, 'drive', interrupted)
    code, _, err = run(capsys, *argv)
    assert code == 130 and 'interrupted' in err
    assert bag.read_bytes() == b'an older bag'
    no_partial_files(tmp_path)
    monkeypatch.setattr(online, 'drive', real_drive)
    code, _, _ = run(capsys, *argv)  # a complete drive replaces it
    assert code == 0
    reader = BagReader(bag)
    assert reader.rosbag2_metadata()['relative_file_paths'] == ['drive.mcap']
    no_partial_files(tmp_path)
    code, out, _ = run(capsys, 'replay', str(bag))
    assert code == 0 and 'MATCH' in out


def test_jcurve_no_files_writes_nothing(capsys, monkeypatch, tmp_path: Path) -> None:  # noqa: ANN001
    monkeypatch.chdir(tmp_path)
    code, out, _ = run(capsys, 'jcurve', '--cycle', 'ece15', '--points', '5', '--no-files',
                       '--json')
    assert code == 0 and strict_json(out)['files'] == []
    assert list(tmp_path.iterdir()) == []  # not even the default hev-ems-output/
