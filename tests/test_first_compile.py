"""The first run's split compile: the helper compiles exactly the kernel signatures the policy's
updates call, whatever the strategy, start and trajectory; it runs as a module; it is skipped
where it cannot help or is turned off; a helper that fails is reported, and one still running
when the command ends is stopped."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import numpy as np
import pytest

import baselines.controller_rows as controller_rows
from baselines import PidSqpPolicy, first_compile
from eddy_gym.envs.vector import EddySphereVectorEnv

sig = first_compile.signature


@pytest.mark.parametrize(("system", "observer"), [("5coil", "paper"), ("5coil", "force-scale"), ("4coil", "paper")])
def test_the_helpers_signatures_are_those_a_policys_updates_call(system: str, observer: str, monkeypatch) -> None:
    called: dict[str, set[tuple[Any, ...]]] = {"allocate": set(), "request": set()}
    real_allocate, real_request = controller_rows.allocate_rows, controller_rows.request_rows

    def allocate(*args: Any) -> None:
        called["allocate"].add(sig(args))
        real_allocate(*args)

    def request(*args: Any) -> None:
        called["request"].add(sig(args))
        real_request(*args)

    monkeypatch.setattr(controller_rows, "allocate_rows", allocate)
    monkeypatch.setattr(controller_rows, "request_rows", request)
    expected = first_compile.allocation_signature(system, observer)  # what the helper compiles
    for strategy, start in (("min-delta", "island"), ("min-power", "zero"), ("reference", "island")):
        policy = PidSqpPolicy(system, strategy, trajectory="hold", observer=observer, start=start)
        expected_request = sig(first_compile.request_args(policy.controller_rows))  # what finish() compiles
        env = EddySphereVectorEnv(
            3, system=system, trajectory="hold", trajectory_kwargs={"duration": 0.3, "settle": 0.1}
        )
        obs, _ = env.reset(seed=0)
        starts = np.ones(3, dtype=bool)
        for _ in range(3):
            action, _ = policy.predict(obs, episode_start=starts)
            obs, *_ = env.step(action)
            starts[:] = False
        env.close()
    assert called["allocate"] == {expected}
    assert called["request"] == {expected_request}
    # prepare() compiles the filter for a stand-in policy before the run's own is built: the same signature
    stand_in = PidSqpPolicy(system, "min-delta", observer=observer, start="zero")
    assert sig(first_compile.request_args(stand_in.controller_rows)) == expected_request


def test_the_helper_compiles_the_signature_as_a_module() -> None:
    """The module run as the helper runs: it ends well (on the suite's cache it loads the kernels),
    and the allocation it compiles has the one signature :func:`allocation_signature` names."""
    done = subprocess.run([sys.executable, "-m", "baselines.first_compile", "5coil", "paper"], timeout=300)
    assert done.returncode == 0
    code = (
        "from baselines import first_compile; from baselines.compiled_controller import allocate_rows; "
        "first_compile._compile_allocation('5coil', 'paper'); "
        "assert allocate_rows.signatures == [first_compile.allocation_signature('5coil', 'paper')]"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.mark.parametrize("system", ["5coil", "4coil"])
def test_the_helpers_island_search_signature_is_the_one_every_search_calls(system: str) -> None:
    """The cold search, the warm search and the planner's fallback all call the island search's SQP
    with the one signature the helper compiles (a fresh process: no other signature compiled)."""
    code = (
        "import numpy as np, eddy_gym\n"
        "from baselines import IslandSearch, PidSqpPolicy, stable_islands, first_compile\n"
        "from baselines.islands import StabilityModel\n"
        "from baselines.margin_kernel import margin_sqp, MAX_ITERATIONS\n"
        f"s = eddy_gym.load_system({system!r}); alpha = PidSqpPolicy(s).model.alpha; c = s.workspace_center\n"
        "stable_islands(s, c, [0, 0, 56e-6], alpha, n_starts=4)\n"
        "search = IslandSearch(s, alpha, n_starts=4); search(c, [0, 0, 56e-6]); search(c + 1e-3, [0, 0, 56e-6])\n"
        "assert search.last_was_warm\n"
        "m = StabilityModel(s, c, alpha); prev = stable_islands(s, c, [0, 0, 56e-6], alpha, n_starts=4)[0].currents\n"
        "out = np.empty(s.n_coils + 1)\n"
        "margin_sqp(m.q, m.m, np.array([0.0, 0.0, 56.0]), np.r_[prev, 0.0], float(s.current_limit), MAX_ITERATIONS, out)\n"
        f"assert margin_sqp.signatures == [first_compile.island_search_signature({system!r})], margin_sqp.signatures\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


def test_the_helper_names_its_usage() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "baselines.first_compile"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode != 0 and "usage: python -m baselines.first_compile SYSTEM OBSERVER" in done.stderr


def test_no_helper_where_it_cannot_help_or_is_turned_off(monkeypatch) -> None:
    monkeypatch.setattr(first_compile, "usable_cores", lambda: 2)
    assert first_compile.wanted()
    for var, value in ((first_compile.HELPER_SWITCH, "0"), ("NUMBA_DISABLE_JIT", "1")):
        monkeypatch.setenv(var, value)
        assert not first_compile.wanted()
        monkeypatch.delenv(var)
    monkeypatch.setattr(first_compile, "usable_cores", lambda: 1)
    assert not first_compile.wanted()


def test_a_failed_or_hung_helper_is_reported_and_stopped(monkeypatch, capsys) -> None:
    failing = first_compile.SplitCompile("5coil", "paper", [sys.executable, "-c", "import sys; sys.exit('no kernel')"])
    failing.finish(None)  # no policy: only the wait
    assert "the compile helper failed (exit 1: no kernel); compiling the allocation here" in capsys.readouterr().err
    failing.stop()
    monkeypatch.setattr(first_compile, "HELPER_TIMEOUT_S", 0.2)
    with first_compile.SplitCompile("5coil", "paper", [sys.executable, "-c", "import time; time.sleep(30)"]) as hung:
        assert hung.running
        hung.finish(None)
        assert "still running after 0 s" in capsys.readouterr().err
        assert hung.helper is not None and hung.helper.poll() is None
    assert hung.helper.returncode is not None and hung.helper.returncode != 0  # stopped on leaving
    ok = first_compile.SplitCompile("5coil", "paper", [sys.executable, "-c", "pass"])
    ok.finish(None)
    assert capsys.readouterr().err == ""
    ok.stop()


@pytest.mark.parametrize(
    ("bad", "says"),
    [
        (["--strategy", "reference", "--trajectory", "random"], "the 'reference' strategy plans ahead"),
        (["--strategy", "reference", "--start", "zero"], "start='zero' is for min-delta and min-power"),
    ],
)
def test_a_first_evaluate_refuses_arguments_the_policy_refuses_before_it_compiles(
    bad: list[str], says: str, tmp_path, monkeypatch, capsys
) -> None:
    """On an empty cache the argument combinations the pid-sqp policy refuses are refused before the
    helper starts, the notice is printed or anything compiles."""
    import eddy_cli.commands.evaluate as evaluate_command
    from eddy_cli.main import main

    def must_not_run(*_: Any, **__: Any) -> Any:
        raise AssertionError("compiling started before the arguments were checked")

    monkeypatch.setattr(evaluate_command, "kernels_cached", lambda: False)
    monkeypatch.setattr(evaluate_command, "compile_notice", must_not_run)
    monkeypatch.setattr(first_compile, "SplitCompile", must_not_run)
    monkeypatch.setattr(first_compile, "wanted", lambda: True)
    args = ["evaluate", "--policy", "pid-sqp", "--trials", "1", *bad, "--no-progress", "--out", str(tmp_path / "a")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err


def test_the_notice_says_what_runs(tmp_path, capsys) -> None:
    from eddy_cli.common import compile_notice

    assert compile_notice(tmp_path, split=True)
    assert "about 20-35 s" in capsys.readouterr().err
    assert compile_notice(tmp_path, split=False)
    assert "about 30-50 s" in capsys.readouterr().err


def test_a_first_evaluate_compiles_in_two_processes_and_stops_its_helper_whatever_happens(
    tmp_path, monkeypatch
) -> None:
    """The CLI's wiring on an empty cache: the helper starts for the command's system and observer,
    the notice says so, the policy's filter compiles here and the command waits for the helper; the
    helper is stopped when the command ends, also when the policy cannot be built."""
    import eddy_cli.commands.evaluate as evaluate_command
    from eddy_cli.main import main

    events: list[Any] = []

    class FakeSplit:
        running = True

        def __init__(self, system: str, observer: str) -> None:
            events.append(("start", system, observer))

        def prepare(self, system: Any, observer: str, also: Any = None) -> None:
            events.append(("prepare", system.n_coils, observer))
            if also is not None:  # the env's kernels, compiled here while the helper works
                events.append(("also", also()))

        def finish(self, policy: Any, also: Any = None) -> None:
            events.append(("finish", type(policy).__name__))

        def __enter__(self) -> FakeSplit:
            return self

        def __exit__(self, *exc: Any) -> None:
            events.append(("stop",))

    monkeypatch.setattr(evaluate_command, "kernels_cached", lambda: False)
    monkeypatch.setattr(evaluate_command, "compile_notice", lambda split: events.append(("notice", split)))
    monkeypatch.setattr(first_compile, "SplitCompile", FakeSplit)
    monkeypatch.setattr(first_compile, "wanted", lambda: True)
    args = ["evaluate", "--system", "5coil", "--policy", "pid-sqp", "--observer", "force-scale", "--trials", "1"]
    assert main([*args, "--trajectory", "hold", "--no-progress", "--no-figures", "--out", str(tmp_path / "a")]) == 0
    start = ("start", "5coil", "force-scale")
    prepared = [("prepare", 5, "force-scale"), ("also", None)]
    assert events == [start, ("notice", True), *prepared, ("finish", "PidSqpPolicy"), ("stop",)]
    events.clear()

    def unbuildable(*_: Any) -> Any:
        raise ValueError("no policy")

    with monkeypatch.context() as m:
        m.setattr(evaluate_command, "resolve_checked", unbuildable)
        assert main([*args, "--trajectory", "hold", "--no-progress", "--out", str(tmp_path / "b")]) == 2
    assert events == [start, ("notice", True), *prepared, ("stop",)]
    events.clear()
    monkeypatch.setattr(first_compile, "wanted", lambda: False)
    assert main([*args, "--trajectory", "hold", "--no-progress", "--no-figures", "--out", str(tmp_path / "c")]) == 0
    assert events == [("notice", False)]


@pytest.mark.parametrize("kwargs", [{}, {"randomize": "wide"}, {"plant": "rig"}], ids=["nominal", "wide", "rig"])
def test_compile_kernels_compiles_the_signatures_a_run_calls(kwargs: dict[str, Any], monkeypatch) -> None:
    """What the main process compiles while the helper works (the env's kernels) is what the
    run then calls: the same signature of every env kernel, for each plant option."""
    from eddy_gym.envs import simulation, stages
    from eddy_gym.evaluation import evaluate

    called: dict[str, list[set[tuple[Any, ...]]]] = {}
    phase = [0]
    for name in ("step", "start_sensors", "observe"):
        real = getattr(stages, name)
        called[name] = [set(), set()]

        def spy(*args: Any, _real: Any = real, _name: str = name) -> Any:
            called[_name][phase[0]].add(sig(args))
            return _real(*args)

        monkeypatch.setattr(stages, name, spy)
    simulation.compile_kernels("5coil", trajectory="hold", **kwargs)
    phase[0] = 1
    policy = PidSqpPolicy("5coil", "min-delta", trajectory="hold", start="zero")
    env_kwargs = {**kwargs, "trajectory_kwargs": {"duration": 0.3, "settle": 0.1}}
    evaluate(policy, "5coil", "hold", 2, 0, env_kwargs, progress=False, keep_telemetry=False)
    for name, (warm, run) in called.items():
        assert warm and warm == run, name


def test_a_first_evaluate_compiles_the_env_of_its_own_run(tmp_path, monkeypatch) -> None:
    """What the main process compiles during the wait is the run's env: its plant system and its
    plant options (an env built from other arguments would compile kernels the run never calls)."""
    import eddy_cli.commands.evaluate as evaluate_command
    from eddy_cli.main import main
    from eddy_gym.envs import simulation

    seen: list[tuple[Any, dict[str, Any]]] = []

    class FakeSplit:
        running = True

        def __init__(self, system: str, observer: str) -> None:
            pass

        def prepare(self, system: Any, observer: str, also: Any = None) -> None:
            also()

        def finish(self, policy: Any, also: Any = None) -> None:
            pass

        def __enter__(self) -> FakeSplit:
            return self

        def __exit__(self, *exc: Any) -> None:
            pass

    monkeypatch.setattr(evaluate_command, "kernels_cached", lambda: False)
    monkeypatch.setattr(first_compile, "SplitCompile", FakeSplit)
    monkeypatch.setattr(first_compile, "wanted", lambda: True)
    monkeypatch.setattr(simulation, "compile_kernels", lambda system, **kw: seen.append((system, kw)))
    args = ["evaluate", "--system", "5coil", "--policy", "pid-sqp", "--trials", "1", "--trajectory", "hold"]
    assert main([*args, "--randomize", "wide", "--no-progress", "--no-figures", "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--plant", "rig", "--no-progress", "--no-figures", "--out", str(tmp_path / "b")]) == 0
    assert [kw for _, kw in seen] == [
        {"trajectory": "hold", "randomize": "wide"},
        {"trajectory": "hold", "plant": "rig"},
    ]
    assert all(getattr(system, "n_coils", None) == 5 for system, _ in seen)
