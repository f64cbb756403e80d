"""Every shipped model loads, runs through the CLI's resolver, and reproduces its recorded results."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.trained_policy import METADATA_KEYS, load_policy  # noqa: E402
from eddy_gym.evaluation import evaluate  # noqa: E402

MODELS = sorted((Path(__file__).resolve().parents[1] / "agents" / "models").glob("*.zip"))
CHECKED_TRIALS = 2
"""Trials of each recorded condition re-run here (the first ones); the rest cost CI time for no new check."""


def test_models_are_shipped_with_metadata_and_curves() -> None:
    assert MODELS, "agents/models/ holds no models"
    for path in MODELS:
        meta = json.loads(path.with_suffix(".json").read_text())
        assert set(METADATA_KEYS) <= set(meta), path.name
        assert path.stem.startswith(f"{meta['algorithm']}-{meta['action_level']}-{meta['system']}"), path.name
        assert {"command", "seed", "steps", "wall_s"} <= set(meta["training"]), path.name
        assert path.with_suffix(".png").is_file(), f"{path.name}: training curve"
        assert meta.get("results"), f"{path.name}: no recorded results"
        assert path.stat().st_size < 1_000_000, f"{path.name} is not small"


def test_the_scratch_models_are_three_force_agents_trained_without_a_warm_start() -> None:
    scratch = [p for p in MODELS if "-scratch-s" in p.stem]
    assert [p.stem for p in scratch] == [f"ppo-force-5coil-scratch-s{k}" for k in range(3)]
    for path in scratch:
        meta = json.loads(path.with_suffix(".json").read_text())
        training = meta["training"]
        assert training["warm_start"] == "none" and training["imitation"] is None, path.name
        assert "--imitate" not in training["command"] and training["config"]["imitation_steps"] == 0
        assert meta["action_level"] == "force" and not meta["observation"].get("privileged")
        assert path.with_name(f"{path.stem}-evaluations.csv").is_file(), f"{path.name}: learning curve data"


def test_no_shipped_actor_takes_privileged_input() -> None:
    for path in MODELS:
        meta = json.loads(path.with_suffix(".json").read_text())
        assert not meta["observation"].get("privileged"), path.name
        assert not any(name.startswith("plant_") for name, _, _ in meta["env_spec"]["layout"]), path.name


@pytest.mark.parametrize("path", MODELS, ids=[p.stem for p in MODELS])
def test_a_shipped_model_reproduces_its_recorded_results(path: Path) -> None:
    meta = json.loads(path.with_suffix(".json").read_text())
    for rec in meta["results"]:
        policy = load_policy(path, trajectory=rec["trajectory"])
        ev = evaluate(
            policy, system=meta["system"], trajectory=rec["trajectory"], trials=CHECKED_TRIALS, seed=rec["seed"],
            env_kwargs={"randomize": rec["randomize"], **({"plant": rec["plant"]} if rec.get("plant") else {})},
            progress=False, keep_telemetry=False,
        )  # fmt: skip
        for trial, expected in zip(ev.trials, rec["rmse_per_trial"][:CHECKED_TRIALS]):
            if expected is None:
                assert trial.lost, f"{path.stem} seed {trial.seed}: recorded lost, now finished"
            else:
                assert not trial.lost, f"{path.stem} seed {trial.seed}: recorded {expected:.3f} mm, now lost"
                np.testing.assert_allclose(trial.rmse_mm, expected, rtol=0.03, err_msg=f"{path.stem} seed {trial.seed}")
