"""Report pieces: a per-frame chart, a side-by-side panel of methods, and self-contained HTML / Markdown
pages (pictures embedded, or beside the page). Drawn with OpenCV: no plotting library.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from waterseg.classes import DISPLAY_COLORS, Label

__all__ = ["EMBED_VIDEO_BYTES", "Report", "method_panel", "png_base64", "series_chart"]

#: videos up to this size go into the HTML page itself (a page that travels alone)
EMBED_VIDEO_BYTES = 25_000_000

_SERIES_COLORS = [(200, 60, 60), (60, 160, 60), (40, 90, 220), (150, 90, 30)]
_ERROR_RGB = np.array([255, 40, 40], np.float32)


def series_chart(
    series: dict[str, Sequence[float]],
    shaded: tuple[int, int] | None = None,
    shade_label: str = "",
    size: tuple[int, int] = (720, 260),
) -> np.ndarray:
    """Lines of values in [0, 1] per frame, one per series, with an optional shaded frame span."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, x1, y0, y1 = 50, w - 150, 15, h - 30
    n = max(max((len(v) for v in series.values()), default=0), 2)

    def px(i: float, v: float) -> tuple[int, int]:
        return round(x0 + (x1 - x0) * i / (n - 1)), round(y1 - (y1 - y0) * v)

    font = cv2.FONT_HERSHEY_SIMPLEX
    if shaded is not None:
        a, b = shaded
        cv2.rectangle(img, (px(a, 0)[0], y0), (px(max(b - 1, a), 0)[0], y1), (225, 235, 250), -1)
        if shade_label:
            cv2.putText(
                img, shade_label, (px(a, 0)[0] + 3, y0 + 14), font, 0.4, (90, 90, 160), 1, cv2.LINE_AA
            )
    for v in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = px(0, v)[1]
        cv2.line(img, (x0, y), (x1, y), (220, 220, 220), 1)
        cv2.putText(img, f"{v:.2f}", (5, y + 4), font, 0.4, (80, 80, 80), 1, cv2.LINE_AA)
    for k, (name, vals) in enumerate(series.items()):
        color = _SERIES_COLORS[k % len(_SERIES_COLORS)]
        pts = np.array([px(i, v if math.isfinite(v) else 0.0) for i, v in enumerate(vals)], np.int32)
        cv2.polylines(img, [pts], False, color, 2, cv2.LINE_AA)
        cv2.putText(img, name, (x1 + 10, y0 + 20 + 22 * k), font, 0.5, color, 1, cv2.LINE_AA)
    cv2.putText(img, "frame", (x1 - 40, h - 8), font, 0.4, (80, 80, 80), 1, cv2.LINE_AA)
    return img


def method_panel(image: np.ndarray, masks: dict[str, tuple[np.ndarray, float]], gt: np.ndarray) -> np.ndarray:
    """[input | each method's water over the image (the display palette's water colour), its errors
    against ``gt`` in red, and its score]: ``masks`` maps a method to (water mask, IoU)."""
    from waterseg.viz.draw import contact_sheet, label_text

    water = np.array(DISPLAY_COLORS[Label.WATER], np.float32)
    scored = gt != Label.IGNORE
    tiles = [label_text(image, "input")]
    for name, (m, iou) in masks.items():
        over = image.astype(np.float32)
        over[m] = 0.55 * over[m] + 0.45 * water
        wrong = (m != (gt == Label.WATER)) & scored
        over[wrong] = 0.5 * over[wrong] + 0.5 * _ERROR_RGB
        tiles.append(label_text(over.astype(np.uint8), f"{name}: IoU {iou:.3f}"))
    half = [cv2.resize(t, (t.shape[1] // 2, t.shape[0] // 2), interpolation=cv2.INTER_AREA) for t in tiles]
    return contact_sheet([half[i : i + 2] for i in range(0, len(half), 2)])


def png_base64(img: np.ndarray) -> str:
    """An RGB image as base64 PNG (for an HTML ``data:`` URL)."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
    if not ok:
        raise ValueError("cannot encode the picture as PNG")
    return base64.b64encode(buf.tobytes()).decode("ascii")


@dataclass
class Report:
    """A page: a title, paragraphs, tables (a head and rows of strings each) and captioned pictures."""

    title: str
    paragraphs: list[str] = field(default_factory=list)
    tables: list[tuple[Sequence[str], list[Sequence[str]]]] = field(default_factory=list)
    pictures: dict[str, np.ndarray] = field(default_factory=dict)
    captions: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # paragraphs after the pictures
    #: caption -> MP4 file: embedded in the HTML page (base64) when under ``EMBED_VIDEO_BYTES``, linked
    #: (relative to ``base``) otherwise and in Markdown
    videos: dict[str, Path] = field(default_factory=dict)
    base: Path | None = None

    def html(self) -> str:
        """One self-contained HTML page (pictures embedded)."""
        esc = html.escape
        parts = [f"<p>{esc(p)}</p>" for p in self.paragraphs]
        for head, rows in self.tables:
            h = "".join(f"<th>{esc(c)}</th>" for c in head)
            body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows)
            parts.append(f"<table><tr>{h}</tr>{body}</table>")
        for k, v in self.pictures.items():
            parts.append(
                f'<figure><img alt="{esc(k)}" src="data:image/png;base64,{png_base64(v)}"/>'
                f"<figcaption>{esc(self.captions.get(k, k))}</figcaption></figure>"
            )
        for caption, path in self.videos.items():
            if not path.is_file():
                continue
            if path.stat().st_size <= EMBED_VIDEO_BYTES:
                src = "data:video/mp4;base64," + base64.b64encode(path.read_bytes()).decode("ascii")
            else:
                src = esc(self._relative(path))
            parts.append(
                f'<figure><video controls muted loop playsinline src="{src}"></video>'
                f"<figcaption>{esc(caption)}</figcaption></figure>"
            )
        parts += [f"<p>{esc(p)}</p>" for p in self.notes]
        body = "\n".join(parts)
        return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"/><title>{esc(self.title)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}
td:first-child{{text-align:left}}img,video{{max-width:100%}}figure{{margin:1.5em 0}}</style></head>
<body><h1>{esc(self.title)}</h1>
{body}
</body></html>
"""

    def markdown(self, picture_dir: str = "report_files") -> str:
        """Markdown; the pictures are referenced as ``<picture_dir>/<name>.png`` (write them there)."""
        lines = [f"# {self.title}", ""]
        for p in self.paragraphs:
            lines += [p, ""]
        for head, rows in self.tables:
            lines.append("| " + " | ".join(head) + " |")
            lines.append("|" + "---|" * len(head))
            lines += ["| " + " | ".join(r) + " |" for r in rows]
            lines.append("")
        for n in self.pictures:
            lines += [f"![{n}]({picture_dir}/{n}.png)", "", self.captions.get(n, n), ""]
        for caption, path in self.videos.items():
            if path.is_file():
                lines += [f"[{caption}]({self._relative(path)})", ""]
        for p in self.notes:
            lines += [p, ""]
        return "\n".join(lines)

    def _relative(self, path: Path) -> str:
        if self.base is None:
            return path.as_posix()
        try:
            return path.relative_to(self.base).as_posix()
        except ValueError:
            return path.as_posix()
