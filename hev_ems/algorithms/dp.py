"""Deterministic dynamic programming on the exact (non-relaxed) model: a reference beside TB-LP.

State: the battery energy E_b on a uniform grid. Controls: engine on/off and motor power P_m.
Because the model does not depend on E_b, a step's controls are fixed by the battery-energy
change alone: a next-state energy gives the internal battery power P_i = (E_b[k] - E_b[k+1]) /
Ts (Eq. 24), inverting Eqs. (12), (11) and (6) gives P_m, and the engine covers the rest of the
request within [-P_e,0, P_e,max] (Eqs. 2, 4, 9, 15, 17), burning P_f = (P_e + P_e,0) / e
(Eq. 1); it stays off where the motor alone meets the request (brakes absorb any surplus).

Backward value iteration (Bellman), vectorised over the grid, with the cost-to-go J_k+1
linearly interpolated between the nodes, as in the generic DP function of Sundström and
Guzzella (2009, "A generic dynamic programming Matlab function", IEEE CCA) and of Elbert,
Ebbesen and Guzzella (2013, IEEE Trans. Control Syst. Technol.), the DP reference the paper
cites. The control set of every step is

* the next-state energies on the grid nodes within the step's reach (``control_levels = 0``), or
  ``control_levels`` battery-power levels evenly spread over the step's reach, and
* the breakpoints of the step's piecewise-affine fuel and battery relations: P_m at its feasible
  limits, at P_m = 0, where the battery power changes sign, and where the motor alone just
  meets the request (the engine-off boundary).

With node landings the minimum over this set is the exact minimum of the interpolated Bellman
equation: in the next-state energy both the step cost and the interpolated J_k+1 are piecewise
linear, with kinks only at those points.

Grid: one spacing h for every step, nodes over the band of states that are reachable from E_0,
can still reach the target and keep the path bounds (hard: next states off the grid are
infeasible, so up to one spacing next to a bound is given up). The lattice of each step is
shifted against the next by the step's all-electric move, so that driving electrically maps
nodes onto nodes: the cost-to-go jumps (by the engine's idle fuel) where the battery can just
finish a stretch electrically, and the shift keeps such jumps on nodes rather than smearing
them over a cell, which otherwise costs about 0.5-1.5 % of fuel on ECE-15 at any grid size.

Final energy: a hard constraint E_b[N] >= E_b,target (a surplus is allowed, as in the MILP),
the target a node of the last lattice, and no nodes below the boundary line, the lowest energy
from which the target can still be reached (Sundström, Ambühl and Guzzella 2010, "On
implementation of dynamic programming for optimal control problems with final state
constraints", Oil Gas Sci. Technol.; unlike there, the line itself is not a node before N).
A target the battery cannot reach from E_0 is lowered to the reachable maximum and the
shortfall reported as terminal slack.

The policy is then simulated forward on the exact model
(:func:`hev_ems.powertrain.model.simulate`): at
the actual, continuous state of every step the same control set is searched again against the
interpolated J_k+1, and the fuel reported is that of the simulation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from hev_ems.errors import ConfigError
from hev_ems.powertrain.model import StepMaps, simulate
from hev_ems.powertrain.plant import PlantStep, check_energies, plant_values
from hev_ems.problems import DEFAULT_SLACK_PENALTY, objective_j
from hev_ems.results import SLACK_TOLERANCE_J, StrategyResult, realised
from hev_ems.solution import SolveStatus

DEFAULT_GRID_POINTS = 1601
"""Battery-energy grid points: NEDC within 0.01 % of the MILP in about 0.5 s (2-core machine)."""

MAX_GRID_POINTS = 20_001
"""The cost-to-go table holds (N+1) x grid_points floats: 190 MB for NEDC at the maximum."""
MAX_CONTROL_LEVELS = 10_000


@dataclass(frozen=True, kw_only=True, slots=True)
class DpOptions:
    """Parameters of the dynamic program.

    Attributes:
        grid_points: battery-energy grid points of every step, spread over the band of
            energies reachable from E_0 that can still reach the target within
            [E_min, E_max]; the spacing should stay well below what one step can move
            (tens of kJ): on [0, 5.76 MJ], 101 points miss NEDC's optimum by a third [-].
        control_levels: 0: next-state energies on the grid nodes; n >= 2: n battery-power
            levels evenly spaced over each step's feasible range; the breakpoints are always
            added [-].
        slack_penalty: k_eps, J of objective per J of unmet request (only where the vehicle
            is too weak) or of final-energy shortfall (only where the target is out of reach),
            as in Eq. (36) [-].
    """

    grid_points: int = DEFAULT_GRID_POINTS
    control_levels: int = 0
    slack_penalty: float = DEFAULT_SLACK_PENALTY

    def __post_init__(self) -> None:
        if not (isinstance(self.grid_points, int) and 3 <= self.grid_points <= MAX_GRID_POINTS):
            raise ConfigError(
                f'grid_points = {self.grid_points} is outside [3, {MAX_GRID_POINTS}]'
            )
        levels = self.control_levels
        if not (
            isinstance(levels, int) and (levels == 0 or 2 <= levels <= MAX_CONTROL_LEVELS)
        ):
            raise ConfigError(
                f'control_levels = {levels} is outside {{0}} U [2, {MAX_CONTROL_LEVELS}]'
            )
        if not (math.isfinite(self.slack_penalty) and self.slack_penalty > 0.0):
            raise ConfigError(
                f'slack_penalty = {self.slack_penalty} is outside (0, inf)'
            )


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class _Grid:
    """Per step k = 0..N, nodes first_j[k] + step_j * i, i = 0..count-1, valid up to upper_j[k].

    Every step has the same spacing; the lattices are shifted against each other so that the
    all-electric move of a step maps nodes onto nodes, and the target is a node at N.
    """

    first_j: np.ndarray
    upper_j: np.ndarray
    step_j: float
    count: int

    def nodes_j(self, k: int) -> np.ndarray:
        return self.first_j[k] + self.step_j * np.arange(self.count)

    def interpolate(self, k: int, cost: np.ndarray, energy_j: np.ndarray) -> np.ndarray:
        """Linear interpolation of the node values of step k; inf off the grid."""
        pos = (np.asarray(energy_j, dtype=float) - self.first_j[k]) / self.step_j
        return _blend(cost, pos, self.count)


def _blend(cost: np.ndarray, pos: np.ndarray, count: int) -> np.ndarray:
    """Linear interpolation at fractional node positions ``pos``; inf off the grid.

    Positions within 1e-9 of a node snap to it.
    """
    return _blend_at(cost, _blend_weights(pos, count))


_Weights = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _blend_weights(pos: np.ndarray, count: int) -> _Weights:
    """The nodes and weights of :func:`_blend` at ``pos``, to apply to several cost vectors."""
    base = np.floor(pos + 1e-9)
    frac = pos - base
    frac = np.where(frac < 1e-9, 0.0, frac)
    between = frac > 0.0
    inside = (base >= 0) & (base + between <= count - 1)
    low = np.clip(base, 0, count - 1).astype(np.int64)
    high = np.minimum(low + 1, count - 1)
    return low, high, frac, 1.0 - frac, between, inside


def _blend_at(cost: np.ndarray, weights: _Weights) -> np.ndarray:
    """:func:`_blend` of ``cost`` with weights from :func:`_blend_weights`."""
    low, high, frac, rest, between, inside = weights
    with np.errstate(invalid='ignore'):
        value = np.where(between, cost[low] * rest + cost[high] * frac, cost[low])
    return np.where(inside, value, np.inf)


def _reach(plant: PlantStep) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest battery-energy change of every step [J] (N,) x 2."""
    ts = plant.time_step_s
    drop = -plant.internal_power_w(plant.motor_highest_w) * ts
    rise = -plant.internal_power_w(plant.motor_lowest_w) * ts
    return drop, rise


def _grid(
    plant: PlantStep,
    options: DpOptions,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float,
    max_energy_j: float,
) -> tuple[_Grid, float]:
    """The grids of every step and the final energy actually required [J]."""
    n = plant.steps
    drop, rise = _reach(plant)
    fwd_lo = np.empty(n + 1)
    fwd_hi = np.empty(n + 1)
    fwd_lo[0] = fwd_hi[0] = initial_energy_j
    for k in range(n):
        fwd_lo[k + 1] = min(max(fwd_lo[k] + drop[k], min_energy_j), max_energy_j)
        fwd_hi[k + 1] = max(min(fwd_hi[k] + rise[k], max_energy_j), min_energy_j)
    # A target the battery cannot reach is lowered to the reachable maximum (reported as slack).
    target = min(target_energy_j, float(fwd_hi[-1]))
    lower = np.empty(n + 1)
    upper = np.empty(n + 1)
    lower[-1], upper[-1] = target, max_energy_j
    for k in range(n - 1, -1, -1):
        lower[k] = max(lower[k + 1] - rise[k], min_energy_j)
        upper[k] = min(upper[k + 1] - drop[k], max_energy_j)
    band_lo = np.maximum(lower, fwd_lo)
    band_hi = np.minimum(upper, fwd_hi)
    lo, hi = float(np.min(band_lo)), float(np.max(band_hi))
    scale = max(abs(lo), abs(hi), 1.0)
    step = max((hi - lo) / (options.grid_points - 1), 1e-9 * scale)
    # Lattices through the target at N, moved back along the all-electric (engine-off) move of
    # every step, so that this move maps nodes onto nodes: the cost-to-go jumps where the
    # battery can just finish a stretch without the engine, and such a jump then stays on a
    # node instead of being smeared by the interpolation; each lattice starts at its band.
    electric = -plant.internal_power_w(plant.breakpoints_w()[:, 3]) * plant.time_step_s
    anchor = target - np.concatenate((np.cumsum(electric[::-1])[::-1], np.zeros(1)))
    grid = _Grid(
        first_j=anchor + step * np.ceil((band_lo - anchor) / step - 1e-9),
        upper_j=upper + 1e-9 * scale,
        step_j=step,
        count=options.grid_points,
    )
    return grid, target


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class _Controls:
    """The control set of every step.

    Attributes:
        delta_j: battery-energy changes of the interpolated candidates (N, C) [J].
        cost_j: their step costs (N, C) [J]; inf where unused.
        landing_first: node offset d of the first node landing of each step (N,) [-].
        landing_cost_j: step costs of the landings on nodes i + d, d = landing_first + j,
            (N, W) [J]; inf where unused (W = 0 with control levels).
    """

    delta_j: np.ndarray
    cost_j: np.ndarray
    landing_first: np.ndarray
    landing_cost_j: np.ndarray
    on: np.ndarray | None = None
    landing_on: np.ndarray | None = None


def _step_costs(
    plant: PlantStep, internal_power_w: np.ndarray, options: DpOptions, keep_on: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Energy changes, step costs [J] and engine on/off of internal powers (N, C) (nan: unused).

    With ``keep_on`` (start costs) every control also comes with the engine kept running.
    """
    ts = plant.time_step_s
    used = np.isfinite(internal_power_w)
    motor = plant.motor_power_w(np.where(used, internal_power_w, 0.0))
    points = [plant.evaluate(motor)]
    if keep_on:
        points.append(plant.evaluate(motor, keep_on=True))
    delta = np.concatenate([-p.internal_power_w * ts for p in points], axis=1)
    cost = np.concatenate(
        [np.where(used, p.cost_w(options.slack_penalty) * ts, np.inf) for p in points], axis=1
    )
    on = np.concatenate([p.engine_on for p in points], axis=1)
    return delta, cost, on


def _controls(plant: PlantStep, grid: _Grid, options: DpOptions) -> _Controls:
    """Breakpoints and node landings (or control levels) of every step."""
    ts = plant.time_step_s
    h = grid.step_j
    drop, rise = _reach(plant)
    starts = plant.start_fuel_j > 0.0 or plant.min_on_steps > 1
    internal = plant.internal_power_w(plant.breakpoints_w())
    if options.control_levels:
        frac = np.linspace(0.0, 1.0, options.control_levels)
        levels = (drop[:, None] + (rise - drop)[:, None] * frac[None, :]) / -ts
        internal = np.concatenate((internal, levels), axis=1)
        first = np.zeros(plant.steps, dtype=np.int64)
        landing = np.zeros((plant.steps, 0))
        landing_on = None
    else:
        # Node i of step k to node i + d of step k+1 changes E_b by a_k+1 - a_k + h d.
        moved = np.diff(grid.first_j)
        d_lo = np.ceil((drop - moved) / h - 1e-9)
        d_hi = np.floor((rise - moved) / h + 1e-9)
        width = int(np.max(d_hi - d_lo, initial=0.0)) + 1
        if width > MAX_CONTROL_LEVELS:
            raise ConfigError(
                f'grid_points = {options.grid_points}: a step can move over {width} grid nodes '
                f'(at most {MAX_CONTROL_LEVELS}); use fewer points or control_levels > 0'
            )
        d = d_lo[:, None] + np.arange(width)[None, :]
        levels = np.where(d <= d_hi[:, None], -(moved[:, None] + h * d) / ts, np.nan)
        _, landing, landing_on = _step_costs(plant, levels, options, starts)
        first = d_lo.astype(np.int64)
    delta, cost, on = _step_costs(plant, internal, options, starts)
    if not starts:
        return _Controls(delta_j=delta, cost_j=cost, landing_first=first, landing_cost_j=landing)
    return _Controls(delta_j=delta, cost_j=cost, landing_first=first, landing_cost_j=landing,
                     on=on, landing_on=landing_on if options.control_levels == 0 else None)


def _backward(plant: PlantStep, grid: _Grid, options: DpOptions) -> np.ndarray:
    """Cost-to-go at the nodes, (N+1, n) [J]; inf where the target or the bounds are lost.

    With a start cost: (2, N+1, n), by the engine's state in the step before (off, on).
    """
    n_steps = plant.steps
    n = grid.count
    ctl = _controls(plant, grid, options)
    if ctl.on is not None:
        return _backward_with_starts(plant, grid, ctl)
    values = np.empty((n_steps + 1, n))
    values[-1] = np.where(grid.nodes_j(n_steps) <= grid.upper_j[-1], 0.0, np.inf)
    index = np.arange(n, dtype=float)
    shift = (ctl.delta_j + (grid.first_j[:-1] - grid.first_j[1:])[:, None]) / grid.step_j
    width = ctl.landing_cost_j.shape[1]
    pad = int(np.max(np.abs(ctl.landing_first), initial=0)) + width
    padded = np.full(n + 2 * pad, np.inf)
    for k in range(n_steps - 1, -1, -1):
        keep = np.isfinite(ctl.cost_j[k])
        pos = index[None, :] + shift[k, keep][:, None]
        total = ctl.cost_j[k, keep][:, None] + _blend(values[k + 1], pos, n)
        best = np.min(total, axis=0)
        if width:
            padded[pad : pad + n] = values[k + 1]
            start = pad + int(ctl.landing_first[k])
            window = np.lib.stride_tricks.sliding_window_view(padded, width)[start : start + n]
            best = np.minimum(best, np.min(window + ctl.landing_cost_j[k][None, :], axis=1))
        values[k] = np.where(grid.nodes_j(k) <= grid.upper_j[k], best, np.inf)
    return values


def _engine_states(plant: PlantStep) -> int:
    """Engine states of the DP with a start cost or a minimum on-time (m steps).

    Off, and on with r = 0..m-1 steps still to run (m = 1 without a minimum on-time).
    """
    return 1 + max(plant.min_on_steps, 1)


def _next_state(z: int, on: bool, available: bool, states: int) -> int:
    """The engine state after a step (-1: not allowed) from state z (0 off, 1 + r on)."""
    if on:
        return states - 1 if z == 0 else max(z - 1, 1)
    return 0 if z <= 1 or not available else -1


def _backward_with_starts(plant: PlantStep, grid: _Grid, ctl: _Controls) -> np.ndarray:
    """:func:`_backward` with the engine state: V[z, k], z the engine state before step k.

    z = 0: off; z = 1 + r: on, with r steps of a minimum on-time still to run from step k on
    (r > 0 keeps the engine on unless step k cannot run it, :func:`_next_state`). A start
    enters the last state and costs the start fuel.
    """
    assert ctl.on is not None
    n_steps = plant.steps
    n = grid.count
    start = plant.start_fuel_j
    states = _engine_states(plant)
    values = np.empty((states, n_steps + 1, n))
    values[:, -1] = np.where(grid.nodes_j(n_steps) <= grid.upper_j[-1], 0.0, np.inf)
    index = np.arange(n, dtype=float)
    shift = (ctl.delta_j + (grid.first_j[:-1] - grid.first_j[1:])[:, None]) / grid.step_j
    width = ctl.landing_cost_j.shape[1] // 2 if ctl.landing_on is not None else 0
    pad = int(np.max(np.abs(ctl.landing_first), initial=0)) + width
    padded = np.full((states, n + 2 * pad), np.inf)
    for k in range(n_steps - 1, -1, -1):
        available = bool(plant.engine_available[k])
        keep = np.isfinite(ctl.cost_j[k])
        on = ctl.on[k, keep][:, None]
        pos = index[None, :] + shift[k, keep][:, None]
        weights = _blend_weights(pos, n)  # the same positions for every engine state
        blended = [_blend_at(values[z, k + 1], weights) for z in range(states)]
        cost = ctl.cost_j[k, keep][:, None]
        windows = []
        if width and ctl.landing_on is not None:
            begin = pad + int(ctl.landing_first[k])
            for z in range(states):
                padded[z, pad : pad + n] = values[z, k + 1]
                windows.append(np.lib.stride_tricks.sliding_window_view(padded[z], width)[
                    begin : begin + n])
        inside = grid.nodes_j(k) <= grid.upper_j[k]
        # The engine-on and -off candidates apart: a state's best is the better of the best
        # on-candidate into its on-successor and the best off-candidate into 'off'; each is
        # computed once per successor state (the forced states share them).
        cost_on = np.where(on, cost, np.inf)
        cost_off = np.where(on, np.inf, cost)
        landings = []
        if windows and ctl.landing_on is not None:
            for half in (0, 1):  # the natural and the kept-on landings
                cols = slice(half * width, (half + 1) * width)
                l_on = ctl.landing_on[k, cols][None, :]
                l_cost = ctl.landing_cost_j[k, cols][None, :]
                landings.append((np.where(l_on, l_cost, np.inf), np.where(l_on, np.inf, l_cost)))
        into_on: dict[tuple[int, float], np.ndarray] = {}
        into_off: list[np.ndarray] = []
        for z in range(states):
            z_on = _next_state(z, True, available, states)
            z_off = _next_state(z, False, available, states)
            extra = start if z == 0 else 0.0
            if (z_on, extra) not in into_on:
                ahead = blended[z_on] + extra if extra else blended[z_on]
                best_on = np.min(cost_on + ahead, axis=0)
                for l_cost_on, _ in landings:
                    ahead_l = windows[z_on] + extra if extra else windows[z_on]
                    best_on = np.minimum(best_on, np.min(ahead_l + l_cost_on, axis=1))
                into_on[(z_on, extra)] = best_on
            best = into_on[(z_on, extra)]
            if z_off >= 0:
                if not into_off:
                    best_off = np.min(cost_off + blended[0], axis=0)
                    for _, l_cost_off in landings:
                        best_off = np.minimum(best_off, np.min(windows[0] + l_cost_off, axis=1))
                    into_off.append(best_off)
                best = np.minimum(best, into_off[0])
            values[z, k] = np.where(inside, best, np.inf)
    return values


def _forward(
    plant: PlantStep,
    grid: _Grid,
    options: DpOptions,
    values: np.ndarray,
    initial_energy_j: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Motor power and engine on/off of every step, chosen at the simulated state."""
    ts = plant.time_step_s
    n_steps = plant.steps
    drop, rise = _reach(plant)
    motor = np.zeros(n_steps)
    on = np.zeros(n_steps, dtype=bool)
    energy = initial_energy_j
    starts = values.ndim == 3
    states = values.shape[0] if starts else 2
    state = 0  # the engine state before step k (_next_state)
    for k in range(n_steps):
        row = plant.take(k)
        if options.control_levels:
            levels = -np.linspace(drop[k], rise[k], options.control_levels) / ts
        else:
            nodes = grid.nodes_j(k + 1)
            tol = 1e-9 * max(1.0, abs(energy))
            reach = (nodes >= energy + drop[k] - tol) & (nodes <= energy + rise[k] + tol)
            levels = (energy - nodes[reach]) / ts
        internal = np.concatenate((row.internal_power_w(row.breakpoints_w())[0], levels))
        if starts:
            candidates = row.motor_power_w(internal[None, :])
            points = [row.evaluate(candidates), row.evaluate(candidates, keep_on=True)]
            flag = np.concatenate([p.engine_on[0] for p in points])
            nxt = energy - np.concatenate([p.internal_power_w[0] for p in points]) * ts
            step = np.concatenate([p.cost_w(options.slack_penalty)[0] for p in points]) * ts
            available = bool(plant.engine_available[k])
            z_on = _next_state(state, True, available, states)
            z_off = _next_state(state, False, available, states)
            ahead_off = (grid.interpolate(k + 1, values[z_off, k + 1], nxt) if z_off >= 0
                         else np.full(nxt.shape, np.inf))
            ahead = np.where(flag, grid.interpolate(k + 1, values[z_on, k + 1], nxt), ahead_off)
            total = step + ahead + plant.start_fuel_j * (flag & (state == 0))
            allowed = np.flatnonzero(flag) if z_off < 0 and np.any(flag) else np.arange(flag.size)
            # (a hold: only the engine-on candidates, also where none keeps the grid)
            choice = int(allowed[_best(total[allowed], nxt[allowed], grid.first_j[k + 1],
                                       grid.upper_j[k + 1])])
            motor[k] = np.concatenate([p.motor_power_w[0] for p in points])[choice]
            on[k] = bool(flag[choice])
            state = z_on if on[k] else max(z_off, 0)
            energy = float(nxt[choice])
            continue
        point = row.evaluate(row.motor_power_w(internal[None, :]))
        nxt = energy - point.internal_power_w[0] * ts
        total = point.cost_w(options.slack_penalty)[0] * ts + grid.interpolate(
            k + 1, values[k + 1], nxt
        )
        choice = _best(total, nxt, grid.first_j[k + 1], grid.upper_j[k + 1])
        motor[k] = point.motor_power_w[0, choice]
        on[k] = point.engine_on[0, choice]
        energy = float(nxt[choice])
    return motor, on


def _best(total: np.ndarray, next_energy_j: np.ndarray, low_j: float, high_j: float) -> int:
    """Cheapest candidate (ties: the most energy kept); none feasible: the least violation."""
    best = float(np.min(total))
    if math.isfinite(best):
        tied = total <= best + 1e-9 * max(1.0, abs(best))
        return int(np.argmax(np.where(tied, next_energy_j, -np.inf)))
    violation = np.maximum(low_j - next_energy_j, 0.0) + np.maximum(next_energy_j - high_j, 0.0)
    return int(np.argmin(violation))


def dp(
    maps: StepMaps,
    *,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float = -math.inf,
    max_energy_j: float = math.inf,
    options: DpOptions | None = None,
) -> StrategyResult:
    """Minimum-fuel engine on/off and power split by dynamic programming on the exact model.

    Args:
        maps: per-step model data.
        initial_energy_j: E_b,0 [J].
        target_energy_j: E_b,target: E_b[N] >= E_b,target, hard; if out of reach, the most
            the battery can reach, the shortfall as terminal slack [J].
        min_energy_j: path lower bound (Eq. 20), hard [J].
        max_energy_j: path upper bound (Eq. 20), hard [J].
        options: grid, controls and slack penalty.

    Returns:
        ``StrategyResult(method='dp')`` with the forward simulation's trajectories; OPTIMAL
        when it keeps the bounds, meets the request and ends at or above the target, else
        INFEASIBLE. ``objective_j`` is the simulated fuel plus the penalised slack.

    Raises:
        ConfigError: min_energy_j exceeds max_energy_j, or an energy is not finite.
    """
    opts = options if options is not None else DpOptions()
    check_energies(initial_energy_j, target_energy_j, min_energy_j, max_energy_j)
    started = time.perf_counter()
    plant = PlantStep.from_maps(maps)
    grid, _ = _grid(plant, opts, initial_energy_j, target_energy_j, min_energy_j, max_energy_j)
    values = _backward(plant, grid, opts)
    motor, on = _forward(plant, grid, opts, values, initial_energy_j)
    traj = simulate(maps, on, motor, initial_energy_j)
    out = plant_values(traj, target_energy_j)
    slack_j = float(np.sum(out['slack_power_w']) * maps.time_step_s + out['terminal_slack_j'][0])
    energy = traj.battery_energy_j[1:]
    tol = 1e-6 * max(1.0, abs(initial_energy_j))
    kept = bool(np.all(energy >= min_energy_j - tol) and np.all(energy <= max_energy_j + tol))
    ok = kept and slack_j <= SLACK_TOLERANCE_J
    result = StrategyResult(
        method='dp',
        status=SolveStatus.OPTIMAL if ok else SolveStatus.INFEASIBLE,
        objective_j=objective_j(out, maps.time_step_s, opts.slack_penalty,
                                start_fuel_j=maps.start_fuel_j),
        values=out,
        time_step_s=maps.time_step_s,
        solve_time_s=time.perf_counter() - started,
        lp_solves=0,
        segments=((0, maps.steps),),
        backend='numpy',
    )
    return realised(
        result,
        maps,
        initial_energy_j=initial_energy_j,
        target_energy_j=target_energy_j,
        min_energy_j=min_energy_j,
        max_energy_j=max_energy_j,
        slack_penalty=opts.slack_penalty,
    )


def dp_convergence(
    maps: StepMaps,
    grid_points: Iterable[int],
    *,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float = -math.inf,
    max_energy_j: float = math.inf,
    options: DpOptions | None = None,
) -> dict[int, StrategyResult]:
    """Run :func:`dp` for several grid sizes (convergence study); other options as given.

    Returns:
        Grid points -> result (``result.fuel_j`` is the fuel of the forward simulation).
    """
    base = options if options is not None else DpOptions()
    out: dict[int, StrategyResult] = {}
    for points in grid_points:
        out[int(points)] = dp(
            maps,
            initial_energy_j=initial_energy_j,
            target_energy_j=target_energy_j,
            min_energy_j=min_energy_j,
            max_energy_j=max_energy_j,
            options=replace(base, grid_points=int(points)),
        )
    return out

