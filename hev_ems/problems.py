"""The discretised optimal-control problems: the MILP (Eqs. 23-29) and the LPs of TB-LP.

A builder returns a solver-neutral :class:`EnergyProblem`: the per-step model data, which kind of
problem it is, and the battery boundary conditions. :meth:`EnergyProblem.linear_program` turns it
into a sparse :class:`LinearProgram` (cost, CSC matrix, bounds, integrality, and a map from
variable names to column ranges), assembled in one vectorised pass. Backends solve either form:
HiGHS the matrix, the special-purpose solver the structure.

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
            and each row of that chain holds for both parts with its constants scaled by
            1 - b_e and b_e (:meth:`_Assembler.add_split`). With b_e binary it is the same
            MILP; its LP relaxation is Balas' convex hull of each step's two states (E. Balas,
            Disjunctive programming, Annals of Discrete Mathematics 5, 1979), tighter
            than the one-part rows, in which a fractional b_e could charge and discharge in
            the same step and pay the losses of the net power only. False: the one-part rows
            (kept to measure the difference).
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
    def has_path_bounds(self) -> bool:
        """Whether E_min <= E_b <= E_max is enforced on the path (Eq. 20)."""
        return math.isfinite(self.min_energy_j) or math.isfinite(self.max_energy_j)

    def with_schedule(self, schedule: np.ndarray) -> EnergyProblem:
        """The same problem with another engine schedule (SCHEDULED only)."""
        return replace(self, schedule=np.asarray(schedule, dtype=bool), _lp=[])

    def linear_program(self) -> LinearProgram:
        """The problem as a sparse LP (built once, then cached)."""
        if not self._lp:
            self._lp.append(_build(self))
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

_CHAIN = ('motor_power_w', 'motor_gear_w', 'motor_electric_w', 'battery_power_w',
          'internal_power_w', 'powertrain_power_w', 'final_drive_power_w')
"""The variables of the drive's electric path and of the final drive: in a disjunctive MILP
each has an engine-off part (block ``off_<name>``); the engine-on part is the rest."""

ENGINE_OFF_PARTS = tuple(f'off_{name}' for name in _CHAIN)
"""Columns of a split MILP's engine-off parts: the formulation's, not the trajectory's."""

_BLOCKS = (*STEP_VARIABLES, 'battery_energy_j', 'terminal_slack_j', 'engine_start',
           *ENGINE_OFF_PARTS)
"""Column blocks; ``engine_start`` (s_k >= b_k - b_k-1) only in a MILP with a start cost."""


_Bound = float | np.ndarray
_Terms = list[tuple[str, float | np.ndarray, int]]
"""A row's terms: (column block, coefficient per row, offset of the step)."""


class _Assembler:
    """Collects rows as (coefficient array per column block) and emits CSC."""

    def __init__(self, sizes: dict[str, int]) -> None:
        self.start: dict[str, int] = {}
        offset = 0
        for name in _BLOCKS:
            self.start[name] = offset
            offset += sizes[name]
        self.num_col = offset
        self.sizes = sizes
        self.i: list[np.ndarray] = []
        self.j: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.lower: list[np.ndarray] = []
        self.upper: list[np.ndarray] = []
        self.rows: dict[str, slice] = {}
        self.num_row = 0

    def add(self, name: str, n: int, lower: _Bound, upper: _Bound, terms: _Terms) -> None:
        """Add n rows lower <= sum coef * x[block][offset + r] <= upper, r = 0..n-1."""
        rows = self.num_row + np.arange(n)
        for block, coef, offset in terms:
            values = np.broadcast_to(np.asarray(coef, dtype=float), (n,))
            keep = values != 0.0
            self.i.append(rows[keep])
            self.j.append(self.start[block] + offset + np.arange(n)[keep])
            self.v.append(values[keep])
        self.lower.append(np.broadcast_to(np.asarray(lower, dtype=float), (n,)))
        self.upper.append(np.broadcast_to(np.asarray(upper, dtype=float), (n,)))
        self.rows[name] = slice(self.num_row, self.num_row + n)
        self.num_row += n

    def add_split(self, name: str, n: int, lower: _Bound, upper: _Bound, terms: _Terms) -> None:
        """A row of the per-step chain: :meth:`add`, or one row per engine state if split.

        With the ``off_`` blocks (``split_engine_states``), the row holds for the engine-off
        parts with its bound c scaled by 1 - b_e (``off_<name>``: sum a x_off + c b_e vs c),
        and for the engine-on parts, the totals minus the off parts, with c scaled by b_e
        (``name``: sum a (x - x_off) - c b_e vs 0); their sum is the row itself. Terms outside
        the chain (the engine's gearbox power, the request slack) belong to the on part. Rows
        of the chain bound one side, or are equalities.
        """
        if not self.sizes.get('off_motor_power_w'):
            self.add(name, n, lower, upper, terms)
            return
        lo = np.broadcast_to(np.asarray(lower, dtype=float), (n,))
        hi = np.broadcast_to(np.asarray(upper, dtype=float), (n,))
        equality = bool(np.array_equal(lo, hi))
        on_low: float | np.ndarray
        on_high: float | np.ndarray
        off_low: float | np.ndarray
        off_high: float | np.ndarray
        if equality or not np.isfinite(hi).any():  # lower <= row (<= upper = lower)
            bounded = np.isfinite(lo)
            c = np.where(bounded, lo, 0.0)
            on_low, on_high = np.where(bounded, 0.0, -INF), 0.0 if equality else INF
            off_low, off_high = np.where(bounded, lo, -INF), lo if equality else INF
        elif not np.isfinite(lo).any():  # row <= upper
            bounded = np.isfinite(hi)
            c = np.where(bounded, hi, 0.0)
            on_low, on_high = -INF, np.where(bounded, 0.0, INF)
            off_low, off_high = -INF, np.where(bounded, hi, INF)
        else:
            raise ValueError(f'row {name}: a split row bounds one side or is an equality')
        off = [(f'off_{block}', coef, offset) for block, coef, offset in terms
               if block in _CHAIN]
        on = [*terms, *((block, -np.asarray(coef), offset) for block, coef, offset in off)]
        self.add(name, n, on_low, on_high, [*on, ('engine_on', -c, 0)])
        self.add(f'off_{name}', n, off_low, off_high, [*off, ('engine_on', c, 0)])

    def csc(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = np.concatenate(self.i)
        j = np.concatenate(self.j)
        v = np.concatenate(self.v)
        order = np.lexsort((i, j))
        counts = np.bincount(j, minlength=self.num_col)
        start = np.concatenate(([0], np.cumsum(counts))).astype(np.int32)
        return start, i[order].astype(np.int32), v[order]


def _build(problem: EnergyProblem) -> LinearProgram:
    """Assemble the sparse LP of a problem in one vectorised pass."""
    m = problem.maps
    n = m.steps
    dt = m.time_step_s
    sizes = {name: n for name in _BLOCKS}
    sizes['battery_energy_j'] = n + 1
    sizes['terminal_slack_j'] = 1
    min_on = m.min_on_steps if m.min_on_steps > 1 else 0
    starts = problem.kind is Kind.MILP and (m.start_fuel_j > 0.0 or min_on > 0)
    sizes['engine_start'] = n if starts else 0
    split = (problem.kind is Kind.MILP and problem.split_engine_states
             and problem.formulation is Formulation.HULL)
    for name in _CHAIN:
        sizes[f'off_{name}'] = n if split else 0
    asm = _Assembler(sizes)
    e = m.willans_efficiency
    eta_gb = m.gearbox_efficiency
    eta_gm = m.motor_gear_efficiency
    eta_fd = m.final_drive_efficiency

    convex = m.fuel_segment_slope is not None and m.fuel_segment_intercept_w is not None
    if convex and problem.formulation is Formulation.BIG_M and problem.kind is not Kind.RELAXED:
        raise ValueError('the big-M form (Eq. 3) takes the Willans line only; use the hull '
                         'form with a convex fuel map')
    # Engine, Eq. (1): hull, big-M (Eq. 3) or, for the big-M relaxed LP, Eqs. (30)-(31).
    if problem.formulation is Formulation.HULL:
        # A convex map: P_f >= (P_e + P_e,0 b_e) / e and P_f >= a_j P_e + c_j b_e, the
        # perspective of the map (exact for on/off), and P_e >= -P_e,0 b_e.
        asm.add(
            'willans',
            n,
            -INF if convex else 0.0,
            0.0,
            [
                ('engine_power_w', 1.0, 0),
                ('fuel_power_w', -e, 0),
                ('engine_on', m.engine_drag_power_w, 0),
            ],
        )
        if m.fuel_segment_slope is not None and m.fuel_segment_intercept_w is not None:
            for j in range(m.fuel_segment_slope.shape[1]):
                asm.add(
                    f'fuel_segment_{j}',
                    n,
                    0.0,
                    INF,
                    [
                        ('fuel_power_w', 1.0, 0),
                        ('engine_power_w', -m.fuel_segment_slope[:, j], 0),
                        ('engine_on', -m.fuel_segment_intercept_w[:, j], 0),
                    ],
                )
            asm.add(
                'engine_min',
                n,
                0.0,
                INF,
                [('engine_power_w', 1.0, 0), ('engine_on', m.engine_drag_power_w, 0)],
            )
        asm.add(
            'fuel_max',
            n,
            -INF,
            0.0,
            [('fuel_power_w', 1.0, 0), ('engine_on', -m.fuel_max_power_w, 0)],
        )
        asm.add(
            'engine_max',
            n,
            -INF,
            0.0,
            [('engine_power_w', 1.0, 0), ('engine_on', -m.engine_max_power_w, 0)],
        )
    elif problem.kind is Kind.RELAXED:
        asm.add(
            'relaxed_engine',
            n,
            0.0,
            0.0,
            [('engine_power_w', 1.0, 0), ('engine_on', -m.engine_max_power_w, 0)],
        )  # Eq. (30)
        asm.add(
            'relaxed_fuel',
            n,
            0.0,
            0.0,
            [('fuel_power_w', 1.0, 0), ('engine_on', -m.fuel_max_power_w, 0)],
        )  # Eq. (31)
    else:
        big_m = problem.big_m_w
        if big_m is None:
            big_m = float(
                np.max(np.maximum(m.engine_max_power_w, m.engine_drag_power_w), initial=0.0)
            )
            big_m = max(big_m, 1.0)
        # Eq. (3)
        asm.add(
            'bigm_upper',
            n,
            -INF,
            big_m - m.engine_drag_power_w,
            [('engine_power_w', 1.0, 0), ('fuel_power_w', -e, 0), ('engine_on', big_m, 0)],
        )
        asm.add(
            'bigm_lower',
            n,
            -big_m - m.engine_drag_power_w,
            INF,
            [('engine_power_w', 1.0, 0), ('fuel_power_w', -e, 0), ('engine_on', -big_m, 0)],
        )
        asm.add(
            'bigm_on_upper', n, -INF, 0.0, [('engine_power_w', 1.0, 0), ('engine_on', -big_m, 0)]
        )
        asm.add(
            'bigm_on_lower', n, 0.0, INF, [('engine_power_w', 1.0, 0), ('engine_on', big_m, 0)]
        )

    # Eq. (5): P_e,gb <= P_e / eta, P_e,gb <= eta P_e
    asm.add(
        'engine_gearbox_neg',
        n,
        -INF,
        0.0,
        [('engine_gearbox_w', 1.0, 0), ('engine_power_w', -1.0 / eta_gb, 0)],
    )
    asm.add(
        'engine_gearbox_pos',
        n,
        -INF,
        0.0,
        [('engine_gearbox_w', 1.0, 0), ('engine_power_w', -eta_gb, 0)],
    )
    # Eq. (7): P_m,dc >= eta_g P_m, P_m,dc >= P_m / eta_m
    asm.add_split(
        'motor_generator',
        n,
        0.0,
        INF,
        [('motor_electric_w', 1.0, 0), ('motor_power_w', -m.generator_efficiency, 0)],
    )
    asm.add_split(
        'motor_motor',
        n,
        0.0,
        INF,
        [('motor_electric_w', 1.0, 0), ('motor_power_w', -1.0 / m.motor_efficiency, 0)],
    )
    # Convex motor map: P_m,dc >= a_k P_m + c_k
    if m.motor_segment_slope is not None and m.motor_segment_intercept_w is not None:
        for k in range(m.motor_segment_slope.shape[1]):
            asm.add_split(
                f'motor_segment_{k}',
                n,
                m.motor_segment_intercept_w[:, k],
                INF,
                [('motor_electric_w', 1.0, 0), ('motor_power_w', -m.motor_segment_slope[:, k], 0)],
            )
    # Eq. (10): P_m,gb <= P_m / eta_gb,m, P_m,gb <= eta_gb,m P_m
    asm.add_split(
        'motor_gear_neg',
        n,
        -INF,
        0.0,
        [('motor_gear_w', 1.0, 0), ('motor_power_w', -1.0 / eta_gm, 0)],
    )
    asm.add_split(
        'motor_gear_pos', n, -INF, 0.0, [('motor_gear_w', 1.0, 0), ('motor_power_w', -eta_gm, 0)]
    )
    # Eq. (11): P_b = P_m,dc + P_aux
    asm.add_split(
        'battery_terminal',
        n,
        m.auxiliary_power_w,
        m.auxiliary_power_w,
        [('battery_power_w', 1.0, 0), ('motor_electric_w', -1.0, 0)],
    )
    # Eq. (13): P_i >= eta_c P_b, P_i >= P_b / eta_d
    asm.add_split(
        'battery_charge',
        n,
        0.0,
        INF,
        [('internal_power_w', 1.0, 0), ('battery_power_w', -m.charge_efficiency, 0)],
    )
    asm.add_split(
        'battery_discharge',
        n,
        0.0,
        INF,
        [('internal_power_w', 1.0, 0), ('battery_power_w', -1.0 / m.discharge_efficiency, 0)],
    )
    # Convex battery map: P_i >= a_l P_b + c_l
    for k, (slope, intercept) in enumerate(m.battery_segments):
        asm.add_split(
            f'battery_segment_{k}',
            n,
            intercept,
            INF,
            [('internal_power_w', 1.0, 0), ('battery_power_w', -slope, 0)],
        )
    # Eq. (14)/(27): P_p = P_m,gb + P_e,gb
    asm.add_split(
        'power_sum',
        n,
        0.0,
        0.0,
        [('powertrain_power_w', 1.0, 0), ('motor_gear_w', -1.0, 0), ('engine_gearbox_w', -1.0, 0)],
    )
    # Eq. (16): P_p,fd <= P_p / eta_fd, P_p,fd <= eta_fd P_p
    asm.add_split(
        'final_drive_neg',
        n,
        -INF,
        0.0,
        [('final_drive_power_w', 1.0, 0), ('powertrain_power_w', -1.0 / eta_fd, 0)],
    )
    asm.add_split(
        'final_drive_pos',
        n,
        -INF,
        0.0,
        [('final_drive_power_w', 1.0, 0), ('powertrain_power_w', -eta_fd, 0)],
    )
    # Eq. (18) with the slack of Eq. (35): P_p,fd + eps >= P_req
    asm.add_split(
        'request',
        n,
        m.power_request_w,
        INF,
        [('final_drive_power_w', 1.0, 0), ('slack_power_w', 1.0, 0)],
    )
    # Eq. (24): E_b[k+1] = E_b[k] - P_i[k] Ts
    asm.add(
        'battery_dynamics',
        n,
        0.0,
        0.0,
        [('battery_energy_j', 1.0, 1), ('battery_energy_j', -1.0, 0), ('internal_power_w', dt, 0)],
    )
    # Eq. (25): E_b[N] + eps_T = E_b,target, or >= (FinalEnergy.AT_LEAST)
    exact = problem.final_energy is FinalEnergy.EXACT
    asm.add(
        'terminal',
        1,
        problem.target_energy_j,
        problem.target_energy_j if exact else INF,
        [('battery_energy_j', 1.0, n), ('terminal_slack_j', 1.0, 0)],
    )
    if problem.terminal_price is not None:
        # Economic terminal condition: the row stays (same shape), but inactive.
        asm.lower[-1] = np.array([-INF])
        asm.upper[-1] = np.array([INF])

    if starts:
        # s_k >= b_k - b_k-1 (b_-1: the engine before the horizon), s_k >= 0, cost per start
        previous = np.ones(n)
        previous[0] = 0.0
        first = np.zeros(n)
        first[0] = -1.0 if problem.initial_engine_on else 0.0
        asm.add(
            'engine_start',
            n,
            first,
            INF,
            [('engine_start', 1.0, 0), ('engine_on', -1.0, 0), ('engine_on', previous, -1)],
        )
    if starts and min_on:
        # Minimum on-time (Rajan and Takriti's min-up inequalities, tight for one unit): the
        # starts of the last m steps keep b_k on, sum_{i = k-m+1..k} s_i <= b_k, counting only
        # starts with no step between them and k that cannot run (which ends the hold).
        avail = m.engine_available.astype(bool)
        chained = avail.copy()  # chained[k]: steps k-d..k can all run, for the current d
        terms: _Terms = [('engine_on', -1.0, 0), ('engine_start', 1.0, 0)]
        for d in range(1, min_on):
            chained = chained & np.concatenate((np.zeros(d, dtype=bool), avail[:-d]))
            terms.append(('engine_start', chained.astype(float), -d))
        asm.add('min_on', n, -INF, 0.0, terms)

    if split:
        # each part of the motor's power within its limits times its engine state
        p_lo, p_hi = m.motor_min_power_w, m.motor_max_power_w
        asm.add('off_motor_min', n, p_lo, INF, [('off_motor_power_w', 1.0, 0),
                                                 ('engine_on', p_lo, 0)])
        asm.add('off_motor_max', n, -INF, p_hi, [('off_motor_power_w', 1.0, 0),
                                                  ('engine_on', p_hi, 0)])
        asm.add('on_motor_min', n, 0.0, INF, [('motor_power_w', 1.0, 0),
                                              ('off_motor_power_w', -1.0, 0),
                                              ('engine_on', -p_lo, 0)])
        asm.add('on_motor_max', n, -INF, 0.0, [('motor_power_w', 1.0, 0),
                                               ('off_motor_power_w', -1.0, 0),
                                               ('engine_on', -p_hi, 0)])

    lower = {name: np.full(size, -INF) for name, size in sizes.items()}
    upper = {name: np.full(size, INF) for name, size in sizes.items()}
    lower['fuel_power_w'][:] = 0.0
    lower['engine_power_w'] = -m.engine_drag_power_w.copy()
    upper['engine_power_w'] = m.engine_max_power_w.copy()  # Eq. (2)
    lower['engine_on'], upper['engine_on'] = problem.engine_bounds()
    lower['motor_power_w'] = m.motor_min_power_w.copy()  # Eq. (8)
    upper['motor_power_w'] = m.motor_max_power_w.copy()
    lower['slack_power_w'][:] = 0.0
    upper['slack_power_w'][:] = INF if problem.kind is Kind.SCHEDULED else 0.0
    lower['terminal_slack_j'][:] = 0.0
    upper['terminal_slack_j'][:] = 0.0 if problem.kind is Kind.MILP else INF
    lower['battery_energy_j'][1:] = problem.min_energy_j  # Eq. (20)
    upper['battery_energy_j'][1:] = problem.max_energy_j
    lower['battery_energy_j'][0] = upper['battery_energy_j'][0] = problem.initial_energy_j

    cost = {name: np.zeros(size) for name, size in sizes.items()}
    cost['fuel_power_w'][:] = dt  # Eq. (23)
    cost['slack_power_w'][:] = problem.slack_penalty * dt  # Eq. (36)
    cost['terminal_slack_j'][:] = problem.slack_penalty * TERMINAL_SLACK_WEIGHT
    # the tie-break delta rewards the energy left, and so does the price lambda (if any)
    cost['battery_energy_j'][n] = -TIE_BREAK_PRICE - (problem.terminal_price or 0.0)
    if problem.terminal_price is not None:
        upper['terminal_slack_j'][:] = 0.0
    lower['engine_start'][:] = 0.0
    cost['engine_start'][:] = m.start_fuel_j

    integrality = None
    if problem.kind is Kind.MILP:
        integrality = np.zeros(asm.num_col, dtype=np.int32)
        on = asm.start['engine_on']
        integrality[on : on + n] = 1
    start, index, value = asm.csc()
    columns = {
        name: slice(asm.start[name], asm.start[name] + sizes[name])
        for name in _BLOCKS
        if sizes[name] or name not in ('engine_start', *ENGINE_OFF_PARTS)
    }
    return LinearProgram(
        cost=np.concatenate([cost[name] for name in _BLOCKS]),
        col_lower=np.concatenate([lower[name] for name in _BLOCKS]),
        col_upper=np.concatenate([upper[name] for name in _BLOCKS]),
        row_lower=np.concatenate(asm.lower),
        row_upper=np.concatenate(asm.upper),
        a_start=start,
        a_index=index,
        a_value=value,
        integrality=integrality,
        columns=columns,
        rows=asm.rows,
    )
