"""The MILP (Eqs. 23-29) projected onto each step's engine state and battery power (issue 11).

With b_e fixed, each step of the MILP is a small LP of its own. Its least fuel for an internal
battery power P_i is a convex, piecewise-linear, non-increasing function: V_on(P_i) with the
engine on, and 0 with it off (Eq. 1: no fuel). V_on is the lower envelope of the step's
candidate vertices (:mod:`hev_ems.stepopt`, which the fast backend solves the LPs with) without
request slack, as the MILP has none. The loss rows of the LP are inequalities, so a step may also
draw more P_i than its losses (energy dumped) at the same fuel, but never more than the plant can
draw with the motor at its limit against the brakes
(:func:`~hev_ems.powertrain.model.max_internal_power_w`, the bound on P_i of every LP). The
MILP is therefore the same problem as

    min  sum_k dt F_k + c_s s_k - (delta + lambda) E_b[N]
    s.t. E_b[k+1] = E_b[k] - dt (y_k + z_k),                          (Eq. 24)
         F_k >= c_0 b_k,  F_k >= (c_w - a_w P_w) b_k + a_w y_k        (each piece w of V_on)
         P_on,k b_k <= y_k <= M b_k,  P_off,k (1 - b_k) <= z_k <= M (1 - b_k),
         y_k + z_k <= M_k,
         the starts and minimum on-time rows of the MILP, the path bounds (Eq. 20) and the
         final energy (Eq. 25),

where (P_w, c_w) are V_on's vertices (P_i falling, c_0 the least fuel), a_w the slopes between
them, P_on and P_off each state's least P_i, M_k the largest (what the motor can draw) and M
the largest of all: the perspective of each step's two states (Balas' hull, as the split MILP's
rows: the same LP relaxation), with y, z the engine-on and -off parts of P_i. It has 6 columns
and about 21 rows per step (the fuel pieces padded to the widest step) where the split MILP has
21 and 43.

The rows y_k + z_k <= M_k never bind on a drive that need not throw energy away, yet this
bound (as these rows, or as each state's M) made HiGHS up to 2.7x slower on NEDC with the bound
active. With finite path bounds
:func:`~hev_ems.algorithms.reference.solve_milp` therefore first solves the problem without them
and with M at least the battery window in one step (``projected_window_bound``), a relaxation
of the MILP; its schedule is kept where the scheduled LP at it (which has the bound) reaches its
objective, else the MILP above is solved (a full battery downhill, an exact target below what
the drive regenerates).

Its solution is the schedule, the starts and the battery's path, not the drive:
:func:`hev_ems.algorithms.reference.solve_milp` completes it with the scheduled LP (Eq. 37) at
that schedule, whose optimum is the same.
"""

from __future__ import annotations

import numpy as np

from hev_ems.lp_assembly import _Assembler, add_start_rows
from hev_ems.powertrain.model import max_internal_power_w
from hev_ems.problems import INF, TIE_BREAK_PRICE, EnergyProblem, FinalEnergy, LinearProgram
from hev_ems.stepopt import EngineMode, candidates, price_envelope

BLOCKS = ('engine_on', 'fuel_power_w', 'on_internal_power_w', 'off_internal_power_w',
          'battery_energy_j', 'engine_start')
"""Column blocks of the projected MILP."""

_ALL_PRICES = 1e12
"""Price up to which the envelopes are walked: every vertex (the MILP has no slack to cap it)."""


def step_value_functions(
    problem: EnergyProblem,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each step's V_on and the engine-off state's least internal power.

    Returns:
        on_power_w: P_i at V_on's vertices, falling, (N, W) (the last repeated past ``count``).
        on_fuel_w: V_on there [W], (N, W).
        on_count: vertices per step, (N,); 0 where the engine cannot run.
        off_min_w: least P_i with the engine off, (N,) [W]; NaN where the motor alone cannot
            meet the request.
    """
    maps = problem.maps
    rows = np.arange(maps.steps)[:, None]
    tables = []
    for mode in (EngineMode.ON, EngineMode.OFF):
        cands = candidates(maps, mode, problem.slack_penalty)
        cost = np.where(cands.slack_power_w > 0.0, np.inf, cands.cost_w)
        env = price_envelope(cost, cands.internal_power_w, _ALL_PRICES)
        tables.append((cands.internal_power_w[rows, env.vertex], cost[rows, env.vertex],
                       env.count))
    (on_p, on_c, on_n), (off_p, off_c, off_n) = tables
    on_n = np.where(maps.engine_available.astype(bool), on_n, 0)
    last = np.maximum(off_n - 1, 0)
    off_min = np.where(off_n > 0, off_p[np.arange(maps.steps), last], np.nan)
    if np.any(off_c[off_n > 0, 0] != 0.0):
        raise AssertionError('an engine-off step burns no fuel (Eq. 1)')
    return on_p, on_c, on_n, off_min


def assemble_projected(problem: EnergyProblem) -> LinearProgram:
    """The projected MILP of a MILP problem (module docstring).

    Raises:
        ValueError: a step that can run in neither state, or one that must run the engine but
            cannot (the full MILP then takes the problem and reports it as infeasible).
    """
    m = problem.maps
    n = m.steps
    dt = m.time_step_s
    on_p, on_c, on_n, off_min = step_value_functions(problem)
    can_on = on_n > 0
    can_off = np.isfinite(off_min)
    if np.any(~can_on & ~can_off):
        first = int(np.flatnonzero(~can_on & ~can_off)[0])
        raise ValueError(f'step {first} can meet its request neither with the engine on nor off')
    # The largest P_i of a step, in either state: what the plant can draw, the motor at its
    # limit against the brakes (max_internal_power_w: the LPs' bound on P_i, where energy is
    # thrown away too; no vertex draws more), as a row on both parts. With
    # projected_window_bound only the battery window in one step (a relaxation; faster).
    cap = max_internal_power_w(m) * (1.0 + 1e-9) + 1e-6
    big = float(np.max(cap))
    if problem.projected_window_bound:
        span = max(problem.max_energy_j, problem.initial_energy_j) - \
            min(problem.min_energy_j, problem.initial_energy_j)
        big = max(big, span / dt)
    off_lo = np.where(can_off, off_min, 0.0)
    rows = np.arange(n)
    on_lo = np.where(can_on, on_p[rows, np.maximum(on_n - 1, 0)], 0.0)

    min_on = m.min_on_steps if m.min_on_steps > 1 else 0
    starts = m.start_fuel_j > 0.0 or min_on > 0
    sizes = {name: n for name in BLOCKS}
    sizes['battery_energy_j'] = n + 1
    sizes['engine_start'] = n if starts else 0
    asm = _Assembler(sizes, BLOCKS)
    asm.add('battery_dynamics', n, 0.0, 0.0,
            [('battery_energy_j', 1.0, 1), ('battery_energy_j', -1.0, 0),
             ('on_internal_power_w', dt, 0), ('off_internal_power_w', dt, 0)])
    asm.add('on_min', n, 0.0, INF, [('on_internal_power_w', 1.0, 0), ('engine_on', -on_lo, 0)])
    asm.add('on_max', n, -INF, 0.0, [('on_internal_power_w', 1.0, 0), ('engine_on', -big, 0)])
    asm.add('off_min', n, off_lo, INF, [('off_internal_power_w', 1.0, 0),
                                        ('engine_on', off_lo, 0)])
    asm.add('off_max', n, -INF, big, [('off_internal_power_w', 1.0, 0), ('engine_on', big, 0)])
    if not problem.projected_window_bound:
        asm.add('internal_max', n, -INF, cap, [('on_internal_power_w', 1.0, 0),
                                               ('off_internal_power_w', 1.0, 0)])
    c0 = np.where(can_on, on_c[:, 0], 0.0)
    asm.add('fuel_least', n, 0.0, INF, [('fuel_power_w', 1.0, 0), ('engine_on', -c0, 0)])
    with np.errstate(divide='ignore', invalid='ignore'):
        for w in range(max(int(on_n.max()) - 1, 0)):
            piece = on_n > w + 1  # the steps with a piece between vertices w and w + 1
            slope = np.where(piece, (on_c[:, w + 1] - on_c[:, w]) /
                             (on_p[:, w + 1] - on_p[:, w]), 0.0)
            level = np.where(piece, on_c[:, w] - slope * on_p[:, w], c0)
            asm.add(f'fuel_piece_{w}', n, 0.0, INF, [('fuel_power_w', 1.0, 0),
                                                     ('on_internal_power_w', -slope, 0),
                                                     ('engine_on', -level, 0)])
    exact = problem.final_energy is FinalEnergy.EXACT
    priced = problem.terminal_price is not None
    target = problem.target_energy_j
    asm.add('terminal', 1, -INF if priced else target, INF if priced or not exact else target,
            [('battery_energy_j', 1.0, n)])
    if starts:
        add_start_rows(asm, problem, min_on)

    lower = {name: np.full(size, -INF) for name, size in sizes.items()}
    upper = {name: np.full(size, INF) for name, size in sizes.items()}
    lower['engine_on'], upper['engine_on'] = problem.engine_bounds()
    upper['engine_on'] = np.where(can_on, upper['engine_on'], 0.0)
    lower['engine_on'] = np.where(can_off, lower['engine_on'], 1.0)
    if np.any(lower['engine_on'] > upper['engine_on']):
        first = int(np.flatnonzero(lower['engine_on'] > upper['engine_on'])[0])
        raise ValueError(f'step {first} must run the engine (a minimum on-time, or the motor '
                         'alone cannot meet the request) but cannot')
    lower['fuel_power_w'][:] = 0.0
    lower['battery_energy_j'][1:] = problem.min_energy_j
    upper['battery_energy_j'][1:] = problem.max_energy_j
    lower['battery_energy_j'][0] = upper['battery_energy_j'][0] = problem.initial_energy_j
    lower['engine_start'][:] = 0.0
    cost = {name: np.zeros(size) for name, size in sizes.items()}
    cost['fuel_power_w'][:] = dt
    cost['battery_energy_j'][n] = -TIE_BREAK_PRICE - (problem.terminal_price or 0.0)
    cost['engine_start'][:] = m.start_fuel_j
    return asm.program(cost, lower, upper, integer='engine_on',
                       named=tuple(name for name in BLOCKS if sizes[name]))
