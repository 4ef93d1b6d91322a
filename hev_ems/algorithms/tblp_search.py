"""TB-LP's evaluation of engine schedules: the state of one run and the search of one part.

A threshold (Eq. 33) or a Lagrangian plan gives an engine schedule; the scheduled LP with slack
(Eqs. 35-37) tells whether it can meet the request and the final energy. :class:`Run` holds what
the parts of one TB-LP run share (the backend, the deadline, the LP records, the price rule's
engine-on and -off tables); :class:`Search` evaluates the schedules of one part (the TPBVP of
Algorithm 1, on the whole cycle or on an MPBVP part of Algorithm 2), caching repeats and keeping
the feasible schedule with the lowest J.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from hev_ems.backends import Backend
from hev_ems.powertrain.model import StepMaps, hold_min_on
from hev_ems.problems import EnergyProblem
from hev_ems.results import LpRecord
from hev_ems.solution import LpSolution
from hev_ems.stepopt import Candidates, EngineMode, candidates, hull_candidates

if TYPE_CHECKING:
    from hev_ems.algorithms.tblp import TblpOptions


class BudgetExhaustedError(Exception):
    """Raised internally when the deadline passes; carries nothing."""


@dataclass
class Run:
    """State shared by the parts of one TB-LP run."""

    backend: Backend
    options: TblpOptions
    deadline: float | None
    records: list[LpRecord] = field(default_factory=list)
    thresholds: list[float] = field(default_factory=list)
    price_hint: float | None = None
    initial_engine_on: bool = False
    initial_engine_hold_steps: int = 0
    end_credit: float = 0.0
    steps: int = 0
    tables: dict[bool, dict[EngineMode, Candidates]] = field(default_factory=dict)
    root: StepMaps | None = None
    search: Search | None = None
    clock: Callable[[], float] = time.perf_counter

    def check_deadline(self) -> None:
        """Raise :class:`BudgetExhaustedError` once ``clock()`` has reached the deadline."""
        if self.deadline is not None and self.clock() >= self.deadline:
            raise BudgetExhaustedError

    def solve(
        self, problem: EnergyProblem, stage: str, segment: tuple[int, int], threshold: float
    ) -> tuple[LpSolution, LpRecord]:
        """Solve one LP (unless the deadline has passed) and append its record."""
        self.check_deadline()
        started = self.clock()
        sol = self.backend.solve(problem)
        rec = LpRecord(
            stage=stage,
            segment=segment,
            threshold=threshold,
            objective_j=sol.objective,
            slack_j=sol.slack_j(problem.maps.time_step_s),
            solve_time_s=self.clock() - started,
            iterations=sol.iterations,
        )
        self.records.append(rec)
        return sol, rec

    def advantage_tables(self, maps: StepMaps, *, many_prices: bool = True
                         ) -> tuple[dict[EngineMode, Candidates], int]:
        """The engine-on and -off tables of the price rule, and the offset of ``maps`` in them.

        With ``many_prices`` (a search) only the envelopes' vertices: the same per-step minima,
        fewer columns (convex NEDC engine-on: 14 instead of 105); a single price (an online
        horizon) reads the full tables rather than gather them.
        """
        root, offset = maps.origin if maps.origin is not None else (maps, 0)
        if self.root is not root:
            self.tables = {}
            self.root = root
        if many_prices not in self.tables:
            table = hull_candidates if many_prices else candidates
            penalty = self.options.slack_penalty
            self.tables[many_prices] = {
                mode: table(root, mode, penalty) for mode in (EngineMode.ON, EngineMode.OFF)
            }
        return self.tables[many_prices], offset


@dataclass
class _Best:
    solution: LpSolution | None = None
    objective: float = math.inf
    threshold: float = math.nan
    schedule: np.ndarray | None = None

    def offer(
        self, sol: LpSolution, rec: LpRecord, threshold: float, schedule: np.ndarray
    ) -> None:
        if rec.feasible and sol.objective < self.objective:
            self.solution, self.objective = sol, sol.objective
            self.threshold, self.schedule = threshold, schedule


class Search:
    """Evaluates schedules of one part, caching repeats and keeping the best feasible one."""

    def __init__(self, run: Run, template: EnergyProblem, segment: tuple[int, int]) -> None:
        self.run = run
        self.template = template
        self.segment = segment
        self.avail = template.maps.engine_available
        self.best = _Best()
        self.seen: dict[bytes, tuple[LpSolution, LpRecord]] = {}

    def held(self, schedule: np.ndarray) -> np.ndarray:
        """The schedule as evaluated: & available, every start held for the minimum on-time."""
        t = self.template
        return hold_min_on(schedule & self.avail, self.avail, t.maps.min_on_steps,
                           t.initial_engine_on, t.initial_engine_hold_steps)

    def evaluate(self, schedule: np.ndarray, threshold: float) -> bool:
        """Solve the scheduled LP (Eq. 37) of :meth:`held`; True if it needs no slack."""
        asked = np.packbits(schedule & self.avail).tobytes()
        schedule = self.held(schedule)
        key = np.packbits(schedule).tobytes()
        if key != asked and key in self.seen:
            self.seen[asked] = self.seen[key]
        if key in self.seen:
            sol, first = self.seen[key]
            rec = replace(first, threshold=threshold, solve_time_s=0.0, iterations=0, cached=True)
            self.run.records.append(rec)
        else:
            sol, rec = self.run.solve(
                self.template.with_schedule(schedule), 'search', self.segment, threshold
            )
            self.seen[key] = self.seen[asked] = (sol, rec)
        self.best.offer(sol, rec, threshold, schedule)
        return rec.feasible
