"""ROS 2 node ``hev_ems_vehicle_sim``: the simulated vehicle bus around :class:`BusSimulator`.

Publishes ``/clock``, the three horizons and ``battery_state`` for each step, and applies the
supervisor's setpoints to the plant (those of its ``/diagnostics`` for the step, the same values
it publishes on ``engine_on`` / ``motor_power``). Lock-step (default): simulated time
advances only when the supervisor has answered the current step (its ``/diagnostics`` carries the
battery stamp it planned with) or after ``step_timeout_s`` (a missed deadline: the previous
setpoints are held). So a whole cycle runs as fast as the supervisor allows and gives the same
result every run. Without lock-step the bus runs in (scaled) real time and never waits.

Lock-step starts with a handshake: the first step is published again every 0.25 s until the
supervisor answers it, since discovery is not symmetric. Discovery and the handshake share one
``startup_timeout_s``. Once the supervisor has answered, the bus reads its ``time_step_s`` and
``use_sim_time`` (standard ``~/get_parameters`` service) and stops if it plans with another step
than the bus drives (the plant would integrate the setpoints over another step than they were
planned for) or on its own clock (it would take every battery state after the first as stale).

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
completed with missed steps or unmet demand; 2 on a bad parameter (every one is checked at
start-up: its range or choices, a readable cycle and vehicle, a writable ``result_file``), no
supervisor answer within ``startup_timeout_s``, a supervisor ``time_step_s`` other than the bus's
step, or a result file that could not be written (the totals are printed first).
"""

from __future__ import annotations

import json
import math
import os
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

from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.exceptions import ParameterException  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import parameter_value_to_python  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from hev_ems import messages as msgs  # noqa: E402
from hev_ems.errors import ConfigError, HevEmsError  # noqa: E402
from hev_ems.fastsim.adapter import resolve_cycle  # noqa: E402
from hev_ems.online.simulation import PREVIEW_RANGES, BusSimulator, PreviewParams  # noqa: E402
from hev_ems.powertrain.config import load_vehicle  # noqa: E402
from hev_ems.powertrain.cycles import TIME_STEP_RANGE_S  # noqa: E402
from hev_ems.ros.convert import message_class, to_plain, to_ros  # noqa: E402
from hev_ems.ros.entry import StopRequested, close, create_node, spin_in_background  # noqa: E402
from hev_ems.ros.params import NODE_NAME as SUPERVISOR_NAME  # noqa: E402
from hev_ems.ros.params import (  # noqa: E402
    RELIABILITY,
    check_choices,
    qos,
    range_descriptor,
    unknown_overrides,
)

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
RESEND_S = 0.25
#: How long the bus waits for the supervisor's ``time_step_s`` before it warns and goes on [s].
PARAMETER_TIMEOUT_S = 3.0
UNNAMED = '_NODE_NAME_UNKNOWN_'
"""What the graph shows for a node whose name has not been discovered yet."""
PARAMETERS: dict[str, Any] = {
    'cycle': 'nedc', 'time_step_s': 0.0, 'vehicle_config': '', 'initial_energy_frac': 0.5,
    'preview_steps': 300, 'preview_noise': 0.0, 'seed': 0, 'lockstep': True,
    'step_timeout_s': 5.0, 'startup_timeout_s': 60.0, 'real_time_factor': 1.0,
    'result_file': '', 'hold_max_s': 2.0, 'qos_reliability': 'reliable', 'qos_depth': 10,
    'drop_fraction': 0.0,
}
"""The bus's parameters and their defaults (``time_step_s`` 0: the cycle's own step)."""
RANGES: dict[str, tuple[float, float]] = {
    'time_step_s': (0.0, TIME_STEP_RANGE_S[1]),  # below TIME_STEP_RANGE_S[0]: the cycle refuses
    'initial_energy_frac': (0.0, 1.0),
    'preview_steps': PREVIEW_RANGES['steps'],
    'preview_noise': PREVIEW_RANGES['noise'],
    'seed': PREVIEW_RANGES['seed'],
    'step_timeout_s': (0.001, 3600.0),
    'startup_timeout_s': (0.1, 86400.0),
    'real_time_factor': (0.001, 1e6),
    'hold_max_s': (0.0, 86400.0),
    'qos_depth': (1, 1000),
    'drop_fraction': (0.0, 1.0),
}
"""Allowed range of each numeric parameter (integer bounds: an integer parameter); rclpy checks
them through the descriptors when the node declares its parameters."""
CHOICES: dict[str, tuple[str, ...]] = {'qos_reliability': tuple(RELIABILITY)}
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
    engine_on: tuple[bool, ...] = ()
    """The engine command the bus applied in each step (held or default ones included)."""
    motor_power_w: tuple[float, ...] = ()
    """The motor power the plant ran in each step [W] (held or default ones included)."""
    """Each run of unanswered steps: first_missed_step, missed_steps, discovered_step (a
    supervisor's input subscriptions matched again; -1 if not seen), active_step (a freshly
    started supervisor announced it is active: its heartbeat on activation), answered_step."""


class StartupError(HevEmsError, TimeoutError):
    """No supervisor answered the first step within ``startup_timeout_s``."""


def descriptor(name: str) -> ParameterDescriptor:
    """The range or choices of a bus parameter, for rclpy to check."""
    return range_descriptor(name, RANGES.get(name), CHOICES.get(name))


def validate(values: dict[str, Any]) -> None:
    """What the descriptors cannot say: the choices and a writable ``result_file``.

    Raises:
        ConfigError: a value outside its choices, or a result file that cannot be written.
    """
    check_choices(values, CHOICES)
    text = str(values['result_file'])
    if not text:
        return
    path = Path(text)
    folder = path.parent
    if path.is_dir():
        raise ConfigError(f'result_file = {text!r} is a directory')
    if not folder.is_dir():
        raise ConfigError(f'result_file = {text!r}: no directory {str(folder)!r}')
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists()
                                                    and not os.access(path, os.W_OK)):
        raise ConfigError(f'result_file = {text!r} is not writable')


def report(summary: SimSummary, result_file: str = '') -> int:
    """Print the totals, then write them to ``result_file`` (if given).

    Returns:
        The exit status: 0 every step answered and < 1 J unmet, 1 otherwise, 2 when the result
        file could not be written (the totals are on stdout all the same).
    """
    text = json.dumps(asdict(summary), indent=2)
    print(text, flush=True)
    if result_file:
        try:
            Path(result_file).write_text(text + '\n', encoding='utf-8')
        except OSError as err:
            print(f'hev_ems_vehicle_sim: error: result_file = {result_file!r} not written: '
                  f'{err.strerror or err}', file=sys.stderr)
            return 2
    return 0 if summary.missed_deadlines == 0 and summary.unmet_energy_j < 1.0 else 1


class VehicleSimNode(Node):
    """The bus; ``run()`` drives the whole cycle (call it while an executor spins the node)."""

    def __init__(self, tap: Tap | None = None, **kwargs: Any) -> None:
        super().__init__('hev_ems_vehicle_sim', **kwargs)
        try:
            v = self._declare_parameters()
            validate(v)
            vehicle = load_vehicle(str(v['vehicle_config']) or None)
            self.bus = BusSimulator(
                vehicle=vehicle,
                cycle=resolve_cycle(str(v['cycle']), float(v['time_step_s']) or None),
                initial_energy_j=float(v['initial_energy_frac'])
                * vehicle.battery.energy_capacity_j,
                preview=PreviewParams(steps=int(v['preview_steps']),
                                      noise=float(v['preview_noise']), seed=int(v['seed'])),
            )
        except (HevEmsError, ParameterException):
            self.destroy_node()  # refused: leave nothing of it in the context
            raise
        self.values = v
        self.tap = tap
        self._cv = threading.Condition()
        self._answered_stamp = ''
        self._engine_on = False
        self._motor_power_w = 0.0
        self.bad_setpoints = 0
        self._fresh_supervisor = False
        self._log_time_ns = 0
        data_qos = qos(str(v['qos_reliability']), int(v['qos_depth']), 'qos_reliability')
        # Fault injection (tests): each data input is left out with this probability.
        self._drop = random.Random(int(v['seed']))
        self.dropped_steps: list[int] = []
        self._pubs = {t: self.create_publisher(message_class(msgs.TOPIC_TYPES[t]), t,
                                               CLOCK_QOS if t == '/clock' else data_qos)
                      for t in msgs.INPUT_TOPICS}
        self._subs = [self.create_subscription(message_class(msgs.TOPIC_TYPES[t]), t,
                                               self._output_callback(t), QOS)
                      for t in msgs.OUTPUT_TOPICS]

    def _declare_parameters(self) -> dict[str, Any]:
        """Declare the parameters with their ranges (rclpy refuses an override outside one)."""
        for name, value in PARAMETERS.items():
            self.declare_parameter(name, value, descriptor(name))
        #: Overrides that name no parameter of the bus (warned, then ignored by ROS).
        self.unknown_parameters = unknown_overrides(getattr(self, '_parameter_overrides', {}),
                                                    PARAMETERS)
        if self.unknown_parameters:
            self.get_logger().warning(f'ignoring {self.unknown_parameters}: not parameters of '
                                      f'hev_ems_vehicle_sim (misspelt?); its parameters: '
                                      f'{sorted(PARAMETERS)}')
        return {name: self.get_parameter(name).value for name in PARAMETERS}

    def _output_callback(self, topic: str) -> Callable[[Any], None]:
        return lambda message: self._on_output(topic, message)

    def _publish(self, topic: str, plain: dict[str, Any]) -> None:
        drop = float(self.values['drop_fraction'])
        if drop > 0.0 and topic != '/clock' and self._drop.random() < drop:
            if not self.dropped_steps or self.dropped_steps[-1] != self.bus.step:
                self.dropped_steps.append(self.bus.step)
            return
        self._send(topic, plain)

    def _send(self, topic: str, plain: dict[str, Any]) -> None:
        """Publish and record: a bag holds every message the bus put on the wire."""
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
            for topic, plain in inputs:  # recorded too: the answers to these copies are
                self._send(topic, plain)

    def supervisor_names(self, timeout_s: float) -> list[str]:
        """The supervisors: nodes taking the bus's battery state and publishing /diagnostics.

        A node the middleware has not named yet (``_NODE_NAME_UNKNOWN_``) is waited for, at
        most ``timeout_s`` [s].

        Returns:
            Their fully qualified names (the default supervisor's if the graph shows none).
        """

        def names(infos: list[Any]) -> set[str]:
            return {f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in infos}

        deadline = time.monotonic() + timeout_s
        while True:
            takers = names(self.get_subscriptions_info_by_topic(
                self._pubs['battery_state'].topic_name))
            talkers = names(self.get_publishers_info_by_topic('/diagnostics'))
            found = sorted(n for n in takers & talkers if UNNAMED not in n)
            if found or time.monotonic() >= deadline or not any(
                    UNNAMED in n for n in takers | talkers):
                return found or [f'/{SUPERVISOR_NAME}']
            time.sleep(0.05)

    def remote_parameters(self, node_name: str, names: list[str],
                          timeout_s: float) -> dict[str, Any]:
        """Parameters of another node through its ``~/get_parameters`` service.

        Args:
            node_name: the node's fully qualified name.
            names: the parameters.
            timeout_s: how long to wait for the service and its answer [s].

        Returns:
            The values by name; empty without an answer in time (None: a parameter not set).
        """
        deadline = time.monotonic() + timeout_s
        client = self.create_client(GetParameters, f'{node_name}/get_parameters')
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                return {}
            future = client.call_async(GetParameters.Request(names=names))
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            response = future.result() if future.done() else None
            if response is None or len(response.values) != len(names):
                future.cancel()
                return {}
            return {n: parameter_value_to_python(v)
                    for n, v in zip(names, response.values, strict=True)}
        finally:
            self.destroy_client(client)

    def check_supervisor(self, timeout_s: float = PARAMETER_TIMEOUT_S) -> None:
        """Check that each supervisor plans with the bus's step on the simulated clock.

        Reads its ``time_step_s`` and ``use_sim_time``; warns (once) when it does not answer
        within ``timeout_s`` [s].

        Raises:
            ConfigError: a supervisor plans with another time step than the bus drives, or on
                its own clock (it would reject every battery state after the first as stale).
        """
        step_s = self.bus.maps.time_step_s
        deadline = time.monotonic() + timeout_s
        unread = []
        for node_name in self.supervisor_names(timeout_s / 2):
            values = self.remote_parameters(node_name, ['time_step_s', 'use_sim_time'],
                                            max(deadline - time.monotonic(), 0.5))
            value = values.get('time_step_s')
            if values.get('use_sim_time') is False:
                raise ConfigError(
                    f'use_sim_time: {node_name} runs on its own clock (use_sim_time = false) '
                    'while the bus drives simulated time; start it with use_sim_time:=true')
            if not isinstance(value, float | int) or isinstance(value, bool):
                unread.append(node_name)
            elif not math.isclose(float(value), step_s, rel_tol=1e-9, abs_tol=1e-12):
                own = float(self.values['time_step_s'])
                raise ConfigError(
                    f'time_step_s: {node_name} plans with time_step_s = {value:g} s but the bus '
                    f'steps {step_s:g} s (its time_step_s = {own:g}'
                    f'{": the cycle step" if own == 0.0 else ""}); give both the same time_step_s')
        if unread:
            self.get_logger().warning(
                f'time_step_s of {", ".join(unread)} not read within {timeout_s:g} s: not '
                f'checked against the bus step {step_s:g} s')

    def subscribers(self) -> int:
        """The fewest matched subscriptions over the four data inputs."""
        return min(pub.get_subscription_count() for t, pub in self._pubs.items()
                   if t != '/clock')

    def run(self, progress: Callable[[int, int], None] | None = None,
            startup_timeout_s: float | None = None) -> SimSummary:
        """Drive the whole cycle; returns the totals.

        Args:
            progress: called with (steps done, steps) after each step.
            startup_timeout_s: how long the first step waits for its answer (lock-step) [s];
                default the ``startup_timeout_s`` parameter (``main`` passes what discovery left).

        Raises:
            StartupError: no answer to the first step in time (lock-step).
            ConfigError: the supervisor's ``time_step_s`` is not the bus's step, or it does not
                use simulated time.
        """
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
        handshake_s = float(self.values['startup_timeout_s'] if startup_timeout_s is None
                            else startup_timeout_s)
        while not bus.done:
            t = bus.time_s
            stamp = f'{msgs.seconds_of(msgs.time_of(t)):.9f}'
            with self._cv:
                self._log_time_ns = round(t * 1e9)
                inputs = bus.input_messages()
                for topic, plain in inputs:
                    self._publish(topic, plain)
                if lockstep and not ever_answered:  # the first step only: answered, or stop
                    answered = self._handshake(stamp, inputs, handshake_s)
                    if not answered:
                        raise StartupError(
                            f'no supervisor answered the first step within {handshake_s:g} s '
                            f'(startup_timeout_s = {self.values["startup_timeout_s"]:g}); does '
                            'hev_ems_supervisor run with use_sim_time:=true, and does its log '
                            'reject the inputs?')
                elif lockstep:
                    answered = self._cv.wait_for(self._answer_check(stamp), timeout=timeout)
                else:  # real time: the step lasts its period, answered or not
                    self._cv.wait_for(lambda: False, timeout=period)
                    answered = self._answered_stamp == stamp
                engine_on, motor = self._engine_on, self._motor_power_w
            if answered and not ever_answered:
                self.check_supervisor()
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
        applied = bus.trajectory()
        summary = SimSummary(
            steps=bus.step, fuel_j=bus.fuel_j, final_energy_j=bus.energy_j,
            final_energy_frac=bus.battery_fraction(), unmet_energy_j=bus.unmet_energy_j,
            missed_deadlines=missed, wall_time_s=time.perf_counter() - started,
            held_steps=held, default_steps=defaulted,
            dropped_input_steps=tuple(self.dropped_steps),
            outages=tuple(outages + ([outage] if outage is not None else [])),
            engine_on=tuple(bool(b) for b in applied['engine_on']),
            motor_power_w=tuple(float(p) for p in applied['motor_power_w']),
        )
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
        startup_s = float(node.values['startup_timeout_s'])
        deadline = time.monotonic() + startup_s  # discovery and handshake together
        if not node.wait_for_supervisor(startup_s):
            print('hev_ems_vehicle_sim: error: no supervisor answered within '
                  f'{node.values["startup_timeout_s"]} s (is hev_ems_supervisor running in '
                  'this ROS_DOMAIN_ID?)', file=sys.stderr)
            return 2
        summary = node.run(startup_timeout_s=max(deadline - time.monotonic(), RESEND_S))
        return report(summary, str(node.values['result_file']))
    except HevEmsError as err:
        print(f'hev_ems_vehicle_sim: error: {err}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, StopRequested) as stop:
        print(f'hev_ems_vehicle_sim: stopped ({stop or "SIGINT"}) at step {node.bus.step} of '
              f'{node.bus.maps.steps}', file=sys.stderr)
        return 0
    finally:
        close(executor, node)


if __name__ == '__main__':
    sys.exit(main())
