"""The priced (Lagrangian) engine schedule of TB-LP's price rule, with and without start costs.

At a battery-energy price lambda every step's best operating point with the engine on and off
is known from the candidate tables (:mod:`hev_ems.stepopt`); the schedule that minimises the
priced cost is then per step (no start cost) or a shortest path through two states per step
(a start cost per off-to-on move), O(N) either way.
"""

from __future__ import annotations

import math

import numpy as np

from hev_ems.stepopt import Candidates, EngineMode


def step_costs_w(
    tables: dict[EngineMode, Candidates], rows: slice, price: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-step best priced costs with the engine on and off, and their P_i [W].

    Cost = P_f + k_eps eps + lambda P_i (inf where the engine cannot run); returns cost on,
    cost off, P_i on, P_i off.
    """
    out = []
    for mode in (EngineMode.ON, EngineMode.OFF):
        table = tables[mode]
        total = table.cost_w[rows] + price * table.internal_power_w[rows]
        best = np.argmin(total, axis=1)
        pick = np.arange(best.size)
        out += [total[pick, best], table.internal_power_w[rows][pick, best]]
    return out[0], out[2], out[1], out[3]


def lagrangian_plan(
    tables: dict[EngineMode, Candidates],
    rows: slice,
    price: float,
    available: np.ndarray,
    start_cost_w: float = 0.0,
    initially_on: bool = False,
) -> tuple[np.ndarray, float]:
    """The engine schedule that minimises the priced cost at ``price``, and its battery use.

    Without a start cost each step runs the engine where that is cheaper at the price. With
    one (``start_cost_w`` = start fuel / Ts, so that it adds to the per-step powers), the best
    on/off sequence is a shortest path through two states per step (off, on), an off-to-on
    move costing the start: O(N), exact for the priced (Lagrangian) problem.

    Returns:
        The schedule and the sum of its steps' P_i [W].
    """
    cost_on, cost_off, use_on, use_off = step_costs_w(tables, rows, price)
    cost_on = np.where(available, cost_on, np.inf)
    if start_cost_w <= 0.0:
        schedule = cost_on < cost_off
    else:
        schedule = two_state_runs(cost_on - cost_off, start_cost_w, initially_on)
    use = float(np.sum(np.where(schedule, use_on, use_off)))
    return schedule, use


def two_state_runs(advantage_w: np.ndarray, start: float, initially_on: bool) -> np.ndarray:
    """:func:`two_state_path` over runs of steps instead of steps: the same optimum, faster.

    The runs alternate between steps where the engine pays (advantage < 0) and where it does
    not. Some optimum runs each run whole or not at all: engine-on steps inside a run where it
    does not pay only help when they join the runs on both sides (else dropping them costs no
    more and saves a start or nothing), and inside a run where it pays, running one step
    means running all (each more step lowers the cost and never adds a start). So the path is
    found over the runs, each costing its steps' summed advantage (cost off = 0).
    """
    d = np.asarray(advantage_w, dtype=float)
    n = d.size
    if n == 0:
        return np.zeros(0, dtype=bool)
    d = np.where(np.isnan(d), np.inf, d)  # no engine and no feasible off point: not on
    pays = d < 0.0
    first = np.concatenate(([0], np.flatnonzero(pays[1:] != pays[:-1]) + 1))
    with np.errstate(invalid='ignore'):
        cost = np.add.reduceat(d, first)
    runs = two_state_path(cost.tolist(), [0.0] * first.size, start, initially_on)
    return np.repeat(runs, np.diff(np.append(first, n)))


def two_state_path(
    cost_on: list[float], cost_off: list[float], start: float, initially_on: bool
) -> np.ndarray:
    """Cheapest on/off sequence with a cost per off-to-on move (Viterbi, two states)."""
    n = len(cost_on)
    inf = math.inf
    v_off, v_on = (inf, 0.0) if initially_on else (0.0, inf)
    from_on_to_off = bytearray(n)  # 1: the best way into 'off' at k came from 'on'
    from_off_to_on = bytearray(n)  # 1: the best way into 'on' at k came from 'off' (a start)
    for k in range(n):
        stay, started = v_on, v_off + start
        if started < stay:
            from_off_to_on[k] = 1
            on_k = started + cost_on[k]
        else:
            on_k = stay + cost_on[k]
        if v_on < v_off:
            from_on_to_off[k] = 1
            off_k = v_on + cost_off[k]
        else:
            off_k = v_off + cost_off[k]
        v_on, v_off = on_k, off_k
    schedule = np.zeros(n, dtype=bool)
    state = v_on < v_off
    for k in range(n - 1, -1, -1):
        schedule[k] = state
        state = not from_off_to_on[k] if state else bool(from_on_to_off[k])
    return schedule
