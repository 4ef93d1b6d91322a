"""Receding-horizon TB-LP supervisor (pure core, no ROS).

At every control step the supervisor receives the predicted horizon (speed, gear and power
request at the wheels, H samples at Ts) and the measured battery energy, runs TB-LP over the
horizon within a time budget, and returns the first step's engine on/off and motor power
setpoints, the planned trajectories and diagnostics.

Time budget
    Enforced here, not by trusting the solver: TB-LP gets a deadline and starts no LP once the
    remaining time is below the longest LP seen so far in this run; it is anytime and returns
    the best feasible plan found by then. Without any feasible plan, the fallbacks are, in this
    order: the previous plan shifted by one step (if it still covers the horizon's first step);
    then the rule "engine on whenever the motor alone cannot meet the request". Either way the
    setpoints are clipped to the actuator limits of the current step.

Soft bounds
    A measured battery energy outside [E_min, E_max] relaxes the violated path bound for that
    solve: above E_max to the measurement (the LP may always dissipate energy, Eq. 13), below
    E_min to the measurement minus what the auxiliaries alone draw over the horizon (standing in
    gear 0, nothing can charge). So the plan moves out no further than it must, and the
    final-energy target pulls it back; a final target the horizon cannot reach is met as closely
    as possible, the shortfall priced with the terminal slack weight k_T = k_eps / 10 (J of
    objective per J of shortfall; Eq. 36 prices unmet request at k_eps). Both are reported in
    the diagnostics.

Terminal condition
    ``price`` (the default): no target; the horizon's final energy is valued at the online
    battery-energy price lambda (:mod:`hev_ems.online.price`): minimise sum P_f Ts - lambda E_N
    plus the slack terms, the path bounds still hard. With the price right, each step decides
    as the offline optimum would, however short the preview.
    ``fixed``: E_b,target = target_frac x capacity at the end of every horizon.
    ``reference``: the target follows a reference: E_ref + (E_meas - E_ref) exp(-H Ts / tau),
    i.e. the plan closes the gap to the reference E_ref = target_frac x capacity with the time
    constant ``reference_time_constant_s``.

Unmet request
    A plan that leaves request unmet beyond its first step (a noisy preview may predict more
    than the powertrain can deliver) is kept: that part is priced at k_eps in the LPs (Eq. 36)
    and reported as ``unmet_future_j``. Only a plan that cannot meet the first step, the one
    commanded now, falls back.
"""

from __future__ import annotations

import enum
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from hev_ems.algorithms.tblp import THRESHOLD_TOL_RANGE, TblpOptions, ThresholdRule, tblp
from hev_ems.backends import Backend, BackendName, make_backend
from hev_ems.errors import ConfigError, CycleError, HevEmsError
from hev_ems.online.price import PriceEstimate, PriceEstimator
from hev_ems.powertrain.config import VehicleParams, float_from_text
from hev_ems.powertrain.model import (
    StepMaps,
    engine_run_steps,
    maps_from_signals,
    remaining_hold_steps,
    required_input_w,
    simulate,
    transmitted_w,
)
from hev_ems.powertrain.plant import is_real
from hev_ems.powertrain.plant_check import POWER_TOLERANCE_W
from hev_ems.problems import (
    DEFAULT_SLACK_PENALTY,
    MAX_SLACK_PENALTY,
    MIN_SLACK_PENALTY,
    TERMINAL_SLACK_WEIGHT,
    relaxed,
)
from hev_ems.results import SLACK_TOLERANCE_J, StrategyResult
from hev_ems.solution import SolveStatus


class TargetMode(enum.Enum):
    """How the horizon's final battery energy is chosen."""

    PRICE = 'price'
    FIXED = 'fixed'
    REFERENCE = 'reference'


class Fallback(enum.Enum):
    """Where the setpoints came from."""

    NONE = 'none'
    SHIFTED_PLAN = 'shifted_plan'
    RULE = 'rule'


MAX_HORIZON_STEPS = 3600

DEFAULT_PRICE = 3.0
"""lambda_0 [J of fuel per J of battery energy]: the multiplier of the charge-sustaining
condition of the offline optimum of NEDC (default car, window [0.2, 0.8], start = end = 0.5):
a constant price lambda makes every step choose as the MILP with the final energy that lambda
reaches, and on NEDC lambda = 3.00 ends at 0.42, 3.05 at 0.59 (the cruise steps switch there),
so lambda* lies in [3.00, 3.05]. The best constant ECMS factors of the built-in cycles are
2.98-3.07 (:data:`hev_ems.algorithms.ecms.DEFAULT_FACTOR`), the same quantity."""
STRATEGIES = ('tblp', 'ecms')

RANGES: dict[str, tuple[float, float]] = {
    'horizon_steps': (1, MAX_HORIZON_STEPS),
    'time_step_s': (0.01, 60.0),
    'threshold_tol': THRESHOLD_TOL_RANGE,
    'time_budget_s': (0.001, 60.0),
    'min_energy_frac': (0.0, 1.0),
    'max_energy_frac': (0.0, 1.0),
    'target_frac': (0.0, 1.0),
    'reference_time_constant_s': (1.0, 1e9),
    'k_eps': (MIN_SLACK_PENALTY, MAX_SLACK_PENALTY),
    'price_default': (0.0, 10.0),
    'price_gain_p': (0.0, 100.0),
    'price_gain_i': (0.0, 1.0),
    'price_gain_cubic': (0.0, 1e5),
    'price_time_constant_s': (1.0, 1e9),
    'price_preview_weight': (0.0, 1.0),
    'price_preview_time_s': (0.0, 1e6),
    'price_kinetic_weight': (0.0, 1.0),
    'price_end_credit': (0.0, 1.0),
}
"""Allowed range of each numeric parameter (integer bounds: an integer parameter); the ROS node
builds its parameter descriptors from this table."""

CHOICES: dict[str, tuple[str, ...]] = {
    'threshold_rule': tuple(r.value for r in ThresholdRule),
    'target_mode': tuple(m.value for m in TargetMode),
    'backend': tuple(b.value for b in BackendName),
    'strategy': STRATEGIES,
}
"""Allowed values of each string parameter."""


@dataclass(frozen=True, kw_only=True, slots=True)
class SupervisorParams:
    """Parameters of the receding-horizon supervisor (the node maps ROS parameters onto these).

    Attributes:
        horizon_steps: H, steps planned ahead (a longer received horizon is cut to H) [-].
        time_step_s: Ts of the horizon [s].
        threshold_tol: TB-LP bisection tolerance [-].
        threshold_rule: 'price' or 'paper'.
        time_budget_s: wall time allowed per step [s].
        min_energy_frac: E_b,min as a fraction of the capacity [-].
        max_energy_frac: E_b,max as a fraction of the capacity [-].
        target_mode: 'price', 'fixed' or 'reference'.
        target_frac: target (fixed) or reference (reference and price modes) fraction [-].
        reference_time_constant_s: tau of the reference mode [s].
        price_default: lambda_0, the price mode's starting price [J fuel / J battery].
        price_gain_p: K_p of the price estimate, per unit of energy-fraction error [-].
        price_gain_i: K_i of the price estimate [1/s].
        price_gain_cubic: K_3 of the price estimate, on the cube of the error [-].
        price_time_constant_s: tau of the filter of the preview price [s].
        price_preview_weight: w, weight of the preview price in the base price for a preview
            of unbounded length [-].
        price_preview_time_s: T_w: a preview of T = n Ts seconds weighs
            w T^4 / (T^4 + T_w^4), so a short preview's price hardly counts (0: always w) [s].
        price_kinetic_weight: share of the kinetic energy the price mode expects back by
            regenerative braking; its reference is lowered by that much [-].
        price_end_credit: price mode with a start cost: credit of a run that pays up to the
            end of a full-length horizon, as the share of its gain counted again beyond the
            end, at most one start (:func:`hev_ems.algorithms.priced.two_state_runs`; 0: none;
            no effect without a start cost) [-].
        k_eps: slack penalty of Eq. (36) [-].
        backend: 'fast' or 'highs'.
        strategy: 'tblp' (receding-horizon TB-LP) or 'ecms' (causal ECMS with a PI-adapted
            equivalence factor, for comparison; uses the first step of the horizon only).
    """

    horizon_steps: int = 120
    time_step_s: float = 1.0
    threshold_tol: float = 1e-3
    threshold_rule: str = 'price'
    time_budget_s: float = 0.1
    min_energy_frac: float = 0.2
    max_energy_frac: float = 0.8
    target_mode: str = 'price'
    target_frac: float = 0.5
    reference_time_constant_s: float = 600.0
    price_default: float = DEFAULT_PRICE
    price_gain_p: float = 1.0
    price_gain_i: float = 0.003
    price_gain_cubic: float = 0.0
    price_time_constant_s: float = 600.0
    price_preview_weight: float = 1.0
    price_preview_time_s: float = 120.0
    price_kinetic_weight: float = 0.5
    price_end_credit: float = 1.0
    k_eps: float = DEFAULT_SLACK_PENALTY
    backend: str = 'fast'
    strategy: str = 'tblp'

    def __post_init__(self) -> None:
        for name, (low, high) in RANGES.items():
            value = getattr(self, name)
            integer = isinstance(low, int)
            if isinstance(value, bool) or not (
                    isinstance(value, int) if integer else is_real(value)):
                raise ConfigError(f'{name} = {value!r} is not '
                                  f'{"an integer" if integer else "a number"}')
            if not (math.isfinite(value) and low <= value <= high):
                raise ConfigError(f'{name} = {value} is outside [{low:g}, {high:g}]')
        for name, choices in CHOICES.items():
            if getattr(self, name) not in choices:
                raise ConfigError(f'{name} = {getattr(self, name)!r}; allowed: '
                                  f'{", ".join(choices)}')
        if not self.min_energy_frac < self.max_energy_frac:
            raise ConfigError(f'max_energy_frac = {self.max_energy_frac} is not above '
                              f'min_energy_frac = {self.min_energy_frac}')
        if not self.min_energy_frac <= self.target_frac <= self.max_energy_frac:
            raise ConfigError(f'target_frac = {self.target_frac} is outside [min_energy_frac, '
                              f'max_energy_frac] = [{self.min_energy_frac}, '
                              f'{self.max_energy_frac}]')

    def with_changes(self, **changes: object) -> SupervisorParams:
        """A validated copy with some fields changed.

        Raises:
            ConfigError: a field is unknown or a value out of range.
        """
        unknown = sorted(set(changes) - set(self.__dataclass_fields__))  # type: ignore[attr-defined]
        if unknown:
            raise ConfigError(f'unknown supervisor parameter(s) {unknown}')
        return replace(self, **changes)  # type: ignore[arg-type]


INTEGER_TEXT = re.compile(r'\s*[+-]?[0-9]+\s*')
"""An integer as written on a command line: digits and a sign, not 1e2, 1.0 or 1_0."""


def parameter_from_text(name: str, text: str) -> object:
    """A value of the field ``name`` written as text (``--set``, ``--axis``), typed as the field.

    Integers take digits and a sign only; numbers must be finite and written without '_'
    (``float`` reads '1_0' as 10); booleans are true or false.

    Raises:
        ConfigError: the text is not of the field's type; the message gives the reason only
            (the caller names the option).
    """
    kind = str(SupervisorParams.__dataclass_fields__[name].type)  # type: ignore[attr-defined]
    if kind == 'int':
        if not INTEGER_TEXT.fullmatch(text):
            raise ConfigError(f'{text!r} is not an integer')
        return int(text)
    if kind == 'float':
        try:
            value = float_from_text(text)
        except ValueError as err:
            raise ConfigError(f'{text!r} is not a number') from err
        if not math.isfinite(value):
            raise ConfigError(f'{text!r} is not a finite number')
        return value
    if kind == 'bool':
        if text.lower() not in ('true', 'false'):
            raise ConfigError(f'{text!r} is not true or false')
        return text.lower() == 'true'
    return text


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class Horizon:
    """One control step's inputs.

    Attributes:
        speed_m_s: predicted speed of each step [m/s] (H values).
        gear: predicted gear of each step (0: disengaged) [-].
        power_request_w: predicted power request at the wheels [W].
        battery_energy_j: measured battery energy [J].
    """

    speed_m_s: np.ndarray
    gear: np.ndarray
    power_request_w: np.ndarray
    battery_energy_j: float


@dataclass(frozen=True, kw_only=True, slots=True)
class Diagnostics:
    """What one step did.

    Attributes:
        status: 'ok', 'time_limit' (budget cut the search short), 'infeasible' (plan needs
            slack), 'fallback'.
        solve_time_s: wall time of the step [s].
        time_budget_s: the budget [s].
        deadline_missed: solve_time_s > time_budget_s.
        lp_solves: LPs solved.
        threshold: TB-LP's threshold of the first MPBVP part (price or b_th).
        fallback: 'none', 'shifted_plan' or 'rule'.
        bound_violation_j: how far the measured energy lies outside [E_min, E_max] [J]
            (negative below, positive above, 0 inside).
        target_shortfall_j: how far the plan ends below its target [J].
        horizon_steps: steps actually planned.
        error: the reason of a failed solve ('' if none).
        unmet_future_j: request the plan leaves unmet beyond its first step [J].
        price: lambda of the price mode (nan in the other modes) [-].
        price_base, price_proportional, price_integral, price_preview: its parts [-].
    """

    status: str
    solve_time_s: float
    time_budget_s: float
    deadline_missed: bool
    lp_solves: int
    threshold: float
    fallback: str
    bound_violation_j: float
    target_shortfall_j: float
    horizon_steps: int
    error: str = ''
    unmet_future_j: float = 0.0
    price: float = math.nan
    price_base: float = math.nan
    price_proportional: float = math.nan
    price_integral: float = math.nan
    price_preview: float = math.nan


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class StepOutput:
    """Setpoints of the first step, the plan, and diagnostics.

    Attributes:
        engine_on: engine on/off for the first step.
        motor_power_w: motor mechanical power for the first step [W].
        planned_engine_on: engine schedule over the horizon.
        planned_motor_power_w: motor power over the horizon [W].
        planned_battery_energy_j: battery energy over the horizon, H+1 values [J].
        diagnostics: what the step did.
    """

    engine_on: bool
    motor_power_w: float
    planned_engine_on: np.ndarray
    planned_motor_power_w: np.ndarray
    planned_battery_energy_j: np.ndarray
    diagnostics: Diagnostics


Solver = Callable[..., StrategyResult]
"""Signature of :func:`hev_ems.algorithms.tblp.tblp`; injectable for tests."""


@dataclass
class _Plan:
    engine_on: np.ndarray
    motor_power_w: np.ndarray
    battery_energy_j: np.ndarray


@dataclass
class Supervisor:
    """Receding-horizon TB-LP.

    Attributes:
        vehicle: the vehicle model.
        params: supervisor parameters.
        solver: TB-LP (or a stand-in with the same signature, for tests).
        clock: wall clock used for the budget (``time.perf_counter``).
    """

    vehicle: VehicleParams
    params: SupervisorParams = field(default_factory=SupervisorParams)
    solver: Solver = tblp
    clock: Callable[[], float] = time.perf_counter
    _backend: Backend | None = field(default=None, repr=False)
    _previous: _Plan | None = field(default=None, repr=False)
    _price_hint: float | None = field(default=None, repr=False)
    _longest_lp_s: float = field(default=0.0, repr=False)
    _estimator: PriceEstimator = field(default_factory=PriceEstimator, repr=False)
    _engine_on: bool = field(default=False, repr=False)
    _engine_on_steps: int = field(default=0, repr=False)  # steps run since its start

    def set_params(self, params: SupervisorParams) -> None:
        """Apply new parameters from the next step on."""
        if params.backend != self.params.backend:
            self._backend = None
        if params.threshold_rule != self.params.threshold_rule:
            self._price_hint = None
        self.params = params

    def reset(self) -> None:
        """Forget the plan, the price hint, the online price's state and the engine state.

        Called when the vehicle or the clock started over (bus restart, clock jump).
        """
        self._previous = None
        self._price_hint = None
        self._estimator.reset()
        self._engine_on = False
        self._engine_on_steps = 0

    @property
    def backend(self) -> Backend:
        """The LP backend (created on first use)."""
        if self._backend is None:
            self._backend = make_backend(self.params.backend)
        return self._backend

    def maps(self, horizon: Horizon) -> StepMaps:
        """Per-step model data of a horizon (cut to ``horizon_steps``).

        Raises:
            CycleError: arrays of unequal length, empty or not finite, or an unknown gear.
        """
        arrays = {name: np.asarray(getattr(horizon, name), dtype=float)
                  for name in ('speed_m_s', 'gear', 'power_request_w')}
        sizes = {a.size for a in arrays.values()}
        if len(sizes) != 1 or 0 in sizes or any(a.ndim != 1 for a in arrays.values()):
            raise CycleError('the horizon arrays must be 1-D, non-empty and of equal length, got '
                             + ', '.join(f'{k} {a.shape}' for k, a in arrays.items()))
        for name, a in arrays.items():
            if not np.isfinite(a).all():
                raise CycleError(f'the horizon {name} holds non-finite values')
        if not math.isfinite(horizon.battery_energy_j):
            raise CycleError(f'battery_energy_j = {horizon.battery_energy_j} is not finite')
        h = min(self.params.horizon_steps, int(np.size(horizon.speed_m_s)))
        return maps_from_signals(
            self.vehicle,
            time_step_s=self.params.time_step_s,
            speed_m_s=np.asarray(horizon.speed_m_s, dtype=float)[:h],
            gear=np.asarray(horizon.gear)[:h],
            power_request_w=np.asarray(horizon.power_request_w, dtype=float)[:h],
        )

    def target_energy_j(self, measured_j: float, steps: int) -> float:
        """The horizon's final battery energy [J]."""
        p = self.params
        cap = self.vehicle.battery.energy_capacity_j
        ref = p.target_frac * cap
        if p.target_mode == TargetMode.FIXED.value:
            return ref
        decay = math.exp(-steps * p.time_step_s / p.reference_time_constant_s)
        low, high = p.min_energy_frac * cap, p.max_energy_frac * cap
        return float(np.clip(ref + (measured_j - ref) * decay, low, high))

    def step(self, horizon: Horizon) -> StepOutput:
        """Plan over the horizon and return the first step's setpoints.

        Never raises on a bad plan: solver failures become fallbacks, reported in the
        diagnostics. Raises only for inputs that cannot describe a horizon.

        Raises:
            HevEmsError: empty or inconsistent horizon arrays, non-finite values, unknown gears.
        """
        started = self.clock()
        p = self.params
        maps = self.maps(horizon)
        n = maps.steps
        if n < 1:
            raise HevEmsError('the horizon is empty')
        cap = self.vehicle.battery.energy_capacity_j
        e0 = float(horizon.battery_energy_j)
        low, high = p.min_energy_frac * cap, p.max_energy_frac * cap
        violation = bound_violation_j(e0, low, high)
        target = self.target_energy_j(e0, n)
        aux = self.vehicle.battery.auxiliary_power_w
        drain = aux / maps.discharge_efficiency * n * p.time_step_s
        path_low = min(low, e0 - drain) if e0 < low else low
        path_high = max(high, e0)
        options = TblpOptions(
            threshold_tol=p.threshold_tol,
            rule=ThresholdRule(p.threshold_rule),
            slack_penalty=p.k_eps,
        )
        estimate = self._price(maps, e0) if p.target_mode == TargetMode.PRICE.value else None
        priced = {} if estimate is None else {'terminal_price': estimate.price}
        # Leave room for one more LP: the deadline is when the last one may start.
        deadline = started + p.time_budget_s - self._longest_lp_s
        result: StrategyResult | None = None
        error = ''
        # With a start cost the plan knows whether the engine runs now (a start after an off
        # step costs, keeping it on does not); with a minimum on-time also how long it must
        # still run.
        hold = self._hold_steps(maps)
        starts: dict[str, object] = {}
        if self.vehicle.engine.start_fuel_j > 0.0 or maps.min_on_steps > 1:
            starts = {'initial_engine_on': self._engine_on}
        if hold:
            starts['initial_engine_hold_steps'] = hold
        # A full-length horizon is cut by the planner, not by the trip: an engine running at
        # its end may run on without a start (a shorter one shows the trip's end: no credit).
        if (estimate is not None and self.vehicle.engine.start_fuel_j > 0.0
                and p.price_end_credit > 0.0 and n >= p.horizon_steps):
            starts['end_credit'] = p.price_end_credit
        try:
            result = self.solver(
                maps,
                self.backend,
                initial_energy_j=e0,
                target_energy_j=target,
                min_energy_j=path_low,
                max_energy_j=path_high,
                options=options,
                deadline=deadline,
                price_hint=self._price_hint,
                clock=self.clock,
                **priced,
                **starts,
            )
        except HevEmsError as err:
            error = str(err)
        # A decaying peak: one slow outlier does not shrink every later budget for good, and a
        # step that started no LP (the peak left no room) still lets it decay, else one LP as
        # long as the budget would stop every later step from planning.
        longest = max((r.solve_time_s for r in result.records), default=0.0) if result else 0.0
        self._longest_lp_s = max(0.95 * self._longest_lp_s, longest)
        plan: _Plan | None = None
        status = 'fallback'
        fallback = Fallback.NONE
        shortfall = 0.0
        lp_solves = 0 if result is None else result.lp_solves
        threshold = math.nan
        future_unmet = 0.0
        if result is not None and result.status is SolveStatus.NOT_REALIZABLE:
            check = result.plant_check
            error = ('the plan fails the plant check: '
                     f'{check.reason() if check is not None else "no check"}')
        elif result is not None and result.has_solution:
            v = result.values
            shortfall = float(v['terminal_slack_j'][0])
            slack_j = np.asarray(v['slack_power_w'], dtype=float) * maps.time_step_s
            request_slack = float(slack_j[0])
            future_unmet = float(np.sum(slack_j[1:]))
            # A first step short by less than the plant check's 1 W is round-off at a bound.
            if request_slack <= POWER_TOLERANCE_W * maps.time_step_s:
                plan = _Plan(
                    engine_on=np.asarray(v['engine_on']) >= 0.5,
                    motor_power_w=np.asarray(v['motor_power_w'], dtype=float),
                    battery_energy_j=np.asarray(v['battery_energy_j'], dtype=float),
                )
                status = {
                    SolveStatus.OPTIMAL: 'ok',
                    SolveStatus.TIME_LIMIT: 'time_limit',
                }.get(result.status, 'infeasible')
                if shortfall > SLACK_TOLERANCE_J and status == 'ok':
                    status = 'infeasible'
                if result.thresholds:
                    threshold = float(result.thresholds[0])
                    if p.threshold_rule == ThresholdRule.PRICE.value and threshold > 0.0:
                        self._price_hint = threshold
            else:
                error = (f"the plan leaves {request_slack:.3g} J of the first step's request "
                         'unmet')
        elif result is not None and not error:
            error = f'no plan within the budget ({result.status.value})'
        if plan is None:
            plan, fallback = self._fallback(maps, e0)
        self._previous = plan
        engine_on, motor = _clip_first(maps, plan, hold)
        self._engine_on_steps = engine_run_steps(self._engine_on_steps, self._engine_on,
                                                 bool(engine_on))
        self._engine_on = bool(engine_on)
        elapsed = self.clock() - started
        return StepOutput(
            engine_on=engine_on,
            motor_power_w=motor,
            planned_engine_on=plan.engine_on.copy(),
            planned_motor_power_w=plan.motor_power_w.copy(),
            planned_battery_energy_j=plan.battery_energy_j.copy(),
            diagnostics=Diagnostics(
                status=status,
                solve_time_s=elapsed,
                time_budget_s=p.time_budget_s,
                deadline_missed=elapsed > p.time_budget_s,
                lp_solves=lp_solves,
                threshold=threshold,
                fallback=fallback.value,
                bound_violation_j=violation,
                target_shortfall_j=shortfall,
                horizon_steps=n,
                error=error,
                unmet_future_j=future_unmet if fallback is Fallback.NONE else 0.0,
                **_price_fields(estimate),
            ),
        )

    def _hold_steps(self, maps: StepMaps) -> int:
        """Steps the running engine must still run (its minimum on-time; 0 without one)."""
        return remaining_hold_steps(self._engine_on_steps, self._engine_on, maps.min_on_steps)

    def _price(self, maps: StepMaps, e0: float) -> PriceEstimate:
        """Lambda of this step (advances the estimator; see :mod:`hev_ems.online.price`)."""
        p = self.params
        cap = self.vehicle.battery.energy_capacity_j
        preview = math.nan
        seconds = maps.steps * p.time_step_s
        weight = p.price_preview_weight * seconds**4 / (seconds**4 + p.price_preview_time_s**4)
        if weight > 0.0:
            try:
                sol = self.backend.solve(relaxed(maps, initial_energy_j=e0, target_energy_j=e0,
                                                 slack_penalty=p.k_eps))
                preview = sol.energy_price if sol.has_solution else math.nan
            except HevEmsError:
                preview = math.nan
        chassis = self.vehicle.chassis
        kinetic = 0.5 * chassis.mass_kg * (1.0 + chassis.rotational_inertia_factor) * float(
            maps.speed_m_s[0]) ** 2
        reference = max(p.target_frac * cap - p.price_kinetic_weight * kinetic,
                        p.min_energy_frac * cap)
        return self._estimator.update(
            error_frac=(reference - e0) / cap,
            time_step_s=p.time_step_s,
            default=p.price_default,
            gain_p=p.price_gain_p,
            gain_i=p.price_gain_i,
            gain_cubic=p.price_gain_cubic,
            filter_time_constant_s=p.price_time_constant_s,
            preview_weight=weight,
            preview_price=preview,
            max_price=p.k_eps * TERMINAL_SLACK_WEIGHT,
        )

    def _fallback(self, maps: StepMaps, e0: float) -> tuple[_Plan, Fallback]:
        prev = self._previous
        if prev is not None and prev.engine_on.size >= 2:
            shifted = _Plan(
                engine_on=prev.engine_on[1:],
                motor_power_w=prev.motor_power_w[1:],
                battery_energy_j=prev.battery_energy_j[1:],
            )
            on, motor = _clip_first(maps, shifted, self._hold_steps(maps))
            first = simulate(maps.window(0, 1), np.array([on]), np.array([motor]), e0)
            if first.unmet_power_w[0] <= 1e-6 * max(1.0, abs(maps.power_request_w[0])):
                return shifted, Fallback.SHIFTED_PLAN
        return rule_plan(maps, e0), Fallback.RULE


def _price_fields(estimate: PriceEstimate | None) -> dict[str, float]:
    if estimate is None:
        return {}
    return {'price': estimate.price, 'price_base': estimate.base,
            'price_proportional': estimate.proportional, 'price_integral': estimate.integral,
            'price_preview': estimate.preview}


def bound_violation_j(energy_j: float, low_j: float, high_j: float) -> float:
    """How far an energy lies outside [low, high]: negative below, positive above, else 0 [J]."""
    if energy_j < low_j:
        return energy_j - low_j
    return energy_j - high_j if energy_j > high_j else 0.0


def rule_plan(maps: StepMaps, initial_energy_j: float) -> _Plan:
    """The last fallback: engine on whenever the motor alone cannot meet the request.

    The motor then covers what the engine (at full load) leaves, or the whole request when it
    can; braking requests are regenerated within the motor's limit.
    """
    need_pp = required_input_w(maps.power_request_w, maps.final_drive_efficiency)
    motor_alone = required_input_w(need_pp, maps.motor_gear_efficiency)
    on = (motor_alone > maps.motor_max_power_w) & maps.engine_available
    engine_gb = transmitted_w(maps.engine_max_power_w, maps.gearbox_efficiency)
    motor_need = np.where(on, required_input_w(need_pp - engine_gb, maps.motor_gear_efficiency),
                          motor_alone)
    motor = np.clip(np.where(on, np.maximum(motor_need, 0.0), motor_need),
                    maps.motor_min_power_w, maps.motor_max_power_w)
    traj = simulate(maps, on, motor, initial_energy_j)
    return _Plan(engine_on=on, motor_power_w=traj.motor_power_w,
                 battery_energy_j=traj.battery_energy_j)


def _clip_first(maps: StepMaps, plan: _Plan, hold_steps: int = 0) -> tuple[bool, float]:
    """First-step setpoints within the current step's actuator limits.

    With ``hold_steps`` > 0 (a minimum on-time still running) the engine stays on where it can
    run, whatever a fallback plan says.
    """
    on = (bool(plan.engine_on[0]) or hold_steps > 0) and bool(maps.engine_available[0])
    motor = float(np.clip(plan.motor_power_w[0], maps.motor_min_power_w[0],
                          maps.motor_max_power_w[0]))
    return on, motor
