"""Figures like the paper's (matplotlib, Agg; millimetres on the axes).

Per condition (:func:`trial_figures`): x/y/z vs reference (Fig. 5a), the 3-D path (Fig. 5b),
currents vs time with switching events marked (Fig. 7).  Across conditions
(:func:`comparison_figures`): RMSE per condition with std error bars (Fig. 6), the p-value
heat map of two-sample t-tests (Fig. 8), mean power per condition (Fig. 9), 4- vs 5-coil (Fig. 12).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eddy_gym.metrics import switch_times

if TYPE_CHECKING:
    from eddy_gym.evaluation import Evaluation

__all__ = ["trial_figures", "comparison_figures", "pvalue_matrix"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def trial_figures(ev: Evaluation, out: Path) -> list[Path]:
    """Tracking, 3-D path and currents of the condition's first trial."""
    plt = _plt()
    trial = ev.trials[0]
    tel = trial.telemetry
    t = tel["t"]
    paths = []
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for k, ax in enumerate(axes):
        ax.plot(t, tel["ref"][:, k] * 1e3, "k-", lw=1.2, label="reference")
        ax.plot(t, tel["pos"][:, k] * 1e3, "tab:blue", lw=1, label="true")
        if np.isfinite(tel["est"]).any():
            ax.plot(t, tel["est"][:, k] * 1e3, "tab:red", lw=0.8, alpha=0.8, label="EKF estimate")
        ax.set_ylabel(f"{'xyz'[k]} (mm)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(
        f"{ev.policy} {ev.strategy or ''} on {ev.system} {ev.trajectory}, trial seed {trial.seed}: RMSE {trial.rmse_mm or float('nan'):.3f} mm"
    )
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    paths.append(out / "tracking.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*(tel["ref"] * 1e3).T, "k-", lw=1, label="reference")
    ax.plot(*(tel["pos"] * 1e3).T, "tab:blue", lw=0.8, label="true path")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.legend(fontsize=8)
    paths.append(out / "path3d.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 3.5))
    for k in range(tel["i_cmd"].shape[1]):
        ax.plot(t, tel["i_cmd"][:, k], lw=1, label=f"coil {k + 1}")
    limit = 100.0
    for ts in switch_times(tel["i_cmd"], t[1] - t[0] if len(t) > 1 else 1 / 30, limit):
        ax.axvline(ts, color="red", ls="--", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("commanded current (A)")
    ax.set_title(f"currents; dashed: {trial.switches} coil-switching events")
    ax.legend(fontsize=7, ncol=5, loc="upper right")
    fig.tight_layout()
    paths.append(out / "currents.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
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
    plt = _plt()
    names = list(conditions)
    rmse = [[t.rmse_mm for t in ev.trials if t.rmse_mm is not None] for ev in conditions.values()]
    power = [[t.mean_power_A2 for t in ev.trials if not t.lost] for ev in conditions.values()]
    paths = []
    for values, label, fname, log in (
        (rmse, "RMSE (mm)", "rmse.png", False),
        (power, "mean power I.I (A^2)", "power.png", True),
    ):
        fig, ax = plt.subplots(figsize=(8, 4))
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
        plt.close(fig)
    five = [n for n in names if n.startswith("5coil")]
    if len(five) > 1:
        p = pvalue_matrix([rmse[names.index(n)] for n in five])
        fig, ax = plt.subplots(figsize=(6, 5))
        im = ax.imshow(np.log10(np.maximum(p, 1e-300)), cmap="viridis_r", vmin=-6, vmax=0)
        for i in range(len(five)):
            for j in range(len(five)):
                ax.text(j, i, f"{p[i, j]:.2g}", ha="center", va="center", fontsize=8, color="w")
        ax.set_xticks(range(len(five)), [n[6:] for n in five], rotation=20, ha="right", fontsize=8)
        ax.set_yticks(range(len(five)), [n[6:] for n in five], fontsize=8)
        fig.colorbar(im, label="log10 p (two-sample t-test on RMSE)")
        fig.tight_layout()
        paths.append(out / "pvalues.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths
