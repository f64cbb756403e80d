"""Evaluation: run any policy for N trials and keep what the runs produce.

- :mod:`~eddy_gym.evaluation.runner`: :func:`evaluate`, :func:`run_trial`, :func:`run_trials`,
  the per-trial :class:`TrialResult` and the :class:`Evaluation` of a run, :func:`summarize`.
- :mod:`~eddy_gym.evaluation.run_folder`: the run folder (``summary.json``, ``trials.jsonl``,
  per-trial telemetry), written as trials finish.
- :mod:`~eddy_gym.evaluation.telemetry`: the telemetry CSV format (SI units), written by runs
  and by the hardware bridge, read by the evaluation tools and by identification.
- :mod:`~eddy_gym.evaluation.figures`: the figures of a run.
- :mod:`~eddy_gym.evaluation.benchmark_stats` and :mod:`~eddy_gym.evaluation.benchmark_tables`:
  the benchmark's intervals and paired tests, and its tables.
- :mod:`~eddy_gym.evaluation.compute_environment`: the machine and library facts a run records.
"""

from __future__ import annotations

from eddy_gym.evaluation.runner import (
    MAX_SEED,
    MAX_TRIALS,
    Evaluation,
    TrialResult,
    evaluate,
    run_trial,
    run_trials,
    summarize,
)

__all__ = ["TrialResult", "Evaluation", "run_trial", "run_trials", "evaluate", "summarize", "MAX_TRIALS", "MAX_SEED"]
