"""What machine a measurement ran on (benchmarks and reports)."""

from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """The CPU model from /proc/cpuinfo, else what platform reports."""
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as handle:
            for line in handle:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def describe() -> str:
    """'CPU, N cores, Python X.Y.Z'."""
    return f'{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}'
