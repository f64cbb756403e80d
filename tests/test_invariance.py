"""A trial's numbers are a function of its seed and settings alone.

* the compiled per-step kernels (plant, EKFs, PID + SQP, allocator, the agents' MLP) call no BLAS
  or LAPACK routine, whose kernels change with the library, the CPU and the thread count;
* the same randomized trials give identical per-trial numbers and telemetry with the BLAS /
  OpenMP / numba thread counts at 1 and at 2 (separate processes);
* a trial run alone equals the same trial run in a batch of 10, for the paper's controller, the
  force-scale observer and a shipped agent.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines import PidSqpPolicy
from eddy_gym.evaluation import evaluate

ROOT = Path(__file__).resolve().parents[1]
RESIDUAL = ROOT / "agents" / "models" / "ppo-residual-5coil-s0.zip"
# numba's entry points into BLAS and LAPACK (numba/np/linalg.py): numba_xxgemm, numba_xxgemv,
# numba_xxdot, numba_xgesv, numba_xxgetrf, numba_xxpotrf, numba_ez_xxxevd, numba_ez_gesdd, ...
BLAS_SYMBOL = re.compile(r"@(numba_(?:x\w+|ez_\w+))\b")
PROJECT = ("eddy_gym", "baselines", "agents", "hardware_bridge")


def _exercise_per_step_paths() -> None:
    """A few updates of every per-step path, so that each kernel is compiled for the types it runs."""
    from eddy_gym.envs.vector import EddySphereVectorEnv

    for plant in ({}, {"randomize": "wide"}, {"plant": "rig"}):
        env = EddySphereVectorEnv(num_envs=2, system="5coil", autoreset_mode="Disabled", **plant)
        for strategy in ("min-delta", "min-power", "reference"):
            for observer in ("paper", "force-scale"):
                for compiled in (True, False):
                    policy = PidSqpPolicy("5coil", strategy, observer=observer, compiled=compiled)
                    obs, _ = env.reset(seed=[7, 8])
                    for k in range(3):
                        action, _ = policy.predict(obs, episode_start=np.array([k == 0] * 2))
                        obs, *_ = env.step(action)
        env.close()
    policy = PidSqpPolicy("5coil", "min-power")
    policy.allocate_at(np.array([[0.0, 0.0, 0.025]]), np.array([[0.0, 0.0, 5.6e-5]]), np.zeros((1, 5)))
    if RESIDUAL.is_file():
        pytest.importorskip("stable_baselines3")
        from agents.trained_policy import load_policy

        agent = load_policy(RESIDUAL, trajectory="cube")
        env = EddySphereVectorEnv(num_envs=2, system="5coil", trajectory="cube", autoreset_mode="Disabled")
        obs, _ = env.reset(seed=[7, 8])
        for k in range(3):
            action, _ = agent.predict(obs, episode_start=np.array([k == 0] * 2))
            obs, *_ = env.step(action)


def _dispatchers() -> dict[str, object]:
    from numba.core.registry import CPUDispatcher

    found = {}
    for name, module in list(sys.modules.items()):
        if module is None or name.split(".")[0] not in PROJECT:
            continue
        for attr, obj in vars(module).items():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == name:
                found[f"{name}.{attr}"] = obj
    return found


def test_per_step_kernels_call_no_blas_or_lapack() -> None:
    _exercise_per_step_paths()
    kernels = _dispatchers()
    compiled = {name: d for name, d in kernels.items() if d.signatures}
    # the entry points the per-step paths call from Python; each one's linked module holds the
    # bodies of the kernels it calls (compiled or loaded from numba's cache), so they are covered too
    for must in (
        "baselines.compiled_controller.request_rows",
        "baselines.compiled_controller.allocate_rows",
        "baselines.compiled_controller.allocate_at",
        "baselines.ekf._predict",
        "baselines.scale_ekf.predict_scaled",
        "eddy_gym.envs.stages.step",
        "eddy_gym.envs.stages.observe",
    ):
        assert must in compiled, f"{must} was not compiled by the per-step paths (renamed?)"
    if RESIDUAL.is_file():
        assert "agents.mlp_actor._forward" in compiled
    # both paths of the policy reach the SQP and the filter update only through the compiled rows' kernels
    # (the SQP's multistart and solver loops are typed into allocate_rows itself: inline="always")
    for entry, callees in (
        ("allocate_rows", ("least_squares_force", "sym_eigh")),
        ("request_rows", ("_kalman_update", "solve")),
    ):
        kernel = compiled[f"baselines.compiled_controller.{entry}"]
        linked = str(kernel.overloads[kernel.signatures[0]].library._get_module_for_linking())
        for callee in callees:
            assert re.search(rf"define [^\n]*{callee}", linked), f"{callee}'s body is not in {entry}'s module"
    offenders = {}
    for name, d in compiled.items():
        for sig in d.signatures:
            # the LLVM module numba links (and caches): external calls appear as declarations
            ir = str(d.overloads[sig].library._get_module_for_linking())
            calls = sorted(set(BLAS_SYMBOL.findall(ir)))
            if calls:
                offenders[name] = calls
    assert not offenders, f"per-step kernels calling BLAS/LAPACK: {offenders}"


def test_the_check_sees_a_blas_call() -> None:
    """The symbol pattern catches what numba compiles ``@`` and ``np.linalg.solve`` into."""
    from numba import njit

    @njit
    def uses_blas(a, b):
        return a @ b, np.linalg.solve(a, b)

    uses_blas(np.eye(3), np.ones(3))
    ir = str(uses_blas.overloads[uses_blas.signatures[0]].library._get_module_for_linking())
    assert {"numba_xxgemv", "numba_xgesv"} <= set(BLAS_SYMBOL.findall(ir))


def _evaluate_in_process(threads: int, out: Path, policy_args: list[str]) -> dict:
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env[var] = str(threads)
    cmd = [sys.executable, "-m", "eddy_cli", "evaluate", "--randomize", "wide", "--out", str(out)]
    cmd += ["--no-progress", "--no-figures", *policy_args]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    summary["telemetry"] = {p.name: p.read_bytes() for p in sorted(out.glob("trial_*.csv"))}
    return summary


@pytest.mark.parametrize(
    "policy_args",
    [
        ["--trials", "3", "--seed", "1000"],  # on the old BLAS code, 1 thread lost 1000-1002 and 2 threads none
        ["--observer", "force-scale", "--trials", "2", "--seed", "1000"],
        ["--policy", str(RESIDUAL), "--trials", "2", "--seed", "1000"],
    ],
    ids=["paper", "force-scale", "residual-agent"],
)
def test_one_and_two_threads_give_identical_trials(tmp_path: Path, policy_args: list[str]) -> None:
    if "--policy" in policy_args:
        pytest.importorskip("stable_baselines3")
    one = _evaluate_in_process(1, tmp_path / "one", policy_args)
    two = _evaluate_in_process(2, tmp_path / "two", policy_args)
    assert len(one["trials"]) == int(policy_args[policy_args.index("--trials") + 1])
    assert one["trials"] == two["trials"]
    assert one["telemetry"] == two["telemetry"] and len(one["telemetry"]) == len(one["trials"])
    assert {lib["threads"] for lib in one["environment"]["blas"]} == {1}, one["environment"]
    if (os.cpu_count() or 1) >= 2:  # OpenBLAS caps its threads at the cores: two really ran on two
        assert {lib["threads"] for lib in two["environment"]["blas"]} == {2}, two["environment"]


def _policy(kind: str):
    if kind == "agent":
        pytest.importorskip("stable_baselines3")
        from agents.trained_policy import load_policy

        return load_policy(RESIDUAL, trajectory="cube")
    return PidSqpPolicy("5coil", observer=kind)


@pytest.mark.parametrize("kind", ["paper", "force-scale", "agent"])
def test_a_trial_alone_equals_the_same_trial_in_a_batch_of_ten(kind: str) -> None:
    kw = {"env_kwargs": {"randomize": "wide"}, "progress": False, "batch_size": 10}
    batch = evaluate(_policy(kind), "5coil", "cube", 10, 1000, **kw)
    assert batch.config["batched"] and len(batch.trials) == 10
    for k in (0, 5, 9):
        alone = evaluate(_policy(kind), "5coil", "cube", 1, 1000 + k, **kw).trials[0]
        assert alone.as_dict() == batch.trials[k].as_dict(), f"seed {1000 + k}"
        for name, values in alone.telemetry.items():
            np.testing.assert_array_equal(values, batch.trials[k].telemetry[name], err_msg=f"{name}, seed {1000 + k}")
    # and through the single env (EddySphereEnv, not a batch of one), as a serial run takes it
    serial = evaluate(_policy(kind), "5coil", "cube", 1, 1005, **{**kw, "batch_size": None})
    assert not serial.config["batched"]
    assert serial.trials[0].as_dict() == batch.trials[5].as_dict()
