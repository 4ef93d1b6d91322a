"""Per-step optima of the LP model at a given battery-energy price (pure numpy).

With the final-energy condition priced by a multiplier lambda >= 0, each step of the relaxed LP
(Eq. 32) and of the scheduled LP (Eq. 37) is a small LP of its own: minimise

    P_f + k_eps eps + lambda P_i

over the engine power P_e and the motor power P_m (and the slack eps), subject to the step's
piecewise-linear losses (Eqs. 5, 7, 10, 13, 16) and limits (Eqs. 2, 8). Both P_f(P_e) and
P_i(P_m) are convex and increasing, the transmissions concave, so an optimum lies at a vertex of
the breakpoint arrangement. :func:`candidates` enumerates all of them for every step at once:

* pairs of an engine breakpoint and a motor breakpoint, with the slack that pair leaves;
* points where the request is met exactly (eps = 0) or not at all (eps = P_req > 0), with one
  actuator at a breakpoint and the other solving the balance.

Engine breakpoints: off {0}; on {-P_e,0, 0, P_e,max} with P_f = (P_e + P_e,0)/e (Eq. 1); relaxed
{0, P_e,max} on the line P_f = P_e P_f,max / P_e,max (Eqs. 30-31). Motor breakpoints:
{P_m,min, P_m0, 0, P_m,max} with P_m0 = -P_aux / eta_g where the battery power changes sign.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from hev_ems.model import (
    StepMaps,
    internal_battery_power_w,
    motor_electric_power_w,
    required_input_w,
    transmitted_w,
)


class EngineMode(enum.IntEnum):
    """How the engine enters a step's problem."""

    OFF = 0
    ON = 1
    RELAXED = 2


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class Candidates:
    """Candidate vertices of every step's LP, shape (N, C); invalid ones have inf cost.

    Attributes:
        engine_power_w, motor_power_w, slack_power_w: the decision variables [W].
        fuel_power_w: P_f at the candidate [W].
        internal_power_w: P_i at the candidate, with Eqs. (7), (13) tight [W].
        cost_w: P_f + k_eps eps, the part of the cost that does not depend on lambda [W]
            (inf where the candidate is infeasible).
    """

    engine_power_w: np.ndarray
    motor_power_w: np.ndarray
    slack_power_w: np.ndarray
    fuel_power_w: np.ndarray
    internal_power_w: np.ndarray
    cost_w: np.ndarray


def _engine_breakpoints(
    maps: StepMaps, mode: EngineMode
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Engine breakpoints (N, 3), their validity, and the engine's range (N,) x 2."""
    n = maps.steps
    zeros = np.zeros(n)
    p_max = maps.engine_max_power_w
    drag = maps.engine_drag_power_w
    avail = maps.engine_available
    if mode is EngineMode.OFF:
        points = np.stack([zeros, zeros, zeros], axis=1)
        valid = np.zeros((n, 3), dtype=bool)
        valid[:, 1] = True
        return points, valid, zeros, zeros
    if mode is EngineMode.ON:
        points = np.stack([-drag, zeros, p_max], axis=1)
        valid = np.stack([avail, np.ones(n, dtype=bool), avail], axis=1)
        return points, valid, np.where(avail, -drag, 0.0), np.where(avail, p_max, 0.0)
    points = np.stack([zeros, zeros, p_max], axis=1)
    valid = np.stack([np.zeros(n, dtype=bool), np.ones(n, dtype=bool), avail], axis=1)
    return points, valid, zeros, np.where(avail, p_max, 0.0)


def fuel_power_w(maps: StepMaps, engine_power_w: np.ndarray, mode: EngineMode) -> np.ndarray:
    """Fuel power of an engine power [W]: Eq. (1) when on, Eqs. (30)-(31) when relaxed.

    ``engine_power_w`` has the steps along its first axis and any number of columns.
    """
    p = np.asarray(engine_power_w, dtype=float)
    shape = (-1,) + (1,) * (p.ndim - 1)
    if mode is EngineMode.OFF:
        return np.zeros_like(p)
    if mode is EngineMode.ON:
        drag = maps.engine_drag_power_w.reshape(shape)
        e = maps.willans_efficiency.reshape(shape)
        return (p + drag) / e
    p_max = maps.engine_max_power_w.reshape(shape)
    slope = np.divide(
        maps.fuel_max_power_w,
        maps.engine_max_power_w,
        out=np.zeros(maps.steps),
        where=maps.engine_max_power_w > 0.0,
    ).reshape(shape)
    return np.where(p_max > 0.0, p * slope, 0.0)


def internal_power_of_motor_w(maps: StepMaps, motor_power_w: np.ndarray) -> np.ndarray:
    """P_i as a function of P_m with Eqs. (7), (11), (13) tight [W]; steps along axis 0."""
    p = np.asarray(motor_power_w, dtype=float)
    if p.ndim == 1:
        return internal_battery_power_w(
            maps, motor_electric_power_w(maps, p) + maps.auxiliary_power_w
        )
    cols = [
        internal_battery_power_w(
            maps, motor_electric_power_w(maps, p[:, j]) + maps.auxiliary_power_w
        )
        for j in range(p.shape[1])
    ]
    return np.stack(cols, axis=1)


def candidates(maps: StepMaps, mode: EngineMode, slack_penalty: float) -> Candidates:
    """Enumerate the candidate vertices of every step's LP for one engine mode."""
    n = maps.steps
    eta_gb = maps.gearbox_efficiency
    eta_gm = maps.motor_gear_efficiency
    eta_fd = maps.final_drive_efficiency
    e_pts, e_valid, e_lo, e_hi = _engine_breakpoints(maps, mode)
    m_min = maps.motor_min_power_w
    m_max = maps.motor_max_power_w
    m0 = np.clip(-maps.auxiliary_power_w / maps.generator_efficiency, m_min, 0.0)
    m_pts = np.stack([m_min, m0, np.zeros(n), m_max], axis=1)
    req = maps.power_request_w
    demand0 = required_input_w(req, eta_fd)  # P_p that meets the request exactly (Eq. 16)

    pe_list: list[np.ndarray] = []
    pm_list: list[np.ndarray] = []
    ok_list: list[np.ndarray] = []
    eps_list: list[np.ndarray] = []
    # (A) pairs of breakpoints, slack = what they leave unmet
    he = transmitted_w(e_pts, eta_gb)
    hm = transmitted_w(m_pts, eta_gm)
    for i in range(3):
        for j in range(4):
            pe_list.append(e_pts[:, i])
            pm_list.append(m_pts[:, j])
            ok_list.append(e_valid[:, i])
            supplied = transmitted_w(he[:, i] + hm[:, j], eta_fd)
            eps_list.append(np.maximum(req - supplied, 0.0))
    # (B) one actuator at a breakpoint, the other closing the balance at P_p = target
    for target, eps, usable in (
        (demand0, np.zeros(n), np.ones(n, dtype=bool)),
        (np.zeros(n), np.maximum(req, 0.0), req > 0.0),
    ):
        for i in range(3):
            pm = required_input_w(target - he[:, i], eta_gm)
            pe_list.append(e_pts[:, i])
            pm_list.append(pm)
            ok_list.append(e_valid[:, i] & usable & (pm >= m_min - 1e-9) & (pm <= m_max + 1e-9))
            eps_list.append(eps)
        for j in range(4):
            pe = required_input_w(target - hm[:, j], eta_gb)
            pe_list.append(pe)
            pm_list.append(m_pts[:, j])
            ok_list.append(usable & (pe >= e_lo - 1e-9) & (pe <= e_hi + 1e-9))
            eps_list.append(eps)
    pe_all = np.stack(pe_list, axis=1)
    pm_all = np.clip(np.stack(pm_list, axis=1), m_min[:, None], m_max[:, None])
    pe_all = np.clip(pe_all, e_lo[:, None], e_hi[:, None])
    ok = np.stack(ok_list, axis=1)
    eps_all = np.stack(eps_list, axis=1)
    fuel = fuel_power_w(maps, pe_all, mode)
    p_i = internal_power_of_motor_w(maps, pm_all)
    cost = np.where(ok, fuel + slack_penalty * eps_all, np.inf)
    return Candidates(
        engine_power_w=pe_all,
        motor_power_w=pm_all,
        slack_power_w=eps_all,
        fuel_power_w=fuel,
        internal_power_w=p_i,
        cost_w=cost,
    )


def step_minimum(cands: Candidates, price: float) -> np.ndarray:
    """Index of the cheapest candidate of every step at a battery-energy price lambda [-].

    Ties go to the candidate with the lower P_i (the one that keeps more energy).
    """
    total = cands.cost_w + price * cands.internal_power_w
    best = np.min(total, axis=1, keepdims=True)
    tol = 1e-9 * np.maximum(1.0, np.abs(best))
    tied = total <= best + tol
    p_i = np.where(tied, cands.internal_power_w, np.inf)
    return np.argmin(p_i, axis=1)


def pick(cands: Candidates, index: np.ndarray) -> dict[str, np.ndarray]:
    """Gather the chosen candidate of every step."""
    rows = np.arange(index.size)
    return {
        'engine_power_w': cands.engine_power_w[rows, index],
        'motor_power_w': cands.motor_power_w[rows, index],
        'slack_power_w': cands.slack_power_w[rows, index],
        'fuel_power_w': cands.fuel_power_w[rows, index],
        'internal_power_w': cands.internal_power_w[rows, index],
        'cost_w': cands.cost_w[rows, index],
    }
