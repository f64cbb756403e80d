"""``eddy-gym train``: train an SB3 agent at an action level on the batched env, validate it on the cube.

The run folder gets (``DIR``):

* ``config.yml``: the merged configuration, the command and the seed;
* ``model.zip`` and ``model.json`` (the metadata every eddy-gym model carries, with the
  observation normalisation and the final evaluation), ``vecnormalize.pkl`` (SB3's statistics);
* ``checkpoints/`` (model and normalisation every ``checkpoint_every`` steps), ``tb/`` (TensorBoard);
* ``evaluations.csv`` (steps, wall time, validation RMSE and lost trials of each periodic evaluation),
  ``episodes.csv`` (each training episode's return) and ``curve.png`` (both against steps);
* ``best.zip`` and ``best.json``: the best periodic evaluation's model (:mod:`agents.validation`).

Ctrl-C keeps what was learned: ``interrupted.zip`` with its ``interrupted.json`` (a loadable
model: ``load_policy``) and statistics, then the command exits 130.

The run's parts: its settings (:mod:`agents.run_settings`), env (:mod:`agents.training_env`),
model (:mod:`agents.model_factory`), validation (:mod:`agents.validation`, :mod:`agents.callbacks`)
and outputs (:mod:`agents.run_metadata`, :mod:`agents.run_files`, :mod:`agents.learning_curve`).
Seeds: :mod:`agents.seeds`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.algorithms import algorithm_class
from agents.learning_curve import plot_curve
from agents.model_factory import build_model
from agents.run_files import save_model, write_episodes, write_json
from agents.run_metadata import model_metadata, training_record
from agents.run_settings import RunPlan, RunSettings, check_training_options
from agents.seeds import IMITATION_TRIAL_OFFSET, TEST_SEED, TRAIN_SEED_BASE, VALIDATION_SEED, train_seed
from agents.training_env import ENV_IDS, ENV_SYSTEMS, build_env, find_level_env, normalizer_of, trial_seeds
from agents.validation import (
    BASELINE_NAME,
    SELECTION_RULE,
    SELECTION_RULE_ALSO,
    ValidationTrajectory,
    Validator,
    baseline_scores,
    evaluate_model,
    level_name,
    rmse_ratio,
)
from eddy_gym.policy import EnvSpec

__all__ = [
    "train",
    "TrainingRun",
    "RunSettings",
    "ValidationTrajectory",
    "TRAIN_SEED_BASE",
    "VALIDATION_SEED",
    "TEST_SEED",
    "build_env",
    "model_metadata",
    "level_name",
    "rmse_ratio",
    # offered here before the run's parts had modules of their own
    "IMITATION_TRIAL_OFFSET",
    "ENV_IDS",
    "ENV_SYSTEMS",
    "SELECTION_RULE",
    "SELECTION_RULE_ALSO",
    "check_training_options",
    "evaluate_model",
    "train_seed",
]


def train(
    algo: str,
    env_id: str = "EddySphere-5coil-v0",
    action: str | None = None,
    timesteps: int | None = None,
    seed: int = 0,
    out: str | Path = "runs/train",
    config: str | Path | None = None,
    overrides: Sequence[str] = (),
    eval_every: int = 50_000,
    eval_trials: int = 5,
    eval_randomize: Any = None,
    eval_also: Sequence[Any] = (),
    checkpoint_every: int = 100_000,
    progress: bool = True,
    threads: int = 1,
    imitation_steps: int = 0,
    command: list[str] | None = None,
    log: Callable[[str], None] = print,
    validation_trajectory: Any = "cube",
    compare_baseline: bool = True,
) -> dict[str, Any]:
    """Train one agent; returns its metadata (also written as ``DIR/model.json``).

    The arguments are those of :class:`~agents.run_settings.RunSettings`; bad ones are a one-line
    ``ValueError`` before any training.

    :param algo: ``ppo``, ``sac``, ``td3``, ``tqc`` or ``recurrent-ppo``
    :param action: the action level (default: the config's ``env_wrapper``; the shipped config
        of ``algo`` and this level when ``config`` is None)
    :param timesteps: total env steps (default: the config's ``n_timesteps``)
    :param eval_every: env steps between validation evaluations (0: only at the end)
    :param eval_randomize: randomization of the evaluations (default: the training env's)
    :param eval_also: more randomization levels to validate on at each evaluation (``"none"`` or
        None: the nominal plant). With any, the paper's controller is evaluated once on every
        condition's validation trials, and the model selection ranks by lost trials over all
        conditions, then by the mean over conditions of RMSE / the controller's RMSE there
    :param threads: torch threads (1: the fastest for these small networks on a CPU)
    :param imitation_steps: env steps of the imitation warm start from the baseline before training (0: none;
        :mod:`agents.imitation`); the warm-started model is evaluated (at step 0) and can be selected
    :param validation_trajectory: the trajectory of the validation trials (default: the paper's 109 s
        cube): a name, or the env's ``{"trajectory": "hold", "trajectory_kwargs": {"duration": 12.0}}``
    :param compare_baseline: evaluate the paper's controller on the validation trials first and print
        its scores beside the model's (``validation.baseline`` in the metadata)
    """
    settings = RunSettings(
        algo, env_id=env_id, action=action, timesteps=timesteps, seed=seed, out=out, config=config,
        overrides=overrides, eval_every=eval_every, eval_trials=eval_trials, eval_randomize=eval_randomize,
        eval_also=eval_also, checkpoint_every=checkpoint_every, progress=progress, threads=threads,
        imitation_steps=imitation_steps, command=command, log=log, validation_trajectory=validation_trajectory,
        compare_baseline=compare_baseline,
    )  # fmt: skip
    return TrainingRun(settings.resolve()).run()


class TrainingRun:
    """One training run of a resolved plan: the env, the model, its validation and its files.

    Builds the env and the untrained model and writes ``config.yml``; :meth:`run` trains (after the
    imitation warm start, if any), validates and writes the outputs.
    """

    def __init__(self, plan: RunPlan) -> None:
        s, cfg = plan.settings, plan.cfg
        self.plan, self.settings, self.cfg = plan, s, cfg
        algo_cls = algorithm_class(s.algo)  # before any work: a missing package is a one-line error
        import torch

        torch.set_num_threads(int(s.threads))
        self.folder = Path(s.out)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.condition = level_name(cfg.env_kwargs.get("randomize", False))
        """The training condition's name (its randomization level), in every progress line."""
        s.log(
            f"building the training env: {cfg.n_envs} trials of {s.env_id} [{self.condition}] at the {cfg.level} level "
            "(a first run also compiles the simulation and controller kernels: about a minute)"
        )
        self.env = build_env(cfg, s.seed)
        level_env = find_level_env(self.env)
        self.level = level_env.level
        self.spec = EnvSpec.from_parts(level_env.system.name, self.level.env_layout, level_env.control_hz)
        levels = [plan.randomize, *plan.also]
        names = ", ".join(level_name(v) for v in levels)
        self.baseline: dict[str, dict[str, Any]] = {}
        if s.compare_baseline or plan.also:
            s.log(f"evaluating {BASELINE_NAME} on the validation trials [{names}] ({s.eval_trials} per condition)")
            self.baseline = baseline_scores(plan.system, levels, s.eval_trials, s.validation_trajectory)
        self.reference: dict[str, float | None] = (
            {name: score["rmse_mm"] for name, score in self.baseline.items()} if plan.also else {}
        )
        self.recorded = plan.recorded_config(self.reference)
        (self.folder / "config.yml").write_text(yaml.safe_dump(self.recorded, sort_keys=False))
        self.model = build_model(algo_cls, cfg, self.env, s.seed, self.level.action_size, self.folder / "tb")
        self.history: list[tuple[int, float]] = []  # (env steps, training episode return)

    def metadata(self) -> dict[str, Any]:
        """The model's metadata as of now (with the normalisation statistics so far)."""
        return model_metadata(self.cfg, self.spec, self.level, normalizer_of(self.env))

    def run(self) -> dict[str, Any]:
        """Train, validate and write the outputs; the final model's metadata (``model.json``)."""
        s = self.settings
        # SB3 seeds the env with the run seed itself (trials s, s+1, ...): give the trials their own seeds
        self.env.seed(train_seed(s.seed))
        # learn() resets once more; this seeded reset stays so the shipped models' recorded commands
        # reproduce them (dropping it shifts every training episode by one draw)
        self.env.reset()
        t0 = time.perf_counter()  # the wall time counts the imitation warm start too
        warm_start = self._imitate(t0) if s.imitation_steps else None
        validator = Validator(
            self.model, self.metadata, self.folder, s.eval_trials, self.plan.randomize, self.plan.also,
            self.reference, s.validation_trajectory, t0, s.log, self.baseline,
        )  # fmt: skip
        if self.baseline:
            s.log(validator.baseline_line())
        if warm_start is not None:
            validator.evaluate(0)
        self._learn(validator)
        return self._finish(validator, time.perf_counter() - t0, warm_start)

    def _imitate(self, t0: float) -> dict[str, Any]:
        """The imitation warm start from the baseline (on trials of their own); its record."""
        from agents.imitation import imitate

        seed, condition = self.settings.seed, self.condition
        self.settings.log(
            f"imitation warm start [{condition}]: {self.settings.imitation_steps} steps of the baseline controller, "
            "then fitting the actor and critic to them"
        )
        self.env.seed(train_seed(seed) + IMITATION_TRIAL_OFFSET)
        result = imitate(
            self.model, self.env, self.level, int(self.settings.imitation_steps), np.random.default_rng(seed)
        )
        warm_start = {**result.to_dict(), "wall_s": round(time.perf_counter() - t0, 1)}
        self.settings.log(
            f"imitation warm start [{condition}]: {result.samples} samples, actor MSE {result.actor_mse_before:.4f} -> "
            f"{result.actor_mse_after:.4f}, teacher lost {result.teacher_episodes_lost} episodes"
        )
        self.env.seed(train_seed(seed))
        self.env.reset()
        return warm_start

    def _learn(self, validator: Validator) -> None:
        """Train with the periodic validation and the checkpoints; on Ctrl-C keep what was learned and re-raise."""
        from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback

        from agents.callbacks import PeriodicValidation, StepsRunProgressBar

        s, cfg = self.settings, self.cfg
        callbacks: list[BaseCallback] = [PeriodicValidation(validator, s.eval_every, self.history)]
        if s.checkpoint_every > 0:
            callbacks.append(
                CheckpointCallback(
                    max(s.checkpoint_every // cfg.n_envs, 1),
                    str(self.folder / "checkpoints"),
                    name_prefix="model",
                    save_vecnormalize=cfg.normalize is not None,
                )  # fmt: skip
            )
        s.log(
            f"training {s.algo} at the {cfg.level} level on {s.env_id} "
            f"[{self.condition}]: {self.plan.describe_steps()}, "
            f"{cfg.n_envs} envs, seed {s.seed} -> {self.folder}"
        )
        if s.progress:
            callbacks.append(StepsRunProgressBar(self.plan.steps_run))
        try:
            self.model.learn(cfg.n_timesteps, callback=CallbackList(callbacks), tb_log_name=s.algo)
        except KeyboardInterrupt:
            self._save("interrupted")
            note = {**self.metadata(), "interrupted_at": self.model.num_timesteps}
            write_json(self.folder / "interrupted.json", note)
            write_episodes(self.folder, self.history)
            self.env.close()
            raise

    def _save(self, name: str) -> None:
        """``name.zip`` and, where the env normalises, its statistics (``vecnormalize.pkl`` for the model)."""
        stats = "vecnormalize.pkl" if name == "model" else f"{name}-vecnormalize.pkl"
        normalized = self.cfg.normalize is not None
        save_model(self.model, self.env, self.folder / f"{name}.zip", self.folder / stats if normalized else None)

    def _finish(self, validator: Validator, wall_s: float, warm_start: dict[str, Any] | None) -> dict[str, Any]:
        """Save the model, validate it (unless the last evaluation was of it) and write the run's outputs."""
        self._save("model")
        steps = int(self.model.num_timesteps)
        final = validator.final(steps)
        meta = self.metadata()
        meta.update(
            {
                "training": training_record(self.recorded, steps, wall_s, trial_seeds(self.env), warm_start),
                "validation": validator.summary(final),
            }
        )
        write_json(self.folder / "model.json", meta)
        validator.complete_best(meta)
        plot_curve(self.folder, validator.rows, self.history, validator.trajectory.name)
        write_episodes(self.folder, self.history)
        self.env.close()
        return meta
