"""``eddy-gym train``: train an SB3 agent at an action level on the batched env, evaluate it on the cube.

The run folder gets (``DIR``):

* ``config.yml``: the merged configuration, the command and the seed;
* ``model.zip`` and ``model.json`` (the metadata every eddy-gym model carries, with the
  observation normalisation and the final evaluation), ``vecnormalize.pkl`` (SB3's statistics);
* ``checkpoints/`` (model and normalisation every ``checkpoint_every`` steps), ``tb/`` (TensorBoard);
* ``evaluations.csv`` (steps, wall time, cube RMSE and lost trials of each periodic evaluation),
  ``episodes.csv`` (each training episode's return) and ``curve.png`` (both against steps).

Ctrl-C keeps what was learned: ``interrupted.zip`` with its ``interrupted.json`` (a loadable
model: ``load_policy``) and statistics, then the command exits 130.

Seeds: training trial ``k`` of run seed ``s`` draws from seed ``TRAIN_SEED_BASE + s * 10**4 + k``,
far from every evaluation seed: periodic evaluations use ``VALIDATION_SEED`` onwards, the
published results ``TEST_SEED`` onwards (the seeds the baseline's results use).
"""

from __future__ import annotations

import csv
import json
import shlex
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.action_levels import ActionLevel
from agents.algorithms import ALGORITHMS, algorithm_class, default_policy
from agents.config import TrainConfig, apply_overrides, default_config, load_config
from agents.trained_policy import METADATA_FORMAT, ObservationNormalizer, TrainedPolicy
from eddy_gym.envs.registration import ENV_IDS as REGISTERED_IDS
from eddy_gym.plant.randomization import RANDOMIZATION_LEVELS
from eddy_gym.policy import EnvSpec

__all__ = [
    "train",
    "TRAIN_SEED_BASE",
    "VALIDATION_SEED",
    "TEST_SEED",
    "build_env",
    "model_metadata",
    "level_name",
    "rmse_ratio",
]

TRAIN_SEED_BASE = 10**9
IMITATION_TRIAL_OFFSET = 5000
"""The imitation warm start's trials of run seed s start at ``train_seed(s) + IMITATION_TRIAL_OFFSET``."""
VALIDATION_SEED = 5000
TEST_SEED = 1000
ENV_SYSTEMS = REGISTERED_IDS
"""Env id -> the bundled system it runs."""
ENV_IDS = tuple(ENV_SYSTEMS)


def train_seed(seed: int) -> int:
    """The seed of training trial 0 of run seed ``seed`` (trial k: this + k)."""
    return TRAIN_SEED_BASE + int(seed) * 10**4


def _schedule(value: Any) -> Any:
    """The zoo's ``lin_<x>`` linear schedule, or the value."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress: progress * start
    return value


def build_env(cfg: TrainConfig, seed: int, n_envs: int | None = None) -> Any:
    """The training env: batched env -> action level -> monitor -> normalisation (if configured)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from agents.vec_env import EddyVecEnv, LevelVecEnv

    try:
        venv = EddyVecEnv(cfg.env_id, num_envs=n_envs or cfg.n_envs, **cfg.env_kwargs)
    except TypeError as exc:
        raise ValueError(f"env_kwargs {sorted(cfg.env_kwargs)}: {exc}") from None
    venv.seed(train_seed(seed))
    level = LevelVecEnv(venv, cfg.level, **cfg.options.to_dict(), **cfg.level_kwargs)
    env = VecMonitor(level)
    if cfg.normalize is not None:
        kwargs = {"gamma": cfg.hyperparams.get("gamma", 0.99), **cfg.normalize}
        try:
            env = VecNormalize(env, **kwargs)
        except TypeError as exc:
            raise ValueError(f"normalize {cfg.normalize}: {exc}") from None
    return env


def _normalizer(env: Any) -> ObservationNormalizer:
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(env, VecNormalize) and env.norm_obs:
        return ObservationNormalizer(
            np.asarray(env.obs_rms.mean, float).copy(), np.asarray(env.obs_rms.var, float).copy(),
            float(env.clip_obs), float(env.epsilon),
        )  # fmt: skip
    return ObservationNormalizer()


def model_metadata(cfg: TrainConfig, spec: EnvSpec, level: ActionLevel, normalizer: ObservationNormalizer) -> dict:
    """The metadata of a model trained with ``cfg`` (see :data:`agents.trained_policy.METADATA_KEYS`)."""
    return {
        "system": ENV_SYSTEMS[cfg.env_id],
        "format": METADATA_FORMAT,
        "algorithm": cfg.algo,
        "action_level": cfg.level,
        "level_kwargs": level.kwargs,
        "observation": cfg.options.to_dict(),
        "env_spec": spec.to_dict(),
        "normalization": normalizer.to_dict(),
        "env_id": cfg.env_id,
        "policy": cfg.policy,
    }


def check_training_options(
    algo: str, cfg: TrainConfig, imitation_steps: Any, eval_also: Sequence[Any], randomize: Any
) -> list[Any]:
    """Check the warm start and the extra validation conditions against the config (``ValueError``,
    one line); returns the extra conditions (None: the nominal plant)."""
    if isinstance(imitation_steps, bool) or not isinstance(imitation_steps, (int, np.integer)) or imitation_steps < 0:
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


def evaluate_model(
    model: Any, meta: dict, trials: int, seed: int, randomize: Any, trajectory: str = "cube"
) -> dict[str, Any]:
    """Cube evaluation of a model (in memory) through :func:`eddy_gym.evaluation.evaluate`; its summary."""
    from agents.sb3_actor import Sb3Actor
    from eddy_gym.evaluation import evaluate

    policy = TrainedPolicy(Sb3Actor.of_model(model, meta["algorithm"]), meta, trajectory=trajectory)
    ev = evaluate(
        policy, system=meta["system"], trajectory=trajectory, trials=trials, seed=seed,
        env_kwargs={"randomize": randomize}, policy_name=policy.name, progress=False, keep_telemetry=False,
    )  # fmt: skip
    return ev.summary()


def train(
    algo: str,
    env_id: str = "EddySphere-5coil-v0",
    action: str | None = None,
    timesteps: int | None = None,
    seed: int = 0,
    out: str | Path = "runs/train",
    config: str | Path | None = None,
    overrides: Iterable[str] = (),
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
) -> dict[str, Any]:
    """Train one agent; returns its metadata (also written as ``DIR/model.json``).

    :param algo: ``ppo``, ``sac``, ``td3``, ``tqc`` or ``recurrent-ppo``
    :param action: the action level (default: the config's ``env_wrapper``; the shipped config
        of ``algo`` and this level when ``config`` is None)
    :param timesteps: total env steps (default: the config's ``n_timesteps``)
    :param eval_every: env steps between cube evaluations (0: only at the end)
    :param eval_randomize: randomization of the evaluations (default: the training env's)
    :param eval_also: more randomization levels to validate on at each evaluation (``"none"`` or
        None: the nominal plant). With any, the paper's controller is evaluated once on every
        condition's validation trials, and the model selection ranks by lost trials over all
        conditions, then by the mean over conditions of RMSE / the controller's RMSE there
    :param threads: torch threads (1: the fastest for these small networks on a CPU)
    :param imitation_steps: env steps of the imitation warm start from the baseline before training (0: none;
        :mod:`agents.imitation`); the warm-started model is evaluated (at step 0) and can be selected
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {list(ALGORITHMS)}")
    if env_id not in ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; choose one of {list(ENV_IDS)}")
    if config is None:
        path = default_config(algo, action or "residual")
        if not path.is_file():
            raise ValueError(f"no shipped config for {algo} at the {action!r} level ({path.name}); give --config FILE")
    else:
        path = Path(config)
    entry = apply_overrides(load_config(path, env_id), overrides)
    cfg = TrainConfig.parse(entry, env_id, algo, action, default_policy(algo))
    if timesteps is not None:
        cfg.n_timesteps = int(timesteps)
    if cfg.n_timesteps < 1:
        raise ValueError(f"timesteps must be >= 1, got {cfg.n_timesteps}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 10**5:
        raise ValueError(f"seed must be an integer in [0, 100000), got {seed!r}")
    randomize = cfg.env_kwargs.get("randomize", False) if eval_randomize is None else eval_randomize
    also = check_training_options(algo, cfg, imitation_steps, eval_also, randomize)
    algo_cls = algorithm_class(algo)  # before any work: a missing package is a one-line error
    import torch

    torch.set_num_threads(int(threads))
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback

    run = Path(out)
    run.mkdir(parents=True, exist_ok=True)
    env = build_env(cfg, seed)
    level_env = _find_level_env(env)
    spec = EnvSpec.from_parts(level_env.system.name, level_env.level.env_layout, level_env.control_hz)
    merged = {
        "command": command or [sys.executable, "-m", "eddy_cli", "train", "--algo", algo, "--seed", str(seed)],
        "seed": int(seed),
        "config_file": str(path),
        "overrides": list(overrides),
        "eval": {"every": eval_every, "trials": eval_trials, "randomize": randomize, "seed": VALIDATION_SEED},
        "imitation_steps": int(imitation_steps),
        **cfg.to_dict(),
    }
    reference: dict[str, float | None] = {}
    if also:
        reference = _reference_rmse(ENV_SYSTEMS[env_id], [randomize, *also], eval_trials)
        merged["eval"]["also"] = [level_name(v) for v in also]
        merged["eval"]["reference_rmse_mm"] = reference
    (run / "config.yml").write_text(yaml.safe_dump(merged, sort_keys=False))
    hyper = {k: _schedule(v) for k, v in cfg.hyperparams.items()}
    if isinstance(hyper.get("action_noise"), dict):
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        spec_noise = hyper.pop("action_noise")
        size = level_env.level.action_size
        noise_cls = NormalActionNoise if spec_noise["type"] == "normal" else OrnsteinUhlenbeckActionNoise
        hyper["action_noise"] = noise_cls(np.zeros(size), spec_noise["std"] * np.ones(size))
    try:
        model = algo_cls(
            cfg.policy, env, seed=int(seed), device="cpu", verbose=0, tensorboard_log=str(run / "tb"), **hyper
        )
    except TypeError as exc:  # an unknown or misspelt hyperparameter
        env.close()
        raise ValueError(f"{algo} does not take these hyperparameters: {exc}") from None
    # SB3 seeds the env with the run seed itself (trials s, s+1, ...): give the trials their own seeds
    env.seed(train_seed(seed))
    # learn() resets once more; this seeded reset stays so the shipped models' recorded commands
    # reproduce them (dropping it shifts every training episode by one draw)
    env.reset()
    t0 = time.perf_counter()  # the wall time counts the imitation warm start too
    warm_start: dict[str, Any] | None = None
    if imitation_steps:
        from agents.imitation import imitate

        env.seed(train_seed(seed) + IMITATION_TRIAL_OFFSET)
        result = imitate(model, env, level_env.level, int(imitation_steps), np.random.default_rng(seed))
        warm_start = {**result.to_dict(), "wall_s": round(time.perf_counter() - t0, 1)}
        log(
            f"imitation warm start: {result.samples} samples, actor MSE {result.actor_mse_before:.4f} -> "
            f"{result.actor_mse_after:.4f}, teacher lost {result.teacher_episodes_lost} episodes"
        )
        env.seed(train_seed(seed))
        env.reset()
    rows: list[dict[str, Any]] = []
    history: list[tuple[int, float]] = []  # (env steps, training episode return)
    last_summary: list[dict[str, Any]] = []
    best: list[tuple[int, float]] = []  # (lost, score) of the best validation so far

    def run_eval(steps: int) -> dict[str, Any]:
        meta = model_metadata(cfg, spec, level_env.level, _normalizer(env))
        summary = evaluate_model(model, meta, eval_trials, VALIDATION_SEED, randomize)
        row = {
            "steps": steps,
            "wall_s": round(time.perf_counter() - t0, 2),
            "rmse_mm": summary["rmse_mm"]["mean"],
            "rmse_std_mm": summary["rmse_mm"]["std"],
            "lost": summary["lost_trials"],
            "trials": eval_trials,
        }
        lost, ratios = row["lost"], [rmse_ratio(row["rmse_mm"], reference.get(level_name(randomize)))]
        for level in also:
            extra = evaluate_model(model, meta, eval_trials, VALIDATION_SEED, level)
            name = level_name(level)
            row[f"rmse_mm_{name}"], row[f"lost_{name}"] = extra["rmse_mm"]["mean"], extra["lost_trials"]
            lost += extra["lost_trials"]
            ratios.append(rmse_ratio(extra["rmse_mm"]["mean"], reference[name]))
        if also:
            row["score"] = float(np.mean(ratios))
        rows.append(row)
        last_summary[:] = [summary]
        score = (lost, row["score"] if also else (float("inf") if row["rmse_mm"] is None else row["rmse_mm"]))
        if not best or score < best[0]:
            best[:] = [score]
            model.save(run / "best.zip")
            best_meta = {**meta, "selected_at": {"steps": steps, "rmse_mm": row["rmse_mm"], "lost": row["lost"]}}
            _write_json(run / "best.json", best_meta)
        _write_rows(run / "evaluations.csv", rows)
        more = "".join(
            f"; {level_name(v)}: {_mm(row[f'rmse_mm_{level_name(v)}'])} mm, lost {row[f'lost_{level_name(v)}']}"
            for v in also
        )
        log(f"steps {steps}: cube RMSE {_mm(row['rmse_mm'])} mm, lost {row['lost']}/{eval_trials}{more}")
        return summary

    class _Periodic(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_at = eval_every if eval_every > 0 else None

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                if "episode" in info:
                    history.append((int(self.num_timesteps), float(info["episode"]["r"])))
            if self.next_at is not None and self.num_timesteps >= self.next_at:
                while self.next_at <= self.num_timesteps:
                    self.next_at += eval_every
                summary = run_eval(self.num_timesteps)
                rmse = summary["rmse_mm"]["mean"]
                self.logger.record("eval/cube_rmse_mm", float("nan") if rmse is None else rmse)
                self.logger.record("eval/lost_trials", summary["lost_trials"])
            return True

    if warm_start is not None:
        run_eval(0)
    callbacks = [_Periodic()]
    if checkpoint_every > 0:
        callbacks.append(
            CheckpointCallback(
                max(checkpoint_every // cfg.n_envs, 1),
                str(run / "checkpoints"),
                name_prefix="model",
                save_vecnormalize=cfg.normalize is not None,
            )  # fmt: skip
        )
    log(
        f"training {algo} at the {cfg.level} level on {env_id}: {cfg.n_timesteps} steps, {cfg.n_envs} envs, "
        f"seed {seed} -> {run}"
    )
    try:
        model.learn(cfg.n_timesteps, callback=CallbackList(callbacks), progress_bar=progress, tb_log_name=algo)
    except KeyboardInterrupt:
        # keep what was learned: the model so far, its statistics and a note, then stop as asked
        model.save(run / "interrupted.zip")
        if cfg.normalize is not None:
            env.save(str(run / "interrupted-vecnormalize.pkl"))
        note = {**model_metadata(cfg, spec, level_env.level, _normalizer(env)), "interrupted_at": model.num_timesteps}
        _write_json(run / "interrupted.json", note)
        _write_episodes(run, history)
        env.close()
        raise
    wall = time.perf_counter() - t0
    model.save(run / "model.zip")
    if cfg.normalize is not None:
        env.save(str(run / "vecnormalize.pkl"))
    steps_done = int(model.num_timesteps)
    final = last_summary[0] if rows and rows[-1]["steps"] == steps_done else run_eval(steps_done)
    meta = model_metadata(cfg, spec, level_env.level, _normalizer(env))
    meta.update(
        {
            "training": {
                "command": shlex.join(merged["command"]),
                "seed": int(seed),
                "steps": int(model.num_timesteps),
                "wall_s": round(wall, 1),
                "n_envs": cfg.n_envs,
                "trial_seeds": _trial_seeds(env),
                "imitation": warm_start,
                "config": merged,
            },
            "validation": {
                "trajectory": "cube",
                "randomize": randomize,
                "seeds": [VALIDATION_SEED, VALIDATION_SEED + eval_trials - 1],
                "rmse_mm": final["rmse_mm"],
                "lost_trials": final["lost_trials"],
                **(
                    {
                        "also": {
                            level_name(v): {
                                "rmse_mm": rows[-1][f"rmse_mm_{level_name(v)}"],
                                "lost_trials": rows[-1][f"lost_{level_name(v)}"],
                            }
                            for v in also
                        },
                        "reference_rmse_mm": reference,
                    }
                    if also
                    else {}
                ),
            },
        }
    )
    _write_json(run / "model.json", meta)
    _complete_best(run, meta, rows)
    _curve(run, rows, history)
    _write_episodes(run, history)
    env.close()
    return meta


SELECTION_RULE = "the periodic validation evaluation with the fewest lost trials, then the lowest RMSE"
SELECTION_RULE_ALSO = (
    "the periodic validation evaluation with the fewest lost trials over all validation conditions, then the "
    "lowest mean over conditions of RMSE / the paper's controller's mean RMSE on the same validation seeds"
)


def level_name(level: Any) -> str:
    """A randomization level's name in columns and logs (``none``: the nominal plant)."""
    return "none" if level in (None, False) else "default" if level is True else str(level)


def rmse_ratio(rmse: float | None, reference: float | None) -> float:
    """RMSE relative to the reference (mm / mm); against 1 mm where the reference has none."""
    return float("inf") if rmse is None else rmse / (reference or 1.0)


def _reference_rmse(system: str, levels: list[Any], trials: int) -> dict[str, float | None]:
    """The paper's controller (``pid-sqp min-delta``) on each condition's validation trials: mean RMSE (mm)
    over the trials it finishes (where it finishes none, over its RMSE until each loss)."""
    from baselines import PidSqpPolicy
    from eddy_gym.evaluation import evaluate

    out: dict[str, float | None] = {}
    for level in levels:
        summary = evaluate(
            PidSqpPolicy(system), system=system, trajectory="cube", trials=trials, seed=VALIDATION_SEED,
            env_kwargs={"randomize": level}, policy_name="pid-sqp", progress=False, keep_telemetry=False,
        ).summary()  # fmt: skip
        # over the trials it finishes; only where it finishes none, by its RMSE until each loss
        finished = [t["rmse_mm"] for t in summary["trials"] if t["rmse_mm"] is not None]
        until = [t["rmse_until_lost_mm"] for t in summary["trials"] if t.get("rmse_until_lost_mm") is not None]
        known = finished or until
        out[level_name(level)] = float(np.mean(known)) if known else None
    return out


def _complete_best(run: Path, final: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    """Give ``best.json`` the run's training record and a ``selection`` block (what was chosen, by which
    rule, at which step), so the best model ships on its own like ``model.json``."""
    path = run / "best.json"
    if not path.is_file():
        return
    best = json.loads(path.read_text())
    sel = best["selected_at"]
    row = next(r for r in rows if r["steps"] == sel["steps"])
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
    _write_json(path, best)


def _trial_seeds(env: Any) -> list[int]:
    """The first and last trial seed of the training env's last seeded reset."""
    seeds = _find_level_env(env).venv.reset_seeds
    return [int(seeds[0]), int(seeds[-1])] if seeds else []


def _find_level_env(env: Any) -> Any:
    from agents.vec_env import LevelVecEnv

    obj = env
    while not isinstance(obj, LevelVecEnv):
        obj = obj.venv
    return obj


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    path.write_text(json.dumps(doc, indent=1, default=_json_default))


def _write_episodes(run: Path, history: list[tuple[int, float]]) -> None:
    """``episodes.csv``: each training episode's return, by the env step it ended at."""
    _write_rows(run / "episodes.csv", [{"steps": s, "return": r} for s, r in history], ["steps", "return"])


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _write_rows(path: Path, rows: list[dict[str, Any]], fields: list[str] | None = None) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields or list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _curve(run: Path, rows: list[dict[str, Any]], history: list[tuple[int, float]]) -> None:
    """``curve.png``: training episode return and the cube evaluations against env steps."""
    from eddy_gym.evaluation.figures import new_figure

    monitor = history
    fig = new_figure(figsize=(7.0, 5.0))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    if monitor:
        steps, returns = zip(*monitor)
        ax1.plot(steps, returns, ".", ms=2, alpha=0.4, label="episode")
        k = max(len(returns) // 20, 1)
        smooth = np.convolve(returns, np.ones(k) / k, mode="valid")
        ax1.plot(steps[k - 1 :], smooth, "-", label=f"mean of {k}")
        ax1.legend(loc="lower right")
    ax1.set_ylabel("training return")
    steps = [r["steps"] for r in rows]
    ax2.plot(steps, [np.nan if r["rmse_mm"] is None else r["rmse_mm"] for r in rows], "o-", label="RMSE (mm)")
    extra = [k for k in rows[0] if k.startswith("rmse_mm_")] if rows else []
    for key in extra:  # the --eval-also conditions
        values = [np.nan if r[key] is None else r[key] for r in rows]
        ax2.plot(steps, values, "s--", label=f"RMSE, {key[len('rmse_mm_') :]} (mm)")
    if extra:
        ax2.legend(loc="upper right")
    ax2.set_ylabel("cube RMSE (mm)")
    ax3 = ax2.twinx()
    ax3.step(steps, [r["lost"] for r in rows], "r--", where="post", label="lost")
    ax3.set_ylabel("lost trials", color="r")
    ax2.set_xlabel("env steps")
    fig.suptitle(run.name)
    fig.tight_layout()
    fig.savefig(run / "curve.png", dpi=110)
