"""Sensing: the three calibrated pinhole cameras, their noise, latency, dropouts and outliers, DLT
triangulation and the camera file (:mod:`~eddy_gym.sensing.cameras`; numpy only)."""
