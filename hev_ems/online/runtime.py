"""The supervisor node's behaviour without ROS: inputs in, output messages out (plain data).

:class:`SupervisorRuntime` is what the ROS node wraps and what replay drives directly: it
validates and assembles the input messages (:mod:`hev_ems.online.inputs`), runs a supervisor step,
and
builds the messages the node publishes, diagnostics included. Replaying a bag through it without
DDS therefore reproduces the node's outputs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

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
    _last_battery_stamp_s: float = field(default=0.0, init=False)
    _rejected_at_last_step: int = field(default=0, init=False)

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

    # --- inputs ---------------------------------------------------------------------------
    def offer(self, topic: str, message: Any, now_s: float) -> str | None:
        """Validate an input message (plain or decoded); returns the rejection reason, if any."""
        if topic in _HORIZON_TOPICS:
            try:
                data = list(msgs.field(message, 'data'))
            except (KeyError, AttributeError, TypeError):
                return self.assembler.reject(_HORIZON_TOPICS[topic], 'no data field')
            return self.assembler.offer_horizon(_HORIZON_TOPICS[topic], data, now_s)
        if topic == 'battery_state':
            try:
                stamp = msgs.seconds_of(_as_dict(msgs.field(msgs.field(message, 'header'),
                                                            'stamp')))
                percentage = float(msgs.field(message, 'percentage'))
            except (KeyError, AttributeError, TypeError, ValueError):
                return self.assembler.reject(Kind.BATTERY, 'malformed BatteryState')
            reason = self.assembler.offer_battery(percentage, stamp, now_s)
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
        """Plan one step; the messages to publish, in order, stamped ``stamp_s``."""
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
        return [
            ('engine_on', msgs.boolean(out.engine_on)),
            ('motor_power', msgs.float64(out.motor_power_w)),
            ('plan/battery_energy', msgs.float_array(out.planned_battery_energy_j,
                                                     _plan_label(d))),
            ('/diagnostics', msgs.diagnostics(stamp_s, 'warn' if degraded else 'ok', message,
                                              values)),
        ]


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

