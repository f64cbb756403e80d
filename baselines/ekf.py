"""Extended Kalman filter on the controller's nominal model (paper, "Observer Dynamic System Model").

State ``x = [p (3), v (3)]`` (m, m/s); dynamics ``m dv/dt = F(p, I(t)) - c v - W e_z``
with the nominal force model, Stokes drag and weight, and ``I(t)`` the
modelled actual coil currents (the commanded ones through the nominal lag and
slew limit).  The prediction integrates with one fixed Dormand-Prince 5 step
per control period (Butcher tableau, compiled); the state-transition matrix is
the 4th-order series of ``exp(A dt)`` of the linearisation ``A = [[0, I],
[K/m, -c/m I]]``, ``K = dF/dp``; the process noise is white acceleration of
spectral density ``q``.

Camera latency: the measurement that arrives at update k was captured
``L`` updates earlier.  The filter keeps its estimate at that capture time,
updates it there, and propagates it forward over the ``L`` most recent
commands to the present (``estimate``).  Dropouts skip the update; outliers
are gated by the innovation's Mahalanobis distance (chi-square, 3 dof), with a
re-acquisition after ``max_rejections`` consecutive rejections.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numba import njit
from numpy.typing import NDArray

from baselines.nominal import NominalModel
from eddy_gym.kernels.fastfield import force_and_stiffness_at, force_at
from eddy_gym.kernels.small_linalg import inv, matmul, matvec, quad_form, sandwich
from eddy_gym.plant.actuators import current_at
from eddy_gym.renamed import RenamedAttribute

__all__ = [
    "EKF",
    "dp5_step",
    "model_record",
    "check_max_rejections",
    "MODEL_DTYPE",
    "GATE_CHI2",
    "DEFAULT_MAX_REJECTIONS",
]

DEFAULT_MAX_REJECTIONS = 5
"""Consecutive gated-out frames after which the filter accepts the next one (re-acquisition)."""

GATE_CHI2 = 16.27
"""Chi-square (3 dof) at 99.9%: innovations beyond it are rejected as outliers."""

# Dormand-Prince 5(4) tableau (5th-order weights)
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
_A = np.array(
    [
        [0, 0, 0, 0, 0],
        [1 / 5, 0, 0, 0, 0],
        [3 / 40, 9 / 40, 0, 0, 0],
        [44 / 45, -56 / 15, 32 / 9, 0, 0],
        [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0],
        [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    ]
)
_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])


MODEL_DTYPE = np.dtype(
    [
        ("lag", "f8"),
        ("slew", "f8"),
        ("scale", "f8"),
        ("weight", "f8"),
        ("mass", "f8"),
        ("drag", "f8"),
        ("q", "f8"),
    ],
    align=True,
)
"""The filter's nominal model as one record: coil lag (s) and slew (A/s), force scale
(alpha x convention), weight (N), mass (kg), Stokes drag (N s/m), process noise q ((m/s^2)^2 s)."""


def model_record(model: NominalModel, accel_noise: float) -> NDArray[np.void]:
    """The (1,) record of :data:`MODEL_DTYPE` for a nominal model and process noise q."""
    rec = np.zeros(1, MODEL_DTYPE)
    rec["lag"], rec["slew"], rec["scale"] = model.lag, model.slew, model.scale
    rec["weight"], rec["mass"], rec["drag"], rec["q"] = model.weight, model.mass, model.drag, accel_noise
    return rec


@njit(cache=True)
def _currents(i0, cmd, m, t):  # pragma: no cover - compiled
    """The modelled coil currents (A) a time t (s) after ``cmd`` was commanded from ``i0``."""
    cur = np.empty(i0.shape[0])
    for j in range(i0.shape[0]):
        cur[j] = current_at(i0[j], cmd[j], m.lag, m.slew, t)
    return cur


@njit(cache=True)
def _deriv(x, i0, cmd, t, src_pos, src_mom, src_coil, model, out):  # pragma: no cover - compiled
    """dx/dt of the 6-state model, or of the 7-state one whose ``x[6]`` scales the force (constant)."""
    m = model[0]
    cur = _currents(i0, cmd, m, t)
    scale = m.scale * x[6] if x.shape[0] > 6 else m.scale
    f = force_at(x[:3], src_pos, src_mom, src_coil, cur, scale)
    for d in range(3):
        out[d] = x[3 + d]
        out[3 + d] = (f[d] - m.drag * x[3 + d]) / m.mass
    out[5] -= m.weight / m.mass
    for d in range(6, x.shape[0]):
        out[d] = 0.0


@njit(cache=True)
def dp5_step(x, i0, cmd, dt, src_pos, src_mom, src_coil, model):  # pragma: no cover - compiled
    """One Dormand-Prince 5 step of the nominal dynamics (``model``: a :data:`MODEL_DTYPE` record)
    over dt (s) from state x (6,) (or (7,) with the force scale) with the coils at i0 commanded to
    cmd (A); returns the new state."""
    n = x.shape[0]
    k = np.zeros((6, n))
    xs = np.empty(n)
    for s in range(6):
        for d in range(n):
            acc = x[d]
            for r in range(s):
                acc += dt * _A[s, r] * k[r, d]
            xs[d] = acc
        _deriv(xs, i0, cmd, _C[s] * dt, src_pos, src_mom, src_coil, model, k[s])
    out = x.copy()
    for s in range(6):
        for d in range(n):
            out[d] += dt * _B[s] * k[s, d]
    return out


@njit(cache=True)
def transition_series(a, dt):  # pragma: no cover - compiled
    """The 4th-order series of exp(a dt) for a square linearisation ``a``."""
    n = a.shape[0]
    ad = a * dt
    phi = np.eye(n)
    term = np.eye(n)
    for order in range(1, 5):
        term = matmul(term, ad) / order
        phi = phi + term
    return phi


@njit(cache=True)
def white_acceleration_noise(q, dt, n):  # pragma: no cover - compiled
    """The (n, n) discrete process noise of white acceleration of density q on [p, v, ...]."""
    qd = np.zeros((n, n))
    for d in range(3):
        qd[d, d] = q * dt**3 / 3.0
        qd[d, 3 + d] = q * dt**2 / 2.0
        qd[3 + d, d] = q * dt**2 / 2.0
        qd[3 + d, 3 + d] = q * dt
    return qd


@njit(cache=True)
def _predict(x, p_cov, i0, cmd, dt, src_pos, src_mom, src_coil, model):  # pragma: no cover - compiled
    m = model[0]
    cur = _currents(i0, cmd, m, 0.5 * dt)  # linearise mid-interval
    _, kmat = force_and_stiffness_at(x[:3], src_pos, src_mom, src_coil, cur, m.scale)
    a = np.zeros((6, 6))
    for d in range(3):
        a[d, 3 + d] = 1.0
        a[3 + d, 3 + d] = -m.drag / m.mass
        for e in range(3):
            a[3 + d, e] = kmat[d, e] / m.mass
    phi = transition_series(a, dt)
    qd = white_acceleration_noise(m.q, dt, 6)
    x_new = dp5_step(x, i0, cmd, dt, src_pos, src_mom, src_coil, model)
    p_new = sandwich(phi, p_cov) + qd
    return x_new, p_new, _currents(i0, cmd, m, dt)


@njit(cache=True)
def _kalman_update(x, p, z, r, gate, n_update=-1):
    """Position update in place (Joseph form) unless the innovation's Mahalanobis^2 exceeds ``gate``.

    ``n_update`` >= 0 updates only the first ``n_update`` states (the gain's other rows are zero;
    the Joseph form keeps the covariance right for any gain)."""
    y = z - x[:3]
    s = p[:3, :3] + r
    s_inv = inv(s)
    if quad_form(y, s_inv) > gate:
        return False
    k = matmul(p[:, :3], s_inv)
    if n_update >= 0:
        k[n_update:, :] = 0.0
    n = x.shape[0]
    h = np.zeros((3, n))
    for d in range(3):
        h[d, d] = 1.0
    x += matvec(k, y)
    ikh = np.eye(n) - matmul(k, h)
    joseph, noise = sandwich(ikh, p), sandwich(k, r)
    for a in range(n):  # elementwise: a slice assignment compiles numba's shape-error message too
        for b in range(n):
            p[a, b] = joseph[a, b] + noise[a, b]
    return True


def check_max_rejections(value: object) -> int:
    """``value`` as a re-acquisition count (consecutive gated-out frames, >= 1), or a one-line error."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"max_rejections must be an integer >= 1, got {value!r}")
    return int(value)


class EKF:
    """The observer.

    :param model: the controller's :class:`NominalModel`
    :param dt: control period (s)
    :param accel_noise: process-noise spectral density q ((m/s^2)^2 s), covering unmodelled forces
    :param gate: reject innovations with Mahalanobis distance^2 above this (None disables gating)
    :param max_rejections: after this many consecutive rejections, accept the next measurement
    """

    n_states = 6
    """Length of the state vector (position, velocity)."""

    latency = RenamedAttribute("latency_frames")

    def __init__(
        self,
        model: NominalModel,
        dt: float,
        accel_noise: float = (2e-3) ** 2,
        gate: float | None = GATE_CHI2,
        max_rejections: int = DEFAULT_MAX_REJECTIONS,
    ) -> None:
        self.model = model
        self.dt = float(dt)
        self.q = float(accel_noise)
        self.gate = gate
        self.max_rejections = check_max_rejections(max_rejections)
        self.r = np.eye(3) * model.measurement_std**2
        src = model.sources
        self._src = (src.positions, src.moments, src.coil)
        self._model = model_record(model, self.q)
        self.latency_frames = max(0, model.latency_frames)
        self.rejections = 0
        self.n_rejected = 0
        self.x = np.zeros(self.n_states)
        self.p = np.eye(self.n_states)

    def reset(
        self,
        position: NDArray[np.float64],
        currents: NDArray[np.float64],
        position_std: float = 1e-3,
        velocity_std: float = 2e-3,
    ) -> None:
        """Start at rest at ``position`` (m) with the coils at ``currents`` (A).

        The delayed estimate sits ``L`` updates in the past (the sample is at rest there too), so the
        first delivered frame updates it rather than being counted twice.
        """
        self.x_d, self.p_d = self._initial(np.asarray(position, dtype=float), position_std, velocity_std)
        self.i_d = np.asarray(currents, dtype=float).copy()
        self.commands: deque[NDArray[np.float64]] = deque(
            [self.i_d.copy()] * self.latency_frames, maxlen=self.latency_frames + 1
        )
        self.rejections = 0
        self.n_rejected = 0
        self._forward()

    def _initial(
        self, position: NDArray[np.float64], position_std: float, velocity_std: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The start state (at rest at ``position``) and its covariance."""
        return np.concatenate([position, np.zeros(3)]), np.diag([position_std**2] * 3 + [velocity_std**2] * 3)

    def _predict(self, x, p, i0, cmd):
        return _predict(x, p, i0, cmd, self.dt, *self._src, self._model)

    def _forward(self) -> None:
        x, p, i = self.x_d, self.p_d, self.i_d
        for cmd in self.commands:
            x, p, i = self._predict(x, p, i, cmd)
        self.x, self.p, self.i_now = x, p, i

    def step(self, command: NDArray[np.float64], measurement: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """One control update.

        :param command: the currents commanded over the period that just ended (A)
        :param measurement: the position that arrived now (captured L updates ago), or None
        :return: the present state estimate (6,)
        """
        self.commands.append(np.asarray(command, dtype=float).copy())
        if len(self.commands) > self.latency_frames:
            oldest = self.commands.popleft()
            self.x_d, self.p_d, self.i_d = self._predict(self.x_d, self.p_d, self.i_d, oldest)
        if measurement is not None:
            self._update(np.asarray(measurement, dtype=float))
        self._forward()
        return self.x

    def _update(self, z: NDArray[np.float64]) -> None:
        reacquire = self.rejections >= self.max_rejections
        gate = np.inf if self.gate is None or reacquire else self.gate
        accepted = _kalman_update(self.x_d, self.p_d, z, self.r, gate, self._states_updated(reacquire))
        if accepted:
            self.rejections = 0
        else:
            self.rejections += 1
            self.n_rejected += 1

    def _states_updated(self, reacquire: bool) -> int:
        """How many leading states a measurement updates (-1: all)."""
        return -1

    @property
    def position(self) -> NDArray[np.float64]:
        return self.x[:3]

    @property
    def velocity(self) -> NDArray[np.float64]:
        return self.x[3:6]
