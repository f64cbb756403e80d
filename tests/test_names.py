"""One name and one owner per quantity: renamed public names still work for one version (warning),
the contract keys kept their spelling, and the shared literals live in one place only."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest

from eddy_gym.renamed import RENAMED

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("eddy_gym", "baselines", "agents", "hardware_bridge", "eddy_cli", "benchmarks")


def _build(owner: str, **kwargs):
    if owner == "ActuatorParams":
        from eddy_gym.plant.actuators import ActuatorParams

        return ActuatorParams(**kwargs)
    if owner == "SafetyLimits":
        from hardware_bridge.safety import SafetyLimits

        return SafetyLimits(100.0, **kwargs)
    if owner == "NominalModel":
        import dataclasses

        from baselines.nominal import NominalModel

        nominal = NominalModel.paper("5coil")
        values = {f.name: getattr(nominal, f.name) for f in dataclasses.fields(nominal) if f.init}
        values.pop("slew")
        return NominalModel(**values, **kwargs)
    raise AssertionError(owner)


@pytest.mark.parametrize("owner", ["ActuatorParams", "SafetyLimits", "NominalModel"])
def test_the_old_slew_keyword_and_attribute_warn_and_mean_the_new(owner: str) -> None:
    with pytest.warns(DeprecationWarning, match="'slew_rate' is deprecated.*use 'slew'") as caught:
        old = _build(owner, slew_rate=640.0)
    assert caught[0].filename == __file__  # the warning points at the caller's line
    assert old.slew == _build(owner, slew=640.0).slew == 640.0
    with pytest.warns(DeprecationWarning, match="slew_rate"):
        assert old.slew_rate == 640.0
    with pytest.raises(TypeError, match="give 'slew' only, not also its old name 'slew_rate'"):
        _build(owner, slew=1.0, slew_rate=2.0)


def test_the_old_class_attribute_reads_the_default_and_old_pickles_load() -> None:
    import pickle

    from eddy_gym.plant.actuators import ActuatorParams
    from hardware_bridge.safety import SafetyLimits

    with pytest.warns(DeprecationWarning, match="slew_rate"):
        assert SafetyLimits.slew_rate == SafetyLimits.slew == 3000.0
    params = ActuatorParams(lag=0.2, slew=5.0)
    old_state = {"lag": 0.2, "slew_rate": 5.0, "coupling": None}  # an object pickled before the rename
    restored = ActuatorParams.__new__(ActuatorParams)
    restored.__setstate__(old_state)  # what pickle does with the old state
    assert restored.slew == 5.0 and restored == params
    assert pickle.loads(pickle.dumps(params)) == params


def test_a_frozen_settings_object_stays_frozen_under_its_old_name() -> None:
    import dataclasses

    from eddy_gym.plant.actuators import ActuatorParams

    params = ActuatorParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.slew_rate = 1.0  # type: ignore[misc]
    assert params.slew == 1000.0


def test_the_solver_unit_scale_has_its_own_name() -> None:
    import baselines.scaling as scaling

    assert scaling.SOLVER_UNITS_PER_NEWTON == 1e6 and scaling.SOLVER_UNITS_PER_N_PER_M == 1e3
    with pytest.warns(DeprecationWarning, match="'FORCE_SCALE'.*'SOLVER_UNITS_PER_NEWTON'"):
        assert scaling.FORCE_SCALE == scaling.SOLVER_UNITS_PER_NEWTON
    with pytest.warns(DeprecationWarning, match="STIFFNESS_SCALE"):
        from baselines.scaling import STIFFNESS_SCALE  # noqa: F401
    with pytest.raises(AttributeError, match="no attribute 'NOT_A_NAME'"):
        scaling.NOT_A_NAME  # noqa: B018


def test_the_force_levels_newtons_per_action_keep_the_contract_key() -> None:
    from agents.action_levels import ActionLevel

    level = ActionLevel("force", "5coil", 30.0, force_scale=2e-4)
    assert level.newtons_per_action == 2e-4
    assert level.kwargs == {"force_scale": 2e-4}  # the level_kwargs key models record
    with pytest.warns(DeprecationWarning, match="'force_scale'.*'newtons_per_action'"):
        assert level.force_scale == 2e-4


def test_the_lag_keyword_of_the_closed_form_currents() -> None:
    from eddy_gym.plant.actuators import currents_at

    new = currents_at(0.0, 50.0, lag=0.1, slew=1000.0, t=0.05)
    with pytest.warns(DeprecationWarning, match="'tau'.*'lag'"):
        old = currents_at(0.0, 50.0, tau=0.1, slew=1000.0, t=0.05)
    assert old == new


def test_the_ekf_latency_attribute() -> None:
    from baselines.ekf import EKF
    from baselines.nominal import NominalModel

    ekf = EKF(NominalModel.paper("5coil"), 1 / 30)
    with pytest.warns(DeprecationWarning, match="'latency'.*'latency_frames'"):
        assert ekf.latency == ekf.latency_frames == 1


def test_every_rename_is_listed() -> None:
    import agents.action_levels  # noqa: F401
    import baselines.ekf  # noqa: F401
    import baselines.nominal  # noqa: F401
    import baselines.scaling  # noqa: F401
    import eddy_gym.plant.randomization  # noqa: F401
    import hardware_bridge.safety  # noqa: F401

    listed = {(owner.rsplit(".", 1)[-1], old, new) for owner, names in RENAMED.items() for old, new in names.items()}
    assert listed >= {
        ("ActuatorParams", "slew_rate", "slew"),
        ("EpisodeDraws", "slew_rate", "slew"),
        ("NominalModel", "slew_rate", "slew"),
        ("SafetyLimits", "slew_rate", "slew"),
        ("ActionLevel", "force_scale", "newtons_per_action"),
        ("EKF", "latency", "latency_frames"),
        ("currents_at", "tau", "lag"),
        ("scaling", "FORCE_SCALE", "SOLVER_UNITS_PER_NEWTON"),
        ("scaling", "STIFFNESS_SCALE", "SOLVER_UNITS_PER_N_PER_M"),
    }
    rows = [line for line in (ROOT / "docs" / "deprecations.md").read_text().splitlines() if line.startswith("| `")]
    for owner, old, new in listed:
        assert any(row.startswith(f"| `{old}`") and f"| `{new}` |" in row and owner in row for row in rows), (
            f"docs/deprecations.md has no row for {owner}.{old} -> {new}"
        )


def test_the_plant_records_name_lag_slew_and_latency_once() -> None:
    from eddy_gym.envs.state import episode_dtype
    from eddy_gym.plant.randomization import EpisodeDraws

    names = set(episode_dtype(5, 5).names)
    assert {"lag", "slew", "latency_frames"} <= names and not names & {"tau", "slew_rate", "latency"}
    assert {"lag", "slew", "latency_frames"} <= set(EpisodeDraws.__dataclass_fields__)


def test_the_shared_defaults_come_from_one_source() -> None:
    from eddy_gym.calibration import load_system
    from eddy_gym.calibration.mpem_yaml import EDDY_GYM_DEFAULTS
    from eddy_gym.calibration.system import DEFAULT_CURRENT_LIMIT, DEFAULT_FREQUENCY, CoilSystem
    from eddy_gym.envs.registration import CONTROL_HZ
    from eddy_gym.plant.sample import ALUMINIUM_CONDUCTIVITY, DEFAULT_RADIUS, SphereSample
    from eddy_gym.sensing import FRAME_RATE_HZ
    from hardware_bridge.emulator import Emulator
    from hardware_bridge.runner import RolloutConfig

    assert CONTROL_HZ == FRAME_RATE_HZ == RolloutConfig().control_hz == 30.0
    assert (DEFAULT_CURRENT_LIMIT, DEFAULT_FREQUENCY) == (100.0, 14.5e3)  # the paper's array
    assert EDDY_GYM_DEFAULTS["current_limit"] == CoilSystem.current_limit == DEFAULT_CURRENT_LIMIT
    assert EDDY_GYM_DEFAULTS["frequency"] == CoilSystem.frequency == DEFAULT_FREQUENCY
    assert load_system("5coil").current_limit == DEFAULT_CURRENT_LIMIT
    assert SphereSample().radius == RolloutConfig().sample_radius == DEFAULT_RADIUS == 0.010
    assert SphereSample().conductivity == ALUMINIUM_CONDUCTIVITY
    import inspect

    assert inspect.signature(Emulator).parameters["fps"].default == FRAME_RATE_HZ


SOURCES = {
    # literal -> the modules allowed to spell it in code (docstrings and comments are prose)
    3.5e7: {"eddy_gym/plant/sample.py"},
    14.5e3: {"eddy_gym/calibration/system.py"},
}
RATE_NAMES = {
    "fps",
    "render_fps",
    "frame_rate",
    "sample_radius",
    "radius",
    "conductivity",
    "frequency",
    "current_limit",
}
"""Names whose numeric value (a default, a keyword argument, a dict entry) must come from an owner."""


def _is_number(node: ast.AST | None) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) in (int, float)


SHARED_VALUES = (30.0, 0.010, 3.5e7, 100.0, 14.5e3)
"""30 Hz, 10 mm, 3.5e7 S/m, 100 A, 14.5 kHz: the shared values, each owned by one module."""


def _watched(name: str) -> bool:
    return name in RATE_NAMES or name.endswith("_hz")


def _is_shared(node: ast.AST | None) -> bool:
    return _is_number(node) and any(math.isclose(node.value, v) for v in SHARED_VALUES)  # type: ignore[union-attr]


def _code_constants(tree: ast.AST) -> list[ast.Constant]:
    docstrings = {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }
    return [n for n in ast.walk(tree) if isinstance(n, ast.Constant) and id(n) not in docstrings]


def _python_files():
    for package in PACKAGES:
        yield from sorted((ROOT / package).rglob("*.py"))


ALLOWED_DEFAULTS = {"eddy_gym/plant/sample.py", "eddy_gym/calibration/system.py"}


def _strays(rel: str, text: str) -> list[str]:
    """The copies of a shared literal in one module's code (``rel``: its path from the root)."""
    stray = []
    tree = ast.parse(text)
    for node in _code_constants(tree):
        for value, owners in SOURCES.items():
            if isinstance(node.value, float) and math.isclose(node.value, value) and rel not in owners:
                stray.append(f"{rel}:{node.lineno}: {node.value!r}")
    for node in ast.walk(tree):
        pairs: list[tuple[str, ast.AST | None]]
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            pairs = [(node.target.id, node.value)]
        elif isinstance(node, ast.arguments):
            pos = node.posonlyargs + node.args
            pairs = list(zip([a.arg for a in pos[len(pos) - len(node.defaults) :]], node.defaults))
            pairs += [(a.arg, d) for a, d in zip(node.kwonlyargs, node.kw_defaults)]
        elif isinstance(node, ast.Call):
            pairs = [(k.arg, k.value) for k in node.keywords if k.arg]
        elif isinstance(node, ast.Dict):
            pairs = [
                (k.value, v)
                for k, v in zip(node.keys, node.values)
                if isinstance(k, ast.Constant) and isinstance(k.value, str)
            ]
        elif (
            isinstance(node, ast.BinOp)
            and isinstance(node.op, ast.Div)
            and _is_number(node.left)
            and _is_number(node.right)
        ):
            if node.right.value == 30:  # type: ignore[attr-defined]  # a 30 Hz period spelled 1 / 30
                stray.append(f"{rel}:{node.lineno}: {ast.unparse(node)}")
            continue
        else:
            continue
        for name, value in pairs:
            if _watched(name) and _is_shared(value) and rel not in ALLOWED_DEFAULTS:
                stray.append(f"{rel}:{value.lineno}: {name} = {value.value!r}")  # type: ignore[union-attr]
    return stray


def test_the_paper_literals_are_spelled_once() -> None:
    """3.5e7 S/m and 14.5 kHz appear in code only at their sources; no rate, radius, conductivity,
    frequency or current limit (a default, a keyword argument, a dict entry) is a shared value
    spelled as a bare number outside them, and no period is spelled 1 / 30."""
    stray = [s for path in _python_files() for s in _strays(path.relative_to(ROOT).as_posix(), path.read_text())]
    assert not stray, "literals beside their single source:\n" + "\n".join(stray)


def test_the_scan_sees_a_copy() -> None:
    """The scan above is not vacuous: a copied conductivity and a bare frame-rate default are caught,
    prose is not."""
    snippet = 'def f(fps: float = 30.0):\n    """3.5e7 S/m in prose"""\n    return 3.5e7\n'
    assert _strays("x.py", snippet) == ["x.py:3: 35000000.0", "x.py:1: fps = 30.0"]
    assert _strays("eddy_gym/plant/sample.py", "conductivity: float = 3.5e7\n") == []
    more = "A = {'current_limit': 100.0, 'render_fps': 30}\nB = run(control_hz=30)\nC = 1 / 30\n"
    assert sorted(_strays("y.py", more)) == sorted(
        ["y.py:1: current_limit = 100.0", "y.py:1: render_fps = 30", "y.py:2: control_hz = 30", "y.py:3: 1 / 30"]
    )
