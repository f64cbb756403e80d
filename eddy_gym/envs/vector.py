"""`EddySphereVectorEnv`: N environments stepped as one numpy batch (same code path as the single env)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.envs.simulation import EddySimulation

if TYPE_CHECKING:
    from eddy_gym.envs.rendering import Renderer

__all__ = ["EddySphereVectorEnv"]

_MODES = {m.value: m for m in AutoresetMode}


class EddySphereVectorEnv(VectorEnv):
    """Batched :class:`~eddy_gym.envs.EddySphereEnv`: one :class:`EddySimulation` with ``num_envs`` trials.

    Made by ``gymnasium.make_vec("EddySphere-5coil-v0", num_envs=256,
    vectorization_mode="vector_entry_point")``.  ``reset(seed=s)`` seeds trial i
    with ``s + i`` (a list seeds each), exactly as Gymnasium's ``SyncVectorEnv``
    does, so trial i reproduces a single env reset with that seed.

    :param num_envs: number of trials
    :param max_episode_steps: truncate after this many steps (default: the trajectory's length)
    :param autoreset_mode: ``AutoresetMode`` or its value: ``NextStep`` (default; a finished
        trial resets on the next ``step``, whose action it ignores), ``SameStep`` (it resets in
        the same step; the final observation and info are in ``info["final_obs"]`` and
        ``info["final_info"]``) or ``Disabled`` (a finished trial is held as it ended, not stepped, with
        reward 0 and no flags, until ``reset(options={"reset_mask": mask})``)
    :param kwargs: the single env's arguments
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(CONTROL_HZ), "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        system: str = "5coil",
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if isinstance(autoreset_mode, str):
            if autoreset_mode not in _MODES:
                raise ValueError(f"unknown autoreset_mode {autoreset_mode!r}; choose one of {sorted(_MODES)}")
            autoreset_mode = _MODES[autoreset_mode]
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; choose 'rgb_array' or None")
        self.sim = EddySimulation(system=system, n_envs=num_envs, **kwargs)
        self.num_envs = self.sim.n
        self.autoreset_mode = autoreset_mode
        self.metadata = {
            **self.metadata,
            "autoreset_mode": autoreset_mode,
            "render_fps": int(round(self.sim.control_hz)),
        }
        self.render_mode = render_mode
        if max_episode_steps is not None and int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps!r}")
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.layout = self.sim.layout
        self.system = self.sim.system
        n = self.sim.system.n_coils
        self.single_action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.single_observation_space = self.layout.space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._rngs = [seeding.np_random()[0] for _ in range(self.num_envs)]
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._ended = np.zeros(self.num_envs, dtype=bool)
        self._renderer: Renderer | None = None
        self._started = False

    @property
    def control_hz(self) -> float:
        """Control rate (Hz)."""
        return self.sim.control_hz

    def _seed(self, seed: int | list[int | None] | None) -> None:
        if seed is None:
            return
        seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed list must have {self.num_envs} entries, got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is not None:
                self._rngs[i] = seeding.np_random(s)[0]

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        self._seed(seed)
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        mask = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        res = self.sim.reset(mask, self._rngs, options)
        self._steps[mask] = 0
        self._autoreset[mask] = False
        self._ended[mask] = False
        self._started = True
        return res.obs, self._vector_info(self.sim.batch_info())

    def step(
        self, actions: NDArray[np.floating]
    ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        resetting = (
            self._autoreset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(self.num_envs, bool)
        )
        # without autoreset a finished trial stays as it ended until reset(options={"reset_mask": ...})
        held = self._ended if self.autoreset_mode == AutoresetMode.DISABLED else resetting
        res = self.sim.step(actions, self._rngs, active=~held)
        self._steps[~held] += 1
        terminated, truncated = res.terminated, res.truncated
        if self.max_episode_steps is not None:
            truncated = truncated | (~held & ~terminated & (self._steps >= self.max_episode_steps))
        obs, reward = res.obs, res.reward
        done = terminated | truncated
        if np.any(resetting):
            reset_res = self.sim.reset(resetting, self._rngs)
            obs = np.where(resetting[:, None], reset_res.obs, obs)
            reward = np.where(resetting, 0.0, reward)
            self._steps[resetting] = 0
        info = self._vector_info(self.sim.batch_info())
        if self.autoreset_mode == AutoresetMode.SAME_STEP and np.any(done):
            final_obs, final_info = obs, info
            reset_res = self.sim.reset(done, self._rngs)
            obs = np.where(done[:, None], reset_res.obs, obs)
            self._steps[done] = 0
            info = self._vector_info(self.sim.batch_info())
            info["final_obs"] = np.where(done[:, None], final_obs, 0.0).astype(np.float32)
            info["_final_obs"] = done.copy()
            info["final_info"] = final_info
            info["_final_info"] = done.copy()
        self._autoreset = done & (self.autoreset_mode == AutoresetMode.NEXT_STEP)
        self._ended |= done & (self.autoreset_mode == AutoresetMode.DISABLED)
        return obs, reward, terminated, truncated, info

    def _vector_info(self, info: dict[str, NDArray[Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        ones = np.ones(self.num_envs, dtype=bool)
        for key, value in info.items():
            out[key] = value
            out[f"_{key}"] = ones
        return out

    def render(self) -> NDArray[np.uint8] | None:  # type: ignore[override]  # one frame: trial 0
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from eddy_gym.envs.rendering import Renderer

            self._renderer = Renderer(self.sim, human=False)
        return self._renderer.draw(0)

    def close_extras(self, **kwargs: Any) -> None:
        # an env whose __init__ raised (bad arguments) is still closed by gymnasium's __del__
        renderer = getattr(self, "_renderer", None)
        if renderer is not None:
            renderer.close()
            self._renderer = None
