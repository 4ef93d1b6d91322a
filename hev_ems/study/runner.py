"""A study end to end: cases in batches on the engine, rows streamed to the store."""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hev_ems import __version__
from hev_ems.errors import ConfigError
from hev_ems.progress import Progress, count
from hev_ems.study.cases import COLUMNS, UNEXPECTED, make_batches, run_batch
from hev_ems.study.engine import Engine, EngineOptions
from hev_ems.study.spec import Case, Study, dotted_value
from hev_ems.study.store import ResultStore

COST_S = {'tblp': 0.03, 'relaxed': 0.02, 'ecms': 0.1, 'dp': 0.6, 'milp': 10.0, 'online': 5.0}
"""Rough cost of one NEDC case per method [s], to size batches (not a measurement)."""

TASK_TARGET_S = 1.0
"""A batch should take about this long: scheduling costs ~1 ms per task, so < 1 %."""

BATCHES_PER_WORKER = 8
"""At least this many batches per worker, so the last ones do not leave workers idle."""


@dataclass(frozen=True, kw_only=True, slots=True)
class StudyRun:
    """What a run did.

    Attributes:
        total: cases in the study.
        skipped: cases already on disk (resume).
        ran: cases run now.
        retried: of those, cases whose row on disk was an unexpected error (resume runs them
            again).
        failed: rows of this run with an error.
        unexpected: of those, errors that are not hev_ems errors (bugs).
        batches: tasks submitted.
        batch_size: cases per task.
        wall_time_s: wall time of the run [s].
        engine: where it ran.
        results: the merged results file.
    """

    total: int
    skipped: int
    ran: int
    retried: int
    failed: int
    unexpected: int
    batches: int
    batch_size: int
    wall_time_s: float
    engine: str
    results: Path


def columns(study: Study) -> dict[str, str]:
    """The result columns of a study (the fixed ones plus its varied keys).

    A varied vehicle key is a 'float' column when the vehicle YAML holds a number there, else
    a 'str' one: text as it is, lists and mappings (the gear ratios) as JSON text. A varied
    supervisor parameter's column is typed by its values the same way.
    """
    cols = dict(COLUMNS)
    vehicle = next(iter(study.vehicles.values()), None)
    for key in study.vary_keys:
        number = vehicle is not None and _kind([dotted_value(vehicle, key)]) in ('int', 'float')
        cols[f'vehicle.{key}'] = 'float' if number else 'str'
    for key in study.supervisor_keys:
        values = [dict(c.supervisor).get(key) for c in study.cases if c.kind == 'online']
        cols[f'supervisor.{key}'] = _kind(values)
    return cols


def _kind(values: Sequence[Any]) -> str:
    """The column type that holds every value: 'bool', 'int', 'float', else 'str' (JSON)."""
    given = [v for v in values if v is not None]
    if given and all(isinstance(v, bool) for v in given):
        return 'bool'
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in given):
        return 'str'
    return 'int' if all(isinstance(v, int) for v in given) else 'float'


def cases_hash(study: Study) -> str:
    """A hash of every case id, in order: the identity of a study's results."""
    h = hashlib.sha256()
    for c in study.cases:
        h.update(c.case_id.encode())
    return h.hexdigest()[:16]


NEDC_STEPS = 1180
"""The length COST_S is given for; an online case over a bag counts as that long."""


def rough_cpu_s(study: Study) -> float:
    """A rough CPU time of every case of a study [s], to say before it starts.

    COST_S per method, scaled by the length of each case's cycle. Not a measurement: a MILP's
    time in particular varies by orders of magnitude with the vehicle and the bounds.
    """
    total = 0.0
    for c in study.cases:
        data = study.cycles.get(c.cycle)
        steps = data.cycle.steps if data is not None else NEDC_STEPS
        total += COST_S.get(c.method, 1.0) * steps / NEDC_STEPS
    return total


def batch_size(cases: Sequence[Case], workers: int) -> int:
    """Cases per task: about TASK_TARGET_S of work, and enough tasks to balance the workers."""
    if not cases:
        return 1
    cost = max(COST_S.get(c.method, 1.0) for c in cases)
    by_time = max(1, int(TASK_TARGET_S / cost))
    by_balance = max(1, math.ceil(len(cases) / (workers * BATCHES_PER_WORKER)))
    return min(by_time, by_balance)


def run_study(
    study: Study,
    out: Path,
    engine: EngineOptions,
    *,
    resume: bool = False,
    size: int | None = None,
    progress: bool = True,
    on_batch: Callable[[list[dict[str, Any]]], None] | None = None,
) -> StudyRun:
    """Run every case not yet on disk; rows are written as each batch finishes.

    Args:
        study: the expanded spec.
        out: results folder.
        engine: where to run.
        resume: skip the cases already in ``out``, except those whose row is an unexpected
            error, which run again (else ``out`` must hold no study).
        size: cases per task (default: :func:`batch_size`).
        progress: show a progress bar on stderr.
        on_batch: called with each batch's rows after they are on disk.

    Raises:
        ConfigError: ``out`` holds another study, or results without ``resume``.
    """
    if size is not None and size < 1:
        raise ConfigError(f'--batch-size = {size} must be at least 1')
    store = ResultStore(out, columns(study))
    manifest = {'hev_ems_version': __version__, 'cases': len(study.cases),
                'cases_hash': cases_hash(study)}
    store.check(manifest, resume)  # before a cluster starts
    started = time.perf_counter()
    failed = unexpected = 0
    with Engine(engine) as eng:
        done, errors = store.open(manifest, resume)  # made once the cluster is there
        todo = [c for c in study.cases if c.case_id not in done]
        retried = sum(c.case_id in errors for c in todo)
        n = size or batch_size(todo, eng.workers)
        batches = make_batches(study, todo, n)
        bar = Progress(len(todo), f'{count(len(todo), "case")} on {count(eng.workers, "worker")}',
                       enabled=progress and bool(todo))
        for rows in eng.imap_unordered(run_batch, batches):
            store.write(rows)
            for r in rows:
                failed += r.get('error') is not None
                unexpected += str(r.get('error_type') or '').startswith(UNEXPECTED)
            bar.update(len(rows))
            if on_batch is not None:
                on_batch(rows)
        bar.close()
        description = eng.description
    path = store.merge()
    return StudyRun(total=len(study.cases), skipped=len(study.cases) - len(todo), ran=len(todo),
                    retried=retried, failed=failed, unexpected=unexpected,
                    batches=len(batches), batch_size=n,
                    wall_time_s=time.perf_counter() - started, engine=description, results=path)


def run_inline(study: Study, cases: Sequence[Case] | None = None) -> list[dict[str, Any]]:
    """Rows of the given cases (default all) in this process, in case order (no store)."""
    todo = list(study.cases if cases is None else cases)
    return [row for batch in make_batches(study, todo, len(todo) or 1)
            for row in run_batch(batch)]

