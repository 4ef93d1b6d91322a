"""ROS 2 node ``hev_ems_vehicle_sim``: the simulated vehicle bus around :class:`BusSimulator`.

Publishes ``/clock``, the three horizons and ``battery_state`` for each step, and applies the
supervisor's setpoints to the plant (those of its ``/diagnostics`` for the step, the same values
it publishes on ``engine_on`` / ``motor_power``). Lock-step (default): simulated time
advances only when the supervisor has answered the current step (its ``/diagnostics`` carries the
battery stamp it planned with) or after ``step_timeout_s`` (a missed deadline: the previous
setpoints are held). So a whole cycle runs as fast as the supervisor allows and gives the same
result every run. Without lock-step the bus runs in (scaled) real time and never waits.

Lock-step starts with a handshake: the first step is published again every 0.25 s until the
supervisor answers it (up to ``startup_timeout_s``), since discovery is not symmetric.

When no setpoint comes for a step (the supervisor is slow, restarting or gone), the bus
holds the last setpoints for at most ``hold_max_s`` (simulated time since the last answered
step) as long as they meet the request, then applies its own safe default: the engine on
whenever the motor alone cannot meet the request (:meth:`BusSimulator.fallback_setpoints`).
Such steps are counted (missed, held, default); each outage is reported with the steps at
which a supervisor was discovered again (its input subscriptions matched; DDS may report this
early), at which a freshly started one announced itself active (the heartbeat it sends on
activation) and at which it answered again.

Exit status of ``hev_ems_vehicle_sim``: 0 when the drive completed with every step answered
and less than 1 J of unmet demand, or when stopped by SIGINT/SIGTERM; 1 when the drive
completed with missed steps or unmet demand; 2 on a bad parameter or no supervisor at start-up.
"""

from __future__ import annotations

import json
import math
import random
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from hev_ems.ros import env

env.configure()

from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from hev_ems import messages as msgs  # noqa: E402
from hev_ems.online.simulation import BusSimulator, PreviewParams  # noqa: E402
from hev_ems.powertrain.config import load_vehicle  # noqa: E402
from hev_ems.powertrain.cycles import load_cycle  # noqa: E402
from hev_ems.ros.convert import message_class, to_plain, to_ros  # noqa: E402
from hev_ems.ros.entry import StopRequested, close, create_node, spin_in_background  # noqa: E402
from hev_ems.ros.params import unknown_overrides  # noqa: E402

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
RESEND_S = 0.25
Tap = Callable[[str, dict[str, Any], int], None]
"""Called with (topic, plain message, log time [ns on the simulated clock]) for every message
the bus publishes or receives; the recorder uses it."""


@dataclass(frozen=True, kw_only=True, slots=True)
class SimSummary:
    """Totals of a run."""

    steps: int
    fuel_j: float
    final_energy_j: float
    final_energy_frac: float
    unmet_energy_j: float
    missed_deadlines: int
    wall_time_s: float
    held_steps: int = 0
    default_steps: int = 0
    outages: tuple[dict[str, int], ...] = ()
    dropped_input_steps: tuple[int, ...] = ()
    """Steps of which at least one input was left out (``drop_fraction``, fault tests)."""
    """Each run of unanswered steps: first_missed_step, missed_steps, discovered_step (a
    supervisor's input subscriptions matched again; -1 if not seen), active_step (a freshly
    started supervisor announced it is active: its heartbeat on activation), answered_step."""


class VehicleSimNode(Node):
    """The bus; ``run()`` drives the whole cycle (call it while an executor spins the node)."""

    def __init__(self, tap: Tap | None = None, **kwargs: Any) -> None:
        super().__init__('hev_ems_vehicle_sim', **kwargs)
        p = {
            'cycle': 'nedc', 'time_step_s': 0.0, 'vehicle_config': '', 'initial_energy_frac': 0.5,
            'preview_steps': 300, 'preview_noise': 0.0, 'seed': 0, 'lockstep': True,
            'step_timeout_s': 5.0, 'startup_timeout_s': 60.0, 'real_time_factor': 1.0,
            'result_file': '', 'hold_max_s': 2.0, 'qos_reliability': 'reliable', 'qos_depth': 10,
            'drop_fraction': 0.0,
        }
        for name, value in p.items():
            self.declare_parameter(name, value)
        #: Overrides that name no parameter of the bus (warned, then ignored by ROS).
        self.unknown_parameters = unknown_overrides(getattr(self, '_parameter_overrides', {}), p)
        if self.unknown_parameters:
            self.get_logger().warning(f'ignoring {self.unknown_parameters}: not parameters of '
                                      f'hev_ems_vehicle_sim (misspelt?); its parameters: '
                                      f'{sorted(p)}')
        v = {name: self.get_parameter(name).value for name in p}
        vehicle = load_vehicle(str(v['vehicle_config']) or None)
        self.bus = BusSimulator(
            vehicle=vehicle,
            cycle=load_cycle(str(v['cycle']), float(v['time_step_s']) or None),
            initial_energy_j=float(v['initial_energy_frac']) * vehicle.battery.energy_capacity_j,
            preview=PreviewParams(steps=int(v['preview_steps']), noise=float(v['preview_noise']),
                                  seed=int(v['seed'])),
        )
        self.values = v
        self.tap = tap
        self._cv = threading.Condition()
        self._answered_stamp = ''
        self._engine_on = False
        self._motor_power_w = 0.0
        self.bad_setpoints = 0
        self._fresh_supervisor = False
        self._log_time_ns = 0
        data_qos = QoSProfile(depth=int(v['qos_depth']), reliability=(
            ReliabilityPolicy.BEST_EFFORT if v['qos_reliability'] == 'best_effort'
            else ReliabilityPolicy.RELIABLE))
        # Fault injection (tests): each data input is left out with this probability.
        self._drop = random.Random(int(v['seed']))
        self.dropped_steps: list[int] = []
        self._pubs = {t: self.create_publisher(message_class(msgs.TOPIC_TYPES[t]), t,
                                               CLOCK_QOS if t == '/clock' else data_qos)
                      for t in msgs.INPUT_TOPICS}
        self._subs = [self.create_subscription(message_class(msgs.TOPIC_TYPES[t]), t,
                                               self._output_callback(t), QOS)
                      for t in msgs.OUTPUT_TOPICS]

    def _output_callback(self, topic: str) -> Callable[[Any], None]:
        return lambda message: self._on_output(topic, message)

    def _publish(self, topic: str, plain: dict[str, Any]) -> None:
        drop = float(self.values['drop_fraction'])
        if drop > 0.0 and topic != '/clock' and self._drop.random() < drop:
            if not self.dropped_steps or self.dropped_steps[-1] != self.bus.step:
                self.dropped_steps.append(self.bus.step)
            return
        if self.tap is not None:
            self.tap(topic, plain, self._log_time_ns)
        self._pubs[topic].publish(to_ros(plain, msgs.TOPIC_TYPES[topic]))

    def _on_output(self, topic: str, message: Any) -> None:
        plain = to_plain(message)
        if topic == '/diagnostics' and 'input_stamp' not in msgs.diagnostic_values(plain):
            values = msgs.diagnostic_values(plain)
            if values.get('state') == 'active' and values.get('steps_total') == '0':
                with self._cv:
                    self._fresh_supervisor = True  # one that just became active
            return  # a heartbeat, not the answer to a step (and not recorded)
        with self._cv:
            if self.tap is not None:
                self._log_time_ns += 1  # keeps the recorded order of the outputs
                self.tap(topic, plain, self._log_time_ns)
            if topic == '/diagnostics':
                self._on_answer(msgs.diagnostic_values(plain))
            self._cv.notify_all()

    def _on_answer(self, values: dict[str, str]) -> None:
        """A supervisor step's diagnostics: the setpoints it published, with its input stamp.

        The setpoints are taken from here rather than from ``engine_on``/``motor_power``: DDS
        keeps order within a topic, not across topics, and these belong to the stamped step.
        Non-finite setpoints are ignored (counted), the previous ones held.
        """
        stamp = values.get('input_stamp', '')
        if not stamp or 'motor_power_w' not in values:
            return
        try:
            motor = float(values['motor_power_w'])
        except ValueError:
            motor = math.nan
        if not math.isfinite(motor):
            self.bad_setpoints += 1
        else:
            self._engine_on = values.get('engine_on') == 'true'
            self._motor_power_w = motor
        self._answered_stamp = stamp

    def _answer_check(self, stamp: str) -> Callable[[], bool]:
        return lambda: self._answered_stamp == stamp

    def wait_for_supervisor(self, timeout_s: float) -> bool:
        """Wait until the supervisor subscribes to every input and publishes every output."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ins = all(pub.get_subscription_count() > 0 for t, pub in self._pubs.items()
                      if t != '/clock')
            outs = all(sub.get_publisher_count() > 0 for sub in self._subs)
            if ins and outs:
                return True
            time.sleep(0.02)
        return False

    def _handshake(self, stamp: str, inputs: list[tuple[str, dict[str, Any]]],
                   timeout_s: float) -> bool:
        """Wait for the first answer, publishing the step again every RESEND_S (cv held).

        DDS discovery is not symmetric: when the bus sees the supervisor, the supervisor may
        not see the bus yet, and a volatile publisher does not keep what it sent before.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if self._cv.wait_for(self._answer_check(stamp), timeout=min(RESEND_S, max(left, 0))):
                return True
            if left <= 0.0:
                return False
            for topic, plain in inputs:
                self._pubs[topic].publish(to_ros(plain, msgs.TOPIC_TYPES[topic]))

    def subscribers(self) -> int:
        """The fewest matched subscriptions over the four data inputs."""
        return min(pub.get_subscription_count() for t, pub in self._pubs.items()
                   if t != '/clock')

    def run(self, progress: Callable[[int, int], None] | None = None) -> SimSummary:
        """Drive the whole cycle; returns the totals."""
        started = time.perf_counter()
        bus = self.bus
        timeout = float(self.values['step_timeout_s'])
        lockstep = bool(self.values['lockstep'])
        hold_max_s = float(self.values['hold_max_s'])
        period = bus.maps.time_step_s / max(float(self.values['real_time_factor']), 1e-6)
        missed = held = defaulted = 0
        last_answered_s = 0.0
        outages: list[dict[str, int]] = []
        outage: dict[str, int] | None = None
        fewest = 0
        ever_answered = False
        while not bus.done:
            t = bus.time_s
            stamp = f'{msgs.seconds_of(msgs.time_of(t)):.9f}'
            with self._cv:
                self._log_time_ns = round(t * 1e9)
                inputs = bus.input_messages()
                for topic, plain in inputs:
                    self._publish(topic, plain)
                if lockstep and not ever_answered:
                    answered = self._handshake(stamp, inputs,
                                               float(self.values['startup_timeout_s']))
                elif lockstep:
                    answered = self._cv.wait_for(self._answer_check(stamp), timeout=timeout)
                else:  # real time: the step lasts its period, answered or not
                    self._cv.wait_for(lambda: False, timeout=period)
                    answered = self._answered_stamp == stamp
                engine_on, motor = self._engine_on, self._motor_power_w
            if answered:
                ever_answered = True
                last_answered_s = t
                if outage is not None:
                    outage['answered_step'] = bus.step
                    outages.append(outage)
                    outage = None
            else:
                missed += 1
                engine_on, motor, how = bus.fallback_setpoints(
                    engine_on, motor, t - last_answered_s, hold_max_s)
                held += how == 'held'
                defaulted += how == 'default'
                count = self.subscribers()
                if outage is None:
                    outage = {'first_missed_step': bus.step, 'missed_steps': 0,
                              'discovered_step': -1, 'active_step': -1, 'answered_step': -1}
                    fewest = count
                    self._fresh_supervisor = False
                if outage['active_step'] < 0 and self._fresh_supervisor:
                    outage['active_step'] = bus.step
                outage['missed_steps'] += 1
                fewest = min(fewest, count)
                if outage['discovered_step'] < 0 and count > fewest:
                    outage['discovered_step'] = bus.step
            bus.apply(engine_on, motor)
            if progress is not None:
                progress(bus.step, bus.maps.steps)
        summary = SimSummary(
            steps=bus.step, fuel_j=bus.fuel_j, final_energy_j=bus.energy_j,
            final_energy_frac=bus.battery_fraction(), unmet_energy_j=bus.unmet_energy_j,
            missed_deadlines=missed, wall_time_s=time.perf_counter() - started,
            held_steps=held, default_steps=defaulted,
            dropped_input_steps=tuple(self.dropped_steps),
            outages=tuple(outages + ([outage] if outage is not None else [])),
        )
        if self.values['result_file']:
            Path(str(self.values['result_file'])).write_text(
                json.dumps(asdict(summary), indent=2) + '\n', encoding='utf-8')
        return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``hev_ems_vehicle_sim``: drive the cycle once, print the totals."""
    try:
        node = create_node(VehicleSimNode, 'hev_ems_vehicle_sim', argv)
    except (KeyboardInterrupt, StopRequested):
        return 0
    if node is None:
        return 2
    executor = None
    try:
        executor, _ = spin_in_background(node)
        if not node.wait_for_supervisor(float(node.values['startup_timeout_s'])):
            print('hev_ems_vehicle_sim: error: no supervisor answered within '
                  f'{node.values["startup_timeout_s"]} s (is hev_ems_supervisor running in '
                  'this ROS_DOMAIN_ID?)', file=sys.stderr)
            return 2
        s = node.run()
        print(json.dumps(asdict(s), indent=2))
        return 0 if s.missed_deadlines == 0 and s.unmet_energy_j < 1.0 else 1
    except (KeyboardInterrupt, StopRequested) as stop:
        print(f'hev_ems_vehicle_sim: stopped ({stop or "SIGINT"}) at step {node.bus.step} of '
              f'{node.bus.maps.steps}', file=sys.stderr)
        return 0
    finally:
        close(executor, node)


if __name__ == '__main__':
    sys.exit(main())
