"""One row of the PID + SQP controller on its own: the compiled kernels with a batch of one.

:class:`PidSqpController` is the per-row path of :class:`baselines.PidSqpPolicy`
(``compiled=False``): each row updates by its own kernel call, and its state is
readable by name (estimate, force request, currents, rejections) for
diagnostics.  It runs exactly the kernels the batched path runs, so both paths
give the same numbers.
"""

from __future__ import annotations

import warnings
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from baselines.controller_rows import ControllerRows

__all__ = ["PidSqpController"]


class PidSqpController:
    """Row ``index`` of a :class:`~baselines.controller_rows.ControllerRows`: filter -> PID force
    request -> allocation, one observation (D,) at a time.

    ``request`` and ``allocate`` are the two halves of ``act`` (a residual agent adds its
    correction between them).

    :param rows: the rows this one belongs to (their settings and state records)
    :param index: which row
    """

    def __init__(self, rows: ControllerRows, index: int) -> None:
        self.rows = rows
        self.index = int(index)

    @staticmethod
    def _batch(observation: NDArray[np.floating]) -> NDArray[np.float64]:
        """``observation`` (D,) as a batch of one (1, D)."""
        return np.ascontiguousarray(observation, dtype=np.float64).reshape(1, -1)

    @property
    def record(self) -> NDArray[np.void]:
        """This row's state record (a (1,) view of :func:`baselines.compiled_controller.row_dtype`)."""
        return self.rows.rows[self.index : self.index + 1]

    def _value(self, name: str) -> NDArray[Any]:
        """A copy of field ``name`` of this row's record."""
        return np.array(self.record[name][0])

    def reset(self, observation: NDArray[np.floating]) -> None:
        """Start an episode from its first observation (D,), which seeds the filter."""
        self.rows.restart(self._batch(observation), np.ones(1, dtype=bool), self.index)

    def act(self, observation: NDArray[np.floating]) -> NDArray[np.float32]:
        """The actions (n,) (currents / limit in [-1, 1]) for one observation (D,): :meth:`request` then
        :meth:`allocate`."""
        return self.rows.step(self._batch(observation), self.index)[0]

    def request(self, observation: NDArray[np.floating]) -> NDArray[np.float64]:
        """Update the filter with one observation (D,) and return the PID's force request (3,) (N)."""
        self.rows.request(self._batch(observation), self.index)
        return self.force_desired

    def allocate(
        self, observation: NDArray[np.floating], extra_force: NDArray[np.floating] | None = None
    ) -> NDArray[np.float32]:
        """The actions (n,) allocating the last force request plus ``extra_force`` (3,) (N) at the
        estimated position, by the policy's strategy (``observation``: the one of the request)."""
        extra = np.zeros((1, 3)) if extra_force is None else np.asarray(extra_force, dtype=np.float64).reshape(1, 3)
        return self.rows.allocate(self._batch(observation), extra, self.index)[0]

    @property
    def estimate(self) -> NDArray[np.float64]:
        """The present state estimate: position (m), velocity (m/s) and, with the force-scale observer, s."""
        return self._value("x")

    @property
    def force_desired(self) -> NDArray[np.float64]:
        """The PID's last force request (3,) (N)."""
        return self._value("force_desired")

    @property
    def currents(self) -> NDArray[np.float64]:
        """The last allocation's currents (n,) (A)."""
        return self._value("currents")

    @property
    def success(self) -> bool:
        """Whether the last allocation reached its force (the PID integrates only then)."""
        return bool(self._value("success"))

    @property
    def integral(self) -> NDArray[np.float64]:
        """The PID's integral of the position error (3,) (m s)."""
        return self._value("integral")

    @property
    def rejections(self) -> int:
        """Consecutive measurements the filter has gated out (re-acquires at the policy's ``max_rejections``)."""
        return int(self._value("rejections"))

    @property
    def n_rejected(self) -> int:
        """Measurements the filter has rejected as outliers since the episode started."""
        return int(self._value("n_rejected"))

    @property
    def ekf(self) -> SimpleNamespace:
        """Deprecated: a snapshot of the filter state (``x``, ``x_d``, ``p_d``, ``i_d``, ``i_now``,
        ``rejections``, ``n_rejected``, ``position``, ``velocity``, ``scale``); use the controller's
        own properties."""
        warnings.warn(
            "PidSqpController.ekf is deprecated: the row's state is read with estimate, rejections and "
            "n_rejected (the filter runs in the compiled kernels)",
            DeprecationWarning,
            stacklevel=2,
        )
        r = self.record[0]
        x = r["x"].copy()
        return SimpleNamespace(
            x=x,
            x_d=r["x_d"].copy(),
            p_d=r["p_d"].copy(),
            i_d=r["i_d"].copy(),
            i_now=r["i_now"].copy(),
            rejections=int(r["rejections"]),
            n_rejected=int(r["n_rejected"]),
            position=x[:3],
            velocity=x[3:6],
            scale=float(x[6]) if x.shape[0] > 6 else 1.0,
        )

    @property
    def pid(self) -> SimpleNamespace:
        """Deprecated: a snapshot of the PID (``integral``, ``gains``); use :attr:`integral`."""
        warnings.warn(
            "PidSqpController.pid is deprecated: use integral (the PID runs in the compiled kernels)",
            DeprecationWarning,
            stacklevel=2,
        )
        return SimpleNamespace(integral=self.integral, gains=self.rows.pid.gains.copy())
