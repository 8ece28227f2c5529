"""``waterseg run stereo``: a whole sequence (folder layout or ROS bag) through the stereo pipeline, with
every output a user needs, written atomically, resumable.

Inputs (``layout``, detected when "auto"):
- ``modd2``: video_data/<seq>/frames/NNNNNNNN{L,R}.jpg + calibration.yaml per sequence (MODD2, MODS-style);
- ``sim``: the simulator's own layout (left/, right/, meta/, calibration/stereo.yaml);
- ``stereo-folder``: left/ and right/ folders of images paired by sorted order (+ ``--calib`` or a
  calibration.yaml / calib.yaml / calib.txt beside them);
- ``bag``: a ROS 1 bag, ROS 2 folder or MCAP file (topics given or guessed from "left" / "right").

Outputs in ``out``:
- masks: ``<seq>/<frame>.png`` class ids 0 obstacle / 1 water / 2 sky (``mask_format="ids"``, what
  ``waterseg eval --predictions out`` reads), or MODS colours ``<method>/<seq>/<frame>.png``, or LaRS
  palette ``<frame>.png``;
- ``frames.jsonl``: one JSON line per frame (id, status, stages, plane, horizon, attitude, obstacles,
  stage timings), appended and flushed per frame;
- ``overlays/<seq>/<frame>.jpg``, ``bev/<seq>/<frame>.png``, ``video.mp4`` (or .gif);
- ``variants/{rwps,point}/<seq>/<frame>.png``: the RWPS-alone and point-prompt masks (``variants=True``);
- ``config.yaml`` and ``summary.json`` (statuses, mean stage timings, frames per second, version).

A frame that cannot be read or processed is logged with status "unreadable" / "failed" and an error,
and the run goes on. ``resume=True`` keeps the frames already logged (and whose mask exists) and
continues after them; the tracker is warmed up on the ``warmup`` frames before the first new one.
"""

from __future__ import annotations

import json
import re
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from waterseg._version import __version__
from waterseg.classes import Label
from waterseg.config import dump_yaml, to_dict
from waterseg.errors import ConfigError, DataError, WatersegError
from waterseg.io import atomic_write_bytes, atomic_write_text, dumps_json, read_image, write_image
from waterseg.results import FrameResult
from waterseg.types import Attitude, HorizonLine, StereoCalibration

__all__ = [
    "LAYOUTS",
    "LIDAR_LAYOUTS",
    "FrameData",
    "FrameRef",
    "detect_layout",
    "lidar_frames",
    "mono_frames",
    "run_lidar",
    "run_mono",
    "run_sequence",
    "run_stereo",
    "stereo_frames",
]

LAYOUTS = ("auto", "modd2", "sim", "stereo-folder", "bag")
#: ids: <seq>/<frame>.png class ids (waterseg eval); mods: MODS colours under <method>/; lars: LaRS palette;
#: kitti: KITTI-road <cat>_road_<id>.png water probabilities 0-255
MASK_FORMATS = ("ids", "mods", "lars", "kitti")
_IMAGE = re.compile(r".*\.(png|jpg|jpeg|bmp|tif|tiff)$", re.IGNORECASE)
_BAG_SUFFIXES = (".bag", ".mcap", ".db3")


@dataclass
class FrameData:
    """What a pipeline needs of one frame: the (left) image and, per pipeline, the right image or the
    LiDAR points (N, 4), the calibration and an optional IMU attitude."""

    image: np.ndarray
    right: np.ndarray | None = None
    points: np.ndarray | None = None
    calibration: Any = None
    imu: Attitude | None = None
    horizon: HorizonLine | None = None  # an IMU horizon in the image's pixels (mono)


@dataclass
class FrameRef:
    """One frame of a source; ``load()`` reads it (raises DataError for a bad file)."""

    id: str
    sequence: str
    stem: str
    index: int
    load: Callable[[], FrameData]
    kitti_name: str | None = None  # <cat>_road_<id>, for the KITTI-road mask format


def detect_layout(path: Path) -> str:
    if path.is_file() and path.suffix.lower() in _BAG_SUFFIXES:
        return "bag"
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "bag"
        if (path / "video_data").is_dir():
            return "modd2"
        if (path / "meta").is_dir() and (path / "left").is_dir():
            return "sim"
        if (path / "left").is_dir() and (path / "right").is_dir():
            return "stereo-folder"
    if not path.exists():
        raise DataError("input not found", path)
    raise DataError(
        "cannot tell the input's layout (expected a ROS bag, video_data/ (MODD2), the simulator's layout, "
        "or left/ and right/ folders); pass --layout",
        path,
    )


def _load_calibration(path: Path) -> StereoCalibration:
    from waterseg.calibration import load_stereo
    from waterseg.errors import CalibrationError

    try:
        return load_stereo(path)
    except CalibrationError:
        raise
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read calibration: {exc}", path) from None


def _record_frames(ds: Any, to_data: Callable[[Any], FrameData]) -> Iterator[FrameRef]:
    """One FrameRef per record of a Dataset; ``to_data(sample)`` makes the pipeline's FrameData."""
    for rec in ds.records:
        stem = Path(rec.image).stem if rec.image is not None else rec.id

        def load(rec: Any = rec) -> FrameData:
            return to_data(ds.load(rec))

        yield FrameRef(rec.id, rec.sequence, stem, rec.index, load, rec.meta.get("kitti_name"))


def _dataset_frames(name: str, root: Path, calib: StereoCalibration | None) -> Iterator[FrameRef]:
    from waterseg.data import open_dataset

    def to_data(sample: Any) -> FrameData:
        if sample.right is None:
            raise DataError(
                f"frame {sample.id} has no right image", sample.record.image if sample.record else None
            )
        cal = calib if calib is not None else sample.calibration
        return FrameData(
            sample.image, right=sample.right, calibration=cal if isinstance(cal, StereoCalibration) else None
        )

    return _record_frames(open_dataset(name, root), to_data)


def _folder_frames(root: Path, calib: StereoCalibration | None) -> Iterator[FrameRef]:
    lefts = sorted(p for p in (root / "left").iterdir() if _IMAGE.match(p.name))
    rights = sorted(p for p in (root / "right").iterdir() if _IMAGE.match(p.name))
    if not lefts:
        raise DataError("no images in left/", root)
    if len(lefts) != len(rights):
        raise DataError(f"{len(lefts)} left but {len(rights)} right images", root)
    if calib is None:
        for name in ("calibration.yaml", "calib.yaml", "calib.txt", "calibration.txt"):
            if (root / name).is_file():
                calib = _load_calibration(root / name)
                break
    if calib is None:
        raise ConfigError(f"{root}: no calibration found beside left/ and right/; pass --calib FILE")
    for i, (lp, rp) in enumerate(zip(lefts, rights, strict=True)):

        def load(lp: Path = lp, rp: Path = rp) -> FrameData:
            return FrameData(read_image(lp), right=read_image(rp), calibration=calib)

        yield FrameRef(lp.stem, "", lp.stem, i, load)


def _bag_frames(
    path: Path, calib: StereoCalibration | None, topics: dict[str, str | None]
) -> Iterator[FrameRef]:
    from waterseg.data.rosbag import bag_topics, read_bag

    found = bag_topics(path)
    images = [t for t, ty in found.items() if ty.endswith(("/Image", "/CompressedImage"))]
    infos = [t for t, ty in found.items() if ty.endswith("/CameraInfo")]

    def guess(side: str, pool: list[str]) -> str | None:
        hits = [t for t in pool if side in t.lower()]
        return hits[0] if len(hits) == 1 else None

    left = topics.get("left") or guess("left", images)
    right = topics.get("right") or guess("right", images)
    if left is None or right is None:
        raise ConfigError(
            f"{path}: cannot tell the left / right image topics among {images}; pass --left-topic/--right-topic"
        )
    li = topics.get("left_info") or (guess("left", infos) if calib is None else None)
    ri = topics.get("right_info") or (guess("right", infos) if calib is None else None)
    for i, frame in enumerate(read_bag(path, left, right, left_info=li, right_info=ri)):
        stem = f"{i:06d}"

        def load(frame: Any = frame) -> FrameData:
            if frame.right is None:
                raise DataError(
                    f"bag frame at {frame.timestamp_ns} ns has no right image within the tolerance", path
                )
            return FrameData(
                frame.left,
                right=frame.right,
                calibration=calib if calib is not None else frame.stereo_calibration,
            )

        yield FrameRef(stem, path.stem, stem, i, load)


def stereo_frames(
    path: str | Path,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
) -> tuple[str, Iterator[FrameRef]]:
    """(layout, frames) of a stereo input; ``calib`` overrides the calibration found in the layout."""
    path = Path(path)
    if layout not in LAYOUTS:
        raise ConfigError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    if layout == "auto":
        layout = detect_layout(path)
    cal = _load_calibration(Path(calib)) if calib is not None else None
    if layout in ("modd2", "sim"):
        return layout, _dataset_frames(layout, path, cal)
    if layout == "stereo-folder":
        return layout, _folder_frames(path, cal)
    return layout, _bag_frames(path, cal, topics or {})


# -- outputs -----------------------------------------------------------------------------------------


def _rel(sequence: str, stem: str, ext: str) -> Path:
    return Path(sequence) / f"{stem}{ext}" if sequence else Path(f"{stem}{ext}")


def _mask_path(out: Path, ref: FrameRef, mask_format: str, method: str) -> Path:
    if mask_format == "mods":
        return out / method / _rel(ref.sequence, ref.stem, ".png")
    if mask_format == "lars":
        return out / f"{ref.stem}.png"
    if mask_format == "kitti":
        return out / f"{ref.kitti_name or 'um_road_' + ref.stem}.png"
    return out / _rel(ref.sequence, ref.stem, ".png")


def _write_mask(
    path: Path, labels: np.ndarray, mask_format: str, water_prob: np.ndarray | None = None
) -> None:
    from waterseg.data.predictions import LARS_COLORS, MODS_COLORS, _colorize

    if mask_format == "kitti":  # the KITTI-road devkit reads the water (road) probability as 0-255 grey
        p = water_prob if water_prob is not None else (labels == Label.WATER).astype(np.float32)
        write_image(path, np.clip(np.rint(np.asarray(p, np.float64) * 255), 0, 255).astype(np.uint8))
    elif mask_format == "mods":
        write_image(path, _colorize(labels, MODS_COLORS))
    elif mask_format == "lars":
        write_image(path, _colorize(labels, LARS_COLORS))
    else:
        write_image(path, labels)


def _read_log(path: Path) -> list[dict[str, Any]]:
    """The records of a frame log; a torn last line (an interrupted append) is dropped."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def run_stereo(
    input: str | Path,
    out: str | Path,
    config: Any = None,
    *,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
    variants: bool = False,
    **options: Any,
) -> dict[str, Any]:
    """Run the stereo pipeline over ``input`` and write everything to ``out``; returns the summary.
    Options: mask_format, method, overlays, bev, video, resume, warmup, max_frames, progress."""
    import dataclasses

    from waterseg.stereo.pipeline import StereoPipelineConfig, StereoWaterSegmenter

    cfg: StereoPipelineConfig = config or StereoPipelineConfig()
    if variants and not cfg.variants:
        cfg = dataclasses.replace(cfg, variants=True)
    layout, frames = stereo_frames(input, layout, calib, topics)

    def make(cal: Any) -> Any:
        if not isinstance(cal, StereoCalibration):
            raise ConfigError("no stereo calibration for this frame (pass --calib FILE)")
        return StereoWaterSegmenter(cal, cfg)

    def step(seg: Any, data: FrameData, id: str) -> FrameResult:
        if data.right is None:
            raise DataError(f"frame {id} has no right image")
        want = tuple(seg.calibration.image_size)
        got = (data.image.shape[1], data.image.shape[0])
        if want != got:  # a set-up error: every frame would fail alike
            raise ConfigError(
                f"the calibration is for {want[0]}x{want[1]} images but frame {id} is {got[0]}x{got[1]}; "
                "pass the calibration of this camera (--calib)"
            )
        return seg.step(data.image, data.right, data.imu, id)

    return run_sequence(frames, make, step, out, cfg, layout, Path(input), **options)


LIDAR_LAYOUTS = ("auto", "kitti-object", "kitti-raw", "bag")


def _load_lidar_calibration(path: Path) -> Any:
    from waterseg.calibration import load_lidar_camera

    return load_lidar_camera(path)


def lidar_frames(
    path: str | Path,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
) -> tuple[str, Iterator[FrameRef]]:
    """(layout, frames) of a camera + LiDAR input: KITTI object (and the simulator's kitti layout), a KITTI
    raw drive, or a bag with an image and a PointCloud2 topic (``calib`` then required)."""
    path = Path(path)
    if layout not in LIDAR_LAYOUTS:
        raise ConfigError(f"unknown layout {layout!r}; choose one of {', '.join(LIDAR_LAYOUTS)}")
    if layout == "auto":
        if (path.is_file() and path.suffix.lower() in _BAG_SUFFIXES) or (path / "metadata.yaml").is_file():
            layout = "bag"
        elif (path / "image_02").is_dir() and (path / "velodyne_points").is_dir():
            layout = "kitti-raw"
        elif path.is_dir() and ((path / "image_2").is_dir() or (path / "training" / "image_2").is_dir()):
            layout = "kitti-object"
        elif not path.exists():
            raise DataError("input not found", path)
        else:
            raise DataError(
                "cannot tell the input's layout (KITTI object / raw or a ROS bag); pass --layout", path
            )
    cal = _load_lidar_calibration(Path(calib)) if calib is not None else None
    if layout == "bag":
        if cal is None:
            raise ConfigError(f"{path}: a bag needs --calib (the LiDAR-to-camera calibration)")
        return layout, _bag_lidar_frames(path, cal, topics or {})
    from waterseg.data import open_dataset

    ds = open_dataset(layout, path)

    def to_data(sample: Any) -> FrameData:
        if sample.points is None:
            raise DataError(
                f"frame {sample.id} has no LiDAR scan", sample.record.image if sample.record else None
            )
        size = (sample.image.shape[1], sample.image.shape[0])
        c = cal.with_image_size(size) if cal else sample.lidar_calibration
        return FrameData(sample.image, points=sample.points, calibration=c)

    return layout, _record_frames(ds, to_data)


def _bag_lidar_frames(path: Path, calib: Any, topics: dict[str, str | None]) -> Iterator[FrameRef]:
    from waterseg.data.rosbag import bag_topics, read_bag

    found = bag_topics(path)
    images = [t for t, ty in found.items() if ty.endswith(("/Image", "/CompressedImage"))]
    clouds = [t for t, ty in found.items() if ty.endswith("/PointCloud2")]
    image = topics.get("left") or (images[0] if len(images) == 1 else None)
    cloud = topics.get("points") or (clouds[0] if len(clouds) == 1 else None)
    if image is None or cloud is None:
        raise ConfigError(f"{path}: pass --image-topic and --points-topic (images {images}, clouds {clouds})")
    for i, frame in enumerate(read_bag(path, image, points=cloud)):
        stem = f"{i:06d}"

        def load(frame: Any = frame) -> FrameData:
            if frame.points is None:
                raise DataError(
                    f"bag frame at {frame.timestamp_ns} ns has no point cloud within the tolerance", path
                )
            c = calib.with_image_size((frame.left.shape[1], frame.left.shape[0]))
            return FrameData(frame.left, points=frame.points, calibration=c)

        yield FrameRef(stem, path.stem, stem, i, load)


def run_lidar(
    input: str | Path,
    out: str | Path,
    checkpoint: str | Path,
    *,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
    device: str = "cpu",
    **options: Any,
) -> dict[str, Any]:
    """The camera + LiDAR network over ``input``: the same outputs as :func:`run_stereo` (no bird's-eye
    view: there is no water plane)."""
    import waterseg.models  # noqa: F401 - without torch: a DependencyError naming the nn extra, first
    from waterseg.lidar import LidarCameraWaterSegmenter

    layout, frames = lidar_frames(input, layout, calib, topics)
    info = {"checkpoint": str(checkpoint), "device": device}

    def make(cal: Any) -> Any:
        if cal is None:
            raise ConfigError("no LiDAR-to-camera calibration for this frame (pass --calib FILE)")
        return LidarCameraWaterSegmenter(checkpoint, cal, device=device)

    def step(seg: Any, data: FrameData, id: str) -> FrameResult:
        if data.points is None:
            raise DataError(f"frame {id} has no LiDAR points")
        return seg.step(data.image, data.points, id)

    options.setdefault("bev", False)
    return run_sequence(frames, make, step, out, info, layout, Path(input), **options)


# -- single camera ----------------------------------------------------------------------------------

#: folders of a dataset root that hold labels or IMU masks, not camera images (skipped by a folder input)
_LABEL_DIR = re.compile(
    r"(^|.*/)(masks?|labels?|imus?|semantic_masks|panoptic_masks|annotations|[^/]*_masks?|ground_?truth)(/.*)?$",
    re.IGNORECASE,
)
_VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


def _imu_lookup(imu: Path | None) -> Callable[[str], HorizonLine | None]:
    """stem -> the horizon of ``imu/<stem>.png`` (WaSR's IMU masks: non-zero below the horizon), if any."""
    if imu is None:
        return lambda stem: None
    if not imu.is_dir():
        raise DataError("IMU mask folder not found", imu)
    from waterseg.pipelines.mono import imu_horizon_from_mask

    def get(stem: str) -> HorizonLine | None:
        for ext in (".png", ".jpg", ".bmp"):
            p = imu / f"{stem}{ext}"
            if p.is_file():
                return imu_horizon_from_mask(p)
        return None

    return get


def _video_frames(path: Path) -> Iterator[FrameRef]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DataError("cannot open video (corrupt or unsupported codec)", path)
    expected = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    ok, first = cap.read()
    if not ok or first is None:
        cap.release()
        raise DataError("cannot decode any frame of the video (corrupt or unsupported codec)", path)
    return _iter_video(cap, first, expected, path)


def _iter_video(cap: Any, first: np.ndarray, expected: int, path: Path) -> Iterator[FrameRef]:
    import cv2

    i = 0
    frame: np.ndarray | None = first
    try:
        while frame is not None:
            rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            stem = f"{i:06d}"

            def load(rgb: np.ndarray = rgb) -> FrameData:
                return FrameData(rgb)

            yield FrameRef(stem, "", stem, i, load)
            i += 1
            ok, frame = cap.read()
            if not ok:
                frame = None
        if expected and i < expected - 1:  # the container promised more: the rest did not decode
            stem = f"{i:06d}"

            def broken() -> FrameData:
                raise DataError(f"frame {i} of {expected} (and those after it) could not be decoded", path)

            yield FrameRef(stem, "", stem, i, broken)
    finally:
        cap.release()


def mono_frames(
    path: str | Path, topic: str | None = None, imu: str | Path | None = None
) -> tuple[str, Iterator[FrameRef], int | None]:
    """(kind, frames, count) of a single-camera input: an image file, a folder of images (recursive; a
    sub-folder is a sequence), a video file, or a ROS bag (``topic``, or its one image topic). ``imu``: a
    folder of IMU horizon masks by image stem."""
    path = Path(path)
    if not path.exists():
        raise DataError("input not found", path)
    horizon_of = _imu_lookup(Path(imu) if imu is not None else None)
    if path.is_file() and _IMAGE.match(path.name):

        def one() -> Iterator[FrameRef]:
            def load() -> FrameData:
                return FrameData(read_image(path), horizon=horizon_of(path.stem))

            yield FrameRef(path.stem, "", path.stem, 0, load)

        return "image", one(), 1
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        files = sorted(
            p
            for p in path.rglob("*")
            if p.is_file()
            and _IMAGE.match(p.name)
            and not _LABEL_DIR.match(p.relative_to(path).parent.as_posix())
        )
        if not files:
            raise DataError("no images found (png, jpg, bmp, tif) in the folder or below it", path)

        def many() -> Iterator[FrameRef]:
            for i, f in enumerate(files):
                rel = f.relative_to(path)
                seq = rel.parent.as_posix() if rel.parent != Path(".") else ""

                def load(f: Path = f) -> FrameData:
                    return FrameData(read_image(f), horizon=horizon_of(f.stem))

                yield FrameRef(rel.with_suffix("").as_posix(), seq, f.stem, i, load)

        return "folder", many(), len(files)
    if path.is_file() and path.suffix.lower() in _VIDEO_SUFFIXES:
        import cv2

        cap = cv2.VideoCapture(str(path))
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0) if cap.isOpened() else 0
        cap.release()
        return "video", _video_frames(path), count or None
    if (path.is_file() and path.suffix.lower() in _BAG_SUFFIXES) or (path / "metadata.yaml").is_file():
        return "bag", _bag_mono_frames(path, topic), None
    raise DataError("not an image, a folder of images, a video file or a ROS bag", path)


def _bag_mono_frames(path: Path, topic: str | None) -> Iterator[FrameRef]:
    from waterseg.data.rosbag import bag_topics, read_bag

    found = bag_topics(path)
    images = [t for t, ty in found.items() if ty.endswith(("/Image", "/CompressedImage"))]
    if topic is None:
        if len(images) != 1:
            raise ConfigError(f"{path}: the bag has image topics {images}; pass --topic")
        topic = images[0]
    for i, frame in enumerate(read_bag(path, topic)):
        stem = f"{i:06d}"

        def load(frame: Any = frame) -> FrameData:
            if frame.left is None:
                raise DataError(f"bag frame at {frame.timestamp_ns} ns could not be decoded", path)
            return FrameData(frame.left)

        yield FrameRef(stem, "", stem, i, load)


def run_mono(
    input: str | Path,
    out: str | Path,
    config: Any = None,
    *,
    topic: str | None = None,
    imu: str | Path | None = None,
    **options: Any,
) -> dict[str, Any]:
    """The learned appearance network over a single-camera input (see :func:`mono_frames`): class-id
    masks at ``out/masks/<path relative to the input>.png`` (a single image: ``out/masks/<stem>.png``; video
    and bag frames: ``out/masks/<6-digit index>.png``), water probabilities under ``water_prob/``, overlays,
    frames.jsonl, a video and summary.json, as the other runs."""
    from waterseg.pipelines.mono import MonoPipelineConfig, MonoWaterSegmenter

    cfg: MonoPipelineConfig = config or MonoPipelineConfig()
    kind, frames, _count = mono_frames(input, topic, imu)
    seg = MonoWaterSegmenter(cfg)  # built before the first frame: a bad checkpoint is a set-up error

    def make(cal: Any) -> Any:
        return seg

    def step(s: Any, data: FrameData, id: str) -> FrameResult:
        return s.step(data.image, data.horizon, id)

    options.setdefault("bev", False)
    options.setdefault("water_prob", True)
    options.setdefault("mask_dir", "masks")
    return run_sequence(frames, make, step, out, cfg, kind, Path(input), **options)


def run_sequence(
    frames: Any,
    make: Callable[[Any], Any],
    step: Callable[[Any, FrameData, str], FrameResult],
    out: str | Path,
    cfg: Any,
    layout: str,
    input: Path,
    *,
    mask_format: str = "ids",
    method: str = "waterseg",
    overlays: bool = True,
    bev: bool = True,
    video: str = "mp4",
    resume: bool = False,
    warmup: int = 10,
    max_frames: int | None = None,
    progress: Callable[[FrameRef, FrameResult], None] | None = None,
    mask_dir: str = "",
    water_prob: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """The loop every ``waterseg run`` shares: frames -> ``step(make(calibration), data, id)`` -> sinks.
    ``make`` builds a pipeline for a calibration (again when the calibration changes); a pipeline with
    ``reset()`` is reset at each new sequence."""
    from waterseg.viz import render_bev, render_result, write_video

    if mask_format not in MASK_FORMATS:
        raise ConfigError(f"unknown mask format {mask_format!r} ({', '.join(MASK_FORMATS)})")
    if video not in ("mp4", "gif", "none"):
        raise ConfigError(f"unknown video format {video!r} (mp4, gif or none)")
    out = Path(out)
    _prepare_output(out, resume, overwrite)
    log_path = out / "frames.jsonl"
    previous = _read_log(log_path) if resume else []

    def finished(r: dict[str, Any]) -> bool:
        """A kept frame: processed (an unreadable / failed one is tried again) with a whole mask."""
        if r.get("status") in ("unreadable", "failed"):
            return False
        mask = (
            out / str(r["mask"])
            if r.get("mask")
            else _mask_path(out / mask_dir, _ref_of(r), mask_format, method)
        )
        return _whole_image(mask)

    done = {r["id"]: r for r in previous if finished(r)}
    kept = [r for r in previous if r.get("id") in done]
    atomic_write_text(log_path, "".join(dumps_json(r) + "\n" for r in kept))
    atomic_write_text(out / "config.yaml", dump_yaml(cfg))
    seg: Any = None
    seg_calib: Any = None
    sequence: str | None = None
    history: list[FrameRef] = []
    records: list[dict[str, Any]] = list(kept)
    overlay_files: list[str] = [str(r["overlay"]) for r in kept if r.get("overlay")]
    t_start = time.perf_counter()
    processed = 0
    try:
        with log_path.open("a", encoding="utf-8") as log:
            for n, ref in enumerate(frames):
                if max_frames is not None and n >= max_frames:
                    break
                if ref.sequence != sequence:
                    sequence = ref.sequence
                    history = []
                    if seg is not None and hasattr(seg, "reset"):
                        seg.reset()
                if ref.id in done:
                    history.append(ref)
                    continue
                try:
                    data = ref.load()
                except (DataError, OSError) as exc:
                    rec = {
                        "id": ref.id,
                        "index": ref.index,
                        "sequence": ref.sequence,
                        "stem": ref.stem,
                        "status": "unreadable",
                        "error": str(exc),
                    }
                    log.write(dumps_json(rec) + "\n")
                    log.flush()
                    records.append(rec)
                    history.append(ref)
                    continue
                if seg is None or data.calibration != seg_calib:
                    # building the pipeline is set-up: a missing or unsafe weights file, a missing calibration
                    # end the run here with their error instead of failing every frame alike
                    seg = make(data.calibration)
                    seg_calib = data.calibration
                    if resume and history:  # rebuild the temporal state from the frames before this one
                        for old in history[-warmup:]:
                            try:
                                step(seg, old.load(), old.id)
                            except (WatersegError, ValueError, OSError):
                                continue
                t0 = time.perf_counter()
                try:
                    result = step(seg, data, ref.id)
                except ConfigError:
                    raise  # a set-up error (a calibration that does not fit the images): end the run
                except (WatersegError, ValueError) as exc:
                    result = FrameResult.failed(
                        data.image.shape[:2], "failed", f"{type(exc).__name__}: {exc}", ref.index, ref.id
                    )
                result.timings["total"] = time.perf_counter() - t0
                result.index = ref.index
                rec = result.log_record() | {"sequence": ref.sequence, "stem": ref.stem}
                mask_path = _mask_path(out / mask_dir, ref, mask_format, method)
                _write_mask(mask_path, result.labels, mask_format, result.water_prob)
                rec["mask"] = str(mask_path.relative_to(out))
                rec["mask_format"] = mask_format
                if overlays:
                    p = out / "overlays" / _rel(ref.sequence, ref.stem, ".jpg")
                    write_image(p, render_result(data.image, result), jpeg_quality=90)
                    overlay_files.append(str(p.relative_to(out)))
                    rec["overlay"] = overlay_files[-1]
                if water_prob:
                    p = out / "water_prob" / _rel(ref.sequence, ref.stem, ".png")
                    write_image(p, np.clip(np.rint(result.water_prob * 255), 0, 255).astype(np.uint8))
                    rec["water_prob"] = str(p.relative_to(out))
                if bev and result.bev is not None:
                    p = out / "bev" / _rel(ref.sequence, ref.stem, ".png")
                    write_image(p, render_bev(result.bev))
                    rec["bev"] = str(p.relative_to(out))
                if (
                    result.point_water_prob is not None
                ):  # the network's own per-point answer (waterseg eval reads it)
                    p = out / "points" / _rel(ref.sequence, ref.stem, ".bin")
                    atomic_write_bytes(p, np.asarray(result.point_water_prob, "<f4").tobytes())
                    rec["points_file"] = str(p.relative_to(out))
                for name, mask in result.variants.items():
                    lab = result.labels.copy()
                    lab[lab == Label.WATER] = Label.OBSTACLE
                    lab[mask] = Label.WATER
                    _write_mask(out / "variants" / name / _rel(ref.sequence, ref.stem, ".png"), lab, "ids")
                log.write(dumps_json(rec) + "\n")
                log.flush()
                records.append(rec)
                history.append(ref)
                processed += 1
                if progress is not None:
                    progress(ref, result)
    except WatersegError:
        if not records:  # a set-up error before the first frame leaves no run behind
            log_path.unlink(missing_ok=True)
            (out / "config.yaml").unlink(missing_ok=True)
        raise
    wall = time.perf_counter() - t_start
    summary = _summary(records, cfg, layout, input, out, wall, processed)
    present = [out / f for f in overlay_files if (out / f).is_file()]
    if len(present) < len(overlay_files):
        summary["overlays_missing"] = len(overlay_files) - len(present)
    if video != "none" and present:
        vpath = out / f"video.{video}"
        try:
            write_video(present, vpath)
            summary["video"] = vpath.name
        except (OSError, ValueError, DataError) as exc:
            summary["video_error"] = str(exc)
    atomic_write_text(out / "summary.json", dumps_json(summary, indent=2))
    return summary


#: what a run writes in its output folder (``overwrite`` removes exactly these, never anything else)
_OUTPUT_KEYS = ("mask", "overlay", "bev", "water_prob", "points_file")
_OUTPUT_FILES = ("frames.jsonl", "summary.json", "config.yaml", "video.mp4", "video.gif")


def _prepare_output(out: Path, resume: bool, overwrite: bool) -> None:
    """Create ``out``; refuse to mix runs: a folder holding an earlier run needs ``resume`` (continue it) or
    ``overwrite`` (remove that run's own files first)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a folder")
    log = out / "frames.jsonl"
    if log.is_file() and not resume:
        if not overwrite:
            raise ConfigError(
                f"--out {out} holds an earlier run (frames.jsonl); pass --resume to continue it or "
                "--overwrite to replace it"
            )
        for rec in _read_log(log):
            for key in _OUTPUT_KEYS:
                if rec.get(key):
                    p = (out / str(rec[key])).resolve()
                    if p.is_file() and out.resolve() in p.parents:
                        p.unlink()
        for name in _OUTPUT_FILES:
            (out / name).unlink(missing_ok=True)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".waterseg-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise DataError(f"cannot write the output folder ({exc.strerror or exc})", out) from None


def _whole_image(path: Path) -> bool:
    """The file is there, not empty, and decodes (a truncated PNG does not)."""
    if not path.is_file() or path.stat().st_size == 0:
        return False
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) is not None


def _ref_of(rec: dict[str, Any]) -> FrameRef:
    stem = str(rec.get("stem", rec.get("id", "")))
    return FrameRef(
        str(rec.get("id", "")), str(rec.get("sequence", "")), stem, int(rec.get("index", 0)), _no_load
    )


def _no_load() -> FrameData:
    raise DataError("a frame rebuilt from the log has no images")


def _summary(
    records: list[dict[str, Any]], cfg: Any, layout: str, input: Path, out: Path, wall: float, processed: int
) -> dict[str, Any]:
    statuses = Counter(str(r.get("status")) for r in records)
    stage_ms: dict[str, list[float]] = defaultdict(list)
    for r in records:
        for k, v in r.get("timings_ms", {}).items():
            stage_ms[k].append(float(v))
    mean_ms = {k: float(np.mean(v)) for k, v in stage_ms.items()}
    total = mean_ms.get("total")
    return {
        "waterseg_version": __version__,
        "input": str(input),
        "layout": layout,
        "output": str(out),
        "frames": len(records),
        "frames_processed_this_run": processed,
        "statuses": dict(sorted(statuses.items())),
        "failed_frames": [r["id"] for r in records if r.get("status") in ("unreadable", "failed")],
        "frames_succeeded": sum(1 for r in records if r.get("status") not in ("unreadable", "failed")),
        "mean_stage_ms": mean_ms,
        "frames_per_second": (1000.0 / total) if total else None,
        "wall_s_this_run": wall,
        "config": to_dict(cfg),
    }
