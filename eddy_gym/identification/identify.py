"""Plant identification: force scale, weight, drag scale, current lag and camera latency from one trial.

The input is one trial's telemetry (:mod:`eddy_gym.evaluation.telemetry`), and only what a rig
records: ``t``, ``meas_*`` (the last valid triangulated position, held), ``i_cmd_*`` and
``i_meas_*`` (commanded and measured currents), and where present ``ref_*`` and
``latency_s``.  The ``true_*`` columns of a simulated trial are dropped on reading, never used.  The output
(:meth:`Identification.as_dict`, written by :func:`write_parameters`) has the five
parameters, each ``{"value", "std"}`` in SI units, and a ``fit`` record of how they were
obtained; ``--plant-file`` reads the values.

Model (SI units: m, s, A, N, kg), the plant of :mod:`eddy_gym.plant.dynamics`::

    m dv/dt = s F_nom(p, I) - W e_z - d c(|v|) v,    c(|v|) = 6 pi mu a (1 + 0.15 Re^0.687)
    dI/dt   = clip((I_cmd - I) / lag, -S, S)           (each coil)
    meas[k] = p[k - L] + noise                         (L frames of camera latency)

with ``F_nom`` the nominal calibration's force :meth:`CoilSystem.force` for the nominal
sphere (:class:`~eddy_gym.plant.sample.SphereSample`: 10 mm, its alpha at the system's
frequency, the "correct" force convention) and ``m`` its inertial mass (displaced
water plus added mass).  Fitted: ``s`` (``force_scale``), ``W`` (``weight_N``, N), ``d``
(``drag_scale``), ``lag`` (``lag_s``, s) and ``L dt`` (``latency_s``, s).

Method:

1. **Lag.**  Row k's ``i_cmd`` is the command over the control period ending at row k,
   ``i_meas`` the current at row k, so ``i_meas[k] = current_at(i_meas[k-1], i_cmd[k],
   lag, S, t[k] - t[k-1])`` (:func:`eddy_gym.plant.actuators.currents_at`).
   ``lag`` and the slew limit ``S`` (A/s) are fitted over all coils and rows by
   ``scipy.optimize.least_squares`` (soft-L1 loss); ``S`` is kept only if it binds at ten
   or more coil-rows (else it cannot be seen, and the nominal 1000 A/s is used).
2. **Measurements.**  A row carries a measurement when ``meas`` changed since the row
   before (held values and NaN do not); outliers (more than 6 robust sigma from a
   31-sample running median) are dropped, and again after the fit (6 sigma of its residual).
3. **Dynamics, prediction-error form.**  The trial is cut into windows of
   :data:`WINDOW_S` (2 s).  Integrating the model twice from a window's start t0 gives
   ``p(t) = p0 + v0 (t - t0) + s X_F(t) - W X_W(t) - d X_D(t)``, where ``X_F`` is the double
   integral of ``F_nom(p, I) / m`` (Simpson per control period: the measured currents at
   the rows, the lag model's at mid-period; ``p`` the measured positions, interpolated
   over missing frames), ``X_W = (t - t0)^2 / (2 m) e_z`` and ``X_D`` that of the drag of the
   smoothed measured velocity (Savitzky-Golay, 1 s).  Each window's own start state
   ``p0, v0`` is removed by projecting ``[1, t - t0]`` out of every window and axis, so the
   predicted positions, compared with the measurements ``L`` frames later, are linear in
   ``(s, W, d)``: one linear system over all windows, no initial-state guess needed.
4. **Closed loop.**  The controller reacts to the measurement noise, so the currents
   (and ``X_F``, ``X_D``) are correlated with the noise the window projection spreads
   over the window, which biases plain least squares by several percent.  ``(s, W, d)``
   are therefore estimated by instrumental variables whose instruments the noise cannot
   reach: the reference trajectory ``ref_*`` (for ``s``), ``X_W`` itself (for ``W``) and
   the drag of the reference velocity (for ``d``), all through the same window
   projection.  Without a reference that moves (``hold``, or no ``ref_*`` columns) it
   falls back to least squares and says so in ``fit["estimator"]``.
5. **Latency.**  From the ``latency_s`` column when present (its median over the rows
   with a new measurement); otherwise (or with ``latency="fit"``) every latency of 0..4
   frames is fitted and the one with the lowest residual kept (``fit["latency_source"]``).
6. **Calibration error** (``calibration="fit"``, the default; :mod:`~eddy_gym.identification.calibration_error`).
   Columns for the calibration's own errors (each dipole's position, direction, strength;
   a near-field source of the last coil) join the fit with a prior ``N(0, 1)`` each (ridge).
   In a closed-loop trial a calibration error that moves with the reference cannot be told
   apart from a force scale, so the fitted error is held to have no part along the force
   scale's instrument (an identifying restriction, like the strengths' zero sum: that part
   is the force scale's), and the spread of the prior over what the fit cannot settle
   enters the covariance.
7. **Uncertainty.**  ``(s, W, d)``: the instrumental-variable sandwich covariance
   clustered by window (residuals within a window are correlated; windows are taken
   as independent), plus, with the calibration error fitted, the spread its prior adds
   (``fit["calibration_error"]["std_from_the_prior"]``).  ``lag``: the same clustered sandwich of the current fit's Jacobian
   over 1 s blocks.  Latency from the data: the curvature of the residual over the
   frames, inflated as the clustering inflates the others, never below the frame
   quantisation (``dt / sqrt(12)``); from the column: its spread, never below 1 ms (the
   timing a rig's clock is trusted to).

The latency and the drag are strongly confounded in tracking data (a one-frame shift
looks like a change of ``d`` of about 1.5); ``s`` and ``W`` move by a few percent at most.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from eddy_gym.atomic_file import write_text_atomic
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.identification.calibration_error import (
    NEAR_FIELD_DEPTH_M,
    NEAR_FIELD_PRIOR,
    PARAMETERS_PER_SOURCE,
    PRIOR_DIRECTION_RAD,
    PRIOR_POSITION_M,
    PRIOR_STRENGTH,
    calibration_columns,
    column_labels,
)
from eddy_gym.identification.lag import fit_lag, lag_targets
from eddy_gym.identification.regression import (
    RegressionFit,
    Windows,
    constant_force,
    double_integral,
    drag_acceleration,
    make_windows,
    solve_windows,
)
from eddy_gym.identification.rig_telemetry import (
    MIN_VALID_FRACTION,
    check_telemetry,
    drop_outliers,
    fresh_measurements,
    load_rig_telemetry,
)
from eddy_gym.plant.actuators import currents_at
from eddy_gym.plant.sample import SphereSample
from eddy_gym.sensing.cameras import MAX_LATENCY_FRAMES

__all__ = [
    "PARAMETERS",
    "WINDOW_S",
    "CALIBRATION_CHOICES",
    "Estimate",
    "Identification",
    "identify",
    "identify_file",
    "write_parameters",
]

PARAMETERS = ("force_scale", "weight_N", "drag_scale", "lag_s", "latency_s")
"""The fitted parameters, the keys of the output beside ``fit``."""
WINDOW_S = 2.0
"""Window of the prediction-error fit (s): long enough for accelerations to show above the
camera noise, short enough that the slow weight drift stays negligible."""
LATENCY_GRID_FRAMES = 4
"""The data fit tries latencies of 0 .. this many frames."""
LATENCY_CLOCK_S = 1e-3
"""Least uncertainty of a latency read from the ``latency_s`` column (s)."""
SMOOTH_S = 1.0
"""Savitzky-Golay window of the velocity used for drag (s)."""
PRIOR_WEIGHT = 1.0
"""Weight of the calibration-error prior N(0, 1) (per coefficient, in units of its prior std)."""
COMMON_STRENGTH_WEIGHT = 1e6
"""Weight of the constraint that the strengths' errors sum to zero (their common part is the force scale)."""
CALIBRATION_CHOICES = ("fit", "dipoles", "trust")
"""``identify(calibration=...)``: fit a calibration error beside the parameters (``fit``: the
dipoles' errors and a near-field source of the last coil; ``dipoles``: the dipoles' only), or
``trust`` the calibration."""


@dataclass(frozen=True)
class Estimate:
    """A fitted value and its standard deviation (SI); ``prior_std``, the part of ``std`` that a
    prior adds (the calibration error's: shared by every trial on one rig, so pooling trials does
    not shrink it)."""

    value: float
    std: float
    prior_std: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {"value": float(self.value), "std": float(self.std)}


@dataclass
class Identification:
    """The fitted plant parameters (SI) and a record of the fit."""

    force_scale: Estimate
    weight_N: Estimate
    drag_scale: Estimate
    lag_s: Estimate
    latency_s: Estimate
    fit: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The JSON document: the five parameters, each ``{"value", "std"}``, and ``fit``."""
        out: dict[str, Any] = {name: getattr(self, name).as_dict() for name in PARAMETERS}
        out["fit"] = self.fit
        return out


def identify(
    tel: dict[str, NDArray[np.float64]],
    system: str | CoilSystem = "5coil",
    *,
    latency: str = "auto",
    window_s: float = WINDOW_S,
    sample: SphereSample | None = None,
    source: str = "telemetry",
    system_name: str | None = None,
    calibration: str = "fit",
) -> Identification:
    """Fit the plant parameters to one trial's telemetry arrays (keys of :func:`load_rig_telemetry`).

    :param system: the coil system the trial ran on (its nominal calibration gives F_nom)
    :param latency: ``"auto"`` (the ``latency_s`` column if present, else the data), ``"column"``
        or ``"fit"`` (the data: the best of 0..4 frames)
    :param window_s: prediction-error window (s)
    :param sample: the nominal sphere (mass, radius, alpha); default :class:`SphereSample`
    :param source: how ``fit`` names the input
    :param calibration: ``"fit"`` (the default: fit a calibration error beside the parameters, the
        dipoles' and a near-field source of the last coil, :mod:`eddy_gym.identification.calibration_error`),
        ``"dipoles"`` (the dipoles' errors only) or ``"trust"`` (take the calibration as exact)
    :raises ValueError: (one line) telemetry the fit cannot use
    """
    if calibration not in CALIBRATION_CHOICES:
        raise ValueError(f"calibration must be one of {list(CALIBRATION_CHOICES)}, got {calibration!r}")
    if latency not in ("auto", "column", "fit"):
        raise ValueError(f"latency must be 'auto', 'column' or 'fit', got {latency!r}")
    if not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and 0.3 <= window_s <= 10.0):
        raise ValueError(f"window_s must be in [0.3, 10] s, got {window_s!r}")
    sys_ = load_system(system)
    label = system_name or (system if isinstance(system, str) else sys_.name)
    check_telemetry(tel, sys_.n_coils, source)
    sample = sample or SphereSample()
    mass, alpha = sample.mass, sample.alpha(sys_.frequency)
    mu, rho = sample.viscosity, sample.fluid_density

    t = np.asarray(tel["t"], dtype=float)
    i_cmd, i_meas = np.asarray(tel["i_cmd"], dtype=float), np.asarray(tel["i_act"], dtype=float)
    meas = np.asarray(tel["meas"], dtype=float)
    n = len(t)
    dt = float(np.median(np.diff(t)))

    # measurements
    fresh = fresh_measurements(meas, tel.get("fix_t"))
    used = drop_outliers(meas, fresh)
    need = int(math.ceil(MIN_VALID_FRACTION * n))
    if used.sum() < need:
        raise ValueError(
            f"{source}: only {int(used.sum())} of {n} rows have a new valid measurement (meas_*); "
            f"allowed: at least {MIN_VALID_FRACTION:.0%} of the rows"
        )

    # latency candidates
    lat_col = np.asarray(tel.get("latency", np.full(n, np.nan)), dtype=float)
    col_ok = bool(np.asarray(tel.get("has_latency", True))) and np.isfinite(lat_col[fresh]).any()
    if latency == "column" and not col_ok:
        raise ValueError(f"{source}: no latency_s values; allowed with latency='column': a log with latency_s")
    use_column = col_ok and latency != "fit"
    column_frames = None
    if use_column:
        lc = lat_col[fresh & np.isfinite(lat_col)]
        lat_value = float(np.median(lc))
        if not (lat_value >= 0 and lat_value / dt <= MAX_LATENCY_FRAMES):
            raise ValueError(
                f"{source}: latency_s is {lat_value!r} s at the rows with a new measurement; allowed: "
                f"0 to {MAX_LATENCY_FRAMES} control periods ({MAX_LATENCY_FRAMES * dt:g} s)"
            )
        column_frames = int(round(lat_value / dt))
        lat_std = max(float(np.std(lc)), LATENCY_CLOCK_S)
    frames = list(range(0, max(LATENCY_GRID_FRAMES, column_frames or 0) + 1))
    max_shift = frames[-1]

    # lag
    drivers = fit_lag(t, i_cmd, i_meas, sys_.current_limit)
    i_mid = currents_at(
        i_meas[:-1], lag_targets(i_cmd[1:], drivers["coupling"], sys_.current_limit), drivers["lag"], drivers["slew"],
        np.diff(t)[:, None] / 2.0,
    )  # fmt: skip

    # measured positions on every row (interpolated over missing frames) and a smoothed velocity
    idx = np.nonzero(used)[0]
    p_all = np.column_stack([np.interp(t, t[idx], meas[idx, a]) for a in range(3)])
    win = max(5, int(round(SMOOTH_S / dt)) | 1)
    v_all = savgol_filter(p_all, win, 2, deriv=1, delta=dt, axis=0, mode="interp")

    # the weight column and the instruments do not depend on the latency
    q_w, v_w = constant_force(t, 2, -1.0 / mass)
    # constant lateral force errors of the calibration (N): nuisance columns, exogenous
    bias_columns = [constant_force(t, axis, 1.0 / mass) for axis in (0, 1)]
    ref = np.asarray(tel.get("ref", np.full((n, 3), np.nan)), dtype=float)
    have_ref = bool(np.asarray(tel.get("has_ref", True))) and np.isfinite(ref).all()
    if have_ref:
        v_ref = np.gradient(ref, t, axis=0)
        d_ref = -drag_acceleration(v_ref, sample.radius, mass, mu, rho)
        q_dref, v_dref = double_integral(t, d_ref, 0.5 * (d_ref[:-1] + d_ref[1:]))

    size = max(10, int(round(window_s / dt)))
    windows = make_windows(t, used, size, max_shift)
    if len(windows.rows) < 8:
        raise ValueError(
            f"{source}: only {len(windows.rows)} windows of {window_s:g} s have enough measurements; "
            f"allowed: at least 8 (about {8 * window_s:g} s of tracked motion)"
        )
    nw = len(windows.rows)
    y = windows.project(np.nan_to_num(meas[windows.rows]))
    b = y.reshape(-1)
    keep0 = np.repeat(windows.w.reshape(-1) > 0, 3)

    fits: dict[int, RegressionFit] = {}
    designs: dict[int, tuple[NDArray, NDArray | None, NDArray, NDArray]] = {}
    for shift in frames:
        # true position at row j ~ the measurement at row j + shift
        p = np.concatenate([p_all[shift:], np.repeat(p_all[-1:], shift, axis=0)])
        v = np.concatenate([v_all[shift:], np.repeat(v_all[-1:], shift, axis=0)])
        pm = 0.5 * (p[:-1] + p[1:])
        f = sys_.force(np.vstack([p, pm]), np.vstack([i_meas, i_mid]), alpha) / mass
        q_f, v_f = double_integral(t, f[:n], f[n:])
        drag = -drag_acceleration(v, sample.radius, mass, mu, rho)
        drag_mid = -drag_acceleration(0.5 * (v[:-1] + v[1:]), sample.radius, mass, mu, rho)
        q_d, v_d = double_integral(t, drag, drag_mid)
        pairs = [(q_f, v_f), (q_w, v_w), (q_d, v_d), *bias_columns]
        cols = [windows.window_of(q, vv, shift) for q, vv in pairs]
        a = np.stack([windows.project(c) for c in cols], axis=-1).reshape(-1, len(cols))
        z = None
        if have_ref:
            zcols = [ref[windows.rows - shift], cols[1]]  # aligned with the regressors, like X_F
            zcols.append(windows.window_of(q_dref, v_dref, shift))
            zcols += cols[3:]
            z = np.stack([windows.project(c) for c in zcols], axis=-1).reshape(-1, len(zcols))
        fits[shift] = solve_windows(a, b, z, nw, keep0)
        designs[shift] = (a, z, p, pm)

    # latency: the residual of each candidate over the rows every candidate keeps
    common = np.logical_and.reduce([fits[s].keep for s in frames])
    cost = np.array([float(np.mean(fits[s].residual[common] ** 2)) for s in frames])
    best = int(frames[int(np.argmin(cost))])
    if use_column:
        chosen = int(column_frames)  # type: ignore[arg-type]
        latency_est = Estimate(lat_value, lat_std)
        lat_source = "latency_s column (median over the rows with a new measurement)"
    else:
        chosen = best
        inflation = max(fits[chosen].variance_inflation, 1.0)
        latency_est = Estimate(chosen * dt, _latency_std(cost, frames.index(chosen), dt, int(common.sum()), inflation))
        lat_source = f"data: lowest residual over {frames[0]}..{frames[-1]} frames"
    fit = fits[chosen]
    correction: dict[str, Any] | None = None
    if calibration != "trust" and not fit.estimator.startswith("instrumental"):
        correction = {"skipped": "the reference barely moves: a position-dependent error cannot be told apart"}
    elif calibration != "trust":
        fit, correction = _fit_calibration_error(
            sys_,
            fit,
            designs[chosen],
            windows,
            chosen,
            t,
            np.vstack([i_meas, i_mid]),
            alpha / mass,
            b,
            nw,
            keep0,
            calibration == "fit",
            win,
        )
    std = np.sqrt(np.maximum(np.diag(fit.cov), 0.0))
    keep = fit.keep
    rms = float(np.sqrt(np.mean(fit.residual[keep] ** 2)))
    record: dict[str, Any] = {
        "system": label,
        "source": source,
        "rows": n,
        "duration_s": float(t[-1] - t[0]),
        "control_period_s": dt,
        "measurements": int(fresh.sum()),
        "measurement_outliers": int(fresh.sum() - used.sum()),
        "estimator": fit.estimator,
        "instrument_partial_r2": {"force_scale": fit.instrument_r2[0], "drag_scale": fit.instrument_r2[1]}
        if fit.instrument_r2
        else None,
        "variance_inflation": fit.variance_inflation,
        "window_s": size * dt,
        "windows": nw,
        "residual_rms_m": rms,
        "residual_outliers": int(keep0.sum() - keep.sum()),
        "latency_source": lat_source,
        "latency_frames": chosen,
        "latency_best_fit_frames": best,
        "latency_cost_m2": {str(s): c for s, c in zip(frames, cost)},
        "slew_A_per_s": drivers["slew"],
        "slew_fitted": drivers["slew_fitted"],
        "lag_residual_rms_A": drivers["residual_rms_A"],
        "coupling": None if drivers["coupling"] is None else np.round(drivers["coupling"], 5).tolist(),
        "lateral_bias_N": {"x": float(fit.theta[3]), "y": float(fit.theta[4])},
        "calibration_error": correction,
        "correlation": _correlation(fit.cov),
        "sample": {"radius_m": sample.radius, "mass_kg": mass, "alpha_A_m2_per_T": alpha},
        "force_convention": "correct",
        "units": "SI (N, s, m, A)",
    }
    prior_std = np.zeros(3) if fit.cov_prior is None else np.sqrt(np.maximum(np.diag(fit.cov_prior)[:3], 0.0))
    if fit.cov_prior is not None and correction is not None:
        correction["std_from_the_prior"] = dict(zip(("force_scale", "weight_N", "drag_scale"), prior_std.tolist()))
    return Identification(
        force_scale=Estimate(float(fit.theta[0]), float(std[0]), float(prior_std[0])),
        weight_N=Estimate(float(fit.theta[1]), float(std[1]), float(prior_std[1])),
        drag_scale=Estimate(float(fit.theta[2]), float(std[2]), float(prior_std[2])),
        lag_s=Estimate(drivers["lag"], drivers["lag_std"]),
        latency_s=latency_est,
        fit=record,
    )


def _fit_calibration_error(
    system: CoilSystem,
    base: RegressionFit,
    design: tuple[NDArray, NDArray | None, NDArray, NDArray],
    windows: Windows,
    shift: int,
    t: NDArray[np.float64],
    currents: NDArray[np.float64],
    alpha_per_mass: float,
    b: NDArray[np.float64],
    n_windows: int,
    keep0: NDArray[np.bool_],
    near_field: bool,
    smooth_window: int,
) -> tuple[RegressionFit, dict[str, Any]]:
    """Refit with the calibration-error columns beside the base fit's (ridge prior ``N(0, 1)`` on
    each, in units of its prior standard deviation); returns the fit and a record of it. The
    columns are their own instruments (exogenous); the reference instruments' strength is the base
    fit's, on the force column alone."""
    a, z, p, pm = design
    n = len(t)
    # the error is a smooth function of position: evaluated on smoothed positions, the camera noise
    # does not enter the columns (the errors-in-variables bias of noisy regressors)
    ps = savgol_filter(p, smooth_window, 2, axis=0, mode="interp")
    cols = calibration_columns(system, np.vstack([ps, 0.5 * (ps[:-1] + ps[1:])]), currents, 1.0, near_field)
    cols *= alpha_per_mass
    extra = []
    for c in cols:
        q, v = double_integral(t, c[:n], c[n:])
        extra.append(windows.project(windows.window_of(q, v, shift)).reshape(-1))
    e = np.stack(extra, axis=-1)
    # what moves with the reference (the force scale's instrument) is the force scale's: the fitted
    # error is held to none of it (g c = 0, a constraint like the strengths' sum), and the prior's
    # spread along that direction goes into the force scale's uncertainty (solve_windows' prior_columns)
    assert z is not None  # only after an instrumental-variable base fit
    g = (z[:, 0] * keep0) @ e
    sigma = 1.4826 * float(np.median(np.abs(base.residual[base.keep])))
    k0, k = a.shape[1], e.shape[1]
    penalty = np.zeros((k0 + k, k0 + k))
    penalty[k0:, k0:] = PRIOR_WEIGHT * sigma**2 * np.eye(k)
    # a change common to every strength is the force scale itself: the strengths' sum is held at zero
    n_dipole = len(PARAMETERS_PER_SOURCE) * len(system.source_positions)
    strength = k0 + np.arange(len(PARAMETERS_PER_SOURCE) - 1, n_dipole, len(PARAMETERS_PER_SOURCE))
    penalty[np.ix_(strength, strength)] += COMMON_STRENGTH_WEIGHT * sigma**2
    norm = math.hypot(*g)
    if norm > 0:
        penalty[k0:, k0:] += COMMON_STRENGTH_WEIGHT * sigma**2 * len(strength) * np.outer(g / norm, g / norm)
    fit = solve_windows(
        np.hstack([a, e]), b, np.hstack([z, e]), n_windows, keep0, penalty, check_instruments=False, prior_columns=k
    )
    fit.estimator = base.estimator + ", the calibration-error columns their own instruments"
    fit.instrument_r2 = base.instrument_r2
    coef = fit.theta[a.shape[1] :]
    labels = column_labels(system, near_field)
    order = np.argsort(-np.abs(coef))[:5]
    before = float(np.sqrt(np.mean(base.residual[base.keep] ** 2)))
    after = float(np.sqrt(np.mean(fit.residual[fit.keep] ** 2)))
    return fit, {
        "model": "each dipole's position, direction and strength, linearised (6 per source)"
        + (", and a near-field dipole of the last coil (3 moment components)" if near_field else ""),
        "prior_std": {
            "position_m": PRIOR_POSITION_M,
            "direction_rad": PRIOR_DIRECTION_RAD,
            "strength": PRIOR_STRENGTH,
            **({"near_field_moment": NEAR_FIELD_PRIOR, "near_field_depth_m": NEAR_FIELD_DEPTH_M} if near_field else {}),
        },
        "parameters": int(len(coef)),
        "largest_in_prior_std": {labels[k]: float(coef[k]) for k in order},
        "coefficients_in_prior_std": [float(v) for v in coef],
        "residual_rms_m": {"calibration_trusted": before, "calibration_fitted": after},
        "without_it": {"force_scale": float(base.theta[0]), "weight_N": float(base.theta[1])},
    }


def _correlation(cov: NDArray[np.float64]) -> dict[str, float]:
    s = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    c = cov / np.outer(s, s)
    return {
        "force_scale,weight_N": float(c[0, 1]),
        "force_scale,drag_scale": float(c[0, 2]),
        "weight_N,drag_scale": float(c[1, 2]),
    }


def _latency_std(cost: NDArray[np.float64], k: int, dt: float, rows: int, inflation: float) -> float:
    """Latency uncertainty (s) from the residual's curvature over the frames around the best ``k``.

    With the residual variance sigma^2 = cost[k], a Gaussian likelihood gives
    var(L) = 2 sigma^2 / (rows d^2cost/dL^2), times ``inflation`` (how much the correlation
    of the residuals within windows inflates the variance of the other parameters); never
    below the quantisation dt / sqrt(12); the whole grid's width where no curvature shows.
    """
    floor = dt / math.sqrt(12.0)
    if 0 < k < len(cost) - 1:
        curv = cost[k - 1] - 2.0 * cost[k] + cost[k + 1]
    elif len(cost) > 1:
        j = k + 1 if k == 0 else k - 1
        curv = 2.0 * (cost[j] - cost[k])
    else:
        curv = 0.0
    if not curv > 0:
        return float(len(cost) * dt)
    var_frames = 2.0 * cost[k] * inflation / (rows * curv)
    return float(max(dt * math.sqrt(var_frames), floor))


def identify_file(
    path: str | Path,
    system: str | CoilSystem = "5coil",
    *,
    latency: str = "auto",
    system_name: str | None = None,
    calibration: str = "fit",
) -> Identification:
    """:func:`identify` on a telemetry CSV (only its rig columns are read)."""
    tel = load_rig_telemetry(path)
    return identify(tel, system, latency=latency, source=str(path), system_name=system_name, calibration=calibration)


def pool(results: list[Identification], sources: list[str]) -> Identification:
    """One estimate from several trials' identifications: each parameter's inverse-variance weighted
    mean, its standard deviation widened by the trials' scatter where that exceeds their own
    uncertainties (chi^2 per degree of freedom above 1); the prior's part
    (:attr:`Estimate.prior_std`) is shared by trials on one rig, so it is averaged with the same
    weights, not shrunk (a bound: the trials' prior errors are taken as fully correlated);
    ``fit`` keeps each trial's record."""
    if not results:
        raise ValueError("pool needs at least one identification")
    pooled: dict[str, Estimate] = {}
    for name in PARAMETERS:
        est = [getattr(r, name) for r in results]
        v = np.array([e.value for e in est])
        total = np.array([e.std for e in est])
        prior = np.minimum(np.array([e.prior_std for e in est]), total)
        w = 1.0 / np.maximum(total**2, 1e-300)
        mean = float(np.sum(w * v) / np.sum(w))
        data_var = (total**2 - prior**2) * w**2  # each trial's data part, through its weight
        common = float(np.sum(w * prior) / np.sum(w))
        chi2 = float(np.sum(w * (v - mean) ** 2)) / max(len(v) - 1, 1)
        spread = math.sqrt(max(chi2, 1.0)) * math.sqrt(float(np.sum(data_var))) / float(np.sum(w))
        pooled[name] = Estimate(mean, float(math.hypot(spread, common)), common)
    fit: dict[str, Any] = {
        "pooled": "inverse-variance weighted mean over the files; the data's part of the std widened by their "
        "scatter (chi^2/dof > 1), plus the calibration prior's part, common to the files, averaged",
        "files": [{"source": src, **r.as_dict()} for src, r in zip(sources, results)],
    }
    return Identification(**pooled, fit=fit)


def identify_files(
    paths: list[str | Path] | tuple[str | Path, ...],
    system: str | CoilSystem = "5coil",
    *,
    latency: str = "auto",
    system_name: str | None = None,
    calibration: str = "fit",
) -> Identification:
    """:func:`identify_file` on each telemetry CSV, one fit each, :func:`pool`-ed into one estimate
    (a single file gives its own fit unchanged). Trials on one rig share its calibration error but
    not necessarily their weight (the water's temperature): pool only files of the same sample and bath."""
    resolved = [str(Path(p).resolve()) for p in paths]
    if len(set(resolved)) != len(resolved):
        twice = sorted({str(p) for p, r in zip(paths, resolved) if resolved.count(r) > 1})
        raise ValueError(f"telemetry files named more than once: {twice}; allowed: each file once")
    if len(paths) == 1:
        return identify_file(paths[0], system, latency=latency, system_name=system_name, calibration=calibration)
    results = [
        identify_file(p, system, latency=latency, system_name=system_name, calibration=calibration) for p in paths
    ]
    return pool(results, [str(p) for p in paths])


def write_parameters(ident: Identification, path: str | Path) -> Path:
    """Write :meth:`Identification.as_dict` as JSON, atomically (a temporary file beside it, renamed)."""
    return write_text_atomic(path, json.dumps(ident.as_dict(), indent=2, allow_nan=False) + "\n")
