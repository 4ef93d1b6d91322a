"""The managed supervisor (issue 12), in process over loopback DDS: lifecycle services,
autostart, the heartbeat's state, and QoS parameters equal to what the bags record."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter

from hev_ems import messages as msgs
from hev_ems.bag import topics
from hev_ems.ros import params as rp
from hev_ems.ros.entry import spin_in_background
from hev_ems.ros.supervisor_node import SupervisorNode

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures('ros')]
WAIT_S = 20.0


def wait(predicate: Any, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError('timed out waiting')
        time.sleep(0.01)


def call(node: Node, srv: Any, name: str, request: Any, timeout_s: float = WAIT_S) -> Any:
    """One service call; None if no answer came within ``timeout_s``."""
    client = node.create_client(srv, name)
    assert client.wait_for_service(timeout_sec=WAIT_S)
    done = threading.Event()
    future = client.call_async(request)
    future.add_done_callback(lambda _: done.set())
    return future.result() if done.wait(timeout_s) else None


def test_lifecycle_services_deactivate_and_activate(vehicle, nedc_maps) -> None:  # noqa: ANN001
    sup = SupervisorNode(parameter_overrides=[Parameter('heartbeat_rate_hz', value=20.0)])
    peer = Node('lifecycle_peer')
    beats: list[dict[str, str]] = []
    answers: list[dict[str, str]] = []

    def on_diag(message: Any) -> None:
        values = msgs.diagnostic_values(message)
        (beats if 'heartbeat' in values else answers).append(values)

    peer.create_subscription(message_class('/diagnostics'), '/diagnostics', on_diag, 100)
    pubs = {t: peer.create_publisher(message_class(t), t, 10) for t in msgs.INPUT_TOPICS
            if t != '/clock'}
    executor, _ = spin_in_background(sup, peer)
    try:
        wait(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))

        def send(k: int) -> None:
            sl = slice(k, k + 40)
            pubs['horizon/velocity'].publish(ros_msg('horizon/velocity', msgs.float_array(
                nedc_maps.speed_m_s[sl], 'v')))
            pubs['horizon/gear'].publish(ros_msg('horizon/gear', msgs.int_array(
                nedc_maps.gear[sl], 'g')))
            pubs['horizon/power_request'].publish(ros_msg('horizon/power_request',
                                                          msgs.float_array(
                nedc_maps.power_request_w[sl], 'p')))
            pubs['battery_state'].publish(ros_msg('battery_state', msgs.battery_state(
                0.5, 0.0, vehicle.battery.energy_capacity_j)))

        state = call(peer, GetState, '/hev_ems_supervisor/get_state', GetState.Request())
        assert state.current_state.label == 'active'  # autostart
        send(800)
        wait(lambda: len(answers) == 1)
        res = call(peer, ChangeState, '/hev_ems_supervisor/change_state', ChangeState.Request(
            transition=Transition(id=Transition.TRANSITION_DEACTIVATE)))
        assert res.success
        wait(lambda: bool(beats) and beats[-1]['state'] == 'inactive')
        send(801)
        time.sleep(0.3)
        assert len(answers) == 1  # inactive: no setpoints
        assert call(peer, ChangeState, '/hev_ems_supervisor/change_state', ChangeState.Request(
            transition=Transition(id=Transition.TRANSITION_ACTIVATE))).success
        send(802)
        wait(lambda: len(answers) == 2)
        # cleanup drops the solver and the topics; configure + activate bring them back
        for tid in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_CLEANUP):
            assert call(peer, ChangeState, '/hev_ems_supervisor/change_state',
                        ChangeState.Request(transition=Transition(id=tid))).success
        assert sup.runtime is None and sup.state == 'unconfigured'
        for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            assert call(peer, ChangeState, '/hev_ems_supervisor/change_state',
                        ChangeState.Request(transition=Transition(id=tid))).success
        wait(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))
        send(803)
        wait(lambda: len(answers) == 3)
        assert answers[-1]['steps_total'] == '1'  # a fresh runtime after cleanup
    finally:
        executor.shutdown()
        sup.destroy_node()
        peer.destroy_node()


def test_a_misspelt_parameter_is_reported_not_silently_dropped() -> None:
    # ROS ignores an override of an undeclared parameter: `horizon_step: 60` in a params file
    # would have left the default 120 in force without a word.
    sup = SupervisorNode(parameter_overrides=[Parameter('horizon_step', value=60),
                                              Parameter('use_sim_time', value=False),
                                              Parameter('horizon_steps', value=60)])
    try:
        assert sup.unknown_parameters == ['horizon_step']
        assert sup.get_parameter('horizon_steps').value == 60
    finally:
        sup.destroy_node()
    assert rp.unknown_overrides(['qos_overrides./clock.subscription.depth', 'autostart'],
                                rp.defaults()) == []


def test_autostart_false_waits_unconfigured() -> None:
    sup = SupervisorNode(parameter_overrides=[Parameter('autostart', value=False)])
    try:
        assert sup.state == 'unconfigured' and sup.runtime is None
        assert sup.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert sup.state == 'inactive' and sup.runtime is not None
        sup.trigger_activate()
        assert sup.state == 'active'
    finally:
        sup.destroy_node()


def test_bad_qos_parameter_is_refused_and_defaults_match_the_bags() -> None:
    sup = SupervisorNode()
    try:
        bad = sup.set_parameters([Parameter('input_reliability', value='sometimes')])
        assert not bad[0].successful and 'input_reliability' in bad[0].reason
        values = rp.defaults()
        for side, names in (('input', rp.NODE_CHOICES), ('output', rp.NODE_CHOICES)):
            assert f'{side}_reliability' in names
            profile = topics.QosProfile(reliability=values[f'{side}_reliability'],
                                        depth=values[f'{side}_depth'])
            for topic in (msgs.INPUT_TOPICS if side == 'input' else msgs.OUTPUT_TOPICS):
                if topic != '/clock':
                    assert topics.qos_for(msgs.bag_topic(topic)) == profile, topic
    finally:
        sup.destroy_node()


def message_class(topic: str) -> type:
    from hev_ems.ros.convert import message_class as cls

    return cls(msgs.TOPIC_TYPES[topic])


def ros_msg(topic: str, plain: dict[str, Any]) -> Any:
    from hev_ems.ros.convert import to_ros

    return to_ros(plain, msgs.TOPIC_TYPES[topic])
