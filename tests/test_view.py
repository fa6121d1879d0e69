"""``candidefit view``: the page embeds the model and the fit so that the browser's
``v = v̄ + S·s + A·a`` and projection reproduce the fit; a track table (long or short column
names) gives the head pose of each frame; bad input is one line naming the file, exit 2;
``--serve`` serves the page on 127.0.0.1 and stops cleanly on Ctrl-C. No browser here
(tests/test_browser.py opens the page in Chromium)."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from candidefit.cli.app import main
from candidefit.errors import InputError
from candidefit.geometry.rotations import rotation_from_euler
from candidefit.io.tables import short_column_names
from candidefit.model.frame import R_HEAD
from candidefit.view import PageServer, load_scene, page_data, render_page
from candidefit.view.page import sparse_columns
from view_inputs import (
    EINSTEIN_SIZE,
    JAW_STEP,
    ROLL_STEP_DEG,
    TINTS_BGR,
    einstein_face,
    tinted_clip,
    write_result,
    write_track,
)


@pytest.fixture(scope="module")
def einstein(shared_dir, model):
    """The landmark fit of einstein.pts: (JSON object, FaceFit)."""
    return einstein_face(shared_dir, model)


def _embedded(html: str) -> dict:
    """The JSON object a page embeds."""
    m = re.search(r'<script type="application/json" id="candidefit-data">(.*?)</script>', html, re.S)
    assert m is not None
    return json.loads(m.group(1))


def _deform(data: dict, s, a) -> np.ndarray:
    """What the page's deform() computes: v̄ plus the sparse columns of S and A (Eq. 1)."""
    v = np.array(data["model"]["v_bar"], dtype=float)
    for group, x in (("shape", s), ("animation", a)):
        for col, w in zip(data["model"][group]["columns"], x, strict=True):
            rows, vals = np.array(col[0::2], dtype=int), np.array(col[1::2])
            v[rows] += w * vals
    return v.reshape(-1, 3)


def _project(P, v: np.ndarray) -> np.ndarray:
    x = np.hstack([v, np.ones((len(v), 1))]) @ np.asarray(P, dtype=float).reshape(3, 4).T
    return x[:, :2] / x[:, 2:]


def test_sparse_columns_hold_every_nonzero_entry(model):
    for M in (model.S, model.A):
        cols = sparse_columns(M)
        assert len(cols) == M.shape[1]
        assert sum(len(c) // 2 for c in cols) == int(np.count_nonzero(M))  # 240 of S, 382 of A


def test_result_page_reproduces_the_fit(tmp_path, shared_dir, model, einstein):
    doc, face = einstein
    path = tmp_path / "einstein.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    html = render_page(load_scene(path, model), model)
    data = _embedded(html)
    m = data["model"]
    assert len(m["triangles"]) == 3 * 184 and len(m["v_bar"]) == 3 * 113
    assert len(m["shape"]["names"]) == 14 and len(m["animation"]["ids"]) == 65 and "AUV11" in m["animation"]["ids"]
    assert m["fingerprint"] == model.fingerprint
    (frame,) = data["frames"]
    r = face.result
    v = _deform(data, frame["s"], frame["a"])
    np.testing.assert_allclose(v, r.mesh.v_hat, atol=1e-5)               # the page's Eq. 1 is the fit's
    np.testing.assert_allclose(_project(frame["P"], v), r.camera.project(r.mesh.v_hat), atol=1e-2)  # pixels
    assert frame["e_flip"] == r.diagnostics.e_flip
    assert frame["error_px"] == pytest.approx(r.diagnostics.reprojection_rmse_px, rel=1e-3)
    np.testing.assert_allclose(frame["R"], np.asarray(r.pose.camera.R).ravel(), atol=1e-6)
    assert frame["pose_deg"] == pytest.approx([r.pose.to_dict()[k] for k in ("yaw", "pitch", "roll")], abs=1e-3)
    assert data["image"] is None and data["image_size"] == list(EINSTEIN_SIZE)
    assert "SU1" in r.parameters.undetermined  # ibug68: Eyebrows vertical position, the brow FAPs' span
    assert frame["undetermined"] == list(r.parameters.undetermined)
    # self-contained: nothing is fetched from anywhere
    assert not re.search(r"<(script|link|img|iframe)[^>]*\s(src|href)=", html)
    assert "http://" not in html and "https://" not in html


def test_track_frames_carry_the_pose_and_units(tmp_path, model, einstein):
    _, face = einstein
    path = write_track(face, model, tmp_path, n=4)
    scene = load_scene(path, model)
    assert scene.kind == "track" and len(scene.frames) == 4 and scene.image_size is None
    assert any("no manifest" in n for n in scene.notes)
    pose = face.result.pose.to_dict()
    cam = face.result.pose.camera
    jaw = model.animation_unit_index("AUV11")
    for k, f in enumerate(scene.frames):
        angles = (pose["yaw"], pose["pitch"], pose["roll"] + k * ROLL_STEP_DEG)
        np.testing.assert_allclose(f.rotation, rotation_from_euler(*angles) @ R_HEAD.T, atol=1e-5)  # head angles
        assert f.animation[jaw] == pytest.approx(face.result.parameters.a[jaw] + k * JAW_STEP, abs=1e-9)
        assert f.time_s == pytest.approx(k / 10) and f.label == f"frame {k}"
        assert f.e_flip == face.result.diagnostics.e_flip
        assert f.undetermined == face.result.parameters.undetermined and "SU1" in f.undetermined  # from _se
    # frame 0 is the fit's head pose: its projection is the pose camera's, less the principal
    # point (no video, so no image size: the page frames the mesh itself)
    v = model.deform(face.result.parameters.s, face.result.parameters.a)
    pp = np.array([(EINSTEIN_SIZE[0] - 1) / 2, (EINSTEIN_SIZE[1] - 1) / 2])
    np.testing.assert_allclose(_project(scene.frames[0].projection, v) + pp, cam.project(v), atol=1e-3)


def _rewrite_header(path: Path, out: Path, rename=None, drop=()) -> Path:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    keep = [k for k, c in enumerate(rows[0]) if c not in drop]
    rows[0] = [(rename or {}).get(c, c) for c in rows[0]]
    with out.open("w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows([[r[k] for k in keep] for r in rows])
    return out


def test_short_column_names_give_the_same_page(tmp_path, model, einstein):
    _, face = einstein
    long_path = write_track(face, model, tmp_path)
    short_path = _rewrite_header(long_path, tmp_path / "short.csv", short_column_names(model))
    long_frames = page_data(load_scene(long_path, model), model)["frames"]
    short_frames = page_data(load_scene(short_path, model), model)["frames"]
    assert short_frames == long_frames and len(long_frames) == 6


def test_a_frame_without_a_face_has_no_mesh(tmp_path, model, einstein):
    from candidefit.io.tables import write_table
    from candidefit.photo.rows import frame_row, table_columns

    _, face = einstein
    rows = [frame_row(model, 0, 0.0, face), frame_row(model, 1, 0.1, None)]
    path = tmp_path / "gap_track.csv"
    write_table(rows, table_columns(model), path)
    frames = load_scene(path, model).frames
    assert frames[0].projection is not None and frames[0].e_flip == face.result.diagnostics.e_flip
    assert frames[1].projection is None and frames[1].e_flip is None and frames[1].error_px is None
    assert not np.any(frames[1].animation)  # empty cells: the neutral face


def _run(argv, capsys) -> tuple[int, str]:
    rc = main(argv)
    return rc, capsys.readouterr().err


def test_cli_writes_a_page(tmp_path, shared_dir, model_path, model, capsys):
    src = write_result(shared_dir, model, tmp_path)
    rc = main(["view", str(src), "--model", str(model_path)])
    printed = capsys.readouterr().out  # "wrote ..." on stdout, as fit and track say it
    out = tmp_path / "einstein.html"
    assert rc == 0 and out.is_file() and printed.startswith(f"wrote {out}")
    data = _embedded(out.read_text(encoding="utf-8"))
    assert data["kind"] == "photo" and data["title"] == "einstein.json"


def _digests(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def test_the_page_never_replaces_an_input_or_a_file_that_is_no_page(tmp_path, shared_dir, model_path, model, einstein,
                                                                    capsys):
    """``-o`` onto the SOURCE, the ``--background`` or any file that is not an earlier page: one line
    naming it, exit 2, nothing touched; an earlier page is replaced (a rerun works), unless it was edited."""
    src = write_result(shared_dir, model, tmp_path)
    table = write_track(einstein[1], model, tmp_path, n=2)
    (tmp_path / "clip.mp4").write_bytes(b"a video of the user's")
    (tmp_path / "photo.jpg").write_bytes(b"a photo of the user's")
    before = _digests(tmp_path)
    m = ["--model", str(model_path)]
    cases = [([src, "-o", src], f"{src}: the output would replace the input {src}: "),
             ([table, "-o", table], f"{table}: the output would replace the input {table}: "),
             ([table, "-o", tmp_path / "clip.mp4"], f"{tmp_path / 'clip.mp4'}: not a page candidefit wrote, and the "
                                                    "page would replace it: remove it or write the page elsewhere"),
             ([src, "--background", tmp_path / "photo.jpg", "-o", tmp_path / "photo.jpg"],
              f"{tmp_path / 'photo.jpg'}: the output would replace the input {tmp_path / 'photo.jpg'}: ")]
    for argv, expected in cases:
        rc, err = _run(["view", *map(str, argv), *m], capsys)
        assert rc == 2 and err.count("\n") == 1 and err.startswith(f"candidefit: error: {expected}"), err
    assert _digests(tmp_path) == before
    for _ in range(2):  # the default SOURCE.html: written, then replaced
        assert _run(["view", str(src), *m], capsys)[0] == 0
    assert sorted(_digests(tmp_path)) == sorted([*before, "einstein.html"])
    page = tmp_path / "einstein.html"  # a page the user edited is refused; removed as the line says, rewritten
    page.write_text(page.read_text().replace("</body>", "<p>my notes</p></body>"))
    rc, err = _run(["view", str(src), *m], capsys)
    assert rc == 2 and err == (f"candidefit: error: {page}: changed since candidefit wrote it, and the page would "
                               "replace it: remove it or write the page elsewhere\n")
    assert "my notes" in page.read_text()
    page.unlink()
    assert _run(["view", str(src), *m], capsys)[0] == 0 and "my notes" not in page.read_text()


def _bad_result(tmp_path, shared_dir, model, edit) -> Path:
    doc, _ = einstein_face(shared_dir, model)
    edit(doc["faces"][0])
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def _rename_unit(face):
    face["animation"] = {("Jaw drop" if k.startswith("AUV11") else k): v for k, v in face["animation"].items()}


def _drop_unit(face):
    face["shape"].pop(next(iter(face["shape"])))


@pytest.mark.parametrize(("edit", "expected"), [
    (_rename_unit, "a result of another model: it lacks the animation unit 'AUV11 Jaw drop (AU26/27)'"),
    (_drop_unit, "a result of another model: it lacks the shape unit 'Head height' (13 shape units"),
    (lambda f: f.update(model_fingerprint="0" * 64), "a result of another model (fingerprint 000000000000"),
    (lambda f: f.pop("camera"), "not a candidefit result: the face lacks 'camera'"),
    (lambda f: f.update(camera={"model": "fisheye"}),
     "not a candidefit result: the result's camera: unknown camera model 'fisheye'"),
])
def test_a_result_of_another_model_or_a_broken_one_is_one_line(tmp_path, shared_dir, model, model_path, capsys,
                                                                 edit, expected):
    path = _bad_result(tmp_path, shared_dir, model, edit)
    rc, err = _run(["view", str(path), "--model", str(model_path)], capsys)
    assert rc == 2 and err.count("\n") == 1
    assert err.startswith(f"candidefit: error: {path}: {expected}")
    assert not (tmp_path / "bad.html").exists()


@pytest.mark.parametrize(("name", "text", "expected"), [
    ("x.json", "{not json", "x.json:1: invalid JSON: Expecting property name"),
    ("x.json", '{"faces": ' + "[" * 100_000, "x.json: JSON nested too deeply for a candidefit result"),
    ("x.json", "[" * 100_000 + "]" * 100_000, "x.json: JSON nested too deeply for a candidefit result"),
    ("x.json", '{"frames": 3}', "x.json: not a candidefit result: no 'faces' or 'camera'"),
    ("x_track.json", '{"video": "clip.mp4"}', "a track manifest: view its NAME_track.csv"),
    ("x.json", '{"faces": []}', "x.json: the result has no fitted face"),
    ("x.csv", "", "x.csv: not a candidefit track table: the file is empty"),
    ("x.csv", "frame,time_s\n0,0\n", "x.csv: not a candidefit track table of this model (long names): missing "
     "columns face_found, box_x0, box_y0, box_x1, box_y1 … (98 in all)"),
    ("x.txt", "hello", "x.txt: cannot view a .txt file: give a result .json"),
])
def test_bad_files_are_one_line(tmp_path, model_path, capsys, name, text, expected):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    rc, err = _run(["view", str(path), "--model", str(model_path)], capsys)
    assert rc == 2 and err.count("\n") == 1 and expected in err, err


@pytest.mark.parametrize(("text", "why"), [
    ("[" * 100_000, "JSON nested too deeply for a track manifest"),
    ("{no", "invalid JSON: Expecting property name enclosed in double quotes"),
    ("[]", "not a JSON object"),
])
def test_a_manifest_that_cannot_be_read_is_a_note(tmp_path, model, model_path, einstein, capsys, text, why):
    table = write_track(einstein[1], model, tmp_path, n=2)
    table.with_suffix(".json").write_text(text, encoding="utf-8")
    rc, err = _run(["view", str(table), "--model", str(model_path)], capsys)
    assert rc == 0 and err == (f"candidefit: warning: {table}: the manifest clip_track.json cannot be read "
                               f"({why}): no video frame shown\n")


def test_a_track_of_another_model_is_one_line_naming_its_manifest(tmp_path, model, model_path, einstein, capsys):
    table = write_track(einstein[1], model, tmp_path, n=2)
    manifest = table.with_suffix(".json")
    manifest.write_text(json.dumps({"video": "clip.mp4", "model_fingerprint": "f" * 64}), encoding="utf-8")
    rc, err = _run(["view", str(table), "--model", str(model_path)], capsys)
    assert rc == 2 and err.count("\n") == 1
    assert err == (f"candidefit: error: {manifest}: a track of another model (fingerprint ffffffffffff, the "
                   f"model's is {model.fingerprint[:12]})\n")
    manifest.write_text(json.dumps({"video": "clip.mp4", "model_fingerprint": model.fingerprint}), encoding="utf-8")
    assert len(load_scene(table, model).frames) == 2  # its own model: viewed (the video is missing: a note)


def test_a_table_without_a_unit_column_names_it(tmp_path, model, model_path, einstein, capsys):
    path = write_track(einstein[1], model, tmp_path, n=2)
    broken = _rewrite_header(path, tmp_path / "broken.csv", drop=("animation:AUV11 Jaw drop (AU26/27)",))
    rc, err = _run(["view", str(broken), "--model", str(model_path)], capsys)
    assert rc == 2 and err.count("\n") == 1
    assert err.strip().endswith(f"{broken}: not a candidefit track table of this model (long names): missing columns "
                                "animation:AUV11 Jaw drop (AU26/27)")


def test_a_face_out_of_range_is_named(tmp_path, shared_dir, model, model_path, capsys):
    src = write_result(shared_dir, model, tmp_path)
    rc, err = _run(["view", str(src), "--face", "3", "--model", str(model_path)], capsys)
    assert rc == 2 and err.strip().endswith("einstein.json: --face 3 asked for, but the result has only 1")


def test_serve_page_answers_on_localhost(model):
    html = "<!DOCTYPE html><title>x</title>é"
    url, server, thread = _serving(html)
    try:
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/", url)
        with urllib.request.urlopen(url, timeout=5) as resp:
            assert resp.read().decode("utf-8") == html and resp.headers["Content-Type"].startswith("text/html")
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(url + "other", timeout=5)
    finally:
        server.shutdown()
        thread.join(5)
        server.__exit__()
    assert not thread.is_alive()


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child process")
@pytest.mark.parametrize("signum, status, tail", [(signal.SIGINT, 130, ["stopped", "candidefit: interrupted"]),
                                                  (signal.SIGTERM, 143, ["stopped"])])
def test_cli_serve_prints_the_url_and_stops_on_ctrl_c(tmp_path, shared_dir, model, model_path, signum, status, tail):
    """Stopped by SIGINT (Ctrl-C) or SIGTERM: exit status 130 / 143, as the guide says of every command."""
    src = write_result(shared_dir, model, tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "candidefit", "view", str(src), "--serve", "--model",
                             str(model_path), "-o", str(tmp_path / "p.html")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stdout.readline().startswith(f"wrote {tmp_path / 'p.html'}")
        url = proc.stdout.readline().strip()
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/", url), url
        with urllib.request.urlopen(url, timeout=10) as resp:
            served = resp.read().decode("utf-8")
        assert served == (tmp_path / "p.html").read_text(encoding="utf-8")
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    lines = err.strip().splitlines()
    assert proc.returncode == status and lines[0].startswith("serving p.html at http://127.0.0.1:"), err
    assert lines[1:] == tail, err


def _serving(html: str = "<!DOCTYPE html><title>x</title>"):
    """A page served in a thread: (url, server, thread); ``server.shutdown()`` ends it."""
    server = PageServer(html)
    thread = threading.Thread(target=server.serve_until)
    thread.start()
    return server.url, server, thread


def _status(url: str, host: str | None) -> int:
    """The status of GET ``url`` sent with the ``Host`` header ``host`` (None: no Host header)."""
    import http.client
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=5)
    try:
        conn.putrequest("GET", "/", skip_host=True)
        if host is not None:
            conn.putheader("Host", host)
        conn.endheaders()
        return conn.getresponse().status
    finally:
        conn.close()


def test_serve_answers_only_requests_addressed_to_localhost():
    url, server, thread = _serving()
    port = int(url.rsplit(":", 1)[1].strip("/"))
    try:
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}", f"[::1]:{port}"):
            assert _status(url, host) == 200, host
        # a page of another site whose name was rebound to 127.0.0.1 sends its own name
        for host in (f"attacker.example:{port}", "attacker.example", "127.0.0.1", f"127.0.0.1:{port + 1}",
                     f"localhost.attacker.example:{port}", None):
            assert _status(url, host) == 421, host
    finally:
        server.shutdown()
        thread.join(5)
        server.__exit__()


def test_serve_on_a_port_in_use_is_one_line_and_writes_no_page(tmp_path, shared_dir, model, model_path, capsys):
    import socket

    src = write_result(shared_dir, model, tmp_path)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        rc, err = _run(["view", str(src), "--serve", "--port", str(port), "-o", str(tmp_path / "p.html"),
                        "--model", str(model_path)], capsys)
    assert rc == 2 and err == f"candidefit: error: --port {port} is in use: give another one, or 0 for a free one\n"
    assert not (tmp_path / "p.html").exists()


@pytest.mark.parametrize("text", ["<!--", "<!-- </script> & >", "a\u2028b\u2029c"])
def test_names_with_html_or_line_separators_stay_json(tmp_path, shared_dir, model, text):
    doc, _ = einstein_face(shared_dir, model)
    doc["image"] = f"photo{text}.jpg"
    path = tmp_path / f"einstein{text.replace('/', '_')}.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    html = render_page(load_scene(path, model), model)
    script = re.search(r'<script type="application/json" id="candidefit-data">(.*?)</script>', html, re.S).group(1)
    assert not re.search(r"[<>&\u2028\u2029]", script)   # nothing the HTML parser or old JS engines read
    data = json.loads(script)                          # and still JSON (JSON.parse reads what json.loads reads)
    assert data["title"] == path.name and data["notes"] == [f"the photo photo{text}.jpg was not found"]


def test_library_errors_name_the_file(tmp_path, model):
    path = tmp_path / "a.json"
    path.write_text("[]", encoding="utf-8")
    with pytest.raises(InputError) as exc:
        load_scene(path, model)
    assert exc.value.path == str(path) and "not a candidefit result" in exc.value.message


def test_a_background_that_cannot_be_read_is_named(tmp_path, shared_dir, model, model_path, capsys):
    src = write_result(shared_dir, model, tmp_path)
    missing = tmp_path / "missing.jpg"
    rc, err = _run(["view", str(src), "--background", str(missing), "--model", str(model_path)], capsys)
    assert rc == 2 and err.count("\n") == 1 and err.startswith(f"candidefit: error: {missing}: ")


def test_a_track_shows_the_first_frame_of_the_video_its_manifest_names(tmp_path, shared_dir, model, einstein):
    cv2 = pytest.importorskip("cv2", reason="reading the video needs OpenCV")
    from videos import write_video

    photo = cv2.imread(str(shared_dir / "images" / "einstein.jpg"))[:, :816]  # Motion-JPEG: an even width
    frames = [photo, cv2.flip(photo, 1), photo]  # the first frame is the photo itself
    video = write_video(frames, tmp_path / "clip.avi")
    table = write_track(einstein[1], model, tmp_path, n=3)
    (tmp_path / "clip_track.json").write_text(json.dumps({"video": video.name}), encoding="utf-8")
    scene = load_scene(table, model)
    assert scene.notes == () and scene.image_size == (816, 1024)
    bg = scene.background
    assert (bg.width, bg.height) == (round(816 * bg.scale), round(1024 * bg.scale))
    shown = cv2.imdecode(np.frombuffer(bg.jpeg, np.uint8), cv2.IMREAD_GRAYSCALE).astype(float)
    first = cv2.resize(cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY), (bg.width, bg.height)).astype(float)
    mirrored = first[:, ::-1]
    assert np.abs(shown - first).mean() < 0.5 * np.abs(shown - mirrored).mean()   # frame 0, not frame 1
    # the principal point is the video's centre: frame 0 is the fit's pose camera (fitted in the
    # 817-pixel-wide photo, centre 0.5 px to the right), in the JPEG's pixels
    v = model.deform(einstein[1].result.parameters.s, einstein[1].result.parameters.a)
    expected = (einstein[1].result.pose.camera.project(v) - [0.5, 0.0]) * bg.scale
    np.testing.assert_allclose(_project(page_data(scene, model)["frames"][0]["P"], v), expected, atol=1e-3)


def test_a_track_says_what_it_does_not_use_and_a_background_of_another_size(tmp_path, shared_dir, model, einstein,
                                                                             model_path, capsys):
    """A track with ``--face 2``: a warning (a track has one face); over a ``--background`` of another size
    than the track's video: the fit's size-mismatch warning; its own video: no warning."""
    cv2 = pytest.importorskip("cv2", reason="reading the video needs OpenCV")
    from videos import write_video

    photo = cv2.imread(str(shared_dir / "images" / "einstein.jpg"))[:, :816]  # Motion-JPEG: an even width
    video = write_video([photo, photo], tmp_path / "clip.avi")
    table = write_track(einstein[1], model, tmp_path, n=2)
    (tmp_path / "clip_track.json").write_text(json.dumps({"video": video.name}), encoding="utf-8")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), photo[:500, :400])
    assert load_scene(table, model, face=2).notes == (
        "face 2 asked for, but a track has one face per frame: the tracked face is shown",)
    assert load_scene(table, model, background=video).notes == ()
    rc, err = _run(["view", str(table), "--background", str(small), "-o", str(tmp_path / "p.html"), "--model",
                    str(model_path)], capsys)
    assert rc == 0 and err.splitlines() == [
        f"candidefit: warning: {table}: the background is 400x500 pixels, the track's video 816x1024: the mesh does "
        "not line up with it"]


def _edit_rows(path: Path, edit) -> Path:
    """Rewrite the CSV at ``path`` with ``edit(rows)`` applied to its rows (header first)."""
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    edit(rows)
    with path.open("w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows(rows)
    return path


def _warnings(err: str) -> list[str]:
    return [line for line in err.splitlines() if "no manifest" not in line]


def test_ragged_or_non_numeric_rows_are_one_warning_with_the_first_line(tmp_path, model, model_path, einstein,
                                                                         capsys):
    path = write_track(einstein[1], model, tmp_path, n=6)

    def spoil(rows):
        yaw, jaw = rows[0].index("yaw_deg"), rows[0].index("animation:AUV11 Jaw drop (AU26/27)")
        rows[3] = rows[3][:5]             # line 4: ragged (cut short, before its pose)
        rows[5][yaw] = "twelve"           # line 6: not a number
        rows[6][jaw] = ""                 # line 7: a face without one of its units

    _edit_rows(path, spoil)
    rc, err = _run(["view", str(path), "--model", str(model_path)], capsys)
    assert rc == 0 and _warnings(err) == [
        f"candidefit: warning: {path}: 3 of 6 rows are ragged or hold values that are not numbers (the first: "
        "line 4); shown as far as they can be read (no pose: no mesh over the video)"]
    frames = load_scene(path, model).frames
    assert frames[2].projection is None and frames[4].projection is None and frames[1].projection is not None


def test_a_track_without_any_posed_face_is_a_warning(tmp_path, model, model_path, capsys):
    from candidefit.io.tables import write_table
    from candidefit.photo.rows import frame_row, table_columns

    path = tmp_path / "empty_track.csv"
    write_table([frame_row(model, k, k / 10, None) for k in range(3)], table_columns(model), path)
    rc, err = _run(["view", str(path), "--model", str(model_path)], capsys)
    assert rc == 0 and _warnings(err) == [
        f"candidefit: warning: {path}: none of the 3 rows has a face with a head pose: no mesh over the video"]


def test_a_result_of_nan_units_is_a_warning(tmp_path, shared_dir, model, model_path, capsys):
    def nan_units(face):
        for key in ("shape", "animation"):
            face[key] = dict.fromkeys(face[key], float("nan"))

    path = _bad_result(tmp_path, shared_dir, model, nan_units)
    rc, err = _run(["view", str(path), "--model", str(model_path)], capsys)
    assert rc == 0 and err == (f"candidefit: warning: {path}: the result is not finite (a failed fit): 79 of its 79 "
                               "unit values are NaN or infinite, shown as 0 (the mean face), and no mesh over the "
                               "photo\n")


def test_the_parquet_table_beside_the_csv_gives_the_same_frames(tmp_path, model, model_path, einstein, capsys):
    pytest.importorskip("pyarrow", reason="the Parquet table needs pyarrow")
    csv_path = write_track(einstein[1], model, tmp_path, n=4)  # write_table writes the Parquet beside it
    parquet = csv_path.with_suffix(".parquet")
    assert parquet.is_file()
    frames = page_data(load_scene(parquet, model), model)["frames"]
    assert frames == page_data(load_scene(csv_path, model), model)["frames"] and len(frames) == 4
    rc, err = _run(["view", str(parquet), "--model", str(model_path)], capsys)
    assert rc == 0 and (tmp_path / "clip_track.html").is_file()
    bad = tmp_path / "bad_track.parquet"
    bad.write_bytes(b"PAR1 not really")
    rc, err = _run(["view", str(bad), "--model", str(model_path)], capsys)
    assert rc == 2 and err.count("\n") == 1 and err.startswith(f"candidefit: error: {bad}: not a Parquet table")


def test_a_parquet_table_without_pyarrow_names_the_extra(tmp_path, model, model_path, monkeypatch, capsys):
    table = tmp_path / "clip_track.parquet"
    table.write_bytes(b"PAR1")
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    rc, err = _run(["view", str(table), "--model", str(model_path)], capsys)
    assert rc == 2 and err == (f"candidefit: error: {table}: reading a Parquet track table needs pyarrow: pip install "
                               "'candidefit[parquet]' (or view the NAME_track.csv beside it)\n")


def _tint_of(jpeg: bytes) -> int:
    """Which of ``TINTS_BGR`` an embedded JPEG carries (its mean colour's nearest tint)."""
    import cv2

    mean = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).reshape(-1, 3).mean(axis=0)
    return int(np.argmin([np.abs(mean - (0.5 * mean.mean() + 0.5 * np.array(t))).sum() for t in TINTS_BGR]))


def test_each_track_frame_holds_its_own_video_frame(tmp_path, shared_dir, model, einstein):
    pytest.importorskip("cv2", reason="the video needs OpenCV")
    video = tinted_clip(shared_dir, tmp_path, 4)
    table = write_track(einstein[1], model, tmp_path, n=4)
    (tmp_path / "clip_track.json").write_text(json.dumps({"video": video.name}), encoding="utf-8")
    scene = load_scene(table, model)
    images = scene.frame_images
    assert scene.notes == () and images.video_frames == (0, 1, 2, 3) and images.stride == 1
    assert [f.image for f in scene.frames] == [0, 1, 2, 3]
    assert [_tint_of(j) for j in images.jpegs] == [0, 1, 2, 3]           # frame k's image is video frame k
    assert max(images.first.width, images.first.height) <= 640 and scene.image_size == (816, 1024)
    data = page_data(scene, model)
    assert [f["image"] for f in data["frames"]] == [0, 1, 2, 3]
    assert [i["frame"] for i in data["frame_images"]] == [0, 1, 2, 3]


def test_a_long_track_embeds_every_kth_frame_and_says_so(tmp_path, shared_dir, model, einstein, monkeypatch):
    from candidefit.view import frames

    monkeypatch.setattr(frames, "MAX_TRACK_IMAGES", 2)
    pytest.importorskip("cv2", reason="the video needs OpenCV")
    video = tinted_clip(shared_dir, tmp_path, 5)
    table = write_track(einstein[1], model, tmp_path, n=5)
    scene = load_scene(table, model, background=video)
    assert scene.frame_images.video_frames == (0, 3) and scene.frame_images.stride == 3
    assert [f.image for f in scene.frames] == [0, 0, 0, 1, 1]             # the nearest earlier one
    assert [_tint_of(j) for j in scene.frame_images.jpegs] == [0, 3]
    assert scene.notes == ("one video frame in 3 is embedded (at most 2 per page): the other frames show the "
                           "nearest earlier one under their mesh",)


def test_the_image_bytes_of_a_track_are_bounded(tmp_path, shared_dir, model, einstein, monkeypatch):
    from candidefit.view import frames

    monkeypatch.setattr(frames, "MAX_TRACK_IMAGE_BYTES", 1)   # the first image is over it already
    pytest.importorskip("cv2", reason="the video needs OpenCV")
    video = tinted_clip(shared_dir, tmp_path, 3)
    table = write_track(einstein[1], model, tmp_path, n=3)
    scene = load_scene(table, model, background=video)
    assert scene.frame_images.video_frames == (0,) and [f.image for f in scene.frames] == [0, 0, 0]
    assert scene.notes == ("the frames after video frame 0 keep its image (the page holds at most 0 MiB of "
                           "images)",)


def test_a_result_of_nan_errors_but_finite_units_says_only_what_is_missing(tmp_path, shared_dir, model, model_path,
                                                                          capsys):
    path = _bad_result(tmp_path, shared_dir, model, lambda f: f.update(mse_px2=float("nan")))
    rc, err = _run(["view", str(path), "--model", str(model_path)], capsys)
    assert rc == 0 and err == (f"candidefit: warning: {path}: the result is not finite (a failed fit): no mesh over "
                               "the photo\n")
