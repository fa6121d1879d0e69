"""Tests of candidefit.photo.imaging: image/video reading and writing, overlays, mesh edges."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

cv2 = pytest.importorskip("cv2")

from candidefit.errors import InputError  # noqa: E402
from candidefit.photo.imaging import (  # noqa: E402
    VideoOverlayWriter,
    draw_overlay,
    iter_video_frames,
    line_thickness,
    mesh_edges,
    read_image,
    write_image,
)

# --------------------------------------------------------------------------- read_image


def test_read_image_real_photos(shared_dir):
    img = read_image(shared_dir / "images" / "einstein.jpg")
    assert img.shape == (1024, 817, 3) and img.dtype == np.uint8
    png = read_image(shared_dir / "images" / "image_0010.png")
    assert png.shape == (1024, 1280, 3)
    assert np.array_equal(png, cv2.imread(str(shared_dir / "images" / "image_0010.png")))


def _transparent_png(path, image, alpha):
    """``image`` written as a BGRA PNG with every alpha value ``alpha``."""
    bgra = np.dstack([image, np.full(image.shape[:2], alpha, np.uint8)])
    assert cv2.imwrite(str(path), bgra)
    return path


@pytest.mark.parametrize("alpha", [0, 3])
def test_read_image_warns_of_a_transparent_png_and_reads_its_colours(shared_dir, tmp_path, alpha):
    img = read_image(shared_dir / "images" / "obama.jpg")[:200, :240]
    path = _transparent_png(tmp_path / "clear.png", img, alpha)
    with pytest.warns(UserWarning) as caught:
        back = read_image(path)
    assert np.array_equal(back, img)  # the colour channels, as before
    assert [str(w.message) for w in caught] == [
        f"{path}: the image is transparent (0.0% of its pixels at least half opaque): a viewer shows (almost) "
        "nothing, but its colour channels are fitted"]


def test_read_image_does_not_warn_of_opaque_or_partly_transparent_images(shared_dir, tmp_path):
    img = read_image(shared_dir / "images" / "obama.jpg")[:200, :240]
    half = np.dstack([img, np.zeros(img.shape[:2], np.uint8)])
    half[:, :120, 3] = 255  # half the picture visible
    cv2.imwrite(str(tmp_path / "half.png"), half)
    _transparent_png(tmp_path / "opaque.png", img, 255)
    cv2.imwrite(str(tmp_path / "rgb.png"), img)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in ("half.png", "opaque.png", "rgb.png"):
            assert np.array_equal(read_image(tmp_path / name), img)
        read_image(shared_dir / "images" / "einstein.jpg")


def _raises_naming(path, func=read_image):
    with pytest.raises(InputError) as info:
        func(path)
    assert info.value.path == str(path)
    assert str(path) in str(info.value)
    return info.value


def test_read_image_missing_file(tmp_path):
    err = _raises_naming(tmp_path / "nope.jpg")
    assert err.message == "image file not found"


def test_read_image_text_file(tmp_path):
    p = tmp_path / "notes.jpg"
    p.write_text("this is not a picture\n")
    _raises_naming(p)


def test_read_image_empty_file_and_folder(tmp_path):
    p = tmp_path / "empty.png"
    p.write_bytes(b"")
    assert str(_raises_naming(p)) == f"{p}: is empty (0 bytes)"  # as a 0-byte video
    _raises_naming(tmp_path)


@pytest.mark.parametrize("fraction", [0.5, 0.9, 0.999])
def test_read_image_truncated_jpeg(shared_dir, tmp_path, fraction):
    data = (shared_dir / "images" / "einstein.jpg").read_bytes()
    p = tmp_path / "cut.jpg"
    p.write_bytes(data[: int(len(data) * fraction)])
    err = _raises_naming(p)
    assert "truncated" in err.message


def test_read_image_truncated_png(shared_dir, tmp_path):
    data = (shared_dir / "images" / "image_0010.png").read_bytes()
    p = tmp_path / "cut.png"
    p.write_bytes(data[: len(data) // 2])
    _raises_naming(p)


def test_read_image_accepts_jpeg_with_trailing_bytes_and_progressive(shared_dir, tmp_path):
    src = read_image(shared_dir / "images" / "obama.jpg")
    p = tmp_path / "trail.jpg"
    p.write_bytes((shared_dir / "images" / "obama.jpg").read_bytes() + b"\x00" * 100)
    assert np.array_equal(read_image(p), src)
    for params in ([cv2.IMWRITE_JPEG_PROGRESSIVE, 1], [cv2.IMWRITE_JPEG_RST_INTERVAL, 4]):
        ok, buf = cv2.imencode(".jpg", src, params)
        assert ok
        p2 = tmp_path / "variant.jpg"
        p2.write_bytes(buf.tobytes())
        assert np.array_equal(read_image(p2), cv2.imdecode(buf, cv2.IMREAD_COLOR))


# --------------------------------------------------------------------------- write_image


def test_write_image_roundtrip_png(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(31, 47, 3), dtype=np.uint8)
    out = write_image(tmp_path / "sub" / "a.png", img)
    assert out == tmp_path / "sub" / "a.png"
    assert np.array_equal(read_image(out), img)
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["a.png"]  # no temporary left


def test_write_image_unwritable_folder_names_the_file(tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    target = blocker / "out.png"  # parent is a file: cannot be created (even as root)
    with pytest.raises(InputError) as info:
        write_image(target, np.zeros((4, 4, 3), np.uint8))
    assert info.value.path == str(target)  # the one wording of util.atomic.cannot_write
    assert str(info.value).startswith(f"{target}: cannot write: ")


def test_write_image_bad_suffix_and_array(tmp_path):
    with pytest.raises(InputError) as info:
        write_image(tmp_path / "a.xyz", np.zeros((4, 4, 3), np.uint8))
    assert info.value.path == str(tmp_path / "a.xyz")
    with pytest.raises(InputError):
        write_image(tmp_path / "a.png", np.zeros((4, 4, 3), np.float64))
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- mesh_edges


def test_mesh_edges_two_triangles():
    e = mesh_edges(np.array([[0, 1, 2], [2, 1, 3]]))
    assert e.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]


def test_mesh_edges_candide(model):
    e = mesh_edges(model.triangles)
    tri = np.sort(model.triangles, axis=1)
    all_pairs = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [0, 2]]])
    _, counts = np.unique(all_pairs, axis=0, return_counts=True)
    assert counts.max() <= 2  # a manifold mesh: each edge in one or two triangles
    boundary = int((counts == 1).sum())
    assert len(e) == (3 * len(model.triangles) + boundary) // 2
    assert len(np.unique(e, axis=0)) == len(e) and np.all(e[:, 0] < e[:, 1])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.integers(0, 12)] * 3), min_size=1, max_size=30))
def test_mesh_edges_property(tris):
    tri = np.array(tris)
    e = mesh_edges(tri)
    edge_set = {tuple(x) for x in e.tolist()}
    assert len(edge_set) == len(e)  # unique
    expected = {tuple(sorted((int(t[i]), int(t[j])))) for t in tri for i, j in ((0, 1), (1, 2), (2, 0)) if t[i] != t[j]}
    assert edge_set == expected


def test_mesh_edges_rejects_bad_shape():
    with pytest.raises(InputError):
        mesh_edges(np.array([[0, 1], [1, 2]]))


# --------------------------------------------------------------------------- draw_overlay


def test_draw_overlay_changes_only_drawn_pixels():
    img = np.full((200, 300, 3), 40, np.uint8)
    before = img.copy()
    mesh = np.array([[50.0, 50.0], [150.0, 50.0], [100.0, 120.0]])
    edges = mesh_edges(np.array([[0, 1, 2]]))
    lm = np.array([[60.0, 160.0], [np.nan, np.nan]])
    pj = np.array([[80.0, 170.0], [10.0, 10.0]])
    out = draw_overlay(img, mesh, edges, landmarks=lm, projected_landmarks=pj)
    assert np.array_equal(img, before)  # input untouched
    assert out.shape == img.shape and out.dtype == np.uint8
    assert not np.array_equal(out[50, 100], img[50, 100])  # on edge 0-1
    assert not np.array_equal(out[85, 75], img[85, 75])  # on edge 0-2 (midpoint)
    assert not np.array_equal(out[160, 60], img[160, 60])  # landmark dot
    assert not np.array_equal(out[170, 80], img[170, 80])  # projected cross centre
    assert not np.array_equal(out[165, 70], img[165, 70])  # residual line midpoint
    assert not np.array_equal(out[10, 10], img[10, 10])  # projected point of a missing landmark
    for y, x in [(190, 290), (100, 250), (5, 200), (90, 100), (150, 20)]:  # far from everything
        assert np.array_equal(out[y, x], img[y, x])
    changed = np.any(out != img, axis=2)
    ys, xs = np.nonzero(changed)
    assert xs.min() >= 2 and xs.max() <= 160 and ys.min() >= 2 and ys.max() <= 180


def test_draw_overlay_line_width_scales_with_image():
    assert line_thickness((480, 640)) == 1
    assert line_thickness((2160, 3840)) == 6
    mesh = np.array([[0.1, 0.5], [0.9, 0.5]])
    widths = []
    for size in (400, 4000):
        img = np.zeros((size, size, 3), np.uint8)
        out = draw_overlay(img, mesh * size, np.array([[0, 1]]))
        widths.append(int((out[:, size // 2, 0] > 0).sum()))
    assert widths[1] >= 3 * widths[0]


def test_draw_overlay_grey_input_and_errors():
    grey = np.zeros((50, 60), np.uint8)
    out = draw_overlay(grey, np.array([[5.0, 5.0], [50.0, 40.0]]), np.array([[0, 1]]))
    assert out.shape == (50, 60, 3)
    with pytest.raises(InputError):
        draw_overlay(grey, np.array([[5.0, 5.0]]), np.array([[0, 1]]))  # edge beyond the points
    with pytest.raises(InputError):
        draw_overlay(grey, np.array([[np.nan, 5.0], [1.0, 1.0]]), np.array([[0, 1]]))
    with pytest.raises(InputError):
        draw_overlay(grey, np.zeros((2, 2)), np.array([[0, 1]]), landmarks=np.zeros((3, 2)),
                     projected_landmarks=np.zeros((2, 2)))


# --------------------------------------------------------------------------- video


def _synthetic_frames(n, w=64, h=48):
    frames = np.zeros((n, h, w, 3), np.uint8)
    frames[:] = (np.arange(n) * (200 // max(n - 1, 1)))[:, None, None, None]
    return frames


@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
def test_video_roundtrip(tmp_path, suffix):
    path = tmp_path / f"clip{suffix}"
    frames = _synthetic_frames(7)
    with VideoOverlayWriter(path, fps=10.0) as w:
        for f in frames:
            w.write(f)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # renamed, no temporary left
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = list(iter_video_frames(path))
    assert [i for i, _, _ in got] == list(range(7))
    assert np.allclose([t for _, t, _ in got], np.arange(7) / 10.0, atol=1e-6)
    assert all(f.shape == (48, 64, 3) for _, _, f in got)
    means = np.array([f.mean() for _, _, f in got])
    assert np.all(np.abs(means - frames.reshape(7, -1).mean(axis=1)) < 8)  # lossy but faithful


@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
def test_video_frames_from_a_start_frame_are_those_read_from_the_beginning(tmp_path, suffix, monkeypatch):
    """``iter_video_frames(path, start)``: the same indices, times and pixels as reading from frame
    0 (sought; and frame by frame where the capture cannot seek); past the end one error naming
    the frame; a negative start names ``start``."""
    import cv2

    path = tmp_path / f"clip{suffix}"
    with VideoOverlayWriter(path, fps=10.0) as w:
        for f in _synthetic_frames(30):
            w.write(f)
    every = [(i, t, f.copy()) for i, t, f in iter_video_frames(path)]
    assert len(every) == 30

    def check(start):
        got = list(iter_video_frames(path, start))
        assert [(i, t) for i, t, _ in got] == [(i, t) for i, t, _ in every[start:]]
        assert all(np.array_equal(f, g) for (_, _, f), (_, _, g) in zip(got, every[start:], strict=True))

    for start in (1, 13, 29):
        check(start)
    monkeypatch.setattr(cv2.VideoCapture, "set", lambda self, prop, value: False)  # a capture that cannot seek
    check(17)
    with pytest.raises(InputError, match="no decodable frame at frame 30 or after it") as exc:
        iter_video_frames(path, 30)
    assert exc.value.path == str(path)
    with pytest.raises(InputError, match="start must be a frame index >= 0, got -1"):
        iter_video_frames(path, -1)


def test_video_writer_failure_leaves_no_file(tmp_path):
    path = tmp_path / "clip.mp4"
    with pytest.raises(RuntimeError):
        with VideoOverlayWriter(path, fps=5) as w:
            w.write(_synthetic_frames(1)[0])
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError):  # no frame at all
        with VideoOverlayWriter(path, fps=5):
            pass
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError):  # size change
        with VideoOverlayWriter(path, fps=5) as w:
            w.write(np.zeros((48, 64, 3), np.uint8))
            w.write(np.zeros((40, 64, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_video_writer_bad_options(tmp_path):
    with pytest.raises(InputError):
        VideoOverlayWriter(tmp_path / "a.xyz", fps=5)
    with pytest.raises(InputError):
        VideoOverlayWriter(tmp_path / "a.mp4", fps=0)
    with pytest.raises(InputError):
        VideoOverlayWriter(tmp_path / "a.mp4", fps=5, fourcc="h264x")


def test_corrupt_video_raises(tmp_path):
    p = tmp_path / "random.mp4"
    p.write_bytes(np.random.default_rng(1).bytes(20000))
    _raises_naming(p, iter_video_frames)


def test_missing_and_empty_video_raise(tmp_path):
    _raises_naming(tmp_path / "none.mp4", iter_video_frames)
    p = tmp_path / "empty.avi"
    p.write_bytes(b"")
    assert str(_raises_naming(p, iter_video_frames)) == f"{p}: is empty (0 bytes)"  # as a 0-byte image


def test_truncated_video_warns(tmp_path):
    path = tmp_path / "clip.avi"
    rng = np.random.default_rng(0)
    with VideoOverlayWriter(path, fps=10.0) as w:
        for _ in range(20):
            w.write(rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8))
    cut = tmp_path / "cut.avi"
    data = path.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])  # MJPG frames in AVI: the header survives
    with pytest.warns(UserWarning, match="truncated"):
        n = sum(1 for _ in iter_video_frames(cut))
    assert 5 <= n < 20


def test_truncated_mp4_raises(tmp_path):
    path = tmp_path / "clip.mp4"
    with VideoOverlayWriter(path, fps=10.0) as w:
        for f in _synthetic_frames(10):
            w.write(f)
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(path.read_bytes()[:-200])  # the moov index is written last
    _raises_naming(cut, iter_video_frames)


def test_video_times_count_from_the_first_frame(tmp_path):
    """A video whose first frame is presented at 2.0 s (PyAV, as ``track``'s overlay writer): the
    times are seconds since frame 0 (docs/formats.md: 0.0, 0.1, ...), not presentation times."""
    av = pytest.importorskip("av")
    from fractions import Fraction

    path = tmp_path / "offset.mp4"
    with av.open(str(path), "w") as out:
        stream = out.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        stream.time_base = Fraction(1, 10)
        for k, f in enumerate(_synthetic_frames(5)):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(f[..., ::-1]), format="rgb24")
            frame.pts, frame.time_base = 20 + k, Fraction(1, 10)  # 2.0 s, 2.1 s, ...
            out.mux(stream.encode(frame))
        out.mux(stream.encode())
    with av.open(str(path)) as src:
        assert float(next(src.decode(video=0)).time) == pytest.approx(2.0)  # the file's presentation time
    got = [t for _, t, _ in iter_video_frames(path)]
    assert got == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4], abs=1e-3)
