"""ROS 2 managed node ``hev_ems_supervisor``: a thin lifecycle shell around the runtime.

Subscriptions (relative names, remappable): ``horizon/velocity`` (Float64MultiArray, m/s),
``horizon/gear`` (Int32MultiArray), ``horizon/power_request`` (Float64MultiArray, W),
``battery_state`` (BatteryState: energy = percentage x capacity). Publications: ``engine_on``
(Bool), ``motor_power`` (Float64, W), ``plan/battery_energy`` (Float64MultiArray, J, H+1
values), ``/diagnostics`` (DiagnosticArray: one message per step, and a heartbeat).

Lifecycle (rclpy.lifecycle, the standard ``~/get_state``, ``~/change_state``, ... services):
configure loads the vehicle and the parameters, builds and warms the solver and creates the
topics; activate takes inputs and publishes setpoints; deactivate stops both and says so in the
heartbeat; cleanup drops the topics and the solver; shutdown ends the process (exit 0). A
transition that is not valid in the current state is refused (``success: false``, logged).
``autostart`` (default true) configures and activates at start-up; a stop signal meanwhile stops
the node. The heartbeat runs on the steady clock in every state.

The bus states its battery capacity in ``BatteryState.location`` (:func:`hev_ems.messages.
battery_state`); a battery state whose capacity differs from this node's vehicle is rejected
(counted, logged once as an error): the two processes would be driving different vehicles.

When a step runs is decided by :class:`hev_ems.online.inputs.InputAssembler`; resets (clock
jumps, a restarted bus) by :class:`hev_ems.online.runtime.SupervisorRuntime`. Callbacks only
validate and store; the solve runs on a worker thread fed by a queue of at most
``JOB_QUEUE_DEPTH`` complete sets: when it is full the oldest set is dropped (counted), so the
newest set always gets its answer, a short stall of the solver loses nothing, and a burst
cannot grow memory.
"""

from __future__ import annotations

import collections
import math
import sys
import threading
import time
import traceback
from collections.abc import Sequence
from typing import Any

from hev_ems.ros import env

env.configure()

import numpy as np  # noqa: E402
from rcl_interfaces.msg import SetParametersResult  # noqa: E402
from rclpy.clock import Clock, ClockType, JumpThreshold, TimeJump  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402

from hev_ems import messages as msgs  # noqa: E402
from hev_ems.errors import ConfigError, HevEmsError  # noqa: E402
from hev_ems.online.inputs import Kind  # noqa: E402
from hev_ems.online.runtime import Job, SupervisorRuntime  # noqa: E402
from hev_ems.online.strategies import make_runtime  # noqa: E402
from hev_ems.online.supervisor import Horizon  # noqa: E402
from hev_ems.powertrain.config import load_vehicle  # noqa: E402
from hev_ems.ros import params as rp  # noqa: E402
from hev_ems.ros.convert import message_class, to_plain, to_ros  # noqa: E402
from hev_ems.ros.entry import (  # noqa: E402
    StopRequested,
    close,
    create_node,
    deferred_stop,
    failure,
    spin_in_background,
)

NODE_NAME = rp.NODE_NAME
QOS = rp.qos('reliable', 10)
INPUTS = ('horizon/velocity', 'horizon/gear', 'horizon/power_request', 'battery_state')
JOB_QUEUE_DEPTH = 3
SETPOINTS = tuple(t for t in msgs.OUTPUT_TOPICS if t != '/diagnostics')
params_of = rp.params_of
#: After the shutdown transition, time for the change_state answer to reach its caller [s].
SHUTDOWN_LINGER_S = 0.2


class SupervisorNode(LifecycleNode):
    """The supervisor node; what is worth testing lives in the runtime it wraps."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        # rclpy raises "Transition is not registered" (in the executor) for a transition that is
        # not valid in the current state; refuse it instead, as the lifecycle service means to.
        service = self._service_change_state
        service.callback = self._guard_transition(service.callback)
        defaults = rp.defaults()
        for name, value in defaults.items():
            self.declare_parameter(name, value, rp.descriptor(name))
        # The descriptors check ranges and types only: the choices (QoS reliability, the core's
        # modes) are checked here, so a bad value at start-up fails instead of being replaced;
        # the vehicle file too, also when a manager configures the node later (no autostart).
        start = self._values()
        rp.validate(start, {'vehicle_config': start['vehicle_config']})
        #: Overrides that name no parameter of this node (warned once, then ignored by ROS).
        self.unknown_parameters = rp.unknown_overrides(
            getattr(self, '_parameter_overrides', {}), defaults)
        if self.unknown_parameters:
            self.get_logger().warning(
                f'ignoring {self.unknown_parameters}: not parameters of {NODE_NAME} (misspelt?); '
                f'its parameters: {sorted(defaults)}')
        self._lock = threading.Lock()
        self._cv = threading.Condition(self._lock)
        self._pending: dict[str, Any] = {}
        #: The parameter values the runtime was built and set with (a change that could not
        #: be applied is not among them, though ROS stores it).
        self._applied: dict[str, Any] = {}
        self._jobs: collections.deque[Job] = collections.deque()
        self._worker: threading.Thread | None = None
        self._running = False
        self.runtime: SupervisorRuntime | None = None
        self.state = 'unconfigured'
        self._newest_input: float | None = None  # steady clock
        self._first_set = True
        self._first_answer = True
        self._subs: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._capacity_logged = False
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        values = self._values()
        # Made here, not at configure: the heartbeat runs in every state (configure gives it the
        # output QoS then in force).
        self._diagnostics = self._publisher('/diagnostics', rp.qos_of(values, 'output'))
        self._heartbeat = self.create_timer(1.0 / float(values['heartbeat_rate_hz']),
                                            self.publish_heartbeat,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._jump = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=False), post_callback=self._on_jump)
        self.configure_error = ''
        if values['autostart']:
            # rclpy turns an exception in a transition callback into ERROR: hold a Ctrl-C back
            # (it is raised after the block) so that it stops the node instead of being lost.
            with deferred_stop():
                configured = self.trigger_configure() == TransitionCallbackReturn.SUCCESS
                if configured:
                    self.trigger_activate()
            if not configured:
                raise ConfigError(self.configure_error or 'configure failed')

    def _guard_transition(self, handle: Any) -> Any:
        """The change_state service callback, refusing a transition invalid in this state."""
        def change_state(request: Any, response: Any) -> Any:
            transition = request.transition
            allowed = {t[0]: t[1] for t in self._state_machine.available_transitions}
            valid = (transition.label in allowed.values() if transition.label
                     else transition.id in allowed)
            if not valid:
                named = repr(transition.label) if transition.label else f'id {transition.id}'
                self.get_logger().error(
                    f'refused lifecycle transition {named}: not valid in state '
                    f'{self._state_machine.current_state[1]!r}; valid here: '
                    + ', '.join(f'{label} ({tid})' for tid, label in sorted(allowed.items())))
                response.success = False
                return response
            return handle(request, response)
        return change_state

    @property
    def finalized(self) -> bool:
        """Whether the lifecycle shutdown transition has completed (the node is done)."""
        return bool(self._state_machine.current_state[1] == 'finalized')

    # --- lifecycle --------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the vehicle and parameters, build and warm the solver, create the topics."""
        try:
            applied = self._values()
            runtime = self._build(applied)
        except HevEmsError as err:
            self.configure_error = str(err)
            self.get_logger().error(f'configure failed: {err}')
            return TransitionCallbackReturn.FAILURE
        values = self._values()
        out_qos, in_qos = rp.qos_of(values, 'output'), rp.qos_of(values, 'input')
        with self._lock:
            self.runtime, self._applied = runtime, applied
            self._pubs = {t: self._publisher(t, out_qos) for t in SETPOINTS}
            if self._diagnostics.qos_profile != out_qos:
                # Only on a change: a subscriber matched to the old one (a waiting bus) would
                # miss the heartbeats sent before it matched the new one (e.g. on activation).
                self.destroy_publisher(self._diagnostics)
                self._diagnostics = self._publisher('/diagnostics', out_qos)
            self._pubs['/diagnostics'] = self._diagnostics
        self._subs = [self.create_subscription(message_class(msgs.TOPIC_TYPES[t]), t,
                                               self._callback(t), in_qos) for t in INPUTS]
        self._running = True
        self._worker = threading.Thread(target=self._work, name='tblp-worker', daemon=True)
        self._worker.start()
        self._capacity_logged = False
        self.state = 'inactive'
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Take inputs and publish setpoints."""
        self.state = 'active'
        self.get_logger().info('active: taking inputs, publishing setpoints')
        self.publish_heartbeat()  # says so at once (a waiting bus learns it is back)
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop taking inputs and publishing setpoints; the heartbeat says so at once."""
        self.get_logger().info('inactive: no longer taking inputs or publishing setpoints')
        with self._lock:
            self.state = 'inactive'
            self._jobs.clear()
            if self.runtime is not None:
                self.runtime.assembler.clear()
        self.publish_heartbeat()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the topics, the worker and the solver."""
        self._teardown()
        self.state = 'unconfigured'
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop everything (from any state)."""
        self._teardown()
        self.state = 'finalized'
        return TransitionCallbackReturn.SUCCESS

    def _teardown(self) -> None:
        self._stop_worker()
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        with self._lock:
            for topic, pub in self._pubs.items():
                if topic != '/diagnostics':
                    self.destroy_publisher(pub)
            self._pubs = {}
            self.runtime = None

    def _stop_worker(self) -> None:
        with self._cv:
            self._running = False
            self._cv.notify_all()
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(timeout=10.0)
        self._worker = None

    # --- set-up -----------------------------------------------------------------------------
    def _values(self) -> dict[str, Any]:
        return {p.name: p.value for p in self._parameters.values()}

    def _publisher(self, topic: str, qos: QoSProfile) -> Any:
        return self.create_publisher(message_class(msgs.TOPIC_TYPES[topic]), topic, qos)

    def _build(self, values: dict[str, Any]) -> SupervisorRuntime:
        vehicle = load_vehicle(str(values['vehicle_config']) or None)
        runtime = make_runtime(vehicle, params_of(values), float(values['max_input_age_s']))
        runtime.assembler.sync_window_s = float(values['input_sync_window_s'])
        # Warm the solver (imports, the backend, caches) on a short cruise, then forget it.
        n = 10
        runtime.supervisor.step(Horizon(
            speed_m_s=np.full(n, 10.0), gear=np.full(n, 3), power_request_w=np.full(n, 5e3),
            battery_energy_j=0.5 * vehicle.battery.energy_capacity_j))
        runtime.supervisor.reset()
        return runtime

    def now_s(self) -> float:
        """ROS time [s] (simulated time with use_sim_time; 0 until the first /clock)."""
        return self.get_clock().now().nanoseconds * 1e-9

    # --- inputs, clock, heartbeat (executor thread) -----------------------------------------
    def _callback(self, topic: str) -> Any:
        return lambda message, info: self._offer(topic, message, info)

    def _offer(self, topic: str, message: Any, info: Any) -> None:
        """Validate, store, and put a complete set in the worker's slot."""
        plain = to_plain(message)
        sent = info.get('source_timestamp', 0) * 1e-9 if isinstance(info, dict) else None
        with self._cv:
            self._newest_input = time.monotonic()
            if self.state != 'active' or self.runtime is None:
                return
            now = self.now_s()
            mismatch = (self._capacity_mismatch(self.runtime, plain)
                        if topic == 'battery_state' else None)
            reason = mismatch or self.runtime.offer(topic, plain, now, sent)
            job, notes = self.runtime.ready(now)
            first = job is not None and self._first_set
            if job is not None:
                self._first_set = False
                if len(self._jobs) >= JOB_QUEUE_DEPTH:
                    self._jobs.popleft()
                    self.runtime.sets_replaced += 1
                self._jobs.append(job)
                self._cv.notify_all()
        if first:
            self.get_logger().info('first complete input set received')
        if mismatch is not None:
            if not self._capacity_logged:
                self._capacity_logged = True
                self.get_logger().error(f'input rejected: {mismatch}; every such battery state '
                                        'is rejected (counted in /diagnostics)')
            reason = None
        for note in ([reason] if reason else []) + notes:
            self.get_logger().warning(f'input rejected: {note}', throttle_duration_sec=5.0)

    @staticmethod
    def _capacity_mismatch(runtime: SupervisorRuntime, plain: Any) -> str | None:
        """A rejection (counted) if the bus states a battery capacity other than this vehicle's.

        A BatteryState that states no capacity (another source) passes.
        """
        stated = msgs.stated_capacity_j(plain)
        own = runtime.assembler.capacity_j
        if stated is None or math.isclose(stated, own, rel_tol=1e-5):
            return None
        return runtime.assembler.reject(
            Kind.BATTERY, 'capacity mismatch',
            f'location says {stated:.6g} J, this vehicle (vehicle_config) has {own:.6g} J')

    def _on_jump(self, jump: TimeJump) -> None:
        """The ROS clock jumped backwards: reset the runtime, count it, log it once."""
        to_s = self.now_s()
        with self._lock:
            if self.runtime is None:
                return
            # Everything pending goes: a piece of the new timeline taken before its /clock costs
            # that one step (counted), a piece of the old one can never be mixed in.
            line = self.runtime.clock_jumped(to_s - jump.delta.nanoseconds * 1e-9, to_s)
            self._jobs.clear()
        self.get_logger().warning(f'{line}: plan, price hint and pending inputs discarded')

    def publish_heartbeat(self) -> None:
        """The periodic /diagnostics status (also when no inputs arrive)."""
        with self._lock:
            age = None if self._newest_input is None else time.monotonic() - self._newest_input
            if self.runtime is not None:
                plain = self.runtime.heartbeat(self.now_s(), age, self.state)
            else:
                plain = msgs.diagnostics(self.now_s(), 'warn', f'{self.state}: not configured',
                                         {'heartbeat': True, 'state': self.state})
            # Under the lock: a configure in another thread may replace the publisher.
            self._diagnostics.publish(to_ros(plain, msgs.TOPIC_TYPES['/diagnostics']))

    # --- parameters -------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate changes now; they are applied before the next solve."""
        changes = {p.name: p.value for p in params}
        try:
            with self._lock:
                merged = {**self._values(), **self._pending, **changes}
            rp.validate(merged, changes)
        except (HevEmsError, TypeError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        with self._lock:
            self._pending.update(changes)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params: list[Parameter]) -> None:
        """Apply the heartbeat rate now; say when a configure-time parameter takes effect."""
        for p in params:
            if p.name == 'heartbeat_rate_hz':
                self._heartbeat.timer_period_ns = round(1e9 / float(p.value))
                self.get_logger().info(f'heartbeat_rate_hz = {p.value!r} applied')
            elif p.name in rp.AT_CONFIGURE and self.state != 'unconfigured':
                self.get_logger().info(f'{p.name} = {p.value!r} takes effect at the next '
                                       'configure (cleanup, then configure)')
            elif p.name == 'time_step_s' and self.state == 'active':
                # the bus checks the step against its own only when it starts
                self.get_logger().warning(
                    f'time_step_s = {p.value!r} s: the horizons must come at this step; a bus '
                    'that steps otherwise is not told (restart it with the same step)')

    def _apply_pending(self) -> list[tuple[str, dict[str, Any]]]:
        """Worker thread, before a solve (the lock is held).

        Returns the diagnostics to publish with the step: an error when the changes could not
        be applied (the vehicle file unreadable by now); the node then keeps its previous
        settings, so it still answers.
        """
        changes, self._pending = self._pending, {}
        changes = {k: v for k, v in changes.items()
                   if k not in rp.AT_CONFIGURE and k != 'heartbeat_rate_hz'}  # applied apart
        if not changes or self.runtime is None:
            return []
        values = {**self._applied, **changes}  # _applied holds every parameter (configure)
        try:
            if {'vehicle_config', 'strategy'} & set(changes):
                runtime = self._build(values)
                runtime.continue_counts(self.runtime, f'parameters changed: {sorted(changes)}')
                self.runtime = runtime
            else:
                self.runtime.supervisor.set_params(params_of(values))
                self.runtime.set_max_input_age(float(values['max_input_age_s']))
                self.runtime.assembler.sync_window_s = float(values['input_sync_window_s'])
        except Exception as err:  # noqa: BLE001 - the node keeps answering with what it has
            message = (f'parameters {sorted(changes)} not applied, the previous settings stay: '
                       f'{err}')
            self.get_logger().error(message)
            return [('/diagnostics', msgs.diagnostics(
                self.now_s(), 'error', message, {'error': 'parameters not applied'}))]
        self._applied = values
        self.get_logger().info(f'parameters applied: {sorted(changes)}')
        return []

    # --- the worker ---------------------------------------------------------------------------
    def _work(self) -> None:
        """Worker thread: one supervisor step for the newest complete input set."""
        while True:
            with self._cv:
                self._cv.wait_for(lambda: bool(self._jobs) or not self._running)
                if not self._running:
                    return
                job = self._jobs.popleft()
                notes = self._apply_pending()
                runtime = self.runtime
            if runtime is None:
                continue
            try:
                outputs = notes + runtime.step(job, self.now_s())
            except Exception:  # a bug must not stop the node for good; it is logged in full
                self.get_logger().error('supervisor step failed:\n' + traceback.format_exc())
                outputs = [('/diagnostics', msgs.diagnostics(
                    self.now_s(), 'error', 'internal error (see the node log)',
                    {'input_stamp': f'{job.battery_stamp_s:.9f}', 'error': 'internal error'}))]
            with self._lock:
                if self.state != 'active':
                    continue  # deactivated during the solve: no setpoints
                for topic, plain in outputs:
                    self._pubs[topic].publish(to_ros(plain, msgs.TOPIC_TYPES[topic]))
                first, self._first_answer = self._first_answer, False
            if first:
                self.get_logger().info('first answer published')

    def destroy_node(self) -> None:
        """Stop the worker, release the clock's jump callback and the timer, then the node."""
        self._stop_worker()
        self._jump.unregister()
        self.destroy_timer(self._heartbeat)
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``hev_ems_supervisor``.

    Spins until SIGINT or SIGTERM or the lifecycle shutdown transition (exit 0); exits 1 (one
    error line) if the executor thread died of an exception, 2 on a bad command line.
    """
    args = list(argv) if argv is not None else sys.argv
    try:
        node = create_node(SupervisorNode, NODE_NAME, args)
    except (KeyboardInterrupt, StopRequested):
        return 0
    if node is None:
        return 2
    executor = None
    try:
        for warning in rp.stray_params_files(args, node.get_fully_qualified_name()):
            node.get_logger().warning(warning)
        executor, thread = spin_in_background(node)
        while thread.is_alive() and not node.finalized:
            # Not thread.join(): on Python 3.11 a signal handler raising inside join() marks
            # the still-running thread as stopped, and the later join returns at once.
            time.sleep(0.1)
        if node.finalized:
            time.sleep(SHUTDOWN_LINGER_S)
    except (KeyboardInterrupt, StopRequested):
        pass
    finally:
        close(executor, node)
    line = failure(executor, NODE_NAME)
    if line is not None:
        print(line, file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
