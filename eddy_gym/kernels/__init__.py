"""Compiled (numba) kernels shared by the plant and the controllers.

- :mod:`~eddy_gym.kernels.fastfield`: the calibration's field, gradient and force at a point.
- :mod:`~eddy_gym.kernels.small_linalg`: fixed-order small linear algebra (no BLAS/LAPACK), so
  that a trial's numbers do not depend on the BLAS library or its threads.
- :mod:`~eddy_gym.kernels.cache`: keeps numba's on-disk cache consistent with the sources.

This package's ``__init__`` imports nothing, so :mod:`~eddy_gym.kernels.cache` loads without numba.
"""
