"""numba's cached kernels are dropped when any kernel source changes (a cached caller links its
callees' old code otherwise), saved one at a time, and named apart per specialisation."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from eddy_gym.kernels import cache as kernel_cache

ROOT = Path(__file__).resolve().parents[1]


def _project(root: Path) -> tuple[Path, Path]:
    core, ctrl = root / "eddy_gym", root / "baselines"
    for pkg in (core, ctrl):
        (pkg / "__pycache__").mkdir(parents=True)
    (core / "kern.py").write_text("from numba import njit\n@njit(cache=True)\ndef f(x):\n    return x\n")
    (core / "plain.py").write_text("def g():\n    return 1\n")
    (ctrl / "user.py").write_text(
        "from numba import njit\nfrom eddy_gym.kern import f\n@njit(cache=True)\ndef h(x):\n    return f(x)\n"
    )
    return core, ctrl


def _cached(folder: Path, module: str) -> list[Path]:
    files = [folder / f"{module}.h-3.py311.nbi", folder / f"{module}.h-3.py311.1.nbc"]
    for f in files:
        f.write_bytes(b"cached")
    return files


def test_a_changed_callee_drops_the_callers_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    core, ctrl = _project(tmp_path)
    assert kernel_cache.kernel_sources(tmp_path) == [core / "kern.py", core / "plain.py", ctrl / "user.py"]
    assert kernel_cache.kernel_modules(kernel_cache.kernel_sources(tmp_path)) == [core / "kern.py", ctrl / "user.py"]
    stale = _cached(ctrl / "__pycache__", "user")
    other = ctrl / "__pycache__" / "user.cpython-311.pyc"
    other.write_bytes(b"bytecode")
    # no stamp yet: files of unknown provenance go, and the folders are stamped
    assert sorted(kernel_cache.refresh(tmp_path)) == sorted(stale)
    assert other.exists() and (ctrl / "__pycache__" / kernel_cache.STAMP_NAME).is_file()
    fresh = _cached(ctrl / "__pycache__", "user")
    assert kernel_cache.refresh(tmp_path) == []  # sources unchanged: the cache stays
    assert all(f.exists() for f in fresh)
    (tmp_path / "eddy_gym" / "plain.py").write_text("SCALE = 2.0\n")  # a constant a kernel may freeze in
    assert sorted(kernel_cache.refresh(tmp_path)) == sorted(fresh)
    fresh = _cached(ctrl / "__pycache__", "user")
    (core / "kern.py").write_text("from numba import njit\n@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    assert sorted(kernel_cache.refresh(tmp_path)) == sorted(fresh)  # the callee changed: the caller's cache goes
    assert not any(f.exists() for f in fresh) and other.exists()


def test_numba_cache_dir_is_followed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from numba.core.caching import UserProvidedCacheLocator

    _, ctrl = _project(tmp_path / "src")
    cache_root = tmp_path / "cache"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache_root))
    folder = cache_root / UserProvidedCacheLocator.get_suitable_cache_subpath(str(ctrl / "user.py"))
    folder.mkdir(parents=True)
    stale = _cached(folder, "user")
    assert sorted(kernel_cache.refresh(tmp_path / "src")) == sorted(stale)
    assert (folder / kernel_cache.STAMP_NAME).is_file()


def test_the_project_itself_is_stamped() -> None:
    root = Path(kernel_cache.__file__).resolve().parents[2]
    sources = kernel_cache.kernel_sources(root)
    names = {p.relative_to(root).as_posix() for p in kernel_cache.kernel_modules(sources)}
    assert {"eddy_gym/kernels/small_linalg.py", "baselines/sqp_kernel.py", "agents/mlp_actor.py"} <= names
    assert "baselines/scaling.py" in {
        p.relative_to(root).as_posix() for p in sources
    }  # SOLVER_UNITS_PER_NEWTON, frozen in
    kernel_cache.refresh(root)
    assert kernel_cache.refresh(root) == []  # a second refresh with the same sources deletes nothing


def test_concurrent_cache_saves_of_one_kernel_keep_each_specialisation_apart(tmp_path: Path) -> None:
    """numba saves a new specialisation by reading the index, taking the first free file number and
    writing both; racing savers could both take number 1, one index entry then naming the other's code.
    With the lock that ``import eddy_gym`` installs, 12 threads saving 12 keys at once (each with its
    own file handle, as separate processes have) leave 12 entries, each naming its own data (without
    the lock, 20 of 20 such runs lost entries or mixed up data)."""
    import threading

    from numba.core import caching

    import eddy_gym  # noqa: F401  (installs the lock)

    assert getattr(caching.IndexDataCacheFile.save, "_eddy_gym_locked", False)
    files = [caching.IndexDataCacheFile(str(tmp_path), "kernel-1.py311", ("stamp", 1)) for _ in range(12)]
    start = threading.Barrier(12)

    def save(k: int) -> None:
        start.wait()
        files[k].save(("signature", k), {"code for": k})

    threads = [threading.Thread(target=save, args=(k,)) for k in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    reader = caching.IndexDataCacheFile(str(tmp_path), "kernel-1.py311", ("stamp", 1))
    for k in range(12):
        assert reader.load(("signature", k)) == {"code for": k}
    assert len(set(reader._load_index().values())) == 12


_LAYOUT_KERNELS = """
import numpy as np
from numba import njit


@njit(cache=True)
def inner(r, k):
    s = 0.0
    for i in range(r["x"].size):
        for j in range(k):
            s += np.sin(r["x"][i] * j) ** 2 + np.cos(r["x"][i] + j) ** 2
    return s / k + r["x"].size * 1000.0


@njit(cache=True)
def outer(a):
    t = 0.0
    for q in range(a.size):
        t += inner(a[q], 3) + inner(a[q], 5)
    return t
"""

_LAYOUT_RUN = """
import sys
import numpy as np
import eddy_gym  # noqa: F401  (names specialisations apart)
sys.path.insert(0, sys.argv[1])
import layout_kernels
for n in map(int, sys.argv[2:]):
    a = np.zeros(2, dtype=np.dtype([("x", np.float64, (n,))]))
    a[0]["x"][:] = np.arange(n)
    print(n, repr(layout_kernels.outer(a)), repr(layout_kernels.outer.py_func(a)))
"""


def test_layouts_compiled_in_two_processes_load_apart_in_a_third(tmp_path: Path) -> None:
    """A record layout enters numba's symbol names only as a number each process assigns in its own
    order: one kernel compiled for a 5-wide record in one process and for a 4-wide one in another
    carried the same names, and a third process loading both from the cache ran the first one's
    callee for the second (16010.36 became 20012.49 on numba 0.68).  With the tag that ``import
    eddy_gym`` adds, each layout loads its own code."""
    (tmp_path / "layout_kernels.py").write_text(_LAYOUT_KERNELS)
    script = tmp_path / "run.py"
    script.write_text(_LAYOUT_RUN)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run(*widths: int) -> list[tuple[int, float, float]]:
        out = subprocess.run(
            [sys.executable, str(script), str(tmp_path), *map(str, widths)],
            env=env,
            capture_output=True,
            text=True,
            timeout=240,
            check=True,
            cwd=ROOT,
        ).stdout
        return [(int(n), float(got), float(want)) for n, got, want in (line.split() for line in out.splitlines())]

    run(5)  # compiles the 5-wide layout, its own process
    run(4)  # and the 4-wide one in another
    compiled = sorted((tmp_path / "cache").rglob("*.nbc"))
    for widths in ((5, 4), (4, 5)):
        for n, got, want in run(*widths):
            assert got == want, f"width {n}: compiled {got}, Python {want}"
    assert sorted((tmp_path / "cache").rglob("*.nbc")) == compiled  # both loaded from the cache, none compiled


def test_symbol_names_tell_layouts_and_shapes_apart() -> None:
    """The tag depends on the full types (a record's fields and offsets, a nested array's shape) and
    on nothing a process assigns: the same types give the same name in every process."""
    import numpy as np
    from numba.core import types
    from numba.core.cpu import CPUContext
    from numba.np.numpy_support import from_dtype

    import eddy_gym  # noqa: F401

    mangle = CPUContext.mangler
    five, four = types.NestedArray(types.float64, (5, 3)), types.NestedArray(types.float64, (4, 3))
    assert mangle(None, "f", [five], uid=1) != mangle(None, "f", [four], uid=1)
    r6 = from_dtype(np.dtype([("x", np.float64, (6,))]))
    r7 = from_dtype(np.dtype([("x", np.float64, (7,))]))
    assert mangle(None, "f", [r6], uid=1) != mangle(None, "f", [r7], uid=1)
    assert kernel_cache.type_tag([five, r6]) == kernel_cache.type_tag(
        [types.NestedArray(types.float64, (5, 3)), from_dtype(np.dtype([("x", np.float64, (6,))]))]
    )
    code = "import eddy_gym.kernels.cache as c; from numba.core import types; print(c.type_tag([types.NestedArray(types.float64, (5, 3))]))"
    other = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True, cwd=ROOT
    )
    assert other.stdout.strip() == kernel_cache.type_tag([five])


_OPT_PROBE = """
import os, sys
import numpy as np
import eddy_gym
import gymnasium as gym
from numba.core import config
env = gym.make("EddySphere-5coil-v0", randomize="wide")
env.reset(seed=7)
rng = np.random.default_rng(0)
rows = []
for _ in range(120):
    obs, reward, te, tr, info = env.step(rng.uniform(-0.5, 0.5, 5).astype(np.float32))
    rows.append(np.r_[obs, reward, info["position"], info["force"]])
    if te or tr:
        env.reset()
np.save(sys.argv[1], np.array(rows))
print(os.environ["NUMBA_OPT"], int(config.OPT))
"""


def test_numba_compiles_at_level_1_unless_the_user_sets_a_level_and_the_numbers_are_the_same(tmp_path: Path) -> None:
    """``import eddy_gym`` makes numba optimise at -O1 (half the first-run compile time) unless
    ``NUMBA_OPT`` is set; an env trajectory compiled afresh at the user's -O3 equals the default's to
    the last bit (no kernel allows fast-math, so LLVM's levels keep IEEE arithmetic)."""
    import numpy as np

    script = tmp_path / "probe.py"
    script.write_text(_OPT_PROBE)
    out = {}
    for level in (None, "3"):
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_OPT"}
        env["NUMBA_CACHE_DIR"] = str(tmp_path / f"cache-{level}")  # compiled here, at this level
        if level is not None:
            env["NUMBA_OPT"] = level
        traj = tmp_path / f"traj-{level}.npy"
        done = subprocess.run(
            [sys.executable, str(script), str(traj)], capture_output=True, text=True, timeout=300, env=env,
            cwd=Path(__file__).resolve().parents[1],
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        out[level] = (done.stdout.split(), np.load(traj))
    assert out[None][0] == ["1", "1"]  # the default: -O1
    assert out["3"][0] == ["3", "3"]  # the user's level is kept
    np.testing.assert_array_equal(out["3"][1], out[None][1])
