"""The force-scale observer (``PidSqpPolicy(observer="force-scale")``): its filter, its compiled path,
and the gain errors it is for."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from baselines import NominalModel, PidSqpPolicy, ScaleEKF
from baselines.ekf import dp5_step
from baselines.scale_ekf import predict_scaled
from eddy_gym.calibration import load_system
from eddy_gym.evaluation import evaluate


@pytest.fixture(scope="module")
def model() -> NominalModel:
    return NominalModel.paper(load_system("5coil"))


def test_the_transition_matrix_carries_the_force_gain(model: NominalModel) -> None:
    """The covariance propagation's s column is the derivative of the integrated step with respect to s
    (central finite differences of the Dormand-Prince step itself; steady currents, where linearising
    at mid-interval is exact to first order)."""
    ekf = ScaleEKF(model, 1 / 30)
    x = np.array([1e-3, -2e-3, 24e-3, 1e-3, 0.0, -2e-3, 0.7])
    i0 = np.array([10.0, -20.0, 15.0, 5.0, 45.0])
    cmd = i0.copy()
    args = (i0, cmd, ekf.dt, *ekf._src, ekf._model)
    _, q, _ = predict_scaled(x, np.zeros((7, 7)), *args, 1e-3)
    e = np.zeros((7, 7))
    e[6, 6] = 1.0
    _, p, _ = predict_scaled(x, e, *args, 1e-3)
    column = (p - q)[:, 6]  # phi[:, 6] phi[6, 6], and phi[6, 6] = 1: s is a random walk
    h = 1e-4
    dx = np.zeros(7)
    dx[6] = h
    fd = (dp5_step(x + dx, *args) - dp5_step(x - dx, *args)) / (2 * h)
    assert abs(fd[5]) > 1e-4  # s moves the vertical velocity within one period
    assert (p - q)[6, 6] == pytest.approx(1.0)
    np.testing.assert_allclose(column, fd, rtol=0.01, atol=1e-3 * abs(fd[5]))


def test_the_filter_adds_the_scale_state_and_keeps_it_over_a_reacquisition(model: NominalModel) -> None:
    ekf = ScaleEKF(model, 1 / 30, scale_std=0.4, max_rejections=3)
    start = np.array([0.0, 0.0, 0.025])
    ekf.reset(start, np.zeros(5))
    assert ekf.x.shape == (7,) and ekf.p.shape == (7, 7) and ekf.scale == 1.0
    assert ekf.p_d[6, 6] == pytest.approx(0.16)
    for _ in range(5):
        ekf.step(np.zeros(5), start)
    s_before = ekf.scale
    far = start + np.array([0.0, 0.0, 6e-3])  # a jump the gate rejects ...
    for _ in range(3):
        ekf.step(np.zeros(5), far)
    assert ekf.n_rejected == 3
    ekf.step(np.zeros(5), far)  # ... until it re-acquires: the position jumps, s does not
    assert ekf.rejections == 0 and ekf.position[2] > start[2] + 3e-3
    assert ekf.scale == pytest.approx(s_before, abs=1e-12)


def test_bad_settings_are_refused(model: NominalModel) -> None:
    with pytest.raises(ValueError, match="unknown observer 'kalman'.*'paper', 'force-scale'"):
        PidSqpPolicy("5coil", observer="kalman")
    with pytest.raises(ValueError, match="scale_noise must be finite and >= 0.*-1"):
        ScaleEKF(model, 1 / 30, scale_noise=-1.0)
    with pytest.raises(ValueError, match="scale_std must be finite and > 0.*nan"):
        ScaleEKF(model, 1 / 30, scale_std=float("nan"))
    with pytest.raises(ValueError, match="max_rejections must be an integer >= 1, got 0"):
        PidSqpPolicy("5coil", observer="force-scale", max_rejections=0)
    assert PidSqpPolicy("5coil").max_rejections == 5
    assert PidSqpPolicy("5coil", observer="force-scale").max_rejections == 10


def test_compiled_and_per_row_force_scale_controllers_act_alike() -> None:
    """Under wide randomization, through a start-up outlier the gate re-acquires from."""
    env = gym.make("EddySphere-5coil-v0", randomize="wide")
    fast = PidSqpPolicy("5coil", observer="force-scale")
    slow = PidSqpPolicy("5coil", observer="force-scale", compiled=False)
    obs, _ = env.reset(seed=1005)
    for k in range(240):
        a, _ = fast.predict(obs, episode_start=k == 0)
        b, _ = slow.predict(obs, episode_start=k == 0)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=f"update {k}")
        np.testing.assert_allclose(fast.force_scale_estimate(), slow.force_scale_estimate(), rtol=1e-12)
        obs, _, terminated, truncated, _ = env.step(a)
        assert not (terminated or truncated)
    assert fast.rejected_measurements()[0] == slow.rejected_measurements()[0] >= 5  # a re-acquisition happened
    assert fast.force_scale_estimate()[0] != 1.0


def _run_hold(policy: PidSqpPolicy, plant_set: dict[str, float], seconds: float = 20.0) -> float:
    env = gym.make(
        "EddySphere-5coil-v0", trajectory="hold", trajectory_kwargs={"duration": seconds}, plant_set=plant_set
    )
    obs, _ = env.reset(seed=3)
    done, k = False, 0
    while not done:
        a, _ = policy.predict(obs, episode_start=k == 0)
        obs, _, terminated, truncated, _ = env.step(a)
        assert not terminated
        done, k = truncated, k + 1
    return float(policy.force_scale_estimate()[0])


@pytest.mark.parametrize(
    ("force_scale", "weight", "expected"),
    [
        (0.5, 56e-6, 0.5),  # a weak sample of the nominal weight: s is the gain error
        (1.6, 56e-6, 1.6),
        (0.5, 80e-6, 0.5 * 56 / 80),  # a heavier one: at hover s F = W, so s also takes the weight error
    ],
)
def test_the_scale_estimate_converges_to_the_true_gain(force_scale: float, weight: float, expected: float) -> None:
    policy = PidSqpPolicy("5coil", trajectory="hold", observer="force-scale")
    assert _run_hold(policy, {"force_scale": force_scale, "weight_N": weight}) == pytest.approx(expected, rel=0.06)


def test_a_weak_heavy_sample_is_held_where_the_paper_filter_loses_it() -> None:
    """A force gain 0.4x the calibration's and an 80 uN weight (the model assumes 56 uN)."""
    env_kwargs = {"plant_set": {"force_scale": 0.4, "weight_N": 80e-6}}
    paper = evaluate(PidSqpPolicy("5coil"), trials=1, seed=0, env_kwargs=env_kwargs, progress=False).summary()
    scaled = evaluate(
        PidSqpPolicy("5coil", observer="force-scale"), trials=1, seed=0, env_kwargs=env_kwargs, progress=False
    ).summary()
    assert paper["lost_trials"] == 1
    assert scaled["lost_trials"] == 0 and scaled["rmse_mm"]["mean"] < 0.3
    assert scaled["config"]["observer"] == "force-scale" and paper["config"]["observer"] == "paper"


def test_on_the_nominal_plant_it_tracks_like_the_paper_filter() -> None:
    kw = dict(trials=2, seed=0, progress=False)
    paper = evaluate(PidSqpPolicy("5coil"), **kw).summary()["rmse_mm"]["mean"]
    scaled = evaluate(PidSqpPolicy("5coil", observer="force-scale"), **kw).summary()["rmse_mm"]["mean"]
    assert scaled == pytest.approx(paper, rel=0.15)
