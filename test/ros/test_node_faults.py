"""Faults of the supervisor node's shell: lifecycle misuse, start-up and shut-down, signals,
parameters and a bus that drives another vehicle. In process where that suffices; the exit codes
and the command line in a child process (loopback DDS, the domain of test/conftest.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from test_lifecycle import WAIT_S, call, wait

from hev_ems import messages as msgs
from hev_ems.errors import ConfigError
from hev_ems.ros import entry
from hev_ems.ros import params as rp
from hev_ems.ros.convert import message_class, to_ros
from hev_ems.ros.supervisor_node import SupervisorNode

pytestmark = pytest.mark.ros
SUPERVISOR = Path(sys.executable).parent / 'hev_ems_supervisor'
MISMATCH_KEY = 'rejected[battery_state: capacity mismatch]'


def get_state(node: Node, name: str) -> str:
    """The lifecycle state; GetState is retried (a first request may race discovery)."""
    for _ in range(10):
        answer = call(node, GetState, f'{name}/get_state', GetState.Request(), timeout_s=2.0)
        if answer is not None:
            return str(answer.current_state.label)
    raise AssertionError(f'{name}/get_state never answered')


def change(node: Node, name: str, transition_id: int) -> Any:
    return call(node, ChangeState, f'{name}/change_state',
                ChangeState.Request(transition=Transition(id=transition_id)))


def child_env() -> dict[str, str]:
    env = os.environ.copy()
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return env


def supervisor(*ros_args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([str(SUPERVISOR), '--ros-args', *ros_args], env=child_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


class Lines:
    """Collects a child's stderr in a thread; ``wait_for`` a line containing a text."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            with self._cv:
                self.lines.append(line)
                self._cv.notify_all()

    def wait_for(self, text: str) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: any(text in ln for ln in self.lines), WAIT_S)

    def text(self) -> str:
        self._thread.join(timeout=WAIT_S)
        return ''.join(self.lines)


def errors(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith('hev_ems_supervisor: error:')]


@pytest.fixture
def stop_signals() -> Iterator[None]:
    """install_stop_signals() for one test; the pytest process's handlers come back after."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    entry.install_stop_signals()
    yield
    for signum, handler in saved.items():
        signal.signal(signum, handler)


def deliver(signum: int) -> None:
    os.kill(os.getpid(), signum)
    time.sleep(0.01)  # the handler runs in this (the main) thread, at the next bytecode


# --- 1: an invalid transition; an exception in the executor thread ------------------------------
@pytest.mark.usefixtures('ros')
def test_invalid_transition_is_refused_and_the_node_keeps_running() -> None:
    sup = SupervisorNode(parameter_overrides=[Parameter('autostart', value=False)])
    peer = Node('node_faults_peer')
    executor, thread = entry.spin_in_background(sup, peer)
    try:
        assert get_state(peer, '/hev_ems_supervisor') == 'unconfigured'
        for transition_id in (Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_CLEANUP,
                              Transition.TRANSITION_ACTIVE_SHUTDOWN):
            answer = change(peer, '/hev_ems_supervisor', transition_id)
            assert answer is not None and not answer.success, transition_id
        assert thread.is_alive() and executor.error is None
        assert get_state(peer, '/hev_ems_supervisor') == 'unconfigured'
    finally:
        executor.shutdown()
        peer.destroy_node()
        sup.destroy_node()


@pytest.mark.usefixtures('ros')
def test_an_exception_in_a_callback_is_kept_for_the_exit_code() -> None:
    node = Node('node_faults_boom')

    def boom() -> None:
        raise RuntimeError('boom in a callback')

    node.create_timer(0.01, boom)
    executor, thread = entry.spin_in_background(node)
    try:
        wait(lambda: not thread.is_alive())
        assert isinstance(executor.error, RuntimeError)
        line = entry.failure(executor, 'hev_ems_supervisor')
        assert line == ('hev_ems_supervisor: error: ROS executor thread stopped: RuntimeError: '
                        'boom in a callback')
    finally:
        executor.shutdown()
        node.destroy_node()


def test_main_exits_1_with_one_line_when_the_executor_thread_dies() -> None:
    script = ('import sys\n'
              'from hev_ems.ros import supervisor_node as sn\n'
              'def boom(self):\n'
              '    raise RuntimeError("boom in the heartbeat")\n'
              'sn.SupervisorNode.publish_heartbeat = boom\n'
              'sys.exit(sn.main(["sup", "--ros-args", "-p", "autostart:=false",\n'
              '                  "-p", "heartbeat_rate_hz:=20.0",\n'
              '                  "-r", "__node:=faults_boom"]))\n')
    proc = subprocess.run([sys.executable, '-c', script], env=child_env(), capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert errors(proc.stderr) == ['hev_ems_supervisor: error: ROS executor thread stopped: '
                                   'RuntimeError: boom in the heartbeat'], proc.stderr[-2000:]
    assert 'Traceback' not in proc.stderr


# --- 1 and 2 in the executable: a refused transition, then shutdown ends the process -------------
@pytest.mark.usefixtures('ros')
def test_shutdown_transition_ends_the_process_with_0() -> None:
    name = '/node_faults_lc'
    proc = supervisor('-p', 'autostart:=false', '-r', f'__node:={name[1:]}')
    peer = Node('node_faults_lc_peer')
    executor, _ = entry.spin_in_background(peer)
    try:
        assert get_state(peer, name) == 'unconfigured'
        answer = change(peer, name, Transition.TRANSITION_ACTIVATE)  # not from unconfigured
        assert answer is not None and not answer.success
        assert get_state(peer, name) == 'unconfigured'
        assert proc.poll() is None
        change(peer, name, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert proc.wait(timeout=WAIT_S) == 0
        stderr = proc.stderr.read() if proc.stderr else ''
        assert 'refused lifecycle transition id 3' in stderr
        assert 'Traceback' not in stderr
    finally:
        executor.shutdown()
        peer.destroy_node()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# --- 3: a missing or malformed --params-file ----------------------------------------------------
@pytest.mark.parametrize('content', [None, 'hev_ems_supervisor:\n  horizon_steps: 60\n'])
def test_bad_params_file_is_one_error_line_and_exit_2(tmp_path: Path,
                                                      content: str | None) -> None:
    path = tmp_path / 'params.yaml'
    if content is not None:
        path.write_text(content, encoding='utf-8')
    proc = subprocess.run([str(SUPERVISOR), '--ros-args', '--params-file', str(path)],
                          env=child_env(), capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = errors(proc.stderr)
    assert len(lines) == 1 and str(path) in lines[0], proc.stderr[-2000:]
    assert 'Traceback' not in proc.stderr


# --- 4 and 7: a params file for another node; two signals in a row ------------------------------
@pytest.mark.parametrize(('pattern', 'node', 'matches'), [
    ('hev_ems_supervisor', '/hev_ems_supervisor', True),
    ('/hev_ems_supervisor', '/hev_ems_supervisor', True),
    ('/**', '/ns/sup2', True),
    ('/**/hev_ems_supervisor', '/hev_ems_supervisor', True),
    ('/ns/*', '/ns/sup', True),
    ('supervisor', '/hev_ems_supervisor', False),
    ('hev_ems_supervisor', '/sup2', False),
])
def test_params_file_node_names(tmp_path: Path, pattern: str, node: str, matches: bool) -> None:
    path = tmp_path / 'p.yaml'
    path.write_text(f'{pattern}:\n  ros__parameters:\n    horizon_steps: 60\n', encoding='utf-8')
    args = ['prog', '--ros-args', '--params-file', str(path), '--', 'other']
    warnings = rp.stray_params_files(args, node)
    assert (warnings == []) == matches
    if not matches:
        assert str(path) in warnings[0] and node in warnings[0]


def test_params_file_for_another_node_warns_and_two_sigints_exit_0(tmp_path: Path) -> None:
    path = tmp_path / 'wrong.yaml'
    path.write_text('supervisor:\n  ros__parameters:\n    horizon_steps: 60\n', encoding='utf-8')
    proc = supervisor('-p', 'autostart:=false', '-r', '__node:=node_faults_sig',
                      '--params-file', str(path))
    lines = Lines(proc)
    try:
        assert lines.wait_for('holds no parameters for /node_faults_sig'), lines.text()
        proc.send_signal(signal.SIGINT)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=WAIT_S) == 0, lines.text()[-2000:]
        stderr = lines.text()
        assert str(path) in stderr and "['/supervisor']" in stderr
        assert 'terminate called' not in stderr and 'Traceback' not in stderr
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.usefixtures('stop_signals')
def test_a_second_stop_signal_is_ignored_once_shut_down_began() -> None:
    with pytest.raises(entry.StopRequested):
        deliver(signal.SIGINT)
    deliver(signal.SIGINT)  # must not raise: the shut-down is under way
    deliver(signal.SIGTERM)
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


# --- 5: reliability values at start-up and in qos() ---------------------------------------------
def test_bad_reliability_at_start_up_is_one_error_line_and_exit_2() -> None:
    proc = subprocess.run([str(SUPERVISOR), '--ros-args', '-p', 'output_reliability:=RELIABLE',
                           '-p', 'autostart:=false'], env=child_env(), capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = errors(proc.stderr)
    assert len(lines) == 1 and "output_reliability = 'RELIABLE'" in lines[0], proc.stderr
    with pytest.raises(ConfigError, match="input_reliability = 'RELIABLE'"):
        rp.qos('RELIABLE', 10, 'input_reliability')


# --- 6: the heartbeat rate at run time; configure-time parameters say so -------------------------
@pytest.mark.usefixtures('ros')
def test_heartbeat_rate_change_applies_at_once() -> None:
    sup = SupervisorNode(parameter_overrides=[Parameter('autostart', value=False)])
    try:
        result = sup.set_parameters([Parameter('heartbeat_rate_hz', value=20.0)])[0]
        assert result.successful
        assert sup._heartbeat.timer_period_ns == 50_000_000
    finally:
        sup.destroy_node()
    for name in rp.AT_CONFIGURE:
        assert 'next configure' in rp.DESCRIPTIONS[name], name


# --- 8: a stop signal during the autostart configure or activate ---------------------------------
@pytest.mark.usefixtures('ros', 'stop_signals')
@pytest.mark.parametrize('where', ['on_configure', 'on_activate'])
def test_stop_signal_during_autostart_stops_the_node(monkeypatch: pytest.MonkeyPatch,
                                                     where: str) -> None:
    original = getattr(SupervisorNode, where)
    made: list[SupervisorNode] = []

    def interrupted(self: SupervisorNode, state: Any) -> Any:
        made.append(self)
        deliver(signal.SIGINT)  # a Ctrl-C lands inside the transition callback
        return original(self, state)

    monkeypatch.setattr(SupervisorNode, where, interrupted)
    try:
        with pytest.raises(entry.StopRequested):
            SupervisorNode()
    finally:
        for node in made:
            node.destroy_node()


# --- 9: a bus stating another battery capacity ---------------------------------------------------
@pytest.mark.usefixtures('ros')
def test_battery_state_of_another_capacity_is_rejected_and_counted(capacity: float) -> None:
    sup = SupervisorNode(parameter_overrides=[Parameter('heartbeat_rate_hz', value=20.0)])
    peer = Node('node_faults_bus')
    beats: list[dict[str, str]] = []
    peer.create_subscription(message_class(msgs.TOPIC_TYPES['/diagnostics']), '/diagnostics',
                             lambda m: beats.append(msgs.diagnostic_values(m)), 100)
    pub = peer.create_publisher(message_class(msgs.TOPIC_TYPES['battery_state']),
                                'battery_state', 10)
    wrong = to_ros(msgs.battery_state(0.5, 0.0, 2.0 * capacity),
                   msgs.TOPIC_TYPES['battery_state'])
    executor, _ = entry.spin_in_background(sup, peer)
    try:
        def counted() -> bool:
            pub.publish(wrong)
            return any(int(b.get(MISMATCH_KEY, 0)) > 0 for b in beats[-5:])
        wait(counted)
        with sup._lock:
            assert sup.runtime is not None
            assert sup.runtime.assembler.accepted['battery_state'] == 0
        right = msgs.battery_state(0.5, 0.0, capacity)
        assert SupervisorNode._capacity_mismatch(sup.runtime, right) is None
        note = SupervisorNode._capacity_mismatch(sup.runtime, msgs.battery_state(
            0.5, 0.0, 2.0 * capacity))
        assert note is not None and f'{capacity:.6g}' in note and f'{2 * capacity:.6g}' in note
    finally:
        executor.shutdown()
        peer.destroy_node()
        sup.destroy_node()


# --- 10: /diagnostics follows the output QoS parameters at every configure ----------------------
@pytest.mark.usefixtures('ros')
def test_diagnostics_take_the_output_qos_at_every_configure() -> None:
    sup = SupervisorNode(parameter_overrides=[Parameter('autostart', value=False),
                                              Parameter('heartbeat_rate_hz', value=20.0)])
    peer = Node('node_faults_qos')
    beats: list[dict[str, str]] = []
    # Best effort matches a reliable publisher and a best-effort one.
    peer.create_subscription(message_class(msgs.TOPIC_TYPES['/diagnostics']), '/diagnostics',
                             lambda m: beats.append(msgs.diagnostic_values(m)),
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor, _ = entry.spin_in_background(sup, peer)

    def diagnostics_reliability() -> list[ReliabilityPolicy]:
        return [info.qos_profile.reliability
                for info in peer.get_publishers_info_by_topic('/diagnostics')
                if info.node_name == sup.get_name()]

    def beat_in(state: str) -> bool:
        return any(b.get('state') == state for b in beats[-3:])

    try:
        wait(lambda: beat_in('unconfigured'))  # the heartbeat before any configure
        for reliability, depth in (('best_effort', 3), ('reliable', 7)):
            results = sup.set_parameters([Parameter('output_reliability', value=reliability),
                                          Parameter('output_depth', value=depth)])
            assert all(r.successful for r in results), results
            assert sup.trigger_configure() == TransitionCallbackReturn.SUCCESS
            profile = rp.qos(reliability, depth)
            assert sup._pubs['/diagnostics'].qos_profile == profile
            assert sup._pubs['engine_on'].qos_profile == profile
            wait(lambda p=profile: diagnostics_reliability() == [p.reliability])
            beats.clear()
            wait(lambda: beat_in('inactive'))
            assert sup.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
            beats.clear()
            wait(lambda: beat_in('unconfigured'))
    finally:
        executor.shutdown()
        peer.destroy_node()
        sup.destroy_node()


# --- 11: a Ctrl-C while a console script is still importing -------------------------------------
def interrupt_while_importing(argv: list[str], after_s: float) -> tuple[int, str]:
    """SIGINT to a child ``after_s`` after numpy's extension is mapped (its imports under way).

    Returns:
        The exit status and stderr.
    """
    # A handler (unlike SIG_IGN, e.g. pytest started in the background) is reset to the default
    # in the child, as in a program started from a terminal.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen(argv, env=child_env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        maps = Path(f'/proc/{proc.pid}/maps')
        wait(lambda: '_multiarray_umath' in maps.read_text(encoding='utf-8'), timeout_s=60.0)
        time.sleep(after_s)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, stderr


@pytest.mark.parametrize(('program', 'args', 'status'), [
    ('hev-ems', ['--version'], 130),
    ('hev_ems_supervisor', ['--ros-args', '-p', 'autostart:=false', '-r', '__node:=early_sup'],
     0),
    ('hev_ems_vehicle_sim', ['--ros-args', '-r', '__node:=early_bus'], 0),
])
def test_ctrl_c_during_start_up_is_one_line(program: str, args: list[str], status: int) -> None:
    """The status is what the program's main() gives a later Ctrl-C.

    The imports go on for 0.3-0.8 s after numpy's extension is mapped (rclpy, the CLI's
    sub-commands), so both signals land during them, with room for a faster machine.
    """
    script = str(Path(sys.executable).parent / program)
    for after_s in (0.0, 0.05):
        rc, stderr = interrupt_while_importing([script, *args], after_s)
        assert 'Traceback' not in stderr, (after_s, stderr[-2000:])
        assert (rc, stderr) == (status, f'{program}: interrupted\n'), (after_s, rc, stderr)
