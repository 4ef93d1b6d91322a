"""The result of one LP or MILP solve, the same for every backend."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np


class SolveStatus(enum.Enum):
    """Outcome of a solve; backends map their own codes onto these through one table."""

    OPTIMAL = 'optimal'
    INFEASIBLE = 'infeasible'
    UNBOUNDED = 'unbounded'
    TIME_LIMIT = 'time_limit'
    ITERATION_LIMIT = 'iteration_limit'
    INTERRUPTED = 'interrupted'
    ERROR = 'error'
    NOT_REALIZABLE = 'not_realizable'
    """A solution no vehicle can drive: it fails the plant check
    (:mod:`hev_ems.powertrain.plant_check`), e.g. it throws battery energy away."""


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class LpSolution:
    """Objective, trajectories and solver counts of one solve.

    Attributes:
        status: mapped solver status.
        objective: objective value as the problem is written (fuel plus slack penalties) [J];
            nan without a solution.
        values: variable name -> values (the blocks of :class:`~hev_ems.problems.LinearProgram`).
        solve_time_s: wall time of the solve [s].
        iterations: simplex iterations (HiGHS) or search steps (fast backend).
        backend: name of the backend.
        mip_gap: relative MIP gap (MILP only, else nan).
        dual_bound: best MIP dual bound [J] (MILP only, else nan).
        energy_price: marginal fuel per joule of final battery energy, the multiplier of the
            terminal condition without the tie-break delta [-] (nan when unknown).
    """

    status: SolveStatus
    objective: float
    values: Mapping[str, np.ndarray]
    solve_time_s: float
    iterations: int
    backend: str
    mip_gap: float = math.nan
    dual_bound: float = math.nan
    energy_price: float = math.nan

    @property
    def has_solution(self) -> bool:
        """Whether primal values are available (optimal, or a feasible point at a limit)."""
        return bool(self.values) and math.isfinite(self.objective)

    @property
    def ok(self) -> bool:
        """Whether the solve proved optimality."""
        return self.status is SolveStatus.OPTIMAL

    def slack_j(self, time_step_s: float) -> float:
        """Total slack energy: unmet request sum eps Ts plus final shortfall eps_T [J]."""
        if not self.has_solution:
            return math.inf
        return float(
            np.sum(self.values['slack_power_w']) * time_step_s + self.values['terminal_slack_j'][0]
        )

    def fuel_j(self, time_step_s: float) -> float:
        """Fuel energy sum P_f Ts [J]."""
        if not self.has_solution:
            return math.nan
        return float(np.sum(self.values['fuel_power_w']) * time_step_s)
