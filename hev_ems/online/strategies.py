"""Which online strategy the supervisor runtime runs: receding-horizon TB-LP or causal ECMS."""

from __future__ import annotations

from hev_ems.online.runtime import SupervisorRuntime
from hev_ems.online.supervisor import Supervisor, SupervisorParams
from hev_ems.powertrain.config import VehicleParams


def make_runtime(
    vehicle: VehicleParams, params: SupervisorParams, max_input_age_s: float = 2.0
) -> SupervisorRuntime:
    """A runtime for ``params.strategy``: 'tblp' or 'ecms'."""
    supervisor = Supervisor(vehicle, params)
    runtime = SupervisorRuntime(supervisor=supervisor, max_input_age_s=max_input_age_s)
    if params.strategy == 'ecms':
        from hev_ems.online.ecms import ecms_step

        runtime.strategy_step = ecms_step(supervisor)
    return runtime
