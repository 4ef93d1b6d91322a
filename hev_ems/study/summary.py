"""A study's results read back: a summary table, fuel against battery capacity, Pareto fronts."""

from __future__ import annotations

import statistics
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hev_ems.study.store import read_results

J_PER_KWH = 3.6e6


def load(path: Path) -> list[dict[str, Any]]:
    """Rows of a results file, in case order."""
    return sorted(read_results(path), key=lambda r: r['case_index'])


def table(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One line per (cycle, method): cases, failures, fuel min / median / max, solve time."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r['cycle_name'] or r['bag'], r['method'])].append(r)
    out = []
    for (cycle, method), group in groups.items():
        ok = [r for r in group if r['error'] is None and r['fuel_g'] is not None]
        fuel = [r['fuel_g'] for r in ok]
        times = [r['solve_time_s'] for r in ok if r['solve_time_s'] is not None]
        out.append({
            'cycle': cycle, 'method': method, 'cases': len(group),
            'failed': len(group) - len(ok),
            'fuel_g_min': min(fuel) if fuel else None,
            'fuel_g_median': statistics.median(fuel) if fuel else None,
            'fuel_g_max': max(fuel) if fuel else None,
            'solve_time_s_median': statistics.median(times) if times else None,
        })
    return out


def format_table(lines: Sequence[Mapping[str, Any]]) -> str:
    """The summary table as text."""
    head = (f'{"cycle":<24}{"method":<8}{"cases":>7}{"failed":>7}{"fuel min g":>12}'
            f'{"median g":>10}{"max g":>10}{"solve ms":>10}')
    out = [head, '-' * len(head)]
    for x in lines:
        def g(key: str, scale: float = 1.0, x: Mapping[str, Any] = x) -> str:
            return '-' if x[key] is None else f'{scale * x[key]:.1f}'

        out.append(f'{x["cycle"][:23]:<24}{x["method"]:<8}{x["cases"]:>7}{x["failed"]:>7}'
                   f'{g("fuel_g_min"):>12}{g("fuel_g_median"):>10}{g("fuel_g_max"):>10}'
                   f'{g("solve_time_s_median", 1e3):>10}')
    return '\n'.join(out)


def _usable(rows: Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """Solved offline rows; the charge-sustaining ones when there are any."""
    ok = [r for r in rows if r['kind'] == 'offline' and r['error'] is None
          and r['fuel_g'] is not None]
    sustaining = [r for r in ok if abs(r['eb_target_frac'] - r['eb_start_frac']) < 1e-12]
    return sustaining or ok


def fuel_by_capacity(rows: Iterable[Mapping[str, Any]]
                     ) -> dict[str, tuple[list[float], list[float]]]:
    """Per cycle (and method): battery capacity [kWh] against the lowest fuel [l/100 km].

    The lowest over the other axes, among the charge-sustaining cases when there are any.
    """
    best: dict[str, dict[float, float]] = defaultdict(dict)
    usable = _usable(rows)
    methods = {r['method'] for r in usable}
    for r in usable:
        label = r['cycle_name'] + (f' ({r["method"]})' if len(methods) > 1 else '')
        kwh = r['battery_capacity_j'] / J_PER_KWH
        fuel = r['fuel_l_per_100km']
        if fuel is not None:
            best[label][kwh] = min(fuel, best[label].get(kwh, fuel))
    return {label: (sorted(v), [v[k] for k in sorted(v)]) for label, v in best.items()}


def pareto(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Fuel summed over the cycles against component size, one point per vehicle.

    A vehicle is on the front when no other vehicle needs as little fuel with components no
    larger (every varied numeric vehicle key counts as a size to minimise; gear ratios or a
    name, JSON text in the results, do not). Uses the first method and only vehicles solved on
    every cycle.

    Returns:
        {'keys': the size keys, 'points': [{'vehicle_hash', sizes..., 'fuel_g', 'front'}]}.
    """
    usable = _usable(rows)
    if not usable:
        return {'keys': [], 'points': []}
    method = usable[0]['method']
    keys = sorted(k for k in usable[0] if k.startswith('vehicle.') and all(
        isinstance(r[k], (int, float)) and not isinstance(r[k], bool) for r in usable))
    cycles = {r['cycle_hash'] for r in usable if r['method'] == method}
    per: dict[str, dict[str, float]] = defaultdict(dict)
    sizes: dict[str, dict[str, float]] = {}
    for r in usable:
        if r['method'] != method:
            continue
        fuel = per[r['vehicle_hash']]
        fuel[r['cycle_hash']] = min(r['fuel_g'], fuel.get(r['cycle_hash'], r['fuel_g']))
        sizes[r['vehicle_hash']] = {k: r[k] for k in keys}
    points: list[dict[str, Any]] = [{'vehicle_hash': v, **sizes[v], 'fuel_g': sum(f.values())}
                                    for v, f in per.items() if set(f) == cycles]
    for p in points:
        p['front'] = not any(
            q is not p and q['fuel_g'] <= p['fuel_g'] and all(q[k] <= p[k] for k in keys)
            and (q['fuel_g'] < p['fuel_g'] or any(q[k] < p[k] for k in keys))
            for q in points)
    return {'keys': keys, 'method': method, 'points': points}


def plots(rows: Sequence[Mapping[str, Any]], out: Path) -> dict[str, str]:
    """Fuel against battery capacity per cycle, and the Pareto front (PNG paths)."""
    from hev_ems.plotting import plot_lines, plot_pareto

    files = {}
    series = fuel_by_capacity(rows)
    if series and any(len(x) > 1 for x, _ in series.values()):
        files['fuel_by_capacity'] = str(plot_lines(
            out / 'fuel-by-capacity.png', series, 'usable battery capacity [kWh]',
            'fuel [l/100 km]', 'fuel against battery capacity (best over the other axes)'))
    front = pareto(rows)
    if front['keys'] and len(front['points']) > 1:
        files['pareto'] = str(plot_pareto(
            out / 'pareto.png', front['points'], front['keys'],
            f'fuel over all cycles ({front["method"]}) against component size'))
    return files
