"""Pictures of pipeline results: the overlay of one frame, the bird's-eye view (videos: :mod:`waterseg.viz.video`)."""

from __future__ import annotations

import cv2
import numpy as np

from waterseg.classes import ALERT_COLOR, DISPLAY_COLORS, Label
from waterseg.geometry.bev import BEVGrid
from waterseg.geometry.transforms import finite_rows
from waterseg.viz.video import write_video

__all__ = ["draw_legend", "render_bev", "render_result", "write_video"]  # write_video: from viz.video


#: the overlay's colour for pixels where camera and geometry disagree
DISAGREEMENT_RGB = (255, 0, 255)
#: the free-space boundary (where each bearing's free water ends) and the tracks' ids
FREE_SPACE_RGB = (255, 230, 0)
TRACK_RGB = (0, 255, 255)


def _free_space_polyline(out: np.ndarray, pts: np.ndarray) -> None:
    """Join consecutive finite points (P, 2) of a boundary, in place; a gap breaks the line."""
    ok = finite_rows(pts)
    # the runs of finite points, each one polyline (one call, not one a segment)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    runs = [
        np.rint(pts[a:b]).astype(np.int32) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a > 1
    ]
    if runs:
        cv2.polylines(out, runs, False, FREE_SPACE_RGB, 1, cv2.LINE_AA)


def render_result(image: np.ndarray, result: object, text: str | None = None) -> np.ndarray:
    """Water / obstacle / sky overlay, horizon line, obstacle boxes with distances, and a status line."""
    from waterseg.viz.draw import draw_horizon, label_text, overlay_labels

    labels = result.labels  # type: ignore[attr-defined]
    out = overlay_labels(image, labels, alpha=0.4)
    edge = getattr(result, "water_edge", None)
    if edge is not None:
        cols = np.flatnonzero(edge >= 0)
        out[edge[cols], cols] = (255, 255, 255)
    dis = getattr(result, "disagreement", None)
    if dis is not None and np.any(dis):  # where camera and geometry disagree: magenta hatching, outlined
        yy, xx = np.nonzero(dis)
        hatch = (yy + xx) % 6 < 2
        out[yy[hatch], xx[hatch]] = DISAGREEMENT_RGB
        contours, _ = cv2.findContours(dis.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, DISAGREEMENT_RGB, 1)
    fs = getattr(result, "free_space", None)
    if fs is not None and fs.pixels is not None:
        h, w = labels.shape[:2]
        inside = (fs.pixels[:, 0] < w) & (fs.pixels[:, 1] < h)
        _free_space_polyline(out, np.where(inside[:, None], fs.pixels, np.nan))
    track_of = {
        t.obstacle_id: t.id for t in getattr(result, "tracks", None) or [] if t.obstacle_id is not None
    }
    for o in getattr(result, "obstacles", [])[:20]:
        x0, y0, x1, y1 = o.box
        cv2.rectangle(out, (x0, y0), (x1, y1), (160, 160, 160) if o.static else (255, 40, 40), 1)
        if o.id in track_of:
            cv2.putText(
                out,
                f"#{track_of[o.id]}",
                (x0, min(y1 + 10, out.shape[0] - 2)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.35,
                TRACK_RGB,
                1,
            )
        if o.distance_m is not None:
            cv2.putText(
                out,
                f"{o.distance_m:.0f}m",
                (x0, max(y0 - 3, 8)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.35,
                (255, 255, 255),
                1,
            )
    horizon = getattr(result, "horizon", None)
    if horizon is not None:
        out = draw_horizon(out, horizon, thickness=1 if image.shape[1] <= 800 else 2)
    if text is None:
        att = getattr(result, "attitude", None)
        text = f"{getattr(result, 'id', '')}  {getattr(result, 'status', '')}"
        if att is not None:
            text += f"  roll {att.roll_deg:+.1f}  pitch {att.pitch_deg:+.1f}  h {att.height:.2f} m"
        if getattr(result, "stages", {}).get("agreement") == "disagree":
            text += "  camera and geometry disagree"
    out = label_text(out, text, scale=0.4 if image.shape[1] <= 800 else 0.6)
    if getattr(result, "status", "") == "camera_degraded":
        cv2.putText(
            out,
            "CAMERA DEGRADED: no water",
            (8, out.shape[0] // 2),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.7 if image.shape[1] <= 800 else 1.1,
            ALERT_COLOR,
            2,
            cv2.LINE_AA,
        )
    return draw_legend(out)


def draw_legend(image: np.ndarray) -> np.ndarray:
    """The class legend (obstacle, water, sky in the overlay colours) in the bottom-left corner."""
    out = image.copy()
    h, w = out.shape[:2]
    scale = 0.35 if w <= 800 else 0.55
    box = 8 if w <= 800 else 12
    y = h - 6
    x = 6
    for cls, name in ((Label.OBSTACLE, "obstacle"), (Label.WATER, "water"), (Label.SKY, "sky")):
        (tw, _th), _ = cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        cv2.rectangle(out, (x - 2, y - box - 2), (x + box + tw + 6, y + 2), (0, 0, 0), -1)
        cv2.rectangle(out, (x, y - box), (x + box, y), tuple(int(c) for c in DISPLAY_COLORS[cls]), -1)
        cv2.putText(
            out, name, (x + box + 3, y - 1), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA
        )
        x += box + tw + 12
    return out


def render_bev(grid: BEVGrid, scale: int = 2, free_space: object = None, tracks: object = None) -> np.ndarray:
    """The bird's-eye grid as RGB: water, obstacles, unknown grey; 10 m range rings; camera at the bottom;
    with ``free_space`` its boundary (yellow), with ``tracks`` each track's position, id and velocity."""
    cells = grid.cells
    out = np.full((*cells.shape, 3), 60, np.uint8)
    for cls in (Label.OBSTACLE, Label.WATER, Label.SKY):
        out[cells == cls] = DISPLAY_COLORS[cls]
    out[cells == Label.SKY] = DISPLAY_COLORS[Label.OBSTACLE]  # beyond the horizon on the plane: not water
    if scale > 1:
        size = (out.shape[1] * scale, out.shape[0] * scale)
        out = np.asarray(cv2.resize(out, size, interpolation=cv2.INTER_NEAREST), np.uint8)
    px = scale / grid.resolution_m
    cx, cy = out.shape[1] / 2, out.shape[0]
    for r in range(10, int(grid.forward_m) + 1, 10):
        cv2.circle(out, (round(cx), round(cy)), round(r * px), (230, 230, 230), 1, cv2.LINE_AA)
        cv2.putText(
            out,
            f"{r} m",
            (round(cx) + 3, round(cy - r * px) + 12),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.35,
            (230, 230, 230),
            1,
        )
    cv2.drawMarker(out, (round(cx), out.shape[0] - 4), (255, 255, 255), cv2.MARKER_TRIANGLE_UP, 10, 2)

    def to_px(x: np.ndarray, y: np.ndarray) -> np.ndarray:  # water frame (x forward, y left) -> picture
        return np.stack([cx - y * px, cy - x * px], -1)

    if free_space is not None:
        th = np.radians(free_space.bearings_deg)  # type: ignore[attr-defined]
        r = np.minimum(free_space.ranges_m.astype(np.float64), grid.forward_m * 1.5)  # type: ignore[attr-defined]
        _free_space_polyline(out, to_px(r * np.cos(th), r * np.sin(th)))
    for t in tracks or []:  # type: ignore[attr-defined]
        (u, v), (vx, vy) = to_px(np.array(t.position[0]), np.array(t.position[1])), t.velocity
        p = (int(round(u)), int(round(v)))
        cv2.circle(out, p, 4, TRACK_RGB, 1, cv2.LINE_AA)
        tip = (int(round(u - vy * px * 2)), int(round(v - vx * px * 2)))  # where it is in 2 s
        cv2.arrowedLine(out, p, tip, TRACK_RGB, 1, cv2.LINE_AA, tipLength=0.3)
        cv2.putText(out, f"#{t.id}", (p[0] + 5, p[1] - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.35, TRACK_RGB, 1)
    return out
