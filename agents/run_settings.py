"""The settings of one ``eddy-gym train`` run, checked, and what they resolve to with the config file.

:class:`RunSettings` holds what :func:`agents.train.train` is called with and refuses bad values
with one-line ``ValueError`` messages that name the value and what is allowed;
:meth:`RunSettings.resolve` reads the configuration file (rl-baselines3-zoo YAML, with the
overrides) into a :class:`RunPlan`, checking the settings against it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.algorithms import ALGORITHMS, default_policy, steps_per_iteration, whole_iterations
from agents.config import TrainConfig, apply_overrides, default_config, load_config
from agents.seeds import MAX_RUN_SEED, VALIDATION_SEED
from agents.training_env import ENV_IDS, ENV_SYSTEMS
from agents.validation import ValidationTrajectory, level_name
from eddy_gym.plant.randomization import RANDOMIZATION_LEVELS

__all__ = ["RunSettings", "RunPlan", "check_training_options"]


@dataclass(frozen=True)
class RunSettings:
    """One training run's settings (the arguments of :func:`agents.train.train`).

    :param algo: ``ppo``, ``sac``, ``td3``, ``tqc`` or ``recurrent-ppo``
    :param env_id: the env id (:data:`agents.training_env.ENV_IDS`)
    :param action: the action level (default: the config's ``env_wrapper``; the shipped config
        of ``algo`` and this level when ``config`` is None)
    :param timesteps: total env steps (default: the config's ``n_timesteps``)
    :param seed: the run seed, in [0, 100000) (:mod:`agents.seeds`)
    :param out: the run folder
    :param config: the configuration file (default: the shipped one of ``algo`` and ``action``)
    :param overrides: ``KEY=VALUE`` overrides of the configuration (YAML values, dotted keys)
    :param eval_every: env steps between validation evaluations (0: only at the end)
    :param eval_trials: validation trials per condition
    :param eval_randomize: randomization of the evaluations (default: the training env's)
    :param eval_also: more randomization levels to validate on at each evaluation (``"none"`` or
        None: the nominal plant)
    :param checkpoint_every: env steps between checkpoints (0: none)
    :param progress: show SB3's progress bar
    :param threads: torch threads
    :param imitation_steps: env steps of the imitation warm start (0: none)
    :param command: the command recorded in the metadata (default: the ``eddy_cli`` one)
    :param log: where progress lines go
    :param validation_trajectory: the trajectory of the validation trials: a name (``cube``,
        ``hold``, ``random``), the env's ``{"trajectory": ..., "trajectory_kwargs": {...}}`` or a
        :class:`~agents.validation.ValidationTrajectory` (default: the paper's cube)
    :param compare_baseline: evaluate the paper's controller on the validation trials first and show
        its scores beside the model's (with ``eval_also`` it is evaluated anyway, as the reference);
        a sweep's trials, whose lines nobody reads, skip it
    """

    algo: str
    env_id: str = "EddySphere-5coil-v0"
    action: str | None = None
    timesteps: int | None = None
    seed: int = 0
    out: str | Path = "runs/train"
    config: str | Path | None = None
    overrides: Sequence[str] = ()
    eval_every: int = 50_000
    eval_trials: int = 5
    eval_randomize: Any = None
    eval_also: Sequence[Any] = ()
    checkpoint_every: int = 100_000
    progress: bool = True
    threads: int = 1
    imitation_steps: int = 0
    command: list[str] | None = None
    log: Callable[[str], None] = field(default=print, compare=False, repr=False)
    validation_trajectory: Any = "cube"
    compare_baseline: bool = True

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algo!r}; choose one of {list(ALGORITHMS)}")
        if self.env_id not in ENV_IDS:
            raise ValueError(f"unknown env id {self.env_id!r}; choose one of {list(ENV_IDS)}")
        seed = self.seed
        if not _is_int(seed) or not 0 <= seed < MAX_RUN_SEED:
            raise ValueError(f"seed must be an integer in [0, {MAX_RUN_SEED}), got {seed!r}")
        _check_int("eval_every", self.eval_every, 0)
        _check_int("eval_trials", self.eval_trials, 1)
        _check_int("checkpoint_every", self.checkpoint_every, 0)
        _check_int("threads", self.threads, 1)
        for name in ("progress", "compare_baseline"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if not callable(self.log):
            raise ValueError(f"log must be a function of one string, got {self.log!r}")
        if isinstance(self.overrides, str) or isinstance(self.eval_also, str):
            raise ValueError("overrides and eval_also are lists: wrap a single entry in a list")
        object.__setattr__(self, "overrides", tuple(self.overrides))
        object.__setattr__(self, "eval_also", tuple(self.eval_also))
        object.__setattr__(self, "validation_trajectory", ValidationTrajectory.of(self.validation_trajectory))

    def config_path(self) -> Path:
        """The configuration file: the one given, or the shipped one of the algorithm and action level."""
        if self.config is not None:
            return Path(self.config)
        path = default_config(self.algo, self.action or "residual")
        if not path.is_file():
            raise ValueError(
                f"no shipped config for {self.algo} at the {self.action!r} level ({path.name}); give --config FILE"
            )
        return path

    def resolve(self) -> RunPlan:
        """Read the configuration file with the overrides, and check the settings against it."""
        from eddy_gym.calibration import load_system

        path = self.config_path()
        entry = apply_overrides(load_config(path, self.env_id), self.overrides)
        cfg = TrainConfig.parse(entry, self.env_id, self.algo, self.action, default_policy(self.algo))
        if self.timesteps is not None:
            cfg.n_timesteps = int(self.timesteps)
        if cfg.n_timesteps < 1:
            raise ValueError(f"timesteps must be >= 1, got {cfg.n_timesteps}")
        randomize = cfg.env_kwargs.get("randomize", False) if self.eval_randomize is None else self.eval_randomize
        also = check_training_options(self.algo, cfg, self.imitation_steps, self.eval_also, randomize)
        self.validation_trajectory.check(load_system(ENV_SYSTEMS[self.env_id]).workspace)
        return RunPlan(self, path, cfg, randomize, also)


@dataclass(frozen=True)
class RunPlan:
    """A run's settings resolved with its configuration file.

    :param settings: the settings
    :param config_path: the configuration file read
    :param cfg: the parsed configuration entry (with ``timesteps`` applied)
    :param randomize: the randomization of the validation trials
    :param also: the extra validation conditions (None: the nominal plant)
    """

    settings: RunSettings
    config_path: Path
    cfg: TrainConfig
    randomize: Any
    also: list[Any]

    @property
    def system(self) -> str:
        """The bundled system the env runs."""
        return ENV_SYSTEMS[self.settings.env_id]

    @property
    def steps_run(self) -> int:
        """The env steps the run will take: ``n_timesteps`` rounded up to whole iterations (:meth:`rounding`)."""
        return whole_iterations(self.cfg.n_timesteps, self.rounding[0])

    @property
    def rounding(self) -> tuple[int | None, str]:
        """The steps of one training iteration (SB3 stops only between them) and what they are."""
        return steps_per_iteration(self.settings.algo, self.cfg.n_envs, self.cfg.hyperparams)

    def describe_steps(self) -> str:
        """``300000 steps (303104: whole rollouts of 128 x 32 envs)``, or just the steps where none are added."""
        asked, run = self.cfg.n_timesteps, self.steps_run
        per, what = self.rounding
        if per is None:
            return f"{asked} steps or a little more ({what}: it stops at an episode's end)"
        if run == asked:
            return f"{asked} steps"
        return f"{asked} steps (rounded up to {run}: whole {self.rounding[1]})"

    def recorded_config(self, reference: Mapping[str, float | None]) -> dict[str, Any]:
        """What ``config.yml`` records: the command, the seed, the file, the overrides, the evaluations
        (with the paper's controller's ``reference`` RMSE where there are extra conditions) and the config."""
        s = self.settings
        trajectory = s.validation_trajectory
        evals: dict[str, Any] = {
            "every": s.eval_every, "trials": s.eval_trials, "randomize": self.randomize, "seed": VALIDATION_SEED,
            **({} if trajectory.is_default else trajectory.to_dict()),
        }  # fmt: skip
        if self.also:
            evals["also"] = [level_name(v) for v in self.also]
            evals["reference_rmse_mm"] = dict(reference)
        return {
            "command": s.command
            or [sys.executable, "-m", "eddy_cli", "train", "--algo", s.algo, "--seed", str(s.seed)],
            "seed": int(s.seed),
            "config_file": str(self.config_path),
            "overrides": list(s.overrides),
            "eval": evals,
            "imitation_steps": int(s.imitation_steps),
            **self.cfg.to_dict(),
        }


def check_training_options(
    algo: str, cfg: TrainConfig, imitation_steps: Any, eval_also: Iterable[Any], randomize: Any
) -> list[Any]:
    """Check the warm start and the extra validation conditions against the config (``ValueError``,
    one line); returns the extra conditions (None: the nominal plant)."""
    if not _is_int(imitation_steps) or imitation_steps < 0:
        raise ValueError(f"imitation steps must be an integer >= 0, got {imitation_steps!r}")
    if imitation_steps and algo != "ppo":
        raise ValueError(f"the imitation warm start fits a PPO actor-critic: use --algo ppo, got {algo}")
    if imitation_steps and cfg.level == "currents" and not cfg.options.ekf_estimate:
        raise ValueError("the currents level's teacher is the baseline controller: imitation needs ekf_estimate: true")
    also = [None if v in (None, False, "none") else v for v in eval_also]
    bad = [v for v in also if v is not None and v not in RANDOMIZATION_LEVELS]
    if bad:
        raise ValueError(f"eval_also {bad[0]!r}: choose among {['none', *RANDOMIZATION_LEVELS]}")
    names = [level_name(v) for v in also]
    if level_name(randomize) in names or len(set(names)) < len(names):
        raise ValueError(
            f"eval_also {names} repeats a validation condition (the evaluations already run {level_name(randomize)!r})"
        )
    return also


def _is_int(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, np.integer))


def _check_int(name: str, value: Any, low: int) -> None:
    if not _is_int(value) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
