"""The rig plant's error sources, one at a time: what each does to the paper's controller.

For every source of :class:`eddy_gym.plant.rig.RigPlant` (grouped as docs/plant.md lists them) this
runs the cube with the paper's controller (min-delta and min-power) in two ways:

* ``alone``: that source on, every other one at the nominal plant's value (no error, the nominal
  camera, coil and sample);
* ``without``: the full rig plant with only that source switched off.

It prints, per source and strategy, the trials lost, the mean estimate RMSE (mm, the rig-comparable
score, over the kept trials) and the mean switch count on the actual currents, beside the rows
"none" (every source off) and "all" (the rig plant as shipped). Seeds default to the validation
seeds 5000 onwards, so the test seeds of the rig benchmark (0-39) are not reused. Results in
docs/plant.md.

Run: ``python -m benchmarks.bench_rig_ablation [--trials 20] [--seed 5000] [--mode alone|without|both]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Any

import numpy as np

from baselines.pid_sqp_policy import PidSqpPolicy
from benchmarks.common import machine
from eddy_gym.evaluation.runner import evaluate
from eddy_gym.plant.rig import RigPlant

NOMINAL: dict[str, Any] = {
    "calibration_position": 0.0,
    "calibration_strength": 0.0,
    "calibration_direction": 0.0,
    "near_field_strength": 0.0,
    "coupling": 0.0,
    "force_scale": (1.0, 1.0),
    "weight_spread": 0.0,
    "weight_drift": 0.0,
    "weight_ramp": 0.0,
    "pixel_std": 0.5,
    "bias_std": (0.0, 0.0),
    "outlier_fraction": (0.0, 0.0),
    "dropout": 0.01,
    "latency_frames": (1, 1),
    "lag": (0.1, 0.1),
    "slew": (1000.0, 1000.0),
    "drag_scale": (1.0, 1.0),
    "flow_std": 0.0,
}
"""Each source's "off" value: the nominal plant's (its camera has 0.5 px noise, 1% dropouts and one
frame of latency; its coils a 100 ms lag and 1000 A/s)."""

SOURCES: dict[str, tuple[str, ...]] = {
    "calibration: dipoles": ("calibration_position", "calibration_strength", "calibration_direction"),
    "calibration: near field": ("near_field_strength",),
    "coupling": ("coupling",),
    "force scale": ("force_scale",),
    "weight (spread, drift, ramp)": ("weight_spread", "weight_drift", "weight_ramp"),
    "pixel bias": ("bias_std",),
    "outlier bursts": ("outlier_fraction",),
    "latency": ("latency_frames",),
    "coil lag and slew": ("lag", "slew"),
    "drag": ("drag_scale",),
    "bath flow": ("flow_std",),
}
"""The rig plant's sources and the RigPlant fields each one is (the pixel white noise and the dropouts
are the nominal camera's own: 0.5 px and 1% on both plants)."""

STRATEGIES = ("min-delta", "min-power")


def _score(rig: RigPlant, strategy: str, trials: int, seed: int) -> tuple[int, float, float]:
    """(lost, mean estimate RMSE over kept trials (mm), mean switches on the actual currents)."""
    ev = evaluate(
        lambda: PidSqpPolicy(strategy=strategy),
        env_kwargs={"plant": rig},
        trials=trials,
        seed=seed,
        progress=False,
        keep_telemetry=False,
    )
    kept = [t.rmse_est_mm for t in ev.trials if not t.lost and t.rmse_est_mm is not None]
    return (
        sum(t.lost for t in ev.trials),
        float(np.mean(kept)) if kept else float("nan"),
        float(np.mean([t.switches_actual for t in ev.trials])),
    )


def _row(name: str, rig: RigPlant, trials: int, seed: int) -> str:
    cells = []
    for strategy in STRATEGIES:
        lost, rmse, switches = _score(rig, strategy, trials, seed)
        cells.append(f"{lost:>2}/{trials} {rmse:5.2f} mm {switches:5.1f} sw")
    return f"| {name:<30} | " + " | ".join(cells) + " |"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_rig_ablation", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=5000)
    parser.add_argument("--mode", choices=("alone", "without", "both"), default="both")
    args = parser.parse_args(argv)
    print(machine())
    print(f"cube, 5-coil, paper's controller, {args.trials} trials per cell from seed {args.seed}")
    print(f"| {'source':<30} | " + " | ".join(f"{s}: lost, est. RMSE, switches" for s in STRATEGIES) + " |")
    full = RigPlant()
    t0 = time.perf_counter()
    print(_row("none (every source off)", RigPlant(**NOMINAL), args.trials, args.seed), flush=True)
    print(_row("all (the rig plant)", full, args.trials, args.seed), flush=True)
    for mode in ("alone", "without") if args.mode == "both" else (args.mode,):
        for name, keys in SOURCES.items():
            if mode == "alone":
                kw = {k: v for k, v in NOMINAL.items() if k not in keys}
                rig = RigPlant(**kw)
            else:
                rig = dataclasses.replace(full, **{k: NOMINAL[k] for k in keys})
            print(_row(f"{mode}: {name}", rig, args.trials, args.seed), flush=True)
    print(f"wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
