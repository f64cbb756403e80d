"""EKF convergence and consistency (NEES), outlier gating; PID pole placement and stability margins."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import eddy_gym
from baselines import EKF, PID, NominalModel, PidSqpPolicy, design_gains
from baselines.ekf import dp5_step, model_record
from baselines.pid import POLE_PATTERN
from baselines.tuning import TUNINGS
from eddy_gym.sensing.cameras import CameraNoise

from .helpers import stable_currents


@pytest.fixture(scope="module")
def model() -> NominalModel:
    return NominalModel.paper("5coil")


def test_ekf_is_consistent_on_its_own_model(model: NominalModel) -> None:
    """Truth from the filter's model with the assumed process and measurement noise: mean NEES ~ 6."""
    dt = 1 / 30
    centre = model.system.workspace_center
    hold = stable_currents(model.system, centre, model.weight, model.alpha)
    src = model.sources
    rng = np.random.default_rng(0)
    nees = []
    for _ in range(20):
        ekf = EKF(model, dt, gate=None)
        q = ekf.q
        qd = np.block(
            [[q * dt**3 / 3 * np.eye(3), q * dt**2 / 2 * np.eye(3)], [q * dt**2 / 2 * np.eye(3), q * dt * np.eye(3)]]
        )
        x = np.r_[centre + rng.normal(scale=1e-3, size=3), rng.normal(scale=2e-3, size=3)]
        ekf.reset(centre, hold)
        frames = [x[:3].copy()]  # latency: the frame delivered at k was captured at k - 1
        for k in range(150):
            x = dp5_step(x, hold, hold, dt, src.positions, src.moments, src.coil, model_record(model, q))
            x = x + rng.multivariate_normal(np.zeros(6), qd)
            z = frames[-1] + rng.normal(scale=model.measurement_std, size=3)
            frames.append(x[:3].copy())
            est = ekf.step(hold, z)
            if k >= 30:
                e = x - est
                nees.append(e @ np.linalg.solve(ekf.p, e))
    n = len(nees)
    lo, hi = chi2.ppf([0.005, 0.995], 6 * n) / n
    assert lo < np.mean(nees) < hi


def run_hold(gate: bool, outliers: float, seconds: float = 20.0):
    env = eddy_gym.EddySphereEnv(
        "5coil", trajectory="hold", camera_noise=CameraNoise(outlier=outliers, outlier_std=60.0)
    )
    policy = PidSqpPolicy("5coil", "min-delta", trajectory="hold", gate=gate)
    obs, _ = env.reset(seed=2)
    err_est, err_meas = [], []
    for k in range(int(seconds * 30)):
        action, _ = policy.predict(obs, episode_start=k == 0)
        obs, _, terminated, _, info = env.step(action)
        assert not terminated
        if k > 150:
            err_est.append(np.linalg.norm(policy.position_estimate()[0] - info["position"]))
            err_meas.append(np.linalg.norm(info["measurement"] - info["position"]))
    return (
        np.sqrt(np.mean(np.square(err_est))),
        np.sqrt(np.mean(np.square(err_meas))),
        policy.rejected_measurements()[0],
    )


def test_ekf_converges_on_the_simulated_plant() -> None:
    est, meas, _ = run_hold(gate=True, outliers=0.0)
    assert est < 0.2e-3  # the true plant differs from the filter's model (drag, weight, calibration)
    assert est < 1.5 * meas


def test_outlier_gate_helps() -> None:
    gated, _, rejected = run_hold(gate=True, outliers=0.05)
    ungated, _, _ = run_hold(gate=False, outliers=0.05)
    assert rejected > 20
    assert gated < 0.7 * ungated


def test_pole_placement_puts_the_poles_where_asked(model: NominalModel) -> None:
    for f_b in (0.2, 0.4, 0.6):
        k, ad, bd, poles = design_gains(model.mass, model.drag, 1 / 30, f_b)
        closed = np.sort(np.linalg.eigvals(ad - bd @ k[None, :]).real)
        np.testing.assert_allclose(closed, np.sort(poles), rtol=1e-9)
        assert len(set(np.round(poles, 12))) == 3  # distinct
        np.testing.assert_allclose(np.log(poles) * 30, -2 * np.pi * f_b * np.array(POLE_PATTERN), rtol=1e-9)


def loop_gain(k, m, c, w, gain=1.0, lag=0.1, delay=0.05):
    """Open loop of one axis: PID x force lag x delay x plant 1 / (m s^2 + c s)."""
    s = 1j * w
    ki, kp, kd = k
    return gain * (kp + ki / s + kd * s) * np.exp(-s * delay) / (lag * s + 1) / (m * s**2 + c * s)


@pytest.mark.parametrize("tuning", ["paper", "tuned"])
@pytest.mark.parametrize("gain", [0.5, 1.0, 2.0])
def test_design_crosses_over_near_its_bandwidth_and_keeps_margin(model: NominalModel, gain: float, tuning: str) -> None:
    f_b = TUNINGS[tuning].bandwidth_hz  # 0.4 Hz (the paper's), 0.55 Hz (tuned)
    k, *_ = design_gains(model.mass, model.drag, 1 / 30, f_b)
    w = np.geomspace(0.05, 50, 20000)
    loop = loop_gain(k, model.mass, model.drag, w, gain)
    cross = w[np.argmin(np.abs(np.abs(loop) - 1))]
    margin = 180 + np.degrees(np.angle(loop[np.argmin(np.abs(np.abs(loop) - 1))]))
    if gain == 1.0:
        assert 0.75 * f_b < cross / (2 * np.pi) < 1.4 * f_b  # crossover ~ f_b (the cap is ~0.6 Hz)
    assert margin > 30  # with the 100 ms coil lag and 50 ms of latency, for plant gains 0.5-2


def test_the_tuned_loop_has_less_margin_at_the_wide_levels_slowest_coils_and_latest_frames(model: NominalModel) -> None:
    """What the faster loop costs: at gain 2 with 200 ms of coil lag and 100 ms of latency (the wide
    level's far corner) the paper's 0.4 Hz keeps about 19 degrees, 0.55 Hz under 10 (a force-scale
    observer, which divides the request by its gain estimate, takes the gain back toward 1)."""
    w = np.geomspace(0.05, 50, 20000)
    margins = {}
    for tuning in ("paper", "tuned"):
        k, *_ = design_gains(model.mass, model.drag, 1 / 30, TUNINGS[tuning].bandwidth_hz)
        loop = loop_gain(k, model.mass, model.drag, w, 2.0, lag=0.2, delay=0.1)
        margins[tuning] = 180 + np.degrees(np.angle(loop[np.argmin(np.abs(np.abs(loop) - 1))]))
    assert 15 < margins["paper"] < 25 and 0 < margins["tuned"] < 10


def test_integrator_anti_windup(model: NominalModel) -> None:
    pid = PID(model, 1 / 30)
    for _ in range(3000):
        pid.force(np.array([0, 0, 0.02]), np.zeros(3), np.array([0, 0, 0.025]), np.zeros(3))
    assert abs(pid.gains[0] * pid.integral[2]) <= pid.integral_limit * (1 + 1e-12)
    frozen = pid.integral.copy()
    pid.force(np.array([0, 0, 0.02]), np.zeros(3), np.array([0, 0, 0.03]), np.zeros(3), integrate=False)
    np.testing.assert_array_equal(pid.integral, frozen)
