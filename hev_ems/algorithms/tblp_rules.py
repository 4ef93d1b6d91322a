"""TB-LP's threshold rules: from a relaxed solution or a price to a feasible engine schedule.

The TPBVP of Algorithm 1 turns a threshold into an engine schedule (Eq. 33) and bisects on the
threshold with the scheduled LP (Eqs. 35-37) as the test of feasibility:

- :func:`paper_rule`: Algorithm 1 as published, the threshold b_th on b_e^rlx, the largest
  feasible one;
- :func:`price_rule`: the threshold on the battery-energy price lambda, the lowest feasible one,
  then a bisection on the steps that switch there;
- :func:`lagrangian_rule` (beyond the paper, convex maps or a start cost): the schedules around
  the price whose priced plan (:func:`~hev_ems.algorithms.priced.lagrangian_plan`) just meets the
  final energy.

Each evaluates its schedules through a :class:`~hev_ems.algorithms.tblp_search.Search`, which
keeps the feasible schedule with the lowest J.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from hev_ems.algorithms.tblp_intervals import on_intervals
from hev_ems.algorithms.tblp_search import Search

PRICE_STEP = 1.25
"""Factor by which the price rule widens its bracket."""

MIN_PRICE = 1e-3
"""Below this battery-energy price the price rule stops looking for a lower bracket end [-]."""


def paper_rule(search: Search, b_rlx: np.ndarray, tol: float) -> tuple[np.ndarray, float]:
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


def price_rule(
    search: Search,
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
    search: Search, advantage: Callable[[float], np.ndarray], low: float, high: float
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


def lagrangian_rule(
    search: Search,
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
            extra = [(a, b) for a, b in on_intervals(plan(price)[0] & search.avail)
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
"""Multiples of the bracket price whose plans' new intervals :func:`lagrangian_rule` adds."""

INTERVAL_ADDITIONS = 12
"""Most new intervals :func:`lagrangian_rule` adds one by one at each price factor."""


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
