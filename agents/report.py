"""The RL results table: trained models against the paper's controller on the same cube trials.

``python -m agents.report MODEL.zip ... --randomize wide --trials 10 --seed 1000 --out DIR``
evaluates ``pid-sqp min-delta`` (as shipped) and every model on the same evaluation seeds,
groups models that differ only in their training seed (``<algo>-<action>-<system>[-s<k>]``)
and writes ``DIR/results.json`` and a markdown table (``DIR/results.md``, also printed):

* lost trials per training seed, against the baseline's;
* RMSE (mm) on the trials that both the agent and the baseline finish: mean and std over the
  training seeds, the baseline's on the same trials, and a paired t-test (scipy) across trials
  (each trial's agent RMSE averaged over the training seeds that finish it);
* training steps and wall time from the models' metadata.

Each model's per-trial results are also written into ``DIR/<model>.json`` so they can be
recorded in the shipped metadata (``results``).
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from agents.trained_policy import load_policy
from baselines import PidSqpPolicy
from eddy_gym.evaluation import evaluate

__all__ = ["compare", "group_name", "markdown", "record", "main"]


def group_name(path: Path) -> str:
    """The model's name without its training-seed tag (``-s<k>``)."""
    return re.sub(r"-s\d+$", "", path.stem)


def _per_trial(summary: dict[str, Any]) -> list[float | None]:
    return [t["rmse_mm"] for t in summary["trials"]]


def compare(
    models: list[Path], randomize: Any, trials: int, seed: int, trajectory: str = "cube", progress: bool = False
) -> dict[str, Any]:
    """Evaluate the baseline and the models on the same seeds; the grouped comparison."""
    systems = {json.loads(m.with_suffix(".json").read_text())["system"] for m in models}
    if len(systems) > 1:
        raise ValueError(f"compare models of one system at a time, got {sorted(systems)}")
    system = systems.pop() if systems else "5coil"
    env_kwargs = {"randomize": randomize}
    base = evaluate(
        PidSqpPolicy(system), system=system, trajectory=trajectory, trials=trials, seed=seed, env_kwargs=env_kwargs,
        policy_name="pid-sqp", strategy="min-delta", progress=progress, keep_telemetry=False,
    ).summary()  # fmt: skip
    base_rmse = _per_trial(base)
    per_model: dict[str, dict[str, Any]] = {}
    groups: dict[str, list[str]] = defaultdict(list)
    for path in models:
        policy = load_policy(path, trajectory=trajectory)
        summary = evaluate(
            policy, system=system, trajectory=trajectory, trials=trials, seed=seed, env_kwargs=env_kwargs,
            policy_name=path.stem, progress=progress, keep_telemetry=False,
        ).summary()  # fmt: skip
        meta = policy.metadata
        per_model[path.stem] = {
            "summary": summary,
            "rmse_per_trial": _per_trial(summary),
            "steps": meta.get("selection", {}).get("steps", meta.get("training", {}).get("steps")),
            "trained_steps": meta.get("training", {}).get("steps"),
            "wall_s": meta.get("training", {}).get("wall_s"),
        }
        groups[group_name(path)].append(path.stem)
    rows = []
    for name, members in groups.items():
        lost, means, base_means = [], [], []
        per_trial: dict[int, list[float]] = defaultdict(list)  # trial -> the agents' RMSE over training seeds
        for m in members:
            r = per_model[m]["rmse_per_trial"]
            lost.append(per_model[m]["summary"]["lost_trials"])
            both = [k for k in range(trials) if r[k] is not None and base_rmse[k] is not None]
            if both:
                means.append(float(np.mean([r[k] for k in both])))
                base_means.append(float(np.mean([base_rmse[k] for k in both])))
            for k in both:
                per_trial[k].append(r[k])
        # one pair per evaluation trial (the agents' mean over training seeds against the baseline's):
        # reusing a baseline trial once per training seed would overstate the evidence
        pairs_a = [float(np.mean(v)) for _, v in sorted(per_trial.items())]
        pairs_b = [base_rmse[k] for k in sorted(per_trial)]
        p = float(stats.ttest_rel(pairs_a, pairs_b).pvalue) if len(pairs_a) >= 2 else None
        rows.append(
            {
                "agent": name,
                "training_seeds": len(members),
                "lost": lost,
                "baseline_lost": base["lost_trials"],
                "rmse_both_mm": {"mean": _mean(means), "std": _std(means)},
                "baseline_rmse_both_mm": _mean(base_means),
                "ratio": None if not means else _mean(means) / _mean(base_means),
                "paired_t_p": p,
                "pairs": len(pairs_a),
                "steps": [per_model[m]["steps"] for m in members],
                "trained_steps": [per_model[m]["trained_steps"] for m in members],
                "wall_s": [per_model[m]["wall_s"] for m in members],
            }
        )
    return {
        "trajectory": trajectory,
        "randomize": randomize,
        "seeds": [seed, seed + trials - 1],
        "baseline": {"rmse_mm": base["rmse_mm"], "lost_trials": base["lost_trials"], "rmse_per_trial": base_rmse},
        "rows": rows,
        "models": per_model,
    }


def record(path: Path, result: dict[str, Any]) -> None:
    """Add (or replace) this condition's results in a model's metadata file: ``results``, a list."""
    meta_path = path.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    mine = result["models"][path.stem]
    entry = {
        "trajectory": result["trajectory"],
        "randomize": result["randomize"],
        "seed": result["seeds"][0],
        "trials": result["seeds"][1] - result["seeds"][0] + 1,
        "rmse_mm": mine["summary"]["rmse_mm"],
        "lost_trials": mine["summary"]["lost_trials"],
        "rmse_per_trial": mine["rmse_per_trial"],
        "baseline_rmse_per_trial": result["baseline"]["rmse_per_trial"],
    }
    kept = [
        r
        for r in meta.get("results", [])
        if (r["trajectory"], r["randomize"]) != (entry["trajectory"], entry["randomize"])
    ]
    meta["results"] = [*kept, entry]
    meta_path.write_text(json.dumps(meta, indent=1))


def _mean(v: list[float]) -> float | None:
    return float(np.mean(v)) if v else None


def _std(v: list[float]) -> float | None:
    return float(np.std(v, ddof=1)) if len(v) > 1 else None


def _fmt(v: float | None, digits: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def markdown(result: dict[str, Any]) -> str:
    """The comparison as a markdown table."""
    r = result["randomize"] or "nominal"
    head = (
        f"Cube, randomize={r}, seeds {result['seeds'][0]}-{result['seeds'][1]}; baseline pid-sqp min-delta: "
        f"RMSE {_fmt(result['baseline']['rmse_mm']['mean'])} mm, lost {result['baseline']['lost_trials']}\n\n"
        "| agent | training seeds | lost per seed (baseline) | RMSE on trials both finish, mm (baseline) | ratio | "
        "paired t-test p (pairs) | steps of the model (trained) | training wall time per seed (s) |\n|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for row in result["rows"]:
        rm = row["rmse_both_mm"]
        lines.append(
            f"| {row['agent']} | {row['training_seeds']} | {', '.join(map(str, row['lost']))} ({row['baseline_lost']}) | "
            f"{_fmt(rm['mean'])} +- {_fmt(rm['std'])} ({_fmt(row['baseline_rmse_both_mm'])}) | {_fmt(row['ratio'], 2)} | "
            f"{_fmt(row['paired_t_p'], 4)} ({row['pairs']}) | {', '.join(f'{a // 1000}k' for a in row['steps'])} "
            f"({', '.join(f'{b // 1000}k' for b in row['trained_steps'])}) | "
            f"{', '.join(_fmt(w, 0) for w in row['wall_s'])} |"
        )
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agents.report", description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+", type=Path)
    parser.add_argument("--randomize", default=None, help="default, wide, or omit for the nominal plant")
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument(
        "--record", action="store_true", help="record each model's per-trial results in its metadata (.json)"
    )
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    result = compare(args.models, args.randomize, args.trials, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(result, indent=1))
    if args.record:
        for path in args.models:
            record(path, result)
    text = markdown(result)
    (args.out / "results.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
