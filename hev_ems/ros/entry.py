"""Start-up and shut-down shared by the node executables and tests.

Shut-down order, in every path (normal end, SIGINT, SIGTERM, an error): stop the executor's loop
and join its thread, destroy the nodes, then shut rclpy down. A thread still inside the executor
when rclpy's context goes away is what made the bus abort with "terminate called without an
active exception" (exit 134).
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Sequence
from types import FrameType
from typing import TypeVar

from hev_ems.ros import env

env.configure()

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.exceptions import ParameterException  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402

from hev_ems.errors import HevEmsError  # noqa: E402

N = TypeVar('N')

#: How often the background loop looks at its stop flag [s]; work is taken as soon as it comes.
POLL_S = 0.05


class StopRequested(Exception):  # noqa: N818 - a request, not an error
    """Raised in the main thread by SIGINT or SIGTERM (see :func:`install_stop_signals`)."""


def _raise_stop(signum: int, _frame: FrameType | None) -> None:
    raise StopRequested(signal.Signals(signum).name)


def install_stop_signals() -> None:
    """SIGINT and SIGTERM raise StopRequested in the main thread, so it shuts down in order."""
    signal.signal(signal.SIGINT, _raise_stop)
    signal.signal(signal.SIGTERM, _raise_stop)


def create_node(factory: Callable[[], N], program: str, argv: Sequence[str] | None) -> N | None:
    """Initialise rclpy with the command line (without its signal handlers) and build the node.

    rclpy's own handlers would shut the context down under a running thread; the executables
    install :func:`install_stop_signals` instead and shut down in order.

    Returns None (after printing ``<program>: error: ...`` and shutting rclpy down) when the
    node's configuration is invalid, so the executable exits 2 without a traceback.
    """
    rclpy.init(args=list(argv) if argv is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    install_stop_signals()
    try:
        return factory()
    except (KeyboardInterrupt, StopRequested):
        rclpy.try_shutdown()  # a signal while the node was being built: a clean stop
        raise
    except (HevEmsError, ParameterException) as err:
        # ParameterException: a --ros-args value outside its descriptor's range or of the wrong
        # type (rclpy checks them while the node declares its parameters).
        print(f'{program}: error: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        return None


class BackgroundExecutor(SingleThreadedExecutor):
    """A single-threaded executor spinning in its own thread; ``shutdown()`` joins the thread."""

    def __init__(self, context: Context | None = None) -> None:
        super().__init__(context=context)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, name='ros-executor', daemon=True)

    def _loop(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            try:
                self.spin_once(timeout_sec=POLL_S)
            except ExternalShutdownException:
                return

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop the loop, join its thread, then release the executor."""
        self._stop.set()
        if self.thread.is_alive() and threading.current_thread() is not self.thread:
            self.thread.join(timeout=10.0 if timeout_sec is None else timeout_sec)
        return bool(super().shutdown(timeout_sec))


def spin_in_background(*nodes: Node, context: Context | None = None,
                       ) -> tuple[BackgroundExecutor, threading.Thread]:
    """Spin nodes on one executor in a thread; ``executor.shutdown()`` stops and joins it."""
    executor = BackgroundExecutor(context)
    for node in nodes:
        executor.add_node(node)
    executor.thread.start()
    return executor, executor.thread


def close(executor: BackgroundExecutor | None, *nodes: Node | None) -> None:
    """Shut down in order: executor and its thread, the nodes, rclpy."""
    if executor is not None:
        executor.shutdown()
    for node in nodes:
        if node is not None:
            node.destroy_node()
    rclpy.try_shutdown()
