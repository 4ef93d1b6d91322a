"""HiGHS backend: the reference solver for every LP and the MILP, through highspy's array API.

The only module of hev_ems that imports highspy.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import highspy
import numpy as np

from hev_ems.errors import ConfigError, SolverError
from hev_ems.problems import TIE_BREAK_PRICE, EnergyProblem, Kind, LinearProgram
from hev_ems.solution import LpSolution, SolveStatus

_MS = highspy.HighsModelStatus
STATUS_MAP: dict[object, SolveStatus] = {
    _MS.kOptimal: SolveStatus.OPTIMAL,
    _MS.kInfeasible: SolveStatus.INFEASIBLE,
    _MS.kUnboundedOrInfeasible: SolveStatus.INFEASIBLE,
    _MS.kUnbounded: SolveStatus.UNBOUNDED,
    _MS.kTimeLimit: SolveStatus.TIME_LIMIT,
    _MS.kIterationLimit: SolveStatus.ITERATION_LIMIT,
    _MS.kSolutionLimit: SolveStatus.ITERATION_LIMIT,
    _MS.kInterrupt: SolveStatus.INTERRUPTED,
    _MS.kObjectiveBound: SolveStatus.ERROR,
    _MS.kObjectiveTarget: SolveStatus.ERROR,
    _MS.kNotset: SolveStatus.ERROR,
    _MS.kLoadError: SolveStatus.ERROR,
    _MS.kModelError: SolveStatus.ERROR,
    _MS.kPresolveError: SolveStatus.ERROR,
    _MS.kSolveError: SolveStatus.ERROR,
    _MS.kPostsolveError: SolveStatus.ERROR,
    _MS.kModelEmpty: SolveStatus.ERROR,
    _MS.kUnknown: SolveStatus.ERROR,
    _MS.kMemoryLimit: SolveStatus.ERROR,
}
"""Every HiGHS model status, mapped once onto :class:`SolveStatus`."""

WRITE_SUFFIXES = ('.mps', '.lp')


def _real(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_time_limit(field_name: str, value: float | None) -> None:
    """Raise ConfigError unless a time limit is None (no limit) or a finite number > 0 [s].

    HiGHS ignores a negative or NaN ``time_limit`` without a word, so it is checked here.
    """
    if value is not None and not (_real(value) and math.isfinite(value) and value > 0.0):
        raise ConfigError(f'{field_name} = {value!r} must be a finite number > 0 [s]')


def check_gap(field_name: str, value: float) -> None:
    """Raise ConfigError unless a relative MIP gap is a finite number in [0, 1)."""
    if not (_real(value) and math.isfinite(value) and 0.0 <= value < 1.0):
        raise ConfigError(f'{field_name} = {value!r} is outside the allowed range [0, 1) (a '
                          'relative MIP gap)')


def _structure_key(problem: EnergyProblem) -> tuple[object, ...]:
    """What must be equal for a model to be reused with new b_e bounds only."""
    return (
        id(problem.maps),
        problem.kind,
        problem.formulation,
        problem.initial_energy_j,
        problem.target_energy_j,
        problem.min_energy_j,
        problem.max_energy_j,
        problem.slack_penalty,
        problem.big_m_w,
        problem.final_energy,
        problem.terminal_price,
        problem.initial_engine_on,
        problem.initial_engine_hold_steps,
        problem.split_engine_states,
        problem.projected,
        problem.projected_window_bound,
    )


@dataclass
class _Loaded:
    key: tuple[object, ...]
    maps: object
    highs: highspy.Highs
    lp: LinearProgram
    engine_lower: np.ndarray
    engine_upper: np.ndarray


@dataclass
class HighsBackend:
    """Solve :class:`EnergyProblem` instances with HiGHS.

    Consecutive solves of problems that differ only in the engine schedule reuse the loaded model
    and change only the b_e bounds, so HiGHS warm-starts from the previous basis (TB-LP's
    bisection, Algorithm 1).

    Attributes:
        threads: HiGHS threads; None leaves HiGHS's default. HiGHS fixes its thread pool when the
            first solve of the process starts, so a later change is refused (the solve errors).
        mip_rel_gap: relative MIP gap at which the MILP stops (1e-4 = 0.01 %), in [0, 1).
        time_limit_s: default time limit of a solve [s], finite and > 0; None: no limit.
        warm_start: reuse the loaded model between schedule changes.
        lp_simplex_strategy: HiGHS ``simplex_strategy`` for LPs; 4 (primal) measured about 3x
            faster than the default dual simplex on these LPs, cold and warm.
        log: print HiGHS's log.
    """

    name = 'highs'
    threads: int | None = None
    mip_rel_gap: float = 1e-4
    time_limit_s: float | None = None
    warm_start: bool = True
    lp_simplex_strategy: int = 4
    log: bool = False
    _loaded: _Loaded | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        check_time_limit('time_limit_s', self.time_limit_s)
        check_gap('mip_rel_gap', self.mip_rel_gap)

    def _new_highs(self) -> highspy.Highs:
        h = _create_highs()
        h.setOptionValue('output_flag', self.log)
        if self.threads is not None:
            h.setOptionValue('threads', int(self.threads))
        h.setOptionValue('random_seed', 0)
        h.setOptionValue('mip_rel_gap', float(self.mip_rel_gap))
        return h

    def _load(self, problem: EnergyProblem) -> _Loaded:
        key = _structure_key(problem)
        loaded = self._loaded
        if (
            self.warm_start
            and loaded is not None
            and loaded.key == key
            and loaded.maps is problem.maps
        ):
            lower, upper = problem.engine_bounds()
            changed = np.flatnonzero(
                (lower != loaded.engine_lower) | (upper != loaded.engine_upper)
            )
            if changed.size:
                cols = (loaded.lp.columns['engine_on'].start + changed).astype(np.int32)
                loaded.highs.changeColsBounds(
                    int(changed.size),
                    cols,
                    lower[changed].astype(float),
                    upper[changed].astype(float),
                )
                loaded.engine_lower, loaded.engine_upper = lower, upper
            return loaded
        lp = problem.linear_program()
        h = self._new_highs()
        if problem.kind is not Kind.MILP:
            h.setOptionValue('simplex_strategy', int(self.lp_simplex_strategy))
        _pass(h, lp)
        lower, upper = problem.engine_bounds()
        loaded = _Loaded(key, problem.maps, h, lp, lower.copy(), upper.copy())
        self._loaded = loaded if self.warm_start else None
        return loaded

    def solve(self, problem: EnergyProblem, *, time_limit_s: float | None = None) -> LpSolution:
        """Solve a problem (LP or MILP) and map the outcome onto :class:`LpSolution`."""
        started = time.perf_counter()
        loaded = self._load(problem)
        h = loaded.highs
        limit = self.time_limit_s if time_limit_s is None else time_limit_s
        h.setOptionValue('time_limit', math.inf if limit is None or not math.isfinite(limit)
                         else float(limit))
        h.run()
        status = STATUS_MAP.get(h.getModelStatus(), SolveStatus.ERROR)
        info = h.getInfo()
        if status is SolveStatus.OPTIMAL and info.primal_solution_status != 2:
            # From a warm basis HiGHS can end 'optimal' with a row 1e-7 outside its tolerance,
            # so without a feasible solution (seen on synthetic-1 once each step's P_i had its
            # bound): solve again from scratch.
            h.clearSolver()
            h.run()
            status = STATUS_MAP.get(h.getModelStatus(), SolveStatus.ERROR)
            info = h.getInfo()
            if status is SolveStatus.OPTIMAL and info.primal_solution_status != 2:
                status = SolveStatus.ERROR  # 'optimal' without a feasible point is no answer
        elapsed = time.perf_counter() - started
        lp = loaded.lp
        values: dict[str, np.ndarray] = {}
        objective = math.nan
        price = math.nan
        if info.primal_solution_status == 2:  # kSolutionStatusFeasible
            sol = h.getSolution()
            x = np.asarray(sol.col_value)
            values = {name: x[sl].copy() for name, sl in lp.columns.items()}
            objective = float(info.objective_function_value) + problem.start_cost_j()
            if problem.kind is not Kind.MILP and sol.dual_valid:
                # The row's dual prices the objective, whose -delta E_N tie-break makes it
                # delta less than the fuel's price per joule, the price the fast backend (its
                # event price) and the TB-LP rules mean; both backends report that one.
                price = float(np.asarray(sol.row_dual)[lp.rows['terminal'].start]) + \
                    TIE_BREAK_PRICE
        mip = problem.kind is Kind.MILP
        return LpSolution(
            status=status,
            objective=objective,
            values=values,
            solve_time_s=elapsed,
            iterations=int(info.simplex_iteration_count)
            + (int(info.mip_node_count) if mip else 0),
            backend=self.name,
            mip_gap=float(info.mip_gap) if mip else math.nan,
            dual_bound=float(info.mip_dual_bound) if mip else math.nan,
            energy_price=price,
        )

    def write_model(self, problem: EnergyProblem, path: str | Path) -> None:
        """Write the problem as MPS or CPLEX-LP (by suffix) for other solvers.

        Raises:
            SolverError: unknown suffix or the file cannot be written.
        """
        file = Path(path)
        if file.suffix.lower() not in WRITE_SUFFIXES:
            raise SolverError(f'--write-model {file}: the suffix must be one of {WRITE_SUFFIXES}')
        h = self._new_highs()
        lp = problem.linear_program()
        # A scheduled LP's fixed starts are a constant of its objective: the file holds it as
        # the objective offset, so that its optimum is the objective the solve reports.
        _pass(h, lp, offset=problem.start_cost_j())
        # Names like battery_energy_j_17 and request_17 make the file readable.
        for name, sl in lp.columns.items():
            for k, col in enumerate(range(sl.start, sl.stop)):
                h.passColName(col, f'{name}_{k}')
        for name, sl in lp.rows.items():
            for k, row in enumerate(range(sl.start, sl.stop)):
                h.passRowName(row, f'{name}_{k}')
        file.parent.mkdir(parents=True, exist_ok=True)
        status = h.writeModel(str(file))
        if status == highspy.HighsStatus.kError or not file.is_file():
            raise SolverError(f'HiGHS could not write {file} (status {status})')


_BANNER_SHOWN = [False]


def _create_highs() -> highspy.Highs:
    """A Highs instance, without the banner the C++ library prints on stdout for the first one.

    Keeps stdout clean for ``--json``.
    """
    if _BANNER_SHOWN[0]:
        return highspy.Highs()
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        h = highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
    _BANNER_SHOWN[0] = True
    return h


def _pass(h: highspy.Highs, lp: LinearProgram, offset: float = 0.0) -> None:
    """Hand a LinearProgram to HiGHS through the array API (column-wise matrix).

    ``offset``: a constant added to the objective [J].
    """
    integrality = (
        lp.integrality.astype(np.int32)
        if lp.integrality is not None
        else np.zeros(lp.num_col, np.int32)
    )
    status = h.passModel(
        lp.num_col,
        lp.num_row,
        lp.num_nz,
        int(highspy.MatrixFormat.kColwise),
        int(highspy.ObjSense.kMinimize),
        float(offset),
        lp.cost,
        lp.col_lower,
        lp.col_upper,
        lp.row_lower,
        lp.row_upper,
        lp.a_start,
        lp.a_index,
        lp.a_value,
        integrality,
    )
    if status == highspy.HighsStatus.kError:
        raise SolverError('HiGHS rejected the model (passModel returned an error)')
