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

Convex maps (issue 11): the kinks of the fuel map join the engine's breakpoints, those of the
motor and battery maps (the latter mapped to P_m) the motor's, so the vertices stay complete.
Relaxed, the fuel is the convex hull of the engine-off point and the on-engine map: the line
from the origin to the best-efficiency point P* (the kink or end with the least P_f / P_e),
then the map itself (:func:`relaxed_knee_w`).

:func:`price_envelope` turns a table of candidates into every step's lower envelope over the
price, which is what the fast backend (:mod:`hev_ems.backends.fast`) solves with.
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from hev_ems.powertrain.model import (
    StepMaps,
    clear_tables,
    engine_fuel_w,
    engine_kinks_w,
    internal_battery_power_w,
    motor_electric_power_w,
    motor_kinks_w,
    motor_power_of_electric_w,
    per_root,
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

    C <= 26 for the paper's model (more with convex maps): candidates that no step of the cycle
    can use are left out.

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


_FIELD_NAMES = tuple(f.name for f in fields(Candidates))

def _cached(maps: StepMaps, kind: str, mode: EngineMode, slack_penalty: float,
            compute: Callable[[StepMaps], Any]) -> Any:
    """``compute(root)`` once per (root maps, kind, mode, k_eps): :func:`per_root`."""
    return per_root(maps, (kind, EngineMode(mode), float(slack_penalty)), compute)


def _engine_breakpoints(
    maps: StepMaps, mode: EngineMode
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Engine breakpoints (3 + P, N), their validity, and the engine's range (N,) x 2."""
    n = maps.steps
    zeros = np.zeros(n)
    p_max = maps.engine_max_power_w
    drag = maps.engine_drag_power_w
    avail = maps.engine_available
    always = np.ones(n, dtype=bool)
    never = np.zeros(n, dtype=bool)
    kinks = engine_kinks_w(maps).T  # (P, N); none without convex segments
    if mode is EngineMode.OFF:
        return np.stack([zeros, zeros, zeros]), np.stack([never, always, never]), zeros, zeros
    if mode is EngineMode.ON:
        points = np.concatenate((np.stack([-drag, zeros, p_max]), kinks))
        valid = np.concatenate((np.stack([avail, always, avail]),
                                np.broadcast_to(avail, kinks.shape)))
        return points, valid, np.where(avail, -drag, 0.0), np.where(avail, p_max, 0.0)
    points = np.stack([zeros, zeros, p_max])
    valid = np.stack([never, always, avail])
    if kinks.shape[0]:
        knee, _ = relaxed_knee_w(maps)
        extra = np.concatenate((knee[None, :], np.maximum(kinks, 0.0)))
        points = np.concatenate((points, extra))
        valid = np.concatenate((valid, np.broadcast_to(avail, extra.shape)))
    return points, valid, zeros, np.where(avail, p_max, 0.0)


def relaxed_knee_w(maps: StepMaps) -> tuple[np.ndarray, np.ndarray]:
    """The best-efficiency point P* of every step's fuel map and P_f(P*), (N,) x 2 [W].

    P* minimises P_f / P_e over the kinks in (0, P_e,max] and P_e,max (ties: the lowest);
    the relaxed engine's fuel is P_e P_f(P*) / P* below P* and the map above. P_e,max where
    the map has no convex segments (the Willans line's best point), 0 where unavailable.
    """
    p_max = maps.engine_max_power_w
    points = np.concatenate((engine_kinks_w(maps), p_max[:, None]), axis=1)
    fuel = engine_fuel_w(maps, points, steps_first=True)
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(points > 1e-9 * np.maximum(p_max, 1.0)[:, None], fuel / points, np.inf)
    best = np.argmin(ratio, axis=1)
    rows = np.arange(maps.steps)
    knee = np.where(maps.engine_available, points[rows, best], 0.0)
    return knee, np.where(maps.engine_available, fuel[rows, best], 0.0)


def relaxed_engine_on(maps: StepMaps, engine_power_w: np.ndarray) -> np.ndarray:
    """b_e of relaxed operating points, steps along axis 0: P_e / P* below P*, else 1."""
    p = np.asarray(engine_power_w, dtype=float)
    shape = (-1,) + (1,) * (p.ndim - 1)
    if maps.fuel_segment_slope is None:
        p_max = maps.engine_max_power_w.reshape(shape)
        return np.divide(p, p_max, out=np.zeros_like(p), where=p_max > 0.0)
    knee = relaxed_knee_w(maps)[0].reshape(shape)
    on = np.divide(p, knee, out=np.zeros_like(p), where=knee > 0.0)
    return np.minimum(on, 1.0)


def fuel_power_w(maps: StepMaps, engine_power_w: np.ndarray, mode: EngineMode) -> np.ndarray:
    """Fuel power of an engine power [W]: Eq. (1) when on, Eqs. (30)-(31) when relaxed.

    ``engine_power_w`` has the steps along its first axis and any number of columns.
    """
    p = np.asarray(engine_power_w, dtype=float)
    shape = (-1,) + (1,) * (p.ndim - 1)
    if mode is EngineMode.OFF:
        return np.zeros_like(p)
    if mode is EngineMode.ON:
        return engine_fuel_w(maps, p, steps_first=True)
    p_max = maps.engine_max_power_w.reshape(shape)
    if maps.fuel_segment_slope is not None:
        knee, knee_fuel = relaxed_knee_w(maps)
        line = p * np.divide(
            knee_fuel, knee, out=np.zeros(maps.steps), where=knee > 0.0
        ).reshape(shape)
        above = engine_fuel_w(maps, p, steps_first=True)
        fuel = np.where(p <= knee.reshape(shape), line, above)
        return np.where(p_max > 0.0, fuel, 0.0)
    slope = np.divide(
        maps.fuel_max_power_w,
        maps.engine_max_power_w,
        out=np.zeros(maps.steps),
        where=maps.engine_max_power_w > 0.0,
    ).reshape(shape)
    return np.where(p_max > 0.0, p * slope, 0.0)


def internal_power_of_motor_w(maps: StepMaps, motor_power_w: np.ndarray) -> np.ndarray:
    """P_i as a function of P_m with Eqs. (7), (11), (13) tight [W]; steps along axis 0."""
    # The model's maps are (N,): put the steps on the last axis so that they broadcast.
    p = np.asarray(motor_power_w, dtype=float).T
    return internal_battery_power_w(
        maps, motor_electric_power_w(maps, p) + maps.auxiliary_power_w
    ).T


def candidates(maps: StepMaps, mode: EngineMode, slack_penalty: float) -> Candidates:
    """Enumerate the candidate vertices of every step's LP for one engine mode.

    The tables of a cycle are computed once per (maps, k_eps), for the three modes at once
    (:func:`_all_candidates`), and kept in a small cache shared by the fast backend and TB-LP's
    price rule; a window of the maps (:meth:`~hev_ems.powertrain.model.StepMaps.window`) gets
    a slice of its root's tables. The arrays are read-only.
    """
    mode = EngineMode(mode)
    penalty = float(slack_penalty)
    table: Candidates = _cached(
        maps, 'candidates', mode, penalty,
        lambda root: _fill(root, 'candidates', mode, penalty, _all_candidates(root, penalty)))
    return table


def envelope(maps: StepMaps, mode: EngineMode, slack_penalty: float) -> PriceEnvelope:
    """:func:`price_envelope` of a mode's candidates over lambda in [0, k_eps], cached.

    The relaxed mode's envelope leaves out the candidates with request slack (the relaxed LP,
    Eq. 32, meets the request exactly). The three modes' envelopes are computed at once
    (:func:`_all_envelopes`). The fast backend's tables and TB-LP's price rule
    (:func:`hull_candidates`) share them.
    """
    mode = EngineMode(mode)
    penalty = float(slack_penalty)
    table: PriceEnvelope = _cached(
        maps, 'envelope', mode, penalty,
        lambda root: _fill(root, 'envelope', mode, penalty, _all_envelopes(root, penalty)))
    return table


def _fill(root: StepMaps, kind: str, mode: EngineMode, slack_penalty: float,
          tables: dict[EngineMode, Any]) -> Any:
    """Cache the other modes' tables of a computation of all three; return ``mode``'s."""
    for other, table in tables.items():
        if other is not mode:
            _cached(root, kind, other, slack_penalty, functools.partial(_given, table))
    return tables[mode]


def _given(table: Any, _root: StepMaps) -> Any:
    """A table already computed (for :func:`_cached`)."""
    return table


def _all_envelopes(maps: StepMaps, slack_penalty: float) -> dict[EngineMode, PriceEnvelope]:
    """The three modes' envelopes from one :func:`price_envelope` walk over their rows.

    The modes' (N, C) tables are stacked into one (3 N, max C) table (padded with inadmissible
    columns). Each row's walk only sees its own candidates, so every mode's envelope is the one
    a walk over its own table gives, bit for bit, once cut back to its own width.
    """
    n = maps.steps
    tables = [candidates(maps, mode, slack_penalty) for mode in EngineMode]
    width = max(t.cost_w.shape[1] for t in tables)
    cost = np.full((len(tables) * n, width), np.inf)
    internal = np.zeros((len(tables) * n, width))
    for k, (mode, t) in enumerate(zip(EngineMode, tables, strict=True)):
        c = t.cost_w
        if mode is EngineMode.RELAXED:
            c = np.where(t.slack_power_w > 0.0, np.inf, c)
        cost[k * n:(k + 1) * n, :c.shape[1]] = c
        internal[k * n:(k + 1) * n, :c.shape[1]] = t.internal_power_w
    env = price_envelope(cost, internal, slack_penalty)
    out = {}
    for k, mode in enumerate(EngineMode):
        rows = slice(k * n, (k + 1) * n)
        count = env.count[rows]
        cut = max(1, int(count.max(initial=0)))
        vertex = env.vertex[rows, :cut].copy()
        # A step without an admissible candidate sits at the mode's first usable column, as
        # a walk over the mode's own table puts it.
        used = np.flatnonzero(np.isfinite(cost[rows]).any(axis=0))
        vertex[count == 0] = used[0] if used.size else 0
        out[mode] = PriceEnvelope(vertex=vertex, event_price=env.event_price[rows, :cut].copy(),
                                  count=count.copy())
    return out


def hull_candidates(maps: StepMaps, mode: EngineMode, slack_penalty: float) -> Candidates:
    """The candidates at the vertices of each step's :func:`envelope` only, (N, W), cached.

    For every lambda in [0, k_eps] a step's cheapest candidate (c + lambda P_i) lies among
    them, so the price rule's per-step minima are those of the whole table at a fraction of
    the width (convex NEDC engine-on: 14 columns instead of 105).
    """
    mode = EngineMode(mode)
    penalty = float(slack_penalty)

    def compute(root: StepMaps) -> Candidates:
        cands = candidates(root, mode, penalty)
        vertex = envelope(root, mode, penalty).vertex
        return Candidates(**{name: np.ascontiguousarray(
            np.take_along_axis(getattr(cands, name), vertex, axis=1)) for name in _FIELD_NAMES})

    table: Candidates = _cached(maps, 'hull', mode, penalty, compute)
    return table


def clear_cache() -> None:
    """Forget every cached table of every cycle (benchmarks measure cold starts with it)."""
    clear_tables()


def _compute_candidates(maps: StepMaps, mode: EngineMode, slack_penalty: float) -> Candidates:
    """All candidates of all steps for one engine mode (:func:`_all_candidates` for three)."""
    e_pts, e_valid, e_lo, e_hi = _engine_breakpoints(maps, mode)
    m_pts = _motor_breakpoints(maps)
    rows = _vertex_rows(maps, e_pts, e_valid, e_lo, e_hi, m_pts, maps.motor_min_power_w,
                        maps.motor_max_power_w, maps.power_request_w)
    return _kept_candidates(maps, mode, slack_penalty, *rows)


def _all_candidates(maps: StepMaps, slack_penalty: float) -> dict[EngineMode, Candidates]:
    """:func:`_compute_candidates` of every mode, bit for bit, in one pass over 3 N columns.

    The modes differ only in their engine breakpoints: they are stacked along the step axis
    (padded with invalid points, which no candidate keeps), so the shared arithmetic runs once
    on arrays three times as long instead of three times on short ones (an online horizon's
    tables are small, and numpy's cost per call dominates them).
    """
    n = maps.steps
    parts = [_engine_breakpoints(maps, mode) for mode in EngineMode]
    height = max(part[0].shape[0] for part in parts)
    e_pts = np.zeros((height, len(parts) * n))
    e_valid = np.zeros((height, len(parts) * n), dtype=bool)
    for k, (pts, valid, _, _) in enumerate(parts):
        e_pts[:pts.shape[0], k * n:(k + 1) * n] = pts
        e_valid[:pts.shape[0], k * n:(k + 1) * n] = valid
    e_lo = np.concatenate([part[2] for part in parts])
    e_hi = np.concatenate([part[3] for part in parts])
    m_pts = _motor_breakpoints(maps)
    reps = len(parts)
    rows = _vertex_rows(maps, e_pts, e_valid, e_lo, e_hi, np.tile(m_pts, (1, reps)),
                        np.tile(maps.motor_min_power_w, reps),
                        np.tile(maps.motor_max_power_w, reps), np.tile(maps.power_request_w, reps))
    return {mode: _kept_candidates(maps, mode, slack_penalty,
                                   *(r[:, k * n:(k + 1) * n] for r in rows))
            for k, mode in enumerate(EngineMode)}


def _motor_breakpoints(maps: StepMaps) -> np.ndarray:
    """Motor breakpoints (4 + K, N): P_m,min, P_m0, 0, P_m,max and the kinks of its maps."""
    n = maps.steps
    m_min = maps.motor_min_power_w
    m0 = -maps.auxiliary_power_w / maps.generator_efficiency
    if maps.motor_segment_slope is not None:
        m0 = motor_power_of_electric_w(maps, np.full(n, -maps.auxiliary_power_w))
    m0 = np.clip(m0, m_min, 0.0)
    return np.concatenate((np.stack([m_min, m0, np.zeros(n), maps.motor_max_power_w]),
                           motor_kinks_w(maps).T))


def _vertex_rows(
    maps: StepMaps, e_pts: np.ndarray, e_valid: np.ndarray, e_lo: np.ndarray, e_hi: np.ndarray,
    m_pts: np.ndarray, m_min: np.ndarray, m_max: np.ndarray, req: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """P_e, P_m, admissibility and slack of every candidate, (R, M) each (steps last).

    The breakpoints and per-step arrays have M columns (the maps' N steps, or several copies of
    them); only the maps' scalar efficiencies are read.
    """
    eta_gb = maps.gearbox_efficiency
    eta_gm = maps.motor_gear_efficiency
    eta_fd = maps.final_drive_efficiency
    m = req.size
    n_e, n_m = e_pts.shape[0], m_pts.shape[0]
    demand0 = required_input_w(req, eta_fd)  # P_p that meets the request exactly (Eq. 16)
    he = transmitted_w(e_pts, eta_gb)
    hm = transmitted_w(m_pts, eta_gm)
    # (A) pairs of breakpoints (engine-major), slack = what they leave unmet
    supplied = transmitted_w(he[:, None, :] + hm[None, :, :], eta_fd).reshape(n_e * n_m, m)
    pe_list = [np.repeat(e_pts, n_m, axis=0)]
    pm_list = [np.tile(m_pts, (n_e, 1))]
    ok_list = [np.repeat(e_valid, n_m, axis=0)]
    eps_list = [np.maximum(req - supplied, 0.0)]
    # (B) one actuator at a breakpoint, the other closing the balance at P_p = target
    for target, eps, usable in (
        (demand0, np.zeros(m), np.ones(m, dtype=bool)),
        (np.zeros(m), np.maximum(req, 0.0), req > 0.0),
    ):
        pm = required_input_w(target - he, eta_gm)
        pe = required_input_w(target - hm, eta_gb)
        pe_list += [e_pts, pe]
        pm_list += [pm, m_pts]
        ok_list += [
            e_valid & usable & (pm >= m_min - 1e-9) & (pm <= m_max + 1e-9),
            usable & (pe >= e_lo - 1e-9) & (pe <= e_hi + 1e-9),
        ]
        eps_list.append(np.broadcast_to(eps, (n_e + n_m, m)))
    pm_all = np.clip(np.concatenate(pm_list), m_min, m_max)
    pe_all = np.clip(np.concatenate(pe_list), e_lo, e_hi)
    return pe_all, pm_all, np.concatenate(ok_list), np.concatenate(eps_list)


def _kept_candidates(
    maps: StepMaps, mode: EngineMode, slack_penalty: float, pe_all: np.ndarray,
    pm_all: np.ndarray, ok: np.ndarray, eps_all: np.ndarray,
) -> Candidates:
    """The candidate table of one mode from :func:`_vertex_rows`' (R, N) rows."""
    # Drop the candidates that no step can use (e.g. engine breakpoints with the engine off).
    keep = np.asarray(ok.any(axis=1))
    keep[0] |= not keep.any()
    if not keep.all():
        pe_all, pm_all, ok, eps_all = pe_all[keep], pm_all[keep], ok[keep], eps_all[keep]
    pe_t = np.ascontiguousarray(pe_all.T)
    eps_t = np.ascontiguousarray(eps_all.T)
    fuel = fuel_power_w(maps, pe_t, mode)
    cost = np.where(ok.T, fuel + slack_penalty * eps_t, np.inf)
    return Candidates(
        engine_power_w=pe_t,
        motor_power_w=np.ascontiguousarray(pm_all.T),
        slack_power_w=eps_t,
        fuel_power_w=fuel,
        internal_power_w=np.ascontiguousarray(internal_power_of_motor_w(maps, pm_all.T)),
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


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class PriceEnvelope:
    """Lower envelope of every step's candidate costs c + lambda P_i over lambda in [0, max].

    Step s runs vertex ``vertex[s, k]`` (a candidate index) for lambda between
    ``event_price[s, k]`` and ``event_price[s, k + 1]``; vertex 0 is optimal just above
    lambda = 0, and P_i decreases along the vertices. Columns past ``count`` repeat the last
    vertex with an infinite price, so that every column can be gathered.

    Attributes:
        vertex: candidate index of each vertex, (N, W).
        event_price: lambda at which the step switches to the vertex, (N, W); inf in column 0
            and past ``count``.
        count: number of vertices, (N,); 0 where the step has no admissible candidate.
    """

    vertex: np.ndarray
    event_price: np.ndarray
    count: np.ndarray


def price_envelope(
    cost_w: np.ndarray, internal_power_w: np.ndarray, max_price: float
) -> PriceEnvelope:
    """Lower envelope of c + lambda P_i over lambda in [0, max_price] for every step.

    A vectorised gift-wrapping walk along the lower convex hull of the points (P_i, c): start
    at the cheapest candidate at lambda = 0 (ties: the lowest P_i), then repeatedly move to
    the candidate of lower P_i that the rising price makes optimal first (ties: the lowest P_i,
    which skips collinear points), until that price reaches ``max_price``. Each move is one
    pass over the (N, C) table, and hulls have a handful of vertices, so this costs a few
    passes instead of the C^2 pairwise comparison.

    Args:
        cost_w: c per candidate, inf where inadmissible, (N, C) [W].
        internal_power_w: P_i per candidate, (N, C) [W].
        max_price: largest lambda of interest (k_eps) [-].

    Returns:
        The vertices of every step's envelope in the order the price visits them.
    """
    a = np.asarray(cost_w, dtype=float)
    b = np.asarray(internal_power_w, dtype=float)
    finite = np.isfinite(a)
    used = finite.any(axis=0)
    if not used.all():  # columns no step can use (e.g. engine points with the engine off)
        columns = np.flatnonzero(used)
        a, b, finite = a[:, columns], b[:, columns], finite[:, columns]
    else:
        columns = None
    n = a.shape[0]
    live = finite.any(axis=1)
    if a.shape[1] == 0:
        current = np.zeros(n, dtype=np.int64)
    else:
        best = np.min(a, axis=1, keepdims=True)
        current = np.argmin(np.where(finite & (a == best), b, np.inf), axis=1)
    vertices = [current]
    prices = [np.full(n, np.inf)]
    price = np.zeros(n)
    # Each pass works on the steps whose walk goes on, and on the candidates still below one of
    # their current vertices (P_i only falls along a walk): most hulls are short.
    walking = np.flatnonzero(live)
    cols = np.arange(a.shape[1])
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        while walking.size and cols.size:
            block = np.ix_(walking, cols)
            a_w, b_w = a[block], b[block]
            at = current[walking]
            a_c = a[walking, at][:, None]
            b_c = b[walking, at][:, None]
            below = finite[block] & (b_w < b_c)
            ratio = np.where(below, (a_w - a_c) / (b_c - b_w), np.inf)  # price at which they tie
            step_price = np.min(ratio, axis=1)
            going = step_price < max_price
            if not going.any():
                break
            tied = below & (ratio == step_price[:, None])
            following = cols[np.argmin(np.where(tied, b_w, np.inf), axis=1)]
            cols = cols[below[going].any(axis=0)]
            walking, step_price, following = walking[going], step_price[going], following[going]
            # Rounding may order two nearly collinear moves the wrong way; keep prices monotone.
            price = price.copy()
            price[walking] = np.maximum(step_price, price[walking])
            current = current.copy()
            current[walking] = following
            vertices.append(current)
            event = np.full(n, np.inf)
            event[walking] = price[walking]
            prices.append(event)
    vertex = np.stack(vertices, axis=1)
    if columns is not None:
        vertex = columns[vertex] if columns.size else np.zeros_like(vertex)
    event_price = np.stack(prices, axis=1)
    count = np.where(finite.any(axis=1), 1 + np.isfinite(event_price).sum(axis=1), 0)
    return PriceEnvelope(vertex=vertex, event_price=event_price, count=count)
