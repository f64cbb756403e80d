"""Keep numba's on-disk cache of the project's kernels consistent with their sources.

numba keys each cached function on its own source file alone, while a compiled caller carries the
code of the kernels it calls from other files as they were when it compiled.  After an upgrade or
an edit of one kernel, a caller loaded from the cache would silently run the old code of its
callees (or of the constants it froze in): other numbers for the same seed.  :func:`refresh` stamps
every cache folder of the project's kernel modules (those that use ``njit``) with one hash of all
the sources of ``eddy_gym``, ``baselines`` and ``agents``, and deletes numba's files of those
modules there when the hash has changed, so they compile afresh once.  ``import eddy_gym`` calls it.

:func:`lock_cache_saves` closes a race in numba's cache when several processes compile at once (the
test suite's two warm-up processes, parallel sweep trials, two commands on a fresh install).
numba saves a new specialisation by reading the function's index, taking the first free data-file
number and writing index and data; two processes saving different specialisations of one kernel at
the same moment can both take number 1, and one index entry then names the other's machine code (a
kernel compiled for another record layout: wrong numbers, no error). It wraps that save in an
exclusive lock on a file beside the index (POSIX ``flock``; elsewhere it does nothing), and
``import eddy_gym`` installs it without importing numba: the wrapper goes in when numba's caching
module is first imported.

:func:`tag_symbol_names` closes a second, worse hole: numba names a compiled specialisation's machine
symbol after its argument types, but a record type enters the name only as a number each process
hands out in its own order, and a nested array (a record field of fixed shape) without its shape.
Two specialisations of one kernel compiled in two processes (the 5-coil layout in one command, the
4-coil layout in another) can therefore carry the same symbol names; a third process that loads
both from the cache links the second one's calls to the first one's callees: another layout's code,
wrong numbers, no error.  It adds a tag to every symbol name numba makes, a hash of the argument
types' full descriptions (field names, offsets, shapes), so that different specialisations never
share a name.  ``import eddy_gym`` installs it, again without importing numba.

:func:`default_opt_level` sets numba's LLVM optimisation level to :data:`OPT_LEVEL` (1) unless
``NUMBA_OPT`` is set.  numba's default, 3, spends most of a first run optimising the controller's
kernels (81 s against 48 s for a first one-trial cube evaluation on 2 cores) and buys nothing here:
the env, controller and training benchmarks run as fast at 1, and since no kernel allows fast-math
the numbers are the same to the last bit at every level (LLVM keeps IEEE semantics).  It is set
in the environment, so subprocesses (test workers, sweep trials) inherit it.  numba reads it again
before each compilation, but its code generator takes the level once, when the first function is
compiled: a program that compiled numba code of its own before ``import eddy_gym`` gets -O1's
passes with -O3's code generator (the same numbers either way).  Set ``NUMBA_OPT`` yourself (e.g.
to 3) to override it.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = [
    "refresh",
    "kernel_sources",
    "kernel_modules",
    "lock_cache_saves",
    "tag_symbol_names",
    "type_tag",
    "default_opt_level",
    "OPT_LEVEL",
    "KERNEL_PACKAGES",
    "STAMP_NAME",
]

KERNEL_PACKAGES = ("eddy_gym", "baselines", "agents")
"""The packages (beside ``eddy_gym`` on disk) whose numba kernels call one another."""

OPT_LEVEL = "1"
"""numba's LLVM optimisation level (``NUMBA_OPT``) unless the user sets one."""

STAMP_NAME = "eddy_gym_kernels.sha256"
"""The stamp file in each cache folder: the hash of the kernel sources its files were compiled from."""


def kernel_sources(root: Path, packages: Sequence[str] = KERNEL_PACKAGES) -> list[Path]:
    """Every module under ``root/<package>``, sorted: the kernels' own code, and the constants
    and modules they read, which numba freezes into the compiled code."""
    found = []
    for package in packages:
        base = root / package
        if base.is_dir():
            found += [p for p in sorted(base.rglob("*.py")) if "__pycache__" not in p.parts]
    return found


def kernel_modules(sources: Sequence[Path]) -> list[Path]:
    """The modules among ``sources`` that compile numba kernels (whose cache files are managed)."""
    found = []
    for path in sources:
        try:
            if "njit" in path.read_text(encoding="utf-8", errors="replace"):
                found.append(path)
        except OSError:
            continue
    return found


def _digest(root: Path, sources: Sequence[Path]) -> str:
    h = hashlib.sha256()
    for path in sources:
        h.update(str(path.relative_to(root)).encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def _cache_dir(source: Path) -> Path:
    """Where numba caches a module's kernels: the folder numba derives for it under
    ``NUMBA_CACHE_DIR`` when that is set, else the module's ``__pycache__`` (read from the
    environment as numba reads it, so that ``import eddy_gym`` does not import numba)."""
    root = os.environ.get("NUMBA_CACHE_DIR", "")
    if root:
        folder = os.path.dirname(os.path.abspath(source))
        return Path(root) / f"{os.path.split(folder)[-1]}_{hashlib.sha1(folder.encode()).hexdigest()}"
    return source.parent / "__pycache__"


def refresh(root: Path | None = None, packages: Sequence[str] = KERNEL_PACKAGES) -> list[Path]:
    """Delete the cached kernels of ``root``'s kernel modules wherever their stamp is not the
    sources' current hash, then stamp those folders; returns the files deleted.

    Folders that cannot be written are left as they are (numba then caches elsewhere or not at all).
    """
    root = Path(__file__).resolve().parents[2] if root is None else Path(root)
    sources = kernel_sources(root, packages)
    if not sources:
        return []
    digest = _digest(root, sources)
    by_dir: dict[Path, list[str]] = {}
    for source in kernel_modules(sources):
        by_dir.setdefault(_cache_dir(source), []).append(source.stem)
    deleted: list[Path] = []
    for folder, stems in by_dir.items():
        stamp = folder / STAMP_NAME
        try:
            if stamp.read_text(encoding="utf-8").strip() == digest:
                continue
        except OSError:
            pass
        try:
            folder.mkdir(parents=True, exist_ok=True)
            for path in folder.iterdir():
                if path.suffix in (".nbi", ".nbc") and path.name.split(".", 1)[0] in stems:
                    path.unlink(missing_ok=True)
                    deleted.append(path)
            tmp = folder / f"{STAMP_NAME}.{os.getpid()}.part"
            tmp.write_text(digest + "\n", encoding="utf-8")
            os.replace(tmp, stamp)
        except OSError:
            continue
    return deleted


_CACHING = "numba.core.caching"
_BASE = "numba.core.base"


def type_tag(argtypes: Sequence[Any]) -> str:
    """A short hash of numba argument types' full descriptions (a record's fields, offsets and shapes,
    a nested array's shape): the same in every process for the same types."""
    text = "\0".join(str(t) for t in argtypes)
    return "t" + hashlib.sha256(text.encode()).hexdigest()[:16]


def _tag_mangler(base: ModuleType) -> None:
    """Make numba's target contexts add :func:`type_tag` to every symbol name they mangle."""
    cls = base.BaseContext
    if getattr(cls.mangler, "_eddy_gym_tagged", False):
        return
    mangler = cls.mangler

    def tagged_mangler(self: Any, name: str, types: Any, *, abi_tags: Any = (), uid: Any = None) -> str:
        return mangler(self, name, types, abi_tags=(*abi_tags, type_tag(types)), uid=uid)

    tagged_mangler._eddy_gym_tagged = True  # type: ignore[attr-defined]
    cls.mangler = tagged_mangler


def _wrap_save(caching: ModuleType) -> None:
    """Make ``IndexDataCacheFile.save`` (read index, pick a number, write index and data) exclusive."""
    try:
        import fcntl
    except ImportError:  # not POSIX: numba's own behaviour
        return
    cls = caching.IndexDataCacheFile
    if getattr(cls.save, "_eddy_gym_locked", False):
        return
    save = cls.save

    def locked_save(self: Any, key: Any, data: Any) -> None:
        try:
            os.makedirs(self._cache_path, exist_ok=True)
            lock = open(self._index_path + ".lock", "a")  # noqa: SIM115 - held for the save below
        except OSError:  # a cache folder we cannot write: numba handles (and reports) that itself
            return save(self, key, data)
        with lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                return save(self, key, data)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)

    locked_save._eddy_gym_locked = True  # type: ignore[attr-defined]
    cls.save = locked_save


_PATCHES = {_CACHING: _wrap_save, _BASE: _tag_mangler}
"""numba modules to patch when they are first imported, and the patch for each."""


class _PatchOnImport(importlib.abc.MetaPathFinder):
    """Finds nothing itself: lets the normal finders find the numba modules of :data:`_PATCHES`, then
    patches each as it loads."""

    def __init__(self) -> None:
        self.wanted: set[str] = set()

    def find_spec(self, name: str, path: Any, target: Any = None) -> importlib.machinery.ModuleSpec | None:
        if name not in self.wanted:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None and spec.loader is not None:
                loader = spec.loader
                exec_module = loader.exec_module
                patch = _PATCHES[name]

                def exec_and_patch(module: ModuleType) -> None:
                    exec_module(module)
                    patch(module)

                spec.loader.exec_module = exec_and_patch  # type: ignore[method-assign]
                return spec
        return None


def _patch(name: str) -> None:
    """Patch numba module ``name`` now if it is loaded, else when it first loads; idempotent."""
    module = sys.modules.get(name)
    if module is not None:
        _PATCHES[name](module)
        return
    hook = next((f for f in sys.meta_path if isinstance(f, _PatchOnImport)), None)
    if hook is None:
        hook = _PatchOnImport()
        sys.meta_path.insert(0, hook)
    hook.wanted.add(name)


def lock_cache_saves() -> None:
    """Serialise numba's cache saves across processes (see the module docstring); idempotent."""
    _patch(_CACHING)


def tag_symbol_names() -> None:
    """Give every numba specialisation symbol names of its own (see the module docstring); idempotent.

    It must be in place before the first compile of a process: ``import eddy_gym`` installs it."""
    _patch(_BASE)


def default_opt_level() -> None:
    """``NUMBA_OPT`` = :data:`OPT_LEVEL` unless it is set (see the module docstring)."""
    os.environ.setdefault("NUMBA_OPT", OPT_LEVEL)
