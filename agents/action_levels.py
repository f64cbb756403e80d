"""Action levels: what an agent's action means, and what the agent observes.

An :class:`ActionLevel` turns a batch of env observations into the agent's observations and the
agent's actions into the env's (normalised currents). One class serves every place an agent runs:
the single-env wrappers below (Gymnasium, and ``env_wrapper`` entries of rl-baselines3-zoo
configs), the batched training env (:class:`agents.vec_env.LevelVecEnv`) and a trained model
run as a policy (:mod:`agents.trained_policy`, zip or ONNX), so training and deployment cannot
drift apart.

Levels (:data:`ACTION_LEVELS`):

* ``currents``: the agent's action is the env's (n normalised coil currents).
* ``force``: the agent asks for a force ``hover + force_scale * a`` (N, ``a`` in [-1, 1]^3,
  ``hover`` the nominal weight straight up); the paper's SQP allocator turns it into currents at
  the baseline EKF's position estimate (as the paper's controller allocates), closest to the
  last currents.
* ``residual``: the paper's EKF + PID computes its force request from each observation; the
  agent adds a bounded correction ``residual_scale * a`` (N) and the allocator turns the sum
  into currents by the baseline's strategy. The observation carries the request as the extra
  field ``force_request`` (scale :data:`FORCE_FIELD_SCALE`), so the agent sees what it corrects.
  A zero action is exactly the baseline controller (tested). ``observer="force-scale"`` runs
  the baseline with the EKF that also estimates the force gain s; the sum is then divided by s
  before allocation, as that controller does with its own request.

Observation options (:class:`ObservationOptions`), for partial observability: ``ekf_estimate``
adds the baseline EKF's position error to the reference and velocity estimate as extra fields
(``est_error``, ``est_vel``); ``error_integral`` adds the integral of ``est_error``
(``est_error_integral``, the PID's own integral state); ``frame_stack`` > 1 stacks the last k agent observations, oldest
first (the first observation of an episode fills the stack).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from baselines.nominal import NominalModel
from baselines.policies import OBSERVERS, PidSqpPolicy
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.observation import ERROR_SCALE, VELOCITY_SCALE, ObservationLayout

__all__ = [
    "ACTION_LEVELS",
    "FORCE_FIELD_SCALE",
    "INTEGRAL_FIELD_SCALE",
    "ObservationOptions",
    "ActionLevel",
    "make_level",
    "LevelWrapper",
    "CurrentsAction",
    "ForceAction",
    "ResidualAction",
]

ACTION_LEVELS = ("currents", "force", "residual")
FORCE_FIELD_SCALE = 1e-4
"""Scale of the ``force_request`` observation field (N): 100 uN reads as 1."""
INTEGRAL_FIELD_SCALE = 0.05
"""Scale of the ``est_error_integral`` field (m s), about the PID's clamp on its integral."""
MAX_FRAME_STACK = 64


@dataclass(frozen=True)
class ObservationOptions:
    """What the agent observes beyond the env's observation.

    :param ekf_estimate: add the baseline EKF's estimate (``est_error`` = reference - estimated
        position, and ``est_vel``, at the scales of ``pos_error`` and ``meas_vel``: 1 cm, 1 cm/s)
    :param frame_stack: number of consecutive agent observations stacked (1: none)
    :param include_time: keep the ``time`` field (time since the episode start); by default it
        reads 0, so a controller trained on short episodes does not meet unseen times on a long
        one (the 109 s cube after 30 s training paths)
    :param error_integral: add ``est_error_integral``, the integral over the episode of
        ``est_error`` (m s, scale :data:`INTEGRAL_FIELD_SCALE`), clamped as the baseline PID
        clamps its own: the memory that lets a memoryless policy cancel a constant force error
        (a sample heavier or lighter than nominal). Needs ``ekf_estimate``.
    """

    ekf_estimate: bool = False
    frame_stack: int = 1
    include_time: bool = False
    error_integral: bool = False

    def __post_init__(self) -> None:
        for name in ("ekf_estimate", "include_time", "error_integral"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.error_integral and not self.ekf_estimate:
            raise ValueError("error_integral integrates the EKF's est_error: it needs ekf_estimate=True")
        k = self.frame_stack
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_FRAME_STACK:
            raise ValueError(f"frame_stack must be an integer in [1, {MAX_FRAME_STACK}], got {k!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _check_scale(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number (N), got {value!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be finite and > 0 (N), got {value!r}")
    return v


class ActionLevel:
    """A batch of agents at one action level (rows are trials).

    :param level: ``currents``, ``force`` or ``residual``
    :param system: the coil system (name, path or :class:`CoilSystem`)
    :param control_hz: the env's control rate (Hz)
    :param options: observation options
    :param force_scale: ``force``: the force (N) that action 1.0 adds per axis
    :param residual_scale: ``residual``: the correction (N) that action 1.0 adds per axis
    :param strategy: ``residual``: the baseline's current reference
    :param trajectory: ``residual`` with ``strategy="reference"``: the trajectory to plan for
    :param observer: ``residual``: the baseline's observer (``"paper"`` or ``"force-scale"``, see
        :class:`~baselines.policies.PidSqpPolicy`)
    """

    def __init__(
        self,
        level: str,
        system: str | CoilSystem,
        control_hz: float,
        options: ObservationOptions | None = None,
        force_scale: float = 1e-4,
        residual_scale: float = 2e-5,
        strategy: str = "min-delta",
        trajectory: Any = "random",
        observer: str = "paper",
    ) -> None:
        if level not in ACTION_LEVELS:
            raise ValueError(f"unknown action level {level!r}; choose one of {list(ACTION_LEVELS)}")
        self.level = level
        self.system = load_system(system)
        self.control_hz = float(control_hz)
        self.options = options or ObservationOptions()
        self.env_layout = ObservationLayout.of(self.system)
        self.force_scale = _check_scale("force_scale", force_scale)
        self.residual_scale = _check_scale("residual_scale", residual_scale)
        self.strategy = strategy
        if observer not in OBSERVERS:
            raise ValueError(f"unknown observer {observer!r}; choose one of {list(OBSERVERS)}")
        if observer != "paper" and level != "residual":
            raise ValueError(f"observer={observer!r} is a residual-level setting; the {level} level takes 'paper'")
        self.observer = observer
        extras: list[tuple[str, int, float]] = []
        if level == "residual":
            extras.append(("force_request", 3, FORCE_FIELD_SCALE))
        if self.options.ekf_estimate:
            extras += [("est_error", 3, ERROR_SCALE), ("est_vel", 3, VELOCITY_SCALE)]
        if self.options.error_integral:
            extras.append(("est_error_integral", 3, INTEGRAL_FIELD_SCALE))
        self.layout = self.env_layout.with_extras(extras)
        """The layout of one frame of the agent's observation."""
        self.baseline: PidSqpPolicy | None = None
        if level != "currents" or self.options.ekf_estimate:
            # residual: its request and allocation; force: its allocator; ekf_estimate: its EKF
            self.baseline = PidSqpPolicy(
                self.system,
                strategy if level == "residual" else "min-delta",
                trajectory=trajectory if level == "residual" else None,
                control_hz=self.control_hz,
                observer=observer,
            )
        self.hover = NominalModel.paper(self.system).hover_force
        n = self.system.n_coils
        self.action_size = n if level == "currents" else 3
        self.observation_size = self.layout.size * self.options.frame_stack
        self._limit = self.system.current_limit
        self._frames = np.zeros((0, self.options.frame_stack, self.layout.size), np.float32)
        self._positions = np.zeros((0, 3))
        self._currents = np.zeros((0, n))
        self._teacher: NDArray[np.float32] | None = None

    @property
    def kwargs(self) -> dict[str, Any]:
        """The level's settings (JSON-ready, for model metadata)."""
        out: dict[str, Any] = {}
        if self.level == "force":
            out["force_scale"] = self.force_scale
        if self.level == "residual":
            out["residual_scale"] = self.residual_scale
            out["strategy"] = self.strategy
            if self.observer != "paper":  # older models, which lack the key, ran the paper's observer
                out["observer"] = self.observer
        return out

    def observation_space(self) -> spaces.Box:
        one = self.layout.space()
        k = self.options.frame_stack
        return spaces.Box(np.tile(one.low, k), np.tile(one.high, k), dtype=np.float32)

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self.action_size,), np.float32)

    def reset(self) -> None:
        """Forget every row (the next batch may have another size)."""
        self._frames = self._frames[:0]
        if self.baseline is not None:
            self.baseline.reset()

    # ------------------------------------------------------------------ observations
    def _frame(
        self, obs: NDArray[np.float32], request: NDArray[np.float64] | None, estimate: Any, integral: Any
    ) -> NDArray:
        out = np.zeros((len(obs), self.layout.size), dtype=np.float32)
        out[:, : obs.shape[1]] = obs
        if not self.options.include_time:
            out[:, self.layout.slices["time"]] = 0.0
        extras: dict[str, NDArray[np.float64]] = {}
        if request is not None:
            extras["force_request"] = request
        if estimate is not None:
            ref = self.env_layout.decode(obs)["ref_pos"]
            extras["est_error"] = ref - estimate[:, :3]
            extras["est_vel"] = estimate[:, 3:6]
        if integral is not None:
            extras["est_error_integral"] = -integral  # the PID integrates estimate - reference
        return self.layout.fill_extras(out, extras) if extras else out

    def _baseline_outputs(
        self, request: NDArray[np.float64], state: NDArray[np.float64], integral: NDArray[np.float64]
    ) -> tuple[Any, Any, Any]:
        return (
            request if self.level == "residual" else None,
            state if self.options.ekf_estimate else None,
            integral if self.options.error_integral else None,
        )

    def observe(self, obs: NDArray[np.floating], starts: NDArray[np.bool_]) -> NDArray[np.float32]:
        """The agents' observations (N, observation_size) for env observations ``obs`` (N, D).

        Rows in ``starts`` begin an episode. Updates each row's state (the baseline's EKF, the
        frame stack, the force level's position and warm start).
        """
        obs = np.asarray(obs, dtype=np.float32)
        starts = np.asarray(starts, dtype=bool).reshape(-1)
        n = len(obs)
        if n != len(self._frames):
            if len(self._frames) and not starts.all():
                raise ValueError(f"batch of {n} observations, but the action level holds {len(self._frames)} rows")
            self._frames = np.zeros((n, self.options.frame_stack, self.layout.size), np.float32)
            self._currents = np.zeros((n, self.system.n_coils))
            starts = np.ones(n, bool)
        outputs: tuple[Any, Any, Any] = (None, None, None)
        self._teacher = None
        if self.baseline is not None:
            request = self.baseline.request(obs, episode_start=starts)
            outputs = self._baseline_outputs(request, self.baseline.state_estimate(), self.baseline.error_integral())
        frame = self._frame(obs, *outputs)
        self._push(self._frames, frame, starts)
        if self.level == "force":
            decoded = self.env_layout.decode(obs)
            assert self.baseline is not None
            # the estimate, not the measurement: it is a frame younger and filtered (measured: 1.5x the RMSE)
            self._positions = self.baseline.state_estimate()[:, :3]
            self._currents[starts] = decoded["currents"][starts]
        return self._frames.reshape(n, -1).copy()

    @staticmethod
    def _push(frames: NDArray[np.float32], frame: NDArray[np.float32], starts: NDArray[np.bool_]) -> None:
        if frames.shape[1] > 1:
            frames[:, :-1] = frames[:, 1:]
        frames[:, -1] = frame
        if starts.any():
            frames[starts] = frame[starts, None, :]

    def peek(self, obs: NDArray[np.floating], rows: NDArray[np.int64]) -> NDArray[np.float32]:
        """The agent observations of rows ``rows`` for ``obs`` (len(rows), D), changing no state.

        For the last observation of a finished episode (SB3's ``terminal_observation``).
        """
        obs = np.asarray(obs, dtype=np.float32).reshape(len(rows), -1)
        outputs: tuple[Any, Any, Any] = (None, None, None)
        if self.baseline is not None:
            outputs = self._baseline_outputs(*self.baseline.peek_request(obs, rows))
        frame = self._frame(obs, *outputs)
        frames = self._frames[rows].copy()
        self._push(frames, frame, np.zeros(len(rows), bool))
        return frames.reshape(len(rows), -1)

    def teacher_actions(self) -> NDArray[np.float32]:
        """The baseline's own choice as this level's action (N, action_size), after :meth:`observe`.

        ``force``: the PID's force request as ``(request - hover) / force_scale``, clipped to
        [-1, 1]; ``residual``: the zero correction; ``currents`` (with ``ekf_estimate``, which runs
        the baseline): the currents its allocator finds for the request, normalised. The first call
        after an observation computes them (at the currents level that advances the baseline's
        allocation state, as its own step would); later calls return the same.
        """
        if self._teacher is not None:
            return self._teacher
        if self.baseline is None:
            raise ValueError("the currents level's teacher is the baseline controller: it needs ekf_estimate=True")
        n = len(self._frames)
        if self.level == "residual":
            teacher = np.zeros((n, 3), np.float32)
        elif self.level == "currents":
            teacher = self.baseline.allocate(np.zeros((n, 3)))
        else:
            a = (self.baseline.desired_force() - self.hover) / self.force_scale
            teacher = np.clip(a, -1.0, 1.0).astype(np.float32)
        self._teacher = teacher
        return teacher

    # ------------------------------------------------------------------ actions
    def actions(self, action: NDArray[np.floating]) -> NDArray[np.float32]:
        """The env actions (N, n) for the agents' actions (N, action_size), after :meth:`observe`."""
        n = len(self._frames)
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (n, self.action_size):
            a = a.reshape(-1)
            if a.size != n * self.action_size:
                raise ValueError(
                    f"action must have {self.action_size} entries per trial ({self.level} level), got shape "
                    f"{np.shape(action)} for {n} trials"
                )
            a = a.reshape(n, self.action_size)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}; allowed: [-1, 1] (clipped)")
        a = np.clip(a, -1.0, 1.0)
        if self.level == "currents":
            return a.astype(np.float32)
        if self.level == "residual":
            assert self.baseline is not None
            return self.baseline.allocate(self.residual_scale * a)
        assert self.baseline is not None
        self.baseline.allocate_at(self._positions, self.hover + self.force_scale * a, self._currents)
        return np.clip(self._currents / self._limit, -1.0, 1.0).astype(np.float32)


def make_level(level: str, env: Any, options: ObservationOptions | dict[str, Any] | None = None, **kwargs: Any):
    """The :class:`ActionLevel` for an eddy-gym env (single, vector, or wrapped)."""
    inner = env.unwrapped
    if isinstance(options, dict):
        options = ObservationOptions(**options)
    return ActionLevel(level, inner.system, inner.control_hz, options, **kwargs)


class LevelWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """A single eddy-gym env seen through an action level (Gymnasium wrapper).

    Keeps the env's episode, reward and ``info``; exposes ``layout`` (the agent's one-frame
    layout) so :meth:`eddy_gym.policy.EnvSpec.of` reads it.

    :param env: an eddy-gym single env (possibly wrapped)
    :param level: ``currents``, ``force`` or ``residual``
    :param ekf_estimate, frame_stack, include_time, error_integral: :class:`ObservationOptions`
    :param level_kwargs: the level's settings (``force_scale``, ``residual_scale``, ``strategy``, ``trajectory``,
        ``observer``)
    """

    def __init__(
        self,
        env: gym.Env,
        level: str = "currents",
        ekf_estimate: bool = False,
        frame_stack: int = 1,
        include_time: bool = False,
        error_integral: bool = False,
        **level_kwargs: Any,
    ) -> None:
        if not hasattr(self, "_saved_kwargs"):  # the subclasses record their own arguments
            gym.utils.RecordConstructorArgs.__init__(
                self, level=level, ekf_estimate=ekf_estimate, frame_stack=frame_stack, include_time=include_time,
                error_integral=error_integral, **level_kwargs,
            )  # fmt: skip
        gym.Wrapper.__init__(self, env)
        options = ObservationOptions(ekf_estimate, frame_stack, include_time, error_integral)
        self.level = make_level(level, env, options, **level_kwargs)
        self.layout = self.level.layout
        self.observation_space = self.level.observation_space()
        self.action_space = self.level.action_space()
        self._started = False

    def reset(self, **kwargs: Any) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._started = True
        return self.level.observe(obs[None], np.ones(1, bool))[0], info

    def step(self, action: NDArray[np.floating]) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action)
        if a.size != self.level.action_size:
            raise ValueError(
                f"action must have {self.level.action_size} entries ({self.level.level} level), got shape {a.shape}"
            )
        env_action = self.level.actions(a.reshape(1, -1))[0]
        obs, reward, terminated, truncated, info = self.env.step(env_action)
        return self.level.observe(obs[None], np.zeros(1, bool))[0], reward, terminated, truncated, info

    @property
    def force_request(self) -> NDArray[np.float64]:
        """The baseline's force request (N) for the current observation (``residual`` level)."""
        if self.level.baseline is None or self.level.level != "residual":
            raise AttributeError("only the residual level has a force request")
        return self.level.baseline.desired_force()[0]


class CurrentsAction(LevelWrapper):
    """The ``currents`` level (the env's own action), for its observation options."""

    def __init__(
        self,
        env: gym.Env,
        ekf_estimate: bool = False,
        frame_stack: int = 1,
        include_time: bool = False,
        error_integral: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, ekf_estimate=ekf_estimate, frame_stack=frame_stack, include_time=include_time,
            error_integral=error_integral,
        )  # fmt: skip
        super().__init__(env, "currents", ekf_estimate, frame_stack, include_time, error_integral)


class ForceAction(LevelWrapper):
    """The ``force`` level: the agent commands a force; the allocator finds the currents.

    :param force_scale: the force (N) that action 1.0 adds to the hover force, per axis
    """

    def __init__(
        self,
        env: gym.Env,
        force_scale: float = 1e-4,
        ekf_estimate: bool = False,
        frame_stack: int = 1,
        include_time: bool = False,
        error_integral: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, force_scale=force_scale, ekf_estimate=ekf_estimate, frame_stack=frame_stack,
            include_time=include_time, error_integral=error_integral,
        )  # fmt: skip
        super().__init__(env, "force", ekf_estimate, frame_stack, include_time, error_integral, force_scale=force_scale)


class ResidualAction(LevelWrapper):
    """The ``residual`` level: the agent corrects the baseline's force request by a bounded residual.

    :param residual_scale: the correction (N) that action 1.0 adds, per axis
    :param strategy: the baseline's current reference (``min-delta``, ``min-power``, ``reference``)
    :param trajectory: the trajectory the baseline plans for (``reference`` needs one)
    :param observer: the baseline's observer: ``"paper"`` (its 6-state EKF) or ``"force-scale"``
        (the EKF that also estimates the force gain)
    """

    def __init__(
        self,
        env: gym.Env,
        residual_scale: float = 2e-5,
        strategy: str = "min-delta",
        trajectory: Any = "random",
        observer: str = "paper",
        ekf_estimate: bool = False,
        frame_stack: int = 1,
        include_time: bool = False,
        error_integral: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, residual_scale=residual_scale, strategy=strategy, trajectory=trajectory, observer=observer,
            ekf_estimate=ekf_estimate, frame_stack=frame_stack, include_time=include_time,
            error_integral=error_integral,
        )  # fmt: skip
        super().__init__(
            env, "residual", ekf_estimate, frame_stack, include_time, error_integral, residual_scale=residual_scale,
            strategy=strategy, trajectory=trajectory, observer=observer,
        )  # fmt: skip
