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


def test_the_transition_matrix_is_the_derivative_of_the_step(model: NominalModel) -> None:
    """The covariance propagation's columns for position (stiffness s K / m) and for s (F / m) are the
    derivatives of the integrated step (central finite differences of the Dormand-Prince step itself;
    steady currents and a sample at rest, where linearising at mid-interval is exact to first order;
    s = 0.7)."""
    ekf = ScaleEKF(model, 1 / 30)
    x = np.array([1e-3, -2e-3, 24e-3, 0.0, 0.0, 0.0, 0.7])
    i0 = np.array([10.0, -20.0, 15.0, 5.0, 45.0])
    args = (i0, i0.copy(), ekf.dt, *ekf._src, ekf._model)
    _, q, _ = predict_scaled(x, np.zeros((7, 7)), *args, 1e-3)
    for j, h in ((0, 1e-6), (2, 1e-6), (6, 1e-4)):
        e = np.zeros((7, 7))
        e[j, j] = 1.0
        _, p, _ = predict_scaled(x, e, *args, 1e-3)
        outer = p - q  # phi[:, j] phi[:, j]^T
        column = outer[:, j] / np.sqrt(outer[j, j])
        dx = np.zeros(7)
        dx[j] = h
        fd = (dp5_step(x + dx, *args) - dp5_step(x - dx, *args)) / (2 * h)
        assert abs(fd[3 + min(j, 2)]) > 1e-6 or j == 6
        np.testing.assert_allclose(column, fd, rtol=0.01, atol=1e-3 * np.abs(fd[3:6]).max(), err_msg=f"column {j}")
    assert (p - q)[6, 6] == pytest.approx(1.0)  # s is a random walk


def test_the_filter_adds_the_scale_state_and_keeps_it_over_a_reacquisition(model: NominalModel) -> None:
    ekf = ScaleEKF(model, 1 / 30, scale_std=0.4, max_rejections=3)
    start = np.array([0.0, 0.0, 0.025])
    hover = PidSqpPolicy("5coil", trajectory="hold").initial_currents(start)  # the model force holds the sample
    ekf.reset(start, hover)
    assert ekf.x.shape == (7,) and ekf.p.shape == (7, 7) and ekf.scale == 1.0
    assert ekf.p_d[6, 6] == pytest.approx(0.16)
    for _ in range(5):
        ekf.step(hover, start)
    assert abs(ekf.p_d[2, 6]) > 1e-3 * np.sqrt(ekf.p_d[2, 2] * ekf.p_d[6, 6])  # height and s are correlated
    s_before = ekf.scale
    far = start + np.array([0.0, 0.0, 6e-3])  # a jump the gate rejects ...
    for _ in range(3):
        ekf.step(hover, far)
    assert ekf.n_rejected == 3
    ekf.step(hover, far)  # ... until it re-acquires: the position jumps, s does not
    assert ekf.rejections == 0 and ekf.position[2] > start[2] + 3e-3
    assert ekf.scale == pytest.approx(s_before, abs=1e-12)
    ekf.step(hover, far)  # the next, ordinary update does move s
    assert abs(ekf.scale - s_before) > 1e-3


def test_bad_settings_are_refused(model: NominalModel) -> None:
    with pytest.raises(ValueError, match="unknown observer 'kalman'.*'paper', 'force-scale'"):
        PidSqpPolicy("5coil", observer="kalman")
    with pytest.raises(ValueError, match="scale_noise must be finite and >= 0.*-1"):
        ScaleEKF(model, 1 / 30, scale_noise=-1.0)
    with pytest.raises(ValueError, match="scale_std must be finite and > 0.*nan"):
        ScaleEKF(model, 1 / 30, scale_std=float("nan"))
    with pytest.raises(ValueError, match="max_rejections must be an integer >= 1, got 0"):
        PidSqpPolicy("5coil", observer="force-scale", max_rejections=0)
    with pytest.raises(ValueError, match="max_rejections must be an integer >= 1, got 2.7"):
        ScaleEKF(model, 1 / 30, max_rejections=2.7)
    with pytest.raises(ValueError, match="scale_noise must be a finite number >= 0, got -0.1"):
        PidSqpPolicy("5coil", observer="force-scale", compiled=False, scale_noise=-0.1)
    with pytest.raises(ValueError, match="scale_std must be a finite number > 0, got 'abc'"):
        PidSqpPolicy("5coil", scale_std="abc")
    assert PidSqpPolicy("5coil").max_rejections == 5
    assert PidSqpPolicy("5coil", observer="force-scale").max_rejections == 10


@pytest.mark.parametrize("max_rejections", [None, 3])
def test_compiled_and_per_row_force_scale_controllers_act_alike(max_rejections: int | None) -> None:
    """Under wide randomization, through a start-up outlier the gate re-acquires from."""
    env = gym.make("EddySphere-5coil-v0", randomize="wide")
    kw = {"observer": "force-scale", "max_rejections": max_rejections}
    fast, slow = PidSqpPolicy("5coil", **kw), PidSqpPolicy("5coil", compiled=False, **kw)
    obs, _ = env.reset(seed=1005)
    reacquisitions = 0
    for k in range(240):
        a, _ = fast.predict(obs, episode_start=k == 0)
        waiting = k > 0 and slow.controller.rejections >= slow.max_rejections
        b, _ = slow.predict(obs, episode_start=k == 0)
        reacquisitions += waiting and slow.controller.rejections == 0
        np.testing.assert_array_equal(a, b, err_msg=f"update {k}")
        np.testing.assert_array_equal(fast.force_scale_estimate(), slow.force_scale_estimate())
        obs, _, terminated, truncated, _ = env.step(a)
        assert not (terminated or truncated)
    assert reacquisitions > 0
    assert fast.rejected_measurements()[0] == slow.rejected_measurements()[0]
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
