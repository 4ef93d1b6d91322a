"""The discretised optimal-control problems: the MILP (Eqs. 23-29) and the LPs of TB-LP.

A builder returns a solver-neutral :class:`EnergyProblem`: the per-step model data, which kind of
problem it is, and the battery boundary conditions. :meth:`EnergyProblem.linear_program` turns it
into a sparse :class:`LinearProgram` (cost, CSC matrix, bounds, integrality, and a map from
variable names to column ranges), assembled in one vectorised pass by :mod:`hev_ems.lp_assembly`.
Backends solve either form: HiGHS the matrix, the special-purpose solver the structure.

Variables per step k (N steps), all in W except b_e and the energies (J):

====================  ==========  ==============================================
name                  symbol      role
====================  ==========  ==============================================
fuel_power_w          P_f         fuel power, >= 0 (Eq. 1)
engine_power_w        P_e         engine power (Eqs. 1-3)
engine_on             b_e         on/off: binary (MILP), [0, 1] (Eq. 30), fixed (Eq. 34)
engine_gearbox_w      P_e,gb      engine power after the gearbox (Eq. 5)
motor_power_w         P_m         motor mechanical power (Eq. 8)
motor_gear_w          P_m,gb      motor power after its gear set (Eq. 10)
motor_electric_w      P_m,dc      motor electrical power (Eq. 7)
battery_power_w       P_b         battery terminal power (Eq. 11)
internal_power_w      P_i         internal battery power (Eq. 13)
powertrain_power_w    P_p         gearbox output power (Eq. 14)
final_drive_power_w   P_p,fd      power at the wheels (Eq. 16)
slack_power_w         eps         unmet request (Eq. 35), scheduled LPs only (else 0)
battery_energy_j      E_b         battery energy, N+1 values (Eqs. 24-25)
terminal_slack_j      eps_T       shortfall of the final energy, 1 value (0 in the MILP)
====================  ==========  ==============================================

The MILP in the hull form also has ``engine_start`` (s_k, with a start cost or an on-time) and,
with ``split_engine_states`` (default), the engine-off parts ``off_<name>`` of the motor,
battery and final-drive variables (:data:`ENGINE_OFF_PARTS`): the same MILP with a tighter LP
relaxation (see :class:`EnergyProblem`).

The objective is sum_k (P_f[k] + k_eps eps[k]) Ts + k_T eps_T - delta E_b[N] (Eqs. 23 and 36),
k_T = k_eps / 10 (:data:`TERMINAL_SLACK_WEIGHT`), delta = :data:`TIE_BREAK_PRICE`.

Final energy (:class:`FinalEnergy`): by default ``at-least``, E_b[N] + eps_T >= E_b,target: the
battery ends with at least the target, so a depletion that no vehicle can reach ends above the
target instead of "dissipating" the surplus. Eq. (13) is an inequality, so an LP could always
throw battery energy away where it has no price; the tie-break delta (a joule left in the
battery is worth a millionth of a joule of fuel) makes every such waste strictly worse, so the
optimum keeps the loss relations tight. ``exact`` is the paper's Eq. (25), E_b[N] + eps_T =
E_b,target: physical only where the target is reachable without dissipation, which the plant
check (:mod:`hev_ems.powertrain.plant_check`) verifies.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from hev_ems.powertrain.model import StepMaps, hold_min_on, initial_hold

DEFAULT_SLACK_PENALTY = 100.0
"""k_eps [-]: joules of objective per joule of unmet request (Eq. 36).

The final-energy shortfall costs k_T = k_eps / 10 (:data:`TERMINAL_SLACK_WEIGHT`). Both exceed
every marginal price of battery energy the model produces (about 2-6 J of fuel per joule
stored), so slack is used only where no engine schedule can do without it.
"""

MIN_SLACK_PENALTY = 50.0
"""Smallest k_eps accepted: below it k_T = k_eps / 10 could fall under a battery-energy price,
and a plan would rather end short of its target than burn fuel to reach it."""

MAX_SLACK_PENALTY = 1e6
"""Largest k_eps accepted (larger ones only hurt the LPs' numerics)."""

TERMINAL_SLACK_WEIGHT = 0.1
"""k_T / k_eps: a joule of final-energy shortfall costs a tenth of a joule of unmet request.

With a target out of reach (a supervisor's horizon starting near E_min, say) the optimum then
ends short of the target and still meets the request: otherwise not driving would be the
cheaper way to save battery energy. k_T = 10 still exceeds every battery-energy price.
"""

TIE_BREAK_PRICE = 1e-6
"""delta [-]: joules of objective saved per joule left in the battery at the end.

Far below every battery-energy price the model produces (2-6 J/J) and every fuel difference
worth a decision, but above the solvers' dual tolerances: among plans of equal fuel the one that
wastes no battery energy wins, so a plan never dissipates energy where the energy is free.
"""

INF = math.inf


class FinalEnergy(enum.Enum):
    """The final-energy condition, Eq. (25) or its physical relaxation."""

    AT_LEAST = 'at-least'
    """E_b[N] >= E_b,target (default): a surplus the cycle cannot use stays in the battery."""
    EXACT = 'exact'
    """E_b[N] = E_b,target, Eq. (25): physical only where no dissipation is needed."""


class Formulation(enum.Enum):
    """How the engine on/off relation, Eq. (1), is written."""

    HULL = 'hull'
    """Convex hull: P_e = e P_f - P_e,0 b_e, P_f <= P_f,max b_e, P_e <= P_e,max b_e."""
    BIG_M = 'bigm'
    """The paper's big-M form, Eq. (3); its relaxed LP uses Eqs. (30)-(31)."""


class Kind(enum.Enum):
    """Which problem an :class:`EnergyProblem` is."""

    MILP = 'milp'
    """Eqs. (23)-(29): b_e binary, path bounds enforced."""
    RELAXED = 'relaxed'
    """Eq. (32): b_e in [0, 1] on the maximum-efficiency line."""
    SCHEDULED = 'scheduled'
    """Eq. (37): b_e fixed to a schedule, request slack allowed (a TPBVP when unbounded)."""


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class LinearProgram:
    """A sparse (MI)LP: min c'x s.t. row_lower <= A x <= row_upper, col_lower <= x <= col_upper.

    Attributes:
        cost: objective coefficients.
        col_lower, col_upper, row_lower, row_upper: bounds (+-inf where free).
        a_start, a_index, a_value: A in compressed sparse column form.
        integrality: 1 for integer columns, 0 for continuous (None when all continuous).
        columns: variable name -> slice of the columns holding it.
        rows: constraint name -> slice of the rows holding it.
    """

    cost: np.ndarray
    col_lower: np.ndarray
    col_upper: np.ndarray
    row_lower: np.ndarray
    row_upper: np.ndarray
    a_start: np.ndarray
    a_index: np.ndarray
    a_value: np.ndarray
    integrality: np.ndarray | None
    columns: dict[str, slice]
    rows: dict[str, slice]

    @property
    def num_col(self) -> int:
        """Number of columns."""
        return int(self.cost.size)

    @property
    def num_row(self) -> int:
        """Number of rows."""
        return int(self.row_lower.size)

    @property
    def num_nz(self) -> int:
        """Number of non-zeros of A."""
        return int(self.a_value.size)

    def dense(self) -> np.ndarray:
        """A as a dense array (tests and small problems only)."""
        a = np.zeros((self.num_row, self.num_col))
        for j in range(self.num_col):
            lo, hi = self.a_start[j], self.a_start[j + 1]
            a[self.a_index[lo:hi], j] = self.a_value[lo:hi]
        return a


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class EnergyProblem:
    """A solver-neutral description of one of the problems of the paper.

    Attributes:
        maps: per-step model data.
        kind: MILP, relaxed LP or scheduled LP.
        formulation: hull or big-M form of Eq. (1).
        initial_energy_j: E_b[0] [J].
        target_energy_j: E_b,target [J].
        min_energy_j: path lower bound on E_b[1..N] [J] (-inf: ignored, as in a TPBVP).
        max_energy_j: path upper bound on E_b[1..N] [J] (+inf: ignored).
        schedule: engine on/off per step (SCHEDULED only).
        final_energy: E_b[N] >= target (default) or = target (Eq. 25).
        slack_penalty: k_eps [-] (Eq. 36).
        big_m_w: M of Eq. (3) [W] (big-M form only; default sup |P_e| over the cycle).
        terminal_price: lambda [J of fuel per J of battery energy], or None. Given, the final
            energy is valued instead of targeted (the economic terminal condition of the
            receding-horizon supervisor): the objective gains -lambda E_b[N], the terminal row
            is inactive and eps_T = 0; ``target_energy_j`` is then unused. Path bounds, E_b[N]
            included, stay hard.
        initial_engine_on: whether the engine runs before step 0 (then a start at step 0 is
            free); starts cost ``maps.start_fuel_j`` each: start variables in the MILP, a
            constant in the scheduled LP (:meth:`start_cost_j`), nothing in the relaxed LP
            (a lower bound).
        initial_engine_hold_steps: steps from step 0 on which the engine must keep running:
            what is left of a minimum on-time (``maps.min_on_steps``) begun before the horizon
            (needs ``initial_engine_on``; ends early at a step that cannot run the engine).
            Every start inside the horizon holds the engine on for ``maps.min_on_steps``
            (:func:`hold_min_on`): rows of the MILP, the relaxed LP's bounds for the initial
            hold only, and a scheduled LP's schedule must keep it.
        split_engine_states: MILP in the hull form only: every step's motor, battery and
            final-drive variables get an engine-off part, the rest being the engine-on part,
            and each row of that chain holds for both parts with its constants scaled by 1 - b_e
            and b_e (``add_split`` in :mod:`hev_ems.lp_assembly`). With b_e binary it is the same
            MILP; its LP relaxation is Balas' convex hull of each step's two states (E. Balas,
            Disjunctive programming, Annals of Discrete Mathematics 5, 1979), tighter
            than the one-part rows, in which a fractional b_e could charge and discharge in
            the same step and pay the losses of the net power only. False: the one-part rows
            (kept to measure the difference).
        projected: MILP in the hull form only: the same MILP written on each step's engine
            state and battery power (:mod:`hev_ems.projection`), whose solution is the schedule
            and the battery's path, not the drive (``solve_milp`` completes it).
        projected_window_bound: projected only: bound the energy a step may throw away by the
            battery window (finite path bounds) instead of by what its motor can brake away
            (:func:`~hev_ems.powertrain.model.max_internal_power_w`): a relaxation of the
            MILP, which HiGHS solves faster (the motor's bound, never binding on a drive that
            need not throw energy away, made NEDC with the bound active up to 2.7x slower).
            ``solve_milp`` solves it first and keeps its schedule only where the scheduled LP
            at it, which has the motor's bound, reaches its objective.
    """

    maps: StepMaps
    kind: Kind
    formulation: Formulation = Formulation.HULL
    initial_energy_j: float
    target_energy_j: float
    min_energy_j: float = -INF
    max_energy_j: float = INF
    schedule: np.ndarray | None = None
    final_energy: FinalEnergy = FinalEnergy.AT_LEAST
    slack_penalty: float = DEFAULT_SLACK_PENALTY
    big_m_w: float | None = None
    terminal_price: float | None = None
    initial_engine_on: bool = False
    initial_engine_hold_steps: int = 0
    split_engine_states: bool = True
    projected: bool = False
    projected_window_bound: bool = False
    _lp: list[LinearProgram] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        for name in ('initial_energy_j', 'target_energy_j'):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f'{name} = {getattr(self, name)} must be finite')
        if self.min_energy_j > self.max_energy_j:
            raise ValueError(
                f'min_energy_j = {self.min_energy_j} exceeds '
                f'max_energy_j = {self.max_energy_j}'
            )
        if not self.slack_penalty > 0.0:
            raise ValueError(f'slack_penalty = {self.slack_penalty} must be positive')
        if self.terminal_price is not None and not (
            math.isfinite(self.terminal_price) and 0.0 <= self.terminal_price < self.slack_penalty
        ):
            raise ValueError(f'terminal_price = {self.terminal_price} is outside '
                             f'[0, slack_penalty = {self.slack_penalty})')
        hold = self.initial_engine_hold_steps
        if not 0 <= hold < max(self.maps.min_on_steps, 1) or (hold and not self.initial_engine_on):
            raise ValueError(
                f'initial_engine_hold_steps = {hold} must be in [0, min_on_steps = '
                f'{self.maps.min_on_steps}), and 0 unless initial_engine_on')
        if self.projected and (self.kind is not Kind.MILP
                               or self.formulation is not Formulation.HULL):
            raise ValueError(f'projected: a MILP in the hull form only, not a {self.kind.value} '
                             f'problem in the {self.formulation.value} form')
        if self.projected_window_bound and not (self.projected and self.has_finite_window):
            raise ValueError('projected_window_bound: a projected MILP with finite path bounds '
                             'only')
        if self.kind is Kind.SCHEDULED:
            if self.schedule is None or np.shape(self.schedule) != (self.maps.steps,):
                raise ValueError(
                    f'a scheduled problem needs a schedule of {self.maps.steps} steps'
                )
            sched = np.asarray(self.schedule, dtype=bool) & self.maps.engine_available
            held = hold_min_on(sched, self.maps.engine_available, self.maps.min_on_steps,
                               self.initial_engine_on, hold)
            if np.any(held & ~sched):
                first = int(np.flatnonzero(held & ~sched)[0])
                raise ValueError(
                    f'schedule: the engine is off at step {first}, inside the minimum on-time '
                    f'of {self.maps.min_on_steps} steps of a start (hold_min_on repairs it)')
            object.__setattr__(self, 'schedule', sched)
        elif self.schedule is not None:
            raise ValueError(f'a {self.kind.value} problem takes no schedule')

    @property
    def has_finite_window(self) -> bool:
        """Whether both path bounds (Eq. 20) are finite."""
        return math.isfinite(self.min_energy_j) and math.isfinite(self.max_energy_j)

    @property
    def has_path_bounds(self) -> bool:
        """Whether E_min <= E_b <= E_max is enforced on the path (Eq. 20)."""
        return math.isfinite(self.min_energy_j) or math.isfinite(self.max_energy_j)

    def with_schedule(self, schedule: np.ndarray) -> EnergyProblem:
        """The same problem with another engine schedule (SCHEDULED only)."""
        return replace(self, schedule=np.asarray(schedule, dtype=bool), _lp=[])

    def scheduled_at(self, schedule: np.ndarray) -> EnergyProblem:
        """The scheduled LP (Eq. 37) with this problem's conditions, at an engine schedule."""
        return replace(self, kind=Kind.SCHEDULED, schedule=np.asarray(schedule, dtype=bool),
                       projected=False, projected_window_bound=False, _lp=[])

    def linear_program(self) -> LinearProgram:
        """The problem as a sparse LP (built once, then cached)."""
        if not self._lp:
            # lazily: the assembly modules import this one
            from hev_ems.lp_assembly import assemble_linear_program
            from hev_ems.projection import assemble_projected

            build = assemble_projected if self.projected else assemble_linear_program
            self._lp.append(build(self))
        return self._lp[0]

    def start_cost_j(self) -> float:
        """The start fuel of a scheduled LP's fixed schedule [J] (0 for the other kinds)."""
        if self.kind is not Kind.SCHEDULED or self.maps.start_fuel_j == 0.0:
            return 0.0
        return self.maps.start_fuel_j * engine_starts(self.schedule, self.initial_engine_on)

    def engine_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the b_e columns: the only ones a new schedule changes."""
        avail = self.maps.engine_available.astype(float)
        if self.kind is Kind.SCHEDULED:
            fixed = np.asarray(self.schedule, dtype=float)
            return fixed, fixed
        lower = np.zeros_like(avail)
        if self.initial_engine_hold_steps:
            lower[initial_hold(self.maps.engine_available, self.initial_engine_hold_steps)] = 1.0
        return lower, avail


def engine_starts(engine_on: np.ndarray | None, initially_on: bool = False) -> int:
    """Number of off-to-on transitions of b_e (>= 0.5: on), the state before step 0 given."""
    if engine_on is None:
        return 0
    on = np.asarray(engine_on, dtype=float) >= 0.5
    before = np.concatenate(([initially_on], on[:-1]))
    return int(np.sum(on & ~before))


def objective_j(values: Mapping[str, np.ndarray], time_step_s: float,
                slack_penalty: float, *, terminal_price: float | None = None,
                start_fuel_j: float = 0.0, initially_on: bool = False) -> float:
    """The objective of Eqs. (23) and (36) for given trajectories [J].

    sum (P_f + k_eps eps) Ts + k_T eps_T - (delta + lambda) E_b[N], k_T = k_eps x
    TERMINAL_SLACK_WEIGHT, delta = TIE_BREAK_PRICE, lambda the terminal price (0 without),
    plus the start fuel of every engine start: what the LPs minimise, so strategies that are
    not LPs (DP, ECMS) report comparable objectives.
    """
    per_step = np.sum(values['fuel_power_w']) + slack_penalty * np.sum(values['slack_power_w'])
    terminal = slack_penalty * TERMINAL_SLACK_WEIGHT * float(values['terminal_slack_j'][0])
    kept = (TIE_BREAK_PRICE + (terminal_price or 0.0)) * float(values['battery_energy_j'][-1])
    total = float(per_step * time_step_s + terminal - kept)
    if start_fuel_j:
        total += start_fuel_j * engine_starts(values['engine_on'], initially_on)
    return total


def milp(maps: StepMaps, **kwargs: object) -> EnergyProblem:
    """The MILP, Eqs. (23)-(29); keyword arguments as :class:`EnergyProblem`."""
    return EnergyProblem(maps=maps, kind=Kind.MILP, **kwargs)  # type: ignore[arg-type]


def relaxed(maps: StepMaps, **kwargs: object) -> EnergyProblem:
    """The relaxed LP, Eq. (32); keyword arguments as :class:`EnergyProblem`."""
    return EnergyProblem(maps=maps, kind=Kind.RELAXED, **kwargs)  # type: ignore[arg-type]


def scheduled(maps: StepMaps, schedule: np.ndarray, **kwargs: object) -> EnergyProblem:
    """The LP with a fixed engine schedule, Eq. (37); keyword arguments of EnergyProblem."""
    return EnergyProblem(
        maps=maps,
        kind=Kind.SCHEDULED,
        schedule=schedule,
        **kwargs,  # type: ignore[arg-type]
    )


STEP_VARIABLES = (
    'fuel_power_w',
    'engine_power_w',
    'engine_on',
    'engine_gearbox_w',
    'motor_power_w',
    'motor_gear_w',
    'motor_electric_w',
    'battery_power_w',
    'internal_power_w',
    'powertrain_power_w',
    'final_drive_power_w',
    'slack_power_w',
)
"""The variables with one value per step (the table above, without the energies)."""

CHAIN_VARIABLES = ('motor_power_w', 'motor_gear_w', 'motor_electric_w', 'battery_power_w',
                   'internal_power_w', 'powertrain_power_w', 'final_drive_power_w')
"""The variables of the drive's electric path and of the final drive: in a disjunctive MILP
each has an engine-off part (block ``off_<name>``); the engine-on part is the rest."""

ENGINE_OFF_PARTS = tuple(f'off_{name}' for name in CHAIN_VARIABLES)
"""Columns of a split MILP's engine-off parts: the formulation's, not the trajectory's."""
