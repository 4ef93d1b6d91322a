"""The supervisor's price mode (issue 10): online lambda, kept plans, short horizons, tools."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hev_ems import messages as msgs
from hev_ems.errors import ConfigError
from hev_ems.online.closed_loop import DriveSetup, VirtualClock, drive
from hev_ems.online.price import PriceEstimator
from hev_ems.online.simulation import PreviewParams
from hev_ems.online.supervisor import Horizon, Supervisor, SupervisorParams
from hev_ems.powertrain.cycles import ece15

ESTIMATOR = dict(time_step_s=1.0, default=3.0, gain_p=2.0, gain_i=0.01,
                 filter_time_constant_s=100.0, preview_weight=0.0, preview_price=math.nan,
                 max_price=10.0)


def horizon_at(maps, k: int, h: int, energy: float) -> Horizon:  # noqa: ANN001
    sl = slice(k, min(k + h, maps.steps))
    return Horizon(speed_m_s=maps.speed_m_s[sl], gear=maps.gear[sl],
                   power_request_w=maps.power_request_w[sl], battery_energy_j=energy)


def test_price_rises_below_the_reference_and_falls_above() -> None:
    low, high = PriceEstimator(), PriceEstimator()
    below = low.update(error_frac=0.1, **ESTIMATOR)
    above = high.update(error_frac=-0.1, **ESTIMATOR)
    assert below.price > 3.0 > above.price
    assert below.price == pytest.approx(below.base + below.proportional + below.integral)
    assert below.proportional == pytest.approx(0.2) and below.integral == pytest.approx(1e-3)


def test_integral_does_not_wind_up_while_clipped() -> None:
    est = PriceEstimator()
    for _ in range(1000):
        out = est.update(error_frac=1.0, **ESTIMATOR)  # far below: clipped at the top
    assert out.price == pytest.approx(10.0, abs=1e-9)
    assert est.integral < 10.0  # stopped growing once the price hit the clip
    back = est.update(error_frac=-0.5, **ESTIMATOR)
    assert back.price < 10.0  # and the price leaves the clip as soon as the error turns


def test_preview_price_is_filtered_into_the_base() -> None:
    est = PriceEstimator()
    kw = dict(ESTIMATOR, preview_weight=1.0, preview_price=5.0, gain_p=0.0, gain_i=0.0)
    first = est.update(error_frac=0.0, **kw)
    assert first.base == pytest.approx(3.0 + 0.01 * 2.0)
    for _ in range(2000):
        last = est.update(error_frac=0.0, **kw)
    assert last.base == pytest.approx(5.0, rel=1e-6) and last.preview == 5.0


def test_price_mode_is_the_default_and_reports_its_parts(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    sup = Supervisor(vehicle)
    assert sup.params.target_mode == 'price'
    out = sup.step(horizon_at(nedc_maps, 200, 30, 0.45 * capacity))
    d = out.diagnostics
    assert d.fallback == 'none' and d.status == 'ok'
    assert d.price > sup.params.price_default  # below the reference: energy is worth more
    assert d.price == pytest.approx(d.price_base + d.price_proportional + d.price_integral)
    assert d.threshold == d.price


def test_price_mode_keeps_a_plan_whose_future_cannot_be_met(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    """A predicted request beyond the powertrain later in the horizon is priced, not fatal."""
    h = horizon_at(nedc_maps, 100, 30, 0.5 * capacity)
    power = np.array(h.power_request_w, dtype=float)
    power[10] = 10.0 * float(np.max(np.abs(power))) + 1e5
    for mode in ('price', 'fixed'):
        sup = Supervisor(vehicle, SupervisorParams(target_mode=mode))
        out = sup.step(Horizon(speed_m_s=h.speed_m_s, gear=h.gear, power_request_w=power,
                               battery_energy_j=h.battery_energy_j))
        assert out.diagnostics.fallback == 'none', mode
        assert out.diagnostics.unmet_future_j > 1e4, mode
    power[0] = power[10]  # now the step commanded now cannot be met: fall back
    out = Supervisor(vehicle).step(Horizon(speed_m_s=h.speed_m_s, gear=h.gear,
                                           power_request_w=power,
                                           battery_energy_j=h.battery_energy_j))
    assert out.diagnostics.fallback != 'none'
    assert "first step's request" in out.diagnostics.error


def test_a_short_preview_is_used_as_it_comes(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    sup = Supervisor(vehicle, SupervisorParams(horizon_steps=120))
    out = sup.step(horizon_at(nedc_maps, 300, 12, 0.5 * capacity))
    assert out.diagnostics.horizon_steps == 12 and out.diagnostics.fallback == 'none'
    assert out.planned_battery_energy_j.size == 13


def test_a_longer_preview_weighs_more_in_the_base(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    """w_eff = w T^4 / (T^4 + T_w^4): the base moves to the preview price by Ts / tau x w_eff."""
    params = SupervisorParams(horizon_steps=600)
    tau, t_w = params.price_time_constant_s, params.price_preview_time_s
    for steps in (30, 120, 480):
        d = Supervisor(vehicle, params).step(
            horizon_at(nedc_maps, 100, steps, 0.5 * capacity)).diagnostics
        assert math.isfinite(d.price_preview) and d.price_preview != params.price_default
        weight = (d.price_base - params.price_default) / (
            d.price_preview - params.price_default) * tau / params.time_step_s
        seconds = steps * params.time_step_s
        assert weight == pytest.approx(
            params.price_preview_weight * seconds**4 / (seconds**4 + t_w**4), rel=1e-9), steps


def test_price_parameters_are_validated() -> None:
    with pytest.raises(ConfigError, match='price_gain_p'):
        SupervisorParams(price_gain_p=-1.0)
    with pytest.raises(ConfigError, match='target_mode'):
        SupervisorParams(target_mode='cheap')


def test_closed_loop_price_mode_short_noisy_preview(vehicle, capacity) -> None:  # noqa: ANN001
    """ECE-15, 10-step noisy preview: no fallbacks, near charge-sustaining, deterministic."""
    setup = DriveSetup(vehicle=vehicle, cycle=ece15(), params=SupervisorParams(horizon_steps=10),
                       preview=PreviewParams(steps=10, noise=0.1, seed=3))
    topics: list[tuple[str, dict]] = []
    first = drive(setup, clock=VirtualClock(), tap=lambda t, m, _: topics.append((t, m)))
    again = drive(setup, clock=VirtualClock())
    # The preview is rounded to 1 W, so a plan at an actuator limit may miss up to 1 W a step.
    assert first.fallbacks == 0 and first.unmet_energy_j < 1.0 * first.steps
    assert abs(first.final_energy_frac - 0.5) < 0.05
    assert first.motor_power_w == again.motor_power_w  # replays are exact
    labels = [m['layout']['dim'][0]['label'] for t, m in topics if t == 'plan/battery_energy']
    assert all(label.startswith('battery_energy_j; price ') for label in labels)
    diag = [msgs.diagnostic_values(m) for t, m in topics if t == '/diagnostics']
    assert all(float(d['price']) > 0.0 and 'price_integral' in d for d in diag)


def test_record_json_prints_one_object(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hev_ems.cli import main

    out = tmp_path / 'ece.mcap'
    # the paper-style car burns fuel on ECE-15 (the default car drives it on the battery)
    paper = Path(__file__).resolve().parents[1] / 'config' / 'vehicle-paper.yaml'
    assert main(['record', '--cycle', 'ece15', '--transport', 'none', '--virtual-clock',
                 '--preview-steps', '20', '--set', 'horizon_steps=20', '--out', str(out),
                 '--vehicle', str(paper), '--json']) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ('fuel_j', 'fuel_g', 'final_energy_frac', 'steps', 'fallbacks',
                'deadline_misses', 'solve_time_p50_s', 'solve_time_p99_s'):
        assert key in data, key
    assert data['steps'] == 195 and data['fuel_j'] > 0.0 and out.exists()
    assert data['fuel_g'] == pytest.approx(data['fuel_j'] / 42.6e3, rel=0.2)


def test_record_keeps_an_existing_bag_unless_told_to_overwrite(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A recorded drive is not lost to a repeated command (as ros2 bag record refuses)."""
    from hev_ems.cli import main

    out = tmp_path / 'ece.mcap'
    out.write_bytes(b'an older drive')
    argv = ['record', '--cycle', 'ece15', '--transport', 'none', '--virtual-clock',
            '--preview-steps', '20', '--set', 'horizon_steps=20', '--out', str(out)]
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert f'--out {out}: the file exists' in err and '--overwrite' in err
    assert out.read_bytes() == b'an older drive'
    assert main([*argv, '--overwrite']) == 0
    assert out.read_bytes()[:8] == b'\x89MCAP0\r\n'
    capsys.readouterr()
    # the demo's --bag alike, refused before the nodes start
    assert main(['demo', '--cycle', 'ece15', '--bag', str(out), '--out',
                 str(tmp_path / 'demo')]) != 0
    assert '--bag' in capsys.readouterr().err and out.read_bytes()[:8] == b'\x89MCAP0\r\n'


def test_one_lp_as_long_as_the_budget_does_not_stop_planning(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    """After an LP that took the whole budget, later steps plan again (the peak decays)."""
    from hev_ems.backends.fast import FastBackend

    class Clock:
        now = 0.0

        def __call__(self) -> float:
            return self.now

    clock = Clock()

    class OnceSlow(FastBackend):
        calls = 0

        def solve(self, problem, *, time_limit_s=None):  # noqa: ANN001, ANN201
            OnceSlow.calls += 1
            if OnceSlow.calls == 1:
                clock.now += 0.5  # five budgets
            return super().solve(problem)

    sup = Supervisor(vehicle, SupervisorParams(horizon_steps=30), clock=clock)
    sup._backend = OnceSlow()
    outs = [sup.step(horizon_at(nedc_maps, k, 30, 0.5 * capacity)) for k in range(300, 400)]
    assert outs[-1].diagnostics.fallback == 'none' and outs[-1].diagnostics.lp_solves > 0


def test_cubic_gain_pulls_hard_only_on_large_errors() -> None:
    small, large = PriceEstimator(), PriceEstimator()
    kw = dict(ESTIMATOR, gain_p=0.0, gain_i=0.0, gain_cubic=1000.0)
    assert small.update(error_frac=0.01, **kw).proportional == pytest.approx(1e-3)
    assert large.update(error_frac=0.1, **kw).proportional == pytest.approx(1.0)


def test_reset_forgets_the_price_state(vehicle, ece_maps, capacity) -> None:  # noqa: ANN001
    """A bus restart or a clock jump (issue 12): the price starts over like a new supervisor."""
    used = Supervisor(vehicle)
    for k in range(60):  # far below the target: the integral grows
        used.step(horizon_at(ece_maps, k, 30, 0.3 * capacity))
    used.reset()
    fresh = Supervisor(vehicle)
    a = used.step(horizon_at(ece_maps, 0, 30, 0.5 * capacity))
    b = fresh.step(horizon_at(ece_maps, 0, 30, 0.5 * capacity))
    assert a.diagnostics.price == b.diagnostics.price
    assert a.diagnostics.price_integral == b.diagnostics.price_integral == 0.0
    assert a.motor_power_w == b.motor_power_w and a.engine_on == b.engine_on
