"""The prediction-error regression of identification: windowed double integrals of the model's
accelerations, the window projection, the instrumental-variable (or least-squares) solve and
its covariance clustered by window (SI units)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from eddy_gym.identification.rig_telemetry import OUTLIER_SIGMA
from eddy_gym.plant.sample import drag_coefficient

__all__ = [
    "MIN_INSTRUMENT_R2",
    "WEAK_INSTRUMENT_R2",
    "Windows",
    "RegressionFit",
    "clustered_cov",
    "double_integral",
    "make_windows",
    "partial_r2",
    "solve_windows",
    "constant_force",
    "drag_acceleration",
]

MIN_INSTRUMENT_R2 = 0.02
"""Least first-stage partial R^2 of the force column (a quarter of it for the drag column) on
the reference instruments for the instrumental-variable estimate (else least squares): below it
the reference does not move. Least squares is far worse in closed loop than a weak instrument
(on the rig plant it took the force scale and the weight 50-85% low where the instruments'
R^2 was 0.07-0.19), so any moving reference is used."""
WEAK_INSTRUMENT_R2 = 0.2
"""Below this first-stage partial R^2 the estimator's name says the instrument is weak (its
standard deviations are then large, and honest only to first order)."""


def clustered_cov(
    bread: NDArray[np.float64], inst: NDArray[np.float64], res: NDArray[np.float64], groups: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Sandwich covariance of the estimate solving ``inst^T (b - a theta) = 0``, ``bread =
    pinv(inst^T a)``, residuals ``res`` correlated within ``groups`` and independent between them
    (least squares: ``inst = a``)."""
    n_groups = int(groups.max()) + 1
    score = np.zeros((n_groups, inst.shape[1]))
    np.add.at(score, groups, inst * res[:, None])
    return bread @ (score.T @ score) @ bread.T * n_groups / max(n_groups - 1, 1)


def double_integral(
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
class Windows:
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


def make_windows(t: NDArray[np.float64], used: NDArray[np.bool_], size: int, first: int) -> Windows:
    n = len(t)
    starts = np.arange(first, n - size + 1, size)
    rows = starts[:, None] + np.arange(size)[None, :]
    w = used[rows].astype(float)
    ok = w.sum(1) >= max(size // 3, 3)  # a third of the rows: 20 measurements in 2 s at 30 Hz
    rows, w = rows[ok], w[ok]
    return Windows(rows, w, t[rows] - t[rows[:, :1]])


@dataclass
class RegressionFit:
    theta: NDArray[np.float64]
    cov: NDArray[np.float64]
    residual: NDArray[np.float64]
    keep: NDArray[np.bool_]
    estimator: str
    instrument_r2: list[float]
    variance_inflation: float
    cov_prior: NDArray[np.float64] | None = None
    """The part of ``cov`` that the prior's spread adds (``prior_columns``), None without one."""


def partial_r2(a: NDArray, z: NDArray, j: int, exog: int) -> float:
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


def solve_windows(
    a: NDArray,
    b: NDArray,
    z: NDArray | None,
    n_windows: int,
    keep0: NDArray[np.bool_],
    penalty: NDArray[np.float64] | None = None,
    check_instruments: bool = True,
    prior_columns: int = 0,
) -> RegressionFit:
    """Instrumental variables (``z`` given) or least squares of ``b ~ a theta`` (rows grouped by
    window), dropping residual outliers; the covariance is the sandwich clustered by window.
    Falls back to least squares when the instruments do not explain the force column.

    :param penalty: ridge terms added to the normal equations, in units of ``b`` squared: a vector
        (one per column of ``a``: a Gaussian prior ``theta_k ~ N(0, sigma^2 / penalty_k)`` for
        residuals of standard deviation sigma; zero leaves a column unpenalised) or a full matrix
        (a prior precision, times sigma^2)
    :param check_instruments: test the instruments' strength (else ``z`` is used as given)
    :param prior_columns: the last this many columns are coefficients believed ``N(0, 1)``; the
        ``penalty`` on them is that prior's precision (times sigma^2) plus any identifying
        constraints (heavy penalties along directions held at zero, not beliefs). The covariance
        then also carries the spread of the estimate over the ``N(0, 1)`` belief: the bias that
        the penalty puts into the estimate, so a coefficient the data cannot settle, or a
        direction a constraint fixes, stays uncertain by its prior"""
    r2: list[float] = []
    estimator = "least squares"
    if z is not None and not check_instruments:
        estimator = "instrumental variables (reference)"
    elif z is not None:
        r2 = [partial_r2(a[keep0], z[keep0], j, 1) for j in (0, 2)]
        if r2[0] >= MIN_INSTRUMENT_R2 and r2[1] >= MIN_INSTRUMENT_R2 / 4:
            estimator = "instrumental variables (reference)"
            if r2[0] < WEAK_INSTRUMENT_R2:
                estimator = f"instrumental variables (reference; weak: partial R^2 {r2[0]:.2f})"
        else:
            estimator = "least squares (the reference barely moves: closed-loop bias possible)"
            z = None
    inst = a if z is None else z
    if penalty is None:
        ridge = np.zeros((a.shape[1], a.shape[1]))
    else:
        ridge = np.asarray(penalty, dtype=float)
        ridge = np.diag(ridge) if ridge.ndim == 1 else ridge
    keep = keep0.copy()
    theta = np.zeros(a.shape[1])
    r = b.copy()
    for _ in range(3):
        zk, ak, bk = inst[keep], a[keep], b[keep]
        theta = np.linalg.lstsq(zk.T @ ak + ridge, zk.T @ bk, rcond=None)[0]
        r = b - a @ theta
        sigma = 1.4826 * float(np.median(np.abs(r[keep])))
        new = keep0 & (np.abs(r) <= OUTLIER_SIGMA * sigma)
        if np.array_equal(new, keep):
            break
        keep = new
    rk = np.where(keep, r, 0.0)
    ik = inst * keep[:, None]
    bread = np.linalg.pinv(ik.T @ (a * keep[:, None]) + ridge)
    windows = np.arange(len(b)) // (len(b) // n_windows)  # rows are grouped by window, in order
    cov = clustered_cov(bread, ik, rk, windows)
    naive = bread @ (ik.T @ ik) @ bread.T * float(np.sum(rk**2)) / max(int(keep.sum()) - a.shape[1], 1)
    vif = float(np.max(np.diag(cov)[:3] / np.maximum(np.diag(naive)[:3], 1e-300)))  # the data's part alone
    cov_prior = None
    if prior_columns:
        # the true coefficients c ~ N(0, I) shift the estimating equations by penalty c: the ridge's bias
        spread = bread @ ridge[:, -prior_columns:]
        cov_prior = spread @ spread.T
        cov = cov + cov_prior
    return RegressionFit(theta, cov, r, keep, estimator, r2, vif, cov_prior)


def constant_force(t: NDArray[np.float64], axis: int, per_newton: float) -> tuple[NDArray, NDArray]:
    """The double integral (q, v at the rows) of a constant acceleration ``per_newton`` (1/kg) along
    ``axis``: the regressor of a constant force (the weight, a calibration's force bias)."""
    e = np.zeros((len(t), 3))
    e[:, axis] = per_newton
    return double_integral(t, e, e[1:])


def drag_acceleration(v: NDArray[np.float64], radius: float, mass: float, mu: float, rho: float) -> NDArray:
    """Schiller-Naumann drag per unit drag scale, as an acceleration (m/s^2), for velocities (..., 3)."""
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return drag_coefficient(speed, radius, mu, rho) * v / mass
