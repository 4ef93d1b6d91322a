"""The bus node's start-up checks: parameters, the supervisor's step and clock, the handshake."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from hev_ems import messages as msgs
from hev_ems.errors import ConfigError, CycleError, HevEmsError
from hev_ems.ros.convert import message_class
from hev_ems.ros.entry import spin_in_background
from hev_ems.ros.supervisor_node import QOS, SupervisorNode
from hev_ems.ros.vehicle_sim import SimSummary, StartupError, VehicleSimNode, report

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures('ros')]

WAIT_S = 20.0


def bus_node(**params: Any) -> VehicleSimNode:
    return VehicleSimNode(parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def run_bus(*ros_args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    """``hev_ems_vehicle_sim`` in its own process (the test run's ROS domain)."""
    args = [a for pair in ros_args for a in ('-p', pair)]
    return subprocess.run([sys.executable, '-m', 'hev_ems.ros.vehicle_sim', '--ros-args', *args],
                          capture_output=True, text=True, timeout=timeout_s, check=False,
                          env=os.environ.copy())


@pytest.mark.parametrize(('name', 'value'), [
    ('initial_energy_frac', 1.2),
    ('initial_energy_frac', 2.0),
    ('initial_energy_frac', -0.1),
    ('step_timeout_s', -1.0),
    ('startup_timeout_s', 0.0),
    ('qos_depth', -5),
    ('qos_reliability', 'bogus'),
    ('drop_fraction', 1.5),
    ('real_time_factor', 0.0),
    ('hold_max_s', -1.0),
    ('preview_noise', 2.0),
    ('seed', -1),
    ('time_step_s', -1.0),
])
def test_bad_bus_parameter_is_refused_naming_it(name: str, value: Any) -> None:
    with pytest.raises((ParameterException, HevEmsError)) as err:
        bus_node(**{name: value})
    assert name in str(err.value) and str(value) in str(err.value)


def test_preview_steps_error_names_the_ros_parameter() -> None:
    with pytest.raises((ParameterException, HevEmsError)) as err:
        bus_node(preview_steps=0)
    assert 'preview_steps' in str(err.value) and 'preview.steps' not in str(err.value)


@pytest.mark.parametrize('pair', ['initial_energy_frac:=1.2', 'qos_depth:=-5'])
def test_bad_parameter_exits_2_with_one_line(pair: str) -> None:
    proc = run_bus(pair, 'startup_timeout_s:=0.5')
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith('hev_ems_vehicle_sim: error: ')
    name, value = pair.split(':=')
    # rclpy's refusal, said as ours: 'qos_depth = -5 is outside [1, 1000]'.
    assert lines[0].startswith(f'hev_ems_vehicle_sim: error: {name} = {value} is outside [')


def test_fastsim_cycle_is_resolved_as_in_the_cli() -> None:
    sim = bus_node(cycle='fastsim:udds')
    try:
        assert sim.bus.maps.steps == 1369  # UDDS, 1 s steps
    finally:
        sim.destroy_node()
    with pytest.raises(CycleError, match='nosuch'):
        bus_node(cycle='fastsim:nosuch')


def test_result_file_in_a_missing_folder_is_refused_at_start_up(tmp_path: Path) -> None:
    target = tmp_path / 'no-such-folder' / 'bus.json'
    with pytest.raises(ConfigError, match='result_file') as err:
        bus_node(result_file=str(target))
    assert str(target) in str(err.value)
    with pytest.raises(ConfigError, match='result_file'):
        bus_node(result_file=str(tmp_path))  # a folder


def test_summary_is_printed_before_the_result_file_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = SimSummary(steps=3, fuel_j=1.0, final_energy_j=2.0, final_energy_frac=0.5,
                         unmet_energy_j=0.0, missed_deadlines=0, wall_time_s=0.1)
    gone = tmp_path / 'gone' / 'bus.json'  # removed during the drive
    assert report(summary, str(gone)) == 2
    out, err = capsys.readouterr()
    assert json.loads(out)['fuel_j'] == 1.0
    assert len(err.strip().splitlines()) == 1 and 'result_file' in err
    good = tmp_path / 'bus.json'
    assert report(summary, str(good)) == 0
    assert json.loads(good.read_text(encoding='utf-8'))['steps'] == 3


@pytest.fixture
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[SupervisorNode, VehicleSimNode]]:
    """A supervisor (with the given overrides) and an ECE-15 bus, in process."""
    sup = SupervisorNode(parameter_overrides=request.param)
    sim = bus_node(cycle='ece15', step_timeout_s=0.05)  # unchecked, a drive would end soon
    executor, _ = spin_in_background(sup, sim)
    yield sup, sim
    executor.shutdown()
    sup.destroy_node()
    sim.destroy_node()


@pytest.mark.parametrize('pair', [[Parameter('use_sim_time', value=True),
                                   Parameter('time_step_s', value=2.0)]], indirect=True)
def test_supervisor_with_another_time_step_stops_the_drive(pair) -> None:  # noqa: ANN001
    sup, sim = pair
    assert sim.wait_for_supervisor(WAIT_S)
    with pytest.raises(ConfigError, match='time_step_s') as err:
        sim.run()
    assert '= 2 s' in str(err.value) and 'steps 1 s' in str(err.value)
    assert sim.bus.step == 0  # stopped at the first answer, nothing driven


@pytest.mark.parametrize('pair', [[Parameter('use_sim_time', value=False)]], indirect=True)
def test_supervisor_on_its_own_clock_stops_the_drive(pair) -> None:  # noqa: ANN001
    sup, sim = pair
    assert sim.wait_for_supervisor(WAIT_S)
    with pytest.raises(ConfigError, match='use_sim_time'):
        sim.run()
    assert sim.bus.step == 0


def test_unanswered_first_step_stops_once_not_at_every_step() -> None:
    # 39 s steps: 5 steps of ECE-15, so a bus handshaking at every step ends soon, with exit 1.
    sim = bus_node(cycle='ece15', time_step_s=39.0, startup_timeout_s=0.3)
    executor, _ = spin_in_background(sim)
    taps: list[str] = []
    sim.tap = lambda topic, _plain, _t_ns: taps.append(topic)
    try:
        with pytest.raises(StartupError, match='first step'):
            sim.run()
        assert sim.bus.step == 0
        # A bag holds the first step's copies too (the supervisor may answer each of them).
        copies = taps.count('horizon/velocity') or taps.count('/horizon/velocity')
        assert copies >= 2 and all(taps.count(t) == copies for t in set(taps))
    finally:
        executor.shutdown()
        sim.destroy_node()


class SilentSupervisor(Node):
    """Looks like a supervisor to discovery (takes inputs, offers outputs), never answers."""

    def __init__(self) -> None:
        super().__init__('silent_supervisor')
        self.subs = [self.create_subscription(message_class(msgs.TOPIC_TYPES[t]), t,
                                              lambda _m: None, QOS)
                     for t in msgs.INPUT_TOPICS if t != '/clock']
        self.pubs = [self.create_publisher(message_class(msgs.TOPIC_TYPES[t]), t, QOS)
                     for t in msgs.OUTPUT_TOPICS]


def test_bus_beside_a_silent_supervisor_exits_2_with_one_line() -> None:
    peer = SilentSupervisor()
    executor, _ = spin_in_background(peer)
    try:
        proc = run_bus('cycle:=ece15', 'time_step_s:=39.0', 'startup_timeout_s:=4.0')
    finally:
        executor.shutdown()
        peer.destroy_node()
    errors = [line for line in proc.stderr.splitlines() if 'error' in line]
    assert proc.returncode == 2, proc.stderr
    assert len(errors) == 1 and 'no supervisor answered the first step' in errors[0]
    assert proc.stdout == ''  # no drive, no totals


@pytest.mark.parametrize('module', ['hev_ems.ros.supervisor_node', 'hev_ems.ros.vehicle_sim'])
def test_node_takes_only_ros_arguments_and_has_a_usage(module: str) -> None:
    program = 'hev_ems_supervisor' if 'supervisor' in module else 'hev_ems_vehicle_sim'

    def start(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, '-m', module, *args], capture_output=True,
                              text=True, timeout=60, check=False, env=os.environ.copy())

    shown = start('--help')
    assert shown.returncode == 0 and shown.stdout.startswith(f'usage: {program} [--ros-args')
    wrong = start('--horizon', '30')  # a setting that is a parameter, not an option
    lines = wrong.stderr.strip().splitlines()
    assert wrong.returncode == 2 and len(lines) == 1, wrong.stderr
    assert lines[0].startswith(f'{program}: error: unrecognized arguments: --horizon 30 ')
    assert f'{program} --ros-args -p NAME:=VALUE' in lines[0]


@pytest.mark.parametrize('autostart', [True, False])
def test_a_bad_vehicle_file_is_refused_at_start_up(tmp_path: Path, autostart: bool) -> None:
    # Also when a lifecycle manager is to configure the node later (autostart false).
    text = (Path(__file__).resolve().parents[2] / 'config' / 'vehicle.yaml').read_text()
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text.replace('mass_kg: 1600', 'mass_kg: -1600', 1))
    assert bad.read_text() != text
    with pytest.raises(HevEmsError, match='chassis.mass_kg = -1600'):
        SupervisorNode(parameter_overrides=[Parameter('autostart', value=autostart),
                                            Parameter('vehicle_config', value=str(bad))])
