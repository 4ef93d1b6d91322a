"""The economic terminal condition (issue 10): E_b[N] valued at a price instead of targeted."""

from __future__ import annotations

import numpy as np
import pytest

from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.problems import TIE_BREAK_PRICE, milp, relaxed, scheduled
from hev_ems.results import SLACK_TOLERANCE_J
from hev_ems.solution import SolveStatus

REL = 1e-6
PRICES = (0.0, 2.5, 3.0, 4.0)
WINDOWS = {'unbounded': {}, 'tight': (0.45, 0.55), 'wide': (0.2, 0.8)}


def _bounds(window: object, capacity: float) -> dict[str, float]:
    if not window:
        return {}
    low, high = window  # type: ignore[misc]
    return {'min_energy_j': low * capacity, 'max_energy_j': high * capacity}


@pytest.mark.parametrize('window', list(WINDOWS))
@pytest.mark.parametrize('price', PRICES)
def test_backends_agree_on_priced_problems(nedc_maps, capacity, price, window) -> None:  # noqa: ANN001
    """Relaxed and scheduled LPs: same status and objective (1e-6 relative) on both backends."""
    kw = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity,
              terminal_price=price, **_bounds(WINDOWS[window], capacity))
    schedule = np.random.default_rng(int(price * 10)).random(nedc_maps.steps) < 0.3
    for problem in (relaxed(nedc_maps, **kw), scheduled(nedc_maps, schedule, **kw)):
        fast, ref = FastBackend().solve(problem), HighsBackend().solve(problem)
        assert fast.status is ref.status is SolveStatus.OPTIMAL
        assert fast.objective == pytest.approx(ref.objective, rel=REL, abs=1e-3)
        e = fast.values['battery_energy_j']
        np.testing.assert_allclose(np.diff(e), -fast.values['internal_power_w']
                                   * nedc_maps.time_step_s, atol=1e-6)
        if problem.has_path_bounds:
            tol = 1e-6 * capacity
            assert problem.min_energy_j - tol <= e[1:].min()
            assert e[1:].max() <= problem.max_energy_j + tol
        assert fast.values['terminal_slack_j'][0] <= SLACK_TOLERANCE_J


def test_priced_objective_values_the_final_energy(nedc_maps, capacity) -> None:  # noqa: ANN001
    """The objective is fuel - (lambda + delta) E_N, and a higher price ends with more energy."""
    ends = []
    for price in (2.0, 3.0, 4.0):
        sol = FastBackend().solve(relaxed(nedc_maps, initial_energy_j=0.5 * capacity,
                                          target_energy_j=0.0, terminal_price=price))
        fuel = float(np.sum(sol.values['fuel_power_w']) * nedc_maps.time_step_s)
        end = float(sol.values['battery_energy_j'][-1])
        # the LP's cost on E_N is -(lambda + delta), delta the tie-break (problems.py)
        assert sol.objective == pytest.approx(fuel - (price + TIE_BREAK_PRICE) * end, rel=1e-9)
        ends.append(end)
    assert ends[0] < ends[1] < ends[2]


def test_price_outside_range_is_refused(nedc_maps, capacity) -> None:  # noqa: ANN001
    with pytest.raises(ValueError, match='terminal_price'):
        relaxed(nedc_maps, initial_energy_j=capacity / 2, target_energy_j=capacity / 2,
                terminal_price=-1.0)


def test_tblp_with_a_price_is_the_milp_without_path_bounds(ece_maps, capacity) -> None:  # noqa: ANN001
    """Priced and unbounded, every step decides alone: TB-LP's schedule is the MILP's."""
    kw = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity,
              terminal_price=3.0)
    result = tblp(ece_maps, FastBackend(), **kw)
    ref = HighsBackend().solve(milp(ece_maps, **kw))
    assert result.ok and ref.ok
    assert result.objective_j == pytest.approx(ref.objective, rel=REL, abs=1e-3)


def test_tblp_priced_end_outside_the_window_rides_the_bound(ece_maps, capacity) -> None:  # noqa: ANN001
    """A price that would charge past E_max ends exactly at E_max, on both backends."""
    maps = ece_maps.window(0, 60)
    kw = dict(initial_energy_j=0.5 * capacity, target_energy_j=0.5 * capacity,
              min_energy_j=0.45 * capacity, max_energy_j=0.505 * capacity, terminal_price=6.0)
    unbounded = tblp(maps, FastBackend(), initial_energy_j=0.5 * capacity,
                     target_energy_j=0.5 * capacity, terminal_price=6.0)
    assert unbounded.values['battery_energy_j'][-1] > 0.505 * capacity
    fast = tblp(maps, FastBackend(), **kw)
    ref = tblp(maps, HighsBackend(), **kw)
    assert fast.has_solution and ref.has_solution
    assert fast.values['battery_energy_j'][-1] == pytest.approx(0.505 * capacity, rel=1e-9)
    assert fast.objective_j == pytest.approx(ref.objective_j, rel=REL, abs=1e-3)
