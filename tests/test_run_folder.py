"""Run folders stream: one trials.jsonl line per finished trial, summary.json throttled but complete at the end."""

from __future__ import annotations

import importlib
import json
import os
import signal
from pathlib import Path

import pytest

import eddy_gym.evaluation.run_folder as run_folder
from baselines import PidSqpPolicy
from eddy_gym.evaluation import Evaluation, TrialResult, evaluate
from eddy_gym.evaluation.run_folder import RunFolder, finished_trials, read_trials

HOLD = {"trajectory_kwargs": {"duration": 12.0}}


def _trial(seed: int, lost: bool = False) -> TrialResult:
    return TrialResult(
        seed=seed,
        rmse_mm=None if lost else 0.1 + seed / 100,
        rmse_until_lost_mm=3.0 if lost else None,
        switches=seed,
        mean_power_A2=1000.0 + seed,
        lost=lost,
        duration_s=4.25 if lost else 12.0,
        rmse_est_mm=None if lost else 0.2,
        switches_actual=1,
    )


def _ev(trials: list[TrialResult], n: int, complete: bool = True) -> Evaluation:
    return Evaluation("5coil", "hold", "pid-sqp", "min-delta", trials, {"seed": 0, "trials": n}, complete)


def _count_summary_writes(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    writes: list[str] = []
    original = run_folder.write_text_atomic

    def counting(path, text):
        if Path(path).name == "summary.json":
            writes.append(text)
        return original(path, text)

    monkeypatch.setattr(run_folder, "write_text_atomic", counting)
    return writes


def test_each_trial_is_one_jsonl_line_and_the_summary_is_not_rewritten_per_trial(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    writes = _count_summary_writes(monkeypatch)
    folder = RunFolder(tmp_path / "run", summary_interval_s=3600.0)
    folder.start(_ev([], 50))
    trials = [_trial(s, lost=s == 7) for s in reversed(range(50))]  # finishing out of seed order
    for k, t in enumerate(trials):
        folder.add(t)
        lines = (folder.path / "trials.jsonl").read_text().splitlines()
        assert len(lines) == k + 1 and json.loads(lines[-1]) == t.as_dict()
    assert len(writes) == 1  # only the start: 50 trials, no rewrite within the interval
    assert json.loads((folder.path / "summary.json").read_text())["trials"] == []
    summary = folder.finish(_ev(trials, 50), figures=False)
    assert len(writes) == 2
    on_disk = json.loads((folder.path / "summary.json").read_text())
    assert on_disk == summary and on_disk["complete"] is True and on_disk["lost_trials"] == 1
    assert [t["seed"] for t in on_disk["trials"]] == list(range(50))
    assert on_disk["trials"][7] == _trial(7, lost=True).as_dict()
    assert len((folder.path / "trials.jsonl").read_text().splitlines()) == 50  # finish adds no duplicate


def test_a_zero_interval_rewrites_the_summary_after_every_trial(tmp_path: Path, monkeypatch) -> None:
    writes = _count_summary_writes(monkeypatch)
    folder = RunFolder(tmp_path / "run", summary_interval_s=0.0)
    folder.start(_ev([], 3))
    for s in range(3):
        folder.add(_trial(s))
    assert [len(json.loads(w)["trials"]) for w in writes] == [0, 1, 2, 3]
    assert all(json.loads(w)["complete"] is False for w in writes)


def test_the_summary_interval_uses_the_monotonic_clock(tmp_path: Path, monkeypatch) -> None:
    now = [1000.0]
    monkeypatch.setattr(run_folder, "monotonic", lambda: now[0])
    writes = _count_summary_writes(monkeypatch)
    folder = RunFolder(tmp_path / "run")  # the default interval, 5 s
    folder.start(_ev([], 4))
    folder.add(_trial(0))
    now[0] += 4.9
    folder.add(_trial(1))
    assert len(writes) == 1
    now[0] += 0.2
    folder.add(_trial(2))
    assert len(writes) == 2 and len(json.loads(writes[-1])["trials"]) == 3


def test_a_torn_last_line_is_skipped_and_resume_keeps_whole_lines(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run")
    folder.start(_ev([], 4))
    for s in (0, 1):
        folder.add(_trial(s))
    jsonl = folder.path / "trials.jsonl"
    whole = jsonl.read_text()
    jsonl.write_text(whole + json.dumps(_trial(2).as_dict())[:25])  # killed in the middle of a write
    assert [r["seed"] for r in read_trials(jsonl)] == [0, 1]
    resumed = RunFolder(folder.path, resume=True)
    assert resumed.seeds == {0, 1} and jsonl.read_text() == whole
    resumed.start(_ev([], 4))
    resumed.add(_trial(3))
    assert [r["seed"] for r in read_trials(jsonl)] == [0, 1, 3]
    summary = resumed.finish(_ev([_trial(3)], 4), figures=False)
    assert [t["seed"] for t in summary["trials"]] == [0, 1, 3] and summary["complete"] is False  # seed 2 missing
    jsonl.write_text("not json\n" + whole)
    with pytest.raises(ValueError, match="line 1 is not a trial record"):
        read_trials(jsonl)


def test_finished_trials_also_reads_a_summary_without_a_trial_log(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run", summary_interval_s=0.0)
    folder.start(_ev([], 3))
    folder.add(_trial(0))
    folder.add(_trial(1, lost=True))
    (folder.path / "trials.jsonl").unlink()  # as a folder written before the trial log existed
    got = finished_trials(folder.path)
    assert [t.as_dict() for t in got] == [_trial(0).as_dict(), _trial(1, lost=True).as_dict()]


def test_overwrite_removes_the_trial_log_and_resume_refuses_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "trials.jsonl").write_text(json.dumps(_trial(5).as_dict()) + "\n")
    (out / "mine.jsonl").write_text("keep")
    with pytest.raises(FileExistsError):
        RunFolder(out)
    RunFolder(out, overwrite=True)
    assert not (out / "trials.jsonl").exists() and (out / "mine.jsonl").read_text() == "keep"
    with pytest.raises(ValueError, match="not both"):
        RunFolder(out, overwrite=True, resume=True)


def test_an_interrupted_evaluation_keeps_its_finished_trials_in_the_folder(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run")
    policy = PidSqpPolicy("5coil", trajectory="hold")
    folder.start(_ev([], 3))
    ev = evaluate(
        policy, "5coil", "hold", 3, 4, env_kwargs=HOLD, progress=False, batch_size=1, on_trial=folder.add,
        stop=lambda: (folder.path / "trials.jsonl").exists(), keep_telemetry=False,
    )  # fmt: skip
    assert not ev.complete and [t.seed for t in ev.trials] == [4]
    summary = folder.finish(ev, figures=False)
    assert summary["complete"] is False and [t["seed"] for t in summary["trials"]] == [4]
    assert [r["seed"] for r in read_trials(folder.path / "trials.jsonl")] == [4]
    assert (folder.path / "trial_4.csv").exists() and not (folder.path / "trial_5.csv").exists()


def test_a_subset_of_seeds_gives_the_same_trials_as_the_whole_run() -> None:
    policy = PidSqpPolicy("5coil", trajectory="hold")
    kw = {"randomize": "default", **HOLD}
    whole = evaluate(policy, "5coil", "hold", 3, 10, env_kwargs=kw, progress=False, keep_telemetry=False)
    part = evaluate(policy, "5coil", "hold", 3, 10, env_kwargs=kw, progress=False, seeds=[12, 10])
    assert [t.seed for t in part.trials] == [10, 12] and part.complete
    assert part.config["seed"] == 10 and part.config["trials"] == 3  # the run it is part of
    full = {t.seed: t.as_dict() for t in whole.trials}
    assert [t.as_dict() for t in part.trials] == [full[10], full[12]]
    none = evaluate(policy, "5coil", "hold", 3, 10, env_kwargs=kw, progress=False, seeds=[])
    assert none.trials == [] and none.complete
    for bad in ([13], [9], [10, 10], [10.0]):
        with pytest.raises(ValueError, match="seeds must be"):
            evaluate(policy, "5coil", "hold", 3, 10, env_kwargs=kw, progress=False, seeds=bad)


def test_reproduce_stops_between_conditions_and_keeps_the_finished_ones(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    reproduce = importlib.import_module("eddy_cli.reproduce")
    cli = importlib.import_module("eddy_cli.main")

    class SignalledAfterATrial(RunFolder):
        def add(self, trial: TrialResult) -> None:
            super().add(trial)
            os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C would, while the run goes on

    monkeypatch.setattr(reproduce, "RunFolder", SignalledAfterATrial)
    monkeypatch.setattr(reproduce, "CONDITIONS", [("5coil", "pid-sqp", "min-delta"), ("5coil", "open-loop", None)])
    out = tmp_path / "paper"
    assert cli.main(["reproduce", "--trials", "1", "--out", str(out), "--no-progress"]) == 130
    captured = capsys.readouterr()
    assert "interrupted" in captured.err and len(captured.err.strip().splitlines()) == 1
    assert "not finished: 5coil/open-loop" in captured.out
    done = json.loads((out / "5coil_min-delta" / "summary.json").read_text())
    assert done["complete"] is True and len(done["trials"]) == 1
    assert not (out / "5coil_open-loop").exists()
    assert list(json.loads((out / "summary.json").read_text())) == ["5coil/min-delta"]
