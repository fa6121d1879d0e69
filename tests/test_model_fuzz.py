"""Property tests: a mutated .wfm file either parses into a consistent model or raises InputError.

Mutations of the shipped file: deleting, duplicating and swapping lines; replacing tokens with
random text, numbers or 'nan'; truncating; flipping bytes; inserting random bytes. Whatever the
reader accepts must be a consistent model that the writer can write and read back unchanged.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from candidefit.errors import InputError
from candidefit.model.candide import CandideModel
from candidefit.model.wfm import format_wfm, parse_wfm

FUZZ = settings(max_examples=50, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def data(model_path) -> bytes:
    return model_path.read_bytes()


def check(content: str | bytes) -> CandideModel | None:
    """Parse; the only acceptable failure is InputError, an accepted model must be consistent."""
    try:
        m = parse_wfm(content, path="fuzz.wfm")
    except InputError as exc:
        assert exc.path == "fuzz.wfm"
        assert exc.line is None or exc.line >= 1
        return None
    n = m.n_vertices
    assert m.vertices.shape == (n, 3)
    assert m.shape_units.shape[0] == 3 * n and m.animation_units.shape[0] == 3 * n
    assert m.triangles.ndim == 2 and m.triangles.shape[1] == 3
    if m.n_triangles:
        assert m.triangles.min() >= 0 and m.triangles.max() < n
    for arr in (m.vertices, m.shape_units, m.animation_units, m.animation_parameters,
                m.shape_parameters, m.global_motion):
        assert np.all(np.isfinite(arr))
    assert len(m.shape_unit_names) == m.n_shape_units == m.shape_parameters.shape[0]
    assert len(m.animation_unit_names) == m.n_animation_units == m.animation_parameters.shape[0]
    assert len(m.animation_unit_fap_units) == m.n_animation_units
    assert len(m.shape_unit_fap_units) == m.n_shape_units
    assert m.global_motion.shape == (3, 3)
    # whatever was accepted can be written and read back unchanged
    assert parse_wfm(format_wfm(m)).equals(m)
    return m


def test_unmutated_file_passes_the_check(data):
    assert check(data).n_vertices == 113


TOKENS = st.one_of(
    st.text(max_size=6),
    st.sampled_from(["nan", "-nan", "inf", "1e999", "-1", "0", "113", "184", "#", "# END OF FILE",
                     "# VERTEX LIST:", "1e308", "65", "14", "0.5", "99999999999999999999"]),
    st.integers(-300, 300).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(["delete", "duplicate", "swap"]),
                          st.integers(0, 10**6), st.integers(0, 10**6)), min_size=1, max_size=4))
def test_line_edits(data, ops):
    lines = data.decode("utf-8").split("\n")
    for op, i, j in ops:
        i, j = i % len(lines), j % len(lines)
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        else:
            lines[i], lines[j] = lines[j], lines[i]
    check("\n".join(lines))


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 3), TOKENS), min_size=1, max_size=3))
def test_token_replacements(data, edits):
    lines = data.decode("utf-8").split("\n")
    for i, j, tok in edits:
        i %= len(lines)
        parts = lines[i].split() or [""]
        parts[j % len(parts)] = tok
        lines[i] = " ".join(parts)
    check("\n".join(lines))


@FUZZ
@given(st.integers(0, 10**7))
def test_truncation(data, offset):
    cut = data[: offset % (len(data) + 1)]
    m = check(cut)
    # a truncated file is refused unless the cut leaves the whole final '# END OF FILE' line
    assert (m is not None) == (b"# END OF FILE" in cut)
    if m is not None:
        assert m.equals(parse_wfm(data))


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 10**7), st.integers(1, 255)), min_size=1, max_size=8))
def test_byte_flips(data, flips):
    buf = bytearray(data)
    for pos, mask in flips:
        buf[pos % len(buf)] ^= mask
    check(bytes(buf))


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 10**7), st.binary(min_size=1, max_size=16)),
                min_size=1, max_size=4))
def test_byte_insertions(data, inserts):
    buf = bytearray(data)
    for pos, chunk in inserts:
        pos %= len(buf) + 1
        buf[pos:pos] = chunk
    check(bytes(buf))


@pytest.mark.parametrize("content", [
    b"# VERTEX LIST:\n1\n0 0 0\n# FACE LIST:\n0\n# ANIMATION UNITS LIST:\n0\n"
    b"# SHAPE UNITS LIST:\n0\n# END OF FILE\n",
    "# VERTEX LIST:\n1\n0 0 0\n# FACE LIST:\n0\n# ANIMATION UNITS LIST:\n1\n# x\n2\n"
    "0 1e308 0 0\n0 1e308 0 0\n# SHAPE UNITS LIST:\n0\n# END OF FILE\n",
    "# VERTEX LIST:\n1\n0 0 0\n# FACE LIST:\n0\n# ANIMATION UNITS LIST:\n1\n#\n0\n"
    "# SHAPE UNITS LIST:\n0\n# END OF FILE\n",
    "# VERTEX LIST:\n99999999999999999999999\n0 0 0\n# END OF FILE\n",
    "# VERTEX LIST:\n" + "9" * 5000 + "\n",
    "# VERTEX LIST:\n1\n0 0 0\n# FACE LIST:\n1\n0 0 0\n# ANIMATION UNITS LIST:\n0\n"
    "# SHAPE UNITS LIST:\n0\n# SHAPE PARAMETERS:\n1\n0 1\n# END OF FILE\n",
])
def test_edge_cases(content):
    """Minimal and hostile files found while fuzzing: consistent model or InputError."""
    check(content)
