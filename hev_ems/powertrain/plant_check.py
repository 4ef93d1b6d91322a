"""The plant check: a claimed vehicle trajectory, re-simulated through the exact model.

An LP solution is a point of a relaxation: Eqs. (5), (7), (10), (13) and (16) are inequalities,
so it may hold more battery power than the motor and battery equations give (energy thrown
away) and the engine on a fractional b_e. A result that claims to be a vehicle trajectory
(TB-LP, the MILP, DP, ECMS, an online plan) is therefore realised and checked here:

1. Realise: the decisions (engine on/off, engine power, motor power) are applied to the exact
   model (:func:`~hev_ems.powertrain.model.simulate`). Where the solution draws more internal
   battery power than its motor power needs, the motor power is raised to the one that draws
   exactly that (:meth:`~hev_ems.powertrain.plant.PlantStep.motor_power_w`): a regenerating
   motor recovers less and the brakes take the rest, so the battery follows the solution and
   the request is still met. Nothing else is changed.
2. Check: the realised fuel power, battery power, internal battery power and battery energy
   must reproduce the solution's (:data:`POWER_TOLERANCE_W` per step, :data:`ENERGY_TOLERANCE_J`
   for the energies and the fuel over the cycle), the plant must meet the request wherever the
   solution claims to (up to its slack), and the battery must keep its bounds at every step,
   the last one included, and end at or above (``exact``: at) the target less the reported
   shortfall.

The realised trajectory is what results report; the residuals go into the JSON
(``plant_check``), and a result that fails is flagged (status ``not_realizable``), never
reported as optimal. A relaxation (the relaxed LP) is a bound and is not checked.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from hev_ems.powertrain.model import StepMaps, hold_min_on, simulate
from hev_ems.powertrain.plant import PlantStep, plant_values

POWER_TOLERANCE_W = 1.0
"""Largest accepted power residual of any step [W]."""

ENERGY_TOLERANCE_J = 1.0
"""Largest accepted battery-energy residual (any step) and fuel-energy residual (the cycle) [J]."""

BOUND_TOLERANCE_REL = 1e-6
"""Violations of the battery bounds and of the final condition are accepted up to
:data:`ENERGY_TOLERANCE_J` plus this fraction of the energies' magnitude: the LP solvers'
feasibility tolerance (HiGHS accepts about 1e-7 of the values it works with)."""

ENGINE_ON_LEVEL = 0.5
"""b_e at or above this counts as on (b_e is 0 or 1 in every non-relaxed solution)."""


@dataclass(frozen=True, kw_only=True, slots=True)
class PlantCheck:
    """Residuals of a trajectory against the exact plant model.

    Attributes:
        power_residual_w: largest |difference| of P_f, P_b or P_i of any step [W].
        energy_residual_j: largest |difference| of E_b at any step [J].
        fuel_residual_j: |difference| of the cycle's fuel energy [J].
        unmet_excess_w: largest request the plant leaves unmet beyond the claimed slack [W].
        bound_violation_j: largest violation of [E_min, E_max] at steps 1..N [J].
        final_shortfall_j: how far E_b[N] misses the final condition beyond the reported
            terminal slack [J] (>= 0).
        realised_waste_j: battery energy the solution threw away that the realisation turned
            into less regeneration and more braking [J].
        engine_fraction: whether some step had a fractional b_e (a relaxation, not a plan).
        min_on_shortfall_steps: steps with the engine off inside the minimum on-time of a
            start (:func:`~hev_ems.powertrain.model.hold_min_on`; 0 without one).
        bound_tolerance_j: accepted bound violation and final shortfall [J].
    """

    power_residual_w: float
    energy_residual_j: float
    fuel_residual_j: float
    unmet_excess_w: float
    bound_violation_j: float
    final_shortfall_j: float
    realised_waste_j: float
    engine_fraction: bool = False
    min_on_shortfall_steps: int = 0
    bound_tolerance_j: float = ENERGY_TOLERANCE_J

    @property
    def ok(self) -> bool:
        """Whether the trajectory is one the vehicle can drive, within the tolerances."""
        return (
            not self.engine_fraction
            and self.min_on_shortfall_steps == 0
            and self.power_residual_w <= POWER_TOLERANCE_W
            and self.energy_residual_j <= ENERGY_TOLERANCE_J
            and self.fuel_residual_j <= ENERGY_TOLERANCE_J
            and self.unmet_excess_w <= POWER_TOLERANCE_W
            and self.bound_violation_j <= self.bound_tolerance_j
            and self.final_shortfall_j <= self.bound_tolerance_j
        )

    def reason(self) -> str:
        """What failed, in words ('' when the check passes)."""
        parts = []
        if self.engine_fraction:
            parts.append('the engine is partly on (a relaxation)')
        if self.min_on_shortfall_steps:
            parts.append(f'the engine stops before its minimum on-time '
                         f'({self.min_on_shortfall_steps} steps short)')
        if self.power_residual_w > POWER_TOLERANCE_W:
            parts.append(f'a power differs by {self.power_residual_w:.4g} W from the plant '
                         f'(battery energy thrown away that braking cannot absorb)')
        if self.energy_residual_j > ENERGY_TOLERANCE_J:
            parts.append(f'the battery energy differs by {self.energy_residual_j:.4g} J')
        if self.fuel_residual_j > ENERGY_TOLERANCE_J:
            parts.append(f'the fuel differs by {self.fuel_residual_j:.4g} J')
        if self.unmet_excess_w > POWER_TOLERANCE_W:
            parts.append(f'the plant leaves {self.unmet_excess_w:.4g} W of request unmet')
        if self.bound_violation_j > self.bound_tolerance_j:
            parts.append(f'the battery leaves its bounds by {self.bound_violation_j:.4g} J')
        if self.final_shortfall_j > self.bound_tolerance_j:
            parts.append(
                f'the final energy misses its condition by {self.final_shortfall_j:.4g} J'
            )
        return '; '.join(parts)

    def to_dict(self) -> dict[str, float | bool]:
        """Plain data for JSON (finite floats and flags)."""
        out: dict[str, float | bool] = {k: v for k, v in asdict(self).items()}
        out['ok'] = self.ok
        return out


def has_fractional_engine(engine_on: np.ndarray) -> bool:
    """Whether some step's b_e lies strictly between 0 and 1 (a relaxation, not a schedule)."""
    level = np.asarray(engine_on, dtype=float)
    return bool(np.any((level > 1e-9) & (level < 1.0 - 1e-9)))


def realise(
    maps: StepMaps,
    values: Mapping[str, np.ndarray],
    *,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float = -math.inf,
    max_energy_j: float = math.inf,
    exact_final: bool = False,
    initial_engine_on: bool = False,
    initial_engine_hold_steps: int = 0,
) -> tuple[dict[str, np.ndarray], PlantCheck]:
    """Realise a trajectory on the exact plant and check it (see the module docstring).

    Args:
        maps: per-step model data of the trajectory's steps.
        values: the trajectory keyed like the LP variables (:mod:`hev_ems.problems`).
        initial_energy_j: E_b[0] [J].
        target_energy_j: E_b,target [J].
        min_energy_j: path lower bound on E_b[1..N] [J].
        max_energy_j: path upper bound on E_b[1..N] [J].
        exact_final: the final condition is E_b[N] = target (else >= target).
        initial_engine_on: the engine runs before step 0 (for the minimum on-time).
        initial_engine_hold_steps: steps from step 0 it must still run.

    Returns:
        The realised trajectory (same keys, plus ``brake_power_w``) and the check.
    """
    dt = maps.time_step_s
    on_level = np.asarray(values['engine_on'], dtype=float)
    fractional = has_fractional_engine(on_level)
    engine_on = on_level >= ENGINE_ON_LEVEL
    held = hold_min_on(engine_on, maps.engine_available, maps.min_on_steps, initial_engine_on,
                       initial_engine_hold_steps)
    engine_power = np.asarray(values['engine_power_w'], dtype=float)
    claimed_internal = np.asarray(values['internal_power_w'], dtype=float)
    plant = PlantStep.from_maps(maps)
    motor = np.asarray(values['motor_power_w'], dtype=float)
    drawn = plant.internal_power_w(motor)
    # Energy the solution throws away (P_i above what its motor power draws): less regeneration.
    wasting = claimed_internal > drawn + 1e-9 * (1.0 + np.abs(claimed_internal))
    if np.any(wasting):
        motor = np.where(wasting, np.maximum(motor, plant.motor_power_w(claimed_internal)), motor)
    traj = simulate(maps, engine_on, motor, initial_energy_j, engine_power_w=engine_power)
    out = plant_values(traj, target_energy_j)
    waste = float(np.sum(np.where(wasting, claimed_internal - drawn, 0.0)) * dt)
    # P_b follows the raised motor power where energy was thrown away; P_i must follow the claim.
    battery_diff = np.where(wasting, 0.0, out['battery_power_w'] - values['battery_power_w'])
    power = max(
        _largest(out['fuel_power_w'] - np.asarray(values['fuel_power_w'], dtype=float)),
        _largest(out['internal_power_w'] - claimed_internal),
        _largest(battery_diff),
    )
    claimed_energy = np.asarray(values['battery_energy_j'], dtype=float)
    energy = _largest(out['battery_energy_j'] - claimed_energy)
    fuel = abs(float(np.sum(out['fuel_power_w']) - np.sum(values['fuel_power_w'])) * dt)
    slack = np.asarray(values['slack_power_w'], dtype=float)
    unmet = _largest_positive(out['slack_power_w'] - slack)
    path = out['battery_energy_j'][1:]
    bounds = max(_largest_positive(min_energy_j - path), _largest_positive(path - max_energy_j))
    final = float(out['battery_energy_j'][-1])
    allowed = float(np.asarray(values['terminal_slack_j'])[0])
    gap = target_energy_j - allowed - final  # -inf without a target (a priced final energy)
    if exact_final:
        gap = max(gap, final - target_energy_j)
    magnitude = max(abs(x) for x in (initial_energy_j, target_energy_j, min_energy_j,
                                      max_energy_j, 0.0) if math.isfinite(x))
    check = PlantCheck(
        power_residual_w=power,
        energy_residual_j=energy,
        fuel_residual_j=fuel,
        unmet_excess_w=unmet,
        bound_violation_j=bounds,
        final_shortfall_j=max(gap, 0.0),
        realised_waste_j=waste,
        engine_fraction=fractional,
        min_on_shortfall_steps=int(np.sum(held & ~engine_on)),
        bound_tolerance_j=ENERGY_TOLERANCE_J + BOUND_TOLERANCE_REL * magnitude,
    )
    return out, check


def _largest(diff: np.ndarray) -> float:
    return float(np.max(np.abs(diff), initial=0.0))


def _largest_positive(diff: np.ndarray | float) -> float:
    return float(np.max(np.asarray(diff, dtype=float), initial=0.0))
