"""The engine's minimum on-time (issue 11 item 2): config, problems, solvers, plant, online."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from hev_ems.algorithms.dp import dp
from hev_ems.algorithms.ecms import EcmsOptions, ecms
from hev_ems.algorithms.priced import min_on_path, two_state_runs
from hev_ems.algorithms.reference import solve_milp
from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.errors import ConfigError
from hev_ems.online.closed_loop import DriveSetup, VirtualClock, drive
from hev_ems.online.simulation import PreviewParams
from hev_ems.online.supervisor import SupervisorParams
from hev_ems.powertrain.config import (
    VehicleParams,
    default_config_path,
    load_vehicle,
    vehicle_from_dict,
)
from hev_ems.powertrain.cycles import ece15, load_cycle
from hev_ems.powertrain.model import hold_min_on, step_maps
from hev_ems.powertrain.plant_check import realise
from hev_ems.problems import engine_starts, milp, scheduled

MIN_ON_S = 8.0


def with_min_on(vehicle: VehicleParams, seconds: float) -> VehicleParams:
    return dataclasses.replace(
        vehicle, engine=dataclasses.replace(vehicle.engine, min_on_time_s=seconds))


def short_steps(on: np.ndarray, maps, initially_on: bool = False) -> int:  # noqa: ANN001
    """Steps a schedule is off inside a start's minimum on-time."""
    on = np.asarray(on, dtype=float) >= 0.5
    return int(np.sum(hold_min_on(on, maps.engine_available, maps.min_on_steps, initially_on)
                      & ~on))


def test_hold_min_on_holds_every_start() -> None:
    avail = np.array([1, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1], dtype=bool)
    on = np.array([1, 0, 0, 0, 0, 0, 0, 1, 0, 0, 1, 0], dtype=bool)
    held = hold_min_on(on, avail, 3)
    # the first start is held for 3 steps; the one at 7 too, which joins the interval at 10 to
    # it (no start at 10 any more, so nothing holds step 11)
    assert held.astype(int).tolist() == [1, 1, 1, 0, 0, 0, 0, 1, 1, 1, 1, 0]
    # a step that cannot run ends the hold; the end of the horizon too
    assert hold_min_on(np.eye(1, 12, 3, dtype=bool)[0], avail, 4).astype(int).tolist()[:6] == \
        [0, 0, 0, 1, 1, 0]
    # an engine running before step 0 with 2 steps of its on-time left
    assert hold_min_on(np.zeros(12, bool), avail, 3, True, 2)[:3].tolist() == [True, True, False]
    assert np.array_equal(hold_min_on(on, avail, 1), on & avail)
    assert engine_starts(held) <= engine_starts(on)


def test_min_on_path_is_the_cheapest_held_sequence() -> None:
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 9))
        m = int(rng.integers(1, 5))
        start = float(rng.uniform(0.0, 3.0))
        avail = rng.random(n) > 0.2
        adv = np.where(avail, rng.normal(0.0, 1.0, n), np.inf)
        initially = bool(rng.random() < 0.5)
        hold = int(rng.integers(0, m)) if initially else 0

        def cost(s: np.ndarray, adv=adv, start=start, initially=initially) -> float:  # noqa: ANN001
            return float(np.sum(adv[s])) + start * engine_starts(s, initially)

        feasible = [s for s in (np.array(b, dtype=bool) for b in
                                itertools.product((False, True), repeat=n))
                    if not np.any(s & ~avail)
                    and np.array_equal(hold_min_on(s, avail, m, initially, hold), s)]
        best = min(cost(s) for s in feasible)
        path = min_on_path(adv, start, initially, m, hold)
        assert np.array_equal(hold_min_on(path, avail, m, initially, hold), path)
        assert cost(path) == pytest.approx(best, abs=1e-9)
        if m == 1 and start > 0.0:
            assert cost(two_state_runs(adv, start, initially)) == pytest.approx(best, abs=1e-9)


def test_min_on_time_reads_and_names_the_field(vehicle: VehicleParams) -> None:
    data = vehicle.to_dict()
    assert 'min_on_time_s' not in data['engine']  # the paper's model keeps its plain data
    data['engine']['min_on_time_s'] = 4.5
    assert vehicle_from_dict(data).engine.min_on_time_s == 4.5
    assert step_maps(vehicle_from_dict(data), ece15()).min_on_steps == 5  # ceil(4.5 / 1 s)
    data['engine']['min_on_time_s'] = -1.0
    with pytest.raises(ConfigError, match='engine.min_on_time_s'):
        vehicle_from_dict(data)


def test_milp_tblp_and_dp_agree_with_a_minimum_on_time(vehicle: VehicleParams) -> None:
    """The paper's vehicle pulses its engine; held for 5 s, all three plans hold it.

    The MILP has the min-up rows (sum of the last m starts <= b_k), DP an engine state per
    step still to run, TB-LP's two-state path m + 1 states and its schedules held.
    """
    free_maps = step_maps(vehicle, ece15())
    maps = step_maps(with_min_on(vehicle, MIN_ON_S), ece15())
    cap = vehicle.battery.energy_capacity_j
    b = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap, min_energy_j=0.2 * cap,
             max_energy_j=0.8 * cap)
    highs = HighsBackend(mip_rel_gap=1e-6)
    free = solve_milp(free_maps, highs, **b)
    assert short_steps(free.engine_on, maps) > 0  # the constraint binds on this cycle
    ref = solve_milp(maps, highs, **b)
    assert ref.ok and short_steps(ref.engine_on, maps) == 0
    assert ref.objective_j > free.objective_j
    rows = milp(maps, **b).linear_program().rows
    assert rows['min_on'].stop - rows['min_on'].start == maps.steps
    for result in (tblp(maps, FastBackend(), **b), tblp(maps, HighsBackend(), **b),
                   dp(maps, **b), ecms(maps, **b, options=EcmsOptions())):
        assert result.plant_check is not None and result.plant_check.ok, result.method
        assert short_steps(result.engine_on, maps) == 0, result.method
        assert result.objective_j >= ref.objective_j * (1 - 1e-6), result.method
        if result.method == 'tblp':
            assert result.objective_j <= ref.objective_j * 1.001
        if result.method == 'dp':
            assert result.objective_j <= ref.objective_j * 1.005


def test_a_minimum_on_time_longer_than_the_cycle(vehicle: VehicleParams) -> None:
    """A 3-step cycle, an 8 s minimum on-time: the MILP's min-up rows reached before step 0
    (a broadcasting error, found 2026-12-24); all methods agree."""
    from hev_ems.powertrain.cycles import Cycle

    cycle = Cycle(name='three', time_step_s=1.0, speed_m_s=np.array([10.0, 11.0, 12.0, 12.0]),
                  gear=None, grade_rad=np.zeros(3))
    maps = step_maps(with_min_on(vehicle, MIN_ON_S), cycle)
    assert maps.min_on_steps > maps.steps
    cap = vehicle.battery.energy_capacity_j
    b = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap, min_energy_j=0.2 * cap,
             max_energy_j=0.8 * cap)
    ref = solve_milp(maps, HighsBackend(mip_rel_gap=0.0), **b)
    assert ref.ok and ref.plant_check is not None and ref.plant_check.ok
    for result in (tblp(maps, FastBackend(), **b), dp(maps, **b)):
        assert result.objective_j == pytest.approx(ref.objective_j, rel=1e-3), result.method


def test_tblp_with_a_minimum_on_time_on_the_convex_car() -> None:
    """Convex maps, 5 g per start, 10 s on-time, EUDC with the bound at 0.4: within 0.5 % of DP.

    The search's MPBVP parts start with the engine off, and a held interval moves the bound
    violations it splits at: +0.72 % against DP before the held plan without the on-time
    became a candidate.
    """
    convex = with_min_on(load_vehicle(default_config_path('vehicle.yaml')), 10.0)
    maps = step_maps(convex, load_cycle('eudc'))
    cap = convex.battery.energy_capacity_j
    b = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap, min_energy_j=0.4 * cap,
             max_energy_j=cap)
    res, ref = tblp(maps, FastBackend(), **b), dp(maps, **b)
    assert res.ok and ref.ok
    assert short_steps(res.engine_on, maps) == 0 and short_steps(ref.engine_on, maps) == 0
    assert res.objective_j <= ref.objective_j * 1.005


def test_a_scheduled_lp_refuses_a_short_interval_and_the_plant_check_flags_it(
        vehicle: VehicleParams) -> None:
    maps = step_maps(with_min_on(vehicle, MIN_ON_S), ece15())
    cap = vehicle.battery.energy_capacity_j
    b = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap)
    first = int(np.argmax(maps.engine_available))
    pulse = np.zeros(maps.steps, dtype=bool)
    pulse[first] = True
    with pytest.raises(ValueError, match='minimum on-time'):
        scheduled(maps, pulse, **b)
    held = hold_min_on(pulse, maps.engine_available, maps.min_on_steps)
    sol = FastBackend().solve(scheduled(maps, held, **b))
    values = {k: np.array(v, dtype=float) for k, v in sol.values.items()}
    _, check = realise(maps, values, initial_energy_j=b['initial_energy_j'],
                       target_energy_j=-np.inf)
    assert check.min_on_shortfall_steps == 0
    values['engine_on'][first + 1:first + maps.min_on_steps] = 0.0
    _, check = realise(maps, values, initial_energy_j=b['initial_energy_j'],
                       target_energy_j=-np.inf)
    assert not check.ok and check.min_on_shortfall_steps > 0
    assert 'minimum on-time' in check.reason()


def test_online_supervisor_holds_the_engine_for_its_minimum_on_time(
        vehicle: VehicleParams) -> None:
    """Each horizon knows how long the running engine must still run (its hold)."""
    cycle = load_cycle('ece15')
    runs = {}
    for seconds in (0.0, MIN_ON_S):
        setup = DriveSetup(vehicle=with_min_on(vehicle, seconds), cycle=cycle,
                           params=SupervisorParams().with_changes(horizon_steps=10),
                           preview=PreviewParams(steps=10, noise=0.1, seed=0))
        runs[seconds] = drive(setup, clock=VirtualClock())
    maps = step_maps(with_min_on(vehicle, MIN_ON_S), cycle)
    assert short_steps(runs[0.0].engine_on, maps) > 0  # without it the engine pulses
    held = runs[MIN_ON_S]
    assert held.fallbacks == 0
    assert short_steps(held.engine_on, maps) == 0
