"""Client-side current safety: clip to the limit, a slew limit, and an I^2 t (thermal) budget per coil.

Applied to every command before it is sent, in this order:

1. **clip** to +-``current_limit`` (A, peak);
2. **slew**: at most ``slew * dt`` (A) change from the last command;
3. **thermal**: each coil keeps a heat account ``H += (I^2 - I_cont^2) dt``, floored at 0
   (A^2 s).  While ``H`` is at or above ``budget`` the coil is derated to ``+-I_cont``, so the
   account cannot grow further; it recovers as soon as the coil runs below ``I_cont``.

By default ``I_cont`` is the current limit, so the budget never binds: the paper's array holds
its 100 A limit continuously, and the cube under ``min-delta`` runs four coils near it for the
whole trajectory.  Set ``continuous`` (and ``thermal_budget``, default 30 s at the limit above
80% of it) from the amplifier's data sheet where it is lower.  Non-finite input is not
clipped: :meth:`CurrentLimiter.apply` raises, and the runner stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eddy_gym.renamed import renamed_fields

__all__ = ["SafetyLimits", "CurrentLimiter"]


@renamed_fields(slew_rate="slew")
@dataclass(frozen=True)
class SafetyLimits:
    """:param current_limit: |I| cap (A, peak); :param slew: |dI/dt| cap of commands (A/s);
    :param continuous: current a coil may carry indefinitely (A, peak; None: the limit, so no derating);
    :param thermal_budget: heat above ``continuous`` a coil may store (A^2 s; None: (1 - 0.8^2) x limit^2 x 30 s,
        30 s at the limit for a coil rated at 80% of it)"""

    current_limit: float
    slew: float = 3000.0
    continuous: float | None = None
    thermal_budget: float | None = None

    def __post_init__(self) -> None:
        for name in ("current_limit", "slew"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if self.continuous is not None and not 0 < self.continuous <= self.current_limit:
            raise ValueError(
                f"continuous must be in (0, current_limit {self.current_limit:g}] A, got {self.continuous!r}"
            )
        if self.thermal_budget is not None and not (math.isfinite(self.thermal_budget) and self.thermal_budget > 0):
            raise ValueError(f"thermal_budget must be finite and > 0 (A^2 s), got {self.thermal_budget!r}")

    @property
    def i_cont(self) -> float:
        return self.current_limit if self.continuous is None else float(self.continuous)

    @property
    def budget(self) -> float:
        if self.thermal_budget is not None:
            return float(self.thermal_budget)
        return (1.0 - 0.8**2) * self.current_limit**2 * 30.0


class CurrentLimiter:
    """Applies :class:`SafetyLimits` to a stream of commands for ``n_coils`` coils."""

    def __init__(self, limits: SafetyLimits, n_coils: int) -> None:
        self.limits = limits
        self.last = np.zeros(n_coils)
        self.heat = np.zeros(n_coils)
        self.derated = np.zeros(n_coils, dtype=bool)
        self.derated_updates = 0
        self.slew_limited_updates = 0

    def reset(self, currents: ArrayLike | None = None) -> None:
        """Restart from ``currents`` (A; default zero) with the heat accounts kept."""
        self.last = np.zeros_like(self.last) if currents is None else np.asarray(currents, dtype=float).copy()

    def apply(self, requested: ArrayLike, dt: float) -> NDArray[np.float64]:
        """The currents (A) to send for ``requested`` (A) after ``dt`` (s) since the last command.

        :raises ValueError: non-finite or wrongly shaped ``requested`` (never clipped into something)
        """
        r = np.asarray(requested, dtype=float).reshape(-1)
        if r.shape != self.last.shape or not np.all(np.isfinite(r)):
            raise ValueError(f"requested currents must be {self.last.size} finite values (A), got {r.tolist()}")
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"dt must be finite and >= 0 (s), got {dt!r}")
        lim = self.limits
        out = np.clip(r, -lim.current_limit, lim.current_limit)
        step = lim.slew * max(float(dt), 0.0)
        slewed = np.clip(out, self.last - step, self.last + step)
        self.slew_limited_updates += int(np.any(slewed != out))
        out = slewed
        self.derated = self.heat >= lim.budget
        self.derated_updates += int(self.derated.any())
        ic = lim.i_cont
        out = np.where(self.derated, np.clip(out, -ic, ic), out)
        self.heat = np.maximum(self.heat + (out**2 - ic**2) * max(float(dt), 0.0), 0.0)
        self.last = out
        return out.copy()
