"""Physical validity (issue 9): every trajectory passes the plant check, both backends agree."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from convex_cases import convex_params, convex_vehicle
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from hev_ems.algorithms.dp import dp
from hev_ems.algorithms.ecms import EcmsMode, EcmsOptions, best_constant_factor, ecms
from hev_ems.algorithms.reference import solve_milp
from hev_ems.algorithms.tblp import TblpOptions, tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.errors import ConfigError, PlantCheckError
from hev_ems.powertrain.config import VehicleParams
from hev_ems.powertrain.cycles import Cycle, eudc
from hev_ems.powertrain.model import choose_gears, max_internal_power_w, step_maps
from hev_ems.powertrain.plant_check import realise
from hev_ems.problems import FinalEnergy, relaxed, scheduled
from hev_ems.results import STRICT_PLANT_CHECK_ENV
from hev_ems.solution import SolveStatus


def _bounds(capacity: float, start: float, target: float, low: float = 0.0,
            high: float = 1.0) -> dict[str, float]:
    return dict(initial_energy_j=start * capacity, target_energy_j=target * capacity,
                min_energy_j=low * capacity, max_energy_j=high * capacity)


def test_unreachable_depletion_ends_above_the_target_with_every_method(
    ece_maps, capacity: float  # noqa: ANN001
) -> None:
    """Issue 9, case 1: 0.9 -> 0.1 on ECE-15 cannot be driven; every method ends at ~0.83."""
    b = _bounds(capacity, 0.9, 0.1)
    results = {
        'tblp fast': tblp(ece_maps, FastBackend(), **b),
        'tblp highs': tblp(ece_maps, HighsBackend(), **b),
        'milp': solve_milp(ece_maps, HighsBackend(), **b),
        'dp': dp(ece_maps, **b),
        'ecms': ecms(ece_maps, options=EcmsOptions(
            mode=EcmsMode.CONSTANT, factor=best_constant_factor(ece_maps, **b)), **b),
    }
    reference = results['dp']
    for name, res in results.items():
        assert res.ok, name
        assert res.plant_check is not None and res.plant_check.ok, name
        assert res.final_energy_j > 0.5 * capacity, name  # far above the target: no waste
        assert res.final_energy_j == pytest.approx(reference.final_energy_j,
                                                   abs=0.005 * capacity), name
        assert res.fuel_j == pytest.approx(reference.fuel_j, rel=0.005, abs=0.005 * 1e6), name
        # no step holds more internal battery power than its motor and auxiliaries draw
        assert res.plant_check.realised_waste_j < 1.0, name


def test_exact_final_energy_below_the_regeneration_is_braked_away(
    ece_maps, capacity: float  # noqa: ANN001
) -> None:
    """The paper's exact E_N = 0.1 from 0.9 on ECE-15: the LPs throw energy away, each step at
    most what its motor can brake away (the motor against the brakes); once 22 kW were drawn at
    standstill, and until 2026-12-24 the plans failed the plant check. Now every method drives
    it on the plant, and no standstill step draws more than the auxiliaries."""
    b = _bounds(capacity, 0.9, 0.1)
    cap = max_internal_power_w(ece_maps)
    standstill = ece_maps.speed_m_s < 1e-6
    results = (tblp(ece_maps, FastBackend(), final_energy=FinalEnergy.EXACT, **b),
               tblp(ece_maps, HighsBackend(), final_energy=FinalEnergy.EXACT, **b),
               solve_milp(ece_maps, HighsBackend(), final_energy=FinalEnergy.EXACT, **b),
               solve_milp(ece_maps, HighsBackend(), projected=False,
                          final_energy=FinalEnergy.EXACT, **b))
    for res in results:
        assert res.status is SolveStatus.OPTIMAL and res.ok, res.method
        assert res.plant_check is not None and res.plant_check.ok
        assert res.plant_check.realised_waste_j > 0.5 * 0.8 * capacity  # most of it braked
        assert res.final_energy_j == pytest.approx(0.1 * capacity, abs=1.0)
        assert res.fuel_j == 0.0
        drawn = np.asarray(res.values['internal_power_w'])
        assert np.all(drawn <= cap + 1e-3)
        assert np.all(drawn[standstill] <= ece_maps.auxiliary_power_w
                      / ece_maps.discharge_efficiency + 1e-3)


def test_more_than_the_motor_can_brake_away_is_infeasible_on_both_backends(
    vehicle: VehicleParams, capacity: float
) -> None:
    """At standstill only the auxiliaries draw: an exact target 0.2 below the start cannot be
    met, and both backends say so (the fast one hands the part to HiGHS)."""
    cyc = Cycle(name='standstill', time_step_s=1.0, speed_m_s=np.zeros(61),
                gear=np.zeros(60, dtype=int), grade_rad=np.zeros(60))
    maps = step_maps(vehicle, cyc)
    b = dict(_bounds(capacity, 0.7, 0.5), final_energy=FinalEnergy.EXACT)
    prob = scheduled(maps, np.zeros(60, dtype=bool), **b)
    fast, ref = FastBackend().solve(prob), HighsBackend().solve(prob)
    assert fast.status is ref.status is SolveStatus.INFEASIBLE


def test_a_full_battery_downhill_is_braked_not_dumped(vehicle: VehicleParams,
                                                      capacity: float) -> None:
    """QA 2026-12-24: 200 s at 50 km/h down 6 % from 0.9 in [0, 1]. The LPs put 970 kJ of
    surplus into one step's P_i (1 MW), which no brake can realise: TB-LP and the MILP were
    not_realizable while DP drove it at 0 g. With each step's P_i bounded by what the motor
    can draw, both backends and both MILP forms plan it on the plant."""
    speed = np.full(201, 50.0 / 3.6)
    cyc = Cycle(name='downhill', time_step_s=1.0, speed_m_s=speed, gear=np.zeros(200, dtype=int),
                grade_rad=np.full(200, math.atan(-0.06)))
    cyc = dataclasses.replace(cyc, gear=choose_gears(cyc, vehicle))
    maps = step_maps(vehicle, cyc)
    b = _bounds(capacity, 0.9, 0.9)
    results = [tblp(maps, FastBackend(), **b), tblp(maps, HighsBackend(), **b),
               solve_milp(maps, HighsBackend(), **b),
               solve_milp(maps, HighsBackend(), projected=False, **b), dp(maps, **b)]
    for res in results:
        assert res.status is SolveStatus.OPTIMAL and res.ok, res.method
        assert res.plant_check is not None and res.plant_check.ok, res.method
        assert res.fuel_j == 0.0 and res.final_energy_j >= 0.9 * capacity - 1.0
        assert np.max(res.values['battery_energy_j']) <= capacity + 1.0
    # the LP itself, before any realisation: no step above what its motor can draw
    lp = HighsBackend().solve(scheduled(maps, np.zeros(200, dtype=bool), **b))
    assert lp.ok and np.all(lp.values['internal_power_w'] <= max_internal_power_w(maps) + 1e-3)


def test_a_plan_stopped_at_its_time_limit_is_checked_too(
    ece_maps, capacity: float, monkeypatch: pytest.MonkeyPatch  # noqa: ANN001
) -> None:
    """A MILP's incumbent at its time limit is offered as a trajectory: one that fails the
    plant check is not_realizable (a time-limited MILP once left E_b,max by 7 % with exit 0)."""
    from hev_ems.problems import DEFAULT_SLACK_PENALTY
    from hev_ems.results import realised

    monkeypatch.delenv(STRICT_PLANT_CHECK_ENV)
    b = _bounds(capacity, 0.5, 0.5, 0.2, 0.8)
    res = solve_milp(ece_maps, HighsBackend(), **b)
    stopped = dataclasses.replace(res, status=SolveStatus.TIME_LIMIT,
                                  values=_drawn_at_standstill(ece_maps, res.values))
    again = realised(stopped, ece_maps, final_energy=FinalEnergy.AT_LEAST,
                     slack_penalty=DEFAULT_SLACK_PENALTY, **b)
    assert again.plant_check is not None and not again.plant_check.ok
    assert again.status is SolveStatus.NOT_REALIZABLE


def _drawn_at_standstill(maps, values):  # noqa: ANN001, ANN202
    """The values with 2 kW more P_i at a standstill (energy into nothing: not a plan)."""
    out = {k: np.array(v, dtype=float) for k, v in values.items()}
    k = int(np.flatnonzero(maps.speed_m_s < 1e-6)[3])
    out['internal_power_w'][k] += 2000.0
    out['battery_energy_j'][k + 1:] -= 2000.0 * maps.time_step_s
    return out


def test_strict_mode_raises_on_an_optimal_result_that_fails(
    ece_maps, capacity: float  # noqa: ANN001
) -> None:
    from hev_ems.problems import DEFAULT_SLACK_PENALTY
    from hev_ems.results import realised

    b = _bounds(capacity, 0.5, 0.5, 0.2, 0.8)
    res = tblp(ece_maps, FastBackend(), **b)
    bad = dataclasses.replace(res, values=_drawn_at_standstill(ece_maps, res.values))
    with pytest.raises(PlantCheckError, match='fails the plant check'):
        realised(bad, ece_maps, final_energy=FinalEnergy.AT_LEAST,
                 slack_penalty=DEFAULT_SLACK_PENALTY, **b)


def test_exact_final_energy_where_it_is_reachable(nedc_maps, capacity: float) -> None:  # noqa: ANN001
    b = _bounds(capacity, 0.5, 0.45, 0.2, 0.8)
    res = tblp(nedc_maps, FastBackend(), final_energy=FinalEnergy.EXACT, **b)
    assert res.ok and res.plant_check is not None and res.plant_check.ok
    assert res.final_energy_j == pytest.approx(0.45 * capacity, abs=1.0)
    at_least = tblp(nedc_maps, FastBackend(), **b)
    assert at_least.fuel_j == pytest.approx(res.fuel_j, rel=1e-9)  # the energy has a price


def test_tight_window_surplus_is_braked_away_not_drawn_at_standstill(
    vehicle: VehicleParams, capacity: float
) -> None:
    """A part that must end at its bound with surplus regenerates less (found 2026-12-15).

    EUDC in [0.45, 0.55] with E_N = target: the fast backend spread the surplus evenly over
    every step, standstill included, so TB-LP's plan failed the plant check. The surplus must
    go where the brakes can take it: both backends pass (strict mode raises otherwise) and
    agree.
    """
    maps = step_maps(vehicle, eudc())
    b = _bounds(capacity, 0.5, 0.5, 0.45, 0.55)
    fast = tblp(maps, FastBackend(), final_energy=FinalEnergy.EXACT, **b)
    highs = tblp(maps, HighsBackend(), final_energy=FinalEnergy.EXACT, **b)
    assert fast.status is SolveStatus.OPTIMAL and highs.status is SolveStatus.OPTIMAL
    assert fast.plant_check.ok and fast.plant_check.realised_waste_j > 1.0
    assert fast.fuel_j == pytest.approx(highs.fuel_j, rel=1e-6)


def test_plant_check_catches_waste_fuel_and_bound_errors(ece_maps, capacity: float) -> None:  # noqa: ANN001
    b = _bounds(capacity, 0.5, 0.5, 0.2, 0.8)
    res = tblp(ece_maps, FastBackend(), **b)
    kwargs = dict(initial_energy_j=b['initial_energy_j'], target_energy_j=b['target_energy_j'],
                  min_energy_j=b['min_energy_j'], max_energy_j=b['max_energy_j'])
    _, good = realise(ece_maps, res.values, **kwargs)
    assert good.ok and good.power_residual_w < 1e-6 and good.energy_residual_j < 1e-3
    standstill = int(np.flatnonzero(ece_maps.speed_m_s < 1e-6)[3])
    wasted = {k: np.array(v, dtype=float) for k, v in res.values.items()}
    wasted['internal_power_w'][standstill] += 2000.0  # 2 kW from the battery into nothing
    wasted['battery_energy_j'][standstill + 1:] -= 2000.0 * ece_maps.time_step_s
    _, bad = realise(ece_maps, wasted, **kwargs)
    assert not bad.ok and bad.power_residual_w == pytest.approx(2000.0, rel=1e-6)
    fuel = {k: np.array(v, dtype=float) for k, v in res.values.items()}
    fuel['fuel_power_w'][np.argmax(fuel['fuel_power_w'])] *= 0.9
    assert not realise(ece_maps, fuel, **kwargs)[1].ok
    narrow = dict(kwargs, max_energy_j=float(np.max(res.values['battery_energy_j'])) - 10.0)
    out_of_bounds = realise(ece_maps, res.values, **narrow)[1]
    assert out_of_bounds.bound_violation_j == pytest.approx(10.0)
    assert not out_of_bounds.ok  # 10 J > 1 J + 1e-6 x 0.8 x 5.76 MJ


def test_split_point_needing_slack_is_infeasible_on_both_backends(
    vehicle: VehicleParams, capacity: float
) -> None:
    """Issue 9, case 2: a narrow window that the auxiliaries leave at the first standstill."""
    t = np.arange(601.0)
    speed = np.where(t < 10, 0.0, np.minimum((t - 10) * 1.1, 33.0))
    speed[250:280] = np.linspace(33.0, 0.0, 30)
    speed[280:300] = 0.0
    speed[300:] = np.minimum((t[300:] - 300) * 1.1, 33.0)
    cyc = Cycle(name='high-speed', time_step_s=1.0, speed_m_s=speed,
                gear=np.zeros(600, dtype=int), grade_rad=np.zeros(600))
    cyc = dataclasses.replace(cyc, gear=choose_gears(cyc, vehicle))
    maps = step_maps(vehicle, cyc)
    b = _bounds(capacity, 0.3, 0.35, 0.3, 0.35)
    problems = [relaxed(maps, **b), scheduled(maps, maps.engine_available, **b)]
    for prob in problems:
        fast, ref = FastBackend().solve(prob), HighsBackend().solve(prob)
        assert fast.status is ref.status, prob.kind
    assert problems and FastBackend().solve(problems[0]).status is SolveStatus.INFEASIBLE
    res = tblp(maps, FastBackend(), **b)
    assert not res.ok and res.status is SolveStatus.INFEASIBLE


def test_threshold_tolerance_has_the_node_range() -> None:
    for bad in (1e-300, 0.0, 0.9, math.nan):
        with pytest.raises(ConfigError, match=r'threshold_tol = .* is outside \[1e-09, 0.5\]'):
            TblpOptions(threshold_tol=bad)


@st.composite
def bounded_case(draw):  # noqa: ANN001, ANN201
    n = draw(st.integers(5, 40))
    accel = np.array(draw(st.lists(st.floats(-3.0, 2.0), min_size=n, max_size=n)))
    speed = np.clip(np.concatenate(([0.0], np.cumsum(accel))), 0.0, 35.0)
    stops = np.array(draw(st.lists(st.booleans(), min_size=n + 1, max_size=n + 1)))
    speed[stops & (speed < 3.0)] = 0.0  # standstills: the auxiliaries drain the battery there
    gear = np.array(draw(st.lists(st.integers(0, 5), min_size=n, max_size=n)))
    gear = np.where(draw(st.booleans()), gear, 0)  # 0: the gear rule chooses
    hill = draw(st.floats(-0.06, 0.06))
    grade = hill * np.sin(np.arange(n) * draw(st.floats(0.05, 0.6)))
    scale = draw(st.floats(0.6, 1.6))
    # No auxiliary load, or a physical one: with a battery at its bound at standstill, a load of
    # 1e-7 W drains 1e-7 J per step, which HiGHS calls infeasible (its feasibility tolerance)
    # and the fast backend accepts as round-off (PATH_TOLERANCE_J); a CI run drew 1.2e-7 W.
    aux = draw(st.one_of(st.just(0.0), st.floats(1.0, 3000.0)))
    capacity = draw(st.sampled_from([2e5, 1e6, 5.76e6]))
    low = draw(st.floats(0.0, 0.6))
    width = draw(st.floats(0.02, 1.0 - low))
    start = draw(st.floats(low, low + width))
    target = draw(st.floats(0.0, 1.0))  # anywhere: depletions that need dissipation too
    exact = draw(st.booleans())
    seed = draw(st.integers(0, 2**16))
    return speed, gear, grade, scale, aux, capacity, low, width, start, target, exact, seed


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=bounded_case(), convex=st.one_of(st.none(), convex_params()))
def test_hypothesis_backends_agree_and_trajectories_are_physical(
    case, convex, vehicle: VehicleParams  # noqa: ANN001
) -> None:
    """Also on random convex vehicles (extra fuel, motor and battery segments, start costs)."""
    speed, gear, grade, scale, aux, capacity, low, width, start, target, exact, seed = case
    veh = dataclasses.replace(
        vehicle if convex is None else convex_vehicle(vehicle, convex),
        motor=dataclasses.replace(vehicle.motor, max_power_w=vehicle.motor.max_power_w * scale),
        battery=dataclasses.replace(vehicle.battery, auxiliary_power_w=aux,
                                    energy_capacity_j=capacity),
    )
    cyc = Cycle(name='random', time_step_s=1.0, speed_m_s=speed, gear=gear, grade_rad=grade)
    if not gear.any():
        cyc = dataclasses.replace(cyc, gear=choose_gears(cyc, veh))
    maps = step_maps(veh, cyc)
    final = FinalEnergy.EXACT if exact else FinalEnergy.AT_LEAST
    b = dict(initial_energy_j=start * capacity,
             target_energy_j=min(max(target, low), low + width) * capacity,
             min_energy_j=low * capacity, max_energy_j=(low + width) * capacity,
             final_energy=final)
    rng = np.random.default_rng(seed)
    schedule = rng.random(maps.steps) < rng.random()
    fast, highs = FastBackend(), HighsBackend(warm_start=False)
    tol = 1e-6 * capacity + 1e-3
    for prob in (relaxed(maps, **b), scheduled(maps, schedule, **b),
                 scheduled(maps, maps.engine_available, **b)):
        a, r = fast.solve(prob), highs.solve(prob)
        assert a.status is r.status, (prob.kind, a.status, r.status)
        event(f'{prob.kind.value}: {r.status.value}')
        if not r.ok:
            continue
        assert a.objective == pytest.approx(r.objective, rel=1e-6, abs=1e-3)
        e = np.asarray(a.values['battery_energy_j'])
        np.testing.assert_allclose(np.diff(e), -a.values['internal_power_w'], atol=1e-6)  # Eq. 24
        assert e[0] == b['initial_energy_j']
        assert np.all(e[1:] >= b['min_energy_j'] - tol)
        assert np.all(e[1:] <= b['max_energy_j'] + tol)
        assert e[-1] + a.values['terminal_slack_j'][0] >= b['target_energy_j'] - tol
        if prob.kind.value == 'scheduled':  # a plan (b_e fixed): it must drive on the plant
            for values in (a.values, r.values):
                check = realise(maps, values, initial_energy_j=b['initial_energy_j'],
                                target_energy_j=b['target_energy_j'],
                                min_energy_j=b['min_energy_j'], max_energy_j=b['max_energy_j'],
                                exact_final=exact)[1]
                # E_N >= target never needs dissipation; the exact Eq. (25) may (then it fails)
                assert check.ok or (exact and check.realised_waste_j > 1.0), check
    # Every strategy: a result that says optimal passed the plant check (strict mode raises else)
    # and keeps the bounds at every step, the last one included.
    if not exact:
        plain = {k: v for k, v in b.items() if k != 'final_energy'}
        results = [tblp(maps, fast, **b), solve_milp(maps, highs, time_limit_s=10.0, **b),
                   ecms(maps, **plain)]
        try:
            results.append(dp(maps, **plain))
        except ConfigError:  # a window a few joules wide: no grid of 1601 points fits
            event('dp: grid refused')
        for res in results:
            event(f'{res.method}: {res.status.value}')
            if res.ok:
                assert res.plant_check is not None and res.plant_check.ok
                e = res.values['battery_energy_j']
                assert np.all(e[1:] >= b['min_energy_j'] - tol)
                assert np.all(e[1:] <= b['max_energy_j'] + tol)


# --- the simulated vehicle's battery never holds less than nothing or more than its capacity --
def _bus(energy_frac: float, cycle: Cycle) -> tuple[object, float]:
    from hev_ems.online.simulation import BusSimulator
    from hev_ems.powertrain.config import load_vehicle

    vehicle = load_vehicle()
    cap = vehicle.battery.energy_capacity_j
    return BusSimulator(vehicle=vehicle, cycle=cycle, initial_energy_j=energy_frac * cap), cap


def test_an_empty_battery_cuts_the_motor_and_counts_what_it_cannot_supply() -> None:
    cruise = Cycle(name='cruise', time_step_s=1.0, speed_m_s=np.full(6, 15.0), gear=None,
                   grade_rad=np.zeros(5))
    bus, cap = _bus(0.0, cruise)
    rec = bus.apply(False, 20e3)  # electric drive from an empty battery
    assert rec.battery_limited and rec.motor_power_w <= 1e-6 and bus.energy_j >= 0.0
    assert rec.unmet_power_w > 0.0  # the engine is off: the request goes unmet
    rec = bus.apply(True, 20e3)  # the engine on: it takes over what the motor may not deliver
    assert rec.battery_limited and bus.energy_j >= 0.0 and rec.engine_power_w > 0.0
    assert rec.unmet_power_w == pytest.approx(0.0, abs=1e-6)
    stop = Cycle(name='stop', time_step_s=1.0, speed_m_s=np.zeros(4), gear=None,
                 grade_rad=np.zeros(3))
    bus, _ = _bus(0.0, stop)
    rec = bus.apply(False, 0.0)  # at standstill nothing can feed the auxiliaries
    aux = bus.vehicle.battery.auxiliary_power_w
    assert bus.energy_j == 0.0 and rec.battery_limited
    assert rec.unmet_power_w == pytest.approx(aux / bus.vehicle.battery.discharge_efficiency,
                                              rel=0.05)


def test_a_full_battery_takes_no_more_charge() -> None:
    cruise = Cycle(name='cruise', time_step_s=1.0, speed_m_s=np.full(4, 15.0), gear=None,
                   grade_rad=np.zeros(3))
    bus, cap = _bus(1.0, cruise)
    rec = bus.apply(True, -20e3)  # charging while the engine drives
    assert rec.battery_limited and bus.energy_j <= cap
    assert bus.energy_j == pytest.approx(cap, rel=1e-9)


def test_a_drive_started_on_an_empty_battery_stays_physical() -> None:
    from hev_ems.online.closed_loop import DriveSetup, drive
    from hev_ems.online.supervisor import SupervisorParams
    from hev_ems.powertrain.config import load_vehicle
    from hev_ems.powertrain.cycles import ece15

    result = drive(DriveSetup(vehicle=load_vehicle(), cycle=ece15(), params=SupervisorParams(),
                              initial_energy_frac=0.0))
    assert min(result.battery_energy_j) >= 0.0  # it was -10.8 kJ before the bus's limits
    assert result.unmet_energy_j > 1e3


def test_a_trajectory_is_a_plan_the_plant_drives_and_a_relaxation_never_is(
        ece_maps, capacity: float) -> None:  # noqa: ANN001
    from hev_ems.algorithms.reference import solve_relaxed

    b = _bounds(capacity, 0.5, 0.5)
    plan = tblp(ece_maps, FastBackend(), **b)
    assert plan.is_trajectory()
    assert not solve_relaxed(ece_maps, HighsBackend(), **b).is_trajectory()  # a bound
    short = tblp(ece_maps, FastBackend(), **_bounds(capacity, 0.5, 1.0))  # needs slack
    assert short.slack_j > 1.0 and not short.is_trajectory()
    assert not short.is_trajectory(slack_tolerance_j=1.0)
