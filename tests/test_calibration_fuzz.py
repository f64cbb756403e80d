"""Fuzzing the calibration loader with mutated real files (hypothesis).

Every mutated file either loads a system whose field and gradient are finite on a grid
across its workspace, or is refused with a ``ValueError`` naming the file; never another
exception, never a hang (each load runs in a worker process and is bounded in time).
"""

from __future__ import annotations

import multiprocessing
import os
import re
import tempfile
import traceback
from collections.abc import Iterator
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from eddy_gym.calibration import BUNDLED_SYSTEMS, CoilSystem, load_calibration, save_calibration

from .conftest import REAL_CALIBRATIONS

LOAD_TIME_LIMIT_S = 2.0
"""A load (with its field check) that takes longer than this counts as a hang (real files take milliseconds).

Loads run in a child process, so a hang is killed at this bound instead of stalling the suite."""


def _seed_texts() -> dict[str, bytes]:
    """The real calibrations and the bundled systems as written by ``save_calibration``."""
    texts = {name: path.read_bytes() for name, path in REAL_CALIBRATIONS.items()}
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in BUNDLED_SYSTEMS.items():
            texts[name] = save_calibration(make(), Path(tmp) / f"{name}.yaml").read_bytes()
    return texts


SEEDS = _seed_texts()
NUMBER = re.compile(rb"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")
REPLACEMENTS = [
    b"1e308",
    b"1e400",
    b"-1e300",
    b"1e200",
    b"5e-324",
    b"1e-200",
    b".nan",
    b".inf",
    b"-.inf",
    b"0",
    b"-0.0",
    b"-1",
    b"75e-3",
    b"9" * 400,
    b"9" * 1200,
    b"'text'",
    b"abc",
    b"[]",
    b"{}",
    b"~",
    b"true",
    b"2020-13-45",
]
BOMB = b"".join(
    [b"l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n"]
    + [f"l{k}: &l{k} [{', '.join([f'*l{k - 1}'] * 9)}]\n".encode() for k in range(1, 9)]
)


def _replace_number(text: bytes, pick: int, new: bytes) -> bytes:
    spans = [m.span() for m in NUMBER.finditer(text)]
    if not spans:
        return text
    start, end = spans[pick % len(spans)]
    return text[:start] + new + text[end:]


def _edit_lines(text: bytes, pick: int, op: str) -> bytes:
    lines = text.split(b"\n")
    k = pick % len(lines)
    if op == "delete":
        del lines[k]
    elif op == "duplicate":
        lines.insert(k, lines[k])
    elif op == "anchor":  # anchor the value on line k, alias it onto another key's line
        j = (pick * 7919) % len(lines)
        lines[k] = re.sub(rb":(\s|$)", rb": &fz\1", lines[k], count=1)
        lines[j] = re.sub(rb":\s.*$", rb": *fz", lines[j], count=1)
    elif op == "bomb":
        lines[k] = re.sub(rb":\s.*$", rb": *l8", lines[k], count=1)
        lines.insert(0, BOMB.decode().rstrip("\n").encode())
    return b"\n".join(lines)


@st.composite
def mutated(draw: st.DrawFn) -> tuple[str, bytes]:
    """A seed file's bytes after one to four random mutations."""
    name = draw(st.sampled_from(sorted(SEEDS)))
    text = SEEDS[name]
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["number", "delete", "duplicate", "anchor", "bomb", "truncate", "flip"]))
        pick = draw(st.integers(0, 10**6))
        if op == "number":
            text = _replace_number(text, pick, draw(st.sampled_from(REPLACEMENTS)))
        elif op == "truncate":
            text = text[: pick % (len(text) + 1)]
        elif op == "flip":
            if text:
                k = pick % len(text)
                text = text[:k] + bytes([text[k] ^ (1 << draw(st.integers(0, 7)))]) + text[k + 1 :]
        else:
            text = _edit_lines(text, pick, op)
    return name, text


def _workspace_grid(system: CoilSystem, n: int = 5) -> np.ndarray:
    """An n x n x n grid spanning the closed workspace box, shape (n**3, 3) (m)."""
    axes = [np.linspace(lo, hi, n) for lo, hi in system.workspace]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _assert_fields_finite(system: CoilSystem) -> None:
    """Field (offset included) and gradient at full current, alternating signs, finite across the workspace."""
    if system.workspace is None:
        return
    points = _workspace_grid(system)
    signs = np.where(np.arange(system.n_coils) % 2 == 0, 1.0, -1.0)
    currents = np.broadcast_to(system.current_limit * signs, (len(points), system.n_coils))
    assert np.all(np.isfinite(system.field(points, currents, include_offset=True))), "non-finite field"
    assert np.all(np.isfinite(system.gradient5(points, currents))), "non-finite gradient"


def check_file(path: str) -> tuple[str, str]:
    """Load one file: ``("loaded", "")``, ``("refused", message)`` or ``("error", traceback)``."""
    try:
        system = load_calibration(path)
    except ValueError as exc:
        return "refused", str(exc)
    except BaseException:  # any other exception is the finding
        return "error", traceback.format_exc()
    try:
        _assert_fields_finite(system)
    except AssertionError as exc:
        return "error", f"loaded, but {exc} in the workspace {system.workspace.tolist()}"
    return ("loaded" if system.workspace is None else "loaded, fields checked"), ""


def _serve(conn: Connection) -> None:
    """Worker loop: answer :func:`check_file` for each path received, until ``None``."""
    while (path := conn.recv()) is not None:
        conn.send(check_file(path))


class LoaderWorker:
    """A child process that loads files, so that a hang is detected and killed, not waited for."""

    def __init__(self) -> None:
        self._ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else None)
        self._start()

    def _start(self) -> None:
        self.conn, child = self._ctx.Pipe()
        self.proc = self._ctx.Process(target=_serve, args=(child,), daemon=True)
        self.proc.start()
        child.close()
        self.conn.send(str(REAL_CALIBRATIONS["Navion"]))  # warm-up: imports, first load
        assert self.conn.poll(120), "the loader worker did not start"
        self.conn.recv()

    def check(self, path: Path, limit_s: float) -> tuple[str, str]:
        """:func:`check_file` in the child; ``("hang", ...)`` (and a fresh child) if no answer in ``limit_s``."""
        self.conn.send(str(path))
        if self.conn.poll(limit_s):
            return self.conn.recv()
        self.proc.kill()
        self.proc.join()
        self._start()
        return "hang", f"no answer within {limit_s} s"

    def close(self) -> None:
        self.conn.send(None)
        self.proc.join(5)
        if self.proc.is_alive():
            self.proc.kill()


@pytest.fixture(scope="module")
def worker() -> Iterator[LoaderWorker]:
    w = LoaderWorker()
    yield w
    w.close()


@settings(
    max_examples=int(os.environ.get("EDDY_GYM_FUZZ_EXAMPLES", "400")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(case=mutated())
def test_mutated_calibration_loads_finite_or_is_refused_naming_the_file(
    case: tuple[str, bytes], tmp_path_factory: pytest.TempPathFactory, worker: LoaderWorker
) -> None:
    name, text = case
    path = tmp_path_factory.mktemp("fuzz") / f"mutated_{name}.yaml"
    path.write_bytes(text)
    outcome, detail = worker.check(path, LOAD_TIME_LIMIT_S)
    event(outcome)
    assert outcome in ("loaded", "loaded, fields checked", "refused"), f"{outcome}: {detail}"
    if outcome == "refused":
        assert path.name in detail, detail


def test_the_mutations_reach_both_outcomes() -> None:
    """The fuzzer is not vacuous: its seeds load, and one mutation of each kind is refused."""
    for name, text in SEEDS.items():
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"{name}.yaml"
            path.write_bytes(text)
            _assert_fields_finite(load_calibration(path))
            for bad in (_edit_lines(text, 3, "bomb"), text + b"\nSystem_Name: again\n", text + b"\n\xff"):
                path.write_bytes(bad)
                try:
                    load_calibration(path)
                except ValueError as exc:
                    assert path.name in str(exc)
                else:
                    raise AssertionError(f"{name}: a mutated file loaded: {bad[:80]!r}")
