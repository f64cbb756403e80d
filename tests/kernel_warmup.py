"""Compile the project's numba kernels into the on-disk cache before the test workers start.

Every pytest-xdist worker would otherwise compile the same kernels itself (about two minutes of
one core each on an empty cache).  ``tests/conftest.py`` runs the two groups below side by side,
one process each, when the cache is empty; the workers then load each kernel from the cache: one
compile per kernel.  The groups split the specialisations about evenly (the kernels specialise on
the coil count, the filter and the record layouts):

* ``5coil``: the paper's controller, every strategy and observer, on the nominal, randomized and
  rig plants of the five-coil system;
* ``other``: the same on the four-coil system, the shipped agents of each action level, the
  open-loop plan and its island search, and the env's multi-threaded step (a batch of
  ``PARALLEL_MIN_TRIALS`` trials or more).

Usage: ``python -m tests.kernel_warmup {5coil,other}``.  It only warms a cache: every number a
test checks is computed again by the test.
"""

from __future__ import annotations

import sys
from pathlib import Path

GROUPS = ("5coil", "other")
SHORT = {"trajectory_kwargs": {"duration": 0.5, "settle": 0.2}}
"""Half a second of hold: enough steps to run every stage of an update."""


def _pid_sqp(system: str, plants: list[dict]) -> None:
    from baselines import PidSqpPolicy
    from eddy_gym.evaluation import evaluate

    for strategy in ("min-delta", "min-power", "reference"):
        for observer in ("paper", "force-scale"):
            for plant in plants:
                policy = PidSqpPolicy(system, strategy, trajectory="hold", observer=observer)
                evaluate(
                    policy,
                    system,
                    "hold",
                    trials=2,
                    env_kwargs={**SHORT, **plant},
                    progress=False,
                    keep_telemetry=False,
                )


def _agents_and_open_loop() -> None:
    from agents import load_policy
    from baselines import OpenLoopPolicy
    from eddy_gym.evaluation import evaluate

    models = Path(__file__).resolve().parents[1] / "agents" / "models"
    for level in ("currents", "force", "residual"):
        policy = load_policy(models / f"ppo-{level}-5coil-s0.zip", trajectory="hold")
        evaluate(policy, "5coil", "hold", trials=2, env_kwargs=SHORT, progress=False, keep_telemetry=False)
    evaluate(OpenLoopPolicy("5coil", "hold"), "5coil", "hold", trials=1, env_kwargs=SHORT, progress=False)


def _parallel_step() -> None:
    from eddy_gym.envs.simulation import PARALLEL_MIN_TRIALS, compile_kernels

    for plant in ({"randomize": "wide"}, {"plant": "rig"}):
        compile_kernels("5coil", n_envs=PARALLEL_MIN_TRIALS, **plant)


def warm(group: str) -> None:
    """Run group ``group``'s workload (see the module docstring)."""
    if group == "5coil":
        _pid_sqp("5coil", [{}, {"randomize": True}, {"randomize": "wide"}, {"plant": "rig"}])
    elif group == "other":
        _pid_sqp("4coil", [{}, {"randomize": "wide"}])
        _agents_and_open_loop()
        _parallel_step()
    else:
        raise SystemExit(f"unknown group {group!r}; choose one of {list(GROUPS)}")


if __name__ == "__main__":
    warm(sys.argv[1] if len(sys.argv) > 1 else "")
