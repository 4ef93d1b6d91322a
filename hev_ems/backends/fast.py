"""Special-purpose exact solver for TB-LP's LPs (relaxed LP, Eq. 32; scheduled LP, Eq. 37).

These LPs have one state, the battery energy, constrained only at both ends (path bounds are
handled by splitting, :mod:`hev_ems.segments`). Pricing the final-energy condition with a
multiplier lambda separates them into N small LPs whose optima lie on a few candidate vertices
(:mod:`hev_ems.stepopt`). For each step the lower envelope of the candidates' costs
c + lambda P_i over lambda in [0, k_T] (k_T: the terminal slack's weight) is computed once per
cycle and engine mode (a few vectorised gift-wrapping passes,
:func:`~hev_ems.stepopt.price_envelope`; a mode's tables are built when a problem first needs
it); the total battery use S(lambda) is then a decreasing step function whose jumps are the
envelopes' breakpoints. Sorting all breakpoints gives the exact lambda* where S crosses the
required use, and mixing the one step that switches there meets the final energy exactly. By LP
duality this is the LP optimum (the same as HiGHS's, up to degenerate ties), not an
approximation. Where even lambda = k_T leaves the target unreached the terminal
slack absorbs the rest. With the default final condition E_N >= target the price never falls
below the tie-break delta (:data:`~hev_ems.problems.TIE_BREAK_PRICE`): where that leaves more
energy than the target, the battery ends above it, every relation tight. Only the paper's
exact condition (or an inner split point) can ask for less energy than the cheapest tight plan
leaves; then the rest is dissipated (Eq. 13 is an inequality), as the LP allows, and the plant
check (:mod:`hev_ems.powertrain.plant_check`) tells whether braking can realise it.

Path bounds: the splitting (:func:`~hev_ems.segments.split_at_violations`) is exact when every
split point is met and the battery keeps its bounds at every step, the last included. The joined
trajectory is integrated again from E_0 and checked; a problem where a split point would need
slack (a shortfall at a bound, i.e. a schedule or window that cannot keep the bounds) is handed
to HiGHS, so both backends return the same status and optimum on every problem.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from hev_ems.errors import SolverError
from hev_ems.powertrain.model import (
    StepMaps,
    battery_energy_j,
    internal_battery_power_w,
    max_internal_power_w,
    motor_electric_power_w,
    transmitted_w,
)
from hev_ems.problems import (
    STEP_VARIABLES,
    TERMINAL_SLACK_WEIGHT,
    TIE_BREAK_PRICE,
    EnergyProblem,
    FinalEnergy,
    Formulation,
    Kind,
)
from hev_ems.segments import Segment, join_parts, split_at_violations
from hev_ems.solution import LpSolution, SolveStatus
from hev_ems.stepopt import (
    EngineMode,
    candidates,
    envelope,
    relaxed_engine_on,
)

PATH_TOLERANCE_J = 1e-6
"""Violations of the path bounds up to this size are accepted [J], plus
:data:`PATH_TOLERANCE_REL` of the bounds' magnitude (round-off of the energy integration)."""

PATH_TOLERANCE_REL = 1e-9
"""Far tighter than any physical violation, so that a path that really leaves its bounds goes to
HiGHS (:func:`_joined`). Below HiGHS's own feasibility tolerance (1e-7, on its scaled model) the
two can still differ: a battery at its bound at standstill drained by a 1e-7 W load is
infeasible for HiGHS and feasible within round-off here."""


def path_tolerance_j(problem: EnergyProblem) -> float:
    """The accepted violation of the path bounds of a problem [J]."""
    scale = max(abs(problem.min_energy_j) if math.isfinite(problem.min_energy_j) else 0.0,
                abs(problem.max_energy_j) if math.isfinite(problem.max_energy_j) else 0.0,
                abs(problem.initial_energy_j))
    return PATH_TOLERANCE_J + PATH_TOLERANCE_REL * scale


LP_FIELDS = STEP_VARIABLES
"""The per-step LP variables, in the order of the tables' first axis."""

_INTERNAL = LP_FIELDS.index('internal_power_w')
_MOTOR = LP_FIELDS.index('motor_power_w')


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class _ModeTable:
    """Per-step envelopes with every LP variable at their vertices, for one mode or stacked.

    For one mode the arrays are (N, W); stacked, a mode axis of size 3 comes first (after the
    field axis of ``values``), so one fancy index ``[modes, rows]`` selects each step's mode.

    Attributes:
        feasible: whether the step has any operating point, (N,) (the relaxed LP allows no
            request slack, Eq. 32).
        event_price: lambda at which the step moves to each vertex, (N, W), inf if never.
        event_use: change of P_i at that move, (N, W) [W] (< 0; 0 where no move).
        values: :data:`LP_FIELDS` at each vertex with the relaxations tight, (F, N, W).
    """

    feasible: np.ndarray
    event_price: np.ndarray
    event_use: np.ndarray
    values: np.ndarray

    @property
    def width(self) -> int:
        """Number of vertex columns W."""
        return int(self.event_price.shape[-1])


def _mode_tables(maps: StepMaps, penalty: float) -> _ModeTable:
    """The three modes' tables, stacked, built in one pass over all of them.

    numpy's cost per call dominates an online horizon's small tables. Each mode's envelope
    (shared with TB-LP's price rule) is padded to the widest by repeating its last vertex at
    an infinite price, so its padding moves no energy.
    """
    n = maps.steps
    envs = [envelope(maps, mode, penalty) for mode in EngineMode]
    widths = [env.vertex.shape[1] for env in envs]
    rows = np.arange(n)[:, None]
    picked: dict[str, list[np.ndarray]] = {name: [] for name in _PICKED}
    on = []
    for mode, env in zip(EngineMode, envs, strict=True):
        cands = candidates(maps, mode, penalty)
        for name in _PICKED:
            picked[name].append(getattr(cands, name)[rows, env.vertex])
        if mode is EngineMode.RELAXED:
            on.append(relaxed_engine_on(maps, picked['engine_power_w'][-1]))
        else:
            on.append(np.full(env.vertex.shape, float(mode is EngineMode.ON)))
    # One lift over the modes' vertices side by side, then each mode into its padded slot.
    flat = _lift(maps, np.concatenate(on, axis=1),
                 **{name: np.concatenate(parts, axis=1) for name, parts in picked.items()})
    width = max(widths)
    shape = (len(envs), n, width)
    price = np.full(shape, np.inf)
    values = np.empty((len(LP_FIELDS),) + shape)
    first = 0
    for k, (env, w) in enumerate(zip(envs, widths, strict=True)):
        price[k, :, :w] = env.event_price
        values[:, k, :, :w] = flat[:, :, first:first + w]
        values[:, k, :, w:] = flat[:, :, first + w - 1:first + w]
        first += w
    internal = values[_INTERNAL]
    use = np.diff(internal, axis=-1, prepend=internal[..., :1])
    return _ModeTable(feasible=np.stack([env.count > 0 for env in envs]), event_price=price,
                      event_use=use, values=values)


_PICKED = ('engine_power_w', 'motor_power_w', 'fuel_power_w', 'slack_power_w')
"""The candidates' fields that :func:`_lift` completes into every LP variable."""


def _lift(
    maps: StepMaps,
    engine_on: np.ndarray,
    *,
    engine_power_w: np.ndarray,
    motor_power_w: np.ndarray,
    fuel_power_w: np.ndarray,
    slack_power_w: np.ndarray,
) -> np.ndarray:
    """Every LP variable of (N, W) operating points, relaxations tight: (F, N, W)."""
    p_e = engine_power_w
    p_m = motor_power_w
    on = engine_on
    p_e_gb = transmitted_w(p_e, maps.gearbox_efficiency)
    p_m_gb = transmitted_w(p_m, maps.motor_gear_efficiency)
    p_dc = motor_electric_power_w(maps, p_m.T).T  # the maps are (N,): steps last to broadcast
    p_b = p_dc + maps.auxiliary_power_w
    p_p = p_e_gb + p_m_gb
    columns = {
        'fuel_power_w': fuel_power_w,
        'engine_power_w': p_e,
        'engine_on': on,
        'engine_gearbox_w': p_e_gb,
        'motor_power_w': p_m,
        'motor_gear_w': p_m_gb,
        'motor_electric_w': p_dc,
        'battery_power_w': p_b,
        'internal_power_w': internal_battery_power_w(maps, p_b),
        'powertrain_power_w': p_p,
        'final_drive_power_w': transmitted_w(p_p, maps.final_drive_efficiency),
        'slack_power_w': slack_power_w,
    }
    return np.stack([columns[name] for name in LP_FIELDS])


@dataclass(eq=False)
class _Tables:
    """Per-step tables of one cycle (the root maps) and k_eps, built on first use."""

    maps: StepMaps
    penalty: float
    stack: _ModeTable | None = None

    def require(self) -> _ModeTable:
        """The stacked tables of the three modes."""
        if self.stack is None:
            self.stack = _mode_tables(self.maps, self.penalty)
        return self.stack


@dataclass
class FastBackend:
    """Exact solver for the relaxed and scheduled LPs (not the MILP).

    Attributes:
        cache_size: how many cycles' per-step tables to keep.
    """

    name = 'fast'
    cache_size: int = 4
    _cache: list[_Tables] = field(default_factory=list, repr=False)

    def _tables(self, maps: StepMaps, penalty: float) -> tuple[_Tables, int]:
        root, offset = maps.origin if maps.origin is not None else (maps, 0)
        for tables in self._cache:
            if tables.maps is root and tables.penalty == penalty:
                return tables, offset
        tables = _Tables(maps=root, penalty=penalty)
        self._cache.insert(0, tables)
        del self._cache[self.cache_size :]
        return tables, offset

    def solve(self, problem: EnergyProblem, *, time_limit_s: float | None = None) -> LpSolution:
        """Solve a relaxed or scheduled LP exactly; path bounds by splitting.

        Raises:
            SolverError: the problem is a MILP.
        """
        del time_limit_s  # the solve is a fixed amount of work
        if problem.kind is Kind.MILP:
            raise SolverError(
                'the fast backend solves the LPs of TB-LP only; use highs for the MILP'
            )
        started = time.perf_counter()
        maps = problem.maps
        n = maps.steps
        if (problem.kind is Kind.RELAXED and problem.formulation is Formulation.BIG_M
                and maps.fuel_segment_slope is not None):
            # Eqs. (30)-(31) draw the line to full load, not the hull of a convex map's
            # best point: not the relaxation the tables hold.
            return self._exact(problem, started)
        tables, offset = self._tables(maps, problem.slack_penalty)
        if problem.kind is Kind.RELAXED:
            modes = np.full(n, int(EngineMode.RELAXED))
            stack = tables.require()
        else:
            modes = np.where(
                np.asarray(problem.schedule, dtype=bool), int(EngineMode.ON), int(EngineMode.OFF)
            )
            stack = tables.require()
        if not stack.feasible[modes, np.arange(offset, offset + n)].all():
            return LpSolution(
                status=SolveStatus.INFEASIBLE,
                objective=math.nan,
                values={},
                solve_time_s=time.perf_counter() - started,
                iterations=0,
                backend=self.name,
            )
        try:
            return self._solve_stack(problem, stack, tables.penalty, offset, modes, started)
        except _DissipationExceededError:
            return self._exact(problem, started)

    def _solve_stack(self, problem: EnergyProblem, stack: _ModeTable, penalty: float,
                     offset: int, modes: np.ndarray, started: float) -> LpSolution:
        """Solve on the cycle's tables (``solve`` after its checks).

        Raises:
            _DissipationExceededError: a part cannot throw away the energy it must (HiGHS decides).
        """
        maps = problem.maps
        n = maps.steps
        if problem.terminal_price is not None:
            priced = self._priced(problem, stack, penalty, offset, modes)
            if priced is None:
                return self._exact(problem, started)
            values, objective, events = priced
            return LpSolution(
                status=SolveStatus.OPTIMAL,
                objective=objective,
                values=values,
                solve_time_s=time.perf_counter() - started,
                iterations=events,
                backend=self.name,
                energy_price=problem.terminal_price,
            )
        at_least = problem.final_energy is FinalEnergy.AT_LEAST
        if not problem.has_path_bounds:
            values, objective, price, events = _two_point(
                stack,
                penalty,
                offset,
                maps,
                modes,
                problem.initial_energy_j,
                problem.target_energy_j,
                TERMINAL_SLACK_WEIGHT,
                at_least=at_least,
            )
        else:

            def solve_part(
                start: int, stop: int, e0: float, e1: float
            ) -> tuple[tuple[dict[str, np.ndarray], float, int], np.ndarray]:
                # A split point is a hard path bound in the LP: a shortfall there costs as much
                # as unmet request, so the part meets it wherever the request allows; only the
                # last part ends at the (soft) target.
                last = stop == n
                vals, obj, _, ev = _two_point(
                    stack,
                    penalty,
                    offset + start,
                    maps.window(start, stop),
                    modes[start:stop],
                    e0,
                    e1,
                    TERMINAL_SLACK_WEIGHT if last else 1.0,
                    at_least=at_least and last,
                    tie_break=TIE_BREAK_PRICE if last else 0.0,
                )
                return (vals, obj, ev), vals['battery_energy_j']

            segments, _ = split_at_violations(
                solve_part,
                n,
                problem.initial_energy_j,
                problem.target_energy_j,
                problem.min_energy_j,
                problem.max_energy_j,
                path_tolerance_j(problem),
            )
            joined = _joined(segments, problem)
            if joined is None:
                return self._exact(problem, started)
            values = joined
            objective = sum(seg.result[1] for seg in segments)
            events = sum(seg.result[2] for seg in segments)
            price = math.nan
        return LpSolution(
            status=SolveStatus.OPTIMAL,
            objective=objective + problem.start_cost_j(),
            values=values,
            solve_time_s=time.perf_counter() - started,
            iterations=events,
            backend=self.name,
            energy_price=price,
        )

    def _priced(
        self,
        problem: EnergyProblem,
        stack: _ModeTable,
        penalty: float,
        offset: int,
        modes: np.ndarray,
    ) -> tuple[dict[str, np.ndarray], float, int] | None:
        """The economic terminal condition: values, objective, event count (None: HiGHS).

        Without path bounds every step runs its envelope's vertex at lambda. With them the
        horizon is split as for a target (the parts before a split point end at the bound,
        the last part is priced); where the priced end itself leaves [E_min, E_max], the
        objective V(E_N) - lambda E_N is convex in E_N, so the optimum ends at that bound:
        solved as the problem with that target.
        """
        maps = problem.maps
        n = maps.steps
        # lambda plus the tie-break delta: the reward of a joule left, as in the LP's cost
        price = float(problem.terminal_price) + TIE_BREAK_PRICE  # type: ignore[arg-type]

        def solve_part(
            start: int, stop: int, e0: float, e1: float
        ) -> tuple[tuple[dict[str, np.ndarray], float, int], np.ndarray]:
            window = maps.window(start, stop)
            if stop == n:
                vals, obj, ev = _priced_part(
                    stack, penalty, offset + start, window, modes[start:stop], e0, price
                )
            else:
                vals, obj, _, ev = _two_point(
                    stack, penalty, offset + start, window, modes[start:stop], e0, e1, 1.0,
                    tie_break=0.0,
                )
            return (vals, obj, ev), vals['battery_energy_j']

        e0 = problem.initial_energy_j
        if not problem.has_path_bounds:
            (values, objective, events), _ = solve_part(0, n, e0, e0)
            return values, objective, events
        tolerance = path_tolerance_j(problem)
        segments, _ = split_at_violations(
            solve_part, n, e0, e0, problem.min_energy_j, problem.max_energy_j, tolerance
        )
        low, high = problem.min_energy_j, problem.max_energy_j
        end = float(segments[-1].result[0]['battery_energy_j'][-1])
        if low - tolerance <= end <= high + tolerance:
            joined = _joined(segments, problem)
            if joined is None:
                return None  # a split point needs slack: HiGHS decides
            objective = sum(seg.result[1] for seg in segments)
            return joined, objective, sum(seg.result[2] for seg in segments)
        bound = low if end < low else high
        sol = self.solve(replace(problem, terminal_price=None, target_energy_j=bound, _lp=[]))
        if not sol.has_solution:
            return None
        values = dict(sol.values)
        lam = float(problem.terminal_price)  # type: ignore[arg-type]
        objective = sol.objective - lam * float(values['battery_energy_j'][-1])
        return values, objective, sol.iterations

    def _exact(self, problem: EnergyProblem, started: float) -> LpSolution:
        """Solve with HiGHS where splitting cannot be exact (a split point needs slack)."""
        from hev_ems.backends.highs import HighsBackend  # only for these rare problems

        sol = HighsBackend().solve(problem)
        return replace(sol, solve_time_s=time.perf_counter() - started, backend=self.name)


def _priced_part(
    stack: _ModeTable,
    penalty: float,
    offset: int,
    maps: StepMaps,
    modes: np.ndarray,
    initial_energy_j: float,
    price: float,
) -> tuple[dict[str, np.ndarray], float, int]:
    """Every step at its optimum for the price lambda: values, objective, event count.

    min sum (P_f + k_eps eps) Ts - lambda E_N = sum (P_f + k_eps eps + lambda P_i) Ts - lambda E_0
    separates by step; the step's envelope vertex at lambda is its optimum (at a breakpoint
    either neighbour is; the one keeping more energy is taken).
    """
    n = maps.steps
    dt = maps.time_step_s
    rows = np.arange(offset, offset + n)
    choice = np.sum(stack.event_price[modes, rows] <= price, axis=1)
    table = stack.values[:, modes, rows, choice]
    values = dict(zip(LP_FIELDS, table, strict=True))
    energy = battery_energy_j(initial_energy_j, values['internal_power_w'], dt)
    values['battery_energy_j'] = energy
    values['terminal_slack_j'] = np.zeros(1)
    objective = float(
        np.sum(values['fuel_power_w'] + penalty * values['slack_power_w']) * dt
        - price * energy[-1]
    )
    return values, objective, int(np.sum(choice))



def _joined(segments: list[Segment[Any]], problem: EnergyProblem) -> dict[str, np.ndarray] | None:
    """The parts joined into one trajectory, or None where that is not the LP optimum.

    The parts' P_i are integrated again from E_0, so the trajectory satisfies Eq. (24) by
    construction; it is the optimum only if every split point was met (no shortfall in an inner
    part) and the battery keeps its bounds at every step, the last one included.
    """
    parts = [seg.result[0] for seg in segments]
    inner_shortfall = sum(float(p['terminal_slack_j'][0]) for p in parts[:-1])
    tolerance = path_tolerance_j(problem)
    if inner_shortfall > tolerance:
        return None
    values = join_parts(parts)
    dt = problem.maps.time_step_s
    energy = battery_energy_j(problem.initial_energy_j, values['internal_power_w'], dt)
    path = energy[1:]
    if (np.any(path < problem.min_energy_j - tolerance)
            or np.any(path > problem.max_energy_j + tolerance)):
        return None
    values['battery_energy_j'] = energy
    values['terminal_slack_j'] = np.array([float(parts[-1]['terminal_slack_j'][0])])
    return values


class _DissipationExceededError(Exception):
    """A part must throw away more energy than its steps can brake away: HiGHS decides."""


def _dissipation_w(maps: StepMaps, table: np.ndarray, waste_w: float) -> np.ndarray:
    """Where a part must throw away ``waste_w`` x Ts of battery energy: extra P_i per step [W].

    The plant throws energy away by braking: a regenerating motor recovers less and the brakes
    take the rest. So the waste goes to the regenerating steps first, in proportion to what
    each can give up (down to no regeneration); the rest to every step in proportion to what
    is left up to :func:`~hev_ems.powertrain.model.max_internal_power_w` (the motor driving
    against the brakes), the bound on P_i of the LPs.

    Raises:
        _DissipationExceededError: the steps cannot throw that much away (e.g. the paper's exact
            E_N = target below what the drive regenerates); the LP then has no solution that
            meets the target, and HiGHS reports it.
    """
    motor = table[_MOTOR]
    internal = table[_INTERNAL]
    idle = np.zeros_like(motor)  # P_i with the motor at P_m = 0 (Eqs. 6, 11, 12)
    idle_internal = internal_battery_power_w(
        maps, motor_electric_power_w(maps, idle) + maps.auxiliary_power_w)
    room = np.where(motor < 0.0, np.maximum(idle_internal - internal, 0.0), 0.0)
    total = float(np.sum(room))
    if total >= waste_w:
        return room * (waste_w / total)
    more = np.maximum(max_internal_power_w(maps) - internal - room, 0.0)
    rest = waste_w - total
    more_total = float(np.sum(more))
    if more_total < rest * (1.0 + 1e-12):
        raise _DissipationExceededError
    return room + more * (rest / more_total)


def _two_point(
    stack: _ModeTable,
    penalty: float,
    offset: int,
    maps: StepMaps,
    modes: np.ndarray,
    initial_energy_j: float,
    target_energy_j: float,
    terminal_weight: float,
    *,
    at_least: bool = False,
    tie_break: float = TIE_BREAK_PRICE,
) -> tuple[dict[str, np.ndarray], float, float, int]:
    """Solve one two-point problem exactly; returns values, objective, lambda*, event count.

    The final-energy shortfall costs ``terminal_weight`` x k_eps per joule, which caps lambda.
    With ``at_least`` the final condition is E_N >= target: lambda* >= ``tie_break`` (the
    objective's reward per joule left, delta), and a surplus stays in the battery. Otherwise
    E_N = target: a surplus that no tight plan can use is dissipated.
    """
    max_price = penalty * terminal_weight
    n = maps.steps
    dt = maps.time_step_s
    rows = np.arange(offset, offset + n)
    required = (initial_energy_j - target_energy_j) / dt  # sum of P_i that meets the target
    use0 = float(np.sum(stack.values[_INTERNAL, modes, rows, 0]))
    choice = np.zeros(n, dtype=np.int64)
    mix_step = -1
    mix_column = -1
    theta = 0.0
    waste = 0.0
    events = 0
    ev_price = stack.event_price[modes, rows].ravel()
    width = stack.width
    flat = np.flatnonzero(ev_price <= max_price)
    flat = flat[np.argsort(ev_price[flat], kind='stable')]  # ties keep each step's order
    use = use0 + np.cumsum(stack.event_use[modes, rows].ravel()[flat])  # decreasing
    # With E_N >= target every move the price delta makes is taken, wherever that ends.
    free = int(np.searchsorted(ev_price[flat], tie_break, side='right')) if at_least else 0
    if at_least and (free == 0 and use0 <= required or free and use[free - 1] <= required):
        price = tie_break
        events = free
        if free:
            choice = np.bincount(flat[:free] // width, minlength=n)
    elif use0 <= required:
        price = 0.0
        waste = required - use0
    else:
        applied = int(np.searchsorted(-use, -required, side='left'))  # first use <= required
        if applied == flat.size:
            # even lambda = k_T leaves the target unmet: the terminal slack takes the rest
            price = max_price
        else:
            price = float(ev_price[flat[applied]])
        events = applied
        if applied:
            choice = np.bincount(flat[:applied] // width, minlength=n)
        if applied < flat.size:
            before = use0 if applied == 0 else float(use[applied - 1])
            after = float(use[applied])
            mix_step, mix_column = divmod(int(flat[applied]), width)
            theta = (before - required) / (before - after) if before > after else 1.0
    table = stack.values[:, modes, rows, choice]  # (F, n)
    if mix_step >= 0 and theta > 0.0:
        alt = stack.values[:, modes[mix_step], rows[mix_step], mix_column]
        table[:, mix_step] = (1.0 - theta) * table[:, mix_step] + theta * alt
    if waste > 0.0:
        table[_INTERNAL] += _dissipation_w(maps, table, waste)
    values = dict(zip(LP_FIELDS, table, strict=True))
    energy = battery_energy_j(initial_energy_j, values['internal_power_w'], dt)
    values['battery_energy_j'] = energy
    values['terminal_slack_j'] = np.array([max(target_energy_j - energy[-1], 0.0)])
    objective = float(
        np.sum(values['fuel_power_w'] + penalty * values['slack_power_w']) * dt
        + max_price * values['terminal_slack_j'][0]
        - tie_break * energy[-1]
    )
    return values, objective, price, events
