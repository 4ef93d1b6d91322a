"""Benchmarks of the ROS 2 graph under faults (issue 12): every scenario of hev_ems.ros.faults.

Run: ``.venv/bin/python bench/faults.py [--repeat N] [--json FILE]``. Every node runs in its own
process over loopback DDS, in this process's private ROS_DOMAIN_ID. Prints the medians over
the repeats; never fails on a wall-clock number.

Reported: missed steps and time to recover after a supervisor SIGKILL + restart and after a bus
restart; the heartbeat's rate; the largest memory growth over a 1000-set burst; the duration
of every scenario.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))

from hev_ems.cli.bags import BagSpec, write_bag  # noqa: E402
from hev_ems.ros import faults  # noqa: E402

ROWS = [
    ('supervisor_restart', 'outage_missed_steps', 'missed steps (supervisor SIGKILL + restart)',
     '{:.0f}'),
    ('supervisor_restart', 'recovery_s', 'time to recover: kill -> first answer [s]', '{:.2f}'),
    ('supervisor_restart', 'steps_from_discovery_to_answer',
     'steps from its first complete input set to its answer', '{:.0f}'),
    ('supervisor_restart', 'steps_from_dds_match_to_answer',
     'steps from DDS match (seen by a third node) to answer', '{:.0f}'),
    ('supervisor_restart', 'unmet_energy_j', 'unmet demand during the outage [J]', '{:.2g}'),
    ('bus_restart', 'missed_steps', 'missed steps of the restarted bus', '{:.0f}'),
    ('bus_restart', 'recovery_s', 'time to recover: bus start -> first answer [s]', '{:.2f}'),
    ('bus_restart', 'resets_total', 'supervisor resets', '{:.0f}'),
    ('parameters', 'heartbeat_rate_hz', 'heartbeat rate, 4 Hz set (steady clock) [Hz]', '{:.2f}'),
    ('heartbeat', 'rate_hz', 'heartbeat rate, default 1 Hz [Hz]', '{:.3f}'),
    ('burst', 'memory_growth_kb', 'largest memory growth over the 1000-set burst [kB]',
     '{:.0f}'),
    ('burst', 'answered', 'burst sets answered (newest wins)', '{:.0f}'),
    ('burst', 'inconsistent_answers', 'burst answers mixing two sets', '{:.0f}'),
    ('message_loss', 'missed_steps', 'steps skipped under 10 % loss (of 40)', '{:.0f}'),
    ('bag_loop', 'clock_jumps_total', 'clock jumps counted (--loop 2)', '{:.0f}'),
]


def heartbeat(workdir: Path) -> dict[str, Any]:
    return faults.heartbeat_rate(workdir, seconds=5.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--quick', action='store_true', help='one repeat')
    parser.add_argument('--json', type=Path, default=None)
    args, _ = parser.parse_known_args()
    repeat = 1 if args.quick else args.repeat
    work = Path(tempfile.mkdtemp(prefix='hev-ems-faults-'))
    cycle = faults.write_cycle(work / 'slice.csv', 60)
    bag = work / 'slice.mcap'
    write_bag(bag, BagSpec(name=bag.name, description='60 s of the EUDC', cycle=str(cycle)),
              quiet=True)
    scenarios = {**faults.SCENARIOS, 'heartbeat': heartbeat,
                 'bag_loop': lambda d: faults.bag_loop(d, bag)}
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in scenarios}
    for k in range(repeat):
        for name, scenario in scenarios.items():
            folder = work / f'{name}-{k}'
            folder.mkdir()
            try:
                runs[name].append(scenario(folder))
            except faults.FaultError as err:
                print(f'{name}: {err}', file=sys.stderr)
    print(f'Faults over loopback DDS, medians of {repeat}, ROS_DOMAIN_ID '
          f'{os.environ["ROS_DOMAIN_ID"]}')
    print(f'{"":<58}{"median":>10}{"min":>10}{"max":>10}')
    for name, key, label, fmt in ROWS:
        values = [float(r[key]) for r in runs.get(name, []) if key in r]
        if values:
            print(f'{label:<58}{fmt.format(statistics.median(values)):>10}'
                  f'{fmt.format(min(values)):>10}{fmt.format(max(values)):>10}')
    print('\nscenario durations [s] (median; the tests run each once)')
    for name, results in runs.items():
        values = [r['duration_s'] for r in results]
        if values:
            print(f'  {name:<24}{statistics.median(values):>8.1f}')
    if args.json:
        args.json.write_text(json.dumps(runs, indent=2, default=str) + '\n', encoding='utf-8')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
