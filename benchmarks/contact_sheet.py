"""Contact sheet of every simulator preset: left image, label overlay, true disparity, LiDAR projected.

    python benchmarks/contact_sheet.py [--out docs/images/sim_presets.jpg] [--size 320x240]

Renders frame 20 of seed 0 for each preset at 640x480 and tiles thumbnails.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from waterseg.classes import Label
from waterseg.geometry import project_lidar
from waterseg.io import write_image
from waterseg.sim import PRESETS, Simulator, create_config
from waterseg.viz import colorize_scalar, contact_sheet, draw_horizon, draw_points, label_text, overlay_labels


def row(preset: str, thumb: tuple[int, int]) -> list[np.ndarray]:
    cfg = create_config(preset, frames=40, seed=0)
    f = Simulator(cfg).frame(20)
    left = label_text(f.left, preset)
    overlay = draw_horizon(overlay_labels(f.left, f.labels), f.horizon)
    overlay = label_text(overlay, "labels + true horizon")
    disp = colorize_scalar(np.where(f.labels == Label.SKY, np.nan, f.disparity), vmin=0, vmax=20)
    disp = label_text(disp, "true disparity (0-20 px)")
    proj = project_lidar(f.points, f.lidar_calibration)
    pix = proj.pixels[proj.valid]
    water = f.point_labels[proj.valid] == Label.WATER
    colors = colorize_scalar(proj.depth[proj.valid][None, :], vmin=0, vmax=60)[0]
    colors[water] = (0, 255, 255)
    dark = (f.left * 0.5).astype(np.uint8)
    lidar = draw_points(dark, pix, colors, radius=1)
    lidar = label_text(lidar, f"LiDAR {f.points.shape[0]} pts, {int(water.sum())} water (cyan)")
    return [cv2.resize(im, thumb, interpolation=cv2.INTER_AREA) for im in (left, overlay, disp, lidar)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/images/sim_presets.jpg")
    ap.add_argument("--size", default="320x240")
    args = ap.parse_args()
    thumb = tuple(int(v) for v in args.size.split("x"))
    rows = [row(p, thumb) for p in PRESETS]  # type: ignore[arg-type]
    write_image(Path(args.out), contact_sheet(rows), jpeg_quality=85)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
