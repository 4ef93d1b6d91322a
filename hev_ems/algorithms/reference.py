"""The MILP (global reference, Eqs. 23-29) and the relaxed LP (lower bound, Eq. 32) as methods."""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import Any

import numpy as np

from hev_ems.backends import Backend
from hev_ems.powertrain.model import StepMaps
from hev_ems.powertrain.plant_check import realise
from hev_ems.problems import (
    DEFAULT_SLACK_PENALTY,
    ENGINE_OFF_PARTS,
    EnergyProblem,
    FinalEnergy,
    Formulation,
    Kind,
    milp,
    relaxed,
)
from hev_ems.results import SLACK_TOLERANCE_J, LpRecord, StrategyResult, realised
from hev_ems.solution import SolveStatus


def _run(
    problem: EnergyProblem, method: str, backend: Backend, time_limit_s: float | None
) -> StrategyResult:
    started = time.perf_counter()
    sol = backend.solve(problem, time_limit_s=time_limit_s)
    values = {k: np.asarray(v, dtype=float) for k, v in sol.values.items()
              if k not in ENGINE_OFF_PARTS}
    record = LpRecord(
        stage=method,
        segment=(0, problem.maps.steps),
        threshold=math.nan,
        objective_j=sol.objective,
        slack_j=sol.slack_j(problem.maps.time_step_s),
        solve_time_s=sol.solve_time_s,
        iterations=sol.iterations,
    )
    result = StrategyResult(
        method=method,
        status=sol.status,
        objective_j=sol.objective,
        values=values if sol.has_solution else {},
        time_step_s=problem.maps.time_step_s,
        solve_time_s=time.perf_counter() - started,
        lp_solves=1,
        records=(record,),
        segments=((0, problem.maps.steps),),
        mip_gap=sol.mip_gap,
        dual_bound_j=sol.dual_bound,
        backend=backend.name,
    )
    if problem.kind is Kind.RELAXED:  # a bound, not a trajectory
        if result.status is SolveStatus.OPTIMAL and result.slack_j > SLACK_TOLERANCE_J:
            # as every other method: a result that needs slack does not meet the problem
            return dataclasses.replace(result, status=SolveStatus.INFEASIBLE)
        return result
    return realised(
        result,
        problem.maps,
        initial_energy_j=problem.initial_energy_j,
        target_energy_j=problem.target_energy_j,
        min_energy_j=problem.min_energy_j,
        max_energy_j=problem.max_energy_j,
        final_energy=problem.final_energy,
        slack_penalty=problem.slack_penalty,
    )


def bounded_problem(
    kind: str,
    maps: StepMaps,
    *,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float,
    max_energy_j: float,
    final_energy: FinalEnergy = FinalEnergy.AT_LEAST,
    formulation: Formulation = Formulation.HULL,
    slack_penalty: float = DEFAULT_SLACK_PENALTY,
) -> EnergyProblem:
    """The MILP or the relaxed LP with the path bounds enforced."""
    build = milp if kind == 'milp' else relaxed
    return build(
        maps,
        initial_energy_j=initial_energy_j,
        target_energy_j=target_energy_j,
        min_energy_j=min_energy_j,
        max_energy_j=max_energy_j,
        final_energy=final_energy,
        formulation=formulation,
        slack_penalty=slack_penalty,
    )


def solve_milp(
    maps: StepMaps,
    backend: Backend,
    *,
    time_limit_s: float | None = None,
    projected: bool = True,
    **bounds: Any,
) -> StrategyResult:
    """Solve the MILP (Eqs. 23-29) to the backend's MIP gap.

    Args:
        maps: the cycle's per-step maps.
        backend: HiGHS (the fast backend solves no MILP).
        time_limit_s: time limit [s] (None: the backend's).
        projected: solve the MILP in its projected form (:mod:`hev_ems.projection`; the same
            optimum, 2-6x faster in ``make bench``, more on hard cases; with finite path bounds
            its window-bounded relaxation first), then the scheduled LP at its schedule for the
            drive; False, or the big-M form: the MILP's own rows.
        **bounds: the keyword arguments of :func:`bounded_problem`.
    """
    problem = bounded_problem('milp', maps, **bounds)
    if projected and problem.formulation is Formulation.HULL:
        try:
            # with a finite window its relaxation first (projected_window_bound: faster)
            first = dataclasses.replace(problem, projected=True, _lp=[],
                                        projected_window_bound=problem.has_finite_window)
            first.linear_program()
        except ValueError:
            pass  # a step that can run in neither state: the MILP's own rows say what
        else:
            return _run_projected(first, backend, time_limit_s)
    return _run(problem, 'milp', backend, time_limit_s)


PROJECTION_TOLERANCE = 1e-7
"""Relative difference allowed between the projected MILP's incumbent and the scheduled LP's
optimum at its schedule (the two are the same problem; HiGHS's tolerances part them slightly)."""


def _run_projected(
    problem: EnergyProblem, backend: Backend, time_limit_s: float | None
) -> StrategyResult:
    """The projected MILP, then the drive as the scheduled LP at its schedule."""
    started = time.perf_counter()
    maps = problem.maps
    sol = backend.solve(problem, time_limit_s=time_limit_s)
    first = LpRecord(stage='milp', segment=(0, maps.steps), threshold=math.nan,
                     objective_j=sol.objective, slack_j=0.0, solve_time_s=sol.solve_time_s,
                     iterations=sol.iterations)
    result = StrategyResult(
        method='milp', status=sol.status, objective_j=sol.objective, values={},
        time_step_s=maps.time_step_s, solve_time_s=time.perf_counter() - started, lp_solves=1,
        records=(first,), segments=((0, maps.steps),), mip_gap=sol.mip_gap,
        dual_bound_j=sol.dual_bound, backend=backend.name)
    if not sol.has_solution:
        return result
    drive = problem.scheduled_at(np.asarray(sol.values['engine_on']) >= 0.5)
    lp = backend.solve(drive)
    slack = lp.slack_j(maps.time_step_s)
    second = LpRecord(stage='scheduled', segment=(0, maps.steps), threshold=math.nan,
                      objective_j=lp.objective, slack_j=slack, solve_time_s=lp.solve_time_s,
                      iterations=lp.iterations)

    def instead(other: StrategyResult) -> StrategyResult:
        # the solves of this attempt count in the time and the records of the one that follows
        return dataclasses.replace(other, solve_time_s=time.perf_counter() - started,
                                   lp_solves=other.lp_solves + 2,
                                   records=(first, second, *other.records))

    tolerance = PROJECTION_TOLERANCE * max(abs(sol.objective), 1.0) + 1.0
    left = None if time_limit_s is None else \
        max(time_limit_s - (time.perf_counter() - started), 1.0)
    full = dataclasses.replace(problem, projected=False, projected_window_bound=False, _lp=[])
    # The relaxation's schedule is the MILP's if the scheduled LP at it (which bounds each
    # step's dump by what its motor can brake away) reaches its objective; else the projected
    # MILP itself decides (a battery that must throw energy away: a full one downhill).
    exact = dataclasses.replace(problem, projected_window_bound=False, _lp=[])
    agree = lp.ok and slack <= SLACK_TOLERANCE_J and lp.objective <= sol.objective + tolerance
    if problem.projected_window_bound and not agree:
        return instead(_run_projected(exact, backend, left))
    if not agree:
        # The two are the same problem, so this is a fault of the projection: say so, and
        # solve the MILP's own rows in the time left. (A scheduled LP below the incumbent is
        # no fault: an incumbent's continuous part need not be optimal for its schedule.)
        warnings.warn(
            f'the projected MILP ({sol.objective:.9g} J) and the scheduled LP at its schedule '
            f'({lp.status.value}, {lp.objective:.9g} J, slack {slack:.3g} J) disagree; solving '
            'the MILP in its own rows instead', RuntimeWarning, stacklevel=3)
        return instead(_run(full, 'milp', backend, left))
    bounds: dict[str, Any] = dict(
        initial_energy_j=problem.initial_energy_j, target_energy_j=problem.target_energy_j,
        min_energy_j=problem.min_energy_j, max_energy_j=problem.max_energy_j)
    realisation = realise(maps, lp.values, **bounds,
                          exact_final=problem.final_energy is FinalEnergy.EXACT)
    if not realisation[1].ok:
        if problem.projected_window_bound:
            return instead(_run_projected(exact, backend, left))
        # Of the optimal vertices the MILP's own rows may meet the plant where this one does not.
        return instead(_run(full, 'milp', backend, left))
    gap = max(lp.objective - sol.dual_bound, 0.0) / max(abs(lp.objective), 1e-9)
    values = {k: np.asarray(v, dtype=float) for k, v in lp.values.items()}
    if 'engine_start' in sol.values:  # as the MILP's own rows report them
        values['engine_start'] = np.asarray(sol.values['engine_start'], dtype=float)
    result = dataclasses.replace(
        result, objective_j=lp.objective, values=values,
        solve_time_s=time.perf_counter() - started, lp_solves=2, records=(first, second),
        mip_gap=gap)
    return realised(result, maps, **bounds, final_energy=problem.final_energy,
                    slack_penalty=problem.slack_penalty, realisation=realisation)


def solve_relaxed(maps: StepMaps, backend: Backend, **bounds: Any) -> StrategyResult:
    """Solve the relaxed LP (Eq. 32) with the path bounds: a lower bound on the MILP."""
    return _run(
        bounded_problem('relaxed', maps, **bounds),
        'relaxed',
        backend,
        None,
    )
