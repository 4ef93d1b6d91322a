"""The projected MILP (hev_ems.projection): the same optimum as the MILP's own rows."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from hev_ems.algorithms.reference import solve_milp
from hev_ems.backends.highs import HighsBackend
from hev_ems.errors import PlantCheckError
from hev_ems.powertrain.config import default_config_path, load_vehicle
from hev_ems.powertrain.cycles import Cycle, load_cycle
from hev_ems.powertrain.model import step_maps
from hev_ems.problems import FinalEnergy, Kind, milp, relaxed
from hev_ems.solution import SolveStatus

SOLVED = (SolveStatus.OPTIMAL, SolveStatus.NOT_REALIZABLE)


def _exact() -> HighsBackend:
    return HighsBackend(mip_rel_gap=1e-9, warm_start=False)


def _both(maps, **kw):  # noqa: ANN001, ANN202
    """solve_milp projected and in the MILP's own rows; a plan that fails the plant check
    (strict in the tests) as its error."""
    out = []
    for projected in (True, False):
        with warnings.catch_warnings():
            warnings.simplefilter('error', RuntimeWarning)  # no fallback to the MILP's own rows
            try:
                out.append(solve_milp(maps, _exact(), projected=projected, **kw))
            except PlantCheckError as err:
                out.append(err)
    return out


def test_projected_milp_on_the_convex_car_is_the_milp() -> None:
    """ECE-15 on the convex car (start costs), bound active: the same optimum and starts; the
    drive is the scheduled LP at the projection's schedule, plant-checked."""
    veh = load_vehicle(default_config_path('vehicle.yaml'))
    cap = veh.battery.energy_capacity_j
    maps = step_maps(veh, load_cycle('ece15'))
    kw = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap, min_energy_j=0.4 * cap,
              max_energy_j=cap)
    projected, full = _both(maps, **kw)
    assert projected.status is full.status is SolveStatus.OPTIMAL
    assert projected.objective_j == pytest.approx(full.objective_j, rel=1e-7)
    assert projected.engine_starts == full.engine_starts >= 1
    assert [r.stage for r in projected.records] == ['milp', 'scheduled']
    assert [r.stage for r in full.records] == ['milp']
    assert projected.records[0].objective_j == pytest.approx(projected.objective_j, rel=1e-7)
    assert projected.mip_gap <= 1e-9 + 1e-12
    assert projected.dual_bound_j <= projected.objective_j + 1e-6
    assert projected.plant_check is not None and projected.plant_check.ok  # realised
    assert set(projected.values) == set(full.values)


def test_projected_relaxation_is_the_split_milps(ece_maps, capacity) -> None:  # noqa: ANN001
    """Balas' hull of each step's two states, as the split rows: the same LP bound."""
    kw = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.45 * capacity,
              min_energy_j=0.3 * capacity, max_energy_j=0.8 * capacity)
    split = milp(ece_maps, **kw)
    proj = milp(ece_maps, projected=True, **kw)
    bounds = []
    for problem in (split, proj):
        lp = problem.linear_program()
        relaxed_lp = dataclasses.replace(lp, integrality=np.zeros_like(lp.integrality))
        h = HighsBackend()._new_highs()
        from hev_ems.backends.highs import _pass
        _pass(h, relaxed_lp)
        h.run()
        bounds.append(h.getInfo().objective_function_value)
    assert bounds[1] == pytest.approx(bounds[0], rel=1e-7)
    assert proj.linear_program().num_col < split.linear_program().num_col / 3


def _case():  # noqa: ANN202
    from convex_cases import convex_params
    from hypothesis import strategies as st

    return st.tuples(
        st.lists(st.floats(-1.5, 2.0), min_size=6, max_size=30),  # accelerations [m/s2]
        st.floats(-0.06, 0.02),  # grade [rad]: downhill fills the battery
        st.one_of(st.none(), convex_params()),
        st.sampled_from([0.0, 3.0]),  # minimum on-time [s]
        st.booleans(),  # engine on before the horizon
        st.floats(0.3, 0.95), st.floats(-0.05, 0.05),  # E_0 and E_target - E_0, / capacity
        st.sampled_from([(0.25, 0.75), (0.2, 0.97), (0.45, 0.55)]),  # path bounds / capacity
        st.sampled_from(list(FinalEnergy)),
        st.one_of(st.none(), st.floats(0.0, 4.0)),  # terminal price
    )


def test_projected_milp_on_random_vehicles(vehicle) -> None:  # noqa: ANN001
    """Random vehicles (convex maps, start costs, minimum on-times), cycles with hills, full
    batteries, exact targets and terminal prices: the projection has the MILP's status and
    optimum, and never falls back."""
    from convex_cases import convex_vehicle
    from hypothesis import HealthCheck, given, settings

    solved: list[bool] = []

    @settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(case=_case())
    def check(case) -> None:  # noqa: ANN001
        acc, grade, convex, min_on_s, engine_on, e0, de, window, final, price = case
        veh = vehicle if convex is None else convex_vehicle(vehicle, convex)
        veh = dataclasses.replace(veh, engine=dataclasses.replace(veh.engine,
                                                                  min_on_time_s=min_on_s))
        speed = np.clip(np.concatenate(([0.0], np.cumsum(acc))), 0.0, 30.0)
        cyc = Cycle(name='random', time_step_s=1.0, speed_m_s=speed, gear=None,
                    grade_rad=np.full(speed.size - 1, grade))
        maps = step_maps(veh, cyc)
        cap = veh.battery.energy_capacity_j
        e0 = min(e0, window[1])
        kw = dict(initial_energy_j=e0 * cap, target_energy_j=min(e0 + de, window[1]) * cap,
                  min_energy_j=window[0] * cap, max_energy_j=window[1] * cap,
                  final_energy=final)
        projected, full = _both(maps, **kw)
        if isinstance(full, PlantCheckError):  # energy dumped (README): so must the projection
            assert isinstance(projected, PlantCheckError)
        else:
            assert not isinstance(projected, PlantCheckError)
            assert (projected.status in SOLVED) is (full.status in SOLVED), (projected.status,
                                                                             full.status)
            if full.status in SOLVED:
                assert projected.objective_j == pytest.approx(full.objective_j, rel=1e-6,
                                                              abs=1e-2)
        # The problems themselves, also with the online supervisor's conditions: the engine
        # running before the horizon and a terminal price instead of the target.
        online = dict(kw, initial_engine_on=engine_on, terminal_price=price)
        for conditions in (kw, online):
            a = _exact().solve(milp(maps, projected=True, **conditions))
            b = _exact().solve(milp(maps, **conditions))
            assert a.status is b.status
            solved.append(b.ok)
            if b.ok:
                assert a.objective == pytest.approx(b.objective, rel=1e-6, abs=1e-2)

    check()
    assert sum(solved) >= 20, f'only {sum(solved)} of {len(solved)} random cases were feasible'


def test_a_projection_that_disagrees_falls_back_to_the_milps_rows(
        ece_maps, capacity, monkeypatch) -> None:  # noqa: ANN001
    """A wrong projection (here: half the fuel) is caught by its own scheduled LP, named in a
    warning, and the MILP's own rows give the answer."""
    import hev_ems.projection as projection

    real = projection.step_value_functions

    def halved(problem):  # noqa: ANN001, ANN202
        on_p, on_c, on_n, off_min = real(problem)
        return on_p, 0.5 * on_c, on_n, off_min

    kw = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity,
              min_energy_j=0.3 * capacity, max_energy_j=0.8 * capacity)
    full = solve_milp(ece_maps, _exact(), projected=False, **kw)
    monkeypatch.setattr(projection, 'step_value_functions', halved)
    with pytest.warns(RuntimeWarning, match='disagree'):
        res = solve_milp(ece_maps, _exact(), **kw)
    assert res.objective_j == pytest.approx(full.objective_j, rel=1e-9)
    # the window-bounded relaxation, the projected MILP, then its own rows: every solve counted
    assert [r.stage for r in res.records] == ['milp', 'scheduled', 'milp', 'scheduled', 'milp']
    assert res.lp_solves == 5


def test_open_path_bounds_are_projected_and_other_forms_refused(ece_maps, capacity) -> None:  # noqa: ANN001
    """Without finite path bounds the projection still holds (a step's dump is bounded by what
    its motor can draw, not by the window) and agrees with the MILP's own rows;
    projected=True on another kind or form is refused, naming the field."""
    kw = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity,
              min_energy_j=-math.inf, max_energy_j=math.inf)
    res = solve_milp(ece_maps, _exact(), **kw)
    own = solve_milp(ece_maps, _exact(), projected=False, **kw)
    assert res.status is own.status is SolveStatus.OPTIMAL
    assert [r.stage for r in res.records] == ['milp', 'scheduled']
    assert res.objective_j == pytest.approx(own.objective_j, rel=1e-7)
    with pytest.raises(ValueError, match='projected'):
        relaxed(ece_maps, projected=True, **kw)
    assert milp(ece_maps, projected=True, **kw).kind is Kind.MILP


def test_solve_milp_form_rows_cross_checks_the_projection(capsys) -> None:  # noqa: ANN001
    """``solve --method milp --milp-form rows`` solves the MILP's own rows: the same fuel as the
    default projected form; on TB-LP the flag does not apply and is refused by name."""
    from test_bad_input import one_error_line, run, strict_json

    fuel = {}
    for form in ('projected', 'rows'):
        code, out, err = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', '--method',
                             'milp', '--milp-form', form, '--milp-gap', '1e-9', '--json')
        assert code == 0, err
        fuel[form] = strict_json(out)['fuel_j']
    assert fuel['projected'] == pytest.approx(fuel['rows'], rel=1e-7)
    code, out, _ = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', '--method', 'milp')
    assert code == 0 and 'LP solves       2 (the projected MILP, then the scheduled LP' in out
    code, _, err = run(capsys, 'solve', '--cycle', 'ece15', '--no-files', '--milp-form', 'rows')
    one_error_line(code, err, '--milp-form rows does not apply')


def test_the_window_bounded_relaxation_goes_first_and_hands_over_where_energy_must_go(
        vehicle, ece_maps, capacity, monkeypatch) -> None:  # noqa: ANN001
    """With finite path bounds ``solve_milp`` solves the projection whose dump is bounded by the
    window only (faster on HiGHS); where its schedule's scheduled LP, bounded by what the motor
    can brake away, misses its objective, the projected MILP itself decides, not the MILP's
    own rows, and without a warning. Here: an exact target 0.05 below the start at standstill,
    where only the auxiliaries draw (the relaxation throws the rest away; the MILP cannot)."""
    forms: list[tuple[bool, bool]] = []
    real = HighsBackend.solve

    def spy(self, problem, **kwargs):  # noqa: ANN001, ANN202
        if problem.kind is Kind.MILP:
            forms.append((problem.projected, problem.projected_window_bound))
        return real(self, problem, **kwargs)

    monkeypatch.setattr(HighsBackend, 'solve', spy)
    kw = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity,
              min_energy_j=0.2 * capacity, max_energy_j=0.8 * capacity)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        assert solve_milp(ece_maps, _exact(), **kw).ok
        assert forms == [(True, True)]
        forms.clear()
        cyc = Cycle(name='standstill', time_step_s=1.0, speed_m_s=np.zeros(21),
                    gear=np.zeros(20, dtype=int), grade_rad=np.zeros(20))
        still = step_maps(vehicle, cyc)
        res = solve_milp(still, _exact(), final_energy=FinalEnergy.EXACT,
                         **dict(kw, target_energy_j=0.45 * capacity))
    assert res.status is SolveStatus.INFEASIBLE
    assert forms == [(True, True), (True, False)]
    forms.clear()
    solve_milp(ece_maps, _exact(), **dict(kw, min_energy_j=-math.inf))  # open: bounded at once
    assert forms == [(True, False)]
