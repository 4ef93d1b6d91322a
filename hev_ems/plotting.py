"""PNG figures of results (the only module that imports matplotlib)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from hev_ems.powertrain.cycles import Cycle  # noqa: E402
from hev_ems.powertrain.model import StepMaps  # noqa: E402
from hev_ems.results import StrategyResult  # noqa: E402
from hev_ems.units import J_PER_KWH, KMH_PER_M_S, W_PER_KW  # noqa: E402


def _save(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_solution(
    path: Path,
    result: StrategyResult,
    maps: StepMaps,
    cycle: Cycle,
    capacity_j: float,
    bounds_frac: tuple[float, float],
    title: str,
) -> Path:
    """Speed, power request, engine and motor power, engine on/off, battery energy and bounds."""
    t = cycle.time_s
    v = result.values
    fig, axes = plt.subplots(5, 1, figsize=(11, 11), sharex=True)
    axes[0].plot(t, maps.speed_m_s * KMH_PER_M_S, color='k', lw=1)
    axes[0].set_ylabel('speed [km/h]')
    axes[0].set_title(title)
    axes[1].plot(t, maps.power_request_w / W_PER_KW, color='k', lw=1)
    axes[1].set_ylabel('P_req [kW]')
    axes[2].plot(t, np.asarray(v['engine_power_w']) / W_PER_KW, label='engine P_e', lw=1)
    axes[2].plot(t, np.asarray(v['motor_power_w']) / W_PER_KW, label='motor P_m', lw=1)
    axes[2].set_ylabel('power [kW]')
    axes[2].legend(loc='upper left', fontsize=8)
    axes[3].step(t, result.engine_on.astype(int), where='post', color='tab:red', lw=1)
    axes[3].set_ylabel('engine on')
    axes[3].set_yticks([0, 1])
    te = np.arange(maps.steps + 1) * maps.time_step_s
    axes[4].plot(te, np.asarray(v['battery_energy_j']) / capacity_j, color='tab:green', lw=1.2)
    for frac in bounds_frac:
        axes[4].axhline(frac, color='gray', ls='-.', lw=1)
    axes[4].set_ylabel('E_b / capacity [-]')
    axes[4].set_xlabel('time [s]')
    for ax in axes:
        ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_threshold_curve(
    path: Path,
    thresholds: np.ndarray,
    objective_j: np.ndarray,
    feasible: np.ndarray,
    marks: Mapping[str, float],
    xlabel: str,
    title: str,
) -> Path:
    """J against the threshold (the paper's Fig. 9, measured), infeasible points marked.

    Left: the whole range; right: zoomed to within 3 % of the best feasible J, with the marks.
    """
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    th = np.asarray(thresholds)
    j = np.asarray(objective_j) / 1e6
    ok = np.asarray(feasible, dtype=bool)
    best = float(np.min(j[ok])) if ok.any() else float(np.min(j))
    styles = ['--', ':', '-.', (0, (5, 1))]
    colors = ['k', 'tab:green', 'tab:orange', 'tab:purple']
    for ax, zoom in ((axes[0], False), (axes[1], True)):
        ax.plot(th[ok], j[ok], 'o-', ms=3, label='feasible (no slack)')
        if (~ok).any():
            top = best * (1.03 if zoom else 1.6)
            ax.plot(th[~ok], np.minimum(j[~ok], top), 'x', color='tab:red',
                    label='infeasible (slack; clipped)')
        for i, (name, value) in enumerate(marks.items()):
            ax.axhline(value / 1e6, ls=styles[i % 4], lw=1.2, color=colors[i % 4],
                       label=f'{name}: {value / 1e6:.4f} MJ')
        if zoom:
            low = min([best, *(v / 1e6 for v in marks.values())])
            ax.set_ylim(low * 0.998, best * 1.03)
            ax.set_title('zoom: within 3 % of the best feasible J')
        else:
            ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel('J [MJ]')
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8, loc='center right')  # clear of the clipped marks at the top
    return _save(fig, path)


def plot_scan(
    path: Path,
    delta_frac: Sequence[float],
    fuel_g: Mapping[str, Sequence[float]],
    title: str,
) -> Path:
    """Fuel against the battery-energy change (the paper's Fig. 12), and gaps to the MILP."""
    has_milp = 'MILP' in fuel_g
    fig, axes = plt.subplots(
        2 if has_milp else 1, 1, figsize=(8, 7 if has_milp else 4.5), squeeze=False
    )
    ax = axes[0][0]
    for name, fuel in fuel_g.items():
        ax.plot(delta_frac, fuel, 'o-' if name == 'MILP' else 's-', ms=4, label=name)
    ax.set_xlabel('Delta E_b = E_b,target - E_b,0 [fraction of capacity]')
    ax.set_ylabel('fuel [g]')
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if has_milp:
        ax2 = axes[1][0]
        milp = np.asarray(fuel_g['MILP'], dtype=float)
        for name, fuel in fuel_g.items():
            if name != 'MILP':
                value = np.asarray(fuel, dtype=float)
                # no fuel at all (0 / 0): no difference where both burn none, else not drawn
                ratio = np.divide(value, milp, out=np.where(value == milp, 1.0, np.nan),
                                  where=milp > 0.0)
                ax2.plot(
                    delta_frac,
                    (ratio - 1.0) * 100,
                    's-',
                    ms=4,
                    label=name,
                )
        ax2.set_xlabel('Delta E_b [fraction of capacity]')
        ax2.set_ylabel('fuel above MILP [%]')
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=8)
    return _save(fig, path)


def plot_battery_traces(
    path: Path,
    traces: Mapping[str, np.ndarray],
    time_step_s: float,
    capacity_j: float,
    bounds_frac: tuple[float, float],
    title: str,
) -> Path:
    """Battery energy of several strategies on one cycle."""
    fig, ax = plt.subplots(figsize=(11, 4.5))
    for name, energy in traces.items():
        e = np.asarray(energy)
        ax.plot(np.arange(e.size) * time_step_s, e / capacity_j, lw=1.2, label=name)
    for frac in bounds_frac:
        ax.axhline(frac, color='gray', ls='-.', lw=1)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('E_b / capacity [-]')
    ax.set_title(title)
    ax.grid(alpha=0.3)
    # beside the axes: inside, it covered the upper bound's line
    ax.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path)


def plot_closed_loop(
    path: Path,
    *,
    time_step_s: float,
    speed_m_s: np.ndarray,
    engine_on: np.ndarray,
    motor_power_w: np.ndarray,
    battery_energy_j: np.ndarray,
    reference_energy_j: np.ndarray | None,
    solve_time_s: np.ndarray,
    time_budget_s: float,
    capacity_j: float,
    bounds_frac: tuple[float, float],
    title: str,
    end_reference_energy_j: np.ndarray | None = None,
) -> Path:
    """A closed-loop run: speed, engine, motor, battery, and solve time against the budget.

    The battery panel also shows the offline optimum's trajectory when given, and the offline
    plan that ends where the drive ended (``end_reference_energy_j``).
    """
    n = np.asarray(engine_on).size
    t = np.arange(n) * time_step_s
    fig, axes = plt.subplots(5, 1, figsize=(11, 11), sharex=True)
    axes[0].plot(t, np.asarray(speed_m_s)[:n] * KMH_PER_M_S, color='k', lw=1)
    axes[0].set_ylabel('speed [km/h]')
    axes[0].set_title(title)
    axes[1].step(t, np.asarray(engine_on, dtype=int), where='post', color='tab:red', lw=1)
    axes[1].set_ylabel('engine on')
    axes[1].set_yticks([0, 1])
    axes[2].plot(t, np.asarray(motor_power_w) / W_PER_KW, color='tab:blue', lw=1)
    axes[2].set_ylabel('motor P_m [kW]')
    te = np.arange(np.asarray(battery_energy_j).size) * time_step_s
    axes[3].plot(te, np.asarray(battery_energy_j) / capacity_j, color='tab:green', lw=1.2,
                 label='closed loop')
    if reference_energy_j is not None:
        tr = np.arange(np.asarray(reference_energy_j).size) * time_step_s
        axes[3].plot(tr, np.asarray(reference_energy_j) / capacity_j, color='k', ls='--',
                     lw=1, label='offline MILP')
    if end_reference_energy_j is not None:
        tr = np.arange(np.asarray(end_reference_energy_j).size) * time_step_s
        axes[3].plot(tr, np.asarray(end_reference_energy_j) / capacity_j, color='tab:orange',
                     ls=':', lw=1.2, label='offline TB-LP ending where the drive did')
    for frac in bounds_frac:
        axes[3].axhline(frac, color='gray', ls='-.', lw=1)
    axes[3].set_ylabel('E_b / capacity [-]')
    axes[3].legend(loc='best', fontsize=8)
    st = np.asarray(solve_time_s) * 1e3
    axes[4].plot(np.arange(st.size) * time_step_s, st, '.', ms=2, color='tab:purple')
    axes[4].axhline(time_budget_s * 1e3, color='tab:red', ls='--', lw=1, label='budget')
    axes[4].set_yscale('log')
    axes[4].set_ylabel('solve time [ms]')
    axes[4].set_xlabel('time [s]')
    axes[4].legend(loc='upper left', fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_lines(
    path: Path,
    series: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    xlabel: str,
    ylabel: str,
    title: str,
    logx: bool = False,
) -> Path:
    """One line with markers per labelled (x, y) series (studies, tuning)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, (x, y) in series.items():
        ax.plot(x, y, marker='o', label=label)
    if logx:
        ax.set_xscale('log')
    elif all(float(v).is_integer() for x, _ in series.values() for v in x):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # steps: no 12.5
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_pareto(
    path: Path, points: Sequence[Mapping[str, float]], keys: Sequence[str], title: str
) -> Path:
    """Fuel against the first size key, coloured by the second; the front drawn as a line.

    Keys in J and W are shown in kWh and kW, as the rest of the study's plots.
    """
    fig, ax = plt.subplots(figsize=(8, 4.5))
    (xlabel, xscale), colour = _size_axis(keys[0]), _size_axis(keys[1]) if len(keys) > 1 else None
    x = np.array([p[keys[0]] for p in points], dtype=float) * xscale
    y = np.array([p['fuel_g'] for p in points], dtype=float)
    c = None
    if colour is not None:
        c = np.array([p[keys[1]] for p in points], dtype=float) * colour[1]
    sc = ax.scatter(x, y, c=c, cmap='viridis', s=25)
    if colour is not None:
        fig.colorbar(sc, ax=ax, label=colour[0])
    front = np.array([bool(p['front']) for p in points])
    order = np.argsort(x[front])
    ax.plot(x[front][order], y[front][order], 'r-', marker='s', mfc='none', label='Pareto front')
    ax.set_xlabel(xlabel)
    ax.set_ylabel('fuel over all cycles [g]')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _size_axis(key: str) -> tuple[str, float]:
    """A varied vehicle key's axis label and the factor from its SI unit to the one shown."""
    name = key.removeprefix('vehicle.')
    for suffix, unit, factor in (('_j', 'kWh', 1.0 / J_PER_KWH), ('_w', 'kW', 1.0 / W_PER_KW),
                                 ('_kg', 'kg', 1.0), ('_m2', 'm2', 1.0)):
        if name.endswith(suffix):
            return f'{name.removesuffix(suffix)} [{unit}]', factor
    return name, 1.0


def plot_fastsim_compare(
    path: Path,
    labels: Sequence[str],
    fuel_l_per_100km: Sequence[float],
    at_target_l_per_100km: Sequence[float],
    recost_l_per_100km: Sequence[float],
    battery_miss_wh: Sequence[float],
    tractive_j_per_km: tuple[float, float],
    title: str,
) -> Path:
    """FASTSim against hev_ems: fuel per method (own model and FASTSim's map), tractive energy.

    The first row is FASTSim's own simulation. A method that ends off FASTSim's net battery
    change (ECMS) shows its fuel as driven, a mark at its fuel valued at the target (what the
    table's saving uses) and the miss under its name.
    """
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5), gridspec_kw={'width_ratios': [3, 1]})
    x = np.arange(len(labels))
    ax0.bar(x[:1] - 0.2, fuel_l_per_100km[:1], 0.4, color='tab:gray',
            label="FASTSim's own simulation")
    ax0.bar(x[1:] - 0.2, fuel_l_per_100km[1:], 0.4, color='tab:blue',
            label='hev_ems, own model (as driven)')
    ax0.bar(x + 0.2, recost_l_per_100km, 0.4, color='tab:orange',
            label="engine power costed on FASTSim's map")
    miss = [i for i, m in enumerate(battery_miss_wh) if abs(m) > 0.5]
    if miss:
        ax0.scatter(x[miss] - 0.2, [at_target_l_per_100km[i] for i in miss], marker='_', s=400,
                    linewidths=2.5, color='black', zorder=3,
                    label="own model, valued at FASTSim's battery change")
    names = [f'{name}\n(ends {battery_miss_wh[i]:+.0f} Wh)' if i in miss else name
             for i, name in enumerate(labels)]
    ax0.set_xticks(x, names)
    ax0.set_ylabel('fuel [l/100 km]')
    top = max(v for v in (*fuel_l_per_100km, *recost_l_per_100km) if np.isfinite(v))
    ax0.set_ylim(0.0, 1.45 * top)  # room for the legend above the bars
    ax0.set_title(title, fontsize=10)
    ax0.legend(fontsize=8, loc='upper center', ncol=2)
    ax1.bar([0, 1], [t / 3600.0 for t in tractive_j_per_km], color=['tab:gray', 'tab:blue'])
    ax1.set_xticks([0, 1], ['FASTSim', 'hev_ems'])
    ax1.set_ylabel('tractive energy [Wh/km]')
    for ax in (ax0, ax1):
        ax.grid(alpha=0.3, axis='y')
    return _save(fig, path)
