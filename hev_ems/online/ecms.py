"""The supervisor's ``strategy: ecms``: causal ECMS in place of receding-horizon TB-LP.

Uses only the first step of each horizon. The equivalence factor follows the PI law of
:class:`hev_ems.algorithms.ecms.EcmsController`, with the supervisor's target fraction as the
reference and its battery window as the bounds, so ECMS and TB-LP can be compared on the same
bags and the same bus.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hev_ems.algorithms.ecms import EcmsController, EcmsOptions
from hev_ems.online.supervisor import (
    Diagnostics,
    Horizon,
    StepOutput,
    Supervisor,
    bound_violation_j,
)


def ecms_step(supervisor: Supervisor) -> Callable[[Horizon], StepOutput]:
    """A replacement of ``supervisor.step`` running ECMS (keeps the PI state across steps)."""
    cap = supervisor.vehicle.battery.energy_capacity_j
    controller: list[EcmsController] = []

    def step(horizon: Horizon) -> StepOutput:
        started = supervisor.clock()
        p = supervisor.params
        low, high = p.min_energy_frac * cap, p.max_energy_frac * cap
        if not controller or controller[0].options.slack_penalty != p.k_eps:
            # A new k_eps starts a new controller (the options are frozen); else keep the PI state.
            controller[:] = [EcmsController(EcmsOptions(slack_penalty=p.k_eps), capacity_j=cap,
                                            target_energy_j=p.target_frac * cap,
                                            min_energy_j=low, max_energy_j=high)]
        ctl = controller[0]
        # Parameters may change at run time: the controller follows them, keeping its integral.
        ctl.target_energy_j, ctl.min_energy_j, ctl.max_energy_j = p.target_frac * cap, low, high
        maps = supervisor.maps(horizon)
        e0 = float(horizon.battery_energy_j)
        d = ctl.step(maps, e0)
        motor = float(np.clip(d.motor_power_w, maps.motor_min_power_w[0],
                              maps.motor_max_power_w[0]))
        on = d.engine_on and bool(maps.engine_available[0])
        violation = bound_violation_j(e0, low, high)
        elapsed = supervisor.clock() - started
        return StepOutput(
            engine_on=on,
            motor_power_w=motor,
            planned_engine_on=np.array([on]),
            planned_motor_power_w=np.array([motor]),
            planned_battery_energy_j=np.array([e0, d.next_energy_j]),
            diagnostics=Diagnostics(
                status='ok' if d.unmet_power_w <= 1e-6 else 'infeasible',
                solve_time_s=elapsed, time_budget_s=p.time_budget_s,
                deadline_missed=elapsed > p.time_budget_s, lp_solves=0, threshold=d.factor,
                fallback='none', bound_violation_j=violation, target_shortfall_j=0.0,
                horizon_steps=1,
                error='' if d.unmet_power_w <= 1e-6 else
                f'the request is {d.unmet_power_w:.0f} W beyond the powertrain',
            ),
        )

    return step
