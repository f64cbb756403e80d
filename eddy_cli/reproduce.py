"""``eddy-gym reproduce``: every condition of the paper's experiment, with its tables and figures.

Conditions: the three closed-loop strategies and open loop on the 5-coil system,
the three strategies on the 4-coil system; ``trials`` trials each (seeds
``seed..``).  Writes one folder per condition (``summary.json``, telemetry,
figures), the cross-condition figures, ``summary.json`` of all conditions and
``report.md`` with our numbers beside the paper's.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from baselines import OpenLoopPolicy, PidSqpPolicy
from eddy_gym.evaluation import Evaluation, evaluate
from eddy_gym.evaluation.figures import comparison_figures, pvalue_matrix
from eddy_gym.evaluation.run_folder import RunFolder, write_text_atomic

__all__ = ["CONDITIONS", "PAPER", "reproduce", "report_markdown"]

CONDITIONS: list[tuple[str, str, str | None]] = [
    ("5coil", "pid-sqp", "min-delta"),
    ("5coil", "pid-sqp", "min-power"),
    ("5coil", "pid-sqp", "reference"),
    ("5coil", "open-loop", None),
    ("4coil", "pid-sqp", "min-delta"),
    ("4coil", "pid-sqp", "min-power"),
    ("4coil", "pid-sqp", "reference"),
]

PAPER: dict[str, dict[str, list[float]]] = {
    "5coil/min-delta": {"rmse_mm": [0.448, 1.55, 0.522, 0.649, 0.853], "switches": [0, 7, 0, 1, 3]},
    "5coil/min-power": {"rmse_mm": [0.601, 0.620, 0.689, 0.539, 0.500], "switches": [5, 6, 9, 6, 3]},
}
PAPER_NOTES = {
    "5coil/min-delta": "paper's min-delta table: RMSE 0.45-1.55 mm (mean 0.80), 2.2 switches per trial",
    "5coil/min-power": "paper's min-power table: RMSE 0.50-0.69 mm (mean 0.59), 5.8 switches; ~10x less power",
    "5coil/reference": "no appreciable RMSE change vs min-delta (p = 0.61); no switching events",
    "5coil/open-loop": "typical trial 2.3 mm vs 0.4 mm closed loop (open- vs closed-loop figure)",
    "4coil/min-delta": "sub-mm; no significant difference from 5-coil (4- vs 5-coil figure)",
    "4coil/min-power": "sub-mm; lower than 5-coil (p < 0.05)",
    "4coil/reference": "sub-mm; lower than 5-coil (p < 0.05)",
}


def _name(system: str, policy: str, strategy: str | None) -> str:
    return f"{system}/{strategy or policy}"


def reproduce(
    out: Path,
    trials: int = 5,
    seed: int = 0,
    progress: bool = True,
    plant: str = "nominal",
    stop: Callable[[], bool] | None = None,
) -> str:
    """Run every condition on ``plant`` (``"nominal"`` or ``"rig"``); returns the report (Markdown)
    and writes everything under ``out``.

    :param stop: polled between control updates (and between conditions); when it returns True the
        current condition ends with its finished trials (its summary ``"complete": false``), no
        later condition starts, and the figures, summary and report cover the conditions that
        finished
    """
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = {} if plant == "nominal" else {"plant": plant}
    results: dict[str, Evaluation] = {}
    skipped: list[str] = []
    for system, policy, strategy in CONDITIONS:
        name = _name(system, policy, strategy)
        if stop is not None and stop():
            skipped.append(name)
            continue
        pol = OpenLoopPolicy(system) if policy == "open-loop" else PidSqpPolicy(system, strategy=str(strategy))
        folder = RunFolder(out / name.replace("/", "_"), overwrite=True)
        folder.start(Evaluation(system, "cube", policy, strategy, [], {"seed": seed, "plant": plant}))
        ev = evaluate(
            pol, system, "cube", trials, seed, env_kwargs, policy_name=policy, strategy=strategy, progress=progress,
            on_trial=folder.add, stop=stop, keep_telemetry=False,
        )  # fmt: skip
        folder.finish(ev)
        if ev.complete:
            results[name] = ev
        else:
            skipped.append(name)
    if results:
        comparison_figures(results, out)
    summary = {name: ev.summary() for name, ev in results.items()}
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2))
    report = report_markdown(results, plant)
    if skipped:
        report += (
            f"\nInterrupted: not finished: {', '.join(skipped)} (an unfinished condition's folder keeps its "
            "finished trials, its summary marked incomplete).\n"
        )
    write_text_atomic(out / "report.md", report)
    return report


def report_markdown(results: dict[str, Evaluation], plant: str = "nominal") -> str:
    """Tables of our numbers beside the paper's, and the RMSE t-test p-values."""
    lines = [f"# eddy-gym reproduction of the paper's cube experiment ({plant} plant)", ""]
    lines += [
        "The paper could score only what its rig measured: compare its RMSE with the estimate RMSE "
        "(`rmse_est_mm`, the controller's own estimate against the reference); the RMSE column is the "
        "simulator's true position against the reference.",
        "",
    ]
    lines += [
        "| condition | trials | lost | RMSE mm (mean +- std) | estimate RMSE mm | switches (mean) | switches, actual currents | mean power A^2 | paper |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, ev in results.items():
        s = ev.summary()
        r, sw, p = s["rmse_mm"], s["switches"], s["mean_power_A2"]
        re_, swa = s["rmse_est_mm"], s["switches_actual"]
        rm = "-" if r["mean"] is None else f"{r['mean']:.3f} +- {r['std']:.3f}"
        rem = "-" if re_["mean"] is None else f"{re_['mean']:.3f}"
        swm = "-" if sw["mean"] is None else f"{sw['mean']:.1f}"
        swam = "-" if swa["mean"] is None else f"{swa['mean']:.1f}"
        pm = "-" if p["mean"] is None else f"{p['mean']:.0f}"
        lines.append(
            f"| {name} | {len(ev.trials)} | {s['lost_trials']} | {rm} | {rem} | {swm} | {swam} | {pm} | {PAPER_NOTES.get(name, '')} |"
        )
    lines.append("")
    md, mp = results.get("5coil/min-delta"), results.get("5coil/min-power")
    if md and mp:
        pd = md.summary()["mean_power_A2"]["mean"]
        pp = mp.summary()["mean_power_A2"]["mean"]
        if pd and pp:
            lines.append(f"Power ratio min-delta / min-power (5-coil): {pd / pp:.1f}x (paper: about 10x).")
            lines.append("")
    five = [n for n in results if n.startswith("5coil")]
    samples = [[t.rmse_mm for t in results[n].trials if t.rmse_mm is not None] for n in five]
    p = pvalue_matrix(samples)
    lines += [
        "RMSE two-sample t-test p-values (5-coil, Welch):",
        "",
        "| | " + " | ".join(n[6:] for n in five) + " |",
        "|" + " --- |" * (len(five) + 1),
    ]
    for i, n in enumerate(five):
        lines.append(f"| {n[6:]} | " + " | ".join(f"{v:.2g}" for v in p[i]) + " |")
    lines.append("")
    lines += ["Per-trial results:", ""]
    for name, ev in results.items():
        paper = PAPER.get(name)
        ours = ", ".join(f"{'lost' if t.rmse_mm is None else f'{t.rmse_mm:.3f}'} mm/{t.switches} sw" for t in ev.trials)
        lines.append(
            f"- {name}: {ours}"
            + (
                f"; paper: {', '.join(f'{a} mm/{b} sw' for a, b in zip(paper['rmse_mm'], paper['switches']))}"
                if paper
                else ""
            )
        )
    four = {n[6:]: results[n] for n in results if n.startswith("4coil")}
    if four:
        lines += ["", "4-coil vs 5-coil RMSE (Welch t-test p):", ""]
        for strat, ev4 in four.items():
            ev5 = results.get(f"5coil/{strat}")
            if ev5:
                a = [t.rmse_mm for t in ev4.trials if t.rmse_mm is not None]
                b = [t.rmse_mm for t in ev5.trials if t.rmse_mm is not None]
                if len(a) > 1 and len(b) > 1:
                    lines.append(
                        f"- {strat}: 4-coil {np.mean(a):.3f} mm, 5-coil {np.mean(b):.3f} mm, p = {pvalue_matrix([a, b])[0, 1]:.2g}"
                    )
    return "\n".join(lines) + "\n"
