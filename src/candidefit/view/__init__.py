"""``candidefit view``: a self-contained HTML viewer of a fit or a track: :func:`~candidefit.view.scene.load_scene`
reads the input, :func:`~candidefit.view.page.render_page` makes the page (the mesh, unit sliders,
play/pause for a track), :class:`~candidefit.view.serve.PageServer` serves it on 127.0.0.1."""

from candidefit.view.frames import MAX_TRACK_IMAGE_BYTES, MAX_TRACK_IMAGES, FrameImages
from candidefit.view.page import MESH_COLOR, page_data, render_page
from candidefit.view.scene import Scene, ViewFrame, load_scene, read_result, read_track
from candidefit.view.serve import PageServer

__all__ = ["Scene", "ViewFrame", "load_scene", "read_result", "read_track", "page_data", "render_page", "PageServer",
           "MESH_COLOR", "FrameImages", "MAX_TRACK_IMAGES", "MAX_TRACK_IMAGE_BYTES"]
