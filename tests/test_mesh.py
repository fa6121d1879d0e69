"""Mesh export: vertex order and unused vertices survive OBJ/PLY/GLB/OFF; errors name the file."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from candidefit.errors import InputError
from candidefit.io.mesh import (
    MESH_FILE_TYPES,
    export_mesh,
    mesh_file_type,
    read_mesh,
    to_trimesh,
)
from candidefit.model.candide import deform

UNUSED = [4, 35, 36, 37, 38, 39, 41, 42, 43]
# worst coordinate error after a write/read round trip, for coordinates of size <= 3
TOL = {"obj": 1e-10, "off": 1e-10, "ply": 3e-7, "glb": 3e-7, "stl": 3e-7}
INDEXED = ("obj", "ply", "glb", "off")  # formats that keep shared, ordered vertices


@pytest.fixture(scope="module")
def deformed(model):
    rng = np.random.default_rng(3)
    return deform(model, rng.normal(size=14), rng.normal(size=65))


@pytest.fixture(scope="module")
def colors(model):
    c = np.random.default_rng(4).integers(0, 256, (model.n_vertices, 4), dtype=np.uint8)
    c[:, 3] = 255
    return c


def test_to_trimesh_keeps_every_vertex_in_order(model, colors):
    mesh = to_trimesh(model.vertices, model.triangles, vertex_colors=colors)
    assert mesh.vertices.shape == (113, 3)
    assert np.array_equal(mesh.vertices, model.vertices)
    assert np.array_equal(mesh.faces, model.triangles)
    assert np.array_equal(mesh.visual.vertex_colors, colors)
    assert sorted(set(range(113)) - set(np.unique(mesh.faces).tolist())) == UNUSED
    # the input arrays are not shared with the mesh
    assert not np.shares_memory(mesh.vertices, model.vertices)


@pytest.mark.parametrize("ft", INDEXED)
def test_round_trip_keeps_vertices_and_faces(model, deformed, tmp_path, ft):
    for name, v in (("neutral", model.vertices), ("deformed", deformed)):
        path = export_mesh(v, model.triangles, tmp_path / f"{name}.{ft}")
        assert path == tmp_path / f"{name}.{ft}" and path.stat().st_size > 0
        back = read_mesh(path)
        assert back.vertices.shape == (113, 3), name  # unused vertices 4, 35.. are kept
        assert np.allclose(back.vertices, v, rtol=0, atol=TOL[ft])
        assert np.array_equal(back.faces, model.triangles)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"deformed.{ft}", f"neutral.{ft}"]


def test_plain_trimesh_load_of_obj_drops_unused_vertices(model, tmp_path):
    """Why read_mesh passes maintain_order=True: the exported OBJ holds all 113 vertices."""
    path = export_mesh(model.vertices, model.triangles, tmp_path / "m.obj")
    assert sum(1 for ln in path.read_text().splitlines() if ln.startswith("v ")) == 113
    plain = trimesh.load(path, process=False, force="mesh")
    assert plain.vertices.shape == (104, 3)
    kept = trimesh.load(path, process=False, force="mesh", maintain_order=True)
    assert np.allclose(kept.vertices, model.vertices, rtol=0, atol=1e-10)


@pytest.mark.parametrize("ft", ["obj", "ply", "glb"])
def test_vertex_colors_round_trip(model, colors, tmp_path, ft):
    back = read_mesh(export_mesh(model.vertices, model.triangles, tmp_path / f"c.{ft}",
                                 vertex_colors=colors))
    assert np.array_equal(back.visual.vertex_colors, colors)


def test_stl_is_a_triangle_soup(model, deformed, tmp_path):
    back = read_mesh(export_mesh(deformed, model.triangles, tmp_path / "m.stl"))
    assert back.faces.shape == (184, 3)
    assert back.vertices.shape == (3 * 184, 3)  # no shared vertices, unused ones lost
    assert np.allclose(back.vertices[back.faces], deformed[model.triangles], rtol=0, atol=TOL["stl"])


def test_file_type_overrides_suffix(model, tmp_path):
    p = export_mesh(model.vertices, model.triangles, tmp_path / "m.mesh", file_type=".PLY")
    assert p.read_bytes().startswith(b"ply\n")
    p = export_mesh(model.vertices, model.triangles, tmp_path / "m.OBJ")
    assert p.read_text().count("\nf ") == 184
    assert mesh_file_type("x.Glb") == "glb"


@pytest.mark.parametrize("name", ["m.xyz", "m.gltf", "m", "m.wfm", "m.obj.bak"])
def test_unknown_suffix_names_the_path(model, tmp_path, name):
    path = tmp_path / name
    with pytest.raises(InputError) as info:
        export_mesh(model.vertices, model.triangles, path)
    assert info.value.path == str(path)
    assert ".obj" in info.value.message and ".glb" in info.value.message
    assert list(tmp_path.iterdir()) == []


def test_unknown_file_type_option(model, tmp_path):
    with pytest.raises(InputError, match="'.dae'"):
        export_mesh(model.vertices, model.triangles, tmp_path / "m.obj", file_type="dae")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("vertices, triangles, colors", [
    (np.zeros((5, 2)), [[0, 1, 2]], None),
    (np.zeros((5, 3)), [[0, 1, 5]], None),
    (np.zeros((5, 3)), [[0, -1, 2]], None),
    (np.zeros((5, 3)), [[0, 1]], None),
    (np.zeros((5, 3)), [[0, 1, 2.5]], None),
    (np.full((5, 3), np.nan), [[0, 1, 2]], None),
    (np.zeros((5, 3)), [[0, 1, 2]], np.zeros((4, 3))),
    (np.zeros((5, 3)), [[0, 1, 2]], np.zeros((5, 2))),
    ([["a", "b", "c"]] * 3, [[0, 1, 2]], None),
])
def test_bad_arrays_raise_input_error(tmp_path, vertices, triangles, colors):
    with pytest.raises(InputError):
        to_trimesh(vertices, triangles, colors)
    with pytest.raises(InputError):
        export_mesh(vertices, triangles, tmp_path / "m.ply", vertex_colors=colors)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_old_file_and_no_temporary(model, tmp_path, monkeypatch):
    path = export_mesh(model.vertices, model.triangles, tmp_path / "m.ply")
    before = path.read_bytes()

    def boom(self, *a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr("pathlib.Path.write_bytes", boom)
    with pytest.raises(RuntimeError):
        export_mesh(model.vertices + 1.0, model.triangles, path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.ply"]


def test_read_mesh_errors(tmp_path):
    with pytest.raises(InputError) as info:
        read_mesh(tmp_path / "none.ply")
    assert info.value.path == str(tmp_path / "none.ply")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a ply file at all")
    with pytest.raises(InputError) as info:
        read_mesh(bad)
    assert info.value.path == str(bad)
    with pytest.raises(InputError):
        read_mesh(tmp_path)


@settings(max_examples=20, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(3, 30), t=st.integers(1, 40), seed=st.integers(0, 2**32 - 1),
       ft=st.sampled_from(INDEXED))
def test_random_meshes_round_trip(tmp_path, n, t, seed, ft):
    """Any vertex set, including vertices no triangle uses, comes back in order."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(-3, 3, (n, 3))
    faces = rng.integers(0, n, (t, 3))
    back = read_mesh(export_mesh(v, faces, tmp_path / f"r.{ft}"))
    assert back.vertices.shape == (n, 3)
    assert np.allclose(back.vertices, v, rtol=0, atol=TOL[ft])
    assert np.array_equal(back.faces, faces)


def test_all_types_listed():
    assert set(MESH_FILE_TYPES) == set(TOL)
