"""What knowing the true magnetic force would be worth to the strongest classical controller.

A headroom estimate for adaptive agents (a privileged reference, not a bound): the tuned loop with the force-scale observer and min-power
allocation (``pid-sqp:observer=force-scale,strategy=min-power,tuning=tuned``), run through the
``residual`` action level, once with a zero residual (exactly that controller) and once with an
*oracle* residual that reads the simulator's true magnetic force, as a force sensor would, and
cancels what the last force command missed: ``r_t = r_{t-1} + (F_req,t-1 - F_true,t)`` (N), where
``F_req`` is the controller's own request and ``F_true`` the force the sample felt at this update
(coil lag, coupling, calibration error and the force gain all included), clipped to 100 uN per axis.
No actor can read ``F_true`` on a rig; what the oracle gains shows what an agent that inferred it
from its history could gain by this route (a better use of the force, or other information, could
gain more).

Prints both policies' mean RMSE (mm) over the trials both keep, the lost trials, and the paired
difference with its Wilcoxon signed-rank p. Seeds default to the validation seeds (5000 on), so no
test seed is spent. Results in docs/results.md.

Run: ``python -m benchmarks.bench_force_oracle [--trials 100] [--seed 5000] [--condition wide|rig|nominal]``.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.action_levels import ObservationOptions
from agents.trained_policy import METADATA_FORMAT, TrainedPolicy
from benchmarks.common import machine
from eddy_gym.calibration import load_system
from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.envs.vector import EddySphereVectorEnv
from eddy_gym.evaluation.benchmark_stats import wilcoxon_p
from eddy_gym.evaluation.runner import run_trials
from eddy_gym.observation import ObservationLayout
from eddy_gym.policy import EnvSpec

AUTHORITY = 1e-4
"""The oracle's largest correction per axis (N)."""
CONDITIONS: dict[str, dict[str, Any]] = {"wide": {"randomize": "wide"}, "rig": {"plant": "rig"}, "nominal": {}}


class ForceOracle:
    """The residual actor: cancels the last command's force error from the simulator's true force.

    :param gain: the share of the error cancelled (dimensionless; 0: a zero residual, the controller
        alone, 1: all of it)
    """

    row_invariant = True

    def __init__(self, gain: float) -> None:
        self.gain = gain
        self.policy: TrainedPolicy | None = None
        self.sim: Any = None
        self.command: NDArray[np.float64] | None = None  # the last corrected request (N, 3) (N)

    def __call__(self, obs: NDArray[np.float32], starts: NDArray[np.bool_]) -> NDArray[np.float32]:
        assert self.policy is not None and self.policy.level.baseline is not None
        request = self.policy.level.baseline.desired_force()
        if self.command is None or self.command.shape != request.shape:  # a new batch: every row starts
            self.command = request.copy()
        missed = self.sim.force - self.command
        action = np.clip(-self.gain * missed / AUTHORITY, -1.0, 1.0).astype(np.float32)
        action[starts] = 0.0
        self.command = request + action.astype(np.float64) * AUTHORITY  # what the level allocates
        return action


def metadata(system: str) -> dict[str, Any]:
    """The residual level over the tuned force-scale min-power loop, with no normalisation."""
    sys_ = load_system(system)
    spec = EnvSpec.from_parts(sys_.name, ObservationLayout.of(sys_), CONTROL_HZ)
    return {
        "system": system,
        "format": METADATA_FORMAT,
        "algorithm": "force-oracle",
        "action_level": "residual",
        "level_kwargs": {
            "residual_scale": AUTHORITY,
            "strategy": "min-power",
            "observer": "force-scale",
            "tuning": "tuned",
        },
        "observation": ObservationOptions().to_dict(),
        "env_spec": spec.to_dict(),
        "normalization": {"obs": False},
    }


def run(
    gain: float, condition: str, seeds: list[int], trajectory: str = "cube"
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Per-trial RMSE (mm; NaN where lost) and lost flags on the 5-coil ``trajectory`` with the oracle
    at ``gain`` (dimensionless, :class:`ForceOracle`)."""
    actor = ForceOracle(gain)
    policy = TrainedPolicy(actor, metadata("5coil"), trajectory=trajectory)
    actor.policy = policy
    vec = EddySphereVectorEnv(
        num_envs=len(seeds), system="5coil", trajectory=trajectory, autoreset_mode="Disabled", **CONDITIONS[condition]
    )
    actor.sim = vec.unwrapped.sim
    try:
        trials = run_trials(vec, policy, seeds)
    finally:
        vec.close()
    lost = np.array([t.lost for t in trials])
    rmse = np.array([np.nan if t.lost or t.rmse_mm is None else t.rmse_mm for t in trials])
    return rmse, lost


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--condition", choices=sorted(CONDITIONS), default="wide")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    seeds = list(range(args.seed, args.seed + args.trials))
    t0 = time.perf_counter()
    base, base_lost = run(0.0, args.condition, seeds)
    oracle, oracle_lost = run(1.0, args.condition, seeds)
    both = ~(base_lost | oracle_lost)
    diff = oracle[both] - base[both]
    print(
        f"{args.condition}, cube seeds {seeds[0]}-{seeds[-1]}: the tuned force-scale min-power loop "
        f"{np.mean(base[both]):.4f} mm (lost {int(base_lost.sum())}), with the force oracle "
        f"{np.mean(oracle[both]):.4f} mm (lost {int(oracle_lost.sum())}); paired {np.mean(diff):+.4f} mm, "
        f"better in {int((diff < 0).sum())} of {int(both.sum())} (Wilcoxon p = {wilcoxon_p(diff):.1g}); "
        f"{time.perf_counter() - t0:.0f} s"
    )


if __name__ == "__main__":
    main()
