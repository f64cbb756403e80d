"""The first run's split compile: the helper compiles exactly the kernel signatures the policy's
updates call, whatever the strategy, start and trajectory; it is skipped on one core, and a helper
that outlasts its time is stopped."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import numpy as np
import pytest

import baselines.controller_rows as controller_rows
from baselines import PidSqpPolicy, first_compile
from eddy_gym.envs.vector import EddySphereVectorEnv


def _signature(args: tuple[Any, ...]) -> tuple[Any, ...]:
    return first_compile._signature(args)


@pytest.mark.parametrize("observer", ["paper", "force-scale"])
def test_the_helpers_signatures_are_those_a_policys_updates_call(observer: str, monkeypatch) -> None:
    called: dict[str, set[tuple[Any, ...]]] = {"allocate": set(), "request": set()}
    real_allocate, real_request = controller_rows.allocate_rows, controller_rows.request_rows

    def allocate(*args: Any) -> None:
        called["allocate"].add(_signature(args))
        real_allocate(*args)

    def request(*args: Any) -> None:
        called["request"].add(_signature(args))
        real_request(*args)

    monkeypatch.setattr(controller_rows, "allocate_rows", allocate)
    monkeypatch.setattr(controller_rows, "request_rows", request)
    helper = PidSqpPolicy("5coil", "min-delta", observer=observer, start="zero")  # what the helper builds
    expected_allocate = _signature(first_compile.allocation_args(helper._state))
    expected_request = _signature(first_compile.request_args(helper._state))
    for strategy, start in (("min-delta", "island"), ("min-power", "zero"), ("reference", "island")):
        policy = PidSqpPolicy("5coil", strategy, trajectory="hold", observer=observer, start=start)
        assert _signature(first_compile.allocation_args(policy._state)) == expected_allocate
        env = EddySphereVectorEnv(
            3, system="5coil", trajectory="hold", trajectory_kwargs={"duration": 0.3, "settle": 0.1}
        )
        obs, _ = env.reset(seed=0)
        starts = np.ones(3, dtype=bool)
        for _ in range(3):
            action, _ = policy.predict(obs, episode_start=starts)
            obs, *_ = env.step(action)
            starts[:] = False
        env.close()
    assert called["allocate"] == {expected_allocate}
    assert called["request"] == {expected_request}


def test_another_system_has_other_signatures() -> None:
    five = PidSqpPolicy("5coil", "min-delta", start="zero")
    four = PidSqpPolicy("4coil", "min-delta", start="zero")
    assert _signature(first_compile.allocation_args(five._state)) != _signature(
        first_compile.allocation_args(four._state)
    )


def test_no_helper_on_one_core_or_when_turned_off(monkeypatch) -> None:
    monkeypatch.setattr(first_compile.os, "cpu_count", lambda: 1)
    assert first_compile.start("5coil", "paper") is None
    monkeypatch.setattr(first_compile.os, "cpu_count", lambda: 2)
    monkeypatch.setenv(first_compile.HELPER_SWITCH, "0")
    assert first_compile.start("5coil", "paper") is None


def test_a_helper_that_outlasts_its_time_is_stopped(monkeypatch) -> None:
    monkeypatch.setattr(first_compile, "HELPER_TIMEOUT_S", 0.2)
    slow = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    first_compile.finish(None, slow)  # no policy: only the wait
    assert slow.returncode is not None and slow.returncode != 0


def test_a_failed_command_stops_its_helper_at_once() -> None:
    slow = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    first_compile.stop(slow)
    assert slow.returncode is not None and slow.returncode != 0
    first_compile.stop(None)  # nothing to stop


def test_the_helper_names_its_usage() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "baselines.first_compile"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode != 0 and "usage: python -m baselines.first_compile SYSTEM OBSERVER" in done.stderr


def test_a_first_evaluate_compiles_in_two_processes_and_a_failed_one_stops_its_helper(tmp_path, monkeypatch) -> None:
    """The CLI's wiring on an empty cache (the notice says so): the helper starts for the command's
    system and observer, the policy's filter compiles here, the command waits for the helper; a
    policy that cannot be built stops the helper at once."""
    import eddy_cli.commands.evaluate as evaluate_command
    from eddy_cli.main import main

    events: list[Any] = []

    def start(system: str, observer: str) -> subprocess.Popen[bytes]:
        events.append(("start", system, observer))
        return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])

    def finish(policy: Any, helper: subprocess.Popen[bytes]) -> None:
        events.append(("finish", type(policy).__name__, helper.poll()))
        helper.kill()
        helper.wait()

    def stop(helper: subprocess.Popen[bytes]) -> None:
        events.append(("stop",))
        helper.kill()
        helper.wait()

    monkeypatch.setattr(evaluate_command, "compile_notice", lambda split: split)
    monkeypatch.setattr(first_compile, "start", start)
    monkeypatch.setattr(first_compile, "finish", finish)
    monkeypatch.setattr(first_compile, "stop", stop)
    args = ["evaluate", "--system", "5coil", "--policy", "pid-sqp", "--observer", "force-scale", "--trials", "1"]
    assert main([*args, "--trajectory", "hold", "--no-progress", "--no-figures", "--out", str(tmp_path / "a")]) == 0
    assert events == [("start", "5coil", "force-scale"), ("finish", "PidSqpPolicy", None)]
    events.clear()
    bad = ["--strategy", "reference", "--trajectory", "random", "--out", str(tmp_path / "b")]
    assert main([*args, *bad, "--no-progress"]) == 2
    assert events == [("start", "5coil", "force-scale"), ("stop",)]
    events.clear()
    monkeypatch.setattr(first_compile, "wanted", lambda: False)
    assert main([*args, "--trajectory", "hold", "--no-progress", "--no-figures", "--out", str(tmp_path / "c")]) == 0
    assert events == []
