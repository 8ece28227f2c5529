"""Pictures: drawing primitives (:mod:`waterseg.viz.draw`), a pipeline result's overlay and the bird's-eye
view (:mod:`waterseg.viz.results`), videos (:mod:`waterseg.viz.video`), and report pages
(:mod:`waterseg.viz.report`).

All functions take and return (H, W, 3) uint8 RGB images and never modify their inputs. Every picture
uses one palette, :data:`waterseg.classes.DISPLAY_COLORS`, with its legend (:func:`draw_legend`).

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS).
"""

from waterseg.viz.draw import (
    colorize_scalar,
    contact_sheet,
    draw_horizon,
    draw_points,
    label_text,
    overlay_labels,
)
from waterseg.viz.results import draw_legend, render_bev, render_result
from waterseg.viz.video import VideoEncoder, write_video

__all__ = [
    "VideoEncoder",
    "colorize_scalar",
    "contact_sheet",
    "draw_horizon",
    "draw_legend",
    "draw_points",
    "label_text",
    "overlay_labels",
    "render_bev",
    "render_result",
    "write_video",
]
