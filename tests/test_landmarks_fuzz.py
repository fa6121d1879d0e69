"""Property tests: a mutated landmark file (.pts, CSV, JSON) is read as a finite (n, 2) array,
or refused with an InputError naming the file; never another exception.

The seeds are the annotation of ``image_0010`` in each format (and the shared iBUG-to-CANDIDE
scheme CSV); mutations flip, insert, delete and duplicate bytes, cut the file, and replace
tokens with hostile text (huge numbers, nan, brackets, quotes). Derandomised: the same examples
on every run.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from candidefit.errors import InputError
from candidefit.fit.scheme_csv import read_scheme_csv
from candidefit.io.landmarks import read_landmarks

FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def seeds(shared_dir) -> dict[str, bytes]:
    """The same 68 points as .pts, .csv (index,x,y) and .json (an object with 'landmarks')."""
    pts = (shared_dir / "images" / "image_0010.pts").read_bytes()
    lm = read_landmarks(shared_dir / "images" / "image_0010.pts")
    csv = "index,x,y\n" + "".join(f"{i},{x!r},{y!r}\n" for i, (x, y) in enumerate(lm.tolist()))
    js = json.dumps({"landmarks": lm.tolist()}, indent=1)
    return {".pts": pts, ".csv": csv.encode(), ".json": js.encode()}


def check(path, data: bytes):
    """Write and read; the only acceptable failure is an InputError naming this file."""
    path.write_bytes(data)
    try:
        lm = read_landmarks(path)
    except InputError as exc:
        assert exc.path == str(path)
        assert exc.line is None or exc.line >= 1
        assert "\n" not in str(exc)
        return None
    assert isinstance(lm, np.ndarray) and lm.dtype == np.float64
    assert lm.ndim == 2 and lm.shape[1] == 2 and lm.shape[0] >= 1
    assert np.all(np.isfinite(lm))
    return lm


EXT = st.sampled_from([".pts", ".csv", ".json"])
HOSTILE = st.one_of(
    st.sampled_from(["nan", "-inf", "1e999", "9" * 400, "9" * 5000, "[", "]", "{", "}", "[[", '"', ",",
                     "\\u0000", "\x00", "\r", "\ufeff", "n_points: 0", "n_points: -1", "version:", "null",
                     "true", "-0", "1_0", "0x10", "{\"x\": 1, \"y\": 2}", "#", "//", "," * 50]),
    st.text(max_size=8),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)


def test_seeds_read_to_the_same_points(seeds, tmp_path):
    got = [check(tmp_path / f"a{ext}", data) for ext, data in seeds.items()]
    for lm in got:
        np.testing.assert_array_equal(lm, got[0])
    assert got[0].shape == (68, 2)


@FUZZ
@given(EXT, st.lists(st.tuples(st.integers(0, 10**7), st.integers(1, 255)), min_size=1, max_size=8))
def test_byte_flips(seeds, tmp_path, ext, flips):
    buf = bytearray(seeds[ext])
    for pos, mask in flips:
        buf[pos % len(buf)] ^= mask
    check(tmp_path / f"f{ext}", bytes(buf))


@FUZZ
@given(EXT, st.lists(st.tuples(st.integers(0, 10**7), st.binary(min_size=1, max_size=12)),
                     min_size=1, max_size=4))
def test_byte_insertions(seeds, tmp_path, ext, inserts):
    buf = bytearray(seeds[ext])
    for pos, chunk in inserts:
        pos %= len(buf) + 1
        buf[pos:pos] = chunk
    check(tmp_path / f"i{ext}", bytes(buf))


@FUZZ
@given(EXT, st.lists(st.tuples(st.sampled_from(["delete", "duplicate", "cut"]), st.integers(0, 10**7),
                               st.integers(1, 200)), min_size=1, max_size=4))
def test_deletions_duplications_and_cuts(seeds, tmp_path, ext, ops):
    buf = bytearray(seeds[ext])
    for op, pos, n in ops:
        pos %= len(buf) + 1
        if op == "delete":
            del buf[pos:pos + n]
        elif op == "duplicate":
            buf[pos:pos] = buf[pos:pos + n]
        else:
            del buf[pos:]
        if not buf:
            break
    check(tmp_path / f"d{ext}", bytes(buf))


@FUZZ
@given(EXT, st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 3), HOSTILE), min_size=1, max_size=3))
def test_token_replacements(seeds, tmp_path, ext, edits):
    lines = seeds[ext].decode("utf-8").split("\n")
    sep = "," if ext == ".csv" else " "
    for i, j, tok in edits:
        i %= len(lines)
        parts = lines[i].split(sep) or [""]
        parts[j % len(parts)] = tok
        lines[i] = sep.join(parts)
    check(tmp_path / f"t{ext}", "\n".join(lines).encode("utf-8", "surrogatepass"))


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 10**7), st.binary(min_size=0, max_size=6)), min_size=1, max_size=4))
def test_scheme_csv_mutations(shared_dir, model, tmp_path, edits):
    """The scheme CSV reader: a valid scheme whose vertices exist in the model, or InputError."""
    buf = bytearray((shared_dir / "landmarks" / "ibug68_to_candide3.csv").read_bytes())
    for pos, chunk in edits:
        pos %= len(buf) + 1
        buf[pos:pos + len(chunk) // 2] = chunk
    p = tmp_path / "s.csv"
    p.write_bytes(bytes(buf))
    try:
        s = read_scheme_csv(p, model)
    except InputError as exc:
        assert exc.path == str(p)
        return
    assert len(s) >= 1 and s.vertex_indices.max() < model.n_vertices
    assert s.point_indices.max() < s.n_points
