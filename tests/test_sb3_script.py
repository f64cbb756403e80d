"""The "your own SB3 script" of README and docs/agents.md runs as written, and its reward-scale helper."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]


def _snippet(doc: str, heading: str) -> str:
    text = (ROOT / doc).read_text()
    after = text[text.index(heading) :]
    return after[after.index("```python\n") + len("```python\n") : after.index("\n```", after.index("```python"))]


def test_readme_and_docs_give_the_same_script() -> None:
    assert _snippet("README.md", "### Your own SB3 script") == _snippet("docs/agents.md", "## Your own SB3 script")


def test_the_script_runs_briefly_and_states_both_returns(tmp_path: Path) -> None:
    code = _snippet("docs/agents.md", "## Your own SB3 script")
    assert "torch.set_num_threads(1)" in code and "VecNormalize(" in code and "EddyVecEnv(" in code
    short = code.replace("TIMESTEPS, EPISODES = 1_000_000, 8", "TIMESTEPS, EPISODES = 256, 2")
    short = short.replace('"duration": 30.0', '"duration": 8.0')
    assert short.count("256, 2") == 1 and '"duration": 8.0' in short
    short += "\nprint('threads', torch.get_num_threads())\nprint('paper', *paper)\n"
    proc = subprocess.run([sys.executable, "-c", short], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(x for x in proc.stdout.splitlines() if x.startswith("return per episode"))
    found = re.fullmatch(r"return per episode: agent (-?\d+), paper's controller (-?\d+) \(same episodes\)", line)
    assert found, line
    agent, paper = float(found[1]), float(found[2])
    assert "threads 1" in proc.stdout
    # 8 s episodes at 30 Hz: 240 updates of at most 10 each (a loss adds at most 1,100)
    assert -2400 - 1100 <= agent < 0 and -2400 <= paper < 0
    printed = [float(v) for v in next(x for x in proc.stdout.splitlines() if x.startswith("paper ")).split()[1:]]
    from agents.reward_scale import baseline_returns

    again = baseline_returns(
        episodes=2, seed=10_000, trajectory="random", trajectory_kwargs={"duration": 8.0}, randomize="default"
    )
    np.testing.assert_allclose(printed, again, rtol=1e-12)  # the helper is deterministic in its seed
    assert round(float(np.mean(printed))) == paper


def test_baseline_returns_are_the_evaluations_returns_on_the_same_trials() -> None:
    """Two independent loops (the SB3 adapter here, the evaluation runner there) sum the same rewards."""
    from agents.reward_scale import baseline_returns
    from baselines import PidSqpPolicy
    from eddy_gym.evaluation import evaluate

    kwargs = {"trajectory_kwargs": {"duration": 12.0}, "randomize": "wide"}
    ours = baseline_returns(episodes=3, seed=123, trajectory="hold", **kwargs)
    ev = evaluate(PidSqpPolicy("5coil", trajectory="hold"), trajectory="hold", trials=3, seed=123, env_kwargs=kwargs,
                  progress=False, keep_telemetry=False)  # fmt: skip
    theirs = [t.episode_return for t in ev.trials]
    np.testing.assert_allclose(ours, theirs, rtol=1e-6)  # the adapter's rewards are float32
    assert ev.summary()["return"]["mean"] == pytest.approx(np.mean(theirs))
    assert len(set(np.round(ours, 3))) == 3  # three different episodes, not one repeated
    privileged = baseline_returns(episodes=3, seed=123, trajectory="hold", privileged=True, **kwargs)
    np.testing.assert_array_equal(privileged, ours)  # the same episodes: privileged changes only what is observed
    with pytest.raises(ValueError, match="episodes must be an integer >= 1, got 0"):
        baseline_returns(episodes=0)
