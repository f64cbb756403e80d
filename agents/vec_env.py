"""A Stable-Baselines3 ``VecEnv`` over the batched eddy env: N trials stepped as one numpy batch.

SB3's own ``DummyVecEnv`` steps N single envs one after another in Python;
this adapter steps :class:`eddy_gym.EddySphereVectorEnv` (the same physics,
one compiled call per update) and speaks SB3's protocol: auto-reset in the
same step, ``info["terminal_observation"]`` and ``info["TimeLimit.truncated"]``
for finished trials, seeds and options applied at the next ``reset()``.

``info_keys`` picks which of the env's ``info`` entries are copied into each
trial's info dict (none by default: building 256 dicts of arrays per step
costs more than the physics).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from numpy.typing import NDArray
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
    VecEnvWrapper,
)

import eddy_gym  # noqa: F401  (registers the env ids)
from agents.action_levels import ActionLevel, ObservationOptions

if TYPE_CHECKING:
    from eddy_gym.envs.vector import EddySphereVectorEnv

__all__ = ["EddyVecEnv", "LevelVecEnv"]


class EddyVecEnv(VecEnv):
    """SB3 ``VecEnv`` of ``num_envs`` trials of an eddy-gym env id.

    :param env_id: a registered eddy-gym id, e.g. ``"EddySphere-5coil-v0"``
    :param num_envs: number of trials
    :param info_keys: env ``info`` keys to copy into each trial's info dict
    :param env_kwargs: keyword arguments of the env (``trajectory``, ``randomize``, ...)
    """

    def __init__(
        self, env_id: str = "EddySphere-5coil-v0", num_envs: int = 8, info_keys: Iterable[str] = (), **env_kwargs: Any
    ) -> None:
        # an eddy-gym id's vector entry point is EddySphereVectorEnv, returned unwrapped by make_vec
        self.venv = cast(
            "EddySphereVectorEnv",
            gym.make_vec(
                env_id,
                num_envs=int(num_envs),
                vectorization_mode="vector_entry_point",
                autoreset_mode=AutoresetMode.SAME_STEP,
                **env_kwargs,
            ),
        )
        inner = self.venv.unwrapped
        self.layout = inner.layout
        self.system = inner.system
        self.control_hz = inner.control_hz
        self.render_mode = None
        self.info_keys = tuple(info_keys)
        unknown = sorted(set(self.info_keys) - set(_info_keys()))
        if unknown:
            raise ValueError(f"unknown info keys {unknown}; the env's info has {list(_info_keys())}")
        self.env_id = env_id
        self.reset_seeds: list[int | None] = []
        self._actions: NDArray[np.float32] | None = None
        super().__init__(inner.num_envs, inner.single_observation_space, inner.single_action_space)

    # ------------------------------------------------------------------ stepping
    def reset(self) -> NDArray[np.float32]:
        seeds = list(self._seeds)
        options = self._options[0] if self._options and all(o == self._options[0] for o in self._options) else None
        if options is None and any(self._options):
            raise ValueError("EddyVecEnv applies one options dict to every trial; got different options per trial")
        seeded = any(s is not None for s in seeds)
        if seeded:
            self.reset_seeds = seeds  # the trial seeds of the last seeded reset
        obs, info = self.venv.reset(seed=seeds if seeded else None, options=options or None)
        self.reset_infos = self._split(info)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_], list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        done = terminated | truncated
        infos = self._split(info.get("final_info", info) if done.any() else info)
        if done.any():
            final_obs = info["final_obs"]
            for i in np.nonzero(done)[0]:
                infos[i]["terminal_observation"] = final_obs[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, reward.astype(np.float32), done, infos

    def _split(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for key in self.info_keys:
            values = info[key]
            if isinstance(
                values, dict
            ):  # plant: arrays (N,) -> each trial's dict of floats, as the single env gives it
                for i in range(self.num_envs):
                    out[i][key] = {k: float(v[i]) for k, v in values.items()}
                continue
            for i in range(self.num_envs):
                out[i][key] = values[i]
        return out

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------ SB3's attribute plumbing
    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The batched env's attribute, once per requested trial (they share one simulation)."""
        value = getattr(self, attr_name) if attr_name in ("render_mode",) else getattr(self.venv.unwrapped, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"EddyVecEnv trials share one simulation: cannot set {attr_name!r} per trial")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kw: Any) -> list[Any]:
        method = getattr(self.venv.unwrapped, method_name)
        result = method(*method_args, **kw)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]


def _info_keys() -> tuple[str, ...]:
    from eddy_gym.envs.simulation import INFO_KEYS

    return INFO_KEYS


class LevelVecEnv(VecEnvWrapper):
    """An :class:`EddyVecEnv` seen through an action level: every trial's agent at once.

    The batched twin of :class:`agents.action_levels.LevelWrapper` (tested equal to a
    ``DummyVecEnv`` of wrapped single envs): the residual level's baseline runs as the
    compiled batched controller, one call per update for all trials.

    :param venv: the batched env
    :param level: ``currents``, ``force`` or ``residual``
    :param kwargs: the observation options (:data:`~agents.action_levels.OPTION_KEYS`, see
        :class:`~agents.action_levels.ObservationOptions`) and the level's settings (``force_scale``,
        ``residual_scale``, ``strategy``, ``trajectory``, ``observer``, ``tuning``)
    """

    venv: EddyVecEnv

    def __init__(self, venv: EddyVecEnv, level: str = "currents", **kwargs: Any) -> None:
        options, level_kwargs = ObservationOptions.split(kwargs)
        try:
            self.level = ActionLevel(
                level, venv.system, venv.control_hz, options, env_layout=venv.layout, **level_kwargs
            )
        except TypeError as exc:
            raise ValueError(f"the {level} level does not take {sorted(level_kwargs)}: {exc}") from None
        self.layout = self.level.layout
        super().__init__(venv, self.level.observation_space(), self.level.action_space())

    @property
    def system(self) -> Any:
        return self.venv.system

    @property
    def control_hz(self) -> float:
        return self.venv.control_hz

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        self.level.reset()
        return self.level.observe(obs, np.ones(self.num_envs, bool))

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(self.level.actions(actions))

    def step_wait(self) -> VecEnvStepReturn:
        obs, reward, done, infos = self.venv.step_wait()
        if done.any():
            rows = np.nonzero(done)[0]
            last = np.stack([infos[i]["terminal_observation"] for i in rows])
            for i, o in zip(rows, self.level.peek(last, rows)):
                infos[i]["terminal_observation"] = o
        return self.level.observe(obs, done), reward, done, infos
