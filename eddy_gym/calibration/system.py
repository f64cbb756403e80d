"""`CoilSystem`: a calibrated electromagnet array as a sum of point-dipole sources.

The thin object layer over :mod:`eddy_gym.physics`.  A coil is one or more
dipole sources whose moments scale linearly with that coil's current; the
actuation matrix ``A(p)`` (8 x n, rows ``[B; G5]`` per ampere) packs the field
and gradient of every coil at a point, so ``[B; G5] = A(p) @ I``.

Currents are signed **peak** amplitudes (A) of in-phase AC drive and the
returned fields and gradients are peak amplitudes.  Cross-coupling between
coils (``coupling``) is stored for the actuator model; the methods here take
the actual coil currents.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eddy_gym.physics import (
    MU0,
    convention_factor,
    dipole_field,
    dipole_gradient,
    dipole_hessian,
    force_jacobian_position,
    gradient5,
    gradient_from5,
    induced_force,
)

__all__ = ["DipoleSource", "Coil", "CoilSystem", "CurrentConvention", "DEFAULT_CURRENT_LIMIT", "DEFAULT_FREQUENCY"]

CurrentConvention = Literal["peak", "rms"]
CURRENT_CONVENTIONS = ("peak", "rms")
DEFAULT_CURRENT_LIMIT = 100.0
"""The paper's array's current limit (A, peak): the default of a calibration that states none."""
DEFAULT_FREQUENCY = 14.5e3
"""The paper's array's drive frequency (Hz): the default of a calibration that states none."""


@dataclass(frozen=True)
class DipoleSource:
    """One order-1 (dipole) source of the mpem format.

    :param name: source key in the file, e.g. ``"Src_0"``
    :param position: source position (m), shape (3,)
    :param direction: unit direction, shape (3,)
    :param coefficient: signed ``b1 = mu0 m / (4 pi)`` per ampere along ``direction``
        (T m^3/A; T m^3 for the zero-current offset source)
    """

    name: str
    position: NDArray[np.float64]
    direction: NDArray[np.float64]
    coefficient: float

    @property
    def moment(self) -> NDArray[np.float64]:
        """Dipole moment per ampere (A m^2/A), ``4 pi b1 / mu0 * direction``."""
        return (4.0 * np.pi / MU0) * self.coefficient * self.direction


@dataclass(frozen=True)
class Coil:
    """A named coil (or the zero-current ``Offset`` entry) and its sources."""

    name: str
    sources: tuple[DipoleSource, ...]


@dataclass(frozen=True, eq=False)
class CoilSystem:
    """A calibrated coil array.

    :param name: system name (mpem ``System_Name``)
    :param coils: the coils, in current-vector order
    :param offset: the mpem ``Offset`` entry (a DC field at zero current), or None.
        It is excluded from :meth:`field` unless asked and induces no eddy force.
    :param current_limit: largest allowed |I| per coil (A, peak)
    :param frequency: drive frequency (Hz)
    :param current_convention: ``"peak"``: the coefficients are per peak ampere;
        ``"rms"``: per RMS ampere, so they are divided by sqrt(2) to act on peak currents
    :param coupling: n x n cross-coupling matrix (actual = coupling @ commanded), identity if none
    :param workspace: [[xmin, xmax], [ymin, ymax], [zmin, zmax]] (m), or None if unknown
    """

    name: str
    coils: tuple[Coil, ...]
    offset: Coil | None = None
    current_limit: float = DEFAULT_CURRENT_LIMIT
    frequency: float = DEFAULT_FREQUENCY
    current_convention: CurrentConvention = "peak"
    coupling: NDArray[np.float64] | None = None
    workspace: NDArray[np.float64] | None = None
    _positions: NDArray[np.float64] = field(init=False, repr=False)
    _moments: NDArray[np.float64] = field(init=False, repr=False)
    _mixing: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.coils:
            raise ValueError("a CoilSystem needs at least one coil")
        if any(not c.sources for c in self.coils):
            empty = [c.name for c in self.coils if not c.sources]
            raise ValueError(f"coils without sources: {empty}")
        if self.current_convention not in CURRENT_CONVENTIONS:
            raise ValueError(
                f"current_convention must be one of {CURRENT_CONVENTIONS}, got {self.current_convention!r}"
            )
        if not np.isfinite(self.current_limit) or self.current_limit <= 0:
            raise ValueError(f"current_limit must be finite and > 0 (A), got {self.current_limit!r}")
        if not np.isfinite(self.frequency) or self.frequency <= 0:
            raise ValueError(f"frequency must be finite and > 0 (Hz), got {self.frequency!r}")
        n = len(self.coils)
        coupling = np.eye(n) if self.coupling is None else np.asarray(self.coupling, dtype=float)
        if coupling.shape != (n, n) or not np.all(np.isfinite(coupling)):
            raise ValueError(f"coupling must be a finite {n} x {n} matrix, got shape {coupling.shape}")
        object.__setattr__(self, "coupling", coupling)
        if self.workspace is not None:
            ws = np.asarray(self.workspace, dtype=float)
            if ws.shape != (3, 2) or not np.all(np.isfinite(ws)) or np.any(ws[:, 0] >= ws[:, 1]):
                raise ValueError(f"workspace must be [[xmin,xmax],[ymin,ymax],[zmin,zmax]] with min < max, got {ws!r}")
            object.__setattr__(self, "workspace", ws)
        scale = 1.0 if self.current_convention == "peak" else 1.0 / np.sqrt(2.0)
        sources = [(k, s) for k, c in enumerate(self.coils) for s in c.sources]
        positions = np.array([s.position for _, s in sources], dtype=float)
        moments = np.array([s.moment for _, s in sources], dtype=float) * scale
        mixing = np.zeros((len(sources), n))
        mixing[np.arange(len(sources)), [k for k, _ in sources]] = 1.0
        object.__setattr__(self, "_positions", positions)
        object.__setattr__(self, "_moments", moments)
        object.__setattr__(self, "_mixing", mixing)

    # ------------------------------------------------------------------ basic facts
    @property
    def n_coils(self) -> int:
        """Number of independently driven coils."""
        return len(self.coils)

    @property
    def coil_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.coils)

    @property
    def source_positions(self) -> NDArray[np.float64]:
        """All coil sources' positions (S, 3) (m), in coil order."""
        return self._positions.copy()

    @property
    def source_moments(self) -> NDArray[np.float64]:
        """All coil sources' moments per peak ampere (S, 3) (A m^2/A)."""
        return self._moments.copy()

    @property
    def source_coil(self) -> NDArray[np.int64]:
        """Index of the coil each source belongs to, shape (S,)."""
        return np.argmax(self._mixing, axis=1)

    @property
    def workspace_center(self) -> NDArray[np.float64]:
        """Centre of the workspace box (m); raises if the workspace is unknown."""
        if self.workspace is None:
            raise ValueError(f"system {self.name!r} has no workspace (add Workspace_Dimensions)")
        return self.workspace.mean(axis=1)

    # ------------------------------------------------------------------ per-ampere maps
    def _per_source(self, position: ArrayLike) -> NDArray[np.float64]:
        p = np.asarray(position, dtype=float)
        if p.shape[-1:] != (3,):
            raise ValueError(f"position must have shape (..., 3) (m), got {p.shape}")
        return p[..., None, :]

    def actuation(self, position: ArrayLike) -> NDArray[np.float64]:
        """Actuation matrix ``A(p)`` (rows ``[B; G5]`` per peak ampere).

        :param position: point(s) (m), shape (3,) or (..., 3)
        :return: shape (8, n) or (..., 8, n); units T/A (rows 0-2) and T/(m A) (rows 3-7)
        """
        p = self._per_source(position)
        b = dipole_field(p, self._positions, self._moments)  # (..., S, 3)
        g = dipole_gradient(p, self._positions, self._moments)  # (..., S, 3, 3)
        rows = np.concatenate([b, gradient5(g)], axis=-1)  # (..., S, 8)
        return np.einsum("...sk,sn->...kn", rows, self._mixing)

    def actuation_derivatives(
        self, position: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Per-ampere field, full gradient and Hessian of every coil at ``position``.

        :return: ``B`` (..., 3, n) (T/A), ``G`` (..., 3, 3, n) with G[i, j] = dB_i/dx_j
            (T/(m A)), ``H`` (..., 3, 3, 3, n) (T/(m^2 A))
        """
        p = self._per_source(position)
        b = dipole_field(p, self._positions, self._moments)
        g = dipole_gradient(p, self._positions, self._moments)
        h = dipole_hessian(p, self._positions, self._moments)
        return (
            np.einsum("...si,sn->...in", b, self._mixing),
            np.einsum("...sij,sn->...ijn", g, self._mixing),
            np.einsum("...sijk,sn->...ijkn", h, self._mixing),
        )

    # ------------------------------------------------------------------ at given currents
    def _currents(self, currents: ArrayLike) -> NDArray[np.float64]:
        i = np.asarray(currents, dtype=float)
        if i.shape[-1:] != (self.n_coils,):
            raise ValueError(f"currents must have shape (..., {self.n_coils}) (A), got {i.shape}")
        return i

    def field(self, position: ArrayLike, currents: ArrayLike, include_offset: bool = False) -> NDArray[np.float64]:
        """Peak field B (T) at ``position`` (..., 3) for coil currents (..., n) (A).

        :param include_offset: add the DC field of the ``Offset`` source (if any)
        """
        a = self.actuation(position)
        b = np.einsum("...kn,...n->...k", a[..., :3, :], self._currents(currents))
        if include_offset and self.offset is not None:
            p = self._per_source(position)
            pos = np.array([s.position for s in self.offset.sources])
            mom = np.array([s.moment for s in self.offset.sources])
            b = b + dipole_field(p, pos, mom).sum(axis=-2)
        return b

    def gradient5(self, position: ArrayLike, currents: ArrayLike) -> NDArray[np.float64]:
        """Peak gradient G5 (T/m), shape (..., 5)."""
        a = self.actuation(position)
        return np.einsum("...kn,...n->...k", a[..., 3:, :], self._currents(currents))

    def force(
        self, position: ArrayLike, currents: ArrayLike, alpha: float, convention: str = "correct"
    ) -> NDArray[np.float64]:
        """Cycle-averaged force on the sphere (N), shape (..., 3).

        :param alpha: sphere coefficient Re(g)/2 (A m^2/T), see :func:`eddy_gym.physics.sphere_alpha`
        :param convention: ``"correct"`` alpha [B]_f G5, or ``"paper"`` 2 alpha [B]_f G5
        """
        bg = np.einsum("...kn,...n->...k", self.actuation(position), self._currents(currents))
        return induced_force(bg[..., :3], bg[..., 3:], alpha, convention)

    def force_jacobian_currents(
        self, position: ArrayLike, currents: ArrayLike, alpha: float, convention: str = "correct"
    ) -> NDArray[np.float64]:
        """dF/dI (N/A), shape (..., 3, n).

        With ``B = sum_c b_c I_c`` and ``G = sum_c G_c I_c``, ``F = s alpha G B`` so
        column c is ``s alpha (G_c B + G b_c)``.
        """
        a = self.actuation(position)
        return force_jacobian_from_actuation(a, self._currents(currents), alpha, convention)

    def force_jacobian_position(
        self, position: ArrayLike, currents: ArrayLike, alpha: float, convention: str = "correct"
    ) -> NDArray[np.float64]:
        """Stiffness dF/dp (N/m), shape (..., 3, 3); negative definite at an open-loop stable point."""
        bc, gc, hc = self.actuation_derivatives(position)
        i = self._currents(currents)
        b = np.einsum("...in,...n->...i", bc, i)
        g = np.einsum("...ijn,...n->...ij", gc, i)
        h = np.einsum("...ijkn,...n->...ijk", hc, i)
        return force_jacobian_position(b, g, h, alpha, convention)

    def __repr__(self) -> str:
        n_src = len(self._positions)
        return f"CoilSystem(name={self.name!r}, n_coils={self.n_coils}, sources={n_src}, current_limit={self.current_limit} A)"


def force_jacobian_from_actuation(
    actuation: NDArray[np.float64], currents: NDArray[np.float64], alpha: float, convention: str = "correct"
) -> NDArray[np.float64]:
    """dF/dI (N/A), shape (..., 3, n), from an actuation matrix (..., 8, n) and currents (..., n)."""
    bc = actuation[..., :3, :]
    gc = gradient_from5(np.swapaxes(actuation[..., 3:, :], -1, -2))  # (..., n, 3, 3)
    b = np.einsum("...kn,...n->...k", bc, currents)
    g = np.einsum("...nij,...n->...ij", gc, currents)
    cols = np.einsum("...nij,...j->...in", gc, b) + np.einsum("...ij,...jn->...in", g, bc)
    return convention_factor(convention) * alpha * cols
