"""The pid-sqp controller's loop tuning (baselines.tuning): what each name sets, and what it does."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import eddy_gym  # noqa: F401  (registers the envs)
from agents.action_levels import ActionLevel, ResidualAction
from baselines import TUNINGS, LoopTuning, PidSqpPolicy
from baselines.ekf import EKF
from baselines.nominal import NominalModel
from baselines.pid import BANDWIDTH_HZ, design_gains
from eddy_cli.main import main
from eddy_cli.policy_spec import parse_policy_spec
from eddy_gym.evaluation import evaluate
from eddy_gym.plant.randomization import DomainRandomization
from eddy_gym.sensing.cameras import CameraNoise

FAST = ["--trajectory", "hold", "--no-progress", "--no-figures"]


def test_the_paper_tuning_is_the_controller_as_it_was() -> None:
    """``paper`` is every default the filter and the PID had: no run changes."""
    paper = TUNINGS["paper"]
    model = NominalModel.paper("5coil")
    assert paper.measurement_std == model.measurement_std
    assert paper.accel_noise == EKF(model, 1 / 30).q
    assert paper.bandwidth_hz == BANDWIDTH_HZ
    policy = PidSqpPolicy("5coil", start="zero")
    assert policy.tuning_name == "paper"
    rows = policy.controller_rows  # what the kernels run with: the constants the controller always had
    np.testing.assert_array_equal(rows.settings["r"][0], np.eye(3) * (1.5e-4) ** 2)
    assert rows.model["q"][0] == (2e-3) ** 2
    np.testing.assert_array_equal(rows.settings["gains"][0], design_gains(model.mass, model.drag, 1 / 30, 0.4)[0])


@pytest.mark.parametrize("observer", ["paper", "force-scale"])
def test_a_tuning_sets_the_filter_noise_and_the_pid_gains(observer: str) -> None:
    tuned = TUNINGS["tuned"]
    policy = PidSqpPolicy("5coil", "min-power", observer=observer, tuning="tuned")
    rows = policy.controller_rows
    np.testing.assert_array_equal(rows.settings["r"][0], np.eye(3) * tuned.measurement_std**2)
    assert rows.model["q"][0] == tuned.accel_noise
    gains = design_gains(policy.model.mass, policy.model.drag, policy.dt, tuned.bandwidth_hz)[0]
    np.testing.assert_array_equal(rows.settings["gains"][0], gains)
    assert not np.allclose(gains, design_gains(policy.model.mass, policy.model.drag, policy.dt)[0])
    assert policy.tuning_name == "tuned"


def test_a_given_bandwidth_overrides_the_tunings_and_is_recorded() -> None:
    policy = PidSqpPolicy("5coil", start="zero", tuning="tuned", bandwidth_hz=0.3)
    assert policy.bandwidth_hz == 0.3 and policy.tuning.accel_noise == TUNINGS["tuned"].accel_noise
    assert policy.tuning_name == "measurement_std=0.00045 m, accel_noise=3.6e-05 (m/s^2)^2 s, bandwidth_hz=0.3"
    custom = LoopTuning(measurement_std=2e-4, accel_noise=1e-5, bandwidth_hz=0.5)
    assert PidSqpPolicy("5coil", start="zero", tuning=custom).model.measurement_std == 2e-4


def test_a_bad_tuning_is_a_one_line_error() -> None:
    with pytest.raises(ValueError, match=r"unknown tuning 'fast'; choose one of \['paper', 'tuned'\]"):
        PidSqpPolicy("5coil", start="zero", tuning="fast")
    for value in (0.0, -1e-4, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"measurement_std must be a finite number > 0 \(m\), got"):
            LoopTuning(measurement_std=value, accel_noise=1e-5, bandwidth_hz=0.4)
    with pytest.raises(ValueError, match=r"bandwidth_hz must be a finite number > 0 \(Hz\), got -0.4"):
        PidSqpPolicy("5coil", start="zero", bandwidth_hz=-0.4)


def _cube_rmse(tuning: str, env_kwargs: dict, seed: int, trials: int) -> np.ndarray:
    policy = PidSqpPolicy("5coil", "min-power", observer="force-scale", tuning=tuning)
    res = evaluate(policy, "5coil", "cube", trials, seed, progress=False, env_kwargs=env_kwargs, batch_size=trials)
    assert not any(t.lost for t in res.trials)
    return np.array([t.rmse_mm for t in res.trials])


def test_the_tuned_loop_tracks_better_with_noisy_cameras_and_a_wrong_force_model() -> None:
    """What it was chosen for: 2 px camera noise and the wide level's calibration error; and on the
    nominal plant (0.5 px, a right force model) too."""
    wide = DomainRandomization.wide()
    noisy = {"randomize": DomainRandomization(**{**wide.__dict__, "pixel_std": (2.0, 2.0)})}
    paper, tuned = _cube_rmse("paper", noisy, 5000, 4), _cube_rmse("tuned", noisy, 5000, 4)
    assert np.all(tuned < paper) and tuned.mean() < 0.8 * paper.mean()
    nominal = {"camera_noise": CameraNoise()}
    paper, tuned = _cube_rmse("paper", nominal, 5000, 2), _cube_rmse("tuned", nominal, 5000, 2)
    assert np.all(tuned < 0.9 * paper)


def test_the_cli_and_the_benchmark_spec_take_a_tuning(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = {}
    for tuning in ("paper", "tuned"):
        out = tmp_path / tuning
        assert main(["evaluate", "--trials", "1", "--tuning", tuning, "--out", str(out), *FAST]) == 0
        runs[tuning] = json.loads((out / "summary.json").read_text())
        assert runs[tuning]["config"]["tuning"] == tuning
    assert runs["paper"]["trials"][0]["rmse_mm"] != runs["tuned"]["trials"][0]["rmse_mm"]
    capsys.readouterr()
    bad = ["evaluate", "--policy", "open-loop", "--tuning", "tuned", "--out", str(tmp_path / "x"), *FAST]
    assert main(bad) == 2
    err = capsys.readouterr().err
    assert "--tuning tuned applies to the pid-sqp policy only" in err and len(err.strip().splitlines()) == 1
    spec = parse_policy_spec("pid-sqp:tuning=tuned,observer=force-scale")
    assert spec.choice.tuning == "tuned" and spec.slug == "pid-sqp_observer-force-scale_tuning-tuned"
    assert parse_policy_spec("pid-sqp:tuning=paper").canonical == "pid-sqp"
    with pytest.raises(ValueError, match=r"unknown tuning 'fast'; choose from paper, tuned"):
        parse_policy_spec("pid-sqp:tuning=fast")


def test_the_residual_level_runs_over_a_tuned_baseline_and_records_it() -> None:
    hold = {"trajectory": "hold"}
    env = ResidualAction(gym.make("EddySphere-5coil-v0", **hold), trajectory="hold", tuning="tuned")
    assert env.level.baseline is not None and env.level.baseline.tuning_name == "tuned"
    assert env.level.kwargs["tuning"] == "tuned"
    assert "tuning" not in ResidualAction(gym.make("EddySphere-5coil-v0", **hold), trajectory="hold").level.kwargs
    with pytest.raises(ValueError, match="tuning='tuned' is a residual-level setting; the force level takes 'paper'"):
        ActionLevel("force", "5coil", 30.0, tuning="tuned")
    with pytest.raises(ValueError, match=r"unknown tuning 'fast'; choose one of \['paper', 'tuned'\]"):
        ActionLevel("residual", "5coil", 30.0, tuning="fast")


def test_a_model_over_a_tuned_baseline_loads_with_its_tuning() -> None:
    """A residual model's recorded ``tuning`` comes back when the model is loaded as a policy."""
    from agents.trained_policy import TrainedPolicy, load_policy

    shipped = load_policy("agents/models/ppo-residual-5coil-s0.zip")
    assert shipped.level.baseline is not None and shipped.level.baseline.tuning_name == "paper"
    meta = {**shipped.metadata, "level_kwargs": {**shipped.metadata["level_kwargs"], "tuning": "tuned"}}
    tuned = TrainedPolicy(shipped.actor, meta)
    assert tuned.level.baseline is not None and tuned.level.baseline.tuning_name == "tuned"
    assert tuned.level.kwargs["tuning"] == "tuned"


def test_the_tuned_point_of_the_tuning_benchmark_is_the_shipped_tuning() -> None:
    """The grid's factors times the paper's numbers give ``tuned`` exactly, so the benchmark reruns it."""
    from benchmarks.bench_loop_tuning import DEFAULT_GRID, TUNED_POINT

    kr, kq, bw = TUNED_POINT
    paper = TUNINGS["paper"]
    assert TUNED_POINT in DEFAULT_GRID
    assert LoopTuning(paper.measurement_std * kr, paper.accel_noise * kq, bw) == TUNINGS["tuned"]
