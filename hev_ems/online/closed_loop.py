"""Closed-loop drives and replays without DDS (pure core).

:func:`drive` runs the bus and the supervisor runtime in one process, message for message as
they run over DDS in lock-step (same input messages, same input rule, same outputs), so a
recording made this way is a faithful bag of the node. :func:`replay` feeds a recording's
inputs to a rebuilt runtime and compares what it publishes with what was recorded.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from hev_ems import __version__
from hev_ems import messages as msgs
from hev_ems.errors import ConfigError, HevEmsError
from hev_ems.online.runtime import SupervisorRuntime
from hev_ems.online.simulation import BusSimulator, PreviewParams
from hev_ems.online.strategies import make_runtime
from hev_ems.online.supervisor import SupervisorParams
from hev_ems.powertrain.config import VehicleParams, vehicle_from_dict
from hev_ems.powertrain.cycles import Cycle

Tap = Callable[[str, dict[str, Any], int], None]
"""(topic, plain message, log time [ns, simulated clock]) for every message of a drive."""

MOTOR_POWER_TOLERANCE_W = 1e-3
"""Replay: motor power setpoints may differ by this much (floating-point summation order)."""


class VirtualClock:
    """A clock that never advances: solve times read zero, the budget never binds.

    Recordings made with it (``make bags``) are byte-identical on a rerun; replays use it so
    that the comparison does not depend on this machine's speed.
    """

    def __call__(self) -> float:
        """Always 0 s."""
        return 0.0


@dataclass(frozen=True, kw_only=True, slots=True)
class DriveSetup:
    """Everything that determines a closed-loop drive (stored in bags as metadata)."""

    vehicle: VehicleParams
    cycle: Cycle
    params: SupervisorParams
    initial_energy_frac: float = 0.5
    preview: PreviewParams = field(default_factory=PreviewParams)
    max_input_age_s: float = 2.0

    def __post_init__(self) -> None:
        # The supervisor plans with its own Ts while the bus drives the cycle's: a mismatch
        # gave a plausible but wrong drive (a 195 s cycle replayed as 390 s of driving).
        if not math.isclose(self.params.time_step_s, self.cycle.time_step_s, rel_tol=1e-9):
            raise ConfigError(
                f'time_step_s = {self.params.time_step_s:g} s does not match the time step of '
                f'the cycle {self.cycle.name!r}, {self.cycle.time_step_s:g} s; the step is the '
                "cycle's (resample the cycle instead, e.g. with --dt)")

    def metadata(self, *, transport: str, timing: str) -> dict[str, str]:
        """The MCAP metadata record 'hev_ems' (all strings)."""
        return {
            'version': __version__,
            'vehicle_config': json.dumps(self.vehicle.to_dict(), sort_keys=True),
            'supervisor_params': json.dumps(asdict(self.params), sort_keys=True),
            'cycle': self.cycle.name,
            'cycle_data': json.dumps({
                'time_step_s': self.cycle.time_step_s,
                'speed_m_s': [float(v) for v in self.cycle.speed_m_s],
                'gear': None if self.cycle.gear is None else [int(g) for g in self.cycle.gear],
                'grade_rad': [float(g) for g in self.cycle.grade_rad],
            }),
            'initial_energy_frac': repr(self.initial_energy_frac),
            'preview_steps': str(self.preview.steps),
            'preview_noise': repr(self.preview.noise),
            'seed': str(self.preview.seed),
            'max_input_age_s': repr(self.max_input_age_s),
            'transport': transport,
            'timing': timing,
        }

    @classmethod
    def from_metadata(cls, meta: Mapping[str, str],
                      overrides: Mapping[str, object] | None = None) -> DriveSetup:
        """Rebuild a setup from a bag's 'hev_ems' metadata, with supervisor overrides.

        Supervisor parameters the record lacks (a bag recorded before they existed) take
        today's defaults; :func:`defaulted_params` lists them.

        Raises:
            ConfigError: a field is missing or malformed (the message names it and its value),
                or an override is invalid.
        """
        params = _supervisor_params(meta)
        preview = _preview(meta)
        setup = cls(vehicle=_checked('vehicle_config', lambda: vehicle_from_dict(
                        _json_object(meta, 'vehicle_config'))),
                    cycle=_cycle(meta), params=params,
                    initial_energy_frac=_number(meta, 'initial_energy_frac'),
                    preview=preview, max_input_age_s=_number(meta, 'max_input_age_s'))
        if not 0.0 <= setup.initial_energy_frac <= 1.0:  # also NaN
            raise ConfigError(f'metadata: initial_energy_frac = {setup.initial_energy_frac} '
                              'is outside [0, 1]')
        if not (math.isfinite(setup.max_input_age_s) and setup.max_input_age_s > 0.0):
            raise ConfigError(f'metadata: max_input_age_s = {setup.max_input_age_s} must be a '
                              'positive number')
        if overrides:
            setup = cls(vehicle=setup.vehicle, cycle=setup.cycle,
                        params=setup.params.with_changes(**overrides),
                        initial_energy_frac=setup.initial_energy_frac, preview=setup.preview,
                        max_input_age_s=setup.max_input_age_s)
        return setup

    def runtime(self, clock: Callable[[], float] | None = None) -> SupervisorRuntime:
        """A fresh supervisor runtime for this setup."""
        rt = make_runtime(self.vehicle, self.params, self.max_input_age_s)
        if clock is not None:
            rt.supervisor.clock = clock
        return rt

    def bus(self) -> BusSimulator:
        """A fresh bus for this setup."""
        return BusSimulator(
            vehicle=self.vehicle, cycle=self.cycle,
            initial_energy_j=self.initial_energy_frac * self.vehicle.battery.energy_capacity_j,
            preview=self.preview)


def defaulted_params(meta: Mapping[str, str]) -> dict[str, Any]:
    """Supervisor parameters a bag's metadata lacks, with the defaults a rebuild gives them.

    A bag recorded before a parameter existed still replays, with today's default; the caller
    says so. Call it on metadata that :meth:`DriveSetup.from_metadata` accepts.
    """
    stored = _json_object(meta, 'supervisor_params')
    defaults = asdict(SupervisorParams())
    return {name: value for name, value in defaults.items() if name not in stored}


# --- reading the metadata record field by field: every error names the field and its value ---
def _text(meta: Mapping[str, str], key: str) -> str:
    if key not in meta:
        raise ConfigError(f'metadata field {key!r} is missing')
    value = meta[key]
    if not isinstance(value, str):
        raise ConfigError(f'metadata field {key!r} = {value!r} is not text')
    return value


def _parsed(meta: Mapping[str, str], key: str, kind: Callable[[str], Any], what: str) -> Any:
    text = _text(meta, key)
    try:
        return kind(text)
    except ValueError:
        raise ConfigError(f'metadata field {key!r} = {text!r} is not {what}') from None


def _integer(meta: Mapping[str, str], key: str) -> int:
    return int(_parsed(meta, key, int, 'an integer'))


def _number(meta: Mapping[str, str], key: str) -> float:
    return float(_parsed(meta, key, float, 'a number'))


def _json_object(meta: Mapping[str, str], key: str) -> dict[str, Any]:
    text = _text(meta, key)
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(f'metadata field {key!r} is not valid JSON ({err})') from err
    if not isinstance(value, dict):
        raise ConfigError(f'metadata field {key!r} = {_short(text)} is not a JSON object')
    return value


def _short(text: str, limit: int = 60) -> str:
    return repr(text if len(text) <= limit else text[:limit] + '...')


def _checked(key: str, build: Callable[[], Any]) -> Any:
    """``build()``, its validation error prefixed with the metadata field it came from."""
    try:
        return build()
    except (HevEmsError, TypeError, ValueError) as err:
        if str(err).startswith('metadata field '):
            raise
        raise ConfigError(f'metadata field {key!r}: {err}') from err


PREVIEW_FIELDS = {'steps': 'preview_steps', 'noise': 'preview_noise', 'seed': 'seed'}
"""PreviewParams field -> its metadata field."""


def _preview(meta: Mapping[str, str]) -> PreviewParams:
    values: dict[str, Any] = {
        'steps': _integer(meta, 'preview_steps'), 'noise': _number(meta, 'preview_noise'),
        'seed': _integer(meta, 'seed')}
    for name, key in PREVIEW_FIELDS.items():  # one at a time, so the error names its field
        _checked(key, functools.partial(PreviewParams, **{name: values[name]}))
    return PreviewParams(**values)


def _supervisor_params(meta: Mapping[str, str]) -> SupervisorParams:
    stored = _json_object(meta, 'supervisor_params')
    known = set(asdict(SupervisorParams()))
    unknown = sorted(set(stored) - known)
    if unknown:
        raise ConfigError(f"metadata field 'supervisor_params' names unknown parameters "
                          f'{unknown} (known: {sorted(known)})')
    return _checked('supervisor_params', lambda: SupervisorParams(**stored))


def _samples(data: Mapping[str, Any], name: str, *, integer: bool = False) -> np.ndarray:
    """One per-sample list of the 'cycle_data' field as an array."""
    if name not in data:
        raise ConfigError(f"metadata field 'cycle_data' lacks {name!r}")
    values = data[name]
    if not isinstance(values, list):
        raise ConfigError(f"metadata field 'cycle_data': {name} = {_short(repr(values))} is "
                          'not a list')
    kinds = (int,) if integer else (int, float)
    for k, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, kinds):
            raise ConfigError(f"metadata field 'cycle_data': {name}[{k}] = {v!r} is not "
                              f'{"an integer" if integer else "a number"}')
    return np.array(values, dtype=np.int64 if integer else np.float64)


def _cycle(meta: Mapping[str, str]) -> Cycle:
    name = _text(meta, 'cycle')
    data = _json_object(meta, 'cycle_data')
    if 'time_step_s' not in data:
        raise ConfigError("metadata field 'cycle_data' lacks 'time_step_s'")
    step = data['time_step_s']
    if isinstance(step, bool) or not isinstance(step, (int, float)):
        raise ConfigError(f"metadata field 'cycle_data': time_step_s = {step!r} is not a number")
    if 'gear' not in data:
        raise ConfigError("metadata field 'cycle_data' lacks 'gear'")
    gear = None if data['gear'] is None else _samples(data, 'gear', integer=True)
    return _checked('cycle_data', lambda: Cycle(
        name=name, time_step_s=float(step), speed_m_s=_samples(data, 'speed_m_s'), gear=gear,
        grade_rad=_samples(data, 'grade_rad')))


@dataclass(frozen=True, kw_only=True, slots=True)
class DriveResult:
    """Totals and per-step diagnostics of a closed-loop drive.

    ``missed_deadlines`` counts steps the supervisor did not answer (the bus held the previous
    setpoints), as the lock-step bus counts them; ``deadline_misses`` counts answered steps whose
    solve took longer than the budget.
    """

    steps: int
    fuel_j: float
    final_energy_j: float
    final_energy_frac: float
    unmet_energy_j: float
    missed_deadlines: int
    fallbacks: int
    deadline_misses: int
    solve_times_s: tuple[float, ...]
    lp_solves: tuple[int, ...]
    battery_energy_j: tuple[float, ...]
    engine_on: tuple[bool, ...]
    motor_power_w: tuple[float, ...]

    def percentile_s(self, q: float) -> float:
        """A percentile of the per-step solve time [s] (nan without steps)."""
        if not self.solve_times_s:
            return math.nan
        return float(np.percentile(np.asarray(self.solve_times_s), q))


def summarize_outputs(diagnostics: Iterable[Mapping[str, str]]) -> dict[str, Any]:
    """Solve-time percentiles, fallbacks and deadline misses from diagnostics key/values."""
    times, lps, fallbacks, misses = [], [], 0, 0
    for d in diagnostics:
        if 'solve_time_s' not in d:
            continue
        times.append(float(d['solve_time_s']))
        lps.append(int(d['lp_solves']))
        fallbacks += d['fallback'] != 'none'
        misses += d['deadline_missed'] == 'true'
    arr = np.asarray(times) if times else np.full(1, math.nan)
    return {
        'steps': len(times),
        'solve_time_p50_s': float(np.percentile(arr, 50)),
        'solve_time_p99_s': float(np.percentile(arr, 99)),
        'solve_time_max_s': float(np.max(arr)),
        'lp_solves_mean': float(np.mean(lps)) if lps else math.nan,
        'fallbacks': fallbacks,
        'deadline_misses': misses,
    }


def drive(
    setup: DriveSetup,
    *,
    tap: Tap | None = None,
    clock: Callable[[], float] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> DriveResult:
    """Run the bus and the supervisor runtime in lock-step in this process.

    Args:
        setup: vehicle, cycle, parameters, start.
        tap: receives every input and output message with its log time.
        clock: the supervisor's clock (a :class:`VirtualClock` for reproducible recordings).
        progress: called with (steps done, total) after each step.
    """
    runtime = setup.runtime(clock)
    bus = setup.bus()
    engine_on, motor = False, 0.0
    missed = 0
    times: list[float] = []
    lps: list[int] = []
    while not bus.done:
        t = bus.time_s
        t_ns = round(t * 1e9)
        job = None
        for topic, plain in bus.input_messages():
            if tap is not None:
                tap(topic, plain, t_ns)
            runtime.offer(topic, plain, t)
            found, _ = runtime.ready(t)
            job = job or found
        outputs = runtime.step(job, t) if job is not None else []
        answered = False
        for i, (topic, plain) in enumerate(outputs, start=1):
            if tap is not None:
                tap(topic, plain, t_ns + i)
            if topic == 'engine_on':
                engine_on = bool(plain['data'])
            elif topic == 'motor_power':
                motor = float(plain['data'])
            elif topic == '/diagnostics':
                d = msgs.diagnostic_values(plain)
                if 'solve_time_s' in d:
                    answered = True
                    times.append(float(d['solve_time_s']))
                    lps.append(int(d['lp_solves']))
        missed += not answered
        bus.apply(engine_on, motor)
        if progress is not None:
            progress(bus.step, bus.maps.steps)
    traj = bus.trajectory()
    return DriveResult(
        steps=bus.step, fuel_j=bus.fuel_j, final_energy_j=bus.energy_j,
        final_energy_frac=bus.battery_fraction(), unmet_energy_j=bus.unmet_energy_j,
        missed_deadlines=missed, fallbacks=runtime.fallbacks,
        deadline_misses=runtime.deadline_misses, solve_times_s=tuple(times),
        lp_solves=tuple(lps), battery_energy_j=tuple(float(e) for e in traj['battery_energy_j']),
        engine_on=tuple(bool(b) for b in traj['engine_on']),
        motor_power_w=tuple(float(p) for p in traj['motor_power_w']),
    )


@dataclass
class Mismatch:
    """How a replay's outputs differ from the recording's."""

    steps_recorded: int = 0
    steps_replayed: int = 0
    engine_on_differences: int = 0
    motor_power_differences: int = 0
    max_motor_power_difference_w: float = 0.0
    first_difference_step: int | None = None
    first_difference: str = ''
    fallbacks_recorded: int = 0
    fallbacks_replayed: int = 0
    tolerance_w: float = MOTOR_POWER_TOLERANCE_W
    fuel_recorded_j: float = math.nan
    fuel_replayed_j: float = math.nan
    final_energy_recorded_frac: float = math.nan
    final_energy_replayed_frac: float = math.nan
    steps_unanswered_recorded: int = 0
    """Steps of the bag without a recorded answer (the supervisor did not answer them over
    DDS): not compared; the recorded side holds the previous setpoints there, as the bus does."""

    @property
    def ok(self) -> bool:
        """Whether the replay matches within tolerance."""
        return (self.steps_recorded + self.steps_unanswered_recorded == self.steps_replayed
                and self.engine_on_differences == 0 and self.motor_power_differences == 0
                and self.fallbacks_recorded == self.fallbacks_replayed)

    def table(self) -> str:
        """A human-readable mismatch table."""
        rows = [
            ('steps', self.steps_recorded, self.steps_replayed),
            ('fallbacks', self.fallbacks_recorded, self.fallbacks_replayed),
        ]
        lines = [f'{"":<34}{"recorded":>12}{"replayed":>12}']
        lines += [f'{name:<34}{a:>12}{b:>12}' for name, a, b in rows]
        lines.append(f'{"fuel on the plant [MJ] (*)":<34}{self.fuel_recorded_j / 1e6:>12.4f}'
                     f'{self.fuel_replayed_j / 1e6:>12.4f}')
        lines.append(f'{"final battery on the plant (*)":<34}'
                     f'{self.final_energy_recorded_frac:>12.4f}'
                     f'{self.final_energy_replayed_frac:>12.4f}')
        lines.append(f'{"engine_on differences":<34}{self.engine_on_differences:>24}')
        tol = f'motor_power differences (> {1e3 * self.tolerance_w:g} mW)'
        lines.append(f'{tol:<34}{self.motor_power_differences:>24}')
        lines.append(f'{"largest motor_power difference [W]":<34}'
                     f'{self.max_motor_power_difference_w:>24.6g}')
        if self.first_difference_step is not None:
            lines.append(f'first difference at step {self.first_difference_step}: '
                         f'{self.first_difference}')
        lines.append("(*) each step's setpoints applied to the exact plant over the bag's cycle "
                     'from its start energy; the replayed ones open loop, on the recorded inputs')
        if self.steps_unanswered_recorded:
            lines.append(f'{self.steps_unanswered_recorded} steps of the bag have no recorded '
                         'answer (the supervisor did not answer them in time): compared on the '
                         'others, steps paired by their input stamp. The recorded side holds the '
                         'previous answer there, and a late answer counts as recorded although '
                         "the bus did not apply it: its fuel is not the drive's (record --json "
                         'and demo report that)')
        lines.append('MATCH' if self.ok else 'MISMATCH')
        return '\n'.join(lines)


def _on_the_plant(setup: DriveSetup, engine_on: list[bool],
                  motor_power_w: list[float]) -> tuple[float, float]:
    """Fuel [J] and final battery fraction of setpoints applied to the bus's plant.

    One pair of setpoints per step from the start of the bag's cycle (as many as there are, at
    most the cycle's steps).
    """
    bus = _bus_after(setup, engine_on, motor_power_w)
    return bus.fuel_j, bus.battery_fraction()


def _bus_after(setup: DriveSetup, engine_on: list[bool],
               motor_power_w: list[float]) -> BusSimulator:
    """The bus's plant after these setpoints, one pair per step from the cycle's start."""
    bus = BusSimulator(vehicle=setup.vehicle, cycle=setup.cycle,
                       initial_energy_j=setup.initial_energy_frac
                       * setup.vehicle.battery.energy_capacity_j)
    for on, p_m in zip(engine_on, motor_power_w, strict=False):
        if bus.done:
            break
        bus.apply(on, p_m)
    return bus


@dataclass(frozen=True, kw_only=True, slots=True)
class RecordedDrive:
    """What a bag's answers drove: its setpoints on the bus's plant (``bag info``).

    Attributes:
        cycle_steps: steps of the bag's cycle [-].
        steps_answered: steps with an answer holding setpoints (one per input stamp and
            step) [-].
        engine_on_steps: steps with the engine on, held setpoints of unanswered steps
            included [-].
        engine_starts: off-to-on changes over those steps, the engine off before the drive [-].
        fuel_j: fuel of the setpoints on the plant, starts included [J].
        min_energy_frac, max_energy_frac, final_energy_frac: the plant's battery [-].
        fallbacks: answers that fell back [-].
        deadline_misses: answers over the time budget [-].
        solve_time_p50_s, solve_time_p99_s: of the answers (nan on a virtual clock) [s].
    """

    cycle_steps: int
    steps_answered: int
    engine_on_steps: int
    engine_starts: int
    fuel_j: float
    min_energy_frac: float
    max_energy_frac: float
    final_energy_frac: float
    fallbacks: int
    deadline_misses: int
    solve_time_p50_s: float
    solve_time_p99_s: float


def recorded_drive(setup: DriveSetup, diagnostics: Iterable[Mapping[str, str]],
                   *, measured: bool) -> RecordedDrive:
    """Summarise the answers of a recorded drive (its /diagnostics key/values, in order).

    An answer counts once per input stamp (over DDS the bus re-sends its first step until it
    is answered); its setpoints drive the bus's plant from the cycle's start, at its step
    (where every answer names one; a step without an answer holds the setpoints before it, as
    the bus does). ``measured``: the bag's solve times are wall times (else a virtual clock's
    zeros: not reported).
    """
    seen: set[str] = set()
    answers: list[Mapping[str, str]] = []
    for d in diagnostics:
        if 'motor_power_w' not in d:
            continue
        stamp = d.get('input_stamp')
        if stamp:
            if stamp in seen:
                continue
            seen.add(stamp)
        answers.append(d)
    engine = [d.get('engine_on') == 'true' for d in answers]
    motor = [float(d['motor_power_w']) for d in answers]
    steps = [d.get('step', '') for d in answers]
    answered = len(answers)
    numbers = [int(k) for k in steps if k.isdigit()]
    if (answers and len(numbers) == len(steps) and numbers[0] == 1
            and all(b >= a for a, b in zip(numbers, numbers[1:], strict=False))):
        # numbered from the drive's start, in order (a supervisor restarted mid-drive counts
        # again from 1: then the answers are taken in their order)
        answered = len(set(numbers))
        # a step without an answer (over DDS, not in time) held the setpoints before it, as
        # the bus does: place each answer at its step (1-based)
        by_step = dict(zip(reversed(numbers),
                           zip(reversed(engine), reversed(motor), strict=True), strict=True))
        held = (False, 0.0)
        engine, motor = [], []
        for k in range(1, max(by_step) + 1):
            held = by_step.get(k, held)
            engine.append(held[0])
            motor.append(held[1])
    bus = _bus_after(setup, engine, motor)
    cap = setup.vehicle.battery.energy_capacity_j
    energy = bus.trajectory()['battery_energy_j'] / cap
    stats = summarize_outputs(answers)
    on = np.asarray(engine, dtype=bool)
    starts = int(np.sum(on & ~np.concatenate(([False], on[:-1])))) if on.size else 0
    return RecordedDrive(
        cycle_steps=setup.cycle.steps, steps_answered=answered,
        engine_on_steps=int(on.sum()), engine_starts=starts, fuel_j=bus.fuel_j,
        min_energy_frac=float(energy.min()), max_energy_frac=float(energy.max()),
        final_energy_frac=float(energy[-1]), fallbacks=stats['fallbacks'],
        deadline_misses=stats['deadline_misses'],
        solve_time_p50_s=stats['solve_time_p50_s'] if measured else math.nan,
        solve_time_p99_s=stats['solve_time_p99_s'] if measured else math.nan)


def _pair_by_stamp(rec_stamps: list[str], out_stamps: list[str], rec_engine: list[bool],
                   rec_motor: list[float]) -> tuple[list[bool], list[float], list[bool]]:
    """Align the recorded setpoints with the replayed steps where the bag misses answers.

    Over DDS the supervisor may not answer a step in time; the bag then holds fewer answers
    than steps, and pairing by position compared step k with the answer to a later step. With
    every answer's input stamp known, the recorded setpoints become one entry per replayed
    step, holding the previous ones where the bag has no answer (as the bus does).

    Returns:
        the recorded engine commands and motor powers, and per entry whether the bag answered
        it (the recorded lists as they are, all answered, when nothing is to be aligned).
    """
    as_they_are = rec_engine, rec_motor, [True] * len(rec_engine)
    if not (len(rec_stamps) == len(rec_engine) < len(out_stamps) and all(rec_stamps)
            and all(out_stamps)):
        return as_they_are
    by_stamp = dict(zip(rec_stamps, zip(rec_engine, rec_motor, strict=True), strict=True))
    if not set(by_stamp) <= set(out_stamps):
        return as_they_are
    held = (False, 0.0)
    paired = []
    for stamp in out_stamps:
        held = by_stamp.get(stamp, held)
        paired.append(held)
    return ([on for on, _ in paired], [p_m for _, p_m in paired],
            [stamp in by_stamp for stamp in out_stamps])


def replay(
    setup: DriveSetup,
    recorded: Iterable[tuple[str, Any, int]],
    *,
    tolerance_w: float = MOTOR_POWER_TOLERANCE_W,
) -> Mismatch:
    """Feed recorded inputs to a rebuilt runtime in order and compare its setpoints and fallbacks.

    Answers to a copy of the step before (the same inputs again: a bus's handshake re-sends
    its first step), recorded or replayed, are left out: a bag over DDS holds every copy the
    bus sent, of which the supervisor may have received any number.

    Args:
        setup: the drive setup (from the bag's metadata, possibly with overrides).
        recorded: (topic, message, log time [ns]) in log-time order, inputs and outputs; topic
            names relative or absolute.
        tolerance_w: allowed motor power difference [W].
    """
    runtime = setup.runtime(VirtualClock())
    rec_engine: list[bool] = []
    rec_motor: list[float] = []
    rec_fallbacks = 0
    out_engine: list[bool] = []
    out_motor: list[float] = []
    out_fallbacks = 0
    rec_answers: list[tuple[str, bool]] = []  # (step, fallback) of each recorded answer
    rec_stamps: list[str] = []  # the input stamp of each recorded answer ('' if none)
    out_stamps: list[str] = []
    inputs: set[str] = set()
    for topic, message, t_ns in recorded:
        name = topic.lstrip('/') if topic.lstrip('/') in msgs.TOPIC_TYPES else topic
        if name == 'engine_on':
            rec_engine.append(bool(msgs.field(message, 'data')))
        elif name == 'motor_power':
            rec_motor.append(float(msgs.field(message, 'data')))
        elif name == '/diagnostics':
            d = msgs.diagnostic_values(message)
            if 'motor_power_w' in d:  # an answer with setpoints (not an error, a heartbeat)
                rec_answers.append((d.get('step', ''), d.get('fallback', 'none') != 'none'))
                rec_stamps.append(d.get('input_stamp', ''))
            else:
                rec_fallbacks += d.get('fallback', 'none') != 'none'
        elif name in msgs.TOPIC_TYPES and name != '/clock':
            inputs.add(name)
            now = t_ns * 1e-9
            runtime.offer(name, message, now)
            job, _ = runtime.ready(now)
            repeats = runtime.repeats_answered
            if job is not None:
                answer = runtime.step(job, now)
                if runtime.repeats_answered != repeats:
                    continue  # a copy of the step before, answered as it was (not compared)
                for out_topic, plain in answer:
                    if out_topic == 'engine_on':
                        out_engine.append(bool(plain['data']))
                    elif out_topic == 'motor_power':
                        out_motor.append(float(plain['data']))
                    elif out_topic == '/diagnostics':
                        d = msgs.diagnostic_values(plain)
                        out_fallbacks += d.get('fallback', 'none') != 'none'
                        if 'motor_power_w' in d:  # an answer with setpoints, as recorded ones
                            out_stamps.append(d.get('input_stamp', ''))
    missing = [t for t in msgs.INPUT_TOPICS if t != '/clock' and t not in inputs]
    if missing and rec_engine:  # (a bag without steps at all: the caller says so)
        raise ConfigError(f'the bag holds no {", ".join(missing)} messages: the supervisor '
                          'plans only with every input topic, so there is nothing to replay')
    if len(rec_motor) != len(rec_engine):
        # An output topic missing from the bag would compare nothing and report a match.
        raise ConfigError(f'the bag holds {len(rec_engine)} engine_on and {len(rec_motor)} '
                          'motor_power messages; a replay compares one of each per step')
    # A bus over DDS may re-send its first step (handshake), and each copy that reached the
    # supervisor was answered again, with the step number of the answer before: within a topic
    # DDS keeps the order, so the k-th setpoints belong to the k-th answer.
    first = [k == 0 or not step or step != rec_answers[k - 1][0]
             for k, (step, _) in enumerate(rec_answers)]
    rec_fallbacks += sum(fb for (_, fb), keep in zip(rec_answers, first, strict=True) if keep)
    if len(rec_answers) == len(rec_engine):
        rec_engine = [x for x, keep in zip(rec_engine, first, strict=True) if keep]
        rec_motor = [x for x, keep in zip(rec_motor, first, strict=True) if keep]
        rec_stamps = [x for x, keep in zip(rec_stamps, first, strict=True) if keep]
    rec_engine, rec_motor, answered = _pair_by_stamp(
        rec_stamps, out_stamps if len(out_stamps) == len(out_engine) else [], rec_engine,
        rec_motor)
    unanswered = answered.count(False)
    m = Mismatch(steps_recorded=len(rec_engine) - unanswered, steps_replayed=len(out_engine),
                 fallbacks_recorded=rec_fallbacks, fallbacks_replayed=out_fallbacks,
                 tolerance_w=tolerance_w, steps_unanswered_recorded=unanswered)
    m.fuel_recorded_j, m.final_energy_recorded_frac = _on_the_plant(setup, rec_engine, rec_motor)
    m.fuel_replayed_j, m.final_energy_replayed_frac = _on_the_plant(setup, out_engine, out_motor)
    for k, (a, b) in enumerate(zip(rec_engine, out_engine, strict=False)):
        if not answered[k]:
            continue
        if a != b:
            m.engine_on_differences += 1
            if m.first_difference_step is None:
                m.first_difference_step = k
                m.first_difference = f'engine_on recorded {a}, replayed {b}'
    for k, (p_rec, p_out) in enumerate(zip(rec_motor, out_motor, strict=False)):
        if not answered[k]:
            continue
        diff = abs(p_rec - p_out)
        m.max_motor_power_difference_w = max(m.max_motor_power_difference_w, diff)
        if diff > tolerance_w:
            m.motor_power_differences += 1
            if m.first_difference_step is None or k < m.first_difference_step:
                m.first_difference_step = k
                m.first_difference = (f'motor_power recorded {p_rec:.6g} W, replayed '
                                      f'{p_out:.6g} W')
    return m
