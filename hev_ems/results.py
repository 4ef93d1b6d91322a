"""Results of the strategies (TB-LP, MILP, relaxed LP, DP, ECMS), one type for all."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from hev_ems.errors import PlantCheckError
from hev_ems.powertrain.model import StepMaps
from hev_ems.powertrain.plant_check import PlantCheck, realise
from hev_ems.problems import FinalEnergy, objective_j
from hev_ems.solution import SolveStatus

STRICT_PLANT_CHECK_ENV = 'HEV_EMS_STRICT_PLANT_CHECK'
"""Set to 1 (the tests and benchmarks do) to raise instead of flagging a failed plant check."""

SLACK_TOLERANCE_J = 1e-2
"""Slack energy up to this much counts as zero (solver round-off) [J]."""


@dataclass(frozen=True, kw_only=True, slots=True)
class LpRecord:
    """One LP solve inside an algorithm.

    Attributes:
        stage: 'relaxed', 'search' (threshold search), 'final' (the chosen schedule) or
            'polish' (the whole horizon with the final schedule and the path bounds).
        segment: (start, stop) step range of the MPBVP part the solve belongs to.
        threshold: engine-on threshold b_th (paper rule) or battery-energy price lambda (price
            rule); nan for relaxed and polish solves.
        objective_j: objective J (Eq. 36) [J].
        slack_j: total slack energy [J]; > 0 marks an infeasible schedule.
        solve_time_s: wall time [s].
        iterations: solver iterations.
        cached: the schedule repeated an earlier one of the same part, so no LP was solved.
    """

    stage: str
    segment: tuple[int, int]
    threshold: float
    objective_j: float
    slack_j: float
    solve_time_s: float
    iterations: int
    cached: bool = False

    @property
    def feasible(self) -> bool:
        """Whether the solve met the request and the final energy without slack."""
        return self.slack_j <= SLACK_TOLERANCE_J


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class StrategyResult:
    """Outcome of one strategy on one cycle.

    Attributes:
        method: 'tblp', 'milp', 'relaxed', 'dp' or 'ecms'.
        status: OPTIMAL when the method finished as designed (for TB-LP: a feasible schedule),
            else the reason.
        objective_j: objective of the final problem as ``--write-model`` writes it [J].
        values: trajectories by LP variable name (see :mod:`hev_ems.problems`).
        time_step_s: Ts [s].
        solve_time_s: wall time of the whole method [s].
        lp_solves: LP (or MILP) solves.
        records: every LP solve, in order.
        segments: MPBVP parts (start, stop).
        thresholds: the threshold chosen in each part.
        mip_gap: relative MIP gap (MILP only).
        dual_bound_j: MILP dual bound [J].
        backend: solver backend name.
        plant_check: the trajectory re-simulated through the exact plant (None for a
            relaxation, which is a bound, not a trajectory).
        start_fuel_j: fuel of one engine start [J] (the vehicle's; counted in ``fuel_j``).
    """

    method: str
    status: SolveStatus
    objective_j: float
    values: Mapping[str, np.ndarray]
    time_step_s: float
    solve_time_s: float
    lp_solves: int
    records: tuple[LpRecord, ...] = ()
    segments: tuple[tuple[int, int], ...] = ()
    thresholds: tuple[float, ...] = ()
    mip_gap: float = math.nan
    dual_bound_j: float = math.nan
    backend: str = ''
    plant_check: PlantCheck | None = None
    start_fuel_j: float = 0.0

    @property
    def ok(self) -> bool:
        """Whether a feasible solution of the intended quality is available."""
        return self.status is SolveStatus.OPTIMAL and bool(self.values)

    @property
    def has_solution(self) -> bool:
        """Whether trajectories are available (possibly not optimal)."""
        return bool(self.values)

    def is_trajectory(self, slack_tolerance_j: float = SLACK_TOLERANCE_J) -> bool:
        """Whether this is a plan a vehicle drives (a relaxation, a bound, never is).

        Optimal, through the exact plant's check, and meeting the request up to
        ``slack_tolerance_j`` [J].
        """
        check = self.plant_check
        return self.ok and check is not None and check.ok and self.slack_j <= slack_tolerance_j

    @property
    def fuel_j(self) -> float:
        """Fuel energy sum P_f Ts and the start fuel of every engine start [J]."""
        if not self.values:
            return math.nan
        running = float(np.sum(self.values['fuel_power_w']) * self.time_step_s)
        if self.start_fuel_j:
            running += self.start_fuel_j * self.engine_starts
        return running

    @property
    def slack_j(self) -> float:
        """Total slack energy [J]."""
        if not self.values:
            return math.inf
        return float(
            np.sum(self.values['slack_power_w']) * self.time_step_s
            + self.values['terminal_slack_j'][0]
        )

    @property
    def engine_on(self) -> np.ndarray:
        """Engine on/off per step (b_e >= 0.5)."""
        return np.asarray(self.values['engine_on']) >= 0.5

    @property
    def engine_starts(self) -> int:
        """Number of off-to-on transitions (the engine is off before the cycle)."""
        on = self.engine_on.astype(int)
        return int(np.sum(np.diff(np.concatenate(([0], on))) == 1))

    @property
    def final_energy_j(self) -> float:
        """E_b[N] [J]."""
        return float(self.values['battery_energy_j'][-1]) if self.values else math.nan


def realised(
    result: StrategyResult,
    maps: StepMaps,
    *,
    initial_energy_j: float,
    target_energy_j: float,
    min_energy_j: float = -math.inf,
    max_energy_j: float = math.inf,
    final_energy: FinalEnergy = FinalEnergy.AT_LEAST,
    slack_penalty: float,
    terminal_price: float | None = None,
    initial_engine_on: bool = False,
    initial_engine_hold_steps: int = 0,
    realisation: tuple[dict[str, np.ndarray], PlantCheck] | None = None,
) -> StrategyResult:
    """The result with its trajectory realised on the exact plant and checked.

    ``realisation``: what :func:`~hev_ems.powertrain.plant_check.realise` gave for these
    values and conditions, where the caller has it already (it is not computed again).

    The realised trajectory replaces the solver's (the same up to the tolerances where the check
    passes, see :mod:`hev_ems.powertrain.plant_check`) and the objective is recomputed from it
    (:func:`~hev_ems.problems.objective_j`). With a ``terminal_price`` the final energy is
    valued, not targeted, so only the path bounds are checked at the end. A result that fails
    the check is flagged
    NOT_REALIZABLE instead of OPTIMAL or TIME_LIMIT (with :data:`STRICT_PLANT_CHECK_ENV` set,
    the check raises instead for an OPTIMAL one). A result without trajectories is returned
    unchanged.

    Raises:
        PlantCheckError: strict mode, and an OPTIMAL result fails the check.
    """
    if not result.values:
        return result
    values, check = realisation or realise(
        maps,
        result.values,
        initial_energy_j=initial_energy_j,
        target_energy_j=target_energy_j if terminal_price is None else -math.inf,
        min_energy_j=min_energy_j,
        max_energy_j=max_energy_j,
        exact_final=final_energy is FinalEnergy.EXACT and terminal_price is None,
        initial_engine_on=initial_engine_on,
        initial_engine_hold_steps=initial_engine_hold_steps,
    )
    values['terminal_slack_j'] = np.asarray(result.values['terminal_slack_j'], dtype=float)
    for name, extra in result.values.items():  # e.g. ECMS's equivalence factor
        values.setdefault(name, extra)
    status = result.status
    # A plan stopped at its time limit (a MILP's incumbent, an anytime TB-LP) is offered as a
    # trajectory too, so it is checked alike (a time-limited MILP once went 7 % above E_b,max
    # with exit 0).
    if status in (SolveStatus.OPTIMAL, SolveStatus.TIME_LIMIT) and not check.ok:
        if os.environ.get(STRICT_PLANT_CHECK_ENV) == '1' and status is SolveStatus.OPTIMAL:
            raise PlantCheckError(f'{result.method} ({result.backend}): the optimal result '
                                  f'fails the plant check: {check.reason()}')
        status = SolveStatus.NOT_REALIZABLE
    return replace(
        result,
        status=status,
        values=values,
        objective_j=objective_j(values, maps.time_step_s, slack_penalty,
                                terminal_price=terminal_price, start_fuel_j=maps.start_fuel_j,
                                initially_on=initial_engine_on),
        plant_check=check,
        start_fuel_j=maps.start_fuel_j,
    )


def energy_price(thresholds: Sequence[float]) -> float:
    """The battery-energy price of a price-rule TB-LP run: its first finite positive threshold.

    Returns:
        J of fuel per J of battery energy (0 when no part found a price).
    """
    prices = [t for t in thresholds if math.isfinite(t) and t > 0.0]
    return float(prices[0]) if prices else 0.0


def fuel_at_target_j(fuel_j: float, final_energy_j: float, target_energy_j: float,
                     price: float) -> float:
    """Fuel with the final battery energy's difference to the target valued at ``price`` [J].

    What a run that ends elsewhere than the target would have used had it ended there, to first
    order: a joule more in the battery was worth ``price`` joules of fuel.
    """
    return fuel_j + price * (target_energy_j - final_energy_j)
