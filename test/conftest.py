"""Shared fixtures: the paper-style vehicle and per-step maps of the built-in cycles.

Most solver tests drive the paper-style car (``config/vehicle-paper.yaml``: the paper's model,
whose ties and full-load pulses reach every branch of TB-LP, and whose solves are fast); the
default vehicle, its convex-map sibling, has its own tests (``test_convex.py`` and the tests
that run the CLI and the node with their defaults).
"""

from __future__ import annotations

import os

import pytest

# Every rclpy process of the tests stays on loopback and in its own domain.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
os.environ.setdefault('MPLBACKEND', 'Agg')
# Every optimal result of the suite (and of the processes it starts) must pass the plant check:
# a failure raises PlantCheckError instead of being flagged (issue 9).
os.environ['HEV_EMS_STRICT_PLANT_CHECK'] = '1'

# Hypothesis: `make test` and CI draw the same examples every run (a fixed seed per test), so
# that a clean clone passes or fails the same way; HYPOTHESIS_PROFILE=explore draws new ones
# and prints each failure's @reproduce_failure blob, so a rare example is never lost.
from hypothesis import settings  # noqa: E402

settings.register_profile('ci', derandomize=True)
settings.register_profile('explore', derandomize=False, print_blob=True)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'ci'))

from hev_ems.powertrain.config import (  # noqa: E402
    PAPER_VEHICLE_FILE,
    VehicleParams,
    default_config_path,
    load_vehicle,
)
from hev_ems.powertrain.cycles import ece15, eudc, nedc  # noqa: E402
from hev_ems.powertrain.model import StepMaps, step_maps  # noqa: E402


@pytest.fixture(scope='session')
def vehicle() -> VehicleParams:
    return load_vehicle(default_config_path(PAPER_VEHICLE_FILE))


@pytest.fixture(scope='session')
def nedc_maps(vehicle: VehicleParams) -> StepMaps:
    return step_maps(vehicle, nedc())


@pytest.fixture(scope='session')
def ece_maps(vehicle: VehicleParams) -> StepMaps:
    return step_maps(vehicle, ece15())


@pytest.fixture(scope='session')
def eudc_maps(vehicle: VehicleParams) -> StepMaps:
    return step_maps(vehicle, eudc())


@pytest.fixture(scope='session')
def capacity(vehicle: VehicleParams) -> float:
    return vehicle.battery.energy_capacity_j


@pytest.fixture(scope='session')
def ece_bag(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """A short bag (one ECE-15, in process, virtual clock) for replay and tuning tests."""
    from hev_ems.cli.bags import BagSpec, write_bag

    spec = BagSpec(name='ece15.mcap', description='short test drive', cycle='ece15')
    path = tmp_path_factory.mktemp('bags') / spec.name
    write_bag(path, spec, quiet=True)
    return path
