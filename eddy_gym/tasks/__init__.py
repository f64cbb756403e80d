"""Tasks: the reference trajectories (:mod:`~eddy_gym.tasks.trajectories`: the paper's cube, hold,
random paths) and the metrics a trial is scored by (:mod:`~eddy_gym.tasks.metrics`: RMSE,
coil-switching events, mean power)."""
