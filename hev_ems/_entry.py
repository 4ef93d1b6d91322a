"""Console-script entry points (setup.py) that end a Ctrl-C during start-up quietly.

The programs' modules take about half a second to import (numpy, rclpy, the CLI's sub-commands).
A SIGINT meanwhile printed a KeyboardInterrupt traceback, or numpy's import turned it into an
ImportError. So SIGINT is held back while they import: a Ctrl-C then ends the program with one
line ``<program>: interrupted`` and the status its ``main()`` gives a later Ctrl-C (130 for
``hev-ems``, 0 for the nodes). This module imports nothing heavy; the programs' own signal
handling starts in ``main()``.
"""

from __future__ import annotations

import importlib
import signal
import sys
from collections.abc import Callable

Main = Callable[[], int]


def _start(program: str, interrupted_status: int, load: Callable[[], Main]) -> int:
    """Run ``load()`` (the imports) with SIGINT held back, then the ``main`` it returns.

    Args:
        program: the name in the ``interrupted`` line.
        interrupted_status: the exit status after a SIGINT during ``load()``.
        load: imports the program and returns its ``main``.

    Returns:
        The exit status.
    """
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: caught.append(signum))
    main = load()
    if caught and previous is not signal.SIG_IGN:
        print(f'{program}: interrupted', file=sys.stderr)
        return interrupted_status  # SIGINT stays held: a second Ctrl-C cannot break the exit
    signal.signal(signal.SIGINT, previous)
    return main()


def _cli_main() -> Main:
    from hev_ems import cli

    cli.build_parser()  # imports every sub-command module, which main() does before its try
    return cli.main


def _main_of(module: str) -> Callable[[], Main]:
    return lambda: importlib.import_module(module).main


def cli() -> int:
    """Console script ``hev-ems`` (:func:`hev_ems.cli.main`)."""
    return _start('hev-ems', 130, _cli_main)


def supervisor() -> int:
    """Console script ``hev_ems_supervisor`` (:func:`hev_ems.ros.supervisor_node.main`)."""
    return _start('hev_ems_supervisor', 0, _main_of('hev_ems.ros.supervisor_node'))


def vehicle_sim() -> int:
    """Console script ``hev_ems_vehicle_sim`` (:func:`hev_ems.ros.vehicle_sim.main`)."""
    return _start('hev_ems_vehicle_sim', 0, _main_of('hev_ems.ros.vehicle_sim'))
