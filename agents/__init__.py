"""Stable-Baselines3 agents on eddy-gym: training, configs, action levels, models as policies.

* :mod:`agents.action_levels`: the ``currents``, ``force`` and ``residual`` action levels and
  the observation options, as one batched class and as Gymnasium wrappers;
* :mod:`agents.vec_env`: the SB3 ``VecEnv`` over the batched env, and its action-level twin;
* :mod:`agents.train` (``eddy-gym train``) with :mod:`agents.config` (rl-baselines3-zoo YAML in
  ``agents/hyperparams/``) and :mod:`agents.algorithms`;
* :mod:`agents.trained_policy` (``load_policy``: a ``.zip`` or ``.onnx`` model as a policy),
  :mod:`agents.onnx_export` (``eddy-gym export-policy``), :mod:`agents.report` (the results table);
* ``agents/models/``: the shipped models, each with its metadata and training curve.

``import agents`` loads nothing heavy; torch comes in only with SB3 (training, ``.zip`` models).
The top-level name ``agents`` can clash with unrelated PyPI packages; install eddy-gym in its own
virtual environment. A ``.zip`` model holds pickled objects: load only files you trust.
"""

from __future__ import annotations

from typing import Any

__all__ = ["load_policy"]


def __getattr__(name: str) -> Any:
    if name == "load_policy":
        from agents.trained_policy import load_policy

        return load_policy
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
