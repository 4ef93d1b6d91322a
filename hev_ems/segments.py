"""Splitting at battery-bound violations: Algorithm 2 (MPBVP) of the paper, for both bounds.

A two-point solver (initial and final battery energy given, path bounds ignored) is applied to
the whole horizon; where its battery trajectory leaves [E_min, E_max], the horizon is split at the
worst violation, the battery energy there is fixed to the violated bound, and both parts are
solved again, until every part respects the bounds. The paper splits at the minimum of the
trajectory for the lower bound only and continues left to right; this is the same recursion,
extended to the upper bound (the worst violation of either bound is split first).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

T = TypeVar('T')


@dataclass(frozen=True, kw_only=True, slots=True)
class Segment(Generic[T]):
    """One solved two-point part [start, stop) of the horizon.

    Attributes:
        start, stop: step range.
        initial_energy_j, final_energy_j: boundary conditions of the part [J].
        result: what the two-point solver returned.
    """

    start: int
    stop: int
    initial_energy_j: float
    final_energy_j: float
    result: T


def split_at_violations(
    solve: Callable[[int, int, float, float], tuple[T, np.ndarray]],
    steps: int,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float,
    max_energy_j: float,
    tolerance_j: float,
    max_parts: int | None = None,
) -> tuple[list[Segment[T]], int]:
    """Solve a multi-point boundary value problem as a sequence of two-point ones.

    Args:
        solve: ``solve(start, stop, e_start, e_stop)`` -> (result, battery energy at steps
            start..stop, stop - start + 1 values) for the part [start, stop).
        steps: horizon length N.
        initial_energy_j: E_b[0] [J].
        target_energy_j: E_b[N] [J].
        min_energy_j: path lower bound [J] (-inf to ignore it).
        max_energy_j: path upper bound [J] (+inf to ignore it).
        tolerance_j: violations up to this size are accepted [J].
        max_parts: stop splitting after this many parts (None: until feasible).

    Returns:
        The accepted parts in time order, and the number of two-point solves.
    """
    pending: list[tuple[int, int, float, float]] = [(0, steps, initial_energy_j, target_energy_j)]
    accepted: list[Segment[T]] = []
    solves = 0
    limit = max_parts if max_parts is not None else steps
    while pending:
        start, stop, e0, e1 = pending.pop()
        result, energy = solve(start, stop, e0, e1)
        solves += 1
        interior = energy[1:-1]
        below = min_energy_j - interior
        above = interior - max_energy_j
        violation = np.maximum(below, above)
        if (
            interior.size == 0
            or float(np.max(violation)) <= tolerance_j
            or len(accepted) + len(pending) + 2 > limit
        ):
            accepted.append(
                Segment(
                    start=start, stop=stop, initial_energy_j=e0, final_energy_j=e1, result=result
                )
            )
            continue
        k = int(np.argmax(violation))
        split = start + 1 + k
        bound = min_energy_j if below[k] >= above[k] else max_energy_j
        pending.append((split, stop, bound, e1))  # solved after the left part, as in Alg. 2
        pending.append((start, split, e0, bound))
    accepted.sort(key=lambda seg: seg.start)
    return accepted, solves


def join_parts(parts: list[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate the trajectories of consecutive parts (LP variable names).

    The battery energy keeps one value at each junction; the terminal slacks of all parts are
    summed, so that a shortfall at a split point still marks the whole as needing slack.
    """
    out: dict[str, np.ndarray] = {}
    for name in parts[0]:
        if name == 'battery_energy_j':
            out[name] = np.concatenate(
                [np.asarray(parts[0][name])[:1]] + [np.asarray(p[name])[1:] for p in parts]
            )
        elif name == 'terminal_slack_j':
            out[name] = np.array([sum(float(p[name][0]) for p in parts)])
        else:
            out[name] = np.concatenate([np.asarray(p[name]) for p in parts])
    return out
