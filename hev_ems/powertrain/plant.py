"""The exact (non-relaxed) model of one step as a function of the motor power.

Shared by the dynamic program (:mod:`hev_ems.algorithms.dp`) and ECMS
(:mod:`hev_ems.algorithms.ecms`): with the engine supplying what the motor leaves of the
request (Eqs. 1, 4, 9, 15, 17), P_f and P_i are piecewise affine in P_m, so a per-step minimum of
P_f + s P_i lies at a breakpoint (:meth:`PlantStep.breakpoints_w`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from hev_ems.errors import ConfigError
from hev_ems.powertrain.model import (
    PlantTrajectory,
    StepMaps,
    battery_segment_arrays,
    convex_inverse_w,
    convex_max_w,
    engine_kinks_w,
    motor_kinks_w,
    required_input_w,
    transmitted_w,
)

ENGINE_ON_TOLERANCE_W = 1e-6
"""The engine starts only for a shortfall above this: round-off at the engine-off boundary."""


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class StepPoint:
    """Operating points of the exact model, one per motor power given (same shape).

    Attributes:
        motor_power_w: P_m [W].
        engine_on: whether the engine runs (it must supply power).
        engine_power_w: P_e [W].
        fuel_power_w: P_f (Eq. 1) [W].
        internal_power_w: P_i (Eqs. 6, 11, 12) [W].
        unmet_power_w: request the powertrain cannot meet (only where the vehicle is too weak
            or P_m lies below the feasible range) [W].
    """

    motor_power_w: np.ndarray
    engine_on: np.ndarray
    engine_power_w: np.ndarray
    fuel_power_w: np.ndarray
    internal_power_w: np.ndarray
    unmet_power_w: np.ndarray

    def cost_w(self, unmet_penalty: float) -> np.ndarray:
        """P_f + k_eps x unmet power [W]."""
        return self.fuel_power_w + unmet_penalty * self.unmet_power_w


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class PlantStep:
    """The exact model of every step as a function of the motor power alone (N steps).

    The engine, where it must run, supplies what the motor leaves of the request, as in
    :func:`hev_ems.powertrain.model.simulate`; so P_f and P_i are piecewise-affine functions of
    P_m on the feasible range [motor_lowest_w, motor_highest_w]. Shared by DP and ECMS.

    Attributes:
        time_step_s: Ts [s].
        power_request_w: P_req [W].
        powertrain_demand_w: P_p that meets the request exactly (Eq. 15 inverted) [W].
        engine_available: whether the engine may run.
        engine_max_power_w: P_e,max, 0 where unavailable [W].
        engine_drag_power_w: P_e,0 [W].
        willans_efficiency: e [-].
        motor_lowest_w: lowest P_m with which the engine at full load still meets the request,
            within [P_m,min, P_m,max] [W].
        motor_highest_w: P_m,max [W].
        motor_efficiency, generator_efficiency: eta_m^m, eta_m^g (Eq. 6) [-].
        gearbox_efficiency, motor_gear_efficiency, final_drive_efficiency: Eqs. (4), (9),
            (15) [-].
        charge_efficiency, discharge_efficiency: Eq. (12) [-].
        auxiliary_power_w: P_aux (Eq. 11) [W].
        fuel_segment_slope, fuel_segment_intercept_w, motor_segment_slope,
            motor_segment_intercept_w, battery_segments: the convex maps' extra segments, as
            in :class:`~hev_ems.powertrain.model.StepMaps` (the plant is their maximum).
        engine_kink_w: engine powers where the fuel map kinks, (N, P) [W].
        motor_kink_w: motor powers where P_m,dc or P_i kinks beyond P_m = 0 and P_m0, (N, Q).
        start_fuel_j: fuel of one engine start [J].
        min_on_steps: minimum on-time in steps (StepMaps).
    """

    time_step_s: float
    power_request_w: np.ndarray
    powertrain_demand_w: np.ndarray
    engine_available: np.ndarray
    engine_max_power_w: np.ndarray
    engine_drag_power_w: np.ndarray
    willans_efficiency: np.ndarray
    motor_lowest_w: np.ndarray
    motor_highest_w: np.ndarray
    motor_efficiency: np.ndarray
    generator_efficiency: np.ndarray
    gearbox_efficiency: float
    motor_gear_efficiency: float
    final_drive_efficiency: float
    charge_efficiency: float
    discharge_efficiency: float
    auxiliary_power_w: float
    engine_kink_w: np.ndarray
    motor_kink_w: np.ndarray
    fuel_segment_slope: np.ndarray | None = None
    fuel_segment_intercept_w: np.ndarray | None = None
    motor_segment_slope: np.ndarray | None = None
    motor_segment_intercept_w: np.ndarray | None = None
    battery_segment_slope: np.ndarray | None = None
    battery_segment_intercept_w: np.ndarray | None = None
    start_fuel_j: float = 0.0
    min_on_steps: int = 0

    @classmethod
    def from_maps(cls, maps: StepMaps) -> PlantStep:
        """Gather the per-step data of :class:`~hev_ems.powertrain.model.StepMaps`."""
        demand = required_input_w(maps.power_request_w, maps.final_drive_efficiency)
        p_e_max = np.where(maps.engine_available, maps.engine_max_power_w, 0.0)
        need = demand - transmitted_w(p_e_max, maps.gearbox_efficiency)
        lowest = np.maximum(
            maps.motor_min_power_w, required_input_w(need, maps.motor_gear_efficiency)
        )
        battery_slope, battery_intercept = battery_segment_arrays(
            maps.battery_segments, maps.steps
        )
        return cls(
            time_step_s=maps.time_step_s,
            power_request_w=np.asarray(maps.power_request_w, dtype=float),
            powertrain_demand_w=demand,
            engine_available=np.asarray(maps.engine_available, dtype=bool),
            engine_max_power_w=p_e_max,
            engine_drag_power_w=np.where(maps.engine_available, maps.engine_drag_power_w, 0.0),
            willans_efficiency=np.asarray(maps.willans_efficiency, dtype=float),
            motor_lowest_w=np.minimum(lowest, maps.motor_max_power_w),
            motor_highest_w=np.asarray(maps.motor_max_power_w, dtype=float),
            motor_efficiency=np.asarray(maps.motor_efficiency, dtype=float),
            generator_efficiency=np.asarray(maps.generator_efficiency, dtype=float),
            gearbox_efficiency=maps.gearbox_efficiency,
            motor_gear_efficiency=maps.motor_gear_efficiency,
            final_drive_efficiency=maps.final_drive_efficiency,
            charge_efficiency=maps.charge_efficiency,
            discharge_efficiency=maps.discharge_efficiency,
            auxiliary_power_w=maps.auxiliary_power_w,
            engine_kink_w=engine_kinks_w(maps),
            motor_kink_w=motor_kinks_w(maps),
            fuel_segment_slope=maps.fuel_segment_slope,
            fuel_segment_intercept_w=maps.fuel_segment_intercept_w,
            motor_segment_slope=maps.motor_segment_slope,
            motor_segment_intercept_w=maps.motor_segment_intercept_w,
            battery_segment_slope=battery_slope,
            battery_segment_intercept_w=battery_intercept,
            start_fuel_j=maps.start_fuel_j,
            min_on_steps=maps.min_on_steps,
        )

    @property
    def steps(self) -> int:
        """Number of steps N."""
        return int(self.power_request_w.size)

    def take(self, index: int) -> PlantStep:
        """Step ``index`` alone (arrays of length 1)."""
        rows = slice(index, index + 1)
        arrays = {
            name: getattr(self, name)[rows]
            for name in self.__slots__  # type: ignore[attr-defined]
            if isinstance(getattr(self, name), np.ndarray)
        }
        return replace(self, **arrays)

    def _col(self, array: np.ndarray, like: np.ndarray) -> np.ndarray:
        return array.reshape((-1,) + (1,) * (like.ndim - 1))

    def internal_power_w(self, motor_power_w: np.ndarray) -> np.ndarray:
        """P_i of motor powers (steps along axis 0) with Eqs. (6), (11), (12) [W]."""
        p = np.asarray(motor_power_w, dtype=float)
        electric = np.where(
            p >= 0.0,
            p / self._col(self.motor_efficiency, p),
            self._col(self.generator_efficiency, p) * p,
        )  # Eq. (6)
        electric = convex_max_w(electric, p, self.motor_segment_slope,
                                self.motor_segment_intercept_w, steps_first=True)
        battery = electric + self.auxiliary_power_w  # Eq. (11)
        internal = np.where(
            battery >= 0.0,
            battery / self.discharge_efficiency,
            self.charge_efficiency * battery,
        )  # Eq. (12)
        return convex_max_w(internal, battery, self.battery_segment_slope,
                            self.battery_segment_intercept_w, steps_first=True)

    def motor_power_w(self, internal_power_w: np.ndarray) -> np.ndarray:
        """P_m that draws P_i (Eqs. 12, 11, 6 inverted), clipped to the feasible range [W]."""
        p_i = np.asarray(internal_power_w, dtype=float)
        battery = np.where(
            p_i >= 0.0, p_i * self.discharge_efficiency, p_i / self.charge_efficiency
        )
        battery = convex_inverse_w(battery, p_i, self.battery_segment_slope,
                                   self.battery_segment_intercept_w, steps_first=True)
        electric = battery - self.auxiliary_power_w
        motor = np.where(
            electric >= 0.0,
            electric * self._col(self.motor_efficiency, p_i),
            electric / self._col(self.generator_efficiency, p_i),
        )
        motor = convex_inverse_w(motor, electric, self.motor_segment_slope,
                                 self.motor_segment_intercept_w, steps_first=True)
        return np.clip(
            motor, self._col(self.motor_lowest_w, p_i), self._col(self.motor_highest_w, p_i)
        )

    def breakpoints_w(self) -> np.ndarray:
        """The kinks of P_f(P_m) and P_i(P_m) and the range ends, (N, 5 + P + Q) [W].

        P_m at the feasible limits, at 0 (motor/generator), where the battery power changes
        sign (P_m0, P_m,dc(P_m0) = -P_aux), and where the motor alone meets the request; then
        where the engine, supplying the rest, reaches a kink of its fuel map, and the kinks of
        the motor and battery maps (convex maps only).
        """
        zero = np.zeros(self.steps)
        battery_zero = -self.auxiliary_power_w / self.generator_efficiency
        if self.motor_segment_slope is not None:
            battery_zero = self._motor_of_electric(zero - self.auxiliary_power_w)
        motor_alone = required_input_w(self.powertrain_demand_w, self.motor_gear_efficiency)
        columns = [self.motor_lowest_w, battery_zero, zero, motor_alone, self.motor_highest_w]
        points = np.stack(columns, axis=1)
        if self.engine_kink_w.shape[1]:
            rest = self.powertrain_demand_w[:, None] - transmitted_w(
                self.engine_kink_w, self.gearbox_efficiency
            )
            engine = required_input_w(rest, self.motor_gear_efficiency)
            points = np.concatenate((points, engine), axis=1)
        if self.motor_kink_w.shape[1]:
            points = np.concatenate((points, self.motor_kink_w), axis=1)
        return np.clip(points, self.motor_lowest_w[:, None], self.motor_highest_w[:, None])

    def _motor_of_electric(self, electric_w: np.ndarray) -> np.ndarray:
        """P_m that draws P_m,dc = ``electric_w`` (N,) [W]."""
        motor = np.where(
            electric_w >= 0.0,
            electric_w * self.motor_efficiency,
            electric_w / self.generator_efficiency,
        )
        return convex_inverse_w(motor, electric_w, self.motor_segment_slope,
                                self.motor_segment_intercept_w, steps_first=True)

    def evaluate(self, motor_power_w: np.ndarray, *, keep_on: bool = False) -> StepPoint:
        """Engine, fuel and battery of motor powers (steps along axis 0), the exact model.

        The engine runs only where the motor leaves part of the request (Eq. 17 with the brakes
        absorbing surpluses), at P_e = what remains, up to P_e,max (Eqs. 2, 4, 9, 15), and burns
        P_f = (P_e + P_e,0) / e (Eq. 1). With ``keep_on`` it runs wherever it is available
        (so that a start is saved), down to P_e = -P_e,0 (dragged, no fuel on the Willans line).
        """
        p = np.asarray(motor_power_w, dtype=float)
        motor_gb = transmitted_w(p, self.motor_gear_efficiency)  # Eq. (9)
        needed = required_input_w(
            self._col(self.powertrain_demand_w, p) - motor_gb, self.gearbox_efficiency
        )  # Eq. (4)
        available = self._col(self.engine_available, p)
        on = available & (needed > ENGINE_ON_TOLERANCE_W)
        engine = np.where(on, np.minimum(needed, self._col(self.engine_max_power_w, p)), 0.0)
        if keep_on:
            on = available & np.ones_like(needed, dtype=bool)
            engine = np.where(on, np.clip(needed, -self._col(self.engine_drag_power_w, p),
                                          self._col(self.engine_max_power_w, p)), 0.0)
        fuel = np.where(
            on,
            convex_max_w(
                (engine + self._col(self.engine_drag_power_w, p))
                / self._col(self.willans_efficiency, p),
                engine,
                self.fuel_segment_slope,
                self.fuel_segment_intercept_w,
                steps_first=True,
            ),
            0.0,
        )  # Eq. (1), or the convex map
        supplied = transmitted_w(
            transmitted_w(engine, self.gearbox_efficiency) + motor_gb, self.final_drive_efficiency
        )
        return StepPoint(
            motor_power_w=p,
            engine_on=on,
            engine_power_w=engine,
            fuel_power_w=fuel,
            internal_power_w=self.internal_power_w(p),
            unmet_power_w=np.maximum(self._col(self.power_request_w, p) - supplied, 0.0),
        )


def plant_values(traj: PlantTrajectory, target_energy_j: float) -> dict[str, np.ndarray]:
    """A simulated trajectory keyed like the LP variables (:mod:`hev_ems.problems`).

    ``slack_power_w`` holds the unmet power and ``terminal_slack_j`` max(target - E_N, 0);
    ``brake_power_w`` (the friction brakes, Eq. 17) has no LP counterpart.
    """
    return {
        'fuel_power_w': traj.fuel_power_w,
        'engine_power_w': traj.engine_power_w,
        'engine_on': traj.engine_on.astype(float),
        'engine_gearbox_w': traj.engine_gearbox_power_w,
        'motor_power_w': traj.motor_power_w,
        'motor_gear_w': traj.motor_gear_power_w,
        'motor_electric_w': traj.motor_electric_power_w,
        'battery_power_w': traj.battery_power_w,
        'internal_power_w': traj.internal_battery_power_w,
        'powertrain_power_w': traj.powertrain_power_w,
        'final_drive_power_w': traj.final_drive_power_w,
        'slack_power_w': traj.unmet_power_w,
        'brake_power_w': traj.brake_power_w,
        'battery_energy_j': traj.battery_energy_j,
        'terminal_slack_j': np.array([max(target_energy_j - traj.battery_energy_j[-1], 0.0)]),
    }


def is_real(value: object) -> bool:
    """Whether a value is a real number (not bool, not NaN)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and not (
        math.isnan(value)
    )


def check_energies(initial: float, target: float, low: float, high: float) -> None:
    """Validate the battery boundary conditions of a run.

    Raises:
        ConfigError: naming the energy that is not finite, or crossed bounds.
    """
    for name, value in (('initial_energy_j', initial), ('target_energy_j', target)):
        if not (is_real(value) and math.isfinite(value)):
            raise ConfigError(f'{name} = {value} must be finite')
    if not (is_real(low) and is_real(high)) or low > high:
        raise ConfigError(f'min_energy_j = {low} must not exceed max_energy_j = {high}')
