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
    min_on_steps: int = 0,
    hold_steps: int = 0,
) -> tuple[np.ndarray, float]:
    """The engine schedule that minimises the priced cost at ``price``, and its battery use.

    Without a start cost each step runs the engine where that is cheaper at the price. With
    one (``start_cost_w`` = start fuel / Ts, so that it adds to the per-step powers), the best
    on/off sequence is a shortest path through two states per step (off, on), an off-to-on
    move costing the start: O(N), exact for the priced (Lagrangian) problem. With a minimum
    on-time (``min_on_steps`` > 1; ``hold_steps`` of it left from before step 0) the path has
    a state per step still to run (:func:`min_on_path`), O(N m).

    Returns:
        The schedule and the sum of its steps' P_i [W].
    """
    cost_on, cost_off, use_on, use_off = step_costs_w(tables, rows, price)
    cost_on = np.where(available, cost_on, np.inf)
    if min_on_steps > 1:
        schedule = min_on_path(cost_on - cost_off, max(start_cost_w, 0.0), initially_on,
                               min_on_steps, hold_steps)
    elif start_cost_w <= 0.0:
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


def min_on_path(advantage_w: np.ndarray, start: float, initially_on: bool, min_on_steps: int,
                hold_steps: int = 0) -> np.ndarray:
    """Cheapest on/off sequence with a start cost and a minimum on-time (Viterbi, m + 1 states).

    States per step: off, and on with r = 0..m-1 steps still to run after this one (r > 0: the
    engine may not stop). A start enters r = m - 1; r > 0 moves to r - 1, or to off where the
    engine cannot run (advantage inf: the hold ends there, as in
    :func:`hev_ems.problems.hold_min_on`); r = 0 stays on or stops. ``advantage_w`` is cost on
    minus cost off per step (nan or inf: the engine cannot run); ``hold_steps`` the steps from
    step 0 that an engine running before the horizon must still run (at most m - 1).
    """
    d = np.asarray(advantage_w, dtype=float)
    d = np.where(np.isnan(d), np.inf, d).tolist()
    n = len(d)
    m = max(int(min_on_steps), 1)
    inf = math.inf
    top = m - 1  # the state a start enters
    v_off = inf if initially_on else 0.0
    v_on = [inf] * m  # v_on[r]: engine on in the step before, r steps still to run from now
    if initially_on:
        v_on[min(max(hold_steps, 0), top)] = 0.0
    # choice[k]: how each state of step k was entered: off <- 0 off, 1 on r=0, 2 forced (r>0);
    # on r=0 <- 0 from on r=0, 1 from on r=1 (or a start when m = 1)
    off_from = bytearray(n)
    on0_from = bytearray(n)
    forced_from = [0] * n  # the r (> 0) an off state was forced from
    for k in range(n):
        cost = d[k]
        # off at k
        best_off, how, forced_r = v_off, 0, 0
        if v_on[0] < best_off:
            best_off, how = v_on[0], 1
        if cost == inf:  # the engine cannot run: a hold ends here
            for r in range(1, m):
                if v_on[r] < best_off:
                    best_off, how, forced_r = v_on[r], 2, r
        off_from[k], forced_from[k] = how, forced_r
        if cost == inf:
            v_off, v_on = best_off, [inf] * m
            continue
        new_on = [inf] * m
        # on, r = 0: from on r = 0 (stays) or on r = 1 (the hold ends); m = 1: or a start
        stay = v_on[0]
        prev = v_on[1] if m > 1 else v_off + start
        if prev < stay:
            new_on[0], on0_from[k] = prev + cost, 1
        else:
            new_on[0] = stay + cost
        for r in range(1, m - 1):  # forced
            new_on[r] = v_on[r + 1] + cost
        if m > 1:
            new_on[top] = v_off + start + cost
        v_off, v_on = best_off, new_on
    schedule = np.zeros(n, dtype=bool)
    # the end: the cheapest state (a hold cut by the end of the horizon is allowed)
    state = -1 if v_off <= min(v_on) else int(np.argmin(v_on))  # -1: off, else r
    for k in range(n - 1, -1, -1):
        if state < 0:
            schedule[k] = False
            how = off_from[k]
            state = -1 if how == 0 else (0 if how == 1 else forced_from[k])
        else:
            schedule[k] = True
            if state == 0:
                if on0_from[k]:
                    state = 1 if m > 1 else -1
                else:
                    state = 0
            elif state == top:
                state = -1  # a start
            else:
                state = state + 1
    return schedule
