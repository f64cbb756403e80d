"""The SB3 callback of ``eddy-gym train``: training episode returns, and the periodic validation."""

from __future__ import annotations

from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback

from agents.validation import Validator

__all__ = ["PeriodicValidation"]


class PeriodicValidation(BaseCallback):
    """Records each training episode's return and runs the validator every ``every`` env steps.

    :param validator: the run's validator
    :param every: env steps between evaluations (0: none here)
    :param history: where (env steps, episode return) pairs go, as the episodes end
    """

    def __init__(self, validator: Validator, every: int, history: list[tuple[int, float]]) -> None:
        super().__init__()
        self.validator, self.every, self.history = validator, every, history
        self.next_at = every if every > 0 else None

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            if "episode" in info:
                self.history.append((int(self.num_timesteps), float(info["episode"]["r"])))
        if self.next_at is not None and self.num_timesteps >= self.next_at:
            while self.next_at <= self.num_timesteps:
                self.next_at += self.every
            summary = self.validator.evaluate(self.num_timesteps)
            rmse = summary["rmse_mm"]["mean"]
            self.logger.record(f"eval/{self.validator.trajectory.name}_rmse_mm", float("nan") if rmse is None else rmse)
            self.logger.record("eval/lost_trials", summary["lost_trials"])
        return True


class StepsRunProgressBar(ProgressBarCallback):
    """SB3's progress bar with the steps the run will take as its total (the steps asked, rounded
    up to whole rollouts), so that it ends at 100% with its count equal to its total.

    :param steps_run: env steps the run takes in all
    """

    def __init__(self, steps_run: int) -> None:
        super().__init__()
        self.steps_run = int(steps_run)

    def _on_training_start(self) -> None:
        import warnings

        from tqdm import TqdmExperimentalWarning
        from tqdm.rich import tqdm  # what SB3's own progress bar uses

        with warnings.catch_warnings():  # tqdm's rich bar calls itself experimental; SB3 silences it too
            warnings.simplefilter("ignore", TqdmExperimentalWarning)
            self.pbar = tqdm(total=self.steps_run - self.model.num_timesteps)
