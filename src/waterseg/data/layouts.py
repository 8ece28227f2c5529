"""One parser per dataset layout -> a list of FrameRecord (the common index).

Every parser takes the dataset root and returns records; missing folders raise DataError naming them.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import waterseg.calibration as cal
from waterseg.data.core import FrameRecord, read_json
from waterseg.data.instances import lars_dynamic_segments, sim_in_water
from waterseg.errors import DataError
from waterseg.registry import Registry
from waterseg.types import Attitude, HorizonLine, LidarCameraCalibration, Plane, StereoCalibration

__all__ = ["PARSERS"]

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


def _need_dir(path: Path, what: str) -> Path:
    if not path.is_dir():
        raise DataError(f"{what} folder not found", path)
    return path


def _images(folder: Path) -> list[Path]:
    return sorted(
        p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS and not p.name.startswith(".")
    )


def _first_existing(*paths: Path) -> Path | None:
    for p in paths:
        if p.exists():
            return p
    return None


# -- MaSTr1325 and the OASIs copy ----------------------------------------------------------------


def parse_mastr(root: Path) -> list[FrameRecord]:
    """MaSTr1325: images/NNNN.jpg, masks/NNNNm.png (0 obstacle, 1 water, 2 sky, 4 ignore), imus/NNNN.png."""
    images = _need_dir(root / "images", "MaSTr1325 images")
    out = []
    for i, img in enumerate(_images(images)):
        mask = _first_existing(root / "masks" / f"{img.stem}m.png", root / "masks" / f"{img.stem}.png")
        imu = _first_existing(root / "imus" / f"{img.stem}.png")
        out.append(
            FrameRecord(img.stem, "mastr1325", i, image=img, labels=mask, label_format="mastr", imu=imu)
        )
    return out


def parse_oasis(root: Path) -> list[FrameRecord]:
    """The OASIs copy in MaSTr layout: typeN/NNN.jpg with typeN_mask/NNNm.png (0, 1, 2)."""
    types = sorted(p for p in root.iterdir() if p.is_dir() and re.fullmatch(r"type\d+", p.name))
    if not types:
        raise DataError("no typeN/ folders (OASIs layout)", root)
    out = []
    for t in types:
        for i, img in enumerate(_images(t)):
            mask = _first_existing(
                root / f"{t.name}_mask" / f"{img.stem}m.png", root / f"{t.name}_mask" / f"{img.stem}.png"
            )
            out.append(
                FrameRecord(f"{t.name}/{img.stem}", t.name, i, image=img, labels=mask, label_format="mastr")
            )
    return out


# -- LaRS ----------------------------------------------------------------------------------------


def parse_lars(root: Path, split: str | None = None) -> list[FrameRecord]:
    """LaRS: [<split>/]images/*.jpg with semantic_masks/*.png (or panoptic_masks/*.png), image_list.txt."""
    base = root / split if split else root
    if split is None and not (root / "images").is_dir():
        for cand in ("val", "train", "test"):
            if (root / cand / "images").is_dir():
                base = root / cand
                break
    images = _need_dir(base / "images", "LaRS images")
    listing = base / "image_list.txt"
    if listing.is_file():
        names = [ln.strip() for ln in listing.read_text().splitlines() if ln.strip()]
        paths = []
        for n in names:
            p = _first_existing(*(images / f"{n}{e}" for e in IMAGE_EXTS), images / n)
            if p is None:
                raise DataError(f"image {n!r} from image_list.txt not found", images)
            paths.append(p)
    else:
        paths = _images(images)
    segments = lars_dynamic_segments(base / "panoptic_annotations.json")
    out = []
    for i, img in enumerate(paths):
        sem = _first_existing(base / "semantic_masks" / f"{img.stem}.png")
        pan = _first_existing(base / "panoptic_masks" / f"{img.stem}.png")
        fmt, lab = ("lars-semantic", sem) if sem is not None else ("lars-panoptic", pan)
        meta: dict[str, Any] = {}
        if pan is not None and segments is not None and img.stem in segments:
            meta["instances"] = {"kind": "panoptic", "mask": pan, "dynamic": segments[img.stem]}
        out.append(FrameRecord(img.stem, base.name, i, image=img, labels=lab, label_format=fmt, meta=meta))
    return out


# -- MODS ----------------------------------------------------------------------------------------


def _mods_boxes(obstacles: list[dict[str, Any]]) -> np.ndarray:
    rows = []
    for o in obstacles:
        x, y, w, h = (float(v) for v in o["bbox"])
        # MODS stores 1-based x, y, width, height
        rows.append([round(x) - 1, round(y) - 1, round(x + w) - 2, round(y + h) - 2])
    return np.array(rows, dtype=np.int64).reshape(-1, 4)


def _mods_edges(edges: list[dict[str, Any]]) -> list[np.ndarray]:
    out = []
    for e in edges:
        xs, ys = np.asarray(e.get("x_axis", []), float), np.asarray(e.get("y_axis", []), float)
        if xs.size >= 2 and xs.size == ys.size:
            out.append(np.column_stack([xs - 1, ys - 1]))
    return out


def parse_mods(root: Path) -> list[FrameRecord]:
    """MODS: mods.json (or modb.json) ground truth, sequences/<seq>/frames, <seq>/imus, calibration/*.yaml."""
    gt_path = _first_existing(root / "mods.json", root / "modb.json")
    if gt_path is None:
        raise DataError("no mods.json / modb.json ground truth", root)
    gt = read_json(gt_path)
    try:
        sequences = gt["dataset"]["sequences"]
    except (KeyError, TypeError):
        raise DataError("expected {'dataset': {'sequences': [...]}}", gt_path) from None
    out = []
    for si, seq in enumerate(sequences):
        rel = str(seq.get("path", "")).strip("/")
        name = rel.split("/")[0] if rel else f"seq{si + 1:02d}"
        frames_dir = _first_existing(root / rel, root / "sequences" / name / "frames", root / name / "frames")
        if frames_dir is None:
            raise DataError(f"frames of sequence {name!r} not found", root / rel)
        calib_path = _first_existing(
            root / "calibration" / f"calibration-{name.split('-')[0]}.yaml",
            root / "calibration" / f"{name}.yaml",
            root / "sequences" / name / "calibration.yaml",
        )
        loader = _cached_stereo(calib_path) if calib_path is not None else None
        for fi, fr in enumerate(seq.get("frames", [])):
            img = frames_dir / fr["image_file_name"]
            imu = _first_existing(frames_dir.parent / "imus" / f"{img.stem}.png")
            att = None
            if "roll" in fr and "pitch" in fr:
                att = Attitude.from_degrees(
                    float(fr["roll"]), float(fr["pitch"]), float(fr.get("height", 0.7))
                )
            out.append(
                FrameRecord(
                    f"{name}/{img.stem}",
                    name,
                    fi,
                    image=img,
                    label_format="edge",
                    calibration=loader,
                    imu=imu,
                    meta={
                        "obstacles": _mods_boxes(fr.get("obstacles", [])),
                        "water_edge": _mods_edges(fr.get("water_edges", [])),
                        "attitude": att,
                    },
                )
            )
    return out


@functools.lru_cache(maxsize=64)
def _stereo_from(path: Path) -> StereoCalibration:
    return cal.load_stereo(path)


def _cached_stereo(path: Path) -> Callable[[], StereoCalibration]:
    return lambda: _stereo_from(path)


# -- MODD2 ---------------------------------------------------------------------------------------


def _modd2_gt(path: Path) -> dict[str, Any]:
    if path.suffix == ".json":
        data = read_json(path)
        sea = np.asarray(data.get("sea_edge", []), float).reshape(-1, 2)
        obs = np.asarray(data.get("obstacles", []), float).reshape(-1, 4)
    else:
        from scipy.io import loadmat

        try:
            mat = loadmat(path)
        except (OSError, ValueError) as exc:
            raise DataError(f"cannot read MATLAB file: {exc}", path) from None
        key_sea = next((k for k in ("sea_edge", "seaedge", "sea_edge_points") if k in mat), None)
        if key_sea is None:
            raise DataError("no 'sea_edge' in the annotation", path)
        sea = np.asarray(mat[key_sea], float).reshape(-1, 2)
        obs = np.asarray(mat.get("obstacles", np.zeros((0, 4))), float).reshape(-1, 4)
    boxes = np.column_stack(
        [obs[:, 0] - 1, obs[:, 1] - 1, obs[:, 0] + obs[:, 2] - 2, obs[:, 1] + obs[:, 3] - 2]
    )
    return {"water_edge": [sea - 1.0] if len(sea) >= 2 else [], "obstacles": np.rint(boxes).astype(np.int64)}


def parse_modd2(root: Path, rectified: bool = False) -> list[FrameRecord]:
    """MODD2: video_data/<seq>/frames[Rectified]/NNNNNNNN{L,R}.jpg, video_data/<seq>/calibration.yaml,
    annotations*/<seq>/ground_truth/NNNNNNNNL.{json,mat} (sea edge + obstacle boxes, 1-based).
    The water ground truth is the region below the sea edge minus the obstacle boxes."""
    video = _need_dir(root / "video_data", "MODD2 video_data")
    ann_roots = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("annotations"))
    out = []
    for seq_dir in sorted(p for p in video.iterdir() if p.is_dir()):
        frames = _first_existing(seq_dir / "framesRectified") if rectified else None
        frames = frames or _need_dir(seq_dir / "frames", f"MODD2 frames of {seq_dir.name}")
        calib_path = _first_existing(seq_dir / "calibration.yaml")
        loader = _cached_stereo(calib_path) if calib_path is not None else None
        lefts = sorted(p for p in frames.iterdir() if re.fullmatch(r"\d+L\.(jpg|png)", p.name))
        for i, left in enumerate(lefts):
            right = _first_existing(left.with_name(left.name.replace("L.", "R.")))
            meta: dict[str, Any] = {}
            gt = None
            for ar in ann_roots:
                gt = _first_existing(
                    ar / seq_dir.name / "ground_truth" / f"{left.stem}.json",
                    ar / seq_dir.name / "ground_truth" / f"{left.stem}.mat",
                )
                if gt:
                    break
            if gt is not None:
                meta.update(_modd2_gt(gt))
                if gt.suffix == ".json":
                    hz = read_json(gt).get("horizon")
                    if hz:
                        meta["horizon"] = HorizonLine(hz["a"], hz["b"], hz["c"])
            out.append(
                FrameRecord(
                    f"{seq_dir.name}/{left.stem}",
                    seq_dir.name,
                    i,
                    image=left,
                    right=right,
                    label_format="edge" if gt is not None else "none",
                    calibration=loader,
                    meta=meta,
                )
            )
    return out


# -- KITTI ---------------------------------------------------------------------------------------


def _kitti_base(root: Path, split: str) -> Path:
    return root / split if (root / split).is_dir() else root


def parse_kitti_road(root: Path, split: str = "training") -> list[FrameRecord]:
    """KITTI road (root = data_road): <split>/image_2/<cat>_<id>.png, gt_image_2/<cat>_road_<id>.png, calib/."""
    base = _kitti_base(root, split)
    images = _need_dir(base / "image_2", "KITTI image_2")
    gt_dir = base / "gt_image_2"
    out = []
    if gt_dir.is_dir():
        gts = sorted(p for p in gt_dir.iterdir() if re.fullmatch(r"[a-z]+_road_\d+\.png", p.name))
        for i, gt in enumerate(gts):
            cat, _, num = gt.stem.split("_")
            img = _first_existing(images / f"{cat}_{num}.png", images / f"{num}.png")
            if img is None:
                raise DataError(f"no image for ground truth {gt.name}", images)
            calib = _first_existing(base / "calib" / f"{img.stem}.txt")
            out.append(
                FrameRecord(
                    f"{cat}_{num}",
                    cat,
                    i,
                    image=img,
                    labels=gt,
                    label_format="kitti-road",
                    calibration=_kitti_lidar_loader(calib),
                    meta={"kitti_name": f"{cat}_road_{num}"},
                )
            )
    else:
        for i, img in enumerate(_images(images)):
            cat, _, num = img.stem.rpartition("_")
            calib = _first_existing(base / "calib" / f"{img.stem}.txt")
            out.append(
                FrameRecord(
                    img.stem,
                    cat or "kitti",
                    i,
                    image=img,
                    calibration=_kitti_lidar_loader(calib),
                    meta={"kitti_name": f"{cat}_road_{num}" if cat else f"road_{num}"},
                )
            )
    return out


def _kitti_lidar_loader(path: Path | None) -> Callable[[], LidarCameraCalibration] | None:
    if path is None:
        return None
    return lambda: cal.load_lidar_camera(path, camera=2)


def parse_kitti_object(root: Path, split: str = "training") -> list[FrameRecord]:
    """KITTI object: [<split>/]image_2/NNNNNN.png, velodyne/NNNNNN.bin, calib/NNNNNN.txt
    (+ velodyne_labels/NNNNNN.label as the simulator writes them)."""
    base = _kitti_base(root, split)
    images = _need_dir(base / "image_2", "KITTI image_2")
    out = []
    for i, img in enumerate(_images(images)):
        stem = img.stem
        out.append(
            FrameRecord(
                stem,
                "kitti",
                i,
                image=img,
                right=_first_existing(base / "image_3" / img.name),
                calibration=_kitti_lidar_loader(_first_existing(base / "calib" / f"{stem}.txt")),
                points=_first_existing(base / "velodyne" / f"{stem}.bin"),
                point_labels=_first_existing(base / "velodyne_labels" / f"{stem}.label"),
                labels=_first_existing(base / "gt_image_2" / f"um_road_{stem}.png"),
                label_format="kitti-road",
                meta={"kitti_name": f"um_road_{stem}"},
            )
        )
    return out


def parse_kitti_raw(root: Path) -> list[FrameRecord]:
    """KITTI raw drive (…_sync): image_02/data/*.png, velodyne_points/data/*.bin; calib_cam_to_cam.txt and
    calib_velo_to_cam.txt in the drive folder or its parent (the date folder)."""
    images = _need_dir(root / "image_02" / "data", "KITTI raw image_02/data")
    cam = _first_existing(root / "calib_cam_to_cam.txt", root.parent / "calib_cam_to_cam.txt")
    velo = _first_existing(root / "calib_velo_to_cam.txt", root.parent / "calib_velo_to_cam.txt")
    loader = None
    if cam is not None and velo is not None:
        loader = functools.partial(_kitti_raw_lidar, cam, velo)
    out = []
    for i, img in enumerate(_images(images)):
        out.append(
            FrameRecord(
                img.stem,
                root.name,
                i,
                image=img,
                right=_first_existing(root / "image_03" / "data" / img.name),
                points=_first_existing(root / "velodyne_points" / "data" / f"{img.stem}.bin"),
                calibration=loader,
            )
        )
    return out


@functools.lru_cache(maxsize=16)
def _kitti_raw_lidar(cam_path: Path, velo_path: Path) -> LidarCameraCalibration:
    c = cal.read_kitti_raw_cam_to_cam(cam_path)
    v = cal.read_kitti_raw_rigid(velo_path)
    R = np.eye(4)
    R[:3, :3] = c.cameras[0].R_rect
    cam2 = c.cameras[2]
    return LidarCameraCalibration(P=cam2.P_rect, T_cam_lidar=R @ v.T, image_size=cam2.S_rect)


# -- waterseg's own layout and plain folders -------------------------------------------------------


def parse_sim(root: Path) -> list[FrameRecord]:
    """The simulator's layout: a frame exists once its meta/NNNNNN.json (the commit file) is there."""
    meta_dir = _need_dir(root / "meta", "waterseg-layout meta")
    stereo = _first_existing(root / "calibration" / "stereo.yaml")
    lidar = _first_existing(root / "calibration" / "lidar_to_left.txt")
    in_water = sim_in_water(root / "instances.json")
    seq = root.name
    out = []
    for i, meta_path in enumerate(sorted(meta_dir.glob("*.json"))):
        stem = meta_path.stem
        meta = read_json(meta_path)
        try:
            plane = Plane(np.asarray(meta["plane"]["normal"], float), float(meta["plane"]["d"]))
            hz = meta["horizon"]
            att = meta["attitude"]
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"malformed frame metadata ({exc})", meta_path) from None
        boxes = np.array(
            [[o["x0"], o["y0"], o["x1"], o["y1"]] for o in meta.get("obstacles", [])], np.int64
        ).reshape(-1, 4)
        rec_meta = {
            "plane": plane,
            "horizon": HorizonLine(hz["a"], hz["b"], hz["c"]),
            "attitude": Attitude(
                math.radians(att["roll_deg"]), math.radians(att["pitch_deg"]), att["height"]
            ),
            "water_edge": [np.asarray(p, float) for p in meta.get("water_edge_polylines", [])],
            "obstacles": boxes,
            "timestamp_ns": meta.get("timestamp_ns"),
            "depth": root / "depth" / f"{stem}.npy",
        }
        instances = _first_existing(root / "instances" / f"{stem}.png")
        if instances is not None and in_water is not None:  # the obstacles on the water: LaRS' dynamic ones
            rec_meta["instances"] = {"kind": "simulator", "mask": instances, "dynamic": in_water}
        out.append(
            FrameRecord(
                stem,
                seq,
                i,
                image=_first_existing(root / "left" / f"{stem}.png", root / "left" / f"{stem}.jpg"),
                right=_first_existing(root / "right" / f"{stem}.png", root / "right" / f"{stem}.jpg"),
                labels=_first_existing(root / "labels" / f"{stem}.png"),
                label_format="labels",
                calibration=_cached_stereo(stereo) if stereo else None,
                points=_first_existing(root / "lidar" / f"{stem}.bin"),
                point_labels=_first_existing(root / "lidar" / f"{stem}.label"),
                meta=rec_meta,
            )
        )
    if lidar is not None:
        for r in out:
            r.meta["lidar_calibration"] = lidar
    return out


def parse_folder(root: Path) -> list[FrameRecord]:
    """Plain images in ``root`` (or root/images) with optional masks in root/masks (same stem; label values
    0/1/2/255, or 0/1 / 0/255 binary water masks)."""
    images = root / "images" if (root / "images").is_dir() else root
    paths = _images(_need_dir(images, "image"))
    if not paths:
        raise DataError("no images found", images)
    out = []
    for i, img in enumerate(paths):
        mask = _first_existing(root / "masks" / f"{img.stem}.png", root / "masks" / f"{img.stem}m.png")
        fmt = "labels"
        if mask is not None:
            from waterseg.io import read_image

            values = set(np.unique(read_image(mask, grey=True)).tolist())
            if values <= {0, 255} or values <= {0, 1}:
                fmt = "binary-water"  # 1 or 255 = water, 0 = not water
        out.append(FrameRecord(img.stem, root.name, i, image=img, labels=mask, label_format=fmt))
    return out


#: dataset name -> parser(root, **options)
PARSERS: Registry[Callable[..., list[FrameRecord]]] = Registry(
    "dataset",
    {
        "mastr1325": parse_mastr,
        "oasis": parse_oasis,
        "lars": parse_lars,
        "mods": parse_mods,
        "modd2": parse_modd2,
        "kitti-road": parse_kitti_road,
        "kitti-object": parse_kitti_object,
        "kitti-raw": parse_kitti_raw,
        "sim": parse_sim,
        "folder": parse_folder,
    },
)
