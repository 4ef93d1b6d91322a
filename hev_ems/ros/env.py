"""Environment for rclpy processes: DDS on loopback, a private domain, the venv's ament prefix.

This module imports nothing of ROS, so it can run before rclpy is imported.
"""

from __future__ import annotations

import os
import sys

LOCAL_ENV = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


def private_domain_id(seed: int | None = None) -> str:
    """A ROS domain ID for this process tree (1..100), from the PID unless seeded."""
    value = os.getpid() if seed is None else seed
    return str(value % 100 + 1)


def configure(private_domain: bool = False) -> dict[str, str]:
    """Set DDS to loopback (and optionally a private domain) unless the user set them.

    Args:
        private_domain: also choose a ROS_DOMAIN_ID of this process tree when none is set
            (tests, the demo and benchmarks; not the standalone nodes, which must find each
            other in the user's domain).

    Returns:
        The values now in effect, to pass on to child processes.
    """
    for key, value in LOCAL_ENV.items():
        os.environ.setdefault(key, value)
    if private_domain:
        os.environ.setdefault('ROS_DOMAIN_ID', private_domain_id())
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return {k: os.environ[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID',
                                       'AMENT_PREFIX_PATH') if k in os.environ}
