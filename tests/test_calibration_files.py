"""Real mpem calibrations: load, round-trip, actuation against magpylib, Offset, and bad files."""

from __future__ import annotations

from pathlib import Path

import magpylib as magpy
import numpy as np
import pytest
import yaml

import eddy_gym
from eddy_gym.calibration import CoilSystem, load_calibration, save_calibration
from eddy_gym.physics import MU0

from .conftest import REAL_CALIBRATIONS

EXPECTED_COILS = {"OctoMag": 8, "Navion": 3, "CardioMag": 8}


def magpylib_coil(coil) -> magpy.Collection:
    """The same sources built independently in magpylib (moment per ampere, SI)."""
    col = magpy.Collection()
    for s in coil.sources:
        moment = 4 * np.pi / MU0 * s.coefficient * s.direction
        col.add(magpy.misc.Dipole(moment=moment, position=s.position))
    return col


def sample_points(system: CoilSystem, rng: np.random.Generator, n: int = 8) -> np.ndarray:
    ws = system.workspace
    return rng.uniform(ws[:, 0], ws[:, 1], (n, 3))


@pytest.mark.parametrize("name", sorted(REAL_CALIBRATIONS))
def test_real_calibration_loads(name: str) -> None:
    system = eddy_gym.load_system(REAL_CALIBRATIONS[name])
    assert system.n_coils == EXPECTED_COILS[name]
    assert system.workspace is not None and system.workspace.shape == (3, 2)
    norms = np.linalg.norm([s.direction for c in system.coils for s in c.sources], axis=1)
    np.testing.assert_allclose(norms, 1.0, rtol=1e-14)
    assert system.current_limit == 100.0 and system.frequency == 14.5e3  # defaults, no eddy_gym mapping


@pytest.mark.parametrize("name", sorted(REAL_CALIBRATIONS))
def test_real_calibration_round_trips_unchanged(name: str, tmp_path: Path) -> None:
    first = load_calibration(REAL_CALIBRATIONS[name])
    saved = save_calibration(first, tmp_path / "copy.yaml", header="round-trip test")
    second = load_calibration(saved)
    assert second.name == first.name and second.coil_names == first.coil_names
    np.testing.assert_array_equal(second.workspace, first.workspace)
    entries = list(zip(first.coils, second.coils))
    if first.offset is not None:
        entries.append((first.offset, second.offset))
    for c1, c2 in entries:
        assert [s.name for s in c1.sources] == [s.name for s in c2.sources]
        for s1, s2 in zip(c1.sources, c2.sources):
            assert s1.coefficient == s2.coefficient
            np.testing.assert_array_equal(s1.position, s2.position)
            np.testing.assert_allclose(s1.direction, s2.direction, rtol=0, atol=1e-15)
    # the coefficients are the file's own, signs included
    raw = yaml.safe_load(REAL_CALIBRATIONS[name].read_text())
    c0 = first.coils[0]
    assert c0.sources[0].coefficient == raw[c0.name][c0.sources[0].name]["B_Coeff"][0]


@pytest.mark.parametrize("name", sorted(REAL_CALIBRATIONS))
def test_actuation_matches_independent_magpylib_computation(name: str, rng: np.random.Generator) -> None:
    system = eddy_gym.load_system(REAL_CALIBRATIONS[name])
    points = sample_points(system, rng)
    a = system.actuation(points)  # (N, 8, n)
    h = 1e-6
    for c, coil in enumerate(system.coils):
        col = magpylib_coil(coil)
        b = col.getB(points)
        np.testing.assert_allclose(a[:, :3, c], b, rtol=1e-9, atol=1e-12 * np.abs(b).max())
        grads = np.stack(
            [(col.getB(points + h * e) - col.getB(points - h * e)) / (2 * h) for e in np.eye(3)], axis=-1
        )  # (N, 3, 3): [i, j] = dB_i / dx_j
        g5 = grads[:, [0, 0, 0, 1, 1], [0, 1, 2, 1, 2]]
        np.testing.assert_allclose(a[:, 3:, c], g5, rtol=1e-5, atol=1e-7 * np.abs(g5).max())


def test_batched_actuation_matches_single_point(rng: np.random.Generator) -> None:
    system = eddy_gym.load_system(REAL_CALIBRATIONS["OctoMag"])
    pts = sample_points(system, rng, 12).reshape(3, 4, 3)
    a = system.actuation(pts)
    assert a.shape == (3, 4, 8, 8)
    np.testing.assert_allclose(a[2, 1], system.actuation(pts[2, 1]), rtol=1e-14)


def test_offset_entry_is_a_dc_source_not_a_coil(rng: np.random.Generator) -> None:
    system = eddy_gym.load_system(REAL_CALIBRATIONS["CardioMag"])
    assert system.offset is not None and "Offset" in system.offset.name
    assert "Offset" not in " ".join(system.coil_names)
    p = sample_points(system, rng, 1)[0]
    i = rng.uniform(-10, 10, system.n_coils)
    with_offset = system.field(p, i, include_offset=True)
    without = system.field(p, i)
    expected = magpylib_coil(system.offset).getB(p)
    np.testing.assert_allclose(with_offset - without, expected, rtol=1e-9)
    np.testing.assert_allclose(system.field(p, np.zeros(system.n_coils)), 0.0)


def test_rms_convention_scales_coefficients_by_inverse_sqrt2(tmp_path: Path) -> None:
    doc = yaml.safe_load(REAL_CALIBRATIONS["Navion"].read_text())
    doc["eddy_gym"] = {"current_convention": "rms", "current_limit": 40, "frequency": 1000.0}
    path = tmp_path / "rms.yaml"
    path.write_text(yaml.safe_dump(doc))
    rms = load_calibration(path)
    peak = load_calibration(REAL_CALIBRATIONS["Navion"])
    p = peak.workspace.mean(axis=1)
    ref = peak.actuation(p) / np.sqrt(2)
    np.testing.assert_allclose(rms.actuation(p), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    assert rms.current_limit == 40 and rms.frequency == 1000.0
    # and the setting survives a round-trip
    assert load_calibration(save_calibration(rms, tmp_path / "again.yaml")).current_convention == "rms"


def test_non_unit_directions_are_normalised_on_load(tmp_path: Path) -> None:
    doc = yaml.safe_load(REAL_CALIBRATIONS["Navion"].read_text())
    d = doc["Coil_0"]["Src_0"]["Source_Direction"]
    doc["Coil_0"]["Src_0"]["Source_Direction"] = [3.0 * v for v in d]
    path = tmp_path / "scaled.yaml"
    path.write_text(yaml.safe_dump(doc))
    scaled, ref = load_calibration(path), load_calibration(REAL_CALIBRATIONS["Navion"])
    a = ref.actuation([0, 0, 0])
    np.testing.assert_allclose(scaled.actuation([0, 0, 0]), a, rtol=1e-12, atol=1e-12 * np.abs(a).max())


# ----------------------------------------------------------------------------- bad files
def write(tmp_path: Path, doc_or_text) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(doc_or_text if isinstance(doc_or_text, str) else yaml.safe_dump(doc_or_text))
    return path


def navion() -> dict:
    return yaml.safe_load(REAL_CALIBRATIONS["Navion"].read_text())


def test_not_yaml(tmp_path: Path) -> None:
    path = write(tmp_path, "Coil_List: [a, b\n  : : ]]")
    with pytest.raises(ValueError, match=rf"{path.name}: not valid YAML"):
        load_calibration(path)


def test_yaml_but_not_a_mapping(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="expected a mapping"):
        load_calibration(write(tmp_path, "- just\n- a list\n"))


def test_missing_coil_list(tmp_path: Path) -> None:
    doc = navion()
    del doc["Coil_List"]
    with pytest.raises(ValueError, match=r"bad\.yaml: Coil_List: missing key"):
        load_calibration(write(tmp_path, doc))


def test_coil_named_but_absent(tmp_path: Path) -> None:
    doc = navion()
    doc["Coil_List"].append("Coil_9")
    with pytest.raises(ValueError, match=r"bad\.yaml: Coil_List: names coil 'Coil_9' but there is no 'Coil_9' mapping"):
        load_calibration(write(tmp_path, doc))


def test_source_named_but_absent(tmp_path: Path) -> None:
    doc = navion()
    doc["Coil_1"]["Source_List"].append("Src_7")
    with pytest.raises(ValueError, match=r"Coil_1\.Source_List: names source 'Src_7'"):
        load_calibration(write(tmp_path, doc))


def test_wrong_vector_length(tmp_path: Path) -> None:
    doc = navion()
    doc["Coil_2"]["Src_1"]["Source_Position"] = [0.1, 0.2]
    with pytest.raises(ValueError, match=r"Coil_2\.Src_1\.Source_Position: expected a list of 3 numbers, got length 2"):
        load_calibration(write(tmp_path, doc))


def test_nan_coefficient(tmp_path: Path) -> None:
    text = REAL_CALIBRATIONS["Navion"].read_text().replace("-0.0007771057508049871", ".nan", 1)
    with pytest.raises(ValueError, match=r"Coil_0\.Src_0\.B_Coeff\[0\]: value must be finite, got nan"):
        load_calibration(write(tmp_path, text))


def test_zero_direction(tmp_path: Path) -> None:
    doc = navion()
    doc["Coil_0"]["Src_2"]["Source_Direction"] = [0, 0, 0]
    with pytest.raises(ValueError, match=r"Coil_0\.Src_2\.Source_Direction: zero vector"):
        load_calibration(write(tmp_path, doc))


def test_both_or_neither_coefficient(tmp_path: Path) -> None:
    doc = navion()
    doc["Coil_0"]["Src_0"]["A_Coeff"] = [1.0]
    with pytest.raises(ValueError, match=r"Coil_0\.Src_0: exactly one of A_Coeff and B_Coeff"):
        load_calibration(write(tmp_path, doc))
    doc = navion()
    doc["Coil_0"]["Src_0"]["B_Coeff"] = None
    with pytest.raises(ValueError, match="exactly one of"):
        load_calibration(write(tmp_path, doc))


def test_higher_order_terms_are_refused(tmp_path: Path) -> None:
    doc = navion()
    doc["Coil_0"]["Src_0"]["B_Coeff"] = [1e-6, 2e-8]
    with pytest.raises(ValueError, match=r"B_Coeff: only order-1 \(dipole\) terms are supported"):
        load_calibration(write(tmp_path, doc))


def test_bad_eddy_gym_settings(tmp_path: Path) -> None:
    for settings, pattern in [
        ({"current_limit": -5}, r"eddy_gym\.current_limit: value must be > 0"),
        ({"current_convention": "avg"}, r"eddy_gym\.current_convention: must be one of \['peak', 'rms'\]"),
        ({"coupling": [[1, 0], [0, 1]]}, r"eddy_gym\.coupling: expected a 3 x 3 matrix"),
        ({"speed": 3}, r"eddy_gym: unknown keys \['speed'\]"),
        ({"speed": 3, 7: 1}, r"eddy_gym: unknown keys \['7', 'speed'\]"),
    ]:
        doc = navion()
        doc["eddy_gym"] = settings
        with pytest.raises(ValueError, match=pattern):
            load_calibration(write(tmp_path, doc))


def test_bad_workspace(tmp_path: Path) -> None:
    doc = navion()
    doc["Workspace_Dimensions"] = [[0.1, -0.1], [-0.1, 0.1], [-0.1, 0.1]]
    with pytest.raises(ValueError, match=r"Workspace_Dimensions: rows \[0\] have min >= max"):
        load_calibration(write(tmp_path, doc))


def test_coupling_and_workspace_from_our_mapping(tmp_path: Path) -> None:
    doc = navion()
    del doc["Workspace_Dimensions"]
    coupling = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.05, 0.9]]
    doc["eddy_gym"] = {"coupling": coupling, "workspace": [[-0.02, 0.02], [-0.02, 0.02], [0.0, 0.04]]}
    system = load_calibration(write(tmp_path, doc))
    np.testing.assert_array_equal(system.coupling, coupling)
    np.testing.assert_array_equal(system.workspace[2], [0.0, 0.04])
    again = load_calibration(save_calibration(system, tmp_path / "again.yaml"))
    np.testing.assert_array_equal(again.coupling, coupling)


# ----------------------------------------------------------------------------- hostile files
def alias_bomb(levels: int = 9, width: int = 9) -> str:
    """A "billion laughs" chain: each anchor lists the previous one ``width`` times (width**levels leaves)."""
    lines = ["l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    for k in range(1, levels):
        lines.append(f"l{k}: &l{k} [{', '.join([f'*l{k - 1}'] * width)}]")
    return "\n".join(lines) + "\n"


def test_alias_bomb_in_coil_list_is_refused(tmp_path: Path) -> None:
    path = write(tmp_path, alias_bomb() + "Coil_List: *l8\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: .*aliases expand to more than 10000 extra nodes"):
        load_calibration(path)


def test_alias_bomb_in_system_name_is_refused(tmp_path: Path) -> None:
    text = REAL_CALIBRATIONS["Navion"].read_text().replace("System_Name: Navion", alias_bomb() + "System_Name: *l8")
    with pytest.raises(ValueError, match=r"bad\.yaml: .*aliases expand to more than"):
        load_calibration(write(tmp_path, text))


def test_a_few_aliases_are_still_accepted(tmp_path: Path) -> None:
    doc = navion()
    direction = doc["Coil_0"]["Src_0"]["Source_Direction"]
    for src in ("Src_1", "Src_2"):
        doc["Coil_0"][src]["Source_Direction"] = direction  # one list object: safe_dump writes an anchor and aliases
    text = yaml.safe_dump(doc)
    assert "&id" in text and "*id" in text
    system = load_calibration(write(tmp_path, text))
    np.testing.assert_array_equal(system.coils[0].sources[2].direction, system.coils[0].sources[0].direction)


def test_an_anchor_used_inside_itself_is_refused(tmp_path: Path) -> None:
    text = REAL_CALIBRATIONS["Navion"].read_text().replace("System_Name: Navion", "System_Name: &me [*me]")
    with pytest.raises(ValueError, match=r"bad\.yaml: an anchor is used inside itself"):
        load_calibration(write(tmp_path, text))


def test_deep_nesting_is_refused(tmp_path: Path) -> None:
    text = REAL_CALIBRATIONS["Navion"].read_text() + "deep: " + "[" * 100 + "]" * 100 + "\n"
    with pytest.raises(ValueError, match=r"bad\.yaml: deep: nested 101 levels deep; at most 64"):
        load_calibration(write(tmp_path, text))


def test_file_over_the_size_cap_is_refused_before_parsing(tmp_path: Path) -> None:
    from eddy_gym.calibration.safe_yaml import MAX_FILE_BYTES

    path = tmp_path / "huge.yaml"
    path.write_bytes(REAL_CALIBRATIONS["Navion"].read_bytes() + b"#" * MAX_FILE_BYTES)
    with pytest.raises(ValueError, match=r"huge\.yaml: file is larger than 16777216 bytes \(16 MiB\)"):
        load_calibration(path)


def test_duplicate_keys_are_refused_not_last_wins(tmp_path: Path) -> None:
    text = REAL_CALIBRATIONS["Navion"].read_text()
    top = text + "System_Name: Other\n"
    with pytest.raises(ValueError, match=r"bad\.yaml: 'System_Name': duplicate mapping key \(line \d+\)"):
        load_calibration(write(tmp_path, top))
    nested = text.replace("    Source_Position:", "    Source_Position: [9, 9, 9]\n    Source_Position:", 1)
    with pytest.raises(ValueError, match=r"bad\.yaml: 'Source_Position': duplicate mapping key"):
        load_calibration(write(tmp_path, nested))


def test_direction_whose_norm_overflows_is_refused(tmp_path: Path) -> None:
    doc = navion()
    doc["Coil_1"]["Src_0"]["Source_Direction"] = [1e200, 0, 1e200]
    with pytest.raises(ValueError, match=r"bad\.yaml: Coil_1\.Src_0\.Source_Direction: norm overflows"):
        load_calibration(write(tmp_path, doc))
    doc["Coil_1"]["Src_0"]["Source_Direction"] = [1e-200, 0, 0]
    with pytest.raises(ValueError, match=r"Coil_1\.Src_0\.Source_Direction: norm underflows"):
        load_calibration(write(tmp_path, doc))


def test_huge_integer_is_refused_naming_the_key(tmp_path: Path) -> None:
    doc = navion()
    doc["Coil_2"]["Src_1"]["Source_Position"][1] = 10**400
    with pytest.raises(ValueError, match=r"bad\.yaml: Coil_2\.Src_1\.Source_Position\[1\]: value must be finite"):
        load_calibration(write(tmp_path, doc))
    text = REAL_CALIBRATIONS["Navion"].read_text() + "eddy_gym: {frequency: " + "9" * 5000 + "}\n"
    with pytest.raises(ValueError, match=r"bad\.yaml: integer of 5000 digits \(line \d+\); at most 1000"):
        load_calibration(write(tmp_path, text))


@pytest.mark.parametrize(
    ("settings", "pattern"),
    [
        (
            {"current_limit": 1e308},
            r"eddy_gym\.current_limit: value out of range, got 1e\+308; allowed: 0 < value <= 10000",
        ),
        ({"current_limit": 10**400}, r"eddy_gym\.current_limit: value must be finite"),
        ({"frequency": 1e9}, r"eddy_gym\.frequency: value out of range, got 1e\+09; allowed: 0 < value <= 1e\+07"),
        ({"coupling": [[1, 0, 0], [0, 1e300, 0], [0, 0, 1]]}, r"eddy_gym\.coupling\[1\]\[1\]: value out of range"),
    ],
)
def test_absurd_settings_are_refused(tmp_path: Path, settings: dict, pattern: str) -> None:
    doc = navion()
    doc["eddy_gym"] = settings
    with pytest.raises(ValueError, match=rf"bad\.yaml: {pattern}"):
        load_calibration(write(tmp_path, doc))


def test_absurd_coefficient_position_and_workspace_are_refused(tmp_path: Path) -> None:
    for mutate, pattern in [
        (lambda d: d["Coil_0"]["Src_0"].update(B_Coeff=[1e300]), r"Coil_0\.Src_0\.B_Coeff\[0\]: value out of range"),
        (
            lambda d: d["Coil_0"]["Src_0"]["Source_Position"].__setitem__(2, -1e300),
            r"Coil_0\.Src_0\.Source_Position\[2\]: value out",
        ),
        (lambda d: d["Workspace_Dimensions"][0].__setitem__(1, 1e300), r"Workspace_Dimensions\[0\]\[1\]: value out"),
    ]:
        doc = navion()
        mutate(doc)
        with pytest.raises(ValueError, match=rf"bad\.yaml: {pattern}"):
            load_calibration(write(tmp_path, doc))


def test_source_inside_the_workspace_is_refused(tmp_path: Path) -> None:
    doc = navion()
    doc["Coil_1"]["Src_2"]["Source_Position"] = [0.0, 0.01, 0.0]  # Navion's workspace holds the origin
    with pytest.raises(
        ValueError, match=r"bad\.yaml: Coil_1\.Src_2\.Source_Position: source at .* lies inside .* the workspace"
    ):
        load_calibration(write(tmp_path, doc))
    # the refusal is what prevents this: a point dipole's field at its own position is not finite
    doc["Workspace_Dimensions"] = [[0.2, 0.3], [0.2, 0.3], [0.2, 0.3]]
    system = load_calibration(write(tmp_path, doc))
    with np.errstate(all="ignore"):
        assert not np.all(np.isfinite(system.field([0.0, 0.01, 0.0], np.ones(system.n_coils))))


def test_sources_on_or_beside_the_workspace_boundary_load_unchanged(tmp_path: Path) -> None:
    """Fitted sources of real calibrations sit at the corners and edges of their workspace, some a
    fraction of a micrometre on either side of a face (a vendor file with a 1 cm workspace had one
    0.3 um outside in x and inside in y and z): each loads, at exactly the position in the file.
    Only a source strictly inside on every axis is refused."""
    lo, hi = -0.005, 0.005
    cases = {
        "corner": [hi, hi, lo],
        "on a face": [0.0, hi, 0.001],
        "0.3 um outside in x only": [hi + 0.3e-6, hi - 0.2e-6, hi - 0.4e-6],
        "0.3 um inside a face, outside another": [lo - 1e-9, 0.0, hi - 0.3e-6],
    }
    for name, position in cases.items():
        doc = navion()
        doc["Workspace_Dimensions"] = [[lo, hi]] * 3
        for coil in doc["Coil_List"]:
            for src in doc[coil]["Source_List"]:
                doc[coil][src]["Source_Position"] = [0.2, 0.2, 0.2]  # every other source far outside
        doc["Coil_1"]["Src_2"]["Source_Position"] = position
        system = load_calibration(write(tmp_path, doc))
        src = system.coils[1].sources[2]
        assert src.position.tolist() == position, name  # unchanged, to the last bit
    doc["Coil_1"]["Src_2"]["Source_Position"] = [hi - 0.3e-6, hi - 0.2e-6, hi - 0.4e-6]  # inside on every axis
    with pytest.raises(ValueError, match=r"Coil_1\.Src_2\.Source_Position: .* inside the workspace .* on every axis"):
        load_calibration(write(tmp_path, doc))


def test_the_bundled_real_calibrations_keep_their_sources_where_the_files_put_them() -> None:
    """The three vendor files load, and each source is where its file says (none moved or dropped)."""
    for name, path in REAL_CALIBRATIONS.items():
        doc = yaml.safe_load(path.read_text())
        system = load_calibration(path)
        for coil, loaded in zip(doc["Coil_List"], system.coils):
            written = [doc[coil][s]["Source_Position"] for s in doc[coil]["Source_List"]]
            assert [s.position.tolist() for s in loaded.sources] == [[float(v) for v in w] for w in written], name


def test_non_name_values_are_refused(tmp_path: Path) -> None:
    doc = navion()
    doc["System_Name"] = {"a": 1}
    with pytest.raises(ValueError, match=r"bad\.yaml: System_Name: expected a name \(text\), got dict"):
        load_calibration(write(tmp_path, doc))
    doc = navion()
    doc["Coil_List"][1] = ["Coil_1"]
    with pytest.raises(ValueError, match=r"bad\.yaml: Coil_List\[1\]: expected a name"):
        load_calibration(write(tmp_path, doc))


def test_invalid_utf8_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "latin1.yaml"
    path.write_bytes(
        REAL_CALIBRATIONS["Navion"].read_bytes().replace(b"System_Name: Navion", b"System_Name: Navi\xf6n")
    )
    with pytest.raises(ValueError, match=r"latin1\.yaml: not UTF-8 text: byte \d+"):
        load_calibration(path)


def test_control_characters_in_the_stream_name_the_file(tmp_path: Path) -> None:
    text = REAL_CALIBRATIONS["Navion"].read_text().replace("System_Name: Navion", "System_Name: Nav\x07ion")
    with pytest.raises(ValueError, match=r"bad\.yaml: not valid YAML"):
        load_calibration(write(tmp_path, text))


def test_exponent_without_a_dot_is_a_float(tmp_path: Path) -> None:
    text = REAL_CALIBRATIONS["Navion"].read_text()
    doc = yaml.safe_load(text)
    doc["eddy_gym"] = {"current_limit": "REPLACE_A", "frequency": "REPLACE_F"}
    text = yaml.safe_dump(doc).replace("REPLACE_A", "75e-3").replace("REPLACE_F", "145E2")
    system = load_calibration(write(tmp_path, text))
    assert system.current_limit == 0.075 and system.frequency == 14500.0


def test_the_c_loader_is_used_when_pyyaml_has_it() -> None:
    from eddy_gym.calibration.safe_yaml import GuardedLoader

    if not hasattr(yaml, "CSafeLoader"):
        pytest.skip("PyYAML built without libyaml")
    assert issubclass(GuardedLoader, yaml.CSafeLoader)


@pytest.mark.parametrize("base", ["CSafeLoader", "SafeLoader"])
def test_both_loaders_refuse_the_same_documents(base: str) -> None:
    from eddy_gym.calibration.safe_yaml import make_guarded_loader, parse_untrusted_yaml

    if not hasattr(yaml, base):
        pytest.skip(f"PyYAML has no {base}")
    loader = make_guarded_loader(getattr(yaml, base))
    for text, pattern in [
        (alias_bomb(), r"doc\.yaml: l\d: YAML aliases expand"),
        ("a: 1\nb: 2\na: 3\n", r"doc\.yaml: 'a': duplicate mapping key \(line 3\)"),
        ("a: &x [1, *x]\n", r"doc\.yaml: an anchor is used inside itself"),
        ("a: " + "[" * 500 + "]" * 500, r"doc\.yaml: (a: nested|not valid YAML)"),
        ("a: [1, 2\n", r"doc\.yaml: not valid YAML"),
        ("when: 2020-13-45\n", r"doc\.yaml: not valid YAML: month must be in 1\.\.12"),
    ]:
        with pytest.raises(ValueError, match=pattern):
            parse_untrusted_yaml(text, "doc.yaml", loader)
    assert parse_untrusted_yaml("x: 75e-3\ny: -1E+2\nz: 1_0\nm: {<<: {a: 1}, b: 2}\n", "doc.yaml", loader) == {
        "x": 0.075,
        "y": -100.0,
        "z": 10,
        "m": {"a": 1, "b": 2},
    }
