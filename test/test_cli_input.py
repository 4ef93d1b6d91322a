"""Bad input to the hev-ems command line, second review: one test per case.

As in test_bad_input.py: each case ends in one line ``hev-ems: error: ...`` and exit status 2,
naming the option or path and the value, and leaves older output files as they were.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
from pathlib import Path

import pytest
from test_bad_input import one_error_line, run

from hev_ems.cli import build_parser

# Every CLI module is imported before a test patches a name in one of them: a module first
# imported under the patch would bind the patched function for good ('from ... import').
build_parser()

needs_fastsim = pytest.mark.skipif(
    importlib.util.find_spec('fastsim') is None, reason='the fastsim extra (make venv installs it)'
)


def old_files(folder: Path, stem: str, suffixes: tuple[str, ...]) -> None:
    folder.mkdir(exist_ok=True)
    for suffix in suffixes:
        (folder / f'{stem}.{suffix}').write_text('old')


def as_before(folder: Path, stem: str, suffixes: tuple[str, ...]) -> None:
    """The older files unchanged, and no hidden temporary or kept file left."""
    for suffix in suffixes:
        assert (folder / f'{stem}.{suffix}').read_text() == 'old', suffix
    assert not [p.name for p in folder.iterdir() if p.name.startswith('.')]


def computing(*args: object, **kwargs: object) -> None:
    raise AssertionError('computed before checking the output names')


# --- 1. an output name taken by a folder ----------------------------------------------------
@pytest.mark.parametrize(('argv', 'module', 'name', 'taken'), [
    (['solve'], 'offline', 'run_method', 'ece-15-tblp.json'),
    (['scan', '--targets=0'], 'studies', 'tblp', 'ece-15-scan.json'),
    (['compare'], 'studies', 'solve_milp', 'ece-15-compare.json'),
], ids=['solve', 'scan', 'compare'])
def test_output_name_taken_by_a_folder_is_checked_before_computing(
        capsys, monkeypatch, tmp_path: Path, argv: list[str], module: str, name: str,  # noqa: ANN001
        taken: str) -> None:
    monkeypatch.setattr(importlib.import_module(f'hev_ems.cli.{module}'), name, computing)
    out = tmp_path / 'o'
    old_files(out, 'ece-15-tblp', ('csv', 'png'))
    (out / taken).mkdir()
    code, _, err = run(capsys, *argv, '--cycle', 'ece15', '--out', str(out))
    one_error_line(code, err, f'--out {out}: {out / taken} is a folder, expected a file name')
    as_before(out, 'ece-15-tblp', ('csv', 'png'))


def test_output_name_taken_while_computing_replaces_none(capsys, monkeypatch,  # noqa: ANN001
                                                         tmp_path: Path) -> None:
    import hev_ems.plotting

    real = hev_ems.plotting.plot_solution

    def plot_and_take(path: Path, *args: object) -> Path:
        (path.parent / 'ece-15-tblp.json').mkdir()
        return real(path, *args)

    monkeypatch.setattr(hev_ems.plotting, 'plot_solution', plot_and_take)
    old_files(tmp_path, 'ece-15-tblp', ('csv', 'png'))
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--out', str(tmp_path))
    one_error_line(code, err, f'{tmp_path / "ece-15-tblp.json"} is a folder')
    as_before(tmp_path, 'ece-15-tblp', ('csv', 'png'))


def test_a_rename_failing_at_commit_puts_the_older_files_back(capsys, monkeypatch,  # noqa: ANN001
                                                              tmp_path: Path) -> None:
    real = os.replace

    def failing(src: str | Path, dst: str | Path) -> None:
        if 'partial' in str(src) and str(dst).endswith('.json'):
            raise PermissionError(13, 'Permission denied', str(dst))
        real(src, dst)

    monkeypatch.setattr(os, 'replace', failing)
    suffixes = ('csv', 'png', 'json')
    old_files(tmp_path, 'ece-15-tblp', suffixes)
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--out', str(tmp_path))
    one_error_line(code, err, f'cannot write {tmp_path / "ece-15-tblp.json"}: Permission denied'
                              ' (files of the set: none replaced)')
    assert 'partial' not in err
    as_before(tmp_path, 'ece-15-tblp', suffixes)
    monkeypatch.setattr(os, 'replace', real)
    code, _, _ = run(capsys, 'solve', '--cycle', 'ece15', '--out', str(tmp_path))
    assert code == 0 and (tmp_path / 'ece-15-tblp.json').read_text() != 'old'
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith('.')]


# --- 2. scan with unreachable targets; --eb-target --------------------------------------------
def test_scan_without_a_feasible_target_is_an_error_after_the_table(capsys,  # noqa: ANN001
                                                                   tmp_path: Path) -> None:
    code, out, err = run(capsys, 'scan', '--cycle', 'ece15', '--targets=0.45,0.4', '--out',
                         str(tmp_path))
    one_error_line(code, err, 'scan: no target can be met without slack, Delta E_b = '
                              '+0.45 (infeasible), +0.4 (infeasible)')
    assert out.count('infeasible') == 2 and 'TB-LP total' in out
    assert (tmp_path / 'ece-15-scan.json').exists()  # written before the error, as solve does


def test_scan_with_some_infeasible_targets_warns(capsys) -> None:  # noqa: ANN001
    code, out, err = run(capsys, 'scan', '--cycle', 'ece15', '--no-files', '--targets=0,0.45')
    assert code == 0 and 'hev-ems: error' not in err
    assert 'optimal' in out and 'infeasible' in out
    warning = [line for line in err.splitlines() if line.startswith('hev-ems: warning: scan: ')]
    assert len(warning) == 1 and 'Delta E_b = +0.45 (infeasible)' in warning[0]


def test_scan_rejects_eb_target(capsys) -> None:  # noqa: ANN001
    code, _, err = run(capsys, 'scan', '--cycle', 'ece15', '--no-files', '--eb-target', '0.9')
    one_error_line(code, err, '--eb-target 0.9 does not apply to scan')
    code, out, _ = run(capsys, 'scan', '--help')
    assert code == 0 and '--eb-target' not in out


def test_jcurve_help_does_not_offer_the_threshold_rule_it_refuses(capsys) -> None:  # noqa: ANN001
    code, out, _ = run(capsys, 'jcurve', '--help')
    assert code == 0 and '--threshold-rule' not in out and '--threshold-tol' in out
    code, out, _ = run(capsys, 'solve', '--help')
    assert code == 0 and '--threshold-rule' in out


# --- 3. options that would be ignored --------------------------------------------------------
@pytest.mark.parametrize(('argv', 'message'), [
    (['compare', '--eb-min', '0.3'], '--eb-min 0.3 applies only with --all'),
    (['compare', '--all', '--eb-min-active', '0.3'],
     '--eb-min-active 0.3 does not apply with --all'),
    (['compare', '--dp-grid', '101'], '--dp-grid 101 does not apply: compare (without --all)'),
    (['compare', '--all', '--ecms-mode', 'constant'],
     '--ecms-mode constant does not apply: compare --all runs ECMS in the modes best and '
     'adaptive'),
    (['solve', '--method', 'ecms', '--ecms-factor', '2'],
     '--ecms-factor 2 does not apply to --ecms-mode best (the default)'),
    (['solve', '--method', 'ecms', '--ecms-mode', 'best', '--ecms-factor', '2'],
     '--ecms-factor 2 does not apply to --ecms-mode best'),
    (['solve', '--method', 'tblp', '--dp-grid', '101'],
     '--dp-grid 101 does not apply: solve --method tblp runs tblp, not dp'),
    (['solve', '--method', 'milp', '--threshold-tol', '0.01'],
     '--threshold-tol 0.01 does not apply: solve --method milp runs milp; only tblp reads it'),
    (['solve', '--method', 'dp', '--backend', 'highs'],
     '--backend highs does not apply: solve --method dp runs dp; only tblp and relaxed read it'),
    (['solve', '--method', 'tblp', '--milp-gap', '0.01'],
     '--milp-gap 0.01 does not apply: solve --method tblp runs tblp; only milp reads it'),
    (['scan', '--milp-time-limit', '5'],
     '--milp-time-limit 5 does not apply: scan runs tblp; only milp reads it'),
    (['jcurve', '--milp-gap', '0.01'],
     '--milp-gap 0.01 does not apply: jcurve runs tblp, relaxed; only milp reads it'),
    (['jcurve', '--threshold-rule', 'paper'],
     '--threshold-rule paper does not apply: jcurve marks the plans of both rules'),
    (['scan', '--workers', '5'], '--workers 5 applies to a local cluster; --scheduler inline'),
    (['scan', '--workers', '5', '--scheduler', 'inline'],
     '--workers 5 applies to a local cluster; --scheduler inline'),
], ids=['compare-eb-min', 'all-eb-min-active', 'compare-dp-grid', 'all-ecms-mode',
        'ecms-factor-default-best', 'ecms-factor-best', 'tblp-dp-grid', 'milp-threshold-tol',
        'dp-backend', 'tblp-milp-gap', 'scan-milp-time-limit', 'jcurve-milp-gap',
        'jcurve-threshold-rule', 'scan-workers',
        'scan-workers-inline'])
def test_an_option_that_does_not_apply_is_an_error(capsys, monkeypatch, tmp_path: Path,  # noqa: ANN001
                                                   argv: list[str], message: str) -> None:
    from hev_ems.cli import offline, studies

    for module in (offline, studies):
        monkeypatch.setattr(module, 'load_inputs', computing)
    out = tmp_path / 'out'
    code, _, err = run(capsys, *argv, '--cycle', 'ece15', '--out', str(out))
    one_error_line(code, err, message)
    assert not out.exists()


def test_solver_options_are_accepted_where_a_method_reads_them(capsys) -> None:  # noqa: ANN001
    code, out, err = run(capsys, 'scan', '--cycle', 'ece15', '--no-files', '--targets=0',
                         '--with-milp', '--milp-gap', '0.01', '--threshold-tol', '0.01')
    assert code == 0 and 'error' not in err and 'optimal' in out
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', '--method',
                       'relaxed', '--backend', 'highs', '--k-eps', '200')
    assert code == 0 and 'error' not in err


@pytest.mark.parametrize('command', ['solve', 'compare', 'scan', 'fastsim-compare'])
def test_out_with_no_files_is_an_error(capsys, tmp_path: Path, command: str) -> None:  # noqa: ANN001
    code, _, err = run(capsys, command, '--out', str(tmp_path / 'x'), '--no-files')
    one_error_line(code, err, 'argument --no-files: not allowed with argument --out')
    assert not (tmp_path / 'x').exists()


def test_ecms_factor_is_honoured_where_it_applies(capsys) -> None:  # noqa: ANN001
    fuel = {}
    for factor in ('3', '4'):
        code, out, err = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', '--method',
                             'ecms', '--ecms-mode', 'constant', '--ecms-factor', factor)
        fuel[factor] = next(line for line in out.splitlines() if line.startswith('fuel'))
        final = float(next(line for line in out.splitlines()
                           if line.startswith('final battery')).split()[2])
        # A run that ends short of the target (0.5) is infeasible, as DP's, and says why.
        if final < 0.5:
            assert code == 2 and 'infeasible' in out
            one_error_line(code, err, 'ecms: the run ends ')
            assert 'kJ short of the battery target' in err and '--ecms-mode best' in err
        else:
            assert code == 0 and 'optimal' in out
    assert fuel['3'] != fuel['4']


# --- 4. --dp-grid and --ecms-factor out of range ------------------------------------------
@pytest.mark.parametrize(('argv', 'message'), [
    (['--method', 'dp', '--dp-grid', '0'], 'argument --dp-grid: 0 is outside [3, 20001]'),
    (['--method', 'dp', '--dp-grid', 'x'], "argument --dp-grid: 'x' is not an integer"),
    (['--method', 'ecms', '--ecms-mode', 'constant', '--ecms-factor', '-1'],
     'argument --ecms-factor: -1 is outside [0, 10]'),
    (['--method', 'ecms', '--ecms-mode', 'adaptive', '--ecms-factor', 'nan'],
     "argument --ecms-factor: 'nan' is not a finite number"),
])
def test_baseline_option_out_of_range_names_the_flag(capsys, argv: list[str],  # noqa: ANN001
                                                     message: str) -> None:
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', *argv)
    one_error_line(code, err, message)


# --- 5. an empty path, or a folder where a file belongs -------------------------------------
@pytest.mark.parametrize(('argv', 'message'), [
    (['--cycle', ''], "argument --cycle: '' is empty, expected a built-in cycle"),
    (['--cycle', ' '], "argument --cycle: ' ' is empty"),
    (['--cycle', '{tmp}'], 'argument --cycle: {tmp} is a folder, expected a CSV file'),
    (['--vehicle', ''], "argument --vehicle: '' is an empty path, expected a vehicle file"),
    (['--vehicle', '{tmp}'], 'argument --vehicle: {tmp} is a folder, expected a vehicle file'),
], ids=['cycle-empty', 'cycle-blank', 'cycle-folder', 'vehicle-empty', 'vehicle-folder'])
def test_empty_path_or_folder_for_an_input_file(capsys, tmp_path: Path, argv: list[str],  # noqa: ANN001
                                                message: str) -> None:
    argv = [a.format(tmp=tmp_path) for a in argv]
    for command in (['solve', '--no-files'], ['record', '--transport', 'none', '--out',
                                              str(tmp_path / 'b.mcap')]):
        code, _, err = run(capsys, *command, *argv)
        one_error_line(code, err, message.format(tmp=tmp_path))


@pytest.mark.parametrize(('argv', 'expected'), [
    (['solve', '--cycle', 'ece15', '--out'], 'a folder'),
    (['compare', '--out'], 'a folder'),
    (['scan', '--out'], 'a folder'),
    (['fastsim-compare', '--vehicle', 'prius', '--out'], 'a folder'),
    (['study', 'spec.yaml', '--out'], 'a folder'),
    (['demo', '--out'], 'a folder'),
    (['record', '--out'], 'a file name'),
    (['vehicle', 'import-fastsim', 'prius', '--out'], 'a file name'),
    (['solve', '--cycle', 'ece15', '--write-model'], 'a file name'),
    (['demo', '--bag'], 'a file name'),
], ids=lambda v: '-'.join(v) if isinstance(v, list) else None)
def test_an_empty_output_path_is_refused(capsys, argv: list[str],  # noqa: ANN001
                                         expected: str) -> None:
    # Path('') is '.': the files used to land in the current folder
    code, _, err = run(capsys, *argv, '')
    option = argv[-1]
    one_error_line(code, err, f"argument {option}: '' is an empty path, expected {expected}")


def test_a_builtin_cycle_name_wins_over_a_folder_of_that_name(capsys, monkeypatch,  # noqa: ANN001
                                                              tmp_path: Path) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / 'ece15').mkdir()
    code, _, _ = run(capsys, 'solve', '--cycle', 'ece15', '--no-files')
    assert code == 0


# --- 6. import-fastsim under a file; fastsim-compare's cycles --------------------------------
def test_import_fastsim_out_under_a_file(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    file = tmp_path / 'afile'
    file.write_text('')
    out = file / 'x.yaml'
    code, _, err = run(capsys, 'vehicle', 'import-fastsim', 'prius', '--out', str(out))
    one_error_line(code, err, f'--out {out}: {file} is a file, not a folder')


@needs_fastsim
def test_import_fastsim_failure_keeps_the_older_file(capsys, monkeypatch,  # noqa: ANN001
                                                     tmp_path: Path) -> None:
    from hev_ems.cli import fastsim
    from hev_ems.errors import ConfigError

    def broken(path: Path) -> None:
        raise ConfigError(f'{path}: broken')

    monkeypatch.setattr(fastsim, 'load_vehicle', broken)
    old_files(tmp_path, 'v', ('yaml',))
    code, _, err = run(capsys, 'vehicle', 'import-fastsim', 'prius', '--out',
                       str(tmp_path / 'v.yaml'))
    one_error_line(code, err, f'--out {tmp_path / "v.yaml"}: the vehicle written does not load')
    as_before(tmp_path, 'v', ('yaml',))


@needs_fastsim
@pytest.mark.parametrize('cycle', ['nosuch', 'fastsim:nosuch'])
def test_fastsim_compare_lists_the_cycles_it_takes(capsys, cycle: str) -> None:  # noqa: ANN001
    code, _, err = run(capsys, 'fastsim-compare', '--vehicle', 'prius', '--cycle', cycle,
                       '--no-files')
    one_error_line(code, err, f"--cycle {cycle!r}: unknown cycle: give one of FASTSim's hwfet, "
                              'udds (also as fastsim:NAME), a built-in cycle (nedc, ece15')
    assert 'CSV file' in err


def test_a_relaxation_reports_no_engine_starts(capsys) -> None:  # noqa: ANN001
    # Its b_e is fractional: a bound, not a schedule, so starts are not defined.
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', '--method', 'relaxed',
                       '--json')
    assert code == 0 and json.loads(out)['engine_starts'] is None
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', '--method', 'relaxed')
    assert 'engine starts   n/a (a fractional b_e' in out
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', '--json')
    assert code == 0 and json.loads(out)['engine_starts'] > 0


@pytest.mark.parametrize(('targets', 'message'), [
    ('0.1,,0.2', "argument --targets: '0.1,,0.2' has an empty item"),
    ('0.1,0.1', "argument --targets: '0.1,0.1' lists 0.1 twice"),
    ('0.4,0.6', '--targets (Delta E_b = 0.6): E_b,target = --eb-start 0.5 + 0.6 = 1.1 is '
                'outside [0, 1]'),
])
def test_scan_targets_are_checked_and_named(capsys, targets: str,  # noqa: ANN001
                                            message: str) -> None:
    code, _, err = run(capsys, 'scan', '--cycle', 'ece15', '--no-files', f'--targets={targets}')
    one_error_line(code, err, message)
    assert '--eb-target' not in err


def test_scan_shows_where_each_run_ends(capsys) -> None:  # noqa: ANN001
    # with a tight window every target ends where the at-least condition lets it: the column
    # shows it (the fuel alone looked as if the targets were ignored)
    code, out, _ = run(capsys, 'scan', '--cycle', 'ece15', '--no-files', '--targets=-0.02,0.02')
    assert code == 0 and 'E_b,N' in out.splitlines()[0]
    assert '0.4800' in out and '0.5200' in out
    assert 'paper' not in out  # the paper's scan time is of NEDC


@pytest.mark.parametrize('method', ['dp', 'ecms'])
def test_an_exact_final_energy_is_refused_where_it_would_be_ignored(capsys,  # noqa: ANN001
                                                                    method: str) -> None:
    # dp and ecms end at or above the target: 'exact' used to run as at-least, 'optimal'
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--method', method, '--no-files',
                       '--final-energy', 'exact')
    one_error_line(code, err, f'--final-energy exact does not apply to {method}')


@pytest.fixture
def inefficient_vehicle(tmp_path: Path) -> Path:
    """The default vehicle with a 0.5 / 0.5 battery and a 0.3 motor: its battery energy costs
    more fuel per joule than the final-energy shortfall's k_T = 10 J/J."""
    import yaml

    from hev_ems.powertrain.config import default_config_path

    data = yaml.safe_load(default_config_path().read_text())
    data['battery'].update(charge_efficiency=0.5, discharge_efficiency=0.5)
    n = len(data['motor']['speed_table_rad_s'])
    data['motor'].update(motor_efficiency=[0.3] * n, generator_efficiency=[0.3] * n)
    path = tmp_path / 'inefficient.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize('method', ['tblp', 'relaxed'])
def test_a_target_given_up_only_for_a_cheap_shortfall_says_so(  # noqa: ANN001
        capsys, inefficient_vehicle: Path, method: str) -> None:
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--vehicle', str(inefficient_vehicle),
                       '--method', method, '--no-files')
    # the relaxed LP used to call its 200 kJ shortfall optimal (exit 0)
    one_error_line(code, err, 'but the relaxed LP meets the target with --k-eps 10000')
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--vehicle', str(inefficient_vehicle),
                       '--method', method, '--no-files', '--k-eps', '10000', '--json')
    assert code == 0 and json.loads(out)['status'] == 'optimal'


def test_an_unreachable_target_gets_no_penalty_hint(capsys) -> None:  # noqa: ANN001
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--eb-target', '0.95', '--no-files')
    one_error_line(code, err, 'the target or bounds cannot be met')
    assert '--k-eps' not in err
