"""The ``view`` command: a self-contained HTML page of a fit result or a track table (bad input:
one line ``candidefit: error: FILE: what is missing``, exit status 2)."""

from __future__ import annotations

import os
from pathlib import Path

import typer

from candidefit.cli.common import ModelOpt, output_folder, stderr_line, stdout_line, warning_line
from candidefit.util.words import counted

__all__ = ["view"]


def view(
    source: Path = typer.Argument(..., help="A result NAME.json (fit) or a NAME_track.csv or .parquet (track)."),
    output: Path | None = typer.Option(None, "--output", "-o", help="The HTML file, or a folder for it (a name "
                                       "without a suffix: made if missing; default: SOURCE with the suffix .html)."),
    serve: bool = typer.Option(False, "--serve", help="Also serve the page on 127.0.0.1 (Ctrl-C stops)."),
    port: int = typer.Option(0, "--port", min=0, max=65535, help="Port of --serve (0: a free one)."),
    face: int = typer.Option(0, "--face", min=0, help="Which face of a photo result (0: the picked face)."),
    image: int = typer.Option(0, "--image", min=0, help="Which photo of a fit --json output of several."),
    background: Path | None = typer.Option(None, "--background", help="Photo or video under the mesh (default: the "
                                           "result's own)."),
    model: Path | None = ModelOpt,
):
    """Write one self-contained HTML viewer of a fit or a track.

    The page shows the mesh over the photo and alone, with unit sliders and the frames of a track."""
    from contextlib import nullcontext

    from candidefit.errors import InputError
    from candidefit.model.lookup import load_model
    from candidefit.util.atomic import write_file
    from candidefit.view.page import check_page_target, render_page
    from candidefit.view.scene import check_viewable, load_scene
    from candidefit.view.serve import PageServer

    check_viewable(source)  # a file view reads (its suffix), then a page that replaces no input and no other file
    out = _page_path(source, output)
    check_page_target(out, {"source": source, "background": background})
    if out.suffix.lower() not in (".html", ".htm"):
        raise InputError("--output: the page is HTML: give a name ending in .html, or a folder", out)
    m = load_model(model)
    scene = load_scene(source, m, face=face, background=background, image=image)
    for note in scene.notes:
        warning_line(f"{source}: {note}")
    html = render_page(scene, m)
    server = PageServer(html, port) if serve else None  # before the page is written: a port in use leaves none
    with server or nullcontext():
        with output_folder(out.parent):  # a page that cannot be written leaves no new empty folder
            write_file(out, html)
        under = "" if scene.background is None else ", video frame" if scene.background.video_frame else ", photo"
        stdout_line(f"wrote {out} ({counted(len(scene.frames), 'frame')}{under})")  # on stdout, as fit and track
        if server is not None:
            _serve(server, out)


def _page_path(source: Path, output: Path | None) -> Path:
    """The page's file: SOURCE.html, the same name in a folder given as ``-o`` (one to make: a name
    without a suffix), or ``-o``."""
    if output is None or output.is_dir() or not (output.suffix or os.path.lexists(output)):
        return (output or source.parent) / source.with_suffix(".html").name
    return output


def _serve(server, out: Path) -> None:
    """Serve until Ctrl-C or SIGTERM; then exit with 128 + the signal's number."""
    from candidefit.util.signals import signal_of, signals_raise

    typer.echo(server.url)
    stderr_line(f"serving {out.name} at {server.url} (Ctrl-C stops)")
    try:
        with signals_raise():
            server.serve_until()
    except KeyboardInterrupt as exc:
        stderr_line("stopped")
        raise typer.Exit(128 + signal_of(exc)) from None
