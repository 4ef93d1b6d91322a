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
    end_credit: float = 0.0,
) -> tuple[np.ndarray, float]:
    """The engine schedule that minimises the priced cost at ``price``, and its battery use.

    Without a start cost each step runs the engine where that is cheaper at the price. With
    one (``start_cost_w`` = start fuel / Ts, so that it adds to the per-step powers), the best
    on/off sequence is a shortest path through two states per step (off, on), an off-to-on
    move costing the start: O(N), exact for the priced (Lagrangian) problem. With a minimum
    on-time (``min_on_steps`` > 1; ``hold_steps`` of it left from before step 0) the path has
    a block per start (:func:`min_on_path`), O(N). ``end_credit`` (two-state
    path only): see :func:`two_state_runs`.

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
        schedule = two_state_runs(cost_on - cost_off, start_cost_w, initially_on, end_credit)
    use = float(np.sum(np.where(schedule, use_on, use_off)))
    return schedule, use


def two_state_runs(advantage_w: np.ndarray, start: float, initially_on: bool,
                   end_credit: float = 0.0) -> np.ndarray:
    """:func:`two_state_path` over runs of steps instead of steps: the same optimum, faster.

    The runs alternate between steps where the engine pays (advantage < 0) and where it does
    not. Some optimum runs each run whole or not at all: engine-on steps inside a run where it
    does not pay only help when they join the runs on both sides (else dropping them costs no
    more and saves a start or nothing), and inside a run where it pays, running one step
    means running all (each more step lowers the cost and never adds a start). So the path is
    found over the runs, each costing its steps' summed advantage (cost off = 0).

    ``end_credit`` (0 to 1; 0: the path as it is) is for a horizon cut short of the drive:
    there an engine still running at the last step can run on without a start, which the path
    does not see, so a run whose gain lies mostly beyond the end never pays its start (convex
    car, 10 steps, 5 g per start: not in synthetic-1's 66 km/h cruise even at a price of 3.76,
    and the battery ran down to its bound). With a credit, a run that pays up to the
    last step is taken to last as long again beyond it: its gain counts twice, the added part
    capped at one start and scaled by ``end_credit``.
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
    run_cost = cost.tolist()
    if end_credit > 0.0 and pays[-1]:
        run_cost[-1] -= end_credit * min(start, -run_cost[-1])
    runs = two_state_path(run_cost, [0.0] * first.size, start, initially_on)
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
    """Cheapest on/off sequence with a start cost and a minimum on-time, O(N).

    A start at step k commits the engine to the block [k, k + L_k), L_k = min(m, steps to the
    first that cannot run or to the end), as :func:`hev_ems.powertrain.model.hold_min_on` holds it;
    after the block the engine runs freely (stays on or stops). Two values per step: the
    cheapest cost of the steps before k with the engine off, and with it on and its hold done;
    a block is a jump from the first to the second at its end (prefix sums give its cost).
    ``advantage_w`` is cost on minus cost off per step (nan or inf: the engine cannot run);
    ``hold_steps`` the steps from step 0 that an engine running before the horizon must still
    run.
    """
    d = np.asarray(advantage_w, dtype=float)
    d = np.where(np.isnan(d), np.inf, d)
    n = d.size
    m = max(int(min_on_steps), 1)
    can = np.isfinite(d)
    # L_k: steps from k to the first that cannot run (0 where k cannot), at most m
    steps = np.arange(n)
    blocked = np.minimum.accumulate(np.where(can, n, steps)[::-1])[::-1]  # first j >= k
    reach = blocked - steps
    length = np.minimum(reach, m)
    prefix = np.concatenate(([0.0], np.cumsum(np.where(can, d, 0.0))))
    block = (prefix[steps + length] - prefix[:n] + start).tolist()
    ends = (steps + length).tolist()
    adv = d.tolist()
    ok = can.tolist()
    inf = math.inf
    off = [inf] * (n + 1)  # off[k]: steps < k done, engine off before step k
    on = [inf] * (n + 1)  # on[k]: engine on before step k, its hold done
    off_from = bytearray(n + 1)  # 1: off[k] came from on[k-1] (a stop)
    on_from = [-1] * (n + 1)  # -1: on[k] continued from on[k-1]; else the block's start
    if initially_on:
        h = min(max(hold_steps, 0), int(reach[0]) if n else 0)
        on[h] = float(prefix[h])
        on_from[h] = -2  # the hold from before step 0 (h = 0: the state before step 0)
    else:
        off[0] = 0.0
    for k in range(n):
        v_off, v_on = off[k], on[k]
        # stay off (or be forced off), or stop a running engine
        if v_on < v_off:
            off[k + 1], off_from[k + 1] = v_on, 1
        else:
            off[k + 1] = v_off
        if ok[k]:
            if v_on + adv[k] < on[k + 1]:
                on[k + 1], on_from[k + 1] = v_on + adv[k], -1
            e = ends[k]
            if v_off + block[k] < on[e]:
                on[e], on_from[e] = v_off + block[k], k
    schedule = np.zeros(n, dtype=bool)
    state_on = on[n] < off[n]
    k = n
    while k > 0:
        if state_on:
            how = on_from[k]
            if how == -1:
                schedule[k - 1] = True
                k -= 1
            elif how == -2:  # the initial hold: steps [0, k)
                schedule[:k] = True
                k = 0
            else:  # a block [how, k) started from off
                schedule[how:k] = True
                k = how
                state_on = False
        else:
            state_on = bool(off_from[k])
            k -= 1
    return schedule
