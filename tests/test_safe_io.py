"""candidefit.util.files and the readers built on it: only regular files are read, never blocking,
and never more than the documented limits; everything else is an InputError naming the file."""

from __future__ import annotations

import os
import socket
import stat
import threading
from pathlib import Path

import pytest

from candidefit.errors import InputError
from candidefit.evaluation.muct_data import read_muct
from candidefit.fit.scheme_csv import read_scheme_csv
from candidefit.io.landmarks import read_landmarks
from candidefit.model.lookup import install_model
from candidefit.model.wfm import read_wfm
from candidefit.util import files as safe_io
from candidefit.util.files import (
    LANDMARK_MAX_BYTES,
    MODEL_MAX_BYTES,
    check_regular_file,
    read_regular_file,
)

needs_fifo = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs os.mkfifo (POSIX)")


def returns_within(seconds: float, fn, *args):
    """Run ``fn(*args)`` in a thread; fail if it has not returned (blocked) after ``seconds``.
    Returns the exception it raised, or None."""
    box = {}

    def target():
        try:
            fn(*args)
        except BaseException as exc:  # noqa: BLE001 - handed back to the test
            box["exc"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"{fn.__name__} blocked on {args[0]}"
    return box.get("exc")


def test_regular_file_is_read_whole(tmp_path):
    p = tmp_path / "a.pts"
    p.write_bytes(b"x" * 1000)
    assert read_regular_file(p, 1000, "landmark") == b"x" * 1000
    link = tmp_path / "link.pts"
    link.symlink_to(p)
    assert read_regular_file(link, 1000, "landmark") == b"x" * 1000  # symbolic links are followed


def test_size_limit_is_checked_before_reading(tmp_path, monkeypatch):
    p = tmp_path / "big.pts"
    p.write_bytes(b"x" * 1001)
    with pytest.raises(InputError, match="too large: 1001 bytes") as ei:
        read_regular_file(p, 1000, "landmark")
    assert ei.value.path == str(p)
    monkeypatch.setattr(safe_io.os, "open", lambda *a, **k: pytest.fail("opened an oversized file"))
    with pytest.raises(InputError, match="too large"):
        read_regular_file(p, 1000, "landmark")


@pytest.mark.parametrize("reader, name, limit", [
    (read_landmarks, "big.pts", LANDMARK_MAX_BYTES),
    (read_landmarks, "big.json", LANDMARK_MAX_BYTES),
    (read_wfm, "big.wfm", MODEL_MAX_BYTES),
])
def test_readers_refuse_files_above_their_limit(tmp_path, reader, name, limit):
    p = tmp_path / name
    with open(p, "wb") as fh:  # sparse: no disk used
        fh.truncate(limit + 1)
    with pytest.raises(InputError, match="too large: 16.0 MiB") as ei:
        reader(p)
    assert ei.value.path == str(p)


@needs_fifo
@pytest.mark.parametrize("reader, name", [
    (read_landmarks, "fifo.pts"), (read_landmarks, "fifo.csv"), (read_landmarks, "fifo.json"),
    (read_wfm, "fifo.wfm"), (install_model, "fifo.wfm"),
    (lambda p: read_scheme_csv(p, model=None), "fifo.csv"),
    (lambda p: read_muct(p, warn=lambda m: None), "muct.csv"),
])
def test_fifo_is_refused_without_blocking(tmp_path, reader, name):
    p = tmp_path / name
    os.mkfifo(p)
    exc = returns_within(5, reader, p)
    assert isinstance(exc, InputError) and exc.path == str(p), exc
    assert "FIFO" in exc.message


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="no /dev/zero")
def test_character_device_is_refused():
    exc = returns_within(5, read_regular_file, "/dev/zero", LANDMARK_MAX_BYTES, "landmark")
    assert isinstance(exc, InputError) and "character device" in exc.message and exc.path == "/dev/zero"
    exc = returns_within(5, read_wfm, "/dev/zero")
    assert isinstance(exc, InputError) and "character device" in exc.message


def test_directory_and_missing_file_are_refused(tmp_path):
    d = tmp_path / "d.pts"
    d.mkdir()
    with pytest.raises(InputError, match="is a directory, not a landmark file"):
        read_landmarks(d)
    with pytest.raises(InputError, match="model file not found") as ei:
        read_wfm(tmp_path / "missing.wfm")
    assert ei.value.path == str(tmp_path / "missing.wfm")


@pytest.mark.skipif(not hasattr(socket, "AF_UNIX"), reason="needs Unix sockets")
def test_socket_is_refused(tmp_path):
    p = tmp_path / "s.pts"
    if len(str(p)) > 100:
        pytest.skip("temporary path too long for a Unix socket")
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(p))
        exc = returns_within(5, read_landmarks, p)
    assert isinstance(exc, InputError) and "socket" in exc.message


@needs_fifo
def test_a_fifo_swapped_in_after_the_check_does_not_block(tmp_path, monkeypatch):
    """The race: the path passes os.stat as a regular file, then is a FIFO when opened.
    O_NONBLOCK makes the open return at once, and fstat of the descriptor refuses it."""
    regular = tmp_path / "ok.pts"
    regular.write_bytes(b"x")
    fifo = tmp_path / "fifo.pts"
    os.mkfifo(fifo)
    real_stat = os.stat
    monkeypatch.setattr(safe_io.os, "stat", lambda p, *a, **k: real_stat(regular) if Path(p) == fifo
                        else real_stat(p, *a, **k))
    exc = returns_within(5, read_regular_file, fifo, 100, "landmark")
    assert isinstance(exc, InputError) and "FIFO" in exc.message


def test_check_regular_file_returns_the_path_and_refuses_others(tmp_path):
    p = tmp_path / "img.png"
    p.write_bytes(b"123")
    assert check_regular_file(p, 10, "image") == p
    with pytest.raises(InputError, match="image file too large"):
        check_regular_file(p, 2, "image")
    with pytest.raises(InputError, match="is a directory, not a image file|is a directory"):
        check_regular_file(tmp_path, 10, "image")
    with pytest.raises(InputError, match="NUL"):
        check_regular_file("a\x00b", 10, "image")


def test_file_kind_names():
    assert safe_io.file_kind(stat.S_IFREG) == "a regular file"
    assert safe_io.file_kind(stat.S_IFIFO) == "a FIFO (named pipe)"
    assert safe_io.file_kind(stat.S_IFCHR) == "a character device"


def test_deeply_nested_json_is_an_input_error(tmp_path):
    for text in ("[" * 100_000 + "]" * 100_000, '{"landmarks": ' + "[" * 100_000 + "]" * 100_000 + "}"):
        p = tmp_path / "deep.json"
        p.write_text(text)
        with pytest.raises(InputError, match="nested too deeply") as ei:
            read_landmarks(p)
        assert ei.value.path == str(p)


@pytest.mark.parametrize("text, match", [
    ("[[1" + "0" * 5000 + ", 2]]", "invalid JSON"),        # more digits than Python converts
    ("[[1" + "0" * 400 + ", 2]]", "not finite"),            # an integer beyond the float range
])
def test_huge_json_numbers_are_input_errors(tmp_path, text, match):
    p = tmp_path / "n.json"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as ei:
        read_landmarks(p)
    assert len(str(ei.value)) < 200  # the number is not copied into the message


def test_long_tokens_are_cut_in_messages(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("x,y\n" + "z" * 100_000 + ",1\n")
    with pytest.raises(InputError, match="is not a number") as ei:
        read_landmarks(p)
    assert len(str(ei.value)) < 200 and ei.value.line == 2


def test_no_limit_and_the_other_readers_share_the_checks(tmp_path):
    """``max_bytes=None`` reads everything; the mesh reader refuses a FIFO without blocking and
    says ``not found`` in the one wording of :mod:`candidefit.util.files`."""
    p = tmp_path / "big.bin"
    p.write_bytes(b"y" * (3 << 20))
    assert read_regular_file(p, None, "image") == b"y" * (3 << 20)
    assert check_regular_file(p, None, "video") == p
    pytest.importorskip("trimesh")
    from candidefit.io.mesh import read_mesh

    with pytest.raises(InputError, match="^.*none.obj: mesh file not found$"):
        read_mesh(tmp_path / "none.obj")
    os.mkfifo(tmp_path / "pipe.obj")
    exc = returns_within(5, read_mesh, tmp_path / "pipe.obj")
    assert isinstance(exc, InputError) and exc.message == "is a FIFO (named pipe), not a mesh file"


def _writers(model_path):
    """Every writer of one file, as (name, function of the target path)."""
    import numpy as np

    from candidefit.io.landmarks import write_pts
    from candidefit.io.mesh import export_mesh
    from candidefit.util.atomic import write_file

    tri = np.array([[0, 1, 2]])
    verts = np.eye(3)
    out = [("write_file bytes", lambda p: write_file(p, b"x")),
           ("write_file text", lambda p: write_file(p, "x")),
           ("write_file callable", lambda p: write_file(p, lambda tmp: tmp.write_bytes(b"x"))),
           ("install_model", lambda p: install_model(model_path, p)),
           ("export_mesh", lambda p: export_mesh(verts, tri, p.with_suffix(".obj"))),
           ("write_pts", lambda p: write_pts(p.with_suffix(".pts"), np.ones((3, 2))))]
    from importlib.util import find_spec

    if find_spec("cv2") is not None:  # not in the core environment
        from candidefit.photo.imaging import write_image

        out.append(("write_image", lambda p: write_image(p.with_suffix(".png"), np.zeros((4, 4, 3), np.uint8))))
    return out


def test_every_writer_says_cannot_write_the_same_way(tmp_path, model_path):
    """One wording for a file the file system refuses (util.atomic.cannot_write): the target is a
    folder, so the final rename fails; the error names the file, and no temporary file is left."""
    for k, (name, write) in enumerate(_writers(model_path)):
        target = tmp_path / str(k) / "taken"
        for suffix in ("", ".obj", ".pts", ".png"):
            target.with_suffix(suffix).mkdir(parents=True)
        with pytest.raises(InputError) as exc:
            write(target)
        path = exc.value.path
        assert path is not None and Path(path).parent == target.parent, name
        assert str(exc.value) == f"{path}: cannot write: Is a directory", name
        assert sorted(p.name for p in target.parent.iterdir()) == sorted(
            "taken" + s for s in ("", ".obj", ".pts", ".png")), name  # no temporary file left


def test_write_file_writes_what_it_is_given(tmp_path):
    from candidefit.util.atomic import write_file

    assert write_file(tmp_path / "a" / "b.bin", b"\x00\x01").read_bytes() == b"\x00\x01"
    assert write_file(tmp_path / "t.txt", "caf\u00e9").read_bytes() == "caf\u00e9".encode()
    p = write_file(tmp_path / "c.dat", lambda tmp: tmp.write_text(tmp.suffix))
    assert p.read_text() == ".dat"  # the temporary file keeps the suffix
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a", "c.dat", "t.txt"]
