"""Write simulated frames in the on-disk layouts of the public datasets (and waterseg's own).

Every file is written atomically (temporary file + rename), and each frame's last file is its
"commit" (``meta/*.json`` in the waterseg layout, the right image / ground truth elsewhere), so a
rerun into the same folder replaces frames whole and never leaves half of one.

=========  =====================================================================================
layout     files
=========  =====================================================================================
waterseg   left/ right/ (PNG), labels/ (uint8 Label PNG), instances/ (uint16 PNG), depth/ (float32
           .npy, inf = sky), disparity/ (uint16 PNG, disparity * 256, KITTI convention), lidar/
           (.bin float32 x y z intensity + .label uint32 SemanticKITTI-style: low 16 bits Label,
           high 16 bits instance), meta/*.json (plane, horizon, attitude, water edge, obstacles,
           pose), calibration/, instances.json, config.yaml
modd2      video_data/<seq>/frames/NNNNNNNN{L,R}.jpg, video_data/<seq>/calibration.yaml (OpenCV
           YAML: M1, D1, M2, D2, R, T with T in millimetres, imageSize),
           annotations/<seq>/ground_truth/NNNNNNNNL.{mat,json}: ``sea_edge`` (K, 2) x, y and
           ``obstacles`` (M, 4) x, y, w, h, 1-based pixel coordinates as in MATLAB
mastr      images/NNNN.jpg, masks/NNNNm.png (0 obstacle, 1 water, 2 sky), imus/NNNN.png (1 below
           the true horizon, 0 above)
kitti      training/image_2/, image_3/ (PNG), velodyne/*.bin, calib/*.txt (KITTI object format),
           gt_image_2/um_road_NNNNNN.png (KITTI road colours: water (255, 0, 255), other (255, 0, 0)),
           velodyne_labels/*.label (uint32, as above)
=========  =====================================================================================
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.calibration.kitti import KittiObjectCalibration, write_kitti_object
from waterseg.calibration.opencv_yaml import write_opencv_stereo
from waterseg.calibration.plain import PlainCalibration, write_plain
from waterseg.classes import Label
from waterseg.config import dump_yaml
from waterseg.errors import ConfigError
from waterseg.io import atomic_write_bytes, atomic_write_text, write_image, write_kitti_velodyne
from waterseg.sim.config import SimConfig
from waterseg.sim.generator import SimFrame

__all__ = ["LAYOUTS", "frame_meta", "write_frame", "write_sequence"]


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def _point_labels(frame: SimFrame) -> np.ndarray:
    return frame.point_labels.astype(np.uint32) | (frame.point_instances.astype(np.uint32) << np.uint32(16))


def frame_meta(frame: SimFrame) -> dict[str, Any]:
    """JSON-ready ground truth of a frame that is not an image."""
    edge = [None if not np.isfinite(v) else float(v) for v in frame.water_edge]
    return {
        "index": frame.index,
        "timestamp_ns": frame.timestamp_ns,
        "condition": frame.condition,
        "plane": {"normal": frame.plane.normal.tolist(), "d": frame.plane.d},
        "horizon": {"a": frame.horizon.a, "b": frame.horizon.b, "c": frame.horizon.c},
        "attitude": {
            "roll_deg": frame.attitude.roll_deg,
            "pitch_deg": frame.attitude.pitch_deg,
            "height": frame.attitude.height,
        },
        "water_edge": edge,
        "water_edge_polylines": [p.tolist() for p in frame.water_edge_polylines()],
        "obstacles": [vars(o) for o in frame.obstacles],
        "T_world_cam": frame.T_world_cam.tolist(),
        "lidar_points": int(frame.points.shape[0]),
    }


def _write_waterseg(root: Path, frame: SimFrame, ext: str, jpeg_quality: int) -> None:
    name = f"{frame.index:06d}"
    write_image(root / "left" / f"{name}.{ext}", frame.left, jpeg_quality)
    write_image(root / "right" / f"{name}.{ext}", frame.right, jpeg_quality)
    write_image(root / "labels" / f"{name}.png", frame.labels)
    write_image(root / "instances" / f"{name}.png", frame.instances.astype(np.uint16))
    atomic_write_bytes(root / "depth" / f"{name}.npy", _npy_bytes(frame.depth))
    disp16 = np.clip(np.rint(frame.disparity * 256.0), 0, 65535).astype(np.uint16)
    write_image(root / "disparity" / f"{name}.png", disp16)
    write_kitti_velodyne(root / "lidar" / f"{name}.bin", frame.points)
    atomic_write_bytes(root / "lidar" / f"{name}.label", _point_labels(frame).tobytes())
    atomic_write_text(root / "meta" / f"{name}.json", json.dumps(frame_meta(frame), indent=1))


def _write_waterseg_header(root: Path, config: SimConfig, first: SimFrame) -> None:
    atomic_write_text(root / "config.yaml", dump_yaml(config))
    write_opencv_stereo(root / "calibration" / "stereo.yaml", first.calibration, translation_unit="m")
    lc = first.lidar_calibration
    write_plain(
        root / "calibration" / "lidar_to_left.txt",
        PlainCalibration(
            K=lc.K, D=np.zeros(0), R=lc.T_cam_lidar[:3, :3], T=lc.T_cam_lidar[:3, 3], image_size=lc.image_size
        ),
    )
    info = {str(k): vars(v) for k, v in first.instance_info.items()}
    atomic_write_text(root / "instances.json", json.dumps(info, indent=1))


def _modd2_seq(config: SimConfig) -> str:
    return f"sim-{config.preset}-{config.seed:04d}"


def _write_modd2(root: Path, frame: SimFrame, config: SimConfig, jpeg_quality: int) -> None:
    from scipy.io import savemat

    seq = _modd2_seq(config)
    name = f"{frame.index:08d}"
    frames = root / "video_data" / seq / "frames"
    write_image(frames / f"{name}L.jpg", frame.left, jpeg_quality)
    sea_edge = np.concatenate([p for p in frame.water_edge_polylines()] or [np.zeros((0, 2))]) + 1.0
    boxes = np.array(
        [[o.x0 + 1, o.y0 + 1, o.x1 - o.x0 + 1, o.y1 - o.y0 + 1] for o in frame.obstacles], dtype=np.float64
    ).reshape(-1, 4)
    gt_dir = root / "annotations" / seq / "ground_truth"
    buf = io.BytesIO()
    savemat(buf, {"sea_edge": sea_edge, "obstacles": boxes})
    data = bytearray(buf.getvalue())
    # the MAT 5 header's 116 text bytes carry a creation time: fix them so output is reproducible
    data[:116] = b"MATLAB 5.0 MAT-file, written by waterseg".ljust(116)
    atomic_write_bytes(gt_dir / f"{name}L.mat", bytes(data))
    atomic_write_text(
        gt_dir / f"{name}L.json",
        json.dumps(
            {
                "sea_edge": sea_edge.tolist(),
                "obstacles": boxes.tolist(),
                "horizon": {"a": frame.horizon.a, "b": frame.horizon.b, "c": frame.horizon.c},
                "coordinates": "1-based pixels (MATLAB); obstacles are x, y, width, height",
            }
        ),
    )
    write_image(frames / f"{name}R.jpg", frame.right, jpeg_quality)


def _write_modd2_header(root: Path, config: SimConfig, first: SimFrame) -> None:
    seq = _modd2_seq(config)
    write_opencv_stereo(
        root / "video_data" / seq / "calibration.yaml", first.calibration, translation_unit="mm"
    )
    atomic_write_text(root / "config.yaml", dump_yaml(config))


def _write_mastr(root: Path, frame: SimFrame, jpeg_quality: int) -> None:
    name = f"{frame.index:04d}"
    write_image(root / "images" / f"{name}.jpg", frame.left, jpeg_quality)
    h, w = frame.labels.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    below = frame.horizon.signed_distance(u, v) > 0
    write_image(root / "imus" / f"{name}.png", below.astype(np.uint8))
    write_image(root / "masks" / f"{name}m.png", frame.labels)


def _write_kitti(root: Path, frame: SimFrame, jpeg_quality: int) -> None:
    name = f"{frame.index:06d}"
    base = root / "training"
    write_image(base / "image_2" / f"{name}.png", frame.left)
    write_image(base / "image_3" / f"{name}.png", frame.right)
    write_kitti_velodyne(base / "velodyne" / f"{name}.bin", frame.points)
    atomic_write_bytes(base / "velodyne_labels" / f"{name}.label", _point_labels(frame).tobytes())
    K = frame.calibration.rectified.K
    P2 = np.column_stack([K, np.zeros(3)])
    P3 = frame.calibration.P2
    assert P3 is not None
    calib = KittiObjectCalibration(
        P=np.stack([P2, P3, P2, P3]),
        R0_rect=np.eye(3),
        T_velo_to_cam=frame.lidar_calibration.T_cam_lidar,
        T_imu_to_velo=np.eye(4),
    )
    write_kitti_object(base / "calib" / f"{name}.txt", calib)
    gt = np.zeros((*frame.labels.shape, 3), np.uint8)
    gt[..., 0] = 255
    gt[frame.labels == Label.WATER, 2] = 255
    write_image(base / "gt_image_2" / f"um_road_{name}.png", gt)


#: layout name -> description
LAYOUTS: dict[str, str] = {
    "waterseg": "everything: images, labels, instances, depth, disparity, LiDAR with labels, metadata",
    "modd2": "MODD2: video_data/<seq>/frames/NNNNNNNN{L,R}.jpg, calibration.yaml (mm), sea edge + boxes",
    "mastr": "MaSTr1325: images/, masks/ (0/1/2), imus/ horizon masks",
    "kitti": "KITTI object/road: image_2/3, velodyne/, calib/, gt_image_2/ road-style water masks",
}


def write_frame(
    root: str | Path, frame: SimFrame, layout: str, config: SimConfig, jpeg_quality: int = 95
) -> None:
    """Write one frame into ``root`` in ``layout`` (see :data:`LAYOUTS`)."""
    root = Path(root)
    if layout == "waterseg":
        _write_waterseg(root, frame, "png", jpeg_quality)
    elif layout == "modd2":
        _write_modd2(root, frame, config, jpeg_quality)
    elif layout == "mastr":
        _write_mastr(root, frame, jpeg_quality)
    elif layout == "kitti":
        _write_kitti(root, frame, jpeg_quality)
    else:
        raise ConfigError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")


def write_sequence(
    root: str | Path,
    config: SimConfig,
    layout: str,
    frames: Iterable[SimFrame],
    jpeg_quality: int = 95,
    progress: Callable[[SimFrame], None] | None = None,
) -> int:
    """Write all ``frames`` (from :func:`waterseg.sim.generate`) and the layout's header files."""
    if layout not in LAYOUTS:
        raise ConfigError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    root = Path(root)
    n = 0
    for frame in frames:
        if n == 0:
            if layout == "waterseg":
                _write_waterseg_header(root, config, frame)
            elif layout == "modd2":
                _write_modd2_header(root, config, frame)
            else:
                atomic_write_text(root / "config.yaml", dump_yaml(config))
        write_frame(root, frame, layout, config, jpeg_quality)
        n += 1
        if progress is not None:
            progress(frame)
    return n
