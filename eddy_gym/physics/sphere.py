"""Induced dipole of a conducting, non-magnetic solid sphere in a uniform AC field.

The complex dipole gain ``g`` relates the complex induced moment to the applied
field, ``m = g B`` (A m^2 per T).  It follows from integrating the eddy-current
density of a sphere in a uniform oscillating field (Nagel 2017; the complex dipole-gain equation of the
paper).  The time-averaged force uses ``alpha = Re(g) / 2``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.constants import mu_0
from scipy.special import bernoulli

__all__ = ["MU0", "sphere_gain", "sphere_alpha", "skin_depth", "propagation_constant"]

MU0: float = float(mu_0)
"""Vacuum permeability (N/A^2), CODATA value from scipy."""

_SERIES_RADIUS = 0.5
"""Below this |a k| the closed form cancels catastrophically; use the series."""


def _series_coefficients(n_terms: int = 14) -> NDArray[np.float64]:
    """Coefficients c_n of ``f(x) = 1 - 3/x^2 + 3 cot(x)/x = sum_n c_n x^(2n)``.

    From the Bernoulli expansion ``cot x = sum_n (-1)^n 2^(2n) B_2n x^(2n-1) / (2n)!``
    the constant and 1/x^2 terms cancel, leaving ``c_n = 3 (-1)^(n+1) 2^(2n+2)
    B_(2n+2) / (2n+2)!`` for n >= 1 (c_1 = -1/15).
    """
    b = bernoulli(2 * n_terms + 2)
    return np.array(
        [
            3.0 * (-1) ** (n + 1) * 2.0 ** (2 * n + 2) * b[2 * n + 2] / math.factorial(2 * n + 2)
            for n in range(1, n_terms + 1)
        ]
    )


_COEFFS = _series_coefficients()


def _stable_cot(x: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """cot(x) for complex x without overflow when |Im x| is large.

    ``cot x = i (1 + e^{2ix}) / (e^{2ix} - 1)``; written with the exponential whose
    modulus is <= 1 (``e^{-2ix}`` for Im x < 0, ``e^{2ix}`` otherwise).
    """
    neg = x.imag < 0
    e = np.exp(np.where(neg, -2j * x, 2j * x))
    return np.where(neg, 1j * (1 + e) / (1 - e), -1j * (1 + e) / (1 - e))


def _shape_function(x: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """``f(x) = 1 - 3/x^2 + 3 cot(x)/x``, the bracket of the dipole gain."""
    out = np.empty_like(x)
    small = np.abs(x) < _SERIES_RADIUS
    xs = x[small]
    x2 = xs * xs
    # Horner evaluation of sum_n c_n x^(2n), n >= 1.
    acc = np.zeros_like(xs)
    for c in _COEFFS[::-1]:
        acc = acc * x2 + c
    out[small] = acc * x2
    xl = x[~small]
    out[~small] = 1.0 - 3.0 / (xl * xl) + 3.0 * _stable_cot(xl) / xl
    return out


def propagation_constant(conductivity: ArrayLike, frequency: ArrayLike) -> NDArray[np.complex128]:
    """Complex propagation constant ``k = sqrt(-i omega sigma mu0)`` (1/m).

    :param conductivity: electrical conductivity sigma (S/m)
    :param frequency: drive frequency f (Hz), omega = 2 pi f
    """
    omega = 2.0 * np.pi * np.asarray(frequency, dtype=float)
    return np.sqrt(-1j * omega * np.asarray(conductivity, dtype=float) * MU0)


def skin_depth(conductivity: ArrayLike, frequency: ArrayLike) -> NDArray[np.float64] | float:
    """Electromagnetic skin depth ``delta = sqrt(2 / (omega sigma mu0))`` (m).

    >>> round(float(skin_depth(3.5e7, 14.5e3)) * 1e3, 3)  # aluminium, mm
    0.706
    """
    omega = 2.0 * np.pi * np.asarray(frequency, dtype=float)
    out = np.sqrt(2.0 / (omega * np.asarray(conductivity, dtype=float) * MU0))
    return float(out) if out.ndim == 0 else out


def _validate_positive(name: str, value: NDArray[np.float64]) -> None:
    if not np.all(np.isfinite(value)) or np.any(value <= 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


def sphere_gain(radius: ArrayLike, conductivity: ArrayLike, frequency: ArrayLike) -> NDArray[np.complex128] | complex:
    """Complex dipole gain ``g`` of a solid conducting sphere (A m^2 / T).

    ``g = -(2 pi a^3 / mu0) (1 - 3/x^2 + 3 cot(x)/x)`` with ``x = a k`` and
    ``k = sqrt(-i omega sigma mu0)``: the paper's complex dipole-gain equation rewritten.  Inputs
    broadcast against each other.

    Limits: low frequency ``g ~ -2 pi i omega sigma a^5 / 15``; high frequency
    (skin depth << a) ``g -> -2 pi a^3 / mu0`` (a perfect diamagnet).

    :param radius: sphere radius a (m), > 0
    :param conductivity: sigma (S/m), > 0
    :param frequency: f (Hz), > 0
    :return: complex gain, a Python complex for scalar inputs

    >>> g = sphere_gain(0.01, 3.5e7, 14.5e3)
    >>> round(g.real, 3), round(g.imag, 3)
    (-4.47, -0.492)
    """
    a, s, f = np.broadcast_arrays(
        np.asarray(radius, dtype=float),
        np.asarray(conductivity, dtype=float),
        np.asarray(frequency, dtype=float),
    )
    _validate_positive("radius", a)
    _validate_positive("conductivity", s)
    _validate_positive("frequency", f)
    x = np.atleast_1d(a * propagation_constant(s, f)).astype(complex)
    g = -(2.0 * np.pi * np.atleast_1d(a) ** 3 / MU0) * _shape_function(x.ravel()).reshape(x.shape)
    if a.ndim == 0:
        return complex(g[0])
    return g


def sphere_alpha(radius: ArrayLike, conductivity: ArrayLike, frequency: ArrayLike) -> NDArray[np.float64] | float:
    """Time-averaged induced-dipole coefficient ``alpha = Re(g) / 2`` (A m^2 / T).

    Negative for any conductor: the sphere is pushed toward low field.  The
    default sample, a 10 mm aluminium sphere (3.5e7 S/m; the radius is assumed,
    the paper does not state it), at the paper's 14.5 kHz:

    >>> round(sphere_alpha(0.01, 3.5e7, 14.5e3), 3)
    -2.235
    """
    g = sphere_gain(radius, conductivity, frequency)
    if isinstance(g, complex):
        return g.real / 2.0
    return np.real(g) / 2.0
