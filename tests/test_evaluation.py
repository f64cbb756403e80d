"""Evaluation: batched runs equal serial ones, wrapped envs run through the same loop, results stream to disk."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from baselines import PidSqpPolicy
from eddy_gym.evaluation import evaluate
from eddy_gym.evaluation.run_folder import FIGURE_NAMES, FolderNotEmptyError, RunFolder, default_run_dir, read_trials
from eddy_gym.evaluation.telemetry import read_telemetry, telemetry_columns

HOLD = {"trajectory_kwargs": {"duration": 12.0}}


def _hold(policy, trials: int = 3, **kwargs):
    return evaluate(policy, "5coil", "hold", trials, 7, env_kwargs=HOLD, progress=False, **kwargs)


def test_batched_trials_equal_serial_trials() -> None:
    policy = PidSqpPolicy("5coil", trajectory="hold")
    kw = {"randomize": True, **HOLD}
    batched = evaluate(policy, "5coil", "hold", 4, 3, env_kwargs=kw, progress=False, batch_size=3)
    serial = evaluate(policy, "5coil", "hold", 4, 3, env_kwargs=kw, progress=False, batch_size=1)
    assert batched.config["batched"] and not serial.config["batched"]
    assert [t.seed for t in batched.trials] == [3, 4, 5, 6]
    for a, b in zip(batched.trials, serial.trials):
        assert a.as_dict() == b.as_dict()
        for key in ("pos", "meas", "est", "i_cmd", "i_act"):
            np.testing.assert_array_equal(a.telemetry[key], b.telemetry[key], err_msg=key)


def test_a_lost_trial_in_a_batch_ends_alone() -> None:
    class DropsSeed8(PidSqpPolicy):
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            act, st = super().predict(obs, state, episode_start, deterministic)
            act[1] = 0.0  # the second row (seed 8) gets no current and sinks
            return act, st

    ev = _hold(DropsSeed8("5coil", trajectory="hold"))
    lost = [t for t in ev.trials if t.lost]
    assert [t.seed for t in lost] == [8] and lost[0].duration_s < 6.0
    assert lost[0].rmse_mm is None  # lost before the settle ended: its error from the start instead
    tel = lost[0].telemetry
    from_start = np.sqrt(np.mean(np.sum((tel["pos"] - tel["ref"]) ** 2, axis=1))) * 1e3
    assert lost[0].rmse_until_lost_mm == pytest.approx(from_start) and from_start > 1.0
    assert all(t.rmse_mm is not None and t.rmse_mm < 1.0 for t in ev.trials if not t.lost)
    assert ev.summary()["lost_trials"] == 1 and ev.summary()["trials"][1]["lost_at_s"] == round(lost[0].duration_s, 3)


def test_a_wrapped_env_runs_through_the_same_loop() -> None:
    """An action-rescaling wrapper and a policy acting in its space give the plain run's results."""

    class Doubled:
        spec = PidSqpPolicy("5coil", trajectory="hold").spec

        def __init__(self) -> None:
            self.inner = PidSqpPolicy("5coil", trajectory="hold")

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            act, st = self.inner.predict(obs, state, episode_start, deterministic)
            return 2.0 * act, st

        def reset(self, mask=None) -> None:
            self.inner.reset(mask)

    def make_env() -> gym.Env:
        env = gym.make("EddySphere-5coil-v0", trajectory="hold", **HOLD)
        return gym.wrappers.RescaleAction(env, np.float32(-2.0), np.float32(2.0))

    wrapped = evaluate(Doubled(), "5coil", "hold", 2, 7, make_env=make_env, progress=False)
    plain = _hold(PidSqpPolicy("5coil", trajectory="hold"), trials=2)
    for a, b in zip(wrapped.trials, plain.trials):
        assert a.rmse_mm == pytest.approx(b.rmse_mm, rel=1e-6)
    assert wrapped.config["batched"] is False


def test_metrics_include_the_estimate_and_actual_current_switches() -> None:
    ev = _hold(PidSqpPolicy("5coil", trajectory="hold"), trials=1)
    t = ev.trials[0]
    tel = t.telemetry
    assert np.isnan(tel["est"][-1]).all() and np.isfinite(tel["est"][:-1]).all()  # no estimate after the last step
    after = (tel["t"] >= 10.0 - 1e-9) & np.isfinite(tel["est"]).all(axis=1)
    expected = np.sqrt(np.mean(np.sum((tel["est"][after] - tel["ref"][after]) ** 2, axis=1))) * 1e3
    lag = np.linalg.norm(tel["est"][1:-1] - tel["pos"][1:-1], axis=1).mean()  # each row's estimate of its own time
    lead = np.linalg.norm(tel["est"][1:-1] - tel["pos"][2:], axis=1).mean()
    assert lag < lead
    assert t.rmse_est_mm == pytest.approx(expected) and t.rmse_est_mm != t.rmse_mm
    s = ev.summary()
    assert set(s) >= {"rmse_mm", "rmse_est_mm", "switches", "switches_actual", "mean_power_A2", "complete"}
    assert s["complete"] is True and s["rmse_est_mm"]["mean"] == pytest.approx(t.rmse_est_mm)
    assert s["environment"]["blas"] and s["environment"]["cpu_count"] == os.cpu_count()


def test_stop_keeps_the_finished_trials() -> None:
    policy = PidSqpPolicy("5coil", trajectory="hold")
    done: list[int] = []
    ev = _hold(policy, trials=3, batch_size=1, on_trial=lambda r: done.append(r.seed), stop=lambda: len(done) >= 2)
    assert [t.seed for t in ev.trials] == [7, 8] and not ev.complete
    assert ev.summary()["complete"] is False


def test_results_stream_into_the_run_folder(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run", summary_interval_s=0.0)
    seen: list[dict] = []
    logged: list[list[dict]] = []

    def on_trial(res) -> None:
        folder.add(res)
        seen.append(json.loads((folder.path / "summary.json").read_text()))
        logged.append(read_trials(folder.path / "trials.jsonl"))

    from eddy_gym.evaluation import Evaluation

    folder.start(Evaluation("5coil", "hold", "pid-sqp", "min-delta", [], {}))
    assert json.loads((folder.path / "summary.json").read_text())["complete"] is False
    ev = _hold(
        PidSqpPolicy("5coil", trajectory="hold"), trials=2, batch_size=1, on_trial=on_trial, keep_telemetry=False
    )
    assert [len(s["trials"]) for s in seen] == [1, 2] and all(s["complete"] is False for s in seen)
    assert [[r["seed"] for r in lines] for lines in logged] == [[7], [7, 8]]
    assert all(not t.telemetry for t in ev.trials)  # memory stays flat: telemetry went to disk
    summary = folder.finish(ev)
    assert summary["complete"] is True and json.loads((folder.path / "summary.json").read_text())["complete"]
    tel = read_telemetry(folder.path / "trial_7.csv")
    assert len(tel["t"]) == 360 and np.isfinite(tel["pos"]).all()
    assert np.all((tel["weight"] > 40e-6) & (tel["weight"] < 75e-6)) and np.all(
        tel["latency"] >= 1 / 30 - 1e-8
    )  # CSV keeps 9 decimals
    header = (folder.path / "trial_7.csv").read_text().splitlines()[0].split(",")
    assert header == telemetry_columns(5)
    for stem in FIGURE_NAMES:
        assert (folder.path / f"{stem}_best.png").stat().st_size > 1000
        assert (folder.path / f"{stem}_worst.png").exists()
    assert not list(folder.path.glob("*.part"))


def test_an_existing_folder_is_refused_unless_overwrite_and_overwrite_keeps_other_files(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "trial_99.csv").write_text("old")
    with pytest.raises(FolderNotEmptyError, match="exists and is not empty") as refused:
        RunFolder(out)
    assert isinstance(refused.value, FileExistsError) and "--" not in str(refused.value)  # the core names no CLI flag
    RunFolder(out, overwrite=True)
    assert (out / "notes.txt").read_text() == "mine" and not (out / "trial_99.csv").exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError):
        RunFolder(tmp_path / "file")


def test_default_run_folders_never_collide(tmp_path: Path) -> None:
    made: list[Path] = []
    lock = threading.Lock()

    def make() -> None:
        for _ in range(20):
            p = default_run_dir(tmp_path)
            with lock:
                made.append(p)

    threads = [threading.Thread(target=make) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=30)
    assert len(made) == 80 and len(set(made)) == 80 and all(p.is_dir() for p in made)


def test_bad_trials_and_seeds_are_refused() -> None:
    policy = PidSqpPolicy("5coil", trajectory="hold")
    for trials in (0, -1, 10_001, 2.5, True):
        with pytest.raises(ValueError, match="trials must be an integer in"):
            evaluate(policy, "5coil", "hold", trials, 0, progress=False)
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, "):
        evaluate(policy, "5coil", "hold", 1, -3, progress=False)


def test_summary_records_the_blas_threads_it_ran_with():
    from threadpoolctl import threadpool_info, threadpool_limits

    from eddy_gym.evaluation.compute_environment import compute_environment

    env = compute_environment()
    blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
    assert [b["threads"] for b in env["blas"]] == [i["num_threads"] for i in blas] and env["blas"]
    with threadpool_limits(limits=1, user_api="blas"):
        assert [b["threads"] for b in compute_environment()["blas"]] == [1] * len(blas)
    assert env["cpu_count"] == os.cpu_count() and env["numpy"] == np.__version__


def test_summary_records_the_cpu_and_libraries_results_may_differ_across():
    import platform

    import numba

    from eddy_gym.evaluation.compute_environment import compute_environment

    env = compute_environment()
    assert env["numba"] == numba.__version__
    assert isinstance(env["cpu"], str) and env["cpu"]
    if platform.system() == "Linux":
        model = [ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")]
        assert not model or env["cpu"] == model[0]
        assert env["libc"].startswith(platform.libc_ver()[0])
