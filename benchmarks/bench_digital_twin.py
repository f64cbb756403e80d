"""The digital-twin loop, measured: how well an identified sim predicts a rig trial.

For each seed: run the paper's controller on the cube on the rig plant (the stand-in for a real
rig), identify the plant from that trial's telemetry alone (the rig's columns, no ``true_*``),
rerun the same reference in twins built from the identification, and compare each twin's trial
with the rig's: the estimate RMSE (mm; what a rig can score), lost or kept, and the mean power
(A^2). The twins:

* nominal plant, identified parameters: the five parameters fixed (what ``--plant-file
  params.json`` does), with and without the calibration-error fit in the identification;
* identified calibration, coupling and parameters: the true field from the calibration corrected
  by the fitted calibration error (:func:`eddy_gym.identification.calibration_error.corrected_system`),
  the fitted driver coupling, the five parameters fixed; then the same with the rig plant's
  cameras and bath flow drawn afresh (another seed);
* rig plant, identified parameters, its other sources drawn afresh: the rig plant's own error
  model, with other draws than the trial's (how much the parameters alone carry);
* nominal plant, not identified.

Seeds default to 6000 onwards, used by no other choice or table. Results in docs/plant.md.

Run: ``python -m benchmarks.bench_digital_twin [--trials 20] [--seed 6000] [--strategy min-delta]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from baselines.pid_sqp_policy import PidSqpPolicy
from benchmarks.common import machine
from eddy_gym.calibration import load_system
from eddy_gym.evaluation.runner import TrialResult, evaluate
from eddy_gym.identification import identify
from eddy_gym.identification.calibration_error import corrected_system
from eddy_gym.plant.rig import RigPlant

CAMERAS_ONLY = RigPlant(
    calibration_position=0.0, calibration_strength=0.0, calibration_direction=0.0, near_field_strength=0.0, coupling=0.0
)
"""The rig plant's camera, flow and per-trial sources without its calibration error and coupling
(a twin on the identified calibration carries those itself)."""

PLANT_KEYS = ("force_scale", "weight_N", "drag_scale", "lag_s", "latency_s")
SYSTEM = load_system("5coil")


def _trial(strategy: str, seed: int, env_kwargs: dict, system: object = "5coil") -> TrialResult:
    """One cube trial of the paper's controller (on the bundled calibration) in a plant whose true
    field is ``system``'s."""
    ev = evaluate(
        lambda: PidSqpPolicy("5coil", strategy=strategy), system, "cube", trials=1, seed=seed,
        env_kwargs=env_kwargs, progress=False, system_name="5coil",
    )  # fmt: skip
    return ev.trials[0]


def _summary(name: str, rig: list[TrialResult], twin: list[TrialResult]) -> str:
    both = [(r, t) for r, t in zip(rig, twin) if not r.lost and not t.lost]
    ratio = np.array([t.rmse_est_mm / r.rmse_est_mm for r, t in both])  # type: ignore[operator]
    err = np.abs(ratio - 1.0)
    agree = sum(r.lost == t.lost for r, t in zip(rig, twin))
    power = np.array([t.mean_power_A2 / r.mean_power_A2 for r, t in zip(rig, twin)])
    return (
        f"| {name} | {np.median(err):6.1%} | {np.mean(err <= 0.25) * 100:5.0f}% ({int(np.sum(err <= 0.25))}/{len(err)}) "
        f"| {np.mean(ratio):5.2f} | {agree}/{len(rig)} | {np.median(np.abs(power - 1)):6.1%} |"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_digital_twin", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=6000)
    parser.add_argument("--strategy", default="min-delta")
    args = parser.parse_args(argv)
    print(machine())
    print(
        f"cube, 5-coil, paper's controller ({args.strategy}), rig plant, seeds {args.seed}..{args.seed + args.trials - 1}"
    )
    t0 = time.perf_counter()
    rig: list[TrialResult] = []
    twins: dict[str, list[TrialResult]] = {
        "nominal plant, identified parameters": [],
        "nominal plant, parameters identified trusting the calibration": [],
        "rig plant, identified parameters, its other sources drawn afresh": [],
        "identified calibration, coupling and parameters": [],
        "the same, with the rig cameras and flow drawn afresh": [],
        "nominal plant, not identified": [],
    }
    for seed in range(args.seed, args.seed + args.trials):
        trial = _trial(args.strategy, seed, {"plant": "rig"})
        rig.append(trial)
        tel = {k: v for k, v in trial.telemetry.items() if not k.startswith("true")}
        line = [f"{seed}: rig {'lost' if trial.lost else f'{trial.rmse_est_mm:.3f} mm'}"]
        for name, calibration in (
            ("nominal plant, identified parameters", "fit"),
            ("nominal plant, parameters identified trusting the calibration", "trust"),
        ):
            ident = identify(tel, "5coil", calibration=calibration)
            plant_set = {k: getattr(ident, k).value for k in PLANT_KEYS}
            plant_set["drag_scale"] = max(plant_set["drag_scale"], 0.1)  # a weakly identified drag can come back <= 0
            plant_set["force_scale"] = max(plant_set["force_scale"], 0.05)
            plant_set["latency_s"] = round(plant_set["latency_s"] * 30.0) / 30.0  # whole control periods
            twin = _trial(args.strategy, seed, {"plant_set": plant_set})
            twins[name].append(twin)
            line.append(f"{calibration}: {'lost' if twin.lost else f'{twin.rmse_est_mm:.3f} mm'}")
            if calibration == "fit":  # the rig plant's other sources drawn afresh (seed + 10^6), the identified fixed
                rigged = _trial(args.strategy, seed + 1_000_000, {"plant": "rig", "plant_set": plant_set})
                twins["rig plant, identified parameters, its other sources drawn afresh"].append(rigged)
                line.append(f"rig plant + fit: {'lost' if rigged.lost else f'{rigged.rmse_est_mm:.3f} mm'}")
                # a true field from the identified calibration error, the identified coupling
                coefficients = ident.fit["calibration_error"].get("coefficients_in_prior_std")  # None: skipped
                fitted = corrected_system(SYSTEM, coefficients or np.zeros(6 * 5), ident.fit["coupling"])
                twin_cal = _trial(args.strategy, seed, {"plant_set": plant_set}, fitted)
                twins["identified calibration, coupling and parameters"].append(twin_cal)
                twin_cam = _trial(
                    args.strategy, seed + 1_000_000, {"plant": CAMERAS_ONLY, "plant_set": plant_set}, fitted
                )
                twins["the same, with the rig cameras and flow drawn afresh"].append(twin_cam)
                line.append(f"calibrated: {'lost' if twin_cal.lost else f'{twin_cal.rmse_est_mm:.3f} mm'}")
                line.append(f"+ cameras: {'lost' if twin_cam.lost else f'{twin_cam.rmse_est_mm:.3f} mm'}")
        twins["nominal plant, not identified"].append(_trial(args.strategy, seed, {}))
        print("  " + ", ".join(line), flush=True)
    print(
        "| twin | median RMSE error | within 25% (both kept) | mean twin/rig RMSE | lost/kept agree | median power error |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for name, twin in twins.items():
        print(_summary(name, rig, twin))
    print(f"wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
