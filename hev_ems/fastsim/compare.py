"""FASTSim's own drive against hev_ems's strategies on the imported vehicle (no fastsim import).

Both models drive the same cycle on the same chassis. hev_ems's strategies start and end at
FASTSim's SOC (mapped into the usable window), so every strategy has FASTSim's net battery
energy change. Each strategy's engine trajectory is also re-costed on FASTSim's own engine
efficiency curve, which shows how much of a saving the engine's fit explains. The imported
engine keeps FASTSim's controller's minimum on-time unless asked otherwise, so the optimum obeys
the rule FASTSim's own drive obeys.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from hev_ems.fastsim import adapter
from hev_ems.fastsim.fits import FitRule
from hev_ems.fastsim.vehicle import ImportedVehicle, import_vehicle
from hev_ems.powertrain.cycles import Cycle, load_cycle
from hev_ems.powertrain.model import StepMaps, check_drivable, step_maps
from hev_ems.powertrain.scenario import BatteryWindow
from hev_ems.report import fuel_l_per_100km
from hev_ems.results import StrategyResult, energy_price, fuel_at_target_j
from hev_ems.units import M_PER_KM

METHODS = ('milp', 'tblp', 'dp', 'ecms')


@dataclass(frozen=True, kw_only=True, slots=True)
class Row:
    """One line of the comparison.

    Attributes:
        label: 'fastsim' or the method.
        fuel_j: fuel energy [J] (the model's own).
        fuel_l_per_100km: the same per distance [l/100 km].
        at_target_l_per_100km: the fuel had the run ended exactly at FASTSim's final battery
            energy, the difference valued at TB-LP's battery-energy price [l/100 km] (nan
            without a TB-LP run); the saving uses it.
        recost_l_per_100km: the engine trajectory's fuel on FASTSim's engine curve [l/100 km].
        engine_starts: off-to-on transitions.
        battery_change_j: final minus initial stored energy [J].
        saving: 1 - fuel / FASTSim's fuel [-] (0 for FASTSim itself).
        solve_time_s: wall time [s] (nan for FASTSim).
        status: the solve status.
    """

    label: str
    fuel_j: float
    fuel_l_per_100km: float
    at_target_l_per_100km: float
    recost_l_per_100km: float
    engine_starts: int
    battery_change_j: float
    saving: float
    solve_time_s: float
    status: str


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class Comparison:
    """Everything ``hev-ems fastsim-compare`` prints and plots."""

    vehicle: ImportedVehicle
    cycle: Cycle
    maps: StepMaps
    window: BatteryWindow
    drive: adapter.FastsimDrive
    tractive_j_per_km: float
    fastsim_tractive_j_per_km: float
    rows: tuple[Row, ...]
    results: dict[str, StrategyResult]

    @property
    def tractive_rel_diff(self) -> float:
        """(ours - FASTSim's) / FASTSim's tractive energy per km [-]."""
        return self.tractive_j_per_km / self.fastsim_tractive_j_per_km - 1.0


def comparison_cycle(spec: str, time_step_s: float | None = None) -> Cycle:
    """udds, hwfet (FASTSim's own; also as fastsim:NAME) or a CSV file."""
    key = spec.strip().lower().removeprefix('fastsim:')
    if key in adapter.cycle_names():
        return adapter.load_cycle(key)
    return load_cycle(spec, time_step_s)


def tractive_j_per_km(maps: StepMaps, distance_m: float) -> float:
    """Energy delivered to the wheels per km, sum max(P_req, 0) Ts / distance [J/km]."""
    return float(np.sum(np.maximum(maps.power_request_w, 0.0)) * maps.time_step_s) / (
        distance_m / M_PER_KM
    )


def compare(
    vehicle_spec: str,
    cycle: Cycle,
    run: Callable[[str, ImportedVehicle, Cycle, StepMaps, BatteryWindow], StrategyResult],
    methods: Sequence[str] = METHODS,
    rule: FitRule = FitRule.HULL,
    segments: int | None = None,
    min_on_time_s: float | None = None,
) -> Comparison:
    """Drive ``cycle`` with FASTSim and with each of ``methods`` on the imported vehicle.

    Args:
        vehicle_spec: a FASTSim vehicle name (or part of it) or FASTSim YAML file.
        cycle: the cycle both models drive.
        run: solves one method on (vehicle, cycle, maps, window).
        methods: hev_ems methods to run.
        rule: the fit rule of the import.
        segments: most segments per map (None: the rule's default, see
            :func:`~hev_ems.fastsim.vehicle.import_vehicle`).
        min_on_time_s: the engine's minimum on-time [s] (None: FASTSim's controller's; 0:
            none).

    Raises:
        HevEmsError: the import, FASTSim's drive or a solve fails.
    """
    imported = import_vehicle(
        adapter.vehicle_data(vehicle_spec),
        air_density_kg_m3=adapter.air_density_kg_m3(),
        rule=rule,
        segments=segments,
        min_on_time_s=min_on_time_s,
    )
    drive = adapter.simulate(vehicle_spec, cycle)
    params = imported.params
    maps = step_maps(params, cycle)
    check_drivable(maps)
    window = BatteryWindow(
        start_frac=imported.frac_of_soc(drive.soc_initial),
        target_frac=imported.frac_of_soc(drive.soc_final),
    )
    distance = cycle.distance_m
    ref_fuel = drive.fuel_j
    dt = cycle.time_step_s
    rows = [
        Row(
            label='fastsim',
            fuel_j=ref_fuel,
            fuel_l_per_100km=fuel_l_per_100km(ref_fuel, params, distance),
            at_target_l_per_100km=fuel_l_per_100km(ref_fuel, params, distance),
            recost_l_per_100km=fuel_l_per_100km(
                imported.recost_fuel_j(drive.engine_power_w[1:], dt), params, distance
            ),
            engine_starts=drive.engine_starts,
            battery_change_j=drive.battery_change_j,
            saving=0.0,
            solve_time_s=math.nan,
            status='ok' if drive.trace_met else 'trace missed',
        )
    ]
    results = {method: run(method, imported, cycle, maps, window) for method in methods}
    tblp_run = results.get('tblp')
    price = energy_price(tblp_run.thresholds) if tblp_run is not None else math.nan
    target_j = window.target * params.battery.energy_capacity_j
    for method, result in results.items():
        fuel = result.fuel_j
        at_target = fuel_at_target_j(fuel, result.final_energy_j, target_j, price)
        change = (
            result.final_energy_j - float(result.values['battery_energy_j'][0])
            if result.has_solution
            else math.nan
        )
        recost = (
            imported.recost_fuel_j(np.asarray(result.values['engine_power_w']), dt)
            if result.has_solution
            else math.nan
        )
        rows.append(
            Row(
                label=method,
                fuel_j=fuel,
                fuel_l_per_100km=fuel_l_per_100km(fuel, params, distance),
                at_target_l_per_100km=fuel_l_per_100km(at_target, params, distance),
                recost_l_per_100km=fuel_l_per_100km(recost, params, distance),
                engine_starts=result.engine_starts if result.has_solution else 0,
                battery_change_j=change,
                saving=1.0 - (fuel if math.isnan(at_target) else at_target) / ref_fuel,
                solve_time_s=result.solve_time_s,
                status=result.status.value,
            )
        )
    return Comparison(
        vehicle=imported,
        cycle=cycle,
        maps=maps,
        window=window,
        drive=drive,
        tractive_j_per_km=tractive_j_per_km(maps, distance),
        fastsim_tractive_j_per_km=drive.tractive_positive_j / (drive.distance_m / M_PER_KM),
        rows=tuple(rows),
        results=results,
    )
