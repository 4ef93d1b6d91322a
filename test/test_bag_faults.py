"""Bag metadata that does not parse, or lacks a parameter: errors and warnings that name it."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from hev_ems.bag import BagWriter
from hev_ems.bag.recorder import METADATA_NAME, Recorder
from hev_ems.cli import main
from hev_ems.errors import ConfigError
from hev_ems.online.closed_loop import DriveSetup, VirtualClock, defaulted_params, drive
from hev_ems.online.simulation import PreviewParams
from hev_ems.online.supervisor import SupervisorParams
from hev_ems.powertrain.config import load_vehicle
from hev_ems.powertrain.cycles import ece15

Edit = Callable[[dict[str, str]], None]


@pytest.fixture(scope='module')
def setup() -> DriveSetup:
    return DriveSetup(vehicle=load_vehicle(), cycle=ece15().window(0, 40),
                      params=SupervisorParams(horizon_steps=40), preview=PreviewParams(steps=40))


def metadata(setup: DriveSetup, edit: Edit | None = None) -> dict[str, str]:
    meta = setup.metadata(transport='none', timing='virtual')
    if edit is not None:
        edit(meta)
    return meta


def json_edit(field: str, change: Callable[[dict], None]) -> Edit:  # type: ignore[type-arg]
    def edit(meta: dict[str, str]) -> None:
        data = json.loads(meta[field])
        change(data)
        meta[field] = json.dumps(data)
    return edit


def set_item(key: str, index: int, value: object) -> Callable[[dict], None]:  # type: ignore[type-arg]
    def change(data: dict) -> None:  # type: ignore[type-arg]
        data[key][index] = value
    return change


def without_cubic(data: dict) -> None:  # type: ignore[type-arg]
    del data['price_gain_cubic']


BAD = [
    ('seed-float', lambda m: m.update(seed='1.5'),
     "metadata field 'seed' = '1.5' is not an integer"),
    ('speed-text', json_edit('cycle_data', set_item('speed_m_s', 5, 'fast')),
     "metadata field 'cycle_data': speed_m_s[5] = 'fast' is not a number"),
    ('preview-text', lambda m: m.update(preview_steps='many'),
     "metadata field 'preview_steps' = 'many' is not an integer"),
    ('noise-range', lambda m: m.update(preview_noise='2.0'),
     "metadata field 'preview_noise': preview.noise = 2.0 is outside [0, 1]"),
    ('missing-seed', lambda m: m.pop('seed'), "metadata field 'seed' is missing"),
    ('params-null', lambda m: m.update(supervisor_params='null'),
     "metadata field 'supervisor_params' = 'null' is not a JSON object"),
    ('unknown-param', json_edit('supervisor_params', lambda d: d.update(horizon_step=60)),
     "metadata field 'supervisor_params' names unknown parameters ['horizon_step']"),
    ('gear-float', json_edit('cycle_data', set_item('gear', 2, 1.5)),
     "metadata field 'cycle_data': gear[2] = 1.5 is not an integer"),
]


@pytest.mark.parametrize(('edit', 'message'), [(e, m) for _, e, m in BAD],
                         ids=[name for name, _, _ in BAD])
def test_metadata_errors_name_the_field_and_value(setup: DriveSetup, edit: Edit,
                                                  message: str) -> None:
    with pytest.raises(ConfigError) as err:
        DriveSetup.from_metadata(metadata(setup, edit))
    assert str(err.value).startswith(message)


def test_valid_metadata_rebuilds_the_setup(setup: DriveSetup) -> None:
    rebuilt = DriveSetup.from_metadata(metadata(setup))
    assert (rebuilt.params, rebuilt.preview, rebuilt.vehicle) == (
        setup.params, setup.preview, setup.vehicle)
    for name in ('speed_m_s', 'gear', 'grade_rad'):
        assert np.array_equal(getattr(rebuilt.cycle, name), getattr(setup.cycle, name))
    assert defaulted_params(metadata(setup)) == {}


def metadata_bag(path: Path, meta: dict[str, str]) -> Path:
    with BagWriter(path, metadata={METADATA_NAME: meta}) as bag:
        bag.write('/motor_power', 0, {'data': 1.0})
    return path


@pytest.mark.parametrize('command', [['replay'], ['bag', 'info'], ['tune']],
                         ids=['replay', 'info', 'tune'])
@pytest.mark.parametrize('case', [0, 1], ids=['seed-float', 'speed-text'])
def test_commands_give_one_line_naming_bag_and_field(
        command: list[str], case: int, setup: DriveSetup, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    _, edit, message = BAD[case]
    path = metadata_bag(tmp_path / 'bad.mcap', metadata(setup, edit))
    extra = ['--out', str(tmp_path / 'out')] if command == ['tune'] else []
    assert main([*command, str(path), *extra]) == 2
    captured = capsys.readouterr()
    assert captured.err == f'hev-ems: error: {path}: {message}\n'
    assert not (tmp_path / 'out').exists()


def record(path: Path, setup: DriveSetup, edit: Edit | None = None) -> Path:
    with Recorder(path, metadata(setup, edit)) as recorder:
        drive(setup, tap=recorder.tap, clock=VirtualClock())
    return path


def test_a_bag_lacking_a_parameter_replays_with_a_warning(
        setup: DriveSetup, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    full = record(tmp_path / 'full.mcap', setup)
    assert main(['replay', str(full)]) == 0
    assert capsys.readouterr().err == ''
    # An older bag, recorded before price_gain_cubic existed: it replays with today's default
    # (the bag was driven with it here, so the replay matches), and says so.
    old = record(tmp_path / 'old.mcap', setup, json_edit('supervisor_params', without_cubic))
    default = asdict(SupervisorParams())['price_gain_cubic']
    assert defaulted_params(metadata(setup, json_edit('supervisor_params', without_cubic))) == {
        'price_gain_cubic': default}
    for command in (['replay'], ['bag', 'info']):
        assert main([*command, str(old)]) == 0
        captured = capsys.readouterr()
        assert captured.err == (f"hev-ems: warning: {old}: the bag's supervisor_params lack "
                                "price_gain_cubic (recorded before they existed?); using "
                                f"today's defaults price_gain_cubic = {default!r}\n")
        assert command != ['replay'] or captured.out.splitlines()[-2] == 'MATCH'
