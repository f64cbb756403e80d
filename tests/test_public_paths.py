"""The import paths users rely on, and the old flat module paths kept for one version."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from eddy_gym._moved import MOVED

ROOT = Path(__file__).resolve().parents[1]

PUBLIC = [
    ("eddy_gym", "load_system"),
    ("eddy_gym", "CoilSystem"),
    ("eddy_gym", "ENV_IDS"),
    ("eddy_gym.policy", "Policy"),
    ("eddy_gym.policy", "EnvSpec"),
    ("eddy_gym.policy", "check_spec"),
    ("eddy_gym.observation", "Observer"),
    ("eddy_gym.observation", "ObservationLayout"),
    ("eddy_gym.evaluation", "evaluate"),
    ("eddy_gym.evaluation", "TrialResult"),
    ("eddy_gym.physics", "sphere_gain"),
    ("eddy_gym.physics", "sphere_alpha"),
    ("eddy_gym.physics", "force_matrix"),
    ("eddy_gym.calibration", "fit"),
    ("eddy_gym.identification", "identify_file"),
    ("eddy_gym.rllib", "register"),
    ("baselines", "PidSqpPolicy"),
    ("baselines", "OpenLoopPolicy"),
    ("baselines", "stable_islands"),
    ("baselines", "ForceAllocator"),
    ("agents", "load_policy"),
]


@pytest.mark.parametrize(("module", "name"), PUBLIC, ids=[f"{m}.{n}" for m, n in PUBLIC])
def test_a_public_name_imports_from_its_documented_path(module: str, name: str) -> None:
    if module == "eddy_gym.rllib":
        pytest.importorskip("ray")
    assert getattr(importlib.import_module(module), name) is not None


def test_the_env_ids_are_registered() -> None:
    import gymnasium

    import eddy_gym

    assert set(eddy_gym.ENV_IDS) == {"EddySphere-5coil-v0", "EddySphere-4coil-v0"}
    for env_id in eddy_gym.ENV_IDS:
        assert env_id in gymnasium.registry


@pytest.mark.parametrize(("old", "new"), sorted(MOVED.items()))
def test_an_old_module_path_warns_and_is_the_new_module(old: str, new: str) -> None:
    assert not (ROOT / (old.replace(".", "/") + ".py")).exists(), f"{old}: the old file is back"
    sys.modules.pop(old, None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(old)
    assert module is importlib.import_module(new)
    assert any(issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught)


def test_the_old_paths_work_as_attributes_and_in_from_imports() -> None:
    code = (
        "import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
        "import eddy_gym\n"
        "try:\n    from eddy_gym.trajectories import TRAJECTORIES\nexcept DeprecationWarning as e:\n    print('warned', e)\n"
        "warnings.simplefilter('ignore')\n"
        "from eddy_gym.trajectories import TRAJECTORIES\n"
        "from eddy_gym.tasks.trajectories import TRAJECTORIES as NEW\n"
        "print(TRAJECTORIES is NEW, eddy_gym.sensors.__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    lines = out.stdout.splitlines()
    assert lines[0].startswith("warned eddy_gym.trajectories moved to eddy_gym.tasks.trajectories")
    assert lines[1] == "True eddy_gym.sensing.cameras"
