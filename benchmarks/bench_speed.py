"""Every pipeline's default and its backends, in one process, interleaved: stage times, frames per second,
and each stereo step's ratio to SGBM alone on the same frames (the number that carries to another CPU).

    python benchmarks/bench_speed.py [--rounds 3] [--frames 20] [--threads 2] [--only stereo,mono,lidar,run]

Rows:
- ``sgbm alone``: OpenCV's SGBM with the stereo default's parameters on the rectified frames: the floor
  every stereo row is measured against (``x SGBM``);
- ``stereo <preset> (<network backend>)``: ``StereoWaterSegmenter.step`` on 640x480 simulator frames
  (harbour-day, seed 1, held in memory): the default (``fused``; auto: the shipped INT8 network on
  OpenVINO where the openvino extra is installed), the same without the graph proposals (the network's
  verdict per pixel alone), with the network's own regions as the segments (``proposer=learned``: no
  second pass), with the network on torch (the frozen graph) and on onnxruntime fp32, and the
  core install's ``waterseg`` preset (no network); and the default stepped as ``waterseg run`` steps a
  sequence (``prefetch``: handed the next frame, whose network and proposals start once this frame's plane
  is fitted), its number the mean per frame of a round (its throughput: work moves between steps), the
  other rows' the median;
- ``mono (<backend>)``: ``MonoWaterSegmenter.step`` on real photos (oasis-dev, MaSTr1325 val: the
  network at 512x384): auto, torch, onnxruntime fp32, OpenVINO fp32; and the default stepped as ``waterseg
  run`` steps frames (handed the next ``lookahead`` frames first: on OpenVINO the network runs two frames
  at once), its number the mean per frame of a round;
- ``cm-unet (<backend>)``: the camera + LiDAR network at 640x320 with 16384 points (random weights: speed
  does not depend on them): torch, and onnxruntime with the point indices from compiled code (timed apart;
  the session's threads sleeping between runs, the default, and spinning, onnxruntime's own default);
  the indices alone, compiled and by the numpy FPS loop with one-thread cKDTree queries (the same indices);
- ``run mono``: the command end to end in its own process, on 128 photos at 512x384 (``--run-photos``:
  32 real photos under 128 names; decode, network, masks written) and on one photo (process start
  included), the default, ``--no-overlays`` and ``--backend torch``: its wall time (process start
  included), the step's frames per second (``summary.json``) and, for the many photos, end to end: the
  photos beyond the first over what they add to the one-photo run's wall in the same round, the median
  over three rounds (decode, network and every output written: masks, water probability, overlays, video).
Each round runs every row of a group once over the same frames, the rows' order rotating; a row's number
is the median over rounds of its median per frame (the first 3 frames of a round are a warm-up), and its
``x SGBM`` the median over rounds of its time over SGBM's in the same round. Prints a
table; writes benchmarks/results/speed.json (``--name``; with the CPU model and flags).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import cpu_info, export_appearance, random_cm_network, write_json

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
WARMUP = 3


@dataclasses.dataclass
class Row:
    name: str
    group: str
    run: Any  # (frame, the next frames: up to 2) -> dict of stage seconds ("step": the whole)
    rounds: list[dict[str, float]] = dataclasses.field(default_factory=list)
    #: a round's number per key: the median per frame, or the mean (a row that starts work for the next
    #: frame moves time between steps: its mean is its throughput)
    per_round: Any = np.median

    def median(self, key: str = "step") -> float:
        vals = [r[key] for r in self.rounds if key in r]
        return 1000 * float(np.median(vals)) if vals else float("nan")


def _timed(fn) -> Any:
    def run(frame: Any, _next: Any = None) -> dict[str, float]:
        t0 = time.perf_counter()
        out = fn(frame)
        step = time.perf_counter() - t0
        return {**(getattr(out, "timings", None) or {}), "step": step}

    return run


def _stereo_rows(frames: int, threads: int) -> tuple[list[Row], list[Any]]:
    from waterseg.geometry import compute_disparity, create_sgbm, create_sgbm_config
    from waterseg.sim import Simulator, create_config
    from waterseg.stereo import StereoWaterSegmenter, create_pipeline_config

    cfg = create_config("harbour-day", frames=frames, seed=1)
    cfg = dataclasses.replace(cfg, lidar=dataclasses.replace(cfg.lidar, enabled=False))
    sim = Simulator(cfg)
    data = [sim.frame(i) for i in range(frames)]
    nominal = {"nominal_height": cfg.camera.height_above_water}
    onnx = export_appearance()
    configs = {
        "stereo fused (default: auto)": ("fused", {}),
        "stereo fused, proposals after RWPS (auto)": ("fused", {"early_proposals": False}),
        "stereo fused, no graph proposals (auto)": ("fused", {"proposer": "none"}),
        "stereo fused, the network's own segments (auto)": ("fused", {"proposer": "learned"}),
        "stereo fused (torch)": ("fused", {"learned": {"backend": "torch"}}),
        "stereo fused (onnxruntime fp32)": ("fused", {"learned": {"weights": str(onnx)}}),
        "stereo waterseg (core, no network)": ("waterseg", {}),
        "stereo waterseg, proposals after RWPS": ("waterseg", {"early_proposals": False}),
    }
    rows = []
    for name, (preset, over) in configs.items():
        seg = StereoWaterSegmenter(sim.calibration, create_pipeline_config(preset, rwps=nominal, **over))
        rows.append(Row(name, "stereo", _timed(lambda f, s=seg: s.segment(f.left, f.right))))
    seg = StereoWaterSegmenter(sim.calibration, create_pipeline_config("fused", rwps=nominal))
    name = "stereo fused (default), as a run steps it: the next frame ahead"
    rows.insert(1, Row(name, "stereo", _ahead(seg), per_round=np.mean))
    base = create_pipeline_config("fused")
    matcher = create_sgbm(create_sgbm_config(base.sgbm, cfg.camera.width))

    def sgbm(f: Any, _next: Any = None) -> dict[str, float]:
        t0 = time.perf_counter()
        compute_disparity(f.left, f.right, matcher=matcher)
        return {"step": time.perf_counter() - t0}

    rows.insert(0, Row("sgbm alone", "stereo", sgbm))
    return rows, data


def _ahead(seg: Any, mono: bool = False) -> Any:
    """``step`` handed the frame and then the next ``lookahead`` ones first (``prefetch``), as ``waterseg
    run`` steps a sequence: stereo starts the next frame's network and proposals once this frame's plane is
    fitted, mono runs its network on the next frames (two at once on OpenVINO) while this one is
    post-processed."""
    from waterseg.types import Frame

    made: dict[int, Any] = {}  # one Frame per input frame: the step knows the frame it started by it

    def frame(f: Any) -> Any:
        if id(f) not in made:
            made[id(f)] = (
                Frame(f, id=str(len(made))) if mono else Frame(f.left, right=f.right, id=str(len(made)))
            )
        return made[id(f)]

    def run(f: Any, upcoming: Any = ()) -> dict[str, float]:
        seg.prefetch(frame(f))
        for nxt in upcoming[: getattr(seg, "lookahead", 1)]:
            seg.prefetch(frame(nxt))
        t0 = time.perf_counter()
        out = seg.step(frame(f))
        step = time.perf_counter() - t0
        return {**(out.timings or {}), "step": step}

    return run


def _photos(limit: int) -> list[np.ndarray]:
    import cv2

    from waterseg.io import read_image

    paths = sorted((REALDATA / "oasis-dev").glob("type*/*.jpg"))[::6]
    paths += sorted(p for p in (REALDATA / "mastr1325" / "images").glob("old_*"))[::2]
    if not paths:
        rng = np.random.default_rng(0)
        return [(rng.random((384, 512, 3)) * 255).astype(np.uint8) for _ in range(limit)]
    return [cv2.resize(read_image(p), (512, 384), interpolation=cv2.INTER_AREA) for p in paths[:limit]]


def _mono_rows(threads: int) -> list[Row]:
    from waterseg.mono import MonoPipelineConfig, MonoWaterSegmenter
    from waterseg.types import Frame

    onnx = export_appearance()
    configs = {
        "mono (default: auto)": MonoPipelineConfig(),
        "mono (torch)": MonoPipelineConfig(backend="torch"),
        "mono (onnxruntime fp32)": MonoPipelineConfig(weights=str(onnx)),
        "mono (openvino fp32)": MonoPipelineConfig(weights=str(onnx), backend="openvino"),
    }
    rows = []
    for name, cfg in configs.items():
        try:
            seg = MonoWaterSegmenter(cfg)
        except Exception as exc:  # an extra this install lacks: the row is left out, and says why
            print(f"{name}: left out ({exc})", flush=True)
            continue
        rows.append(Row(name, "mono", _timed(lambda img, s=seg: s.step(Frame(img)))))
    if rows and rows[0].name == "mono (default: auto)":
        seg = MonoWaterSegmenter(MonoPipelineConfig())
        name = "mono (default), as a run steps it: the next frames ahead"
        rows.insert(1, Row(name, "mono", _ahead(seg, mono=True), per_round=np.mean))
    return rows


def _cm_rows(work: Path) -> tuple[list[Row], list[Any]]:
    import torch
    from bench_cm import _timing_batch

    batch = _timing_batch()
    model, net, frame = random_cm_network(work, batch)

    def run_torch(_: Any, _next: Any = None) -> dict[str, float]:
        t0 = time.perf_counter()
        with torch.no_grad():
            model(batch)
        return {"step": time.perf_counter() - t0}

    import onnxruntime as ort

    from waterseg.lidar.onnx_runtime import OnnxCMNetwork

    spinning = OnnxCMNetwork(net.path)  # the same file, its session's threads spinning between runs
    opts = ort.SessionOptions()
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1")
    spinning.session = ort.InferenceSession(str(net.path), opts, providers=["CPUExecutionProvider"])

    def run_onnx(cm: Any) -> Any:
        def run(_: Any, _next: Any = None) -> dict[str, float]:
            timings: dict[str, float] = {}
            t0 = time.perf_counter()
            cm.infer(frame, timings)
            return {
                "step": time.perf_counter() - t0,
                "indices": timings["neighbourhoods"],
                "session": timings["network"],
            }

        return run

    def indices(compiled: bool) -> Any:
        def run(_: Any, _next: Any = None) -> dict[str, float]:
            t0 = time.perf_counter()
            net.indices(frame, compiled=compiled)
            return {"step": time.perf_counter() - t0}

        return run

    rows = [Row("cm-unet 640x320 16k points (torch)", "cm", run_torch)]
    rows.append(Row("cm-unet 640x320 16k points (onnxruntime)", "cm", run_onnx(net)))
    rows.append(Row("cm-unet 640x320 16k points (onnxruntime, threads spinning)", "cm", run_onnx(spinning)))
    rows.append(Row("cm point indices alone (compiled: fpsample, pykdtree)", "cm", indices(True)))
    rows.append(Row("cm point indices alone (numpy FPS, one-thread cKDTree)", "cm", indices(False)))
    return rows, [None] * 8


def _interleave(rows: list[Row], frames: list[Any], rounds: int) -> None:
    for r in range(rounds):
        k = r % len(rows)
        for row in rows[k:] + rows[:k]:
            per: dict[str, list[float]] = {}
            for i, f in enumerate(frames):
                t = row.run(f, frames[i + 1 : i + 3])
                if i >= WARMUP:
                    for key, v in t.items():
                        per.setdefault(key, []).append(v)
            row.rounds.append({key: float(row.per_round(v)) for key, v in per.items()})
        print(f"  round {r + 1}/{rounds} done", flush=True)


def _run_mono_cli(work: Path, photos: list[np.ndarray], n_photos: int) -> list[dict[str, Any]]:
    """``waterseg run mono`` in its own process: ``n_photos`` photos (the photos repeated under their own
    names) and one photo, the default, ``--no-overlays`` and (one photo) ``--backend torch``; three rounds,
    the cases' order rotating each round, a case's numbers the median over rounds."""
    from waterseg.io import write_image

    folder = work / "photos"
    folder.mkdir(exist_ok=True)
    for i in range(n_photos):
        write_image(folder / f"{i:04d}.jpg", photos[i % len(photos)])
    one = folder / "0000.jpg"
    cases = (
        (f"run mono, {n_photos} photos", folder, []),
        ("run mono, one photo", one, []),
        ("run mono, one photo, --backend torch", one, ["--backend", "torch"]),
        (
            f"run mono, {n_photos} photos, masks and probabilities only (--no-overlays)",
            folder,
            ["--no-overlays"],
        ),
        ("run mono, one photo, --no-overlays", one, ["--no-overlays"]),
    )
    walls: list[list[float]] = [[] for _ in cases]
    fps: list[list[float]] = [[] for _ in cases]
    for r in range(3):
        for k in [(r + j) % len(cases) for j in range(len(cases))]:
            name, inp, extra = cases[k]
            dst = work / f"out-{k}-{r}"
            cmd = [
                sys.executable,
                "-m",
                "waterseg.cli.main",
                "run",
                "mono",
                "--input",
                str(inp),
                "--out",
                str(dst),
            ]
            t0 = time.perf_counter()
            subprocess.run([*cmd, *extra], check=True, capture_output=True)
            walls[k].append(time.perf_counter() - t0)
            summary = json.loads((dst / "summary.json").read_text())
            fps[k].append(float(summary.get("frames_per_second") or 0.0))
        print(f"  run mono round {r + 1}/3 done", flush=True)
    out = []
    for k, (name, inp, _) in enumerate(cases):
        out.append(
            {
                "name": name,
                "wall_s": float(np.median(walls[k])),
                "wall_s_each": walls[k],
                "frames_per_s_in_run": float(np.median(fps[k])),
                "frames": n_photos if inp == folder else 1,
            }
        )
        print(f"{name}: {np.median(walls[k]):.2f} s wall (process start included)", flush=True)
    # end to end, everything included (decode, network, every output written): what each photo beyond the
    # first adds to the command's wall time, the many-photo run against the one-photo run of the same round
    for many, single in ((0, 1), (3, 4)):
        per_round = [
            (n_photos - 1) / (a - b) if a > b else float("nan")
            for a, b in zip(walls[many], walls[single], strict=True)
        ]
        out[many]["frames_per_s_end_to_end"] = float(np.median(per_round))
        out[many]["frames_per_s_end_to_end_each"] = per_round
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=20, help="stereo frames and mono photos per round")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--only", default="stereo,mono,lidar,run")
    ap.add_argument("--run-photos", type=int, default=128, help="photos of the run mono rows")
    ap.add_argument("--name", default="speed", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    import torch

    torch.set_num_threads(args.threads)
    only = set(args.only.split(","))
    work = Path(tempfile.mkdtemp())
    groups: list[tuple[list[Row], list[Any]]] = []
    if "stereo" in only:
        groups.append(_stereo_rows(args.frames + WARMUP, args.threads))
    photos = _photos(max(args.frames + WARMUP, 32))
    if "mono" in only:
        groups.append((_mono_rows(args.threads), photos[: args.frames + WARMUP]))
    if "lidar" in only:
        groups.append(_cm_rows(work))
    for rows, frames in groups:
        print(f"{rows[0].group}: {len(rows)} rows x {len(frames)} frames x {args.rounds} rounds", flush=True)
        _interleave(rows, frames, args.rounds)
    runs = _run_mono_cli(work, photos[:32], args.run_photos) if "run" in only else []
    sgbm_row = next((r for rows, _ in groups for r in rows if r.name == "sgbm alone"), None)
    sgbm = sgbm_row.median() if sgbm_row is not None else None
    table = []
    stage_keys = (
        "disparity",
        "appearance",
        "appearance_wait",
        "rwps",
        "proposals",
        "fusion",
        "network",
        "indices",
        "session",
    )
    print()
    print("| row | ms / frame | frames/s | x SGBM | stages (median ms) |")
    print("|---|---:|---:|---:|---|")
    for rows, _ in groups:
        for row in rows:
            ms = row.median()
            ratio = None
            if (
                sgbm_row is not None and row.group == "stereo"
            ):  # per round (the CPU's speed drifts), then the median
                ratio = float(
                    np.median(
                        [a["step"] / b["step"] for a, b in zip(row.rounds, sgbm_row.rounds, strict=True)]
                    )
                )
            stages = {k: row.median(k) for k in stage_keys if any(k in r for r in row.rounds)}
            table.append(
                {
                    "row": row.name,
                    "group": row.group,
                    "ms": ms,
                    "frames_per_s": 1000 / ms,
                    "x_sgbm": ratio,
                    "stages_ms": stages,
                    "per_round_ms": [1000 * r["step"] for r in row.rounds],
                }
            )
            st = ", ".join(f"{k} {v:.1f}" for k, v in stages.items())
            rs = f"{ratio:.2f}x" if ratio else ""
            print(f"| {row.name} | {ms:.1f} | {1000 / ms:.1f} | {rs} | {st} |")
    for r in runs:
        print(
            f"| {r['name']} (own process) | {1000 * r['wall_s']:.0f} wall | {r['frames_per_s_in_run']:.1f} step"
            + (f", {r['frames_per_s_end_to_end']:.1f} end to end" if "frames_per_s_end_to_end" in r else "")
            + " | | |"
        )
    path = write_json(
        args.name,
        {"rows": table, "run_mono": runs, "args": vars(args), "cpu": cpu_info(), "sgbm_ms": sgbm},
    )
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
