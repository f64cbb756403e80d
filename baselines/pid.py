"""PID position controller with integrator and anti-windup; gains by pole placement.

Design model per axis (the nominal model: mass m, Stokes drag c), in error
coordinates with the integral state: ``x = [int e dt, e, de/dt]``,
``d/dt x = [[0, 1, 0], [0, 0, 1], [0, 0, -c/m]] x + [0, 0, 1/m] u``.
Discretised with a zero-order hold at the control rate, the gains
``K = place_poles(Ad, Bd, exp(s dt))`` put the closed-loop poles at
``s = -2 pi f_b (0.8, 1.0, 1.25)`` (three distinct real poles: no overshoot
in the design model).  The default bandwidth ``f_b = 0.4 Hz`` sits below the
~0.6 Hz crossover cap that the 100 ms coil lag and the camera latency impose
(the paper used robust pole placement; see docs/baselines.md).  The controller's output
is the desired force ``F_d = W e_z + c v_ref - K x`` (N).

Anti-windup: the integral stops growing while the allocator cannot reach the
requested force (conditional integration) and its force is clamped to
``integral_limit``.  The position error entering the loop is saturated at
``error_limit`` (10 mm): a sample far from its reference (a new trial, a lost
detection) is pulled back at a bounded force instead of with a request the
coils cannot meet, which would swing the currents through zero.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.signal import cont2discrete, place_poles

from baselines.nominal import NominalModel

__all__ = ["PID", "design_gains", "POLE_PATTERN", "BANDWIDTH_HZ"]

BANDWIDTH_HZ = 0.4
"""The PID's default closed-loop bandwidth (Hz), fixed (see the module docstring)."""
POLE_PATTERN = (0.22, 0.33, 0.45)
"""Closed-loop poles as multiples of -2 pi f_b (distinct, as place_poles needs)."""


def design_gains(
    mass: float, drag: float, dt: float, bandwidth_hz: float = BANDWIDTH_HZ
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Gains K = [K_i, K_p, K_d] (N/(m s), N/m, N s/m) and the discrete (Ad, Bd, requested poles)."""
    if not bandwidth_hz > 0:
        raise ValueError(f"bandwidth_hz must be > 0, got {bandwidth_hz!r}")
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -drag / mass]])
    b = np.array([[0.0], [0.0], [1.0 / mass]])
    ad, bd, *_ = cont2discrete((a, b, np.eye(3), np.zeros((3, 1))), dt, method="zoh")
    poles = np.exp(-2.0 * np.pi * bandwidth_hz * np.array(POLE_PATTERN) * dt)
    k = place_poles(ad, bd, poles).gain_matrix[0]
    # to 12 significant digits: LAPACK's last bits (they vary with the BLAS kernel) do not reach the loop
    k = np.array([float(f"{g:.12g}") for g in k])
    return k, ad, bd, poles


class PID:
    """Three independent axes with the same gains.

    :param model: nominal model (mass, drag, weight)
    :param dt: control period (s)
    :param bandwidth_hz: closed-loop bandwidth f_b (Hz)
    :param integral_limit: largest integral force per axis (N)
    :param force_limit: largest |F_d| per axis (N)
    :param error_limit: saturation of the position error per axis (m)
    """

    def __init__(
        self,
        model: NominalModel,
        dt: float,
        bandwidth_hz: float = BANDWIDTH_HZ,
        integral_limit: float = 150e-6,
        force_limit: float = 1e-3,
        error_limit: float = 10e-3,
    ) -> None:
        self.model = model
        self.dt = float(dt)
        self.bandwidth_hz = float(bandwidth_hz)
        self.gains, self.ad, self.bd, self.poles = design_gains(model.mass, model.drag, dt, bandwidth_hz)
        self.integral_limit = float(integral_limit)
        self.force_limit = float(force_limit)
        self.error_limit = float(error_limit)
        self._integral_bound = self.integral_limit / max(abs(self.gains[0]), 1e-300)
        self._hover = model.hover_force
        self.integral = np.zeros(3)

    def reset(self) -> None:
        self.integral = np.zeros(3)

    def force(
        self,
        position: NDArray[np.float64],
        velocity: NDArray[np.float64],
        ref_pos: NDArray[np.float64],
        ref_vel: NDArray[np.float64],
        integrate: bool = True,
    ) -> NDArray[np.float64]:
        """Desired force (N) from the estimate and the reference (m, m/s)."""
        ki, kp, kd = self.gains
        e = np.minimum(np.maximum(position - ref_pos, -self.error_limit), self.error_limit)
        de = velocity - ref_vel
        if integrate:
            lim = self._integral_bound
            self.integral = np.minimum(np.maximum(self.integral + e * self.dt, -lim), lim)
        f = self._hover + self.model.drag * ref_vel - (ki * self.integral + kp * e + kd * de)
        return np.minimum(np.maximum(f, -self.force_limit), self.force_limit)
