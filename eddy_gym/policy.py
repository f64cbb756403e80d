"""The policy contract shared by the simulator, the RL agents and the hardware bridge.

Light on purpose: numpy only (no envs, no compiled kernels), so a policy
package or the bridge can import it cheaply.

* :class:`Policy`: Stable-Baselines3's ``predict(observation, state=None,
  episode_start=None, deterministic=True)`` plus ``reset(mask=None)``.  A
  policy resets its controllers only when told: ``episode_start`` true for a
  row, or ``reset``.  It never guesses a new episode from the observed time.
* :class:`EstimatingPolicy`: the optional ``position_estimate()`` of a policy
  that keeps a state estimate (the baselines' EKF); evaluation records it.
* :class:`EnvSpec`: what a policy must agree on with the env (or the rig) it
  runs on: system, number of coils, current limit, control rate and the
  observation layout.  :func:`check_spec` turns a mismatch into a one-line
  ``ValueError`` before the first step.
* :func:`actions_to_currents` and :func:`currents_to_actions`: the one
  conversion between normalised actions in [-1, 1] and coil currents (A).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Policy",
    "EstimatingPolicy",
    "EnvSpec",
    "check_spec",
    "privileged_fields",
    "actions_to_currents",
    "currents_to_actions",
]


@runtime_checkable
class Policy(Protocol):
    """What every policy offers (the baselines, a trained agent, an ONNX model).

    ``predict`` takes one observation (D,) or a batch (N, D) and returns
    normalised actions of the same leading shape, and a recurrent state (or
    None).  ``episode_start`` (bool or (N,) bools) restarts those rows' episodes.
    ``reset(mask=None)`` restarts every row (None) or those in ``mask`` (N,) at
    the next ``predict``.
    """

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[Any, Any]: ...

    def reset(self, mask: NDArray[np.bool_] | None = None) -> None: ...


@runtime_checkable
class EstimatingPolicy(Protocol):
    """Optional: a policy that keeps its own estimate of the sample's position."""

    def position_estimate(self) -> NDArray[np.float64] | None:
        """The estimate (N, 3) (m) of every row after the last ``predict``, or None."""
        ...


@dataclass(frozen=True)
class EnvSpec:
    """What a policy and the env (or rig) it runs on must agree on.

    :param system: coil-system name
    :param n_coils: number of coils (the action size)
    :param current_limit: the current that action 1.0 means (A)
    :param control_hz: control rate (Hz)
    :param layout: observation fields as (name, size, scale)
    :param centre: workspace centre the positions are relative to (m)
    """

    system: str
    n_coils: int
    current_limit: float
    control_hz: float
    layout: tuple[tuple[str, int, float], ...]
    centre: tuple[float, float, float]

    @classmethod
    def of(cls, env: Any) -> EnvSpec:
        """The spec of an env, a vector env or any wrapper around one.

        The outermost object in the wrapper chain that has a ``layout`` gives the
        observation layout (a wrapper that changes the observation carries its own).
        """
        layout = _find(env, "layout")
        system = _find(env, "system")
        control_hz = _find(env, "control_hz")
        if layout is None or system is None or control_hz is None:
            raise ValueError(f"{type(env).__name__} is not an eddy-gym environment (no layout, system or control_hz)")
        return cls.from_parts(system.name, layout, float(control_hz))

    @classmethod
    def from_parts(cls, system_name: str, layout: Any, control_hz: float) -> EnvSpec:
        """The spec from a system name, an :class:`~eddy_gym.observation.ObservationLayout` and a rate (Hz)."""
        return cls(
            system=str(system_name),
            n_coils=int(layout.n_coils),
            current_limit=float(layout.current_limit),
            control_hz=float(control_hz),
            layout=layout.signature(),
            centre=tuple(float(c) for c in layout.centre),  # type: ignore[arg-type]
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for model metadata)."""
        d = asdict(self)
        d["layout"] = [list(f) for f in self.layout]
        d["centre"] = list(self.centre)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EnvSpec:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` naming a missing or bad key."""
        try:
            return cls(
                system=str(d["system"]),
                n_coils=int(d["n_coils"]),
                current_limit=float(d["current_limit"]),
                control_hz=float(d["control_hz"]),
                layout=tuple((str(n), int(s), float(c)) for n, s, c in d["layout"]),
                centre=tuple(float(c) for c in d["centre"]),  # type: ignore[arg-type]
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not an environment spec ({exc.__class__.__name__}: {exc})") from None

    def mismatch(self, other: EnvSpec) -> str | None:
        """The first difference from ``other`` as a phrase, or None if they agree."""
        if self.system != other.system:
            return f"system {self.system!r}, not {other.system!r}"
        if self.n_coils != other.n_coils:
            return f"{self.n_coils} coils, not {other.n_coils}"
        if not math.isclose(self.current_limit, other.current_limit, rel_tol=1e-9):
            return f"current limit {self.current_limit:g} A, not {other.current_limit:g} A"
        if not math.isclose(self.control_hz, other.control_hz, rel_tol=1e-9):
            return f"control rate {self.control_hz:g} Hz, not {other.control_hz:g} Hz"
        if self.layout != other.layout:
            mine = [f"{n}({s})" for n, s, _ in self.layout]
            theirs = [f"{n}({s})" for n, s, _ in other.layout]
            if mine == theirs:
                return "other observation scales"
            return f"observation layout {' '.join(mine)}, not {' '.join(theirs)}"
        if not np.allclose(self.centre, other.centre, rtol=0, atol=1e-9):
            return f"workspace centre {np.round(np.array(self.centre) * 1e3, 3).tolist()} mm, not {np.round(np.array(other.centre) * 1e3, 3).tolist()} mm"
        return None


def check_spec(policy: Any, spec: EnvSpec, what: str = "policy") -> Any:
    """Refuse a policy built for another env: a one-line ``ValueError`` naming the difference.

    A policy declares what it was built for as its ``spec`` attribute (an
    :class:`EnvSpec`); one without it is not checked.  Returns the policy.
    """
    own = getattr(policy, "spec", None)
    if own is None:
        return policy
    if not isinstance(own, EnvSpec):
        raise ValueError(f"{what}.spec must be an eddy_gym.policy.EnvSpec, got {type(own).__name__}")
    diff = own.mismatch(spec)
    if diff is not None:
        mine, theirs = privileged_fields(own.layout), privileged_fields(spec.layout)
        if mine and not theirs:
            raise ValueError(
                f"{what} takes privileged input (the simulator's true plant parameters: {mine[0]}, ... "
                f"{len(mine)} fields): it runs only on a simulated env made with privileged=True, never on a rig; "
                "distill it into a student that observes what a rig gives"
            )
        raise ValueError(f"{what} was built for {diff} (the env's): it cannot run on this env")
    return policy


PRIVILEGED_PREFIX = "plant_"
"""Observation fields named so hold the simulator's true plant parameters (an env made with ``privileged=True``)."""


def privileged_fields(layout: Any) -> list[str]:
    """The privileged field names of a layout signature ((name, size, scale), ...)."""
    return [str(name) for name, _, _ in layout if str(name).startswith(PRIVILEGED_PREFIX)]


def actions_to_currents(actions: ArrayLike, current_limit: float) -> NDArray[np.float64]:
    """Commanded currents (A) from normalised actions: ``clip(a, -1, 1) * current_limit``."""
    a = np.asarray(actions, dtype=float)
    return np.maximum(np.minimum(a, 1.0), -1.0) * current_limit


def currents_to_actions(currents: ArrayLike, current_limit: float) -> NDArray[np.float32]:
    """Normalised actions from currents (A), clipped to [-1, 1] (float32)."""
    return np.clip(np.asarray(currents, dtype=float) / current_limit, -1.0, 1.0).astype(np.float32)


def _find(env: Any, name: str) -> Any:
    """The attribute ``name`` of the outermost object in a wrapper chain that has it, or None."""
    obj, seen = env, 0
    while obj is not None and seen < 64:
        value = obj.__dict__.get(name) if hasattr(obj, "__dict__") else None
        if value is None:
            value = getattr(type(obj), name, None)
            value = getattr(obj, name) if isinstance(value, property) else None
        if value is not None:
            return value
        obj = getattr(obj, "env", None) or getattr(obj, "venv", None)  # Gymnasium or SB3 wrappers
        seen += 1
    return None
