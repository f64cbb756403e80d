"""The force-scale EKF: the paper's observer with a seventh state, the force gain.

State ``x = [p (3), v (3), s]`` (m, m/s, dimensionless); dynamics
``m dv/dt = s F(p, I(t)) - c v - W e_z`` with the nominal force model ``F``,
and ``s`` a random walk of spectral density ``q_s`` (1/s), starting at 1 with
standard deviation ``scale_std``.  Everything else (lagged currents, one
Dormand-Prince 5 step per period, the 4th-order transition matrix, latency
handling, gating) is as in :mod:`baselines.ekf`.

Why a multiplicative state: a sample's real force gain differs from the
calibration's by its radius, conductivity, the force convention and the
calibration error, by up to 5x under wide randomization.  A gain error is a
force error proportional to the command, so an additive disturbance estimate
fed back into the command chases itself; a gain estimate divides out.  The
scale also absorbs a weight error at hover (``s F = W`` is what the filter
sees), which is what the loop needs to hold the sample.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from baselines.ekf import EKF, GATE_CHI2, _currents, dp5_step, transition_series, white_acceleration_noise
from baselines.nominal import NominalModel
from eddy_gym.kernels.fastfield import force_and_stiffness_at
from eddy_gym.kernels.small_linalg import sandwich

__all__ = [
    "ScaleEKF",
    "predict_scaled",
    "propagate_scaled",
    "clamp_scale",
    "states_updated",
    "SCALE_BOUNDS",
    "DEFAULT_SCALE_NOISE",
    "DEFAULT_SCALE_STD",
    "DEFAULT_MAX_REJECTIONS",
]

SCALE_BOUNDS = (0.1, 10.0)
"""The estimate of s is kept within these bounds (a guard against a diverging filter)."""

DEFAULT_SCALE_STD = 0.5
"""Prior standard deviation of s at an episode start."""

DEFAULT_SCALE_NOISE = 1e-3
"""Spectral density q_s of the random walk of s (1/s): s may drift by ~0.03 in one second."""

DEFAULT_MAX_REJECTIONS = 10
"""Consecutive gated-out frames before this filter re-acquires (the paper's filter: 5).  A
re-acquisition onto an outlier burst is a step in the estimate, which the loop turns into a
force step; 10 frames (0.33 s at 30 Hz) rides out most bursts."""


@njit(cache=True)
def clamp_scale(x):  # pragma: no cover - compiled
    """Keep the estimate of s, ``x[6]``, within :data:`SCALE_BOUNDS` (in place)."""
    x[6] = min(max(x[6], SCALE_BOUNDS[0]), SCALE_BOUNDS[1])


@njit(cache=True)
def states_updated(reacquire):  # pragma: no cover - compiled
    """How many leading states a measurement updates: a re-acquisition jumps the position, which
    says nothing about s, so it updates position and velocity only (-1: all states)."""
    return 6 if reacquire else -1


@njit(cache=True)
def predict_scaled(x, p_cov, i0, cmd, dt, src_pos, src_mom, src_coil, model, q_scale):  # pragma: no cover
    """One period's prediction of the 7-state filter: (state (7,), covariance (7, 7), currents at the end)."""
    m = model[0]
    cur = _currents(i0, cmd, m, 0.5 * dt)  # linearise mid-interval
    f, kmat = force_and_stiffness_at(x[:3], src_pos, src_mom, src_coil, cur, m.scale)
    s_hat = x[6]
    a = np.zeros((7, 7))
    for d in range(3):
        a[d, 3 + d] = 1.0
        a[3 + d, 3 + d] = -m.drag / m.mass
        a[3 + d, 6] = f[d] / m.mass
        for e in range(3):
            a[3 + d, e] = s_hat * kmat[d, e] / m.mass
    phi = transition_series(a, dt)
    qd = white_acceleration_noise(m.q, dt, 7)
    qd[6, 6] = q_scale * dt
    x_new, i_new = propagate_scaled(x, i0, cmd, dt, src_pos, src_mom, src_coil, model)
    p_new = sandwich(phi, p_cov) + qd
    return x_new, p_new, i_new


@njit(cache=True)
def propagate_scaled(x, i0, cmd, dt, src_pos, src_mom, src_coil, model):  # pragma: no cover - compiled
    """:func:`predict_scaled`'s state and currents alone (the same arithmetic), without the covariance."""
    x_new = dp5_step(x, i0, cmd, dt, src_pos, src_mom, src_coil, model)
    clamp_scale(x_new)
    return x_new, _currents(i0, cmd, model[0], dt)


class ScaleEKF(EKF):
    """:class:`baselines.ekf.EKF` with the force-scale state ``s`` (``x[6]``).

    :param scale_noise: spectral density q_s of s's random walk (1/s)
    :param scale_std: prior standard deviation of s (s starts at 1)
    """

    n_states = 7

    def __init__(
        self,
        model: NominalModel,
        dt: float,
        accel_noise: float = (2e-3) ** 2,
        gate: float | None = GATE_CHI2,
        max_rejections: int = DEFAULT_MAX_REJECTIONS,
        scale_noise: float = DEFAULT_SCALE_NOISE,
        scale_std: float = DEFAULT_SCALE_STD,
    ) -> None:
        if not (np.isfinite(scale_noise) and scale_noise >= 0):
            raise ValueError(f"scale_noise must be finite and >= 0 (1/s), got {scale_noise!r}")
        if not (np.isfinite(scale_std) and scale_std > 0):
            raise ValueError(f"scale_std must be finite and > 0, got {scale_std!r}")
        super().__init__(model, dt, accel_noise, gate, max_rejections)
        self.scale_noise = float(scale_noise)
        self.scale_std = float(scale_std)

    def _initial(
        self, position: NDArray[np.float64], position_std: float, velocity_std: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """At rest at ``position`` with s = 1 (prior std ``scale_std``)."""
        x6, p6 = super()._initial(position, position_std, velocity_std)
        p = np.zeros((7, 7))
        p[:6, :6] = p6
        p[6, 6] = self.scale_std**2
        return np.concatenate([x6, [1.0]]), p

    def _predict(self, x, p, i0, cmd):
        return predict_scaled(x, p, i0, cmd, self.dt, *self._src, self._model, self.scale_noise)

    def _states_updated(self, reacquire: bool) -> int:
        return states_updated(reacquire)

    def _update(self, z: NDArray[np.float64]) -> None:
        super()._update(z)
        clamp_scale(self.x_d)

    @property
    def scale(self) -> float:
        """The present estimate of the force gain s."""
        return float(self.x[6])
