"""The fast backend against HiGHS: same optima on every LP TB-LP solves (issue 5's checks)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from convex_cases import convex_params, convex_vehicle
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hev_ems.algorithms.tblp import TblpOptions, ThresholdRule, tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.errors import SolverError
from hev_ems.powertrain.config import VehicleParams, load_vehicle
from hev_ems.powertrain.cycles import Cycle, hilly_nedc, synthetic
from hev_ems.powertrain.model import step_maps, transmitted_w
from hev_ems.problems import milp, relaxed, scheduled
from hev_ems.results import SLACK_TOLERANCE_J
from hev_ems.solution import SolveStatus

REL = 1e-6


def assert_same(fast, ref, maps, target: float) -> None:  # noqa: ANN001
    """Objective within 1e-6 relative, the same final energy, constraints satisfied."""
    assert fast.ok and ref.ok
    assert fast.objective == pytest.approx(ref.objective, rel=REL, abs=1e-3)
    dt = maps.time_step_s
    # Infeasibility (slack > 0) is detected the same way.
    assert (fast.slack_j(dt) > SLACK_TOLERANCE_J) == (ref.slack_j(dt) > SLACK_TOLERANCE_J)
    v = fast.values
    e = v['battery_energy_j']
    tol = 1e-6 * max(1, target)
    assert e[-1] + v['terminal_slack_j'][0] >= target - tol  # E_N >= target (FinalEnergy)
    assert e[-1] == pytest.approx(ref.values['battery_energy_j'][-1], abs=tol + 1e-3)
    scale = 1e-9 * max(1.0, float(np.max(np.abs(maps.power_request_w))))
    np.testing.assert_allclose(np.diff(e), -v['internal_power_w'] * dt, atol=1e-6)
    assert np.all(v['final_drive_power_w'] + v['slack_power_w'] >= maps.power_request_w - scale)
    assert np.all(v['motor_power_w'] <= maps.motor_max_power_w + scale)
    assert np.all(v['motor_power_w'] >= maps.motor_min_power_w - scale)
    assert np.all(v['engine_power_w'] <= maps.engine_max_power_w + scale)
    assert np.all(v['fuel_power_w'] >= -scale)
    assert np.all(v['slack_power_w'] >= 0.0)
    np.testing.assert_allclose(
        v['engine_gearbox_w'], transmitted_w(v['engine_power_w'], maps.gearbox_efficiency),
        atol=scale * 10)


CYCLES = {
    'nedc': None,
    'hilly': hilly_nedc,
    'synthetic-1': lambda: synthetic(1),
}


@pytest.mark.parametrize('name', list(CYCLES))
def test_relaxed_and_scheduled_match_highs(name: str, vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    maps = nedc_maps if CYCLES[name] is None else step_maps(vehicle, CYCLES[name]())
    e0 = 0.5 * capacity
    fb, hb = FastBackend(), HighsBackend()
    for target in (e0, 0.4 * capacity, 0.6 * capacity):
        prob = relaxed(maps, initial_energy_j=e0, target_energy_j=target)
        ref = hb.solve(prob)
        assert_same(fb.solve(prob), ref, maps, target)
        assert fb.solve(prob).energy_price == pytest.approx(ref.energy_price, rel=1e-6)
        b_rlx = ref.values['engine_on']
        for th in (0.0, 0.1, 0.25, 0.4, 0.6, 0.9):
            prob = scheduled(maps, b_rlx >= th, initial_energy_j=e0, target_energy_j=target)
            assert_same(fb.solve(prob), hb.solve(prob), maps, target)


def test_path_bounds_by_splitting_match_highs(nedc_maps, capacity) -> None:  # noqa: ANN001
    fb, hb = FastBackend(), HighsBackend()
    b_rlx = hb.solve(relaxed(nedc_maps, initial_energy_j=0.5 * capacity,
                             target_energy_j=0.5 * capacity)).values['engine_on']
    for lo, hi in ((0.42, 1.0), (0.45, 0.52), (0.0, 0.51)):
        for th in (0.2, 0.3):
            prob = scheduled(nedc_maps, b_rlx >= th, initial_energy_j=0.5 * capacity,
                             target_energy_j=0.5 * capacity, min_energy_j=lo * capacity,
                             max_energy_j=hi * capacity)
            fast, ref = fb.solve(prob), hb.solve(prob)
            assert fast.objective == pytest.approx(ref.objective, rel=REL)
            e = fast.values['battery_energy_j']
            assert e.min() >= lo * capacity - 1e-3 and e.max() <= hi * capacity + 1e-3


def test_degenerate_steps(vehicle: VehicleParams, capacity: float) -> None:
    """Gear 0, standstill, zero request, braking beyond the motor, unreachable target."""
    speed = np.concatenate([np.zeros(5), np.linspace(0, 30, 11), np.full(5, 30.0),
                            np.linspace(30, 0, 4), np.zeros(3)])
    n = speed.size - 1
    gear = np.where(speed[:-1] > 5.0, 5, 0)
    cyc = Cycle(name='degenerate', time_step_s=1.0, speed_m_s=speed, gear=gear,
                grade_rad=np.zeros(n))
    maps = step_maps(vehicle, cyc)
    assert (maps.power_request_w < maps.motor_min_power_w * 1.2).any()  # hard braking
    fb, hb = FastBackend(), HighsBackend()
    e0 = 0.5 * capacity
    for target in (e0, e0 + 5e5, e0 + 5e7):  # the last cannot be reached: terminal slack
        for sched in (np.zeros(n, bool), np.ones(n, bool), maps.power_request_w > 2e4):
            prob = scheduled(maps, sched, initial_energy_j=e0, target_energy_j=target)
            assert_same(fb.solve(prob), hb.solve(prob), maps, target)
        # The relaxed LP allows no request slack: this cycle is too demanding for it.
        prob = relaxed(maps, initial_energy_j=e0, target_energy_j=target)
        assert hb.solve(prob).status is fb.solve(prob).status is SolveStatus.INFEASIBLE
    gentle = step_maps(vehicle, dataclasses.replace(cyc, speed_m_s=speed / 3))
    prob = relaxed(gentle, initial_energy_j=e0, target_energy_j=e0)
    assert_same(fb.solve(prob), hb.solve(prob), gentle, e0)


def test_fast_refuses_the_milp(ece_maps) -> None:  # noqa: ANN001
    with pytest.raises(SolverError, match='MILP'):
        FastBackend().solve(milp(ece_maps, initial_energy_j=0.0, target_energy_j=0.0))


@pytest.mark.parametrize('rule', list(ThresholdRule))
def test_tblp_same_on_both_backends(rule: ThresholdRule, nedc_maps, capacity) -> None:  # noqa: ANN001
    bounds = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity,
                  min_energy_j=0.4 * capacity, max_energy_j=capacity)
    opts = TblpOptions(rule=rule)
    a = tblp(nedc_maps, FastBackend(), options=opts, **bounds)
    b = tblp(nedc_maps, HighsBackend(), options=opts, **bounds)
    assert a.ok and b.ok
    assert a.objective_j == pytest.approx(b.objective_j, rel=1e-6)
    assert a.segments == b.segments
    # The relaxed LP is degenerate: the backends may return different optimal b_rlx, which can
    # move a step or two across the threshold without changing J.
    assert np.sum(a.engine_on != b.engine_on) <= 0.01 * a.engine_on.size


@st.composite
def random_case(draw):  # noqa: ANN001, ANN201
    n = draw(st.integers(5, 40))
    speeds = draw(st.lists(st.floats(0.0, 35.0), min_size=n + 1, max_size=n + 1))
    speed = np.array(speeds)
    speed[0] = 0.0
    gear = np.array(draw(st.lists(st.integers(0, 5), min_size=n, max_size=n)))
    grade = np.array(draw(st.lists(st.floats(-0.05, 0.05), min_size=n, max_size=n)))
    scale = draw(st.floats(0.6, 1.6))
    eff = draw(st.floats(0.85, 0.99))
    aux = draw(st.floats(0.0, 2000.0))
    target = draw(st.floats(-0.2, 0.2))
    seed = draw(st.integers(0, 2**16))
    return speed, gear, grade, scale, eff, aux, target, seed


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=random_case(), convex=st.one_of(st.none(), convex_params()))
def test_hypothesis_fast_equals_highs(case, convex, vehicle: VehicleParams) -> None:  # noqa: ANN001
    """Also on random convex vehicles (extra fuel, motor and battery segments, start costs)."""
    speed, gear, grade, scale, eff, aux, target, seed = case
    veh = dataclasses.replace(
        vehicle if convex is None else convex_vehicle(vehicle, convex),
        motor=dataclasses.replace(vehicle.motor, max_power_w=vehicle.motor.max_power_w * scale),
        gearbox=dataclasses.replace(vehicle.gearbox, efficiency=eff),
        battery=dataclasses.replace(vehicle.battery, auxiliary_power_w=aux, charge_efficiency=eff),
    )
    cyc = Cycle(name='random', time_step_s=1.0, speed_m_s=speed, gear=gear, grade_rad=grade)
    maps = step_maps(veh, cyc)
    cap = veh.battery.energy_capacity_j
    e0 = 0.5 * cap
    e1 = e0 + target * 1e6
    fb, hb = FastBackend(), HighsBackend(warm_start=False)
    rng = np.random.default_rng(seed)
    rlx = relaxed(maps, initial_energy_j=e0, target_energy_j=e1)
    ref = hb.solve(rlx)
    if ref.ok:
        assert_same(fb.solve(rlx), ref, maps, e1)
    else:  # the relaxed LP has no request slack: a too-weak random vehicle is infeasible
        assert ref.status is fb.solve(rlx).status is SolveStatus.INFEASIBLE
    sched = rng.random(maps.steps) < rng.random()
    prob = scheduled(maps, sched, initial_energy_j=e0, target_energy_j=e1)
    assert_same(fb.solve(prob), hb.solve(prob), maps, e1)


@pytest.mark.parametrize('cycle', [hilly_nedc(), synthetic(1)], ids=['nedc-hilly', 'synthetic-1'])
@pytest.mark.parametrize('target', [0.35, 0.5, 0.6])
def test_both_backends_report_the_fuels_energy_price(cycle: Cycle, target: float) -> None:
    # HiGHS's row dual prices the objective, 1e-6 (the tie-break) below the fuel's price that
    # the fast backend reports: online the two drifted apart from the first step
    vehicle = load_vehicle()
    cap = vehicle.battery.energy_capacity_j
    problem = relaxed(step_maps(vehicle, cycle), initial_energy_j=0.5 * cap,
                      target_energy_j=target * cap)
    fast, highs = FastBackend().solve(problem), HighsBackend().solve(problem)
    assert fast.energy_price > 1.0
    assert highs.energy_price == pytest.approx(fast.energy_price, rel=1e-9, abs=1e-9)
