"""Size and load time of a track's viewer page over a real video (docs/formats.md, the viewer page).

A track table of the ``einstein.pts`` fit, one row per frame of the video (no face detector
needed: the mesh stands still, the video plays under it), is viewed over
``../shared/videos/WolfgangLanger_Pexels.mp4`` (472 frames, 640 × 360); prints the frames and
bytes embedded, the page's size, the seconds to write it, and three times from navigation to
the first drawn frame in headless Chromium (Debian's ``chromium``, Playwright: the ``browser`` extra).

    .venv/bin/python docs/scripts/view_track_bench.py [--video PATH] [--chromium PATH]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--video", type=Path, default=SHARED / "videos" / "WolfgangLanger_Pexels.mp4")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "tests"))
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sys.exit("view_track_bench.py needs Playwright: pip install -e '.[browser]' "
                 "(and Chromium: apt-get install chromium)")

    from candidefit.model.lookup import load_model
    from candidefit.photo.imaging import count_video_frames
    from candidefit.view import load_scene, render_page
    from view_inputs import einstein_face, write_track

    model = load_model(None)
    _, face = einstein_face(SHARED, model)
    with tempfile.TemporaryDirectory() as tmp:
        table = write_track(face, model, Path(tmp), n=count_video_frames(args.video))
        t0 = time.perf_counter()
        scene = load_scene(table, model, background=args.video)
        html = render_page(scene, model)
        seconds = time.perf_counter() - t0
        page = Path(tmp) / "page.html"
        page.write_text(html, encoding="utf-8")
        images = scene.frame_images
        jpeg = sum(len(j) for j in images.jpegs)
        print(f"{len(scene.frames)} rows, {len(images.jpegs)} frames embedded (stride {images.stride}), "
              f"{jpeg / 2**20:.1f} MiB JPEG, page {len(html) / 2**20:.1f} MiB, made in {seconds:.1f} s")
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=args.chromium, args=["--no-sandbox", "--disable-gpu"])
            for _ in range(3):
                tab = browser.new_page()
                t0 = time.perf_counter()
                tab.goto(page.as_uri())
                tab.wait_for_selector("body[data-ready='1']", timeout=60_000)
                print(f"navigation to the first drawn frame: {time.perf_counter() - t0:.2f} s")
                tab.close()
            browser.close()


if __name__ == "__main__":
    main()
