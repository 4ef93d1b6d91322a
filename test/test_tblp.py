"""TB-LP: the threshold rules, MPBVP for both bounds, and agreement with the MILP."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hev_ems.algorithms.reference import solve_milp, solve_relaxed
from hev_ems.algorithms.tblp import TblpOptions, ThresholdRule, tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.powertrain.cycles import synthetic
from hev_ems.powertrain.model import simulate, step_maps
from hev_ems.solution import SolveStatus


def bounds(cap: float, start: float = 0.5, lo: float = 0.0, hi: float = 1.0,
           target: float | None = None) -> dict[str, float]:
    return dict(initial_energy_j=start * cap, target_energy_j=(start if target is None
                                                                else target) * cap,
                min_energy_j=lo * cap, max_energy_j=hi * cap)


def test_paper_rule_is_algorithm_1(nedc_maps, capacity) -> None:  # noqa: ANN001
    """Bisection halves [0, max b_rlx] until the tolerance; the largest feasible b_th wins."""
    tol = 1e-2
    res = tblp(nedc_maps, FastBackend(), options=TblpOptions(rule=ThresholdRule.PAPER,
                                                             threshold_tol=tol),
               **bounds(capacity))
    assert res.ok
    search = [r for r in res.records if r.stage == 'search']
    b_max = max(r.threshold for r in search) * 2  # the first midpoint is max(b_rlx) / 2
    assert len(search) <= math.ceil(math.log2(b_max / (tol / 2))) + 1
    feasible = [r.threshold for r in search if r.feasible]
    infeasible = [r.threshold for r in search if not r.feasible]
    assert res.thresholds[0] == pytest.approx(max(feasible))
    assert min(infeasible) - max(feasible) <= tol / 2 + 1e-12
    # Every LP is recorded with threshold, objective, slack and time.
    assert all(r.solve_time_s >= 0 and math.isfinite(r.objective_j) for r in res.records)


@pytest.mark.parametrize('name', ['ece15', 'synthetic-3'])
def test_tblp_close_to_milp_on_short_cycles(name: str, vehicle, capacity) -> None:  # noqa: ANN001
    from hev_ems.powertrain.cycles import ece15

    cyc = ece15() if name == 'ece15' else synthetic(3, duration_s=300)
    maps = step_maps(vehicle, cyc)
    b = bounds(capacity)
    ref = solve_milp(maps, HighsBackend(time_limit_s=60), **b)
    low = solve_relaxed(maps, HighsBackend(), **b)
    assert ref.ok
    for rule in ThresholdRule:
        res = tblp(maps, FastBackend(), options=TblpOptions(rule=rule), **b)
        assert res.ok
        # Never better than the global optimum (within its gap), never below the relaxation.
        assert res.objective_j >= ref.objective_j * (1 - 2e-4)
        assert res.objective_j >= low.objective_j * (1 - 1e-9)
        # The paper's rule can be far off (+15 % on synthetic-3: a cruise the MILP drives by
        # pulsing the engine at full load); that is what the price rule fixes.
        assert res.objective_j <= ref.objective_j * 1.2
    price = tblp(maps, FastBackend(), **b)
    assert price.objective_j <= ref.objective_j * 1.002


def test_price_rule_beats_paper_rule_on_nedc(nedc_maps, capacity) -> None:  # noqa: ANN001
    ref = solve_milp(nedc_maps, HighsBackend(time_limit_s=120), **bounds(capacity))
    paper = tblp(nedc_maps, FastBackend(), options=TblpOptions(rule=ThresholdRule.PAPER),
                 **bounds(capacity))
    price = tblp(nedc_maps, FastBackend(), **bounds(capacity))
    assert ref.ok and paper.ok and price.ok
    assert price.objective_j < paper.objective_j
    assert price.objective_j <= ref.objective_j * 1.005  # issue 2: within +0.5 %


@pytest.mark.parametrize(('which', 'cycle'), [('lower', 'eudc'), ('upper', 'synthetic-1'),
                                             ('both', 'synthetic-1')])
def test_mpbvp_keeps_both_bounds(vehicle, capacity, which: str, cycle: str) -> None:  # noqa: ANN001
    from hev_ems.powertrain.cycles import load_cycle

    maps = step_maps(vehicle, load_cycle(cycle))
    if cycle == 'synthetic-1':
        maps = maps.window(0, 450)  # keeps the MILP reference below a few seconds
    free = tblp(maps, FastBackend(), **bounds(capacity))
    e_free = free.values['battery_energy_j'] / capacity
    lo = 0.5 - 0.5 * (0.5 - e_free.min()) if which in ('lower', 'both') else 0.0
    hi = 0.5 + 0.5 * (e_free.max() - 0.5) if which in ('upper', 'both') else 1.0
    assert e_free.min() < lo or e_free.max() > hi  # the bound is violated without MPBVP
    res = tblp(maps, FastBackend(), **bounds(capacity, 0.5, lo, hi))
    assert res.ok
    e = res.values['battery_energy_j']
    assert e.min() >= lo * capacity - 1.0
    assert e.max() <= hi * capacity + 1.0
    assert e[-1] >= 0.5 * capacity - 1.0  # at least the target (the rest from regeneration)
    assert len(res.segments) >= 2
    assert res.objective_j >= free.objective_j
    ref = solve_milp(maps, HighsBackend(time_limit_s=30, mip_rel_gap=1e-3),
                     **bounds(capacity, 0.5, lo, hi))
    assert res.objective_j >= ref.dual_bound_j * (1 - 1e-9)
    assert res.objective_j <= ref.objective_j * 1.01


def test_infeasible_upper_bound_agrees_with_milp(nedc_maps, capacity) -> None:  # noqa: ANN001
    """NEDC ends with 20 s of idling on auxiliaries in gear 0: the battery must hold more than
    the target before it, so an upper bound just above the target cannot hold."""
    b = bounds(capacity, 0.5, 0.0, 0.5008)
    res = tblp(nedc_maps, FastBackend(), **b)
    ref = solve_milp(nedc_maps, HighsBackend(time_limit_s=60), **b)
    assert res.status is SolveStatus.INFEASIBLE
    assert ref.status is SolveStatus.INFEASIBLE


def test_unreachable_target_is_reported(vehicle, capacity) -> None:  # noqa: ANN001
    from hev_ems.powertrain.cycles import ece15

    maps = step_maps(vehicle, ece15())
    res = tblp(maps, FastBackend(), **bounds(capacity, 0.1, 0.0, 1.0, target=0.95))
    assert res.status is SolveStatus.INFEASIBLE
    assert res.slack_j > 1e5


def test_deadline_returns_best_so_far(nedc_maps, capacity) -> None:  # noqa: ANN001
    expired = tblp(nedc_maps, FastBackend(), deadline=time.perf_counter(), **bounds(capacity))
    assert expired.status is SolveStatus.TIME_LIMIT and not expired.has_solution

    class Slow(FastBackend):
        calls = 0

        def solve(self, problem, *, time_limit_s=None):  # noqa: ANN001, ANN201
            Slow.calls += 1
            if Slow.calls > 4:
                time.sleep(0.2)
            return super().solve(problem)

    started = time.perf_counter()
    res = tblp(nedc_maps, Slow(), deadline=started + 0.3, **bounds(capacity))
    assert time.perf_counter() - started < 0.3 + 0.25  # at most one LP overruns the deadline
    assert res.status is SolveStatus.TIME_LIMIT
    if res.has_solution:
        assert res.slack_j < 1e-2


@st.composite
def case(draw):  # noqa: ANN001, ANN201
    return (draw(st.integers(0, 10_000)), draw(st.floats(0.2, 0.8)),
            draw(st.floats(0.0, 0.15)), draw(st.floats(0.0, 0.15)))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(params=case())
def test_hypothesis_tblp_invariants(params, vehicle, capacity) -> None:  # noqa: ANN001
    """Battery within bounds, setpoints within actuator limits, fuel never negative, and the
    exact model driven by the plan reproduces the LP's fuel and battery energy."""
    seed, start, below, above = params
    maps = step_maps(vehicle, synthetic(seed, duration_s=200))
    lo, hi = max(0.0, start - below), min(1.0, start + above)
    res = tblp(maps, FastBackend(), **bounds(capacity, start, lo, hi))
    if res.status is SolveStatus.INFEASIBLE:
        return  # a tight window may make the cycle infeasible; that is reported, not hidden
    assert res.ok
    v = res.values
    e = v['battery_energy_j']
    assert e.min() >= lo * capacity - 1.0 and e.max() <= hi * capacity + 1.0
    assert np.all(v['fuel_power_w'] >= -1e-9)
    assert np.all(v['motor_power_w'] <= maps.motor_max_power_w + 1e-6)
    assert np.all(v['motor_power_w'] >= maps.motor_min_power_w - 1e-6)
    assert np.all(v['engine_power_w'] <= maps.engine_max_power_w + 1e-6)
    traj = simulate(maps, res.engine_on, v['motor_power_w'], start * capacity,
                    engine_power_w=v['engine_power_w'])
    assert traj.fuel_energy_j(maps.time_step_s) == pytest.approx(res.fuel_j, rel=1e-9, abs=1e-6)
    assert np.all(traj.unmet_power_w < 1e-6)
    # Where the battery sits at a bound the LP may dissipate energy (Eq. 13 is an inequality),
    # so the exact model can only end with more energy, never less.
    assert traj.battery_energy_j[-1] >= e[-1] - 1e-3
