"""Action levels: what an agent's action means, and what the agent observes.

An :class:`ActionLevel` turns a batch of env observations into the agent's observations and the
agent's actions into the env's (normalised currents). One class serves every place an agent runs:
the single-env wrappers below (Gymnasium, and ``env_wrapper`` entries of rl-baselines3-zoo
configs), the batched training env (:class:`agents.vec_env.LevelVecEnv`) and a trained model
run as a policy (:mod:`agents.trained_policy`, zip or ONNX), so training and deployment cannot
drift apart.

Levels (:data:`ACTION_LEVELS`):

* ``currents``: the agent's action is the env's (n normalised coil currents).
* ``force``: the agent asks for a force ``hover + newtons_per_action * a`` (N, ``a`` in [-1, 1]^3,
  ``hover`` the nominal weight straight up; its setting, the ``level_kwargs`` key ``force_scale``,
  is the newtons per action unit, not the plant's force gain of the same name); the paper's SQP allocator turns it into currents at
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
(``est_error_integral``, the PID's own integral state); ``observer_gain`` adds the force-scale
observer's estimate of the force gain and its standard deviation (``est_force_scale``,
``est_force_scale_std``: what that observer has learnt about the trial, on a rig too);
``privileged`` reads the env's true plant parameters (an env made with ``privileged=True``:
:mod:`eddy_gym.envs.plant_info`), for teachers in training: such a model runs only in simulation;
``frame_stack`` > 1 stacks the last k agent observations, oldest first (the first observation of
an episode fills the stack).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from baselines.nominal import NominalModel
from baselines.policies import OBSERVERS, TUNING_NAMES, PidSqpPolicy
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.envs.plant_info import observation_fields
from eddy_gym.observation import ERROR_SCALE, VELOCITY_SCALE, ObservationLayout
from eddy_gym.policy import privileged_fields
from eddy_gym.renamed import RenamedAttribute

__all__ = [
    "ACTION_LEVELS",
    "FORCE_FIELD_SCALE",
    "INTEGRAL_FIELD_SCALE",
    "ObservationOptions",
    "OPTION_KEYS",
    "ActionLevel",
    "CurrentsLevel",
    "ForceLevel",
    "ResidualLevel",
    "LEVEL_CLASSES",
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
GAIN_STD_FIELD_SCALE = 0.1
"""Scale of the ``est_force_scale_std`` field (the force gain's standard deviation)."""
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
    :param observer_gain: add ``est_force_scale`` (the force-scale observer's estimate of the
        trial's force gain s, scale 1) and ``est_force_scale_std`` (its standard deviation, scale
        :data:`GAIN_STD_FIELD_SCALE`). Needs the level's baseline to run that observer
        (``observer="force-scale"``, the residual level).
    :param privileged: read the env's privileged fields (the trial's true plant parameters; the env
        must be made with ``privileged=True``), for teachers and critics in training. A model with
        it cannot run on a rig: ``rollout`` and ``evaluate`` refuse it (its layout says so).
    """

    ekf_estimate: bool = False
    frame_stack: int = 1
    include_time: bool = False
    error_integral: bool = False
    observer_gain: bool = False
    privileged: bool = False

    def __post_init__(self) -> None:
        for name in ("ekf_estimate", "include_time", "error_integral", "observer_gain", "privileged"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.error_integral and not self.ekf_estimate:
            raise ValueError("error_integral integrates the EKF's est_error: it needs ekf_estimate=True")
        k = self.frame_stack
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_FRAME_STACK:
            raise ValueError(f"frame_stack must be an integer in [1, {MAX_FRAME_STACK}], got {k!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def split(cls, kwargs: Mapping[str, Any]) -> tuple[ObservationOptions, dict[str, Any]]:
        """The observation options among keyword arguments, and the other arguments (a level's settings)."""
        options = {k: v for k, v in kwargs.items() if k in OPTION_KEYS}
        return cls(**options), {k: v for k, v in kwargs.items() if k not in OPTION_KEYS}


OPTION_KEYS = tuple(f.name for f in fields(ObservationOptions))
"""The keyword arguments that are observation options (:class:`ObservationOptions`); the rest are a level's."""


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

    ``ActionLevel(level, ...)`` builds the level's own class (:data:`LEVEL_CLASSES`:
    :class:`CurrentsLevel`, :class:`ForceLevel`, :class:`ResidualLevel`); this base class holds
    what they share: the observation (frames, extra fields, the frame stack) and the baseline
    controller that computes the extra fields.

    :param level: ``currents``, ``force`` or ``residual``
    :param system: the coil system (name, path or :class:`CoilSystem`)
    :param control_hz: the env's control rate (Hz)
    :param options: observation options
    :param force_scale: ``force``: the force (N) that action 1.0 adds per axis (the ``level_kwargs``
        key; held as :attr:`newtons_per_action`)
    :param residual_scale: ``residual``: the correction (N) that action 1.0 adds per axis
    :param strategy: ``residual``: the baseline's current reference
    :param trajectory: ``residual`` with ``strategy="reference"``: the trajectory to plan for
    :param observer: ``residual``: the baseline's observer (``"paper"`` or ``"force-scale"``, see
        :class:`~baselines.policies.PidSqpPolicy`)
    :param tuning: ``residual``: the baseline's loop tuning (``"paper"`` or ``"tuned"``,
        :mod:`baselines.tuning`)
    """

    level: ClassVar[str]
    """The level's name (:data:`ACTION_LEVELS`), as model metadata records it."""

    force_scale = RenamedAttribute("newtons_per_action")

    def __new__(cls, *args: Any, **kwargs: Any) -> ActionLevel:
        if cls is ActionLevel:  # built by name: the level's own class
            level = args[0] if args else kwargs.get("level")
            if level not in LEVEL_CLASSES:
                raise ValueError(f"unknown action level {level!r}; choose one of {list(ACTION_LEVELS)}")
            cls = LEVEL_CLASSES[level]
        return super().__new__(cls)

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
        env_layout: ObservationLayout | None = None,
        tuning: str = "paper",
    ) -> None:
        if level != self.level:
            raise ValueError(f"{type(self).__name__} is the {self.level!r} level, got level={level!r}")
        self.system = load_system(system)
        self.control_hz = float(control_hz)
        self.options = options or ObservationOptions()
        core = ObservationLayout.of(self.system)
        self._core_size = core.size
        self.env_layout = env_layout if env_layout is not None else self.default_env_layout(core, self.options)
        """The layout of the env's observation (the core fields; with ``privileged``, the plant's after them)."""
        self._check_env_layout()
        self.newtons_per_action = _check_scale("force_scale", force_scale)
        """``force``: the force (N) that action 1.0 adds per axis."""
        self.residual_scale = _check_scale("residual_scale", residual_scale)
        self.strategy = strategy
        if observer not in OBSERVERS:
            raise ValueError(f"unknown observer {observer!r}; choose one of {list(OBSERVERS)}")
        self._check_observer(observer)
        self.observer = observer
        if tuning not in TUNING_NAMES:
            raise ValueError(f"unknown tuning {tuning!r}; choose one of {list(TUNING_NAMES)}")
        if tuning != "paper" and self.level != "residual":
            raise ValueError(f"tuning={tuning!r} is a residual-level setting; the {self.level} level takes 'paper'")
        self.tuning = tuning
        if self.options.observer_gain and observer != "force-scale":
            raise ValueError(
                f"observer_gain reads the force-scale observer's gain estimate: it needs observer='force-scale' "
                f"(a residual-level setting), got observer={observer!r} at the {self.level} level"
            )
        extras = self._request_fields()
        if self.options.ekf_estimate:
            extras += [("est_error", 3, ERROR_SCALE), ("est_vel", 3, VELOCITY_SCALE)]
        if self.options.error_integral:
            extras.append(("est_error_integral", 3, INTEGRAL_FIELD_SCALE))
        if self.options.observer_gain:
            extras += [("est_force_scale", 1, 1.0), ("est_force_scale_std", 1, GAIN_STD_FIELD_SCALE)]
        self.layout = self.env_layout.with_extras(extras)
        """The layout of one frame of the agent's observation."""
        self.baseline: PidSqpPolicy | None = None
        if self._needs_baseline():
            baseline_strategy, baseline_trajectory = self._baseline_plan(strategy, trajectory)
            self.baseline = PidSqpPolicy(
                self.system,
                baseline_strategy,
                trajectory=baseline_trajectory,
                control_hz=self.control_hz,
                observer=observer,
                tuning=tuning,
            )
        self.hover = NominalModel.paper(self.system).hover_force
        self.action_size = self._action_size()
        self.observation_size = self.layout.size * self.options.frame_stack
        self._limit = self.system.current_limit
        self._frames = np.zeros((0, self.options.frame_stack, self.layout.size), np.float32)
        self._resize(0)
        self._teacher: NDArray[np.float32] | None = None

    @staticmethod
    def default_env_layout(core: ObservationLayout, options: ObservationOptions) -> ObservationLayout:
        """The env layout a level reads by default: the core one, with the plant's fields for ``privileged``
        (as an env made with ``privileged=True`` appends them)."""
        return core.with_extras(observation_fields()) if options.privileged else core

    def _check_env_layout(self) -> None:
        has_plant = bool(privileged_fields(self.env_layout.signature()))
        if self.options.privileged and not has_plant:
            raise ValueError(
                "the privileged option reads the env's true plant parameters: make the env with privileged=True"
            )
        if has_plant and not self.options.privileged:
            raise ValueError(
                "the env gives privileged fields (privileged=True) that this level would not read: set the level's "
                "privileged option, or make the env without them"
            )

    # ------------------------------------------------------------------ what the levels set
    def _check_observer(self, observer: str) -> None:
        """Refuse an observer the level does not run (all but the residual level run the paper's)."""
        if observer != "paper":
            raise ValueError(f"observer={observer!r} is a residual-level setting; the {self.level} level takes 'paper'")

    def _request_fields(self) -> list[tuple[str, int, float]]:
        """The extra observation fields (name, size, scale) that come before the EKF's."""
        return []

    def _needs_baseline(self) -> bool:
        """Whether the level runs the baseline controller (its allocator, request or EKF)."""
        return True

    def _baseline_plan(self, strategy: str, trajectory: Any) -> tuple[str, Any]:
        """The baseline's current reference and the trajectory it plans for."""
        return "min-delta", None

    def _action_size(self) -> int:
        """The number of entries of one agent's action."""
        return 3

    def _observed_request(self, request: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """The baseline's force request (N) as the observation shows it (None: not shown)."""
        return None

    def _resize(self, n: int) -> None:
        """Start the level's own per-row state for a batch of ``n`` rows."""

    def _after_observe(self, obs: NDArray[np.float32], starts: NDArray[np.bool_]) -> None:
        """Update the level's own per-row state after an observation."""

    def _teacher_actions(self, n: int) -> NDArray[np.float32]:
        """The baseline's own choice as this level's action (n, action_size), computed afresh."""
        raise NotImplementedError

    def _env_actions(self, a: NDArray[np.float64]) -> NDArray[np.float32]:
        """The env actions (N, n) for the agents' actions (N, action_size), finite and in [-1, 1]."""
        raise NotImplementedError

    @property
    def kwargs(self) -> dict[str, Any]:
        """The level's settings (JSON-ready, for model metadata)."""
        return {}

    # ------------------------------------------------------------------ shared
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
        self, obs: NDArray[np.float32], request: NDArray[np.float64] | None, estimate: Any, integral: Any, gain: Any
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
        if gain is not None:
            extras["est_force_scale"], extras["est_force_scale_std"] = gain[:, :1], gain[:, 1:]
        return self.layout.fill_extras(out, extras) if extras else out

    def _baseline_outputs(
        self,
        request: NDArray[np.float64],
        state: NDArray[np.float64],
        integral: NDArray[np.float64],
        gain: NDArray[np.float64] | None,
    ) -> tuple[Any, Any, Any, Any]:
        return (
            self._observed_request(request),
            state if self.options.ekf_estimate else None,
            integral if self.options.error_integral else None,
            gain if self.options.observer_gain else None,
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
            self._resize(n)
            starts = np.ones(n, bool)
        outputs: tuple[Any, Any, Any, Any] = (None, None, None, None)
        self._teacher = None
        if self.baseline is not None:
            request = self.baseline.request(obs[:, : self._core_size], episode_start=starts)
            b = self.baseline
            gain = (
                np.column_stack([b.force_scale_estimate(), b.force_scale_std()]) if self.options.observer_gain else None
            )
            outputs = self._baseline_outputs(request, b.state_estimate(), b.error_integral(), gain)
        frame = self._frame(obs, *outputs)
        self._push(self._frames, frame, starts)
        self._after_observe(obs, starts)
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
        outputs: tuple[Any, Any, Any, Any] = (None, None, None, None)
        if self.baseline is not None:
            outputs = self._baseline_outputs(*self.baseline.peek_request(obs[:, : self._core_size], rows))
        frame = self._frame(obs, *outputs)
        frames = self._frames[rows].copy()
        self._push(frames, frame, np.zeros(len(rows), bool))
        return frames.reshape(len(rows), -1)

    def teacher_actions(self) -> NDArray[np.float32]:
        """The baseline's own choice as this level's action (N, action_size), after :meth:`observe`.

        ``force``: the PID's force request as ``(request - hover) / newtons_per_action``, clipped to
        [-1, 1]; ``residual``: the zero correction; ``currents`` (with ``ekf_estimate``, which runs
        the baseline): the currents its allocator finds for the request, normalised. The first call
        after an observation computes them (at the currents level that advances the baseline's
        allocation state, as its own step would); later calls return the same.
        """
        if self._teacher is not None:
            return self._teacher
        if self.baseline is None:
            raise ValueError("the currents level's teacher is the baseline controller: it needs ekf_estimate=True")
        self._teacher = self._teacher_actions(len(self._frames))
        return self._teacher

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
        return self._env_actions(np.clip(a, -1.0, 1.0))


class CurrentsLevel(ActionLevel):
    """The ``currents`` level: the agent's action is the env's (n normalised coil currents)."""

    level = "currents"

    def _needs_baseline(self) -> bool:
        return self.options.ekf_estimate  # only its EKF, for the estimate fields

    def _action_size(self) -> int:
        return self.system.n_coils

    def _teacher_actions(self, n: int) -> NDArray[np.float32]:
        assert self.baseline is not None
        return self.baseline.allocate(np.zeros((n, 3)))

    def _env_actions(self, a: NDArray[np.float64]) -> NDArray[np.float32]:
        return a.astype(np.float32)


class ForceLevel(ActionLevel):
    """The ``force`` level: the agent asks for ``hover + newtons_per_action * a`` (N); the baseline's allocator
    finds the currents at the baseline EKF's position estimate, closest to the last currents."""

    level = "force"

    @property
    def kwargs(self) -> dict[str, Any]:
        return {"force_scale": self.newtons_per_action}

    def _resize(self, n: int) -> None:
        self._positions = np.zeros((n, 3))  # where the allocator works: the EKF's estimate (m)
        self._currents = np.zeros((n, self.system.n_coils))  # the last currents (A), its warm start

    def _after_observe(self, obs: NDArray[np.float32], starts: NDArray[np.bool_]) -> None:
        decoded = self.env_layout.decode(obs)
        assert self.baseline is not None
        # the estimate, not the measurement: it is a frame younger and filtered (measured: 1.5x the RMSE)
        self._positions = self.baseline.state_estimate()[:, :3]
        self._currents[starts] = decoded["currents"][starts]

    def _teacher_actions(self, n: int) -> NDArray[np.float32]:
        assert self.baseline is not None
        a = (self.baseline.desired_force() - self.hover) / self.newtons_per_action
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def _env_actions(self, a: NDArray[np.float64]) -> NDArray[np.float32]:
        assert self.baseline is not None
        self.baseline.allocate_at(self._positions, self.hover + self.newtons_per_action * a, self._currents)
        return np.clip(self._currents / self._limit, -1.0, 1.0).astype(np.float32)


class ResidualLevel(ActionLevel):
    """The ``residual`` level: the agent adds ``residual_scale * a`` (N) to the baseline's force request,
    which its observation carries (``force_request``); the baseline allocates the sum."""

    level = "residual"

    @property
    def kwargs(self) -> dict[str, Any]:
        out: dict[str, Any] = {"residual_scale": self.residual_scale, "strategy": self.strategy}
        if self.observer != "paper":  # older models, which lack the key, ran the paper's observer
            out["observer"] = self.observer
        if self.tuning != "paper":  # older models, which lack the key, ran the paper's tuning
            out["tuning"] = self.tuning
        return out

    def _check_observer(self, observer: str) -> None:
        pass  # every observer of OBSERVERS

    def _request_fields(self) -> list[tuple[str, int, float]]:
        return [("force_request", 3, FORCE_FIELD_SCALE)]

    def _baseline_plan(self, strategy: str, trajectory: Any) -> tuple[str, Any]:
        return strategy, trajectory

    def _observed_request(self, request: NDArray[np.float64]) -> NDArray[np.float64] | None:
        return request

    def _teacher_actions(self, n: int) -> NDArray[np.float32]:
        return np.zeros((n, 3), np.float32)

    def _env_actions(self, a: NDArray[np.float64]) -> NDArray[np.float32]:
        assert self.baseline is not None
        return self.baseline.allocate(self.residual_scale * a)


LEVEL_CLASSES: dict[str, type[ActionLevel]] = {cls.level: cls for cls in (CurrentsLevel, ForceLevel, ResidualLevel)}
"""Action level name -> its class."""


def make_level(level: str, env: Any, options: ObservationOptions | dict[str, Any] | None = None, **kwargs: Any):
    """The :class:`ActionLevel` for an eddy-gym env (single, vector, or wrapped)."""
    inner = env.unwrapped
    if isinstance(options, dict):
        options = ObservationOptions(**options)
    return ActionLevel(level, inner.system, inner.control_hz, options, env_layout=inner.layout, **kwargs)


class LevelWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """A single eddy-gym env seen through an action level (Gymnasium wrapper).

    Keeps the env's episode, reward and ``info``; exposes ``layout`` (the agent's one-frame
    layout) so :meth:`eddy_gym.policy.EnvSpec.of` reads it.

    :param env: an eddy-gym single env (possibly wrapped)
    :param level: ``currents``, ``force`` or ``residual``
    :param kwargs: the observation options (:data:`OPTION_KEYS`, see :class:`ObservationOptions`) and the
        level's settings (``force_scale``, ``residual_scale``, ``strategy``, ``trajectory``, ``observer``)
    """

    def __init__(self, env: gym.Env, level: str = "currents", **kwargs: Any) -> None:
        options, settings = ObservationOptions.split(kwargs)
        gym.utils.RecordConstructorArgs.__init__(self, level=level, **options.to_dict(), **settings)
        self._wrap(env, level, options, settings)

    def _wrap(self, env: gym.Env, level: str, options: ObservationOptions, settings: dict[str, Any]) -> None:
        gym.Wrapper.__init__(self, env)
        self.level = make_level(level, env, options, **settings)
        self.layout = self.level.layout
        self.observation_space = self.level.observation_space()
        self.action_space = self.level.action_space()
        self._started = False

    def reset(self, **kwargs: Any) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._started = True
        return self.level.observe(obs[None], np.ones(1, bool))[0], info

    def step(
        self, action: NDArray[np.floating]
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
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
        if self.level.baseline is None or not isinstance(self.level, ResidualLevel):
            raise AttributeError("only the residual level has a force request")
        return self.level.baseline.desired_force()[0]


class CurrentsAction(LevelWrapper):
    """The ``currents`` level (the env's own action), for its observation options.

    :param options: the observation options (:class:`ObservationOptions`)
    """

    def __init__(self, env: gym.Env, **options: Any) -> None:
        opts = ObservationOptions(**options)
        gym.utils.RecordConstructorArgs.__init__(self, **opts.to_dict())
        self._wrap(env, "currents", opts, {})


class ForceAction(LevelWrapper):
    """The ``force`` level: the agent commands a force; the allocator finds the currents.

    :param force_scale: the force (N) that action 1.0 adds to the hover force, per axis
    :param options: the observation options (:class:`ObservationOptions`)
    """

    def __init__(self, env: gym.Env, force_scale: float = 1e-4, **options: Any) -> None:
        opts = ObservationOptions(**options)
        gym.utils.RecordConstructorArgs.__init__(self, force_scale=force_scale, **opts.to_dict())
        self._wrap(env, "force", opts, {"force_scale": force_scale})


class ResidualAction(LevelWrapper):
    """The ``residual`` level: the agent corrects the baseline's force request by a bounded residual.

    :param residual_scale: the correction (N) that action 1.0 adds, per axis
    :param strategy: the baseline's current reference (``min-delta``, ``min-power``, ``reference``)
    :param trajectory: the trajectory the baseline plans for (``reference`` needs one)
    :param observer: the baseline's observer: ``"paper"`` (its 6-state EKF) or ``"force-scale"``
        (the EKF that also estimates the force gain)
    :param tuning: the baseline's loop tuning: ``"paper"`` or ``"tuned"`` (:mod:`baselines.tuning`)
    :param options: the observation options (:class:`ObservationOptions`)
    """

    def __init__(
        self,
        env: gym.Env,
        residual_scale: float = 2e-5,
        strategy: str = "min-delta",
        trajectory: Any = "random",
        observer: str = "paper",
        tuning: str = "paper",
        **options: Any,
    ) -> None:
        opts = ObservationOptions(**options)
        settings = {
            "residual_scale": residual_scale,
            "strategy": strategy,
            "trajectory": trajectory,
            "observer": observer,
            "tuning": tuning,
        }
        gym.utils.RecordConstructorArgs.__init__(self, **settings, **opts.to_dict())
        self._wrap(env, "residual", opts, settings)
