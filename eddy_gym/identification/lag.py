"""The coil drivers' lag, slew limit and cross-coupling, fitted to the commanded and measured
currents (step 1 of identification)."""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from eddy_gym.identification.regression import clustered_cov
from eddy_gym.plant.actuators import ActuatorParams, currents_at

__all__ = ["COUPLING_GAIN", "fit_lag", "fit_lag_through", "lag_targets"]

COUPLING_GAIN = 0.2
"""Least fractional cut of the current fit's residual for which the coupled lag model is kept."""


def fit_lag(
    t: NDArray[np.float64], i_cmd: NDArray[np.float64], i_meas: NDArray[np.float64], current_limit: float
) -> dict[str, Any]:
    """Fit the coil lag ``lag`` (s) and slew limit (A/s) to the current channels, with the drivers'
    cross-coupling where the data show it.

    Each coil's current follows ``clip(C i_cmd)`` through the lag, ``C`` the coupling matrix.
    ``C`` is first the identity.  It is then fitted by least squares to the targets the lag
    implies (``(i1 - a i0) / (1 - a)``, ``a = exp(-h / lag)``, over the rows off the current
    and slew limits), ``lag`` is refitted through it, twice, and the coupled model is kept only if
    it cuts the residual by :data:`COUPLING_GAIN` or more.

    Returns ``lag``, ``lag_std`` (s), ``slew`` (A/s), ``slew_fitted`` (False: no row was
    slew-limited, the nominal value is kept), ``residual_rms_A``, ``coupling`` (the fitted
    (n, n) matrix, or None when the uncoupled model is kept).
    """
    plain = fit_lag_through(t, i_cmd, i_meas, current_limit, None)
    best = plain
    coupling = np.eye(i_cmd.shape[1])
    h = np.diff(t)[:, None]
    i0, i1, cmd = i_meas[:-1], i_meas[1:], i_cmd[1:]
    for _ in range(2):
        a = np.exp(-h / best["lag"])
        implied = (i1 - a * i0) / np.maximum(1.0 - a, 1e-6)
        target = lag_targets(cmd, coupling, current_limit)
        linear = np.all(np.abs(target - i0) < 0.8 * best["slew"] * best["lag"], axis=1)
        linear &= np.all(np.abs(cmd) < current_limit, axis=1) & np.all(np.abs(implied) < current_limit, axis=1)
        if np.count_nonzero(linear) < 4 * cmd.shape[1]:
            break
        fitted, *_ = np.linalg.lstsq(cmd[linear], implied[linear], rcond=None)
        coupling = fitted.T
        best = fit_lag_through(t, i_cmd, i_meas, current_limit, coupling)
    if best["residual_rms_A"] <= (1.0 - COUPLING_GAIN) * plain["residual_rms_A"]:
        return {**best, "coupling": coupling}
    return {**plain, "coupling": None}


def lag_targets(i_cmd: NDArray[np.float64], coupling: NDArray[np.float64] | None, current_limit: float) -> NDArray:
    """The coils' targets (A): the commands through ``coupling`` (None: the identity), saturated."""
    mixed = i_cmd if coupling is None else i_cmd @ np.asarray(coupling).T
    return np.clip(mixed, -current_limit, current_limit)


def fit_lag_through(
    t: NDArray[np.float64],
    i_cmd: NDArray[np.float64],
    i_meas: NDArray[np.float64],
    current_limit: float,
    coupling: NDArray[np.float64] | None,
) -> dict[str, Any]:
    """:func:`fit_lag` for a given coupling (None: the identity)."""
    nominal_slew = ActuatorParams().slew
    h = np.diff(t)[:, None]
    i0, i1 = i_meas[:-1], i_meas[1:]
    target = lag_targets(i_cmd[1:], coupling, current_limit)
    # a starting value from the linear band: (target - i1) = exp(-h / lag) (target - i0)
    e0, e1 = (target - i0).ravel(), (target - i1).ravel()
    a = float(np.clip(np.dot(e0, e1) / max(np.dot(e0, e0), 1e-300), 1e-3, 0.999))
    lag0 = float(np.clip(-np.median(h) / math.log(a), 1e-3, 5.0))
    groups = np.repeat(((t[1:] - t[1]) // 1.0).astype(np.int64), i_meas.shape[1])  # 1 s blocks of rows

    def residual(x: NDArray[np.float64], slew_fixed: float | None) -> NDArray[np.float64]:
        lag = math.exp(x[0])
        slew = slew_fixed if slew_fixed is not None else math.exp(x[1])
        return (currents_at(i0, target, lag, slew, h) - i1).ravel()

    def solve(x0: list[float], slew_fixed: float | None) -> Any:
        lo = [math.log(1e-4)] + ([] if slew_fixed is not None else [math.log(1.0)])
        hi = [math.log(10.0)] + ([] if slew_fixed is not None else [math.log(1e6)])
        first = least_squares(residual, x0, bounds=(lo, hi), args=(slew_fixed,))
        scale = max(1.4826 * float(np.median(np.abs(first.fun))), 1e-9)
        return least_squares(
            residual, first.x, bounds=(lo, hi), args=(slew_fixed,), loss="soft_l1", f_scale=3.0 * scale
        )

    sol = solve([math.log(lag0)], nominal_slew)
    lag, slew, slew_fitted = math.exp(sol.x[0]), nominal_slew, False
    # the slew limit is identified only where it binds: fit it, and keep it if it binds at some rows
    joint = solve([sol.x[0], math.log(nominal_slew)], None)
    lag_j, slew_j = math.exp(joint.x[0]), math.exp(joint.x[1])
    if np.count_nonzero(np.abs(target - i0) > slew_j * lag_j) >= 10 and joint.cost <= sol.cost:
        sol, lag, slew, slew_fitted = joint, lag_j, slew_j, True
    fixed = None if slew_fitted else nominal_slew
    step = 1e-6
    jac = np.column_stack(
        [
            (residual(sol.x + step * e, fixed) - residual(sol.x - step * e, fixed)) / (2.0 * step)
            for e in np.eye(len(sol.x))
        ]
    )
    cov = clustered_cov(cast(NDArray[np.float64], np.linalg.pinv(jac.T @ jac)), jac, residual(sol.x, fixed), groups)
    return {
        "lag": lag,
        "lag_std": lag * math.sqrt(max(float(cov[0, 0]), 0.0)),
        "slew": slew,
        "slew_fitted": slew_fitted,
        "residual_rms_A": float(np.sqrt(np.mean(sol.fun**2))),
    }
