"""The simulated world: water plane z = 0 (world frame x east, y north, z up), objects made of
boxes, vertical cylinders and spheres, a far ring of hills, and the sky.

Objects have instance ids (1, 2, ...), a kind, and flags for dynamic (moving) and in-water
(obstacles a USV must avoid, annotated with boxes). Scenes are built deterministically from a seed
(:func:`waterseg.sim.builder.build_scene`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MATERIALS", "Material", "Part", "Primitives", "Scene", "SceneObject"]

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
