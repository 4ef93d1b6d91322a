"""The online battery-energy price of the supervisor's ``price`` terminal mode (pure core).

In ``target_mode: price`` every horizon's final battery energy is valued at a price lambda
[J of fuel per J of battery energy] instead of being forced to a target
(:attr:`hev_ems.problems.EnergyProblem.terminal_price`). Had the whole drive been known, one
constant lambda* would be optimal wherever the battery bounds do not bind: it is the multiplier
of the charge-sustaining condition of the offline problem (Pontryagin's co-state, constant for a
state-independent battery model). Online, lambda is estimated from what the supervisor has
seen, without knowing the cycle:

    e_k = (E_ref - E_b[k]) / E_cap                                  [-]
    b_k = b_{k-1} + min(1, Ts / tau) (w pi_k + (1 - w) lambda_0 - b_{k-1}),  b_0 = lambda_0
    I_k = I_{k-1} + K_i Ts e_k          (not advanced while lambda is clipped: anti-windup)
    lambda_k = clip(b_k + K_p e_k + K_3 e_k^3 + I_k, 0, k_T)

with E_ref = target_frac x E_cap - w_kin m_eq v^2 / 2 (not below E_min): the reference is
lowered by the share w_kin (``price_kinetic_weight``) of the vehicle's kinetic energy that
regenerative braking is expected to return, so a fast drive keeps room for its stop (v: the
speed of the horizon's first step, m_eq the mass with the rotating parts), lambda_0 the
default price (``price_default``: the price of an offline solve of a representative cycle,
see config/supervisor.yaml), pi_k the preview
price (the multiplier of the relaxed LP, Eq. 32, that keeps this horizon charge-neutral), w its
weight: w = w_max T^4 / (T^4 + T_w^4) for a preview of T = n Ts seconds (w_max
``price_preview_weight``, T_w ``price_preview_time_s``), because a short horizon's
charge-neutral price says little about the drive's and, filtered over many steps, still
moves the base (30 s weighs 0.004, 120 s 0.5, 300 s 0.975 with the defaults; with T instead
of T^4, 10 s weighed 0.08 and left nedc-hilly +0.53 % above the MILP at 10 steps, worse than
adaptive ECMS, and T^2 still +0.48 %; pi_k is computed only when w > 0), tau
``price_time_constant_s``, K_p ``price_gain_p``, K_i ``price_gain_i`` [1/s] and K_3
``price_gain_cubic``: the cubic term leaves small deviations (the swings an optimal drive
makes) nearly unpriced and pulls hard on large ones, as the cubic correction of the
equivalence factor in adaptive ECMS (Sciarretta, Back and Guzzella 2004, IEEE TCST 12(3)). The
upper clip k_T = k_eps / 10 is the terminal slack's weight: no battery-energy price exceeds
it. Everything is a function of the measurements and the previews, so a replay reproduces
every lambda bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True, slots=True)
class PriceEstimate:
    """lambda of one step and its parts [-].

    Attributes:
        price: lambda used for the horizon's final energy.
        base: the filtered base b_k.
        proportional: K_p e_k + K_3 e_k^3.
        integral: I_k.
        preview: pi_k (nan when not computed).
    """

    price: float
    base: float
    proportional: float
    integral: float
    preview: float = math.nan


@dataclass
class PriceEstimator:
    """State of the online lambda estimate (see the module docstring).

    Attributes:
        integral: I, the integral part [-].
        base: b, the filtered base (None before the first step) [-].
    """

    integral: float = 0.0
    base: float | None = None

    def reset(self) -> None:
        """Forget the state (a new drive)."""
        self.integral = 0.0
        self.base = None

    def update(
        self,
        *,
        error_frac: float,
        time_step_s: float,
        default: float,
        gain_p: float,
        gain_i: float,
        filter_time_constant_s: float,
        gain_cubic: float = 0.0,
        preview_weight: float,
        preview_price: float,
        max_price: float,
    ) -> PriceEstimate:
        """Advance one step and return lambda.

        Args:
            error_frac: e_k = (E_ref - E_b) / E_cap [-].
            time_step_s: Ts [s].
            default: lambda_0 [-].
            gain_p: K_p [-].
            gain_i: K_i [1/s].
            filter_time_constant_s: tau [s].
            gain_cubic: K_3 [-].
            preview_weight: w [-].
            preview_price: pi_k [-] (ignored unless finite and w > 0).
            max_price: upper clip [-].
        """
        goal = default
        if preview_weight > 0.0 and math.isfinite(preview_price):
            goal = preview_weight * min(max(preview_price, 0.0), max_price) + (
                1.0 - preview_weight) * default
        base = default if self.base is None else self.base
        base += min(1.0, time_step_s / filter_time_constant_s) * (goal - base)
        self.base = base
        proportional = gain_p * error_frac + gain_cubic * error_frac**3
        step = gain_i * time_step_s * error_frac
        raw = base + proportional + self.integral + step
        # Anti-windup: integrate only while unclipped, or when the error pulls back inside.
        if (0.0 < raw < max_price) or (raw >= max_price and step < 0.0) or (
                raw <= 0.0 and step > 0.0):
            self.integral += step
        price = min(max(base + proportional + self.integral, 0.0), max_price)
        return PriceEstimate(price=price, base=base, proportional=proportional,
                             integral=self.integral,
                             preview=preview_price if preview_weight > 0.0 else math.nan)
