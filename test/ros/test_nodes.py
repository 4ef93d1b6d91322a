"""The ROS 2 nodes over loopback DDS (real rclpy): setpoints, bad inputs, parameters, sim time."""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from hev_ems import messages as msgs
from hev_ems.powertrain.cycles import nedc
from hev_ems.powertrain.model import step_maps
from hev_ems.ros.convert import message_class, to_plain, to_ros
from hev_ems.ros.entry import spin_in_background
from hev_ems.ros.supervisor_node import QOS, SupervisorNode
from hev_ems.ros.vehicle_sim import VehicleSimNode

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures('ros')]

WAIT_S = 20.0


class Bus(Node):
    """A test peer: publishes the inputs, collects every output."""

    def __init__(self) -> None:
        super().__init__('test_bus')
        self.pubs = {t: self.create_publisher(message_class(msgs.TOPIC_TYPES[t]), t, QOS)
                     for t in msgs.INPUT_TOPICS}
        self.got: dict[str, list[dict[str, Any]]] = {t: [] for t in msgs.OUTPUT_TOPICS}
        self.lock = threading.Lock()
        for t in msgs.OUTPUT_TOPICS:
            self.create_subscription(message_class(msgs.TOPIC_TYPES[t]), t,
                                     self._collector(t), QOS)

    def _collector(self, topic: str) -> Any:
        def collect(message: Any) -> None:
            if topic == '/diagnostics' and 'heartbeat' in msgs.diagnostic_values(message):
                return  # the periodic status, not a step's answer
            with self.lock:
                self.got[topic].append(to_plain(message))
        return collect

    def send(self, topic: str, plain: dict[str, Any]) -> None:
        self.pubs[topic].publish(to_ros(plain, msgs.TOPIC_TYPES[topic]))

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.got[topic])

    def last_diag(self) -> dict[str, str]:
        with self.lock:
            return msgs.diagnostic_values(self.got['/diagnostics'][-1])

    def diags(self) -> list[dict[str, str]]:
        with self.lock:
            return [msgs.diagnostic_values(m) for m in self.got['/diagnostics']]


@pytest.fixture
def graph(request: pytest.FixtureRequest) -> Iterator[tuple[SupervisorNode, Bus]]:
    overrides = getattr(request, 'param', [])
    sup = SupervisorNode(parameter_overrides=overrides)
    bus = Bus()
    executor, _ = spin_in_background(sup, bus)
    wait(lambda: all(p.get_subscription_count() > 0 for t, p in bus.pubs.items()
                     if t != '/clock'))
    wait(lambda: all(sup_pub.get_subscription_count() > 0
                     for sup_pub in sup._pubs.values()))
    yield sup, bus
    executor.shutdown()
    sup.destroy_node()
    bus.destroy_node()


def wait(predicate: Any, timeout_s: float = WAIT_S) -> None:
    """Wait for a condition (DDS discovery and delivery take a while); fail on timeout."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError('timed out waiting')
        time.sleep(0.005)


@functools.cache
def nedc_maps():  # noqa: ANN201
    from hev_ems.powertrain.config import load_vehicle

    return step_maps(load_vehicle(), nedc())


def inputs(k: int, h: int = 60, fraction: float = 0.5, stamp: float = 0.0) -> list[tuple]:
    maps = nedc_maps()
    sl = slice(k, k + h)
    return [
        ('horizon/velocity', msgs.float_array(maps.speed_m_s[sl], 'speed_m_s')),
        ('horizon/gear', msgs.int_array(maps.gear[sl], 'gear')),
        ('horizon/power_request', msgs.float_array(maps.power_request_w[sl], 'power_w')),
        ('battery_state', msgs.battery_state(fraction, stamp, 5.76e6)),
    ]


def send_all(bus: Bus, items: list[tuple]) -> None:
    for topic, plain in items:
        bus.send(topic, plain)


def test_setpoints_arrive_for_valid_inputs(graph) -> None:  # noqa: ANN001
    sup, bus = graph
    send_all(bus, inputs(900))  # EUDC, 70 km/h
    wait(lambda: bus.count('/diagnostics') >= 1 and bus.count('engine_on') >= 1)
    d = bus.last_diag()
    assert d['status'] == 'ok' and d['fallback'] == 'none'
    assert float(d['solve_time_s']) > 0.0
    with bus.lock:
        plan = bus.got['plan/battery_energy'][-1]['data']
        motor = bus.got['motor_power'][-1]['data']
    assert len(plan) == 61
    assert motor == pytest.approx(float(d['motor_power_w']))
    with bus.lock:
        status = bus.got['/diagnostics'][-1]['status'][0]
    assert status['level'] == 0 and status['hardware_id'] == 'hev_ems'


BAD = [
    ('horizon/velocity', msgs.float_array([1.0, float('nan'), 1.0], 'v'), 'velocity: NaN'),
    ('horizon/velocity', msgs.float_array([1.0, float('inf')], 'v'), 'velocity: inf'),
    ('horizon/velocity', msgs.float_array([1.0, -2.0], 'v'), 'velocity: negative speed'),
    ('horizon/velocity', msgs.float_array([], 'v'), 'velocity: empty array'),
    ('horizon/gear', msgs.int_array([1, 7], 'g'), 'gear: unknown gear'),
    ('horizon/power_request', msgs.float_array([1.7e308], 'p'), 'power_request: out of range'),
    ('battery_state', msgs.battery_state(float('nan'), 0.0, 5.76e6),
     'battery_state: percentage is NaN'),
]


def test_malformed_inputs_are_rejected_and_counted(graph) -> None:  # noqa: ANN001
    sup, bus = graph
    for i, (topic, bad, reason) in enumerate(BAD):
        bus.send(topic, bad)
        wait(lambda r=reason: sup.runtime.assembler.rejected[r] >= 1)
        # ...and the node keeps working: a valid set still gets its setpoints.
        send_all(bus, inputs(100 + 10 * i))
        wait(lambda n=i + 1: bus.count('/diagnostics') >= n)
        d = bus.last_diag()
        assert d['fallback'] == 'none'
        assert f'rejected[{reason}]' in d
    # Unequal lengths: the set is dropped and counted, nothing is planned with it.
    before = bus.count('/diagnostics')
    items = inputs(300)
    items[1] = ('horizon/gear', msgs.int_array(nedc_maps().gear[300:340], 'gear'))
    send_all(bus, items)
    wait(lambda: sup.runtime.assembler.rejected['gear: unequal horizon lengths'] >= 1)
    time.sleep(0.2)
    assert bus.count('/diagnostics') == before
    assert int(bus.last_diag()['rejected_total']) >= len(BAD)


def test_parameter_change_applies_next_step_and_bad_one_is_refused(graph) -> None:  # noqa: ANN001
    sup, bus = graph
    send_all(bus, inputs(400, h=100))
    wait(lambda: bus.count('/diagnostics') >= 1)
    assert bus.last_diag()['horizon_steps'] == '100'
    ok = sup.set_parameters([Parameter('horizon_steps', value=30)])
    assert ok[0].successful
    send_all(bus, inputs(401, h=100))
    wait(lambda: bus.count('/diagnostics') >= 2)
    assert bus.last_diag()['horizon_steps'] == '30'
    bad = sup.set_parameters([Parameter('target_frac', value=0.95)])
    assert not bad[0].successful
    assert 'target_frac = 0.95 is outside' in bad[0].reason
    bad = sup.set_parameters([Parameter('threshold_rule', value='best')])
    assert not bad[0].successful and 'threshold_rule' in bad[0].reason
    bad = sup.set_parameters([Parameter('vehicle_config', value='/no/such.yaml')])
    assert not bad[0].successful and 'cannot read' in bad[0].reason
    assert sup.get_parameter('target_frac').value == 0.5


def test_a_vehicle_file_gone_before_it_is_read_keeps_the_node_answering(  # noqa: ANN001
        graph, tmp_path) -> None:
    """The file is checked when set and read before the next solve: gone by then, the worker
    thread died of it and the node stopped answering for good while its heartbeat said ok."""
    import shutil

    from hev_ems.powertrain.config import default_config_path

    sup, bus = graph
    send_all(bus, inputs(600))
    wait(lambda: bus.count('/diagnostics') >= 1)
    steps = int(bus.last_diag()['steps_total'])
    copy = tmp_path / 'vehicle.yaml'
    shutil.copy(default_config_path(), copy)
    assert sup.set_parameters([Parameter('vehicle_config', value=str(copy))])[0].successful
    copy.unlink()
    send_all(bus, inputs(601))
    wait(lambda: any(d.get('error') == 'parameters not applied' for d in bus.diags()))
    wait(lambda: int(bus.last_diag().get('steps_total', 0)) == steps + 1)  # still answering
    assert bus.last_diag()['fallback'] == 'none'
    assert sup.set_parameters([Parameter('strategy', value='ecms')])[0].successful
    send_all(bus, inputs(602))
    wait(lambda: int(bus.last_diag().get('steps_total', 0)) == steps + 2)  # rebuilt: kept
    assert int(bus.last_diag()['resets_total']) >= 1


@pytest.mark.parametrize('graph', [[Parameter('use_sim_time', value=True),
                                    Parameter('max_input_age_s', value=2.0)]], indirect=True)
def test_sim_time_and_stale_inputs(graph) -> None:  # noqa: ANN001
    sup, bus = graph
    assert sup.now_s() == 0.0  # no /clock yet: ages are not checked
    send_all(bus, inputs(500, stamp=0.0))
    wait(lambda: bus.count('/diagnostics') >= 1)
    bus.send('/clock', msgs.clock(100.0))
    wait(lambda: sup.now_s() == pytest.approx(100.0))
    send_all(bus, inputs(501, stamp=10.0))  # a battery state from 90 s ago on the sim clock
    wait(lambda: sup.runtime.assembler.rejected['battery_state: stale'] >= 1)
    assert bus.count('/diagnostics') == 1
    bus.send('battery_state', msgs.battery_state(0.5, 99.5, 5.76e6))
    send_all(bus, inputs(502)[:3])
    wait(lambda: bus.count('/diagnostics') >= 2)
    assert float(bus.last_diag()['input_stamp']) == pytest.approx(99.5)


def test_no_input_lost_at_the_control_rate(graph) -> None:  # noqa: ANN001
    """Sets arriving at 20 Hz while each solve takes a while: every set gets its answer."""
    sup, bus = graph
    slow_step = sup.runtime.supervisor.step

    def slow(horizon):  # noqa: ANN001, ANN202
        time.sleep(0.03)
        return slow_step(horizon)

    sup.runtime.strategy_step = slow
    n = 40
    for k in range(n):
        send_all(bus, inputs(200 + k, h=120))
        time.sleep(0.05)
    wait(lambda: bus.count('/diagnostics') >= n)
    d = bus.last_diag()
    assert int(d['steps_total']) == n
    assert int(d['superseded_total']) == 0
    assert int(d['rejected_total']) == 0


def test_closed_loop_with_the_bus_node() -> None:
    """Supervisor and bus over DDS, lock-step over the first ECE-15: deterministic totals.

    On the paper-style car, which burns fuel on ECE-15 (the default car drives it on the battery
    alone, so two runs of 0 g would agree whatever happened).
    """
    from hev_ems.powertrain.config import PAPER_VEHICLE_FILE, default_config_path

    paper = Parameter('vehicle_config', value=str(default_config_path(PAPER_VEHICLE_FILE)))
    results = []
    for _ in range(2):
        sup = SupervisorNode(parameter_overrides=[Parameter('use_sim_time', value=True), paper])
        sim = VehicleSimNode(parameter_overrides=[Parameter('cycle', value='ece15'), paper])
        executor, _ = spin_in_background(sup, sim)
        try:
            assert sim.wait_for_supervisor(WAIT_S)
            results.append(sim.run())
        finally:
            executor.shutdown()
            sup.destroy_node()
            sim.destroy_node()
    a, b = results
    assert a.steps == 195 and a.missed_deadlines == 0 and a.unmet_energy_j < 1e-6
    assert a.final_energy_frac == pytest.approx(0.5, abs=0.02)  # price mode: charge-sustaining
    assert a.fuel_j == b.fuel_j and a.final_energy_j == b.final_energy_j
    assert np.isfinite(a.fuel_j) and a.fuel_j > 0
