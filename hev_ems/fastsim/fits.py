"""Fits of FASTSim's component curves to hev_ems's convex model (pure numpy, no fastsim).

FASTSim 3 gives each component an efficiency as a function of the output power fraction, and no
speed dependence. hev_ems's maps are convex piecewise linear per shaft speed: the maximum of a
base line (the Willans line P_f = (P_e + P_e,0) / e, Eq. 1 of the paper; P_dc = P_m / eta_m;
P_i = P_b / eta_d) and extra affine segments (issue 11 item 1). A fit returns the segments
y >= slope x + intercept, the base first.

Two rules:

- ``hull``: lines of the lower convex envelope of the curve's points, drawn from the curve's
  value at zero output (for the engine: the engine-off point). The base is the envelope's first
  edge: for an engine the line through the origin and the best-efficiency point, e = eta_max,
  P_e,0 = 0. With K > 1 segments the map is the maximum of the base and the K - 1 further edge
  lines that minimise the squared relative error over the sampled curve (an exact dynamic
  program over the envelope's edges, :func:`choose_lines`). Every line lies below every sampled
  point, so the map never costs more than FASTSim's: its optimum is a lower bound on the fuel
  of any strategy on the (otherwise identical) vehicle.
- ``lsq``: one segment, least squares over the curve's power grid with the intercept held >= 0
  (our model's drag power and losses cannot be negative). FASTSim's maps fall in efficiency
  towards full load, so for them this is a line through the origin, e = a mean efficiency; it
  is exact nowhere in particular and neither a lower nor an upper bound. It takes one segment
  only: a least-squares convex fit would be no bound either, and the hull rule is the one whose
  optimum means something.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hev_ems.errors import ConfigError

SAMPLES = 401
"""Points at which a curve is sampled (linear interpolation between its grid points)."""

COLLINEAR_TOLERANCE = 1e-9
"""Envelope vertices whose turn is below this (relative) are dropped as round-off."""


class FitRule(enum.Enum):
    """How the affine segments are fitted to a curve (see the module docstring)."""

    HULL = 'hull'
    LSQ = 'lsq'


@dataclass(frozen=True, kw_only=True, slots=True)
class AffineSegment:
    """One segment y >= slope x + intercept of a convex piecewise-linear map.

    Attributes:
        slope: dy/dx [-].
        intercept: y at x = 0 [unit of y].
    """

    slope: float
    intercept: float

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Evaluate the segment."""
        return self.slope * np.asarray(x, dtype=float) + self.intercept


@dataclass(frozen=True, kw_only=True, slots=True)
class FitError:
    """How far a fit is from the curve, over the sampled range with x != 0.

    Attributes:
        max_rel: largest |fit - curve| / |curve| [-].
        rms_rel: root mean square of (fit - curve) / |curve| [-].
        worst_x: the x of the largest relative error [unit of x].
        signed_at_worst: (fit - curve) / |curve| there [-] (> 0: the fit costs more).
    """

    max_rel: float
    rms_rel: float
    worst_x: float
    signed_at_worst: float


def evaluate(segments: Sequence[AffineSegment], x: np.ndarray) -> np.ndarray:
    """The convex piecewise-linear map max_j (slope_j x + intercept_j)."""
    return np.max(np.stack([s(x) for s in segments]), axis=0)


def sample_curve(
    grid: Sequence[float], values: Sequence[float], scale: float,
    name: str = 'an efficiency curve',
) -> tuple[np.ndarray, np.ndarray]:
    """Sample an efficiency curve eta(x / scale) at :data:`SAMPLES` points of x in [0, scale].

    Args:
        grid: output power fractions of the curve [-], increasing from 0.
        values: efficiency at each fraction [-].
        scale: output power at fraction 1 [W].
        name: what the errors call the curve (FASTSim's field).

    Returns:
        (x, eta): output power [W] and efficiency [-].
    """
    g = np.asarray(grid, dtype=float)
    v = np.asarray(values, dtype=float)
    if g.ndim != 1 or g.shape != v.shape or g.size < 2 or np.any(np.diff(g) <= 0.0):
        raise ConfigError(f'{name} needs increasing power fractions, got '
                          f'{[float(f) for f in g.ravel()]}')
    wrong = np.flatnonzero(~((v > 0.0) & (v <= 1.0)))
    if wrong.size:
        raise ConfigError(f'{name}[{wrong[0]}] = {float(v[wrong[0]]):g}: efficiencies must '
                          'lie in (0, 1]')
    if not (math.isfinite(scale) and scale > 0.0):
        raise ConfigError(f'{name}: the power it is scaled by is {scale:g} W; it must be '
                          'positive')
    x = np.linspace(0.0, float(g[-1]), SAMPLES) * scale
    return x, np.interp(x / scale, g, v)


def fit_segments(
    x: np.ndarray, y: np.ndarray, rule: FitRule, segments: int = 1
) -> list[AffineSegment]:
    """Fit at most ``segments`` affine segments to a curve y(x), x increasing from x[0].

    The first segment is the base line through (x[0], y[0]) (the Willans line, a constant
    efficiency); the others, in increasing slope, are the extra segments of a convex map.

    Args:
        x: the curve's argument, increasing [unit of x].
        y: the curve's value at each x [unit of y].
        rule: the fit rule.
        segments: most segments K of the map, base included (fewer where the hull has fewer
            edges).

    Raises:
        ConfigError: ``segments`` is below 1, or above 1 with the lsq rule.
    """
    if isinstance(segments, bool) or not isinstance(segments, int) or segments < 1:
        raise ConfigError(f'segments = {segments!r} must be a whole number of at least 1')
    if rule is FitRule.LSQ and segments != 1:
        raise ConfigError(
            f'segments = {segments} with the lsq fit: least squares fits one affine segment '
            'per map (it is no bound, and neither would a convex least-squares map be); '
            'use the hull fit for more segments, or segments = 1'
        )
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if rule is FitRule.HULL:
        slope = float(np.min((y[1:] - y[0]) / (x[1:] - x[0])))
        base = AffineSegment(slope=slope, intercept=float(y[0] - slope * x[0]))
        if segments == 1:
            return [base]
        return [base, *choose_lines(envelope_lines(x, y)[1:], base, x, y, segments - 1)]
    design = np.column_stack([x, np.ones_like(x)])
    (slope, intercept), *_ = np.linalg.lstsq(design, y, rcond=None)
    if intercept < 0.0:
        slope, intercept = float(np.dot(x, y) / np.dot(x, x)), 0.0
    return [AffineSegment(slope=float(slope), intercept=float(intercept))]


def fit_two_sided(
    x: np.ndarray, y: np.ndarray, rule: FitRule, segments: int
) -> tuple[list[AffineSegment], list[AffineSegment]]:
    """Fits of a curve through the origin on each side: (x >= 0 side, x <= 0 side).

    The negative side is fitted mirrored (x -> -x keeps a convex curve convex) and mapped
    back; each list starts with its side's base line through the origin, then at most
    ``segments`` - 1 extra segments.
    """
    right = fit_segments(x[x >= 0.0], y[x >= 0.0], rule, segments)
    left = fit_segments(-x[x <= 0.0][::-1], y[x <= 0.0][::-1], rule, segments)
    return right, [AffineSegment(slope=-s.slope, intercept=s.intercept) for s in left]


def lower_envelope(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the vertices of the lower convex envelope of points (x, y), x increasing.

    Andrew's monotone chain; a vertex whose turn is within :data:`COLLINEAR_TOLERANCE` of
    straight is dropped, so that round-off on a straight stretch adds no edges.
    """
    hull: list[int] = []
    for k in range(x.size):
        while len(hull) >= 2:
            i, j = hull[-2], hull[-1]
            dx1, dy1 = x[j] - x[i], y[j] - y[i]
            dx2, dy2 = x[k] - x[j], y[k] - y[j]
            turn = dx1 * dy2 - dy1 * dx2  # > 0: a left (convex) turn at j
            if turn > COLLINEAR_TOLERANCE * (abs(dx1 * dy2) + abs(dy1 * dx2)):
                break
            hull.pop()
        hull.append(k)
    return np.asarray(hull)


def envelope_lines(x: np.ndarray, y: np.ndarray) -> list[AffineSegment]:
    """The lines of the lower convex envelope's edges, in increasing slope.

    Each line's intercept is lowered to min(y - slope x) over all points, so that it lies below
    every point also where round-off or a dropped vertex would put it a hair above.
    """
    v = lower_envelope(x, y)
    slopes = np.diff(y[v]) / np.diff(x[v])
    return [AffineSegment(slope=float(a), intercept=float(np.min(y - a * x))) for a in slopes]


def choose_lines(
    lines: Sequence[AffineSegment],
    base: AffineSegment,
    x: np.ndarray,
    y: np.ndarray,
    extra: int,
) -> list[AffineSegment]:
    """At most ``extra`` of ``lines`` that, with ``base``, best fit y: least squared rel. error.

    ``base`` and ``lines`` are supporting lines of a convex envelope in increasing slope. Over
    the points between two chosen consecutive lines their maximum is the map (the others lie
    lower there), so the error splits into one term per consecutive pair and a dynamic program
    over the lines finds the best subset exactly, O(extra m^2 n) for m lines and n points. A
    line is added only where it lowers the error.
    """
    all_lines = [base, *lines]
    m = len(all_lines)
    if m == 1 or extra < 1:
        return []
    keep = y != 0.0
    xs, ys = x[keep], y[keep]
    slope = np.array([s.slope for s in all_lines])
    intercept = np.array([s.intercept for s in all_lines])
    values = slope[:, None] * xs[None, :] + intercept[:, None]  # (m, n)
    # Each point's own edge: the last line that is (within round-off) the highest there.
    own = np.argmax(values >= values.max(axis=0) - 1e-12 * np.abs(ys), axis=0)
    own = np.maximum.accumulate(own)
    weight = 1.0 / ys**2
    # pair[i, j]: error of points on edges i..j-1 under max(line i, line j); tail[j]: edges >= j.
    pair = np.full((m, m), math.inf)
    for i in range(m - 1):
        both = np.maximum(values[i][None, :], values[i + 1:])  # (m - i - 1, n)
        terms = (both - ys) ** 2 * weight
        mask = (own[None, :] >= i) & (own[None, :] < np.arange(i + 1, m)[:, None])
        pair[i, i + 1:] = np.sum(terms * mask, axis=1)
    tail = np.array([np.sum(((values[j] - ys) ** 2 * weight)[own >= j]) for j in range(m)])
    best = np.full((extra + 1, m), math.inf)
    prev = np.zeros((extra + 1, m), dtype=int)
    best[0, 0] = 0.0
    for r in range(1, extra + 1):
        total = best[r - 1][:, None] + pair  # (from i, to j)
        prev[r] = np.argmin(total, axis=0)
        best[r] = total[prev[r], np.arange(m)]
    score = best + tail[None, :]
    r_best, j_best = 0, 0
    for r in range(1, extra + 1):
        j = int(np.argmin(score[r]))
        if score[r, j] < score[r_best, j_best] * (1.0 - 1e-9):
            r_best, j_best = r, j
    chosen = []
    while r_best > 0:
        chosen.append(j_best)
        j_best, r_best = int(prev[r_best, j_best]), r_best - 1
    return [all_lines[j] for j in reversed(chosen)]


def fit_error(segments: Sequence[AffineSegment], x: np.ndarray, y: np.ndarray) -> FitError:
    """Relative error of a fit against the curve where x != 0 and y != 0."""
    keep = (np.asarray(x) != 0.0) & (np.asarray(y) != 0.0)
    rel = (evaluate(segments, x[keep]) - y[keep]) / np.abs(y[keep])
    k = int(np.argmax(np.abs(rel)))
    return FitError(
        max_rel=float(abs(rel[k])),
        rms_rel=float(math.sqrt(np.mean(rel**2))),
        worst_x=float(x[keep][k]),
        signed_at_worst=float(rel[k]),
    )


def fuel_curve(x_w: np.ndarray, efficiency: np.ndarray, idle_fuel_w: float) -> np.ndarray:
    """FASTSim's fuel power P_f = P_e / eta(P_e) (+ idle fuel at zero output) [W]."""
    return np.where(x_w > 0.0, x_w / efficiency, idle_fuel_w)


def loss_curve(x_w: np.ndarray, efficiency: np.ndarray) -> np.ndarray:
    """Input power of a loss link, P_in = P_out / eta(P_out) [W] (0 at zero output)."""
    return np.where(x_w > 0.0, x_w / efficiency, 0.0)


def battery_internal_curve(x_w: np.ndarray, efficiency: np.ndarray) -> np.ndarray:
    """FASTSim's chemical battery power: P_b / eta discharging, eta P_b charging [W]."""
    return np.where(x_w > 0.0, x_w / efficiency, x_w * efficiency)
