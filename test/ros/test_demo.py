"""``hev-ems demo`` and ``hev-ems record`` end to end (two processes over loopback DDS)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

DEMO_KEYS = {'closed_loop_fuel_g', 'milp_fuel_g', 'tblp_fuel_g', 'gap_to_milp_pct',
             'solve_time_p50_s', 'solve_time_p99_s', 'deadline_misses', 'fallbacks',
             'wall_time_s'}


def hev_ems(*args: str) -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).parent / 'hev-ems'
    return subprocess.run([str(script), *args], capture_output=True, text=True, check=False,
                          timeout=600, env=os.environ.copy())


def test_demo_json_over_dds(tmp_path: Path) -> None:
    bag = tmp_path / 'ece.mcap'
    proc = hev_ems('demo', '--cycle', 'ece15', '--json', '--out', str(tmp_path),
                   '--bag', str(bag))
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(proc.stdout)
    assert set(data) >= DEMO_KEYS
    assert data['deadline_misses'] == 0 and data['fallbacks'] == 0
    assert data['unmet_energy_j'] < 1e-3
    # The price mode ends off the start (on the default car ECE-15 runs on the battery alone,
    # as its optimum from 0.5 to a free end does), so the demo compares the drive with offline
    # TB-LP ending where it did. TB-LP is within 0.3 % of the MILP on the built-in cycles
    # (make bench), so no drive can be more than that below it.
    assert 0.2 <= data['final_battery_frac'] <= 0.8
    assert -0.3 <= data['gap_to_tblp_at_final_battery_pct'] <= 2.0
    assert Path(data['png']).stat().st_size > 0
    # the summary file is named after the cycle, as the figure, and holds what was printed
    assert data['json'] == str(tmp_path / 'ece-15-demo.json')
    assert json.loads(Path(data['json']).read_text()) == data
    assert bag.stat().st_size > 0
    from hev_ems import messages as msgs
    from hev_ems.bag import BagReader

    reader = BagReader(bag)
    topics = reader.topics()
    # The bus publishes its first step again every 0.25 s until it hears an answer; the
    # supervisor answers each copy that reaches it with the same messages and counts it.
    last = [msgs.diagnostic_values(m.message) for m in reader.messages(['/diagnostics'])][-1]
    repeats = int(last.get('repeats_answered_total', '0'))
    assert last['steps_total'] == '195'
    assert topics['/engine_on'].message_count == 195 + repeats
    assert topics['/diagnostics'].message_count == 195 + repeats
    assert topics['/horizon/velocity'].message_count >= 195 + repeats
    # Recorded over DDS, with any copies of the first step, it replays exactly.
    from hev_ems.cli.bags import replay_bag

    m = replay_bag(bag)
    assert m.ok and m.steps_recorded == 195, m.table()


def test_record_in_process_is_byte_identical(tmp_path: Path) -> None:
    a, b = tmp_path / 'a' / 'x.mcap', tmp_path / 'b' / 'x.mcap'
    for path in (a, b):
        proc = hev_ems('record', '--cycle', 'ece15', '--transport', 'none', '--virtual-clock',
                       '--out', str(path))
        assert proc.returncode == 0, proc.stderr[-2000:]
    assert a.read_bytes() == b.read_bytes()


def test_demo_reports_a_bad_parameter() -> None:
    proc = hev_ems('demo', '--cycle', 'ece15', '--set', 'horizon_steps=0')
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith(
        'hev-ems: error: --set horizon_steps=0: horizon_steps = 0 is outside')
