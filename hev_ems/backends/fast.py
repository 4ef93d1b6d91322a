"""Special-purpose exact solver for TB-LP's LPs (relaxed LP, Eq. 32; scheduled LP, Eq. 37).

These LPs have one state, the battery energy, constrained only at both ends (path bounds are
handled by splitting, :mod:`hev_ems.segments`). Pricing the final-energy condition with a
multiplier lambda separates them into N small LPs whose optima lie on a few candidate vertices
(:mod:`hev_ems.stepopt`). For each step the lower envelope of the candidates' costs
c + lambda P_i over lambda in [0, k_eps] is computed once per engine mode; the total battery use
S(lambda) is then a decreasing step function whose jumps are the envelopes' breakpoints. Sorting
all breakpoints gives the exact lambda* where S crosses the required use, and mixing the one step
that switches there meets the final energy exactly. By LP duality this is the LP optimum (the
same as HiGHS's, up to degenerate ties), not an approximation. Where even lambda = k_eps leaves the
target unreached the terminal slack absorbs the rest; where lambda = 0 leaves energy unused, it is
dissipated (Eq. 13 is an inequality), as the LP allows.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from hev_ems.errors import SolverError
from hev_ems.model import StepMaps, internal_battery_power_w, motor_electric_power_w, transmitted_w
from hev_ems.problems import EnergyProblem, Kind
from hev_ems.segments import split_at_violations
from hev_ems.solution import LpSolution, SolveStatus
from hev_ems.stepopt import Candidates, EngineMode, candidates

PATH_TOLERANCE_J = 1e-6
"""Violations of the path bounds up to this size are accepted [J]."""


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class _Envelope:
    """Lower envelope of one mode's candidates over lambda in [0, k_eps], for every step.

    Attributes:
        cands: the candidates, (N, C).
        feasible: whether the step has any operating point, (N,) (the relaxed LP allows no
            request slack, Eq. 32).
        base: candidate optimal just above lambda = 0, (N,).
        event_price: lambda at which the step switches to ``event_cand``, (N, C), inf if unused.
        event_cand: candidate index after each switch, (N, C).
        event_prev: candidate index before each switch, (N, C).
    """

    cands: Candidates
    feasible: np.ndarray
    base: np.ndarray
    event_price: np.ndarray
    event_cand: np.ndarray
    event_prev: np.ndarray


def _envelope(cands: Candidates, max_price: float, allow_slack: bool) -> _Envelope:
    a = cands.cost_w if allow_slack else np.where(cands.slack_power_w > 0.0, np.inf, cands.cost_w)
    b = cands.internal_power_w
    n, c = a.shape
    finite = np.isfinite(a)
    a_c = a[:, :, None]
    a_d = a[:, None, :]
    b_c = b[:, :, None]
    b_d = b[:, None, :]
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        ratio = (a_d - a_c) / (b_c - b_d)  # c beats d for lambda <= ratio if b_c > b_d
    fin_d = finite[:, None, :]
    upper = np.where((b_d < b_c) & fin_d, ratio, np.inf).min(axis=2)
    lower = np.where((b_d > b_c) & fin_d, ratio, -np.inf).max(axis=2)
    idx = np.arange(c)
    same = (b_d == b_c) & fin_d & ~np.eye(c, dtype=bool)[None, :, :]
    beaten = same & ((a_d < a_c) | ((a_d == a_c) & (idx[None, None, :] < idx[None, :, None])))
    lo = np.maximum(lower, 0.0)
    hi = np.minimum(upper, max_price)
    active = finite & ~beaten.any(axis=2) & (lo < hi)
    # Sort each step's active candidates by P_i descending: the order lambda visits them.
    key = np.where(active, -b, np.inf)
    order = np.argsort(key, axis=1, kind='stable')
    count = active.sum(axis=1)
    rows = np.arange(n)[:, None]
    sorted_lo = lo[rows, order]
    position = np.arange(c)[None, :]
    is_event = (position >= 1) & (position < count[:, None])
    event_price = np.where(is_event, sorted_lo, np.inf)
    prev = np.concatenate([order[:, :1], order[:, :-1]], axis=1)
    return _Envelope(
        cands=cands,
        feasible=count > 0,
        base=order[:, 0],
        event_price=event_price,
        event_cand=order,
        event_prev=prev,
    )


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class _Tables:
    maps: StepMaps
    penalty: float
    modes: dict[EngineMode, _Envelope]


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
        modes = {
            mode: _envelope(
                candidates(root, mode, penalty),
                penalty,
                allow_slack=mode is not EngineMode.RELAXED,
            )
            for mode in EngineMode
        }
        tables = _Tables(maps=root, penalty=penalty, modes=modes)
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
        if problem.kind is Kind.RELAXED:
            modes = np.full(n, int(EngineMode.RELAXED))
        else:
            modes = np.where(
                np.asarray(problem.schedule, dtype=bool), int(EngineMode.ON), int(EngineMode.OFF)
            )
        tables, offset = self._tables(maps, problem.slack_penalty)
        if not _feasible(tables, offset, modes):
            return LpSolution(
                status=SolveStatus.INFEASIBLE,
                objective=math.nan,
                values={},
                solve_time_s=time.perf_counter() - started,
                iterations=0,
                backend=self.name,
            )
        if not problem.has_path_bounds:
            values, objective, price, events = _two_point(
                tables, offset, maps, modes, problem.initial_energy_j, problem.target_energy_j
            )
        else:
            parts: list[dict[str, np.ndarray]] = []

            def solve_part(
                start: int, stop: int, e0: float, e1: float
            ) -> tuple[tuple[dict[str, np.ndarray], float, int], np.ndarray]:
                vals, obj, _, ev = _two_point(
                    tables, offset + start, maps.window(start, stop), modes[start:stop], e0, e1
                )
                return (vals, obj, ev), vals['battery_energy_j']

            segments, _ = split_at_violations(
                solve_part,
                n,
                problem.initial_energy_j,
                problem.target_energy_j,
                problem.min_energy_j,
                problem.max_energy_j,
                PATH_TOLERANCE_J,
            )
            parts = [seg.result[0] for seg in segments]
            objective = sum(seg.result[1] for seg in segments)
            events = sum(seg.result[2] for seg in segments)
            values = _concatenate(parts)
            price = math.nan
        return LpSolution(
            status=SolveStatus.OPTIMAL,
            objective=objective,
            values=values,
            solve_time_s=time.perf_counter() - started,
            iterations=events,
            backend=self.name,
            energy_price=price,
        )


def _feasible(tables: _Tables, offset: int, modes: np.ndarray) -> bool:
    """Whether every step has an operating point in its mode."""
    rows = slice(offset, offset + modes.size)
    return all(
        bool(env.feasible[rows][modes == int(mode)].all()) for mode, env in tables.modes.items()
    )


def _concatenate(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name in parts[0]:
        if name == 'battery_energy_j':
            out[name] = np.concatenate([parts[0][name][:1]] + [p[name][1:] for p in parts])
        elif name == 'terminal_slack_j':
            out[name] = np.array([parts[-1][name][0]])
        else:
            out[name] = np.concatenate([p[name] for p in parts])
    return out


def _two_point(
    tables: _Tables,
    offset: int,
    maps: StepMaps,
    modes: np.ndarray,
    initial_energy_j: float,
    target_energy_j: float,
) -> tuple[dict[str, np.ndarray], float, float, int]:
    """Solve one two-point problem exactly; returns values, objective, lambda*, event count."""
    n = maps.steps
    dt = maps.time_step_s
    sl = slice(offset, offset + n)
    envs = tables.modes
    rows = np.arange(n)
    # Per-step arrays of the selected mode.
    base = np.empty(n, dtype=np.int64)
    ev_price = np.empty((n, envs[EngineMode.OFF].event_price.shape[1]))
    ev_cand = np.empty_like(ev_price, dtype=np.int64)
    ev_prev = np.empty_like(ev_price, dtype=np.int64)
    a = np.empty((n, ev_price.shape[1]))
    b = np.empty_like(a)
    for mode, env in envs.items():
        sel = modes == int(mode)
        if not sel.any():
            continue
        base[sel] = env.base[sl][sel]
        ev_price[sel] = env.event_price[sl][sel]
        ev_cand[sel] = env.event_cand[sl][sel]
        ev_prev[sel] = env.event_prev[sl][sel]
        a[sel] = env.cands.cost_w[sl][sel]
        b[sel] = env.cands.internal_power_w[sl][sel]
    required = (initial_energy_j - target_energy_j) / dt  # sum of P_i that meets the target
    use0 = float(np.sum(b[rows, base]))
    choice = base.copy()
    mix_step = -1
    mix_cand = -1
    theta = 0.0
    waste = 0.0
    terminal_slack = 0.0
    events = 0
    if use0 <= required:
        price = 0.0
        waste = required - use0
    else:
        flat = np.flatnonzero(np.isfinite(ev_price.ravel()))
        step_of = flat // ev_price.shape[1]
        price_of = ev_price.ravel()[flat]
        cand_of = ev_cand.ravel()[flat]
        prev_of = ev_prev.ravel()[flat]
        order = np.argsort(price_of, kind='stable')
        step_of, price_of, cand_of, prev_of = (
            step_of[order],
            price_of[order],
            cand_of[order],
            prev_of[order],
        )
        delta = b[step_of, cand_of] - b[step_of, prev_of]
        use = use0 + np.cumsum(delta)
        crossing = np.flatnonzero(use <= required)
        if crossing.size == 0:
            applied = step_of.size
            price = tables.penalty
            terminal_slack = (float(use[-1]) if use.size else use0) - required
        else:
            applied = int(crossing[0])
            price = float(price_of[applied])
        events = applied
        if applied:
            last = np.full(n, -1, dtype=np.int64)
            np.maximum.at(last, step_of[:applied], np.arange(applied))
            hit = last >= 0
            choice[hit] = cand_of[last[hit]]
        if crossing.size:
            before = use0 if applied == 0 else float(use[applied - 1])
            after = float(use[applied])
            mix_step = int(step_of[applied])
            mix_cand = int(cand_of[applied])
            theta = (before - required) / (before - after) if before > after else 1.0
    values = _lift(maps, tables, sl, modes, choice)
    if mix_step >= 0 and theta > 0.0:
        other = choice.copy()
        other[mix_step] = mix_cand
        alt = _lift(maps, tables, sl, modes, other)
        for name in values:
            values[name][mix_step] = (1.0 - theta) * values[name][mix_step] + theta * alt[name][
                mix_step
            ]
    if waste > 0.0:
        values['internal_power_w'] = values['internal_power_w'] + waste / n
    energy = initial_energy_j - np.concatenate(([0.0], np.cumsum(values['internal_power_w'] * dt)))
    values['battery_energy_j'] = energy
    values['terminal_slack_j'] = np.array([max(target_energy_j - energy[-1], 0.0)])
    del terminal_slack  # recomputed from the trajectory above
    objective = float(
        np.sum(values['fuel_power_w'] + tables.penalty * values['slack_power_w']) * dt
        + tables.penalty * values['terminal_slack_j'][0]
    )
    return values, objective, price, events


def _lift(
    maps: StepMaps, tables: _Tables, sl: slice, modes: np.ndarray, choice: np.ndarray
) -> dict[str, np.ndarray]:
    """Every LP variable of the chosen candidates, with the relaxations tight."""
    n = maps.steps
    rows = np.arange(n)
    p_e = np.empty(n)
    p_m = np.empty(n)
    eps = np.empty(n)
    fuel = np.empty(n)
    for mode, env in tables.modes.items():
        sel = modes == int(mode)
        if not sel.any():
            continue
        c = env.cands
        idx = choice[sel]
        r = rows[sel] + sl.start
        p_e[sel] = c.engine_power_w[r, idx]
        p_m[sel] = c.motor_power_w[r, idx]
        eps[sel] = c.slack_power_w[r, idx]
        fuel[sel] = c.fuel_power_w[r, idx]
    on = np.where(
        modes == int(EngineMode.RELAXED),
        np.divide(
            p_e, maps.engine_max_power_w, out=np.zeros(n), where=maps.engine_max_power_w > 0
        ),
        (modes == int(EngineMode.ON)).astype(float),
    )
    p_e_gb = transmitted_w(p_e, maps.gearbox_efficiency)
    p_m_gb = transmitted_w(p_m, maps.motor_gear_efficiency)
    p_dc = motor_electric_power_w(maps, p_m)
    p_b = p_dc + maps.auxiliary_power_w
    p_p = p_e_gb + p_m_gb
    return {
        'fuel_power_w': fuel,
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
        'slack_power_w': eps,
    }
