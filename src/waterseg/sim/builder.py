"""How a scene is built from its config and a seed: a harbour's quays, buildings and moored boats, the
boats, buoys, kayaks and debris on the water clear of the vessel's path, and the ring of hills. Every draw
comes from one generator in a fixed order, so a seed gives the same scene every time."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np

from waterseg.sim.config import SceneConfig
from waterseg.sim.scene import BOX, CYLINDER, SPHERE, Hills, Part, Scene, SceneObject

__all__ = ["build_scene"]


def _boat(rng: np.random.Generator, length: float) -> tuple[Part, ...]:
    beam = length * rng.uniform(0.3, 0.4)
    freeboard = 0.35 + 0.08 * length
    hull = rng.choice(["hull_white", "hull_blue", "hull_red", "hull_white"])
    parts = [
        Part(BOX, (0.0, 0.0, freeboard / 2 - 0.2), (length / 2, beam / 2, freeboard / 2 + 0.2), str(hull)),
        Part(
            BOX,
            (length * 0.45, 0.0, freeboard * 0.45),
            (length * 0.08, beam * 0.3, freeboard * 0.45),
            str(hull),
        ),
    ]
    if length > 4:
        ch = 0.8 + 0.12 * length
        parts.append(
            Part(BOX, (-length * 0.1, 0.0, freeboard + ch / 2), (length * 0.22, beam * 0.38, ch / 2), "cabin")
        )
    if length > 7 and rng.random() < 0.6:
        mh = length * 0.9
        parts.append(Part(CYLINDER, (-length * 0.05, 0.0, freeboard + mh / 2), (0.06, 0.06, mh / 2), "mast"))
    return tuple(parts)


def _buoy(rng: np.random.Generator) -> tuple[Part, ...]:
    mat = str(rng.choice(["buoy_red", "buoy_green", "buoy_yellow"]))
    r = rng.uniform(0.3, 0.6)
    if rng.random() < 0.5:
        return (Part(SPHERE, (0.0, 0.0, r * 0.3), (r, r, r), mat),)
    h = rng.uniform(0.8, 1.6)
    return (
        Part(CYLINDER, (0.0, 0.0, h / 2 - 0.2), (r, r, h / 2 + 0.2), mat),
        Part(SPHERE, (0.0, 0.0, h + 0.1), (r * 0.4, r * 0.4, r * 0.4), mat),
    )


def _kayak() -> tuple[Part, ...]:
    return (
        Part(BOX, (0.0, 0.0, 0.05), (1.8, 0.3, 0.2), "kayak"),
        Part(SPHERE, (0.0, 0.0, 0.55), (0.3, 0.3, 0.3), "hull_blue"),
    )


def _debris(rng: np.random.Generator) -> tuple[Part, ...]:
    if rng.random() < 0.5:
        r = rng.uniform(0.15, 0.4)
        return (Part(SPHERE, (0.0, 0.0, 0.0), (r, r, r), "debris"),)
    length = rng.uniform(0.8, 2.5)
    return (Part(BOX, (0.0, 0.0, 0.02), (length / 2, rng.uniform(0.1, 0.3), 0.12), "debris"),)


def _path_xy(t: np.ndarray, speed: float, yaw_amp: float, yaw_period: float) -> np.ndarray:
    """Vessel positions (N, 2) at times t (sorted), heading ψ(t) = yaw_amp sin(2π t / T)."""
    tt = np.linspace(0.0, float(max(t.max(initial=0.0), 1e-3)), 4001)
    psi = yaw_amp * np.sin(2 * np.pi * tt / yaw_period)
    dt = tt[1] - tt[0]
    vx = speed * np.cos(psi)
    vy = speed * np.sin(psi)
    x = np.concatenate([[0.0], np.cumsum((vx[1:] + vx[:-1]) / 2 * dt)])
    y = np.concatenate([[0.0], np.cumsum((vy[1:] + vy[:-1]) / 2 * dt)])
    return np.column_stack([np.interp(t, tt, x), np.interp(t, tt, y)])


def build_scene(
    config: SceneConfig,
    rng: np.random.Generator,
    duration: float,
    speed: float,
    yaw_amp: float,
    yaw_period: float,
) -> Scene:
    """A deterministic scene around the vessel's path over ``duration`` seconds."""
    objects: list[SceneObject] = []
    shore: list[tuple[np.ndarray, np.ndarray, float]] = []
    next_id = iter(range(1, 1_000_000))
    path = _path_xy(np.linspace(0, duration, 200), speed, yaw_amp, yaw_period)
    path_len = float(np.hypot(*(path[-1] - path[0]))) if len(path) > 1 else 0.0

    def clear_of_path(xy: np.ndarray, margin: float) -> bool:
        return bool(np.min(np.hypot(*(path - xy).T)) > margin)

    half_w = 0.0
    if config.kind == "harbour":
        half_w = _harbour(config, rng, next_id, path_len, clear_of_path, objects, shore)
    lateral = half_w - 6.0 if config.kind == "harbour" else 120.0
    reach = path_len + (60.0 if config.kind == "harbour" else 250.0)

    def place(margin: float, min_ahead: float = 12.0) -> np.ndarray | None:
        for _ in range(50):
            x = float(rng.uniform(min_ahead, max(min_ahead + 1.0, reach)))
            y = float(rng.uniform(-lateral, lateral))
            candidate = np.array([x, y])
            if clear_of_path(candidate, margin):
                return candidate
        return None

    _boats(config, rng, next_id, place, (duration, speed, yaw_amp, yaw_period), objects)
    _small_floats(config, rng, next_id, place, objects)
    hills = _hills(config, rng, next(next_id)) if config.hills else None
    return Scene(objects, hills, shore)


def _harbour(
    config: SceneConfig,
    rng: np.random.Generator,
    next_id: Iterator[int],
    path_len: float,
    clear_of_path: Callable[[np.ndarray, float], bool],
    objects: list[SceneObject],
    shore: list[tuple[np.ndarray, np.ndarray, float]],
) -> float:
    """A harbour's quays (two sides and the far end with an opening), buildings set back from them and
    boats moored along them, added to ``objects`` and ``shore``; returns the harbour's half width."""
    width = float(rng.uniform(*config.harbour_width))
    half_w = width / 2
    x_end = path_len + float(rng.uniform(90, 160))
    quay_h = float(rng.uniform(1.0, 1.6))
    depth = 60.0
    x0, x1 = -120.0, x_end
    # side quays (north and south), and the far end with an opening on one side
    blocks = [
        (np.array([(x0 + x1) / 2, half_w + depth / 2]), np.array([(x1 - x0) / 2, depth / 2])),
        (np.array([(x0 + x1) / 2, -half_w - depth / 2]), np.array([(x1 - x0) / 2, depth / 2])),
    ]
    gap_side = 1 if rng.random() < 0.5 else -1
    gap = float(rng.uniform(20, 35))
    end_len = width - gap
    end_c = -gap_side * gap / 2  # the far wall leaves an opening of ``gap`` on one side
    blocks.append((np.array([x_end + depth / 2, end_c]), np.array([depth / 2, end_len / 2])))
    for center, half in blocks:
        oid = next(next_id)
        objects.append(
            SceneObject(
                oid,
                "quay",
                (
                    Part(
                        BOX,
                        (0.0, 0.0, (quay_h - 2.0) / 2),
                        (float(half[0]), float(half[1]), (quay_h + 2.0) / 2),
                        "quay_wall",
                    ),
                ),
                (float(center[0]), float(center[1]), 0.0),
            )
        )
        shore.append((center, half, 0.0))
    # buildings set back from the quay edges
    for _ in range(config.buildings):
        side = int(rng.integers(0, 3))
        w, d, h = float(rng.uniform(8, 25)), float(rng.uniform(8, 20)), float(rng.uniform(6, 30))
        mat = str(rng.choice(["building_white", "building_red", "building_grey"]))
        setback = float(rng.uniform(6, 30))
        if side < 2:
            x = float(rng.uniform(x0 + 40, x1 - 10))
            y = (1 if side == 0 else -1) * (half_w + setback + d / 2)
            center_b, half_b = (x, y), (w / 2, d / 2)
        else:
            y = float(rng.uniform(end_c - end_len / 2 + w / 2, end_c + end_len / 2 - w / 2))
            center_b, half_b = (x_end + setback + d / 2, y), (d / 2, w / 2)
        objects.append(
            SceneObject(
                next(next_id),
                "building",
                (Part(BOX, (0.0, 0.0, quay_h + h / 2), (half_b[0], half_b[1], h / 2), mat),),
                (center_b[0], center_b[1], 0.0),
            )
        )
    _moored_boats(config, rng, next_id, half_w, x_end, clear_of_path, objects)
    return half_w


def _moored_boats(
    config: SceneConfig,
    rng: np.random.Generator,
    next_id: Iterator[int],
    half_w: float,
    x_end: float,
    clear_of_path: Callable[[np.ndarray, float], bool],
    objects: list[SceneObject],
) -> None:
    """Boats moored along the side quays (none within 8 m of the vessel's path), added to ``objects``."""
    for _ in range(config.moored_boats):
        length = float(rng.uniform(5, 12))
        side = 1 if rng.random() < 0.5 else -1
        x = float(rng.uniform(0, x_end - 20))
        beam = length * 0.35
        y = side * (half_w - beam / 2 - 0.6)
        if not clear_of_path(np.array([x, y]), 8.0):
            continue
        objects.append(
            SceneObject(
                next(next_id),
                "moored_boat",
                _boat(rng, length),
                (x, y, 0.0),
                yaw=float(rng.choice([0.0, math.pi])),
                bob_amplitude=0.03,
                bob_period=float(rng.uniform(2.5, 4.0)),
                bob_phase=float(rng.uniform(0, 6.3)),
                in_water=True,
            )
        )


def _boats(
    config: SceneConfig,
    rng: np.random.Generator,
    next_id: Iterator[int],
    place: Callable[..., np.ndarray | None],
    motion: tuple[float, float, float, float],
    objects: list[SceneObject],
) -> None:
    """The boats on the water (the first ``moving_boats`` under way, none passing within 8 m of the
    vessel), added to ``objects``. ``motion``: the vessel's (duration, speed, yaw amplitude, yaw period)."""
    duration, speed, yaw_amp, yaw_period = motion
    for i in range(config.boats):
        xy = place(10.0, 20.0)
        if xy is None:
            continue
        moving = i < config.moving_boats
        length = float(rng.uniform(4, 14) if config.kind == "harbour" else rng.uniform(5, 30))
        heading = float(rng.uniform(-math.pi, math.pi))
        v = float(rng.uniform(1.0, 4.0)) if moving else 0.0
        vel = (v * math.cos(heading), v * math.sin(heading))
        # a moving boat must not pass within 8 m of the vessel
        if moving:
            ts = np.linspace(0, duration, 50)
            boat_xy = xy[None, :] + np.outer(ts, vel)
            if np.min(np.hypot(*(boat_xy - _path_xy(ts, speed, yaw_amp, yaw_period)).T)) < 8.0:
                vel = (-vel[0], -vel[1])
                heading += math.pi
        objects.append(
            SceneObject(
                next(next_id),
                "boat",
                _boat(rng, length),
                (float(xy[0]), float(xy[1]), 0.0),
                yaw=heading,
                velocity=vel,
                bob_amplitude=0.04,
                bob_period=float(rng.uniform(2.5, 5)),
                bob_phase=float(rng.uniform(0, 6.3)),
                dynamic=moving,
                in_water=True,
            )
        )


def _small_floats(
    config: SceneConfig,
    rng: np.random.Generator,
    next_id: Iterator[int],
    place: Callable[..., np.ndarray | None],
    objects: list[SceneObject],
) -> None:
    """Buoys, kayaks and drifting debris, added to ``objects``."""
    for _ in range(config.buoys):
        xy = place(5.0)
        if xy is None:
            continue
        objects.append(
            SceneObject(
                next(next_id),
                "buoy",
                _buoy(rng),
                (float(xy[0]), float(xy[1]), 0.0),
                bob_amplitude=0.06,
                bob_period=float(rng.uniform(2, 4)),
                bob_phase=float(rng.uniform(0, 6.3)),
                in_water=True,
            )
        )
    for _ in range(config.kayaks):
        xy = place(6.0)
        if xy is None:
            continue
        heading = float(rng.uniform(-math.pi, math.pi))
        objects.append(
            SceneObject(
                next(next_id),
                "kayak",
                _kayak(),
                (float(xy[0]), float(xy[1]), 0.0),
                yaw=heading,
                velocity=(0.8 * math.cos(heading), 0.8 * math.sin(heading)),
                bob_amplitude=0.03,
                dynamic=True,
                in_water=True,
            )
        )
    for _ in range(config.debris):
        xy = place(3.0, 8.0)
        if xy is None:
            continue
        drift = rng.normal(0, 0.15, 2)
        objects.append(
            SceneObject(
                next(next_id),
                "debris",
                _debris(rng),
                (float(xy[0]), float(xy[1]), 0.0),
                yaw=float(rng.uniform(0, 6.3)),
                velocity=(float(drift[0]), float(drift[1])),
                bob_amplitude=0.04,
                dynamic=True,
                in_water=True,
            )
        )


def _hills(config: SceneConfig, rng: np.random.Generator, oid: int) -> Hills | None:
    """The ring of hills (all around a harbour), or None."""
    if not config.hills:
        return None
    k = 6
    coeffs = np.column_stack(
        [
            rng.uniform(0.1, 0.35, k) * config.hill_height[1],
            rng.integers(2, 14, k).astype(float),
            rng.uniform(0, 2 * np.pi, k),
        ]
    )
    cov = np.column_stack(
        [rng.uniform(0.3, 1.0, 3), rng.integers(1, 4, 3).astype(float), rng.uniform(0, 2 * np.pi, 3)]
    )
    if config.kind == "harbour":
        cov = np.zeros((0, 3))  # hills all around a harbour
    return Hills(
        config.hill_distance,
        coeffs,
        float(np.mean(config.hill_height)),
        cov,
        config.hill_height[1],
        oid,
    )
