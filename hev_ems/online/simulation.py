"""The simulated vehicle bus (pure core): preview horizons, the plant, and the run's totals.

The plant is the exact piecewise-affine model (:func:`hev_ems.powertrain.model.simulate`): the
motor
follows its setpoint within its limits, the engine (when the supervisor turns it on) supplies the
rest of the request within its limits, the brakes absorb any surplus, and what neither can
deliver is counted as unmet demand. Fuel and battery energy integrate with the model's losses.
The battery cannot hold less than nothing or more than its capacity: where a step's setpoints
would take it past 0 or the capacity, its management system limits the motor's power just
enough (the engine, when on, supplies the rest of the request; what is left is unmet), and
auxiliary energy that an empty battery cannot supply at all counts as unmet too.

Preview: perfect (the cycle itself), or noisy: the prediction j steps ahead of speed and power
request is multiplied by (1 + sigma sqrt(j / H) e_j), e_j standard normal, drawn from a generator
seeded by (seed, step), so a run is reproducible, and rounded to 1 mm/s and 1 W; the first step
(j = 0) is then exact to that resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hev_ems import messages as msgs
from hev_ems.errors import ConfigError
from hev_ems.online.supervisor import Horizon, rule_plan
from hev_ems.powertrain.config import VehicleParams
from hev_ems.powertrain.cycles import Cycle
from hev_ems.powertrain.model import PlantTrajectory, StepMaps, simulate, step_maps

PREVIEW_RANGES: dict[str, tuple[float, float]] = {
    'steps': (1, 3600),
    'noise': (0.0, 1.0),
    'seed': (0, 2**63 - 1),
}
"""Allowed range of each preview parameter (integer bounds: an integer parameter); the CLI
checks its --preview-* and --seed flags against this table."""


@dataclass(frozen=True, kw_only=True, slots=True)
class PreviewParams:
    """How the bus predicts the horizon.

    Attributes:
        steps: preview length H [-].
        noise: relative noise sigma at the far end of the preview [-] (0: perfect preview).
        seed: seed of the noise.
    """

    steps: int = 300
    noise: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name, (low, high) in PREVIEW_RANGES.items():
            value = getattr(self, name)
            if isinstance(low, int):
                if not (isinstance(value, int) and not isinstance(value, bool)
                        and low <= value <= high):
                    raise ConfigError(f'preview.{name} = {value} must be an integer in '
                                      f'[{low}, {high}]')
            elif not (isinstance(value, (int, float)) and math.isfinite(value)
                      and low <= value <= high):
                raise ConfigError(f'preview.{name} = {value} is outside [{low:g}, {high:g}]')


@dataclass(frozen=True, kw_only=True, slots=True)
class StepRecord:
    """What the plant did in one step.

    ``start_fuel_j`` is the start's fuel if the engine started in this step (off before it, or
    at the start of the drive) [J]; ``battery_limited``: the battery's energy limits cut the
    motor's setpoint in this step.
    """

    engine_on: bool
    motor_power_w: float
    engine_power_w: float
    fuel_power_w: float
    battery_energy_j: float
    unmet_power_w: float
    brake_power_w: float
    start_fuel_j: float = 0.0
    battery_limited: bool = False


@dataclass
class BusSimulator:
    """Plays a cycle: horizons out, setpoints in, plant forward.

    Attributes:
        vehicle: the vehicle model.
        cycle: the cycle driven.
        initial_energy_j: battery energy at the start [J].
        preview: preview parameters.
    """

    vehicle: VehicleParams
    cycle: Cycle
    initial_energy_j: float
    preview: PreviewParams = field(default_factory=PreviewParams)
    maps: StepMaps = field(init=False)
    energy_j: float = field(init=False)
    step: int = field(init=False, default=0)
    records: list[StepRecord] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        self.maps = step_maps(self.vehicle, self.cycle)
        self.energy_j = float(self.initial_energy_j)

    @property
    def done(self) -> bool:
        """Whether every step of the cycle has been driven."""
        return self.step >= self.maps.steps

    @property
    def time_s(self) -> float:
        """Simulated time at the start of the current step [s]."""
        return self.step * self.maps.time_step_s

    def horizon(self) -> Horizon:
        """The preview from the current step (shorter near the end of the cycle)."""
        k = self.step
        stop = min(k + self.preview.steps, self.maps.steps)
        speed = self.maps.speed_m_s[k:stop].copy()
        power = self.maps.power_request_w[k:stop].copy()
        if self.preview.noise > 0.0:
            rng = np.random.default_rng([self.preview.seed, k])
            j = np.arange(stop - k)
            scale = self.preview.noise * np.sqrt(j / self.preview.steps)
            speed = np.maximum(speed * (1.0 + scale * rng.standard_normal(j.size)), 0.0)
            power = power * (1.0 + scale * rng.standard_normal(j.size))
            # A prediction carries no more digits than it can know: mm/s and W (this also keeps
            # recorded bags compressible).
            speed = np.round(speed, 3)
            power = np.round(power, 0)
        return Horizon(
            speed_m_s=speed,
            gear=self.maps.gear[k:stop].copy(),
            power_request_w=power,
            battery_energy_j=self.energy_j,
        )

    def input_messages(self) -> list[tuple[str, dict[str, Any]]]:
        """What the bus publishes for the current step, in order.

        /clock, the three horizons and the battery state, stamped with the step's time.
        """
        t = self.time_s
        h = self.horizon()
        cap = self.vehicle.battery.energy_capacity_j
        return [
            ('/clock', msgs.clock(t)),
            ('horizon/velocity', msgs.float_array(h.speed_m_s, 'speed_m_s')),
            ('horizon/gear', msgs.int_array(h.gear, 'gear')),
            ('horizon/power_request', msgs.float_array(h.power_request_w, 'power_request_w')),
            ('battery_state', msgs.battery_state(self.battery_fraction(), t, cap)),
        ]

    def battery_fraction(self) -> float:
        """Battery energy as a fraction of the capacity (BatteryState.percentage)."""
        return self.energy_j / self.vehicle.battery.energy_capacity_j

    def apply(self, engine_on: bool, motor_power_w: float) -> StepRecord:
        """Drive the current step with these setpoints and advance."""
        k = self.step
        window = self.maps.window(k, k + 1)
        traj, short_j = self._within_battery(window, engine_on, float(motor_power_w))
        limited = bool(traj.motor_power_w[0] != np.clip(
            motor_power_w, window.motor_min_power_w[0], window.motor_max_power_w[0]))
        capacity = self.vehicle.battery.energy_capacity_j
        self.energy_j = min(max(float(traj.battery_energy_j[-1]), 0.0), capacity)
        started = bool(traj.engine_on[0]) and not (self.records and self.records[-1].engine_on)
        rec = StepRecord(
            engine_on=bool(traj.engine_on[0]),
            motor_power_w=float(traj.motor_power_w[0]),
            engine_power_w=float(traj.engine_power_w[0]),
            fuel_power_w=float(traj.fuel_power_w[0]),
            battery_energy_j=self.energy_j,
            unmet_power_w=float(traj.unmet_power_w[0]) + short_j / self.maps.time_step_s,
            brake_power_w=float(traj.brake_power_w[0]),
            start_fuel_j=self.maps.start_fuel_j if started else 0.0,
            battery_limited=limited or short_j > 0.0,
        )
        self.records.append(rec)
        self.step += 1
        return rec

    def fallback_setpoints(self, engine_on: bool, motor_power_w: float, held_for_s: float,
                           hold_max_s: float) -> tuple[bool, float, str]:
        """What the bus applies to the current step when no setpoint came for it.

        The last setpoints are held for at most ``hold_max_s`` since the last answered step,
        and only while they meet the request; otherwise the bus's own default: the engine on
        whenever the motor alone cannot meet the request
        (:func:`hev_ems.online.supervisor.rule_plan`), so the vehicle keeps driving.

        Returns:
            (engine on, motor power [W], 'held' or 'default').
        """
        k = self.step
        window = self.maps.window(k, k + 1)
        if held_for_s <= hold_max_s:
            traj = simulate(window, np.array([engine_on]), np.array([motor_power_w]),
                            self.energy_j)
            if traj.unmet_power_w[0] <= 1e-6 * max(1.0, abs(window.power_request_w[0])):
                return engine_on, motor_power_w, 'held'
        plan = rule_plan(window, self.energy_j)
        return bool(plan.engine_on[0]), float(plan.motor_power_w[0]), 'default'

    @property
    def fuel_j(self) -> float:
        """Fuel energy so far, engine starts included [J]."""
        return float(sum(r.fuel_power_w for r in self.records) * self.maps.time_step_s
                     + sum(r.start_fuel_j for r in self.records))

    def _within_battery(self, window: StepMaps, engine_on: bool,
                        motor_power_w: float) -> tuple[PlantTrajectory, float]:
        """The step with the motor's setpoint cut so the battery stays in [0, capacity].

        The end energy falls as the motor's power rises (more drawn, less regenerated), so the
        largest power that keeps it at or above 0 (the smallest that keeps it at or below the
        capacity) is found by bisection. Returns the step and the energy [J] the battery still
        could not supply at the motor's lowest power (an empty battery at standstill cannot
        feed the auxiliaries).
        """
        def run(p_m: float) -> PlantTrajectory:
            return simulate(window, np.array([engine_on]), np.array([p_m]), self.energy_j)

        traj = run(motor_power_w)
        capacity = self.vehicle.battery.energy_capacity_j
        end = float(traj.battery_energy_j[-1])
        if 0.0 <= end <= capacity:
            return traj, 0.0
        low, high = float(window.motor_min_power_w[0]), float(window.motor_max_power_w[0])
        p_cmd = min(max(motor_power_w, low), high)
        if end < 0.0:
            edge = run(low)
            if float(edge.battery_energy_j[-1]) < 0.0:
                return edge, -float(edge.battery_energy_j[-1])
            ok, bad = low, p_cmd  # ok keeps E >= 0; the limit lies between
        else:
            ok, bad = high, p_cmd  # ok keeps E <= capacity (the most discharging power)
        for _ in range(60):
            mid = 0.5 * (ok + bad)
            e_mid = float(run(mid).battery_energy_j[-1])
            if (e_mid >= 0.0) if end < 0.0 else (e_mid <= capacity):
                ok = mid
            else:
                bad = mid
            if abs(ok - bad) <= 1e-9 * max(1.0, abs(ok)):
                break
        return run(ok), 0.0

    @property
    def unmet_energy_j(self) -> float:
        """Energy not delivered [J]: of the request, and auxiliaries an empty battery lacked."""
        return float(sum(r.unmet_power_w for r in self.records) * self.maps.time_step_s)

    def trajectory(self) -> dict[str, np.ndarray]:
        """The run so far as arrays (battery energy has one more value: the start)."""
        return {
            'engine_on': np.array([r.engine_on for r in self.records], dtype=bool),
            'motor_power_w': np.array([r.motor_power_w for r in self.records]),
            'engine_power_w': np.array([r.engine_power_w for r in self.records]),
            'fuel_power_w': np.array([r.fuel_power_w for r in self.records]),
            'unmet_power_w': np.array([r.unmet_power_w for r in self.records]),
            'battery_energy_j': np.array(
                [self.initial_energy_j] + [r.battery_energy_j for r in self.records]),
        }
