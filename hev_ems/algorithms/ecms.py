"""ECMS, the equivalent consumption minimisation strategy, on the exact (non-relaxed) model.

A causal reference beside TB-LP (Paganelli et al. 2002, IEEE VTC; Onori, Serrao and Rizzoni
2016, "Hybrid Electric Vehicles: Energy Management Strategies", Springer; the paper's
[Nüesch et al., 2014a]): at every step the engine on/off and the motor power minimise the
equivalent fuel power

    P_f + s P_i  (+ k_eps x unmet request, only where the vehicle is too weak)

with the equivalence factor s [J of fuel per J of battery energy], evaluated on the exact model
of one step as a function of the motor power (:class:`hev_ems.powertrain.plant.PlantStep`, shared
with the
dynamic program): P_f and P_i are piecewise affine in P_m, so the minimum lies at a breakpoint
(:meth:`~hev_ems.powertrain.plant.PlantStep.breakpoints_w`); the per-step LP vertices of
:mod:`hev_ems.stepopt` contain the same optimum, which the tests check, with a brute-force
search over P_m as well.

Equivalence factor:

``constant``
    s = ``factor``; :func:`best_constant_factor` finds (non-causally, by bisection) the smallest
    s whose run ends at or above the target.
``adaptive``
    A PI law on the battery-energy error, normalised by the capacity (adaptive ECMS, as in
    Onori et al. 2016):  e_k = (E_ref - E_b[k]) / E_cap [-],
    s_k = s_0 + K_p e_k + K_i Ts sum_{j<=k} e_j, clipped to [min_factor, max_factor], with
    E_ref = E_b,target; K_p [-], K_i [1/s]. The integral is not advanced while s is clipped
    (anti-windup).

Path bounds, causally: an operating point whose next battery energy would leave [E_min, E_max]
is not admitted; the points that land exactly on the bound are added, so the strategy can ride
the bound (charge just up to E_max and brake the rest, or discharge just down to E_min and let
the engine supply the rest). If no point stays inside (the state is already outside), the one
that violates least is taken: the most charging below E_min, the most discharging above E_max.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from hev_ems.errors import ConfigError
from hev_ems.powertrain.model import (
    StepMaps,
    engine_run_steps,
    remaining_hold_steps,
    simulate,
)
from hev_ems.powertrain.plant import PlantStep, StepPoint, check_energies, is_real, plant_values
from hev_ems.problems import DEFAULT_SLACK_PENALTY, objective_j
from hev_ems.results import SLACK_TOLERANCE_J, StrategyResult, realised
from hev_ems.solution import SolveStatus

# --- ECMS ------------------------------------------------------------------------------------

DEFAULT_FACTOR = 3.0
"""s_0 [-]: near the best constant factor of the built-in cycles (2.98-3.07), default car."""


class EcmsMode(enum.Enum):
    """How the equivalence factor is chosen."""

    CONSTANT = 'constant'
    ADAPTIVE = 'adaptive'


MODE_CHOICES = ('best', *(m.value for m in EcmsMode))
"""The modes a caller (CLI, study) picks from: 'best' is the constant factor that
:func:`best_constant_factor` finds (the default), then the :class:`EcmsMode` values."""


@dataclass(frozen=True, kw_only=True, slots=True)
class EcmsOptions:
    """Parameters of ECMS.

    Attributes:
        factor: s (constant) or s_0 (adaptive) [-].
        kp: K_p, change of s per unit of normalised energy error [-].
        ki: K_i, change of s per unit of normalised energy error and second [1/s].
        mode: 'constant' or 'adaptive' (strings are accepted).
        min_factor: lower limit of s [-].
        max_factor: upper limit of s [-].
        slack_penalty: k_eps, price of unmet request, J per J (Eq. 36) [-].
        start_spread_s: an engine start's fuel is charged as a power over this time, in the
            step that starts the engine (start fuel / start_spread_s): a causal strategy cannot
            know how long the engine will run, and charging it all in one step would keep the
            engine off until a bound forces it [s].
    """

    factor: float = DEFAULT_FACTOR
    kp: float = 3.0
    ki: float = 1e-3
    mode: EcmsMode = EcmsMode.ADAPTIVE
    min_factor: float = 0.0
    max_factor: float = 10.0
    slack_penalty: float = DEFAULT_SLACK_PENALTY
    start_spread_s: float = 10.0

    def __post_init__(self) -> None:
        if not (is_real(self.start_spread_s) and 0.0 < self.start_spread_s < math.inf):
            raise ConfigError(f'start_spread_s = {self.start_spread_s} is outside (0, inf)')
        if not isinstance(self.mode, EcmsMode):
            try:
                object.__setattr__(self, 'mode', EcmsMode(self.mode))
            except ValueError as err:
                allowed = [m.value for m in EcmsMode]
                raise ConfigError(f'mode = {self.mode!r} is not one of {allowed}') from err
        for name, low in (('min_factor', 0.0), ('kp', 0.0), ('ki', 0.0)):
            value = getattr(self, name)
            if not (is_real(value) and low <= value < math.inf):
                raise ConfigError(f'{name} = {value} is outside [{low:g}, inf)')
        if not (is_real(self.max_factor) and self.min_factor < self.max_factor < math.inf):
            raise ConfigError(
                f'max_factor = {self.max_factor} is outside ({self.min_factor}, inf)'
            )
        if not (is_real(self.factor) and self.min_factor <= self.factor <= self.max_factor):
            raise ConfigError(
                f'factor = {self.factor} is outside [min_factor, max_factor] = '
                f'[{self.min_factor}, {self.max_factor}]'
            )
        if not (is_real(self.slack_penalty) and 0.0 < self.slack_penalty < math.inf):
            raise ConfigError(f'slack_penalty = {self.slack_penalty} is outside (0, inf)')


@dataclass(frozen=True, kw_only=True, slots=True)
class EcmsDecision:
    """The setpoints of one step and what they do on the exact model.

    Attributes:
        engine_on: engine on/off.
        motor_power_w: P_m setpoint [W].
        engine_power_w: P_e the engine supplies [W].
        fuel_power_w: P_f [W].
        internal_power_w: P_i [W].
        unmet_power_w: request left unmet (only where the vehicle is too weak) [W].
        next_energy_j: E_b after the step [J].
        factor: the equivalence factor used [-].
        bound: 'min' or 'max' when a path bound restricted the choice, else ''.
    """

    engine_on: bool
    motor_power_w: float
    engine_power_w: float
    fuel_power_w: float
    internal_power_w: float
    unmet_power_w: float
    next_energy_j: float
    factor: float
    bound: str


TIE_TOLERANCE = 1e-9
"""Relative difference of equivalent costs below which two operating points tie."""


def _choose(
    cost_w: np.ndarray, internal_w: np.ndarray, next_j: np.ndarray, bounds_j: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the cheapest candidate inside the bounds, else the least violating one.

    Ties go to the lowest P_i (the most energy kept). Returns the column of every row and
    whether a bound excluded a cheaper candidate.
    """
    low_j, high_j = bounds_j
    scale = max(
        1.0,
        abs(low_j) if math.isfinite(low_j) else 0.0,
        abs(high_j) if math.isfinite(high_j) else 0.0,
    )
    violation = np.maximum(low_j - next_j, 0.0) + np.maximum(next_j - high_j, 0.0)
    inside = violation <= 1e-9 * scale
    masked = np.where(inside, cost_w, np.inf)
    best = np.min(masked, axis=1, keepdims=True)
    tied = masked <= best + TIE_TOLERANCE * np.maximum(1.0, np.abs(best))
    choice = np.argmin(np.where(tied, internal_w, np.inf), axis=1)
    fallback = ~np.any(inside, axis=1)
    if np.any(fallback):
        worst = np.argmin(violation + 1e-12 * np.abs(cost_w), axis=1)
        choice = np.where(fallback, worst, choice)
    free = np.min(cost_w, axis=1)
    chosen = np.take_along_axis(cost_w, choice[:, None], axis=1)[:, 0]
    restricted = chosen > free + TIE_TOLERANCE * np.maximum(1.0, np.abs(free))
    return choice, restricted


class EcmsController:
    """Causal ECMS, one step at a time (the online supervisor's ``strategy: ecms``).

    Holds the PI integral; everything else is recomputed from the step's maps.

    Args:
        options: ECMS parameters.
        capacity_j: E_cap, the normalisation of the energy error [J].
        target_energy_j: E_ref [J].
        min_energy_j: E_min (Eq. 20) [J].
        max_energy_j: E_max (Eq. 20) [J].
    """

    def __init__(
        self,
        options: EcmsOptions | None = None,
        *,
        capacity_j: float,
        target_energy_j: float,
        min_energy_j: float = -math.inf,
        max_energy_j: float = math.inf,
    ) -> None:
        if not (is_real(capacity_j) and 0.0 < capacity_j < math.inf):
            raise ConfigError(f'capacity_j = {capacity_j} is outside (0, inf)')
        check_energies(target_energy_j, target_energy_j, min_energy_j, max_energy_j)
        self.options = options if options is not None else EcmsOptions()
        self.capacity_j = float(capacity_j)
        self.target_energy_j = float(target_energy_j)
        self.min_energy_j = float(min_energy_j)
        self.max_energy_j = float(max_energy_j)
        self.integral_s = 0.0
        self.engine_on = False
        self.on_steps = 0  # steps the engine has run since its start

    def reset(self) -> None:
        """Forget the integral of the PI law (and that the engine ran)."""
        self.integral_s = 0.0
        self.engine_on = False
        self.on_steps = 0

    def _factor(self, battery_energy_j: float, time_step_s: float) -> tuple[float, float]:
        """s_k and the integral after step k."""
        opts = self.options
        if opts.mode is EcmsMode.CONSTANT:
            return opts.factor, self.integral_s
        error = (self.target_energy_j - battery_energy_j) / self.capacity_j
        integral = self.integral_s + error * time_step_s
        raw = opts.factor + opts.kp * error + opts.ki * integral
        factor = min(max(raw, opts.min_factor), opts.max_factor)
        if factor != raw:
            integral = self.integral_s  # anti-windup
        return factor, integral

    def factor(self, battery_energy_j: float, time_step_s: float = 1.0) -> float:
        """The equivalence factor the next step would use at this energy (no state change)."""
        return self._factor(battery_energy_j, time_step_s)[0]

    def step(self, maps: StepMaps, battery_energy_j: float, index: int = 0) -> EcmsDecision:
        """Decide step ``index`` of ``maps`` (default: the first step of a horizon)."""
        return self.decide(PlantStep.from_maps(maps.window(index, index + 1)), battery_energy_j)

    def decide(self, plant: PlantStep, battery_energy_j: float) -> EcmsDecision:
        """Decide the first step of ``plant`` and advance the PI integral."""
        row = plant.take(0) if plant.steps > 1 else plant
        energy = float(battery_energy_j)
        factor, integral = self._factor(energy, row.time_step_s)
        motor = _candidates(row, energy, self.min_energy_j, self.max_energy_j)
        # inside a start's minimum on-time the engine keeps running where it can
        held = (remaining_hold_steps(self.on_steps, self.engine_on, row.min_on_steps) > 0
                and bool(row.engine_available[0]))
        point = row.evaluate(motor, keep_on=held)
        cost = point.cost_w(self.options.slack_penalty) + factor * point.internal_power_w
        if row.start_fuel_j > 0.0 and not self.engine_on:
            # a start is paid in the step that makes it, spread over start_spread_s
            spread = max(self.options.start_spread_s, row.time_step_s)
            cost = cost + point.engine_on * (row.start_fuel_j / spread)
        nxt = energy - point.internal_power_w * row.time_step_s
        choice, restricted = _choose(
            cost,
            point.internal_power_w,
            nxt,
            (self.min_energy_j, self.max_energy_j),
        )
        self.integral_s = integral
        c = int(choice[0])
        on = bool(point.engine_on[0, c])
        self.on_steps = engine_run_steps(self.on_steps, self.engine_on, on)
        self.engine_on = on
        bound = ''
        if restricted[0]:
            bound = 'min' if nxt[0, int(np.argmin(cost[0]))] < self.min_energy_j else 'max'
        return EcmsDecision(
            engine_on=bool(point.engine_on[0, c]),
            motor_power_w=float(point.motor_power_w[0, c]),
            engine_power_w=float(point.engine_power_w[0, c]),
            fuel_power_w=float(point.fuel_power_w[0, c]),
            internal_power_w=float(point.internal_power_w[0, c]),
            unmet_power_w=float(point.unmet_power_w[0, c]),
            next_energy_j=float(nxt[0, c]),
            factor=factor,
            bound=bound,
        )


def _candidates(
    plant: PlantStep, energy_j: float | np.ndarray, min_energy_j: float, max_energy_j: float
) -> np.ndarray:
    """Breakpoints and the motor powers that land on E_min and E_max, (N, 7) [W]."""
    ts = plant.time_step_s
    e = np.broadcast_to(np.asarray(energy_j, dtype=float), (plant.steps,))
    lands = [
        plant.motor_power_w((e - bound) / ts) if math.isfinite(bound) else plant.motor_highest_w
        for bound in (min_energy_j, max_energy_j)
    ]
    return np.concatenate((plant.breakpoints_w(), np.stack(lands, axis=1)), axis=1)


def step_minimum(
    plant: PlantStep, factor: float, slack_penalty: float = DEFAULT_SLACK_PENALTY
) -> StepPoint:
    """Every step's minimum of P_f + s P_i (+ k_eps unmet) without path bounds, (N,) fields.

    Ties go to the lowest P_i.
    """
    motor = plant.breakpoints_w()
    point = plant.evaluate(motor)
    cost = point.cost_w(slack_penalty) + factor * point.internal_power_w
    choice, _ = _choose(
        cost,
        point.internal_power_w,
        np.zeros_like(cost),
        (-math.inf, math.inf),
    )
    return plant.evaluate(np.take_along_axis(motor, choice[:, None], axis=1)[:, 0])


def ecms(
    maps: StepMaps,
    *,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float = -math.inf,
    max_energy_j: float = math.inf,
    options: EcmsOptions | None = None,
    capacity_j: float | None = None,
) -> StrategyResult:
    """Run ECMS causally over a cycle on the exact model.

    Args:
        maps: per-step model data.
        initial_energy_j: E_b,0 [J].
        target_energy_j: E_b,target, the reference E_ref of the adaptive law [J].
        min_energy_j: E_min, kept causally [J].
        max_energy_j: E_max, kept causally [J].
        options: ECMS parameters.
        capacity_j: E_cap of the adaptive law [J]; default E_max - E_min.

    Returns:
        ``StrategyResult(method='ecms')``; OPTIMAL when the run met the request, kept the
        bounds and ended at or above the target (as DP's), else INFEASIBLE: a causal run
        that ends short compares with the optimum only with that difference valued. The
        final-energy shortfall, if any, is the terminal slack; ``values['equivalence_factor']``
        holds s_k.

    Raises:
        ConfigError: adaptive mode without a finite capacity, or inconsistent energies.
    """
    opts = options if options is not None else EcmsOptions()
    check_energies(initial_energy_j, target_energy_j, min_energy_j, max_energy_j)
    cap = capacity_j if capacity_j is not None else max_energy_j - min_energy_j
    if not (is_real(cap) and 0.0 < cap < math.inf):
        if opts.mode is EcmsMode.ADAPTIVE:
            raise ConfigError(f'capacity_j = {capacity_j}: adaptive ECMS needs a capacity')
        cap = 1.0
    started = time.perf_counter()
    plant = PlantStep.from_maps(maps)
    controller = EcmsController(
        opts,
        capacity_j=cap,
        target_energy_j=target_energy_j,
        min_energy_j=min_energy_j,
        max_energy_j=max_energy_j,
    )
    motor, on, factor = _run(controller, plant, initial_energy_j)
    traj = simulate(maps, on, motor, initial_energy_j)
    values = plant_values(traj, target_energy_j)
    values['equivalence_factor'] = factor
    # Unmet request and the final-energy shortfall, as DP counts them.
    slack_j = float(np.sum(traj.unmet_power_w) * maps.time_step_s
                    + values['terminal_slack_j'][0])
    energy = traj.battery_energy_j[1:]
    tol = 1e-6 * max(1.0, abs(initial_energy_j))
    kept = bool(np.all(energy >= min_energy_j - tol) and np.all(energy <= max_energy_j + tol))
    result = StrategyResult(
        method='ecms',
        status=SolveStatus.OPTIMAL if kept and slack_j <= SLACK_TOLERANCE_J
        else SolveStatus.INFEASIBLE,
        objective_j=objective_j(values, maps.time_step_s, opts.slack_penalty,
                                start_fuel_j=maps.start_fuel_j),
        values=values,
        time_step_s=maps.time_step_s,
        solve_time_s=time.perf_counter() - started,
        lp_solves=0,
        segments=((0, maps.steps),),
        thresholds=(opts.factor,),
        backend='numpy',
    )
    return realised(
        result,
        maps,
        initial_energy_j=initial_energy_j,
        target_energy_j=target_energy_j,
        min_energy_j=min_energy_j,
        max_energy_j=max_energy_j,
        slack_penalty=opts.slack_penalty,
    )


def _run(
    controller: EcmsController, plant: PlantStep, initial_energy_j: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Motor power, engine on/off and factor of every step, in causal order.

    With a constant factor a step's choice depends on the state only through the bounds, so
    the unbounded choices of all steps are computed at once, and the controller itself decides
    only the steps where those would leave the bounds; the result is the same.
    """
    opts = controller.options
    ts = plant.time_step_s
    n = plant.steps
    motor = np.zeros(n)
    on = np.zeros(n, dtype=bool)
    factor = np.full(n, opts.factor)
    controller.reset()
    fast = (opts.mode is EcmsMode.CONSTANT and plant.start_fuel_j == 0.0
            and plant.min_on_steps <= 1)  # else: state-dependent
    if fast:
        free = step_minimum(plant, opts.factor, opts.slack_penalty)
    low = controller.min_energy_j - 1e-9 * max(1.0, abs(controller.min_energy_j))
    high = controller.max_energy_j + 1e-9 * max(1.0, abs(controller.max_energy_j))
    energy = initial_energy_j
    for k in range(n):
        if fast:
            nxt = energy - float(free.internal_power_w[k]) * ts
            if low <= nxt <= high:
                motor[k], on[k], energy = free.motor_power_w[k], free.engine_on[k], nxt
                continue
        decision = controller.decide(plant.take(k), energy)
        motor[k], on[k], factor[k] = decision.motor_power_w, decision.engine_on, decision.factor
        energy = decision.next_energy_j
    return motor, on, factor


def best_constant_factor(
    maps: StepMaps,
    *,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float = -math.inf,
    max_energy_j: float = math.inf,
    options: EcmsOptions | None = None,
    tolerance: float = 1e-4,
) -> float:
    """The smallest constant s in [min_factor, max_factor] whose run ends at or above the target.

    Bisection on s (non-causal tuning): a larger s prices battery energy higher, so the
    strategy charges more and E_b[N] grows with s (monotone without active bounds, nearly so
    with them).

    Args:
        maps: per-step model data.
        initial_energy_j: E_b,0 [J].
        target_energy_j: E_b,target [J].
        min_energy_j: E_min, kept causally [J].
        max_energy_j: E_max, kept causally [J].
        options: other parameters (mode and factor are overridden).
        tolerance: relative width of the final bracket [-].

    Returns:
        The factor [-]; max_factor if even that misses the target.
    """
    base = options if options is not None else EcmsOptions()

    def final_energy(factor: float) -> float:
        run = ecms(
            maps,
            initial_energy_j=initial_energy_j,
            target_energy_j=target_energy_j,
            min_energy_j=min_energy_j,
            max_energy_j=max_energy_j,
            options=replace(base, mode=EcmsMode.CONSTANT, factor=factor),
        )
        return run.final_energy_j

    margin = 1e-6 * max(1.0, abs(target_energy_j))
    low, high = base.min_factor, base.max_factor
    if final_energy(low) >= target_energy_j - margin:
        return low
    if final_energy(high) < target_energy_j - margin:
        return high
    while high - low > tolerance * high:
        mid = 0.5 * (low + high)
        if final_energy(mid) >= target_energy_j - margin:
            high = mid
        else:
            low = mid
    return high
