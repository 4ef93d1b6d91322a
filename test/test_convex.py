"""Convex piecewise-linear maps and engine start costs (issue 11 items 1-2)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import yaml

from hev_ems.algorithms.dp import dp
from hev_ems.algorithms.priced import two_state_path, two_state_runs
from hev_ems.algorithms.reference import solve_milp, solve_relaxed
from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.errors import ConfigError
from hev_ems.online.closed_loop import DriveSetup, VirtualClock, drive
from hev_ems.online.simulation import PreviewParams
from hev_ems.online.supervisor import SupervisorParams
from hev_ems.powertrain.config import (
    SpeedSegment,
    VehicleParams,
    default_config_path,
    load_vehicle,
    vehicle_from_dict,
)
from hev_ems.powertrain.cycles import ece15, load_cycle
from hev_ems.powertrain.model import simulate, step_maps
from hev_ems.problems import (
    DEFAULT_SLACK_PENALTY,
    engine_starts,
    milp,
    objective_j,
    relaxed,
    scheduled,
)
from hev_ems.stepopt import (
    EngineMode,
    candidates,
    fuel_power_w,
    hull_candidates,
    internal_power_of_motor_w,
)

CONVEX_FILE = 'vehicle.yaml'  # the default vehicle


@pytest.fixture(scope='module')
def convex() -> VehicleParams:
    return load_vehicle(default_config_path(CONVEX_FILE))


def test_convex_file_reads_and_round_trips(convex: VehicleParams, vehicle: VehicleParams,
                                           tmp_path) -> None:  # noqa: ANN001
    assert len(convex.engine.fuel_segments) == 1
    assert len(convex.motor.electric_segments) == 2
    assert len(convex.battery.internal_segments) == 2
    assert convex.engine.start_fuel_j == pytest.approx(5e-3 * 42.7e6)
    path = tmp_path / 'v.yaml'
    path.write_text(yaml.safe_dump(convex.to_dict()), encoding='utf-8')
    assert load_vehicle(path) == convex
    # The paper's vehicle keeps its plain data: no new keys (bags and metadata unchanged).
    data = vehicle.to_dict()
    assert 'fuel_segments' not in data['engine'] and 'start_fuel_j' not in data['engine']
    assert 'electric_segments' not in data['motor']
    assert 'internal_segments' not in data['battery']


@pytest.mark.parametrize(('section', 'value', 'message'), [
    ('engine', [{'slope': [1.0] * 3, 'intercept_w': [0.0] * 8}],
     r'engine.fuel_segments\[0\].slope has 3 entries'),
    ('engine', [{'slope': [0.0] * 8, 'intercept_w': [0.0] * 8}],
     r'engine.fuel_segments\[0\].slope\[0\] = 0.0 is outside'),
    ('engine', [{'slope': [1.0] * 8}], r'engine.fuel_segments\[0\] = .* exactly the fields'),
    ('engine', {'slope': 1.0}, r'engine.fuel_segments = .* must be a list of segments'),
    ('battery', [{'slope': -1.0, 'intercept_w': 0.0}],
     r'battery.internal_segments.slope = -1.0 is outside'),
    ('battery', [{'slope': 1.1, 'intercept_w': 0.0}] * 9, 'at most 8'),
])
def test_bad_segments_name_the_field(vehicle: VehicleParams, section: str, value: object,
                                     message: str) -> None:
    data = vehicle.to_dict()
    key = {'engine': 'fuel_segments', 'battery': 'internal_segments'}[section]
    data[section][key] = value
    with pytest.raises(ConfigError, match=message):
        vehicle_from_dict(data)


def test_a_segment_on_the_willans_line_changes_nothing(vehicle: VehicleParams,
                                                        capacity: float) -> None:
    """The one-segment case: a second copy of the Willans line gives the same optima.

    (e and T_0 constant over speed and the engine kept within the speed table, so that the
    copy, interpolated in W, is the same line.)
    """
    n = len(vehicle.engine.speed_table_rad_s)
    eng = dataclasses.replace(vehicle.engine, willans_efficiency=(0.42,) * n,
                              drag_torque_n_m=(26.0,) * n,
                              min_speed_rad_s=vehicle.engine.speed_table_rad_s[0])
    w = np.asarray(eng.speed_table_rad_s)
    same = SpeedSegment(slope=(1.0 / 0.42,) * n, intercept_w=tuple(26.0 * w / 0.42))
    base = dataclasses.replace(vehicle, engine=eng)
    twin = dataclasses.replace(vehicle, engine=dataclasses.replace(eng, fuel_segments=(same,)))
    plain_maps, maps = step_maps(base, ece15()), step_maps(twin, ece15())
    b = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity)
    for build in (relaxed, lambda m, **k: scheduled(m, m.engine_available, **k)):
        plain, doubled = build(plain_maps, **b), build(maps, **b)
        ref = HighsBackend().solve(plain).objective
        assert HighsBackend().solve(doubled).objective == pytest.approx(ref, rel=1e-9)
        assert FastBackend().solve(doubled).objective == pytest.approx(ref, rel=1e-9)


def test_plant_is_the_maximum_of_the_segments(convex: VehicleParams) -> None:
    maps = step_maps(convex, ece15())
    on = maps.engine_available
    rng = np.random.default_rng(3)
    p_e = rng.uniform(-maps.engine_drag_power_w, maps.engine_max_power_w)
    p_m = rng.uniform(maps.motor_min_power_w, maps.motor_max_power_w)
    traj = simulate(maps, on, p_m, 1e6, engine_power_w=p_e)
    lines = [(traj.engine_power_w + maps.engine_drag_power_w) / maps.willans_efficiency]
    lines += [maps.fuel_segment_slope[:, j] * traj.engine_power_w
              + maps.fuel_segment_intercept_w[:, j] for j in range(1)]
    np.testing.assert_allclose(traj.fuel_power_w, np.where(on, np.max(lines, axis=0), 0.0))
    b = traj.battery_power_w
    bat = convex.battery
    expected = np.max([b / bat.discharge_efficiency, bat.charge_efficiency * b]
                      + [s.slope * b + s.intercept_w for s in bat.internal_segments], axis=0)
    np.testing.assert_allclose(traj.internal_battery_power_w, expected)
    # The best efficiency lies at part load, not at full load.
    full = maps.engine_max_power_w[on]
    eff_full = full / maps.fuel_max_power_w[on]
    knee = 2.0 / 3.0 * full
    eff_knee = knee / fuel_power_w(maps, np.where(on, 2.0 / 3.0 * maps.engine_max_power_w, 0.0),
                                   EngineMode.ON)[on]
    assert np.all(eff_knee > eff_full)


def test_vertices_hold_the_step_optimum(convex: VehicleParams) -> None:
    """Brute force over a fine (P_e, P_m) grid never beats the candidate vertices."""
    maps = step_maps(convex, ece15())
    cands = candidates(maps, EngineMode.ON, 100.0)
    steps = [k for k in range(maps.steps) if maps.engine_available[k]][::15]
    grid = np.linspace(0.0, 1.0, 161)
    for price in (0.5, 2.5, 4.0):
        best = np.min(cands.cost_w + price * cands.internal_power_w, axis=1)
        for k in steps:
            window = maps.window(k, k + 1)
            p_e = -maps.engine_drag_power_w[k] + grid * (maps.engine_max_power_w[k]
                                                       + maps.engine_drag_power_w[k])
            p_m = maps.motor_min_power_w[k] + grid * (maps.motor_max_power_w[k]
                                                      - maps.motor_min_power_w[k])
            traj_f = fuel_power_w(window, p_e[None, :], EngineMode.ON)[0]
            p_i = internal_power_of_motor_w(window, p_m[None, :])[0]
            e_gb = np.where(p_e >= 0, maps.gearbox_efficiency * p_e, p_e / maps.gearbox_efficiency)
            m_gb = np.where(p_m >= 0, maps.motor_gear_efficiency * p_m,
                            p_m / maps.motor_gear_efficiency)
            pp = e_gb[:, None] + m_gb[None, :]
            fd = np.where(pp >= 0, maps.final_drive_efficiency * pp,
                          pp / maps.final_drive_efficiency)
            eps = np.maximum(maps.power_request_w[k] - fd, 0.0)
            total = traj_f[:, None] + 100.0 * eps + price * p_i[None, :]
            assert np.min(total) >= best[k] - 1e-6 * max(1.0, abs(best[k]))


def test_two_state_path_is_the_cheapest_sequence() -> None:
    rng = np.random.default_rng(7)
    for _ in range(30):
        n = 9
        on = rng.normal(0.0, 1.0, n)
        off = rng.normal(0.0, 1.0, n)
        on[rng.random(n) < 0.2] = np.inf  # engine unavailable
        start = float(rng.uniform(0.0, 3.0))
        initially = bool(rng.random() < 0.5)
        on[rng.random(n) < 0.2] = off[0]  # ties between on and off
        schedule = two_state_path(on.tolist(), off.tolist(), start, initially)
        # over runs of one sign of the advantage (TB-LP's price rule): the same optimum
        runs = two_state_runs(on - off, start, initially)

        def cost(s: tuple[bool, ...], on=on, off=off, start=start, initially=initially) -> float:  # noqa: ANN001
            steps = np.where(np.asarray(s), on, off).sum()
            return float(steps + start * engine_starts(np.asarray(s, dtype=float), initially))

        best = min(cost(s) for s in itertools.product((False, True), repeat=n))
        assert cost(tuple(schedule)) == pytest.approx(best, abs=1e-9)
        assert cost(tuple(runs)) == pytest.approx(best, abs=1e-9)


def test_end_credit_counts_a_run_paying_at_the_end_as_lasting_as_long_again() -> None:
    """The priced two-state path of a horizon cut short: a run paying to the last step."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        d = rng.normal(0.0, 1.0, 8)
        start = float(rng.uniform(0.0, 3.0))
        initially = bool(rng.random() < 0.5)
        assert np.array_equal(two_state_runs(d, start, initially, 0.0),
                              two_state_runs(d, start, initially))
        d[-1] = -abs(d[-1])  # the last step pays
        credit = float(rng.uniform(0.0, 1.0))
        runs = two_state_runs(d, start, initially, credit)
        # the path with the trailing paying run's gain counted again, capped at one start
        rest = np.flatnonzero(d >= 0.0)
        first = int(rest[-1]) + 1 if rest.size else 0  # the trailing paying run's first step
        cost = d.copy()
        gain = -float(np.sum(d[first:]))
        cost[-1] -= credit * min(start, gain)
        assert np.array_equal(runs, two_state_path(cost.tolist(), [0.0] * d.size, start,
                                                   initially))
    # one cruise of 10 steps gaining 15 against a start of 20: pays only with the credit
    cruise = np.full(10, -1.5)
    assert not two_state_runs(cruise, 20.0, False).any()
    assert two_state_runs(cruise, 20.0, False, 1.0).all()
    assert not two_state_runs(cruise, 20.0, False, 0.3).any()


@pytest.mark.parametrize('file', ['vehicle-paper.yaml', CONVEX_FILE])
def test_the_envelope_vertices_hold_every_per_step_minimum(file: str) -> None:
    """TB-LP's price rule takes its per-step minima over the envelope's vertices only."""
    maps = step_maps(load_vehicle(default_config_path(file)), load_cycle('nedc'))
    window = maps.window(100, 700)
    for mode in (EngineMode.ON, EngineMode.OFF):
        full = candidates(maps, mode, DEFAULT_SLACK_PENALTY)
        hull = hull_candidates(maps, mode, DEFAULT_SLACK_PENALTY)
        assert hull.cost_w.shape[1] < full.cost_w.shape[1]
        part = hull_candidates(window, mode, DEFAULT_SLACK_PENALTY)
        assert np.array_equal(part.cost_w, hull.cost_w[100:700])
        for price in (0.0, 0.37, 1.0, 2.5, 3.0, 3.049, 4.2, 9.99):
            a = np.min(full.cost_w + price * full.internal_power_w, axis=1)
            b = np.min(hull.cost_w + price * hull.internal_power_w, axis=1)
            assert np.allclose(a, b, rtol=1e-12, atol=1e-9, equal_nan=True), (mode, price)


def test_start_costs_in_milp_dp_and_tblp(convex: VehicleParams) -> None:
    maps = step_maps(convex, ece15())
    cap = convex.battery.energy_capacity_j
    b = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap, min_energy_j=0.0,
             max_energy_j=cap)
    highs = HighsBackend(mip_rel_gap=1e-6)
    ref = solve_milp(maps, highs, **b)
    assert ref.ok
    # The objective is the running fuel plus the start fuel of every start, and so is fuel_j.
    running = float(np.sum(ref.values['fuel_power_w']) * maps.time_step_s)
    assert ref.fuel_j == pytest.approx(running + ref.engine_starts * convex.engine.start_fuel_j)
    assert ref.objective_j == pytest.approx(ref.fuel_j, abs=10.0)  # up to delta E_N
    lp = milp(maps, **b).linear_program()
    assert lp.columns['engine_start'].stop - lp.columns['engine_start'].start == maps.steps
    bound = solve_relaxed(maps, highs, **b)
    assert bound.objective_j <= ref.objective_j + 1e-6 * abs(ref.objective_j)
    for result in (tblp(maps, FastBackend(), **b), tblp(maps, HighsBackend(), **b), dp(maps, **b)):
        assert result.ok, result.method
        assert result.objective_j >= ref.objective_j * (1 - 1e-4), result.method
        assert result.objective_j <= ref.objective_j * 1.005, result.method
    # The scheduled LP adds its schedule's starts as a constant, on both backends.
    sched = scheduled(maps, ref.engine_on, **b)
    starts = engine_starts(ref.engine_on)
    assert sched.start_cost_j() == pytest.approx(starts * convex.engine.start_fuel_j)
    fast, exact = FastBackend().solve(sched), HighsBackend().solve(sched)
    assert fast.objective == pytest.approx(exact.objective, rel=1e-6)
    assert fast.objective == pytest.approx(ref.objective_j, rel=1e-4)


@pytest.mark.parametrize(('cycle', 'low'), [('synthetic-1', 0.0), ('nedc', 0.4), ('eudc', 0.4)])
def test_start_costs_tblp_finds_the_few_long_intervals(convex: VehicleParams, cycle: str,
                                                       low: float) -> None:
    """With 5 g per start the optimum runs the engine in a few long intervals (issue 11).

    TB-LP was +0.83 % above DP on synthetic-1 and +3.2 % on NEDC with the lower bound at 0.4:
    its plans add whole intervals at once (NEDC's four ECE-15 alike), and single moves of an
    interval end cannot move engine-on time from one interval to another. EUDC with the bound
    at 0.4 was +1.06 %: the optimum trades 35 steps of charging early for 63 later, which only
    the unequal transfers reach.
    """
    maps = step_maps(convex, load_cycle(cycle))
    cap = convex.battery.energy_capacity_j
    b = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap, min_energy_j=low * cap,
             max_energy_j=cap)
    res = tblp(maps, FastBackend(), **b)
    ref = dp(maps, **b)
    assert res.ok and ref.ok
    assert res.objective_j <= ref.objective_j * 1.005


def test_a_running_engine_before_the_horizon_saves_its_start(convex: VehicleParams) -> None:
    maps = step_maps(convex, ece15())
    schedule = maps.engine_available.copy()
    schedule[: int(np.argmax(schedule))] = False
    first = int(np.argmax(schedule))
    window = maps.window(first, maps.steps)
    b = dict(initial_energy_j=2e6, target_energy_j=2e6)
    off = scheduled(window, schedule[first:], **b)
    on = scheduled(window, schedule[first:], initial_engine_on=True, **b)
    assert off.start_cost_j() - on.start_cost_j() == pytest.approx(convex.engine.start_fuel_j)
    assert (HighsBackend().solve(off).objective - FastBackend().solve(on).objective
            == pytest.approx(convex.engine.start_fuel_j, rel=1e-6))
    running = tblp(window, FastBackend(), initial_engine_on=True, **b)
    assert running.ok
    counted = objective_j(running.values, 1.0, DEFAULT_SLACK_PENALTY,
                          start_fuel_j=convex.engine.start_fuel_j)
    saved = convex.engine.start_fuel_j if running.engine_on[0] else 0.0
    assert counted - running.objective_j == pytest.approx(saved, abs=1e-6)


def test_online_supervisor_counts_and_prices_engine_starts(convex: VehicleParams) -> None:
    """The closed loop on the convex car (issue 11 item 2: the supervisor respects starts).

    The price mode's plan came from each step's engine advantage alone, so the drive started
    the engine 32 times on EUDC (52 on NEDC), and the bus counted no start fuel. Now the plan is
    the priced two-state path (1 start here) and the bus charges each off-to-on step its start
    fuel.
    """
    cycle = load_cycle('eudc')
    setup = DriveSetup(vehicle=convex, cycle=cycle,
                       params=SupervisorParams().with_changes(horizon_steps=30),
                       preview=PreviewParams(steps=30, noise=0.1, seed=0))
    result = drive(setup, clock=VirtualClock())
    on = np.asarray(result.engine_on, dtype=bool)
    starts = engine_starts(on)
    assert result.fallbacks == 0
    assert 1 <= starts <= 3  # the offline optimum starts once or twice
    # The bus's fuel: the plant's fuel power of every step plus the starts.
    maps = step_maps(convex, cycle)
    plant = simulate(maps, on, np.asarray(result.motor_power_w),
                     0.5 * convex.battery.energy_capacity_j)
    running_j = float(np.sum(plant.fuel_power_w) * maps.time_step_s)
    assert result.fuel_j == pytest.approx(running_j + starts * convex.engine.start_fuel_j,
                                          rel=1e-9)


def test_supervisor_gives_the_end_credit_only_to_full_horizons(convex: VehicleParams,
                                                                vehicle: VehicleParams) -> None:
    """``price_end_credit``: a horizon cut by the planner, not one that shows the trip's end."""
    from hev_ems.online.supervisor import Horizon, Supervisor

    seen: list[dict] = []

    def spy(maps, backend, **kwargs):  # noqa: ANN001, ANN003, ANN202
        seen.append(kwargs)
        return tblp(maps, backend, **kwargs)

    maps = step_maps(convex, load_cycle('eudc'))
    params = SupervisorParams().with_changes(horizon_steps=20, price_end_credit=0.5)
    for car, steps, credit in ((convex, 20, 0.5), (convex, 12, None), (vehicle, 20, None)):
        sup = Supervisor(car, params, solver=spy)
        sl = slice(100, 100 + steps)
        sup.step(Horizon(speed_m_s=maps.speed_m_s[sl], gear=maps.gear[sl],
                         power_request_w=maps.power_request_w[sl],
                         battery_energy_j=0.5 * car.battery.energy_capacity_j))
        assert seen[-1].get('end_credit') == credit, (car.name, steps)
