"""The MILP and LPs: tiny problems with known optima, status mapping, relaxations, model files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hev_ems.algorithms.reference import solve_milp, solve_relaxed
from hev_ems.backends.highs import HighsBackend
from hev_ems.powertrain.cycles import Cycle
from hev_ems.powertrain.model import required_input_w, simulate, step_maps, transmitted_w
from hev_ems.problems import TIE_BREAK_PRICE, Formulation, Kind, milp, relaxed, scheduled
from hev_ems.solution import SolveStatus


def one_step(vehicle, speed: float = 15.0, gear: int = 4):  # noqa: ANN001, ANN201
    cyc = Cycle(name='one', time_step_s=1.0, speed_m_s=np.array([speed, speed]),
                gear=np.array([gear]), grade_rad=np.zeros(1))
    return step_maps(vehicle, cyc)


def test_one_step_charge_sustaining_has_hand_computed_optimum(vehicle) -> None:  # noqa: ANN001
    """E_b[1] = E_b[0] forces P_i = 0: the motor generates exactly P_aux, the engine the rest."""
    m = one_step(vehicle)
    assert m.engine_available[0]
    p_m = -m.auxiliary_power_w / m.generator_efficiency[0]
    p_egb = required_input_w(m.power_request_w, m.final_drive_efficiency)[0] \
        - transmitted_w(np.array([p_m]), m.motor_gear_efficiency)[0]
    p_e = required_input_w(np.array([p_egb]), m.gearbox_efficiency)[0]
    fuel_milp = (p_e + m.engine_drag_power_w[0]) / m.willans_efficiency[0]
    fuel_relaxed = p_e * m.fuel_max_power_w[0] / m.engine_max_power_w[0]
    hb = HighsBackend()
    for form in Formulation:
        sol = hb.solve(milp(m, initial_energy_j=1e6, target_energy_j=1e6, formulation=form))
        assert sol.ok
        # the objective also rewards the energy left, delta E_N (the tie-break)
        assert sol.objective == pytest.approx(fuel_milp - TIE_BREAK_PRICE * 1e6, rel=1e-7)
        assert sol.values['motor_power_w'][0] == pytest.approx(p_m, rel=1e-6)
        rlx = hb.solve(relaxed(m, initial_energy_j=1e6, target_energy_j=1e6, formulation=form))
        assert rlx.objective == pytest.approx(fuel_relaxed - TIE_BREAK_PRICE * 1e6, rel=1e-7)
        assert rlx.values['engine_on'][0] == pytest.approx(p_e / m.engine_max_power_w[0], rel=1e-6)


def test_unreachable_target_maps_to_infeasible(vehicle) -> None:  # noqa: ANN001
    """Gear 0 throughout: the battery can only discharge, so a higher target is infeasible."""
    m = one_step(vehicle, gear=0)
    sol = HighsBackend().solve(milp(m, initial_energy_j=1e6, target_energy_j=2e6))
    assert sol.status is SolveStatus.INFEASIBLE
    assert not sol.has_solution
    assert sol.slack_j(1.0) == np.inf
    # The scheduled LP instead reports the shortfall as slack (Eq. 35 and the terminal slack).
    s = HighsBackend().solve(scheduled(m, np.zeros(1, bool), initial_energy_j=1e6,
                                       target_energy_j=2e6))
    assert s.ok
    assert s.values['terminal_slack_j'][0] > 0.99e6


def test_lp_is_assembled_as_documented(ece_maps) -> None:  # noqa: ANN001
    lp = relaxed(ece_maps, initial_energy_j=1e6, target_energy_j=1e6).linear_program()
    n = ece_maps.steps
    assert lp.columns['battery_energy_j'].stop - lp.columns['battery_energy_j'].start == n + 1
    assert lp.num_nz == lp.a_start[-1] == lp.a_index.size
    assert np.all(np.diff(lp.a_start) >= 0)
    # Battery dynamics rows, Eq. (24): E[k+1] - E[k] + Ts P_i[k] = 0.
    a = lp.dense()
    rows = lp.rows['battery_dynamics']
    e = lp.columns['battery_energy_j']
    pi = lp.columns['internal_power_w']
    block = a[rows]
    np.testing.assert_array_equal(np.diag(block[:, e][:, 1:]), np.ones(n))
    np.testing.assert_array_equal(np.diag(block[:, e][:, :-1]), -np.ones(n))
    np.testing.assert_allclose(np.diag(block[:, pi]), ece_maps.time_step_s)
    assert lp.integrality is None
    assert milp(ece_maps, initial_energy_j=1e6, target_energy_j=1e6).linear_program() \
        .integrality.sum() == n


def test_relaxations_hold_with_equality_at_the_optimum(ece_maps, capacity) -> None:  # noqa: ANN001
    """Eqs. (5), (7), (10), (13), (16): the inequalities are tight when minimising fuel."""
    sol = HighsBackend().solve(milp(ece_maps, initial_energy_j=0.5 * capacity,
                                    target_energy_j=0.5 * capacity))
    assert sol.ok
    v = sol.values
    m = ece_maps
    tol = dict(atol=1e-3, rtol=1e-7)
    np.testing.assert_allclose(v['engine_gearbox_w'],
                               transmitted_w(v['engine_power_w'], m.gearbox_efficiency), **tol)
    np.testing.assert_allclose(v['motor_gear_w'],
                               transmitted_w(v['motor_power_w'], m.motor_gear_efficiency), **tol)
    traj = simulate(m, v['engine_on'] > 0.5, v['motor_power_w'], 0.5 * capacity,
                    engine_power_w=v['engine_power_w'])
    np.testing.assert_allclose(v['motor_electric_w'], traj.motor_electric_power_w, **tol)
    np.testing.assert_allclose(v['internal_power_w'], traj.internal_battery_power_w, **tol)
    # The exact model driven by the MILP's setpoints uses the same fuel and meets the request.
    kept = TIE_BREAK_PRICE * v['battery_energy_j'][-1]
    assert traj.fuel_energy_j(m.time_step_s) - kept == pytest.approx(sol.objective, rel=1e-7)
    assert np.all(traj.unmet_power_w < 1e-3)
    np.testing.assert_allclose(traj.battery_energy_j, v['battery_energy_j'], atol=1e-2)


def test_relaxed_bounds_milp_and_hull_equals_bigm(ece_maps, capacity) -> None:  # noqa: ANN001
    bounds = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity,
                  min_energy_j=0.0, max_energy_j=capacity)
    hb = HighsBackend(time_limit_s=60)
    hull = solve_milp(ece_maps, hb, **bounds)
    bigm = solve_milp(ece_maps, HighsBackend(time_limit_s=60), formulation=Formulation.BIG_M,
                      **bounds)
    lower = solve_relaxed(ece_maps, hb, **bounds)
    assert hull.ok and bigm.ok and lower.ok
    assert hull.objective_j == pytest.approx(bigm.objective_j, rel=2e-4)
    assert lower.objective_j <= hull.objective_j * (1 + 1e-9)
    # The hull's LP relaxation is the paper's relaxed LP (Eqs. 30-31): same optimum.
    paper_rlx = solve_relaxed(ece_maps, hb, formulation=Formulation.BIG_M, **bounds)
    assert paper_rlx.objective_j == pytest.approx(lower.objective_j, rel=1e-8)


def test_milp_respects_path_bounds(nedc_maps, capacity) -> None:  # noqa: ANN001
    res = solve_milp(nedc_maps.window(0, 400), HighsBackend(time_limit_s=60),
                     initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity,
                     min_energy_j=0.45 * capacity, max_energy_j=0.55 * capacity)
    assert res.ok
    e = res.values['battery_energy_j']
    assert e.min() >= 0.45 * capacity - 1e-3
    assert e.max() <= 0.55 * capacity + 1e-3


@pytest.mark.parametrize('suffix', ['.mps', '.lp'])
def test_write_model_round_trip(tmp_path: Path, ece_maps, capacity, suffix: str) -> None:  # noqa: ANN001
    import highspy

    problem = milp(ece_maps, initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity)
    path = tmp_path / f'model{suffix}'
    HighsBackend().write_model(problem, path)
    h = highspy.Highs()
    h.setOptionValue('output_flag', False)
    h.readModel(str(path))
    h.run()
    ours = HighsBackend().solve(problem)
    assert h.getInfo().objective_function_value == pytest.approx(ours.objective, rel=2e-4)


def test_problem_validation(ece_maps) -> None:  # noqa: ANN001
    with pytest.raises(ValueError, match='needs a schedule'):
        scheduled(ece_maps, np.ones(3, bool), initial_energy_j=0.0, target_energy_j=0.0)
    with pytest.raises(ValueError, match='exceeds'):
        relaxed(ece_maps, initial_energy_j=0.0, target_energy_j=0.0, min_energy_j=2.0,
                max_energy_j=1.0)
    p = scheduled(ece_maps, np.ones(ece_maps.steps, bool), initial_energy_j=0.0,
                  target_energy_j=0.0)
    assert p.kind is Kind.SCHEDULED
    # The schedule is masked by availability: the engine cannot run in gear 0.
    assert not p.schedule[ece_maps.gear == 0].any()


def _relaxation_j(problem) -> float:  # noqa: ANN001
    """The optimum of a MILP's LP relaxation (integrality dropped) [J]."""
    import dataclasses

    import highspy

    from hev_ems.backends.highs import _pass

    h = highspy.Highs()
    h.setOptionValue('output_flag', False)
    _pass(h, dataclasses.replace(problem.linear_program(), integrality=None))
    h.run()
    assert h.getModelStatus() == highspy.HighsModelStatus.kOptimal
    return float(h.getInfo().objective_function_value)


@pytest.mark.parametrize('vehicle_file', ['vehicle-paper.yaml', 'vehicle.yaml'])
def test_split_engine_states_is_the_same_milp_with_a_tighter_relaxation(vehicle_file: str) -> None:
    from hev_ems.powertrain.config import default_config_path, load_vehicle
    from hev_ems.powertrain.cycles import ece15

    vehicle = load_vehicle(default_config_path(vehicle_file))
    maps = step_maps(vehicle, ece15())
    cap = vehicle.battery.energy_capacity_j
    bounds = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap,
                  min_energy_j=0.45 * cap, max_energy_j=cap)
    split = milp(maps, **bounds)
    one_part = milp(maps, split_engine_states=False, **bounds)
    assert split.split_engine_states and 'off_motor_power_w' in split.linear_program().columns
    assert 'off_motor_power_w' not in one_part.linear_program().columns
    hb = HighsBackend(mip_rel_gap=1e-6, time_limit_s=60)
    a, b = hb.solve(split), hb.solve(one_part)
    assert a.ok and b.ok
    assert a.objective == pytest.approx(b.objective, rel=1e-5)
    # the totals hold the whole plan: the same plant trajectory as the one-part MILP's rows
    traj = simulate(maps, a.values['engine_on'] > 0.5, a.values['motor_power_w'], 0.5 * cap,
                    engine_power_w=a.values['engine_power_w'])
    np.testing.assert_allclose(traj.battery_energy_j, a.values['battery_energy_j'], atol=1e-2)
    assert np.all(traj.unmet_power_w < 1e-3)
    # Balas' hull: a fractional b_e can no longer charge and discharge in one step
    low_split, low_one = _relaxation_j(split), _relaxation_j(one_part)
    assert low_one < low_split * (1 - 1e-3)
    assert low_split <= a.objective * (1 + 1e-9)


def _hypothesis_split_case():  # noqa: ANN202
    from convex_cases import convex_params
    from hypothesis import strategies as st

    return st.tuples(
        st.lists(st.floats(-1.0, 2.0), min_size=6, max_size=30),  # accelerations [m/s2]
        st.one_of(st.none(), convex_params()),
        st.sampled_from([0.0, 3.0]),  # minimum on-time [s]
        st.booleans(),  # engine on before the horizon
        st.floats(0.3, 0.7), st.floats(-0.05, 0.0),  # E_0 and E_target - E_0, / capacity
    )


def test_split_engine_states_on_random_vehicles(vehicle) -> None:  # noqa: ANN001
    """The split MILP and the one-part MILP: same status and optimum, tighter or equal bound."""
    import dataclasses

    from convex_cases import convex_vehicle
    from hypothesis import HealthCheck, given, settings

    solved: list[bool] = []

    @settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(case=_hypothesis_split_case())
    def check(case) -> None:  # noqa: ANN001
        accelerations, convex, min_on_s, engine_on, e0, de = case
        veh = vehicle if convex is None else convex_vehicle(vehicle, convex)
        veh = dataclasses.replace(veh, engine=dataclasses.replace(veh.engine,
                                                                  min_on_time_s=min_on_s))
        speed = np.clip(np.concatenate(([0.0], np.cumsum(accelerations))), 0.0, 30.0)
        cyc = Cycle(name='random', time_step_s=1.0, speed_m_s=speed, gear=None,
                    grade_rad=np.zeros(speed.size - 1))
        maps = step_maps(veh, cyc)
        cap = veh.battery.energy_capacity_j
        kw = dict(initial_energy_j=e0 * cap, target_energy_j=(e0 + de) * cap,
                  min_energy_j=0.25 * cap, max_energy_j=0.75 * cap, initial_engine_on=engine_on)
        hb = HighsBackend(mip_rel_gap=1e-9, warm_start=False)
        split, one = milp(maps, **kw), milp(maps, split_engine_states=False, **kw)
        a, b = hb.solve(split), hb.solve(one)
        assert a.status is b.status
        solved.append(a.ok)
        if a.ok:
            assert a.objective == pytest.approx(b.objective, rel=1e-6, abs=1e-3)
            assert _relaxation_j(one) <= _relaxation_j(split) + 1e-6 * abs(a.objective) + 1e-3

    check()
    assert sum(solved) >= 5, f'only {sum(solved)} of {len(solved)} random cases were feasible'


def test_a_reused_highs_model_is_rebuilt_when_more_than_the_schedule_changes(
        ece_maps, capacity) -> None:  # noqa: ANN001
    """The warm-started backend reuses its loaded LP when only b_e's bounds change; a problem on
    the same maps with another terminal price (the online price mode) must get its own model:
    it used to be solved as the one loaded before, at the fixed target."""
    schedule = ece_maps.engine_available.copy()
    common = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.45 * capacity)
    reused = HighsBackend()
    reused.solve(scheduled(ece_maps, schedule, **common))
    again = reused.solve(scheduled(ece_maps, schedule, **common, terminal_price=2.5))
    fresh = HighsBackend().solve(scheduled(ece_maps, schedule, **common, terminal_price=2.5))
    assert fresh.ok and again.ok
    assert again.objective == pytest.approx(fresh.objective, rel=1e-9, abs=1e-6)
