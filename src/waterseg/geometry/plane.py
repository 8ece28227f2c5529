"""Planes in 3D: signed distances and a fast, robust RANSAC fit (pure numpy).

:func:`fit_plane_ransac` draws 3-point hypotheses, scores them with a truncated quadratic (MSAC) cost on a
random subset of the points (the cost of a hypothesis does not grow with the cloud), adapts the number of
hypotheses to the inlier ratio seen so far and a target confidence, then classifies every point once with
the best hypothesis, refits by least squares on the inliers and repeats that classify / refit step a few
times (local optimisation). Deterministic for a seed. Degenerate input returns a failed fit with a reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from waterseg.geometry.transforms import finite_rows
from waterseg.types import Plane

__all__ = ["PlaneFit", "fit_plane_lstsq", "fit_plane_ransac", "point_plane_distance"]


def point_plane_distance(points: np.ndarray, plane: Plane) -> np.ndarray:
    """Signed distance of points to the plane: ``normal . X + d`` (:meth:`Plane.signed_distance`, the one
    implementation).

    points: (..., 3) float in the plane's frame. Returns (...) float; positive on the side the
    normal points to (for the water plane: above the water, where the camera is).
    """
    return plane.signed_distance(points)


@dataclass(frozen=True)
class PlaneFit:
    """Result of a plane fit. ``plane`` is None when ``success`` is False (``reason`` says why).

    inliers: (N,) bool over the input points; iterations: hypotheses drawn; score: inlier share of the
    finite points; rms: RMS distance of the inliers to the plane (metres).
    """

    plane: Plane | None
    inliers: np.ndarray
    iterations: int
    score: float
    rms: float = float("nan")
    success: bool = True
    reason: str = ""


def _failed(n: int, reason: str, iterations: int = 0) -> PlaneFit:
    return PlaneFit(None, np.zeros(n, bool), iterations, 0.0, float("nan"), False, reason)


def fit_plane_lstsq(points: np.ndarray) -> tuple[np.ndarray, float, float] | None:
    """Least-squares plane through points (M, 3): (unit normal, d, smallest eigenvalue ratio) or None.

    The ratio (smallest / middle eigenvalue of the covariance) is ~0 for a plane and 1 for isotropic noise.
    """
    if points.shape[0] < 3:
        return None
    c = points.mean(axis=0)
    q = points - c
    cov = q.T @ q / points.shape[0]
    w, v = np.linalg.eigh(cov)
    if not np.all(np.isfinite(w)) or w[1] <= 1e-18:
        return None  # collinear or coincident
    n = v[:, 0]
    return n, float(-n @ c), float(w[0] / w[1])


def _weighted_lstsq(points: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, float, float] | None:
    """Least-squares plane through points[mask] from moments (matrix products, no gather); finite points."""
    count = int(np.count_nonzero(mask))
    if count < 3:
        return None
    w = mask.astype(np.float64)
    c = (w @ points) / count
    q = points - c
    cov = (q * w[:, None]).T @ q / count
    evals, evecs = np.linalg.eigh(cov)
    if not np.all(np.isfinite(evals)) or evals[1] <= 1e-18:
        return None
    n = evecs[:, 0]
    return n, float(-n @ c), float(max(evals[0], 0.0))  # plane and the inliers' mean squared distance


def fit_plane_ransac(
    points: np.ndarray,
    threshold: float = 0.1,
    *,
    confidence: float = 0.999,
    max_iterations: int = 1000,
    min_iterations: int = 16,
    score_subset: int = 2048,
    batch: int = 32,
    local_optimization: int = 3,
    refine_subset: int = 32768,
    final_refit: bool = False,
    seed: int | None = 0,
    rng: np.random.Generator | None = None,
    orient_towards: np.ndarray | None = None,
) -> PlaneFit:
    """Fit a plane to points (N, 3) with outliers; NaN / inf rows are ignored (never inliers).

    threshold: inlier distance (m). confidence: target probability of drawing one all-inlier sample.
    score_subset: points used to score hypotheses. local_optimization: classify / least-squares refit rounds
    after the best hypothesis, on ``refine_subset`` random points; then every point is classified, and with
    ``final_refit`` the plane is refitted on all the inliers (up to 2^16 of them when rows are NaN) and every point classified again. The plane is oriented so that ``orient_towards`` (default: the
    origin, i.e. the camera) lies on its positive side, which makes ``d`` the camera height for the water plane.
    """
    P = np.asarray(points, dtype=np.float64)
    _check_ransac_args(
        P,
        threshold,
        confidence,
        max_iterations=max_iterations,
        min_iterations=min_iterations,
        score_subset=score_subset,
        batch=batch,
        local_optimization=local_optimization,
        refine_subset=refine_subset,
    )
    n_all = P.shape[0]
    gen = rng if rng is not None else np.random.default_rng(seed)
    S = _scoring_subset(P, score_subset, gen)
    if S.shape[0] < 3:
        return _failed(n_all, f"fewer than 3 finite points ({S.shape[0]})")
    best, drawn = _best_hypothesis(S, threshold, confidence, max_iterations, min_iterations, batch, gen)
    if best is None:
        return _failed(n_all, "all points are collinear or coincident", drawn)
    normal, d0, lo_ms = _locally_optimised(
        P, S, best, threshold, score_subset, refine_subset, local_optimization, gen
    )
    resid_all = P @ normal + d0  # NaN rows stay NaN and are never inliers
    inliers = np.abs(resid_all) < threshold
    count = int(np.count_nonzero(inliers))
    n = int(np.count_nonzero(np.isfinite(resid_all)))
    rms = float("nan")
    if final_refit and count >= 3:  # least squares on all the inliers, then reclassify
        refit, rms = _refit_inliers(P, inliers, count, n == n_all)
        if refit is not None:
            normal, d0, _ = refit
            resid_all = P @ normal + d0
            inliers = np.abs(resid_all) < threshold
            count = int(np.count_nonzero(inliers))
    if count < 3:
        return _failed(n_all, "no plane with at least 3 inliers", drawn)
    target = np.zeros(3) if orient_towards is None else np.asarray(orient_towards, dtype=np.float64)
    sign = 1.0 if normal @ target + d0 >= 0 else -1.0
    if not math.isfinite(rms):
        if math.isfinite(lo_ms):  # the local optimisation's inlier residual, measured on its subset
            rms = math.sqrt(lo_ms)
        else:
            resid = resid_all[inliers]
            rms = float(np.sqrt(np.mean(resid * resid)))
    nn = float(np.linalg.norm(normal))
    return PlaneFit(Plane(sign * normal / nn, sign * d0 / nn), inliers, drawn, count / max(n, 1), rms)


def _check_ransac_args(P: np.ndarray, threshold: float, confidence: float, **counts: int) -> None:
    """A ValueError naming the argument of :func:`fit_plane_ransac` that is out of range."""
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {P.shape}")
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a positive finite distance, got {threshold}")
    if not (np.isfinite(confidence) and 0 < confidence < 1):
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    lows = {"min_iterations": 0, "score_subset": 3, "local_optimization": 0, "refine_subset": 3}
    for name, value in counts.items():
        low = lows.get(name, 1)
        if int(value) != value or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value}")
    if counts["min_iterations"] > counts["max_iterations"]:
        raise ValueError(
            f"min_iterations ({counts['min_iterations']}) must not exceed max_iterations "
            f"({counts['max_iterations']})"
        )


def _finite_rows(P: np.ndarray) -> np.ndarray:
    """The rows of ``P`` without NaN / inf (``P`` itself when all are finite)."""
    ok = finite_rows(P)
    return P if ok.all() else P[ok]


def _scoring_subset(P: np.ndarray, score_subset: int, gen: np.random.Generator) -> np.ndarray:
    """The finite points hypotheses are scored on: a random subset drawn from all rows, NaN rows dropped;
    only a cloud that is mostly NaN needs a full scan (fewer than 3 rows: too few finite points)."""
    n_all = P.shape[0]
    if n_all <= score_subset:
        S = _finite_rows(P)
    else:
        sub = P[gen.integers(0, n_all, score_subset)]
        S = sub[finite_rows(sub)]
    if S.shape[0] < max(3, min(score_subset, n_all) // 8):
        finite_idx = np.flatnonzero(finite_rows(P))
        if finite_idx.size < 3:
            return P[finite_idx]
        S = (
            P[finite_idx[gen.integers(0, finite_idx.size, min(score_subset, finite_idx.size))]]
            if finite_idx.size > score_subset
            else P[finite_idx]
        )
    return S


def _best_hypothesis(
    S: np.ndarray,
    threshold: float,
    confidence: float,
    max_iterations: int,
    min_iterations: int,
    batch: int,
    gen: np.random.Generator,
) -> tuple[tuple[np.ndarray, float] | None, int]:
    """MSAC on ``S``: hypotheses drawn in batches of ``batch`` until the adaptive count for ``confidence``
    (or ``max_iterations``); (the best (normal, d), or None when every sample was degenerate; drawn)."""
    m = S.shape[0]
    thr2 = threshold * threshold
    best_cost = math.inf
    best: tuple[np.ndarray, float] | None = None
    needed = max_iterations
    drawn = 0
    degenerate = 0
    log_fail = math.log(max(1e-12, 1.0 - confidence))
    while drawn < needed:
        k = min(batch, needed - drawn)
        idx = gen.integers(0, m, (k, 3))
        a, b, c = S[idx[:, 0]], S[idx[:, 1]], S[idx[:, 2]]
        nrm = np.cross(b - a, c - a)
        length = np.linalg.norm(nrm, axis=1)
        ok = length > 1e-12 * (1.0 + np.abs(a).max(axis=1)) ** 2
        drawn += k
        degenerate += int((~ok).sum())
        if not ok.any():
            if degenerate >= max_iterations:
                break
            continue
        nrm = nrm[ok] / length[ok, None]
        d = -np.einsum("ij,ij->i", nrm, a[ok])
        r = S @ nrm.T + d  # (m, h) residuals on the scoring subset
        r2 = np.minimum(r * r, thr2)
        cost = r2.sum(axis=0)
        j = int(np.argmin(cost))
        if cost[j] < best_cost:
            best_cost = float(cost[j])
            best = (nrm[j], float(d[j]))
            best_ratio = float((r2[:, j] < thr2).mean())
            if best_ratio >= 1.0:
                needed = max(min_iterations, drawn)
            elif best_ratio > 0:
                k_needed = log_fail / math.log(1.0 - best_ratio**3)
                needed = int(min(max_iterations, max(min_iterations, math.ceil(k_needed))))
    return best, drawn


def _locally_optimised(
    P: np.ndarray,
    S: np.ndarray,
    best: tuple[np.ndarray, float],
    threshold: float,
    score_subset: int,
    refine_subset: int,
    rounds: int,
    gen: np.random.Generator,
) -> tuple[np.ndarray, float, float]:
    """Local optimisation of the best hypothesis on a fixed subset (a least-squares fit on 2^15 inliers is as
    good as on all): (normal, d, the inliers' mean squared residual or NaN)."""
    normal, d0 = best
    n_all = P.shape[0]
    if n_all <= max(score_subset, refine_subset):
        L = _finite_rows(P)
    else:  # a strided sample with a random start: uniform over the cloud and cache friendly
        step = n_all // refine_subset
        L = np.ascontiguousarray(P[int(gen.integers(0, step)) :: step])
        fin = np.isfinite(L @ np.ones(3))
        if not fin.all():
            L = L[fin]
    if L.shape[0] < 3:
        L = S
    inl_l = np.abs(L @ normal + d0) < threshold
    lo_ms = float("nan")
    for _ in range(rounds):
        refit = _weighted_lstsq(L, inl_l)
        if refit is None:
            break
        normal, d0, lo_ms = refit
        new = np.abs(L @ normal + d0) < threshold
        if np.array_equal(new, inl_l):
            break
        inl_l = new
    return normal, d0, lo_ms


def _refit_inliers(
    P: np.ndarray, inliers: np.ndarray, count: int, all_finite: bool
) -> tuple[tuple[np.ndarray, float, float] | None, float]:
    """A least-squares plane through all the inliers: (refit or None, its rms or NaN). Without NaN rows the
    inlier moments come from two matrix products, without gathering the inliers."""
    rms = float("nan")
    if all_finite:
        wgt = inliers.astype(np.float64)
        c = (wgt @ P) / count
        second = P.T @ (P * wgt[:, None]) / count
        cov = second - np.outer(c, c)
        evals, evecs = np.linalg.eigh(cov)
        refit = (evecs[:, 0], float(-evecs[:, 0] @ c), 0.0) if evals[1] > 1e-18 else None
        if refit is not None:
            rms = math.sqrt(max(float(evals[0]), 0.0))
        return refit, rms
    sel = np.flatnonzero(inliers)
    if sel.size > 65536:
        sel = sel[:: sel.size // 65536]
    return fit_plane_lstsq(P[sel]), rms
