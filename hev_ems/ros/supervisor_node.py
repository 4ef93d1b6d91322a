"""ROS 2 node ``hev_ems_supervisor``: a thin shell around the supervisor runtime.

Subscriptions (relative names, remappable): ``horizon/velocity`` (Float64MultiArray, m/s),
``horizon/gear`` (Int32MultiArray), ``horizon/power_request`` (Float64MultiArray, W),
``battery_state`` (BatteryState: energy = percentage x capacity). Publications: ``engine_on``
(Bool), ``motor_power`` (Float64, W), ``plan/battery_energy`` (Float64MultiArray, J, H+1
values), ``/diagnostics`` (DiagnosticArray). When a step runs is decided by
:class:`hev_ems.online.inputs.InputAssembler` (see its docstring). Subscription callbacks only
validate
and store; the solve runs on a worker thread, so the executor keeps taking messages while TB-LP
works. Parameters come from ``config/supervisor.yaml`` and may change at run time.
"""

from __future__ import annotations

import queue
import sys
import threading
import traceback
from collections.abc import Sequence
from dataclasses import fields
from typing import Any

from hev_ems.ros import env

env.configure()

import rclpy  # noqa: E402
from rcl_interfaces.msg import (  # noqa: E402
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from hev_ems import messages as msgs  # noqa: E402
from hev_ems.errors import ConfigError, HevEmsError  # noqa: E402
from hev_ems.online.runtime import Job, SupervisorRuntime  # noqa: E402
from hev_ems.online.strategies import make_runtime  # noqa: E402
from hev_ems.online.supervisor import CHOICES, RANGES, SupervisorParams  # noqa: E402
from hev_ems.powertrain.config import default_config_path, load_vehicle, read_yaml  # noqa: E402
from hev_ems.ros.convert import message_class, to_plain, to_ros  # noqa: E402
from hev_ems.ros.entry import create_node  # noqa: E402

NODE_NAME = 'hev_ems_supervisor'
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
INPUTS = ('horizon/velocity', 'horizon/gear', 'horizon/power_request', 'battery_state')

DESCRIPTIONS = {
    'horizon_steps': 'steps planned ahead; a longer received horizon is cut',
    'time_step_s': 'time step of the horizons [s]',
    'threshold_tol': 'TB-LP bisection tolerance [-]',
    'threshold_rule': 'TB-LP threshold rule',
    'time_budget_s': 'wall time allowed per step [s]',
    'min_energy_frac': 'E_b,min / capacity [-]',
    'max_energy_frac': 'E_b,max / capacity [-]',
    'target_mode': 'final-energy condition of each horizon (price: valued at lambda)',
    'target_frac': 'E_b,target / capacity (the reference in reference mode) [-]',
    'reference_time_constant_s': 'time constant of the reference mode [s]',
    'price_default': 'price mode: starting battery-energy price lambda_0 [J fuel / J battery]',
    'price_gain_p': 'price mode: proportional gain on the energy-fraction error [-]',
    'price_gain_i': 'price mode: integral gain on the energy-fraction error [1/s]',
    'price_gain_cubic': 'price mode: gain on the cube of the energy-fraction error [-]',
    'price_time_constant_s': 'price mode: time constant of the preview-price filter [s]',
    'price_preview_weight': 'price mode: weight of the preview price in the base price [-]',
    'price_kinetic_weight': 'price mode: share of kinetic energy expected back by braking [-]',
    'k_eps': 'slack penalty k_eps of Eq. (36) [J/J]',
    'backend': 'LP solver',
    'strategy': 'energy management strategy',
    'vehicle_config': "vehicle YAML ('' = the package's config/vehicle.yaml)",
    'max_input_age_s': 'inputs older than this on the ROS clock are stale [s]',
}
"""Parameter descriptions; ranges and choices come from hev_ems.online.supervisor.RANGES /
CHOICES."""

MAX_INPUT_AGE_RANGE = (0.01, 3600.0)


def defaults() -> dict[str, Any]:
    """The node's defaults: the package's config/supervisor.yaml."""
    data = read_yaml(default_config_path('supervisor.yaml'))
    try:
        return dict(data[NODE_NAME]['ros__parameters'])
    except (KeyError, TypeError) as err:
        raise ConfigError(f'supervisor.yaml lacks {NODE_NAME}: ros__parameters: ({err})') from err


def descriptor(name: str) -> ParameterDescriptor:
    """Description and range of a parameter (ranges from the core's one table)."""
    d = ParameterDescriptor(name=name, description=DESCRIPTIONS.get(name, name))
    span = MAX_INPUT_AGE_RANGE if name == 'max_input_age_s' else RANGES.get(name)
    if name in CHOICES:
        d.additional_constraints = 'one of: ' + ', '.join(CHOICES[name])
    elif span is not None and isinstance(span[0], int) and isinstance(span[1], int):
        d.integer_range = [IntegerRange(from_value=span[0], to_value=span[1], step=1)]
    elif span is not None:
        d.floating_point_range = [FloatingPointRange(
            from_value=float(span[0]), to_value=float(span[1]), step=0.0)]
    return d


def params_of(values: dict[str, Any]) -> SupervisorParams:
    """ROS parameters onto the core's dataclass (the one place this mapping lives)."""
    known = {f.name for f in fields(SupervisorParams)}
    return SupervisorParams(**{k: v for k, v in values.items() if k in known})


class SupervisorNode(Node):
    """The supervisor node; what is worth testing lives in the runtime it wraps."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name, value in defaults().items():
            self.declare_parameter(name, value, descriptor(name))
        self._lock = threading.Lock()
        self._jobs: queue.Queue[Job | None] = queue.Queue()
        self._pending: dict[str, Any] = {}
        self.runtime = self._build(self._values())
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._pubs = {t: self.create_publisher(message_class(msgs.TOPIC_TYPES[t]), t, QOS)
                      for t in msgs.OUTPUT_TOPICS}
        for topic in INPUTS:
            self.create_subscription(message_class(msgs.TOPIC_TYPES[topic]), topic,
                                     self._callback(topic), QOS)
        self._worker = threading.Thread(target=self._work, name='tblp-worker', daemon=True)
        self._worker.start()

    def _callback(self, topic: str) -> Any:
        return lambda message: self._offer(topic, message)

    def _values(self) -> dict[str, Any]:
        return {p.name: p.value for p in self._parameters.values()}

    def _build(self, values: dict[str, Any]) -> SupervisorRuntime:
        vehicle = load_vehicle(str(values['vehicle_config']) or None)
        return make_runtime(vehicle, params_of(values), float(values['max_input_age_s']))

    def now_s(self) -> float:
        """ROS time [s] (simulated time with use_sim_time; 0 until the first /clock)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _offer(self, topic: str, message: Any) -> None:
        """Executor thread: validate, store, and hand a complete set to the worker."""
        plain = to_plain(message)
        with self._lock:
            now = self.now_s()
            reason = self.runtime.offer(topic, plain, now)
            job, notes = self.runtime.ready(now)
        for note in ([reason] if reason else []) + notes:
            self.get_logger().warning(f'input rejected: {note}', throttle_duration_sec=5.0)
        if job is not None:
            self._jobs.put(job)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate changes now; they are applied before the next solve."""
        changes = {p.name: p.value for p in params}
        try:
            with self._lock:
                merged = {**self._values(), **self._pending, **changes}
            params_of(merged)
            if 'vehicle_config' in changes:
                load_vehicle(str(changes['vehicle_config']) or None)
            low, high = MAX_INPUT_AGE_RANGE
            if not low <= float(merged['max_input_age_s']) <= high:
                raise ConfigError(f'max_input_age_s = {merged["max_input_age_s"]!r} is outside '
                                  f'[{low:g}, {high:g}] s')
        except (HevEmsError, TypeError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        with self._lock:
            self._pending.update(changes)
        return SetParametersResult(successful=True)

    def _apply_pending(self) -> None:
        with self._lock:
            changes, self._pending = self._pending, {}
            if not changes:
                return
            values = {**self._values(), **changes}
            if {'vehicle_config', 'strategy'} & set(changes):
                self.runtime = self._build(values)
            else:
                self.runtime.supervisor.set_params(params_of(values))
                self.runtime.set_max_input_age(float(values['max_input_age_s']))
        self.get_logger().info(f'parameters applied: {sorted(changes)}')

    def _work(self) -> None:
        """Worker thread: one supervisor step per complete input set."""
        while (job := self._jobs.get()) is not None:
            try:
                self._apply_pending()
                outputs = self.runtime.step(job, self.now_s())
            except Exception:  # a bug must not stop the node for good; it is logged in full
                self.get_logger().error('supervisor step failed:\n' + traceback.format_exc())
                outputs = [('/diagnostics', msgs.diagnostics(
                    self.now_s(), 'error', 'internal error (see the node log)',
                    {'input_stamp': f'{job.battery_stamp_s:.9f}', 'error': 'internal error'}))]
            for topic, plain in outputs:
                self._pubs[topic].publish(to_ros(plain, msgs.TOPIC_TYPES[topic]))

    def destroy_node(self) -> None:
        """Stop the worker, then the node."""
        self._jobs.put(None)
        self._worker.join(timeout=10.0)
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``hev_ems_supervisor`` (also ``ros2 run hev_ems hev_ems_supervisor``)."""
    node = create_node(SupervisorNode, NODE_NAME, argv)
    if node is None:
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
