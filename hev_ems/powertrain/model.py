"""Piecewise-affine parallel-HEV model, Eqs. (1)-(20) of Robuschi, Salazar et al. (the paper).

Data flow: a :class:`~hev_ems.powertrain.cycles.Cycle` and a
:class:`~hev_ems.powertrain.config.VehicleParams` give,
through longitudinal dynamics, the exogenous power request and shaft speeds of every interval,
and from the speed-dependent maps the per-step coefficients and bounds (:class:`StepMaps`) that
the problem builders and the plant simulation use.

Sign conventions (see also README, nomenclature): powers are positive when they propel the
vehicle or discharge the battery; P_i > 0 discharges, dE_b/dt = -P_i (Eq. 19); P_m > 0 motors.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from hev_ems.errors import CycleError, InfeasibleError
from hev_ems.powertrain.config import SpeedSegment, VehicleParams
from hev_ems.powertrain.cycles import Cycle

SPEED_EPS_M_S = 1e-6
"""Below this mean speed the vehicle is at standstill: no rolling resistance, engine off."""


def mean_speed_m_s(cycle: Cycle) -> np.ndarray:
    """Mean speed of every interval [m/s] (trapezoidal, consistent with Eq. (22))."""
    v = cycle.speed_m_s
    return 0.5 * (v[1:] + v[:-1])


def power_request_w(cycle: Cycle, vehicle: VehicleParams) -> np.ndarray:
    """Power request at the wheels of every interval [W] from longitudinal dynamics.

    F = m (1 + f_rot) a + m g c_r cos(theta) + m g sin(theta) + rho/2 c_d A v^2, P_req = F v, with
    a = (v[k+1] - v[k]) / Ts and v the interval's mean speed, so that the inertial part equals the
    exact change of kinetic energy over the interval.
    """
    ch = vehicle.chassis
    v = mean_speed_m_s(cycle)
    accel = np.diff(cycle.speed_m_s) / cycle.time_step_s
    moving = v > SPEED_EPS_M_S
    theta = cycle.grade_rad
    force = (
        ch.mass_kg * (1.0 + ch.rotational_inertia_factor) * accel
        + ch.mass_kg
        * ch.gravity_m_s2
        * (ch.rolling_coefficient * np.cos(theta) * moving + np.sin(theta))
        + 0.5 * ch.air_density_kg_m3 * ch.drag_area_m2 * v**2
    )
    return force * v


def gearbox_output_speed_rad_s(cycle: Cycle, vehicle: VehicleParams) -> np.ndarray:
    """Speed of the gearbox output shaft of every interval [rad/s]."""
    return (
        mean_speed_m_s(cycle) / vehicle.chassis.wheel_radius_m * vehicle.gearbox.final_drive_ratio
    )


def engine_max_power_w(vehicle: VehicleParams, speed_rad_s: np.ndarray) -> np.ndarray:
    """Full-load engine power P_e,max(w) = T_max(w) w [W] (Eq. 2)."""
    eng = vehicle.engine
    return np.interp(speed_rad_s, eng.speed_table_rad_s, eng.max_torque_n_m) * speed_rad_s


def choose_gears(cycle: Cycle, vehicle: VehicleParams) -> np.ndarray:
    """Gear rule for cycles without a gear column.

    At standstill: gear 0. Moving: the highest gear whose engine speed lies within
    [min_speed_rad_s, max_speed_rad_s] and whose full-load engine power after the gearbox covers
    the power request; if none covers it, the permitted gear with the most engine power; if no
    gear keeps the engine speed permitted (crawling), gear 1 (the motor drives).
    """
    gb = vehicle.gearbox
    eng = vehicle.engine
    out = gearbox_output_speed_rad_s(cycle, vehicle)
    request = power_request_w(cycle, vehicle) / gb.final_drive_efficiency
    ratios = np.asarray(gb.ratios)
    w = out[None, :] * ratios[:, None]  # (gears, steps)
    allowed = (w >= eng.min_speed_rad_s) & (w <= eng.max_speed_rad_s)
    power = engine_max_power_w(vehicle, w) * gb.efficiency
    covers = allowed & (power >= request[None, :])
    n = ratios.size
    gear_idx = np.arange(1, n + 1)[:, None]
    highest_cover = np.max(np.where(covers, gear_idx, 0), axis=0)
    best_power = np.argmax(np.where(allowed, power, -np.inf), axis=0) + 1
    gear = np.where(highest_cover > 0, highest_cover, np.where(allowed.any(axis=0), best_power, 1))
    return np.where(mean_speed_m_s(cycle) > SPEED_EPS_M_S, gear, 0).astype(np.int64)


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class StepMaps:
    """Per-step exogenous signals, coefficients and bounds of the model (N steps).

    Arrays have one value per interval; the scalars hold for every step.

    Attributes:
        time_step_s: Ts [s].
        power_request_w: P_req (Eq. 17) [W].
        speed_m_s: mean vehicle speed [m/s].
        gear: engaged gear (0: disengaged) [-].
        engine_speed_rad_s: w_e [rad/s] (0 when disengaged).
        motor_speed_rad_s: w_m [rad/s].
        engine_available: whether the engine may be on (gear engaged, speed permitted).
        willans_efficiency: e(w_e) [-] (Eq. 1).
        engine_drag_power_w: P_e,0(w_e) [W] (Eq. 1); 0 where the engine is unavailable.
        engine_max_power_w: P_e,max(w_e) [W] (Eq. 2); 0 where unavailable.
        fuel_max_power_w: P_f,max = (P_e,max + P_e,0) / e [W] (Eq. 31).
        motor_min_power_w: P_m,min(w_m) [W] (Eq. 8), <= 0.
        motor_max_power_w: P_m,max(w_m) [W] (Eq. 8), >= 0.
        motor_efficiency: eta_m^m(w_m) [-] (Eq. 6).
        generator_efficiency: eta_m^g(w_m) [-] (Eq. 6).
        gearbox_efficiency: eta_gb,e [-] (Eq. 4).
        motor_gear_efficiency: eta_gb,m [-] (Eq. 9).
        final_drive_efficiency: eta_fd [-] (Eq. 15).
        charge_efficiency: eta_b^c [-] (Eq. 12).
        discharge_efficiency: eta_b^d [-] (Eq. 12).
        auxiliary_power_w: P_aux [W] (Eq. 11).
        fuel_segment_slope, fuel_segment_intercept_w: the fuel map's extra affine pieces at
            each step, (N, J) [-], [W] (None: the Willans line alone); the map is
            P_f = max((P_e + P_e,0) / e, max_j slope_j P_e + intercept_j) when on.
        motor_segment_slope, motor_segment_intercept_w: the motor's extra pieces, (N, K);
            P_m,dc = max(eta_g P_m, P_m / eta_m, max_k slope_k P_m + intercept_k).
        battery_segments: the battery's extra pieces (slope, intercept [W]);
            P_i = max(eta_c P_b, P_b / eta_d, max_l slope_l P_b + intercept_l).
        start_fuel_j: fuel energy of one engine start [J].
        min_on_steps: minimum on-time in steps, ceil(min_on_time_s / Ts) (0 or 1: none): a
            start keeps the engine on for this many steps, fewer only where a step cannot
            run it (engine_available false) or the maps end (:func:`hold_min_on`).
        origin: for a window, the maps it was cut from and its first step (lets solvers reuse
            per-step tables computed on the whole cycle).
    """

    time_step_s: float
    power_request_w: np.ndarray
    speed_m_s: np.ndarray
    gear: np.ndarray
    engine_speed_rad_s: np.ndarray
    motor_speed_rad_s: np.ndarray
    engine_available: np.ndarray
    willans_efficiency: np.ndarray
    engine_drag_power_w: np.ndarray
    engine_max_power_w: np.ndarray
    fuel_max_power_w: np.ndarray
    motor_min_power_w: np.ndarray
    motor_max_power_w: np.ndarray
    motor_efficiency: np.ndarray
    generator_efficiency: np.ndarray
    gearbox_efficiency: float
    motor_gear_efficiency: float
    final_drive_efficiency: float
    charge_efficiency: float
    discharge_efficiency: float
    auxiliary_power_w: float
    fuel_segment_slope: np.ndarray | None = None
    fuel_segment_intercept_w: np.ndarray | None = None
    motor_segment_slope: np.ndarray | None = None
    motor_segment_intercept_w: np.ndarray | None = None
    battery_segments: tuple[tuple[float, float], ...] = ()
    start_fuel_j: float = 0.0
    min_on_steps: int = 0
    origin: tuple[StepMaps, int] | None = None

    @property
    def steps(self) -> int:
        """Number of steps N."""
        return int(self.power_request_w.size)

    def window(self, start: int, stop: int) -> StepMaps:
        """Return steps [start, stop) as maps of their own."""
        if not 0 <= start < stop <= self.steps:
            raise ValueError(f'window [{start}, {stop}) is outside [0, {self.steps})')
        sliced = {
            name: getattr(self, name)[start:stop]
            for name in self.__slots__  # type: ignore[attr-defined]
            if isinstance(getattr(self, name), np.ndarray)
        }
        root, offset = self.origin if self.origin is not None else (self, 0)
        return replace(self, origin=(root, offset + start), **sliced)


def initial_hold(available: np.ndarray, hold_steps: int) -> slice:
    """The steps an initial hold keeps on: [0, hold), up to the first that cannot run."""
    head = np.asarray(available[:hold_steps], dtype=bool)
    return slice(0, int(np.argmin(head)) if not head.all() else head.size)


def hold_min_on(engine_on: np.ndarray, available: np.ndarray, min_on_steps: int,
                initially_on: bool = False, hold_steps: int = 0) -> np.ndarray:
    """The schedule with every start held on for ``min_on_steps`` steps (a minimum on-time).

    A start at step k keeps the engine on over [k, k + min_on_steps), ended early by a step
    where it cannot run (``available`` false: the clutch opens and the model has no idle) or by
    the end; ``hold_steps`` > 0 holds it on from step 0 likewise (a start before the horizon,
    ``initially_on``). Holding an interval longer can join it to the next one (a start fewer),
    never add a start. With ``min_on_steps`` <= 1 and no hold: the schedule itself (& available).
    """
    on = np.asarray(engine_on, dtype=bool) & np.asarray(available, dtype=bool)
    avail = np.asarray(available, dtype=bool)
    if min_on_steps <= 1 and hold_steps <= 0:
        return on
    on = on.copy()
    if hold_steps > 0:
        on[initial_hold(avail, hold_steps)] = True
    if min_on_steps > 1:
        n = on.size
        before = np.concatenate(([initially_on], on[:-1]))
        held_to = 0  # steps before this are on through an earlier start's hold
        for k in np.flatnonzero(on & ~before).tolist():
            if 0 < k <= held_to:
                continue  # the hold reached step k - 1: no start here any more
            stop = min(k + min_on_steps, n)
            run = avail[k:stop]
            stop = k + (int(np.argmin(run)) if not run.all() else run.size)
            on[k:stop] = True
            held_to = stop
    return on


def engine_run_steps(run_steps: int, was_on: bool, on: bool) -> int:
    """Steps the engine has run since its start, after a step with ``on`` (0: it is off)."""
    return (run_steps + 1 if was_on else 1) if on else 0


def remaining_hold_steps(run_steps: int, is_on: bool, min_on_steps: int) -> int:
    """Steps a running engine must still run to finish its minimum on-time (0: none left).

    ``run_steps`` counts its steps since the start (:func:`engine_run_steps`); the hold itself
    ends early where the engine cannot run (:func:`hold_min_on`).
    """
    if not is_on or min_on_steps <= 1:
        return 0
    return max(min_on_steps - run_steps, 0)


def step_maps(vehicle: VehicleParams, cycle: Cycle) -> StepMaps:
    """Evaluate the speed-dependent maps of Eqs. (1)-(20) for every interval of a cycle.

    Raises:
        CycleError: the cycle names a gear the gearbox does not have.
    """
    gear = choose_gears(cycle, vehicle) if cycle.gear is None else cycle.gear
    return maps_from_signals(
        vehicle,
        time_step_s=cycle.time_step_s,
        speed_m_s=mean_speed_m_s(cycle),
        gear=gear,
        power_request_w=power_request_w(cycle, vehicle),
        label=f'cycle {cycle.name!r}',
    )


def maps_from_signals(
    vehicle: VehicleParams,
    *,
    time_step_s: float,
    speed_m_s: np.ndarray,
    gear: np.ndarray,
    power_request_w: np.ndarray,
    label: str = 'horizon',
) -> StepMaps:
    """Per-step maps from a step's mean speed, gear and power request at the wheels.

    This is how the online supervisor builds its horizon: the vehicle bus sends the predicted
    speed, gear and power request, and the shaft speeds follow from the drivetrain ratios.

    Raises:
        CycleError: a gear the gearbox does not have.
    """
    gb = vehicle.gearbox
    eng = vehicle.engine
    mot = vehicle.motor
    v = np.asarray(speed_m_s, dtype=float)
    gear = np.asarray(gear, dtype=np.int64)
    if np.any(gear > len(gb.ratios)) or np.any(gear < 0):
        k = int(np.flatnonzero((gear > len(gb.ratios)) | (gear < 0))[0])
        raise CycleError(
            f'{label} uses gear {gear[k]} at t = {k * time_step_s:g} s, but '
            f'the gearbox has gears 1 to {len(gb.ratios)} (0: disengaged)'
        )
    out = v / vehicle.chassis.wheel_radius_m * gb.final_drive_ratio
    ratios = np.concatenate(([0.0], np.asarray(gb.ratios)))
    w_e = out * ratios[gear]
    w_m = out * mot.gear_ratio
    available = (
        (gear > 0)
        & (v > SPEED_EPS_M_S)
        & (w_e >= eng.min_speed_rad_s)
        & (w_e <= eng.max_speed_rad_s)
    )
    e = np.interp(w_e, eng.speed_table_rad_s, eng.willans_efficiency)
    drag = np.where(
        available, np.interp(w_e, eng.speed_table_rad_s, eng.drag_torque_n_m) * w_e, 0.0
    )
    p_e_max = np.where(available, engine_max_power_w(vehicle, w_e), 0.0)
    fuel_slope, fuel_intercept = _segment_tables(eng.fuel_segments, eng.speed_table_rad_s, w_e)
    motor_slope, motor_intercept = _segment_tables(
        mot.electric_segments, mot.speed_table_rad_s, w_m
    )
    fuel_max = (p_e_max + drag) / e  # Eq. (31)
    if fuel_slope is not None and fuel_intercept is not None:
        top = np.max(fuel_slope * p_e_max[:, None] + fuel_intercept, axis=1)
        fuel_max = np.where(available, np.maximum(fuel_max, top), fuel_max)
    torque_m = np.interp(w_m, mot.speed_table_rad_s, mot.max_torque_n_m)
    # At standstill the motor speed is 0 and so is its power: nothing to drive.
    p_m_max = np.where(
        w_m <= mot.max_speed_rad_s, np.minimum(torque_m * w_m, mot.max_power_w), 0.0
    )
    return StepMaps(
        time_step_s=float(time_step_s),
        power_request_w=np.asarray(power_request_w, dtype=float),
        speed_m_s=v,
        gear=gear,
        engine_speed_rad_s=w_e,
        motor_speed_rad_s=w_m,
        engine_available=available,
        willans_efficiency=e,
        engine_drag_power_w=drag,
        engine_max_power_w=p_e_max,
        fuel_max_power_w=fuel_max,
        motor_min_power_w=-p_m_max,
        motor_max_power_w=p_m_max,
        motor_efficiency=np.interp(w_m, mot.speed_table_rad_s, mot.motor_efficiency),
        generator_efficiency=np.interp(w_m, mot.speed_table_rad_s, mot.generator_efficiency),
        gearbox_efficiency=gb.efficiency,
        motor_gear_efficiency=mot.gear_efficiency,
        final_drive_efficiency=gb.final_drive_efficiency,
        charge_efficiency=vehicle.battery.charge_efficiency,
        discharge_efficiency=vehicle.battery.discharge_efficiency,
        auxiliary_power_w=vehicle.battery.auxiliary_power_w,
        fuel_segment_slope=fuel_slope,
        fuel_segment_intercept_w=fuel_intercept,
        motor_segment_slope=motor_slope,
        motor_segment_intercept_w=motor_intercept,
        battery_segments=tuple(
            (seg.slope, seg.intercept_w) for seg in vehicle.battery.internal_segments
        ),
        start_fuel_j=eng.start_fuel_j,
        min_on_steps=math.ceil(eng.min_on_time_s / time_step_s - 1e-9),
    )


def _segment_tables(
    segments: tuple[SpeedSegment, ...], table_rad_s: tuple[float, ...], speed_rad_s: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Slopes and intercepts of a map's extra segments at every step, (N, J) each (or None)."""
    if not segments:
        return None, None
    slope = np.stack([np.interp(speed_rad_s, table_rad_s, seg.slope) for seg in segments], 1)
    intercept = np.stack(
        [np.interp(speed_rad_s, table_rad_s, seg.intercept_w) for seg in segments], 1
    )
    return slope, intercept


def _steps_axis(array: np.ndarray, like: np.ndarray, steps_first: bool) -> np.ndarray:
    return array.reshape((-1,) + (1,) * (like.ndim - 1)) if steps_first else array


def convex_max_w(
    base_w: np.ndarray,
    x_w: np.ndarray,
    slope: np.ndarray | None,
    intercept_w: np.ndarray | None,
    *,
    steps_first: bool = False,
) -> np.ndarray:
    """max(base, max_j slope_j x + intercept_j): a map's extra segments on top of its base.

    Args:
        base_w: the base map's value at x [W].
        x_w: the argument, steps on the last axis (``steps_first``: on the first) [W].
        slope: (N, J) per-step slopes, or None (then ``base_w`` is returned) [-].
        intercept_w: (N, J) per-step intercepts [W].
        steps_first: whether the steps are on the first axis of ``x_w``.
    """
    if slope is None or intercept_w is None:
        return base_w
    out = base_w
    for j in range(slope.shape[1]):
        a = _steps_axis(slope[:, j], x_w, steps_first)
        c = _steps_axis(intercept_w[:, j], x_w, steps_first)
        out = np.maximum(out, a * x_w + c)
    return out


def convex_inverse_w(
    base_w: np.ndarray,
    y_w: np.ndarray,
    slope: np.ndarray | None,
    intercept_w: np.ndarray | None,
    *,
    steps_first: bool = False,
) -> np.ndarray:
    """The x with max(base(x), segments(x)) = y, given base^-1(y): min of the lines' inverses.

    An increasing maximum of lines is at most y exactly where every line is, so its inverse is
    the minimum of the lines' inverses (y - intercept_j) / slope_j and the base's.
    """
    if slope is None or intercept_w is None:
        return base_w
    out = base_w
    for j in range(slope.shape[1]):
        a = _steps_axis(slope[:, j], y_w, steps_first)
        c = _steps_axis(intercept_w[:, j], y_w, steps_first)
        out = np.minimum(out, (y_w - c) / a)
    return out


def battery_segment_arrays(
    segments: tuple[tuple[float, float], ...], steps: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The battery's extra segments as (N, L) slope and intercept tables (or None)."""
    if not segments:
        return None, None
    slope = np.broadcast_to(np.array([a for a, _ in segments]), (steps, len(segments)))
    intercept = np.broadcast_to(np.array([c for _, c in segments]), (steps, len(segments)))
    return slope, intercept


def _pairwise_kinks(
    lines: list[tuple[np.ndarray, np.ndarray]], low: np.ndarray, high: np.ndarray, first: int
) -> np.ndarray:
    """The x of the crossings of lines i < j with j >= ``first``, clipped to [low, high], (N, P).

    Every kink of the maximum of the lines is one of these crossings (others are harmless
    extra points); parallel lines give ``low``.
    """
    points = []
    for j in range(max(first, 1), len(lines)):
        for i in range(j):
            (a_i, c_i), (a_j, c_j) = lines[i], lines[j]
            da = a_j - a_i
            with np.errstate(divide='ignore', invalid='ignore'):
                x = np.where(np.abs(da) > 1e-12, (c_i - c_j) / np.where(da == 0, 1.0, da), low)
            points.append(np.clip(x, low, high))
    if not points:
        return np.zeros((low.size, 0))
    return np.stack(points, axis=1)


TABLE_CACHE_SIZE = 24
"""How many per-cycle tables :func:`per_root` keeps (the kinks here and the candidate tables of
:mod:`hev_ems.stepopt`: about two cycles' worth)."""

# Keyed on the identity of the root maps; the entry holds a strong reference to them, so an id
# cannot be reused while its entry lives.
_TABLES: OrderedDict[tuple[Any, ...], tuple[StepMaps, Any]] = OrderedDict()
_TABLES_LOCK = threading.Lock()


def per_root(maps: StepMaps, key: tuple[Any, ...], compute: Callable[[StepMaps], Any]) -> Any:
    """``compute(root)`` once per (root maps, ``key``), read-only, at the rows of ``maps``.

    The table is an array or a dataclass of arrays with one row per step, computed by a
    row-wise function: a window's rows are then its root's, bit for bit, and the window gets
    a view of them.
    """
    root, offset = maps.origin if maps.origin is not None else (maps, 0)
    full = (id(root), *key)
    with _TABLES_LOCK:
        entry = _TABLES.get(full)
        table = entry[1] if entry is not None and entry[0] is root else None
        if table is not None:
            _TABLES.move_to_end(full)
    if table is None:
        table = compute(root)
        for array in _arrays(table):
            array.flags.writeable = False
        with _TABLES_LOCK:
            _TABLES[full] = (root, table)
            _TABLES.move_to_end(full)
            while len(_TABLES) > TABLE_CACHE_SIZE:
                _TABLES.popitem(last=False)
    if root is maps:
        return table
    rows = slice(offset, offset + maps.steps)
    if isinstance(table, np.ndarray):
        return table[rows]
    return type(table)(**{f.name: getattr(table, f.name)[rows] for f in fields(table)})


def _arrays(table: Any) -> list[np.ndarray]:
    if isinstance(table, np.ndarray):
        return [table]
    return [getattr(table, f.name) for f in fields(table)]


def clear_tables() -> None:
    """Forget every table :func:`per_root` keeps (benchmarks measure cold starts with it)."""
    with _TABLES_LOCK:
        _TABLES.clear()


def engine_kinks_w(maps: StepMaps) -> np.ndarray:
    """Engine powers where the on-engine fuel map max(0, Willans, segments) kinks, (N, P) [W].

    Only the crossings that involve an extra segment (the Willans line meets P_f = 0 at
    -P_e,0, a breakpoint already); none without extra segments. 0 where unavailable.
    Computed once per cycle's maps (the tables, the plant and the price rule all ask).
    """
    kinks: np.ndarray = per_root(maps, ('engine kinks',), _engine_kinks_w)
    return kinks


def _engine_kinks_w(maps: StepMaps) -> np.ndarray:
    n = maps.steps
    low = np.where(maps.engine_available, -maps.engine_drag_power_w, 0.0)
    high = np.where(maps.engine_available, maps.engine_max_power_w, 0.0)
    if maps.fuel_segment_slope is None or maps.fuel_segment_intercept_w is None:
        return np.zeros((n, 0))
    e = maps.willans_efficiency
    lines = [(np.zeros(n), np.zeros(n)), (1.0 / e, maps.engine_drag_power_w / e)]
    lines += [
        (maps.fuel_segment_slope[:, j], maps.fuel_segment_intercept_w[:, j])
        for j in range(maps.fuel_segment_slope.shape[1])
    ]
    return _pairwise_kinks(lines, low, high, 2)


def engine_fuel_w(
    maps: StepMaps, engine_power_w: np.ndarray, *, steps_first: bool = False
) -> np.ndarray:
    """Fuel power of the running engine, (P_e + P_e,0) / e and the extra segments [W]."""
    p = np.asarray(engine_power_w, dtype=float)
    drag = _steps_axis(maps.engine_drag_power_w, p, steps_first)
    e = _steps_axis(maps.willans_efficiency, p, steps_first)
    return convex_max_w(
        (p + drag) / e,
        p,
        maps.fuel_segment_slope,
        maps.fuel_segment_intercept_w,
        steps_first=steps_first,
    )


def motor_power_of_electric_w(maps: StepMaps, electric_w: np.ndarray) -> np.ndarray:
    """Inverse of :func:`motor_electric_power_w`: the P_m that draws P_m,dc (steps last) [W]."""
    y = np.asarray(electric_w, dtype=float)
    base = np.where(y >= 0.0, y * maps.motor_efficiency, y / maps.generator_efficiency)
    return convex_inverse_w(base, y, maps.motor_segment_slope, maps.motor_segment_intercept_w)


def battery_power_of_internal_w(maps: StepMaps, internal_w: np.ndarray) -> np.ndarray:
    """Inverse of :func:`internal_battery_power_w`: the P_b that draws P_i [W]."""
    y = np.asarray(internal_w, dtype=float)
    base = np.where(y >= 0.0, y * maps.discharge_efficiency, y / maps.charge_efficiency)
    slope, intercept = battery_segment_arrays(maps.battery_segments, maps.steps)
    return convex_inverse_w(base, y, slope, intercept)


def motor_kinks_w(maps: StepMaps) -> np.ndarray:
    """Motor powers where P_m,dc(P_m) or P_i(P_b(P_m)) kinks beyond the base ones, (N, P) [W].

    The base kinks (P_m = 0 and P_m0, where P_b changes sign) are not repeated; the
    battery's kinks in P_b are mapped to P_m through the inverse motor map. Computed once per
    cycle's maps.
    """
    kinks: np.ndarray = per_root(maps, ('motor kinks',), _motor_kinks_w)
    return kinks


def _motor_kinks_w(maps: StepMaps) -> np.ndarray:
    n = maps.steps
    low, high = maps.motor_min_power_w, maps.motor_max_power_w
    parts = []
    if maps.motor_segment_slope is not None and maps.motor_segment_intercept_w is not None:
        lines = [(maps.generator_efficiency, np.zeros(n)), (1.0 / maps.motor_efficiency,
                                                            np.zeros(n))]
        lines += [
            (maps.motor_segment_slope[:, j], maps.motor_segment_intercept_w[:, j])
            for j in range(maps.motor_segment_slope.shape[1])
        ]
        parts.append(_pairwise_kinks(lines, low, high, 2))
    if maps.battery_segments:
        ones = np.ones(n)
        lines = [(maps.charge_efficiency * ones, 0.0 * ones),
                 (ones / maps.discharge_efficiency, 0.0 * ones)]
        lines += [(a * ones, c * ones) for a, c in maps.battery_segments]
        big = np.full(n, 1e12)
        battery = _pairwise_kinks(lines, -big, big, 2)
        motor = motor_power_of_electric_w(maps, (battery - maps.auxiliary_power_w).T).T
        parts.append(np.clip(motor, low[:, None], high[:, None]))
    if not parts:
        return np.zeros((n, 0))
    return np.concatenate(parts, axis=1)


# --- the piecewise-affine relations, exact (non-relaxed) form ------------------------------


def transmitted_w(power_w: np.ndarray, efficiency: float | np.ndarray) -> np.ndarray:
    """Power after a lossy link: eta P when P >= 0, P / eta when P < 0 (Eqs. 4, 9, 15)."""
    return np.where(power_w >= 0.0, efficiency * power_w, power_w / efficiency)


def required_input_w(output_w: np.ndarray, efficiency: float | np.ndarray) -> np.ndarray:
    """Inverse of :func:`transmitted_w`: the input power that delivers ``output_w``."""
    return np.where(output_w >= 0.0, output_w / efficiency, efficiency * output_w)


def motor_electric_power_w(maps: StepMaps, motor_power_w: np.ndarray) -> np.ndarray:
    """Electrical motor power P_m,dc (Eq. 6) [W]."""
    base = np.where(
        motor_power_w >= 0.0,
        motor_power_w / maps.motor_efficiency,
        maps.generator_efficiency * motor_power_w,
    )
    return convex_max_w(base, motor_power_w, maps.motor_segment_slope,
                        maps.motor_segment_intercept_w)


def internal_battery_power_w(maps: StepMaps, battery_power_w: np.ndarray) -> np.ndarray:
    """Internal battery power P_i (Eq. 12 and the extra segments) [W]; > 0 discharges."""
    base = np.where(
        battery_power_w >= 0.0,
        battery_power_w / maps.discharge_efficiency,
        maps.charge_efficiency * battery_power_w,
    )
    if not maps.battery_segments:
        return base
    out = base
    for slope, intercept in maps.battery_segments:
        out = np.maximum(out, slope * np.asarray(battery_power_w) + intercept)
    return out


def max_internal_power_w(maps: StepMaps) -> np.ndarray:
    """The most internal battery power a step can draw [W].

    That is the motor at P_m,max (Eq. 8) and the auxiliaries (Eq. 11), the brakes taking what
    the wheels do not need. The LPs' loss relations (Eqs. 7, 10, 13) are inequalities, so an LP
    may hold P_i above what its motor draws (energy thrown away); the plant throws energy away
    only by braking, a regenerating motor recovering less or one driving against the brakes
    (:mod:`hev_ems.powertrain.plant_check`). Every LP bounds each step's P_i by this, so a
    battery that must lose energy (full, downhill) spreads the loss over steps that can brake
    it away instead of dumping it in one step (a QA case: 970 kJ in one second). A physical
    trajectory never exceeds it: P_i grows with P_m (Eqs. 6, 12).
    """
    return internal_battery_power_w(
        maps, motor_electric_power_w(maps, maps.motor_max_power_w) + maps.auxiliary_power_w)


def max_deliverable_power_w(maps: StepMaps) -> np.ndarray:
    """Largest power at the wheels with engine (where available) and motor at full load [W]."""
    p = transmitted_w(maps.engine_max_power_w, maps.gearbox_efficiency) + transmitted_w(
        maps.motor_max_power_w, maps.motor_gear_efficiency
    )
    return transmitted_w(p, maps.final_drive_efficiency)


def check_drivable(maps: StepMaps, tolerance_w: float = 1e-6) -> None:
    """Raise if the powertrain cannot meet the power request at some step.

    Raises:
        InfeasibleError: naming the first such step, the request and the maximum.
    """
    shortfall = maps.power_request_w - max_deliverable_power_w(maps)
    bad = np.flatnonzero(shortfall > tolerance_w * np.maximum(1.0, np.abs(maps.power_request_w)))
    if bad.size:
        k = int(bad[0])
        raise InfeasibleError(
            f'the vehicle is too weak for the cycle: at t = {k * maps.time_step_s:g} s '
            f'(gear {maps.gear[k]}, {maps.speed_m_s[k]:.2f} m/s) the request is '
            f'{maps.power_request_w[k] / 1e3:.2f} kW but engine and motor deliver at most '
            f'{(maps.power_request_w[k] - shortfall[k]) / 1e3:.2f} kW '
            f'({bad.size} step(s) short)'
        )


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class PlantTrajectory:
    """Every power flow of the exact piecewise-affine model over N steps, and E_b at N+1."""

    engine_on: np.ndarray
    engine_power_w: np.ndarray
    fuel_power_w: np.ndarray
    engine_gearbox_power_w: np.ndarray
    motor_power_w: np.ndarray
    motor_gear_power_w: np.ndarray
    motor_electric_power_w: np.ndarray
    battery_power_w: np.ndarray
    internal_battery_power_w: np.ndarray
    powertrain_power_w: np.ndarray
    final_drive_power_w: np.ndarray
    brake_power_w: np.ndarray
    unmet_power_w: np.ndarray
    battery_energy_j: np.ndarray

    def fuel_energy_j(self, time_step_s: float) -> float:
        """Fuel energy used, sum P_f Ts (Eq. 23) [J]."""
        return float(np.sum(self.fuel_power_w) * time_step_s)


def battery_energy_j(initial_energy_j: float, internal_power_w: np.ndarray,
                     time_step_s: float) -> np.ndarray:
    """E_b at N+1 points from E_b[0] and P_i per step: Eq. (24), E_b[k+1] = E_b[k] - P_i[k] Ts."""
    return initial_energy_j - np.concatenate(([0.0], np.cumsum(internal_power_w * time_step_s)))


def simulate(
    maps: StepMaps,
    engine_on: np.ndarray,
    motor_power_w: np.ndarray,
    initial_energy_j: float,
    engine_power_w: np.ndarray | None = None,
) -> PlantTrajectory:
    """Apply setpoints to the exact (non-relaxed) model, Eqs. (1), (4), (6), (9), (11)-(19).

    The motor power is clipped to its limits (Eq. 8) and the engine, where on and available,
    supplies the rest of the request within [-P_e,0, P_e,max] unless ``engine_power_w`` is given
    (then that is applied, clipped). The brakes absorb any surplus (Eq. 17); what neither can
    deliver is reported as unmet power. Fuel follows the Willans line (Eq. 1), and the battery
    the explicit Euler integrator (Eq. 24).

    Args:
        maps: per-step model data.
        engine_on: engine on/off per step (ignored where the engine is unavailable).
        motor_power_w: motor mechanical power setpoint per step [W].
        initial_energy_j: E_b[0] [J].
        engine_power_w: optional engine power per step [W].

    Returns:
        The trajectory of every power flow and of the battery energy.
    """
    on = np.asarray(engine_on, dtype=bool) & maps.engine_available
    p_m = np.clip(
        np.asarray(motor_power_w, dtype=float), maps.motor_min_power_w, maps.motor_max_power_w
    )
    p_m_gb = transmitted_w(p_m, maps.motor_gear_efficiency)
    low = -maps.engine_drag_power_w
    if engine_power_w is None:
        needed_pp = required_input_w(maps.power_request_w, maps.final_drive_efficiency)
        needed_e = required_input_w(needed_pp - p_m_gb, maps.gearbox_efficiency)
        p_e = np.clip(needed_e, low, maps.engine_max_power_w)
    else:
        p_e = np.clip(np.asarray(engine_power_w, dtype=float), low, maps.engine_max_power_w)
    p_e = np.where(on, p_e, 0.0)
    p_f = np.where(on, engine_fuel_w(maps, p_e), 0.0)
    p_e_gb = transmitted_w(p_e, maps.gearbox_efficiency)
    p_p = p_e_gb + p_m_gb
    p_fd = transmitted_w(p_p, maps.final_drive_efficiency)
    surplus = p_fd - maps.power_request_w
    p_dc = motor_electric_power_w(maps, p_m)
    p_b = p_dc + maps.auxiliary_power_w
    p_i = internal_battery_power_w(maps, p_b)
    energy = battery_energy_j(initial_energy_j, p_i, maps.time_step_s)
    return PlantTrajectory(
        engine_on=on,
        engine_power_w=p_e,
        fuel_power_w=p_f,
        engine_gearbox_power_w=p_e_gb,
        motor_power_w=p_m,
        motor_gear_power_w=p_m_gb,
        motor_electric_power_w=p_dc,
        battery_power_w=p_b,
        internal_battery_power_w=p_i,
        powertrain_power_w=p_p,
        final_drive_power_w=p_fd,
        brake_power_w=np.maximum(surplus, 0.0),
        unmet_power_w=np.maximum(-surplus, 0.0),
        battery_energy_j=energy,
    )
