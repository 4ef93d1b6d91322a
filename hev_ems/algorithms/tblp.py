"""TB-LP: threshold-based linear programming (Section 3 of the paper).

1. The relaxed LP (Eq. 32) over a part of the cycle gives b_e^rlx and a battery-energy price.
2. TPBVP (Algorithm 1): a threshold turns that into an engine schedule (Eq. 33), and a scheduled
   LP with slack (Eqs. 35-37) tells whether the schedule can meet the request and the final energy.
   A bisection finds the boundary between infeasible and feasible thresholds.
3. MPBVP (Algorithm 2): where the battery leaves its bounds the cycle is split at the worst
   violation and each part solved again (:mod:`hev_ems.segments`), for both bounds.
4. Polish (beyond the paper): the scheduled LP of the whole cycle with the final schedule and
   the path bounds, so that the power split is optimal for the schedule; its objective is
   TB-LP's result (and the problem ``--write-model`` writes).

Two threshold rules:

``paper``
    Algorithm 1 as published: threshold b_th on b_e^rlx, bisection on [0, max b_e^rlx] to the
    tolerance Delta b_tol, and the largest feasible threshold.
``price``
    A threshold on the battery-energy price lambda: a step's engine is on where, at that price,
    its best operating point with the engine on costs less than with it off
    (min P_f + lambda P_i, :mod:`hev_ems.stepopt`). This ranks steps by what running the engine
    is worth there, not by the relaxed engine load. Bisection on lambda (relative tolerance
    ``threshold_tol``) finds the lowest price whose schedule is feasible; the feasible schedule
    with the lowest J among all evaluated is kept.

This module holds the options, TPBVP on one part and the driver; the evaluation of schedules is
in :mod:`hev_ems.algorithms.tblp_search`, the threshold rules in
:mod:`hev_ems.algorithms.tblp_rules`, the local search on engine-on intervals in
:mod:`hev_ems.algorithms.tblp_intervals`.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np

from hev_ems.algorithms.priced import lagrangian_plan
from hev_ems.algorithms.tblp_intervals import BOUNDED_BUDGET, improve_intervals
from hev_ems.algorithms.tblp_rules import lagrangian_rule, paper_rule, price_rule
from hev_ems.algorithms.tblp_search import BudgetExhaustedError, Run, Search
from hev_ems.backends import Backend
from hev_ems.errors import ConfigError, SolverError
from hev_ems.powertrain.model import StepMaps, hold_min_on
from hev_ems.problems import (
    DEFAULT_SLACK_PENALTY,
    MAX_SLACK_PENALTY,
    MIN_SLACK_PENALTY,
    TERMINAL_SLACK_WEIGHT,
    FinalEnergy,
    Formulation,
    relaxed,
    scheduled,
)
from hev_ems.results import SLACK_TOLERANCE_J, StrategyResult, realised
from hev_ems.segments import join_parts, split_at_violations
from hev_ems.solution import LpSolution, SolveStatus
from hev_ems.stepopt import Candidates, EngineMode


class ThresholdRule(enum.Enum):
    """How TPBVP turns the relaxed solution into an engine schedule."""

    PAPER = 'paper'
    PRICE = 'price'


THRESHOLD_TOL_RANGE = (1e-9, 0.5)
"""Allowed threshold tolerance [-] (CLI, node parameter and TblpOptions alike): finer ones
cannot be met in double precision on long cycles, and buy nothing a user could see."""


@dataclass(frozen=True, kw_only=True, slots=True)
class TblpOptions:
    """Parameters of TB-LP.

    Attributes:
        threshold_tol: bisection tolerance: Delta b_tol of Algorithm 1 (paper rule) or the
            relative width of the price bracket (price rule) [-].
        rule: threshold rule.
        slack_penalty: k_eps (Eq. 36) [-].
        formulation: form of Eq. (1) in the LPs.
        polish: solve the whole cycle once more with the final schedule and the path bounds.
        max_parts: most MPBVP parts (None: split until feasible).
    """

    threshold_tol: float = 1e-3
    rule: ThresholdRule = ThresholdRule.PRICE
    slack_penalty: float = DEFAULT_SLACK_PENALTY
    formulation: Formulation = Formulation.HULL
    polish: bool = True
    max_parts: int | None = None

    def __post_init__(self) -> None:
        low, high = THRESHOLD_TOL_RANGE
        if not (math.isfinite(self.threshold_tol) and low <= self.threshold_tol <= high):
            raise ConfigError(f'threshold_tol = {float(self.threshold_tol)!r} is outside '
                              f'[{low:g}, {high:g}]')
        if not (math.isfinite(self.slack_penalty)
                and MIN_SLACK_PENALTY <= self.slack_penalty <= MAX_SLACK_PENALTY):
            raise ConfigError(f'slack_penalty (k_eps) = {self.slack_penalty} is outside '
                              f'[{MIN_SLACK_PENALTY:g}, {MAX_SLACK_PENALTY:g}]')


def engine_advantage_w(
    tables: dict[EngineMode, Candidates], rows: slice, price: float
) -> np.ndarray:
    """Per-step cost of the best engine-on point minus that of the best engine-off point [W].

    Cost = P_f + k_eps eps + lambda P_i; negative where running the engine pays at this price.
    """
    on = tables[EngineMode.ON]
    off = tables[EngineMode.OFF]
    cost_on = np.min(on.cost_w[rows] + price * on.internal_power_w[rows], axis=1)
    cost_off = np.min(off.cost_w[rows] + price * off.internal_power_w[rows], axis=1)
    return cost_on - cost_off


def convex_model(maps: StepMaps) -> bool:
    """Whether the maps go beyond the paper's model (convex segments, start cost, on-time).

    Then TB-LP's price rule also searches around the Lagrangian price
    (:func:`~hev_ems.algorithms.tblp_rules.lagrangian_rule`); the paper's model keeps its
    search, and its results, as they were.
    """
    return (
        maps.fuel_segment_slope is not None
        or maps.motor_segment_slope is not None
        or bool(maps.battery_segments)
        or maps.start_fuel_j > 0.0
        or maps.min_on_steps > 1
    )


def engine_state_matters(maps: StepMaps) -> bool:
    """Whether a step's engine choice depends on the step before (a start cost or on-time)."""
    return maps.start_fuel_j > 0.0 or maps.min_on_steps > 1


def _tpbvp(
    run: Run,
    maps: StepMaps,
    segment: tuple[int, int],
    initial_energy_j: float,
    final_energy_j: float,
    final_energy: FinalEnergy,
    terminal_price: float | None = None,
) -> tuple[LpSolution, np.ndarray]:
    """Algorithm 1 on one part: the chosen scheduled LP and its schedule.

    With a ``terminal_price`` (the part's final energy valued at lambda, not targeted) no search
    is needed: the engine runs where it pays at lambda (the price rule at the known price, for
    either rule; with a start cost the priced two-state path), which is the MILP's own choice
    of that part without path bounds.

    Raises:
        BudgetExhaustedError: the deadline passed; ``run.search.best`` holds the best feasible
            schedule of this part, if any.
    """
    opts = run.options
    initially_on = run.initial_engine_on and segment[0] == 0
    hold = run.initial_engine_hold_steps if segment[0] == 0 else 0
    common = dict(
        initial_energy_j=initial_energy_j,
        target_energy_j=final_energy_j,
        final_energy=final_energy,
        slack_penalty=opts.slack_penalty,
        formulation=opts.formulation,
        initial_engine_on=initially_on,
        initial_engine_hold_steps=hold,
    )
    if terminal_price is not None:
        common['terminal_price'] = terminal_price
    search = Search(run, scheduled(maps, maps.engine_available, **common), segment)
    run.search = search
    if terminal_price is not None:
        tables, offset = run.advantage_tables(maps, many_prices=False)
        rows = slice(offset, offset + maps.steps)
        # with a start cost the two-state path at lambda (an online horizon whose engine runs
        # keeps it on at no cost); without one, where each step's engine pays
        schedule = lagrangian_plan(tables, rows, terminal_price, maps.engine_available,
                                   maps.start_fuel_j / maps.time_step_s, initially_on,
                                   maps.min_on_steps, hold, run.end_credit)[0]
        schedule = search.held(schedule)
        search.evaluate(schedule, terminal_price)
        threshold = terminal_price
        sol, rec = search.seen[np.packbits(schedule).tobytes()]
        run.records.append(replace(rec, stage='final', solve_time_s=0.0, iterations=0,
                                   cached=True))
        run.thresholds.append(threshold)
        return sol, schedule
    if opts.rule is ThresholdRule.PAPER:
        rlx, _ = run.solve(relaxed(maps, **common), 'relaxed', segment, math.nan)
        b_rlx = (
            np.asarray(rlx.values['engine_on'])
            if rlx.has_solution
            else maps.engine_available.astype(float)
        )
        schedule, threshold = paper_rule(search, b_rlx, opts.threshold_tol)
    else:
        # The relaxed LP gives the price rule its first price. With convex maps the Lagrangian
        # bracket's price comes first, and the LP (its tables: about 20 ms on NEDC) only if
        # that finds nothing.
        convex = convex_model(maps)
        first: LpSolution | None = None
        if not convex:
            first, _ = run.solve(relaxed(maps, **common), 'relaxed', segment, math.nan)
        tables, offset = run.advantage_tables(maps)
        rows = slice(offset, offset + maps.steps)
        max_price = opts.slack_penalty * TERMINAL_SLACK_WEIGHT  # no price exceeds the shortfall's
        start_cost_w = maps.start_fuel_j / maps.time_step_s
        avail = maps.engine_available

        plans: dict[float, tuple[np.ndarray, float]] = {}

        def plan(price: float) -> tuple[np.ndarray, float]:
            if price not in plans:  # the searches ask for some prices more than once
                plans[price] = lagrangian_plan(tables, rows, price, avail, start_cost_w,
                                               initially_on, maps.min_on_steps, hold)
            return plans[price]

        def gain(price: float) -> np.ndarray:  # each step's engine advantage at a price
            return engine_advantage_w(tables, rows, price)

        stateful = engine_state_matters(maps)

        def advantage(price: float) -> np.ndarray:
            if not stateful:
                return gain(price)
            # a schedule from the two-state path: negative (on) where it runs the engine
            return np.where(plan(price)[0], -1.0, 1.0) * np.maximum(np.abs(gain(price)), 1e-9)

        if convex:
            lagrangian_rule(
                search,
                plan,
                gain,
                (initial_energy_j - final_energy_j) / maps.time_step_s,
                max_price,
                whole_intervals=stateful,
            )
        start = run.price_hint
        if (convex and (start is None or not math.isfinite(start) or start <= 0.0)
                and math.isfinite(search.best.threshold) and search.best.threshold > 0.0):
            start = search.best.threshold  # the Lagrangian bracket's price: no relaxed LP
        if start is None or not math.isfinite(start) or start <= 0.0:
            if first is None:
                first, _ = run.solve(relaxed(maps, **common), 'relaxed', segment, math.nan)
            start = first.energy_price if math.isfinite(first.energy_price) else 1.0
        schedule, threshold = price_rule(search, advantage, start, opts.threshold_tol, max_price)
        if stateful and segment == (0, run.steps):
            # the whole horizon; MPBVP parts: after the polish
            improve_intervals(search, gain=gain, start_cost_w=start_cost_w)
            if search.best.schedule is not None:
                schedule, threshold = search.best.schedule, search.best.threshold
        run.price_hint = threshold if threshold > 0.0 else run.price_hint
    schedule = search.held(schedule)
    sol, rec = search.seen[np.packbits(schedule).tobytes()]
    run.records.append(
        replace(rec, stage='final', threshold=threshold, solve_time_s=0.0, iterations=0,
                cached=True)
    )
    run.thresholds.append(threshold)
    return sol, schedule


def tblp(
    maps: StepMaps,
    backend: Backend,
    *,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float = -math.inf,
    max_energy_j: float = math.inf,
    final_energy: FinalEnergy = FinalEnergy.AT_LEAST,
    options: TblpOptions | None = None,
    deadline: float | None = None,
    price_hint: float | None = None,
    clock: Callable[[], float] = time.perf_counter,
    terminal_price: float | None = None,
    initial_engine_on: bool = False,
    initial_engine_hold_steps: int = 0,
    end_credit: float = 0.0,
) -> StrategyResult:
    """Run TB-LP (relaxed LP, TPBVP, MPBVP, polish) on a cycle.

    Args:
        maps: per-step model data.
        backend: LP solver.
        initial_energy_j: E_b,0 [J].
        target_energy_j: E_b,target [J].
        min_energy_j: path lower bound (Eq. 20) [J].
        max_energy_j: path upper bound (Eq. 20) [J].
        final_energy: E_b[N] >= target (default) or = target (Eq. 25); an inner MPBVP part
            always ends exactly at its bound.
        options: TB-LP parameters.
        deadline: ``clock()`` value after which no new LP is started (anytime use).
            Then the best complete plan found so far is returned with status TIME_LIMIT: the
            polished or concatenated MPBVP plan if every part finished, else the whole-horizon
            TPBVP plan (which may violate the path bounds), else the best feasible schedule of
            the whole-horizon search; with none of these the result has no values.
        price_hint: battery-energy price to start the price rule's search from (warm start).
        clock: the clock ``deadline`` refers to.
        terminal_price: lambda [-], or None: value the final energy at lambda instead of
            targeting ``target_energy_j`` (:class:`~hev_ems.problems.EnergyProblem`); the
            last MPBVP part is then priced, the others end at their split bounds. A priced end
            outside [min_energy_j, max_energy_j] is solved again with that bound as the target
            (the optimum lies there, the objective being convex in the final energy).
        initial_engine_on: whether the engine runs before step 0 (an online horizon whose
            engine is on): then keeping it on at step 0 costs no start.
        initial_engine_hold_steps: steps from step 0 on which that engine must keep running
            (the rest of its minimum on-time, :class:`~hev_ems.problems.EnergyProblem`).
        end_credit: with a ``terminal_price`` and a start cost, the credit of the priced
            two-state path to a run still paying at the last step
            (:func:`~hev_ems.algorithms.priced.two_state_runs`; 0: none) [-].

    Returns:
        The result; ``status`` is OPTIMAL when every part found a feasible schedule,
        INFEASIBLE when some part needs slack, TIME_LIMIT when the deadline cut the run short.
    """
    opts = options if options is not None else TblpOptions()
    started = time.perf_counter()
    run = Run(backend=backend, options=opts, deadline=deadline, price_hint=price_hint,
              clock=clock, initial_engine_on=initial_engine_on,
              initial_engine_hold_steps=initial_engine_hold_steps, steps=maps.steps,
              end_credit=end_credit)
    scale = max(
        abs(min_energy_j) if math.isfinite(min_energy_j) else 0.0,
        abs(max_energy_j) if math.isfinite(max_energy_j) else 0.0,
        1.0,
    )
    whole: list[tuple[LpSolution, np.ndarray]] = []

    def solve_part(
        start: int, stop: int, e0: float, e1: float
    ) -> tuple[tuple[LpSolution, np.ndarray], np.ndarray]:
        window = maps if (start, stop) == (0, maps.steps) else maps.window(start, stop)
        final = final_energy if stop == maps.steps else FinalEnergy.EXACT
        price = terminal_price if stop == maps.steps else None
        sol, schedule = _tpbvp(run, window, (start, stop), e0, e1, final, price)
        if not sol.has_solution:
            raise SolverError(
                f'TB-LP: the scheduled LP of steps [{start}, {stop}) has no solution '
                f'({sol.status.value}); check the inputs (power request, speeds) of that part'
            )
        if (start, stop) == (0, maps.steps):
            whole.append((sol, schedule))
        return (sol, schedule), np.asarray(sol.values['battery_energy_j'])

    def finish(
        status: SolveStatus,
        values: dict[str, np.ndarray],
        objective: float,
        segments: tuple[tuple[int, int], ...],
    ) -> StrategyResult:
        result = StrategyResult(
            method='tblp',
            status=status,
            objective_j=objective,
            values=values,
            time_step_s=maps.time_step_s,
            solve_time_s=time.perf_counter() - started,
            lp_solves=sum(1 for r in run.records if not r.cached),
            records=tuple(run.records),
            segments=segments,
            thresholds=tuple(run.thresholds),
            backend=backend.name,
        )
        return realised(
            result,
            maps,
            initial_energy_j=initial_energy_j,
            target_energy_j=target_energy_j,
            min_energy_j=min_energy_j,
            max_energy_j=max_energy_j,
            final_energy=final_energy,
            slack_penalty=opts.slack_penalty,
            terminal_price=terminal_price,
            initial_engine_on=initial_engine_on,
            initial_engine_hold_steps=initial_engine_hold_steps,
        )

    try:
        segments, _ = split_at_violations(
            solve_part,
            maps.steps,
            initial_energy_j,
            target_energy_j,
            min_energy_j,
            max_energy_j,
            1e-6 * scale,
            opts.max_parts,
        )
    except BudgetExhaustedError:
        if whole:
            sol, _ = whole[0]
        elif (
            run.search is not None
            and run.search.segment == (0, maps.steps)
            and run.search.best.solution is not None
        ):
            sol = run.search.best.solution
        else:
            return finish(SolveStatus.TIME_LIMIT, {}, math.nan, ())
        return finish(SolveStatus.TIME_LIMIT, _copy(sol.values), sol.objective, ((0, maps.steps),))
    schedule = np.zeros(maps.steps, dtype=bool)
    for seg in segments:
        schedule[seg.start : seg.stop] = seg.result[1]
    # parts joined: an interval cut at a part's end is held on into the next one
    schedule = hold_min_on(schedule, maps.engine_available, maps.min_on_steps,
                           initial_engine_on, initial_engine_hold_steps)
    spans = tuple((seg.start, seg.stop) for seg in segments)
    values = join_parts([seg.result[0].values for seg in segments])
    objective = float(sum(seg.result[0].objective for seg in segments))
    status = SolveStatus.OPTIMAL
    # the whole cycle's scheduled LP (the polish, and the held plan below)
    problem = scheduled(
        maps,
        schedule,
        initial_energy_j=initial_energy_j,
        target_energy_j=target_energy_j,
        min_energy_j=min_energy_j,
        max_energy_j=max_energy_j,
        final_energy=final_energy,
        slack_penalty=opts.slack_penalty,
        formulation=opts.formulation,
        terminal_price=terminal_price,
        initial_engine_on=initial_engine_on,
        initial_engine_hold_steps=initial_engine_hold_steps,
    )
    if opts.polish:
        try:
            polished, rec = run.solve(problem, 'polish', (0, maps.steps), math.nan)
            if polished.has_solution:
                values, objective = _copy(polished.values), polished.objective
            if polished.has_solution and engine_state_matters(maps) and len(spans) > 1:
                # The parts were searched apart; move the intervals on the whole cycle.
                search = Search(run, problem, (0, maps.steps))
                search.seen[np.packbits(schedule & search.avail).tobytes()] = (polished, rec)
                search.best.offer(polished, rec, math.nan, schedule)
                if whole:  # the whole horizon's schedule, searched without the bounds
                    search.evaluate(whole[0][1], math.nan)
                tables, offset = run.advantage_tables(maps)
                rows = slice(offset, offset + maps.steps)
                improve_intervals(
                    search, BOUNDED_BUDGET,
                    gain=lambda price: engine_advantage_w(tables, rows, price),
                    start_cost_w=maps.start_fuel_j / maps.time_step_s,
                    fallback_price=run.price_hint if run.price_hint is not None else math.nan)
                best = search.best.solution
                if best is not None and best.objective < objective:
                    values, objective = _copy(best.values), best.objective
        except BudgetExhaustedError:
            status = SolveStatus.TIME_LIMIT
    if maps.min_on_steps > 1 and status is SolveStatus.OPTIMAL:
        # A minimum on-time changes the parts the MPBVP splits into (a held short interval
        # moves the bound violations), and each part starts with the engine off. The plan
        # without the on-time, held (hold_min_on), is a feasible candidate that is often
        # better (convex NEDC, [0.2, 0.8], 10 s: +0.08 % against DP, the search alone +3.5 %).
        free = tblp(replace(maps, min_on_steps=0, origin=maps.origin or (maps, 0)), backend,
                    initial_energy_j=initial_energy_j, target_energy_j=target_energy_j,
                    min_energy_j=min_energy_j, max_energy_j=max_energy_j,
                    final_energy=final_energy, options=opts, deadline=deadline,
                    price_hint=price_hint, clock=clock, terminal_price=terminal_price,
                    initial_engine_on=initial_engine_on)
        if free.has_solution:
            held = hold_min_on(np.asarray(free.values['engine_on']) >= 0.5,
                               maps.engine_available, maps.min_on_steps, initial_engine_on,
                               initial_engine_hold_steps)
            try:
                sol, _ = run.solve(problem.with_schedule(held), 'held', (0, maps.steps),
                                   math.nan)
                if sol.has_solution and sol.objective < objective:
                    values, objective = _copy(sol.values), sol.objective
            except BudgetExhaustedError:
                status = SolveStatus.TIME_LIMIT
            run.records.extend(free.records)
    if terminal_price is not None:
        end = float(values['battery_energy_j'][-1])
        if not min_energy_j - 1e-6 * scale <= end <= max_energy_j + 1e-6 * scale:
            bound = min_energy_j if end < min_energy_j else max_energy_j
            again = tblp(maps, backend, initial_energy_j=initial_energy_j, target_energy_j=bound,
                         min_energy_j=min_energy_j, max_energy_j=max_energy_j, options=opts,
                         deadline=deadline, price_hint=price_hint, clock=clock,
                         initial_engine_on=initial_engine_on,
                         initial_engine_hold_steps=initial_engine_hold_steps)
            if again.has_solution:
                end = float(again.values['battery_energy_j'][-1])
                return replace(again, objective_j=again.objective_j - terminal_price * end,
                               lp_solves=again.lp_solves + sum(1 for r in run.records
                                                               if not r.cached))
    slack = float(
        np.sum(values['slack_power_w']) * maps.time_step_s + values['terminal_slack_j'][0]
    )
    if status is SolveStatus.OPTIMAL and slack > SLACK_TOLERANCE_J:
        status = SolveStatus.INFEASIBLE
    return finish(status, values, objective, spans)


def _copy(values: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {name: np.array(v, dtype=float) for name, v in values.items()}
