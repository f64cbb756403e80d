"""Coil-current actuator model: first-order lag with a slew-rate limit, cross-coupling, saturation.

Each coil's actual current ``i`` follows its target ``u`` (the commanded
currents mixed by the coupling matrix and saturated at the current limit) as

    di/dt = clip((u - i) / lag, -S, S),

a first-order lag of time constant ``lag`` (s) whose rate is capped at the slew
limit ``S`` (``slew``, A/s).  With ``u`` held over a control period the solution is exact and
closed form (a ramp at ``S`` until the error falls to ``S lag``, then the
exponential), so the plant integrates the current lag exactly instead of
shrinking its step for it.  :func:`current_at` is compiled with numba so the
plant kernel can call it; it is also a plain Python function for tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from eddy_gym.renamed import renamed_fields, renamed_keywords

__all__ = ["ActuatorParams", "current_at", "current_from", "currents_at", "coil_targets", "cross_coupling"]


@renamed_fields(slew_rate="slew")
@dataclass(frozen=True)
class ActuatorParams:
    """Nominal actuator settings.

    :param lag: first-order time constant (s); 0.1 s is assumed: the paper gives no value,
        only that "inductors cannot change current instantly" and that the coils take time
        "to reach steady-state current"
    :param slew: largest |dI/dt| (A/s); ``inf`` disables the limit
    :param coupling: n x n matrix, actual target = coupling @ commanded; None uses the
        coil system's ``coupling`` (identity for the bundled systems)
    """

    lag: float = 0.1
    slew: float = 1000.0
    coupling: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lag) and self.lag > 0):
            raise ValueError(f"lag must be finite and > 0 (s), got {self.lag!r}")
        if not self.slew > 0:
            raise ValueError(f"slew must be > 0 (A/s), got {self.slew!r}")


@njit(cache=True, inline="always")
def current_from(i0: float, target: float, lag: float, slew: float, t: float, decay: float) -> float:
    """:func:`current_at` given ``decay = exp(-t / lag)``: coils that share a lag share it, so a
    caller evaluating several coils at one time computes one exponential, not one per coil."""
    e0 = target - i0
    band = slew * lag
    if abs(e0) <= band:
        return target - e0 * decay
    sign = 1.0 if e0 > 0 else -1.0
    t_ramp = (abs(e0) - band) / slew
    if t <= t_ramp:
        return i0 + sign * slew * t
    return target - sign * band * math.exp(-(t - t_ramp) / lag)


@njit(cache=True)
def current_at(i0: float, target: float, lag: float, slew: float, t: float) -> float:
    """Actual current (A) a time ``t`` (s) after the target changed, from ``i0`` (A).

    Exact solution of ``di/dt = clip((target - i)/lag, -slew, slew)`` for constant target.
    """
    return current_from(i0, target, lag, slew, t, math.exp(-t / lag))


@renamed_keywords(tau="lag")
def currents_at(i0: ArrayLike, target: ArrayLike, lag: ArrayLike, slew: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
    """Vectorised :func:`current_at` over broadcast arrays (A): the same closed form, in numpy."""
    i0, target, lag, slew, t = (np.asarray(x, dtype=float) for x in (i0, target, lag, slew, t))
    e0 = target - i0
    band = slew * lag
    sign = np.sign(e0)
    with np.errstate(invalid="ignore"):  # inf - inf where there is no slew limit: that branch is unused
        t_ramp = (np.abs(e0) - band) / slew
    linear = target - e0 * np.exp(-t / lag)
    ramped = np.where(
        t <= t_ramp, i0 + sign * slew * t, target - sign * band * np.exp(-np.maximum(t - t_ramp, 0.0) / lag)
    )
    return np.where(np.abs(e0) <= band, linear, ramped)


def coil_targets(commanded: NDArray[np.float64], coupling: NDArray[np.float64], limit: float) -> NDArray[np.float64]:
    """Targets the coils settle to: ``clip(coupling @ commanded, -limit, limit)`` (A), batched (..., n)."""
    return np.clip(np.einsum("...ij,...j->...i", coupling, commanded), -limit, limit)


def cross_coupling(
    n_coils: int, strength: float = 0.03, strongest: int = -1, factor: float = 3.0
) -> NDArray[np.float64]:
    """A simple symmetric cross-coupling matrix: ``strength`` between every pair of coils,
    ``factor`` times stronger for every pair involving coil ``strongest`` (default the last,
    coil 5 of the five-coil array, which sits closest to the others' cores)."""
    c = np.full((n_coils, n_coils), strength)
    c[strongest, :] *= factor
    c[:, strongest] *= factor
    np.fill_diagonal(c, 1.0)
    return c
