"""The receding-horizon supervisor core: budget, fallbacks, soft bounds, warm start."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.errors import ConfigError, HevEmsError, SolverError
from hev_ems.online.supervisor import Horizon, Supervisor, SupervisorParams
from hev_ems.powertrain.model import simulate
from hev_ems.results import StrategyResult
from hev_ems.solution import SolveStatus


def horizon_at(maps, k: int, h: int, energy: float) -> Horizon:  # noqa: ANN001
    sl = slice(k, min(k + h, maps.steps))
    return Horizon(speed_m_s=maps.speed_m_s[sl], gear=maps.gear[sl],
                   power_request_w=maps.power_request_w[sl], battery_energy_j=energy)


class FakeClock:
    """A clock that advances only when a (slow) solve runs: deterministic budget tests."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class SlowBackend(FastBackend):
    """Every LP takes ``lp_s`` of fake time."""

    def __init__(self, clock: FakeClock, lp_s: float) -> None:
        super().__init__()
        self.clock = clock
        self.lp_s = lp_s
        self.calls = 0

    def solve(self, problem, *, time_limit_s=None):  # noqa: ANN001, ANN201
        self.calls += 1
        self.clock.now += self.lp_s
        return super().solve(problem)


def test_budget_is_enforced_with_a_slow_solver(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    clock = FakeClock()
    backend = SlowBackend(clock, lp_s=0.03)
    sup = Supervisor(vehicle, SupervisorParams(horizon_steps=120, time_budget_s=0.1,
                                               target_mode='fixed'), clock=clock)
    sup._backend = backend  # inject
    outs = []
    for k in range(300, 310):
        before = clock.now
        out = sup.step(horizon_at(nedc_maps, k, 120, 0.5 * capacity))
        outs.append(out)
        spent = clock.now - before
        # Unbudgeted TB-LP needs about 10 LPs here (0.3 s); the budget allows 3, and after the
        # first step the supervisor knows how long an LP takes and stops before the budget.
        assert spent <= 0.1 + (0.03 if k == 300 else 1e-9)
        assert out.diagnostics.solve_time_s == pytest.approx(spent)
    assert all(o.diagnostics.status in ('time_limit', 'fallback') for o in outs)
    assert any(o.diagnostics.fallback == 'none' for o in outs)  # anytime: best plan so far
    assert sum(o.diagnostics.deadline_missed for o in outs[1:]) == 0


def failing_solver(*args, **kwargs) -> StrategyResult:  # noqa: ANN002, ANN003
    raise SolverError('injected failure')


def test_fallback_order(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    e0 = 0.5 * capacity
    cold = Supervisor(vehicle, SupervisorParams(), solver=failing_solver)
    k = 900  # EUDC at 70-100 km/h: the motor alone cannot drive
    out = cold.step(horizon_at(nedc_maps, k, 120, e0))
    assert out.diagnostics.fallback == 'rule'
    assert 'injected failure' in out.diagnostics.error
    assert out.diagnostics.status == 'fallback'
    m = nedc_maps.window(k, k + 1)
    traj = simulate(m, np.array([out.engine_on]), np.array([out.motor_power_w]), e0)
    assert traj.unmet_power_w[0] < 1e-6  # the rule keeps the vehicle driving

    warm = Supervisor(vehicle, SupervisorParams())
    first = warm.step(horizon_at(nedc_maps, k, 120, e0))
    assert first.diagnostics.fallback == 'none'
    warm.solver = failing_solver
    second = warm.step(horizon_at(nedc_maps, k + 1, 120, e0))
    assert second.diagnostics.fallback == 'shifted_plan'
    assert second.engine_on == first.planned_engine_on[1]
    assert second.motor_power_w == pytest.approx(first.planned_motor_power_w[1])


def test_empty_result_falls_back(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    def nothing(maps, backend, **kwargs) -> StrategyResult:  # noqa: ANN001, ANN003
        return StrategyResult(method='tblp', status=SolveStatus.TIME_LIMIT, objective_j=np.nan,
                              values={}, time_step_s=1.0, solve_time_s=0.0, lp_solves=0)

    sup = Supervisor(vehicle, solver=nothing)
    out = sup.step(horizon_at(nedc_maps, 100, 60, 0.5 * capacity))
    assert out.diagnostics.fallback == 'rule'
    assert 'no plan within the budget' in out.diagnostics.error


@pytest.mark.parametrize('start', [0.1, 0.95])
def test_soft_bounds_steer_back(vehicle, nedc_maps, capacity, start: float) -> None:  # noqa: ANN001
    params = SupervisorParams(min_energy_frac=0.3, max_energy_frac=0.7, horizon_steps=300,
                              target_mode='fixed')
    out = Supervisor(vehicle, params).step(horizon_at(nedc_maps, 780, 300, start * capacity))
    d = out.diagnostics
    assert d.fallback == 'none'
    e = out.planned_battery_energy_j
    if start < 0.3:
        assert d.bound_violation_j == pytest.approx((start - 0.3) * capacity)
        drain = vehicle.battery.auxiliary_power_w / vehicle.battery.discharge_efficiency * 300
        assert e.min() >= start * capacity - drain - 1.0  # no further out than idling drains
    else:
        assert d.bound_violation_j == pytest.approx((start - 0.7) * capacity)
        assert e.max() <= start * capacity + 1.0
    assert e[-1] == pytest.approx(0.5 * capacity, rel=1e-6)  # and back to the target


def test_unreachable_target_is_reported(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    params = SupervisorParams(min_energy_frac=0.0, max_energy_frac=1.0, target_frac=0.9,
                              target_mode='fixed')
    # Idling at the start of the NEDC: the engine cannot charge in gear 0.
    out = Supervisor(vehicle, params).step(horizon_at(nedc_maps, 0, 10, 0.5 * capacity))
    assert out.diagnostics.status == 'infeasible'
    assert out.diagnostics.target_shortfall_j > 0.3 * capacity
    assert out.engine_on is False


def test_warm_start_gives_the_cold_plan(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    # The warm start is the price rule's search bracket (fixed mode); in the price mode the
    # online lambda itself carries history, so a cold supervisor has another price. A clock
    # that stands still: the budget never cuts a search short, so the plans are comparable.
    params = SupervisorParams(horizon_steps=120, target_mode='fixed')
    warm = Supervisor(vehicle, params, clock=lambda: 0.0)
    energy = 0.5 * capacity
    for k in range(200, 260):
        out = warm.step(horizon_at(nedc_maps, k, 120, energy))
        traj = simulate(nedc_maps.window(k, k + 1), np.array([out.engine_on]),
                        np.array([out.motor_power_w]), energy)
        energy = float(traj.battery_energy_j[-1])
        cold = Supervisor(vehicle, params, clock=lambda: 0.0).step(
            horizon_at(nedc_maps, k, 120, energy))
        nxt = warm.step(horizon_at(nedc_maps, k, 120, energy))
        np.testing.assert_array_equal(nxt.planned_engine_on, cold.planned_engine_on)
        np.testing.assert_allclose(nxt.planned_motor_power_w, cold.planned_motor_power_w,
                                   atol=1e-6)
        assert nxt.diagnostics.lp_solves <= cold.diagnostics.lp_solves


def test_params_validation() -> None:
    with pytest.raises(ConfigError, match=r'horizon_steps = 0 is outside \[1, 3600\]'):
        SupervisorParams(horizon_steps=0)
    with pytest.raises(ConfigError, match='target_frac = 0.9 is outside'):
        SupervisorParams(target_frac=0.9, max_energy_frac=0.8)
    with pytest.raises(ConfigError, match='unknown supervisor parameter'):
        SupervisorParams().with_changes(horizon=3)
    with pytest.raises(ConfigError, match='threshold_rule'):
        SupervisorParams().with_changes(threshold_rule='best')


def test_bad_horizon_raises(vehicle) -> None:  # noqa: ANN001
    sup = Supervisor(vehicle)
    with pytest.raises(HevEmsError, match='gear'):
        sup.step(Horizon(speed_m_s=np.ones(3), gear=np.array([1, 9, 1]),
                         power_request_w=np.zeros(3), battery_energy_j=1e6))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(k=st.integers(0, 1150), frac=st.floats(0.0, 1.0), h=st.integers(1, 150))
def test_setpoints_within_actuator_limits(vehicle, nedc_maps, capacity, k, frac, h) -> None:  # noqa: ANN001
    sup = Supervisor(vehicle, SupervisorParams(horizon_steps=h))
    out = sup.step(horizon_at(nedc_maps, k, h, frac * capacity))
    m = nedc_maps
    assert m.motor_min_power_w[k] - 1e-9 <= out.motor_power_w <= m.motor_max_power_w[k] + 1e-9
    assert not (out.engine_on and not m.engine_available[k])
    traj = simulate(m.window(k, k + 1), np.array([out.engine_on]),
                    np.array([out.motor_power_w]), frac * capacity)
    assert traj.fuel_power_w[0] >= 0.0
    assert traj.unmet_power_w[0] < 1e-6


def test_closed_loop_short_cycle(vehicle, nedc_maps, capacity) -> None:  # noqa: ANN001
    """Closed loop over the EUDC: no fallbacks, charge-sustaining, close to offline TB-LP.

    On a clock that does not advance, so that the budget (tested above) cannot bind on a loaded
    machine and the test checks the planning alone.
    """
    m = nedc_maps.window(780, 1180)
    sup = Supervisor(vehicle, SupervisorParams(horizon_steps=120, target_mode='fixed'),
                     clock=FakeClock())
    energy = 0.5 * capacity
    fuel = 0.0
    for k in range(m.steps):
        out = sup.step(horizon_at(m, k, 120, energy))
        assert out.diagnostics.fallback == 'none'
        traj = simulate(m.window(k, k + 1), np.array([out.engine_on]),
                        np.array([out.motor_power_w]), energy)
        fuel += float(traj.fuel_power_w[0]) * m.time_step_s
        energy = float(traj.battery_energy_j[-1])
    assert energy == pytest.approx(0.5 * capacity, rel=0.01)
    offline = tblp(m, FastBackend(), initial_energy_j=0.5 * capacity,
                   target_energy_j=0.5 * capacity, min_energy_j=0.2 * capacity,
                   max_energy_j=0.8 * capacity)
    assert offline.fuel_j <= fuel <= offline.fuel_j * 1.05


def test_ecms_strategy_in_the_runtime(vehicle, capacity) -> None:  # noqa: ANN001
    """strategy: ecms runs causal ECMS through the same runtime and messages as TB-LP."""
    from hev_ems.online.closed_loop import DriveSetup, drive
    from hev_ems.powertrain.cycles import eudc

    base = SupervisorParams(strategy='ecms')
    res = drive(DriveSetup(vehicle=vehicle, cycle=eudc(), params=base))
    assert res.steps == 400 and res.missed_deadlines == 0 and res.fallbacks == 0
    assert res.unmet_energy_j < 1e-6
    assert 0.2 * capacity <= min(res.battery_energy_j)
    assert max(res.battery_energy_j) <= 0.8 * capacity
    assert all(n == 0 for n in res.lp_solves)
    tblp_run = drive(DriveSetup(vehicle=vehicle, cycle=eudc(), params=SupervisorParams()))
    assert tblp_run.fuel_j != res.fuel_j


def test_input_rule_counts_stale_missing_and_unequal() -> None:
    from hev_ems.online.inputs import InputAssembler, Kind

    a = InputAssembler(gear_count=5, capacity_j=1e6, max_input_age_s=2.0)
    assert a.offer_horizon(Kind.VELOCITY, [1.0, 2.0], now_s=10.0) is None
    assert a.offer_horizon(Kind.GEAR, [1, 2], now_s=10.0) is None
    assert a.ready(11.0)[0] is None  # power request and battery state not there yet
    horizon, notes = a.ready(13.0)  # the two horizons are now 3 s old
    assert horizon is None
    assert a.rejected['velocity: stale'] == 1 and a.rejected['gear: stale'] == 1
    assert a.rejected['power_request: missing'] == 1 and a.rejected['battery_state: missing'] == 1
    assert len(notes) == 4
    for kind in (Kind.VELOCITY, Kind.GEAR, Kind.POWER_REQUEST):
        a.offer_horizon(kind, [1.0, 2.0, 3.0] if kind is Kind.GEAR else [1.0, 2.0], now_s=20.0)
    a.offer_battery(0.5, stamp_s=20.0, now_s=20.0)
    horizon, _ = a.ready(20.0)
    assert horizon is None and a.rejected['gear: unequal horizon lengths'] == 1  # the odd one
    for kind in (Kind.VELOCITY, Kind.GEAR, Kind.POWER_REQUEST):
        a.offer_horizon(kind, [1.0, 2.0], now_s=21.0)
    horizon, _ = a.ready(21.0)
    assert horizon is not None and horizon.battery_energy_j == 0.5e6
    assert a.ready(21.0)[0] is None  # consumed: the next step needs four new inputs
