"""Solver backends: each solves an :class:`~hev_ems.problems.EnergyProblem`.

``highs`` (HiGHS through highspy) solves every problem and is the reference; ``fast``
(:mod:`hev_ems.backends.fast`) solves the relaxed and scheduled LPs of TB-LP exactly and much
faster. Algorithms take a backend as an argument.
"""

from __future__ import annotations

import enum
from typing import Protocol

from hev_ems.problems import EnergyProblem
from hev_ems.solution import LpSolution


class Backend(Protocol):
    """What an algorithm needs of a solver."""

    name: str

    def solve(self, problem: EnergyProblem, *, time_limit_s: float | None = None) -> LpSolution:
        """Solve a problem; never raises on an infeasible or failed solve (see the status)."""
        ...


class BackendName(enum.Enum):
    """Backends selectable by name (``--backend``)."""

    HIGHS = 'highs'
    FAST = 'fast'


def make_backend(name: BackendName | str, **options: object) -> Backend:
    """Create a backend by name; options go to its constructor."""
    key = BackendName(name) if not isinstance(name, BackendName) else name
    if key is BackendName.HIGHS:
        from hev_ems.backends.highs import HighsBackend

        return HighsBackend(**options)  # type: ignore[arg-type]
    from hev_ems.backends.fast import FastBackend

    return FastBackend(**options)  # type: ignore[arg-type]
