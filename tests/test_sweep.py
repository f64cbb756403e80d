"""``eddy-gym sweep`` on local Ray Tune: seeds, interruption and resume, a failed trial, an Optuna search."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("ray.tune", reason="sweeps need the 'distributed' extra")

from agents.sweep import load_search_space, score_of  # noqa: E402

SMALL = ["--set", "n_envs=8", "--set", "batch_size=256", "--timesteps", "2048", "--eval-trials", "1", "--quiet"]
TIMEOUT_S = 300


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "eddy_cli", "sweep", "--action", "residual", *args]


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / "results.csv").open() as fh:
        return list(csv.DictReader(fh))


def _finished(out: Path) -> int:
    try:
        return sum(r["status"] == "TERMINATED" for r in _rows(out))
    except (OSError, KeyError):
        return 0


def _run(cmd: list[str], **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, env={**os.environ, **env})


@pytest.fixture(scope="module")
def shared_ray():
    """One local Ray session for the sweeps run in this process (a sweep started while Ray is
    up uses it and leaves it up): Ray starts once for them, not once per sweep."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def _sweep(capsys, *args: str) -> SimpleNamespace:
    """``eddy-gym sweep --action residual ARGS`` in this process, on the shared Ray session:
    its exit status and what it printed."""
    from eddy_cli.main import main

    capsys.readouterr()
    code = main(["sweep", "--action", "residual", *args])
    out = capsys.readouterr()
    return SimpleNamespace(returncode=code, stdout=out.out, stderr=out.err)


def test_two_seed_sweep_interrupted_and_resumed(tmp_path):
    out = tmp_path / "sweep"
    # 3 validation trials make a trial last ~15 s: longer than Tune's 5 s grace for running trials at a stop
    slow = [*SMALL]
    slow[slow.index("--eval-trials") + 1] = "3"
    proc = subprocess.Popen(
        _cli("--seeds", "2", "--max-concurrent", "1", "--out", str(out), *slow),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + TIMEOUT_S
        # results.csv fills as trials finish: interrupt once the first is in (one trial at a time)
        while not _finished(out) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        text, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, text
    assert "2 trials: 1 finished, 0 failed, 1 not finished" in text and "eddy-gym sweep --resume" in text
    first = {r["seed"]: r for r in _rows(out)}
    assert first["0"]["status"] == "TERMINATED"
    # the second trial is unfinished, or was not yet created when the sweep stopped
    assert set(first) == {"0"} or first["1"]["status"] == "UNFINISHED"

    again = _run([sys.executable, "-m", "eddy_cli", "sweep", "--out", str(out), "--resume", "--seeds", "3"])
    assert again.returncode == 2 and "drop --seeds" in again.stderr
    done = _run([sys.executable, "-m", "eddy_cli", "sweep", "--out", str(out), "--resume", "--quiet"])
    assert done.returncode == 0, done.stdout + done.stderr
    rows = {r["seed"]: r for r in _rows(out)}
    assert set(rows) == {"0", "1"} and {r["status"] for r in rows.values()} == {"TERMINATED"}
    assert rows["0"] == first["0"]  # the finished trial was kept, not run again
    for r in rows.values():
        assert int(r["steps"]) == 2048 and float(r["wall_s"]) > 0 and int(r["trials"]) == 3
        rmse = float(r["rmse_mm"]) if r["rmse_mm"] else None
        assert float(r["score"]) == pytest.approx(score_of(rmse, int(r["lost"]), 3))

    best = min(rows.values(), key=lambda r: (int(r["lost"]), float(r["rmse_mm"] or "inf")))
    meta = json.loads((out / "ppo-residual-5coil-best.json").read_text())
    assert meta["sweep"]["seed"] == int(best["seed"]) and meta["sweep"]["trial"] == best["trial"]
    assert meta["action_level"] == "residual" and meta["training"]["steps"] == 2048
    assert meta["training"]["seed"] == int(best["seed"])
    checkpoint = next((out / "tune").glob(f"run_trial_{best['trial']}_*/checkpoint_*/model.zip"))
    assert (out / "ppo-residual-5coil-best.zip").read_bytes() == checkpoint.read_bytes()
    for seed, row in rows.items():  # every trial's model, named for agents.report
        kept = json.loads((out / "models" / f"ppo-residual-5coil-s{seed}.json").read_text())
        assert kept["sweep"]["trial"] == row["trial"] and kept["training"]["seed"] == int(seed)
        assert (out / "models" / f"ppo-residual-5coil-s{seed}.zip").is_file()

    # the kept model is the one evaluated: the trial's thread setting reproduces its validation trial
    ev = _run([sys.executable, "-m", "eddy_cli", "evaluate", "--policy", str(out / "ppo-residual-5coil-best.zip"),
               "--trials", "3", "--seed", "5000", "--randomize", "wide", "--out", str(tmp_path / "eval"), "--no-progress"], OMP_NUM_THREADS="1")  # fmt: skip
    assert ev.returncode in (0, 1), ev.stderr
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["lost_trials"] == int(best["lost"])
    if best["rmse_mm"]:
        assert summary["rmse_mm"]["mean"] == pytest.approx(float(best["rmse_mm"]), rel=0.05)


def test_failed_trial_does_not_fail_the_sweep(tmp_path, shared_ray, capsys):
    search = tmp_path / "space.yml"
    search.write_text("learning_rate: {grid: [3.0e-4, lin_abc]}\n")
    out = tmp_path / "sweep"
    # a value no algorithm takes is refused before any trial runs, naming it
    res = _sweep(capsys, "--seeds", "1", "--search", str(search), "--out", str(out), *SMALL)
    assert res.returncode == 2 and "hyperparameter learning_rate='lin_abc': must be a finite number > 0" in res.stderr
    # one that passes the checks and fails inside SB3 (PPO asserts batch_size > 1) fails its trial only
    search.write_text("batch_size: {grid: [256, 1]}\n")
    res = _sweep(capsys, "--seeds", "1", "--search", str(search), "--out", str(out), "--select", "best",
                 "--eval-every", "1024", *SMALL)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    assert "2 trials: 1 finished, 1 failed, 0 not finished" in res.stdout
    rows = {r["config.batch_size"]: r for r in _rows(out)}
    assert rows["1"]["status"] == "ERROR"
    assert "ppo refused the hyperparameters (" in rows["1"]["error"] and "batch_size=1," in rows["1"]["error"]
    assert "`batch_size` must be greater than 1" in rows["1"]["error"]  # SB3's own reason, passed on
    assert rows["256"]["status"] == "TERMINATED" and int(rows["256"]["steps"]) == 2048
    meta = json.loads((out / "ppo-residual-5coil-best.json").read_text())
    assert meta["sweep"]["config"] == {"batch_size": 256}
    assert "1 failed" in res.stdout and "ppo refused" in res.stdout
    # --select best: the trial reports (and keeps) its best periodic evaluation, at 1024 or 2048 steps
    with next((out / "tune").glob("run_trial_*/checkpoint_*/evaluations.csv")).open() as fh:
        evals = list(csv.DictReader(fh))
    assert [int(e["steps"]) for e in evals] == [1024, 2048]
    top = min(evals, key=lambda e: (int(e["lost"]), float(e["rmse_mm"] or "inf")))
    good = rows["256"]
    assert good["lost"] == top["lost"] and good["rmse_mm"] == top["rmse_mm"]
    assert meta["selected_at"]["steps"] == int(top["steps"]) and meta["sweep"]["select"] == "best"
    assert meta["validation"]["lost_trials"] == int(top["lost"])


def test_optuna_search_trains_each_configuration_over_every_seed(tmp_path, shared_ray, capsys):
    search = tmp_path / "space.yml"
    search.write_text("learning_rate: {loguniform: [1e-4, 1e-3]}\nn_epochs: 2\n")  # 1e-4: a float here, as written
    out = tmp_path / "sweep"
    small = [*SMALL]
    small[small.index("2048")] = "1024"
    res = _sweep(capsys, "--seeds", "2", "--samples", "2", "--search", str(search), "--out", str(out), *small)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = _rows(out)
    assert len(rows) == 4 and {r["status"] for r in rows} == {"TERMINATED"}
    by_rate: dict[str, set[str]] = {}
    for r in rows:
        by_rate.setdefault(r["config.learning_rate"], set()).add(r["seed"])
    assert len(by_rate) == 2 and all(seeds == {"0", "1"} for seeds in by_rate.values())  # Repeater
    assert all(1e-4 <= float(lr) <= 1e-3 for lr in by_rate)
    assert {r["config.n_epochs"] for r in rows} == {"2"}
    meta = json.loads((out / "ppo-residual-5coil-best.json").read_text())
    # the searched value reached the trainer as a number: the model's merged config has it
    lr = meta["training"]["config"]["hyperparams"]["learning_rate"]
    assert isinstance(lr, float) and lr == pytest.approx(meta["sweep"]["config"]["learning_rate"])
    names = sorted(p.name for p in (out / "models").glob("*.zip"))
    assert len(names) == 4 and all(n.startswith("ppo-residual-5coil-c") for n in names)
    assert len({n.rsplit("-s", 1)[0] for n in names}) == 2  # one group per configuration, two seeds each


def test_searched_values_round_trip_as_yaml():
    from agents.config import apply_overrides
    from agents.sweep import _overrides_of

    config = {"learning_rate": 1e-05, "gamma": 0.99, "net": [64, 64], "name": "lin_3e-4", "big": 1e20}
    back = apply_overrides({}, _overrides_of(config, config))
    assert back == config and isinstance(back["learning_rate"], float) and isinstance(back["big"], float)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("learning_rate: {normal: [0, 1]}\n", r"learning_rate: expected one of \['uniform'"),
        ("learning_rate: {loguniform: [0, 1.0e-3]}\n", r"loguniform takes \[lo, hi\] with lo < hi and lo > 0"),
        ("gamma: {uniform: [0.99, 0.9]}\n", r"gamma: uniform takes \[lo, hi\] with lo < hi, got \[0.99, 0.9\]"),
        ("seed: {choice: [1, 2]}\n", r"'seed' is set by --seeds"),
        ("n_steps: {choice: []}\n", r"n_steps: choice takes a non-empty list"),
        ("- 1\n- 2\n", r"must be a non-empty mapping"),
        ("a: [\n", r"is not valid YAML"),
        ("n_steps: {randint: [64.5, 256]}\n", r"randint takes \[lo, hi\] \(integers\)"),
        ("policy_kwargs: {net_arch: [64, 64]}\n", r"nested entries as dotted keys"),
        ("gamma: {grid: [0.9, 0.99]}\nlearning_rate: {uniform: [1.0e-4, 1.0e-3]}\n", r"a grid cannot be mixed"),
    ],
)
def test_bad_search_space_is_one_line_error(tmp_path, text, match):
    path = tmp_path / "space.yml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_search_space(path)


def test_loguniform_bounds_in_yaml_exponent_form_are_numbers(tmp_path):
    path = tmp_path / "space.yml"
    path.write_text("learning_rate: {loguniform: [1e-5, 1e-3]}\n")
    assert load_search_space(path) == {"learning_rate": {"loguniform": [1e-5, 1e-3]}}


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--seeds", "1", "--set", "n_epochz=3"], r"ppo does not take the hyperparameter\(s\) \['n_epochz'\]"),
        (["--seeds", "2", "--first-seed", "99999"], r"training seeds must be < 100000"),
        (["--seeds", "1", "--samples", "3"], r"--samples 3 needs a search space with distributions"),
        (["--seeds", "1", "--set", "n_epochs"], r"--set expects KEY=VALUE"),
    ],
)
def test_bad_settings_are_refused_before_ray_starts(tmp_path, args, match):
    from agents.config import apply_overrides  # noqa: F401  (the same parser as the trials)
    from agents.sweep import SweepSettings, check_sweep

    seeds = int(args[args.index("--seeds") + 1])
    first = int(args[args.index("--first-seed") + 1]) if "--first-seed" in args else 0
    samples = int(args[args.index("--samples") + 1]) if "--samples" in args else 1
    overrides = [args[i + 1] for i, a in enumerate(args) if a == "--set"]
    with pytest.raises(ValueError, match=match):
        check_sweep(SweepSettings("ppo", "residual", overrides=overrides), {}, seeds, samples, first)


def test_sweep_cli_refuses_bad_folders(tmp_path, monkeypatch, capsys):
    from eddy_cli.main import main

    monkeypatch.setenv("RAY_ADDRESS", "")
    out = tmp_path / "full"
    out.mkdir()
    (out / "x").write_text("x")

    def refused(*argv: str) -> str:
        """The one line ``eddy-gym sweep ARGV`` prints, once it exits 2."""
        capsys.readouterr()
        assert main(["sweep", *argv]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, err
        return err

    assert "exists and is not empty" in refused("--action", "residual", "--seeds", "1", "--out", str(out))
    assert "no sweep to resume" in refused("--out", str(tmp_path / "none"), "--resume")
    missing = str(tmp_path / "missing.yml")
    assert "does not exist" in refused(
        "--action", "residual", "--seeds", "1", "--out", str(tmp_path / "o"), "--search", missing
    )
    assert "--action and --seeds are required" in refused("--out", str(tmp_path / "p"))
    err = refused("--action", "residual", "--seeds", "1", "--set", "n_epochz=3", "--out", str(tmp_path / "q"))
    assert err.strip().endswith("['n_epochz']") and not (tmp_path / "q").exists()
    assert "drop --seeds" in refused("--out", str(tmp_path / "none"), "--resume", "--seeds", "2")


def test_check_sweep_probes_fixed_choice_and_range_values():
    from agents.sweep import SweepSettings, check_sweep

    settings = SweepSettings("ppo", "residual")
    ok = {"n_epochs": {"fixed": 2}, "gamma": {"choice": [0.9, 0.99]}, "learning_rate": {"loguniform": [1e-4, 1e-3]}}
    check_sweep(settings, ok, 2, 4, 0)  # nothing to refuse
    with pytest.raises(ValueError, match=r"\['clip_rangee'\]"):
        check_sweep(settings, {"gamma": {"choice": [0.9]}, "clip_rangee": {"choice": [0.1, 0.2]}}, 1, 1, 0)


def test_a_trials_recorded_command_carries_the_warm_start_and_the_extra_validation():
    from agents.sweep import SweepSettings, _train_command
    from eddy_cli.main import build_parser

    s = SweepSettings("ppo", "force", timesteps=300000, imitation_steps=200000, eval_also=["none"])
    cmd = _train_command(s, 4, {}, [])
    args = build_parser().parse_args([a if a != "DIR" else "/tmp/x" for a in cmd[cmd.index("train") :]])
    assert args.imitate == 200000 and args.eval_also == ["none"] and args.seed == 4 and args.action == "force"


def test_check_sweep_refuses_a_warm_start_or_validation_that_every_trial_would_refuse():
    from agents.sweep import SweepSettings, check_sweep

    with pytest.raises(ValueError, match="imitation warm start fits a PPO actor-critic: use --algo ppo, got sac"):
        check_sweep(SweepSettings("sac", "force", imitation_steps=1000), {}, 1, 1, 0)
    with pytest.raises(ValueError, match="repeats a validation condition"):
        check_sweep(SweepSettings("ppo", "residual", eval_also=["wide"]), {}, 1, 1, 0)


def test_score_over_conditions_orders_trials_as_the_checkpoint_choice_does():
    from agents.sweep import score_over_conditions

    # lost trials plus R / (1 + R): ratios 0.5 and 1.5 (R = 1), 1 lost
    assert score_over_conditions([(1.0, 0, 2.0), (0.3, 1, 0.2)]) == pytest.approx(1 + 0.5)
    # fewer lost trials always rank first, whatever the RMSE: (lost total, R) in train's order
    cases = [
        [(0.9, 1, 1.6), (0.2, 0, 0.2)],  # 1 lost, R ~0.78
        [(0.9, 0, 1.6), (2.2, 0, 0.2)],  # 0 lost, R ~5.8
        [(0.8, 0, 1.6), (None, 5, 0.2)],  # a condition lost whole: 5 lost, R infinite
        [(3.0, 3, 1.6), (0.3, 3, 0.2)],  # 6 lost, R 1.69
        [(0.9, 0, 1.6), (0.25, 0, 0.2)],  # 0 lost, R ~0.91
    ]
    order = sorted(range(len(cases)), key=lambda k: score_over_conditions(cases[k]))
    train_order = sorted(
        range(len(cases)),
        key=lambda k: (
            sum(n for _, n, _ in cases[k]),
            float("inf") if any(r is None for r, _, _ in cases[k]) else np.mean([r / f for r, _, f in cases[k]]),
        ),
    )
    assert order == train_order == [4, 1, 0, 2, 3]
    assert score_over_conditions([(0.2, 0, None)]) == pytest.approx(0.2 / 1.2)  # no reference: against 1 mm
    with pytest.raises(ValueError, match="at least one validation condition"):
        score_over_conditions([])


def test_a_trial_with_extra_validation_reports_the_score_over_all_conditions(tmp_path):
    from agents.sweep import SweepSettings, _keep, score_over_conditions

    def meta(randomize, also: bool) -> dict:
        v = {"randomize": randomize, "rmse_mm": {"mean": 0.8, "std": 0.1}, "lost_trials": 1}
        if also:
            v["also"] = {"wide": {"rmse_mm": 1.2, "lost_trials": 2}}
            v["reference_rmse_mm"] = {"none": 0.2, "wide": 1.6}
        return {"validation": v, "training": {"steps": 2048, "wall_s": 1.0}}

    s = SweepSettings("ppo", "force", eval_trials=5, eval_also=["wide"])
    m = _keep(tmp_path / "run", tmp_path / "keep", meta(None, True), s, 3, 2.0)  # main: the nominal plant
    assert m["score"] == pytest.approx(score_over_conditions([(0.8, 1, 0.2), (1.2, 2, 1.6)]))
    ratio = (0.8 / 0.2 + 1.2 / 1.6) / 2
    assert m["score"] == pytest.approx(3 + ratio / (1 + ratio))
    assert m["lost"] == 1 and m["lost_total"] == 3
    assert json.loads((tmp_path / "keep" / "metrics.json").read_text())["score"] == m["score"]
    plain = _keep(tmp_path / "run", tmp_path / "keep2", meta("wide", False), SweepSettings("ppo", "residual"), 3, 2.0)
    assert plain["score"] == pytest.approx(score_of(0.8, 1, 5)) and plain["lost_total"] != plain["lost_total"]  # NaN


def test_select_best_scores_the_chosen_evaluation_in_every_condition(tmp_path):
    """--select best with --eval-also: the extra conditions scored are the chosen checkpoint's, not the final one's."""
    from agents.sweep import SweepSettings, _keep, score_over_conditions

    run = tmp_path / "run"
    run.mkdir()
    refs = {"wide": 1.6, "none": 0.2}
    final = {
        "training": {"steps": 4096, "wall_s": 1.0},
        "validation": {
            "randomize": "wide", "rmse_mm": {"mean": 1.0, "std": 0.1}, "lost_trials": 2,
            "also": {"none": {"rmse_mm": 0.5, "lost_trials": 1}}, "reference_rmse_mm": refs,
        },
    }  # fmt: skip
    chosen = {
        "rmse_mm": {"mean": 0.9, "std": 0.05},
        "lost_trials": 0,
        "also": {"none": {"rmse_mm": 0.21, "lost_trials": 0}},
    }
    best = {"selected_at": {"steps": 2048, "rmse_mm": 0.9, "lost": 0}, "selection": {"steps": 2048},
            "validation": {**final["validation"], **chosen}}  # fmt: skip
    (run / "best.json").write_text(json.dumps(best))
    (run / "best.zip").write_bytes(b"model")
    s = SweepSettings("ppo", "residual", eval_trials=5, eval_also=["none"], select="best")
    m = _keep(run, tmp_path / "keep", final, s, 0, 2.0)
    assert m["selected_steps"] == 2048 and m["lost_total"] == 0
    assert m["score"] == pytest.approx(score_over_conditions([(0.9, 0, 1.6), (0.21, 0, 0.2)]))
    assert json.loads((tmp_path / "keep" / "model.json").read_text())["validation"]["also"]["none"]["rmse_mm"] == 0.21
    del best["selection"]
    (run / "best.json").write_text(json.dumps(best))
    with pytest.raises(ValueError, match="has no selection block"):
        _keep(run, tmp_path / "keep3", final, s, 0, 2.0)


def test_a_sweep_with_extra_validation_scores_every_condition(tmp_path, shared_ray, capsys):
    from agents.sweep import score_over_conditions

    out = tmp_path / "sweep"
    res = _sweep(capsys, "--seeds", "1", "--out", str(out), "--select", "best", "--eval-every", "1024",
                 "--eval-also", "none", *SMALL)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    (row,) = _rows(out)
    meta = json.loads((out / "ppo-residual-5coil-best.json").read_text())
    v = meta["validation"]
    refs = v["reference_rmse_mm"]
    assert set(refs) == {"wide", "none"} and set(v["also"]) == {"none"}
    conditions = [(v["rmse_mm"]["mean"], v["lost_trials"], refs["wide"])]
    conditions.append((v["also"]["none"]["rmse_mm"], v["also"]["none"]["lost_trials"], refs["none"]))
    assert float(row["score"]) == pytest.approx(score_over_conditions(conditions))
    assert int(row["lost_total"]) == v["lost_trials"] + v["also"]["none"]["lost_trials"]
    assert meta["sweep"]["score"] == pytest.approx(float(row["score"]))
    assert meta["sweep"]["lost_total"] == int(row["lost_total"])
    assert f"({row['lost_total']} over all validation conditions), score {float(row['score']):.4g}" in res.stdout
    # the kept evaluation is the one train's rule over both conditions chose
    assert meta["selection"]["steps"] == int(row["selected_steps"])
    assert "over all validation conditions" in meta["selection"]["rule"]


def test_each_trial_steps_its_env_on_the_cpus_it_reserves(monkeypatch):
    """Trials side by side must not share cores: a trial's env gets as many numba threads as the
    trial reserves CPUs (at least one, at most numba's), set before it trains."""
    from dataclasses import asdict

    import numba

    import agents.sweep as sweep_module
    from agents.sweep import run_trial, trial_threads

    most = numba.config.NUMBA_NUM_THREADS
    assert trial_threads(1.0) == 1 and trial_threads(0.5) == 1 and trial_threads(1.9) == 1
    assert trial_threads(2.0) == min(2, most) and trial_threads(1000.0) == most
    seen: list[int] = []

    def fake_train(*args, **kwargs):
        seen.append(numba.get_num_threads())
        raise RuntimeError("stop here")

    monkeypatch.setattr("agents.train.train", fake_train)
    monkeypatch.setattr(sweep_module.tune, "get_checkpoint", lambda: None)
    settings = sweep_module.SweepSettings(algo="ppo", env_id="EddySphere-5coil-v0", action="force", timesteps=256)
    before = numba.get_num_threads()
    try:
        for cpus in (1.0, 2.0):
            numba.set_num_threads(most)  # a trial must set its count, not inherit one
            with pytest.raises(RuntimeError, match="stop here"):
                run_trial({"seed": 0}, asdict(settings), [], 0, cpus=cpus)
    finally:
        numba.set_num_threads(before)
    assert seen == [1, min(2, most)]
