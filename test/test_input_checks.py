"""Vehicle files and cycle CSVs that used to pass with a wrong number or end in a traceback.

Found by an adversarial review (2026-12-15). Each case ends in one line ``hev-ems: error: ...``
naming the field, the line or the option and the value, with exit status 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from test_bad_input import one_error_line, run

from hev_ems.cli import common
from hev_ems.errors import ConfigError
from hev_ems.powertrain.config import default_config_path, load_vehicle, read_yaml

DEFAULT_YAML = default_config_path().read_text()
RATIOS = 'ratios: [3.60, 2.05, 1.37, 1.03, 0.83]'


def vehicle_file(tmp_path: Path, old: str, new: str) -> str:
    assert old in DEFAULT_YAML
    path = tmp_path / 'vehicle.yaml'
    path.write_text(DEFAULT_YAML.replace(old, new, 1))
    return str(path)


def csv_file(tmp_path: Path, text: str, name: str = 'c.csv') -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize('ratios', ['[0.83, 1.03, 1.37, 2.05, 3.6]', '[3.6, 2.05, 2.05, 1.03]'])
def test_gear_ratios_must_fall_from_gear_1(capsys, tmp_path: Path, ratios: str) -> None:  # noqa: ANN001
    # Reversed ratios solved synthetic-1 at +16 % fuel, exit 0: the gear rule counts up.
    path = vehicle_file(tmp_path, RATIOS, f'ratios: {ratios}')
    code, _, err = run(capsys, 'solve', '--no-files', '--cycle', 'ece15', '--vehicle', path)
    one_error_line(code, err, 'gearbox.ratios[')
    assert 'must be below' in err


def test_a_key_given_twice_is_an_error(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    # Plain YAML keeps the last value: the file drove at 2000 kg without a word.
    path = vehicle_file(tmp_path, '  mass_kg: 1600.0', '  mass_kg: 1600.0\n  mass_kg: 2000.0')
    code, _, err = run(capsys, 'solve', '--no-files', '--cycle', 'ece15', '--vehicle', path)
    one_error_line(code, err, "key 'mass_kg' is given twice")
    assert path in err.splitlines()[-1].split('is not valid YAML')[1]  # the mark names the file


def test_yaml_merge_keys_may_still_be_overridden(tmp_path: Path) -> None:
    path = tmp_path / 'm.yaml'
    path.write_text('base: &b {x: 1, y: 2}\nother:\n  <<: *b\n  x: 3\n')
    assert read_yaml(path) == {'base': {'x': 1, 'y': 2}, 'other': {'x': 3, 'y': 2}}


@pytest.mark.parametrize(('old', 'new', 'message'), [
    ('  mass_kg: 1600.0', '  mass_kg: 1' + '0' * 400, 'chassis.mass_kg is an integer of over'),
    ('  mass_kg: 1600.0', '  mass_kg: 1600.0\n  7: 1', 'chassis has key 7 (int)'),
    ('chassis:', '1: 2\nchassis:', 'vehicle has key 1 (int)'),
])
def test_vehicle_values_that_raised_a_traceback(capsys, tmp_path: Path, old: str, new: str,  # noqa: ANN001
                                                message: str) -> None:
    path = vehicle_file(tmp_path, old, new)
    code, _, err = run(capsys, 'solve', '--no-files', '--cycle', 'ece15', '--vehicle', path)
    one_error_line(code, err, message)


def test_a_battery_of_a_microjoule_is_rejected(tmp_path: Path) -> None:
    # It used to be accepted, and every cycle then failed as an unreachable target.
    text = DEFAULT_YAML.splitlines()
    line = next(i for i, t in enumerate(text) if t.strip().startswith('energy_capacity_j:'))
    text[line] = '  energy_capacity_j: 1.0e-6'
    path = tmp_path / 'v.yaml'
    path.write_text('\n'.join(text) + '\n')
    with pytest.raises(ConfigError, match=r'battery.energy_capacity_j = 1e-06 is outside'):
        load_vehicle(path)


@pytest.mark.parametrize(('text', 'message'), [
    # time in milliseconds: the step is 1000 s
    ('time_s,speed_m_s\n0,0\n1000,1\n2000,1\n', "column 'time_s' steps by 1000 s (milliseconds?"),
    ('time_s,speed_m_s,grade_pct\n0,0,60\n1,1,0\n2,1,0\n',
     "line 2: column 'grade_pct' holds 60, a grade of 31.0 degrees"),
    ('time_s,speed_m_s,gear\n0,0,1e30\n1,1,1\n2,1,1\n', "line 2: column 'gear' holds 1e+30"),
    ('time_s,speed_m_s\n0,0\n1,1_0\n2,1\n', "line 3: column 'speed_m_s' holds '1_0'"),
])
def test_csv_values_named_by_line_and_column(capsys, tmp_path: Path, text: str,  # noqa: ANN001
                                             message: str) -> None:
    code, _, err = run(capsys, 'solve', '--no-files', '--cycle', csv_file(tmp_path, text))
    one_error_line(code, err, message)
    assert 'RuntimeWarning' not in err


def test_dt_that_does_not_divide_a_csv_is_an_error(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    # --dt 7 on a 60 s file silently dropped its last 4 s, as the built-in cycles never do.
    rows = ''.join(f'{t},{min(t, 60 - t) / 3:g}\n' for t in range(61))
    path = csv_file(tmp_path, 'time_s,speed_m_s\n' + rows)
    code, _, err = run(capsys, 'solve', '--no-files', '--cycle', path, '--dt', '7')
    one_error_line(code, err, 'lasts 60 s, not a whole number of time steps of 7 s')
    code, _, err = run(capsys, 'solve', '--no-files', '--cycle', path, '--dt', '2')
    assert code == 0, err


def test_out_of_memory_is_one_error_line(capsys, monkeypatch) -> None:  # noqa: ANN001
    def exhausted(*_args: object, **_kwargs: object) -> None:
        raise MemoryError

    monkeypatch.setattr(common, 'resolve_cycle', exhausted)  # load_inputs' cycle
    code, _, err = run(capsys, 'solve', '--no-files', '--cycle', 'nedc')
    one_error_line(code, err, 'out of memory')


def test_study_spec_that_is_a_folder_or_empty(capsys, tmp_path: Path) -> None:  # noqa: ANN001
    # Both used to say 'no such file' (the empty path is the folder '.').
    code, _, err = run(capsys, 'study', str(tmp_path), '--out', str(tmp_path / 'o'))
    one_error_line(code, err, 'is a folder, expected a study spec YAML')
    code, _, err = run(capsys, 'study', '', '--out', str(tmp_path / 'o'))
    one_error_line(code, err, "'' is an empty path, expected a study spec YAML")
    assert not (tmp_path / 'o').exists()


def test_workers_with_an_inline_scheduler_is_an_error() -> None:
    from hev_ems.study.engine import EngineOptions

    with pytest.raises(ConfigError, match='--workers 3 applies to a local cluster; --scheduler '
                       'inline runs every case in this process'):
        EngineOptions(scheduler='inline', workers=3)


@pytest.mark.parametrize('gap', ['1', '2.5'])
def test_milp_gap_of_one_or_more_names_the_flag(capsys, gap: str) -> None:  # noqa: ANN001
    # HiGHS stops at once at such a gap; it used to fail inside HiGHS naming mip_rel_gap.
    code, _, err = run(capsys, 'solve', '--no-files', '--method', 'milp', '--milp-gap', gap)
    one_error_line(code, err, f'argument --milp-gap: {gap} is outside (0, 1)')


# --- the online layer --------------------------------------------------------------------------
BAG = Path(__file__).resolve().parent.parent / 'bags' / 'nedc-charge-sustaining.mcap'


def bag_setup_and_steps(steps: int = 20) -> tuple[Any, list[tuple[str, Any, int]]]:
    from hev_ems.bag import BagReader
    from hev_ems.bag.recorder import METADATA_NAME
    from hev_ems.cli.bags import recorded
    from hev_ems.online.closed_loop import DriveSetup

    reader = BagReader(BAG)
    setup = DriveSetup.from_metadata(reader.metadata()[METADATA_NAME])
    return setup, [m for m in recorded(reader) if m[2] < steps * 1_000_000_000]


def test_a_supervisor_step_other_than_the_cycles_is_an_error() -> None:
    # Replayed with time_step_s = 2, a 195 s cycle gave '390 s of driving' and a plausible fuel.
    from hev_ems.online.closed_loop import DriveSetup
    from hev_ems.online.supervisor import SupervisorParams
    from hev_ems.powertrain.cycles import load_cycle

    cycle = load_cycle('ece15')
    with pytest.raises(ConfigError, match=r"time_step_s = 2 s does not match the time step of "
                                          r"the cycle 'ECE-15', 1 s"):
        DriveSetup(vehicle=load_vehicle(), cycle=cycle,
                   params=SupervisorParams(time_step_s=2.0))
    from hev_ems.bag import BagReader
    from hev_ems.bag.recorder import METADATA_NAME

    with pytest.raises(ConfigError, match='does not match the time step of the cycle'):
        DriveSetup.from_metadata(BagReader(BAG).metadata()[METADATA_NAME], {'time_step_s': 0.5})


@pytest.mark.parametrize(('dropped', 'message'), [
    ('/motor_power', 'the bag holds 20 engine_on and 0 motor_power messages'),
    ('/horizon/velocity', 'the bag holds no horizon/velocity messages'),
])
def test_replay_of_a_bag_without_a_topic_is_an_error(dropped: str, message: str) -> None:
    # Without /motor_power the replay compared nothing and reported MATCH, even with another
    # strategy; without a horizon topic it said MISMATCH with 0 steps and no reason.
    from hev_ems.online.closed_loop import replay

    setup, messages = bag_setup_and_steps()
    kept = [m for m in messages if '/' + m[0].lstrip('/') != dropped]
    assert len(kept) < len(messages)
    with pytest.raises(ConfigError, match=message):
        replay(setup, kept)
    assert replay(setup, messages).ok  # the whole recording still matches


@pytest.mark.parametrize(('header', 'message'), [
    ('time_s,speed_m_s,speed_kmh', "columns 'speed_m_s' and 'speed_kmh' both give the speed"),
    ('time_s,speed_m_s,Speed_M_S', "column 'speed_m_s' is given twice (columns 2 and 3"),
    ('time_s,t_s,speed_m_s', "columns 'time_s' and 't_s' both give the time"),
    ('time_s,speed_m_s,grade,grade_pct', "columns 'grade' and 'grade_pct' both give the grade"),
])
def test_csv_columns_that_conflict(capsys, tmp_path: Path, header: str,  # noqa: ANN001
                                   message: str) -> None:
    # The first column used to win without a word.
    width = header.count(',') + 1
    rows = ''.join(','.join([str(t)] + ['1'] * (width - 1)) + '\n' for t in range(3))
    code, _, err = run(capsys, 'solve', '--no-files', '--cycle',
                       csv_file(tmp_path, f'{header}\n{rows}'))
    one_error_line(code, err, message)


@pytest.mark.parametrize(('changes', 'message'), [
    ({'horizon_steps': '10'}, "horizon_steps = '10' is not an integer"),
    ({'horizon_steps': True}, 'horizon_steps = True is not an integer'),
    ({'horizon_steps': 10.0}, 'horizon_steps = 10.0 is not an integer'),
    ({'threshold_tol': True}, 'threshold_tol = True is not a number'),
])
def test_supervisor_parameters_of_the_wrong_type(changes: dict[str, Any], message: str) -> None:
    # A bool was accepted as 1, and a string reported as out of range.
    from hev_ems.online.supervisor import SupervisorParams

    with pytest.raises(ConfigError, match=message):
        SupervisorParams(**changes)


@pytest.mark.parametrize(('option', 'message'), [
    (['replay', 'BAG', '--set', 'price_gain_p=1_0'],
     "--set 'price_gain_p=1_0': '1_0' is not a number"),
    (['tune', 'BAG', '--axis', 'price_gain_p=1,nan'],
     "--axis price_gain_p: 'nan' is not a finite number"),
])
def test_set_and_axis_type_their_values_alike(capsys, option: list[str], message: str) -> None:  # noqa: ANN001
    # --set and --axis had one parser each: --set read '1_0' as 10, --axis let NaN through to
    # the range check.
    code, _, err = run(capsys, *[str(BAG) if a == 'BAG' else a for a in option])
    one_error_line(code, err, message)
