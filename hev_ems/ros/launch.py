"""Running the supervisor and the bus over DDS on this machine (demo, record, benchmarks)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from hev_ems.ros import env

env.configure(private_domain=True)

from rclpy.parameter import Parameter  # noqa: E402

from hev_ems.errors import HevEmsError  # noqa: E402
from hev_ems.online.closed_loop import DriveSetup  # noqa: E402
from hev_ems.ros.entry import (  # noqa: E402
    close,
    ros_session,
    spin_in_background,
)
from hev_ems.ros.vehicle_sim import SimSummary, Tap, VehicleSimNode  # noqa: E402

STARTUP_TIMEOUT_S = 60.0


class LaunchError(HevEmsError, RuntimeError):
    """The supervisor process did not come up or the drive failed."""


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    return str(v)


def start_supervisor(setup: DriveSetup, vehicle_file: Path | None,
                     log_path: Path) -> subprocess.Popen[bytes]:
    """Start ``hev_ems_supervisor`` in its own process, on simulated time."""
    args = [sys.executable, '-m', 'hev_ems.ros.supervisor_node', '--ros-args',
            '-p', 'use_sim_time:=true',
            '-p', f'max_input_age_s:={setup.max_input_age_s!r}']
    for name, value in asdict(setup.params).items():
        args += ['-p', f'{name}:={_value(value)}']
    if vehicle_file is not None:
        args += ['-p', f'vehicle_config:={vehicle_file}']
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open('wb') as log:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT,
                                env=os.environ.copy())


def stop(process: subprocess.Popen[bytes]) -> int:
    """Stop a node process (SIGINT, then SIGKILL after 10 s)."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return int(process.returncode)


def drive_over_dds(
    setup: DriveSetup,
    *,
    cycle_spec: str,
    vehicle_file: Path | None,
    log_path: Path,
    tap: Tap | None = None,
    progress: Callable[[int, int], None] | None = None,
    step_timeout_s: float = 5.0,
) -> SimSummary:
    """Start the supervisor process, drive the cycle with the bus in this process, stop.

    SIGINT and SIGTERM stop the drive alike: the bus, its executor and rclpy shut down in
    order, the supervisor process is stopped, and KeyboardInterrupt reaches the caller (which
    then keeps an older bag as it was).

    Raises:
        LaunchError: the supervisor did not subscribe in time or died.
        KeyboardInterrupt: SIGINT or SIGTERM.
    """
    process = start_supervisor(setup, vehicle_file, log_path)
    try:
        with ros_session():
            node = executor = None
            try:
                node = VehicleSimNode(tap=tap, parameter_overrides=[
                    Parameter('cycle', value=cycle_spec),
                    Parameter('time_step_s', value=float(setup.cycle.time_step_s)),
                    Parameter('vehicle_config', value=str(vehicle_file) if vehicle_file else ''),
                    Parameter('initial_energy_frac', value=float(setup.initial_energy_frac)),
                    Parameter('preview_steps', value=int(setup.preview.steps)),
                    Parameter('preview_noise', value=float(setup.preview.noise)),
                    Parameter('seed', value=int(setup.preview.seed)),
                    Parameter('step_timeout_s', value=float(step_timeout_s)),
                ])
                executor, _ = spin_in_background(node)
                _wait_for_supervisor(node, process, log_path)
                return node.run(progress)
            finally:
                close(executor, node)
    finally:
        # Outside the session: a signal while the supervisor stops ends the command as usual
        # instead of being ignored (shut-down ignores stop signals) and the command going on.
        stop(process)


def _wait_for_supervisor(node: VehicleSimNode, process: subprocess.Popen[bytes],
                         log_path: Path) -> None:
    """Wait until the supervisor process subscribes to the bus's inputs.

    Raises:
        LaunchError: it exited, or did not subscribe within STARTUP_TIMEOUT_S.
    """
    waited = 0.0
    while not node.wait_for_supervisor(1.0):
        waited += 1.0
        if process.poll() is not None or waited >= STARTUP_TIMEOUT_S:
            tail = log_path.read_text(errors='replace').strip().splitlines()[-1:]
            state = (f'exited with status {process.returncode}' if process.poll() is not None
                     else f'did not connect within {STARTUP_TIMEOUT_S:g} s')
            raise LaunchError(f'the supervisor process {state}; last line of {log_path}: '
                              f'{tail[0] if tail else "(empty)"}')
