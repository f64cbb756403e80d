"""The run behind ``eddy-gym evaluate``: one policy, one condition, one run folder.

``eddy-gym benchmark`` runs each of its cells through :func:`run_condition` too, so a cell is the
very run ``eddy-gym evaluate`` makes with the same policy flags, plant options and seeds.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from eddy_gym.calibration import CoilSystem
from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.evaluation import Evaluation, TrialResult, evaluate
from eddy_gym.evaluation.run_folder import RunFolder
from eddy_gym.policy import EnvSpec, check_spec

__all__ = ["PolicyChoice", "resolve_checked", "start_config", "run_condition"]


@dataclass(frozen=True)
class PolicyChoice:
    """A policy as ``eddy-gym evaluate``'s flags name it: ``--policy`` and pid-sqp's
    ``--strategy``, ``--observer``, ``--start`` and ``--tuning`` (pid-sqp's; other policies ignore ``--strategy`` and refuse
    the others away from their defaults)."""

    name: str
    strategy: str = "min-delta"
    observer: str = "paper"
    start: str = "island"
    tuning: str = "paper"

    @property
    def pid_sqp(self) -> bool:
        return self.name == "pid-sqp"

    @property
    def recorded_strategy(self) -> str | None:
        """The strategy ``summary.json`` records: pid-sqp's, else None."""
        return self.strategy if self.pid_sqp else None


def resolve_checked(choice: PolicyChoice, system: CoilSystem, trajectory: str, what: str) -> Any:
    """The policy object of ``choice``, checked against the env it will run in (30 Hz, ``system``'s layout).

    :param what: how an error names the policy (``--policy NAME``)
    :raises ValueError: unknown policy or option, a missing model file, a policy built for another env
    """
    from eddy_cli.policies import resolve_policy  # the controllers' compiled kernels: not at startup
    from eddy_gym.observation import ObservationLayout  # compiled kernels: not at startup

    policy = resolve_policy(
        choice.name, system, choice.strategy, trajectory, choice.observer, choice.start, choice.tuning
    )
    check_spec(policy, EnvSpec.from_parts(system.name, ObservationLayout.of(system), CONTROL_HZ), what)
    return policy


def start_config(choice: PolicyChoice, seed: int, trials: int, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The ``config`` of the summaries written while trials run (the final one comes from the evaluation)."""
    config: dict[str, Any] = {"seed": seed, "trials": trials, "env_kwargs": {k: repr(v) for k, v in env_kwargs.items()}}
    if choice.pid_sqp:
        config["observer"] = choice.observer  # as the finished summary records it (eddy_gym.evaluation)
        config["start"] = choice.start
        config["tuning"] = choice.tuning
    return config


def run_condition(
    choice: PolicyChoice,
    policy: Any,
    folder: RunFolder,
    system: CoilSystem,
    system_name: str,
    trajectory: str,
    trials: int,
    seed: int,
    env_kwargs: dict[str, Any],
    *,
    seeds: Sequence[int] | None = None,
    progress: bool = True,
    stop: Callable[[], bool] | None = None,
    on_trial: Callable[[TrialResult], None] | None = None,
    figures: bool = True,
    extra_config: dict[str, Any] | None = None,
) -> tuple[Evaluation, dict[str, Any]]:
    """Run ``policy`` (resolved from ``choice``) on seeds ``seed .. seed + trials - 1`` (or only
    ``seeds`` of them) into ``folder``: its summary before the first trial, each trial's telemetry
    and record as it finishes, the final summary and (if ``figures``) the figures at the end.

    :param extra_config: keys added to the summary's ``config`` (the benchmark's ``condition``)
    :param on_trial: called after ``folder`` has recorded each finished trial
    :returns: the evaluation of the trials run now, and the summary written (every trial of the folder)
    :raises ValueError: the inputs cannot run together (the folder is removed again if it holds no trial)
    """
    extra = dict(extra_config or {})
    config = {**start_config(choice, seed, trials, env_kwargs), **extra}
    folder.start(Evaluation(system_name, trajectory, choice.name, choice.recorded_strategy, [], config))

    def finished(trial: TrialResult) -> None:
        folder.add(trial)
        if on_trial is not None:
            on_trial(trial)

    try:
        ev = evaluate(
            policy,
            system,
            trajectory,
            trials,
            seed,
            env_kwargs,
            policy_name=choice.name,
            strategy=choice.recorded_strategy,
            progress=progress,
            system_name=system_name,
            on_trial=finished,
            stop=stop,
            keep_telemetry=False,
            seeds=seeds,
        )
    except ValueError:
        folder.discard_if_empty()
        raise
    ev.config.update(extra)
    return ev, folder.finish(ev, figures=figures)
