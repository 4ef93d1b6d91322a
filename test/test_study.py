"""Studies: the spec, a 2-worker LocalCluster, a real scheduler with 2 workers, resume, errors."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from hev_ems.cli import main
from hev_ems.errors import ConfigError
from hev_ems.study import summary
from hev_ems.study.cases import TIMING_COLUMNS
from hev_ems.study.engine import EngineOptions
from hev_ems.study.runner import run_inline, run_study
from hev_ems.study.spec import build_study
from hev_ems.study.store import read_results

ISSUE_SPEC = """\
cycles: [nedc, ece15]
methods: [tblp]
vehicle:
  base: default
  vary:
    battery.energy_capacity_j: [2.88e6, 5.76e6]
    motor.max_power_w: [25000, 35000]
battery:
  start: 0.5
  target: [0.45, 0.5, 0.55]
"""

# 2 capacities x 2 masses x 2 targets x (tblp, ecms) on ECE-15 = 16 cases; the 5000 kg vehicle
# cannot drive the cycle (8 failing cases).
HEAVY = {'cycles': ['ece15'], 'methods': ['tblp', 'ecms'],
         'vehicle': {'vary': {'battery.energy_capacity_j': [2.88e6, 5.76e6],
                              'chassis.mass_kg': [1500.0, 5000.0]}},
         'battery': {'start': 0.5, 'target': [0.45, 0.55]}}


def results(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The reproducible columns (everything but timings), in case order."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS}
            for r in sorted(rows, key=lambda r: r['case_index'])]


@pytest.fixture(scope='module')
def heavy_inline() -> list[dict[str, Any]]:
    return results(run_inline(build_study(HEAVY)))


def test_the_issue_spec_expands_to_24_cases(tmp_path: Path) -> None:
    from hev_ems.study.spec import load_spec

    (tmp_path / 'spec.yaml').write_text(ISSUE_SPEC)
    study = load_spec(tmp_path / 'spec.yaml')
    assert len(study.cases) == 24 and len(study.vehicles) == 4 and len(study.cycles) == 2
    assert len({c.case_id for c in study.cases}) == 24
    caps = {dict(c.overrides)['battery.energy_capacity_j'] for c in study.cases}
    assert caps == {2.88e6, 5.76e6}  # YAML 1.1 reads 2.88e6 as a string: made a number
    assert {c.window[1] for c in study.cases} == {0.45, 0.5, 0.55}


@pytest.mark.parametrize(('spec', 'message'), [
    ({'cycles': ['nedc'], 'method': ['tblp']}, "unknown key(s) ['method']"),
    ({'cycles': ['nedc'], 'methods': ['tbpl']}, "methods: 'tbpl' is not one of"),
    ({'cycles': ['no-such-cycle']}, "cycles[0] = 'no-such-cycle': not a built-in cycle"),
    ({'cycles': ['nedc'], 'vehicle': {'vary': {'battery.capacity': [1.0]}}},
     "vehicle.vary: 'battery.capacity' is not a key of the vehicle YAML"),
    ({'cycles': ['nedc'], 'vehicle': {'vary': {'motor.max_power_w': [-5.0]}}},
     'motor.max_power_w = -5.0'),
    ({'cycles': ['nedc'], 'battery': {'target': [0.5, 1.5]}}, 'battery target = 1.5'),
    ({'cycles': ['nedc'], 'method_options': {'dp': {'grid': 11}}},
     "method_options.dp: unknown option 'grid'"),
    ({'cycles': ['nedc'], 'online': {'cycle': 'ece15', 'vary': {'horizon': [10]}}},
     "online: 'horizon' is not a parameter of the supervisor algorithm"),
    ({'cycles': ['nedc'], 'online': {'cycle': 'ece15', 'vary': {'horizon_steps': [0]}}},
     'horizon_steps = 0 is outside'),
    ([1, 2], 'the spec must be a mapping'),
])
def test_a_malformed_spec_names_the_key_and_the_reason(spec: Any, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        build_study(spec)
    assert message in str(err.value)


def test_the_cli_rejects_a_malformed_spec_before_any_work(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / 'bad.yaml').write_text('cycles: [nedc]\nbattery: {start: 0.5, tagret: 0.4}\n')
    assert main(['study', str(tmp_path / 'bad.yaml'), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and "battery: unknown key(s) ['tagret']" in err
    assert not (tmp_path / 'out').exists()


def test_a_failing_case_records_its_error_and_the_study_goes_on(
        heavy_inline: list[dict[str, Any]]) -> None:
    assert len(heavy_inline) == 16
    failed = [r for r in heavy_inline if r['error'] is not None]
    assert len(failed) == 8 and {r['vehicle.chassis.mass_kg'] for r in failed} == {5000.0}
    assert all('too weak for the cycle' in r['error'] and r['error_type'] == 'InfeasibleError'
               and r['status'] == 'error' and r['fuel_g'] is None for r in failed)
    ok = [r for r in heavy_inline if r['error'] is None]
    assert all(r['status'] == 'optimal' and r['fuel_g'] > 0 for r in ok)
    # Every input and output is in the row; more battery buys less fuel down to the target.
    row = ok[0]
    assert row['cycle_name'] == 'ECE-15' and len(row['cycle_hash']) == 16
    assert row['hev_ems_version'] and json.loads(row['vehicle_overrides'])
    by = {(r['method'], r['vehicle.battery.energy_capacity_j'], r['eb_target_frac']): r
          for r in ok}
    assert by[('tblp', 5.76e6, 0.45)]['fuel_g'] < by[('tblp', 5.76e6, 0.55)]['fuel_g']
    assert abs(by[('tblp', 2.88e6, 0.45)]['eb_final_frac'] - 0.45) < 1e-6


def test_a_study_on_a_two_worker_local_cluster_matches_inline(
        tmp_path: Path, heavy_inline: list[dict[str, Any]]) -> None:
    run = run_study(build_study(HEAVY), tmp_path,
                    EngineOptions(scheduler='local', workers=2, timeout_s=120.0), size=3,
                    progress=False)
    assert run.ran == 16 and run.failed == 8 and run.unexpected == 0 and run.batches == 6
    assert '2 workers' in run.engine
    rows = read_results(tmp_path)
    assert results(rows) == heavy_inline
    assert [r['case_index'] for r in rows] == list(range(16))  # merged and sorted
    assert not list((tmp_path / 'parts').glob('*.parquet'))


def test_the_same_study_through_a_dask_scheduler_and_two_workers(
        tmp_path: Path, heavy_inline: list[dict[str, Any]]) -> None:
    dask = Path(sys.executable).with_name('dask')
    env = {**os.environ, 'DASK_DISTRIBUTED__WORKER__DAEMON': 'False'}
    loop = ['--host', '127.0.0.1', '--dashboard-address', '127.0.0.1:0']
    info = tmp_path / 'scheduler.json'
    procs = [subprocess.Popen([str(dask), 'scheduler', *loop, '--port', '0', '--no-show',
                               '--scheduler-file', str(info)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60.0
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(info.read_text())['address']
        assert address.startswith('tcp://127.0.0.1:')
        for _ in range(2):
            procs.append(subprocess.Popen(
                [str(dask), 'worker', *loop, '--scheduler-file', str(info), '--nthreads', '1',
                 '--no-nanny'], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        out = tmp_path / 'out'
        run = run_study(build_study(HEAVY), out,
                        EngineOptions(scheduler=address, timeout_s=120.0), size=2,
                        progress=False)
        assert run.engine.endswith('2 workers') and run.ran == 16
        assert results(read_results(out)) == heavy_inline
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)


def test_resume_after_an_interruption_gives_the_uninterrupted_results(
        tmp_path: Path, heavy_inline: list[dict[str, Any]]) -> None:
    study = build_study(HEAVY)
    seen: list[int] = []

    def interrupt(rows: list[dict[str, Any]]) -> None:
        seen.append(len(rows))
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(study, tmp_path, EngineOptions(scheduler='inline'), size=5, progress=False,
                  on_batch=interrupt)
    assert len(list((tmp_path / 'parts').glob('*.parquet'))) == 2  # what finished is on disk
    with pytest.raises(ConfigError, match='already holds a study: add --resume'):
        run_study(study, tmp_path, EngineOptions(scheduler='inline'), progress=False)
    other = build_study({**HEAVY, 'methods': ['tblp']})
    with pytest.raises(ConfigError, match='holds a study of other cases'):
        run_study(other, tmp_path, EngineOptions(scheduler='inline'), resume=True,
                  progress=False)
    run = run_study(study, tmp_path, EngineOptions(scheduler='inline'), resume=True,
                    progress=False)
    assert run.skipped == 10 and run.ran == 6
    assert results(read_results(tmp_path)) == heavy_inline
    again = run_study(study, tmp_path, EngineOptions(scheduler='inline'), resume=True,
                      progress=False)
    assert again.ran == 0 and again.skipped == 16


def test_resume_runs_again_the_cases_that_raised_unexpected_errors(
        tmp_path: Path, heavy_inline: list[dict[str, Any]], monkeypatch: pytest.MonkeyPatch
) -> None:
    from hev_ems.study import runner

    study = build_study(HEAVY)
    real = runner.run_batch
    seen: list[int] = []

    def flaky(batch: Any) -> list[dict[str, Any]]:
        rows = real(batch)
        for r in rows:
            if r['case_index'] in (3, 4):  # as a case that ran out of memory
                r.update(status='error', error='out of memory',
                         error_type='unexpected MemoryError')
        return rows

    def interrupt(rows: list[dict[str, Any]]) -> None:
        seen.append(len(rows))
        if len(seen) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(runner, 'run_batch', flaky)
    with pytest.raises(KeyboardInterrupt):
        run_study(study, tmp_path, EngineOptions(scheduler='inline'), size=5, progress=False,
                  on_batch=interrupt)
    monkeypatch.setattr(runner, 'run_batch', real)
    # the 8 cases of the 5000 kg vehicle failed with an hev_ems error: done, not run again
    assert sum(r['error_type'] not in (None, 'unexpected MemoryError')
               for r in heavy_inline[:10]) > 0
    run = run_study(study, tmp_path, EngineOptions(scheduler='inline'), resume=True,
                    progress=False)
    assert (run.skipped, run.ran, run.retried, run.unexpected) == (8, 8, 2, 0)
    # both runs' rows of cases 3 and 4 were on disk; the newer wins in the merge
    assert results(read_results(tmp_path)) == heavy_inline
    again = run_study(study, tmp_path, EngineOptions(scheduler='inline'), resume=True,
                      progress=False)
    assert (again.ran, again.retried, again.skipped) == (0, 0, 16)


def test_the_cli_runs_a_spec_and_writes_results_summary_and_plots(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    trips = tmp_path / 'trips'
    trips.mkdir()
    for i, top in enumerate((8.0, 12.0)):
        speeds = [0.0] + [top * min(1.0, k / 10) for k in range(1, 40)] + [0.0]
        lines = ['time_s,speed_m_s'] + [f'{k},{v}' for k, v in enumerate(speeds)]
        (trips / f'trip-{i}.csv').write_text('\n'.join(lines) + '\n')
    spec = tmp_path / 'spec.yaml'
    spec.write_text('cycles: [ece15, trips]\nmethods: [tblp]\nvehicle:\n  vary:\n'
                    '    battery.energy_capacity_j: [2.88e6, 5.76e6]\n'
                    '    motor.max_power_w: [25000, 35000]\n')
    out = tmp_path / 'out'
    assert main(['study', str(spec), '--out', str(out), '--scheduler', 'inline']) == 0
    text = capsys.readouterr().out
    assert '12 cases run (0 already done)' in text and 'ECE-15' in text
    data = json.loads((out / 'summary.json').read_text())
    assert data['cases'] == 12 and data['failed'] == 0
    assert {line['cycle'] for line in data['summary']} == {'ECE-15', 'trip-0', 'trip-1'}
    assert (out / 'fuel-by-capacity.png').stat().st_size > 1000
    assert (out / 'pareto.png').stat().st_size > 1000
    rows = summary.load(out / 'results.parquet')
    assert {r['cycle'] for r in rows} == {'ece15', 'trips/trip-0.csv', 'trips/trip-1.csv'}
    front = summary.pareto(rows)
    assert front['keys'] == ['vehicle.battery.energy_capacity_j', 'vehicle.motor.max_power_w']
    assert any(p['front'] for p in front['points'])
    # The smallest vehicle uses no less fuel than any other one: it is on the front only
    # because nothing is smaller; the largest is never dominated in fuel by a smaller one.
    smallest = min(front['points'], key=lambda p: (p[front['keys'][0]], p[front['keys'][1]]))
    assert smallest['front'] and all(math.isfinite(p['fuel_g']) for p in front['points'])
    assert main(['study', str(spec), '--out', str(out), '--scheduler', 'inline']) == 2


def test_failed_cases_are_warned_about_and_a_run_of_only_failures_is_an_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # kW typed as W: every motor too weak for the cycle.
    spec = tmp_path / 'weak.yaml'
    spec.write_text('cycles: [ece15]\nvehicle:\n  set: {chassis.mass_kg: 1500}\n  vary:\n'
                    '    motor.max_power_w: [35, 25]\n')
    assert main(['study', str(spec), '--out', str(tmp_path / 'a'), '--scheduler', 'inline',
                 '--no-plots']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith('hev-ems: error: study: all 2 cases of this run failed')
    rows = summary.load(tmp_path / 'a' / 'results.parquet')
    assert [r['status'] for r in rows] == ['error', 'error']  # kept, with their reasons
    # vehicle.set is stated in each row beside the varied value.
    assert json.loads(rows[0]['vehicle_overrides']) == {'chassis.mass_kg': 1500.0,
                                                        'motor.max_power_w': 35.0}
    spec.write_text('cycles: [ece15]\nvehicle:\n  vary:\n    motor.max_power_w: [35, 25000]\n')
    assert main(['study', str(spec), '--out', str(tmp_path / 'b'), '--scheduler', 'inline',
                 '--no-plots']) == 0
    err = capsys.readouterr().err
    assert "hev-ems: warning: 1 of 2 cases failed; their reasons are in the 'status'" in err


def test_online_cases_over_a_cycle_are_deterministic_and_labelled() -> None:
    study = build_study({'online': {'cycle': 'ece15', 'preview_steps': 60,
                                    'set': {'target_mode': 'reference'},
                                    'vary': {'horizon_steps': [10, 30]}}})
    assert len(study.cases) == 2
    one, two = run_inline(study), run_inline(study)
    assert results(one) == results(two)
    assert [r['supervisor.horizon_steps'] for r in one] == [10, 30]
    assert all(json.loads(r['supervisor_changes'])['target_mode'] == 'reference' for r in one)
    assert all(r['steps'] == 195 and r['error'] is None and r['fuel_g'] > 0 for r in one)
    assert one[0]['fuel_j'] != one[1]['fuel_j']


def test_an_online_case_over_a_bag_is_the_tune_drive(ece_bag: Path) -> None:
    from hev_ems.bag import BagReader
    from hev_ems.bag.recorder import METADATA_NAME
    from hev_ems.online import tuning

    study = build_study({'online': {'bag': str(ece_bag), 'vary': {'horizon_steps': [10]}}})
    (row,) = run_inline(study)
    meta = BagReader(ece_bag).metadata()[METADATA_NAME]
    drive = tuning.run_case(meta, {'horizon_steps': 10})
    assert row['bag'] == str(ece_bag) and row['eb_start_frac'] == 0.5
    assert (row['fuel_j'], row['eb_final_frac'], row['fallbacks']) == (
        drive.fuel_j, drive.final_energy_frac, drive.fallbacks)
    with pytest.raises(ConfigError, match='start and the preview come from the bag'):
        build_study({'online': {'bag': str(ece_bag), 'start': 0.4}})


def test_the_pareto_axes_show_kwh_and_kw_as_the_other_plots() -> None:
    from hev_ems.plotting import _size_axis

    label, factor = _size_axis('vehicle.battery.energy_capacity_j')
    assert label == 'battery.energy_capacity [kWh]' and factor * 2.88e6 == pytest.approx(0.8)
    assert _size_axis('vehicle.motor.max_power_w') == ('motor.max_power [kW]', 1e-3)
    assert _size_axis('vehicle.chassis.mass_kg') == ('chassis.mass [kg]', 1.0)
    assert _size_axis('vehicle.gearbox.efficiency') == ('gearbox.efficiency', 1.0)


def test_a_merge_interrupted_while_removing_parts_keeps_the_newest_rows(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import hev_ems.study.store as store_module
    from hev_ems.study.runner import columns
    from hev_ems.study.store import ResultStore

    study = build_study({'cycles': ['ece15'], 'methods': ['tblp']})
    store = ResultStore(tmp_path, columns(study))
    manifest = {'hev_ems_version': 'x', 'cases': 1, 'cases_hash': 'h'}
    row = run_inline(study)[0]
    store.open(manifest, resume=False)
    store.write([{**row, 'status': 'error', 'error_type': 'unexpected MemoryError'}])
    store.open(manifest, resume=True)  # a second run, which solves the case
    store.write([row])
    unlinked: list[str] = []
    real_unlink = Path.unlink

    def unlink_once(self: Path, *args: Any, **kwargs: Any) -> None:
        if unlinked:
            raise KeyboardInterrupt  # the merge stops after its first removal
        unlinked.append(self.name)
        real_unlink(self, *args, **kwargs)

    monkeypatch.setattr(store_module.Path, 'unlink', unlink_once)
    with pytest.raises(KeyboardInterrupt):
        store.merge()
    monkeypatch.setattr(store_module.Path, 'unlink', real_unlink)
    assert unlinked[0].startswith('part-0001-')  # the older part went first
    assert [r['status'] for r in store.read()] == [row['status']]
    assert store.done_ids() == ({row['case_id']}, set())
