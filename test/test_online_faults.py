"""The fault rules of the online core, without DDS (issue 12): the step window, resets after a
restarted source or a clock jump, the heartbeat's content, the bus's hold-then-default rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hev_ems import messages as msgs
from hev_ems.online.inputs import InputAssembler, Kind
from hev_ems.online.simulation import BusSimulator
from hev_ems.online.strategies import make_runtime
from hev_ems.online.supervisor import SupervisorParams, rule_plan
from hev_ems.powertrain.cycles import nedc

H = 30


def pieces(maps, k: int, fraction: float = 0.5, stamp: float = 0.0) -> list[tuple[str, dict]]:  # noqa: ANN001
    sl = slice(k, k + H)
    return [
        ('horizon/velocity', msgs.float_array(maps.speed_m_s[sl], 'v')),
        ('horizon/gear', msgs.int_array(maps.gear[sl], 'g')),
        ('horizon/power_request', msgs.float_array(maps.power_request_w[sl], 'p')),
        ('battery_state', msgs.battery_state(fraction, stamp, 5.76e6)),
    ]


@pytest.fixture
def runtime(vehicle):  # noqa: ANN001, ANN201
    rt = make_runtime(vehicle, SupervisorParams(horizon_steps=H))
    rt.assembler.sync_window_s = 0.01
    return rt


def test_a_lost_input_costs_its_step_and_never_mixes_steps(runtime, nedc_maps) -> None:  # noqa: ANN001
    step0 = pieces(nedc_maps, 800, 0.5, 10.0)
    step1 = pieces(nedc_maps, 801, 0.6, 11.0)
    for topic, plain in step0[1:]:  # step 0's velocity is lost
        assert runtime.offer(topic, plain, 10.0, sent_s=100.0) is None
    assert runtime.ready(10.0)[0] is None
    # Step 1 is sent a second later: step 0's leftovers are dropped, step 1 alone is planned.
    for topic, plain in step1[:3]:
        runtime.offer(topic, plain, 11.0, sent_s=101.0)
        assert runtime.ready(11.0)[0] is None
    runtime.offer(*step1[3], 11.0, sent_s=101.0)
    job, _ = runtime.ready(11.0)
    assert job is not None and job.battery_stamp_s == 11.0
    assert job.horizon.battery_energy_j == pytest.approx(0.6 * 5.76e6, rel=1e-6)
    np.testing.assert_array_equal(job.horizon.gear, nedc_maps.gear[801:801 + H])
    assert runtime.assembler.incomplete_steps == 1
    assert runtime.assembler.rejected['gear: incomplete step'] == 1


def test_a_piece_of_an_older_step_is_refused(vehicle) -> None:  # noqa: ANN001
    a = InputAssembler(gear_count=5, capacity_j=1.0, sync_window_s=0.01)
    assert a.offer_horizon(Kind.VELOCITY, [1.0, 2.0], 0.0, sent_s=5.0) is None
    assert a.offer_horizon(Kind.GEAR, [1, 1], 0.0, sent_s=4.0) == 'gear: out of step'
    assert a.rejected['gear: out of step'] == 1
    # Without send times (or with the window off) the rule does nothing.
    b = InputAssembler(gear_count=5, capacity_j=1.0)
    assert b.offer_horizon(Kind.VELOCITY, [1.0], 0.0, sent_s=5.0) is None
    assert b.offer_horizon(Kind.GEAR, [1], 0.0, sent_s=1.0) is None


def test_an_older_battery_stamp_resets_the_state(runtime, nedc_maps) -> None:  # noqa: ANN001
    for k in range(3):
        for topic, plain in pieces(nedc_maps, 800 + k, stamp=20.0 + k):
            runtime.offer(topic, plain, 0.0)
        runtime.step(runtime.ready(0.0)[0], 0.0)
    assert runtime.supervisor._previous is not None
    runtime.offer('horizon/velocity', pieces(nedc_maps, 800)[0][1], 0.0)
    runtime.offer(*pieces(nedc_maps, 800, stamp=0.0)[3], 0.0)  # a new bus, from t = 0
    assert runtime.resets == 1 and 'went back from 22.000 s to 0.000 s' in runtime.last_reset
    assert runtime.supervisor._previous is None and runtime.supervisor._price_hint is None
    assert runtime.ready(0.0)[0] is None  # the old bus's velocity went with the reset


def test_a_clock_jump_resets_and_is_counted(runtime, nedc_maps) -> None:  # noqa: ANN001
    for topic, plain in pieces(nedc_maps, 800, stamp=50.0)[:3]:
        runtime.offer(topic, plain, 50.0)
    line = runtime.clock_jumped(50.0, 0.0)
    assert line == 'clock jumped back from 50.000 s to 0.000 s'
    assert runtime.clock_jumps == 1 and runtime.resets == 1
    for topic, plain in pieces(nedc_maps, 800, stamp=0.0):
        runtime.offer(topic, plain, 0.0)
    job, _ = runtime.ready(0.0)
    assert job is not None
    values = msgs.diagnostic_values(runtime.step(job, 0.0)[-1][1])
    assert values['clock_jumps_total'] == '1' and values['resets_total'] == '1'


def test_fault_counters_stay_out_of_a_fault_free_step(runtime, nedc_maps) -> None:  # noqa: ANN001
    for topic, plain in pieces(nedc_maps, 800):
        runtime.offer(topic, plain, 0.0)
    values = msgs.diagnostic_values(runtime.step(runtime.ready(0.0)[0], 0.0)[-1][1])
    assert 'resets_total' not in values and 'clock_jumps_total' not in values


def test_the_same_inputs_again_get_the_same_answer(runtime, nedc_maps) -> None:  # noqa: ANN001
    """The bus's handshake re-sends its first step until it hears an answer: planned once."""
    def answer(k: int, now_s: float, stamp: float, fraction: float = 0.5) -> list:
        for topic, plain in pieces(nedc_maps, k, fraction, stamp):
            runtime.offer(topic, plain, now_s)
        job, _ = runtime.ready(now_s)
        assert job is not None
        return runtime.step(job, now_s)

    first = answer(800, 0.0, 0.0)
    integral = runtime.supervisor._estimator.integral
    assert answer(800, 0.25, 0.0) is first  # re-sent: the same messages
    assert runtime.supervisor._estimator.integral == integral  # the price advanced once
    assert runtime.steps == 1 and runtime.repeats_answered == 1
    # Another battery state with the same horizons is a new step, and so is the next one.
    answer(800, 1.0, 1.0, fraction=0.49)
    values = msgs.diagnostic_values(answer(801, 2.0, 2.0)[-1][1])
    assert runtime.steps == 3 and values['repeats_answered_total'] == '1'
    assert runtime.supervisor._estimator.integral != integral
    # After a reset the first step is planned again, as a new source's.
    runtime.reset('test')
    answer(801, 3.0, 2.0)
    assert runtime.steps == 4 and runtime.repeats_answered == 1


@pytest.mark.parametrize(('age', 'state', 'level', 'text'), [
    (None, 'active', 3, 'no input received yet'),
    (0.5, 'active', 0, 'inputs arriving'),
    (5.0, 'active', 3, 'no input for 5 s'),
    (0.5, 'inactive', 1, 'inactive: not publishing setpoints'),
])
def test_heartbeat(runtime, age, state, level, text) -> None:  # noqa: ANN001
    beat = runtime.heartbeat(12.0, age, state)
    status = beat['status'][0]
    assert status['level'] == level and status['message'] == text
    values = msgs.diagnostic_values(beat)
    assert values['heartbeat'] == 'true' and values['state'] == state
    expected = math.inf if age is None else age
    assert float(values['newest_input_age_s']) == expected
    assert 'input_stamp' not in values  # the bus never takes a heartbeat for an answer


def test_bus_holds_then_falls_back_to_its_default(vehicle) -> None:  # noqa: ANN001
    bus = BusSimulator(vehicle=vehicle, cycle=nedc(),
                       initial_energy_j=0.5 * vehicle.battery.energy_capacity_j)
    on_rule = rule_plan(bus.maps, bus.energy_j).engine_on
    bus.step = int(np.flatnonzero(on_rule)[0])  # a step the motor alone cannot drive
    assert bus.fallback_setpoints(True, 0.0, 1.0, 2.0)[2] == 'held'
    on, motor, how = bus.fallback_setpoints(True, 0.0, 3.0, 2.0)  # held too long
    assert how == 'default' and on
    on, motor, how = bus.fallback_setpoints(False, 0.0, 1.0, 2.0)  # would leave demand unmet
    assert how == 'default' and on
    rec = bus.apply(on, motor)
    assert rec.unmet_power_w <= 1e-6
