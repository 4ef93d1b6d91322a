"""Fault scenarios over loopback DDS, every node in its own process (tests, bench/faults.py).

Each scenario starts the processes it needs, injects one fault and returns what it measured as
a JSON-ready dict; ``test/ros/test_faults.py`` asserts the properties and ``bench/faults.py``
prints the numbers. The processes share this process's ROS_DOMAIN_ID (private per test run)
and discovery stays on loopback. They talk over UDP only (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``):
a SIGKILLed process leaves no shared-memory ports behind for the next one to trip over.
Cycles are short slices of the NEDC's extra-urban part (the engine is needed there), run at a
multiple of real time, so the whole suite takes tens of seconds.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from hev_ems.ros import env

env.configure(private_domain=True)
os.environ.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402

from hev_ems import messages as msgs  # noqa: E402
from hev_ems.errors import HevEmsError  # noqa: E402
from hev_ems.powertrain.config import load_vehicle  # noqa: E402
from hev_ems.powertrain.cycles import nedc  # noqa: E402
from hev_ems.powertrain.model import step_maps  # noqa: E402
from hev_ems.ros.convert import message_class, to_plain, to_ros  # noqa: E402
from hev_ems.ros.entry import spin_in_background  # noqa: E402

SLICE_START = 780  # the NEDC's extra-urban part: up to 120 km/h
WAIT_S = 30.0


class FaultError(HevEmsError, RuntimeError):
    """A scenario could not run (a process did not start or a wait timed out)."""


def write_cycle(path: Path, steps: int, start: int = SLICE_START) -> Path:
    """A CSV slice of the NEDC (time_s, speed_m_s, gear) for the bus's ``cycle`` parameter."""
    cycle = nedc().window(start, start + steps)
    assert cycle.gear is not None
    rows = ['time_s,speed_m_s,gear']
    for k, v in enumerate(cycle.speed_m_s):
        gear = int(cycle.gear[min(k, cycle.steps - 1)])
        rows.append(f'{k * cycle.time_step_s:g},{float(v)!r},{gear}')
    path.write_text('\n'.join(rows) + '\n', encoding='utf-8')
    return path


# --- processes ---------------------------------------------------------------------------------
_STARTED: list[Proc] = []


class Proc:
    """A node process with its log file (killed when its harness ends, if still running)."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log_path = log
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open('wb') as out:
            self.popen = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT,
                                          env={**os.environ, 'PYTHONUNBUFFERED': '1'})
        self.pid = self.popen.pid
        _STARTED.append(self)

    def kill(self) -> None:
        """SIGKILL: no clean-up at all."""
        self.popen.send_signal(signal.SIGKILL)
        self.popen.wait(timeout=10.0)

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 15.0) -> int:
        """Send a signal and wait; returns the exit status (SIGKILL after the timeout)."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        return int(self.popen.returncode)

    def wait(self, timeout_s: float) -> int:
        """Wait for the process to end; returns its exit status."""
        try:
            return int(self.popen.wait(timeout=timeout_s))
        except subprocess.TimeoutExpired as err:
            self.stop(signal.SIGKILL)
            raise FaultError(f'{self.log_path.name}: still running after {timeout_s:g} s') from err

    def log(self) -> str:
        """What the process printed so far."""
        return self.log_path.read_text(errors='replace')

    def rss_kb(self) -> int:
        """Resident memory [kB] (Linux /proc)."""
        for line in Path(f'/proc/{self.pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
        return 0


def _ros_args(params: dict[str, Any]) -> list[str]:
    out = ['--ros-args']
    for name, value in params.items():
        text = ('true' if value else 'false') if isinstance(value, bool) else str(value)
        out += ['-r' if name.startswith('__') else '-p', f'{name}:={text}']  # __node: a remap
    return out


def supervisor(workdir: Path, name: str, **params: Any) -> Proc:
    """Start ``hev_ems_supervisor`` (simulated time unless told otherwise)."""
    params = {'use_sim_time': True, **params}
    return Proc([sys.executable, '-m', 'hev_ems.ros.supervisor_node', *_ros_args(params)],
                workdir / f'{name}.log')


def bus(workdir: Path, name: str, **params: Any) -> tuple[Proc, Path]:
    """Start ``hev_ems_vehicle_sim``; returns the process and its result file."""
    result = workdir / f'{name}.json'
    params = {'result_file': str(result), 'startup_timeout_s': WAIT_S, **params}
    return (Proc([sys.executable, '-m', 'hev_ems.ros.vehicle_sim', *_ros_args(params)],
                 workdir / f'{name}.log'), result)


def result_of(path: Path) -> dict[str, Any]:
    """The bus's summary (its result file)."""
    if not path.exists():
        raise FaultError(f'no result file {path}')
    return dict(json.loads(path.read_text(encoding='utf-8')))


# --- the harness node (this process) -----------------------------------------------------------
class Harness(Node):
    """Watches /diagnostics, publishes inputs, sets the supervisor's parameters."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('hev_ems_fault_harness', **kwargs)
        self.lock = threading.Lock()
        self.steps: list[tuple[float, dict[str, str]]] = []
        self.heartbeats: list[tuple[float, dict[str, str]]] = []
        self.create_subscription(message_class(msgs.TOPIC_TYPES['/diagnostics']), '/diagnostics',
                                 self._on_diagnostics, QoSProfile(depth=1000))
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pubs = {t: self.create_publisher(message_class(msgs.TOPIC_TYPES[t]), t, qos)
                     for t in msgs.INPUT_TOPICS if t != '/clock'}
        self.set_client = self.create_client(SetParameters,
                                             '/hev_ems_supervisor/set_parameters')

    def _on_diagnostics(self, message: Any) -> None:
        plain = to_plain(message)
        values = msgs.diagnostic_values(plain)
        for status in plain['status']:
            if status['name'] == msgs.DIAGNOSTIC_NAME:
                values['_level'] = str(status['level'])
        values['_received_s'] = repr(time.time())
        with self.lock:
            (self.heartbeats if 'heartbeat' in values else self.steps).append(
                (time.monotonic(), values))

    def answers(self) -> int:
        """Step answers received so far."""
        with self.lock:
            return len(self.steps)

    def step_values(self) -> list[dict[str, str]]:
        """Every step answer's key/values, in arrival order."""
        with self.lock:
            return [v for _, v in self.steps]

    def subscribed(self) -> bool:
        """Whether a supervisor subscribes to every input."""
        return all(p.get_subscription_count() > 0 for p in self.pubs.values())

    def send(self, topic: str, plain: dict[str, Any]) -> None:
        """Publish one input."""
        self.pubs[topic].publish(to_ros(plain, msgs.TOPIC_TYPES[topic]))

    def set_parameters(self, params: list[Parameter], timeout_s: float = 10.0) -> Any:
        """Call the supervisor's set_parameters service; returns the first result."""
        if not self.set_client.wait_for_service(timeout_sec=timeout_s):
            raise FaultError('no /hev_ems_supervisor/set_parameters service')
        request = SetParameters.Request(parameters=[p.to_parameter_msg() for p in params])
        future = self.set_client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout_s):
            raise FaultError('set_parameters did not answer')
        return future.result().results[0]


@contextlib.contextmanager
def harness() -> Iterator[Harness]:
    """A harness node on its own rclpy context, spinning in the background."""
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Harness(context=context)
    executor, _ = spin_in_background(node, context=context)
    first = len(_STARTED)
    try:
        yield node
    finally:
        for proc in _STARTED[first:]:  # a failed scenario leaves no process behind
            proc.stop(signal.SIGKILL, timeout_s=5.0)
        del _STARTED[first:]
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Wait for a condition; returns the monotonic time it held. Raises FaultError on timeout."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise FaultError(f'timed out after {timeout_s:g} s waiting for {what}')
        time.sleep(0.005)
    return time.monotonic()


def _log_time(log: str, text: str) -> float:
    """The wall time [s] of the first ROS log line containing ``text``."""
    for line in log.splitlines():
        if text in line:
            return float(line.split('] [')[1].rstrip(']').split(']')[0])
    raise FaultError(f'no log line with {text!r}')


def _more_than(h: Harness, count: int) -> Callable[[], bool]:
    return lambda: h.answers() > count


def _outage_at(summary: dict[str, Any], step: int) -> dict[str, int]:
    """The bus outage that covers ``step`` (or the longest)."""
    outages = summary['outages']
    if not outages:
        raise FaultError('the bus reported no outage')
    for o in outages:
        end = o['answered_step'] if o['answered_step'] >= 0 else summary['steps']
        if o['first_missed_step'] <= step < end:
            return dict(o)
    return dict(max(outages, key=lambda o: o['missed_steps']))


# --- the scenarios -----------------------------------------------------------------------------
def supervisor_restart(workdir: Path, steps: int = 90, rate: float = 10.0,
                       kill_after: int = 10) -> dict[str, Any]:
    """SIGKILL the supervisor mid-drive and start a new one; the bus keeps driving."""
    started = time.monotonic()
    cycle = write_cycle(workdir / 'restart.csv', steps)
    with harness() as h:
        sup = supervisor(workdir, 'sup-restart-1')
        sim, result = bus(workdir, 'bus-restart', cycle=str(cycle), lockstep=False,
                          real_time_factor=rate)  # it waits for the supervisor
        wait_until(lambda: h.answers() >= kill_after, WAIT_S, f'{kill_after} answers')
        killed_at = time.monotonic()
        killed_step = int(float(h.step_values()[-1]['input_stamp']))
        sup.kill()
        matched = h.pubs['horizon/velocity'].get_subscription_count()
        sup2 = supervisor(workdir, 'sup-restart-2')
        before = h.answers()
        # Discovery as a third node in the graph sees it: the new supervisor's subscriptions
        # match (the bus's own count can rise early: it is only reported, in its outage).
        found = wait_until(lambda: h.pubs['horizon/velocity'].get_subscription_count() > matched,
                           WAIT_S, 'the restarted supervisor to subscribe')
        first = wait_until(lambda: h.answers() > before, WAIT_S, 'the restarted supervisor')
        rc = sim.wait(WAIT_S + steps / rate)
        sup_rc = sup2.stop(signal.SIGTERM)
    summary = result_of(result)
    log = sup2.log()
    first_set_s = _log_time(log, 'first complete input set received')
    answered_s = _log_time(log, 'first answer published')
    outage = _outage_at(summary, killed_step + 1)
    return {
        'scenario': 'supervisor SIGKILL + restart', 'steps': summary['steps'],
        'bus_exit': rc, 'restarted_supervisor_exit': sup_rc, 'killed_after_step': killed_step,
        'missed_steps_total': summary['missed_deadlines'], 'outage': outage,
        'outage_missed_steps': outage['missed_steps'],
        # The supervisor's side: from its first complete input set (DDS has connected the bus
        # to it) to its first answer, in bus steps.
        'steps_from_discovery_to_answer': math.ceil((answered_s - first_set_s) * rate),
        # DDS discovery as a third node sees it (the new supervisor's subscriptions matched):
        # the rest is the middleware telling the supervisor about the bus (SPDP announcements).
        'steps_from_dds_match_to_answer': math.ceil((first - found) * rate),
        'bus_steps_from_its_discovery_to_answer': (
            outage['answered_step'] - outage['discovered_step']
            if outage['discovered_step'] >= 0 else -1),
        'recovery_s': first - killed_at, 'held_steps': summary['held_steps'],
        'default_steps': summary['default_steps'], 'unmet_energy_j': summary['unmet_energy_j'],
        'duration_s': time.monotonic() - started,
    }


def bus_restart(workdir: Path, steps: int = 160, rate: float = 20.0,
                kill_after: int = 20) -> dict[str, Any]:
    """SIGKILL the bus mid-drive, start a new one from another battery state."""
    started = time.monotonic()
    cycle = write_cycle(workdir / 'bus-restart.csv', steps)
    short = write_cycle(workdir / 'bus-restart-2.csv', 40)
    with harness() as h:
        sup = supervisor(workdir, 'sup-bus-restart')
        sim1, _ = bus(workdir, 'bus-1', cycle=str(cycle), lockstep=False, real_time_factor=rate)
        wait_until(lambda: h.answers() >= kill_after, WAIT_S, f'{kill_after} answers')
        last_stamp = float(h.step_values()[-1]['input_stamp'])
        sim1.kill()
        before = h.answers()
        restarted = time.monotonic()
        sim2, result = bus(workdir, 'bus-2', cycle=str(short), initial_energy_frac=0.6,
                           step_timeout_s=1.0)
        first = wait_until(lambda: h.answers() > before, WAIT_S, 'an answer to the new bus')
        rc = sim2.wait(WAIT_S + 40.0)
        after = h.step_values()[before:]
        sup_rc = sup.stop(signal.SIGINT)
    summary = result_of(result)
    return {
        'scenario': 'bus SIGKILL + restart', 'bus_exit': rc, 'supervisor_exit': sup_rc,
        'last_stamp_before_s': last_stamp,
        'first_stamp_after_s': float(after[0]['input_stamp']) if after else -1.0,
        'resets_total': int(after[-1].get('resets_total', 0)) if after else 0,
        'last_reset': after[-1].get('last_reset', '') if after else '',
        'fallbacks_after': sum(v['fallback'] != 'none' for v in after),
        'answers_after': len(after), 'steps': summary['steps'],
        'missed_steps': summary['missed_deadlines'], 'unmet_energy_j': summary['unmet_energy_j'],
        'recovery_s': first - restarted, 'duration_s': time.monotonic() - started,
    }


def message_loss(workdir: Path, steps: int = 40, drop: float = 0.1,
                 seed: int = 3) -> dict[str, Any]:
    """Best-effort inputs with a fraction of them left out, lock-step with a short timeout."""
    started = time.monotonic()
    cycle = write_cycle(workdir / 'loss.csv', steps)
    with harness() as h:
        sup = supervisor(workdir, 'sup-loss', input_reliability='best_effort',
                         heartbeat_rate_hz=10.0)
        # This harness must hear every answer: both directions of discovery done first.
        wait_until(lambda: h.subscribed() and bool(h.heartbeats), WAIT_S, 'the supervisor')
        sim, result = bus(workdir, 'bus-loss', cycle=str(cycle), qos_reliability='best_effort',
                          drop_fraction=drop, seed=seed, step_timeout_s=0.15)
        rc = sim.wait(WAIT_S + steps * 0.3)
        time.sleep(0.3)
        answers = h.step_values()
        sup_rc = sup.stop(signal.SIGINT)
    summary = result_of(result)
    dropped = set(summary['dropped_input_steps'])
    answered = [round(float(v['input_stamp'])) for v in answers]
    return {
        'scenario': f'message loss ({drop:.0%} of the inputs dropped)', 'bus_exit': rc,
        'supervisor_exit': sup_rc, 'steps': summary['steps'],
        'steps_with_a_dropped_input': sorted(dropped), 'answered_steps': answered,
        'complete_steps': sorted(set(range(summary['steps'])) - dropped),
        'incomplete_steps_total': int(answers[-1].get('incomplete_steps_total', 0))
        if answers else 0,
        'missed_steps': summary['missed_deadlines'], 'unmet_energy_j': summary['unmet_energy_j'],
        'duration_s': time.monotonic() - started,
    }


def burst(workdir: Path, sets: int = 1000, rate_hz: float = 200.0) -> dict[str, Any]:
    """1000 input sets at 200 Hz to a supervisor on the wall clock; memory and consistency.

    Set n carries horizons of length 20 + n % 5 and a battery stamp t0 + n / rate_hz, so an
    answer tells which set its battery state came from and whether its horizons did too.
    """
    started = time.monotonic()
    vehicle = load_vehicle()
    maps = step_maps(vehicle, nedc())
    cap = vehicle.battery.energy_capacity_j
    with harness() as h:
        sup = supervisor(workdir, 'sup-burst', use_sim_time=False, horizon_steps=30,
                         input_sync_window_s=0.002)
        wait_until(h.subscribed, WAIT_S, 'the supervisor')
        time.sleep(0.5)
        rss = [sup.rss_kb()]
        t0 = time.time()
        period = 1.0 / rate_hz
        sent = t0 - period
        for n in range(sets):
            # A late set is not sent right behind the previous one: the step window (2 ms)
            # tells sets apart only if they are sent at least that far apart.
            delay = max(t0 + n * period, sent + 0.6 * period) - time.time()
            if delay > 0:
                time.sleep(delay)
            k = SLICE_START + n % 50
            sl = slice(k, k + 20 + n % 5)
            h.send('horizon/velocity', msgs.float_array(maps.speed_m_s[sl], 'speed_m_s'))
            h.send('horizon/gear', msgs.int_array(maps.gear[sl], 'gear'))
            h.send('horizon/power_request', msgs.float_array(maps.power_request_w[sl],
                                                             'power_request_w'))
            h.send('battery_state', msgs.battery_state(0.45 + 0.01 * (n % 5), t0 + n * period,
                                                       cap))
            sent = time.time()
            if n % 50 == 0:
                rss.append(sup.rss_kb())
        sent_s = time.time() - t0
        last = f'{t0 + (sets - 1) * period:.9f}'
        with contextlib.suppress(FaultError):
            wait_until(lambda: any(v['input_stamp'] == last for v in h.step_values()), 3.0,
                       'the answer to the last set')
        rss.append(sup.rss_kb())
        answers = h.step_values()
        sup_rc = sup.stop(signal.SIGINT)
    inconsistent = 0
    answered_sets = []
    for v in answers:
        n = round((float(v['input_stamp']) - t0) / period)
        answered_sets.append(n)
        inconsistent += int(v['horizon_steps']) != 20 + n % 5
    return {
        'scenario': f'burst of {sets} input sets at {rate_hz:g} Hz', 'supervisor_exit': sup_rc,
        'sent_in_s': sent_s, 'answered': len(answers), 'inconsistent_answers': inconsistent,
        'last_set_answered': any(v['input_stamp'] == last for v in answers),
        'newest_answered_set': max(answered_sets, default=-1),
        'last_answer_set': answered_sets[-1] if answered_sets else -1,
        'answers_in_order': answered_sets == sorted(answered_sets),
        'sets_replaced_total': int(answers[-1].get('sets_replaced_total', 0)) if answers else 0,
        'incomplete_steps_total': int(answers[-1].get('incomplete_steps_total', 0))
        if answers else 0,
        'rss_start_kb': rss[0], 'rss_max_kb': max(rss),
        'memory_growth_kb': max(rss) - rss[0], 'duration_s': time.monotonic() - started,
    }


def parameters_every_step(workdir: Path, steps: int = 40,
                          heartbeat_hz: float = 4.0) -> dict[str, Any]:
    """Change ``horizon_steps`` before every step (and a bad value every 10th); check each.

    The same supervisor first shows its heartbeat without inputs, and is stopped by SIGTERM.
    """
    from hev_ems.online.simulation import BusSimulator, PreviewParams
    from hev_ems.powertrain.cycles import load_cycle

    started = time.monotonic()
    cycle = write_cycle(workdir / 'params.csv', steps)
    vehicle = load_vehicle()
    sim = BusSimulator(vehicle=vehicle, cycle=load_cycle(str(cycle)),
                       initial_energy_j=0.5 * vehicle.battery.energy_capacity_j,
                       preview=PreviewParams(steps=60))
    wrong = refused = 0
    reasons: list[str] = []
    with harness() as h:
        sup = supervisor(workdir, 'sup-params', use_sim_time=False,
                         heartbeat_rate_hz=heartbeat_hz, max_input_age_s=0.5)
        wait_until(h.subscribed, WAIT_S, 'the supervisor')
        # Before any input: the heartbeat alone, STALE.
        wait_until(lambda: len(h.heartbeats) >= 5, WAIT_S, '5 heartbeats')
        with h.lock:
            silent = list(h.heartbeats)
        while not sim.done:
            k = sim.step
            horizon = 20 + 5 * (k % 3)
            if not h.set_parameters([Parameter('horizon_steps', value=horizon)]).successful:
                raise FaultError(f'horizon_steps = {horizon} refused')
            if k % 10 == 9:
                bad = h.set_parameters([Parameter('target_frac', value=0.95)])
                refused += not bad.successful
                reasons.append(bad.reason)
            before = h.answers()
            for topic, plain in sim.input_messages():
                if topic != '/clock':
                    h.send(topic, {**plain, 'header': msgs.header(0.0)}
                           if topic == 'battery_state' else plain)
            wait_until(_more_than(h, before), 10.0, f'the answer to step {k}')
            answer = h.step_values()[-1]
            wrong += int(answer['horizon_steps']) != min(horizon, 60, steps - k)
            sim.apply(answer['engine_on'] == 'true', float(answer['motor_power_w']))
        time.sleep(1.0)  # inputs stopped: the heartbeat goes STALE after max_input_age_s
        with h.lock:
            after = list(h.heartbeats)[-1][1]
        sup_rc = sup.stop(signal.SIGTERM)
    log = sup.log()
    times = np.array([t for t, _ in silent])
    return {
        'heartbeat_rate_hz': float((len(times) - 1) / (times[-1] - times[0])),
        'heartbeat_levels_without_inputs': sorted({v['_level'] for _, v in silent}),
        'heartbeat_after_inputs_stopped': {k: after[k] for k in ('_level', 'newest_input_age_s',
                                                                  'steps_total')},
        'clean_log': 'Traceback' not in log and 'terminate called' not in log,
        'scenario': 'a parameter change before every step', 'steps': sim.step,
        'supervisor_exit': sup_rc, 'answers_with_another_horizon': wrong,
        'bad_values_refused': refused, 'bad_values_sent': steps // 10,
        'refusal_reason': reasons[0] if reasons else '', 'unmet_energy_j': sim.unmet_energy_j,
        'duration_s': time.monotonic() - started,
    }


def heartbeat_rate(workdir: Path, seconds: float = 3.0, rate_hz: float = 1.0) -> dict[str, Any]:
    """A supervisor with no inputs at all: the heartbeat's rate and level."""
    started = time.monotonic()
    with harness() as h:
        sup = supervisor(workdir, 'sup-heartbeat', heartbeat_rate_hz=rate_hz)
        wait_until(lambda: len(h.heartbeats) >= 1, WAIT_S, 'a heartbeat')
        time.sleep(seconds)
        with h.lock:
            beats = list(h.heartbeats)
        sup_rc = sup.stop(signal.SIGTERM)
    times = np.array([t for t, _ in beats])
    log = sup.log()
    return {
        'scenario': 'heartbeat without inputs', 'supervisor_exit': sup_rc,
        'clean_log': 'Traceback' not in log and 'terminate called' not in log,
        'heartbeats': len(beats),
        'rate_hz': float((len(times) - 1) / (times[-1] - times[0])) if len(times) > 1 else 0.0,
        'levels': sorted({v['_level'] for _, v in beats}),
        'states': sorted({v.get('state', '') for _, v in beats}),
        'duration_s': time.monotonic() - started,
    }


def bag_vehicle_file(bag: Path, workdir: Path) -> Path:
    """The vehicle a bag recorded, as a file for a supervisor's ``vehicle_config``.

    A played bag should meet a supervisor of its own car: the committed bags drive the
    paper-style car, and the default car's first solves (its tables) are slower, which at 20x
    real time cost answered steps.
    """
    from hev_ems.bag import BagReader
    from hev_ems.bag.recorder import METADATA_NAME
    from hev_ems.online.closed_loop import DriveSetup

    setup = DriveSetup.from_metadata(BagReader(bag).metadata()[METADATA_NAME])
    path = workdir / f'{bag.stem}-vehicle.yaml'
    path.write_text(json.dumps(setup.vehicle.to_dict()), encoding='utf-8')  # JSON is YAML
    return path


def bag_loop(workdir: Path, bag: Path, loops: int = 2, rate: float = 20.0) -> dict[str, Any]:
    """``hev-ems play --loop`` against a supervisor of the bag's car: /clock jumps back."""
    started = time.monotonic()
    with harness() as h:
        # Steps come 1 / rate apart: the step window must be shorter (see inputs.py, rule 5).
        sup = supervisor(workdir, 'sup-loop', input_sync_window_s=0.01,
                         vehicle_config=str(bag_vehicle_file(bag, workdir)))
        wait_until(h.subscribed, WAIT_S, 'the supervisor')
        play = Proc([sys.executable, '-m', 'hev_ems.cli', 'play', str(bag), '--rate', f'{rate:g}',
                     '--loop', str(loops)], workdir / 'play-loop.log')
        rc = play.wait(WAIT_S + 300.0 / rate)
        time.sleep(0.2)
        answers = h.step_values()
        sup_rc = sup.stop(signal.SIGINT)
    log = sup.log()
    return {
        'scenario': f'bag played with --loop {loops} (/clock jumps back)', 'play_exit': rc,
        'play_output': play.log().strip().splitlines()[-1:],
        'supervisor_exit': sup_rc, 'answers': len(answers),
        'clock_jumps_total': int(answers[-1].get('clock_jumps_total', 0)) if answers else 0,
        'resets_total': int(answers[-1].get('resets_total', 0)) if answers else 0,
        'jump_log_lines': log.count('clock jumped back'),
        'duration_s': time.monotonic() - started,
    }


SCENARIOS: dict[str, Callable[[Path], dict[str, Any]]] = {
    'supervisor_restart': supervisor_restart,
    'bus_restart': bus_restart,
    'message_loss': message_loss,
    'burst': burst,
    'parameters': parameters_every_step,
}
