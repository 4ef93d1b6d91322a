"""Driving cycles: the NEDC of UN ECE R83, CSV import, the gear rule and resampling.

A :class:`Cycle` holds N+1 speed samples at t = k dt and, for each of the N intervals
[t_k, t_k+1], the engaged gear (0: clutch disengaged or neutral, the engine cannot drive) and the
road grade. The power request of an interval follows from its mean speed and its acceleration,
see :func:`hev_ems.powertrain.model.power_request_w`.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hev_ems.errors import CycleError
from hev_ems.powertrain.config import float_from_text
from hev_ems.units import KMH_PER_M_S

# FASTSim's dialects: FASTSim 2 cycSecs/cycMps/cycGrade, FASTSim 3 time_seconds/
# speed_meters_per_second/grade, and the common mps. FASTSim's grade is rise over run.
SPEED_COLUMNS_M_S = (
    'speed_m_s', 'velocity_m_s', 'v_m_s', 'speed_meters_per_second', 'cycmps', 'mps'
)
SPEED_COLUMNS_KMH = ('speed_kmh', 'speed_km_h', 'velocity_kmh', 'v_kmh')
TIME_COLUMNS = ('time_s', 't_s', 'time', 'time_seconds', 'cycsecs')
FASTSIM_COLUMNS = ('time_seconds', 'cycsecs', 'speed_meters_per_second', 'cycmps', 'mps')
"""Time and speed columns of FASTSim's dialects: beside one of them, ``grade`` is FASTSim's
rise over run, not our radians."""
GEAR_COLUMNS = ('gear',)
GRADE_COLUMNS = ('grade', 'grade_rad')
GRADE_PERCENT_COLUMNS = ('grade_pct', 'grade_percent')
GRADE_RISE_COLUMNS = ('cycgrade',)

MAX_SPEED_M_S = 100.0
"""Speeds above 360 km/h are rejected as a unit mistake."""

TIME_STEP_RANGE_S = (1e-3, 60.0)
"""Allowed sampling times [s]."""

MAX_STEPS = 1_000_000
"""Most intervals a cycle may have: 11.6 days at 1 Hz, or a unit mistake. A TB-LP solve holds
about 8.4 kB per step (measured: NEDC at 0.01 s, 118,000 steps, 0.99 GB resident), so this many
steps need about 8 GB."""

MAX_GRADE_RAD = 0.5
"""Steepest road grade a cycle may have [rad] (55 %, steeper than any road)."""

MAX_GEAR = 12
"""Highest gear number a cycle may name (the most gears a gearbox may have)."""


def check_time_step(time_step_s: float) -> None:
    """Raise unless ``time_step_s`` lies in :data:`TIME_STEP_RANGE_S` (checked before sampling).

    Raises:
        CycleError: it does not.
    """
    low, high = TIME_STEP_RANGE_S
    if not (math.isfinite(time_step_s) and low <= time_step_s <= high):
        raise CycleError(f'time_step_s = {time_step_s} is outside [{low:g}, {high:g}] s')


def _check_steps(name: str, duration_s: float, time_step_s: float) -> int:
    """The number of whole steps of ``time_step_s`` in ``duration_s``, checked before sampling."""
    check_time_step(time_step_s)
    steps = math.floor(duration_s / time_step_s + 1e-9)
    if steps > MAX_STEPS:
        raise CycleError(
            f'{name}: {duration_s:g} s at a time step of {time_step_s:g} s would be {steps} '
            f'steps, more than {MAX_STEPS}; use a longer time step'
        )
    return steps


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class Cycle:
    """A driving cycle sampled at a constant time step.

    Attributes:
        name: label used in reports.
        time_step_s: sampling time Ts [s].
        speed_m_s: vehicle speed at t = k Ts, k = 0..N [m/s] (N+1 samples).
        gear: engaged gear in each interval, 0 = disengaged [-] (N values), or None to let
            :func:`hev_ems.powertrain.model.choose_gears` pick gears.
        grade_rad: road grade in each interval [rad] (N values).
    """

    name: str
    time_step_s: float
    speed_m_s: np.ndarray
    gear: np.ndarray | None
    grade_rad: np.ndarray

    def __post_init__(self) -> None:
        check_time_step(self.time_step_s)
        speed = np.asarray(self.speed_m_s, dtype=float)
        if speed.ndim != 1 or speed.size < 2:
            raise CycleError(
                f'cycle {self.name!r} needs at least 2 speed samples, got {speed.size}'
            )
        bad = np.flatnonzero(~np.isfinite(speed))
        if bad.size:
            raise CycleError(f'cycle {self.name!r}: speed at sample {bad[0]} is {speed[bad[0]]}')
        bad = np.flatnonzero((speed < 0.0) | (speed > MAX_SPEED_M_S))
        if bad.size:
            raise CycleError(
                f'cycle {self.name!r}: speed {speed[bad[0]]} m/s at sample {bad[0]} is outside '
                f'[0, {MAX_SPEED_M_S}] m/s'
            )
        n = speed.size - 1
        grade = np.asarray(self.grade_rad, dtype=float)
        if grade.shape != (n,):
            raise CycleError(f'cycle {self.name!r}: grade has {grade.size} values, expected {n}')
        bad = np.flatnonzero(~np.isfinite(grade) | (np.abs(grade) > MAX_GRADE_RAD))
        if bad.size:
            raise CycleError(
                f'cycle {self.name!r}: grade {grade[bad[0]]} rad at interval {bad[0]} is '
                f'outside [-{MAX_GRADE_RAD}, {MAX_GRADE_RAD}] rad'
            )
        object.__setattr__(self, 'speed_m_s', speed)
        object.__setattr__(self, 'grade_rad', grade)
        if self.gear is not None:
            gear = np.asarray(self.gear)
            if gear.shape != (n,):
                raise CycleError(f'cycle {self.name!r}: gear has {gear.size} values, expected {n}')
            if not np.all(np.isfinite(gear)) or np.any(gear != np.round(gear)) or np.any(
                    (gear < 0) | (gear > MAX_GEAR)):
                raise CycleError(f'cycle {self.name!r}: gears must be integers in [0, {MAX_GEAR}]')
            object.__setattr__(self, 'gear', gear.astype(np.int64))

    @property
    def steps(self) -> int:
        """Number of intervals N."""
        return int(self.speed_m_s.size - 1)

    @property
    def duration_s(self) -> float:
        """Cycle duration N Ts [s]."""
        return self.steps * self.time_step_s

    @property
    def time_s(self) -> np.ndarray:
        """Start time of every interval [s] (N values)."""
        return np.arange(self.steps) * self.time_step_s

    @property
    def distance_m(self) -> float:
        """Distance driven (trapezoidal speed) [m]."""
        v = self.speed_m_s
        return float(np.sum(0.5 * (v[1:] + v[:-1])) * self.time_step_s)

    def window(self, start: int, stop: int) -> Cycle:
        """Return intervals [start, stop) as a cycle of its own."""
        if not 0 <= start < stop <= self.steps:
            raise CycleError(f'window [{start}, {stop}) is outside [0, {self.steps})')
        return Cycle(
            name=f'{self.name}[{start}:{stop}]',
            time_step_s=self.time_step_s,
            speed_m_s=self.speed_m_s[start : stop + 1],
            gear=None if self.gear is None else self.gear[start:stop],
            grade_rad=self.grade_rad[start:stop],
        )


# --- NEDC, UN ECE R83 Annex 4 -------------------------------------------------------------
# Each phase: (duration [s], end speed [km/h], gear). Speed changes linearly from the previous
# phase's end speed. Gear 0 marks idling (PM or K1) and clutch-disengaged decelerations (K);
# a gear change keeps the speed (ECE) or ramps it, with the clutch open (gear 0).
_ECE15_PHASES: tuple[tuple[float, float, int], ...] = (
    (11, 0, 0),  # 1 idling: 6 s PM + 5 s K1
    (4, 15, 1),  # 2 acceleration 1.04 m/s2
    (8, 15, 1),  # 3 steady speed
    (2, 10, 1),  # 4 deceleration -0.69 m/s2
    (3, 0, 0),  # 5 deceleration, clutch disengaged (K1), -0.92 m/s2
    (21, 0, 0),  # 6 idling: 16 s PM + 5 s K1
    (5, 15, 1),  # 7 acceleration 0.83 m/s2
    (2, 15, 0),  # 8 gear change
    (5, 32, 2),  # 9 acceleration 0.94 m/s2
    (24, 32, 2),  # 10 steady speed
    (8, 10, 2),  # 11 deceleration -0.75 m/s2
    (3, 0, 0),  # 12 deceleration, clutch disengaged (K2), -0.92 m/s2
    (21, 0, 0),  # 13 idling: 16 s PM + 5 s K1
    (5, 15, 1),  # 14 acceleration 0.83 m/s2
    (2, 15, 0),  # 15 gear change
    (9, 35, 2),  # 16 acceleration 0.62 m/s2
    (2, 35, 0),  # 17 gear change
    (8, 50, 3),  # 18 acceleration 0.52 m/s2
    (12, 50, 3),  # 19 steady speed
    (8, 35, 3),  # 20 deceleration -0.52 m/s2
    (13, 35, 3),  # 21 steady speed
    (2, 32, 0),  # 22 gear change (speed falls to 32 km/h)
    (7, 10, 2),  # 23 deceleration -0.86 m/s2
    (3, 0, 0),  # 24 deceleration, clutch disengaged (K2), -0.92 m/s2
    (7, 0, 0),  # 25 idling (PM)
)

_EUDC_PHASES: tuple[tuple[float, float, int], ...] = (
    (20, 0, 0),  # 1 idling
    (5, 15, 1),  # 2 acceleration 0.83 m/s2
    (2, 15, 0),  # 3 gear change
    (9, 35, 2),  # 4 acceleration 0.62 m/s2
    (2, 35, 0),  # 5 gear change
    (8, 50, 3),  # 6 acceleration 0.52 m/s2
    (2, 50, 0),  # 7 gear change
    (13, 70, 4),  # 8 acceleration 0.43 m/s2
    (50, 70, 5),  # 9 steady speed
    (8, 50, 4),  # 10 deceleration -0.69 m/s2
    (69, 50, 4),  # 11 steady speed
    (13, 70, 4),  # 12 acceleration 0.43 m/s2
    (50, 70, 5),  # 13 steady speed
    (35, 100, 5),  # 14 acceleration 0.24 m/s2
    (30, 100, 5),  # 15 steady speed
    (20, 120, 5),  # 16 acceleration 0.28 m/s2
    (10, 120, 5),  # 17 steady speed
    (16, 80, 5),  # 18 deceleration -0.69 m/s2
    (8, 50, 5),  # 19 deceleration -1.04 m/s2
    (10, 0, 0),  # 20 deceleration, clutch disengaged (K5), -1.39 m/s2
    (20, 0, 0),  # 21 idling
)


def _from_phases(
    name: str, phases: Sequence[tuple[float, float, int]], time_step_s: float
) -> Cycle:
    """Sample a piecewise-linear phase table at ``time_step_s``."""
    durations = np.array([p[0] for p in phases], dtype=float)
    ends_kmh = np.array([p[1] for p in phases], dtype=float)
    gears = np.array([p[2] for p in phases], dtype=np.int64)
    knots_t = np.concatenate(([0.0], np.cumsum(durations)))
    knots_v = np.concatenate(([0.0], ends_kmh)) / KMH_PER_M_S
    total = knots_t[-1]
    _check_steps(name, total, time_step_s)
    steps = round(total / time_step_s)
    if not math.isclose(steps * time_step_s, total, rel_tol=1e-9):
        raise CycleError(
            f'{name} lasts {total:g} s, not a whole number of time steps of {time_step_s:g} s'
        )
    t = np.arange(steps + 1) * time_step_s
    speed = np.interp(t, knots_t, knots_v)
    mid = t[:-1] + 0.5 * time_step_s
    phase = np.searchsorted(knots_t, mid, side='right') - 1
    return Cycle(
        name=name,
        time_step_s=time_step_s,
        speed_m_s=speed,
        gear=gears[np.clip(phase, 0, len(phases) - 1)],
        grade_rad=np.zeros(steps),
    )


def ece15(time_step_s: float = 1.0) -> Cycle:
    """One ECE-15 urban cycle (195 s) with the R83 gear schedule."""
    return _from_phases('ECE-15', _ECE15_PHASES, time_step_s)


def eudc(time_step_s: float = 1.0) -> Cycle:
    """The extra-urban driving cycle (400 s) with the R83 gear schedule."""
    return _from_phases('EUDC', _EUDC_PHASES, time_step_s)


def nedc(time_step_s: float = 1.0) -> Cycle:
    """The NEDC: four ECE-15 cycles and the EUDC, 1180 s, with the R83 gear schedule."""
    return _from_phases('NEDC', _ECE15_PHASES * 4 + _EUDC_PHASES, time_step_s)


def synthetic(seed: int, duration_s: float = 900.0, time_step_s: float = 1.0) -> Cycle:
    """A reproducible random stop-and-go cycle (gears chosen by the gear rule).

    Trips of random cruise speed (15-110 km/h), acceleration (0.3-1.2 m/s2), deceleration
    (0.5-1.5 m/s2) and cruise time, separated by stops; used to test beyond the NEDC.
    """
    _check_steps(f'synthetic-{seed}', duration_s, time_step_s)
    rng = np.random.default_rng(seed)
    knots_t = [0.0]
    knots_v = [0.0]
    while knots_t[-1] < duration_s:
        stop = float(rng.uniform(5.0, 30.0))
        cruise = float(rng.uniform(15.0, 110.0)) / KMH_PER_M_S
        accel = float(rng.uniform(0.3, 1.2))
        decel = float(rng.uniform(0.5, 1.5))
        hold = float(rng.uniform(10.0, 90.0))
        begin = knots_t[-1] + stop
        knots_t += [begin, begin + cruise / accel, begin + cruise / accel + hold]
        knots_v += [0.0, cruise, cruise]
        knots_t.append(knots_t[-1] + cruise / decel)
        knots_v.append(0.0)
    steps = round(duration_s / time_step_s)
    t = np.arange(steps + 1) * time_step_s
    speed = np.interp(t, np.array(knots_t), np.array(knots_v))
    speed[-1] = 0.0
    return Cycle(
        name=f'synthetic-{seed}',
        time_step_s=time_step_s,
        speed_m_s=speed,
        gear=None,
        grade_rad=np.zeros(steps),
    )


def hilly_nedc(time_step_s: float = 1.0, amplitude_rad: float = 0.03) -> Cycle:
    """The NEDC driven over rolling hills: grade = amplitude sin(2 pi s / 2 km), s the distance."""
    base = nedc(time_step_s)
    v = base.speed_m_s
    distance = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * time_step_s)))
    mid = 0.5 * (distance[1:] + distance[:-1])
    return Cycle(
        name='NEDC-hilly',
        time_step_s=time_step_s,
        speed_m_s=v,
        gear=base.gear,
        grade_rad=amplitude_rad * np.sin(2.0 * math.pi * mid / 2000.0),
    )


BUILTIN_CYCLES = {
    'nedc': nedc,
    'ece15': ece15,
    'eudc': eudc,
    'nedc-hilly': hilly_nedc,
    'synthetic-1': lambda time_step_s=1.0: synthetic(1, time_step_s=time_step_s),
    'synthetic-2': lambda time_step_s=1.0: synthetic(2, time_step_s=time_step_s),
}
"""Cycles known by name on the command line; each takes the time step [s]."""


def _pick(header: list[str], names: Sequence[str]) -> str | None:
    for name in names:
        if name in header:
            return name
    return None


def _check_header(file: Path, header: list[str]) -> None:
    """Refuse a column named twice, or two columns for one quantity (the first used to win)."""
    for i, name in enumerate(header):
        if name and name in header[:i]:
            raise CycleError(f'{file}: column {name!r} is given twice (columns '
                             f'{header.index(name) + 1} and {i + 1}; names are case-insensitive)')
    for quantity, names in (
        ('time', TIME_COLUMNS),
        ('speed', SPEED_COLUMNS_M_S + SPEED_COLUMNS_KMH),
        ('grade', GRADE_COLUMNS + GRADE_PERCENT_COLUMNS + GRADE_RISE_COLUMNS),
    ):
        given = [name for name in header if name in names]
        if len(given) > 1:
            raise CycleError(f'{file}: columns {given[0]!r} and {given[1]!r} both give the '
                             f'{quantity}; keep one')


def read_csv(path: str | Path, time_step_s: float | None = None) -> Cycle:
    """Read a cycle from CSV.

    The file has a header row. Columns (names case-insensitive):
    ``time_s`` (or ``t_s``, ``time``); the speed as ``speed_m_s`` (or ``velocity_m_s``,
    ``v_m_s``) or ``speed_kmh`` (or ``speed_km_h``, ``velocity_kmh``, ``v_kmh``); FASTSim's
    columns too (``cycSecs``/``cycMps``/``cycGrade``, ``time_seconds``/
    ``speed_meters_per_second``/``grade``, ``mps``; beside any of their time or speed columns
    ``grade`` is rise over run); optional
    ``gear`` (integer, 0 = disengaged; the gear of row k holds from t_k to t_k+1, the last row's
    is unused); optional grade as ``grade`` / ``grade_rad`` [rad] or ``grade_pct`` [%]. Other
    columns are ignored. Times must be equally spaced unless ``time_step_s`` is given, in which
    case the speed is resampled linearly (and the gear held) at that step.

    Raises:
        CycleError: the file is missing, empty, lacks a column or holds a bad value.
    """
    file = Path(path)
    try:
        with file.open(newline='', encoding='utf-8-sig') as handle:
            rows = list(csv.reader(handle))
    except OSError as err:
        raise CycleError(f'cannot read cycle file {file}: {err.strerror or err}') from err
    except (UnicodeDecodeError, csv.Error) as err:
        raise CycleError(f'{file} is not a readable CSV file: {err}') from err
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise CycleError(f'{file} is empty; expected a header row and at least 2 data rows')
    header = [h.strip().lower() for h in rows[0]]
    data = rows[1:]
    _check_header(file, header)
    time_col = _pick(header, TIME_COLUMNS)
    speed_col = _pick(header, SPEED_COLUMNS_M_S)
    kmh_col = _pick(header, SPEED_COLUMNS_KMH)
    if time_col is None:
        raise CycleError(f'{file} has no time column; expected one of {TIME_COLUMNS}')
    if speed_col is None and kmh_col is None:
        raise CycleError(
            f'{file} has no speed column; expected one of {SPEED_COLUMNS_M_S + SPEED_COLUMNS_KMH}'
        )
    if len(data) < 2:
        raise CycleError(f'{file} has {len(data)} data row(s); at least 2 are needed')

    def column(name: str) -> np.ndarray:
        idx = header.index(name)
        values = np.empty(len(data))
        for i, row in enumerate(data):
            cell = row[idx].strip() if idx < len(row) else ''
            try:
                values[i] = float_from_text(cell)
            except ValueError as err:
                raise CycleError(
                    f'{file} line {i + 2}: column {name!r} holds {cell!r}, not a number'
                ) from err
            if not math.isfinite(values[i]):
                raise CycleError(f'{file} line {i + 2}: column {name!r} holds {cell!r}')
        return values

    time = column(time_col)
    speed = column(speed_col) if speed_col else column(kmh_col) / KMH_PER_M_S  # type: ignore[arg-type]
    negative = np.flatnonzero(speed < 0.0)
    if negative.size:
        raise CycleError(f'{file} line {negative[0] + 2}: negative speed {speed[negative[0]]}')
    steps = np.diff(time)
    if np.any(steps <= 0.0):
        bad = int(np.flatnonzero(steps <= 0.0)[0])
        raise CycleError(f'{file} line {bad + 3}: time does not increase ({time[bad + 1]} s)')
    gear_col = _pick(header, GEAR_COLUMNS)
    gear = column(gear_col) if gear_col else None
    if gear is not None:
        wrong = (gear != np.round(gear)) | (gear < 0) | (gear > MAX_GEAR)
        if wrong.any():
            bad = int(np.flatnonzero(wrong)[0])
            raise CycleError(f'{file} line {bad + 2}: column {gear_col!r} holds {gear[bad]:g}, '
                             f'not a gear (an integer in [0, {MAX_GEAR}], 0 = disengaged)')
    grade_col = _pick(header, GRADE_COLUMNS)
    pct_col = _pick(header, GRADE_PERCENT_COLUMNS)
    rise_col = _pick(header, GRADE_RISE_COLUMNS)
    fastsim_dialect = time_col in FASTSIM_COLUMNS or speed_col in FASTSIM_COLUMNS
    if rise_col or (grade_col == 'grade' and fastsim_dialect):
        grade = np.arctan(column(rise_col or 'grade'))  # FASTSim: rise over run
    elif grade_col:
        grade = column(grade_col)
    elif pct_col:
        grade = np.arctan(column(pct_col) / 100.0)
    else:
        grade = np.zeros(len(data))
    steep = np.flatnonzero(np.abs(grade[:-1]) > MAX_GRADE_RAD)  # the last row's is unused
    if steep.size:
        bad = int(steep[0])
        name = rise_col or grade_col or pct_col or 'grade'
        written = data[bad][header.index(name)].strip()
        raise CycleError(
            f'{file} line {bad + 2}: column {name!r} holds {written}, a grade of '
            f'{math.degrees(grade[bad]):.1f} degrees, steeper than '
            f'{math.degrees(MAX_GRADE_RAD):.1f} degrees ({math.tan(MAX_GRADE_RAD) * 100:.0f} %)')

    if time_step_s is None:
        dt = float(np.median(steps))
        if not np.allclose(steps, dt, rtol=1e-6, atol=1e-9):
            bad = int(np.flatnonzero(~np.isclose(steps, dt, rtol=1e-6, atol=1e-9))[0])
            raise CycleError(
                f'{file}: time steps are not equal ({steps[bad]:g} s at line {bad + 3}, '
                f'{dt:g} s elsewhere); pass a time step to resample'
            )
        low, high = TIME_STEP_RANGE_S
        if not low <= dt <= high:
            hint = ' (milliseconds? the time column is in seconds)' if dt > high else ''
            raise CycleError(
                f'{file}: column {time_col!r} steps by {dt:g} s{hint}, outside '
                f'[{low:g}, {high:g}] s; pass a time step (--dt) to resample')
        return Cycle(
            name=file.stem,
            time_step_s=dt,
            speed_m_s=speed,
            gear=None if gear is None else gear[:-1].astype(np.int64),
            grade_rad=grade[:-1],
        )
    return resample_samples(file.stem, time - time[0], speed, gear, grade, time_step_s)


def resample_samples(
    name: str,
    time_s: np.ndarray,
    speed_m_s: np.ndarray,
    gear: np.ndarray | None,
    grade_rad: np.ndarray,
    time_step_s: float,
) -> Cycle:
    """Resample speed linearly, and hold gear and grade, at a new time step [s]."""
    steps = _check_steps(name, float(time_s[-1]), time_step_s)
    if steps < 1:
        raise CycleError(
            f'{name} lasts {time_s[-1]:g} s, shorter than one step of {time_step_s} s'
        )
    if abs(time_s[-1] - steps * time_step_s) > 1e-6 * time_step_s:
        # The built-in cycles refuse the same; dropping the end would shorten the drive.
        raise CycleError(
            f'{name} lasts {time_s[-1]:g} s, not a whole number of time steps of '
            f'{time_step_s:g} s; pick a time step that divides it')
    t = np.arange(steps + 1) * time_step_s
    speed = np.interp(t, time_s, speed_m_s)
    idx = np.clip(np.searchsorted(time_s, t[:-1] + 1e-9 * time_step_s, side='right') - 1, 0, None)
    return Cycle(
        name=name,
        time_step_s=time_step_s,
        speed_m_s=speed,
        gear=None if gear is None else gear[idx].astype(np.int64),
        grade_rad=grade_rad[idx],
    )


def resample(cycle: Cycle, time_step_s: float) -> Cycle:
    """Return ``cycle`` resampled at another time step [s]."""
    t = np.arange(cycle.steps + 1) * cycle.time_step_s
    gear = None if cycle.gear is None else np.append(cycle.gear, cycle.gear[-1])
    grade = np.append(cycle.grade_rad, cycle.grade_rad[-1])
    return resample_samples(cycle.name, t, cycle.speed_m_s, gear, grade, time_step_s)


def load_cycle(spec: str, time_step_s: float | None = None) -> Cycle:
    """Return a built-in cycle by name (see :data:`BUILTIN_CYCLES`) or read a CSV file.

    Raises:
        CycleError: the name is unknown and no such file exists, or the file is invalid.
    """
    if time_step_s is not None:
        check_time_step(time_step_s)
    key = spec.strip().lower()
    if key in BUILTIN_CYCLES:
        make = BUILTIN_CYCLES[key]
        return make() if time_step_s is None else make(time_step_s)  # type: ignore[operator]
    path = Path(spec)
    if path.suffix.lower() == '.csv' or path.exists():
        return read_csv(path, time_step_s)
    raise CycleError(
        f'unknown cycle {spec!r}: give one of {", ".join(sorted(BUILTIN_CYCLES))} or a CSV file '
        'path'
    )
