"""Action levels: what an agent's action means, as Gymnasium wrappers of the single env.

* ``currents``: the env as it is (normalised coil currents).
* :class:`ForceAction` (``force``): the agent asks for a force ``hover + force_scale * a``
  (N, ``a`` in [-1, 1]^3, ``hover`` the nominal weight straight up); the paper's SQP allocator
  turns it into currents at the measured position, closest to the last currents.
* :class:`ResidualAction` (``residual``): the paper's EKF + PID computes its force request from
  each observation; the agent adds a bounded correction ``residual_scale * a`` (N) and the
  allocator turns the sum into currents.  The observation carries the request as the extra
  field ``force_request`` (scale :data:`FORCE_FIELD_SCALE`), so the agent sees what it corrects.

With a zero action, ``residual`` is exactly the baseline controller (tested). Both wrappers keep
the env's episode, reward and ``info``; they expose ``layout``, so
:meth:`eddy_gym.policy.EnvSpec.of` gives the wrapped observation layout.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from baselines.allocation import ForceAllocator
from baselines.nominal import NominalModel
from baselines.policies import PidSqpController, PidSqpPolicy
from eddy_gym.policy import currents_to_actions

__all__ = ["ForceAction", "ResidualAction", "ACTION_LEVELS", "FORCE_FIELD_SCALE"]

ACTION_LEVELS = ("currents", "force", "residual")
FORCE_FIELD_SCALE = 1e-4
"""Scale of the ``force_request`` observation field (N): 100 uN reads as 1."""


def _check_scale(name: str, value: float) -> float:
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0 (N), got {value!r}")
    return float(value)


class ForceAction(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The agent commands a force; the allocator finds the currents.

    :param env: an eddy-gym single env (possibly wrapped)
    :param force_scale: the force (N) that action 1.0 adds to the hover force, per axis
    """

    def __init__(self, env: gym.Env, force_scale: float = 1e-4) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, force_scale=force_scale)
        gym.Wrapper.__init__(self, env)
        inner = env.unwrapped
        self.layout = inner.layout
        self.force_scale = _check_scale("force_scale", force_scale)
        self.model = NominalModel.paper(inner.system)
        self.allocator = ForceAllocator(inner.system, self.model.alpha)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._limit = inner.system.current_limit
        self._obs: NDArray[np.float32] | None = None
        self._currents = np.zeros(inner.system.n_coils)

    def reset(self, **kwargs: Any) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        self._currents = np.asarray(info["currents_commanded"], dtype=float).copy()
        return obs, info

    def step(self, action: NDArray[np.floating]) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        a = _checked_action(action, 3)
        d = self.layout.decode(self._obs)
        force = self.model.hover_force + self.force_scale * a
        result = self.allocator.solve(d["meas_pos"], force, reference=self._currents, initial=self._currents)
        self._currents = result.currents
        obs, reward, terminated, truncated, info = self.env.step(currents_to_actions(result.currents, self._limit))
        self._obs = obs
        return obs, reward, terminated, truncated, info


class ResidualAction(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The agent corrects the baseline's force request by a bounded residual.

    :param env: an eddy-gym single env (possibly wrapped)
    :param residual_scale: the correction (N) that action 1.0 adds, per axis
    :param strategy: the baseline's current reference (``min-delta``, ``min-power``, ``reference``)
    :param trajectory: the trajectory the baseline plans for (``reference`` needs one)
    """

    def __init__(
        self, env: gym.Env, residual_scale: float = 2e-5, strategy: str = "min-delta", trajectory: Any = "cube"
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, residual_scale=residual_scale, strategy=strategy, trajectory=trajectory
        )
        gym.Wrapper.__init__(self, env)
        inner = env.unwrapped
        self.residual_scale = _check_scale("residual_scale", residual_scale)
        self.baseline = PidSqpPolicy(
            inner.system, strategy, trajectory=trajectory, control_hz=inner.control_hz, compiled=False
        )
        self.layout = inner.layout.with_extras([("force_request", 3, FORCE_FIELD_SCALE)])
        self.observation_space = self.layout.space()
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._limit = inner.system.current_limit
        self._ctrl = PidSqpController(self.baseline)
        self._decoded: dict[str, NDArray[np.float64]] | None = None
        self._request = np.zeros(3)

    def _observe(self, obs: NDArray[np.float32], start: bool) -> NDArray[np.float32]:
        d = {k: v for k, v in self.env.unwrapped.layout.decode(obs).items()}
        if start:
            self._ctrl.reset(d)
        self._decoded = d
        self._request = self._ctrl.request(d)
        out = np.zeros(self.layout.size, dtype=np.float32)
        out[: obs.shape[0]] = obs
        return self.layout.fill_extras(out[None], {"force_request": self._request[None]})[0]

    def reset(self, **kwargs: Any) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return self._observe(obs, start=True), info

    def step(self, action: NDArray[np.floating]) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if self._decoded is None:
            raise RuntimeError("call reset() before step()")
        a = _checked_action(action, 3)
        currents = self._ctrl.allocate(self._decoded, self._request + self.residual_scale * a)
        obs, reward, terminated, truncated, info = self.env.step(currents_to_actions(currents, self._limit))
        return self._observe(obs, start=False), reward, terminated, truncated, info

    @property
    def force_request(self) -> NDArray[np.float64]:
        """The baseline's force request (N) for the current observation."""
        return self._request.copy()


def _checked_action(action: NDArray[np.floating], size: int) -> NDArray[np.float64]:
    a = np.asarray(action, dtype=float).reshape(-1)
    if a.shape != (size,):
        raise ValueError(f"action must have {size} entries (a force per axis in [-1, 1]), got shape {np.shape(action)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}; allowed: [-1, 1] (clipped)")
    return np.clip(a, -1.0, 1.0)
