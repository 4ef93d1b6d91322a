"""The supervisor's ``strategy: ecms``: causal ECMS in place of receding-horizon TB-LP.

Uses only the first step of each horizon. The equivalence factor follows the PI law of
:class:`hev_ems.algorithms.ecms.EcmsController`, with the supervisor's target fraction as the
reference and its battery window as the bounds, so ECMS and TB-LP can be compared on the same
bags and the same bus.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hev_ems.algorithms.ecms import EcmsController
from hev_ems.supervisor import Diagnostics, Horizon, StepOutput, Supervisor


def ecms_step(supervisor: Supervisor) -> Callable[[Horizon], StepOutput]:
    """A replacement of ``supervisor.step`` running ECMS (keeps the PI state across steps)."""
    cap = supervisor.vehicle.battery.energy_capacity_j
    controller: list[EcmsController] = []

    def step(horizon: Horizon) -> StepOutput:
        started = supervisor.clock()
        p = supervisor.params
        low, high = p.min_energy_frac * cap, p.max_energy_frac * cap
        if not controller:
            controller.append(EcmsController(capacity_j=cap, target_energy_j=p.target_frac * cap,
                                             min_energy_j=low, max_energy_j=high))
        ctl = controller[0]
        # Parameters may change at run time: the controller follows them, keeping its integral.
        ctl.target_energy_j, ctl.min_energy_j, ctl.max_energy_j = p.target_frac * cap, low, high
        maps = supervisor.maps(horizon)
        e0 = float(horizon.battery_energy_j)
        d = ctl.step(maps, e0)
        motor = float(np.clip(d.motor_power_w, maps.motor_min_power_w[0],
                              maps.motor_max_power_w[0]))
        on = d.engine_on and bool(maps.engine_available[0])
        violation = e0 - low if e0 < low else (e0 - high if e0 > high else 0.0)
        elapsed = supervisor.clock() - started
        return StepOutput(
            engine_on=on,
            motor_power_w=motor,
            planned_engine_on=np.array([on]),
            planned_motor_power_w=np.array([motor]),
            planned_battery_energy_j=np.array([e0, d.next_energy_j]),
            diagnostics=Diagnostics(
                status='ok', solve_time_s=elapsed, time_budget_s=p.time_budget_s,
                deadline_missed=elapsed > p.time_budget_s, lp_solves=0, threshold=d.factor,
                fallback='none', bound_violation_j=violation, target_shortfall_j=0.0,
                horizon_steps=1,
            ),
        )

    return step
