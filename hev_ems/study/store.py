"""The one home of pyarrow: a study's results as a Parquet dataset (adapter).

Rows stream to ``DIR/parts/part-<run>-<first case>-<n>.parquet`` as batches finish, each part
written to a temporary name and renamed, so a part on disk is always whole and an interruption
loses at most the batches in flight. When every case is done the parts are merged into
``DIR/results.parquet``, sorted by case index, so the file does not depend on the number of
workers or on the order in which cases finished. ``--resume`` reads both to skip done cases
and runs the cases whose row is an unexpected error again; of several rows of one case the
newest run's wins.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from hev_ems.errors import ConfigError
from hev_ems.study.cases import UNEXPECTED

RESULTS = 'results.parquet'
PARTS = 'parts'
MANIFEST = 'study.json'

_TYPES = {'int': pa.int64(), 'float': pa.float64(), 'str': pa.string(), 'bool': pa.bool_(),
          'floats': pa.list_(pa.float64())}


def schema(columns: Mapping[str, str]) -> pa.Schema:
    """The Arrow schema of column name -> type name ('int', 'float', 'str', 'floats')."""
    return pa.schema([(name, _TYPES[kind]) for name, kind in columns.items()])


class ResultStore:
    """The results folder of one study."""

    def __init__(self, out: Path, columns: Mapping[str, str]) -> None:
        self.out = out
        self.columns = dict(columns)
        self.schema = schema(columns)
        self.run = 1  # this run's number, in its parts' names (set by open)

    @property
    def results_path(self) -> Path:
        """The merged results file."""
        return self.out / RESULTS

    def check(self, manifest: Mapping[str, Any], resume: bool) -> None:
        """Check that the folder can take this study (writes nothing).

        Raises:
            ConfigError: the folder holds results and ``resume`` is false, or it holds another
                study's results.
        """
        path = self.out / MANIFEST
        if path.exists():
            old = json.loads(path.read_text(encoding='utf-8'))
            if not resume:
                raise ConfigError(f'--out {self.out} already holds a study: add --resume to '
                                  'finish it, or choose another folder')
            if old.get('cases_hash') != manifest['cases_hash']:
                raise ConfigError(f'--out {self.out} holds a study of other cases (another '
                                  'spec): resume only with the spec that started it')
        elif self.out.exists() and any(self.out.iterdir()) and not resume:
            raise ConfigError(f'--out {self.out} is not empty and holds no study')

    def open(self, manifest: Mapping[str, Any], resume: bool) -> tuple[set[str], set[str]]:
        """Check the folder, create it; the case ids done, and those to run again.

        Raises:
            ConfigError: as :meth:`check`.
        """
        self.check(manifest, resume)
        path = self.out / MANIFEST
        (self.out / PARTS).mkdir(parents=True, exist_ok=True)
        _write_atomic(path, (json.dumps(dict(manifest), indent=2) + '\n').encode())
        self.run = 1 + max((_run_of(f) for f in self._files()), default=0)
        return self.done_ids()

    def done_ids(self) -> tuple[set[str], set[str]]:
        """Case ids on disk that are done, and those to run again.

        A case is run again when its newest row is an unexpected error (a bug, or a resource
        such as memory). One that ended in an hev_ems error (a vehicle too weak for its
        cycle, a bad input) is done: it would fail the same way again.
        """
        done: set[str] = set()
        again: set[str] = set()
        for f in self._files():
            table = pq.read_table(f, columns=['case_id', 'error_type'])
            for case_id, kind in zip(table.column('case_id').to_pylist(),
                                     table.column('error_type').to_pylist(), strict=True):
                if case_id not in done and case_id not in again:
                    unexpected = str(kind or '').startswith(UNEXPECTED)
                    (again if unexpected else done).add(case_id)
        return done, again

    def write(self, rows: Sequence[Mapping[str, Any]]) -> Path:
        """Write rows as one new part (whole or not at all)."""
        first = min(int(r['case_index']) for r in rows)
        path = self.out / PARTS / f'part-{self.run:04d}-{first:09d}-{len(rows)}.parquet'
        table = pa.Table.from_pylist([self._row(r) for r in rows], schema=self.schema)
        tmp = path.with_suffix('.tmp')
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        return path

    def merge(self) -> Path:
        """Merge every part (and an earlier merge) into results.parquet, sorted by case."""
        files = self._files()
        tables = [pq.read_table(f, schema=self.schema) for f in files]
        table = pa.concat_tables(tables) if tables else self.schema.empty_table()
        table = _unique(table).sort_by('case_index')
        tmp = self.out / (RESULTS + '.tmp')
        pq.write_table(table, tmp)
        os.replace(tmp, self.results_path)
        # oldest first: interrupted here, the parts left are newer than every row they would
        # shadow in results.parquet (an older run's error row must not win over the merge)
        for f in reversed(files):
            if f.parent.name == PARTS:
                f.unlink()
        return self.results_path

    def read(self) -> list[dict[str, Any]]:
        """Every row on disk, sorted by case index."""
        files = self._files()
        if not files:
            return []
        table = pa.concat_tables([pq.read_table(f, schema=self.schema) for f in files])
        return _unique(table).sort_by('case_index').to_pylist()

    def _files(self) -> list[Path]:
        """The files on disk, newest run first: parts by run, then the last merge."""
        parts = list((self.out / PARTS).glob('*.parquet')) if (self.out / PARTS).exists() \
            else []
        files = sorted(parts, key=lambda f: (-_run_of(f), f.name))
        if self.results_path.exists():
            files.append(self.results_path)
        return files

    def _row(self, row: Mapping[str, Any]) -> dict[str, Any]:
        out = {}
        for name, kind in self.columns.items():
            value = row.get(name)
            if value is not None and kind == 'float':
                value = float(value)
            elif value is not None and kind == 'str' and not isinstance(value, str):
                value = json.dumps(value)
            out[name] = value
        return out


def read_results(path: Path) -> list[dict[str, Any]]:
    """Rows of a results file (or a study folder's results.parquet), as plain dicts."""
    if path.is_dir():
        path = path / RESULTS
    return pq.read_table(path).to_pylist()


def _run_of(part: Path) -> int:
    """The run that wrote a part: ``part-<run>-<first>-<n>``; 0 for ``part-<first>-<n>``."""
    fields = part.stem.split('-')
    return int(fields[1]) if len(fields) == 4 else 0


def _unique(table: pa.Table) -> pa.Table:
    """The first row of each case id.

    That is the newest run's (the files are read newest first), or one of the two copies that
    a merge interrupted before it removed its parts leaves.
    """
    seen: set[str] = set()
    keep = []
    for i, case_id in enumerate(table.column('case_id').to_pylist()):
        if case_id not in seen:
            seen.add(case_id)
            keep.append(i)
    return table if len(keep) == table.num_rows else table.take(keep)


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_bytes(data)
    os.replace(tmp, path)
