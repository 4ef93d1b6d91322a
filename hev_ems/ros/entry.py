"""Start-up and shut-down shared by the node executables and tests.

Shut-down order, in every path (normal end, SIGINT, SIGTERM, an error): stop the executor's loop
and join its thread, destroy the nodes, then shut rclpy down. A thread still inside the executor
when rclpy's context goes away is what made the bus abort with "terminate called without an
active exception" (exit 134).

Stop signals are one-shot: the first SIGINT or SIGTERM starts the shut-down and every later one
is ignored, so a second Ctrl-C cannot break the ordered shut-down off halfway (which aborted the
process the same way).
"""

from __future__ import annotations

import contextlib
import re
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import TypeVar

from hev_ems.ros import env

env.configure()

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.exceptions import ParameterException  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402

from hev_ems.errors import HevEmsError  # noqa: E402

N = TypeVar('N')

#: How often the background loop looks at its stop flag [s]; work is taken as soon as it comes.
POLL_S = 0.05


class StopRequested(Exception):  # noqa: N818 - a request, not an error
    """Raised in the main thread by SIGINT or SIGTERM (see :func:`install_stop_signals`)."""


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _ignore_stop_signals() -> None:
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)


def _raise_stop(signum: int, _frame: FrameType | None) -> None:
    _ignore_stop_signals()  # shut-down has begun: a second signal must not interrupt it
    raise StopRequested(signal.Signals(signum).name)


def _installed() -> bool:
    """Whether :func:`install_stop_signals` is in force (and this is the main thread)."""
    return (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is _raise_stop)


def install_stop_signals() -> None:
    """SIGINT and SIGTERM raise StopRequested in the main thread, once, so it shuts down in order.

    The first signal raises; the later ones are ignored (the shut-down is under way).
    """
    for signum in STOP_SIGNALS:
        signal.signal(signum, _raise_stop)


@contextlib.contextmanager
def deferred_stop() -> Iterator[None]:
    """Hold stop signals back while code that would swallow StopRequested runs.

    rclpy's lifecycle code turns any exception of a transition callback into an ERROR return,
    so a Ctrl-C during an autostart configure would read as "configure failed" or be lost. A
    signal that comes inside this block is raised as StopRequested when the block ends. Without
    :func:`install_stop_signals` in force (e.g. a node built in a test) this does nothing.
    """
    if not _installed():
        yield
        return
    caught: list[str] = []

    def note(signum: int, _frame: FrameType | None) -> None:
        caught.append(signal.Signals(signum).name)

    for signum in STOP_SIGNALS:
        signal.signal(signum, note)
    try:
        yield
    finally:
        if caught:
            _ignore_stop_signals()
        else:
            install_stop_signals()
    if caught:
        raise StopRequested(caught[0])


def params_files(args: Sequence[str]) -> list[str]:
    """The ``--params-file`` arguments of the ``--ros-args`` sections of a command line."""
    files: list[str] = []
    in_ros = False
    for k, arg in enumerate(args):
        if arg == '--ros-args':
            in_ros = True
        elif arg == '--':
            in_ros = False
        elif in_ros and arg == '--params-file' and k + 1 < len(args):
            files.append(args[k + 1])
    return files


def _ros_arguments_only(args: Sequence[str], program: str) -> bool:
    """Whether the command line holds nothing but ROS arguments (else say so, or the usage).

    ``--help`` prints the usage and exits 0; any other argument outside ``--ros-args`` is an
    error (a node takes its settings as parameters), printed in one line: False.
    """
    from rclpy.utilities import remove_ros_args

    try:
        extra = remove_ros_args(list(args))[1:]
    except _rclpy.RCLError:  # a bad --ros-args section: rclpy.init reports it, in one line
        return True
    if not extra:
        return True
    usage = (f'usage: {program} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] '
             '[-r __node:=NAME] [-r __ns:=/NAMESPACE]]')
    if {'-h', '--help'} & set(extra):
        print(f'{usage}\n\nA ROS 2 node of hev_ems; its settings are ROS parameters (README: '
              "the nodes; config/supervisor.yaml holds the supervisor's with their defaults).")
        raise SystemExit(0)
    print(f'{program}: error: unrecognized arguments: {" ".join(extra)} (a node takes its '
          f'settings as parameters: {program} --ros-args -p NAME:=VALUE; see {program} --help)',
          file=sys.stderr)
    return False


def _rcl_message(err: Exception) -> str:
    """An RCLError's text without the C source locations (``, at /project/src/x.c:12``)."""
    return re.sub(r', at \S+:\d+', '', str(err)).strip()


def create_node(factory: Callable[[], N], program: str, argv: Sequence[str] | None) -> N | None:
    """Initialise rclpy with the command line (without its signal handlers) and build the node.

    rclpy's own handlers would shut the context down under a running thread; the executables
    install :func:`install_stop_signals` instead and shut down in order.

    Returns None (after printing ``<program>: error: ...`` and shutting rclpy down) when the
    command line (e.g. a missing or malformed ``--params-file``) or the node's configuration is
    invalid, so the executable exits 2 without a traceback.
    """
    args = list(argv) if argv is not None else sys.argv
    if not _ros_arguments_only(args, program):
        return None
    install_stop_signals()
    try:
        for path in params_files(args):
            Path(path).open('rb').close()  # a missing file: one line of ours, not rcl's two
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except OSError as err:
        print(f'{program}: error: --params-file {err.filename}: {err.strerror or err}',
              file=sys.stderr)
        return None
    except _rclpy.RCLError as err:
        # rcl parses the command line here, params files included; its message names the file.
        print(f'{program}: error: {_rcl_message(err)}', file=sys.stderr)
        rclpy.try_shutdown()
        return None
    try:
        return factory()
    except (KeyboardInterrupt, StopRequested):
        rclpy.try_shutdown()  # a signal while the node was being built: a clean stop
        raise
    except (HevEmsError, ParameterException) as err:
        # ParameterException: a --ros-args value outside its descriptor's range or of the wrong
        # type (rclpy checks them while the node declares its parameters).
        print(f'{program}: error: {parameter_message(err)}', file=sys.stderr)
        rclpy.try_shutdown()
        return None


_OUT_OF_RANGE = re.compile(r'Parameter (\S+) out of range\.? Min: ([^,]+), Max: ([^,]+), '
                           r'value: ([^:]+)')


def parameter_message(err: Exception) -> str:
    """An error's text; rclpy's range refusal as ``name = value is outside [min, max]``."""
    found = _OUT_OF_RANGE.search(str(err))
    if found is None:
        return str(err)
    name, low, high, value = (part.strip() for part in found.groups())
    return f'{name} = {value} is outside [{low}, {high}]'


@contextlib.contextmanager
def ros_session() -> Iterator[None]:
    """Start and stop rclpy for a command (play, record, demo) as the node executables do.

    rclpy starts without its own signal handlers, which shut the context down under the
    executor's thread (SIGTERM then ended in "publisher's context is invalid" and a traceback);
    SIGINT and SIGTERM instead raise StopRequested in the main thread, which leaves this block
    as KeyboardInterrupt, the command line's "interrupted" (exit 130), after the caller's
    ordered shut-down. The previous handlers are restored on the way out (tests call this in
    process).
    """
    previous = []
    if threading.current_thread() is threading.main_thread():
        previous = [(signum, signal.getsignal(signum)) for signum in STOP_SIGNALS]
        install_stop_signals()
    try:
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        yield
    except StopRequested as stop:
        raise KeyboardInterrupt(str(stop)) from None
    finally:
        rclpy.try_shutdown()
        for signum, handler in previous:
            if handler is not None:  # None: a handler not set from Python; leave it
                signal.signal(signum, handler)


class BackgroundExecutor(SingleThreadedExecutor):
    """A single-threaded executor spinning in its own thread; ``shutdown()`` joins the thread.

    An exception escaping a callback ends the loop (the node cannot be trusted after it); it is
    kept in ``error`` so the executable can say so and exit non-zero (see :func:`failure`).
    """

    def __init__(self, context: Context | None = None) -> None:
        super().__init__(context=context)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._loop, name='ros-executor', daemon=True)

    def _loop(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            try:
                self.spin_once(timeout_sec=POLL_S)
            except ExternalShutdownException:
                return
            except Exception as err:  # kept, and reported by the main thread (not hidden)
                self.error = err
                return

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop the loop, join its thread, then release the executor."""
        self._stop.set()
        if self.thread.is_alive() and threading.current_thread() is not self.thread:
            self.thread.join(timeout=10.0 if timeout_sec is None else timeout_sec)
        return bool(super().shutdown(timeout_sec))


def spin_in_background(*nodes: Node, context: Context | None = None,
                       ) -> tuple[BackgroundExecutor, threading.Thread]:
    """Spin nodes on one executor in a thread; ``executor.shutdown()`` stops and joins it.

    A stop signal while the executor is built and its thread started is raised once both are
    done, after the executor is shut down again (StopRequested): one raised inside rclpy's
    constructor left a half-built executor whose ``__del__`` printed a traceback, and one raised
    inside ``Thread.start`` left the thread spinning, unknown to the caller, past rclpy's
    shut-down, which aborted the process at exit ("terminate called without an active
    exception").
    """
    executor: BackgroundExecutor | None = None
    try:
        with deferred_stop():
            executor = BackgroundExecutor(context)
            for node in nodes:
                executor.add_node(node)
            executor.thread.start()
    except StopRequested:
        if executor is not None:
            executor.shutdown()  # joined before rclpy goes: else an abort at exit
        raise
    return executor, executor.thread


def failure(executor: BackgroundExecutor | None, program: str) -> str | None:
    """The one error line for an executor thread that died of an exception, else None."""
    if executor is None or executor.error is None:
        return None
    err = executor.error
    return f'{program}: error: ROS executor thread stopped: {type(err).__name__}: {err}'


def close(executor: BackgroundExecutor | None, *nodes: Node | None) -> None:
    """Shut down in order: executor and its thread, the nodes, rclpy (stop signals ignored)."""
    if _installed():
        _ignore_stop_signals()
    if executor is not None:
        executor.shutdown()
    for node in nodes:
        if node is not None:
            node.destroy_node()
    rclpy.try_shutdown()
