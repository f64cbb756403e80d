"""Fit a point-dipole coil model to field measurements (nonlinear least squares).

Each coil is modelled as ``sources_per_coil`` dipoles whose moments scale with
the coil's current.  Given the source positions the field is linear in the
moments, so the fit is a variable projection: scipy's ``least_squares`` moves
the positions while the moments are solved exactly by linear least squares at
every step.  Starting positions come from a coarse search over shells around
the measured region unless given.  The quality measure is R^2 over all field
components, as the calibration software the paper cites reports.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from eddy_gym.calibration.system import Coil, CoilSystem, DipoleSource
from eddy_gym.physics import MU0

__all__ = ["Measurements", "FitResult", "fit"]

_C = MU0 / (4.0 * np.pi)
_LSQ = {"method": "trf", "x_scale": "jac", "xtol": 1e-10, "ftol": 1e-10, "max_nfev": 200}


@dataclass(frozen=True)
class Measurements:
    """Calibration measurements: one row per (position, currents) with the field measured there.

    :param positions: probe positions (N, 3) (m)
    :param currents: coil currents (N, n) (A, peak)
    :param fields: measured field (N, 3) (T, peak)
    """

    positions: NDArray[np.float64]
    currents: NDArray[np.float64]
    fields: NDArray[np.float64]

    def __post_init__(self) -> None:
        p = np.atleast_2d(np.asarray(self.positions, dtype=float))
        i = np.atleast_2d(np.asarray(self.currents, dtype=float))
        b = np.atleast_2d(np.asarray(self.fields, dtype=float))
        if p.shape[1:] != (3,) or b.shape[1:] != (3,) or not (len(p) == len(i) == len(b)):
            raise ValueError(
                f"measurements need positions (N, 3), currents (N, n), fields (N, 3); got {p.shape}, {i.shape}, {b.shape}"
            )
        for name, arr in (("positions", p), ("currents", i), ("fields", b)):
            if not np.all(np.isfinite(arr)):
                rows = np.unique(np.nonzero(~np.isfinite(arr))[0])[:5].tolist()
                raise ValueError(f"measurements: {name} has non-finite values in rows {rows}")
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "currents", i)
        object.__setattr__(self, "fields", b)

    @classmethod
    def from_rows(cls, rows: ArrayLike, n_coils: int) -> Measurements:
        """From an (N, 3 + n + 3) array of ``[x, y, z, I_1..I_n, Bx, By, Bz]`` rows (SI)."""
        a = np.atleast_2d(np.asarray(rows, dtype=float))
        if a.shape[1] != 6 + n_coils:
            raise ValueError(f"rows must have 3 + {n_coils} + 3 = {6 + n_coils} columns, got {a.shape[1]}")
        return cls(a[:, :3], a[:, 3 : 3 + n_coils], a[:, 3 + n_coils :])

    @property
    def n_coils(self) -> int:
        return self.currents.shape[1]


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit`.

    :param system: the fitted :class:`CoilSystem`
    :param r_squared: 1 - SS_res / SS_tot over all field components
    :param rmse: RMS field residual (T)
    :param residuals: measured minus modelled field (N, 3) (T)
    :param success: whether the optimiser reported convergence
    """

    system: CoilSystem
    r_squared: float
    rmse: float
    residuals: NDArray[np.float64]
    success: bool
    message: str


def _tensors(points: NDArray[np.float64], sources: NDArray[np.float64]) -> NDArray[np.float64]:
    """Dipole field tensors T (N, S, 3, 3) with B = T @ m, for points (N, 3), sources (S, 3)."""
    r = points[:, None, :] - sources[None, :, :]
    r2 = np.einsum("nsi,nsi->ns", r, r)
    inv_r3 = r2**-1.5
    rr = r[..., :, None] * r[..., None, :] / r2[..., None, None]
    return _C * inv_r3[..., None, None] * (3.0 * rr - np.eye(3))


class _Problem:
    """Variable-projection residuals for fixed measurements and source-to-coil map."""

    def __init__(self, meas: Measurements, coil_of_source: NDArray[np.int64]) -> None:
        self.meas = meas
        self.coil_of_source = coil_of_source
        self.target = meas.fields.ravel()

    def design(self, sources: NDArray[np.float64]) -> NDArray[np.float64]:
        t = _tensors(self.meas.positions, sources)  # (N, S, 3, 3)
        t = t * self.meas.currents[:, self.coil_of_source][..., None, None]
        n, s = t.shape[:2]
        return t.transpose(0, 2, 1, 3).reshape(3 * n, 3 * s)

    def solve(self, flat_sources: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        d = self.design(flat_sources.reshape(-1, 3))
        moments = cast(NDArray[np.float64], np.linalg.lstsq(d, self.target, rcond=None)[0])
        return moments.reshape(-1, 3), d @ moments - self.target

    def residual(self, flat_sources: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.solve(flat_sources)[1]


def _fibonacci_sphere(n: int) -> NDArray[np.float64]:
    k = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * k / n)
    theta = np.pi * (1.0 + 5.0**0.5) * k
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


def _initial_positions(
    meas: Measurements, sources_per_coil: Sequence[int], rng: np.random.Generator
) -> NDArray[np.float64]:
    """Coarse start: for each coil, the best single-dipole candidate on shells around the data.

    Coils are searched one at a time (two sweeps), the others held at their
    current guess; with independently varied currents the other coils act as
    zero-mean noise in the first sweep.  Extra sources of a coil start a few mm
    from its first one.
    """
    centre = meas.positions.mean(axis=0)
    extent = float(np.max(np.linalg.norm(meas.positions - centre, axis=1)))
    extent = max(extent, 1e-3)
    dirs = _fibonacci_sphere(160)
    candidates = np.concatenate([centre + f * extent * dirs for f in (1.3, 1.7, 2.3, 3.2, 4.5)])
    n = meas.n_coils
    chosen: list[NDArray[np.float64] | None] = [None] * n
    for _sweep in range(2):
        for c in range(n):
            others = [k for k in range(n) if k != c and chosen[k] is not None]
            coil_map = np.array(others + [c])
            fixed = np.array([chosen[k] for k in others]).reshape(-1, 3)
            best, best_cost = None, np.inf
            prob = _Problem(meas, coil_map)
            for q in candidates:
                res = prob.residual(np.concatenate([fixed.ravel(), q]))
                cost = float(res @ res)
                if cost < best_cost:
                    best, best_cost = q, cost
            chosen[c] = best
    out = []
    for c in range(n):
        base = np.asarray(chosen[c])
        out.append(base)
        for _ in range(sources_per_coil[c] - 1):
            out.append(base + rng.normal(scale=0.1 * extent, size=3))
    return np.array(out)


def fit(
    measurements: Measurements,
    sources_per_coil: int | Sequence[int] = 1,
    initial_positions: ArrayLike | None = None,
    *,
    name: str = "fitted",
    coil_names: Sequence[str] | None = None,
    seed: int = 0,
    **system_kwargs: object,
) -> FitResult:
    """Fit a dipole model of every coil to field measurements.

    :param measurements: positions, currents and measured fields (SI)
    :param sources_per_coil: dipoles per coil, one number or one per coil
    :param initial_positions: starting source positions (S, 3) (m), coil by coil; a
        coarse search is used if None
    :param name: ``System_Name`` of the result
    :param coil_names: names of the coils (default ``Coil_0``...)
    :param seed: seeds the placement of extra sources per coil
    :param system_kwargs: passed to :class:`CoilSystem` (``workspace``, ``current_limit`` ...)
    :return: :class:`FitResult` with the system and R^2
    """
    n = measurements.n_coils
    counts = [sources_per_coil] * n if isinstance(sources_per_coil, int) else list(sources_per_coil)
    if len(counts) != n or any(int(k) < 1 for k in counts):
        raise ValueError(f"sources_per_coil must be >= 1 for each of the {n} coils, got {sources_per_coil!r}")
    counts = [int(k) for k in counts]
    n_sources = sum(counts)
    if 3 * len(measurements.positions) < 6 * n_sources:
        raise ValueError(
            f"{len(measurements.positions)} measurements give {3 * len(measurements.positions)} equations, "
            f"fewer than the {6 * n_sources} unknowns of {n_sources} dipoles"
        )
    coil_of_source = np.repeat(np.arange(n), counts)
    rng = np.random.default_rng(seed)
    if initial_positions is None:
        x0 = _initial_positions(measurements, counts, rng)
        if max(counts) > 1:
            # refine the one-dipole model first, then let the extra sources split off
            first = _Problem(measurements, np.arange(n))
            starts = np.cumsum([0] + counts[:-1])
            single = least_squares(first.residual, x0[starts].ravel(), **_LSQ).x.reshape(-1, 3)
            x0 = x0 + np.repeat(single - x0[starts], counts, axis=0)
    else:
        x0 = np.asarray(initial_positions, dtype=float)
        if x0.shape != (n_sources, 3):
            raise ValueError(f"initial_positions must have shape ({n_sources}, 3), got {x0.shape}")
    prob = _Problem(measurements, coil_of_source)
    sol = least_squares(prob.residual, x0.ravel(), **_LSQ)
    moments, res = prob.solve(sol.x)
    positions = sol.x.reshape(-1, 3)

    names = list(coil_names) if coil_names is not None else [f"Coil_{k}" for k in range(n)]
    coils = []
    for c in range(n):
        srcs = []
        for k, s in enumerate(np.nonzero(coil_of_source == c)[0]):
            m = moments[s]
            norm = float(np.linalg.norm(m))
            direction = m / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
            srcs.append(DipoleSource(f"Src_{k}", positions[s].copy(), direction, _C * norm))
        coils.append(Coil(names[c], tuple(srcs)))
    system = CoilSystem(name=name, coils=tuple(coils), **system_kwargs)  # type: ignore[arg-type]
    residuals = -res.reshape(-1, 3)
    centred = measurements.fields - measurements.fields.mean(axis=0)
    r2 = 1.0 - float(np.sum(residuals**2) / np.sum(centred**2))
    return FitResult(
        system=system,
        r_squared=r2,
        rmse=float(np.sqrt(np.mean(residuals**2))),
        residuals=residuals,
        success=bool(sol.success),
        message=str(sol.message),
    )
