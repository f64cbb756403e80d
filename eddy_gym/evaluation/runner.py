"""Run any policy on a trajectory for N trials and score it as the paper does.

Policy-agnostic: anything with the :class:`eddy_gym.policy.Policy` contract
works (the baselines, a trained agent).  Each trial is one episode seeded with
``seed + trial``.  A policy that takes batches (``supports_batch = True``, as
the baselines do) runs the trials of a condition together in the batched env,
``batch_size`` at a time, with results identical to running them one by one;
any other policy, or a custom ``make_env`` (wrapped envs: action levels, frame
stacks), runs them one at a time through the same loop.

Each trial's telemetry (time, reference, true, measured and estimated
position, commanded and actual currents, switch flags) is kept in SI, one row
per control update; a row's estimate is the one the policy made from that
update's observation (the last row has none);
``on_trial`` is called as each trial finishes, so results can be written as
they come (:class:`eddy_gym.evaluation.run_folder.RunFolder`).  A ``stop`` callable ends
the run early between control updates, keeping the finished trials
(``Evaluation.complete`` is then False).

Metrics (mm, A^2; aggregates over trials not lost):

* ``rmse_mm``: RMS 3-D distance of the true position to the reference after the settle;
* ``rmse_est_mm``: the same for the policy's own position estimate, where it has one;
* ``switches``: coil-switching events on the commanded currents;
* ``switches_actual``: the same detector on the actual (lagged) currents, after the settle;
* ``mean_power_A2``: mean I.I of the commanded currents;
* ``return``: the episode's summed reward (the env's own; over every trial, lost ones included,
  whose return carries the loss cost);
* a lost trial has no ``rmse_mm``: its ``rmse_until_lost_mm`` (after the settle, or from the
  start if it was lost during the settle) and ``lost_at_s`` are reported.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eddy_gym.evaluation.compute_environment import compute_environment
from eddy_gym.policy import EnvSpec, EstimatingPolicy, Policy, check_spec
from eddy_gym.tasks.metrics import count_switches, mean_power, rmse_mm

__all__ = ["TrialResult", "Evaluation", "run_trial", "run_trials", "evaluate", "summarize", "MAX_TRIALS", "MAX_SEED"]

MAX_TRIALS = 10_000
"""Most trials one evaluation runs (results stream to disk; memory stays flat without telemetry)."""
MAX_SEED = 2**63 - 1
"""Largest trial seed (numpy seeds are non-negative integers; trial k uses seed + k)."""

_TELEMETRY = ("t", "ref", "pos", "meas", "est", "i_cmd", "i_act", "switch", "latency", "weight")


@dataclass
class TrialResult:
    """One trial: metrics (mm, A^2) and its telemetry arrays (SI; empty if not kept)."""

    seed: int
    rmse_mm: float | None
    rmse_until_lost_mm: float | None
    switches: int
    mean_power_A2: float
    lost: bool
    duration_s: float
    telemetry: dict[str, NDArray[np.float64]] = field(repr=False, default_factory=dict)
    rmse_est_mm: float | None = None
    switches_actual: int = 0
    episode_return: float | None = None
    """The episode's summed reward (the env's own reward; a lost trial's includes its loss cost)."""

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "seed": self.seed,
            "rmse_mm": self.rmse_mm,
            "rmse_est_mm": self.rmse_est_mm,
            "switches": self.switches,
            "switches_actual": self.switches_actual,
            "mean_power_A2": self.mean_power_A2,
            "lost": self.lost,
        }
        if self.episode_return is not None:
            out["return"] = self.episode_return
        if self.lost:
            out["rmse_until_lost_mm"] = self.rmse_until_lost_mm
            out["lost_at_s"] = round(self.duration_s, 3)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrialResult:
        """The trial that :meth:`as_dict` wrote (no telemetry; ``duration_s`` is NaN unless it was lost).

        :raises ValueError: a key is missing or has the wrong type
        """
        try:
            seed = d["seed"]
            if isinstance(seed, bool) or not isinstance(seed, int):
                raise TypeError(f"seed {seed!r} is not an integer")

            def number(key: str) -> float | None:
                v = d.get(key)
                return None if v is None else float(v)

            lost = bool(d["lost"])
            return cls(
                seed=seed,
                rmse_mm=number("rmse_mm"),
                rmse_until_lost_mm=number("rmse_until_lost_mm") if lost else None,
                switches=int(d["switches"]),
                mean_power_A2=float(d["mean_power_A2"]),
                lost=lost,
                duration_s=float(d["lost_at_s"]) if lost else math.nan,
                rmse_est_mm=number("rmse_est_mm"),
                switches_actual=int(d.get("switches_actual", 0)),
                episode_return=number("return"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not a trial record ({exc!r}): {d!r}") from None


@dataclass
class Evaluation:
    """All trials of one condition (``complete`` is False if the run was stopped early)."""

    system: str
    trajectory: str
    policy: str
    strategy: str | None
    trials: list[TrialResult]
    config: dict[str, Any] = field(default_factory=dict)
    complete: bool = True

    def summary(self) -> dict[str, Any]:
        return summarize(self)


def _stats(values: Sequence[float | None]) -> dict[str, float | None]:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return {"mean": None, "std": None}
    return {"mean": float(np.mean(v)), "std": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0}


def summarize(ev: Evaluation) -> dict[str, Any]:
    """The ``summary.json`` document (see docs/evaluation.md); aggregates over trials not lost."""
    kept = [t for t in ev.trials if not t.lost]
    return {
        "system": ev.system,
        "trajectory": ev.trajectory,
        "policy": ev.policy,
        "strategy": ev.strategy,
        "complete": ev.complete,
        "trials": [t.as_dict() for t in ev.trials],
        "rmse_mm": _stats([t.rmse_mm for t in kept]),
        "rmse_est_mm": _stats([t.rmse_est_mm for t in kept]),
        "switches": _stats([t.switches for t in kept]),
        "switches_actual": _stats([t.switches_actual for t in kept]),
        "mean_power_A2": _stats([t.mean_power_A2 for t in kept]),
        "return": _stats([t.episode_return for t in ev.trials]),
        "lost_trials": len(ev.trials) - len(kept),
        "config": ev.config,
        "environment": compute_environment(),
    }


class _Recorder:
    """Telemetry of N trials, one row per control update, preallocated for ``steps`` updates."""

    def __init__(self, n: int, steps: int, n_coils: int) -> None:
        shapes = {"t": (), "ref": (3,), "pos": (3,), "meas": (3,), "est": (3,), "i_cmd": (n_coils,)}
        shapes.update({"i_act": (n_coils,), "switch": (), "latency": (), "weight": ()})
        self.data = {k: np.full((steps, n) + shapes[k], np.nan) for k in _TELEMETRY}
        self.length = np.zeros(n, dtype=np.int64)
        self._step = 0

    def estimate(self, rows: NDArray[np.bool_], estimate: NDArray[np.float64] | None) -> None:
        """The policy's estimate made from the last recorded update's observation: it belongs to that row."""
        k = self._step - 1
        if estimate is not None and 0 <= k < len(self.data["t"]):
            self.data["est"][k, rows] = np.asarray(estimate)[rows]

    def add(self, rows: NDArray[np.bool_], info: dict[str, Any]) -> None:
        k = self._step
        if k >= len(self.data["t"]):
            return
        d = self.data
        d["t"][k] = info["time"]
        d["ref"][k] = info["reference"]
        d["pos"][k] = info["position"]
        d["meas"][k] = info["measurement"]
        d["i_cmd"][k] = info["currents_commanded"]
        d["i_act"][k] = info["currents"]
        d["switch"][k] = info["coil_switch"]
        d["latency"][k] = info["measurement_latency"]
        d["weight"][k] = info["weight"]
        self.length[rows] = k + 1
        self._step += 1

    def trial(self, i: int) -> dict[str, NDArray[np.float64]]:
        n = int(self.length[i])
        return {k: v[:n, i].copy() for k, v in self.data.items()}


def _score(
    seed: int, tel: dict[str, NDArray[np.float64]], lost: bool, settle: float, dt: float, limit: float
) -> TrialResult:
    t = tel["t"]
    rmse = rmse_mm(t, tel["pos"], tel["ref"], settle)
    if lost and not math.isfinite(rmse) and len(t):  # lost during the settle: the error from the start
        rmse = rmse_mm(t, tel["pos"], tel["ref"], 0.0)
    est_ok = np.isfinite(tel["est"]).all(axis=1)
    rmse_est = rmse_mm(t[est_ok], tel["est"][est_ok], tel["ref"][est_ok], settle) if est_ok.any() else math.nan
    after = t >= settle - 1e-9
    return TrialResult(
        seed=seed,
        rmse_mm=None if lost or not math.isfinite(rmse) else rmse,
        rmse_until_lost_mm=(rmse if math.isfinite(rmse) else None) if lost else None,
        switches=count_switches(tel["i_cmd"], dt, limit) if len(t) else 0,
        mean_power_A2=mean_power(tel["i_cmd"]) if len(t) else 0.0,
        lost=lost,
        duration_s=float(t[-1]) if len(t) else 0.0,
        telemetry=tel,
        rmse_est_mm=None if lost or not math.isfinite(rmse_est) else rmse_est,
        switches_actual=count_switches(tel["i_act"][after], dt, limit) if after.any() else 0,
    )


class _SingleAsBatch:
    """A single (possibly wrapped) env seen as a batch of one."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.unwrapped = env.unwrapped

    def reset(self, seeds: Sequence[int], options: dict[str, Any] | None) -> tuple[NDArray, dict[str, Any]]:
        obs, info = self.env.reset(seed=int(seeds[0]), options=options)
        return np.asarray(obs)[None], info

    def step(self, actions: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray, dict[str, Any]]:
        obs, r, te, tr, info = self.env.step(np.asarray(actions)[0])
        return np.asarray(obs)[None], np.array([r]), np.array([te]), np.array([tr]), info  # info broadcasts as row 0


class _VectorBatch:
    """The batched env, its trials reset together and never auto-reset."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.unwrapped = env.unwrapped

    def reset(self, seeds: Sequence[int], options: dict[str, Any] | None) -> tuple[NDArray, dict[str, Any]]:
        return self.env.reset(seed=[int(s) for s in seeds], options=options)

    def step(self, actions: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray, dict[str, Any]]:
        return self.env.step(actions)


def _run(
    benv: _SingleAsBatch | _VectorBatch,
    policy: Policy,
    seeds: Sequence[int],
    options: dict[str, Any] | None = None,
    on_trial: Callable[[TrialResult], None] | None = None,
    stop: Callable[[], bool] | None = None,
    keep_telemetry: bool = True,
) -> list[TrialResult]:
    """Run one episode per seed in ``benv`` to its end; the finished trials, in seed order."""
    sim = benv.unwrapped.sim
    check_spec(policy, EnvSpec.of(benv.env))
    obs, _ = benv.reset(seeds, options)
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()
    n = len(seeds)
    rec = _Recorder(n, sim.max_steps, sim.system.n_coils)
    done = np.zeros(n, dtype=bool)
    results: dict[int, TrialResult] = {}
    start = np.ones(n, dtype=bool)
    estimating = isinstance(policy, EstimatingPolicy)
    settle, dt, limit = sim.trajectory(0).settle, sim.dt, sim.system.current_limit
    returns = np.zeros(n)
    while not done.all():
        if stop is not None and stop():
            break
        action, _ = policy.predict(obs, episode_start=start, deterministic=True)
        if estimating:
            rec.estimate(~done, policy.position_estimate())  # type: ignore[attr-defined]
        start[:] = False
        obs, reward, terminated, truncated, info = benv.step(np.asarray(action, dtype=np.float32).reshape(n, -1))
        rec.add(~done, info)
        returns[~done] += np.asarray(reward, dtype=float).reshape(n)[~done]
        finished = ~done & (np.asarray(terminated) | np.asarray(truncated))
        done |= finished
        for i in np.nonzero(finished)[0]:
            res = _score(int(seeds[int(i)]), rec.trial(int(i)), bool(terminated[i]), settle, dt, limit)
            res.episode_return = float(returns[i])
            if on_trial is not None:
                on_trial(res)
            if not keep_telemetry:
                res.telemetry = {}
            results[int(i)] = res
    return [results[i] for i in sorted(results)]


def run_trial(env: Any, policy: Policy, seed: int, options: dict[str, Any] | None = None) -> TrialResult:
    """Run one episode of a single env (possibly wrapped) to its end; ``episode_start`` on the first step."""
    return _run(_SingleAsBatch(env), policy, [seed], options)[0]


def run_trials(vec_env: Any, policy: Policy, seeds: Sequence[int]) -> list[TrialResult]:
    """Run one episode per seed together in a batched env (``num_envs == len(seeds)``, autoreset disabled)."""
    if vec_env.num_envs != len(seeds):
        raise ValueError(f"the batched env has {vec_env.num_envs} trials, got {len(seeds)} seeds")
    return _run(_VectorBatch(vec_env), policy, seeds)


def _subset(seeds: Sequence[int], seed: int, trials: int) -> list[int]:
    """``seeds`` sorted, checked to be distinct integers in ``seed .. seed + trials - 1``."""
    out: list[int] = []
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not seed <= s < seed + trials:
            raise ValueError(f"seeds must be integers in [{seed}, {seed + trials - 1}], got {s!r}")
        out.append(int(s))
    if len(set(out)) != len(out):
        raise ValueError(f"seeds must be distinct, got {sorted(out)}")
    return sorted(out)


def evaluate(
    policy: Policy | Callable[[], Policy],
    system: Any = "5coil",
    trajectory: str = "cube",
    trials: int = 5,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    policy_name: str = "policy",
    strategy: str | None = None,
    progress: bool = True,
    system_name: str | None = None,
    make_env: Callable[[], Any] | None = None,
    batch_size: int | None = 10,
    on_trial: Callable[[TrialResult], None] | None = None,
    stop: Callable[[], bool] | None = None,
    keep_telemetry: bool = True,
    seeds: Sequence[int] | None = None,
) -> Evaluation:
    """Run ``trials`` episodes (seeds ``seed .. seed + trials - 1``), or only those of them in ``seeds``.

    :param policy: a policy, or a zero-argument factory called once
    :param system: coil system (name, path or :class:`~eddy_gym.CoilSystem`)
    :param env_kwargs: extra :class:`~eddy_gym.EddySphereEnv` arguments (``randomize``, ``camera_noise``, ...)
    :param system_name: how ``summary.json`` names the system (default: ``system`` if a string, else its name)
    :param make_env: a zero-argument factory of the (possibly wrapped) single env to run in;
        default ``EddySphereEnv(system, trajectory=trajectory, **env_kwargs)``
    :param batch_size: most trials run together when the policy takes batches and ``make_env``
        is not given (None or 1: one at a time)
    :param on_trial: called with each :class:`TrialResult` as its trial finishes
    :param stop: polled between control updates; True ends the run, keeping finished trials
    :param keep_telemetry: keep each trial's telemetry arrays in the result
    :param seeds: run only these seeds, each in ``seed .. seed + trials - 1`` (to finish an
        interrupted run; a trial's numbers do not depend on the batch it runs in), in increasing
        order; an empty list runs nothing. ``config`` still records ``seed`` and ``trials``, and
        ``complete`` says whether every seed given finished. None: every seed
    :raises ValueError: bad ``trials``, ``seed`` or ``seeds``, or a policy built for another env
    """
    from eddy_gym.calibration import load_system
    from eddy_gym.envs.eddy_sphere import EddySphereEnv
    from eddy_gym.envs.vector import EddySphereVectorEnv

    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or not 1 <= trials <= MAX_TRIALS:
        raise ValueError(f"trials must be an integer in [1, {MAX_TRIALS}], got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= MAX_SEED - trials:
        raise ValueError(f"seed must be an integer in [0, {MAX_SEED - trials}] for {trials} trials, got {seed!r}")
    label = system_name or (system if isinstance(system, str) else getattr(system, "name", str(system)))
    pol: Any = policy() if callable(policy) and not hasattr(policy, "predict") else policy
    kwargs = dict(env_kwargs or {})
    todo = [int(seed) + k for k in range(int(trials))] if seeds is None else _subset(seeds, int(seed), int(trials))
    batched = make_env is None and bool(getattr(pol, "supports_batch", False)) and (batch_size or 1) > 1
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=len(todo),
            desc=f"{policy_name}{'/' + strategy if strategy else ''} on {label} {trajectory}",
            unit="trial",
        )

    def finished(res: TrialResult) -> None:
        if bar is not None:
            bar.update(1)
        if on_trial is not None:
            on_trial(res)

    results: list[TrialResult] = []
    try:
        if batched:
            size = int(batch_size or 1)
            for k in range(0, len(todo), size):
                chunk = todo[k : k + size]
                vec = EddySphereVectorEnv(
                    num_envs=len(chunk), system=system, trajectory=trajectory, autoreset_mode="Disabled", **kwargs
                )
                results += _run(_VectorBatch(vec), pol, chunk, None, finished, stop, keep_telemetry)
                if stop is not None and stop():
                    break
        elif todo:
            env = make_env() if make_env is not None else EddySphereEnv(system, trajectory=trajectory, **kwargs)
            for s in todo:
                results += _run(_SingleAsBatch(env), pol, [s], None, finished, stop, keep_telemetry)
                if stop is not None and stop():
                    break
    finally:
        if bar is not None:
            bar.close()
    config = {
        "seed": int(seed),
        "trials": int(trials),
        "env_kwargs": {k: repr(v) for k, v in kwargs.items()},
        "batched": batched,
        "current_limit": float(load_system(system).current_limit),
    }
    if isinstance(getattr(pol, "observer", None), str):
        config["observer"] = pol.observer  # the pid-sqp policy's observer (paper or force-scale)
    if isinstance(getattr(pol, "start", None), str):
        config["start"] = pol.start  # the pid-sqp policy's start currents (island or zero)
    if isinstance(getattr(pol, "tuning_name", None), str):
        config["tuning"] = pol.tuning_name  # the pid-sqp policy's loop tuning (paper or tuned)
    return Evaluation(
        str(label), trajectory, policy_name, strategy, results, config, complete=len(results) == len(todo)
    )
