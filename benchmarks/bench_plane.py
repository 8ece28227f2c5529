"""Plane fitting speed and accuracy: waterseg's RANSAC against open3d and pyransac3d, in one run.

    python benchmarks/bench_plane.py [--sizes 300000,1200000] [--repeats 5]

Clouds: 70 % of the points on a plane with 3 cm Gaussian noise, 30 % uniform outliers, 40 m across.
Reports median time, normal angle error (deg), offset error (m) and inlier F1 against the planted set.
Needs the ``bench`` extra (open3d-cpu, pyransac3d; open3d needs Debian's libusb-1.0-0).
Writes benchmarks/results/plane.json.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

from waterseg import Plane
from waterseg.geometry import fit_plane_ransac


def planted(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, Plane]:
    rng = np.random.default_rng(seed)
    k = int(0.7 * n)
    nrm = np.array([0.04, -0.995, 0.08])
    nrm /= np.linalg.norm(nrm)
    plane = Plane(nrm, 1.5)
    u = np.cross(nrm, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    ab = rng.uniform(-20, 20, (k, 2))
    on = -plane.d * nrm + ab[:, :1] * u + ab[:, 1:] * v + rng.normal(0, 0.03, (k, 3))
    out = rng.uniform(-20, 20, (n - k, 3))
    pts = np.vstack([on, out])
    truth = np.r_[np.ones(k, bool), np.zeros(n - k, bool)]
    perm = rng.permutation(n)
    return pts[perm], truth[perm], plane


def score(
    normal: np.ndarray, d: float, inliers: np.ndarray, truth: np.ndarray, plane: Plane
) -> dict[str, float]:
    nn = np.linalg.norm(normal)
    normal, d = normal / nn, d / nn
    if normal @ plane.normal < 0:
        normal, d = -normal, -d
    ang = float(np.degrees(np.arccos(min(1.0, abs(float(normal @ plane.normal))))))
    tp = np.count_nonzero(inliers & truth)
    prec = tp / max(np.count_nonzero(inliers), 1)
    rec = tp / np.count_nonzero(truth)
    return {"angle_deg": ang, "offset_m": abs(d - plane.d), "f1": 2 * prec * rec / max(prec + rec, 1e-12)}


def run_waterseg(pts, truth, plane, threshold):
    fit = fit_plane_ransac(pts, threshold, seed=1)
    assert fit.plane is not None
    return fit.plane.normal, fit.plane.d, fit.inliers


def run_open3d(pts, truth, plane, threshold, probability=None):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    kwargs = {"distance_threshold": threshold, "ransac_n": 3, "num_iterations": 1000}
    if probability is not None:
        kwargs["probability"] = probability
    model, idx = pc.segment_plane(**kwargs)
    inl = np.zeros(len(pts), bool)
    inl[np.asarray(idx)] = True
    return np.asarray(model[:3]), float(model[3]), inl


def run_pyransac3d(pts, truth, plane, threshold):
    import pyransac3d as pyrsc

    res = pyrsc.Plane().fit(pts, thresh=threshold, maxIteration=1000)
    eq, idx = (res.equation, res.inliers) if hasattr(res, "equation") else res
    inl = np.zeros(len(pts), bool)
    inl[np.asarray(idx, dtype=int)] = True
    eq = np.asarray(eq, float)
    return eq[:3], float(eq[3]), inl


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="300000,1200000")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threshold", type=float, default=0.1)
    args = ap.parse_args()
    methods = {
        "waterseg fit_plane_ransac": run_waterseg,
        "open3d segment_plane (defaults, 1000 it)": run_open3d,
        "open3d segment_plane (all 1000 iterations)": lambda *a: run_open3d(*a, probability=1.0),
        "pyransac3d Plane.fit (1000 it)": run_pyransac3d,
    }
    rows = []
    print(f"{'points':>8} {'method':<44} {'median ms':>10} {'angle deg':>10} {'offset m':>9} {'F1':>7}")
    for n in (int(s) for s in args.sizes.split(",")):
        pts, truth, plane = planted(n)
        for name, fn in methods.items():
            try:
                fn(pts, truth, plane, args.threshold)  # warm-up
            except ImportError as exc:
                print(f"{n:>8} {name:<44} skipped: {exc}")
                continue
            times, res = [], None
            reps = args.repeats if "pyransac3d" not in name else max(1, args.repeats // 3)
            for _ in range(reps):
                t0 = time.perf_counter()
                res = fn(pts, truth, plane, args.threshold)
                times.append(time.perf_counter() - t0)
            assert res is not None
            s = score(*res, truth, plane)
            med = statistics.median(times)
            rows.append({"points": n, "method": name, "median_s": med, **s})
            print(
                f"{n:>8} {name:<44} {1000 * med:>10.1f} {s['angle_deg']:>10.4f} {s['offset_m']:>9.4f} "
                f"{s['f1']:>7.4f}",
                flush=True,
            )
    path = write_json("plane", {"threshold": args.threshold, "results": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
