"""Assembly of an :class:`~hev_ems.problems.EnergyProblem` into its sparse LP, in one pass.

Every constraint is a block of N rows (one per step) or a single row, written as its terms: a
column block, a coefficient per row and a step offset (E_b[k+1] - E_b[k] is two terms of the
block ``battery_energy_j``). :class:`_Assembler` collects the blocks and emits the matrix in
compressed sparse column form; :func:`assemble_linear_program` writes the rows of the paper's
problems: the engine, Eq. (1) in the hull form, the big-M form of Eq. (3) or, for the big-M
relaxed LP, Eqs. (30)-(31); the chain of the drive, Eqs. (5), (7), (10), (11), (13), (14)/(27)
and (16), with the convex maps' extra pieces; the request with its slack, Eqs. (18) and (35);
the battery dynamics and final energy, Eqs. (24)-(25); the MILP's engine starts, minimum
on-time and engine-off parts; then the column bounds (Eqs. 2, 8 and 20) and the cost (Eqs. 23
and 36). Variables, names and conventions are those of :mod:`hev_ems.problems`.
"""

from __future__ import annotations

import numpy as np

from hev_ems.powertrain.model import max_internal_power_w
from hev_ems.problems import (
    CHAIN_VARIABLES,
    ENGINE_OFF_PARTS,
    INF,
    STEP_VARIABLES,
    TERMINAL_SLACK_WEIGHT,
    TIE_BREAK_PRICE,
    EnergyProblem,
    FinalEnergy,
    Formulation,
    Kind,
    LinearProgram,
)

_BLOCKS = (*STEP_VARIABLES, 'battery_energy_j', 'terminal_slack_j', 'engine_start',
           *ENGINE_OFF_PARTS)
"""Column blocks; ``engine_start`` (s_k >= b_k - b_k-1) only in a MILP with a start cost."""


_Bound = float | np.ndarray
_Terms = list[tuple[str, float | np.ndarray, int]]
"""A row's terms: (column block, coefficient per row, offset of the step)."""


class _Assembler:
    """Collects rows as (coefficient array per column block) and emits CSC."""

    def __init__(self, sizes: dict[str, int], blocks: tuple[str, ...] = _BLOCKS) -> None:
        self.blocks = blocks
        self.start: dict[str, int] = {}
        offset = 0
        for name in blocks:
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
               if block in CHAIN_VARIABLES]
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

    def program(
        self,
        cost: dict[str, np.ndarray],
        lower: dict[str, np.ndarray],
        upper: dict[str, np.ndarray],
        *,
        integer: str | None,
        named: tuple[str, ...],
    ) -> LinearProgram:
        """The LP of the rows added, with per-block costs and bounds.

        ``integer``: the block whose columns are integer (None: an LP); ``named``: the blocks
        that ``columns`` names.
        """
        integrality = None
        if integer is not None:
            integrality = np.zeros(self.num_col, dtype=np.int32)
            first = self.start[integer]
            integrality[first:first + self.sizes[integer]] = 1
        start, index, value = self.csc()
        return LinearProgram(
            cost=np.concatenate([cost[name] for name in self.blocks]),
            col_lower=np.concatenate([lower[name] for name in self.blocks]),
            col_upper=np.concatenate([upper[name] for name in self.blocks]),
            row_lower=np.concatenate(self.lower),
            row_upper=np.concatenate(self.upper),
            a_start=start,
            a_index=index,
            a_value=value,
            integrality=integrality,
            columns={name: slice(self.start[name], self.start[name] + self.sizes[name])
                     for name in named},
            rows=self.rows,
        )


def add_start_rows(asm: _Assembler, problem: EnergyProblem, min_on: int) -> None:
    """The MILP's engine starts and, if ``min_on`` > 1, its minimum on-time rows.

    Blocks ``engine_on`` and ``engine_start`` of ``asm`` (the full MILP and its projection,
    :mod:`hev_ems.projection`).
    """
    m = problem.maps
    n = m.steps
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
    if min_on:
        # Minimum on-time (Rajan and Takriti's min-up inequalities, tight for one unit): the
        # starts of the last m steps keep b_k on, sum_{i = k-m+1..k} s_i <= b_k, counting only
        # starts with no step between them and k that cannot run (which ends the hold).
        avail = m.engine_available.astype(bool)
        chained = avail.copy()  # chained[k]: steps k-d..k can all run, for the current d
        terms: _Terms = [('engine_on', -1.0, 0), ('engine_start', 1.0, 0)]
        for d in range(1, min(min_on, n)):  # a start d >= n steps back is before the horizon
            chained = chained & np.concatenate((np.zeros(d, dtype=bool), avail[:-d]))
            terms.append(('engine_start', chained.astype(float), -d))
        asm.add('min_on', n, -INF, 0.0, terms)


def assemble_linear_program(problem: EnergyProblem) -> LinearProgram:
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
    for name in CHAIN_VARIABLES:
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
        add_start_rows(asm, problem, min_on)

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
    # energy thrown away only where the plant can brake it away (max_internal_power_w)
    upper['internal_power_w'] = max_internal_power_w(m)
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

    named = tuple(name for name in _BLOCKS
                  if sizes[name] or name not in ('engine_start', *ENGINE_OFF_PARTS))
    return asm.program(cost, lower, upper,
                       integer='engine_on' if problem.kind is Kind.MILP else None, named=named)
