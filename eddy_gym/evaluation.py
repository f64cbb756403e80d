"""Run any policy on a trajectory for N trials and score it as the paper does (DESIGN.md sections 7-8).

Policy-agnostic: anything with Stable-Baselines3's ``predict(obs, state,
episode_start, deterministic)`` works (the baselines, a trained agent).  Each
trial is one episode of the environment seeded with ``seed + trial``; its
telemetry (true, measured and estimated position, reference, commanded and
actual currents, switch flags) is kept, and :func:`write_results` saves
``summary.json`` (the contract), per-trial telemetry CSVs and figures.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from eddy_gym.envs.eddy_sphere import EddySphereEnv
from eddy_gym.metrics import count_switches, mean_power, rmse_mm

__all__ = ["Policy", "TrialResult", "Evaluation", "run_trial", "evaluate", "write_results", "summarize"]


class Policy(Protocol):
    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[Any, Any]: ...


@dataclass
class TrialResult:
    """One trial: metrics (mm, A^2) and its telemetry arrays (SI)."""

    seed: int
    rmse_mm: float | None
    rmse_until_lost_mm: float | None
    switches: int
    mean_power_A2: float
    lost: bool
    duration_s: float
    telemetry: dict[str, NDArray[np.float64]] = field(repr=False)

    def as_dict(self) -> dict[str, Any]:
        out = {
            "seed": self.seed,
            "rmse_mm": self.rmse_mm,
            "switches": self.switches,
            "mean_power_A2": self.mean_power_A2,
            "lost": self.lost,
        }
        if self.lost:
            out["rmse_until_lost_mm"] = self.rmse_until_lost_mm
            out["lost_at_s"] = self.duration_s
        return out


@dataclass
class Evaluation:
    """All trials of one condition."""

    system: str
    trajectory: str
    policy: str
    strategy: str | None
    trials: list[TrialResult]
    config: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return summarize(self)


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return {"mean": None, "std": None}
    return {"mean": float(np.mean(v)), "std": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0}


def summarize(ev: Evaluation) -> dict[str, Any]:
    """The ``summary.json`` document (DESIGN.md section 8); aggregates over trials not lost."""
    kept = [t for t in ev.trials if not t.lost]
    return {
        "system": ev.system,
        "trajectory": ev.trajectory,
        "policy": ev.policy,
        "strategy": ev.strategy,
        "trials": [t.as_dict() for t in ev.trials],
        "rmse_mm": _stats([t.rmse_mm for t in kept]),
        "switches": _stats([t.switches for t in kept]),
        "mean_power_A2": _stats([t.mean_power_A2 for t in kept]),
        "lost_trials": len(ev.trials) - len(kept),
        "config": ev.config,
    }


def run_trial(env: EddySphereEnv, policy: Policy, seed: int, options: dict[str, Any] | None = None) -> TrialResult:
    """Run one episode to its end; the policy is told ``episode_start`` on the first step."""
    obs, info = env.reset(seed=seed, options=options)
    n = env.system.n_coils
    rows: dict[str, list[Any]] = {k: [] for k in ("t", "ref", "pos", "meas", "est", "i_cmd", "i_act", "switch")}
    start = True
    terminated = truncated = False
    while not (terminated or truncated):
        action, _ = policy.predict(obs, episode_start=start, deterministic=True)
        start = False
        obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        rows["t"].append(info["time"])
        rows["ref"].append(info["reference"])
        rows["pos"].append(info["position"])
        rows["meas"].append(info["measurement"])
        est = getattr(policy, "estimate", None)  # the baselines expose their EKF state
        rows["est"].append(np.asarray(est)[:3] if est is not None else np.full(3, np.nan))
        rows["i_cmd"].append(info["currents_commanded"])
        rows["i_act"].append(info["currents"])
        rows["switch"].append(info["coil_switch"])
    tel = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
    dt = 1.0 / env.sim.control_hz
    settle = env.trajectory.settle
    lost = bool(terminated)
    rmse = rmse_mm(tel["t"], tel["pos"], tel["ref"], settle)
    return TrialResult(
        seed=seed,
        rmse_mm=None if lost or not math.isfinite(rmse) else rmse,
        rmse_until_lost_mm=(rmse if math.isfinite(rmse) else None) if lost else None,
        switches=count_switches(tel["i_cmd"], dt, env.system.current_limit),
        mean_power_A2=mean_power(tel["i_cmd"]),
        lost=lost,
        duration_s=float(tel["t"][-1]) if len(tel["t"]) else 0.0,
        telemetry={**tel, "n_coils": np.array([n])},
    )


def evaluate(
    policy: Policy | Callable[[], Policy],
    system: str = "5coil",
    trajectory: str = "cube",
    trials: int = 5,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    policy_name: str = "policy",
    strategy: str | None = None,
    progress: bool = True,
    system_name: str | None = None,
) -> Evaluation:
    """Run ``trials`` episodes (seeds ``seed .. seed + trials - 1``).

    :param policy: a policy, or a zero-argument factory called once
    :param env_kwargs: extra :class:`EddySphereEnv` arguments (``randomize``, ``camera_noise``, ...)
    :param system_name: how ``summary.json`` names the system (default: ``system`` if a string)
    """
    label = system_name or (system if isinstance(system, str) else getattr(system, "name", str(system)))
    if int(trials) < 1:
        raise ValueError(f"trials must be >= 1, got {trials!r}")
    pol = policy() if callable(policy) and not hasattr(policy, "predict") else policy
    env = EddySphereEnv(system, trajectory=trajectory, **(env_kwargs or {}))
    results = []
    iterator: Any = range(int(trials))
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(
            iterator, desc=f"{policy_name}{'/' + strategy if strategy else ''} on {system} {trajectory}", unit="trial"
        )
    for k in iterator:
        results.append(run_trial(env, pol, seed + k))
    config = {"seed": seed, "trials": int(trials), "env_kwargs": {k: repr(v) for k, v in (env_kwargs or {}).items()}}
    return Evaluation(str(label), trajectory, policy_name, strategy, results, config)


def write_telemetry(trial: TrialResult, path: Path) -> Path:
    """One CSV row per control update, SI units (the bridge's columns plus the true position)."""
    tel = trial.telemetry
    n = int(tel["n_coils"][0])
    header = [
        "t",
        "ref_x",
        "ref_y",
        "ref_z",
        "true_x",
        "true_y",
        "true_z",
        "meas_x",
        "meas_y",
        "meas_z",
        "est_x",
        "est_y",
        "est_z",
    ]
    header += [f"i_cmd_{k}" for k in range(n)] + [f"i_meas_{k}" for k in range(n)] + ["switch"]
    data = np.column_stack(
        [tel["t"], tel["ref"], tel["pos"], tel["meas"], tel["est"], tel["i_cmd"], tel["i_act"], tel["switch"]]
    )
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(np.round(data, 9).tolist())
    return path


def write_results(ev: Evaluation, out: Path, figures: bool = True) -> dict[str, Any]:
    """Write ``summary.json``, ``trial_<seed>.csv`` telemetry and (optionally) figures into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(ev)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    for t in ev.trials:
        write_telemetry(t, out / f"trial_{t.seed}.csv")
    if figures:
        from eddy_gym.figures import trial_figures

        trial_figures(ev, out)
    return summary
