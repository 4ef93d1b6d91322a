"""Fits of FASTSim's component curves to hev_ems's current model (pure numpy, no fastsim).

FASTSim 3 gives each component an efficiency as a function of the output power fraction, and no
speed dependence. hev_ems's model is affine per shaft speed: the Willans line
P_f = (P_e + P_e,0) / e (Eq. 1 of the paper), P_dc = P_m / eta_m, P_i = P_b / eta_d. A fit
returns a list of affine segments y >= slope x + intercept, so that the convex piecewise-linear
maps of issue 11 item 1 can take more than one; for now every fit returns exactly one.

Two rules for the one segment:

- ``hull``: the first segment of the lower convex envelope of the curve's points, drawn from the
  curve's value at zero output (for the engine: the engine-off point). For an engine this is the
  line through the origin and the best-efficiency point, e = eta_max, P_e,0 = 0. It lies below
  the curve everywhere, so a model built from it never costs more than FASTSim's map: its
  optimum is a lower bound on the fuel of any strategy on the (otherwise identical) vehicle.
- ``lsq``: least squares over the curve's power grid with the intercept held >= 0 (our model's
  drag power and losses cannot be negative). FASTSim's maps fall in efficiency towards full
  load, so for them this is a line through the origin, e = a mean efficiency; it is exact
  nowhere in particular and neither a lower nor an upper bound.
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


class FitRule(enum.Enum):
    """How one affine segment is fitted to a curve (see the module docstring)."""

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
    """How far a fit is from the curve, over the sampled range with x > 0.

    Attributes:
        max_rel: largest |fit - curve| / curve [-].
        rms_rel: root mean square of (fit - curve) / curve [-].
        worst_x: the x of the largest relative error [unit of x].
        signed_at_worst: (fit - curve) / curve there [-] (> 0: the fit costs more).
    """

    max_rel: float
    rms_rel: float
    worst_x: float
    signed_at_worst: float


def evaluate(segments: Sequence[AffineSegment], x: np.ndarray) -> np.ndarray:
    """The convex piecewise-linear map max_j (slope_j x + intercept_j)."""
    return np.max(np.stack([s(x) for s in segments]), axis=0)


def sample_curve(
    grid: Sequence[float], values: Sequence[float], scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sample an efficiency curve eta(x / scale) at :data:`SAMPLES` points of x in [0, scale].

    Args:
        grid: output power fractions of the curve [-], increasing from 0.
        values: efficiency at each fraction [-].
        scale: output power at fraction 1 [W].

    Returns:
        (x, eta): output power [W] and efficiency [-].
    """
    g = np.asarray(grid, dtype=float)
    v = np.asarray(values, dtype=float)
    if g.ndim != 1 or g.shape != v.shape or g.size < 2 or np.any(np.diff(g) <= 0.0):
        raise ConfigError(f'an efficiency curve needs increasing fractions, got {list(g)}')
    if np.any(v <= 0.0) or np.any(v > 1.0):
        raise ConfigError(f'efficiencies must lie in (0, 1], got {list(v)}')
    x = np.linspace(0.0, float(g[-1]), SAMPLES) * scale
    return x, np.interp(x / scale, g, v)


def fit_segments(
    x: np.ndarray, y: np.ndarray, rule: FitRule, segments: int = 1
) -> list[AffineSegment]:
    """Fit ``segments`` affine segments to a curve y(x), x >= 0 increasing, y(x[0]) >= 0.

    Raises:
        ConfigError: more than one segment (convex multi-segment maps are issue 11 item 1).
    """
    if segments != 1:
        raise ConfigError(
            f'segments = {segments}: the current model takes one affine segment per map; '
            'multi-segment convex maps are not implemented yet'
        )
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if rule is FitRule.HULL:
        slope = float(np.min((y[1:] - y[0]) / (x[1:] - x[0])))
        return [AffineSegment(slope=slope, intercept=float(y[0] - slope * x[0]))]
    design = np.column_stack([x, np.ones_like(x)])
    (slope, intercept), *_ = np.linalg.lstsq(design, y, rcond=None)
    if intercept < 0.0:
        slope, intercept = float(np.dot(x, y) / np.dot(x, x)), 0.0
    return [AffineSegment(slope=float(slope), intercept=float(intercept))]


def fit_error(segments: Sequence[AffineSegment], x: np.ndarray, y: np.ndarray) -> FitError:
    """Relative error of a fit against the curve where x > 0 and y > 0."""
    keep = (np.asarray(x) > 0.0) & (np.asarray(y) > 0.0)
    rel = (evaluate(segments, x[keep]) - y[keep]) / y[keep]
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
