"""Shared ``predict`` plumbing of the baselines' policies: one controller per observation row.

A policy following :class:`eddy_gym.policy.Policy` takes a batch of observations
(N, D) and keeps one controller per row; a controller restarts only when told
(``episode_start`` true for its row, or ``reset``).  Each policy carries the
:class:`eddy_gym.policy.EnvSpec` it was built for (``spec``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from eddy_gym.calibration import CoilSystem
from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.observation import ObservationLayout
from eddy_gym.policy import EnvSpec, currents_to_actions

__all__ = ["BatchedPolicy"]


class BatchedPolicy:
    """Shared ``predict`` plumbing: one controller per observation row.

    The batch size is fixed by the first ``predict`` after construction or
    :meth:`reset`; a batch of another size is refused unless every row starts
    an episode.  A row's controller restarts only when told: ``episode_start``
    true for it, or :meth:`reset`.

    :param system: the coil system the policy controls
    :param control_hz: the control rate it was designed for (Hz)
    """

    supports_batch = True
    """``predict`` takes a batch (N, D), one controller per row."""

    def __init__(self, system: CoilSystem, control_hz: float = CONTROL_HZ) -> None:
        self.system = system
        self.control_hz = float(control_hz)
        self.layout = ObservationLayout.of(system)
        self.spec = EnvSpec.from_parts(system.name, self.layout, self.control_hz)
        self._controllers: list[Any] = []
        self._n_rows = 0
        self._pending = np.zeros(0, dtype=bool)

    def _new_controller(self) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def _new_rows(self, n: int) -> None:
        """Fresh controllers for a batch of ``n`` rows."""
        self._controllers = [self._new_controller() for _ in range(n)]

    def _act(self, batch: NDArray[np.float64], restart: NDArray[np.bool_]) -> NDArray[np.float32]:
        """Actions (N, n) for a batch; rows in ``restart`` start a new episode first."""
        decoded = self.layout.decode(batch)
        out = np.empty((len(batch), self.system.n_coils), dtype=np.float32)
        for k in range(len(batch)):
            row = {name: value[k] for name, value in decoded.items()}
            ctrl = self._controllers[k]
            if restart[k]:
                ctrl.reset(row)
            out[k] = currents_to_actions(ctrl.act(row), self.system.current_limit)
        return out

    def reset(self, mask: NDArray[np.bool_] | None = None) -> None:
        """Restart every row (``mask`` None: the next batch may have any size) or the rows in ``mask``."""
        if mask is None:
            self._n_rows = 0
            self._pending = np.zeros(0, dtype=bool)
            return
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.shape != self._pending.shape:
            raise ValueError(f"reset mask has {m.size} rows; the policy holds {self._n_rows} controllers")
        self._pending |= m

    def predict(
        self,
        observation: NDArray[np.floating],
        state: Any = None,
        episode_start: NDArray[np.bool_] | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Actions (normalised currents in [-1, 1]) for one observation (D,) or a batch (N, D)."""
        batch, restart, single = self._prepare(observation, episode_start)
        out = self._act(batch, restart)
        return (out[0] if single else out), state

    def _prepare(
        self, observation: NDArray[np.floating], episode_start: NDArray[np.bool_] | bool | None
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], bool]:
        """Check a batch, size the rows to it; returns (batch (N, D), rows to restart, was it one row)."""
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[-1] != self.layout.size:
            raise ValueError(
                f"observation must have {self.layout.size} entries for {self.system.n_coils} coils, got shape {obs.shape}"
            )
        if not np.all(np.isfinite(batch)):
            raise ValueError("observation contains NaN or inf")
        n = len(batch)
        starts = (
            np.zeros(n, dtype=bool)
            if episode_start is None
            else np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
        )
        if n != self._n_rows:  # new, after reset(), or another batch size
            if self._n_rows and not starts.all():
                raise ValueError(
                    f"batch of {n} observations, but the policy holds {self._n_rows} controllers: "
                    "call reset() or start every row's episode"
                )
            self._new_rows(n)
            self._n_rows = n
            self._pending = np.ones(n, dtype=bool)
        restart = starts | self._pending
        self._pending[:] = False
        return batch, restart, single

    def position_estimate(self) -> NDArray[np.float64] | None:
        """Each row's position estimate (N, 3) (m) after the last ``predict``, or None if it keeps none."""
        if not self._n_rows or not hasattr(self._controllers[0], "estimate"):
            return None
        return np.array([c.estimate[:3] for c in self._controllers])

    @property
    def controller(self) -> Any:
        """The first row's controller (diagnostics: estimate, desired force, allocation result)."""
        if not self._n_rows:
            raise RuntimeError("the policy has no controller yet: call predict() first")
        return self._controllers[0]
