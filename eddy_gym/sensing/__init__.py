"""Sensing: the three calibrated pinhole cameras, their noise, latency, dropouts and outliers, DLT
triangulation and the camera file (:mod:`~eddy_gym.sensing.cameras`; numpy only).

The frame rate lives here, not in ``cameras``, so that ``import eddy_gym`` (which registers the
envs at their default control rate) does not import the camera code and its YAML reader."""

FRAME_RATE_HZ = 30.0
"""The cameras' frame rate (Hz), assumed (the paper states no camera or control rate); the
control loop runs one update per frame (:data:`eddy_gym.envs.registration.CONTROL_HZ`)."""
