"""The CANDIDE-3 .wfm reader/writer, deformation, model lookup and the model CLI commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import candidefit as cm
import candidefit.model.lookup as lookup
from candidefit.cli.app import main
from candidefit.errors import InputError
from candidefit.model.candide import deform
from candidefit.model.lookup import MODEL_ENV_VAR, find_model, install_model
from candidefit.model.wfm import format_wfm, parse_wfm, read_wfm, write_wfm

UNUSED = [4, 35, 36, 37, 38, 39, 41, 42, 43]
AUV_IDS = ["AUV0", "AUV11", "AUV2", "AUV3", "AUV14", "AUV5", "AUV6", "AUV7", "AUV8", "AUV9", "AUV10"]
FAP_IDS = [f"FAP{i}" for i in (*range(3, 43), *range(51, 65))]


@pytest.fixture(scope="module")
def text(model_path) -> str:
    return model_path.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def lines(text) -> list[str]:
    return text.split("\n")


def find(lines: list[str], prefix: str, start: int = 0) -> int:
    """0-based index of the first line at or after ``start`` starting with ``prefix``."""
    return next(i for i in range(start, len(lines)) if lines[i].startswith(prefix))


def write(tmp_path: Path, content: str | bytes, name: str = "m.wfm") -> Path:
    p = tmp_path / name
    if isinstance(content, str):
        content = content.encode("utf-8")
    p.write_bytes(content)
    return p


def raises_at(path: Path, line: int | None) -> InputError:
    """Read ``path``; assert an InputError naming ``path`` and (1-based) ``line``."""
    with pytest.raises(InputError) as info:
        read_wfm(path)
    exc = info.value
    assert exc.path == str(path)
    assert exc.line == line, str(exc)
    assert str(exc).startswith(f"{path}:{line}: " if line is not None else f"{path}: ")
    return exc


# ------------------------------------------------------------------------------------------
# The shipped model
# ------------------------------------------------------------------------------------------

def test_shipped_model_sizes(model):
    assert model.vertices.shape == (113, 3)
    assert model.triangles.shape == (184, 3)
    assert model.shape_units.shape == (339, 14)
    assert model.animation_units.shape == (339, 65)
    assert model.used_vertices.size == 104
    assert sorted(set(range(113)) - set(model.used_vertices.tolist())) == UNUSED
    assert np.all(np.isfinite(model.vertices))
    # head about 2 units tall, y up
    assert 1.5 < np.ptp(model.vertices[:, 1]) < 2.5


def test_shipped_unit_ids_and_fap_units(model):
    assert list(model.animation_unit_ids) == AUV_IDS + FAP_IDS
    assert len(FAP_IDS) == 54
    assert model.animation_unit_fap_units[:11] == (None,) * 11
    assert model.animation_unit_fap_units[model.animation_unit_index("FAP3")] == "MNS"
    assert model.animation_unit_fap_units[model.animation_unit_index("FAP 6")] == "MW"
    # the eyeball FAPs 23-30 name no FAP unit in the file; all other FAPs do
    no_unit = {i for i, f in zip(model.animation_unit_ids, model.animation_unit_fap_units, strict=True) if f is None}
    assert no_unit == set(AUV_IDS) | {f"FAP{i}" for i in range(23, 31)}
    assert set(model.animation_unit_fap_units[11:]) == {"MNS", "MW", "IRISD", "ENS", "ES", None}
    assert model.animation_unit_names[0] == "AUV0 Upper lip raiser (AU10)"
    assert model.shape_unit_names[0] == "Head height"
    assert model.shape_unit_names[-1] == "Chin width"
    assert len(model.shape_unit_names) == 14
    # every unit moves something
    assert np.all(np.any(model.shape_units != 0, axis=0))
    assert np.all(np.any(model.animation_units != 0, axis=0))


def test_round_trip_equal(model, tmp_path):
    out = write_wfm(model, tmp_path / "sub" / "copy.wfm")
    back = read_wfm(out)
    assert back.equals(model) and back == model
    assert back.animation_unit_fap_units == model.animation_unit_fap_units
    assert back.shape_unit_names == model.shape_unit_names
    assert format_wfm(back) == format_wfm(model)  # the writer is a fixed point
    assert [p.name for p in out.parent.iterdir()] == ["copy.wfm"]  # no temporary left behind


def test_equals_detects_a_changed_entry(model):
    S = model.shape_units.copy()
    S[3 * 30, 13] += 1e-9
    other = cm.CandideModel(model.vertices, model.triangles, S, model.animation_units,
                            model.shape_unit_names, model.animation_unit_names,
                            model.animation_unit_fap_units, model.shape_unit_fap_units)
    assert not other.equals(model)
    assert other.equals(model, atol=1e-8)


def test_writer_refuses_names_with_line_breaks(model):
    names = ("bad\nname",) + model.shape_unit_names[1:]
    bad = cm.CandideModel(model.vertices, model.triangles, model.shape_units, model.animation_units,
                          names, model.animation_unit_names, model.animation_unit_fap_units)
    with pytest.raises(ValueError, match="line break"):
        format_wfm(bad)


# ------------------------------------------------------------------------------------------
# Accepted variations
# ------------------------------------------------------------------------------------------

def test_crlf_line_ends(text, model, tmp_path):
    back = read_wfm(write(tmp_path, text.replace("\n", "\r\n")))
    assert back.equals(model)


def test_crlf_error_line_numbers_unchanged(lines, tmp_path):
    bad = list(lines)
    bad[find(lines, "0.000000 -0.222000 0.210000")] = "0.0 abc 0.2"
    p = write(tmp_path, "\r\n".join(bad))
    raises_at(p, find(lines, "0.000000 -0.222000 0.210000") + 1)


@pytest.mark.parametrize("encoding", ["latin-1", "utf-8"])
def test_non_ascii_names(lines, model, tmp_path, encoding):
    bad = list(lines)
    bad[find(lines, "# Chin width")] = "# Mâchoire"
    bad[find(lines, "# AUV0")] = "# AUV0   Lèvre supérieure"
    p = tmp_path / "m.wfm"
    p.write_bytes("\n".join(bad).encode(encoding))
    back = read_wfm(p)
    assert back.shape_unit_names[-1] == "Mâchoire"
    assert back.animation_unit_names[0] == "AUV0 Lèvre supérieure"
    assert back.animation_unit_ids[0] == "AUV0"
    assert np.array_equal(back.shape_units, model.shape_units)
    # written back as UTF-8 and read again unchanged
    assert read_wfm(write_wfm(back, tmp_path / "w.wfm")).equals(back)


def test_utf8_bom(text, model, tmp_path):
    assert read_wfm(write(tmp_path, b"\xef\xbb\xbf" + text.encode())).equals(model)


def test_extra_comments_and_blank_lines(lines, model, tmp_path):
    out = []
    vertex_list = find(lines, "# VERTEX LIST:")
    for i, ln in enumerate(lines):
        # before every unit name and every section: separators and notes
        if ln.startswith("# AUV") or ln.startswith("# FAP") or ln.startswith("# Eye") \
                or ln.startswith("# ") and ln.endswith(":"):
            out += ["# ------------------------------", "#", ""]
        out.append(ln)
        # inside the lists, between items
        if vertex_list < i and i % 7 == 0 and not ln.startswith("#") and ln.strip():
            out += ["", "# an extra comment between items", "  "]
    p = write(tmp_path, "\n".join(out))
    back = read_wfm(p)
    assert back.equals(model)
    assert back.animation_unit_fap_units == model.animation_unit_fap_units
    assert back.shape_unit_names == model.shape_unit_names


def test_vertex_listed_twice_adds_up(lines, model, tmp_path):
    bad = list(lines)
    name = find(lines, "# AUV0")
    count = name + 1
    n = int(lines[count])
    first = lines[count + 1].split()
    v0 = int(first[0])
    # one vertex already in the unit listed again, and a new vertex listed twice
    assert 5 not in {int(lines[count + 1 + j].split()[0]) for j in range(n)}
    extra = [f"{v0} 0.25 -0.5 0.125", "5 0.5 0 0", "5 0.25 -0.125 1"]
    bad[count] = str(n + len(extra))
    bad[count + 1 + n: count + 1 + n] = extra
    back = read_wfm(write(tmp_path, "\n".join(bad)))
    col, ref = back.animation_units[:, 0], model.animation_units[:, 0]
    expected = ref.copy()
    expected[3 * v0: 3 * v0 + 3] = [float(first[1]) + 0.25, float(first[2]) - 0.5, float(first[3]) + 0.125]
    expected[15:18] = [0.75, -0.125, 1.0]
    assert np.array_equal(col, expected)
    assert np.array_equal(back.animation_units[:, 1:], model.animation_units[:, 1:])


def test_parse_text_and_bytes_agree(text, model):
    assert parse_wfm(text).equals(model)
    assert parse_wfm(text.encode()).equals(model)
    assert parse_wfm(text, path="x.wfm").path == Path("x.wfm")


# ------------------------------------------------------------------------------------------
# Bad input: InputError naming the file and the line
# ------------------------------------------------------------------------------------------

def edit(lines, i, new) -> str:
    bad = list(lines)
    bad[i] = new
    return "\n".join(bad)


def test_truncated_mid_vertex_list(lines, tmp_path):
    p = write(tmp_path, "\n".join(lines[:60]) + "\n")
    exc = raises_at(p, 60)
    assert "end of file" in exc.message


def test_truncated_mid_line(lines, tmp_path):
    # cut inside a vertex line: only two numbers left on the last line
    i = find(lines, "0.304000 0.225000")
    p = write(tmp_path, "\n".join(lines[:i]) + "\n0.304000 0.2")
    raises_at(p, i + 1)


def test_truncated_mid_unit_list(lines, tmp_path):
    i = find(lines, "# AUV3") + 3  # inside the vertex entries of AUV3
    p = write(tmp_path, "\n".join(lines[:i]))
    raises_at(p, i)


@pytest.mark.parametrize("section", ["# FACE LIST:", "# SHAPE UNITS LIST:", "# ANIMATION PARAMETERS:",
                                     "# END OF FILE"])
def test_truncated_before_a_section(lines, tmp_path, section):
    i = find(lines, section)
    p = write(tmp_path, "\n".join(lines[:i]) + "\n")
    exc = raises_at(p, i)  # the last line of the shortened file
    assert "truncated" in exc.message or "end of file" in exc.message


def test_vertex_count_too_small(lines, tmp_path):
    i = find(lines, "# VERTEX LIST:") + 1
    p = write(tmp_path, edit(lines, i, "112"))
    raises_at(p, i + 1 + 113)  # the 113th vertex (0-based line i + 113) is one line too many


def test_vertex_count_too_large(lines, tmp_path):
    i = find(lines, "# VERTEX LIST:") + 1
    p = write(tmp_path, edit(lines, i, "114"))
    exc = raises_at(p, find(lines, "# FACE LIST:") + 1)
    assert "vertex 114 of 114" in exc.message


def test_triangle_count_too_small_and_too_large(lines, tmp_path):
    i = find(lines, "# FACE LIST:") + 1
    raises_at(write(tmp_path, edit(lines, i, "183"), "a.wfm"), i + 1 + 184)
    raises_at(write(tmp_path, edit(lines, i, "185"), "b.wfm"), find(lines, "# ANIMATION UNITS LIST:") + 1)


def test_unit_count_too_small_and_too_large(lines, tmp_path):
    i = find(lines, "# AUV0") + 1
    n = int(lines[i])
    exc = raises_at(write(tmp_path, edit(lines, i, str(n - 1)), "a.wfm"), i + n + 1)
    assert "too small" in exc.message
    exc = raises_at(write(tmp_path, edit(lines, i, str(n + 1)), "b.wfm"), find(lines, "# AUV11") + 2)
    assert "too large" in exc.message
    # the last unit of the file: its extra entry is a data line outside any section
    j = find(lines, "# Chin width") + 1
    raises_at(write(tmp_path, edit(lines, j, "1"), "c.wfm"), j + 3)


def test_number_of_units_too_large(lines, tmp_path):
    i = find(lines, "# SHAPE UNITS LIST:") + 1
    raises_at(write(tmp_path, edit(lines, i, "15")), find(lines, "# ANIMATION PARAMETERS:") + 1)


@pytest.mark.parametrize("token", ["abc", "1.2.3", "0x10", "1_0", "١", "", "1,5"])
def test_not_a_number_in_vertex(lines, tmp_path, token):
    i = find(lines, "# VERTEX LIST:") + 6
    x, y, z = lines[i].split()
    raises_at(write(tmp_path, edit(lines, i, f"{x} {token} {z}" if token else f"{x} {z}")), i + 1)


@pytest.mark.parametrize("token", ["nan", "NaN", "-nan", "inf", "-Infinity", "1e999"])
def test_non_finite_numbers(lines, tmp_path, token):
    i = find(lines, "# VERTEX LIST:") + 3
    x, y, z = lines[i].split()
    exc = raises_at(write(tmp_path, edit(lines, i, f"{x} {y} {token}"), "v.wfm"), i + 1)
    assert token in exc.message
    j = find(lines, "# AUV5") + 2
    v, dx, dy, dz = lines[j].split()
    raises_at(write(tmp_path, edit(lines, j, f"{v} {token} {dy} {dz}"), "u.wfm"), j + 1)


def test_non_integer_count(lines, tmp_path):
    i = find(lines, "# FACE LIST:") + 1
    raises_at(write(tmp_path, edit(lines, i, "184.0")), i + 1)


@pytest.mark.parametrize("index", ["113", "-1", "100000"])
def test_unit_vertex_index_out_of_range(lines, tmp_path, index):
    j = find(lines, "# Eyes, width") + 3
    v, dx, dy, dz = lines[j].split()
    exc = raises_at(write(tmp_path, edit(lines, j, f"{index} {dx} {dy} {dz}")), j + 1)
    assert "out of range" in exc.message


def test_triangle_names_missing_vertex(lines, tmp_path):
    i = find(lines, "# FACE LIST:") + 10
    a, b, _c = lines[i].split()
    exc = raises_at(write(tmp_path, edit(lines, i, f"{a} {b} 113")), i + 1)
    assert "113" in exc.message


def test_empty_and_blank_files(tmp_path):
    raises_at(write(tmp_path, b"", "empty.wfm"), None)
    raises_at(write(tmp_path, b"  \n\r\n\t\n", "blank.wfm"), None)


def test_binary_files(text, tmp_path):
    raises_at(write(tmp_path, b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "nul.wfm"), None)
    rng = np.random.default_rng(1)
    raises_at(write(tmp_path, rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(), "rnd.wfm"), None)
    # random bytes without NUL: refused for their control characters
    data = rng.integers(1, 256, 4096, dtype=np.uint8).tobytes()
    with pytest.raises(InputError) as info:
        read_wfm(write(tmp_path, data, "rnd2.wfm"))
    assert info.value.path == str(tmp_path / "rnd2.wfm") and "binary" in info.value.message
    # the valid text with one NUL byte in it
    raises_at(write(tmp_path, text.encode().replace(b"184", b"18\x004", 1), "onenul.wfm"), None)


def test_control_character_reports_its_line(lines, tmp_path):
    i = find(lines, "# FACE LIST:") + 5
    raises_at(write(tmp_path, edit(lines, i, lines[i] + "\x07")), i + 1)


def test_directory_and_missing_file(tmp_path):
    with pytest.raises(InputError) as info:
        read_wfm(tmp_path)
    assert info.value.path == str(tmp_path) and "directory" in info.value.message
    missing = tmp_path / "nope.wfm"
    with pytest.raises(InputError) as info:
        read_wfm(missing)
    assert info.value.path == str(missing) and info.value.line is None


def test_data_after_end_of_file(text, tmp_path):
    p = write(tmp_path, text + "1 2 3\n")
    raises_at(p, len(text.split("\n")))


def test_section_twice_and_out_of_order(lines, tmp_path):
    i = find(lines, "# SHAPE UNITS LIST:")
    raises_at(write(tmp_path, edit(lines, i, "# ANIMATION UNITS LIST:"), "twice.wfm"), i + 1)
    moved = "\n".join(["# FACE LIST:", "0", *lines])
    raises_at(write(tmp_path, moved, "order.wfm"), 1)


# ------------------------------------------------------------------------------------------
# Deformation (Eq. 1)
# ------------------------------------------------------------------------------------------

def test_zero_parameters_give_neutral(model):
    assert np.array_equal(deform(model), model.vertices)
    assert np.array_equal(deform(model, np.zeros(14), np.zeros(65)), model.vertices)
    assert np.array_equal(model.deform(a=np.zeros(65)), model.v_bar)


def test_unit_vectors_give_columns(model):
    for k in range(model.n_shape_units):
        e = np.zeros(14)
        e[k] = 1.0
        assert np.array_equal(deform(model, s=e), model.vertices + model.S[:, k].reshape(113, 3))
    for k in range(model.n_animation_units):
        e = np.zeros(65)
        e[k] = 1.0
        assert np.array_equal(deform(model, a=e), model.vertices + model.A[:, k].reshape(113, 3))
    # interleaving: row 3*i+d of a column moves coordinate d of vertex i
    k = model.shape_unit_index("Chin width")
    e = np.zeros(14)
    e[k] = 2.0
    moved = deform(model, s=e) - model.vertices
    assert np.allclose(moved[30], [0.2, 0, 0]) and np.allclose(moved[63], [-0.2, 0, 0])
    assert np.count_nonzero(np.any(moved != 0, axis=1)) == 2


def test_batch_equals_loop(model):
    rng = np.random.default_rng(7)
    s = rng.normal(size=(9, 14))
    a = rng.normal(size=(9, 65))
    batch = deform(model, s, a)
    assert batch.shape == (9, 113, 3)
    loop = np.stack([deform(model, s[b], a[b]) for b in range(9)])
    assert np.allclose(batch, loop, rtol=0, atol=1e-12)
    assert np.allclose(deform(model, s=s)[4], deform(model, s=s[4]), rtol=0, atol=1e-12)
    # linear: v(s1 + s2) - v̄ = (v(s1) - v̄) + (v(s2) - v̄)
    assert np.allclose(deform(model, s[0] + s[1]) - model.vertices,
                       deform(model, s[0]) + deform(model, s[1]) - 2 * model.vertices, atol=1e-12)


def test_deform_rejects_wrong_length(model):
    with pytest.raises(ValueError):
        deform(model, s=np.zeros(13))
    with pytest.raises(ValueError):
        deform(model, a=np.zeros((2, 3, 65)))


# ------------------------------------------------------------------------------------------
# Where the model comes from
# ------------------------------------------------------------------------------------------

@pytest.fixture
def places(tmp_path, monkeypatch, model_path):
    """Three valid model copies (explicit, env, user) and a controllable shared path."""
    data = model_path.read_bytes()
    paths = {}
    for name in ("explicit", "env", "user"):
        paths[name] = tmp_path / name / "candide3.wfm"
        paths[name].parent.mkdir()
        paths[name].write_bytes(data)
    paths["shared"] = model_path
    monkeypatch.delenv(MODEL_ENV_VAR, raising=False)
    monkeypatch.setattr(lookup, "user_model_path", lambda: paths["user"])
    # the shared copy as seen from a checkout, also when the package is installed elsewhere
    # (CI's core environment: 'pip install .', not editable)
    monkeypatch.setattr(lookup, "_repo_shared_path", lambda: paths["shared"])
    monkeypatch.setattr(lookup, "in_source_checkout", lambda: True)
    return paths


def test_repo_shared_path_is_beside_the_checkout(model_path):
    src = Path(lookup.__file__).resolve().parents[2]
    if src.name != "src" or not (src.parent / "pyproject.toml").is_file():
        pytest.skip(f"candidefit is installed outside a checkout ({src}): no ../shared beside it")
    assert lookup._repo_shared_path().resolve() == model_path.resolve()


def test_lookup_order(places, monkeypatch, tmp_path):
    monkeypatch.setenv(MODEL_ENV_VAR, str(places["env"]))
    assert find_model(places["explicit"]) == places["explicit"]
    assert find_model() == places["env"]
    monkeypatch.delenv(MODEL_ENV_VAR)
    assert find_model() == places["user"]
    places["user"].unlink()
    # resolved: ../shared may be a symbolic link (a checkout beside a linked data folder)
    assert find_model().resolve() == lookup._repo_shared_path().resolve() == places["shared"].resolve()
    assert cm.load_model().equals(cm.read_wfm(places["shared"]))


def test_missing_explicit_or_env_path_is_an_error(places, monkeypatch, tmp_path):
    missing = tmp_path / "missing.wfm"
    with pytest.raises(InputError) as info:
        find_model(missing)
    assert info.value.path == str(missing)
    monkeypatch.setenv(MODEL_ENV_VAR, str(missing))
    with pytest.raises(InputError) as info:
        find_model()
    assert info.value.path == str(missing) and MODEL_ENV_VAR in info.value.message
    # an explicit path wins even over a broken environment variable
    assert find_model(places["explicit"]) == places["explicit"]


def test_explicit_directory_is_reported_as_directory(places, tmp_path):
    with pytest.raises(InputError, match="directory"):
        cm.load_model(tmp_path)


def test_nothing_found(places, monkeypatch, tmp_path):
    places["user"].unlink()
    monkeypatch.setattr(lookup, "_repo_shared_path", lambda: tmp_path / "no" / "candide3.wfm")
    with pytest.raises(InputError) as info:
        find_model()
    msg = str(info.value)
    assert "candidefit model install" in msg
    assert str(places["user"]) in msg and str(tmp_path / "no" / "candide3.wfm") in msg
    assert MODEL_ENV_VAR in msg


def test_install_model(places, lines, tmp_path):
    dest = places["user"]
    dest.unlink()
    bad = write(tmp_path, edit(lines, find(lines, "# FACE LIST:") + 1, "185"), "bad.wfm")
    with pytest.raises(InputError) as info:
        install_model(bad)
    assert info.value.path == str(bad)
    assert not dest.exists() and list(dest.parent.iterdir()) == []
    assert install_model(places["shared"]) == dest
    assert dest.read_bytes() == places["shared"].read_bytes()
    other = tmp_path / "elsewhere" / "m.wfm"
    assert install_model(places["shared"], other) == other and read_wfm(other).n_vertices == 113


# ------------------------------------------------------------------------------------------
# Command line
# ------------------------------------------------------------------------------------------

def test_cli_info_json(places, capsys):
    places["user"].unlink()
    assert main(["info", "--json"]) == 0
    out, err = capsys.readouterr()
    obj = json.loads(out)  # exactly one JSON document, nothing else on stdout
    assert isinstance(obj, dict)
    assert Path(obj["model_path"]) == places["shared"].resolve()
    assert (obj["vertices"], obj["used_vertices"], obj["triangles"]) == (113, 104, 184)
    assert (obj["shape_units"], obj["animation_units"]) == (14, 65)
    assert len(obj["shape_unit_names"]) == 14 and obj["shape_unit_names"][-1] == "Chin width"
    assert len(obj["animation_unit_names"]) == 65
    assert obj["animation_unit_names"][1].startswith("AUV11")


def test_cli_info_bad_model(lines, tmp_path, capsys):
    i = find(lines, "# VERTEX LIST:") + 4
    bad = write(tmp_path, edit(lines, i, "0 nan 0"), "bad.wfm")
    assert main(["info", "--model", str(bad)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    err_lines = err.strip().splitlines()
    assert len(err_lines) == 1 and "Traceback" not in err
    assert f"bad.wfm:{i + 1}:" in err_lines[0]


def test_cli_model_install(places, lines, tmp_path, capsys):
    dest = places["user"]
    dest.unlink()
    bad = write(tmp_path, edit(lines, find(lines, "# AUV2") + 2, "200 0 0 0"), "bad.wfm")
    assert main(["model", "install", str(bad)]) == 2
    out, err = capsys.readouterr()
    assert "bad.wfm:" in err and len(err.strip().splitlines()) == 1
    assert not dest.exists()
    assert main(["model", "install", str(places["shared"])]) == 0
    out, err = capsys.readouterr()
    assert str(dest) in out
    assert dest.read_bytes() == places["shared"].read_bytes()
    assert find_model() == dest


def test_cli_model_install_refuses_to_replace_another_model_without_force(places, lines, tmp_path, capsys):
    """Another model installed: one line naming it and --force, exit 2, it stays; the same model
    again, or --force, installs."""
    dest = places["user"]
    other = write(tmp_path, edit(lines, find(lines, "# AUV2") + 2, "20 0 0.01 0"), "other.wfm")
    assert dest.read_bytes() != other.read_bytes()
    before = dest.read_bytes()
    assert main(["model", "install", str(other)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith(f"candidefit: error: {dest} holds another model")
    assert err.rstrip().endswith("give --force to replace it") and dest.read_bytes() == before
    assert main(["model", "install", str(other), "--force"]) == 0
    assert dest.read_bytes() == other.read_bytes()
    assert main(["model", "install", str(other)]) == 0  # the same model: no question
    capsys.readouterr()


def test_cli_model_install_takes_model_as_every_command_does(places, lines, tmp_path, capsys):
    """``model install --model FILE`` is ``model install FILE`` (README: every command takes
    --model); two different files, or none, is one line and exit 2, nothing installed."""
    dest = places["user"]
    dest.unlink()
    other = tmp_path / "other.wfm"
    other.write_bytes(places["shared"].read_bytes())
    for argv, message in ((["--model", str(other), str(places["shared"])], "give the .wfm file once"),
                          ([], "give the .wfm file to install")):
        assert main(["model", "install", *argv]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err.startswith(f"candidefit: error: {message}") and err.count("\n") == 1, err
        assert not dest.exists()
    assert main(["model", "install", "--model", str(places["shared"])]) == 0
    assert str(dest) in capsys.readouterr().out
    assert dest.read_bytes() == places["shared"].read_bytes()


def test_derived_names_and_used_vertices_are_computed_once_per_model(model, monkeypatch):
    """The unit ids (regexes) and the used vertices are cached on the model object, not in a
    module: the second access runs no regex, and another model gets its own values."""
    import dataclasses

    import candidefit.model.candide as candide

    expected = model.animation_unit_ids
    fresh = dataclasses.replace(model)  # a new object: nothing computed yet
    calls = []
    real = candide._unit_id
    monkeypatch.setattr(candide, "_unit_id", lambda name: calls.append(name) or real(name))
    ids = fresh.animation_unit_ids
    assert len(calls) == fresh.n_animation_units and ids == expected
    assert fresh.animation_unit_ids is ids and fresh.shape_unit_ids is fresh.shape_unit_ids
    assert fresh.animation_unit_index("AUV11") == ids.index("AUV11")
    assert len(calls) == fresh.n_animation_units  # the shape ids are SU0 … SU13, no regex
    assert fresh.shape_unit_ids == tuple(f"SU{k}" for k in range(14)) and fresh.shape_unit_index("su13") == 13
    used = fresh.used_vertices
    assert used is fresh.used_vertices and used.size == 104 and not used.flags.writeable
    renamed = dataclasses.replace(model, animation_unit_names=("FAP 3 open jaw",) + model.animation_unit_names[1:])
    assert renamed.animation_unit_ids[0] == "FAP3" and fresh.animation_unit_ids[0] == "AUV0"


def test_a_long_offending_line_is_quoted_short(tmp_path):
    """An error quotes at most about 40 characters of the offending text (a one-line file of
    megabytes gave a message as long as the file)."""
    exc = raises_at(write(tmp_path, "1 2 3 " * 100_000), 1)
    assert len(exc.message) < 200 and "..." in exc.message
    exc = raises_at(write(tmp_path, "# VERTEX LIST:\n" + "x" * 50_000 + "\n", "b.wfm"), 2)
    assert len(exc.message) < 200
