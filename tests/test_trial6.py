"""Defects a sixth new-user trial (a 3D-animation and a research user) found: each test failed
before its fix (the .morph.glb's TEXCOORD_0: tests/test_gltf.py)."""

from __future__ import annotations

import pytest

from candidefit.errors import InputError
from candidefit.io.landmarks import read_landmarks


def test_a_latin1_landmark_file_is_named_as_not_utf8_not_binary(tmp_path):
    """A .pts saved as Latin-1 (a comment with 'café'): the line of the byte and how to fix it,
    not '(binary?)'."""
    points = "".join(f"{100 + i} {200 + i}\n" for i in range(68))
    path = tmp_path / "latin1.pts"
    path.write_bytes(f"version: 1\nn_points: 68\n{{\n{points}}}\n# café\n".encode("latin-1"))
    with pytest.raises(InputError) as e:
        read_landmarks(path)
    assert str(e.value) == f"{path}:73: not UTF-8 text (byte 0xE9): save the landmark file as UTF-8"
