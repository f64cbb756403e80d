"""Stable-Baselines3 agents trained on eddy-gym (training, configs, wrappers, shipped models).

Fills in with the RL issue.  The top-level name ``agents`` can clash with
unrelated PyPI packages; install eddy-gym in its own virtual environment.
"""
