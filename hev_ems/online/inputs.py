"""Validation and assembly of the supervisor's inputs (pure core; the ROS node feeds it).

The rule for when a control step runs:

1. Each of the four inputs (velocity, gear and power-request horizons, battery state) is
   validated on arrival. Malformed values (empty arrays, NaN, inf, negative speeds, speeds above
   100 m/s or requests above 10 MW, gears outside 0..n_gears, a NaN or out-of-range battery
   percentage) are rejected and counted.
2. A valid input replaces the pending one of its kind (a newer one supersedes an older one that
   was never used; that is counted too).
3. A step runs as soon as all four kinds have a pending input, the three horizons have the same
   length, and none is stale: older than ``max_input_age_s`` on the ROS clock (horizons by
   arrival time, the battery state by its header stamp, or arrival if the stamp is zero).
   Stale pieces are dropped (counted) and the step waits for fresh ones; a kind that did not
   arrive while they waited is counted as missing; horizons of unequal lengths are all dropped
   (counted) and the step waits for a consistent set.
4. The pieces used by a step are consumed: the next step needs four new inputs.
5. Pieces of one step are sent together. With ``sync_window_s`` > 0, each piece carries the
   time it was sent (the DDS source timestamp): a piece sent more than the window after the
   newest pending one starts a new step, and the pending pieces of the older, incomplete step
   are dropped and the step is counted as incomplete (skipped); a piece sent more than the
   window before the newest pending one belongs to an older step and is dropped. So a lost
   message costs its step and never mixes two steps. The window must lie between the spread of
   one step's messages and the interval between steps (0 turns the rule off).

Until the ROS clock runs (with ``use_sim_time`` it reads zero until the first /clock message),
ages are not checked.
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from hev_ems.online.supervisor import Horizon
from hev_ems.powertrain.cycles import MAX_SPEED_M_S


class Kind(enum.Enum):
    """The four inputs."""

    VELOCITY = 'velocity'
    GEAR = 'gear'
    POWER_REQUEST = 'power_request'
    BATTERY = 'battery_state'


LIMITS = {Kind.VELOCITY: MAX_SPEED_M_S, Kind.POWER_REQUEST: 1e7}
"""Largest magnitudes accepted: speeds [m/s] as for cycles, power requests [W] (10 MW)."""


@dataclass
class _Pending:
    value: object
    time_s: float


@dataclass
class InputAssembler:
    """Collects validated inputs and emits complete, consistent horizons.

    Attributes:
        gear_count: number of gears of the gearbox (valid gears are 0..gear_count).
        capacity_j: battery capacity; energy = percentage x capacity [J].
        max_input_age_s: inputs older than this are stale [s].
        rejected: counts of rejected inputs by reason ('<kind>: <reason>').
        accepted: counts of accepted inputs by kind.
    """

    gear_count: int
    capacity_j: float
    max_input_age_s: float = 2.0
    rejected: Counter[str] = field(default_factory=Counter)
    accepted: Counter[str] = field(default_factory=Counter)
    superseded: Counter[str] = field(default_factory=Counter)
    sync_window_s: float = 0.0
    incomplete_steps: int = 0
    _pending: dict[Kind, _Pending] = field(default_factory=dict)
    _sent: dict[Kind, float] = field(default_factory=dict)

    def clear(self, keep_sent_after_s: float | None = None) -> None:
        """Drop the pending inputs (a reset: the source or the clock started over).

        Args:
            keep_sent_after_s: keep the pieces sent after this time [s] (the step that
                revealed the restart; rule 5's send times), if the window is on.
        """
        if keep_sent_after_s is None or self.sync_window_s <= 0.0:
            self._pending.clear()
            self._sent.clear()
            return
        for kind in list(self._pending):
            if self._sent.get(kind, -math.inf) < keep_sent_after_s:
                del self._pending[kind]

    def _in_step(self, kind: Kind, sent_s: float | None) -> bool:
        """Rule 5: False if the piece belongs to an older step; drops an older incomplete step."""
        if self.sync_window_s <= 0.0 or sent_s is None or sent_s <= 0.0:
            return True
        others = [t for k, t in self._sent.items() if k in self._pending and k is not kind]
        if not others:
            return True
        if sent_s < max(others) - self.sync_window_s:
            self.reject(kind, 'out of step', 'sent before the pending step')
            return False
        if sent_s > max(others) + self.sync_window_s:
            for old in list(self._pending):
                if old is not kind:
                    del self._pending[old]
                    self.reject(old, 'incomplete step', 'another input of its step was lost')
            self.incomplete_steps += 1
        return True

    def reject(self, kind: Kind, reason: str, detail: str = '') -> str:
        """Count a rejection under '<kind>: <reason>'; returns the message with the detail."""
        self.rejected[f'{kind.value}: {reason}'] += 1
        return f'{kind.value}: {reason}' + (f' ({detail})' if detail else '')

    def _store(self, kind: Kind, value: object, time_s: float,
               sent_s: float | None = None) -> str | None:
        if not self._in_step(kind, sent_s):
            return f'{kind.value}: out of step'
        if kind in self._pending:
            self.superseded[kind.value] += 1
        self._pending[kind] = _Pending(value, time_s)
        if sent_s is not None:
            self._sent[kind] = sent_s
        self.accepted[kind.value] += 1
        return None

    def offer_horizon(self, kind: Kind, values: object, now_s: float,
                      sent_s: float | None = None) -> str | None:
        """Validate and store a horizon array; returns the rejection reason, if any."""
        try:
            arr = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            return self.reject(kind, 'not an array of numbers')
        if arr.ndim != 1 or arr.size == 0:
            return self.reject(kind, 'empty array')
        if np.isnan(arr).any():
            return self.reject(kind, 'NaN', f'index {int(np.flatnonzero(np.isnan(arr))[0])}')
        if np.isinf(arr).any():
            return self.reject(kind, 'inf', f'index {int(np.flatnonzero(np.isinf(arr))[0])}')
        if kind is Kind.VELOCITY and (arr < 0.0).any():
            k = int(np.flatnonzero(arr < 0.0)[0])
            return self.reject(kind, 'negative speed', f'{arr[k]:g} m/s at index {k}')
        limit = LIMITS.get(kind)
        if limit is not None and (np.abs(arr) > limit).any():
            k = int(np.flatnonzero(np.abs(arr) > limit)[0])
            return self.reject(kind, 'out of range', f'{arr[k]:g} at index {k}; |value| <= '
                                                     f'{limit:g}')
        if kind is Kind.GEAR:
            bad = (arr < 0) | (arr > self.gear_count) | (arr != np.round(arr))
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                return self.reject(
                    kind, 'unknown gear', f'{arr[k]:g} at index {k}; valid 0..{self.gear_count}'
                )
            arr = arr.astype(np.int64)
        return self._store(kind, arr, now_s, sent_s)

    def offer_battery(self, percentage: float, stamp_s: float, now_s: float,
                      sent_s: float | None = None) -> str | None:
        """Validate and store a battery state (fraction of the capacity in [0, 1])."""
        if not isinstance(percentage, (int, float)) or math.isnan(percentage):
            return self.reject(Kind.BATTERY, 'percentage is NaN', 'unmeasured')
        if math.isinf(percentage) or not -0.5 <= percentage <= 1.5:
            return self.reject(Kind.BATTERY, 'percentage out of range',
                               f'{percentage} outside [-0.5, 1.5]')
        stamp = stamp_s if stamp_s > 0.0 else now_s
        return self._store(Kind.BATTERY, float(percentage) * self.capacity_j, stamp, sent_s)

    def ready(self, now_s: float) -> tuple[Horizon | None, list[str]]:
        """A complete horizon if the rule allows a step now, and the reasons for drops."""
        notes: list[str] = []
        if now_s > 0.0:
            stale = []
            for kind, item in list(self._pending.items()):
                age = now_s - item.time_s
                if age > self.max_input_age_s:
                    del self._pending[kind]
                    stale.append(kind)
                    notes.append(self.reject(kind, 'stale', f'{age:.3g} s old, limit '
                                                           f'{self.max_input_age_s:g} s'))
            if stale:
                # What never came while those waited out their age is missing.
                for kind in Kind:
                    if kind not in self._pending and kind not in stale:
                        notes.append(self.reject(kind, 'missing', 'none arrived within '
                                                                  f'{self.max_input_age_s:g} s'))
        if len(self._pending) < len(Kind):
            return None, notes
        lengths = {k: np.size(np.asarray(self._pending[k].value)) for k in
                   (Kind.VELOCITY, Kind.GEAR, Kind.POWER_REQUEST)}
        if len(set(lengths.values())) > 1:
            for kind in lengths:
                del self._pending[kind]
            described = ', '.join(f'{k.value} {n}' for k, n in lengths.items())
            # the odd one out is blamed (all differ: the velocity, as the reference)
            sizes = list(lengths.values())
            common = max(sizes, key=sizes.count)
            odd = next((k for k, n in lengths.items() if n != common), Kind.VELOCITY) \
                if sizes.count(common) > 1 else Kind.VELOCITY
            notes.append(self.reject(odd, 'unequal horizon lengths', described))
            return None, notes
        items = self._pending
        self._pending = {}
        return Horizon(
            speed_m_s=np.asarray(items[Kind.VELOCITY].value),
            gear=np.asarray(items[Kind.GEAR].value),
            power_request_w=np.asarray(items[Kind.POWER_REQUEST].value),
            battery_energy_j=float(items[Kind.BATTERY].value),  # type: ignore[arg-type]
        ), notes

    def input_age_s(self, now_s: float) -> float:
        """Age of the oldest pending input [s] (0 when none or the clock does not run)."""
        if now_s <= 0.0 or not self._pending:
            return 0.0
        return max(now_s - p.time_s for p in self._pending.values())
