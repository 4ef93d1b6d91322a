"""The supervisor node's behaviour without ROS: inputs in, output messages out (plain data).

:class:`SupervisorRuntime` is what the ROS node wraps and what replay drives directly: it
validates and assembles the input messages (:mod:`hev_ems.online.inputs`), runs a supervisor step,
and
builds the messages the node publishes, diagnostics included. Replaying a bag through it without
DDS therefore reproduces the node's outputs.

State reset rules: the runtime forgets its state (the supervisor's previous plan and price
hint, every pending input) when the source of the inputs starts over: the ROS clock jumped
backwards (:meth:`SupervisorRuntime.clock_jumped`, a bag played with ``--loop``, a restarted
simulated bus), or a battery state carries an older stamp than the newest one seen (a restarted
bus on the wall clock). Each reset is counted in the diagnostics with its reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hev_ems import messages as msgs
from hev_ems.errors import HevEmsError
from hev_ems.online.inputs import InputAssembler, Kind
from hev_ems.online.supervisor import Diagnostics, Horizon, StepOutput, Supervisor

_HORIZON_TOPICS = {
    'horizon/velocity': Kind.VELOCITY,
    'horizon/gear': Kind.GEAR,
    'horizon/power_request': Kind.POWER_REQUEST,
}


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class Job:
    """A complete set of inputs, ready to plan."""

    horizon: Horizon
    battery_stamp_s: float
    input_age_s: float
    rejected: dict[str, int] = field(default_factory=dict)
    superseded: int = 0


@dataclass
class SupervisorRuntime:
    """Input assembly, the supervisor, counters and output messages.

    Attributes:
        supervisor: the core supervisor.
        max_input_age_s: staleness limit [s].
        strategy_step: optional replacement of ``supervisor.step`` (the ECMS mode).
    """

    supervisor: Supervisor
    max_input_age_s: float = 2.0
    strategy_step: Callable[[Horizon], StepOutput] | None = None
    steps: int = 0
    fallbacks: int = 0
    deadline_misses: int = 0
    assembler: InputAssembler = field(init=False)
    resets: int = 0
    clock_jumps: int = 0
    sets_replaced: int = 0
    repeats_answered: int = 0
    last_reset: str = ''
    _last_battery_stamp_s: float = field(default=0.0, init=False)
    _newest_stamp_s: float = field(default=-1.0, init=False)
    _rejected_at_last_step: int = field(default=0, init=False)
    _answered: tuple[tuple[bytes, ...], list[tuple[str, dict[str, Any]]]] | None = field(
        default=None, init=False)

    def __post_init__(self) -> None:
        veh = self.supervisor.vehicle
        self.assembler = InputAssembler(
            gear_count=len(veh.gearbox.ratios),
            capacity_j=veh.battery.energy_capacity_j,
            max_input_age_s=self.max_input_age_s,
        )

    def set_max_input_age(self, seconds: float) -> None:
        """Change the staleness limit."""
        self.max_input_age_s = seconds
        self.assembler.max_input_age_s = seconds

    # --- state resets -------------------------------------------------------------------
    def reset(self, reason: str, keep_sent_after_s: float | None = None) -> None:
        """Forget the plan, the price hint and the pending inputs; counted with its reason.

        Args:
            reason: what started over (logged and reported as ``last_reset``).
            keep_sent_after_s: pending pieces sent after this [s] belong to the new source's
                first step and are kept (needs the step window; else all are dropped).
        """
        self.supervisor.reset()
        self.assembler.clear(keep_sent_after_s)
        self._answered = None
        self._newest_stamp_s = -1.0
        self.resets += 1
        self.last_reset = reason

    def continue_counts(self, old: SupervisorRuntime, reason: str) -> None:
        """Carry an earlier runtime's counters over to this one, counted as a reset.

        A change of strategy or vehicle rebuilds the runtime; the ``*_total`` counters of
        ``/diagnostics`` still only ever grow, and the rebuild is a reset with its reason.
        """
        self.steps, self.fallbacks = old.steps, old.fallbacks
        self.deadline_misses, self.sets_replaced = old.deadline_misses, old.sets_replaced
        self.repeats_answered, self.clock_jumps = old.repeats_answered, old.clock_jumps
        self.resets, self.last_reset = old.resets + 1, reason
        self.assembler.rejected.update(old.assembler.rejected)
        self.assembler.accepted.update(old.assembler.accepted)
        self.assembler.superseded.update(old.assembler.superseded)
        self.assembler.incomplete_steps = old.assembler.incomplete_steps

    def clock_jumped(self, from_s: float, to_s: float,
                     keep_sent_after_s: float | None = None) -> str:
        """The ROS clock jumped backwards: count it and reset; returns the line to log."""
        self.clock_jumps += 1
        reason = f'clock jumped back from {from_s:.3f} s to {to_s:.3f} s'
        self.reset(reason, keep_sent_after_s)
        return reason

    # --- inputs ---------------------------------------------------------------------------
    def offer(self, topic: str, message: Any, now_s: float,
              sent_s: float | None = None) -> str | None:
        """Validate an input message (plain or decoded); returns the rejection reason, if any.

        Args:
            topic: the input topic.
            message: the message (plain data or a decoded object).
            now_s: ROS time of arrival [s].
            sent_s: when it was sent (DDS source timestamp) [s], for the step rule.
        """
        if topic in _HORIZON_TOPICS:
            try:
                data = list(msgs.field(message, 'data'))
            except (KeyError, AttributeError, TypeError):
                return self.assembler.reject(_HORIZON_TOPICS[topic], 'no data field')
            return self.assembler.offer_horizon(_HORIZON_TOPICS[topic], data, now_s, sent_s)
        if topic == 'battery_state':
            try:
                stamp = msgs.seconds_of(_as_dict(msgs.field(msgs.field(message, 'header'),
                                                            'stamp')))
                percentage = float(msgs.field(message, 'percentage'))
            except (KeyError, AttributeError, TypeError, ValueError):
                return self.assembler.reject(Kind.BATTERY, 'malformed BatteryState')
            if stamp < self._newest_stamp_s:
                window = self.assembler.sync_window_s
                self.reset(f'battery stamp went back from {self._newest_stamp_s:.3f} s to '
                           f'{stamp:.3f} s', None if sent_s is None else sent_s - window)
            self._newest_stamp_s = max(self._newest_stamp_s, stamp)
            reason = self.assembler.offer_battery(percentage, stamp, now_s, sent_s)
            if reason is None:
                self._last_battery_stamp_s = stamp
            return reason
        return None

    def ready(self, now_s: float) -> tuple[Job | None, list[str]]:
        """A job if the input rule allows a step now (see :mod:`hev_ems.online.inputs`)."""
        age = self.assembler.input_age_s(now_s)
        horizon, notes = self.assembler.ready(now_s)
        if horizon is None:
            return None, notes
        # The counters are copied here, where inputs arrive (under the node's lock), so that the
        # step reads them without racing the next messages.
        return Job(horizon=horizon, battery_stamp_s=self._last_battery_stamp_s, input_age_s=age,
                   rejected=dict(self.assembler.rejected),
                   superseded=sum(self.assembler.superseded.values())), notes

    # --- a step ---------------------------------------------------------------------------
    def step(self, job: Job, stamp_s: float) -> list[tuple[str, dict[str, Any]]]:
        """Plan one step; the messages to publish, in order, stamped ``stamp_s``.

        The same inputs again (the bus's handshake publishes its first step until it hears an
        answer) get the same answer, counted in ``repeats_answered_total``: planning them twice
        would advance the price estimate twice for one step of the drive.
        """
        key = _inputs_key(job)
        if self._answered is not None and self._answered[0] == key:
            self.repeats_answered += 1
            return self._answered[1]
        try:
            out = (self.strategy_step or self.supervisor.step)(job.horizon)
        except HevEmsError as err:
            return [('/diagnostics', msgs.diagnostics(stamp_s, 'error', str(err), {
                'input_stamp': f'{job.battery_stamp_s:.9f}', 'error': str(err),
                'steps_total': self.steps}))]
        d = out.diagnostics
        self.steps += 1
        self.fallbacks += d.fallback != 'none'
        self.deadline_misses += d.deadline_missed
        counts = job.rejected
        rejected = sum(counts.values())
        new_rejects = rejected - self._rejected_at_last_step
        self._rejected_at_last_step = rejected
        degraded = (d.status != 'ok' or d.fallback != 'none' or d.deadline_missed
                    or d.bound_violation_j != 0.0 or new_rejects > 0)
        values: dict[str, Any] = {
            'step': self.steps,
            'input_stamp': f'{job.battery_stamp_s:.9f}',
            'status': d.status,
            'engine_on': out.engine_on,
            'motor_power_w': out.motor_power_w,
            'solve_time_s': d.solve_time_s,
            'time_budget_s': d.time_budget_s,
            'deadline_missed': d.deadline_missed,
            'lp_solves': d.lp_solves,
            'threshold': d.threshold,
            'fallback': d.fallback,
            'input_age_s': job.input_age_s,
            'bound_violation_j': d.bound_violation_j,
            'target_shortfall_j': d.target_shortfall_j,
            'horizon_steps': d.horizon_steps,
            'strategy': self.supervisor.params.strategy,
            'steps_total': self.steps,
            'fallbacks_total': self.fallbacks,
            'deadline_misses_total': self.deadline_misses,
            'rejected_total': rejected,
            'superseded_total': job.superseded,
            # Fault counters once they count something (a fault-free drive's outputs, and so
            # the committed bags, stay as they were).
            **{k: v for k, v in self.counters().items() if v},
            'error': d.error,
            'unmet_future_j': d.unmet_future_j,
            'price': d.price,
            'price_base': d.price_base,
            'price_proportional': d.price_proportional,
            'price_integral': d.price_integral,
            'price_preview': d.price_preview,
        }
        values.update({f'rejected[{k}]': v for k, v in sorted(counts.items())})
        message = d.error or f'{d.status}, fallback {d.fallback}'
        answer = [
            ('engine_on', msgs.boolean(out.engine_on)),
            ('motor_power', msgs.float64(out.motor_power_w)),
            ('plan/battery_energy', msgs.float_array(out.planned_battery_energy_j,
                                                     _plan_label(d))),
            ('/diagnostics', msgs.diagnostics(stamp_s, 'warn' if degraded else 'ok', message,
                                              values)),
        ]
        self._answered = (key, answer)
        return answer


    # --- heartbeat ------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        """The fault counters every diagnostics message carries."""
        return {
            'incomplete_steps_total': self.assembler.incomplete_steps,
            # complete sets dropped, oldest first, from the node's full queue of sets to solve
            'sets_replaced_total': self.sets_replaced,
            'resets_total': self.resets,
            'clock_jumps_total': self.clock_jumps,
            'last_reset': self.last_reset,
            'repeats_answered_total': self.repeats_answered,
        }

    def heartbeat(self, now_s: float, newest_input_age_s: float | None,
                  state: str) -> dict[str, Any]:
        """The periodic /diagnostics message, sent whether or not inputs arrive.

        Level (as diagnostic_updater reports a silent source): 'stale' when no input has
        arrived yet or the newest one is older than ``max_input_age_s``; 'warn' when the node is
        not active (``state`` other than 'active': no setpoints are published); else 'ok'.

        Args:
            now_s: ROS time [s] (the stamp).
            newest_input_age_s: time since the newest input arrived [s], on a clock that runs
                when the inputs stop (the node's steady clock); None if none arrived yet.
            state: the node's lifecycle state label ('active', 'inactive', ...).
        """
        age = math.inf if newest_input_age_s is None else max(newest_input_age_s, 0.0)
        if state != 'active':
            level, message = 'warn', f'{state}: not publishing setpoints'
        elif newest_input_age_s is None:
            level, message = 'stale', 'no input received yet'
        elif age > self.max_input_age_s:
            level, message = 'stale', f'no input for {age:.3g} s'
        else:
            level, message = 'ok', 'inputs arriving'
        values: dict[str, Any] = {
            'heartbeat': True,
            'state': state,
            'newest_input_age_s': age,
            'steps_total': self.steps,
            'fallbacks_total': self.fallbacks,
            'deadline_misses_total': self.deadline_misses,
            'rejected_total': sum(self.assembler.rejected.values()),
            'superseded_total': sum(self.assembler.superseded.values()),
            **self.counters(),
        }
        values.update({f'rejected[{k}]': v for k, v in sorted(self.assembler.rejected.items())})
        return msgs.diagnostics(now_s, level, message, values)


def _inputs_key(job: Job) -> tuple[bytes, ...]:
    """What identifies a step's inputs: the battery state and the three horizons."""
    h = job.horizon
    return (np.float64(job.battery_stamp_s).tobytes(), np.float64(h.battery_energy_j).tobytes(),
            *(np.ascontiguousarray(a, dtype=float).tobytes()
              for a in (h.speed_m_s, h.gear, h.power_request_w)))


def _plan_label(d: Diagnostics) -> str:
    """The plan's dimension label; in the price mode it carries lambda and its parts."""
    if math.isnan(d.price):
        return 'battery_energy_j'
    return (f'battery_energy_j; price {d.price:.9g} = base {d.price_base:.9g} + p '
            f'{d.price_proportional:.9g} + i {d.price_integral:.9g}')


def _as_dict(stamp: Any) -> dict[str, Any]:
    if isinstance(stamp, dict):
        return stamp
    return {'sec': stamp.sec, 'nanosec': stamp.nanosec}

