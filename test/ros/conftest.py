"""Shared fixtures of the in-process ROS 2 tests (loopback DDS; see test/conftest.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import rclpy


@pytest.fixture(scope='module')
def ros() -> Iterator[None]:
    """rclpy's default context for one test module (the modules that make nodes in process)."""
    rclpy.init()
    yield
    rclpy.shutdown()
