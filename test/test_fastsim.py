"""FASTSim adapter: vehicle import, cycles and CSV dialects, comparison (issue 11 items 3-4)."""

from __future__ import annotations

import importlib.util
import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from hev_ems.cli import main
from hev_ems.errors import ConfigError, CycleError, HevEmsError
from hev_ems.fastsim import adapter
from hev_ems.fastsim.compare import compare
from hev_ems.fastsim.fits import (
    AffineSegment,
    FitRule,
    envelope_lines,
    evaluate,
    fit_error,
    fit_segments,
    fuel_curve,
    loss_curve,
    sample_curve,
)
from hev_ems.fastsim.vehicle import (
    DEFAULT_SEGMENTS,
    MAX_FIT_SEGMENTS,
    controller_min_on_time,
    import_vehicle,
)
from hev_ems.powertrain.config import default_config_path, load_vehicle
from hev_ems.powertrain.cycles import Cycle, read_csv
from hev_ems.powertrain.model import hold_min_on

needs_fastsim = pytest.mark.skipif(
    importlib.util.find_spec('fastsim') is None, reason='the fastsim extra (make venv installs it)'
)


def _imported(name: str, rule: FitRule = FitRule.HULL, segments: int | None = None,
              min_on_time_s: float | None = None):
    return import_vehicle(
        adapter.vehicle_data(name), air_density_kg_m3=adapter.air_density_kg_m3(), rule=rule,
        segments=segments, min_on_time_s=min_on_time_s,
    )


def _above(segments, x, y) -> float:
    """Largest (fit - curve) / |curve| over the points with a nonzero curve (> 0: above)."""
    keep = y != 0.0
    return float(np.max((evaluate(segments, x[keep]) - y[keep]) / np.abs(y[keep])))


# A FASTSim-like engine: efficiency peaks at part load and falls towards full load.
ENGINE_GRID = [0.0, 0.05, 0.2, 0.4, 0.7, 1.0]
ENGINE_ETA = [0.08, 0.3, 0.38, 0.36, 0.33, 0.30]


@needs_fastsim
@pytest.mark.parametrize(
    ('name', 'engine_kw', 'motor_kw'), [('prius', 71.0, 53.0), ('sonata', 112.0, 39.0)]
)
def test_import_is_plausible_and_round_trips(tmp_path, capsys, name, engine_kw, motor_kw):
    imported = _imported(name)
    p = imported.params
    assert 1200.0 < p.chassis.mass_kg < 2000.0
    assert 0.4 < p.chassis.drag_area_m2 < 0.8
    assert 0.005 < p.chassis.rolling_coefficient < 0.012
    w = np.asarray(p.engine.speed_table_rad_s)
    assert np.allclose(np.asarray(p.engine.max_torque_n_m) * w, engine_kw * 1e3)
    assert 0.3 < p.engine.willans_efficiency[0] < 0.42
    assert p.motor.max_power_w == pytest.approx(motor_kw * 1e3)
    assert 0.8 < p.motor.generator_efficiency[0] <= p.motor.motor_efficiency[0] < 0.96
    assert 1e6 < p.battery.energy_capacity_j < 5e6
    assert 0.95 < p.battery.discharge_efficiency < 1.0
    assert 300.0 <= p.battery.auxiliary_power_w <= 1500.0
    # the hull fit never costs more than FASTSim's curves
    for fit in imported.fits:
        assert fit.error.signed_at_worst <= 1e-9
    out = tmp_path / f'{name}.yaml'
    assert main(['vehicle', 'import-fastsim', name, '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'error vs FASTSim' in printed
    assert ('power-split' in printed) == (name == 'prius')
    loaded = load_vehicle(out)
    assert loaded.to_dict() == p.to_dict()


@needs_fastsim
def test_lsq_fit_is_a_mean_efficiency():
    hull = _imported('prius').params.engine.willans_efficiency[0]
    lsq = _imported('prius', FitRule.LSQ).params.engine.willans_efficiency[0]
    assert lsq < hull == pytest.approx(0.38)


def test_one_segment_fit_is_the_line_to_the_best_point():
    x, eta = sample_curve([0.0, 0.5, 1.0], [0.2, 0.4, 0.3], 1000.0)
    y = fuel_curve(x, eta, 0.0)
    hull = fit_segments(x, y, FitRule.HULL)
    assert len(hull) == 1
    assert hull[0].slope == pytest.approx(1 / 0.4)
    assert fit_error(hull, x, y).signed_at_worst < 0.0
    lsq = fit_segments(x, y, FitRule.LSQ)
    assert lsq[0].intercept >= 0.0


def test_hull_segments_stay_below_the_curve_and_shrink_the_error():
    x, eta = sample_curve(ENGINE_GRID, ENGINE_ETA, 80e3)
    y = fuel_curve(x, eta, 0.0)
    loaded = x >= 0.2 * x[-1]  # from the best-efficiency point on
    one = fit_segments(x, y, FitRule.HULL, 1)
    rms, loaded_max = [], []
    for k in range(1, 7):
        fit = fit_segments(x, y, FitRule.HULL, k)
        assert len(fit) == k
        assert fit[0] == one[0]  # the base (the Willans line) does not move
        assert [s.slope for s in fit] == sorted(s.slope for s in fit)
        assert _above(fit, x, y) <= 1e-12
        rms.append(fit_error(fit, x, y).rms_rel)
        loaded_max.append(fit_error(fit, x[loaded], y[loaded]).max_rel)
    assert all(b <= a for a, b in itertools.pairwise(rms))
    assert all(b <= a for a, b in itertools.pairwise(loaded_max))
    assert loaded_max[0] > 0.2 and loaded_max[2] < 0.03  # 3 segments follow the fall-off


def test_hull_subset_is_the_best_one():
    # Few sample points, so that every subset of the envelope's lines can be tried.
    x, eta = sample_curve(ENGINE_GRID, ENGINE_ETA, 80e3)
    x, eta = x[::25], eta[::25]
    y = fuel_curve(x, eta, 0.0)
    lines = envelope_lines(x, y)
    assert 5 <= len(lines) <= 16

    def sse(segs):
        keep = y != 0.0
        return float(np.sum(((evaluate(segs, x[keep]) - y[keep]) / y[keep]) ** 2))

    for k in (2, 3, 4):
        fit = fit_segments(x, y, FitRule.HULL, k)
        best = min(
            sse([fit[0], *extra])
            for r in range(k)
            for extra in itertools.combinations(lines[1:], r)
        )
        assert sse(fit) == pytest.approx(best, rel=1e-12)


def test_hull_takes_fewer_segments_on_a_straight_curve():
    x, eta = sample_curve([0.0, 1.0], [0.95, 0.95], 30e3)
    y = loss_curve(x, eta)
    fit = fit_segments(x, y, FitRule.HULL, 4)
    assert len(fit) == 1 and fit[0].slope == pytest.approx(1 / 0.95)


def test_segment_counts_that_are_refused():
    x, eta = sample_curve(ENGINE_GRID, ENGINE_ETA, 80e3)
    y = fuel_curve(x, eta, 0.0)
    with pytest.raises(ConfigError, match=r'segments = 3 with the lsq fit'):
        fit_segments(x, y, FitRule.LSQ, segments=3)
    with pytest.raises(ConfigError, match=r'segments = 0 must be'):
        fit_segments(x, y, FitRule.HULL, segments=0)
    assert AffineSegment(slope=2.0, intercept=1.0)(np.array([1.0])) == pytest.approx(3.0)


@needs_fastsim
@pytest.mark.parametrize('name', ['prius', 'sonata'])
def test_multi_segment_import_is_a_lower_bound(name):
    one = _imported(name, segments=1)
    many = _imported(name)
    assert many.segments == DEFAULT_SEGMENTS
    p1, pk = one.params, many.params
    # the base lines are today's one-segment fit
    assert pk.engine.willans_efficiency == p1.engine.willans_efficiency
    assert pk.engine.drag_torque_n_m == p1.engine.drag_torque_n_m
    assert pk.motor.motor_efficiency == p1.motor.motor_efficiency
    assert pk.motor.generator_efficiency == p1.motor.generator_efficiency
    assert not (p1.engine.fuel_segments or p1.motor.electric_segments
                or p1.battery.internal_segments)
    assert len(pk.engine.fuel_segments) == DEFAULT_SEGMENTS - 1
    assert len(pk.motor.electric_segments) == DEFAULT_SEGMENTS - 1
    # a constant battery efficiency (Prius) is exact with the base alone; a C-rate table
    # (Sonata) takes segments on both sides
    assert len(pk.battery.internal_segments) == (0 if name == 'prius' else
                                                 2 * (DEFAULT_SEGMENTS - 1))
    for fit_1, fit_k in zip(one.fits, many.fits, strict=True):
        assert _above(fit_k.segments, fit_k.source_power_w, _curve_of(fit_k)) <= 1e-9
        assert fit_k.loaded_error.rms_rel <= fit_1.loaded_error.rms_rel + 1e-12
    engine_1, engine_k = one.fit('engine'), many.fit('engine')
    assert engine_1.loaded_error.max_rel > 0.1 > 0.03 > engine_k.loaded_error.max_rel


def _curve_of(fit):
    """FASTSim's curve of a component fit (fuel, electric or chemical power) [W]."""
    x, eta = fit.source_power_w, fit.source_efficiency
    if fit.name == 'engine':
        return fuel_curve(x, eta, 0.0)
    return np.where(x > 0.0, x / eta, x * eta)


@needs_fastsim
def test_segments_out_of_range_and_lsq(tmp_path, capsys):
    with pytest.raises(ConfigError, match=rf'segments = {MAX_FIT_SEGMENTS + 1} is outside'):
        _imported('prius', segments=MAX_FIT_SEGMENTS + 1)
    assert _imported('prius', FitRule.LSQ).segments == 1
    out = tmp_path / 'v.yaml'
    argv = ['vehicle', 'import-fastsim', 'prius', '--out', str(out), '--fit', 'lsq']
    assert main([*argv, '--segments', '2']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'segments = 2 with the lsq fit' in err[0]
    assert not out.exists()


@needs_fastsim
def test_multi_segment_vehicle_solves_and_passes_the_plant_check(tmp_path, capsys):
    out = tmp_path / 'sonata.yaml'
    # Without the controller's 12.7 s minimum on-time: the DP's state per step still to run
    # would take 14 s here (the on-time is tested on the Prius below).
    argv = ['vehicle', 'import-fastsim', 'sonata', '--out', str(out), '--min-on-time', '0']
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert 'internal segments' in printed and 'fuel segments' in printed
    assert f'--segments {DEFAULT_SEGMENTS}' in out.read_text().splitlines()[0]
    loaded = load_vehicle(out)
    assert loaded.to_dict() == _imported('sonata', min_on_time_s=0.0).params.to_dict()
    assert len(loaded.battery.internal_segments) == 2 * (DEFAULT_SEGMENTS - 1)
    udds = adapter.load_cycle('udds')
    path = tmp_path / 'udds-300.csv'
    lines = ['time_seconds,speed_meters_per_second,grade']
    lines += [f'{t},{v},0' for t, v in enumerate(udds.speed_m_s[:301])]
    path.write_text('\n'.join(lines) + '\n')
    # conftest sets HEV_EMS_STRICT_PLANT_CHECK: a trajectory the plant cannot follow fails
    fuel = {}
    for method in ('milp', 'tblp', 'dp'):
        argv = ['solve', '--vehicle', str(out), '--cycle', str(path), '--method', method,
                '--json', '--no-files']
        assert main(argv) == 0
        data = json.loads(capsys.readouterr().out)
        assert data['status'] == 'optimal'
        fuel[method] = data['fuel_g']
    assert fuel['tblp'] == pytest.approx(fuel['milp'], rel=2e-3)
    assert fuel['dp'] == pytest.approx(fuel['milp'], rel=5e-3)
    one = tmp_path / 'sonata-1.yaml'
    assert main(['vehicle', 'import-fastsim', 'sonata', '--out', str(one), '--segments', '1',
                 '--min-on-time', '0']) == 0
    capsys.readouterr()
    assert main(['solve', '--vehicle', str(one), '--cycle', str(path), '--method', 'milp',
                 '--json', '--no-files']) == 0
    # the one-segment maps lie below the convex ones: a lower optimum
    assert json.loads(capsys.readouterr().out)['fuel_g'] < fuel['milp']


@needs_fastsim
def test_import_from_a_fastsim_file_and_wrong_inputs(tmp_path, capsys):
    import fastsim

    src = tmp_path / 'prius-fastsim.yaml'
    src.write_text(fastsim.Vehicle.from_resource('2016_TOYOTA_Prius_Two.yaml').to_yaml())
    assert main(['vehicle', 'import-fastsim', str(src), '--out', str(tmp_path / 'a.yaml')]) == 0
    assert load_vehicle(tmp_path / 'a.yaml').to_dict() == _imported('prius').params.to_dict()
    capsys.readouterr()
    for source in ('leaf', str(default_config_path())):
        assert main(['vehicle', 'import-fastsim', source, '--out', str(tmp_path / 'b.yaml')]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith('hev-ems: error: ')
    assert not (tmp_path / 'b.yaml').exists()


@needs_fastsim
def test_import_fastsim_refuses_to_overwrite_its_source(tmp_path, capsys, monkeypatch):
    import fastsim

    monkeypatch.chdir(tmp_path)
    text = fastsim.Vehicle.from_resource('2016_TOYOTA_Prius_Two.yaml').to_yaml()
    (tmp_path / 'copy.yaml').write_text(text)
    assert main(['vehicle', 'import-fastsim', 'copy.yaml', '--out', './copy.yaml']) == 2
    assert 'is the FASTSim file being imported' in capsys.readouterr().err
    assert (tmp_path / 'copy.yaml').read_text() == text


@needs_fastsim
@pytest.mark.parametrize(('source', 'message'), [
    ('', 'the FASTSim vehicle is empty'),
    (' ', 'the FASTSim vehicle is empty'),
    ('folder', 'FASTSim vehicle folder: is a folder, not a vehicle file'),
    ('nonexist.yaml', 'cannot read FASTSim vehicle file nonexist.yaml: no such file'),
    ('./nonexist.yaml', 'cannot read FASTSim vehicle file nonexist.yaml: no such file'),
    ('vehicle.txt', 'FASTSim 3 reads a vehicle from a .yaml or .yml file'),
])
def test_what_the_fastsim_vehicle_spec_is_not(tmp_path, monkeypatch, source, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / 'folder').mkdir()
    (tmp_path / 'vehicle.txt').write_text('name: x\n')
    with pytest.raises(ConfigError) as err:
        adapter.load_vehicle_object(source)
    assert message in str(err.value), err.value
    assert 'shipped' not in str(err.value) or source.strip() == ''


@needs_fastsim
def test_a_shipped_resource_name_with_its_suffix_still_loads(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no such file here: the name is the resource's
    vehicle = adapter.load_vehicle_object('2016_TOYOTA_Prius_Two.yaml')
    assert 'Prius' in vehicle.to_dict()['name']


def test_a_fastsim_vehicle_given_where_an_hev_ems_one_belongs_points_to_the_import(
        tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=r'cannot read prius: .*import-fastsim prius --out'):
        load_vehicle('prius')
    (tmp_path / 'fs.yaml').write_text('name: a car\npt_type:\n  HEV: {}\nchassis: {}\n')
    with pytest.raises(ConfigError, match=r'fs.yaml is a FASTSim 3 vehicle, not an hev_ems one: '
                                          r'.*import-fastsim fs.yaml --out vehicle.yaml'):
        load_vehicle('fs.yaml')


@needs_fastsim
@pytest.mark.parametrize(('edit', 'message'), [
    (lambda h: h['res'].__setitem__('energy_capacity_joules', 1000.0),
     'res.energy_capacity_joules x (res.max_soc - res.min_soc) = 1000 J x (0.95 - 0.25)'),
    (lambda h: h['em'].__setitem__('pwr_out_max_watts', 0.0),
     'the FASTSim vehicle field em.pwr_out_max_watts = 0 must be positive'),
    (lambda h: h['fc']['eff_interp_from_pwr_out']['data'].__setitem__('values', [1.2] * 12),
     'fc.eff_interp_from_pwr_out[0] = 1.2: efficiencies must lie in (0, 1]'),
], ids=['capacity', 'motor-power', 'engine-efficiency'])
def test_import_errors_name_the_fastsim_fields(tmp_path, capsys, edit, message):
    import fastsim
    import yaml

    data = yaml.safe_load(fastsim.Vehicle.from_resource('2016_TOYOTA_Prius_Two.yaml').to_yaml())
    edit(data['pt_type']['HEV'])
    src = tmp_path / 'edited.yaml'
    src.write_text(yaml.safe_dump(data))
    assert main(['vehicle', 'import-fastsim', str(src), '--out', str(tmp_path / 'o.yaml')]) == 2
    err = capsys.readouterr().err
    assert message in err and 'np.float64' not in err, err


@needs_fastsim
def test_unknown_vehicle_names_the_choices():
    with pytest.raises(ConfigError, match='Prius'):
        adapter.resolve_vehicle('no such car')
    assert adapter.resolve_vehicle('sonata') == '2021_Hyundai_Sonata_Hybrid_Blue_thrml'


@needs_fastsim
def test_fastsim_cycles_load_through_the_cli_hook():
    from hev_ems.cli.common import resolve_cycle

    udds = resolve_cycle('fastsim:udds')
    assert udds.steps == 1369
    assert udds.distance_m == pytest.approx(11990.4, abs=1.0)
    assert resolve_cycle('fastsim:hwfet').distance_m == pytest.approx(16506.8, abs=1.0)
    with pytest.raises(CycleError, match='hwfet'):
        resolve_cycle('fastsim:nedc')


@pytest.mark.parametrize(
    ('header', 'grade'),
    [
        ('cycSecs,cycMps,cycGrade', True),
        ('time_seconds,speed_meters_per_second,grade', True),
        ('time,mps', False),
        ('time_s,mps,grade', True),  # FASTSim's speed column: its grade is rise over run
    ],
)
def test_fastsim_csv_dialects(tmp_path, header, grade):
    speed = [0.0, 1.5, 3.0, 2.0]
    rows = [f'{t},{v}' + (',0.02' if grade else '') for t, v in enumerate(speed)]
    path = tmp_path / 'c.csv'
    path.write_text(header + '\n' + '\n'.join(rows) + '\n')
    cycle = read_csv(path)
    assert np.allclose(cycle.speed_m_s, speed)
    assert cycle.time_step_s == 1.0
    assert np.allclose(cycle.grade_rad, math.atan(0.02) if grade else 0.0)


@needs_fastsim
@pytest.mark.parametrize('name', ['prius', 'sonata'])
@pytest.mark.parametrize('cycle', ['udds', 'hwfet'])
def test_tractive_energy_agrees_and_the_recost_is_fastsims_fuel(name, cycle):
    c = compare(name, adapter.load_cycle(cycle), run=None, methods=())  # type: ignore[arg-type]
    assert abs(c.tractive_rel_diff) < 0.02
    # the re-costing on FASTSim's map reproduces FASTSim's own fuel, the auxiliary load that
    # FASTSim's engine carries on HWFET included (without it the Prius was 0.5 % low)
    fs = c.rows[0]
    assert fs.recost_l_per_100km == pytest.approx(fs.fuel_l_per_100km, rel=1e-9)


@needs_fastsim
def test_fastsim_compare_cli_short_cycle(tmp_path, capsys):
    udds = adapter.load_cycle('udds')
    path = tmp_path / 'udds-300.csv'
    lines = ['time_seconds,speed_meters_per_second,grade']
    lines += [f'{t},{v},0' for t, v in enumerate(udds.speed_m_s[:301])]
    path.write_text('\n'.join(lines) + '\n')
    argv = ['fastsim-compare', '--vehicle', 'prius', '--cycle', str(path), '--methods',
            'milp,tblp', '--json', '--out', str(tmp_path / 'out')]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert abs(data['tractive_rel_diff']) < 0.02
    assert data['segments'] == DEFAULT_SEGMENTS
    assert (data['min_on_time_s'], data['min_on_steps']) == (5.0, 5)  # FASTSim's controller's
    assert data['fit_errors']['engine']['lines'] == DEFAULT_SEGMENTS
    rows = {r['label']: r for r in data['rows']}
    assert set(rows) == {'fastsim', 'milp', 'tblp'}
    for label in ('milp', 'tblp'):
        assert rows[label]['status'] == 'optimal'
        assert rows[label]['battery_change_kwh'] == pytest.approx(
            data['battery_change_kwh'], abs=1e-6)
    assert rows['milp']['fuel_l_per_100km'] <= rows['tblp']['fuel_l_per_100km'] * (1 + 1e-3)
    assert (tmp_path / 'out').is_dir() and any((tmp_path / 'out').glob('*.png'))


# FASTSim 3.1's RGWDB fc_min_time_on_seconds of the shipped HEVs [s]
CONTROLLER_MIN_ON_S = {'prius': 5.0, 'sonata': 12.722580080119371}


@needs_fastsim
@pytest.mark.parametrize('name', ['prius', 'sonata'])
def test_import_keeps_the_controllers_min_on_time(name):
    hev = adapter.vehicle_data(name)['pt_type']['HEV']
    assert hev['pt_cntrl']['RGWDB']['fc_min_time_on_seconds'] == CONTROLLER_MIN_ON_S[name]
    imported = _imported(name)
    assert imported.params.engine.min_on_time_s == CONTROLLER_MIN_ON_S[name]
    assert imported.params.to_dict()['engine']['min_on_time_s'] == CONTROLLER_MIN_ON_S[name]
    note = next(n for n in imported.notes if 'minimum on-time' in n)
    assert "FASTSim's controller's (RGWDB fc_min_time_on_seconds)" in note
    assert '--min-on-time 0' in note
    # a FASTSim vehicle without its controller: no minimum on-time, said so
    data = adapter.vehicle_data(name)
    del data['pt_type']['HEV']['pt_cntrl']
    bare = import_vehicle(data, air_density_kg_m3=adapter.air_density_kg_m3())
    assert bare.params.engine.min_on_time_s == 0.0
    assert 'engine: no minimum on-time: the FASTSim vehicle names no HEV controller' in bare.notes


def test_controller_min_on_time_of_other_controllers():
    assert controller_min_on_time({'pt_cntrl': {'RGWDB': {'fc_min_time_on_seconds': 7}}})[0] == 7
    for hev, why in [({}, 'names no HEV controller'),
                     ({'pt_cntrl': {'Placeholder': {}}}, 'Placeholder is not RGWDB'),
                     ({'pt_cntrl': {'RGWDB': {}}}, 'has no fc_min_time_on_seconds')]:
        value, note = controller_min_on_time(hev)
        assert value == 0.0 and why in note
    with pytest.raises(ConfigError, match=r'RGWDB.fc_min_time_on_seconds = -2.0 is outside'):
        controller_min_on_time({'pt_cntrl': {'RGWDB': {'fc_min_time_on_seconds': -2.0}}})


@needs_fastsim
def test_min_on_time_override(tmp_path, capsys):
    dropped = _imported('prius', min_on_time_s=0.0)
    assert dropped.params.engine.min_on_time_s == 0.0
    assert 'min_on_time_s' not in dropped.params.to_dict()['engine']
    assert ("engine: no minimum on-time, as asked (--min-on-time 0; FASTSim's controller's is "
            '5 s)') in dropped.notes
    assert _imported('prius', min_on_time_s=8).params.engine.min_on_time_s == 8.0
    for bad in (-1.0, math.nan, True, 3601.0):
        with pytest.raises(ConfigError, match=rf'min_on_time_s \(--min-on-time\) = {bad!r} is'):
            _imported('prius', min_on_time_s=bad)
    out = tmp_path / 'v.yaml'
    argv = ['vehicle', 'import-fastsim', 'prius', '--out', str(out)]
    assert main([*argv, '--min-on-time', '-1']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'min_on_time_s (--min-on-time) = -1.0 is outside' in err[0]
    assert not out.exists()
    assert main([*argv, '--min-on-time', '0']) == 0
    capsys.readouterr()
    assert out.read_text().splitlines()[0].endswith('--min-on-time 0.')
    assert load_vehicle(out).engine.min_on_time_s == 0.0


@needs_fastsim
def test_comparison_optimum_obeys_the_controllers_min_on_time():
    from hev_ems.cli import build_parser
    from hev_ems.cli.fastsim import runner

    udds = adapter.load_cycle('udds')
    cycle = Cycle(name='UDDS-200', time_step_s=1.0, speed_m_s=udds.speed_m_s[:201], gear=None,
                  grade_rad=udds.grade_rad[:200])
    run = runner(build_parser().parse_args(['fastsim-compare', '--vehicle', 'prius', '--json']))
    held = compare('prius', cycle, run, ('milp', 'tblp'))
    free = compare('prius', cycle, run, ('tblp',), min_on_time_s=0.0)
    maps = held.maps
    assert maps.min_on_steps == 5 and free.maps.min_on_steps == 0
    for method, result in held.results.items():
        assert result.status.value == 'optimal', method
        on = result.engine_on
        assert np.array_equal(hold_min_on(on, maps.engine_available, maps.min_on_steps), on)
    # without it the TB-LP optimum runs the engine for shorter than FASTSim's controller may
    on = free.results['tblp'].engine_on
    assert not np.array_equal(hold_min_on(on, maps.engine_available, maps.min_on_steps), on)


def test_missing_extra_is_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, 'fastsim', None)  # import fastsim raises ImportError
    assert main(['vehicle', 'import-fastsim', 'prius', '--out', str(tmp_path / 'v.yaml')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["hev-ems: error: FASTSim is not installed: pip install '.[fastsim]' "
                   '(or make venv)']


def test_core_does_not_import_fastsim():
    code = ('import sys; from hev_ems.cli import build_parser; import hev_ems.fastsim.compare; '
            'build_parser(); assert "fastsim" not in sys.modules, "imported"')
    subprocess.run([sys.executable, '-c', code], check=True)


def test_a_fastsim_error_is_told_by_its_root_cause():
    text = (
        'HEV run_once failed at line [fastsim-core/src/simdrive/mod.rs:173]\ntime step: 1063\n'
        ' with originating error: [solver step failed at line [fastsim-core/src/simdrive/mod.rs'
        ':325]\ntime step: 1063\n with originating error: [set_ach_speed failed at line [fastsim'
        '-core/src/simdrive/mod.rs:448] with cycle speed 27.063492063492063 m^1 s^-1 and '
        'originating error [fastsim-core/src/simdrive/mod.rs:850]\nfailed to meet speed trace\n'
        '    prescribed speed: 60.539307586551686 mph\n    achieved speed: 59.994765089570535 '
        'mph\n]]\n\nStack backtrace:\n   0: <anyhow::kind::Adhoc>::new\n')
    assert adapter._root_cause(RuntimeError(text)) == (
        'failed to meet speed trace; prescribed speed: 60.54 mph; achieved speed: 59.99 mph '
        '(time step 1063)')
    soc = ('HEV run_once failed at line [fastsim-core/src/simdrive/mod.rs:212]\n'
           'fastsim-core/src/simdrive/mod.rs:212\nSOC balancing surpassed '
           'sim_params.soc_balance_iter_err = 5 iterations\n\nStack backtrace:\n  0: x\n')
    assert adapter._root_cause(RuntimeError(soc)) == (
        'SOC balancing surpassed sim_params.soc_balance_iter_err = 5 iterations')
    assert adapter._root_cause(RuntimeError('plain')) == 'plain'


@needs_fastsim
def test_fastsim_failing_a_cycle_says_why(capsys):
    from hev_ems.powertrain.cycles import nedc

    with pytest.raises(HevEmsError, match=r'FASTSim failed on NEDC: failed to meet speed trace; '
                                          r'prescribed speed: .* mph; achieved speed: .* mph'):
        adapter.simulate('prius', nedc())


@needs_fastsim
def test_a_cycle_that_does_not_start_at_rest_is_warned_about(tmp_path, capsys):
    udds = adapter.load_cycle('udds')
    speed = udds.speed_m_s.copy()
    speed[0] = 0.5  # FASTSim starts at rest whatever the first speed is
    path = tmp_path / 'moving.csv'
    path.write_text('time_s,speed_m_s\n' + ''.join(f'{k},{v}\n' for k, v in enumerate(speed)))
    assert main(['fastsim-compare', '--vehicle', 'prius', '--cycle', str(path), '--methods',
                 'tblp', '--no-files']) == 0
    err = capsys.readouterr().err
    assert 'warning: moving starts at 0.5 m/s: FASTSim starts every drive at rest' in err


@needs_fastsim
def test_a_fastsim_cycle_name_without_its_prefix_says_how_to_write_it(capsys):
    assert main(['solve', '--cycle', 'udds', '--no-files']) == 2
    assert "'udds' is a FASTSim cycle: write fastsim:udds" in capsys.readouterr().err
    assert main(['solve', '--cycle', 'fastsim:nope', '--no-files']) == 2
    assert "unknown FASTSim cycle 'nope': give one of hwfet, udds" in capsys.readouterr().err
