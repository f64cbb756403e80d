"""Sphere gain against its closed form, direct integration of the eddy currents, limits and the paper."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import spherical_jn

from eddy_gym.physics import MU0, propagation_constant, skin_depth, sphere_alpha, sphere_gain


def closed_form_paper(a: float, sigma: float, f: float) -> complex:
    """The paper's complex dipole-gain equation, evaluated literally with complex numpy (fine at moderate |ak|)."""
    w = 2 * np.pi * f
    k = np.sqrt(-1j * w * sigma * MU0)
    return complex(2j * np.pi * w * sigma * a / k**4 * (a**2 * k**2 - 3 + 3 * a * k / np.tan(a * k)))


def gain_by_integrating_current_density(a: float, sigma: float, f: float) -> complex:
    """m_z / B0 from m = 1/2 int r x J dV with Nagel's J (the paper's induced current density), by quadrature.

    With J = B0 C j1(kr) sin(theta) phi_hat, (r x J)_z = r J_phi sin(theta), so
    m_z = (4 pi / 3) C B0 int_0^a r^3 j1(kr) dr.
    """
    w = 2 * np.pi * f
    k = complex(np.sqrt(-1j * w * sigma * MU0))
    ka = k * a
    j1 = spherical_jn(1, ka)
    dj1 = spherical_jn(1, ka, derivative=True)
    c = -3j * w * sigma * a / (2 * ka * dj1 + 4 * j1)

    def integrand(r: float, part: int) -> float:
        v = r**3 * spherical_jn(1, k * r)
        return v.real if part == 0 else v.imag

    re = quad(integrand, 0, a, args=(0,), epsabs=0, epsrel=1e-12, limit=200)[0]
    im = quad(integrand, 0, a, args=(1,), epsabs=0, epsrel=1e-12, limit=200)[0]
    return complex(4 * np.pi / 3 * c * (re + 1j * im))


def test_alpha_of_the_papers_sphere_is_minus_2_235() -> None:
    # docs/physics.md: alpha(10 mm, 3.5e7 S/m, 14.5 kHz) = -2.235 A m^2/T
    assert sphere_alpha(0.01, 3.5e7, 14.5e3) == pytest.approx(-2.235, abs=5e-4)


def test_skin_depth_of_aluminium_at_14_5_khz_is_0_71_mm() -> None:
    assert skin_depth(3.5e7, 14.5e3) == pytest.approx(0.71e-3, abs=0.005e-3)


@pytest.mark.parametrize(
    ("a", "sigma", "f"),
    [(0.01, 3.5e7, 14.5e3), (0.005, 3.5e7, 1e3), (0.002, 5.8e7, 2e4), (0.01, 1e6, 500.0), (0.02, 3.5e7, 50.0)],
)
def test_gain_matches_closed_form_and_current_density_integral(a: float, sigma: float, f: float) -> None:
    g = sphere_gain(a, sigma, f)
    assert g == pytest.approx(closed_form_paper(a, sigma, f), rel=1e-9)
    assert g == pytest.approx(gain_by_integrating_current_density(a, sigma, f), rel=1e-7)


def test_low_frequency_limit() -> None:
    a, sigma = 0.01, 3.5e7
    errors = []
    for f in (1e-2, 1e-1, 1.0):
        w = 2 * np.pi * f
        expected = -2j * np.pi * w * sigma * a**5 / 15
        g = sphere_gain(a, sigma, f)
        errors.append(abs(g.imag / expected.imag - 1))
        assert errors[-1] < 1e-4
        # the real part is second order in omega: far below the imaginary part
        assert abs(g.real) < 1e-2 * abs(g.imag)
    # the relative error of the limit is O(omega^2): a decade in f is two in error
    assert errors[1] / errors[0] == pytest.approx(100, rel=0.05)
    assert errors[2] / errors[1] == pytest.approx(100, rel=0.05)


def test_high_frequency_limit_is_perfect_diamagnet() -> None:
    a = 0.01
    g = sphere_gain(a, 3.5e7, 1e9)
    assert g == pytest.approx(-2 * np.pi * a**3 / MU0, rel=1e-3)
    # and approaches it monotonically with a 1 / (a/delta) correction
    limits = [abs(sphere_gain(a, 3.5e7, f).real / (-2 * np.pi * a**3 / MU0) - 1) for f in (1e5, 1e6, 1e7)]
    assert limits[0] > limits[1] > limits[2]


def test_series_and_closed_form_agree_across_the_switch_point() -> None:
    # |a k| = 0.5 is where the implementation switches; both sides must be continuous.
    sigma, f = 3.5e7, 14.5e3
    k = abs(propagation_constant(sigma, f))
    radii = 0.5 / k * np.array([0.999999, 1.000001])
    g = sphere_gain(radii, sigma, f)
    # gain scales as a^5 in this regime
    assert g[1] / g[0] == pytest.approx((radii[1] / radii[0]) ** 5, rel=1e-5)


def test_no_nan_over_radii_and_frequencies() -> None:
    radii = np.geomspace(0.1e-3, 50e-3, 60)[:, None]
    freqs = np.geomspace(1.0, 10e6, 80)[None, :]
    g = sphere_gain(radii, 3.5e7, freqs)
    assert g.shape == (60, 80)
    assert np.all(np.isfinite(g))
    assert np.all(g.real < 0)  # diamagnetic-like everywhere
    assert np.all(g.imag < 0)  # lossy: moment lags the field
    # |Re g| grows with frequency toward the diamagnetic limit, never beyond it
    assert np.all(np.diff(g.real, axis=1) < 0)
    assert np.all(-g.real <= 2 * np.pi * radii**3 / MU0 * (1 + 1e-12))


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_bad_inputs_raise_naming_the_argument(bad: float) -> None:
    with pytest.raises(ValueError, match="radius"):
        sphere_gain(bad, 3.5e7, 14.5e3)
    with pytest.raises(ValueError, match="frequency"):
        sphere_alpha(0.01, 3.5e7, bad)
