"""The MILP (global reference, Eqs. 23-29) and the relaxed LP (lower bound, Eq. 32) as methods."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from hev_ems.backends import Backend
from hev_ems.powertrain.model import StepMaps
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
    maps: StepMaps, backend: Backend, *, time_limit_s: float | None = None, **bounds: Any
) -> StrategyResult:
    """Solve the MILP (Eqs. 23-29) to the backend's MIP gap.

    Keyword arguments are those of :func:`bounded_problem`.
    """
    return _run(
        bounded_problem('milp', maps, **bounds),
        'milp',
        backend,
        time_limit_s,
    )


def solve_relaxed(maps: StepMaps, backend: Backend, **bounds: Any) -> StrategyResult:
    """Solve the relaxed LP (Eq. 32) with the path bounds: a lower bound on the MILP."""
    return _run(
        bounded_problem('relaxed', maps, **bounds),
        'relaxed',
        backend,
        None,
    )
