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
Files are treated as untrusted input (see :mod:`eddy_gym.calibration.safe_yaml` for the
parsing limits); after parsing, every number must be finite and within the bounds below,
which are far outside any real system but keep every field computation finite:

=================================  ==========================================
key                                allowed
=================================  ==========================================
``eddy_gym.current_limit``         0 < I <= 1e4 A
``eddy_gym.frequency``             0 < f <= 1e7 Hz
``eddy_gym.coupling`` entries      abs <= 10
``B_Coeff[0]``                     abs <= 1e15 T m^3/A (fitted far sources are large)
``Source_Position``                abs <= 1e6 m per coordinate, and not strictly
                                   inside the workspace on every axis (on its
                                   boundary or outside on any axis is allowed)
``Source_Direction``               not zero, sum of squares neither over- nor underflows
workspace bounds                   abs <= 100 m, min < max
names (system, coils, sources)     text or integer, at most 256 characters
lists of coils / sources           at most 1000 names
=================================  ==========================================
"""

from __future__ import annotations

import math
import reprlib
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eddy_gym.calibration.safe_yaml import load_untrusted_yaml
from eddy_gym.calibration.system import (
    CURRENT_CONVENTIONS,
    DEFAULT_CURRENT_LIMIT,
    DEFAULT_FREQUENCY,
    Coil,
    CoilSystem,
    DipoleSource,
)

__all__ = [
    "load_calibration",
    "parse_calibration",
    "save_calibration",
    "calibration_to_dict",
    "EDDY_GYM_DEFAULTS",
    "LIMITS",
]

EDDY_GYM_DEFAULTS: dict[str, Any] = {
    "current_limit": DEFAULT_CURRENT_LIMIT,
    "frequency": DEFAULT_FREQUENCY,
    "current_convention": "peak",
}
_EDDY_GYM_KEYS = {"current_limit", "frequency", "current_convention", "coupling", "workspace"}

LIMITS: dict[str, float] = {
    "current_limit": 1e4,  # A
    "frequency": 1e7,  # Hz
    "coupling": 10.0,  # dimensionless, per entry
    "coefficient": 1e15,  # T m^3/A
    "position": 1e6,  # m, per coordinate
    "workspace": 100.0,  # m, per bound
    "name_length": 256,  # characters
    "list_length": 1000,  # names per list
}
"""Bounds on calibration values (SI units); see the module docstring."""

_SHORT = reprlib.Repr()
_SHORT.maxstring = _SHORT.maxother = 60
_SHORT.maxlist = _SHORT.maxdict = 6
_SHORT.maxlevel = 3


def _short(value: Any) -> str:
    """A bounded ``repr`` for messages: never huge, never deep."""
    return _SHORT.repr(value)


class _Reader:
    """Validates one parsed document, raising errors that name the file and key."""

    def __init__(self, origin: str) -> None:
        self.origin = origin

    def fail(self, key: str, problem: str) -> ValueError:
        return ValueError(f"{self.origin}: {key}: {problem}")

    def mapping(self, value: Any, key: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a mapping, got {type(value).__name__} {_short(value)}")
        return value

    def name(self, value: Any, key: str) -> str:
        """A name: text or an integer, at most ``LIMITS["name_length"]`` characters."""
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            raise self.fail(key, f"expected a name (text), got {type(value).__name__} {_short(value)}")
        if isinstance(value, int) and abs(value) >= 10 ** LIMITS["name_length"]:
            raise self.fail(key, f"name longer than {LIMITS['name_length']:g} characters")
        text = str(value)
        if len(text) > LIMITS["name_length"]:
            raise self.fail(key, f"name longer than {LIMITS['name_length']:g} characters: {_short(text)}")
        return text

    def name_list(self, value: Any, key: str) -> list[str]:
        """A non-empty list of distinct names, at most ``LIMITS["list_length"]`` of them."""
        if not isinstance(value, list) or not value:
            raise self.fail(key, f"expected a non-empty list of names, got {_short(value)}")
        if len(value) > LIMITS["list_length"]:
            raise self.fail(key, f"{len(value)} names; at most {LIMITS['list_length']:g} allowed")
        names = [self.name(v, f"{key}[{k}]") for k, v in enumerate(value)]
        dupes = sorted(n for n, count in Counter(names).items() if count > 1)
        if dupes:
            raise self.fail(key, f"duplicate names {dupes}")
        return names

    def number(self, value: Any, key: str, positive: bool = False, bound: float | None = None) -> float:
        """A finite number; ``positive``: > 0; ``bound``: abs(value) <= bound (same unit as the key)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {_short(value)}")
        try:
            x = float(value)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x):
            raise self.fail(key, f"value must be finite, got {_short(value)}")
        if positive and x <= 0:
            raise self.fail(key, f"value must be > 0, got {value!r}")
        if bound is not None and abs(x) > bound:
            allowed = f"0 < value <= {bound:g}" if positive else f"abs(value) <= {bound:g}"
            raise self.fail(key, f"value out of range, got {x:g}; allowed: {allowed}")
        return x

    def vector(self, value: Any, key: str, length: int, bound: float | None = None) -> np.ndarray:
        """A list of ``length`` finite numbers, each abs <= ``bound`` if given."""
        if not isinstance(value, list) or len(value) != length:
            got = f"length {len(value)}" if isinstance(value, list) else _short(value)
            raise self.fail(key, f"expected a list of {length} numbers, got {got}")
        return np.array([self.number(v, f"{key}[{k}]", bound=bound) for k, v in enumerate(value)])

    def box(self, value: Any, key: str) -> np.ndarray:
        """A workspace box (m), 3 x 2, min < max per row."""
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(key, f"expected [[xmin, xmax], [ymin, ymax], [zmin, zmax]] (m), got {_short(value)}")
        box = np.array([self.vector(row, f"{key}[{k}]", 2, LIMITS["workspace"]) for k, row in enumerate(value)])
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
            raise self.fail(f"{skey}.B_Coeff", f"expected a list [b1, ...], got {_short(b)}")
        coeffs = [self.number(v, f"{skey}.B_Coeff[{k}]", bound=LIMITS["coefficient"]) for k, v in enumerate(b)]
        if any(c != 0.0 for c in coeffs[1:]):
            raise self.fail(f"{skey}.B_Coeff", f"only order-1 (dipole) terms are supported, got {len(coeffs)} terms")
        for required in ("Source_Position", "Source_Direction"):
            if required not in src:
                raise self.fail(skey, f"missing key {required!r}")
        position = self.vector(src["Source_Position"], f"{skey}.Source_Position", 3, LIMITS["position"])
        direction = self.direction(src["Source_Direction"], f"{skey}.Source_Direction")
        return DipoleSource(name=name, position=position, direction=direction, coefficient=coeffs[0])

    def direction(self, value: Any, key: str) -> np.ndarray:
        """A unit vector from a non-zero 3-vector whose norm is representable."""
        direction = self.vector(value, key, 3)
        if not np.any(direction):
            raise self.fail(key, "zero vector has no direction")
        squares = math.fsum(float(v) * float(v) for v in direction)
        if not math.isfinite(squares):
            raise self.fail(key, f"norm overflows: {direction.tolist()}; give a unit vector (or components <= 1e150)")
        if squares < np.finfo(float).tiny:
            raise self.fail(key, f"norm underflows: {direction.tolist()}; give a unit vector (or components >= 1e-150)")
        norm = math.hypot(*direction)  # not np.linalg.norm (a BLAS call, its last bit kernel-dependent)
        if abs(norm - 1.0) > 1e-12:  # already-unit vectors are kept bit for bit, so save/load round-trips exactly
            direction = direction / norm
        return direction

    def coil(self, doc: dict[str, Any], name: str) -> Coil:
        if name not in doc:
            raise self.fail("Coil_List", f"names coil {name!r} but there is no {name!r} mapping")
        entry = self.mapping(doc[name], name)
        if "Source_List" not in entry:
            raise self.fail(name, "missing key 'Source_List'")
        names = self.name_list(entry["Source_List"], f"{name}.Source_List")
        return Coil(name=name, sources=tuple(self.source(entry, name, s) for s in names))

    def outside(self, coil: Coil, workspace: np.ndarray) -> None:
        """Refuse a source strictly inside the workspace box on every axis, where the sample could
        sit on it (its field is infinite there).  A source on the boundary, or outside on any one
        axis, loads unchanged: fitted sources of real calibrations sit at the workspace's corners
        and edges, some a fraction of a micrometre on either side of a face."""
        for s in coil.sources:
            if np.all((s.position > workspace[:, 0]) & (s.position < workspace[:, 1])):
                depth = float(np.min(np.minimum(s.position - workspace[:, 0], workspace[:, 1] - s.position)))
                raise self.fail(
                    f"{coil.name}.{s.name}.Source_Position",
                    f"source at {(s.position * 1e3).tolist()} mm lies inside the workspace "
                    f"{(workspace * 1e3).tolist()} mm on every axis ({depth * 1e3:.3g} mm inside its "
                    "nearest face), where its field is infinite; a source must lie on or outside the "
                    "workspace boundary on at least one axis",
                )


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
    unknown = sorted(str(k) for k in set(ours) - _EDDY_GYM_KEYS)  # keys may be numbers too
    if unknown:
        raise r.fail("eddy_gym", f"unknown keys {unknown}; allowed: {sorted(_EDDY_GYM_KEYS)}")
    settings = {**EDDY_GYM_DEFAULTS, **ours}
    limit = r.number(settings["current_limit"], "eddy_gym.current_limit", positive=True, bound=LIMITS["current_limit"])
    freq = r.number(settings["frequency"], "eddy_gym.frequency", positive=True, bound=LIMITS["frequency"])
    conv = settings["current_convention"]
    if conv not in CURRENT_CONVENTIONS:
        raise r.fail("eddy_gym.current_convention", f"must be one of {list(CURRENT_CONVENTIONS)}, got {_short(conv)}")
    n = len(coils)
    coupling = None
    if settings.get("coupling") is not None:
        rows = settings["coupling"]
        if not isinstance(rows, list) or len(rows) != n:
            raise r.fail("eddy_gym.coupling", f"expected a {n} x {n} matrix (one row per coil)")
        coupling = np.array(
            [r.vector(row, f"eddy_gym.coupling[{k}]", n, LIMITS["coupling"]) for k, row in enumerate(rows)]
        )
    workspace = None
    if doc.get("Workspace_Dimensions") is not None:
        workspace = r.box(doc["Workspace_Dimensions"], "Workspace_Dimensions")
    elif settings.get("workspace") is not None:
        workspace = r.box(settings["workspace"], "eddy_gym.workspace")
    if workspace is not None:
        for c in coils + ((offset,) if offset is not None else ()):
            r.outside(c, workspace)
    return CoilSystem(
        name=r.name(doc["System_Name"], "System_Name") if "System_Name" in doc else Path(origin).stem,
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

    The file is untrusted input: it is read only up to 16 MiB, parsed with the guarded loader
    of :mod:`eddy_gym.calibration.safe_yaml` (no alias bombs, no duplicate keys) and every
    value is checked against :data:`LIMITS`.

    :raises FileNotFoundError: if the file does not exist
    :raises OSError: if it cannot be read (a directory, no permission)
    :raises ValueError: if it is not UTF-8 YAML or not a valid calibration (message names file and key)
    """
    path = Path(path)
    return parse_calibration(load_untrusted_yaml(path), origin=str(path))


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
    coupling = system.coupling
    assert coupling is not None  # CoilSystem fills in the identity
    if not np.array_equal(coupling, np.eye(system.n_coils)):
        ours["coupling"] = coupling.tolist()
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
