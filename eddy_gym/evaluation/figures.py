"""Figures like the paper's (matplotlib, drawn off-screen; millimetres on the axes).

Per trial (:func:`trial_figures`, for the best and the worst trial of a condition): x/y/z
against the reference (the paper's tracking figure), the 3-D path, and the currents with
the switching events marked.  Across conditions (:func:`comparison_figures`): RMSE per
condition with std error bars, the p-value heat map of two-sample t-tests, and mean power
per condition.  For a benchmark (:func:`benchmark_figure`): per condition, each policy's
per-trial RMSE with its mean, the mean's interval and the lost count.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.tasks.metrics import switch_times

if TYPE_CHECKING:
    from eddy_gym.evaluation.runner import Evaluation, TrialResult

__all__ = ["trial_figures", "comparison_figures", "pvalue_matrix", "new_figure", "benchmark_figure"]


def new_figure(**kwargs):
    """A figure on its own off-screen (Agg) canvas: no pyplot, so the process's backend is untouched."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _outcome(trial: TrialResult) -> str:
    if trial.lost:
        until = "" if trial.rmse_until_lost_mm is None else f", RMSE until then {trial.rmse_until_lost_mm:.3f} mm"
        return f"lost at {trial.duration_s:.1f} s{until}"
    return f"RMSE {trial.rmse_mm:.3f} mm" if trial.rmse_mm is not None else "no RMSE (ended before the settle)"


def trial_figures(
    tel: dict[str, np.ndarray], trial: TrialResult, ev: Evaluation, out: Path, tag: str = "best"
) -> list[Path]:
    """Tracking, 3-D path and currents of one trial, as ``<figure>_<tag>.png`` in ``out``.

    :param tel: the trial's telemetry (:func:`eddy_gym.evaluation.telemetry.read_telemetry`), SI
    """
    t = tel["t"]
    label = f"{ev.policy}{' ' + ev.strategy if ev.strategy else ''} on {ev.system} {ev.trajectory}"
    head = f"{label}, {tag} trial (seed {trial.seed}): {_outcome(trial)}"
    paths = []
    fig = new_figure(figsize=(9, 7))
    axes = fig.subplots(3, 1, sharex=True)
    has_est = np.isfinite(tel["est"]).any()
    for k, ax in enumerate(axes):
        ax.plot(t, tel["ref"][:, k] * 1e3, "k-", lw=1.2, label="reference", zorder=1)
        if has_est:
            ax.plot(t, tel["est"][:, k] * 1e3, color="tab:red", ls="--", lw=0.8, label="estimate", zorder=2)
        ax.plot(t, tel["pos"][:, k] * 1e3, color="tab:blue", lw=1.0, label="true", zorder=3)
        ax.set_ylabel(f"{'xyz'[k]} (mm)")
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    axes[0].set_title(head, fontsize=9)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    paths.append(out / f"tracking_{tag}.png")
    fig.savefig(paths[-1], dpi=110)

    fig = new_figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*(tel["ref"] * 1e3).T, "k-", lw=1, label="reference")
    ax.plot(*(tel["pos"] * 1e3).T, color="tab:blue", lw=0.8, label="true path")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title(f"3-D path: {head}", fontsize=8)
    ax.legend(fontsize=8, loc="upper left")
    paths.append(out / f"path3d_{tag}.png")
    fig.savefig(paths[-1], dpi=110)

    fig = new_figure(figsize=(10, 3.8))
    ax = fig.add_subplot()
    for k in range(tel["i_cmd"].shape[1]):
        ax.plot(t, tel["i_cmd"][:, k], lw=1, label=f"coil {k + 1}")
    dt = float(t[1] - t[0]) if len(t) > 1 else 1 / CONTROL_HZ
    limit = float(ev.config["current_limit"])
    for ts in switch_times(tel["i_cmd"], dt, limit):
        ax.axvline(ts, color="red", ls="--", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("commanded current (A)")
    ax.set_title(
        f"currents, {tag} trial (seed {trial.seed}); dashed: {trial.switches} coil-switching events", fontsize=9
    )
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    paths.append(out / f"currents_{tag}.png")
    fig.savefig(paths[-1], dpi=110)
    return paths


def pvalue_matrix(samples: Sequence[Sequence[float]]) -> np.ndarray:
    """Two-sided two-sample t-test p-values between every pair of RMSE samples (scipy, Welch)."""
    from scipy.stats import ttest_ind

    k = len(samples)
    p = np.ones((k, k))
    for i in range(k):
        for j in range(k):
            if i != j and len(samples[i]) > 1 and len(samples[j]) > 1:
                p[i, j] = float(ttest_ind(samples[i], samples[j], equal_var=False).pvalue)
    return p


def comparison_figures(conditions: dict[str, Evaluation], out: Path) -> list[Path]:
    """RMSE, p-values, power, and the 4- vs 5-coil comparison across conditions."""
    names = list(conditions)
    rmse = [[t.rmse_mm for t in ev.trials if t.rmse_mm is not None] for ev in conditions.values()]
    power = [[t.mean_power_A2 for t in ev.trials if not t.lost] for ev in conditions.values()]
    paths = []
    for values, label, fname, log in (
        (rmse, "RMSE (mm)", "rmse.png", False),
        (power, "mean power I.I (A^2)", "power.png", True),
    ):
        fig = new_figure(figsize=(8, 4))
        ax = fig.add_subplot()
        means = [np.mean(v) if v else np.nan for v in values]
        stds = [np.std(v, ddof=1) if len(v) > 1 else 0 for v in values]
        ax.errorbar(range(len(names)), means, yerr=stds, fmt="o", capsize=5)
        for x, m in enumerate(means):
            ax.annotate(f"{m:.3g}", (x, m), textcoords="offset points", xytext=(8, 0), fontsize=8)
        ax.set_xticks(range(len(names)), names, rotation=20, ha="right", fontsize=8)
        ax.set_ylabel(label)
        if log:
            ax.set_yscale("log")
        fig.tight_layout()
        paths.append(out / fname)
        fig.savefig(paths[-1], dpi=110)
    five = [n for n in names if n.startswith("5coil")]
    if len(five) > 1:
        p = pvalue_matrix([rmse[names.index(n)] for n in five])
        fig = new_figure(figsize=(6, 5))
        ax = fig.add_subplot()
        im = ax.imshow(np.log10(np.maximum(p, 1e-300)), cmap="viridis_r", vmin=-6, vmax=0)
        for i in range(len(five)):
            for j in range(len(five)):
                ax.text(j, i, f"{p[i, j]:.2g}", ha="center", va="center", fontsize=8, color="w")
        ax.set_xticks(range(len(five)), [n[6:] for n in five], rotation=20, ha="right", fontsize=8)
        ax.set_yticks(range(len(five)), [n[6:] for n in five], fontsize=8)
        fig.colorbar(im, ax=ax, label="log10 p (two-sample t-test on RMSE)")
        fig.tight_layout()
        paths.append(out / "pvalues.png")
        fig.savefig(paths[-1], dpi=110)
    return paths


def benchmark_figure(
    rows: Sequence[Mapping[str, object]], rmse: Mapping[tuple[str, str], Sequence[float]], path: Path
) -> Path:
    """A panel per condition; in each, per policy, the RMSE (mm) of every kept trial (dots, spread
    sideways by a seeded jitter), their mean with its confidence interval (a bar), and the lost count.

    :param rows: ``benchmark.csv`` rows (``policy``, ``condition``, ``trials``, ``lost``,
        ``rmse_mm_mean``, ``rmse_mm_ci_low``, ``rmse_mm_ci_high``), in table order
    :param rmse: the kept trials' RMSE (mm) of each (policy, condition)
    """
    conditions = list(dict.fromkeys(str(r["condition"]) for r in rows))
    policies = list(dict.fromkeys(str(r["policy"]) for r in rows))
    by_cell = {(str(r["policy"]), str(r["condition"])): r for r in rows}
    rng = np.random.default_rng(0)  # the jitter only places the dots; seeded so the figure is reproducible
    fig = new_figure(figsize=(1.0 + max(2.5, 0.9 * len(policies)) * len(conditions), 4.2))
    for k, cond in enumerate(conditions):
        ax = fig.add_subplot(1, len(conditions), k + 1)
        for i, pol in enumerate(policies):
            row = by_cell.get((pol, cond))
            values = np.asarray(rmse.get((pol, cond), ()), dtype=float)
            if values.size:
                ax.plot(i - 0.1 + rng.uniform(-0.12, 0.12, values.size), values, ".", color="C0", alpha=0.5, ms=4)
            if row is None:
                continue
            mean = float(row["rmse_mm_mean"])  # type: ignore[arg-type]
            low, high = float(row["rmse_mm_ci_low"]), float(row["rmse_mm_ci_high"])  # type: ignore[arg-type]
            if np.isfinite(mean):
                yerr = [[mean - low], [high - mean]] if np.isfinite(low) and np.isfinite(high) else None
                ax.errorbar([i + 0.2], [mean], yerr=yerr, fmt="s", color="C3", ms=5, capsize=5, lw=1.5, zorder=3)
            ax.annotate(
                f"lost {row['lost']}/{row['trials']}",
                (i, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(0, 3),
                textcoords="offset points",
                ha="center",
                va="bottom",
                fontsize=8,
            )
        ax.set_xticks(range(len(policies)), policies, rotation=20, ha="right", fontsize=8)
        ax.set_xlim(-0.6, len(policies) - 0.4)
        ax.set_title(cond, pad=16)
        ax.set_ylabel("RMSE (mm), kept trials")
    fig.suptitle("per-trial RMSE (dots); mean and its 95% bootstrap interval (squares, bars)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
