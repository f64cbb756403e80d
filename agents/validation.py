"""Validation during training: periodic evaluations of the model on held-out trials, the best model kept.

A :class:`Validator` evaluates the model being trained on its validation trajectory
(:class:`ValidationTrajectory`, by default the paper's cube) from seed ``VALIDATION_SEED`` on,
writes each evaluation as a row of ``DIR/evaluations.csv`` (steps, wall time, RMSE and lost
trials, and per extra condition its RMSE and lost trials) and keeps the best model so far as
``DIR/best.zip`` with ``DIR/best.json`` (:data:`SELECTION_RULE`; with extra conditions,
:data:`SELECTION_RULE_ALSO`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from agents.run_files import write_json, write_rows
from agents.seeds import VALIDATION_SEED
from agents.trained_policy import TrainedPolicy
from eddy_gym.tasks.trajectories import TRAJECTORIES, Trajectory, make_trajectory

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = [
    "SELECTION_RULE",
    "SELECTION_RULE_ALSO",
    "ValidationTrajectory",
    "Validator",
    "evaluate_model",
    "level_name",
    "baseline_scores",
    "reference_rmse",
    "rmse_ratio",
    "BASELINE_NAME",
    "format_mm",
    "format_return",
]

SELECTION_RULE = "the periodic validation evaluation with the fewest lost trials, then the lowest RMSE"
SELECTION_RULE_ALSO = (
    "the periodic validation evaluation with the fewest lost trials over all validation conditions, then the "
    "lowest mean over conditions of RMSE / the paper's controller's mean RMSE on the same validation seeds"
)
ENV_TRAJECTORY_KEYS = ("trajectory", "trajectory_kwargs")


def level_name(level: Any) -> str:
    """A randomization level's name in columns and logs (``none``: the nominal plant)."""
    return "none" if level in (None, False) else "default" if level is True else str(level)


def rmse_ratio(rmse: float | None, reference: float | None) -> float:
    """RMSE relative to the reference (mm / mm); against 1 mm where the reference has none."""
    return float("inf") if rmse is None else rmse / (reference or 1.0)


@dataclass(frozen=True)
class ValidationTrajectory:
    """The trajectory the validation trials run (the env's ``trajectory`` and ``trajectory_kwargs``).

    :param name: ``cube``, ``hold`` or ``random``
    :param options: the trajectory's own arguments (the env's ``trajectory_kwargs``, e.g. ``duration`` in s)
    """

    name: str = "cube"
    options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.name not in TRAJECTORIES:
            raise ValueError(f"validation trajectory {self.name!r}: choose one of {sorted(TRAJECTORIES)}")
        if not isinstance(self.options, Mapping) or not all(isinstance(k, str) for k in self.options):
            raise ValueError(f"validation trajectory_kwargs must map argument names to values, got {self.options!r}")
        object.__setattr__(self, "options", dict(self.options))

    @classmethod
    def of(cls, value: str | Mapping[str, Any] | ValidationTrajectory) -> ValidationTrajectory:
        """A trajectory name, the env's arguments (``{"trajectory": "hold", "trajectory_kwargs": {...}}``) or one."""
        if isinstance(value, ValidationTrajectory):
            return value
        if isinstance(value, str):
            return cls(value)
        if isinstance(value, Mapping):
            unknown = sorted(set(value) - set(ENV_TRAJECTORY_KEYS))
            if unknown:
                raise ValueError(f"validation trajectory {unknown[0]!r}: the keys are {list(ENV_TRAJECTORY_KEYS)}")
            return cls(value.get("trajectory", "cube"), value.get("trajectory_kwargs") or {})
        raise ValueError(
            f"validation trajectory must be a name {sorted(TRAJECTORIES)} or a mapping with keys "
            f"{list(ENV_TRAJECTORY_KEYS)}, got {value!r}"
        )

    @property
    def is_default(self) -> bool:
        """Whether it is the paper's cube as the env runs it by default."""
        return self.name == "cube" and not self.options

    def check(self, workspace: Any) -> None:
        """Build it once in a workspace (3 x 2, m): bad options are a one-line ``ValueError`` before training."""
        try:
            make_trajectory(self.name, workspace, rng=np.random.default_rng(0), **self.options)
        except TypeError as exc:
            raise ValueError(
                f"validation trajectory {self.name!r} does not take {sorted(self.options)}: {exc}"
            ) from None
        except ValueError as exc:
            raise ValueError(f"validation trajectory {self.name!r}: {exc}") from None

    def env_kwargs(self, randomize: Any) -> dict[str, Any]:
        """The evaluation env's arguments for one randomization level."""
        return {"randomize": randomize, **({"trajectory_kwargs": dict(self.options)} if self.options else {})}

    def planned(self, system: Any) -> str | Trajectory:
        """What a controller that plans ahead is given: the name, or the trajectory built with its options."""
        if not self.options or self.name == "random":
            return self.name
        from eddy_gym.calibration import load_system

        # a workspace of None is passed on as before (make_trajectory fails on it)
        return make_trajectory(self.name, cast("ArrayLike", load_system(system).workspace), **self.options)

    def to_dict(self) -> dict[str, Any]:
        """As the env's arguments (``trajectory``, and ``trajectory_kwargs`` where it has options)."""
        return {"trajectory": self.name, **({"trajectory_kwargs": dict(self.options)} if self.options else {})}


def evaluate_model(
    model: Any, meta: dict, trials: int, seed: int, randomize: Any, trajectory: str | ValidationTrajectory = "cube"
) -> dict[str, Any]:
    """Evaluation of a model (in memory) through :func:`eddy_gym.evaluation.evaluate`; its summary."""
    from agents.sb3_actor import Sb3Actor
    from eddy_gym.evaluation import evaluate

    path = ValidationTrajectory.of(trajectory)
    policy = TrainedPolicy(Sb3Actor.of_model(model, meta["algorithm"]), meta, trajectory=path.planned(meta["system"]))
    env_kwargs = path.env_kwargs(randomize)
    if meta["observation"].get("privileged"):  # a teacher: validated on an env that gives it the plant
        env_kwargs["privileged"] = True
    ev = evaluate(
        policy, system=meta["system"], trajectory=path.name, trials=trials, seed=seed,
        env_kwargs=env_kwargs, policy_name=policy.name, progress=False, keep_telemetry=False,
    )  # fmt: skip
    return ev.summary()


BASELINE_NAME = "the paper's controller (pid-sqp min-delta)"
"""What the validation compares every model with."""


def baseline_scores(
    system: str, levels: Sequence[Any], trials: int, trajectory: ValidationTrajectory | None = None
) -> dict[str, dict[str, Any]]:
    """The paper's controller (``pid-sqp min-delta``) on each condition's validation trials, by condition name.

    Each entry: ``rmse_mm``, the mean RMSE (mm) over the trials it finishes (where it finishes none,
    over its RMSE until each loss); ``lost`` (trials); ``return``, its mean episode return (the
    env's reward, every trial); ``trials``.
    """
    from baselines import PidSqpPolicy
    from eddy_gym.evaluation import evaluate

    path = trajectory or ValidationTrajectory()
    out: dict[str, dict[str, Any]] = {}
    for level in levels:
        summary = evaluate(
            PidSqpPolicy(system, trajectory=path.planned(system)), system=system, trajectory=path.name,
            trials=trials, seed=VALIDATION_SEED, env_kwargs=path.env_kwargs(level), policy_name="pid-sqp",
            progress=False, keep_telemetry=False,
        ).summary()  # fmt: skip
        # over the trials it finishes; only where it finishes none, by its RMSE until each loss
        finished = [t["rmse_mm"] for t in summary["trials"] if t["rmse_mm"] is not None]
        until = [t["rmse_until_lost_mm"] for t in summary["trials"] if t.get("rmse_until_lost_mm") is not None]
        known = finished or until
        out[level_name(level)] = {
            "rmse_mm": float(np.mean(known)) if known else None,
            "lost": int(summary["lost_trials"]),
            "return": summary["return"]["mean"],
            "trials": int(trials),
        }
    return out


def reference_rmse(
    system: str, levels: list[Any], trials: int, trajectory: ValidationTrajectory | None = None
) -> dict[str, float | None]:
    """The paper's controller's mean RMSE (mm) on each condition's validation trials (:func:`baseline_scores`)."""
    return {name: score["rmse_mm"] for name, score in baseline_scores(system, levels, trials, trajectory).items()}


class Validator:
    """Periodic validation of a model in training, the evaluations' CSV and the best model so far.

    :param model: the SB3 model being trained
    :param metadata: the model's metadata as of now (it carries the normalisation so far)
    :param run: the run folder
    :param trials: validation trials per condition (seeds ``VALIDATION_SEED`` onwards)
    :param randomize: the randomization of the validation trials
    :param also: more randomization levels validated on at each evaluation (None: the nominal plant)
    :param reference: the paper's controller's mean RMSE (mm) per condition (:func:`reference_rmse`;
        empty without ``also``)
    :param trajectory: the validation trajectory
    :param t0: the run's start (``time.perf_counter``), for the rows' wall time
    :param log: where each evaluation's line goes
    :param baseline: the paper's controller's scores per condition (:func:`baseline_scores`), printed
        beside the model's
    """

    def __init__(
        self,
        model: Any,
        metadata: Callable[[], dict[str, Any]],
        run: Path,
        trials: int,
        randomize: Any,
        also: Sequence[Any] = (),
        reference: Mapping[str, float | None] | None = None,
        trajectory: ValidationTrajectory | None = None,
        t0: float | None = None,
        log: Callable[[str], None] = print,
        baseline: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> None:
        self.model, self.metadata, self.run, self.trials = model, metadata, Path(run), int(trials)
        self.baseline = {name: dict(score) for name, score in (baseline or {}).items()}
        self.randomize, self.also, self.reference = randomize, list(also), dict(reference or {})
        self.trajectory = trajectory or ValidationTrajectory()
        self.t0 = time.perf_counter() if t0 is None else t0
        self.log = log
        self.rows: list[dict[str, Any]] = []
        """One per evaluation: the rows of ``evaluations.csv``."""
        self.last_summary: dict[str, Any] | None = None
        """The last evaluation's summary (the validation condition's)."""
        self._best: tuple[int, float] | None = None  # (lost, score) of the best evaluation so far

    def evaluate(self, steps: int) -> dict[str, Any]:
        """Evaluate the model after ``steps`` env steps: a row, the best model if it is the best; the summary."""
        meta = self.metadata()
        summary = self._evaluate(meta, self.randomize)
        row = {
            "steps": steps,
            "wall_s": round(time.perf_counter() - self.t0, 2),
            "rmse_mm": summary["rmse_mm"]["mean"],
            "rmse_std_mm": summary["rmse_mm"]["std"],
            "lost": summary["lost_trials"],
            "trials": self.trials,
            "return": summary["return"]["mean"],
        }
        lost, ratios = row["lost"], [rmse_ratio(row["rmse_mm"], self.reference.get(level_name(self.randomize)))]
        for level in self.also:
            extra = self._evaluate(meta, level)
            name = level_name(level)
            row[f"rmse_mm_{name}"], row[f"lost_{name}"] = extra["rmse_mm"]["mean"], extra["lost_trials"]
            row[f"return_{name}"] = extra["return"]["mean"]
            lost += extra["lost_trials"]
            ratios.append(rmse_ratio(extra["rmse_mm"]["mean"], self.reference[name]))
        if self.also:
            row["score"] = float(np.mean(ratios))
        self.rows.append(row)
        self.last_summary = summary
        self._keep_if_best(meta, row, lost)
        write_rows(self.run / "evaluations.csv", self.rows)
        self.log(self._line(row))
        return summary

    def final(self, steps: int) -> dict[str, Any]:
        """The summary of the evaluation after ``steps`` env steps (evaluating now unless the last one was)."""
        if self.rows and self.rows[-1]["steps"] == steps and self.last_summary is not None:
            return self.last_summary
        return self.evaluate(steps)

    def _evaluate(self, meta: dict[str, Any], randomize: Any) -> dict[str, Any]:
        return evaluate_model(self.model, meta, self.trials, VALIDATION_SEED, randomize, self.trajectory)

    def _keep_if_best(self, meta: dict[str, Any], row: dict[str, Any], lost: int) -> None:
        """Save the model as ``best.zip`` (with ``best.json``) if this evaluation beats the best so far."""
        rmse = float("inf") if row["rmse_mm"] is None else row["rmse_mm"]
        score = (lost, row["score"] if self.also else rmse)
        if self._best is not None and not score < self._best:
            return
        self._best = score
        self.model.save(self.run / "best.zip")
        selected = {"steps": row["steps"], "rmse_mm": row["rmse_mm"], "lost": row["lost"]}
        write_json(self.run / "best.json", {**meta, "selected_at": selected})

    def _line(self, row: dict[str, Any]) -> str:
        """``steps N [default]: cube RMSE .. mm, lost ../5, return ..`` with the baseline's beside it, per condition."""
        main = level_name(self.randomize)
        parts = [f"{self.trajectory.name} RMSE {format_mm(row['rmse_mm'])} mm, lost {row['lost']}/{self.trials}, "
                 f"return {format_return(row['return'])}{self._beside(main)}"]  # fmt: skip
        for v in self.also:
            name = level_name(v)
            parts.append(
                f"[{name}] {format_mm(row[f'rmse_mm_{name}'])} mm, lost {row[f'lost_{name}']}/{self.trials}, "
                f"return {format_return(row[f'return_{name}'])}{self._beside(name)}"
            )
        return f"steps {row['steps']} [{main}]: " + "; ".join(parts)

    def _beside(self, name: str) -> str:
        b = self.baseline.get(name)
        if b is None:
            return ""
        return f" (paper's controller: {format_mm(b['rmse_mm'])} mm, lost {b['lost']}/{b['trials']}, return {format_return(b['return'])})"

    def baseline_line(self) -> str:
        """The paper's controller's validation scores, one line naming each condition."""
        parts = [
            f"[{name}] {format_mm(b['rmse_mm'])} mm, lost {b['lost']}/{b['trials']}, return {format_return(b['return'])}"
            for name, b in self.baseline.items()
        ]
        return f"{BASELINE_NAME} on the {self.trials} validation {self.trajectory.name} trials: " + "; ".join(parts)

    def summary(self, final: dict[str, Any]) -> dict[str, Any]:
        """The ``validation`` block of the final model's metadata, for its evaluation ``final``."""
        block: dict[str, Any] = {
            "trajectory": self.trajectory.name,
            **({"trajectory_kwargs": dict(self.trajectory.options)} if self.trajectory.options else {}),
            "randomize": self.randomize,
            "seeds": [VALIDATION_SEED, VALIDATION_SEED + self.trials - 1],
            "rmse_mm": final["rmse_mm"],
            "lost_trials": final["lost_trials"],
            "return": final["return"]["mean"],
        }
        if self.baseline:
            block["baseline"] = {"policy": BASELINE_NAME, "conditions": self.baseline}
        if self.also:
            block["also"] = {
                level_name(v): {
                    "rmse_mm": self.rows[-1][f"rmse_mm_{level_name(v)}"],
                    "lost_trials": self.rows[-1][f"lost_{level_name(v)}"],
                    "return": self.rows[-1][f"return_{level_name(v)}"],
                }
                for v in self.also
            }
            block["reference_rmse_mm"] = self.reference
        return block

    def complete_best(self, final: dict[str, Any]) -> None:
        """Give ``best.json`` the run's training record and a ``selection`` block (what was chosen, by which
        rule, at which step), so the best model ships on its own like ``model.json`` (``final``)."""
        path = self.run / "best.json"
        if not path.is_file():
            return
        best = json.loads(path.read_text())
        sel = best["selected_at"]
        row = next(r for r in self.rows if r["steps"] == sel["steps"])
        validation = {
            **final["validation"],
            "rmse_mm": {"mean": row["rmse_mm"], "std": row["rmse_std_mm"]},
            "lost_trials": row["lost"],
        }
        if "also" in final["validation"]:  # the chosen evaluation's, not the final model's
            validation["also"] = {
                name: {"rmse_mm": row[f"rmse_mm_{name}"], "lost_trials": row[f"lost_{name}"]}
                for name in final["validation"]["also"]
            }
        best.update(
            {
                "training": final["training"],
                "validation": validation,
                "validation_final": final["validation"],
                "selection": {
                    "rule": SELECTION_RULE_ALSO if "score" in row else SELECTION_RULE,
                    "steps": sel["steps"],
                    "rmse_mm": sel["rmse_mm"],
                    "lost": sel["lost"],
                    **({"validation_row": row} if "score" in row else {}),
                },
            }
        )
        write_json(path, best)


def format_mm(value: float | None) -> str:
    """An RMSE (mm) to 3 decimals; ``n/a`` for None (every trial lost)."""
    return "n/a" if value is None else f"{value:.3f}"


def format_return(value: float | None) -> str:
    """An episode return to whole units with thousands separators; ``n/a`` for None."""
    return "n/a" if value is None else f"{value:,.0f}"
