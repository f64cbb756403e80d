"""Baseline controller benchmarks (targets in docs/benchmarks.md), measured in one run.

1. Force allocation along the cube: our compiled SQP vs scipy SLSQP (warm-started, analytic
   Jacobians, actuation computed once per solve) and vs the same SQP with qpsolvers' dense
   backends for the subproblem: time per solve, success rate, objective.  Target: >= 10x faster
   than SLSQP at equal quality, >= 99.5% success along the cube.  Then random requests, many out of
   reach, with and without the stall test that ends a failed SQP start early.
2. A full control step (EKF + PID + allocation, one observation in, one action out): median,
   for the per-row path (the compiled kernels, a batch of one per row) and the batched compiled path.  Target < 0.2 ms.
3. The island search at one point, cold and warm (3 mm from the last search).  Targets < 1 s
   cold, <= 50 ms warm (bench_island_search measures the warm search along the cube).
4. A 5-trial cube evaluation of pid-sqp/min-delta: trials one at a time with the per-row
   controller, together in the batched env with the per-row controller, and together with the
   compiled batched controller (the default).  Target < 30 s; batched compiled < 2 s.

Run: ``python -m benchmarks.bench_baseline``.
"""

from __future__ import annotations

import time

import numpy as np
import qpsolvers

import eddy_gym
from baselines import ForceAllocator, IslandSearch, PidSqpPolicy, stable_islands
from baselines.allocation import solve_with_slsqp
from benchmarks.common import machine
from eddy_gym.evaluation import evaluate, run_trial


def record_cube_problems(strategy: str = "min-delta"):
    """(position, desired force, reference, warm start) of every allocation of one cube trial."""
    policy = PidSqpPolicy("5coil", strategy, compiled=False)  # a controller per row: its state by name
    problems = []

    def recording(observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation, dtype=float).reshape(1, -1)
        policy.request(obs, episode_start)
        ctrl = policy.controller
        warm = ctrl.currents  # the allocation's warm start: the last currents (or the start's)
        if strategy == "reference":
            reference = policy.plan.at(float(policy.layout.decode(obs)["time"][0]))
        else:
            reference = warm if strategy == "min-delta" else np.zeros_like(warm)
        problems.append((ctrl.estimate[:3], ctrl.force_desired, reference, warm))
        actions = policy.allocate(np.zeros((1, 3)))
        return (actions[0] if np.ndim(observation) == 1 else actions), state

    policy.predict = recording  # type: ignore[method-assign]
    run_trial(eddy_gym.EddySphereEnv("5coil"), policy, seed=0)
    return problems


def allocation(problems) -> None:
    system = eddy_gym.load_system("5coil")
    alpha = PidSqpPolicy("5coil").model.alpha
    ours = ForceAllocator(system, alpha)
    rows = []

    def run(name, solve):
        t0 = time.perf_counter()
        out = [solve(*pr) for pr in problems]
        dt = (time.perf_counter() - t0) / len(problems)
        ok = [res <= max(1e-9, 1e-6 * np.linalg.norm(pr[1])) for (_, res), pr in zip(out, problems)]
        obj = np.mean([float((x - pr[2]) @ (x - pr[2])) for (x, _), pr in zip(out, problems)])
        rows.append((name, dt, np.mean(ok), obj))

    def ours_solve(p, fd, ref, x0):
        r = ours.solve(p, fd, reference=ref, initial=x0)
        return r.currents, r.residual

    ours_solve(*problems[0])  # compile
    run("eddy-gym SQP (compiled KKT)", ours_solve)
    run("scipy SLSQP", lambda p, fd, ref, x0: solve_with_slsqp(system, alpha, p, fd, ref, x0))
    sub = problems[:: max(1, len(problems) // 300)]
    mine = [ours.solve(p, fd, reference=ref, initial=x0) for p, fd, ref, x0 in sub]
    rows.append(
        (
            f"eddy-gym SQP on the same {len(sub)} problems",
            float("nan"),
            np.mean([r.success for r in mine]),
            np.mean([r.objective for r in mine]),
        )
    )
    for backend in [b for b in qpsolvers.dense_solvers if b in qpsolvers.available_solvers]:
        generic = ForceAllocator(system, alpha, solver=f"qpsolvers:{backend}", n_fallback_starts=0)
        t0 = time.perf_counter()
        res = [generic.solve(p, fd, reference=ref, initial=x0) for p, fd, ref, x0 in sub]
        dt = (time.perf_counter() - t0) / len(sub)
        rows.append(
            (
                f"SQP with qpsolvers:{backend} ({len(sub)} problems)",
                dt,
                np.mean([r.success for r in res]),
                np.mean([r.objective for r in res]),
            )
        )
    base = rows[1][1]
    print(f"allocation along one cube trial ({len(problems)} solves, min-delta):")
    for name, dt, ok, obj in rows:
        speed = "" if np.isnan(dt) else f"{dt * 1e6:9.1f} us/solve  {base / dt:6.1f}x vs SLSQP"
        print(f"  {name:45s} {speed:36s}  success {ok * 100:6.2f}%  mean objective {obj:.4g} A^2")


def out_of_reach(n: int = 1500, seed: int = 0) -> None:
    """Requests of 10-400 uN at random points (many out of reach), from no, zero and random warm
    starts: time per solve with the stall test and without (every start runs 40 iterations), and
    whether the answers agree."""
    system = eddy_gym.load_system("5coil")
    alpha = PidSqpPolicy("5coil").model.alpha
    rng = np.random.default_rng(seed)
    ws = system.workspace
    problems = []
    for _ in range(n):
        p = ws[:, 0] + (ws[:, 1] - ws[:, 0]) * (0.1 + 0.8 * rng.random(3))
        d = rng.normal(size=3)
        kind = int(rng.integers(3))
        warm = None if kind == 0 else (np.zeros(5) if kind == 1 else rng.uniform(-60, 60, 5))
        problems.append((p, d / np.linalg.norm(d) * rng.uniform(10e-6, 400e-6), warm))
    results = {}
    for stall in (0, ForceAllocator(system, alpha).stall_iterations):
        al = ForceAllocator(system, alpha, stall_iterations=stall)
        al.solve(*problems[0][:2])
        out, times = [], []
        for p, fd, warm in problems:
            t0 = time.perf_counter()
            out.append(al.solve(p, fd, initial=warm))
            times.append(time.perf_counter() - t0)
        results[stall] = (out, np.array(times))
    (old, t_old), (new, t_new) = results.values()
    ok = np.array([r.success for r in old])
    same = np.array([np.array_equal(a.currents, b.currents) for a, b in zip(old, new)])
    worse = max((b.residual - a.residual) / max(a.residual, 1e-30) for a, b in zip(old, new))
    print(f"allocation of {n} random requests, {ok.mean() * 100:.1f}% reachable (stall test off -> on):")
    print(f"  reachable: {t_old[ok].mean() * 1e6:.1f} -> {t_new[ok].mean() * 1e6:.1f} us/solve "
          f"({t_old[ok].mean() / t_new[ok].mean():.2f}x), currents identical in {same[ok].mean() * 100:.1f}%")  # fmt: skip
    print(f"  out of reach: {t_old[~ok].mean() * 1e6:.1f} -> {t_new[~ok].mean() * 1e6:.1f} us/solve "
          f"({t_old[~ok].mean() / t_new[~ok].mean():.2f}x); SQP iterations "
          f"{np.mean([r.iterations for r, k in zip(old, ok) if not k]):.0f} -> "
          f"{np.mean([r.iterations for r, k in zip(new, ok) if not k]):.0f}; largest relative residual change "
          f"{worse:+.1e}; success changed in {sum(a.success != b.success for a, b in zip(old, new))}")  # fmt: skip


def control_step() -> None:
    import gymnasium as gym

    cases = [(s, c, "paper") for s in ("min-delta", "min-power", "reference") for c in (False, True)]
    cases += [("min-delta", c, "force-scale") for c in (False, True)]
    for strategy, compiled, observer in cases:
        policy = PidSqpPolicy("5coil", strategy, compiled=compiled, observer=observer)
        env = gym.make("EddySphere-5coil-v0")
        obs, _ = env.reset(seed=0)
        times = []
        for k in range(3270):
            t0 = time.perf_counter()
            a, _ = policy.predict(obs, episode_start=k == 0)
            times.append(time.perf_counter() - t0)
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
        t = np.array(times[30:]) * 1e3
        print(
            f"control step (EKF + PID + allocation), {strategy:9s} {'compiled' if compiled else 'per-row '}"
            f"{' force-scale' if observer != 'paper' else ''}: median {np.median(t):.3f} ms, p95 {np.percentile(t, 95):.3f} ms, max {t.max():.2f} ms (target median < 0.2 ms)"
        )


def islands() -> None:
    for name in ("5coil", "4coil"):
        s = eddy_gym.load_system(name)
        alpha = PidSqpPolicy(name).model.alpha
        c = s.workspace_center
        stable_islands(s, c, [0, 0, 56e-6], alpha, n_starts=2, warm=False)
        t0 = time.perf_counter()
        found = stable_islands(s, c, [0, 0, 56e-6], alpha, warm=False)
        cold = time.perf_counter() - t0
        search = IslandSearch(s, alpha)
        search(c, [0, 0, 56e-6])
        t0 = time.perf_counter()
        warm = search(c + np.array([2e-3, -2e-3, 1e-3]), [0, 0, 56e-6])
        warm_s = time.perf_counter() - t0
        print(
            f"island search at the {name} centre: cold {cold * 1e3:.0f} ms, {len(found)} islands (target < 1 s); "
            f"warm, 3 mm from the last: {warm_s * 1e3:.0f} ms, {len(warm)} islands ({cold / warm_s:.1f}x; target <= 50 ms)"
        )


def cube_evaluation() -> None:
    runs = [
        ("one at a time, per-row controller", False, 1, "paper"),
        ("batched env, per-row controller", False, 10, "paper"),
        ("batched env, compiled controller (default)", True, 10, "paper"),
        ("batched env, compiled, force-scale observer", True, 10, "force-scale"),
    ]
    for label, compiled, batch, observer in runs:
        policy = PidSqpPolicy("5coil", "min-delta", compiled=compiled, observer=observer)
        evaluate(policy, "5coil", "hold", 2, 0, env_kwargs={"trajectory_kwargs": {"duration": 11.0}}, progress=False)
        t0 = time.perf_counter()
        s = evaluate(policy, "5coil", "cube", 5, 0, progress=False, batch_size=batch).summary()
        print(
            f"5-trial cube evaluation, {label:44s}: {time.perf_counter() - t0:5.2f} s, RMSE {s['rmse_mm']['mean']:.4f} mm "
            "(target < 30 s; batched compiled < 2 s)"
        )


def main() -> None:
    print(f"machine: {machine()}")
    allocation(record_cube_problems())
    out_of_reach()
    control_step()
    islands()
    cube_evaluation()


if __name__ == "__main__":
    main()
