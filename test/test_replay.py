"""The committed bags: replay, regeneration, an independent reader, bag info, and play over DDS."""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hev_ems import messages as msgs
from hev_ems.algorithms.tblp import tblp
from hev_ems.bag import BagReader, BagWriter, read_bag
from hev_ems.bag.recorder import METADATA_NAME
from hev_ems.cli import main
from hev_ems.cli.bags import BAG_SPECS, BagSpec, readme, recorded, replay_bag, write_bag
from hev_ems.online.closed_loop import DriveSetup, VirtualClock, defaulted_params, replay
from hev_ems.powertrain.cycles import nedc
from hev_ems.powertrain.model import step_maps

REPO = Path(__file__).resolve().parents[1]
BAGS = sorted((REPO / 'bags').glob('*.mcap'))
INPUTS = ('horizon/velocity', 'horizon/gear', 'horizon/power_request', 'battery_state')
ECE = BagSpec(name='ece15.mcap', description='short test drive', cycle='ece15')


def setup_of(path: Path, overrides: dict[str, Any] | None = None) -> DriveSetup:
    return DriveSetup.from_metadata(BagReader(path).metadata()[METADATA_NAME], overrides)


def first_steps(path: Path, steps: int) -> Iterator[tuple[str, Any, int]]:
    """The recorded messages of the first ``steps`` control steps."""
    return itertools.takewhile(lambda item: item[2] < steps * 1_000_000_000,
                               recorded(BagReader(path)))


# --- the committed bags replay exactly ------------------------------------------------------
def test_bags_are_committed_and_listed_in_the_readme() -> None:
    assert BAGS, 'no bags in bags/: run make bags'
    assert {p.name for p in BAGS} >= {s.name for s in BAG_SPECS}
    text = (REPO / 'bags' / 'README.md').read_text(encoding='utf-8')
    for path in BAGS:
        assert f'`{path.name}`' in text


def test_the_readme_lists_every_supervisor_parameter() -> None:
    from dataclasses import fields

    from hev_ems.online.supervisor import SupervisorParams

    text = (REPO / 'README.md').read_text(encoding='utf-8')
    listed = text[text.index('and apply before the next solve:'):]
    listed = listed[:listed.index('A `--params-file`')]
    missing = [f.name for f in fields(SupervisorParams) if f'`{f.name}`' not in listed]
    assert not missing, f'README: the supervisor parameter list lacks {missing}'


@pytest.mark.parametrize('path', BAGS, ids=lambda p: p.name)
def test_committed_bags_name_every_supervisor_parameter(path: Path) -> None:
    # Else every replay of them warns that today's default stands in: run make bags.
    assert defaulted_params(BagReader(path).metadata()[METADATA_NAME]) == {}


@pytest.mark.parametrize('path', BAGS, ids=lambda p: p.name)
def test_every_committed_bag_replays_exactly(path: Path) -> None:
    m = replay_bag(path)
    assert m.ok, f'{path.name}: the supervisor no longer reproduces the recording\n{m.table()}'
    assert m.steps_recorded == setup_of(path).cycle.steps
    assert m.max_motor_power_difference_w == 0.0


# In the default price mode the horizon and the tolerance do not change a step while no bound
# binds (each step depends on itself and lambda); the price's parameters and the mode do.
@pytest.mark.parametrize(('change', 'value'), [('price_default', 2.0), ('price_gain_p', 30.0),
                                               ('target_mode', 'fixed')])
def test_replay_detects_another_parameter(change: str, value: float | str) -> None:
    path = REPO / 'bags' / 'nedc-charge-sustaining.mcap'
    same = replay(setup_of(path), first_steps(path, 100))
    assert same.ok and same.steps_recorded == 100
    other = replay(setup_of(path, {change: value}), first_steps(path, 100))
    assert not other.ok
    assert other.engine_on_differences + other.motor_power_differences > 0
    assert other.first_difference_step is not None
    assert 'MISMATCH' in other.table()


def test_copies_of_the_first_step_are_not_compared(ece_bag: Path) -> None:
    """A bag over DDS holds the handshake's copies of step 0 and the answers they got."""
    items = list(recorded(BagReader(ece_bag)))
    step0 = [item for item in items if item[2] == 0]
    answer0 = [item for item in items if 0 < item[2] < 1_000_000_000]
    assert {t for t, _, _ in step0} >= {f'/{t}' for t in INPUTS}
    assert {t for t, _, _ in answer0} >= {'/engine_on', '/motor_power', '/diagnostics'}
    rest = items[len(step0) + len(answer0):]
    setup = setup_of(ece_bag)
    unanswered = replay(setup, step0 * 3 + answer0 + rest)  # copies the supervisor missed
    answered = replay(setup, step0 * 2 + answer0 * 2 + rest)  # a copy answered again
    for m in (unanswered, answered):
        assert m.ok and m.steps_recorded == m.steps_replayed == 195
    # An extra answer that is not a copy (another step number) is still a difference.
    diag = next(item for item in answer0 if item[0] == '/diagnostics')
    values = msgs.diagnostic_values(diag[1])
    other = msgs.diagnostics(0.0, 'ok', 'step', {**values, 'step': '999'})
    extra = [(t, other if t == '/diagnostics' else m, n) for t, m, n in answer0]
    m = replay(setup, step0 + answer0 + extra + rest)
    assert not m.ok and m.steps_recorded == 196


def test_steps_the_bag_has_no_answer_for_are_paired_by_stamp(ece_bag: Path) -> None:
    """Over DDS a supervisor may not answer a step in time: its bag has fewer answers than
    steps, and pairing by position compared step 5 with the answer to step 7 (found
    2026-12-24: 178 answers of 195 steps gave 69 motor_power differences)."""
    items = list(recorded(BagReader(ece_bag)))
    skipped = {5, 6, 20}
    kept = [item for item in items
            if item[2] % 1_000_000_000 == 0 or item[2] // 1_000_000_000 not in skipped]
    assert len(kept) < len(items)
    m = replay(setup_of(ece_bag), kept)
    assert m.ok, m.table()
    assert (m.steps_recorded, m.steps_unanswered_recorded, m.steps_replayed) == (192, 3, 195)
    assert m.engine_on_differences == m.motor_power_differences == 0
    assert '3 steps of the bag have no recorded answer' in m.table()
    # a real difference on an answered step is still found, at its own step
    at = next(k for k, item in enumerate(kept) if item[0] == '/motor_power'
              and item[2] // 1_000_000_000 == 30)
    t, msg, n = kept[at]
    value = float(msgs.field(msg, 'data'))
    bad = kept[:at] + [(t, msgs.float64(value + 500.0), n)] + kept[at + 1:]
    m = replay(setup_of(ece_bag), bad)
    assert not m.ok and m.first_difference_step == 30 and m.motor_power_differences == 1


def test_replay_cli_exit_codes(ece_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['replay', str(ece_bag)]) == 0
    assert 'MATCH' in capsys.readouterr().out
    assert main(['replay', str(ece_bag), '--set', 'target_mode=fixed', '--json']) == 1
    data = json.loads(capsys.readouterr().out)
    assert data['ok'] is False and data['overrides'] == {'target_mode': 'fixed'}
    assert data['steps_recorded'] == data['steps_replayed'] == 195
    assert main(['replay', str(ece_bag), '--set', 'horizon_steps=0']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'horizon_steps = 0 is outside' in err


def test_replay_states_each_sides_fuel_and_reproduces_the_drives_own(
        ece_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hev_ems.online.closed_loop import drive

    setup = setup_of(ece_bag)
    own = drive(setup, clock=VirtualClock())  # the drive the bag was recorded from
    m = replay_bag(ece_bag)
    assert m.fuel_recorded_j == pytest.approx(own.fuel_j, rel=1e-12)
    assert m.final_energy_recorded_frac == pytest.approx(own.final_energy_frac, rel=1e-12)
    assert (m.fuel_replayed_j, m.final_energy_replayed_frac) == (
        m.fuel_recorded_j, m.final_energy_recorded_frac)
    assert main(['replay', str(ece_bag), '--set', 'target_mode=fixed']) == 1
    out = capsys.readouterr().out
    assert 'fuel on the plant [MJ] (*)' in out and 'motor_power differences (> 1 mW)' in out
    other = replay(setup_of(ece_bag, {'target_mode': 'fixed'}), recorded(BagReader(ece_bag)))
    assert other.fuel_replayed_j != other.fuel_recorded_j


def outputs_of(path: Path) -> list[tuple[str, Any]]:
    """Every message a rebuilt runtime publishes for a bag's inputs."""
    runtime = setup_of(path).runtime(VirtualClock())
    out: list[tuple[str, Any]] = []
    for m in read_bag(path):
        topic = m.topic.lstrip('/')
        if topic in INPUTS:
            runtime.offer(topic, m.message, m.log_time_ns * 1e-9)
            job, _ = runtime.ready(m.log_time_ns * 1e-9)
            if job is not None:
                out += runtime.step(job, m.log_time_ns * 1e-9)
    return out


def test_replaying_twice_gives_identical_outputs(ece_bag: Path) -> None:
    first, second = outputs_of(ece_bag), outputs_of(ece_bag)
    assert len(first) == 4 * 195
    assert first == second


# --- regeneration ----------------------------------------------------------------------------
def test_regeneration_is_byte_identical(tmp_path: Path, ece_bag: Path) -> None:
    a, b = tmp_path / 'a' / ECE.name, tmp_path / 'b' / ECE.name
    sa, sb = write_bag(a, ECE, quiet=True), write_bag(b, ECE, quiet=True)
    assert a.read_bytes() == b.read_bytes() == ece_bag.read_bytes()
    assert readme([sa]) == readme([sb])
    assert sa.steps == 195 and sa.messages == 9 * 195 and sa.size_bytes == a.stat().st_size


# --- the near-bound bags exercise MPBVP splits -----------------------------------------------
@pytest.mark.parametrize(('name', 'lower'), [('nedc-near-lower-bound.mcap', True),
                                             ('nedc-near-upper-bound.mcap', False)])
def test_near_bound_bags_make_tblp_split(name: str, lower: bool) -> None:
    path = REPO / 'bags' / name
    setup = setup_of(path)
    cap = setup.vehicle.battery.energy_capacity_j
    p = setup.params
    by_step: dict[int, list[Any]] = {}
    for m in read_bag(path):
        by_step.setdefault(m.log_time_ns // 1_000_000_000, []).append(m)

    def touches(plan: list[float]) -> bool:
        if lower:
            return min(plan) <= p.min_energy_frac * cap + 1e-6 * cap
        return max(plan) >= p.max_energy_frac * cap - 1e-6 * cap

    touching = [k for k, ms in by_step.items() for m in ms
                if m.topic == '/plan/battery_energy' and touches(list(m.message.data))]
    assert len(touching) >= 20
    parts: list[int] = []

    def counting(*args: Any, **kwargs: Any) -> Any:
        result = tblp(*args, **kwargs)
        parts.append(len(result.segments))
        return result

    for k in touching[:3]:  # re-run TB-LP on the recorded horizon of that step
        runtime = setup.runtime(VirtualClock())
        runtime.supervisor.solver = counting
        job = None
        for m in by_step[k]:
            if m.topic.lstrip('/') in INPUTS:
                runtime.offer(m.topic.lstrip('/'), m.message, float(k))
                job = job or runtime.ready(float(k))[0]
        assert job is not None
        runtime.step(job, float(k))
    assert len(parts) == 3 and min(parts) >= 2, parts


# --- an independent reader -------------------------------------------------------------------
@pytest.mark.parametrize('path', BAGS, ids=lambda p: p.name)
def test_committed_bags_read_with_rosbags(path: Path) -> None:
    from rosbags.highlevel import AnyReader

    ours = BagReader(path)
    setup = setup_of(path)
    steps = setup.cycle.steps
    maps = step_maps(setup.vehicle, setup.cycle)
    if setup.cycle.name == 'NEDC':
        assert np.array_equal(setup.cycle.speed_m_s, nedc().speed_m_s)
    with AnyReader([path]) as reader:
        seen = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert seen == {t.name: (t.type_name, t.message_count) for t in ours.topics().values()}
        assert seen == {msgs.bag_topic(t): (type_name, steps)
                        for t, type_name in msgs.TOPIC_TYPES.items()}
        assert reader.message_count == 9 * steps
        first = {}
        for c in reader.connections:
            _, t_ns, raw = next(iter(reader.messages(connections=[c])))
            first[c.topic] = (t_ns, reader.deserialize(raw, c.msgtype))
    horizon = setup.preview.steps
    velocity = np.asarray(first['/horizon/velocity'][1].data)
    assert velocity.size == horizon and first['/horizon/velocity'][0] == 0
    if setup.preview.noise == 0.0:
        assert np.array_equal(velocity, maps.speed_m_s[:horizon])
    else:
        assert velocity[0] == maps.speed_m_s[0]
        assert not np.array_equal(velocity, maps.speed_m_s[:horizon])
    assert np.array_equal(np.asarray(first['/horizon/gear'][1].data), maps.gear[:horizon])
    battery = first['/battery_state'][1]
    assert battery.percentage == pytest.approx(setup.initial_energy_frac, rel=1e-7)
    assert (battery.header.stamp.sec, first['/clock'][1].clock.sec) == (0, 0)
    plan = np.asarray(first['/plan/battery_energy'][1].data)
    assert plan.size == min(setup.params.horizon_steps, horizon) + 1
    status = first['/diagnostics'][1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert values['step'] == '1' and values['horizon_steps'] == str(plan.size - 1)


# --- bag info --------------------------------------------------------------------------------
def test_bag_info_prints_topics_and_parameters(ece_bag: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['bag', 'info', str(ece_bag)]) == 0
    out = capsys.readouterr().out
    assert 'Topic: /battery_state' in out and 'Count: 195' in out
    assert 'ECE-15 (195 steps of 1 s, 195 s)' in out
    assert "threshold_rule            = 'price'" in out and 'timing            virtual' in out
    assert 'cycle_data' not in out
    assert main(['bag', 'info', str(ece_bag), '--json']) == 0
    data = json.loads(capsys.readouterr().out)
    assert data['message_count'] == 9 * 195
    assert data['parameters']['supervisor_params']['horizon_steps'] == 120
    assert data['parameters']['preview'] == {'steps': 300, 'noise': 0.0, 'seed': 0}
    assert METADATA_NAME not in data['metadata']


def test_bag_info_summarises_the_recorded_drive(ece_bag: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """The answers' setpoints on the plant: the same fuel and final battery as replay's
    recorded column, the steps, starts and solve times (not measured on a virtual clock)."""
    from hev_ems.cli.bags import replay_bag

    m = replay_bag(ece_bag)
    assert main(['bag', 'info', str(ece_bag), '--json']) == 0
    drive = json.loads(capsys.readouterr().out)['drive']
    assert drive['steps_answered'] == drive['cycle_steps'] == 195
    assert drive['fuel_j'] == pytest.approx(m.fuel_recorded_j, rel=1e-12)
    assert drive['final_energy_frac'] == pytest.approx(m.final_energy_recorded_frac, rel=1e-12)
    assert drive['min_energy_frac'] <= drive['final_energy_frac'] <= drive['max_energy_frac']
    assert drive['fallbacks'] == 0 and drive['solve_time_p50_s'] is None  # virtual clock
    assert 0 <= drive['engine_starts'] <= drive['engine_on_steps'] <= 195
    assert main(['bag', 'info', str(ece_bag)]) == 0
    out = capsys.readouterr().out
    assert 'drive (recorded answers):' in out and '195 answered of 195 in the cycle' in out
    assert f'({m.fuel_recorded_j / 1e6:.4f} MJ), the setpoints on the plant' in out
    assert 'not measured (virtual clock)' in out


def test_a_recorded_drive_holds_the_setpoints_of_a_step_not_answered(ece_bag: Path) -> None:
    """Over DDS a step may go unanswered (the bus held the setpoints) and the first step may be
    answered twice: the summary places each answer at its step, once."""
    from hev_ems.online.closed_loop import recorded_drive

    meta = BagReader(ece_bag).metadata()[METADATA_NAME]
    setup = DriveSetup.from_metadata(meta)

    def answer(step: int, stamp: str, on: bool, motor_w: float) -> dict[str, str]:
        return {'step': str(step), 'input_stamp': stamp, 'engine_on': str(on).lower(),
                'motor_power_w': repr(motor_w), 'solve_time_s': '0.001', 'lp_solves': '1',
                'fallback': 'none', 'deadline_missed': 'false'}

    drive = recorded_drive(setup, [answer(1, 'a', False, 0.0), answer(1, 'a', False, 0.0),
                                   answer(2, 'b', True, 2000.0), {'heartbeat': '1'},
                                   answer(4, 'd', False, -500.0)], measured=True)
    assert drive.steps_answered == 3  # steps 1, 2 and 4; step 3 held step 2's setpoints
    assert drive.engine_on_steps == 2 and drive.engine_starts == 1
    held = recorded_drive(setup, [answer(1, 'a', False, 0.0), answer(2, 'b', True, 2000.0),
                                  answer(3, 'c', True, 2000.0), answer(4, 'd', False, -500.0)],
                          measured=True)
    assert held.fuel_j == drive.fuel_j and held.final_energy_frac == drive.final_energy_frac
    assert held.solve_time_p50_s == pytest.approx(0.001)


def damaged(kind: str, source: Path, target: Path) -> Path:
    data = bytearray(source.read_bytes())
    if kind == 'truncated':
        data = data[: len(data) // 2]
    elif kind == 'corrupted':
        data[len(data) // 3: len(data) // 3 + 16] = b'\xff' * 16
    elif kind == 'foreign':
        data = bytearray(b'%PDF-1.4 not a bag at all\n' * 10)
    elif kind == 'empty':
        data = bytearray()
    target.write_bytes(bytes(data))
    return target


@pytest.mark.parametrize('kind', ['truncated', 'corrupted', 'foreign', 'empty'])
@pytest.mark.parametrize('command', [['bag', 'info'], ['replay']], ids=['info', 'replay'])
def test_bad_files_give_one_line_and_exit_2(kind: str, command: list[str], ece_bag: Path,
                                            tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = damaged(kind, ece_bag, tmp_path / f'{kind}.mcap')
    assert main([*command, str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith(f"hev-ems: error: bag '{path}': ")
    assert captured.err.count('\n') == 1 and 'Traceback' not in captured.err


def test_a_bag_without_hev_ems_metadata(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / 'plain.mcap'
    with BagWriter(path) as bag:
        bag.write('/motor_power', 0, {'data': 1.0})
    assert main(['bag', 'info', str(path)]) == 0
    assert "hev_ems parameters: none (no 'hev_ems' metadata record)" in capsys.readouterr().out
    assert main(['replay', str(path)]) == 2
    assert "has no 'hev_ems' metadata record" in capsys.readouterr().err


# --- play over DDS ---------------------------------------------------------------------------
@pytest.mark.ros
def test_play_feeds_a_live_supervisor_every_step(ece_bag: Path) -> None:
    import rclpy
    from rclpy.parameter import Parameter

    from hev_ems.ros.entry import spin_in_background
    from hev_ems.ros.play import BagPlayer, bag_inputs
    from hev_ems.ros.supervisor_node import SupervisorNode

    items = bag_inputs(ece_bag)
    assert [i.topic for i in items[:5]] == list(msgs.INPUT_TOPICS)
    stamps = {f'{msgs.seconds_of(i.message["header"]["stamp"]):.9f}' for i in items
              if i.topic == 'battery_state'}
    assert len(stamps) == 195
    rclpy.init()
    try:
        # At 10x real time a step lasts 100 ms: the step window must be shorter than that, and
        # 2 s of sim time (the default input age limit) are 200 ms of wall time, which a loaded
        # machine can exceed; staleness has tests of its own. (At 40x, 25 ms a step, a
        # clean-clone CI run once lost two steps to a pause of the loaded machine.)
        sup = SupervisorNode(parameter_overrides=[
            Parameter('use_sim_time', value=True),
            Parameter('input_sync_window_s', value=0.01),
            Parameter('max_input_age_s', value=60.0),
        ])
        player = BagPlayer()
        executor, _ = spin_in_background(sup, player)
        try:
            assert player.wait_for_subscribers(20.0), 'the supervisor did not subscribe'
            assert player.play(items, rate=10.0) == 195
            deadline = time.monotonic() + 20.0
            while player.answers() < 195 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert player.answered == stamps
            assert sup.runtime.steps == 195
            assert sup.now_s() == pytest.approx(194.0)
        finally:
            executor.shutdown()
            sup.destroy_node()
            player.destroy_node()
    finally:
        rclpy.try_shutdown()


@pytest.mark.ros
def test_play_without_a_supervisor_times_out_with_a_clear_error(
        ece_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['play', str(ece_bag), '--wait-timeout', '0.2']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'no supervisor subscribed to horizon/velocity' in err
