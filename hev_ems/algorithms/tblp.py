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
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from hev_ems.algorithms.priced import lagrangian_plan
from hev_ems.backends import Backend
from hev_ems.errors import ConfigError, SolverError
from hev_ems.powertrain.model import StepMaps, hold_min_on
from hev_ems.problems import (
    DEFAULT_SLACK_PENALTY,
    MAX_SLACK_PENALTY,
    MIN_SLACK_PENALTY,
    TERMINAL_SLACK_WEIGHT,
    EnergyProblem,
    FinalEnergy,
    Formulation,
    engine_starts,
    relaxed,
    scheduled,
)
from hev_ems.results import SLACK_TOLERANCE_J, LpRecord, StrategyResult, realised
from hev_ems.segments import join_parts, split_at_violations
from hev_ems.solution import LpSolution, SolveStatus
from hev_ems.stepopt import Candidates, EngineMode, candidates, hull_candidates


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


PRICE_STEP = 1.25
"""Factor by which the price rule widens its bracket."""

MIN_PRICE = 1e-3
"""Below this battery-energy price the price rule stops looking for a lower bracket end [-]."""


class BudgetExhaustedError(Exception):
    """Raised internally when the deadline passes; carries nothing."""


@dataclass
class _Run:
    """State shared by the parts of one TB-LP run."""

    backend: Backend
    options: TblpOptions
    deadline: float | None
    records: list[LpRecord] = field(default_factory=list)
    thresholds: list[float] = field(default_factory=list)
    price_hint: float | None = None
    initial_engine_on: bool = False
    initial_engine_hold_steps: int = 0
    end_credit: float = 0.0
    steps: int = 0
    tables: dict[bool, dict[EngineMode, Candidates]] = field(default_factory=dict)
    root: StepMaps | None = None
    search: _Search | None = None
    clock: Callable[[], float] = time.perf_counter

    def check_deadline(self) -> None:
        if self.deadline is not None and self.clock() >= self.deadline:
            raise BudgetExhaustedError

    def solve(
        self, problem: EnergyProblem, stage: str, segment: tuple[int, int], threshold: float
    ) -> tuple[LpSolution, LpRecord]:
        self.check_deadline()
        started = self.clock()
        sol = self.backend.solve(problem)
        rec = LpRecord(
            stage=stage,
            segment=segment,
            threshold=threshold,
            objective_j=sol.objective,
            slack_j=sol.slack_j(problem.maps.time_step_s),
            solve_time_s=self.clock() - started,
            iterations=sol.iterations,
        )
        self.records.append(rec)
        return sol, rec

    def advantage_tables(self, maps: StepMaps, *, many_prices: bool = True
                         ) -> tuple[dict[EngineMode, Candidates], int]:
        """The engine-on and -off tables of the price rule, and the offset of ``maps`` in them.

        With ``many_prices`` (a search) only the envelopes' vertices: the same per-step minima,
        fewer columns (convex NEDC engine-on: 14 instead of 105); a single price (an online
        horizon) reads the full tables rather than gather them.
        """
        root, offset = maps.origin if maps.origin is not None else (maps, 0)
        if self.root is not root:
            self.tables = {}
            self.root = root
        if many_prices not in self.tables:
            table = hull_candidates if many_prices else candidates
            penalty = self.options.slack_penalty
            self.tables[many_prices] = {
                mode: table(root, mode, penalty) for mode in (EngineMode.ON, EngineMode.OFF)
            }
        return self.tables[many_prices], offset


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
    (:func:`_lagrangian_rule`); the paper's model keeps its search, and its results, as they
    were.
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


@dataclass
class _Best:
    solution: LpSolution | None = None
    objective: float = math.inf
    threshold: float = math.nan
    schedule: np.ndarray | None = None

    def offer(
        self, sol: LpSolution, rec: LpRecord, threshold: float, schedule: np.ndarray
    ) -> None:
        if rec.feasible and sol.objective < self.objective:
            self.solution, self.objective = sol, sol.objective
            self.threshold, self.schedule = threshold, schedule


class _Search:
    """Evaluates schedules of one part, caching repeats and keeping the best feasible one."""

    def __init__(self, run: _Run, template: EnergyProblem, segment: tuple[int, int]) -> None:
        self.run = run
        self.template = template
        self.segment = segment
        self.avail = template.maps.engine_available
        self.best = _Best()
        self.seen: dict[bytes, tuple[LpSolution, LpRecord]] = {}

    def held(self, schedule: np.ndarray) -> np.ndarray:
        """The schedule as evaluated: & available, every start held for the minimum on-time."""
        t = self.template
        return hold_min_on(schedule & self.avail, self.avail, t.maps.min_on_steps,
                           t.initial_engine_on, t.initial_engine_hold_steps)

    def evaluate(self, schedule: np.ndarray, threshold: float) -> bool:
        """Solve the scheduled LP (Eq. 37) of :meth:`held`; True if it needs no slack."""
        asked = np.packbits(schedule & self.avail).tobytes()
        schedule = self.held(schedule)
        key = np.packbits(schedule).tobytes()
        if key != asked and key in self.seen:
            self.seen[asked] = self.seen[key]
        if key in self.seen:
            sol, first = self.seen[key]
            rec = replace(first, threshold=threshold, solve_time_s=0.0, iterations=0, cached=True)
            self.run.records.append(rec)
        else:
            sol, rec = self.run.solve(
                self.template.with_schedule(schedule), 'search', self.segment, threshold
            )
            self.seen[key] = self.seen[asked] = (sol, rec)
        self.best.offer(sol, rec, threshold, schedule)
        return rec.feasible


def _paper_rule(search: _Search, b_rlx: np.ndarray, tol: float) -> tuple[np.ndarray, float]:
    """Algorithm 1: bisection on b_th, the largest feasible threshold."""
    low, high = 0.0, float(np.max(b_rlx, initial=0.0))
    while high - low > tol / 2.0:
        mid = 0.5 * (low + high)
        if not low < mid < high:  # the bracket is as narrow as floating point allows
            break
        if search.evaluate(b_rlx >= mid, mid):
            low = mid
        else:
            high = mid
    final = (b_rlx >= low) & search.avail
    search.evaluate(final, low)
    return final, low


def _price_rule(
    search: _Search,
    advantage: Callable[[float], np.ndarray],
    start: float,
    tol: float,
    max_price: float,
) -> tuple[np.ndarray, float]:
    """Bisection on lambda for the lowest feasible price, then on the steps that switch there.

    Steps with the same operating conditions (a cruise) have the same on/off advantage at every
    price, so a price threshold switches them all at once, while the optimum runs the engine at
    full load in only some of them and drives electrically in the rest. So once the price
    bracket [low, high] is narrow, the steps on at ``high`` but off at ``low`` are ranked (by
    their advantage at ``high``, ties spread evenly in time) and a second bisection finds the
    fewest of them that keep the schedule feasible. The feasible schedule with the lowest J
    among all evaluated wins.
    """

    def feasible(price: float) -> bool:
        return search.evaluate(advantage(price) < 0.0, price)

    # The bracket ends lie on the fixed grid PRICE_STEP**k, so any start (a warm-start hint or
    # the relaxed LP's price) finds the same bracket and the same schedule when feasibility is
    # monotone in the price: a warm start saves LPs, it does not change the plan.
    grid = math.log(PRICE_STEP)
    lowest = math.ceil(math.log(MIN_PRICE) / grid)
    highest = math.floor(math.log(max_price) / grid)
    k = min(max(math.floor(math.log(max(start, MIN_PRICE)) / grid), lowest), highest)
    low, high = math.nan, math.nan
    if feasible(PRICE_STEP**k):
        high = PRICE_STEP**k
        while k > lowest:
            k -= 1
            if not feasible(PRICE_STEP**k):
                low = PRICE_STEP**k
                break
            high = PRICE_STEP**k
    else:
        low = PRICE_STEP**k
        while k < highest:
            k += 1
            if feasible(PRICE_STEP**k):
                high = PRICE_STEP**k
                break
            low = PRICE_STEP**k
        if math.isnan(high) and feasible(max_price):
            high = max_price
    if math.isfinite(low) and math.isfinite(high):
        while high - low > tol * high:
            mid = 0.5 * (low + high)
            if not low < mid < high:  # the bracket is as narrow as floating point allows
                break
            if feasible(mid):
                high = mid
            else:
                low = mid
        _refine_switching_steps(search, advantage, low, high)
    if search.best.schedule is None:
        # No price gives a feasible schedule: every available step on (the paper's b_th = 0).
        search.evaluate(search.avail.copy(), 0.0)
    if search.best.schedule is not None:
        return search.best.schedule, search.best.threshold
    return search.avail.copy(), 0.0


def _refine_switching_steps(
    search: _Search, advantage: Callable[[float], np.ndarray], low: float, high: float
) -> None:
    """Bisection on how many of the steps that switch between ``low`` and ``high`` run."""
    gain_high = advantage(high)
    base = (advantage(low) < 0.0) & search.avail
    switching = np.flatnonzero((gain_high < 0.0) & ~base & search.avail)
    if switching.size < 2:
        return
    # Rank by advantage at the feasible price; equal advantages in van der Corput order, so
    # that any prefix of a run of identical steps is spread over the run.
    spread = _van_der_corput(np.arange(switching.size))
    scale = max(1.0, float(np.max(np.abs(gain_high[switching]))))
    rounded = np.round(gain_high[switching] / scale, 9)
    order = switching[np.lexsort((spread, rounded))]
    fewest, most = 0, order.size  # 'most' is the feasible schedule at 'high'
    while most - fewest > 1:
        count = (fewest + most) // 2
        schedule = base.copy()
        schedule[order[:count]] = True
        if search.evaluate(schedule, high):
            most = count
        else:
            fewest = count


LAGRANGIAN_ITERATIONS = 40
"""Bisection steps on the price of the Lagrangian schedule (relative width 1e-5 of [1e-3, 10])."""


def _lagrangian_rule(
    search: _Search,
    plan: Callable[[float], tuple[np.ndarray, float]],
    advantage: Callable[[float], np.ndarray],
    required_w: float,
    max_price: float,
    whole_intervals: bool = False,
) -> None:
    """The schedules around the price whose Lagrangian plan just meets the final energy.

    With convex maps or start costs the cheapest feasible price is not the best one: running
    the engine at part load in more steps beats full-load pulses. The priced problem's plan
    uses less battery energy as the price rises; bisection (no LPs) finds the lowest price
    whose plan uses at most the battery energy the final condition allows, and the plans just
    below and at it are evaluated, then a golden-section search over how many of the steps
    that switch between them run (ranked as in :func:`_refine_switching_steps`). The schedule
    with the lowest J among all evaluated wins, as in the price rule. With
    ``whole_intervals`` (a start cost) also the plans that add the new engine-on intervals of
    the plans at :data:`INTERVAL_PRICE_FACTORS` x the bracket's upper price one by one.
    """
    low, high = MIN_PRICE, max_price
    if plan(high)[1] > required_w:
        search.evaluate(plan(high)[0], high)
        return
    if plan(low)[1] <= required_w:
        search.evaluate(plan(low)[0], low)
        return
    for _ in range(LAGRANGIAN_ITERATIONS):
        mid = math.sqrt(low * high)
        if not low < mid < high:
            break
        if plan(mid)[1] <= required_w:
            high = mid
        else:
            low = mid
    base = plan(low)[0] & search.avail
    top = plan(high)[0] & search.avail
    search.evaluate(base, low)
    search.evaluate(top, high)
    if whole_intervals:
        # With a start cost the plans gain whole intervals as the price rises, and on a cycle
        # that repeats itself (NEDC's four ECE-15) they gain them all at once: add the new
        # intervals of the plans at and above the bracket one at a time, the most
        # advantageous first (the scheduled LP spends what they charge beyond the need).
        for factor in INTERVAL_PRICE_FACTORS:
            price = min(high * factor, max_price)
            gain_w = advantage(price)
            extra = [(a, b) for a, b in _runs(plan(price)[0] & search.avail)
                     if not base[a:b].all()]
            extra.sort(key=lambda r: (float(np.sum(gain_w[r[0]:r[1]])), r[0]))
            schedule = base.copy()
            for a, b in extra[:INTERVAL_ADDITIONS]:
                schedule[a:b] = True
                search.evaluate(schedule.copy(), price)
    switching = np.flatnonzero(top & ~base)
    if switching.size < 2:
        return
    gain = advantage(high)
    spread = _van_der_corput(np.arange(switching.size))
    scale = max(1.0, float(np.max(np.abs(gain[switching]))))
    order = switching[np.lexsort((spread, np.round(gain[switching] / scale, 9)))]
    shared = base & top

    def cost(count: int) -> float:
        schedule = shared.copy()
        schedule[order[:count]] = True
        search.evaluate(schedule, high)
        sol, rec = search.seen[np.packbits(schedule & search.avail).tobytes()]
        return sol.objective if rec.feasible else math.inf

    lo, hi = 0, int(order.size)
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    while hi - lo > 2:
        a = hi - int(round(ratio * (hi - lo)))
        b = lo + int(round(ratio * (hi - lo)))
        if a >= b:
            a, b = (lo + hi) // 2, (lo + hi) // 2 + 1
        if cost(a) <= cost(b):
            hi = b
        else:
            lo = a
    for count in range(lo, hi + 1):
        cost(count)


INTERVAL_PRICE_FACTORS = (1.0, 1.1, 1.4)
"""Multiples of the bracket price whose plans' new intervals :func:`_lagrangian_rule` adds."""

INTERVAL_ADDITIONS = 12
"""Most new intervals :func:`_lagrangian_rule` adds one by one at each price factor."""

TRANSFER_REACH = 2
"""How many intervals away :func:`_interval_moves` moves engine-on time."""

INTERVAL_MOVES = (32, 8, 2, 1)
"""Steps by which :func:`_improve_intervals` moves an end of an engine-on interval."""

TRANSFER_SIZES = tuple((d, d) for d in INTERVAL_MOVES) + ((32, 64), (64, 32))
"""(grown, shrunk) step counts of the transfers of :func:`_interval_moves`: as much engine-on
time, and at the largest size also twice or half as much. The scheduled LP runs the engine
harder where it runs for less time, so the optimum can trade unequal times: on EUDC with the
lower bound at 0.4 (convex vehicle) it charges over steps [48, 106) instead of [48, 71) and
drives electrically until 251 instead of 188; the equal transfers on the way there are all
worse (+0.1 % and more, a ridge between the two) and TB-LP stopped 1.06 % above DP."""

INTERVAL_BUDGET = 160
"""Most scheduled LPs :func:`_improve_intervals` solves on the whole horizon without bounds."""

BOUNDED_BUDGET = 120
"""Most scheduled LPs it solves on the whole horizon with the path bounds (after MPBVP): each
of them is split at the bounds, so they cost several times as much (convex vehicle, NEDC with
the lower bound at 0.4: 40 LPs left TB-LP +0.52 % above DP, 120 leave +0.23 %)."""


def _runs(schedule: np.ndarray) -> list[tuple[int, int]]:
    """The on-intervals [start, stop) of a schedule."""
    edges = np.diff(np.concatenate(([0], schedule.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(),
                    strict=True))


def _interval_moves(current: np.ndarray, relocate: bool = False) -> list[np.ndarray]:
    """The neighbours of a schedule that :func:`_improve_intervals` tries.

    Single moves: an interval dropped, the gap to the next one filled, an end moved by
    :data:`INTERVAL_MOVES` steps outwards or inwards. Transfers: one interval grown by d steps
    at one end while another at most :data:`TRANSFER_REACH` intervals away shrinks by d' at one
    end (:data:`TRANSFER_SIZES`), so that engine-on time moves from one place to the other
    (with a start cost, the energy one interval charges more is what another then need not; a
    single move leaves that half undone). About 24 x 2 x TRANSFER_REACH transfers per
    interval. With ``relocate`` (a minimum on-time: a held interval cannot shrink below it, so
    its time cannot move away in steps) also relocations: one interval dropped whole and its
    length added at one end of another at most TRANSFER_REACH intervals away.
    """
    n = current.size
    runs = _runs(current)
    trials: list[np.ndarray] = []
    for i, (a, b) in enumerate(runs):
        drop = current.copy()
        drop[a:b] = False
        trials.append(drop)
        if i + 1 < len(runs):
            fill = current.copy()
            fill[b : runs[i + 1][0]] = True
            trials.append(fill)
        for d in INTERVAL_MOVES:
            for lo, hi in ((a - d, b), (a + d, b), (a, b + d), (a, b - d)):
                lo, hi = max(lo, 0), min(hi, n)
                moved = current.copy()
                moved[a:b] = False
                if lo < hi:
                    moved[lo:hi] = True
                trials.append(moved)
    for i, (a, b) in enumerate(runs):
        for j in range(max(i - TRANSFER_REACH, 0), min(i + TRANSFER_REACH + 1, len(runs))):
            c, e = runs[j]
            if i == j:
                continue
            for d, d_shrunk in TRANSFER_SIZES:
                if e - c <= d_shrunk:
                    continue
                for grown in ((max(a - d, 0), b), (a, min(b + d, n))):
                    for shrunk in ((c + d_shrunk, e), (c, e - d_shrunk)):
                        moved = current.copy()
                        moved[a:b] = False
                        moved[c:e] = False
                        moved[grown[0] : grown[1]] = True
                        moved[shrunk[0] : shrunk[1]] = True
                        trials.append(moved)
            if relocate:
                length = e - c
                for grown in ((max(a - length, 0), b), (a, min(b + length, n))):
                    moved = current.copy()
                    moved[c:e] = False
                    moved[grown[0] : grown[1]] = True
                    trials.append(moved)
    return trials


def _priced_change_w(current: np.ndarray, current_starts: int, moved: np.ndarray,
                     gain_w: np.ndarray, start_cost_w: float, initially_on: bool = False) -> float:
    """The priced (Lagrangian) cost of a move [W x step].

    The engine advantage (at the price) of the steps it switches on, minus that of those it
    switches off, plus the start cost of the starts it adds (``current_starts``: those of
    ``current``).
    """
    on = moved & ~current
    off = current & ~moved
    starts = engine_starts(moved, initially_on) - current_starts
    return float(np.sum(gain_w[on]) - np.sum(gain_w[off])) + starts * start_cost_w


def _improve_intervals(
    search: _Search,
    budget: int = INTERVAL_BUDGET,
    gain: Callable[[float], np.ndarray] | None = None,
    start_cost_w: float = 0.0,
    fallback_price: float = math.nan,
) -> None:
    """Local search on the engine-on intervals of the best schedule (start costs only).

    With a start cost the Lagrangian plans change by whole intervals as the price moves, so
    the best of them can be far from the optimum where the cycle has only a few starts.
    Starting from the best schedule, the moves of :func:`_interval_moves` are tried; a move is
    kept when the scheduled LP's J falls (first improvement), until no move helps or
    ``budget`` LPs are spent. With ``gain`` (the engine advantage at a price, W per step)
    the moves are tried in the order of their priced change at the best schedule's price
    (:func:`_priced_change_w`), the most promising first.
    """
    if search.best.schedule is None:
        return
    spent = 0
    improved = True
    while improved and spent < budget:
        improved = False
        current = search.best.schedule
        relocate = search.template.maps.min_on_steps > 1
        trials = [t & search.avail for t in _interval_moves(current, relocate)]
        best = search.best.solution
        price = best.energy_price if best is not None else math.nan
        if not math.isfinite(price):
            price = search.best.threshold
        if not math.isfinite(price):
            price = fallback_price
        if gain is not None and math.isfinite(price) and price > 0.0:
            gain_w = gain(price)
            initially_on = search.template.initial_engine_on
            starts = engine_starts(current, initially_on)
            change = [_priced_change_w(current, starts, t, gain_w, start_cost_w, initially_on)
                      for t in trials]
            order = np.argsort(np.asarray(change), kind='stable')
            trials = [trials[i] for i in order]
        for schedule in trials:
            if spent >= budget:
                break
            before = search.best.objective
            key = np.packbits(schedule & search.avail).tobytes()
            if key in search.seen:
                continue
            search.evaluate(schedule, search.best.threshold)
            spent += 1
            if search.best.objective < before - 1e-9 * abs(before):
                improved = True
                break


def _van_der_corput(index: np.ndarray) -> np.ndarray:
    """Radical inverse in base 2 of each index: a low-discrepancy order of 0..n-1."""
    out = np.zeros(index.size)
    value = index.astype(np.int64).copy()
    weight = 0.5
    while np.any(value):
        out += weight * (value & 1)
        value >>= 1
        weight *= 0.5
    return out


def _tpbvp(
    run: _Run,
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
    search = _Search(run, scheduled(maps, maps.engine_available, **common), segment)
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
        schedule, threshold = _paper_rule(search, b_rlx, opts.threshold_tol)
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
            _lagrangian_rule(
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
        schedule, threshold = _price_rule(search, advantage, start, opts.threshold_tol, max_price)
        if stateful and segment == (0, run.steps):
            # the whole horizon; MPBVP parts: after the polish
            _improve_intervals(search, gain=gain, start_cost_w=start_cost_w)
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
    run = _Run(backend=backend, options=opts, deadline=deadline, price_hint=price_hint,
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
                search = _Search(run, problem, (0, maps.steps))
                search.seen[np.packbits(schedule & search.avail).tobytes()] = (polished, rec)
                search.best.offer(polished, rec, math.nan, schedule)
                if whole:  # the whole horizon's schedule, searched without the bounds
                    search.evaluate(whole[0][1], math.nan)
                tables, offset = run.advantage_tables(maps)
                rows = slice(offset, offset + maps.steps)
                _improve_intervals(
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
