"""Bad input to the online commands (record, replay, demo, tune): one test per review finding.

Every drive here is in process (``--transport none``, or ``run_drive`` replaced by one); no test
starts DDS.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import pytest
from test_bad_input import no_partial_files, one_error_line, run

from hev_ems.cli import bags, online
from hev_ems.errors import ConfigError
from hev_ems.online import closed_loop, tuning
from hev_ems.online.simulation import PreviewParams

RECORD = ['record', '--transport', 'none', '--virtual-clock', '--cycle', 'ece15']
TUNE = ['--horizon', '10', '--threshold-tol', '0.1', '--scheduler', 'inline']


def computing(*args: object, **kwargs: object) -> None:
    raise AssertionError('computed before checking the input and the output')


@pytest.fixture
def no_compute(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Any drive, sweep, MILP or play fails the test: never DDS, even if a check is missing.

    The default output folders land in tmp_path.
    """
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tuning, 'offline_optimum', computing)
    monkeypatch.setattr(tuning, 'sweep', computing)
    monkeypatch.setattr(online, 'run_drive', computing)
    monkeypatch.setattr(bags, 'cmd_play', computing)


def fill(argv: list[str], tmp_path: Path, bag: Path) -> list[str]:
    return [a.format(tmp=tmp_path, bag=bag) for a in argv]


def warnings(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith('hev-ems: warning: ')]


class SteppingClock:
    """A supervisor clock that advances 1 s per reading: every step overruns its budget."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        self.now_s += 1.0
        return self.now_s


# --- 1. tune: the bag, the grid and the output first, then the work, then one set of files --
def test_tune_checks_the_output_before_computing(capsys, tmp_path: Path, ece_bag: Path,  # noqa: ANN001
                                                 no_compute: None) -> None:
    out = tmp_path / 'out'
    (out / 'tune-ece15.json').mkdir(parents=True)
    code, _, err = run(capsys, 'tune', str(ece_bag), *TUNE, '--out', str(out))
    one_error_line(code, err, f'--out {out}: {out / "tune-ece15.json"} is a folder')
    assert [p.name for p in out.iterdir()] == ['tune-ece15.json']
    afile = tmp_path / 'afile'
    afile.write_text('')
    code, _, err = run(capsys, 'tune', str(ece_bag), *TUNE, '--out', str(afile))
    one_error_line(code, err, f'--out {afile}: {afile} is a file, not a folder')
    code, _, err = run(capsys, 'tune', str(ece_bag), *TUNE, '--out', '')
    one_error_line(code, err, "argument --out: '' is an empty path, expected a folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ['afile', 'out']


@pytest.mark.parametrize(('argv', 'message'), [
    (['{bag}', '--horizon', '0'], '--horizon 0: horizon_steps = 0 is outside [1, 3600]'),
    (['{bag}', '--axis', 'target_mode=bogus'], "--axis target_mode=bogus: target_mode = 'bogus'"),
    (['{tmp}/nosuch.mcap'], 'nosuch.mcap'),
])
def test_tune_checks_the_bag_and_the_grid_before_creating_the_folder(  # noqa: ANN201
        capsys, tmp_path: Path, ece_bag: Path, no_compute: None, argv: list[str],  # noqa: ANN001
        message: str):
    out = tmp_path / 'out'
    code, _, err = run(capsys, 'tune', *fill(argv, tmp_path, ece_bag), '--scheduler', 'inline',
                       '--out', str(out))
    one_error_line(code, err, message)
    assert not out.exists()


def test_tune_writes_the_png_and_the_json_as_one_set(capsys, monkeypatch, tmp_path: Path,  # noqa: ANN001
                                                     ece_bag: Path) -> None:
    case = tuning.CaseResult(
        params=(('horizon_steps', 10), ('threshold_tol', 0.1)), horizon_steps=10,
        preview_steps=300, steps=195, fuel_j=1.1e6, fuel_g=25.0, final_energy_j=4e6,
        final_energy_frac=0.5, fallbacks=0, lp_solves_mean=2.0, step_time_p50_s=0.002,
        step_time_p99_s=0.004, over_budget_steps=0, wall_time_s=0.5)
    offline = tuning.Offline(method='milp', fuel_j=1e6, fuel_g=24.0, initial_energy_j=4e6,
                             price=3.0, tblp_fuel_j=1.01e6, milp_status='optimal',
                             milp_gap=1e-5, milp_time_s=0.5)
    monkeypatch.setattr(tuning, 'offline_optimum', lambda *args: offline)
    monkeypatch.setattr(tuning, 'sweep', lambda *args, **kwargs: [case])
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'tune-ece15.png').write_bytes(b'older png')
    (out / 'tune-ece15.json').write_text('older json')
    real = bags.write_json

    def disk_full(path: Path, data: Any) -> None:
        raise OSError(28, 'No space left on device', str(path))

    monkeypatch.setattr(bags, 'write_json', disk_full)
    argv = ['tune', str(ece_bag), *TUNE, '--out', str(out), '--json']
    code, _, err = run(capsys, *argv)
    one_error_line(code, err, 'No space left on device')
    assert (out / 'tune-ece15.png').read_bytes() == b'older png'
    assert (out / 'tune-ece15.json').read_text() == 'older json'
    no_partial_files(out)
    monkeypatch.setattr(bags, 'write_json', real)
    code, printed, _ = run(capsys, *argv)
    assert code == 0
    data = json.loads((out / 'tune-ece15.json').read_text())
    assert data == json.loads(printed) and data['png'] == str(out / 'tune-ece15.png')
    assert (out / 'tune-ece15.png').read_bytes().startswith(b'\x89PNG')
    no_partial_files(out)


# --- 2. a parameter given twice -------------------------------------------------------------
@pytest.mark.parametrize(('argv', 'message'), [
    (['tune', '{bag}', *TUNE, '--axis', 'target_mode=fixed', '--axis', 'target_mode=reference',
      '--out', '{tmp}/out'], '--axis target_mode is given twice'),
    (['tune', '{bag}', *TUNE, '--axis', 'horizon_steps=20', '--out', '{tmp}/out'],
     '--horizon and --axis horizon_steps both give horizon_steps'),
    ([*RECORD, '--set', 'horizon_steps=10', '--set', 'horizon_steps=20', '--out', '{tmp}/x.mcap'],
     '--set horizon_steps is given twice (10 and 20)'),
    (['replay', '{bag}', '--set', 'horizon_steps=10', '--set', 'horizon_steps=20'],
     '--set horizon_steps is given twice (10 and 20)'),
], ids=['tune-axis', 'tune-flag-and-axis', 'record-set', 'replay-set'])
def test_a_parameter_given_twice_is_refused(capsys, tmp_path: Path, ece_bag: Path,  # noqa: ANN001
                                            no_compute: None, argv: list[str],
                                            message: str) -> None:
    code, _, err = run(capsys, *fill(argv, tmp_path, ece_bag))
    one_error_line(code, err, message)
    assert not (tmp_path / 'out').exists() and not (tmp_path / 'x.mcap').exists()


# --- 3. the time step is the cycle's --------------------------------------------------------
@pytest.mark.parametrize(('argv', 'message'), [
    ([*RECORD, '--dt', '5', '--set', 'time_step_s=1', '--out', '{tmp}/x.mcap'],
     '--set time_step_s=1: the time step is that of the cycle (5 s); use --dt'),
    (['demo', '--cycle', 'ece15', '--set', 'time_step_s=2', '--out', '{tmp}/out'],
     '--set time_step_s=2: the time step is that of the cycle (1 s); use --dt'),
    (['replay', '{bag}', '--set', 'time_step_s=2'],
     "--set time_step_s=2: the time step is that of the bag's cycle (1 s); record a new bag "
     'with --dt'),
    (['tune', '{bag}', *TUNE, '--axis', 'time_step_s=1,2', '--out', '{tmp}/out'],
     "--axis time_step_s=2: the time step is that of the bag's cycle (1 s)"),
], ids=['record', 'demo', 'replay', 'tune'])
def test_a_time_step_other_than_the_cycles_is_refused(capsys, tmp_path: Path, ece_bag: Path,  # noqa: ANN001
                                                      no_compute: None, argv: list[str],
                                                      message: str) -> None:
    code, _, err = run(capsys, *fill(argv, tmp_path, ece_bag))
    one_error_line(code, err, message)
    assert not (tmp_path / 'out').exists() and not (tmp_path / 'x.mcap').exists()


def test_the_cycles_own_time_step_may_be_given(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    bag = tmp_path / 'five.mcap'
    code, out, _ = run(capsys, *RECORD, '--dt', '5', '--set', 'time_step_s=5.0', '--out',
                       str(bag), '--json')
    assert code == 0 and json.loads(out)['steps'] == 39
    code, out, _ = run(capsys, 'replay', str(bag), '--set', 'time_step_s=5', '--json')
    assert code == 0 and json.loads(out)['driven_s'] == 195.0


# --- 4. a horizon longer than the preview warns ---------------------------------------------
def test_a_horizon_beyond_the_preview_warns(capsys, tmp_path: Path, ece_bag: Path) -> None:  # noqa: ANN001
    code, _, err = run(capsys, *RECORD, '--preview-steps', '10', '--out',
                       str(tmp_path / 'p.mcap'), '--json')
    assert code == 0
    assert warnings(err) == [
        'hev-ems: warning: horizon_steps = 120 is longer than the preview (--preview-steps 10): '
        'the supervisor sees at most 10 steps, so it plans at most 10 steps ahead']
    code, out, err = run(capsys, 'replay', str(ece_bag), '--set', 'horizon_steps=500')
    # replayed and compared (exit 1 on a difference): the longer preview's price may tip a tie
    # (ECE-15's step 59 on the paper-style car: the engine at the neighbouring vertex)
    assert code in (0, 1) and 'recorded    replayed' in out
    assert warnings(err) == [
        "hev-ems: warning: horizon_steps = 500 is longer than the bag's preview (300 steps): "
        'the supervisor sees at most 300 steps, so it plans at most 300 steps ahead']
    code, out, err = run(capsys, 'replay', str(ece_bag))
    assert code == 0 and warnings(err) == []


# --- 5. preview errors name the flag --------------------------------------------------------
@pytest.mark.parametrize(('command', 'flag', 'value', 'message'), [
    ('record', '--preview-steps', '0', '0 is outside [1, 3600]'),
    ('record', '--preview-steps', '3601', '3601 is outside [1, 3600]'),
    ('record', '--preview-noise', '1.5', '1.5 is outside [0, 1]'),
    ('record', '--preview-noise', 'nan', "'nan' is not a finite number"),
    ('record', '--seed', '-1', '-1 is outside [0, 9223372036854775807]'),
    ('demo', '--preview-steps', '0', '0 is outside [1, 3600]'),
])
def test_preview_errors_name_the_flag(capsys, tmp_path: Path, no_compute: None, command: str,  # noqa: ANN001
                                      flag: str, value: str, message: str) -> None:
    out = tmp_path / ('x.mcap' if command == 'record' else 'out')
    argv = RECORD[1:] if command == 'record' else ['--cycle', 'ece15']
    code, _, err = run(capsys, command, *argv, f'{flag}={value}', '--out', str(out))
    one_error_line(code, err, f'argument {flag}: {message}')
    assert not out.exists()


def test_preview_params_name_their_field() -> None:
    with pytest.raises(ConfigError, match=r'preview\.steps = 0 must be an integer in \[1, 3600\]'):
        PreviewParams(steps=0)
    with pytest.raises(ConfigError, match=r'preview\.noise = 2.0 is outside \[0, 1\]'):
        PreviewParams(noise=2.0)
    with pytest.raises(ConfigError, match=r'preview\.seed = -1 must be an integer'):
        PreviewParams(seed=-1)


# --- 6. integer options take integers only, and say so in English ---------------------------
@pytest.mark.parametrize(('argv', 'message'), [
    (['tune', '{bag}', '--horizon', '1e2', '--out', '{tmp}/out'],
     "argument --horizon: '1e2' is not a comma-separated list of integers"),
    (['tune', '{bag}', '--horizon', '30,60.0', '--out', '{tmp}/out'],
     "argument --horizon: '30,60.0' is not a comma-separated list of integers"),
    ([*RECORD, '--set', 'horizon_steps=1e2', '--out', '{tmp}/x.mcap'],
     "--set 'horizon_steps=1e2': '1e2' is not an integer"),
    (['replay', '{bag}', '--set', 'horizon_steps=abc'],
     "--set 'horizon_steps=abc': 'abc' is not an integer"),
    (['replay', '{bag}', '--set', 'threshold_tol=abc'],
     "--set 'threshold_tol=abc': 'abc' is not a number"),
    ([*RECORD, '--preview-steps', '1e2', '--out', '{tmp}/x.mcap'],
     "argument --preview-steps: '1e2' is not an integer"),
    ([*RECORD, '--seed', '1.0', '--out', '{tmp}/x.mcap'],
     "argument --seed: '1.0' is not an integer"),
    (['play', '{bag}', '--loop', '2.0'], "argument --loop: '2.0' is not an integer"),
    (['play', '{bag}', '--loop', '-1'], 'argument --loop: -1 must be >= 0'),
])
def test_integer_options_take_integers(capsys, tmp_path: Path, ece_bag: Path,  # noqa: ANN001
                                       no_compute: None, argv: list[str], message: str) -> None:
    code, _, err = run(capsys, *fill(argv, tmp_path, ece_bag))
    one_error_line(code, err, message)
    assert 'a int' not in err and 'a float' not in err and 'invalid int' not in err


# --- 7. fallbacks and deadline misses warn --------------------------------------------------
def test_fallbacks_and_deadline_misses_warn(capsys, monkeypatch, tmp_path: Path) -> None:  # noqa: ANN001
    bag = tmp_path / 'late.mcap'
    monkeypatch.setattr(online, 'VirtualClock', SteppingClock)
    code, out, err = run(capsys, *RECORD, '--out', str(bag), '--json')
    assert code == 0 and json.loads(out)['fallbacks'] == 195
    assert warnings(err) == [
        'hev-ems: warning: 195 of 195 steps fell back (setpoints not from the plan); 195 were '
        'answered over the time budget (time_budget_s = 0.1 s)']
    monkeypatch.setattr(closed_loop, 'VirtualClock', SteppingClock)  # the replay's clock
    code, out, err = run(capsys, 'replay', str(bag))
    assert code == 0 and 'MATCH' in out
    assert warnings(err) == [
        'hev-ems: warning: 195 of 195 steps fell back (setpoints not from the plan)']


def test_late_and_unanswered_steps_are_told_apart(capsys) -> None:  # noqa: ANN001
    # Over DDS an answer after the bus's timeout is both over the budget and a held step:
    # the two are named apart and never added (223 "misses" in 195 steps, found 2026-12-24).
    online.warn_fallbacks(195, 39, 184, 0.001, 184, 0.003)
    assert warnings(capsys.readouterr().err) == [
        'hev-ems: warning: 39 of 195 steps fell back (setpoints not from the plan); 184 were '
        'answered over the time budget (time_budget_s = 0.001 s); 184 were not answered within '
        '0.003 s, and the bus held the previous setpoints']
    online.warn_fallbacks(195, 0, 0, 0.1, 194, 0.001)  # the timeout, not the budget, missed
    assert warnings(capsys.readouterr().err) == [
        'hev-ems: warning: 0 of 195 steps fell back (setpoints not from the plan); 194 were not '
        'answered within 0.001 s, and the bus held the previous setpoints']


def test_record_refuses_a_virtual_clock_over_dds(capsys, tmp_path: Path,  # noqa: ANN001
                                                 no_compute: None) -> None:
    code, _, err = run(capsys, 'record', '--cycle', 'ece15', '--virtual-clock', '--out',
                       str(tmp_path / 'v.mcap'))
    one_error_line(code, err, '--virtual-clock applies to --transport none')
    assert not (tmp_path / 'v.mcap').exists()


def test_a_drive_without_fallbacks_does_not_warn(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    code, out, err = run(capsys, *RECORD, '--out', str(tmp_path / 'ok.mcap'))
    assert code == 0 and 'fallbacks 0' in out and warnings(err) == []
    code, out, err = run(capsys, *RECORD, '--out', str(tmp_path / 'ok.mcap'), '--json',
                         '--overwrite')
    data = json.loads(out)  # not measured on the virtual clock: null, not 0.0
    assert data['solve_time_p50_s'] is None and data['solve_time_p99_s'] is None


def test_a_drive_from_an_empty_battery_warns_of_unmet_demand(capsys,  # noqa: ANN001
                                                             tmp_path: Path) -> None:
    code, out, err = run(capsys, *RECORD, '--out', str(tmp_path / 'e.mcap'), '--initial-frac',
                         '0', '--json')
    assert code == 0 and json.loads(out)['unmet_energy_j'] > 1e3
    assert len(warnings(err)) == 1 and 'of the demand unmet' in warnings(err)[0]


def test_demo_warns_about_a_short_preview_and_fallbacks(capsys, monkeypatch,  # noqa: ANN001
                                                        tmp_path: Path) -> None:
    real = online.run_drive

    def in_process(args: Any, setup: Any, transport: str, *rest: Any, **kwargs: Any) -> Any:
        bag, _virtual, *others = rest
        return real(args, setup, 'none', bag, True, *others, **kwargs)

    monkeypatch.setattr(online, 'run_drive', in_process)  # no DDS
    monkeypatch.setattr(online, 'VirtualClock', SteppingClock)
    code, out, err = run(capsys, 'demo', '--cycle', 'ece15', '--preview-steps', '60', '--out',
                         str(tmp_path / 'demo'), '--json')
    assert code == 0 and json.loads(out)['fallbacks'] == 195
    assert warnings(err) == [
        'hev-ems: warning: horizon_steps = 120 is longer than the preview (--preview-steps 60): '
        'the supervisor sees at most 60 steps, so it plans at most 60 steps ahead',
        'hev-ems: warning: 195 of 195 steps fell back (setpoints not from the plan); 195 were '
        'answered over the time budget (time_budget_s = 0.1 s)']


def test_record_takes_a_fastsim_cycle_and_names_a_step_too_short(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    # record and demo loaded cycles without the fastsim: prefix that solve takes; a --dt the
    # supervisor cannot run failed without naming it.
    code, _, err = run(capsys, 'record', '--transport', 'none', '--virtual-clock', '--cycle',
                       'ece15', '--dt', '0.005', '--out', str(tmp_path / 'x.mcap'))
    one_error_line(code, err, 'the cycle steps by 0.005 s (--dt), which the supervisor cannot')
    if importlib.util.find_spec('fastsim') is not None:
        from hev_ems.cli import online

        assert online.resolve_cycle('fastsim:udds').name == 'UDDS'


def test_the_demo_counts_a_step_answered_twice_once() -> None:
    """Over DDS the bus sends its first step again until answered: a slow first answer can
    come twice, and the figure then had one setpoint more than the steps (196 for 195)."""
    from hev_ems import messages as msgs

    def answer(stamp: float, engine_on: bool, motor_w: float) -> dict[str, Any]:
        return msgs.diagnostics(stamp, 'ok', 'ok', {
            'input_stamp': f'{stamp:.9f}', 'engine_on': engine_on, 'motor_power_w': motor_w,
            'solve_time_s': 0.001})

    tap = online._Collector()
    for stamp, on, motor in ((0.0, True, 1e3), (0.0, True, 1e3), (1.0, False, -2e3)):
        tap('engine_on', msgs.boolean(on), 0)
        tap('motor_power', msgs.float64(motor), 0)
        tap('/diagnostics', answer(stamp, on, motor), 0)
    tap('/diagnostics', msgs.diagnostics(2.0, 'error', 'bad', {'input_stamp': '2.000000000',
                                                              'error': 'bad'}), 0)
    assert tap.engine_on == [True, False, False]  # the failed step holds the last setpoints
    assert tap.motor_power_w == [1e3, -2e3, -2e3]
    assert [d['input_stamp'] for d in tap.diagnostics] == ['0.000000000', '1.000000000',
                                                           '2.000000000']


def test_bags_regenerate_refuses_to_write_over_somebodys_files(capsys, monkeypatch,  # noqa: ANN001
                                                               tmp_path: Path) -> None:
    monkeypatch.setattr(bags, 'regenerate', computing)
    mine = tmp_path / 'project'
    mine.mkdir()
    (mine / 'README.md').write_text('# my project\n')
    code, _, err = run(capsys, 'bags', 'regenerate', str(mine))
    one_error_line(code, err, f'{mine / "README.md"} exists and is not the bags README')
    assert (mine / 'README.md').read_text() == '# my project\n'
    code, _, err = run(capsys, 'bags', 'regenerate', '')
    one_error_line(code, err, "argument dir: '' is an empty path, expected a folder")
    afile = tmp_path / 'e1.mcap'
    afile.write_bytes(b'')
    code, _, err = run(capsys, 'bags', 'regenerate', str(afile))
    one_error_line(code, err, f'{afile} is a file, not a folder')
    # its own README (the committed bags folder) is rewritten
    ours = tmp_path / 'bags'
    ours.mkdir()
    (ours / 'README.md').write_text(bags.README_TITLE + '\n\nolder\n')
    with pytest.raises(AssertionError, match='computed before'):
        run(capsys, 'bags', 'regenerate', str(ours))


def test_demo_figure_draws_the_applied_setpoints_of_every_step(monkeypatch) -> None:  # noqa: ANN001
    # 3 answers of 5 steps (2 unanswered, held by the bus): the figure has 5 steps, as applied.
    from types import SimpleNamespace

    import numpy as np

    from hev_ems import plotting
    from hev_ems.powertrain.config import load_vehicle
    from hev_ems.powertrain.cycles import load_cycle

    drawn: dict[str, Any] = {}
    monkeypatch.setattr(plotting, 'plot_closed_loop', lambda path, **kw: drawn.update(kw))
    vehicle = load_vehicle()
    cycle = load_cycle('ece15')
    setup = SimpleNamespace(vehicle=vehicle, params=online.SupervisorParams(), cycle=cycle)
    maps = SimpleNamespace(steps=5, time_step_s=1.0, speed_m_s=np.zeros(5))
    collector = online._Collector()
    collector.engine_on, collector.motor_power_w = [True, True, True], [1.0, 2.0, 3.0]
    collector.battery_frac = [0.5] * 5
    collector.diagnostics = [{'solve_time_s': '0.004', 'input_stamp': '0.000000000'},
                             {'solve_time_s': '0.005', 'input_stamp': '3.000000000'}]
    total = SimpleNamespace(final_energy_j=0.5 * vehicle.battery.energy_capacity_j,
                            engine_on=(False, True, True, True, False),
                            motor_power_w=(0.0, 1.0, 1.0, 2.0, 0.0))
    milp = SimpleNamespace(has_solution=False, values={})
    report = {'closed_loop_fuel_g': 1.0, 'gap_to_milp_pct': 0.0, 'initial_battery_frac': 0.5,
              'final_battery_frac': 0.5, 'gap_to_tblp_at_final_battery_pct': float('nan')}
    online._plot(Path('x.png'), setup, collector, maps, milp, report, total)  # type: ignore[arg-type]
    assert drawn['engine_on'].tolist() == [False, True, True, True, False]
    assert drawn['motor_power_w'].tolist() == [0.0, 1.0, 1.0, 2.0, 0.0]
    # each solve time at its step, nothing where no answer came
    assert np.isnan(drawn['solve_time_s'][[1, 2, 4]]).all()
    assert drawn['solve_time_s'][[0, 3]].tolist() == [0.004, 0.005]
    # no offline plan ending where the drive did: the title names the MILP's gap only
    assert drawn['title'] == 'ECE-15 closed loop: 1.0 g, +0.00 % vs the MILP from 0.50 to 0.50'
    assert online._title('NEDC', report | {'gap_to_tblp_at_final_battery_pct': 0.18,
                                           'final_battery_frac': 0.7751}).endswith(
        ', +0.18 % vs offline TB-LP ending at 0.775')
