"""`eddy-gym benchmark`: each cell is evaluate's run, the tables agree with the cells, resume finishes
an interrupted benchmark with the same numbers, bad input stops before anything runs; the statistics."""

from __future__ import annotations

import csv
import importlib
import inspect
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from eddy_cli.benchmark import BenchmarkSettings, run_benchmark
from eddy_cli.main import main
from eddy_cli.policy_spec import parse_policy_spec
from eddy_gym.evaluation import benchmark_stats as bs
from eddy_gym.evaluation.benchmark_tables import BENCHMARK_COLUMNS, PAIRED_COLUMNS, cell_row, paired_row, write_csv
from eddy_gym.evaluation.run_folder import read_trials

POLICIES = ("pid-sqp:start=zero", "open-loop")
CONDITIONS = ("nominal", "default")
TRIALS = 2
SLUGS = ("pid-sqp_start-zero", "open-loop")


def _settings() -> BenchmarkSettings:
    return BenchmarkSettings.parse(POLICIES, CONDITIONS, "5coil", "hold", TRIALS, 3)


def _csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _summary(out: Path, slug: str, condition: str) -> dict:
    return json.loads((out / "runs" / slug / condition / "summary.json").read_text())


def _num(text: str) -> float:
    return math.nan if text == "" else float(text)


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted benchmark: 2 policies x 2 conditions x 2 trials (seeds 3, 4) on the hold trajectory."""
    out = tmp_path_factory.mktemp("bench") / "full"
    outcome = run_benchmark(_settings(), out, progress=False)
    assert outcome.complete and outcome.finished == outcome.expected == 8
    return out


def test_the_tables_agree_with_the_cells(full: Path) -> None:
    columns, rows = _csv(full / "benchmark.csv")
    assert tuple(columns) == BENCHMARK_COLUMNS
    assert [(r["policy"], r["condition"]) for r in rows] == [(p, c) for c in CONDITIONS for p in SLUGS]
    for r in rows:
        s = _summary(full, r["policy"], r["condition"])
        assert s["complete"] is True and s["config"]["condition"] == r["condition"]
        assert [t["seed"] for t in s["trials"]] == [3, 4]
        assert len(read_trials(full / "runs" / r["policy"] / r["condition"] / "trials.jsonl")) == TRIALS
        assert int(r["trials"]) == TRIALS and int(r["lost"]) == s["lost_trials"]
        low, high = stats.binomtest(s["lost_trials"], TRIALS).proportion_ci(method="wilson")
        assert (_num(r["lost_ci_low"]), _num(r["lost_ci_high"])) == pytest.approx((low, high))
        for column, key in (
            ("rmse_mm_mean", "rmse_mm"),
            ("rmse_est_mm_mean", "rmse_est_mm"),
            ("switches_actual_mean", "switches_actual"),
            ("mean_power_A2", "mean_power_A2"),
        ):
            expected = s[key]["mean"]
            assert _num(r[column]) == pytest.approx(math.nan if expected is None else expected, nan_ok=True), column
        kept = [t["rmse_mm"] for t in s["trials"] if not t["lost"]]
        assert _num(r["rmse_mm_median"]) == pytest.approx(float(np.median(kept)))
        assert _num(r["rmse_mm_ci_low"]) <= _num(r["rmse_mm_mean"]) <= _num(r["rmse_mm_ci_high"])
    assert s["config"]["env_kwargs"] == {"randomize": "'default'"}  # the default condition is --randomize default
    columns, paired = _csv(full / "paired.csv")
    assert tuple(columns) == PAIRED_COLUMNS
    assert [(r["policy"], r["baseline"], r["condition"]) for r in paired] == [
        ("open-loop", "pid-sqp_start-zero", c) for c in CONDITIONS
    ]
    for r in paired:
        a = {t["seed"]: t for t in _summary(full, "open-loop", r["condition"])["trials"]}
        b = {t["seed"]: t for t in _summary(full, "pid-sqp_start-zero", r["condition"])["trials"]}
        both = [s for s in a if not a[s]["lost"] and not b[s]["lost"]]
        diff = [a[s]["rmse_mm"] - b[s]["rmse_mm"] for s in both]
        assert int(r["common_kept"]) == len(both) and int(r["better"]) == sum(d < 0 for d in diff)
        assert _num(r["rmse_diff_mm_mean"]) == pytest.approx(np.mean(diff) if diff else math.nan, nan_ok=True)
        assert int(r["lost_only_policy"]) == sum(a[s]["lost"] and not b[s]["lost"] for s in a)
    report = (full / "report.md").read_text()
    assert "eddy-gym benchmark --policy pid-sqp:start=zero --policy open-loop" in report
    assert "Compute environment" in report and "Significant at 0.05" in report and "Wilson" in report
    assert (full / "rmse.png").stat().st_size > 5000
    recorded = json.loads((full / "benchmark.json").read_text())
    assert recorded["complete"] is True and recorded["policies"] == ["pid-sqp:start=zero", "open-loop"]


def test_a_cell_is_what_evaluate_runs(full: Path, tmp_path: Path) -> None:
    out = tmp_path / "ev"
    argv = ["evaluate", "--policy", "pid-sqp", "--start", "zero", "--randomize", "default", "--trajectory", "hold"]
    assert main([*argv, "--trials", "2", "--seed", "3", "--out", str(out), "--no-progress", "--no-figures"]) == 0
    ev = json.loads((out / "summary.json").read_text())
    cell = _summary(full, "pid-sqp_start-zero", "default")
    assert cell["trials"] == ev["trials"] and len(ev["trials"]) == 2
    assert {k: v for k, v in cell["config"].items() if k != "condition"} == ev["config"]
    for key in ("system", "trajectory", "policy", "strategy", "rmse_mm", "lost_trials"):
        assert cell[key] == ev[key], key
    assert (full / "runs" / "pid-sqp_start-zero" / "default" / "trial_3.csv").read_bytes() == (
        out / "trial_3.csv"
    ).read_bytes()


def test_resume_finishes_an_interrupted_benchmark_with_the_same_numbers(
    full: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "bench"
    first = out / "runs" / SLUGS[0] / "nominal"
    stopped = run_benchmark(_settings(), out, progress=False, stop=lambda: (first / "trials.jsonl").exists())
    assert not stopped.complete and stopped.finished == TRIALS  # the first cell's batch, nothing more
    assert _summary(out, SLUGS[0], "nominal")["complete"] is True and not (out / "runs" / "open-loop").exists()
    _, rows = _csv(out / "benchmark.csv")
    assert [int(r["trials"]) for r in rows] == [2, 0, 0, 0] and rows[1]["rmse_mm_mean"] == ""
    assert "Unfinished: 2 of 8 trials" in (out / "report.md").read_text()
    assert json.loads((out / "benchmark.json").read_text())["complete"] is False

    # as if killed hard after seed 3 finished: seed 4's record torn, its summary not written yet
    log = first / "trials.jsonl"
    lines = log.read_text().splitlines()
    log.write_text(lines[0] + "\n" + lines[1][:20])
    doc = json.loads((first / "summary.json").read_text())
    doc["trials"], doc["complete"] = doc["trials"][:1], False
    (first / "summary.json").write_text(json.dumps(doc))

    evaluation = importlib.import_module("eddy_cli.evaluation_run")  # where each cell calls evaluate
    ran: list[tuple[str, list[int] | None]] = []
    real = evaluation.evaluate

    def spy(*args, **kwargs):
        ran.append((kwargs["policy_name"], kwargs.get("seeds")))
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluation, "evaluate", spy)
    with pytest.raises(ValueError, match="was started with --trials 2, not --trials 3"):
        run_benchmark(BenchmarkSettings.parse(POLICIES, CONDITIONS, "5coil", "hold", 3, 3), out, resume=True)
    done = run_benchmark(_settings(), out, resume=True, progress=False)
    assert done.complete
    missing_only = [("pid-sqp", [4]), ("open-loop", [3, 4]), ("pid-sqp", [3, 4]), ("open-loop", [3, 4])]
    assert ran == missing_only
    for slug in SLUGS:
        for condition in CONDITIONS:
            assert _summary(out, slug, condition)["trials"] == _summary(full, slug, condition)["trials"]
            assert _summary(out, slug, condition)["complete"] is True
    assert (out / "benchmark.csv").read_text() == (full / "benchmark.csv").read_text()
    assert (out / "paired.csv").read_text() == (full / "paired.csv").read_text()
    assert "Finished with --resume" in (out / "report.md").read_text()
    ran.clear()
    assert run_benchmark(_settings(), out, resume=True, progress=False).complete and ran == []  # nothing left


def test_ctrl_c_keeps_the_finished_trials_and_exits_130(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    benchmark = importlib.import_module("eddy_cli.benchmark")

    class SignalledAfterATrial(benchmark.RunFolder):
        def add(self, trial) -> None:
            super().add(trial)
            os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C would, while the run goes on

    monkeypatch.setattr(benchmark, "RunFolder", SignalledAfterATrial)
    out = tmp_path / "bench"
    argv = ["benchmark", "--policy", "pid-sqp", "--condition", "nominal", "--condition", "default"]
    assert main([*argv, "--trajectory", "hold", "--trials", "1", "--out", str(out), "--no-progress"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "interrupted: kept 1 of 2 trials" in err[0] and "--resume" in err[0]
    _, rows = _csv(out / "benchmark.csv")
    assert [(r["condition"], int(r["trials"])) for r in rows] == [("nominal", 1), ("default", 0)]
    assert _summary(out, "pid-sqp", "nominal")["complete"] is True and not (out / "runs/pid-sqp/default").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--policy", "pid-sqp:foo=1"], "unknown option 'foo'"),
        (["--policy", "pid-sqp:strategy=fastest"], "unknown strategy 'fastest'"),
        (["--policy", "open-loop:start=zero"], "applies to the pid-sqp policy only"),
        (["--policy", "pid-sqp:strategy"], "expected KEY=VALUE"),
        (["--policy", "missing-model.zip"], "does not exist"),
        (["--policy", "nonsense"], "unknown policy 'nonsense'"),
        (["--policy", "pid-sqp", "--policy", "pid-sqp:strategy=min-delta"], "runs the same policy"),
        (["--policy", "pid-sqp", "--condition", "wide", "--condition", "wide"], "given twice"),
        (["--policy", "pid-sqp", "--trials", "0"], "--trials must be in"),
        (["--policy", "pid-sqp", "--resume"], "--resume needs --out"),
    ],
)
def test_bad_input_is_one_line_before_any_folder(
    extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "bench"
    argv = ["benchmark", *extra, "--trials", "2", "--no-progress"]
    if "--resume" not in extra:
        argv += ["--out", str(out)]
    if "--trials" in extra:
        argv = ["benchmark", *extra, "--out", str(out), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and err.startswith("eddy-gym benchmark: error:")
    assert not out.exists() and not (tmp_path / "runs").exists()


def test_an_unknown_condition_and_a_used_folder_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench"
    with pytest.raises(SystemExit) as exc:
        main(["benchmark", "--policy", "pid-sqp", "--condition", "stormy", "--out", str(out)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "invalid choice: 'stormy'" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    with pytest.raises(ValueError, match="unknown condition 'stormy'"):
        BenchmarkSettings.parse(["pid-sqp"], ["stormy"])
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["benchmark", "--policy", "pid-sqp", "--trials", "1", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "exists and is not empty" in err and "--resume" in err and len(err.strip().splitlines()) == 1
    assert main(["benchmark", "--policy", "pid-sqp", "--trials", "1", "--out", str(out), "--resume"]) == 2
    assert "holds no benchmark.json" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_policy_specs_have_canonical_texts_and_safe_unique_slugs() -> None:
    spec = parse_policy_spec("pid-sqp:observer=force-scale,strategy=min-power,start=zero")
    assert (spec.choice.strategy, spec.choice.observer, spec.choice.start) == ("min-power", "force-scale", "zero")
    assert spec.slug == "pid-sqp_observer-force-scale_start-zero_strategy-min-power"
    assert spec.canonical == "pid-sqp:observer=force-scale,start=zero,strategy=min-power"
    assert parse_policy_spec("pid-sqp:strategy=min-delta").canonical == "pid-sqp"
    model = parse_policy_spec("agents/models/ppo-residual-5coil-s0.zip")
    assert model.slug == "ppo-residual-5coil-s0" and model.choice.name == "agents/models/ppo-residual-5coil-s0.zip"
    assert parse_policy_spec("my models/run (2).onnx").slug == "run-2"
    with pytest.raises(ValueError, match="would share the folder runs/m"):
        BenchmarkSettings.parse(["a/m.zip", "b/m.zip"])


# statistics


def test_the_wilson_interval_is_the_textbook_formula() -> None:
    k, n, z = 3, 10, stats.norm.ppf(0.975)
    p = k / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z / (1 + z**2 / n) * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    assert bs.wilson_interval(k, n) == pytest.approx((centre - half, centre + half), rel=1e-9)
    assert bs.wilson_interval(0, 5)[0] == 0.0 and all(math.isnan(v) for v in bs.wilson_interval(0, 0))


def test_mcnemar_is_the_exact_binomial_test() -> None:
    assert bs.mcnemar_exact_p(0, 6) == pytest.approx(2 * 0.5**6)
    assert bs.mcnemar_exact_p(6, 0) == pytest.approx(2 * 0.5**6)
    assert bs.mcnemar_exact_p(0, 0) == 1.0
    assert bs.mcnemar_exact_p(3, 5) == pytest.approx(stats.binomtest(3, 8, 0.5).pvalue)


def test_the_bootstrap_is_scipys_bca_and_reproducible_for_its_seed() -> None:
    x = np.random.default_rng(7).lognormal(-1.0, 0.5, 40)
    ci = bs.bootstrap_mean_interval(x, seed=3)
    key = "rng" if "rng" in inspect.signature(stats.bootstrap).parameters else "random_state"  # scipy >= 1.15
    ref = stats.bootstrap((x,), np.mean, method="BCa", n_resamples=9999, **{key: np.random.default_rng(3)})
    assert ci == (ref.confidence_interval.low, ref.confidence_interval.high)
    med = stats.bootstrap((x,), np.median, method="BCa", n_resamples=9999, **{key: np.random.default_rng(3)})
    assert bs.bootstrap_interval(x, "median", seed=3) == (med.confidence_interval.low, med.confidence_interval.high)
    iqm_low, iqm_high = bs.bootstrap_interval(x, "iqm", seed=3)
    assert iqm_low < stats.trim_mean(x, 0.25) < iqm_high
    with pytest.raises(ValueError, match="unknown statistic 'mode'"):
        bs.bootstrap_interval(x, "mode")
    assert bs.bootstrap_mean_interval(x, seed=3) == ci and bs.bootstrap_mean_interval(x, seed=4) != ci
    assert ci[0] < np.mean(x) < ci[1]
    assert bs.bootstrap_mean_interval([0.4, 0.4, 0.4]) == (0.4, 0.4)
    assert bs.bootstrap_mean_interval([0.7]) == (0.7, 0.7)
    assert all(math.isnan(v) for v in bs.bootstrap_mean_interval([]))


def test_iqm_median_and_wilcoxon_edge_cases() -> None:
    assert bs.interquartile_mean([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx(4.5)  # the middle four
    assert bs.interquartile_mean([2.0]) == 2.0 and math.isnan(bs.interquartile_mean([]))
    assert bs.median([3.0, 1.0, 2.0]) == 2.0 and math.isnan(bs.median([]))
    d = np.array([0.3, -0.1, 0.25, 0.4, 0.05, 0.2])
    assert bs.wilcoxon_p(d) == pytest.approx(stats.wilcoxon(d).pvalue)
    assert bs.wilcoxon_p([0.0, 0.0, 0.0]) == 1.0 and math.isnan(bs.wilcoxon_p([]))


def test_tables_of_empty_and_one_trial_cells(tmp_path: Path) -> None:
    lost = {"seed": 0, "rmse_mm": None, "rmse_est_mm": None, "switches_actual": 2, "mean_power_A2": 9.0, "lost": True}
    kept = {"seed": 1, "rmse_mm": 0.5, "rmse_est_mm": 0.4, "switches_actual": 1, "mean_power_A2": 7.0, "lost": False}
    empty = cell_row("p", "nominal", [])
    assert empty["trials"] == 0 and all(math.isnan(empty[k]) for k in BENCHMARK_COLUMNS[4:])
    only_lost = cell_row("p", "nominal", [lost])
    assert only_lost["lost_rate"] == 1.0 and math.isnan(only_lost["rmse_mm_mean"])
    one = cell_row("p", "nominal", [lost, kept])
    assert (one["rmse_mm_mean"], one["rmse_mm_ci_low"], one["rmse_mm_ci_high"]) == (0.5, 0.5, 0.5)
    assert one["mean_power_A2"] == 7.0  # over kept trials only
    row = paired_row("q", "p", "nominal", [kept, {**lost, "seed": 2}], [{**lost, "seed": 1}, {**kept, "seed": 2}])
    assert row["common_kept"] == 0 and math.isnan(row["rmse_diff_mm_mean"]) and math.isnan(row["p_wilcoxon"])
    assert (row["lost_only_policy"], row["lost_only_baseline"], row["p_mcnemar"]) == (1, 1, 1.0)
    path = write_csv(tmp_path / "t.csv", BENCHMARK_COLUMNS, [empty])
    assert path.read_text().splitlines()[1] == "p,nominal,0,0" + "," * (len(BENCHMARK_COLUMNS) - 4)
