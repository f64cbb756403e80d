"""Training configurations in the rl-baselines3-zoo YAML format, keyed by env id.

A file (e.g. ``agents/hyperparams/ppo-residual.yml``) maps env ids to the zoo's keys:
``n_envs``, ``n_timesteps``, ``policy``, ``normalize``, ``env_kwargs``, ``env_wrapper`` and
the algorithm's own arguments (``learning_rate`` may be ``lin_<value>``, a linear decay). The
action level is the ``env_wrapper`` entry (:mod:`agents.action_levels`), so ``rl_zoo3 train
--gym-packages eddy_gym -conf FILE`` trains on the same file. ``--set KEY=VALUE`` overrides one
entry (dotted keys reach into mappings: ``env_kwargs.randomize=wide``; values are YAML).
"""

from __future__ import annotations

import ast
import copy
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from agents.action_levels import ACTION_LEVELS, OPTION_KEYS, ObservationOptions
from agents.hyperparameter_checks import check_hyperparameters
from eddy_gym.calibration.safe_yaml import GuardedLoader

__all__ = ["CONFIG_DIR", "default_config", "load_config", "apply_overrides", "TrainConfig", "WRAPPERS"]

CONFIG_DIR = Path(__file__).resolve().parent / "hyperparams"
WRAPPERS = {
    "agents.action_levels.CurrentsAction": "currents",
    "agents.action_levels.ForceAction": "force",
    "agents.action_levels.ResidualAction": "residual",
    "agents.action_levels.LevelWrapper": None,  # its ``level`` argument says
}
_ZOO_ONLY = {
    "frame_stack": "use the action level's frame_stack option (env_wrapper), which trained models carry",
    "vec_env_wrapper": "eddy-gym train builds its own vector env",
    "callback": "eddy-gym train brings its own callbacks (evaluation, checkpoints)",
}


def default_config(algo: str, action: str) -> Path:
    """The shipped configuration file of an algorithm and action level."""
    return CONFIG_DIR / f"{algo}-{action}.yml"


def read_yaml(path: str | Path, what: str) -> Any:
    """A YAML file's content; ``ValueError`` naming ``what`` (``"config file"``) if missing, not text or invalid.

    Read as the calibration files are (:mod:`eddy_gym.calibration.safe_yaml`): ``3e-4`` is a float,
    as a user writes it, not YAML 1.1's string.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{what} {str(p)!r} does not exist")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{what} {str(p)!r} is not a text file (byte {exc.start} is not UTF-8); give a YAML file"
        ) from None
    try:
        return yaml.load(text, Loader=GuardedLoader)  # a guarded SafeLoader
    except yaml.YAMLError as exc:
        raise ValueError(f"{what} {str(p)!r} is not valid YAML: {str(exc).splitlines()[0]}") from None


def load_config(path: str | Path, env_id: str) -> dict[str, Any]:
    """The hyperparameters for ``env_id`` in a zoo-format YAML file (``ValueError`` if absent)."""
    p = Path(path)
    data = read_yaml(p, "config file")
    if not isinstance(data, dict):
        raise ValueError(f"config file {str(p)!r} must map env ids to hyperparameters")
    if env_id not in data:
        raise ValueError(f"config file {str(p)!r} has no entry for {env_id!r}; it has {sorted(data)}")
    entry = data[env_id]
    if not isinstance(entry, dict):
        raise ValueError(f"config file {str(p)!r}: the entry for {env_id!r} must be a mapping")
    return copy.deepcopy(entry)


def apply_overrides(hyperparams: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """A copy of ``hyperparams`` with ``KEY=VALUE`` overrides (YAML values, dotted keys)."""
    out = copy.deepcopy(hyperparams)
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        if not key or any(not part for part in key.split(".")):
            raise ValueError(f"--set expects KEY=VALUE with a non-empty key, got {item!r}")
        try:
            value = yaml.load(text, Loader=GuardedLoader)  # 3e-4 is a float here too
        except yaml.YAMLError:
            value = text
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise ValueError(f"--set {item!r}: {part!r} is not a mapping")
            node = child
        node[parts[-1]] = value
    return out


def _wrapper_entries(value: Any) -> list[tuple[str, dict[str, Any]]]:
    items = value if isinstance(value, list) else [value]
    out: list[tuple[str, dict[str, Any]]] = []
    for item in items:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1:
            name, kwargs = next(iter(item.items()))
            out.append((name, dict(kwargs or {})))
        else:
            raise ValueError(f"env_wrapper entries are a class name or {{name: kwargs}}, got {item!r}")
    return out


@dataclass
class TrainConfig:
    """One training run's settings, parsed from a zoo entry.

    :param level: the action level; :param level_kwargs: its settings; :param options: observation options
    :param hyperparams: the algorithm's own arguments (what is left of the entry)
    """

    env_id: str
    algo: str
    level: str
    level_kwargs: dict[str, Any]
    options: ObservationOptions
    n_envs: int
    n_timesteps: int
    policy: str
    normalize: dict[str, Any] | None
    env_kwargs: dict[str, Any]
    hyperparams: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def parse(cls, entry: Mapping[str, Any], env_id: str, algo: str, action: str | None, policy: str) -> TrainConfig:
        """Parse a zoo entry; ``action`` (if given) must agree with its ``env_wrapper``."""
        hp = copy.deepcopy(dict(entry))
        raw = copy.deepcopy(hp)
        for key, why in _ZOO_ONLY.items():
            if key in hp:
                raise ValueError(f"config key {key!r} is not supported by eddy-gym train: {why}")
        hp.pop("monitor_kwargs", None)
        level, level_kwargs, options = "currents", {}, {}
        wrappers = _wrapper_entries(hp.pop("env_wrapper")) if "env_wrapper" in hp else []
        ours = [(n, k) for n, k in wrappers if n in WRAPPERS]
        others = [n for n, _ in wrappers if n not in WRAPPERS]
        if others:
            raise ValueError(
                f"env_wrapper {others[0]!r} is not an eddy-gym action level; use one of {sorted(WRAPPERS)}"
            )
        if len(ours) > 1:
            raise ValueError(f"one action level per config, got {[n for n, _ in ours]}")
        if ours:
            name, kwargs = ours[0]
            level = WRAPPERS[name] or kwargs.pop("level", "currents")
            options = {k: kwargs.pop(k) for k in OPTION_KEYS if k in kwargs}
            level_kwargs = kwargs
        if action is not None and action != level:
            if ours:
                raise ValueError(f"--action {action!r} but the config's env_wrapper is the {level!r} level")
            level = action
        if level not in ACTION_LEVELS:
            raise ValueError(f"unknown action level {level!r}; choose one of {list(ACTION_LEVELS)}")
        normalize = hp.pop("normalize", False)
        if isinstance(normalize, str):
            try:
                normalize = ast.literal_eval(normalize)
            except (ValueError, SyntaxError):
                raise ValueError(f"normalize must be true/false or a mapping, got {normalize!r}") from None
        if normalize is True:
            normalize = {}
        elif normalize is False or normalize is None:
            normalize = None
        elif not isinstance(normalize, dict):
            raise ValueError(f"normalize must be true/false or a mapping, got {normalize!r}")
        env_kwargs = hp.pop("env_kwargs", {}) or {}
        if not isinstance(env_kwargs, dict):
            raise ValueError(f"env_kwargs must be a mapping, got {env_kwargs!r}")
        n_envs = _positive_int("n_envs", hp.pop("n_envs", 1))
        n_timesteps = _positive_int("n_timesteps", hp.pop("n_timesteps", 100_000))
        policy = hp.pop("policy", policy)
        noise_type, noise_std = hp.pop("noise_type", None), hp.pop("noise_std", None)
        if noise_type is not None:  # the zoo's exploration-noise keys (TD3, SAC, TQC)
            if noise_type not in ("normal", "ornstein-uhlenbeck"):
                raise ValueError(f"noise_type must be 'normal' or 'ornstein-uhlenbeck', got {noise_type!r}")
            try:
                std = float(noise_std if noise_std is not None else 0.1)
            except (TypeError, ValueError):
                raise ValueError(f"noise_std must be a number, got {noise_std!r}") from None
            if not std > 0:
                raise ValueError(f"noise_std must be > 0, got {noise_std!r}")
            hp["action_noise"] = {"type": noise_type, "std": std}
        if isinstance(hp.get("policy_kwargs"), str):
            raise ValueError("policy_kwargs must be a YAML mapping here (the zoo's string form is evaluated code)")
        check_hyperparameters(hp)
        return cls(
            env_id, algo, level, level_kwargs, ObservationOptions(**options), n_envs, n_timesteps, policy,
            normalize, env_kwargs, hp, raw,
        )  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """The merged configuration as written to the run folder."""
        return {
            "env_id": self.env_id,
            "algo": self.algo,
            "action_level": self.level,
            "level_kwargs": self.level_kwargs,
            "observation": self.options.to_dict(),
            "n_envs": self.n_envs,
            "n_timesteps": self.n_timesteps,
            "policy": self.policy,
            "normalize": self.normalize,
            "env_kwargs": self.env_kwargs,
            "hyperparams": self.hyperparams,
        }


def _positive_int(name: str, value: Any) -> int:
    try:
        v = int(float(value))
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive integer, got {value!r}") from None
    if v < 1 or v != float(value):
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return v
