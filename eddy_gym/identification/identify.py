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
    dI/dt   = clip((I_cmd - I) / tau, -S, S)           (each coil)
    meas[k] = p[k - L] + noise                         (L frames of camera latency)

with ``F_nom`` the nominal calibration's force :meth:`CoilSystem.force` for the nominal
sphere (:class:`~eddy_gym.plant.sample.SphereSample`: 10 mm, its alpha at the system's
frequency, the "correct" force convention) and ``m`` its inertial mass (displaced
water plus added mass).  Fitted: ``s`` (``force_scale``), ``W`` (``weight_N``, N), ``d``
(``drag_scale``), ``tau`` (``lag_s``, s) and ``L dt`` (``latency_s``, s).

Method:

1. **Lag.**  Row k's ``i_cmd`` is the command over the control period ending at row k,
   ``i_meas`` the current at row k, so ``i_meas[k] = current_at(i_meas[k-1], i_cmd[k],
   tau, S, t[k] - t[k-1])`` (:func:`eddy_gym.plant.actuators.currents_at`).
   ``tau`` and the slew limit ``S`` (A/s) are fitted over all coils and rows by
   ``scipy.optimize.least_squares`` (soft-L1 loss); ``S`` is kept only if it binds at ten
   or more coil-rows (else it cannot be seen, and the nominal 1000 A/s is used).
2. **Measurements.**  A row carries a measurement when ``meas`` changed since the row
   before (held values and NaN do not); outliers (more than 6 robust sigma from a
   9-sample running median) are dropped, and again after the fit (6 sigma of its residual).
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
6. **Uncertainty.**  ``(s, W, d)``: the instrumental-variable sandwich covariance
   clustered by window (residuals within a window are correlated; windows are taken
   as independent).  ``tau``: the same clustered sandwich of the current fit's Jacobian
   over 1 s blocks.  Latency from the data: the curvature of the residual over the
   frames, inflated as the clustering inflates the others, never below the frame
   quantisation (``dt / sqrt(12)``); from the column: its spread, never below 1 ms (the
   timing a rig's clock is trusted to).

The latency and the drag are strongly confounded in tracking data (a one-frame shift
looks like a change of ``d`` of about 1.5); ``s`` and ``W`` move by a few percent at most.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import median_filter
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from eddy_gym.atomic_file import write_text_atomic
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.evaluation.telemetry import read_telemetry
from eddy_gym.plant.actuators import ActuatorParams, currents_at
from eddy_gym.plant.sample import SphereSample, drag_coefficient
from eddy_gym.sensing.cameras import MAX_LATENCY_FRAMES

__all__ = [
    "PARAMETERS",
    "Estimate",
    "Identification",
    "identify",
    "identify_file",
    "load_rig_telemetry",
    "fit_lag",
    "lag_targets",
    "write_parameters",
    "MIN_DURATION_S",
    "MIN_VALID_FRACTION",
    "WINDOW_S",
]

PARAMETERS = ("force_scale", "weight_N", "drag_scale", "lag_s", "latency_s")
"""The fitted parameters, the keys of the output beside ``fit``."""
MIN_DURATION_S = 20.0
"""Shortest trial identified (s): the force scale and weight separate only over many windows."""
MIN_VALID_FRACTION = 0.5
"""Least fraction of rows with a new valid measurement."""
WINDOW_S = 2.0
"""Window of the prediction-error fit (s): long enough for accelerations to show above the
camera noise, short enough that the slow weight drift stays negligible."""
LATENCY_GRID_FRAMES = 4
"""The data fit tries latencies of 0 .. this many frames."""
LATENCY_CLOCK_S = 1e-3
"""Least uncertainty of a latency read from the ``latency_s`` column (s)."""
OUTLIER_SIGMA = 6.0
"""Measurements and residuals further than this many robust standard deviations are dropped."""
SMOOTH_S = 1.0
"""Savitzky-Golay window of the velocity used for drag (s)."""
COUPLING_GAIN = 0.2
"""Least fractional cut of the current fit's residual for which the coupled lag model is kept."""
MIN_INSTRUMENT_R2 = 0.2
"""Least first-stage partial R^2 of the force column (a quarter of it for the drag column) on
the reference instruments for the instrumental-variable estimate (else least squares)."""

_XYZ = ("x", "y", "z")


@dataclass(frozen=True)
class Estimate:
    """A fitted value and its standard deviation (SI)."""

    value: float
    std: float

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


# ---------------------------------------------------------------------------------- input


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def load_rig_telemetry(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """Read a telemetry CSV keeping only what a rig records (no ``true_*`` columns).

    Returns the arrays of :func:`eddy_gym.evaluation.telemetry.read_telemetry` without ``pos`` and
    ``weight``, plus ``has_ref`` and ``has_latency`` flags (0-d arrays).
    :raises ValueError: (one line) not a telemetry CSV, columns missing, cells that are not numbers
    :raises OSError: the file cannot be read
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            lengths = [(k, len(r)) for k, r in enumerate(reader) if r]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(_one_line(f"{path}: not a text CSV ({exc}); allowed: a telemetry CSV")) from None
    if not header:
        raise ValueError(f"{path}: empty file; allowed: a telemetry CSV with columns t, meas_*, i_cmd_*, i_meas_*")
    names = set(header)
    n_cmd = sum(1 for h in names if h.startswith("i_cmd_"))
    n_meas = sum(1 for h in names if h.startswith("i_meas_"))
    required = ["t", *(f"meas_{a}" for a in _XYZ)]
    required += [f"i_cmd_{k}" for k in range(max(n_cmd, 1))] + [f"i_meas_{k}" for k in range(max(n_cmd, 1))]
    missing = [c for c in required if c not in names]
    if missing:
        raise ValueError(
            f"{path}: missing column(s) {', '.join(missing)}; allowed: a telemetry CSV with t, meas_x..z, "
            "i_cmd_0.. and i_meas_0.. (one of each per coil)"
        )
    if n_meas != n_cmd:
        raise ValueError(f"{path}: {n_cmd} i_cmd_* but {n_meas} i_meas_* columns; allowed: one of each per coil")
    if not lengths:
        raise ValueError(f"{path}: no rows of numbers; allowed: at least {MIN_DURATION_S:g} s of telemetry")
    ragged = [(k, m) for k, m in lengths if m != len(header)]
    if ragged:
        k, m = ragged[0]
        raise ValueError(f"{path}: row {k} has {m} cells, the header {len(header)}; allowed: one cell per column")
    try:
        tel = read_telemetry(path)
    except ValueError as exc:
        raise ValueError(
            _one_line(f"{path}: not a telemetry CSV of numbers ({exc}); allowed: numbers (SI) or empty cells")
        ) from None
    tel = {k: v for k, v in tel.items() if k not in ("pos", "weight")}  # the simulator's truth: never used
    tel["has_ref"] = np.array(all(f"ref_{a}" in names for a in _XYZ))
    tel["has_latency"] = np.array("latency_s" in names)
    return tel


def _check(tel: dict[str, NDArray[np.float64]], n_coils: int, what: str) -> None:
    """Refuse telemetry the fit cannot use, naming the bad value and what is allowed (one line)."""
    t = np.asarray(tel["t"], dtype=float)
    if t.size == 0:
        raise ValueError(f"{what}: no rows of numbers; need at least {MIN_DURATION_S:g} s of telemetry")
    n = tel["i_cmd"].shape[1]
    if n != n_coils:
        raise ValueError(
            f"{what}: the telemetry has {n} coils (i_cmd_0..i_cmd_{n - 1}), the system has {n_coils}; "
            "allowed: a log of the system given"
        )
    bad_t = np.nonzero(~np.isfinite(t))[0]
    if bad_t.size:
        raise ValueError(f"{what}: t is {t[bad_t[0]]!r} at row {bad_t[0]}; allowed: finite times (s)")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise ValueError(f"{what}: t goes from {t[k - 1]!r} to {t[k]!r} s at row {k}; allowed: increasing times")
    for key, prefix in (("i_cmd", "i_cmd_"), ("i_act", "i_meas_")):
        cur = tel[key]
        bad = np.argwhere(~np.isfinite(cur))
        if bad.size:
            row, col = bad[0]
            raise ValueError(
                f"{what}: {prefix}{col} is {cur[row, col]!r} at row {row} (t = {t[row]:g} s); "
                "allowed: finite currents (A)"
            )
    duration = float(t[-1] - t[0])
    if duration < MIN_DURATION_S:
        raise ValueError(
            f"{what}: the trial lasts {duration:.3g} s; allowed: at least {MIN_DURATION_S:g} s of telemetry"
        )
    meas = tel["meas"]
    if np.any(np.isinf(meas)):
        row = int(np.argwhere(np.isinf(meas))[0][0])
        raise ValueError(f"{what}: meas_* is infinite at row {row}; allowed: finite positions (m) or empty cells")


def _fresh_measurements(meas: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Rows whose measurement is new: finite and not the held value of the row before."""
    fresh = np.all(np.isfinite(meas), axis=1)
    fresh[1:] &= ~np.all(meas[1:] == meas[:-1], axis=1)
    return fresh


def _drop_outliers(meas: NDArray[np.float64], fresh: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``fresh`` less the measurements far (> 6 robust sigma, per axis) from a 9-sample running median."""
    idx = np.nonzero(fresh)[0]
    if idx.size < 9:
        return fresh
    mv = meas[idx]
    dev = np.abs(mv - median_filter(mv, size=(9, 1), mode="nearest"))
    sigma = 1.4826 * np.median(dev, axis=0)
    bad = np.any(dev > OUTLIER_SIGMA * np.maximum(sigma, 1e-12), axis=1)
    out = fresh.copy()
    out[idx[bad]] = False
    return out


# ---------------------------------------------------------------------------------- current lag


def _clustered_cov(
    bread: NDArray[np.float64], inst: NDArray[np.float64], res: NDArray[np.float64], groups: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Sandwich covariance of the estimate solving ``inst^T (b - a theta) = 0``, ``bread =
    pinv(inst^T a)``, residuals ``res`` correlated within ``groups`` and independent between them
    (least squares: ``inst = a``)."""
    n_groups = int(groups.max()) + 1
    score = np.zeros((n_groups, inst.shape[1]))
    np.add.at(score, groups, inst * res[:, None])
    return bread @ (score.T @ score) @ bread.T * n_groups / max(n_groups - 1, 1)


def fit_lag(
    t: NDArray[np.float64], i_cmd: NDArray[np.float64], i_meas: NDArray[np.float64], current_limit: float
) -> dict[str, Any]:
    """Fit the coil lag ``tau`` (s) and slew limit (A/s) to the current channels, with the drivers'
    cross-coupling where the data show it.

    Each coil's current follows ``clip(C i_cmd)`` through the lag, ``C`` the coupling matrix.
    ``C`` is first the identity.  It is then fitted by least squares to the targets the lag
    implies (``(i1 - a i0) / (1 - a)``, ``a = exp(-h / tau)``, over the rows off the current
    and slew limits), ``tau`` is refitted through it, twice, and the coupled model is kept only if
    it cuts the residual by :data:`COUPLING_GAIN` or more.

    Returns ``tau``, ``tau_std`` (s), ``slew`` (A/s), ``slew_fitted`` (False: no row was
    slew-limited, the nominal value is kept), ``residual_rms_A``, ``coupling`` (the fitted
    (n, n) matrix, or None when the uncoupled model is kept).
    """
    plain = _fit_lag_through(t, i_cmd, i_meas, current_limit, None)
    best = plain
    coupling = np.eye(i_cmd.shape[1])
    h = np.diff(t)[:, None]
    i0, i1, cmd = i_meas[:-1], i_meas[1:], i_cmd[1:]
    for _ in range(2):
        a = np.exp(-h / best["tau"])
        implied = (i1 - a * i0) / np.maximum(1.0 - a, 1e-6)
        target = lag_targets(cmd, coupling, current_limit)
        linear = np.all(np.abs(target - i0) < 0.8 * best["slew"] * best["tau"], axis=1)
        linear &= np.all(np.abs(cmd) < current_limit, axis=1) & np.all(np.abs(implied) < current_limit, axis=1)
        if np.count_nonzero(linear) < 4 * cmd.shape[1]:
            break
        fitted, *_ = np.linalg.lstsq(cmd[linear], implied[linear], rcond=None)
        coupling = fitted.T
        best = _fit_lag_through(t, i_cmd, i_meas, current_limit, coupling)
    if best["residual_rms_A"] <= (1.0 - COUPLING_GAIN) * plain["residual_rms_A"]:
        return {**best, "coupling": coupling}
    return {**plain, "coupling": None}


def lag_targets(i_cmd: NDArray[np.float64], coupling: NDArray[np.float64] | None, current_limit: float) -> NDArray:
    """The coils' targets (A): the commands through ``coupling`` (None: the identity), saturated."""
    mixed = i_cmd if coupling is None else i_cmd @ np.asarray(coupling).T
    return np.clip(mixed, -current_limit, current_limit)


def _fit_lag_through(
    t: NDArray[np.float64],
    i_cmd: NDArray[np.float64],
    i_meas: NDArray[np.float64],
    current_limit: float,
    coupling: NDArray[np.float64] | None,
) -> dict[str, Any]:
    """:func:`fit_lag` for a given coupling (None: the identity)."""
    nominal_slew = ActuatorParams().slew_rate
    h = np.diff(t)[:, None]
    i0, i1 = i_meas[:-1], i_meas[1:]
    target = lag_targets(i_cmd[1:], coupling, current_limit)
    # a starting value from the linear band: (target - i1) = exp(-h / tau) (target - i0)
    e0, e1 = (target - i0).ravel(), (target - i1).ravel()
    a = float(np.clip(np.dot(e0, e1) / max(np.dot(e0, e0), 1e-300), 1e-3, 0.999))
    tau0 = float(np.clip(-np.median(h) / math.log(a), 1e-3, 5.0))
    groups = np.repeat(((t[1:] - t[1]) // 1.0).astype(np.int64), i_meas.shape[1])  # 1 s blocks of rows

    def residual(x: NDArray[np.float64], slew_fixed: float | None) -> NDArray[np.float64]:
        tau = math.exp(x[0])
        slew = slew_fixed if slew_fixed is not None else math.exp(x[1])
        return (currents_at(i0, target, tau, slew, h) - i1).ravel()

    def solve(x0: list[float], slew_fixed: float | None) -> Any:
        lo = [math.log(1e-4)] + ([] if slew_fixed is not None else [math.log(1.0)])
        hi = [math.log(10.0)] + ([] if slew_fixed is not None else [math.log(1e6)])
        first = least_squares(residual, x0, bounds=(lo, hi), args=(slew_fixed,))
        scale = max(1.4826 * float(np.median(np.abs(first.fun))), 1e-9)
        return least_squares(
            residual, first.x, bounds=(lo, hi), args=(slew_fixed,), loss="soft_l1", f_scale=3.0 * scale
        )

    sol = solve([math.log(tau0)], nominal_slew)
    tau, slew, slew_fitted = math.exp(sol.x[0]), nominal_slew, False
    # the slew limit is identified only where it binds: fit it, and keep it if it binds at some rows
    joint = solve([sol.x[0], math.log(nominal_slew)], None)
    tau_j, slew_j = math.exp(joint.x[0]), math.exp(joint.x[1])
    if np.count_nonzero(np.abs(target - i0) > slew_j * tau_j) >= 10 and joint.cost <= sol.cost:
        sol, tau, slew, slew_fitted = joint, tau_j, slew_j, True
    fixed = None if slew_fitted else nominal_slew
    step = 1e-6
    jac = np.column_stack(
        [
            (residual(sol.x + step * e, fixed) - residual(sol.x - step * e, fixed)) / (2.0 * step)
            for e in np.eye(len(sol.x))
        ]
    )
    cov = _clustered_cov(np.linalg.pinv(jac.T @ jac), jac, residual(sol.x, fixed), groups)
    return {
        "tau": tau,
        "tau_std": tau * math.sqrt(max(float(cov[0, 0]), 0.0)),
        "slew": slew,
        "slew_fitted": slew_fitted,
        "residual_rms_A": float(np.sqrt(np.mean(sol.fun**2))),
    }


# ---------------------------------------------------------------------------------- dynamics


def _double_integral(
    t: NDArray[np.float64], a_row: NDArray[np.float64], a_mid: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position and velocity (n, 3) from rest at t[0] under the acceleration sampled at the rows
    (n, 3) and mid-period (n - 1, 3): Simpson per period (exact for a quadratic in each)."""
    h = np.diff(t)[:, None]
    a0, a1 = a_row[:-1], a_row[1:]
    vel = np.concatenate([np.zeros((1, 3)), np.cumsum(h / 6.0 * (a0 + 4.0 * a_mid + a1), axis=0)])
    dp = vel[:-1] * h + h**2 / 6.0 * (a0 + 2.0 * a_mid)
    return np.concatenate([np.zeros((1, 3)), np.cumsum(dp, axis=0)]), vel


@dataclass
class _Windows:
    """Non-overlapping windows of H rows of the measurement series: rows ``rows`` (nw, H),
    weights ``w`` (nw, H) (1 where a measurement is used), local times ``tau`` (nw, H) (s)."""

    rows: NDArray[np.int64]
    w: NDArray[np.float64]
    tau: NDArray[np.float64]

    def window_of(self, q: NDArray[np.float64], v: NDArray[np.float64], shift: int) -> NDArray[np.float64]:
        """A double integral (q, v at the rows) relative to each window's start, ``shift`` rows
        earlier than the measurement rows (nw, H, 3)."""
        src = self.rows - shift
        s0 = src[:, :1]
        return q[src] - q[s0] - v[s0] * self.tau[..., None]

    def project(self, a: NDArray[np.float64]) -> NDArray[np.float64]:
        """Remove each window's weighted straight line in time, per axis; zero at unused rows."""
        w = self.w[..., None]
        tau = self.tau[..., None]
        s0, s1, s2 = w.sum(1), (w * tau).sum(1), (w * tau**2).sum(1)
        b0, b1 = (w * a).sum(1), (w * tau * a).sum(1)
        det = s0 * s2 - s1**2
        c0 = (s2 * b0 - s1 * b1) / det
        c1 = (s0 * b1 - s1 * b0) / det
        return (a - c0[:, None] - c1[:, None] * tau) * w


def _make_windows(t: NDArray[np.float64], used: NDArray[np.bool_], size: int, first: int) -> _Windows:
    n = len(t)
    starts = np.arange(first, n - size + 1, size)
    rows = starts[:, None] + np.arange(size)[None, :]
    w = used[rows].astype(float)
    ok = w.sum(1) >= max(size // 2, 3)
    rows, w = rows[ok], w[ok]
    return _Windows(rows, w, t[rows] - t[rows[:, :1]])


@dataclass
class _Fit:
    theta: NDArray[np.float64]
    cov: NDArray[np.float64]
    residual: NDArray[np.float64]
    keep: NDArray[np.bool_]
    estimator: str
    instrument_r2: list[float]
    variance_inflation: float


def _partial_r2(a: NDArray, z: NDArray, j: int, exog: int) -> float:
    """Share of column ``j`` of ``a`` that the instruments ``z`` explain beyond column ``exog``
    (the weight column, its own instrument): the first-stage partial R^2."""
    x = z[:, exog]
    xx = float(x @ x)

    def partial(v: NDArray) -> NDArray:
        return v - x[:, None] * (x @ v)[None, :] / xx if xx > 0 else v

    target = partial(a[:, j : j + 1])[:, 0]
    others = partial(np.delete(z, exog, axis=1))
    denom = float(target @ target)
    if denom <= 0 or not np.any(others):
        return 0.0
    coef = np.linalg.lstsq(others, target, rcond=None)[0]
    fitted = others @ coef
    return float(np.clip(1.0 - np.sum((target - fitted) ** 2) / denom, 0.0, 1.0))


def _solve(a: NDArray, b: NDArray, z: NDArray | None, n_windows: int, keep0: NDArray[np.bool_]) -> _Fit:
    """Instrumental variables (``z`` given) or least squares of ``b ~ a theta`` (rows grouped by
    window), dropping residual outliers; the covariance is the sandwich clustered by window.
    Falls back to least squares when the instruments do not explain the force column."""
    r2: list[float] = []
    estimator = "least squares"
    if z is not None:
        r2 = [_partial_r2(a[keep0], z[keep0], j, 1) for j in (0, 2)]
        if r2[0] >= MIN_INSTRUMENT_R2 and r2[1] >= MIN_INSTRUMENT_R2 / 4:
            estimator = "instrumental variables (reference)"
        else:
            estimator = "least squares (the reference barely moves: closed-loop bias possible)"
            z = None
    inst = a if z is None else z
    keep = keep0.copy()
    theta = np.zeros(a.shape[1])
    r = b.copy()
    for _ in range(3):
        zk, ak, bk = inst[keep], a[keep], b[keep]
        theta = np.linalg.lstsq(zk.T @ ak, zk.T @ bk, rcond=None)[0]
        r = b - a @ theta
        sigma = 1.4826 * float(np.median(np.abs(r[keep])))
        new = keep0 & (np.abs(r) <= OUTLIER_SIGMA * sigma)
        if np.array_equal(new, keep):
            break
        keep = new
    rk = np.where(keep, r, 0.0)
    ik = inst * keep[:, None]
    bread = np.linalg.pinv(ik.T @ (a * keep[:, None]))
    windows = np.arange(len(b)) // (len(b) // n_windows)  # rows are grouped by window, in order
    cov = _clustered_cov(bread, ik, rk, windows)
    naive = bread @ (ik.T @ ik) @ bread.T * float(np.sum(rk**2)) / max(int(keep.sum()) - a.shape[1], 1)
    vif = float(np.max(np.diag(cov)[:3] / np.maximum(np.diag(naive)[:3], 1e-300)))
    return _Fit(theta, cov, r, keep, estimator, r2, vif)


def _constant_force(t: NDArray[np.float64], axis: int, per_newton: float) -> tuple[NDArray, NDArray]:
    """The double integral (q, v at the rows) of a constant acceleration ``per_newton`` (1/kg) along
    ``axis``: the regressor of a constant force (the weight, a calibration's force bias)."""
    e = np.zeros((len(t), 3))
    e[:, axis] = per_newton
    return _double_integral(t, e, e[1:])


def _drag_acceleration(v: NDArray[np.float64], radius: float, mass: float, mu: float, rho: float) -> NDArray:
    """Schiller-Naumann drag per unit drag scale, as an acceleration (m/s^2), for velocities (..., 3)."""
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return drag_coefficient(speed, radius, mu, rho) * v / mass


def identify(
    tel: dict[str, NDArray[np.float64]],
    system: str | CoilSystem = "5coil",
    *,
    latency: str = "auto",
    window_s: float = WINDOW_S,
    sample: SphereSample | None = None,
    source: str = "telemetry",
    system_name: str | None = None,
) -> Identification:
    """Fit the plant parameters to one trial's telemetry arrays (keys of :func:`load_rig_telemetry`).

    :param system: the coil system the trial ran on (its nominal calibration gives F_nom)
    :param latency: ``"auto"`` (the ``latency_s`` column if present, else the data), ``"column"``
        or ``"fit"`` (the data: the best of 0..4 frames)
    :param window_s: prediction-error window (s)
    :param sample: the nominal sphere (mass, radius, alpha); default :class:`SphereSample`
    :param source: how ``fit`` names the input
    :raises ValueError: (one line) telemetry the fit cannot use
    """
    if latency not in ("auto", "column", "fit"):
        raise ValueError(f"latency must be 'auto', 'column' or 'fit', got {latency!r}")
    if not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and 0.3 <= window_s <= 10.0):
        raise ValueError(f"window_s must be in [0.3, 10] s, got {window_s!r}")
    sys_ = load_system(system)
    label = system_name or (system if isinstance(system, str) else sys_.name)
    _check(tel, sys_.n_coils, source)
    sample = sample or SphereSample()
    mass, alpha = sample.mass, sample.alpha(sys_.frequency)
    mu, rho = sample.viscosity, sample.fluid_density

    t = np.asarray(tel["t"], dtype=float)
    i_cmd, i_meas = np.asarray(tel["i_cmd"], dtype=float), np.asarray(tel["i_act"], dtype=float)
    meas = np.asarray(tel["meas"], dtype=float)
    n = len(t)
    dt = float(np.median(np.diff(t)))

    # measurements
    fresh = _fresh_measurements(meas)
    used = _drop_outliers(meas, fresh)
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
    lag = fit_lag(t, i_cmd, i_meas, sys_.current_limit)
    i_mid = currents_at(
        i_meas[:-1], lag_targets(i_cmd[1:], lag["coupling"], sys_.current_limit), lag["tau"], lag["slew"],
        np.diff(t)[:, None] / 2.0,
    )  # fmt: skip

    # measured positions on every row (interpolated over missing frames) and a smoothed velocity
    idx = np.nonzero(used)[0]
    p_all = np.column_stack([np.interp(t, t[idx], meas[idx, a]) for a in range(3)])
    win = max(5, int(round(SMOOTH_S / dt)) | 1)
    v_all = savgol_filter(p_all, win, 2, deriv=1, delta=dt, axis=0, mode="interp")

    # the weight column and the instruments do not depend on the latency
    q_w, v_w = _constant_force(t, 2, -1.0 / mass)
    # constant lateral force errors of the calibration (N): nuisance columns, exogenous
    bias_columns = [_constant_force(t, axis, 1.0 / mass) for axis in (0, 1)]
    ref = np.asarray(tel.get("ref", np.full((n, 3), np.nan)), dtype=float)
    have_ref = bool(np.asarray(tel.get("has_ref", True))) and np.isfinite(ref).all()
    if have_ref:
        v_ref = np.gradient(ref, t, axis=0)
        d_ref = -_drag_acceleration(v_ref, sample.radius, mass, mu, rho)
        q_dref, v_dref = _double_integral(t, d_ref, 0.5 * (d_ref[:-1] + d_ref[1:]))

    size = max(10, int(round(window_s / dt)))
    windows = _make_windows(t, used, size, max_shift)
    if len(windows.rows) < 8:
        raise ValueError(
            f"{source}: only {len(windows.rows)} windows of {window_s:g} s have enough measurements; "
            f"allowed: at least 8 (about {8 * window_s:g} s of tracked motion)"
        )
    nw = len(windows.rows)
    y = windows.project(np.nan_to_num(meas[windows.rows]))
    b = y.reshape(-1)
    keep0 = np.repeat(windows.w.reshape(-1) > 0, 3)

    fits: dict[int, _Fit] = {}
    for shift in frames:
        # true position at row j ~ the measurement at row j + shift
        p = np.concatenate([p_all[shift:], np.repeat(p_all[-1:], shift, axis=0)])
        v = np.concatenate([v_all[shift:], np.repeat(v_all[-1:], shift, axis=0)])
        pm = 0.5 * (p[:-1] + p[1:])
        f = sys_.force(np.vstack([p, pm]), np.vstack([i_meas, i_mid]), alpha) / mass
        q_f, v_f = _double_integral(t, f[:n], f[n:])
        drag = -_drag_acceleration(v, sample.radius, mass, mu, rho)
        drag_mid = -_drag_acceleration(0.5 * (v[:-1] + v[1:]), sample.radius, mass, mu, rho)
        q_d, v_d = _double_integral(t, drag, drag_mid)
        pairs = [(q_f, v_f), (q_w, v_w), (q_d, v_d), *bias_columns]
        cols = [windows.window_of(q, vv, shift) for q, vv in pairs]
        a = np.stack([windows.project(c) for c in cols], axis=-1).reshape(-1, len(cols))
        z = None
        if have_ref:
            zcols = [ref[windows.rows - shift], cols[1]]  # aligned with the regressors, like X_F
            zcols.append(windows.window_of(q_dref, v_dref, shift))
            zcols += cols[3:]
            z = np.stack([windows.project(c) for c in zcols], axis=-1).reshape(-1, len(zcols))
        fits[shift] = _solve(a, b, z, nw, keep0)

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
        "slew_A_per_s": lag["slew"],
        "slew_fitted": lag["slew_fitted"],
        "lag_residual_rms_A": lag["residual_rms_A"],
        "coupling": None if lag["coupling"] is None else np.round(lag["coupling"], 5).tolist(),
        "lateral_bias_N": {"x": float(fit.theta[3]), "y": float(fit.theta[4])},
        "correlation": _correlation(fit.cov),
        "sample": {"radius_m": sample.radius, "mass_kg": mass, "alpha_A_m2_per_T": alpha},
        "force_convention": "correct",
        "units": "SI (N, s, m, A)",
    }
    return Identification(
        force_scale=Estimate(float(fit.theta[0]), float(std[0])),
        weight_N=Estimate(float(fit.theta[1]), float(std[1])),
        drag_scale=Estimate(float(fit.theta[2]), float(std[2])),
        lag_s=Estimate(lag["tau"], lag["tau_std"]),
        latency_s=latency_est,
        fit=record,
    )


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
    path: str | Path, system: str | CoilSystem = "5coil", *, latency: str = "auto", system_name: str | None = None
) -> Identification:
    """:func:`identify` on a telemetry CSV (only its rig columns are read)."""
    tel = load_rig_telemetry(path)
    return identify(tel, system, latency=latency, source=str(path), system_name=system_name)


def write_parameters(ident: Identification, path: str | Path) -> Path:
    """Write :meth:`Identification.as_dict` as JSON, atomically (a temporary file beside it, renamed)."""
    return write_text_atomic(path, json.dumps(ident.as_dict(), indent=2, allow_nan=False) + "\n")
