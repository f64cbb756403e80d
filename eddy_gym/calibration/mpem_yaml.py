"""Read, validate and write calibrations in the mpem YAML format.

The format of the open electromagnet-calibration tools the paper cites, so real
calibrations load unchanged::

    System_Name: OctoMag
    Workspace_Dimensions: [[xmin, xmax], [ymin, ymax], [zmin, zmax]]   # optional, m
    Coil_List: [Coil_0, Coil_1, ...]      # an entry containing "Offset" is the DC source
    Coil_0:
      Source_List: [Src_0, Src_1]
      Src_0:
        A_Coeff: ~                         # exactly one of A_Coeff / B_Coeff
        B_Coeff: [b1]                      # order 1: b1 = mu0 m / (4 pi) per A (T m^3/A)
        Source_Position: [x, y, z]         # m
        Source_Direction: [dx, dy, dz]     # normalised on load
    eddy_gym:                              # our keys; mpem readers ignore them
      current_limit: 100                   # A (peak)
      frequency: 14500                     # Hz
      current_convention: peak             # peak | rms
      coupling: [[...]]                    # n x n, default identity
      workspace: [[...]]                   # if Workspace_Dimensions is absent

Every problem raises ``ValueError`` naming the file, the key path and what is wrong.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eddy_gym.calibration.system import CURRENT_CONVENTIONS, Coil, CoilSystem, DipoleSource

__all__ = ["load_calibration", "parse_calibration", "save_calibration", "calibration_to_dict", "EDDY_GYM_DEFAULTS"]

EDDY_GYM_DEFAULTS: dict[str, Any] = {
    "current_limit": 100.0,
    "frequency": 14.5e3,
    "current_convention": "peak",
}
_EDDY_GYM_KEYS = {"current_limit", "frequency", "current_convention", "coupling", "workspace"}


class _Reader:
    """Validates one parsed document, raising errors that name the file and key."""

    def __init__(self, origin: str) -> None:
        self.origin = origin

    def fail(self, key: str, problem: str) -> ValueError:
        return ValueError(f"{self.origin}: {key}: {problem}")

    def mapping(self, value: Any, key: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a mapping, got {type(value).__name__} {value!r:.60}")
        return value

    def name_list(self, value: Any, key: str) -> list[str]:
        if not isinstance(value, list) or not value:
            raise self.fail(key, f"expected a non-empty list of names, got {value!r:.60}")
        names = [str(v) for v in value]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise self.fail(key, f"duplicate names {dupes}")
        return names

    def number(self, value: Any, key: str, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {value!r:.60}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(key, f"value must be finite, got {value!r}")
        if positive and x <= 0:
            raise self.fail(key, f"value must be > 0, got {value!r}")
        return x

    def vector(self, value: Any, key: str, length: int) -> np.ndarray:
        if not isinstance(value, list) or len(value) != length:
            got = f"length {len(value)}" if isinstance(value, list) else repr(value)
            raise self.fail(key, f"expected a list of {length} numbers, got {got}")
        return np.array([self.number(v, f"{key}[{k}]") for k, v in enumerate(value)])

    def box(self, value: Any, key: str) -> np.ndarray:
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(key, f"expected [[xmin, xmax], [ymin, ymax], [zmin, zmax]] (m), got {value!r:.80}")
        box = np.array([self.vector(row, f"{key}[{k}]", 2) for k, row in enumerate(value)])
        bad = [k for k in range(3) if box[k, 0] >= box[k, 1]]
        if bad:
            raise self.fail(key, f"rows {bad} have min >= max: {box.tolist()}")
        return box

    def source(self, entry: dict[str, Any], key: str, name: str) -> DipoleSource:
        src = self.mapping(entry.get(name), f"{key}.{name}") if name in entry else None
        if src is None:
            raise self.fail(f"{key}.Source_List", f"names source {name!r} but there is no {key}.{name} mapping")
        skey = f"{key}.{name}"
        a, b = src.get("A_Coeff"), src.get("B_Coeff")
        if (a is None) == (b is None):
            raise self.fail(skey, "exactly one of A_Coeff and B_Coeff must be given (the other null)")
        if a is not None:
            raise self.fail(f"{skey}.A_Coeff", "interior (A_Coeff) sources are not supported; only dipole B_Coeff")
        if not isinstance(b, list) or not b:
            raise self.fail(f"{skey}.B_Coeff", f"expected a list [b1, ...], got {b!r:.60}")
        coeffs = [self.number(v, f"{skey}.B_Coeff[{k}]") for k, v in enumerate(b)]
        if any(c != 0.0 for c in coeffs[1:]):
            raise self.fail(f"{skey}.B_Coeff", f"only order-1 (dipole) terms are supported, got {len(coeffs)} terms")
        for required in ("Source_Position", "Source_Direction"):
            if required not in src:
                raise self.fail(skey, f"missing key {required!r}")
        position = self.vector(src["Source_Position"], f"{skey}.Source_Position", 3)
        direction = self.vector(src["Source_Direction"], f"{skey}.Source_Direction", 3)
        norm = float(np.linalg.norm(direction))
        if norm == 0.0:
            raise self.fail(f"{skey}.Source_Direction", "zero vector has no direction")
        if abs(norm - 1.0) > 1e-12:  # already-unit vectors are kept bit for bit, so save/load round-trips exactly
            direction = direction / norm
        return DipoleSource(name=name, position=position, direction=direction, coefficient=coeffs[0])

    def coil(self, doc: dict[str, Any], name: str) -> Coil:
        if name not in doc:
            raise self.fail("Coil_List", f"names coil {name!r} but there is no {name!r} mapping")
        entry = self.mapping(doc[name], name)
        if "Source_List" not in entry:
            raise self.fail(name, "missing key 'Source_List'")
        names = self.name_list(entry["Source_List"], f"{name}.Source_List")
        return Coil(name=name, sources=tuple(self.source(entry, name, s) for s in names))


def parse_calibration(doc: Any, origin: str = "<calibration>") -> CoilSystem:
    """Build a :class:`CoilSystem` from an already parsed mpem document.

    :param doc: the YAML document as Python objects
    :param origin: name used in error messages (usually the file path)
    """
    r = _Reader(origin)
    doc = r.mapping(doc, "<top level>")
    if "Coil_List" not in doc:
        raise r.fail("Coil_List", "missing key (the list of coil names)")
    names = r.name_list(doc["Coil_List"], "Coil_List")
    offsets = [n for n in names if "Offset" in n]
    if len(offsets) > 1:
        raise r.fail("Coil_List", f"at most one Offset entry allowed, got {offsets}")
    coils = tuple(r.coil(doc, n) for n in names if "Offset" not in n)
    if not coils:
        raise r.fail("Coil_List", "lists no coils (only Offset entries)")
    offset = r.coil(doc, offsets[0]) if offsets else None

    ours = r.mapping(doc.get("eddy_gym") or {}, "eddy_gym")
    unknown = sorted(set(ours) - _EDDY_GYM_KEYS)
    if unknown:
        raise r.fail("eddy_gym", f"unknown keys {unknown}; allowed: {sorted(_EDDY_GYM_KEYS)}")
    settings = {**EDDY_GYM_DEFAULTS, **ours}
    limit = r.number(settings["current_limit"], "eddy_gym.current_limit", positive=True)
    freq = r.number(settings["frequency"], "eddy_gym.frequency", positive=True)
    conv = settings["current_convention"]
    if conv not in CURRENT_CONVENTIONS:
        raise r.fail("eddy_gym.current_convention", f"must be one of {list(CURRENT_CONVENTIONS)}, got {conv!r}")
    n = len(coils)
    coupling = None
    if settings.get("coupling") is not None:
        rows = settings["coupling"]
        if not isinstance(rows, list) or len(rows) != n:
            raise r.fail("eddy_gym.coupling", f"expected a {n} x {n} matrix (one row per coil)")
        coupling = np.array([r.vector(row, f"eddy_gym.coupling[{k}]", n) for k, row in enumerate(rows)])
    workspace = None
    if doc.get("Workspace_Dimensions") is not None:
        workspace = r.box(doc["Workspace_Dimensions"], "Workspace_Dimensions")
    elif settings.get("workspace") is not None:
        workspace = r.box(settings["workspace"], "eddy_gym.workspace")
    return CoilSystem(
        name=str(doc.get("System_Name", Path(origin).stem)),
        coils=coils,
        offset=offset,
        current_limit=limit,
        frequency=freq,
        current_convention=conv,
        coupling=coupling,
        workspace=workspace,
    )


def load_calibration(path: str | Path) -> CoilSystem:
    """Load an mpem YAML calibration file into a :class:`CoilSystem`.

    :raises FileNotFoundError: if the file does not exist
    :raises ValueError: if it is not YAML or not a valid calibration (message names file and key)
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML: {exc}") from None
    return parse_calibration(doc, origin=str(path))


def _coil_dict(coil: Coil) -> dict[str, Any]:
    out: dict[str, Any] = {"Source_List": [s.name for s in coil.sources]}
    for s in coil.sources:
        out[s.name] = {
            "A_Coeff": None,
            "B_Coeff": [float(s.coefficient)],
            "Source_Direction": [float(v) for v in s.direction],
            "Source_Position": [float(v) for v in s.position],
        }
    return out


def calibration_to_dict(system: CoilSystem) -> dict[str, Any]:
    """The mpem document (plain Python objects) for a :class:`CoilSystem`."""
    doc: dict[str, Any] = {"System_Name": system.name}
    if system.workspace is not None:
        doc["Workspace_Dimensions"] = system.workspace.tolist()
    entries = list(system.coils) + ([system.offset] if system.offset is not None else [])
    doc["Coil_List"] = [c.name for c in entries]
    for c in entries:
        doc[c.name] = _coil_dict(c)
    ours: dict[str, Any] = {
        "current_limit": float(system.current_limit),
        "frequency": float(system.frequency),
        "current_convention": system.current_convention,
    }
    if not np.array_equal(system.coupling, np.eye(system.n_coils)):
        ours["coupling"] = system.coupling.tolist()
    doc["eddy_gym"] = ours
    return doc


def save_calibration(system: CoilSystem, path: str | Path, header: str | None = None) -> Path:
    """Write ``system`` as an mpem YAML file (values round-trip exactly).

    :param header: optional comment block (e.g. a licence) written first, each line prefixed by '# '
    """
    path = Path(path)
    text = yaml.safe_dump(calibration_to_dict(system), sort_keys=False, default_flow_style=None)
    if header:
        text = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines()) + text
    path.write_text(text, encoding="utf-8")
    return path
