"""What the fast backend's speed-ups must not change (issue 5).

The per-step envelopes come from a gift-wrapping walk (:func:`hev_ems.stepopt.price_envelope`)
instead of the pairwise O(C^2) comparison; candidate tables are cached per cycle and shared with
TB-LP; modes are built lazily. Each is checked against the straightforward method it replaced.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.powertrain.model import StepMaps
from hev_ems.problems import relaxed, scheduled
from hev_ems.stepopt import (
    EngineMode,
    _compute_candidates,
    candidates,
    clear_cache,
    envelope,
    price_envelope,
)


def pairwise_envelope(
    a: np.ndarray, b: np.ndarray, max_price: float
) -> tuple[list[list[int]], list[list[float]]]:
    """The envelope by comparing every pair of candidates (the method price_envelope replaced).

    Returns, per step, the active candidates in the order lambda visits them (P_i descending)
    and the prices at which the second, third, ... become optimal.
    """
    n, c = a.shape
    finite = np.isfinite(a)
    a_c, a_d = a[:, :, None], a[:, None, :]
    b_c, b_d = b[:, :, None], b[:, None, :]
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        ratio = (a_d - a_c) / (b_c - b_d)  # c beats d for lambda <= ratio if b_c > b_d
    fin_d = finite[:, None, :]
    upper = np.where((b_d < b_c) & fin_d, ratio, np.inf).min(axis=2)
    lower = np.where((b_d > b_c) & fin_d, ratio, -np.inf).max(axis=2)
    idx = np.arange(c)
    same = (b_d == b_c) & fin_d & ~np.eye(c, dtype=bool)[None, :, :]
    beaten = same & ((a_d < a_c) | ((a_d == a_c) & (idx[None, None, :] < idx[None, :, None])))
    lo = np.maximum(lower, 0.0)
    hi = np.minimum(upper, max_price)
    active = finite & ~beaten.any(axis=2) & (lo < hi)
    vertices, prices = [], []
    for s in range(n):
        act = np.flatnonzero(active[s])
        act = act[np.argsort(-b[s, act], kind='stable')]
        vertices.append([int(k) for k in act])
        prices.append([float(lo[s, k]) for k in act[1:]])
    return vertices, prices


def walk(
    a: np.ndarray, b: np.ndarray, max_price: float
) -> tuple[list[list[int]], list[list[float]]]:
    env = price_envelope(a, b, max_price)
    vertices = [[int(v) for v in env.vertex[s, : env.count[s]]] for s in range(a.shape[0])]
    prices = [[float(p) for p in env.event_price[s, 1 : env.count[s]]] for s in range(a.shape[0])]
    return vertices, prices


@st.composite
def tables(draw, integer: bool):  # noqa: ANN001, ANN201
    n = draw(st.integers(1, 6))
    c = draw(st.integers(1, 12))
    if integer:  # small integers: many exact ties, duplicates and collinear points
        values = st.integers(-6, 6).map(float)
    else:
        values = st.floats(-1e5, 1e5, allow_nan=False, allow_subnormal=False)
    a = draw(hnp.arrays(float, (n, c), elements=values))
    b = draw(hnp.arrays(float, (n, c), elements=values))
    a[draw(hnp.arrays(bool, (n, c)))] = np.inf  # inadmissible candidates, maybe whole steps
    a = a - np.min(np.where(np.isfinite(a), a, np.inf), initial=0.0)  # keep a few costs at 0
    return a, b, draw(st.sampled_from([0.5, 3.0, 100.0]))


@settings(max_examples=300, deadline=None)
@given(case=tables(integer=True))
def test_walk_equals_pairwise_with_exact_ties(case) -> None:  # noqa: ANN001
    """Same vertices (the same candidates, tie-breaking included) and the same prices."""
    a, b, max_price = case
    assert walk(a, b, max_price) == pairwise_envelope(a, b, max_price)


@settings(max_examples=300, deadline=None)
@given(case=tables(integer=False))
def test_walk_is_the_lower_envelope(case) -> None:  # noqa: ANN001
    """At every price the walk's vertex costs what the cheapest candidate costs."""
    a, b, max_price = case
    env = price_envelope(a, b, max_price)
    ref_vertices, ref_prices = pairwise_envelope(a, b, max_price)
    rows = np.arange(a.shape[0])
    feasible = np.isfinite(a).any(axis=1)
    assert np.array_equal(env.count > 0, feasible)
    probes = np.unique(
        np.concatenate([np.linspace(0.0, max_price, 41)] + [np.asarray(p) for p in ref_prices])
    )
    for lam in probes[probes <= max_price]:
        k = np.sum(env.event_price <= lam, axis=1)  # the vertex whose interval holds lam
        v = env.vertex[rows, k]
        got = a[rows, v] + lam * b[rows, v]
        best = np.min(a + lam * b, axis=1)
        scale = 1e-9 * (np.abs(a).max(initial=0, where=np.isfinite(a)) + lam * np.abs(b).max())
        np.testing.assert_allclose(got[feasible], best[feasible], rtol=0, atol=scale + 1e-9)
    # Event prices are increasing and inside (0, max_price).
    for s in range(a.shape[0]):
        p = env.event_price[s, 1 : env.count[s]]
        assert np.all(np.diff(p) >= 0) and np.all((p >= 0) & (p < max_price))
    # The hull has as many vertices as the pairwise method finds, up to nearly collinear points.
    assert sum(env.count) <= sum(len(v) for v in ref_vertices) + a.shape[0]


def test_walk_equals_pairwise_on_cycle_tables(nedc_maps: StepMaps) -> None:
    for mode in EngineMode:
        cands = candidates(nedc_maps, mode, 100.0)
        a = cands.cost_w
        if mode is EngineMode.RELAXED:
            a = np.where(cands.slack_power_w > 0.0, np.inf, a)
        got_v, got_p = walk(a, cands.internal_power_w, 100.0)
        ref_v, ref_p = pairwise_envelope(a, cands.internal_power_w, 100.0)
        # Nearly collinear candidates may enter or leave by rounding; the costs must agree.
        same = sum(g == r for g, r in zip(got_v, ref_v, strict=True))
        assert same >= 0.99 * len(ref_v)
        for g, r in zip(got_p, ref_p, strict=True):
            if len(g) == len(r):
                np.testing.assert_allclose(g, r, rtol=1e-9, atol=1e-12)


def test_candidates_cache_and_windows(nedc_maps: StepMaps) -> None:
    clear_cache()
    for mode in EngineMode:
        first = candidates(nedc_maps, mode, 100.0)
        assert candidates(nedc_maps, mode, 100.0) is first  # cached
        assert candidates(nedc_maps, mode, 50.0) is not first  # k_eps is part of the key
        assert not first.cost_w.flags.writeable
        window = nedc_maps.window(200, 500)
        cut = candidates(window, mode, 100.0)
        direct = _compute_candidates(window, mode, 100.0)
        # Same operating points: the costs at every price agree (columns may differ, since
        # the window's table keeps the root's columns).
        for lam in (0.0, 1.0, 2.5, 5.0, 99.0):
            np.testing.assert_array_equal(
                np.min(cut.cost_w + lam * cut.internal_power_w, axis=1),
                np.min(direct.cost_w + lam * direct.internal_power_w, axis=1),
            )
        assert np.shares_memory(cut.cost_w, first.cost_w)


def test_candidate_columns_no_step_can_use_are_dropped(nedc_maps: StepMaps) -> None:
    off = candidates(nedc_maps, EngineMode.OFF, 100.0)
    assert off.cost_w.shape[1] < 26
    assert np.isfinite(off.cost_w).any(axis=0).all()


def test_fresh_and_warm_backends_agree(nedc_maps: StepMaps, capacity: float) -> None:
    """Lazily built modes, cached tables and a cold start give the same plan, bit for bit."""
    bounds = dict(
        initial_energy_j=0.5 * capacity,
        target_energy_j=0.5 * capacity,
        min_energy_j=0.4 * capacity,
        max_energy_j=capacity,
    )
    clear_cache()
    warm = FastBackend()
    first = tblp(nedc_maps, warm, **bounds)
    again = tblp(nedc_maps, warm, **bounds)
    fresh = tblp(nedc_maps, FastBackend(), **bounds)
    assert first.objective_j == again.objective_j == fresh.objective_j
    assert np.array_equal(first.engine_on, fresh.engine_on)


def test_relaxed_and_scheduled_solves_share_one_table(
    nedc_maps: StepMaps, capacity: float
) -> None:
    """The three modes' tables are built together, once per cycle, and read by every solve."""
    clear_cache()
    fb = FastBackend()
    e0 = 0.5 * capacity
    sol = fb.solve(relaxed(nedc_maps, initial_energy_j=e0, target_energy_j=e0))
    stack = fb._cache[0].stack
    assert sol.ok and stack is not None and stack.feasible.shape == (3, nedc_maps.steps)
    problem = scheduled(nedc_maps, nedc_maps.engine_available, initial_energy_j=e0,
                        target_energy_j=e0)
    sol = fb.solve(problem)
    assert sol.ok and fb._cache[0].stack is stack
    clear_cache()
    fresh = FastBackend().solve(problem)  # the scheduled LP alone, on new tables
    assert fresh.objective == sol.objective
    for name in sol.values:
        np.testing.assert_array_equal(fresh.values[name], sol.values[name])


def _other_maps(maps: StepMaps, vehicle_file: str | None, window: tuple[int, int] | None
                ) -> StepMaps:
    """Maps of the paper-style or the convex (default) vehicle, or a window as maps of its own.

    'overload': the paper-style vehicle asked to drive at three times the power, never braking, so
    that the relaxed mode has steps without any candidate (a request beyond what it can meet)
    and never uses the first candidate (full regeneration).
    """
    if vehicle_file == 'overload':
        maps = dataclasses.replace(maps, power_request_w=3.0 * np.abs(maps.power_request_w)
                                   + 1e3)
    elif vehicle_file is not None:
        from pathlib import Path

        from hev_ems.powertrain.config import load_vehicle
        from hev_ems.powertrain.cycles import nedc
        from hev_ems.powertrain.model import step_maps

        maps = step_maps(load_vehicle(Path(__file__).parents[1] / vehicle_file), nedc())
    if window is None:
        return maps
    cut = maps.window(*window)
    return StepMaps(**{name: getattr(cut, name) for name in StepMaps.__slots__
                       if name != 'origin'})  # type: ignore[attr-defined]


@pytest.mark.parametrize('vehicle_file', [None, 'config/vehicle.yaml', 'overload'])
@pytest.mark.parametrize('window', [None, (300, 420), (0, 5)])
def test_modes_built_together_equal_each_built_alone(
    nedc_maps: StepMaps, vehicle_file: str | None, window: tuple[int, int] | None
) -> None:
    """One pass over the three modes gives each mode's candidates and envelope bit for bit."""
    maps = _other_maps(nedc_maps, vehicle_file, window)
    for penalty in (100.0, 7.5):
        clear_cache()
        for mode in EngineMode:
            alone = _compute_candidates(maps, mode, penalty)
            together = candidates(maps, mode, penalty)
            for name in ('engine_power_w', 'motor_power_w', 'slack_power_w', 'fuel_power_w',
                         'internal_power_w', 'cost_w'):
                np.testing.assert_array_equal(getattr(together, name), getattr(alone, name))
            cost = alone.cost_w
            if mode is EngineMode.RELAXED:  # the relaxed LP meets the request (Eq. 32)
                cost = np.where(alone.slack_power_w > 0.0, np.inf, cost)
            own = price_envelope(cost, alone.internal_power_w, penalty)
            env = envelope(maps, mode, penalty)
            if vehicle_file == 'overload' and window is None and mode is EngineMode.RELAXED:
                # the case these maps exist for
                assert (own.count == 0).any() and own.vertex[own.count == 0].min() > 0
            for name in ('vertex', 'event_price', 'count'):
                np.testing.assert_array_equal(getattr(env, name), getattr(own, name))


@pytest.mark.parametrize('target', [0.3, 0.5, 0.7])
@settings(
    max_examples=20,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(seed=st.integers(0, 2**16))
def test_window_solves_match_root_solves(
    seed: int, target: float, nedc_maps: StepMaps, capacity: float
) -> None:
    """A window solved with the root's cached tables equals the window solved on its own."""
    rng = np.random.default_rng(seed)
    start = int(rng.integers(0, nedc_maps.steps - 50))
    stop = int(rng.integers(start + 20, nedc_maps.steps + 1))
    window = nedc_maps.window(start, stop)
    copy = StepMaps(
        **{name: getattr(window, name) for name in StepMaps.__slots__ if name != 'origin'}
    )  # type: ignore[attr-defined]
    sched = rng.random(window.steps) < 0.5
    e0 = 0.5 * capacity
    e1 = e0 + (target - 0.5) * 0.05 * capacity
    fb = FastBackend()
    fb.solve(
        scheduled(nedc_maps, nedc_maps.engine_available, initial_energy_j=e0, target_energy_j=e0)
    )  # root tables built
    a = fb.solve(scheduled(window, sched, initial_energy_j=e0, target_energy_j=e1))
    b = FastBackend().solve(scheduled(copy, sched, initial_energy_j=e0, target_energy_j=e1))
    assert a.objective == b.objective
    for name in a.values:
        np.testing.assert_array_equal(a.values[name], b.values[name])
