"""`make bench`: every benchmark, medians and side-by-side ratios (never fails on a time)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    args = sys.argv[1:]
    # Every optimal result must pass the plant check (issue 9): a failure stops that benchmark.
    os.environ['HEV_EMS_STRICT_PLANT_CHECK'] = '1'
    status = 0
    # convex.py: issue 11's goals on the convex car with start costs (about 4-10 min, the MILPs)
    for script in ('offline.py', 'online.py', 'baselines.py', 'vs_fastsim.py', 'study.py',
                   'faults.py', 'convex.py'):
        print(f'\n=== bench/{script} {" ".join(args)}', flush=True)
        status |= subprocess.call([sys.executable, str(HERE / script), *args])
    return status


if __name__ == '__main__':
    raise SystemExit(main())
