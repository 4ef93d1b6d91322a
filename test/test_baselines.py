"""Dynamic programming and ECMS on the exact model, against the MILP and the relaxed LP."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hev_ems.algorithms.dp import DpOptions, dp, dp_convergence
from hev_ems.algorithms.ecms import (
    EcmsController,
    EcmsMode,
    EcmsOptions,
    best_constant_factor,
    ecms,
    step_minimum,
)
from hev_ems.algorithms.reference import solve_milp, solve_relaxed
from hev_ems.backends.highs import HighsBackend
from hev_ems.errors import ConfigError
from hev_ems.powertrain.cycles import ece15
from hev_ems.powertrain.model import StepMaps, simulate
from hev_ems.powertrain.plant import PlantStep
from hev_ems.problems import DEFAULT_SLACK_PENALTY
from hev_ems.report import write_csv
from hev_ems.results import StrategyResult
from hev_ems.solution import SolveStatus
from hev_ems.stepopt import EngineMode, candidates

REQUIRED_KEYS = (
    'fuel_power_w',
    'engine_power_w',
    'engine_on',
    'motor_power_w',
    'battery_energy_j',
    'internal_power_w',
    'battery_power_w',
    'slack_power_w',
    'terminal_slack_j',
)


def _bounds(capacity: float, low: float = 0.0, high: float = 1.0) -> dict[str, float]:
    return {
        'initial_energy_j': 0.5 * capacity,
        'target_energy_j': 0.5 * capacity,
        'min_energy_j': low * capacity,
        'max_energy_j': high * capacity,
    }


@pytest.fixture(scope='module')
def nedc_reference(nedc_maps: StepMaps, capacity: float) -> tuple[StrategyResult, StrategyResult]:
    """The MILP (about 9 s with HiGHS) and the relaxed LP of NEDC, solved once."""
    bounds = _bounds(capacity)
    milp = solve_milp(nedc_maps, HighsBackend(), **bounds)
    assert milp.ok
    return milp, solve_relaxed(nedc_maps, HighsBackend(), **bounds)


@pytest.fixture(scope='module')
def ece_reference(ece_maps: StepMaps, capacity: float) -> tuple[StrategyResult, StrategyResult]:
    bounds = _bounds(capacity)
    milp = solve_milp(ece_maps, HighsBackend(), **bounds)
    assert milp.ok
    return milp, solve_relaxed(ece_maps, HighsBackend(), **bounds)


def _check_plant(result: StrategyResult, maps: StepMaps, bounds: dict[str, float]) -> None:
    """Keys, shapes, actuator limits, fuel >= 0, and agreement with the plant simulation."""
    v = result.values
    for key in REQUIRED_KEYS:
        assert key in v, key
    n = maps.steps
    assert np.shape(v['battery_energy_j']) == (n + 1,)
    assert np.shape(v['terminal_slack_j']) == (1,)
    assert np.shape(v['motor_power_w']) == (n,)
    tol = 1e-6
    assert np.all(v['fuel_power_w'] >= 0.0)
    assert np.all(v['motor_power_w'] >= maps.motor_min_power_w - tol)
    assert np.all(v['motor_power_w'] <= maps.motor_max_power_w + tol)
    on = result.engine_on
    assert not np.any(on & ~maps.engine_available)
    assert np.all(v['engine_power_w'][~on] == 0.0)
    assert np.all(v['engine_power_w'] >= -maps.engine_drag_power_w - tol)
    assert np.all(v['engine_power_w'] <= maps.engine_max_power_w + tol)
    traj = simulate(maps, on, v['motor_power_w'], bounds['initial_energy_j'])
    np.testing.assert_allclose(traj.fuel_power_w, v['fuel_power_w'], atol=1e-6)
    np.testing.assert_allclose(traj.battery_energy_j, v['battery_energy_j'], atol=1e-3)
    assert result.fuel_j == pytest.approx(traj.fuel_energy_j(maps.time_step_s), rel=1e-12)


# --- options -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ('field', 'value'),
    [('grid_points', 2), ('grid_points', 10.5), ('control_levels', 1), ('slack_penalty', 0.0)],
)
def test_dp_options_name_the_bad_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        DpOptions(**{field: value})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ('field', 'value'),
    [('mode', 'sometimes'), ('factor', 20.0), ('kp', -1.0), ('ki', math.nan),
     ('max_factor', 0.0)],
)
def test_ecms_options_name_the_bad_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        EcmsOptions(**{field: value})  # type: ignore[arg-type]


def test_ecms_mode_accepts_strings() -> None:
    assert EcmsOptions(mode='constant').mode is EcmsMode.CONSTANT  # type: ignore[arg-type]


# --- dynamic programming ---------------------------------------------------------------------


def test_dp_converges_towards_the_milp_on_ece(
    ece_maps: StepMaps, capacity: float, ece_reference: tuple[StrategyResult, StrategyResult]
) -> None:
    milp, relaxed = ece_reference
    runs = dp_convergence(ece_maps, (101, 401, 1601), **_bounds(capacity))
    gaps = {n: r.fuel_j / milp.fuel_j - 1.0 for n, r in runs.items()}
    assert gaps[1601] < gaps[401] < gaps[101]
    assert gaps[1601] < 0.01
    # Measured 0.025 %; without the lattices shifted along the electric move about 0.7 %.
    assert gaps[1601] < 0.002
    for run in runs.values():
        assert run.ok
        # Never better than the global optimum (bar the MIP gap) or the relaxed lower bound.
        assert run.fuel_j >= milp.dual_bound_j * (1.0 - 1e-9)
        assert run.fuel_j >= relaxed.fuel_j


def test_dp_default_grid_on_nedc_is_within_half_a_percent(
    nedc_maps: StepMaps, capacity: float, nedc_reference: tuple[StrategyResult, StrategyResult]
) -> None:
    milp, relaxed = nedc_reference
    bounds = _bounds(capacity)
    result = dp(nedc_maps, **bounds)
    assert result.ok and result.method == 'dp'
    assert milp.dual_bound_j * (1.0 - 1e-9) <= result.fuel_j <= 1.005 * milp.fuel_j
    assert result.fuel_j >= relaxed.fuel_j
    _check_plant(result, nedc_maps, bounds)
    assert result.final_energy_j >= bounds['target_energy_j'] - 1e-3
    assert result.final_energy_j <= bounds['target_energy_j'] + 0.01 * capacity


def test_dp_control_levels_also_converge(
    ece_maps: StepMaps, capacity: float, ece_reference: tuple[StrategyResult, StrategyResult]
) -> None:
    milp, _ = ece_reference
    result = dp(ece_maps, **_bounds(capacity), options=DpOptions(control_levels=200))
    assert result.ok
    assert milp.dual_bound_j * (1.0 - 1e-9) <= result.fuel_j <= 1.01 * milp.fuel_j


def test_dp_keeps_active_path_bounds(eudc_maps: StepMaps, capacity: float) -> None:
    bounds = _bounds(capacity, 0.47, 0.53)
    free = dp(eudc_maps, **_bounds(capacity))
    free_energy = free.values['battery_energy_j']
    assert free_energy.min() < bounds['min_energy_j'] or free_energy.max() > bounds['max_energy_j']
    result = dp(eudc_maps, **bounds)
    assert result.ok
    energy = result.values['battery_energy_j']
    assert energy[1:].min() >= bounds['min_energy_j'] - 1e-3
    assert energy.max() <= bounds['max_energy_j'] + 1e-3
    assert result.final_energy_j >= bounds['target_energy_j'] - 1e-3
    assert result.fuel_j >= free.fuel_j  # the bounds can only cost fuel
    _check_plant(result, eudc_maps, bounds)


def test_dp_reports_an_unreachable_target(ece_maps: StepMaps, capacity: float) -> None:
    bounds = _bounds(capacity)
    bounds['target_energy_j'] = capacity
    result = dp(ece_maps, **bounds)
    assert result.status is SolveStatus.INFEASIBLE
    assert result.has_solution
    assert result.values['terminal_slack_j'][0] > 0.0
    # It charges as much as it can: E_N is the most the cycle allows.
    assert result.final_energy_j > 0.6 * capacity


def test_dp_result_writes_the_trajectory_csv(
    ece_maps: StepMaps, capacity: float, tmp_path: Path
) -> None:
    result = dp(ece_maps, **_bounds(capacity), options=DpOptions(grid_points=201))
    path = tmp_path / 'dp.csv'
    write_csv(path, result, ece_maps, ece15())
    assert len(path.read_text().splitlines()) == ece_maps.steps + 1


# --- ECMS ------------------------------------------------------------------------------------


def _brute_force_minimum(maps: StepMaps, factor: float, points: int) -> np.ndarray:
    """min over engine on/off and a dense P_m grid of P_f + s P_i + k_eps unmet, by simulate."""
    best = np.full(maps.steps, np.inf)
    for frac in np.linspace(0.0, 1.0, points):
        motor = maps.motor_min_power_w + frac * (maps.motor_max_power_w - maps.motor_min_power_w)
        for on in (False, True):
            traj = simulate(maps, np.full(maps.steps, on), motor, 0.0)
            cost = (
                traj.fuel_power_w
                + factor * traj.internal_battery_power_w
                + DEFAULT_SLACK_PENALTY * traj.unmet_power_w
            )
            best = np.minimum(best, cost)
    return best


@pytest.mark.parametrize('factor', [1.5, 3.0, 5.0])
def test_ecms_step_minimum_equals_a_brute_force_search(
    nedc_maps: StepMaps, factor: float
) -> None:
    plant = PlantStep.from_maps(nedc_maps)
    point = step_minimum(plant, factor)
    ours = point.cost_w(DEFAULT_SLACK_PENALTY) + factor * point.internal_power_w
    points = 1001
    brute = _brute_force_minimum(nedc_maps, factor, points)
    # The breakpoints are never beaten by any grid point...
    assert np.all(ours <= brute + 1e-6 * np.maximum(1.0, np.abs(brute)))
    # ...and the grid gets as close as its spacing allows (cost slope < 10 W/W).
    spacing = (nedc_maps.motor_max_power_w - nedc_maps.motor_min_power_w) / (points - 1)
    assert np.all(brute - ours <= 10.0 * spacing + 1e-6)
    # The operating point is what the plant does with these setpoints.
    traj = simulate(nedc_maps, point.engine_on, point.motor_power_w, 0.0)
    np.testing.assert_allclose(traj.fuel_power_w, point.fuel_power_w, atol=1e-9)
    np.testing.assert_allclose(
        traj.internal_battery_power_w, point.internal_power_w, atol=1e-9
    )


@pytest.mark.parametrize('factor', [1.5, 3.0, 5.0])
def test_ecms_step_minimum_equals_the_lp_vertices(nedc_maps: StepMaps, factor: float) -> None:
    """The per-step LP vertices of stepopt hold the same optimum (relaxations tight)."""
    lp = np.full(nedc_maps.steps, np.inf)
    for mode in (EngineMode.ON, EngineMode.OFF):
        table = candidates(nedc_maps, mode, DEFAULT_SLACK_PENALTY)
        lp = np.minimum(lp, np.min(table.cost_w + factor * table.internal_power_w, axis=1))
    point = step_minimum(PlantStep.from_maps(nedc_maps), factor)
    ours = point.cost_w(DEFAULT_SLACK_PENALTY) + factor * point.internal_power_w
    np.testing.assert_allclose(ours, lp, rtol=1e-9, atol=1e-6)


def test_ecms_best_constant_factor_on_nedc(
    nedc_maps: StepMaps, capacity: float, nedc_reference: tuple[StrategyResult, StrategyResult]
) -> None:
    milp, relaxed = nedc_reference
    bounds = _bounds(capacity)
    factor = best_constant_factor(nedc_maps, **bounds)
    options = EcmsOptions(mode=EcmsMode.CONSTANT, factor=factor)
    result = ecms(nedc_maps, **bounds, options=options)
    assert result.ok and result.method == 'ecms'
    assert result.final_energy_j >= bounds['target_energy_j'] - 1e-3
    assert milp.fuel_j <= result.fuel_j <= 1.03 * milp.fuel_j
    assert result.fuel_j >= relaxed.fuel_j
    _check_plant(result, nedc_maps, bounds)
    # The smallest such factor: a slightly lower one misses the target.
    lower = ecms(nedc_maps, **bounds, options=replace(options, factor=factor * (1.0 - 1e-3)))
    assert lower.final_energy_j < bounds['target_energy_j']


def test_ecms_constant_shortcut_equals_the_causal_loop(
    nedc_maps: StepMaps, capacity: float
) -> None:
    """The all-at-once path of constant ECMS decides exactly what the controller would."""
    bounds = _bounds(capacity, 0.47, 0.6)
    options = EcmsOptions(mode=EcmsMode.CONSTANT, factor=2.8)
    result = ecms(nedc_maps, **bounds, options=options)
    controller = EcmsController(options, capacity_j=capacity, **_controller_bounds(bounds))
    energy = bounds['initial_energy_j']
    bound_steps = 0
    for k in range(nedc_maps.steps):
        decision = controller.step(nedc_maps, energy, index=k)
        assert decision.motor_power_w == pytest.approx(result.values['motor_power_w'][k])
        assert decision.engine_on == result.engine_on[k]
        energy = decision.next_energy_j
        bound_steps += decision.bound != ''
    assert bound_steps > 0  # the bounds were active, so both paths were exercised
    assert energy == pytest.approx(result.final_energy_j)


def _controller_bounds(bounds: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in bounds.items() if k != 'initial_energy_j'}


def test_ecms_adaptive_stays_within_the_bounds(nedc_maps: StepMaps, capacity: float) -> None:
    bounds = _bounds(capacity, 0.45, 0.55)
    result = ecms(nedc_maps, **bounds, capacity_j=capacity)
    assert result.ok
    energy = result.values['battery_energy_j']
    assert energy.min() >= bounds['min_energy_j'] - 1e-3
    assert energy.max() <= bounds['max_energy_j'] + 1e-3
    factor = result.values['equivalence_factor']
    assert np.ptp(factor) > 0.0  # the PI law acted
    _check_plant(result, nedc_maps, bounds)


def test_ecms_adaptive_pulls_towards_the_reference(ece_maps: StepMaps, capacity: float) -> None:
    """From below the reference the PI law raises s and charges; from above it discharges."""
    results = {}
    for start in (0.3, 0.7):
        bounds = _bounds(capacity)
        bounds['initial_energy_j'] = start * capacity
        results[start] = ecms(ece_maps, **bounds)
        _check_plant(results[start], ece_maps, bounds)
    assert results[0.3].final_energy_j > 0.3 * capacity
    assert results[0.7].final_energy_j < 0.7 * capacity
    assert results[0.3].fuel_j > results[0.7].fuel_j


def test_ecms_controller_forces_charging_below_the_lower_bound(
    eudc_maps: StepMaps, capacity: float
) -> None:
    controller = EcmsController(
        EcmsOptions(mode=EcmsMode.CONSTANT, factor=0.5),
        capacity_j=capacity,
        target_energy_j=0.5 * capacity,
        min_energy_j=0.4 * capacity,
        max_energy_j=capacity,
    )
    moving = int(np.flatnonzero(eudc_maps.engine_available & (eudc_maps.power_request_w > 0))[0])
    cheap = controller.step(eudc_maps, 0.8 * capacity, index=moving)
    assert cheap.internal_power_w > 0.0 and cheap.bound == ''  # s = 0.5: discharging pays
    forced = controller.step(eudc_maps, 0.4 * capacity - 1.0, index=moving)
    assert forced.internal_power_w < 0.0 and forced.engine_on  # below E_min: charge
    assert forced.bound == 'min'


def test_ecms_adaptive_needs_a_capacity(ece_maps: StepMaps) -> None:
    with pytest.raises(ConfigError, match='capacity'):
        ecms(ece_maps, initial_energy_j=1e6, target_energy_j=1e6)


def test_ecms_ending_short_of_the_target_is_infeasible(ece_maps: StepMaps,
                                                       capacity: float) -> None:
    """As DP's: a run short of the target is not a solution of the problem at face value."""
    bounds = _bounds(capacity)
    short = ecms(ece_maps, **bounds, options=EcmsOptions(mode=EcmsMode.CONSTANT, factor=2.5))
    assert short.final_energy_j < bounds['target_energy_j']
    assert short.status is SolveStatus.INFEASIBLE and short.has_solution
    assert short.values['terminal_slack_j'][0] == pytest.approx(
        bounds['target_energy_j'] - short.final_energy_j)
    assert short.plant_check is not None and short.plant_check.ok  # the shortfall is stated
    above = ecms(ece_maps, **bounds, options=EcmsOptions(mode=EcmsMode.CONSTANT, factor=4.0))
    assert above.final_energy_j >= bounds['target_energy_j'] and above.ok


def test_constant_ecms_is_optimal_for_the_final_energy_it_reaches(
    ece_maps: StepMaps, capacity: float
) -> None:
    """Constant ECMS is the fuel optimum for its own final energy: the MILP and DP agree.

    With no bound active, minimising P_f + s P_i at every step minimises the fuel among all
    trajectories that end at the same energy (a Lagrangian argument).
    """
    bounds = _bounds(capacity)
    result = ecms(ece_maps, **bounds, options=EcmsOptions(mode=EcmsMode.CONSTANT, factor=3.0))
    energy = result.values['battery_energy_j']
    assert bounds['min_energy_j'] < energy.min() and energy.max() < bounds['max_energy_j']
    same = {**bounds, 'target_energy_j': result.final_energy_j}
    milp = solve_milp(ece_maps, HighsBackend(), **same)
    assert milp.ok
    assert milp.dual_bound_j * (1.0 - 1e-9) <= result.fuel_j <= milp.fuel_j * (1.0 + 1e-9)
    exact = dp(ece_maps, **same)
    assert result.fuel_j * (1.0 - 1e-9) <= exact.fuel_j <= result.fuel_j * 1.002
