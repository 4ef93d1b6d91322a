"""Battery boundary conditions as fractions of the usable capacity, validated in one place."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TypedDict

from hev_ems.errors import ConfigError


class EnergyBounds(TypedDict):
    """Battery boundary conditions as the solvers take them [J]."""

    initial_energy_j: float
    target_energy_j: float
    min_energy_j: float
    max_energy_j: float


@dataclass(frozen=True, kw_only=True, slots=True)
class BatteryWindow:
    """Start, target and path bounds of the battery energy, as fractions of the capacity.

    Attributes:
        start_frac: E_b,0 / capacity [-].
        target_frac: E_b,target / capacity [-]; None: charge-sustaining (= start).
        min_frac: E_b,min / capacity [-] (Eq. 20).
        max_frac: E_b,max / capacity [-] (Eq. 20).
        labels: what the errors call each field (default: the command line's flags;
            a study spec passes its own keys).
    """

    start_frac: float = 0.5
    target_frac: float | None = None
    min_frac: float = 0.0
    max_frac: float = 1.0
    labels: Mapping[str, str] | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        for name in ('start_frac', 'target_frac', 'min_frac', 'max_frac'):
            value = getattr(self, name)
            if value is None:
                continue
            if not (
                isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= 1.0
            ):
                raise ConfigError(
                    f'{self._label(name)} = {value} is outside [0, 1] (a fraction of the '
                    'usable battery capacity)'
                )
        if self.min_frac >= self.max_frac:
            raise ConfigError(
                f'{self._label("min_frac")} = {self.min_frac:g} is not below '
                f'{self._label("max_frac")} = {self.max_frac:g}'
            )
        for name in ('start_frac', 'target'):
            value = self.start_frac if name == 'start_frac' else self.target
            if not self.min_frac <= value <= self.max_frac:
                raise ConfigError(
                    f'{self._label(name)} = {value:g} is outside the bounds '
                    f'[{self._label("min_frac")}, {self._label("max_frac")}] = '
                    f'[{self.min_frac:g}, {self.max_frac:g}]: the bounds cannot hold'
                )

    def _label(self, name: str) -> str:
        return (self.labels or FLAGS).get(name, FLAGS[name])

    @property
    def target(self) -> float:
        """Target fraction (the start when charge-sustaining)."""
        return self.start_frac if self.target_frac is None else self.target_frac

    def energies_j(self, capacity_j: float) -> EnergyBounds:
        """Keyword arguments for the solvers: initial, target, min and max energy [J]."""
        return {
            'initial_energy_j': self.start_frac * capacity_j,
            'target_energy_j': self.target * capacity_j,
            'min_energy_j': self.min_frac * capacity_j,
            'max_energy_j': self.max_frac * capacity_j,
        }


FLAGS: Mapping[str, str] = {
    'start_frac': '--eb-start',
    'target_frac': '--eb-target',
    'target': '--eb-target',
    'min_frac': '--eb-min',
    'max_frac': '--eb-max',
}
