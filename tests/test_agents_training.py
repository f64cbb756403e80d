"""Training, loading, ONNX export and the CLI of the RL agents (short runs)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.train import train  # noqa: E402
from agents.trained_policy import METADATA_KEYS, ModelFileError, load_policy  # noqa: E402
from eddy_gym.evaluation import evaluate  # noqa: E402

TINY = [
    "n_envs=4", "n_steps=64", "batch_size=64", "n_epochs=1",
    "env_kwargs.trajectory_kwargs.duration=8.0", "policy_kwargs.net_arch=[16,16]",
]  # fmt: skip
HOLD = {"trajectory": "hold", "trajectory_kwargs": {"duration": 11.0}}
VALIDATION = {"trajectory": "hold", "trajectory_kwargs": {"duration": 4.0, "settle": 2.0}}
"""The validation trials of these runs: a short hold, not the 109 s cube (the default)."""
LOGS: dict[str, list[str]] = {}
"""The progress lines of each run of the ``trained`` fixture, by action level."""


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One tiny PPO run per action level (the residual one with both observation options)."""
    root = tmp_path_factory.mktemp("train")
    runs = {}
    for level in ("currents", "force", "residual"):
        extra = ["env_wrapper=[{agents.action_levels.ResidualAction: {ekf_estimate: true, frame_stack: 2}}]"]
        overrides = TINY + (
            extra if level == "residual" else [f"env_wrapper=agents.action_levels.{level.title()}Action"]
        )
        train(
            "ppo", action=level, timesteps=512, seed=1, out=root / level, overrides=overrides, eval_every=256,
            eval_trials=1, progress=False, log=LOGS.setdefault(level, []).append, validation_trajectory=VALIDATION,
        )  # fmt: skip
        runs[level] = root / level
    return runs


@pytest.mark.parametrize("level", ["currents", "force", "residual"])
def test_a_short_run_writes_a_model_that_loads_and_evaluates(trained: dict[str, Path], level: str) -> None:
    run = trained[level]
    for name in ("model.zip", "model.json", "vecnormalize.pkl", "config.yml", "evaluations.csv", "curve.png"):
        assert (run / name).is_file(), name
    assert list((run / "tb").rglob("events.out.tfevents*")), "TensorBoard logs"
    meta = json.loads((run / "model.json").read_text())
    assert set(METADATA_KEYS) <= set(meta) and meta["action_level"] == level
    assert meta["training"]["steps"] == 512 and meta["training"]["seed"] == 1
    assert meta["training"]["trial_seeds"] == [10**9 + 10**4, 10**9 + 10**4 + 3]  # not SB3's 1, 2, ...
    assert (run / "best.zip").is_file() and load_policy(run / "best.zip").metadata["action_level"] == level
    best = json.loads((run / "best.json").read_text())  # ships on its own: what was chosen, and how it was trained
    assert best["selection"]["steps"] in (256, 512) and best["training"] == meta["training"]
    assert best["validation"]["lost_trials"] == best["selection"]["lost"]
    rows = (run / "evaluations.csv").read_text().splitlines()
    assert len(rows) == 1 + 2  # the periodic evaluation at 256 steps and the final one
    assert rows[0] == "steps,wall_s,rmse_mm,rmse_std_mm,lost,trials,return"
    assert meta["validation"]["trajectory"] == "hold"  # validated where it was told to
    assert meta["validation"]["trajectory_kwargs"] == VALIDATION["trajectory_kwargs"]
    assert meta["training"]["config"]["eval"]["trajectory_kwargs"] == VALIDATION["trajectory_kwargs"]
    policy = load_policy(run / "model.zip", trajectory="hold")
    ev = evaluate(policy, trajectory="hold", trials=2, seed=3, env_kwargs={"trajectory_kwargs": HOLD["trajectory_kwargs"]},
                  progress=False)  # fmt: skip
    assert len(ev.trials) == 2
    assert all(t.lost or np.isfinite(t.rmse_mm) for t in ev.trials)


def test_every_progress_line_names_the_condition_beside_the_baseline(trained: dict[str, Path]) -> None:
    """What ``train`` prints before and while it trains, and the baseline's scores in the metadata."""
    lines = LOGS["force"]
    assert len(lines) >= 6 and all("[default]" in line for line in lines), lines
    assert lines[0].startswith("building the training env: 4 trials of EddySphere-5coil-v0 [default]")
    assert "compiles the simulation and controller kernels" in lines[0]  # what the first minute is
    baseline = next(line for line in lines if line.startswith("the paper's controller (pid-sqp min-delta) on the 1"))
    meta = json.loads((trained["force"] / "model.json").read_text())
    assert meta["validation"]["baseline"]["policy"] == "the paper's controller (pid-sqp min-delta)"
    score = meta["validation"]["baseline"]["conditions"]["default"]
    assert score["trials"] == 1 and score["lost"] == 0 and score["rmse_mm"] > 0 and score["return"] < 0
    assert f"{score['rmse_mm']:.3f} mm, lost 0/1, return {score['return']:,.0f}" in baseline
    steps = [line for line in lines if line.startswith("steps ")]
    assert len(steps) == 2 and all(f"(paper's controller: {score['rmse_mm']:.3f} mm" in line for line in steps)
    assert all(", return " in line.split("(")[0] for line in steps)  # the agent's own return, before the baseline's
    assert meta["validation"]["return"] < 0 and meta["training"]["warm_start"] == "none"


def test_a_privileged_teacher_trains_and_runs_only_where_the_plant_is_given(tmp_path: Path) -> None:
    """A teacher's input holds the true plant: validated on a privileged env, refused by the CLI's runners."""
    wrapper = ("env_wrapper=[{agents.action_levels.ResidualAction: {privileged: true, observer: force-scale, "
               "observer_gain: true, strategy: min-power}}]")  # fmt: skip
    meta = train(
        "ppo", action="residual", timesteps=256, seed=0, out=tmp_path / "teacher", overrides=[*TINY, wrapper],
        eval_every=0, eval_trials=1, progress=False, log=lambda _: None, validation_trajectory=VALIDATION,
    )  # fmt: skip
    assert meta["observation"]["privileged"] is True and meta["observation"]["observer_gain"] is True
    names = [name for name, _, _ in meta["env_spec"]["layout"]]
    assert "plant_force_scale" in names and "est_force_scale" not in names  # the env's fields; the level adds its own
    policy = load_policy(tmp_path / "teacher" / "model.zip", trajectory="hold")
    ev = evaluate(policy, trajectory="hold", trials=1, seed=3, progress=False,
                  env_kwargs={"privileged": True, "trajectory_kwargs": HOLD["trajectory_kwargs"]})  # fmt: skip
    assert len(ev.trials) == 1
    with pytest.raises(ValueError, match="takes privileged input"):
        evaluate(load_policy(tmp_path / "teacher" / "model.zip"), trajectory="hold", trials=1, progress=False,
                 env_kwargs={"trajectory_kwargs": HOLD["trajectory_kwargs"]})  # fmt: skip
    proc = _cli("evaluate", "--policy", str(tmp_path / "teacher" / "model.zip"), "--trials", "1", "--no-progress",
                "--out", str(tmp_path / "ev"))  # fmt: skip
    assert proc.returncode == 2 and "takes privileged input" in proc.stderr and "never on a rig" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    from eddy_gym.calibration import load_system
    from eddy_gym.sensing.cameras import rig_cameras, save_cameras

    cameras = tmp_path / "cameras.yml"
    save_cameras(rig_cameras(load_system("5coil").workspace), cameras)
    proc = _cli("rollout", "--policy", str(tmp_path / "teacher" / "model.zip"), "--driver", "tcp://127.0.0.1:9",
                "--cameras", str(cameras), "--log", str(tmp_path / "rollout.csv"), "--dry-run")  # fmt: skip
    assert proc.returncode == 2 and "takes privileged input" in proc.stderr, proc.stderr  # before any connection
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "rollout.csv").exists()


def test_timesteps_round_up_to_whole_iterations_and_say_so(tmp_path: Path) -> None:
    from agents.algorithms import steps_per_iteration, whole_iterations
    from agents.run_settings import RunSettings

    assert steps_per_iteration("ppo", 32, {"n_steps": 128}) == (4096, "rollouts of 128 x 32 envs")
    assert steps_per_iteration("sac", 8, {"train_freq": [4, "step"]}) == (32, "4 steps of 8 envs")
    assert steps_per_iteration("td3", 8, {}) == (8, "steps of 8 envs")
    assert steps_per_iteration("recurrent-ppo", 4, {}) == (512, "rollouts of 128 x 4 envs")  # sb3-contrib's default
    assert steps_per_iteration("sac", 4, {"train_freq": [1, "episode"]})[0] is None
    assert whole_iterations(1000, None) == 1000
    assert [whole_iterations(t, 4096) for t in (1, 4096, 4097, 300_000)] == [4096, 4096, 8192, 303_104]
    plan = RunSettings("ppo", action="force", timesteps=300_000, out=tmp_path).resolve()
    assert plan.steps_run == 303_104
    assert plan.describe_steps() == "300000 steps (rounded up to 303104: whole rollouts of 128 x 32 envs)"
    assert RunSettings("ppo", action="force", timesteps=8192, out=tmp_path).resolve().describe_steps() == "8192 steps"
    from eddy_cli.main import command_parsers

    help_text = " ".join(command_parsers()["train"].format_help().split())
    assert "the run takes N rounded up to whole iterations: PPO rollouts of n_steps x n_envs" in help_text


def test_hyperparameters_are_checked_before_any_work() -> None:
    from agents.config import apply_overrides
    from agents.hyperparameter_checks import check_hyperparameters

    assert apply_overrides({}, ["learning_rate=3e-4"]) == {"learning_rate": 3e-4}  # a float, not YAML 1.1's string
    check_hyperparameters({"learning_rate": "lin_3e-4", "gamma": 1.0, "ent_coef": "auto_0.1", "target_kl": None,
                           "n_steps": 128, "policy_kwargs": {"log_std_init": -1.0}})  # fmt: skip
    for bad, message in [
        ({"learning_rate": float("nan")}, "learning_rate=nan"),
        ({"learning_rate": "lin_nan"}, "learning_rate='lin_nan'"),
        ({"learning_rate": 0}, "learning_rate=0"),
        ({"gamma": 0.0}, "gamma=0.0"),
        ({"gae_lambda": 1.01}, "gae_lambda=1.01"),
        ({"batch_size": 64.5}, "batch_size=64.5: must be an integer >= 1"),
        ({"n_epochs": True}, "n_epochs=True"),
        ({"ent_coef": "often"}, "ent_coef='often': must be a finite number >= 0, or 'auto'"),
        ({"policy_kwargs": {"log_std_init": float("inf")}}, "policy_kwargs.log_std_init=inf"),
    ]:
        with pytest.raises(ValueError, match=f"hyperparameter {re.escape(message)}"):
            check_hyperparameters(bad)


def test_the_loaded_policy_acts_as_the_model_does(trained: dict[str, Path]) -> None:
    """The zip policy = the SB3 model on the level's observation, normalised with the saved statistics."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.action_levels import ResidualAction

    run = trained["residual"]
    policy = load_policy(run / "model.zip", trajectory="hold")
    model = PPO.load(run / "model.zip", device="cpu")
    wrapped = DummyVecEnv(
        [lambda: ResidualAction(gym.make("EddySphere-5coil-v0", **HOLD), ekf_estimate=True, frame_stack=2)]
    )
    norm = VecNormalize.load(str(run / "vecnormalize.pkl"), wrapped)
    norm.training = False
    env = gym.make("EddySphere-5coil-v0", **HOLD)
    obs, _ = env.reset(seed=2)
    agent_obs = wrapped.envs[0].reset(seed=2)[0]
    for k in range(60):
        ours, _ = policy.predict(obs, episode_start=k == 0)
        action, _ = model.predict(norm.normalize_obs(agent_obs[None]), deterministic=True)
        agent_obs, _, _, _, winfo = wrapped.envs[0].step(np.clip(action[0], -1, 1))
        obs, _, _, _, info = env.step(ours)
        np.testing.assert_allclose(info["currents_commanded"], winfo["currents_commanded"], atol=1e-4, err_msg=f"{k}")
        np.testing.assert_allclose(info["position"], winfo["position"], rtol=0, atol=1e-9)


def test_a_models_trials_do_not_depend_on_which_trials_share_the_batch(trained: dict[str, Path]) -> None:
    kwargs = {"trajectory": "hold", "seed": 7, "progress": False, "keep_telemetry": False}
    env_kwargs = {"trajectory_kwargs": HOLD["trajectory_kwargs"], "randomize": "wide"}
    for level in ("force", "residual"):
        one = evaluate(load_policy(trained[level] / "model.zip", trajectory="hold"), trials=1, env_kwargs=env_kwargs,
                       **kwargs)  # fmt: skip
        five = evaluate(load_policy(trained[level] / "model.zip", trajectory="hold"), trials=5, env_kwargs=env_kwargs,
                        **kwargs)  # fmt: skip
        a, b = one.trials[0], five.trials[0]
        assert (a.lost, a.rmse_mm, a.rmse_until_lost_mm) == (b.lost, b.rmse_mm, b.rmse_until_lost_mm), level


def test_onnx_export_matches_the_zip_and_runs_without_torch(trained: dict[str, Path], tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    from agents.onnx_export import export_policy

    for level in ("force", "residual"):
        onnx_path = tmp_path / f"{level}.onnx"
        meta = export_policy(trained[level] / "model.zip", onnx_path)
        assert meta["action_level"] == level and meta["normalization"]["obs"] is False
        zipped, onnxed = load_policy(trained[level] / "model.zip", "hold"), load_policy(onnx_path, "hold")
        assert onnxed.metadata["env_spec"] == zipped.metadata["env_spec"]
        env = gym.make("EddySphere-5coil-v0", **HOLD)
        obs, _ = env.reset(seed=5)
        for k in range(90):
            a, _ = zipped.predict(obs, episode_start=k == 0)
            b, _ = onnxed.predict(obs, episode_start=k == 0)
            np.testing.assert_allclose(a, b, atol=1e-5, err_msg=f"{level} step {k}")
            obs, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                break
    from .helpers import python_output

    code = (
        "import sys, numpy as np, gymnasium as gym; from agents.trained_policy import load_policy; "
        f"p = load_policy({str(tmp_path / 'residual.onnx')!r}, 'hold'); e = gym.make('EddySphere-5coil-v0', trajectory='hold'); "
        "o, _ = e.reset(seed=0); a, _ = p.predict(o, episode_start=True); e.step(a); "
        "print(a.shape[0], 'torch' in sys.modules, 'stable_baselines3' in sys.modules)"
    )
    assert python_output(code, timeout=300) == "5 False False"


def test_bad_model_files_are_one_line_errors(trained: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="does not exist"):
        load_policy(tmp_path / "nothing.zip")
    lonely = tmp_path / "lonely.zip"
    shutil.copy(trained["force"] / "model.zip", lonely)
    with pytest.raises(ModelFileError, match="no metadata file 'lonely.json'"):
        load_policy(lonely)
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"not a zip at all")
    shutil.copy(trained["force"] / "model.json", corrupt.with_suffix(".json"))
    with pytest.raises(ModelFileError, match="cannot load .*corrupt.zip.* as a ppo model"):
        load_policy(corrupt)
    swapped = tmp_path / "swapped.zip"  # a currents network with the force level's metadata
    shutil.copy(trained["currents"] / "model.zip", swapped)
    shutil.copy(trained["force"] / "model.json", swapped.with_suffix(".json"))
    with pytest.raises(ModelFileError, match="do not belong together"):
        load_policy(swapped)
    bad_json = tmp_path / "bad.zip"
    shutil.copy(trained["force"] / "model.zip", bad_json)
    bad_json.with_suffix(".json").write_text("{not json")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        load_policy(bad_json)
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"\x00\x01garbage")
    with pytest.raises(ModelFileError, match="cannot read .* as an ONNX model"):
        load_policy(garbage)


def _cli(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "eddy_cli", *argv], capture_output=True, text=True, timeout=timeout)


def test_the_cli_trains_evaluates_and_exports(trained: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "run"
    sets = [x for s in TINY for x in ("--set", s)]
    proc = _cli("train", "--algo", "ppo", "--action", "force", "--timesteps", "200", "--seed", "2", "--out", str(out),
                "--eval-every", "0", "--eval-trials", "1", "--no-progress", *sets)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    done = proc.stdout.strip().splitlines()[-1]
    assert done.startswith("done: 256 steps (200 asked, rounded up to whole rollouts of 64 x 4 envs: 256 steps each)")
    assert "cube [default], 1 trials:" in done and "(paper's controller: " in done and (out / "model.zip").is_file()
    meta = json.loads((out / "model.json").read_text())
    assert meta["training"]["command"].startswith("eddy-gym train --algo ppo --action force")
    proc = _cli("export-policy", str(out / "model.zip"))
    assert proc.returncode == 0, proc.stderr
    assert (out / "model.onnx").is_file()
    ev_out = tmp_path / "ev"
    proc = _cli("evaluate", "--policy", str(out / "model.onnx"), "--trajectory", "hold", "--trials", "1",
                "--out", str(ev_out), "--no-progress", "--no-figures")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((ev_out / "summary.json").read_text())
    assert summary["policy"] == str(out / "model.onnx") and len(summary["trials"]) == 1
    # a 5-coil model on the 4-coil system is refused before any trial
    proc = _cli("evaluate", "--policy", str(out / "model.zip"), "--system", "4coil", "--trials", "1",
                "--out", str(tmp_path / "ev4"), "--no-progress")  # fmt: skip
    assert proc.returncode == 2 and "built for system" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--algo", "a2c", "--out", "x"], "invalid choice: 'a2c'"),
        (["train", "--action", "torque", "--out", "x"], "invalid choice: 'torque'"),
        (["train", "--env", "CartPole-v1", "--out", "x"], "invalid choice: 'CartPole-v1'"),
        (["train", "--config", "missing.yml", "--out", "{tmp}/c"], "config file 'missing.yml' does not exist"),
        (["train", "--set", "novalue", "--out", "{tmp}/s"], "--set expects KEY=VALUE"),
        (["train", "--action", "force", "--config", "agents/hyperparams/ppo-residual.yml", "--out", "{tmp}/a"],
         "the config's env_wrapper is the 'residual' level"),
        (["evaluate", "--policy", "{tmp}/none.zip"], "model file '{tmp}/none.zip' does not exist"),
        (["export-policy", "{tmp}/none.zip"], "does not exist"),
        (["train", "--set", "learning_rate=nan", "--out", "{tmp}/n"],
         "hyperparameter learning_rate='nan': must be a finite number > 0, or 'lin_<value>'"),
        (["train", "--set", "gamma=1.5", "--out", "{tmp}/g"], "hyperparameter gamma=1.5: must be a finite number in (0, 1]"),
        (["train", "--set", "n_steps=1", "--set", "batch_size=1", "--out", "{tmp}/b"],
         "ppo refused the hyperparameters"),
        (["train", "--steps", "100", "--out", "{tmp}/u"],
         "eddy-gym train: error: unrecognized arguments: --steps 100; did you mean --timesteps? (see eddy-gym train --help)"),
        (["train", "--out", "{tmp}/file"], "--out {tmp}/file is a file, not a folder"),
        (["train", "--out", "{tmp}/file", "--overwrite"], "--out {tmp}/file is a file, not a folder"),
        (["train", "--out", "{tmp}/file/run"], "--out {tmp}/file/run: {tmp}/file is a file, not a folder"),
        (["sweep", "--action", "force", "--seeds", "1", "--search", "{tmp}/file", "--out", "{tmp}/sw"],
         "search file '{tmp}/file' is not a text file (byte 0 is not UTF-8)"),
    ],
)  # fmt: skip
def test_bad_agent_input_is_a_one_line_error(argv: list[str], message: str, tmp_path: Path) -> None:
    (tmp_path / "file").write_bytes(b"\x95\x00 not text")  # a file where a folder or a YAML file is meant
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    proc = _cli(*argv, timeout=120)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert message.replace("{tmp}", str(tmp_path)) in err
    assert "Traceback" not in err and len(err.splitlines()) <= 2  # argparse adds its usage line


def test_rl_zoo3_trains_on_our_config(tmp_path: Path) -> None:
    pytest.importorskip("rl_zoo3")
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "EddySphere-5coil-v0",
         "--gym-packages", "eddy_gym", "-conf", str(root / "agents/hyperparams/ppo-residual.yml"), "-n", "128",
         "--log-folder", str(tmp_path), "--seed", "0", "-params", "n_envs:2", "n_steps:64", "batch_size:64",
         "n_epochs:1", "--eval-freq", "-1", "--vec-env", "dummy"],
        capture_output=True, text=True, timeout=600, cwd=root,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    saved = list(tmp_path.rglob("EddySphere-5coil-v0.zip"))
    assert saved, proc.stdout[-2000:]
    from stable_baselines3 import PPO

    model = PPO.load(saved[0], device="cpu")
    assert model.observation_space.shape == (load_policy_layout_size(),)


def load_policy_layout_size() -> int:
    """The observation size the shipped residual config gives (its level and options)."""
    from agents.action_levels import LevelWrapper
    from agents.config import TrainConfig, load_config

    root = Path(__file__).resolve().parents[1]
    cfg = TrainConfig.parse(load_config(root / "agents/hyperparams/ppo-residual.yml", "EddySphere-5coil-v0"),
                            "EddySphere-5coil-v0", "ppo", None, "MlpPolicy")  # fmt: skip
    wrapped = LevelWrapper(gym.make("EddySphere-5coil-v0"), cfg.level, **cfg.options.to_dict(), **cfg.level_kwargs)
    return wrapped.observation_space.shape[0]


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc", "recurrent-ppo"])
def test_every_shipped_algorithm_config_trains_briefly(algo: str, tmp_path: Path) -> None:
    if algo in ("tqc", "recurrent-ppo"):
        pytest.importorskip("sb3_contrib")
    tiny = ["n_envs=2", "env_kwargs.trajectory_kwargs.duration=8.0", "policy_kwargs.net_arch=[16,16]"]
    if algo == "recurrent-ppo":
        tiny += ["n_steps=32", "batch_size=64", "n_epochs=1", "policy_kwargs.lstm_hidden_size=8"]
    else:
        tiny += ["learning_starts=16", "buffer_size=1000", "batch_size=16", "gradient_steps=1"]
    meta = train(algo, action="residual", timesteps=64, seed=0, out=tmp_path, overrides=tiny, eval_every=0,
                 eval_trials=1, checkpoint_every=0, progress=False, log=lambda _: None,
                 validation_trajectory=VALIDATION)  # fmt: skip
    assert meta["algorithm"] == algo and meta["training"]["steps"] >= 64
    policy = load_policy(tmp_path / "model.zip", trajectory="hold")
    onnx = None
    if algo != "recurrent-ppo":
        pytest.importorskip("onnxruntime")
        from agents.onnx_export import export_policy

        export_policy(tmp_path / "model.zip", tmp_path / "model.onnx")  # the off-policy actors export too
        onnx = load_policy(tmp_path / "model.onnx", trajectory="hold")
    env = gym.make("EddySphere-5coil-v0", **HOLD)
    obs, _ = env.reset(seed=0)
    for k in range(5):
        a, _ = policy.predict(obs, episode_start=k == 0)
        assert a.shape == (5,) and np.all(np.abs(a) <= 1)
        if onnx is not None:
            np.testing.assert_allclose(onnx.predict(obs, episode_start=k == 0)[0], a, atol=1e-5)
        obs, *_ = env.step(a)


def test_every_shipped_config_parses_for_both_systems() -> None:
    """Each file in agents/hyperparams is a config ``eddy-gym train`` accepts for both env ids, for the
    algorithm its name starts with, and its action level builds from the file's settings (recipes of
    shipped models and of documented attempts alike)."""
    from agents.action_levels import ActionLevel
    from agents.config import TrainConfig, load_config

    root = Path(__file__).resolve().parents[1] / "agents" / "hyperparams"
    files = sorted(root.glob("*.yml"))
    assert len(files) >= 18
    for path in files:
        algo = next(a for a in ("recurrent-ppo", "ppo", "sac", "td3", "tqc") if path.name.startswith(a + "-"))
        for env_id in ("EddySphere-5coil-v0", "EddySphere-4coil-v0"):
            entry = load_config(path, env_id)
            policy = str(entry.get("policy", "MlpPolicy"))
            cfg = TrainConfig.parse(entry, env_id, algo, None, policy)
            # the level's settings and options must build it (a misspelt key or value is an error)
            system = "5coil" if env_id.startswith("EddySphere-5coil") else "4coil"
            level = ActionLevel(cfg.level, system, 30.0, cfg.options, **cfg.level_kwargs)
            assert level.level == cfg.level and level.options == cfg.options, path.name
            for key, value in level.kwargs.items():  # what a model records is what the file set
                assert cfg.level_kwargs.get(key, value) == value, (path.name, key)


def test_the_cli_choices_are_the_library_lists() -> None:
    from agents.action_levels import ACTION_LEVELS
    from agents.algorithms import ALGORITHMS
    from agents.train import ENV_IDS
    from eddy_cli.agents_commands import ACTION_CHOICES, ALGO_CHOICES, ENV_CHOICES, EVAL_ALSO_CHOICES
    from eddy_gym.plant.randomization import RANDOMIZATION_LEVELS

    assert ALGO_CHOICES == tuple(ALGORITHMS) and ACTION_CHOICES == ACTION_LEVELS and ENV_CHOICES == ENV_IDS
    assert EVAL_ALSO_CHOICES == ("none", *RANDOMIZATION_LEVELS)


def test_bad_hyperparameters_and_wrapper_arguments_are_value_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="ppo does not take these hyperparameters"):
        train("ppo", action="residual", timesteps=64, out=tmp_path / "a", overrides=[*TINY, "n_step=64"],
              eval_every=0, progress=False, log=lambda _: None)  # fmt: skip
    with pytest.raises(ValueError, match="the residual level does not take"):
        train("ppo", action="residual", timesteps=64, out=tmp_path / "b", progress=False, log=lambda _: None,
              overrides=[*TINY, "env_wrapper=[{agents.action_levels.ResidualAction: {gain: 2}}]"])  # fmt: skip


def test_validating_on_more_conditions_selects_on_all_of_them(tmp_path: Path) -> None:
    import csv

    import yaml

    meta = train(
        "ppo", action="residual", timesteps=512, seed=1, out=tmp_path, overrides=TINY, eval_every=256,
        eval_trials=1, eval_also=["none"], progress=False, log=lambda _: None, validation_trajectory=VALIDATION,
    )  # fmt: skip
    rows = list(csv.DictReader((tmp_path / "evaluations.csv").open()))
    reference = yaml.safe_load((tmp_path / "config.yml").read_text())["eval"]["reference_rmse_mm"]
    assert set(reference) == {"wide", "none"} and reference["none"] > 0  # the paper's controller, per condition
    for row in rows:  # the score: the mean over conditions of RMSE against the controller's
        ratios = [float(row["rmse_mm"]) / reference["wide"], float(row["rmse_mm_none"]) / reference["none"]]
        assert float(row["score"]) == pytest.approx(np.mean(ratios))
    best = json.loads((tmp_path / "best.json").read_text())
    lost = [int(r["lost"]) + int(r["lost_none"]) for r in rows]
    chosen = min((lo, float(r["score"]), int(r["steps"])) for lo, r in zip(lost, rows))
    assert best["selection"]["steps"] == chosen[2] and "over all validation conditions" in best["selection"]["rule"]
    assert meta["validation"]["also"]["none"]["lost_trials"] == int(rows[-1]["lost_none"])
    with pytest.raises(ValueError, match="eval_also 'harsh': choose among"):
        train("ppo", action="residual", timesteps=8, out=tmp_path / "bad", eval_also=["harsh"], progress=False)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"algo": "a2c"}, r"unknown algorithm 'a2c'; choose one of \['ppo'"),
        ({"env_id": "CartPole-v1"}, r"unknown env id 'CartPole-v1'; choose one of"),
        ({"seed": -1}, r"seed must be an integer in \[0, 100000\), got -1"),
        ({"seed": 1.5}, r"seed must be an integer in \[0, 100000\), got 1.5"),
        ({"eval_every": -5}, "eval_every must be an integer >= 0, got -5"),
        ({"eval_trials": 0}, "eval_trials must be an integer >= 1, got 0"),
        ({"checkpoint_every": 1.5}, "checkpoint_every must be an integer >= 0, got 1.5"),
        ({"threads": 0}, "threads must be an integer >= 1, got 0"),
        ({"progress": "yes"}, "progress must be true or false, got 'yes'"),
        ({"timesteps": 0}, "timesteps must be >= 1, got 0"),
        ({"validation_trajectory": "square"}, r"validation trajectory 'square': choose one of \['cube', 'excite', 'hold'"),
        ({"validation_trajectory": {"trajectory": "hold", "speed": 2}}, "validation trajectory 'speed': the keys are"),
        ({"validation_trajectory": {"trajectory": "hold", "trajectory_kwargs": {"speed": 2}}},
         r"validation trajectory 'hold' does not take \['speed'\]"),
        ({"validation_trajectory": {"trajectory": "hold", "trajectory_kwargs": {"duration": 5.0}}},
         "validation trajectory 'hold': duration must exceed the settle time"),
    ],
)  # fmt: skip
def test_bad_run_settings_are_one_line_errors_before_any_training(kwargs: dict, message: str, tmp_path: Path) -> None:
    args = {"algo": "ppo", "action": "residual", "out": tmp_path / "run", "progress": False, **kwargs}
    with pytest.raises(ValueError, match=message) as caught:
        train(**args)
    assert len(str(caught.value).splitlines()) == 1
    assert not (tmp_path / "run").exists()  # refused before the run folder is made


def test_the_default_validation_is_the_cube_as_before() -> None:
    from agents.validation import ValidationTrajectory

    default = ValidationTrajectory.of("cube")
    assert (
        default.is_default and default == ValidationTrajectory() and default.env_kwargs("wide") == {"randomize": "wide"}
    )
    short = ValidationTrajectory.of(VALIDATION)
    assert short.env_kwargs(None) == {"randomize": None, "trajectory_kwargs": VALIDATION["trajectory_kwargs"]}
    assert short.to_dict() == VALIDATION and short.planned("5coil").duration == 4.0
    assert default.planned("5coil") == "cube"


def test_the_progress_bar_counts_to_the_steps_run() -> None:
    """The bar's total is the steps the run takes (asked 40, run in whole rollouts of 64), so it
    ends at its total, not past it."""
    from stable_baselines3 import PPO

    from agents.callbacks import StepsRunProgressBar

    model = PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    bar = StepsRunProgressBar(64)
    model.learn(40, callback=bar)
    assert model.num_timesteps == 64
    assert (bar.pbar.total, bar.pbar.n) == (64, 64)
