"""The RL results table: trained models against the paper's controller on the same cube trials.

``python -m agents.report MODEL.zip ... --randomize wide --trials 10 --seed 1000 --out DIR``
evaluates ``pid-sqp min-delta`` (as shipped) and every model on the same evaluation seeds,
groups models that differ only in their training seed (``<algo>-<action>-<system>[-s<k>]``)
and writes ``DIR/results.json`` and a markdown table (``DIR/results.md``, also printed):

* lost trials per training seed, against the baseline's;
* RMSE (mm) on the trials that both the agent and the baseline finish: mean and std over the
  training seeds, the baseline's on the same trials, and a paired t-test (scipy) across trials
  (each trial's agent RMSE averaged over the training seeds that finish it);
* training steps and wall time from the models' metadata;
* for residual agents, the same against the controller they correct, run alone (its strategy
  observer and tuning, zero residual) on the same trials: what the learning adds.

Each model's per-trial results are also written into ``DIR/<model>.json`` so they can be
recorded in the shipped metadata (``results``).
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path
from typing import Any, cast

import numpy as np
from scipy import stats

from agents.trained_policy import load_policy
from baselines import PidSqpPolicy
from eddy_gym.evaluation import evaluate

__all__ = ["compare", "group_name", "markdown", "record", "record_entry", "main"]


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
            "action_level": meta["action_level"],
            "level_kwargs": meta["level_kwargs"],
        }
        groups[group_name(path)].append(path.stem)
    for name, members in groups.items():
        settings = {
            json.dumps([per_model[m]["action_level"], per_model[m]["level_kwargs"]], sort_keys=True) for m in members
        }
        if len(settings) > 1:
            raise ValueError(f"{name}: its training seeds differ in action level or settings; compare them apart")
    inner_runs: dict[tuple[str, str, str], list[float | None]] = {}
    inner_lost: dict[tuple[str, str, str], int] = {}
    rows = []
    for name, members in groups.items():
        row = {
            "agent": name,
            "training_seeds": len(members),
            **_against(members, per_model, base_rmse, trials),
            "baseline_lost": base["lost_trials"],
            "steps": [per_model[m]["steps"] for m in members],
            "trained_steps": [per_model[m]["trained_steps"] for m in members],
            "wall_s": [per_model[m]["wall_s"] for m in members],
        }
        kwargs = per_model[members[0]]["level_kwargs"]
        if per_model[members[0]]["action_level"] == "residual":
            # what the learning adds: the same agents against the controller they correct, alone
            key = (kwargs.get("strategy", "min-delta"), kwargs.get("observer", "paper"), kwargs.get("tuning", "paper"))
            if key not in inner_runs:
                inner = evaluate(
                    PidSqpPolicy(system, strategy=key[0], trajectory=trajectory, observer=key[1], tuning=key[2]),
                    system=system,
                    trajectory=trajectory,
                    trials=trials, seed=seed, env_kwargs=env_kwargs, policy_name="pid-sqp", strategy=key[0],
                    progress=progress, keep_telemetry=False,
                ).summary()  # fmt: skip
                inner_runs[key], inner_lost[key] = _per_trial(inner), inner["lost_trials"]
            row["underneath"] = {
                "strategy": key[0],
                "observer": key[1],
                "tuning": key[2],
                "controller_lost": inner_lost[key],
                "rmse_per_trial": inner_runs[key],
                **_against(members, per_model, inner_runs[key], trials),
            }
        rows.append(row)
    return {
        "trajectory": trajectory,
        "randomize": randomize,
        "seeds": [seed, seed + trials - 1],
        "baseline": {"rmse_mm": base["rmse_mm"], "lost_trials": base["lost_trials"], "rmse_per_trial": base_rmse},
        "rows": rows,
        "models": per_model,
    }


def _against(
    members: list[str], per_model: dict[str, dict[str, Any]], reference: list[float | None], trials: int
) -> dict[str, Any]:
    """One agent group against a reference controller's per-trial RMSE on the same trials.

    Lost trials per training seed; each seed's mean RMSE over the trials it and the reference both
    finish (mean and std over seeds) with the reference's over the same trials; a paired t-test
    with one pair per evaluation trial (the agents' mean over the seeds that finish it): reusing a
    reference trial once per training seed would overstate the evidence.
    """
    lost, means, ref_means = [], [], []
    per_trial: dict[int, list[float]] = defaultdict(list)
    for m in members:
        r = per_model[m]["rmse_per_trial"]
        lost.append(per_model[m]["summary"]["lost_trials"])
        both = [k for k in range(trials) if r[k] is not None and reference[k] is not None]
        if both:
            means.append(float(np.mean([r[k] for k in both])))
            ref_means.append(float(np.mean([cast(float, reference[k]) for k in both])))
        for k in both:
            per_trial[k].append(r[k])
    pairs_a = [float(np.mean(v)) for _, v in sorted(per_trial.items())]
    pairs_b = [cast(float, reference[k]) for k in sorted(per_trial)]  # per_trial has only trials in `both`
    p = float(stats.ttest_rel(pairs_a, pairs_b).pvalue) if len(pairs_a) >= 2 else None
    return {
        "lost": lost,
        "rmse_both_mm": {"mean": _mean(means), "std": _std(means)},
        "baseline_rmse_both_mm": _mean(ref_means),
        # means and ref_means grow together: neither is empty here, so neither _mean is None
        "ratio": None if not means else cast(float, _mean(means)) / cast(float, _mean(ref_means)),
        "paired_t_p": p,
        "pairs": len(pairs_a),
        "better_in": int(sum(a < b for a, b in zip(pairs_a, pairs_b))),
    }


def record(path: Path, result: dict[str, Any]) -> None:
    """Add (or replace) this condition's results in a model's metadata file: ``results``, a list."""
    mine = result["models"][path.stem]
    record_entry(
        path,
        {
            "trajectory": result["trajectory"],
            "randomize": result["randomize"],
            "seed": result["seeds"][0],
            "trials": result["seeds"][1] - result["seeds"][0] + 1,
            "rmse_mm": mine["summary"]["rmse_mm"],
            "lost_trials": mine["summary"]["lost_trials"],
            "rmse_per_trial": mine["rmse_per_trial"],
            "baseline_rmse_per_trial": result["baseline"]["rmse_per_trial"],
        },
    )


def record_entry(path: Path, entry: dict[str, Any]) -> None:
    """Add ``entry`` (one condition's results: ``trajectory``, ``randomize``, optional ``plant``,
    ``seed``, ``trials``, ``rmse_per_trial``, ...) to a model's metadata ``results``, replacing the
    entry of the same trajectory and plant condition."""
    meta_path = path.with_suffix(".json")
    meta = json.loads(meta_path.read_text())

    def key(r: dict[str, Any]) -> tuple[Any, ...]:
        return (r["trajectory"], r["randomize"], r.get("plant"))

    kept = [r for r in meta.get("results", []) if key(r) != key(entry)]
    meta["results"] = [*kept, entry]
    meta_path.write_text(json.dumps(meta, indent=1))


def _mean(v: list[float]) -> float | None:
    return float(np.mean(v)) if v else None


def _std(v: list[float]) -> float | None:
    return float(np.std(v, ddof=1)) if len(v) > 1 else None


def _fmt(v: float | None, digits: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _steps(values: list[int | None]) -> str:
    return ", ".join("?" if v is None else f"{v // 1000}k" for v in values)


def markdown(result: dict[str, Any]) -> str:
    """The comparison as markdown: every agent against the baseline; residual agents also against
    the controller they correct, alone."""
    r = result["randomize"] or "nominal"
    head = (
        f"Cube, randomize={r}, seeds {result['seeds'][0]}-{result['seeds'][1]}; baseline pid-sqp min-delta: "
        f"RMSE {_fmt(result['baseline']['rmse_mm']['mean'])} mm, lost {result['baseline']['lost_trials']}\n\n"
        "| agent | training seeds | lost per seed (baseline) | RMSE on trials both finish, mm (baseline) | ratio | "
        "paired t-test p (pairs, agent better in) | steps of the model (trained) | training wall time per seed (s) |\n"
        "|---|---|---|---|---|---|---|---|\n"
    )
    lines, under = [], []
    for row in result["rows"]:
        rm = row["rmse_both_mm"]
        lines.append(
            f"| {row['agent']} | {row['training_seeds']} | {', '.join(map(str, row['lost']))} ({row['baseline_lost']}) | "
            f"{_fmt(rm['mean'])} +- {_fmt(rm['std'])} ({_fmt(row['baseline_rmse_both_mm'])}) | {_fmt(row['ratio'], 2)} | "
            f"{_fmt(row['paired_t_p'], 4)} ({row['pairs']}, {row['better_in']}) | {_steps(row['steps'])} "
            f"({_steps(row['trained_steps'])}) | {', '.join(_fmt(w, 0) for w in row['wall_s'])} |"
        )
        u = row.get("underneath")
        if u:
            um = u["rmse_both_mm"]
            under.append(
                f"| {row['agent']} | pid-sqp {u['strategy']}, {u['observer']} observer"
                f"{', ' + u['tuning'] + ' tuning' if u.get('tuning', 'paper') != 'paper' else ''} | "
                f"{', '.join(map(str, u['lost']))} ({u['controller_lost']}) | {_fmt(um['mean'])} +- {_fmt(um['std'])} "
                f"({_fmt(u['baseline_rmse_both_mm'])}) | {_fmt(u['ratio'], 2)} | {_fmt(u['paired_t_p'], 4)} "
                f"({u['pairs']}, {u['better_in']}) |"
            )
    text = head + "\n".join(lines) + "\n"
    if under:
        text += (
            "\nResidual agents against the controller they correct, alone (zero residual), on the same trials:\n\n"
            "| agent | underneath | lost per seed (underneath) | RMSE on trials both finish, mm (underneath) | ratio | "
            "paired t-test p (pairs, agent better in) |\n|---|---|---|---|---|---|\n" + "\n".join(under) + "\n"
        )
    return text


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
