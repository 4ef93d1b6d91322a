"""Start-up shared by the node executables and tests: init, bad set-up, spinning in a thread."""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable, Sequence
from typing import TypeVar

from hev_ems.ros import env

env.configure()

import rclpy  # noqa: E402
from rclpy.exceptions import ParameterException  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402

from hev_ems.errors import HevEmsError  # noqa: E402

N = TypeVar('N')


def create_node(factory: Callable[[], N], program: str, argv: Sequence[str] | None) -> N | None:
    """Initialise rclpy with the command line and build the node.

    Returns None (after printing ``<program>: error: ...`` and shutting rclpy down) when the
    node's configuration is invalid, so the executable exits 2 without a traceback.
    """
    rclpy.init(args=list(argv) if argv is not None else sys.argv)
    try:
        return factory()
    except (HevEmsError, ParameterException) as err:
        # ParameterException: a --ros-args value outside its descriptor's range or of the wrong
        # type (rclpy checks them while the node declares its parameters).
        print(f'{program}: error: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        return None


def spin_in_background(*nodes: Node) -> tuple[SingleThreadedExecutor, threading.Thread]:
    """Spin nodes on one executor in a daemon thread; ``executor.shutdown()`` stops it."""
    executor = SingleThreadedExecutor()
    for node in nodes:
        executor.add_node(node)
    thread = threading.Thread(target=executor.spin, name='ros-executor', daemon=True)
    thread.start()
    return executor, thread
