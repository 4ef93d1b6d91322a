"""TB-LP's local search on the engine-on intervals of a schedule (beyond the paper).

With a start cost or a minimum on-time the schedules of the threshold rules change by whole
intervals as the price moves, so the best of them can be far from the optimum. Starting from the
best schedule of a :class:`~hev_ems.algorithms.tblp_search.Search`, intervals are dropped,
joined, moved, relocated and traded against each other; a move is kept when the scheduled LP's J
(Eq. 37) falls. It runs in the TPBVP of the whole horizon (Algorithm 1, after the price rule) and,
when the MPBVP (Algorithm 2) split the cycle, on the whole cycle with the path bounds.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from hev_ems.algorithms.tblp_search import Search
from hev_ems.problems import engine_starts

TRANSFER_REACH = 2
"""How many intervals away :func:`_interval_moves` moves engine-on time."""

INTERVAL_MOVES = (32, 8, 2, 1)
"""Steps by which :func:`improve_intervals` moves an end of an engine-on interval."""

TRANSFER_SIZES = tuple((d, d) for d in INTERVAL_MOVES) + ((32, 64), (64, 32))
"""(grown, shrunk) step counts of the transfers of :func:`_interval_moves`: as much engine-on
time, and at the largest size also twice or half as much. The scheduled LP runs the engine
harder where it runs for less time, so the optimum can trade unequal times: on EUDC with the
lower bound at 0.4 (convex vehicle) it charges over steps [48, 106) instead of [48, 71) and
drives electrically until 251 instead of 188; the equal transfers on the way there are all
worse (+0.1 % and more, a ridge between the two) and TB-LP stopped 1.06 % above DP."""

INTERVAL_BUDGET = 160
"""Most scheduled LPs :func:`improve_intervals` solves on the whole horizon without bounds."""

BOUNDED_BUDGET = 120
"""Most scheduled LPs it solves on the whole horizon with the path bounds (after MPBVP): each
of them is split at the bounds, so they cost several times as much (convex vehicle, NEDC with
the lower bound at 0.4: 40 LPs left TB-LP +0.52 % above DP, 120 leave +0.23 %)."""


def on_intervals(schedule: np.ndarray) -> list[tuple[int, int]]:
    """The on-intervals [start, stop) of a schedule."""
    edges = np.diff(np.concatenate(([0], schedule.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(),
                    strict=True))


def _interval_moves(current: np.ndarray, relocate: bool = False) -> list[np.ndarray]:
    """The neighbours of a schedule that :func:`improve_intervals` tries.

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
    runs = on_intervals(current)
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


def improve_intervals(
    search: Search,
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
