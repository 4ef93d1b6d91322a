"""``hev-ems study SPEC.yaml``: a large study on Dask, results as a Parquet dataset."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hev_ems.cli.common import out_folder, print_json, warn
from hev_ems.errors import ConfigError, InfeasibleError
from hev_ems.progress import count, duration
from hev_ems.study.engine import EngineOptions

LARGE_CPU_S = 86400.0
"""A study estimated above this much CPU time [s] is warned about before it starts."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``study`` sub-command."""
    p = sub.add_parser('study', help='a grid or list of cases (vehicles x cycles x battery x '
                                     'methods, online drives) on Dask, results in Parquet')
    p.add_argument('spec', type=spec_file, help='the study spec (YAML; see README)')
    p.add_argument('--out', type=out_folder, required=True,
                   help='results folder: results.parquet, summary.json, PNGs')
    add_engine_args(p, default='local')
    p.add_argument('--resume', action='store_true',
                   help='finish the study in --out (after an interruption): skip its cases, '
                        'except those that ended in an unexpected error, which run again')
    p.add_argument('--batch-size', type=int, default=None,
                   help='cases per task (default: about 1 s of work per task)')
    p.add_argument('--no-plots', action='store_true', help='write no PNG files')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(handler=cmd_study)


def add_engine_args(p: argparse.ArgumentParser, default: str) -> None:
    """--scheduler and --workers (shared with scan and tune)."""
    p.add_argument('--scheduler', default=default, metavar='local|inline|tcp://HOST:PORT',
                   help='local: a Dask LocalCluster on 127.0.0.1 (one worker per core); '
                        'inline: this process; tcp://HOST:PORT: a running dask scheduler '
                        f'(default {default})')
    p.add_argument('--workers', type=int, default=None,
                   help='workers of the local cluster (default: the cores)')


def engine_options(args: argparse.Namespace) -> EngineOptions:
    """The engine the arguments ask for.

    Raises:
        ConfigError: a bad --scheduler or --workers.
    """
    return EngineOptions(scheduler=args.scheduler, workers=args.workers)


def spec_file(text: str) -> Path:
    """Argparse type: the path of a study spec, not empty (Path('') would be the folder '.')."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f'{text!r} is an empty path, expected a study spec YAML')
    return Path(text)


def cmd_study(args: argparse.Namespace) -> int:
    """``hev-ems study``: every check before any work, then the run, then the summary."""
    from hev_ems.study import summary
    from hev_ems.study.runner import rough_cpu_s, run_study
    from hev_ems.study.spec import load_spec

    engine = engine_options(args)
    if args.spec.is_dir():
        raise ConfigError(f'{args.spec} is a folder, expected a study spec YAML')
    if not args.spec.is_file():
        raise FileNotFoundError(2, 'no such file', str(args.spec))
    study = load_spec(args.spec)
    quiet = args.json
    cpu_s = rough_cpu_s(study)
    if not quiet:
        print(f'{args.spec}: {count(len(study.cases), "case")}, '
              f'{count(len(study.cycles), "cycle")}, {count(len(study.vehicles), "vehicle")}; '
              f'roughly {duration(cpu_s)} of CPU (typical times per method, not measured)',
              file=sys.stderr)
    if cpu_s > LARGE_CPU_S:
        warn(f'this study is roughly {duration(cpu_s)} of CPU time: check the axes of '
             f'{args.spec} (Ctrl-C stops it and keeps what is done; --resume goes on)')
    run = run_study(study, args.out, engine, resume=args.resume, size=args.batch_size,
                    progress=not quiet)
    rows = summary.load(run.results)
    table = summary.table(rows)
    files = {'results': str(run.results)}
    if not args.no_plots:
        files.update(summary.plots(rows, args.out))
    report = {'spec': str(args.spec), 'cases': run.total, 'skipped': run.skipped,
              'ran': run.ran, 'retried': run.retried, 'failed': run.failed,
              'unexpected_errors': run.unexpected,
              'batches': run.batches, 'batch_size': run.batch_size,
              'wall_time_s': run.wall_time_s, 'engine': run.engine, 'summary': table,
              'files': files}
    (args.out / 'summary.json').write_text(json.dumps(report, indent=2) + '\n',
                                           encoding='utf-8')
    if quiet:
        print_json(report)
    else:
        print(summary.format_table(table))
        again = f'; {run.retried} run again after an unexpected error' if run.retried else ''
        print(f'{run.ran} cases run ({run.skipped} already done{again}) on {run.engine} in '
              f'{run.wall_time_s:.1f} s, {run.batches} tasks of {run.batch_size}; '
              f'{run.failed} failed')
        if run.unexpected:
            warn(f"{run.unexpected} cases raised unexpected errors (bugs); see the 'error' "
                 'column')
        for name, path in files.items():
            print(f'{name}: {path}')
    return _failures(run.ran, run.failed, run.results)


def _failures(ran: int, failed: int, results: Path) -> int:
    """0, after a warning if some cases of this run failed; an error if all did (as scan).

    Raises:
        InfeasibleError: every case this run ran failed (nothing was solved).
    """
    if ran and failed == ran:
        raise InfeasibleError(f'study: all {ran} cases of this run failed; their reasons are '
                              f"in the 'status' and 'error' columns of {results}")
    if failed:
        warn(f"{failed} of {ran} cases failed; their reasons are in the 'status' and 'error' "
             f'columns of {results}')
    return 0
