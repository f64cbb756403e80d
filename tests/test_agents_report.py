"""The RL results table's statistics: lost counts, RMSE on trials both finish, paired tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from agents.report import _against, group_name, markdown


def _model(rmse: list[float | None]) -> dict:
    return {"rmse_per_trial": rmse, "summary": {"lost_trials": sum(r is None for r in rmse)}}


def test_an_agent_group_is_compared_on_the_trials_both_finish_with_one_pair_per_trial() -> None:
    reference = [1.0, 2.0, None, 4.0]
    per_model = {"a-s0": _model([0.5, 1.0, 3.0, None]), "a-s1": _model([0.7, None, 3.0, 2.0])}
    out = _against(["a-s0", "a-s1"], per_model, reference, 4)
    assert out["lost"] == [1, 1]
    # seed 0 finishes trials 0, 1 (mean 0.75 against 1.5); seed 1 trials 0, 3 (1.35 against 2.5)
    assert out["rmse_both_mm"]["mean"] == pytest.approx((0.75 + 1.35) / 2)
    assert out["rmse_both_mm"]["std"] == pytest.approx(np.std([0.75, 1.35], ddof=1))
    assert out["baseline_rmse_both_mm"] == pytest.approx((1.5 + 2.5) / 2)
    # pairs: trial 0 (mean of 0.5, 0.7 against 1), trial 1 (1.0 against 2), trial 3 (2.0 against 4)
    expected = stats.ttest_rel([0.6, 1.0, 2.0], [1.0, 2.0, 4.0]).pvalue
    assert out["pairs"] == 3 and out["paired_t_p"] == pytest.approx(expected) and out["better_in"] == 3


def test_the_markdown_table_shows_residual_agents_against_their_controller_alone() -> None:
    row = {
        "agent": "ppo-residual-5coil", "training_seeds": 2, "lost": [0, 1], "baseline_lost": 2,
        "rmse_both_mm": {"mean": 0.9, "std": 0.02}, "baseline_rmse_both_mm": 1.6, "ratio": 0.56,
        "paired_t_p": 0.01, "pairs": 8, "better_in": 7, "steps": [50016, None], "trained_steps": [401408, 401408],
        "wall_s": [290.7, 300.0],
        "underneath": {
            "strategy": "min-power", "observer": "force-scale", "controller_lost": 0, "lost": [0, 1],
            "rmse_both_mm": {"mean": 0.95, "std": 0.03}, "baseline_rmse_both_mm": 1.0, "ratio": 0.95,
            "paired_t_p": 0.4, "pairs": 9, "better_in": 5,
        },
    }  # fmt: skip
    result = {"randomize": "wide", "seeds": [1000, 1009], "baseline": {"rmse_mm": {"mean": 1.64}, "lost_trials": 2}}
    text = markdown({**result, "rows": [row]})
    assert (
        "| ppo-residual-5coil | 2 | 0, 1 (2) | 0.900 +- 0.020 (1.600) | 0.56 | 0.0100 (8, 7) | 50k, ? (401k, 401k)"
        in text
    )
    assert "| ppo-residual-5coil | pid-sqp min-power, force-scale observer | 0, 1 (0) | 0.950 +- 0.030 (1.000)" in text
    assert group_name(Path("m/ppo-force-5coil-s12.zip")) == "ppo-force-5coil"


def test_compare_runs_each_residual_groups_own_controller_alone(tmp_path: Path, monkeypatch) -> None:
    import json
    from types import SimpleNamespace

    import agents.report as report

    evaluated = []

    def fake_evaluate(policy, **kwargs):
        evaluated.append(policy)
        rmse = [0.5, 0.6] if isinstance(policy, SimpleNamespace) else [1.0, None]
        trials = [{"rmse_mm": r} for r in rmse]
        summary = {"trials": trials, "lost_trials": rmse.count(None), "rmse_mm": {"mean": 0.0, "std": 0.0}}
        return SimpleNamespace(summary=lambda: summary)

    settings = {"residual_scale": 3e-5, "strategy": "min-power", "observer": "force-scale", "tuning": "tuned"}

    def fake_load(path, trajectory):
        meta = {"action_level": "residual", "level_kwargs": settings, "training": {"steps": 8, "wall_s": 1.0}}
        return SimpleNamespace(metadata=meta)

    models = []
    for k in (0, 1):
        path = tmp_path / f"ppo-residual-5coil-s{k}.zip"
        path.with_suffix(".json").write_text(json.dumps({"system": "5coil"}))
        models.append(path)
    monkeypatch.setattr(report, "evaluate", fake_evaluate)
    monkeypatch.setattr(report, "load_policy", fake_load)
    result = report.compare(models, "wide", 2, 1000)
    controllers = [p for p in evaluated if not isinstance(p, SimpleNamespace)]
    assert [(c.strategy, c.observer, c.tuning_name) for c in controllers] == [
        ("min-delta", "paper", "paper"),
        ("min-power", "force-scale", "tuned"),  # the controller the agents correct, with its tuning
    ]
    row = result["rows"][0]
    assert row["lost"] == [0, 0] and row["baseline_lost"] == 1 and row["underneath"]["controller_lost"] == 1
    assert row["underneath"]["strategy"] == "min-power" and row["underneath"]["observer"] == "force-scale"
    assert row["underneath"]["tuning"] == "tuned"
    settings_b = {**settings, "observer": "paper"}
    monkeypatch.setattr(
        report, "load_policy", lambda path, trajectory: SimpleNamespace(
            metadata={"action_level": "residual", "level_kwargs": settings if "s0" in path.stem else settings_b}
        ),
    )  # fmt: skip
    with pytest.raises(ValueError, match="its training seeds differ in action level or settings"):
        report.compare(models, "wide", 2, 1000)
