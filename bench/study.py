"""Benchmarks of ``hev-ems study`` on Dask (issue 13): throughput, scaling, overhead.

Run: ``.venv/bin/python bench/study.py [--quick] [--json FILE]``. Never fails on a time.

1. 10,000 TB-LP cases over NEDC (20 battery capacities x 20 motor powers x 25 targets), end
   to end as ``hev-ems study`` runs them: a LocalCluster with one worker per core, batches,
   Parquet parts, the merge.
2. Parallel efficiency from 1 to 2 workers: the same batches on a 1-worker and a 2-worker
   LocalCluster, side by side, median of the repeats (cluster start-up timed apart).
3. Dask's overhead against a plain in-process loop over the same batches (1 worker).
4. Cases per second per method (tblp, ecms, dp, milp) on NEDC, 2 workers.

Every case varies the paper-style car (``config/vehicle-paper.yaml``), as issue 13 measured
it; a case of the convex default costs about ten times as much (TB-LP on NEDC: bench/convex.py).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import psutil  # noqa: E402

from hev_ems.platform_info import cpu_model  # noqa: E402
from hev_ems.powertrain.config import PAPER_VEHICLE_FILE, default_config_path  # noqa: E402
from hev_ems.study.cases import make_batches, run_batch  # noqa: E402
from hev_ems.study.engine import Engine, EngineOptions  # noqa: E402
from hev_ems.study.runner import batch_size, run_study  # noqa: E402
from hev_ems.study.spec import Study, build_study  # noqa: E402


def grid_spec(n_cap: int, n_motor: int, n_target: int, method: str = 'tblp') -> dict[str, Any]:
    caps = [round(2.88e6 + i * (11.52e6 - 2.88e6) / max(1, n_cap - 1)) for i in range(n_cap)]
    motors = [round(15e3 + i * 25e3 / max(1, n_motor - 1)) for i in range(n_motor)]
    targets = [round(0.4 + i * 0.2 / max(1, n_target - 1), 6) for i in range(n_target)]
    return {'cycles': ['nedc'], 'methods': [method],
            'vehicle': {'base': str(default_config_path(PAPER_VEHICLE_FILE)),
                        'vary': {'battery.energy_capacity_j': caps,
                                 'motor.max_power_w': motors}},
            'battery': {'start': 0.5, 'target': targets}}


def throughput(study: Study, workers: int | None, size: int) -> dict[str, float]:
    """Every case on a local cluster, or inline (workers None).

    Returns:
        startup_s (cluster start and one warm-up task per worker: lazy imports), wall_s (the
        work), cpu_s (CPU of every process: this one, with the client and the scheduler, the
        nannies and the workers), case_cpu_s (CPU of the cases themselves), failed.
    """
    batches = make_batches(study, study.cases, size)
    options = EngineOptions(scheduler='inline' if workers is None else 'local', workers=workers)
    started = time.perf_counter()
    with Engine(options) as eng:
        list(eng.imap_unordered(run_batch, batches[:eng.workers]))  # warm up every worker
        ready = time.perf_counter()
        me = psutil.Process()
        procs = [me, *me.children(recursive=True)]
        cpu = [sum(p.cpu_times()[:2]) for p in procs]
        rows = [r for part in eng.imap_unordered(run_batch, batches) for r in part]
        done = time.perf_counter()
        used = sum(sum(p.cpu_times()[:2]) - c for p, c in zip(procs, cpu, strict=True))
    return {'startup_s': ready - started, 'wall_s': done - ready, 'cpu_s': used,
            'case_cpu_s': sum(r['cpu_time_s'] for r in rows),
            'failed': sum(r['error'] is not None for r in rows)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--quick', action='store_true', help='fewer cases, one repeat')
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--json', type=Path, default=None)
    ap.add_argument('--part', action='append', choices=['study', 'scaling', 'methods'],
                    help='run only these parts (repeatable; default all)')
    args = ap.parse_args()
    parts = set(args.part or ['study', 'scaling', 'methods'])
    repeat = 1 if args.quick else args.repeat
    cores = os.cpu_count() or 1
    load = os.getloadavg()[0]
    print(f'Machine: {cpu_model()}, {cores} cores, load average {load:.1f} at the start; '
          f'Python {platform.python_version()}')
    report: dict[str, Any] = {'cores': cores, 'load_average_start': load}

    if 'study' in parts:
        study_part(args, report)
    if 'scaling' in parts:
        scaling_part(args, report, repeat)
    if 'methods' in parts:
        methods_part(args, report)
    load_end = os.getloadavg()[0]
    print(f'\nload average at the end: {load_end:.1f} (other jobs share this machine: times are '
          'noisy; ratios come from runs side by side)')
    report['load_average_end'] = load_end
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + '\n')
    return 0


def study_part(args: argparse.Namespace, report: dict[str, Any]) -> None:
    """1. The 10,000-case study, end to end."""
    n = (8, 8, 8) if args.quick else (20, 20, 25)
    study = build_study(grid_spec(*n))
    with tempfile.TemporaryDirectory() as tmp:
        cpu = time.process_time()
        run = run_study(study, Path(tmp) / 'out', EngineOptions(), progress=False)
        client_cpu = time.process_time() - cpu
        nbytes = run.results.stat().st_size
    print(f'\n1. {run.total} TB-LP cases over NEDC on {run.engine}: {run.wall_time_s:.1f} s '
          f'end to end ({run.total / run.wall_time_s:.0f} cases/s; {run.batches} tasks of '
          f'{run.batch_size}; {run.failed} failed); goal <= 180 s')
    print(f'   results.parquet {nbytes / 1e6:.2f} MB ({nbytes / run.total:.0f} bytes per case); '
          f'client + scheduler CPU {client_cpu:.1f} s')
    report['study'] = {'cases': run.total, 'wall_time_s': run.wall_time_s,
                       'batches': run.batches, 'batch_size': run.batch_size,
                       'failed': run.failed, 'results_bytes': nbytes, 'client_cpu_s': client_cpu}



def scaling_part(args: argparse.Namespace, report: dict[str, Any], repeat: int) -> None:
    """2. and 3. 1 vs 2 workers vs a plain loop, side by side."""
    sub = build_study(grid_spec(4, 5, 20 if not args.quick else 5))
    size = batch_size(sub.cases, 2)
    keys = ('loop', '1 worker', '2 workers')
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in keys}
    for _ in range(repeat):
        for workers, key in ((None, 'loop'), (1, '1 worker'), (2, '2 workers')):
            runs[key].append(throughput(sub, workers, size))
    med = {k: {m: statistics.median(r[m] for r in v)
               for m in ('wall_s', 'cpu_s', 'case_cpu_s', 'startup_s')} for k, v in runs.items()}
    efficiency = med['1 worker']['wall_s'] / (2 * med['2 workers']['wall_s'])
    overhead = med['1 worker']['wall_s'] / med['loop']['wall_s'] - 1.0
    cpu_overhead = med['1 worker']['cpu_s'] / med['loop']['cpu_s'] - 1.0
    print(f'\n2./3. {len(sub.cases)} TB-LP NEDC cases in tasks of {size}, median of {repeat}:')
    for k, v in med.items():
        share = v['cpu_s'] / v['wall_s']
        print(f'   {k:<10} {v["wall_s"]:7.2f} s wall ({len(sub.cases) / v["wall_s"]:6.1f} cases/s)'
              f', CPU per case {1e3 * v["cpu_s"] / len(sub.cases):5.1f} ms in all (the case '
              f'itself {1e3 * v["case_cpu_s"] / len(sub.cases):5.1f} ms), {share:.2f} cores busy')
    print(f'   parallel efficiency 1 -> 2 workers (wall): {100 * efficiency:.0f} % (goal >= 85 %)')
    print(f'   Dask overhead, 1 worker vs the plain loop: wall {100 * overhead:+.1f} %, CPU '
          f'{100 * cpu_overhead:+.1f} % (goal <= 10 %)')
    print(f'   cluster start-up and warm-up (not in the times above): median '
          f'{med["2 workers"]["startup_s"]:.2f} s')
    report['scaling'] = {'cases': len(sub.cases), 'batch_size': size, 'median': med,
                         'runs': runs, 'efficiency': efficiency, 'overhead_wall': overhead,
                         'overhead_cpu': cpu_overhead}



def methods_part(args: argparse.Namespace, report: dict[str, Any]) -> None:
    """4. Cases per second per method, 2 workers."""
    counts = {'tblp': (4, 5, 10), 'ecms': (2, 5, 5), 'dp': (1, 2, 5), 'milp': (1, 2, 2)}
    if args.quick:
        counts = {'tblp': (2, 2, 5), 'ecms': (2, 2, 2), 'dp': (1, 2, 2), 'milp': (1, 1, 2)}
    report['methods'] = {}
    print('\n4. cases per second per method, NEDC, 2 workers (start-up excluded):')
    for method, shape in counts.items():
        spec = grid_spec(*shape, method=method)
        if method == 'milp':
            spec['method_options'] = {'milp': {'time_limit_s': 120.0}}
        mstudy = build_study(spec)
        m = throughput(mstudy, 2, batch_size(mstudy.cases, 2))
        rate = len(mstudy.cases) / m['wall_s']
        print(f'   {method:<5} {len(mstudy.cases):4d} cases {m["wall_s"]:7.1f} s  {rate:8.2f} '
              f'cases/s  {m["cpu_s"] / len(mstudy.cases):7.3f} CPU-s per case  '
              f'({m["failed"]:.0f} failed)')
        report['methods'][method] = {'cases': len(mstudy.cases), **m, 'cases_per_s': rate}

if __name__ == '__main__':
    raise SystemExit(main())
