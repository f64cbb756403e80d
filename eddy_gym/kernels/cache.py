"""Keep numba's on-disk cache of the project's kernels consistent with their sources.

numba keys each cached function on its own source file alone, while a compiled caller carries the
code of the kernels it calls from other files as they were when it compiled.  After an upgrade or
an edit of one kernel, a caller loaded from the cache would silently run the old code of its
callees (or of the constants it froze in): other numbers for the same seed.  :func:`refresh` stamps
every cache folder of the project's kernel modules (those that use ``njit``) with one hash of all
the sources of ``eddy_gym``, ``baselines`` and ``agents``, and deletes numba's files of those
modules there when the hash has changed, so they compile afresh once.  ``import eddy_gym`` calls it.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

__all__ = ["refresh", "kernel_sources", "kernel_modules", "KERNEL_PACKAGES", "STAMP_NAME"]

KERNEL_PACKAGES = ("eddy_gym", "baselines", "agents")
"""The packages (beside ``eddy_gym`` on disk) whose numba kernels call one another."""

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
