"""``identify`` on rig-plant telemetry: how often the force scale and the weight come back within 15%.

For each seed: one trial of the paper's controller on the rig plant (the stand-in for a real
rig), identified from its telemetry alone (the rig's columns, no ``true_*``) with each
``--calibration`` choice, against the trial's true plant parameters. Prints one row per choice:
how many trials have the force scale, the weight, both within 15% and the lag within 20%, and the
median errors; and per trial, the values. Seeds default to 5000 onwards (validation seeds).

Run: ``python -m benchmarks.bench_identify_rig [--trials 20] [--seed 5000] [--strategy min-delta]
[--trajectory cube]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.stats import binomtest

from baselines.pid_sqp_policy import PidSqpPolicy
from benchmarks.common import machine
from eddy_gym.envs.simulation import EddySimulation
from eddy_gym.evaluation.runner import evaluate
from eddy_gym.identification import identify
from eddy_gym.identification.identify import CALIBRATION_CHOICES


def truths(
    seeds: list[int], trajectory: str, trajectory_kwargs: dict | None = None, plant_set: dict | None = None
) -> list[dict[str, float]]:
    """Each seed's true rig-plant parameters (the draws the evaluation's trial makes)."""
    out = []
    for seed in seeds:
        sim = EddySimulation(
            "5coil",
            n_envs=1,
            plant="rig",
            trajectory=trajectory,
            trajectory_kwargs=trajectory_kwargs,
            plant_set=plant_set,
        )
        sim.reset(np.ones(1, bool), [np.random.default_rng(seed)])
        out.append(sim.trial_info(0)["plant"])
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_identify_rig", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=5000)
    parser.add_argument("--strategy", default="min-delta")
    parser.add_argument("--trajectory", default="cube")
    parser.add_argument(
        "--force-scale",
        type=float,
        default=None,
        help="fix every trial's true force scale (default: the rig's 1 +- 5%%)",
    )
    parser.add_argument("--amplitude-mm", type=float, default=None, help="the excite trajectory's dither (mm)")
    parser.add_argument("--calibration", nargs="+", default=list(CALIBRATION_CHOICES))
    args = parser.parse_args(argv)
    print(machine())
    seeds = list(range(args.seed, args.seed + args.trials))
    print(f"{args.trajectory}, 5-coil, paper's controller ({args.strategy}), rig plant, seeds {seeds[0]}..{seeds[-1]}")
    t0 = time.perf_counter()
    kwargs = None if args.amplitude_mm is None else {"amplitude": args.amplitude_mm * 1e-3}
    plant_set = None if args.force_scale is None else {"force_scale": args.force_scale}
    ev = evaluate(
        lambda: PidSqpPolicy("5coil", strategy=args.strategy), "5coil", args.trajectory, trials=args.trials,
        seed=args.seed, env_kwargs={"plant": "rig", "trajectory_kwargs": kwargs, "plant_set": plant_set}, progress=False,
    )  # fmt: skip
    truth = truths(seeds, args.trajectory, kwargs, plant_set)
    rows = []
    for calibration in args.calibration:
        err_s, err_w, err_l, z_s, z_w = [], [], [], [], []
        for trial, tr in zip(ev.trials, truth):
            tel = {k: v for k, v in trial.telemetry.items() if not k.startswith("true")}
            try:
                ident = identify(tel, "5coil", calibration=calibration)
            except ValueError as exc:  # a lost trial can be too short to fit
                print(f"  {trial.seed} {calibration}: not identified ({exc})")
                continue
            es = ident.force_scale.value / tr["force_scale"] - 1.0
            weight = float(np.mean(trial.telemetry["weight"]))  # the trial's mean: the weight drifts
            ew = ident.weight_N.value / weight - 1.0
            el = ident.lag_s.value / tr["lag_s"] - 1.0
            err_s.append(es)
            err_w.append(ew)
            err_l.append(el)
            z_s.append(abs(ident.force_scale.value - tr["force_scale"]) / ident.force_scale.std)
            z_w.append(abs(ident.weight_N.value - weight) / ident.weight_N.std)
            print(
                f"  {trial.seed} {calibration}: force scale {ident.force_scale.value:.3f} +- {ident.force_scale.std:.3f}"
                f" (truth {tr['force_scale']:.3f}, {es:+.1%}), weight {ident.weight_N.value * 1e6:.1f} +-"
                f" {ident.weight_N.std * 1e6:.1f} uN (truth {weight * 1e6:.1f}, {ew:+.1%}),"
                f" {'lost' if trial.lost else 'kept'}, instrument partial R^2"
                f" {(ident.fit['instrument_partial_r2'] or {}).get('force_scale', float('nan')):.2f}",
                flush=True,
            )
        s, w, lag = np.abs(err_s), np.abs(err_w), np.abs(err_l)
        n = len(s)
        both = int(np.sum((s <= 0.15) & (w <= 0.15)))
        ci = binomtest(both, max(n, 1)).proportion_ci(method="wilson")
        rows.append(
            f"| {args.strategy} | {calibration} | {int(np.sum(s <= 0.15))}/{n} | {int(np.sum(w <= 0.15))}/{n} "
            f"| **{both}/{n}** ({ci.low:.0%}-{ci.high:.0%}) | {np.median(s):.0%} | {np.median(w):.0%} "
            f"| {int(np.sum(lag <= 0.2))}/{n} | {int(np.sum(np.array(z_s) <= 2))}/{n}, {int(np.sum(np.array(z_w) <= 2))}/{n} |"
        )
    print(
        "| strategy | `--calibration` | force scale within 15% | weight within 15% | both (95% Wilson interval) | median force-scale error"
        " | median weight error | lag within 20% | truth within 2 std (force scale, weight) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows))
    print(f"wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
