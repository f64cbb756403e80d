"""The tables of ``eddy-gym benchmark``, computed from the per-trial records of its cells.

A cell is one policy on one condition; its trials are the records ``summary.json`` lists
(:meth:`eddy_gym.evaluation.TrialResult.as_dict`: ``seed``, ``rmse_mm``, ``rmse_est_mm``,
``switches_actual``, ``mean_power_A2``, ``lost``, ...). RMSE is in mm and power in A^2, as there.
"Kept" trials are those not lost; every RMSE statistic is over them. The statistics are
:mod:`eddy_gym.evaluation.benchmark_stats`'.

* :func:`cell_row`: one row of ``benchmark.csv`` (:data:`BENCHMARK_COLUMNS`);
* :func:`paired_row`: one row of ``paired.csv`` (:data:`PAIRED_COLUMNS`), a policy against a
  baseline on the seeds both ran;
* :func:`write_csv`, :func:`report_markdown`: the files.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from eddy_gym.atomic_file import write_text_atomic
from eddy_gym.evaluation import benchmark_stats as st

__all__ = [
    "BENCHMARK_COLUMNS",
    "PAIRED_COLUMNS",
    "SIGNIFICANCE",
    "cell_row",
    "paired_row",
    "significant",
    "write_csv",
    "report_markdown",
    "kept_rmse",
]

BENCHMARK_COLUMNS = (
    "policy", "condition", "trials", "lost", "lost_rate", "lost_ci_low", "lost_ci_high",
    "rmse_mm_mean", "rmse_mm_ci_low", "rmse_mm_ci_high", "rmse_mm_iqm", "rmse_mm_median",
    "rmse_est_mm_mean", "switches_actual_mean", "mean_power_A2",
    "rmse_mm_iqm_ci_low", "rmse_mm_iqm_ci_high", "rmse_mm_median_ci_low", "rmse_mm_median_ci_high",
)  # fmt: skip
"""Columns of ``benchmark.csv``, one row per policy and condition (the IQM's and the median's
bootstrap intervals last, after the fixed set of columns)."""
PAIRED_COLUMNS = (
    "policy", "baseline", "condition", "common_kept", "rmse_diff_mm_mean", "rmse_diff_ci_low", "rmse_diff_ci_high",
    "better", "p_wilcoxon", "lost_only_policy", "lost_only_baseline", "p_mcnemar",
)  # fmt: skip
"""Columns of ``paired.csv``, one row per policy after the first (the baseline) and condition."""
SIGNIFICANCE = 0.05
"""The level the report calls a paired difference significant at (no correction for multiple comparisons)."""

Trial = Mapping[str, Any]


def _kept(trials: Sequence[Trial]) -> list[Trial]:
    return [t for t in trials if not t["lost"]]


def _values(trials: Sequence[Trial], key: str) -> list[float]:
    return [float(t[key]) for t in trials if t.get(key) is not None]


def kept_rmse(trials: Sequence[Trial]) -> list[float]:
    """The RMSE (mm) of the kept trials, in the order given."""
    return _values(_kept(trials), "rmse_mm")


def cell_row(policy: str, condition: str, trials: Sequence[Trial]) -> dict[str, Any]:
    """The ``benchmark.csv`` row of one cell: trials and lost trials with the lost rate's Wilson
    95% interval; the kept trials' RMSE (mm): mean with its BCa bootstrap 95% interval, IQM and
    median, each with its bootstrap 95% interval; the means over kept trials of the estimate RMSE (mm), the switching events on the
    actual currents and the mean power (A^2), as ``summary.json`` averages them. NaN where a
    cell has no value (no trial, or no kept trial)."""
    n = len(trials)
    lost = sum(1 for t in trials if t["lost"])
    kept = _kept(trials)
    rmse = kept_rmse(trials)
    low, high = st.wilson_interval(lost, n)
    r_low, r_high = st.bootstrap_mean_interval(rmse)
    return {
        "policy": policy,
        "condition": condition,
        "trials": n,
        "lost": lost,
        "lost_rate": lost / n if n else math.nan,
        "lost_ci_low": low,
        "lost_ci_high": high,
        "rmse_mm_mean": st.mean(rmse),
        "rmse_mm_ci_low": r_low,
        "rmse_mm_ci_high": r_high,
        "rmse_mm_iqm": st.interquartile_mean(rmse),
        "rmse_mm_median": st.median(rmse),
        "rmse_est_mm_mean": st.mean(_values(kept, "rmse_est_mm")),
        "switches_actual_mean": st.mean(_values(kept, "switches_actual")),
        "mean_power_A2": st.mean(_values(kept, "mean_power_A2")),
        **_interval_columns("rmse_mm_iqm", st.bootstrap_interval(rmse, "iqm")),
        **_interval_columns("rmse_mm_median", st.bootstrap_interval(rmse, "median")),
    }


def _interval_columns(name: str, interval: tuple[float, float]) -> dict[str, float]:
    return {f"{name}_ci_low": interval[0], f"{name}_ci_high": interval[1]}


def paired_row(
    policy: str, baseline: str, condition: str, trials: Sequence[Trial], baseline_trials: Sequence[Trial]
) -> dict[str, Any]:
    """The ``paired.csv`` row of ``policy`` against ``baseline`` on one condition, trial by trial (same seed).

    Over the seeds both kept (``common_kept``): the mean RMSE difference policy - baseline (mm)
    with its BCa bootstrap 95% interval, how many the policy tracked better (lower RMSE), and the
    Wilcoxon signed-rank p-value. Over the seeds both finished: how many only the policy lost and
    how many only the baseline lost, with the exact McNemar p-value of those two counts.
    """
    a = {int(t["seed"]): t for t in trials}
    b = {int(t["seed"]): t for t in baseline_trials}
    common = sorted(set(a) & set(b))
    both = [s for s in common if not a[s]["lost"] and not b[s]["lost"]]
    both = [s for s in both if a[s].get("rmse_mm") is not None and b[s].get("rmse_mm") is not None]
    diff = [float(a[s]["rmse_mm"]) - float(b[s]["rmse_mm"]) for s in both]
    low, high = st.bootstrap_mean_interval(diff)
    only_policy = sum(1 for s in common if a[s]["lost"] and not b[s]["lost"])
    only_baseline = sum(1 for s in common if b[s]["lost"] and not a[s]["lost"])
    return {
        "policy": policy,
        "baseline": baseline,
        "condition": condition,
        "common_kept": len(both),
        "rmse_diff_mm_mean": st.mean(diff),
        "rmse_diff_ci_low": low,
        "rmse_diff_ci_high": high,
        "better": sum(1 for d in diff if d < 0),
        "p_wilcoxon": st.wilcoxon_p(diff),
        "lost_only_policy": only_policy,
        "lost_only_baseline": only_baseline,
        "p_mcnemar": st.mcnemar_exact_p(only_policy, only_baseline),
    }


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    return repr(value) if isinstance(value, float) else str(value)  # repr: every digit, read back exactly


def write_csv(path: str | Path, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write ``rows`` under a header of ``columns`` (atomically); NaN and None are empty cells."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row[c]) for c in columns])
    return write_text_atomic(path, buf.getvalue())


def _num(x: Any, digits: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


def _p(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.3g}"


def _interval(mean: float, low: float, high: float, digits: int = 3) -> str:
    if not math.isfinite(mean):
        return "-"
    return f"{mean:.{digits}f} [{_num(low, digits)}, {_num(high, digits)}]"


def significant(paired: Sequence[Mapping[str, Any]], level: float = SIGNIFICANCE) -> list[str]:
    """One sentence per paired difference with p < ``level`` (RMSE by Wilcoxon, lost trials by McNemar)."""
    out = []
    for r in paired:
        pw, pm = r["p_wilcoxon"], r["p_mcnemar"]
        if math.isfinite(pw) and pw < level:
            direction = "lower" if r["rmse_diff_mm_mean"] < 0 else "higher"
            out.append(
                f"{r['policy']} vs {r['baseline']} on {r['condition']}: RMSE {direction} by "
                f"{abs(r['rmse_diff_mm_mean']):.3f} mm (Wilcoxon p = {pw:.3g}, {r['common_kept']} paired trials)"
            )
        if math.isfinite(pm) and pm < level:
            fewer = "fewer" if r["lost_only_policy"] < r["lost_only_baseline"] else "more"
            out.append(
                f"{r['policy']} vs {r['baseline']} on {r['condition']}: {fewer} lost trials "
                f"({r['lost_only_policy']} lost by the policy only, {r['lost_only_baseline']} by the baseline only; "
                f"McNemar p = {pm:.3g})"
            )
    return out


def report_markdown(
    rows: Sequence[Mapping[str, Any]],
    paired: Sequence[Mapping[str, Any]],
    command: str,
    environment: Mapping[str, Any],
    policies: Mapping[str, str],
    notes: Sequence[str] = (),
) -> str:
    """``report.md``: the command, any notes (an unfinished benchmark), the two tables in mm,
    the significant paired differences, how each number was computed, and the compute environment.

    :param policies: each policy's slug (as the tables name it) and the ``--policy`` it was given as
    """
    lines = ["# eddy-gym benchmark", "", "```bash", command, "```", ""]
    lines += [f"**{n}**" for n in notes] + ([""] if notes else [])
    lines += [
        "| policy | condition | trials | lost (95% CI) | RMSE mm, mean [95% CI] | RMSE IQM | RMSE median "
        "| estimate RMSE mm | switches (actual currents) | mean power A^2 |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lost = f"{r['lost']} ({_num(100 * r['lost_ci_low'], 0)}-{_num(100 * r['lost_ci_high'], 0)}%)"
        lines.append(
            f"| {r['policy']} | {r['condition']} | {r['trials']} | {lost if r['trials'] else '-'} "
            f"| {_interval(r['rmse_mm_mean'], r['rmse_mm_ci_low'], r['rmse_mm_ci_high'])} | {_num(r['rmse_mm_iqm'])} "
            f"| {_num(r['rmse_mm_median'])} | {_num(r['rmse_est_mm_mean'])} | {_num(r['switches_actual_mean'], 1)} "
            f"| {_num(r['mean_power_A2'], 0)} |"
        )
    lines.append("")
    if paired:
        lines += [
            f"Paired against {paired[0]['baseline']} (same seeds; difference = policy - baseline):",
            "",
            "| policy | condition | both kept | RMSE difference mm, mean [95% CI] | better | p (Wilcoxon) "
            "| lost only by policy | lost only by baseline | p (McNemar) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in paired:
            lines.append(
                f"| {r['policy']} | {r['condition']} | {r['common_kept']} "
                f"| {_interval(r['rmse_diff_mm_mean'], r['rmse_diff_ci_low'], r['rmse_diff_ci_high'])} "
                f"| {r['better']} | {_p(r['p_wilcoxon'])} | {r['lost_only_policy']} | {r['lost_only_baseline']} "
                f"| {_p(r['p_mcnemar'])} |"
            )
        lines.append("")
        found = significant(paired)
        lines.append(f"Significant at {SIGNIFICANCE} (each test on its own, no correction for multiple comparisons):")
        lines.append("")
        lines += [f"- {s}" for s in found] if found else ["- none"]
        lines.append("")
    lines += [
        "Statistics: lost-trial intervals are Wilson score intervals; RMSE intervals are BCa bootstrap "
        f"intervals of the mean over kept trials ({st.BOOTSTRAP_RESAMPLES} resamples, numpy generator seeded "
        f"{st.BOOTSTRAP_SEED}); IQM is the mean of the middle 50%; all intervals {st.CONFIDENCE:.0%}. Paired "
        "RMSE tests use the Wilcoxon signed-rank test on the seeds both policies kept; lost trials use the exact "
        "McNemar test on the seeds only one of them lost.",
        "",
        "Policies:",
        "",
    ]
    lines += [f"- {slug}: `--policy {text}`" for slug, text in policies.items()]
    lines += ["", "Compute environment:", ""]
    env = dict(environment)
    blas = env.pop("blas", [])
    lines += [f"- {k}: {v}" for k, v in env.items()]
    for b in blas:
        lines.append(
            f"- BLAS: {b.get('library')} {b.get('version')}, {b.get('threads')} threads, {b.get('architecture')}"
        )
    return "\n".join(lines) + "\n"
