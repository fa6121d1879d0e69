"""The viewer page in a real browser: Debian's headless Chromium driven by Playwright
(``pip install -e '.[browser]'``, ``apt-get install chromium``; Playwright's own browser download
is not used). The page loads in under 2 s without console errors, its screenshot shows the mesh
inside the face box, the jaw-drop slider (AUV11) changes the mouth region and nothing above it,
the frame slider of a track turns the head by the table's roll and shows each frame's own video
frame under its mesh, and ``track``'s overlay video (H.264) plays.

Skips with the reason when Playwright, Chromium, OpenCV or Pillow is missing (the core-only
environment), unless ``CANDIDEFIT_REQUIRE_BROWSER=1`` (set by .ci/run for the full environment),
which makes a missing piece a failure. ``CANDIDEFIT_CHROMIUM`` names another Chromium executable."""

from __future__ import annotations

import importlib
import io
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

#: Set by .ci/run for the full environment: a missing piece then fails the test instead of skipping it.
REQUIRED = os.environ.get("CANDIDEFIT_REQUIRE_BROWSER") == "1"


def _need(module: str, reason: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        if REQUIRED:
            raise
        pytest.skip(reason, allow_module_level=True)


sync_api = _need("playwright.sync_api", "needs Playwright: pip install -e '.[browser]'")
_need("cv2", "the photo under the mesh needs OpenCV")
Image = _need("PIL.Image", "reading the screenshots needs Pillow")
CHROMIUM = os.environ.get("CANDIDEFIT_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None and not REQUIRED:
    pytest.skip("no Chromium installed (apt-get install chromium)", allow_module_level=True)

from candidefit.cli.app import main  # noqa: E402
from candidefit.view.page import MESH_COLOR  # noqa: E402
from view_inputs import EINSTEIN_SIZE, ROLL_STEP_DEG, TINTS_BGR, einstein_face, tinted_clip, write_track  # noqa: E402

#: Most seconds from navigation to the first drawn frame.
MAX_LOAD_S = 2.0


@pytest.fixture(scope="module")
def browser():
    assert CHROMIUM is not None, "no Chromium installed (apt-get install chromium)"
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def einstein(shared_dir, model):
    """The landmark fit of einstein.pts with its photo: (JSON object, FaceFit)."""
    return einstein_face(shared_dir, model, with_image=True)


class OpenPage:
    """A viewer page opened in a new tab: its console errors and load time."""

    def __init__(self, browser, path: Path):
        self.page = browser.new_page(viewport={"width": 1400, "height": 900}, device_scale_factor=1)
        self.errors: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        t0 = time.perf_counter()
        self.page.goto(path.as_uri())
        self.page.wait_for_selector("body[data-ready='1']", timeout=10_000)
        self.load_s = time.perf_counter() - t0

    def canvas(self, name: str) -> np.ndarray:
        """The canvas ``#name`` as shown (RGB, its 1-pixel border cut off)."""
        png = self.page.locator(f"#{name}").screenshot()
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)[1:-1, 1:-1]

    def to_canvas(self, xy: np.ndarray) -> np.ndarray:
        """Image pixels of the photo → pixels of the photo canvas (the page's zoom and offset)."""
        el = self.page.locator("#photo-view")
        scale = float(el.get_attribute("data-scale"))
        offset = np.array([float(el.get_attribute("data-offset-x")), float(el.get_attribute("data-offset-y"))])
        shown = self.page.evaluate("window.candidefitView.data.image.width")
        return offset + scale * (shown / EINSTEIN_SIZE[0]) * np.asarray(xy, dtype=float)


def _mesh_pixels(rgb: np.ndarray) -> np.ndarray:
    """Pixels of about the mesh's line colour."""
    return np.abs(rgb - np.array(MESH_COLOR)).sum(axis=-1) < 90


def _write_page(tmp: Path, source: Path, model_path: Path, *extra: str) -> Path:
    out = tmp / (source.stem + ".html")
    assert main(["view", str(source), "-o", str(out), "--model", str(model_path), *extra]) == 0
    return out


@pytest.fixture(scope="module")
def photo_page(browser, einstein, tmp_path_factory, model_path):
    tmp = tmp_path_factory.mktemp("view")
    src = tmp / "einstein <!--x.json"   # '<!--' in the embedded title: still JSON (\\u003c)
    src.write_text(json.dumps(einstein[0]), encoding="utf-8")
    opened = OpenPage(browser, _write_page(tmp, src, model_path))
    yield opened
    opened.page.close()


def test_the_photo_page_loads_fast_without_errors_and_shows_the_mesh_in_the_face_box(photo_page, einstein):
    assert photo_page.errors == []
    assert photo_page.load_s < MAX_LOAD_S
    rgb = photo_page.canvas("photo-view")
    mesh = _mesh_pixels(rgb)
    (x0, y0), (x1, y1) = np.round(photo_page.to_canvas(np.reshape(einstein[1].box, (2, 2)))).astype(int)
    inside = np.zeros_like(mesh)
    inside[max(y0, 0):y1, max(x0, 0):x1] = True
    assert mesh[inside].mean() > 0.10                    # the wireframe covers the face box
    # the mesh reaches past the landmarks' box (forehead) only a little; nothing far from it
    far = np.ones_like(mesh)
    h, w = y1 - y0, x1 - x0
    far[max(y0 - h, 0):y1 + h // 4, max(x0 - w // 4, 0):x1 + w // 4] = False
    assert mesh[far].sum() == 0
    assert _mesh_pixels(photo_page.canvas("mesh-view")).mean() > 0.01   # and the mesh alone


def test_the_units_the_landmarks_leave_undetermined_are_marked(photo_page, einstein):
    """ibug68 cannot tell "Eyebrows vertical position" (SU1) from the brow FAPs: its slider says so."""
    assert "SU1" in einstein[1].result.parameters.undetermined  # Eyebrows vertical position
    label = photo_page.page.locator("label[for=unit-s-SU1]")
    assert "not determined" in label.text_content() and "undetermined" in label.get_attribute("class")
    assert "not determined" not in photo_page.page.locator("label[for=unit-a-AUV11]").text_content()


def test_the_jaw_drop_slider_changes_the_mouth_region_only(photo_page, einstein, model):
    page, face = photo_page.page, einstein[1]
    before = photo_page.canvas("photo-view")
    slider = page.locator("#unit-a-AUV11")
    top = float(slider.get_attribute("max"))
    slider.focus()
    page.keyboard.press("End")                            # the user's way to the slider's end
    assert page.locator("#unit-a-AUV11 + output").text_content() == f"{top:.2f}"
    after = photo_page.canvas("photo-view")
    changed = np.abs(after - before).sum(axis=-1) > 0
    # the triangles that touch a vertex AUV11 moves, before and after: the mouth and jaw
    jaw = model.animation_unit_index("AUV11")
    moved = np.flatnonzero(np.abs(model.A[:, jaw].reshape(-1, 3)).sum(axis=1))
    tris = model.triangles[np.isin(model.triangles, moved).any(axis=1)]
    a = np.array(face.result.parameters.a, dtype=float)
    a_top = a.copy()
    a_top[jaw] = top
    cam = face.result.camera
    pts = np.vstack([cam.project(model.deform(face.result.parameters.s, x))[np.unique(tris)] for x in (a, a_top)])
    (x0, y0), (x1, y1) = photo_page.to_canvas(np.array([pts.min(axis=0), pts.max(axis=0)]))
    region = np.zeros_like(changed)
    region[max(int(y0) - 3, 0):int(y1) + 4, max(int(x0) - 3, 0):int(x1) + 4] = True
    assert changed[region].sum() > 300                    # the mouth visibly moved
    assert changed[~region].sum() == 0                    # and nothing else did
    page.locator("#reset").click()
    np.testing.assert_array_equal(photo_page.canvas("photo-view"), before)


def test_the_frame_slider_drives_the_pose_and_units(browser, einstein, tmp_path, model, model_path, shared_dir):
    src = write_track(einstein[1], model, tmp_path, n=6)
    opened = OpenPage(browser, _write_page(tmp_path, src, model_path,
                                           "--background", str(shared_dir / "images" / "einstein.jpg")))
    page = opened.page
    try:
        assert opened.errors == [] and opened.load_s < MAX_LOAD_S
        roll0 = einstein[1].result.pose.to_dict()["roll"]

        def shown_roll() -> float:
            return float(page.locator("#info-pose").text_content().split("/")[2].split()[0])

        assert shown_roll() == pytest.approx(roll0, abs=0.06)
        alone, photo = opened.canvas("mesh-view"), opened.canvas("photo-view")
        jaw0 = float(page.locator("#unit-a-AUV11").input_value())
        page.locator("#frame-slider").focus()
        page.keyboard.press("ArrowRight")                 # frame 1
        assert page.locator("#info-label").text_content() == "frame 1"
        assert shown_roll() == pytest.approx(roll0 + ROLL_STEP_DEG, abs=0.06)
        assert float(page.locator("#unit-a-AUV11").input_value()) == pytest.approx(jaw0 + 0.1, abs=0.011)
        assert (np.abs(opened.canvas("mesh-view") - alone).sum(axis=-1) > 0).sum() > 500   # the head turned
        assert (np.abs(opened.canvas("photo-view") - photo).sum(axis=-1) > 0).sum() > 500
        page.locator("#play").click()                     # plays to the last frame (0.1 s apart)
        page.wait_for_function("window.candidefitView.state.frame === 5 && !window.candidefitView.state.playing",
                               timeout=5_000)
        assert shown_roll() == pytest.approx(roll0 + 5 * ROLL_STEP_DEG, abs=0.06)
        assert opened.errors == []
    finally:
        page.close()


def test_each_frame_of_a_track_shows_its_own_video_frame(browser, einstein, tmp_path, model, model_path, shared_dir):
    n = 4
    video = tinted_clip(shared_dir, tmp_path, n)
    src = write_track(einstein[1], model, tmp_path, n=n)
    (tmp_path / "clip_track.json").write_text(json.dumps({"video": video.name}), encoding="utf-8")
    opened = OpenPage(browser, _write_page(tmp_path, src, model_path))
    page = opened.page
    try:
        assert opened.errors == [] and opened.load_s < MAX_LOAD_S
        page.locator("#frame-slider").focus()
        for k in range(n):
            if k:
                page.keyboard.press("ArrowRight")
            page.wait_for_function(f"window.candidefitView.state.frame === {k} && ['{k}', undefined]"
                                   ".includes(document.getElementById('photo-view').dataset.imageFrame)",
                                   timeout=5_000)   # its image decoded (data-image-frame)
            rgb = opened.canvas("photo-view")
            shown = rgb[~_mesh_pixels(rgb)].reshape(-1, 3).mean(axis=0)
            tints = np.array([t[::-1] for t in TINTS_BGR[:n]], dtype=float)   # RGB
            nearest = np.abs(shown - (0.5 * shown.mean() + 0.5 * tints)).sum(axis=1)
            assert int(np.argmin(nearest)) == k, (k, shown)          # frame k's mesh over video frame k
            assert page.locator("#info-image").text_content() == f"video frame {k}"
        assert opened.errors == []
    finally:
        page.close()


def test_the_overlay_video_plays_in_headless_chromium(browser, tmp_path, model, shared_dir):
    """``track``'s ``NAME_overlay.mp4`` (H.264): Chromium decodes it (readyState ≥ 2, no media
    error; MPEG-4 Part 2, the old codec, gave error code 4) and plays it on."""
    import cv2

    if not REQUIRED:
        pytest.importorskip("av", reason="the H.264 overlay video needs PyAV: pip install -e '.[image]'")
    from candidefit.io.landmarks import read_landmarks
    from candidefit.photo.tracking import track_video
    from videos import FixedDetector, write_video

    photo = cv2.imread(str(shared_dir / "images" / "einstein.jpg"))[:, :816]
    clip = write_video([np.roll(photo, 4 * k, axis=1) for k in range(10)], tmp_path / "clip.avi")
    detector = FixedDetector(read_landmarks(shared_dir / "images" / "einstein.pts"))
    overlay = Path(track_video(clip, detector, tmp_path / "out", model=model).files["video"])
    html = tmp_path / "play.html"
    html.write_text(f'<!DOCTYPE html><video id="v" muted src="{overlay.as_uri()}"></video>', encoding="utf-8")
    page = browser.new_page()
    try:
        page.goto(html.as_uri())
        state = "(() => { const v = document.getElementById('v'); return [v.readyState, v.error && v.error.code]; })()"
        page.wait_for_function(f"{state}[0] >= 2 || {state}[1] !== null", timeout=10_000)
        ready, error = page.evaluate(state)
        assert ready >= 2 and error is None, (ready, error)
        assert page.evaluate("document.getElementById('v').videoWidth") == 816
        page.evaluate("document.getElementById('v').play()")
        page.wait_for_function("document.getElementById('v').currentTime > 0.3", timeout=10_000)   # it plays on
        assert page.evaluate(state)[1] is None
    finally:
        page.close()
