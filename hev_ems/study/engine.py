"""The one home of Dask: run batches of work on a ``distributed`` cluster (adapter).

``local`` starts a :class:`distributed.LocalCluster` on this machine (one single-threaded
worker process per core), bound to 127.0.0.1 with its HTTP endpoint on a loopback port only;
``tcp://HOST:PORT`` connects to a running scheduler (``dask scheduler`` and ``dask worker``
processes with hev_ems installed); ``inline`` runs the batches in this process, one after the
other, for small jobs where starting workers costs more than the work.

Only a bounded number of batches is in flight at once (a few per worker), so memory stays flat
for 10^6 cases and an interruption loses at most those batches.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

from hev_ems.errors import ConfigError

T = TypeVar('T')
R = TypeVar('R')

LOOPBACK = '127.0.0.1'
IN_FLIGHT_PER_WORKER = 3
"""Batches queued per worker: enough to keep it busy, few enough to lose little."""


@dataclass(frozen=True, kw_only=True, slots=True)
class EngineOptions:
    """Where work runs.

    Attributes:
        scheduler: 'local', 'inline' or a scheduler address 'tcp://HOST:PORT'.
        workers: worker processes of a local cluster (default: the cores).
        timeout_s: give up when the work has not finished after this long [s] (default
            never; the tests bound their clusters with it).
    """

    scheduler: str = 'local'
    workers: int | None = None
    timeout_s: float | None = None

    def __post_init__(self) -> None:
        s = self.scheduler
        if s not in ('local', 'inline') and not (s.startswith('tcp://') and ':' in s[6:]):
            raise ConfigError(f'--scheduler = {s!r} must be local, inline or tcp://HOST:PORT')
        if self.workers is not None and not (isinstance(self.workers, int) and self.workers >= 1):
            raise ConfigError(f'--workers = {self.workers!r} must be an integer >= 1')
        if self.workers is not None and s.startswith('tcp://'):
            raise ConfigError('--workers applies to a local cluster; a scheduler at '
                              f'{s} has the workers that were started for it')
        if self.workers is not None and s == 'inline':
            raise ConfigError(f'--workers {self.workers} applies to a local cluster; '
                              '--scheduler inline runs every case in this process (give '
                              '--scheduler local for a local cluster)')

    def local_workers(self) -> int:
        """Worker processes of a local cluster."""
        return self.workers or os.cpu_count() or 1


class Engine:
    """A connection to a cluster (or none, inline); use as a context manager."""

    def __init__(self, options: EngineOptions) -> None:
        self.options = options
        self._cluster: Any = None
        self._client: Any = None

    def __enter__(self) -> Engine:
        if self.options.scheduler == 'inline':
            return self
        import dask
        from distributed import Client, LocalCluster

        # The nanny's default MALLOC_TRIM_THRESHOLD_=65536 makes glibc hand memory back after
        # every large numpy temporary: TB-LP then spends 10-25 % more CPU in page faults
        # (measured). Workers keep one BLAS thread each, as by default.
        environ = {k: v for k, v in dask.config.get('distributed.nanny.pre-spawn-environ').items()
                   if k != 'MALLOC_TRIM_THRESHOLD_'}
        # Background work every process does whatever the load: the event-loop watchdog (every
        # 20 ms by default), the resource monitor (500 ms) and the workers' statistical
        # profiler (10 ms, for the dashboard) cost about 3 % of a core in the scheduler and in
        # every worker; so configured, a third of that (measured).
        quiet = {'distributed.nanny.pre-spawn-environ': environ,
                 'distributed.worker.profile.enabled': False,
                 'distributed.admin.tick.interval': '200ms',
                 'distributed.admin.tick.limit': '10s',
                 'distributed.admin.system-monitor.interval': '2s'}
        with warnings.catch_warnings(), dask.config.set(quiet):
            warnings.simplefilter('ignore')  # 'Port in use' notes from other users' clusters
            if self.options.scheduler == 'local':
                self._cluster = LocalCluster(
                    n_workers=self.options.local_workers(), threads_per_worker=1,
                    processes=True, host=LOOPBACK, scheduler_port=0,
                    dashboard_address=f'{LOOPBACK}:0', worker_dashboard_address=None,
                    silence_logs=logging.CRITICAL)
                self._client = Client(self._cluster)
            else:
                try:
                    self._client = Client(self.options.scheduler, timeout=10)
                except OSError as err:
                    raise ConfigError(f'--scheduler {self.options.scheduler}: cannot connect '
                                      f'({err})') from err
        return self

    def __exit__(self, *exc: object) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    @property
    def workers(self) -> int:
        """Workers the work spreads over (1 inline)."""
        if self._client is None:
            return 1
        return max(1, len(self._client.scheduler_info(n_workers=-1)['workers']))

    @property
    def description(self) -> str:
        """Where the work runs, for the user."""
        if self._client is None:
            return 'inline (this process)'
        where = 'local cluster' if self._cluster is not None else 'cluster'
        n = self.workers
        return f'{where} at {self._client.scheduler.address}, {n} worker{"" if n == 1 else "s"}'

    def imap_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        """``fn(item)`` for every item, yielded as each finishes (any order).

        Raises:
            TimeoutError: the work took longer than ``timeout_s``.
            Exception: whatever ``fn`` raises (on the worker), when its result is taken.
        """
        if self._client is None:
            for item in items:
                yield fn(item)
            return
        from distributed import as_completed

        source = iter(items)
        limit = IN_FLIGHT_PER_WORKER * self.workers
        first = [self._client.submit(fn, item, pure=False) for item in _take(source, limit)]
        queue = as_completed(first, timeout=self.options.timeout_s)
        for future in queue:
            result = future.result()
            future.release()
            for item in _take(source, 1):
                queue.add(self._client.submit(fn, item, pure=False))
            yield result


def _take(source: Iterator[T], n: int) -> list[T]:
    out = []
    for _ in range(n):
        try:
            out.append(next(source))
        except StopIteration:
            break
    return out
