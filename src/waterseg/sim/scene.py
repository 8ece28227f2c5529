"""The simulated world: water plane z = 0 (world frame x east, y north, z up), objects made of
boxes, vertical cylinders and spheres, a far ring of hills, and the sky.

Objects have instance ids (1, 2, ...), a kind, and flags for dynamic (moving) and in-water
(obstacles a USV must avoid, annotated with boxes). Scenes are built deterministically from a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from waterseg.sim.config import SceneConfig

__all__ = ["MATERIALS", "Material", "Part", "Primitives", "Scene", "SceneObject", "build_scene"]

BOX, CYLINDER, SPHERE = 0, 1, 2


@dataclass(frozen=True)
class Material:
    """Surface appearance: albedo RGB, texture kind, LiDAR reflectivity, night-time glow."""

    color: tuple[float, float, float]
    texture: str = "noise"  # noise | windows | hull | plain
    texture_scale: float = 1.0  # metres per texture tile
    texture_strength: float = 0.25
    reflectivity: float = 0.4
    emissive: tuple[float, float, float] = (0.0, 0.0, 0.0)  # added at night


MATERIALS: dict[str, Material] = {
    "concrete": Material((0.55, 0.54, 0.5), "noise", 2.0, 0.3, 0.35),
    "quay_wall": Material((0.42, 0.4, 0.37), "noise", 1.5, 0.35, 0.3),
    "building_white": Material((0.8, 0.78, 0.72), "windows", 3.0, 0.2, 0.5, (0.9, 0.75, 0.4)),
    "building_red": Material((0.6, 0.25, 0.18), "windows", 3.0, 0.2, 0.45, (0.9, 0.7, 0.4)),
    "building_grey": Material((0.5, 0.52, 0.55), "windows", 3.0, 0.2, 0.45, (0.8, 0.8, 0.7)),
    "hull_white": Material((0.85, 0.85, 0.85), "hull", 1.0, 0.15, 0.8),
    "hull_blue": Material((0.1, 0.2, 0.5), "hull", 1.0, 0.15, 0.7),
    "hull_red": Material((0.6, 0.1, 0.08), "hull", 1.0, 0.15, 0.7),
    "cabin": Material((0.75, 0.75, 0.72), "windows", 1.2, 0.3, 0.6, (0.9, 0.85, 0.6)),
    "buoy_red": Material((0.85, 0.1, 0.05), "noise", 0.5, 0.1, 0.9, (0.6, 0.05, 0.02)),
    "buoy_green": Material((0.05, 0.55, 0.15), "noise", 0.5, 0.1, 0.9, (0.02, 0.5, 0.1)),
    "buoy_yellow": Material((0.9, 0.75, 0.05), "noise", 0.5, 0.1, 0.9, (0.6, 0.5, 0.02)),
    "kayak": Material((0.95, 0.45, 0.05), "plain", 1.0, 0.05, 0.6),
    "debris": Material((0.35, 0.25, 0.15), "noise", 0.3, 0.4, 0.3),
    "mast": Material((0.7, 0.7, 0.7), "plain", 1.0, 0.0, 0.5),
    "hills": Material((0.25, 0.35, 0.2), "noise", 60.0, 0.35, 0.1),
}
MATERIAL_NAMES = list(MATERIALS)


@dataclass(frozen=True)
class Part:
    """A primitive in object coordinates. box: size = half extents; cylinder: (radius, radius, half height);
    sphere: (radius, radius, radius)."""

    shape: int
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    material: str


@dataclass(frozen=True)
class SceneObject:
    id: int
    kind: str  # quay, land, building, moored_boat, boat, buoy, kayak, debris
    parts: tuple[Part, ...]
    position: tuple[float, float, float]
    yaw: float = 0.0
    velocity: tuple[float, float] = (0.0, 0.0)
    bob_amplitude: float = 0.0
    bob_period: float = 3.0
    bob_phase: float = 0.0
    dynamic: bool = False
    in_water: bool = False

    def pose(self, t: float) -> tuple[np.ndarray, float]:
        x, y, z = self.position
        z = z + self.bob_amplitude * math.sin(2 * math.pi * t / self.bob_period + self.bob_phase)
        return np.array([x + self.velocity[0] * t, y + self.velocity[1] * t, z]), self.yaw


@dataclass
class Primitives:
    """World-space primitives at one instant, as arrays (one row per primitive)."""

    shape: np.ndarray  # (M,) int
    center: np.ndarray  # (M, 3) world
    size: np.ndarray  # (M, 3)
    yaw: np.ndarray  # (M,)
    object_id: np.ndarray  # (M,) int32
    object_center: np.ndarray  # (M, 3) the owning object's origin (texture coordinates move with it)
    material: np.ndarray  # (M,) index into MATERIAL_NAMES

    def __len__(self) -> int:
        return int(self.shape.size)

    def bounds(self) -> np.ndarray:
        """(M, 8, 3) corners of each primitive's bounding box in world coordinates."""
        m = len(self)
        signs = np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
        )
        half = self.size.copy()
        cyl = self.shape != BOX
        half[cyl, 1] = half[cyl, 0]
        local = signs[None, :, :] * half[:, None, :]
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.zeros((m, 3, 3))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
        return np.einsum("mij,mkj->mki", rot, local) + self.center[:, None, :]


@dataclass
class Hills:
    """A ring of hills at ``distance`` from the origin; height(azimuth) from a few harmonics."""

    distance: float
    coeffs: np.ndarray  # (K, 3): amplitude, frequency, phase
    base: float
    coverage: np.ndarray  # (K2, 3) harmonics of a mask; hills where > 0
    max_height: float
    object_id: int

    def height(self, azimuth: np.ndarray) -> np.ndarray:
        h = np.full(azimuth.shape, self.base, dtype=np.float64)
        for a, f, p in self.coeffs:
            h += a * np.sin(f * azimuth + p)
        m = np.zeros(azimuth.shape)
        for a, f, p in self.coverage:
            m += a * np.sin(f * azimuth + p)
        return np.where(m > -0.2, np.clip(h, 0.0, self.max_height), 0.0)


@dataclass
class Scene:
    objects: list[SceneObject]
    hills: Hills | None
    shore: list[tuple[np.ndarray, np.ndarray, float]] = field(
        default_factory=list
    )  # (center xy, half xy, yaw)

    def primitives(self, t: float) -> Primitives:
        shapes, centers, sizes, yaws, ids, ocenters, mats = [], [], [], [], [], [], []
        for obj in self.objects:
            pos, yaw = obj.pose(t)
            c, s = math.cos(yaw), math.sin(yaw)
            for part in obj.parts:
                lx, ly, lz = part.center
                centers.append(pos + np.array([c * lx - s * ly, s * lx + c * ly, lz]))
                shapes.append(part.shape)
                sizes.append(part.size)
                yaws.append(yaw)
                ids.append(obj.id)
                ocenters.append(pos)
                mats.append(MATERIAL_NAMES.index(part.material))
        if not shapes:
            return Primitives(
                np.zeros(0, int),
                np.zeros((0, 3)),
                np.zeros((0, 3)),
                np.zeros(0),
                np.zeros(0, np.int32),
                np.zeros((0, 3)),
                np.zeros(0, int),
            )
        return Primitives(
            np.array(shapes),
            np.array(centers),
            np.array(sizes, dtype=np.float64),
            np.array(yaws),
            np.array(ids, dtype=np.int32),
            np.array(ocenters),
            np.array(mats),
        )

    def object(self, object_id: int) -> SceneObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(object_id)

    def distance_to_shore(self, xy: np.ndarray) -> np.ndarray:
        """(N,) distance in the water plane from points (N, 2) to the nearest quay or land block (inf: none)."""
        out = np.full(xy.shape[0], np.inf)
        for center, half, yaw in self.shore:
            c, s = math.cos(yaw), math.sin(yaw)
            d = xy - center
            lx = np.abs(c * d[:, 0] + s * d[:, 1]) - half[0]
            ly = np.abs(-s * d[:, 0] + c * d[:, 1]) - half[1]
            dist = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0))
            out = np.minimum(out, dist)
        return out


# ----------------------------------------------------------------------------------------------------------
# builders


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
        # moored boats along the side quays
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
    hills = None
    if config.hills:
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
        hills = Hills(
            config.hill_distance,
            coeffs,
            float(np.mean(config.hill_height)),
            cov,
            config.hill_height[1],
            next(next_id),
        )
    return Scene(objects, hills, shore)
