"""`EddySphereEnv`: the Gymnasium environment of the eddy-current sphere in the water bath."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.envs.simulation import EddySimulation

if TYPE_CHECKING:
    from eddy_gym.envs.rendering import Renderer

__all__ = ["EddySphereEnv"]


class EddySphereEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """
    ## Description
    An aluminium sphere (10 mm radius, assumed; effective weight 56 uN after buoyancy, the
    paper's "56 uN sample") floats in a water
    bath inside an AC electromagnet array (14.5 kHz; bundled systems ``5coil`` and ``4coil``,
    stand-ins for the paper's arrays, or any mpem calibration). The eddy currents make it an
    induced dipole pushed toward low field with a force quadratic in the coil currents. The task
    is to make the sphere follow a reference trajectory (by default the paper's 109 s cube)
    using only what the lab's controller sees: three cameras (30 Hz with one frame of latency,
    both assumed: the paper states neither), pixel noise, dropouts and outliers. The coil currents
    lag the command (100 ms, assumed; the paper gives no value) and saturate at the current limit
    (+-100 A, the paper's).

    ## Action Space
    ``Box(-1, 1, (n_coils,), float32)``: commanded coil currents as a fraction of the current
    limit (signed peak amplitudes of in-phase drive). Values outside [-1, 1] are clipped;
    NaN or inf raises ``ValueError``.

    | index | meaning | min | max | unit |
    | --- | --- | --- | --- | --- |
    | i | commanded current of coil i+1 | -1 | 1 | current limit (100 A) |

    ## Observation Space
    ``Box(-10, 10, (18 + n_coils,), float32)`` built by :mod:`eddy_gym.observation`
    (``env.unwrapped.layout`` names the slices and decodes them to SI):

    | slice | meaning | unit |
    | --- | --- | --- |
    | meas_pos (3) | last valid camera position minus the workspace centre | 25 mm |
    | meas_vel (3) | velocity from the last two valid measurements | 10 mm/s |
    | pos_error (3) | reference minus measured position | 10 mm |
    | ref_pos (3) | reference position minus the workspace centre | 25 mm |
    | ref_vel (3) | reference velocity | 10 mm/s |
    | currents (n) | last commanded currents | current limit |
    | meas_age (1) | time since the last valid measurement | 1 s |
    | meas_fresh (1) | 1 if a new measurement arrived this step | 1 |
    | time (1) | time since the episode start | 100 s |

    The true state is only in ``info``.

    ## Rewards
    ``r = -tracking * min(|p - r| / 1 mm, 10) - power * I.I / (n I_max^2) - current_change *
    |dI|^2 / (n I_max^2)`` with the true position p; on loss ``-loss_penalty`` minus the capped
    tracking cost of the remaining steps, at most ``loss_horizon`` of them (for a discount up to
    0.99, losing is never cheaper than holding the worst tracking). Defaults: tracking 1, power 0,
    current_change 0, loss_penalty 100, loss_horizon 100 updates (:class:`RewardWeights`): a
    loss costs at most 1100, a step at most 10.

    ## Starting State
    At rest within 3 mm of the trajectory's start (uniform in a ball), zero currents. Trial
    variation is always on: the true weight within +-10% of nominal, drifting slowly (2%, 60 s).
    ``reset(options=...)`` accepts ``start`` (m, a finite 3-vector at least one radius inside every
    face), ``trajectory`` (name or Trajectory), ``currents`` (A, actual and commanded at t = 0,
    within the current limit) and ``weight`` (the true nominal weight, N, finite, within +-1 N);
    an unknown, non-finite or out-of-range option raises ``ValueError``.

    ## Episode End
    Terminated when the sphere is lost: its centre comes within one radius of a workspace face
    (it touches the floor, a wall or the water surface), or its position or velocity is no longer
    finite. Truncated at the end of the trajectory, after duration x ``control_hz`` steps (3270
    for the cube at 30 Hz, 6540 at 60 Hz; :attr:`max_episode_steps`). The env truncates itself:
    no ``max_episode_steps`` is registered, so ``gymnasium.make`` and ``gymnasium.make_vec`` follow
    the rate and the trajectory; ``max_episode_steps=N`` still truncates earlier. Stepping after
    termination (or before the first reset) raises ``RuntimeError``.

    ## Arguments
    ``gymnasium.make("EddySphere-5coil-v0", trajectory="cube", randomize=False, control_hz=30,
    ...)``; every keyword of :class:`eddy_gym.envs.simulation.EddySimulation` except ``n_envs`` is
    accepted (``system``, ``trajectory``, ``trajectory_kwargs``, ``randomize``, ``control_hz``
    (finite, in (0, 10000] Hz), ``substeps`` (1-1000), ``sample``, ``actuator``, ``camera_noise``,
    ``trial``, ``cameras``, ``force_convention`` (``"correct"`` or ``"paper"``), ``reward``,
    ``plant`` (``"nominal"``, ``"rig"`` for the rig-realistic plant of :mod:`eddy_gym.plant.rig`,
    or a :class:`eddy_gym.plant.rig.RigPlant`) and ``plant_set`` (a dict of plant parameters
    fixed exactly in every trial: ``force_scale``, ``weight_N``, ``drag_scale``, ``lag_s``,
    ``latency_s``, ``slew_A_per_s``, ``pixel_std_px``; :mod:`eddy_gym.plant.settings`)) plus
    ``render_mode`` (``"rgb_array"``, ``"human"`` or None). ``randomize`` turns on domain
    randomization: ``True`` or ``"default"`` (narrow ranges), ``"wide"``, or a
    :class:`eddy_gym.plant.randomization.DomainRandomization` with your own ranges. Bad values raise
    ``ValueError``.

    ## Version History
    The id stays ``-v0`` while nothing is released; these behaviour changes were made within v0:

    * v0: initial release.
    * v0: the episode length follows the control rate and the trajectory (duration x
      ``control_hz``) for ``gymnasium.make`` and ``gymnasium.make_vec`` alike; no
      ``max_episode_steps`` is registered.
    * v0: ``info`` gains ``camera_measurement``, the position delivered to the controller at
      this update (NaN where none arrived), and ``measurement_latency`` (s).
    * v0: ``info`` gains ``plant``, the trial's true plant parameters (simulation only), and the
      env takes ``privileged=True``, which appends them to the observation for teachers.
    * v0: stepping after termination raises ``RuntimeError``.
    * v0: a non-finite plant state counts as lost (the episode terminates).
    * v0: ``randomize`` accepts the levels ``"default"`` and ``"wide"`` and a
      ``DomainRandomization``, besides ``True``/``False``.
    * v0: a reset draws one block of uniforms per episode; random streams differ from the first
      v0, so equal seeds give other trials than they did then.
    * v0: a loss charges the error cap for at most ``loss_horizon`` (default 100) remaining
      updates instead of all of them (a loss in a cube episode cost up to ~32,700, which set
      the return scale and kept default PPO from learning); ``reward`` also takes a dict.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": int(CONTROL_HZ)}

    def __init__(self, system: str = "5coil", render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; choose one of {self.metadata['render_modes']} or None"
            )
        self.sim = EddySimulation(system=system, n_envs=1, **kwargs)
        self.metadata = {**self.metadata, "render_fps": int(round(self.sim.control_hz))}
        self.render_mode = render_mode
        self.layout = self.sim.layout
        self.system = self.sim.system
        n = self.system.n_coils
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.observation_space = cast(spaces.Space[NDArray[np.float32]], self.layout.space())
        self._renderer: Renderer | None = None
        self._started = False
        self._terminated = False

    @property
    def control_hz(self) -> float:
        """Control rate (Hz)."""
        return self.sim.control_hz

    @property
    def max_episode_steps(self) -> int:
        """Control updates in one episode of the current trajectory."""
        return self.sim.max_steps

    @property
    def trajectory(self):
        return self.sim.trajectory(0)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        res = self.sim.reset(np.ones(1, dtype=bool), [self.np_random], options)
        self._started = True
        self._terminated = False
        if self._renderer is not None:
            self._renderer.clear_trail()
        if self.render_mode == "human":
            self.render()
        return res.obs[0], self.sim.trial_info(0)

    def step(self, action: NDArray[np.floating]) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self._terminated:
            raise RuntimeError("the episode has terminated (the sample was lost): call reset() before step()")
        a = np.asarray(action, dtype=float)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        res = self.sim.step(a[None, :], [self.np_random])
        if self.render_mode == "human":
            self.render()
        terminated = bool(res.terminated[0])
        self._terminated = terminated
        return res.obs[0], float(res.reward[0]), terminated, bool(res.truncated[0]), self.sim.trial_info(0)

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self._renderer is None:
            from eddy_gym.envs.rendering import Renderer  # matplotlib only when rendering

            self._renderer = Renderer(self.sim, human=self.render_mode == "human")
        frame = self._renderer.draw(0)
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
