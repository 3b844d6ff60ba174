"""Procedural driving world: layout generation and the ``SyntheticWorld`` frame generator.

World frame: the road frame. The road centreline starts at the origin heading along +x,
z = 0 is the road surface (an exact plane), z up. The ego LiDAR sits ``lidar_height``
above the road with zero pitch and roll, so in every LiDAR frame the road surface is the
plane z = -lidar_height exactly.

Cross-section of the road (lateral offset d from the centreline, + = left of the driving
direction +s, metres):

    |d| <  7.0   driveable_surface, z = 0 (lanes: inner +-1.75 moving, outer +-5.25 parked)
    7.0 .. 10.0  sidewalk, raised to z = 0.15 (curb face at |d| = 7; trees at |d| = 9.5)
    10  .. 16    verge: patches of terrain / other_flat, z = 0.15 (bushes, construction, barriers)
    16  .. 60    terrain, z = 0.15, with buildings (manmade) from |d| ~ 16 outwards

Moving objects share one speed per lane / walking band, so nothing ever collides; they
follow the road at constant speed (their velocity is tangent to the road; exactly
constant on straight roads). The layout of a scene is a pure function of
(config, seed, scene); a frame adds the time t = frame * dt. With ``sweeps`` > 1 a frame
also holds the LiDAR's earlier sweeps at t - k * sweep_dt (k = 1..sweeps-1; ego and objects
at that time), motion-compensated into the frame's LiDAR frame (see ``SyntheticWorld.frame``).
"""
from __future__ import annotations

import collections
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from unipad.data.classes import DET_INDEX, DETECTION_CLASSES, DETECTION_TO_LIDARSEG, SEG_INDEX
from unipad.data.points import TIME_LAG
from unipad.data.synthetic import sensors as S

# bump when the generated data changes (invalidates on-disk caches and exports)
# 2: points in the unipad.data.points layout (x, y, z, intensity, time_lag, ring); LiDAR sweeps
GENERATOR_VERSION = 2
SWEEP_MIN_DISTANCE = 1.0  # m: sweep points with |x| and |y| below it (sweep's own sensor frame) are dropped

ROAD_HALF_WIDTH = 7.0
SIDEWALK_OUTER = 10.0
VERGE_OUTER = 16.0
TERRAIN_OUTER = 60.0
SIDEWALK_HEIGHT = 0.15
LANE_INNER = 1.75
LANE_OUTER = 5.25
CURB_BAND = 7.6
WALK_BAND = 8.6
TREE_LINE = 9.5
VERGE_CENTRE = 13.0

# nuScenes-like mean box sizes (length, width, height) in metres, devkit class order.
MEAN_SIZES: dict[str, tuple[float, float, float]] = {
    "car": (4.62, 1.95, 1.73),
    "truck": (6.74, 2.46, 2.73),
    "bus": (11.19, 2.94, 3.47),
    "trailer": (12.01, 2.87, 3.82),
    "construction_vehicle": (6.37, 2.78, 3.19),
    "pedestrian": (0.73, 0.67, 1.76),
    "motorcycle": (2.11, 0.77, 1.46),
    "bicycle": (1.68, 0.60, 1.27),
    "traffic_cone": (0.41, 0.40, 1.06),
    "barrier": (0.49, 2.49, 0.98),
}
# Relative frequency of randomly placed objects (beyond one guaranteed object per class).
CLASS_FREQ: dict[str, float] = {
    "car": 0.40,
    "truck": 0.08,
    "bus": 0.03,
    "trailer": 0.03,
    "construction_vehicle": 0.03,
    "pedestrian": 0.20,
    "motorcycle": 0.04,
    "bicycle": 0.04,
    "traffic_cone": 0.08,
    "barrier": 0.07,
}
# Zones each class may be placed in, with weights ("lane" = moving traffic).
CLASS_ZONES: dict[str, dict[str, float]] = {
    "car": {"lane": 0.6, "park": 0.4},
    "truck": {"lane": 0.5, "park": 0.5},
    "bus": {"lane": 0.6, "park": 0.4},
    "trailer": {"park": 1.0},
    "construction_vehicle": {"verge": 0.6, "park": 0.4},
    "pedestrian": {"walk": 0.6, "curb": 0.4},
    "motorcycle": {"lane": 0.5, "park": 0.2, "curb": 0.3},
    "bicycle": {"curb": 0.6, "park": 0.4},
    "traffic_cone": {"park": 0.7, "curb": 0.3},
    "barrier": {"park": 0.5, "verge": 0.5},
}

PAINTS = np.array(
    [
        [0.75, 0.08, 0.07], [0.1, 0.2, 0.55], [0.85, 0.85, 0.85], [0.08, 0.08, 0.09], [0.5, 0.52, 0.55],
        [0.15, 0.4, 0.2], [0.8, 0.6, 0.15], [0.35, 0.2, 0.12], [0.3, 0.6, 0.8], [0.6, 0.1, 0.45],
    ]
)
FACADES = np.array(
    [[0.6, 0.3, 0.22], [0.78, 0.72, 0.6], [0.55, 0.55, 0.57], [0.85, 0.83, 0.8], [0.45, 0.38, 0.32], [0.7, 0.62, 0.5]]
)
GLASS = (0.12, 0.15, 0.2)
TYRE = (0.05, 0.05, 0.05)

# LiDAR reflectivity per lidarseg class (fraction; x 255 x |cos incidence| = intensity).
REFLECTIVITY = {
    "barrier": 0.45, "bicycle": 0.3, "bus": 0.35, "car": 0.35, "construction_vehicle": 0.4,
    "motorcycle": 0.3, "pedestrian": 0.15, "traffic_cone": 0.6, "trailer": 0.35, "truck": 0.35,
    "driveable_surface": 0.08, "other_flat": 0.12, "sidewalk": 0.18, "terrain": 0.1,
    "manmade": 0.25, "vegetation": 0.12,
}


# ----------------------------------------------------------------------------- road


@dataclass(frozen=True)
class Road:
    """Constant-curvature centreline: heading(s) = curvature * s, starting at the origin along +x."""

    curvature: float
    length: float

    def heading(self, s: np.ndarray) -> np.ndarray:
        return self.curvature * np.asarray(s, dtype=np.float64)

    def point(self, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        """World xy [..., 2] of road coordinates (s along, d left of the centreline), metres."""
        s = np.asarray(s, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        k = self.curvature
        if abs(k) < 1e-7:
            cx, cy = s, np.zeros_like(s)
        else:
            cx, cy = np.sin(k * s) / k, (1.0 - np.cos(k * s)) / k
        th = self.heading(s)
        return np.stack([cx - d * np.sin(th), cy + d * np.cos(th)], axis=-1)

    def tangent(self, s: np.ndarray) -> np.ndarray:
        th = self.heading(s)
        return np.stack([np.cos(th), np.sin(th)], axis=-1)


# ----------------------------------------------------------------------------- meshes


@dataclass
class Mesh:
    """Triangle soup with per-triangle semantics.

    Attributes:
        vertices: [V, 3] float64 (world frame for static meshes, box-local for objects).
        triangles: [T, 3] int64 vertex indices.
        vert_tex: [V, 3] float32 texture coordinates (road (s, d, 0), world xyz or local xyz).
        tri_label: [T] int64 lidarseg class 1..16.
        tri_instance: [T] int64 object instance id (0 = stuff).
        tri_albedo: [T, 3] float32 base colour in [0, 1].
        tri_texture: [T] int64 texture id (``sensors.TEX_*``).
        tri_reflect: [T] float32 LiDAR reflectivity in [0, 1].
        tri_seed: [T] int64 per-part random seed for texture variation.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    vert_tex: np.ndarray
    tri_label: np.ndarray
    tri_instance: np.ndarray
    tri_albedo: np.ndarray
    tri_texture: np.ndarray
    tri_reflect: np.ndarray
    tri_seed: np.ndarray


class MeshBuilder:
    """Accumulates primitives with their attributes; ``build`` concatenates once."""

    def __init__(self) -> None:
        self._parts: list[tuple] = []
        self._nv = 0
        self.vert_owner: list[np.ndarray] = []  # optional per-vertex owner index (objects)

    def add(
        self,
        verts: np.ndarray,
        tris: np.ndarray,
        label: int,
        albedo: Sequence[float],
        texture: int,
        instance: int = 0,
        seed: int = 0,
        tex: np.ndarray | None = None,
        owner: int = -1,
    ) -> None:
        verts = np.asarray(verts, dtype=np.float64)
        tex = verts if tex is None else tex
        name = _SEG_NAMES[label]
        self._parts.append((verts, np.asarray(tris) + self._nv, tex, label, instance, albedo, texture,
                            REFLECTIVITY[name], seed, len(tris)))
        self.vert_owner.append(np.full(len(verts), owner, dtype=np.int64))
        self._nv += len(verts)

    def build(self) -> Mesh:
        if not self._parts:
            z = np.zeros((0, 3))
            return Mesh(z, np.zeros((0, 3), np.int64), z.astype(np.float32), *(np.zeros(0, np.int64),) * 2,
                        np.zeros((0, 3), np.float32), np.zeros(0, np.int64), np.zeros(0, np.float32),
                        np.zeros(0, np.int64))
        p = self._parts
        counts = np.array([q[9] for q in p])
        rep = lambda i, dt: np.repeat(np.array([q[i] for q in p], dtype=dt), counts, axis=0)  # noqa: E731
        return Mesh(
            vertices=np.concatenate([q[0] for q in p]),
            triangles=np.concatenate([q[1] for q in p]).astype(np.int64),
            vert_tex=np.concatenate([q[2] for q in p]).astype(np.float32),
            tri_label=rep(3, np.int64),
            tri_instance=rep(4, np.int64),
            tri_albedo=rep(5, np.float32),
            tri_texture=rep(6, np.int64),
            tri_reflect=rep(7, np.float32),
            tri_seed=rep(8, np.int64),
        )


_SEG_NAMES = {i: n for n, i in SEG_INDEX.items()}

_BOX_TRIS = np.array(
    [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
     [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
)


def box(lo: Sequence[float], hi: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box [lo, hi] (3 each): 8 vertices, 12 triangles."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], dtype=np.float64)
    return v, _BOX_TRIS


def frustum(centre: Sequence[float], r0: float, r1: float, length: float, axis: int = 2, n: int = 8):
    """Closed cylinder / cone frustum along ``axis`` centred at ``centre``; radii r0 (low end), r1."""
    a = np.arange(n) * (2 * math.pi / n)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    lo = np.concatenate([ring * r0, np.full((n, 1), -length / 2)], axis=1)
    hi = np.concatenate([ring * r1, np.full((n, 1), length / 2)], axis=1)
    v = np.concatenate([lo, hi, [[0, 0, -length / 2], [0, 0, length / 2]]])
    i = np.arange(n)
    j = (i + 1) % n
    side = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
    caps = np.concatenate([np.stack([np.full(n, 2 * n), j, i], 1), np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1)])
    perm = {2: [0, 1, 2], 1: [0, 2, 1], 0: [2, 1, 0]}[axis]
    return v[:, perm] + np.asarray(centre, dtype=np.float64), np.concatenate([side, caps])


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def _subdivide(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(edges, axis=0, return_inverse=True)
    mid = v[uniq].mean(axis=1)
    mid /= np.linalg.norm(mid, axis=1, keepdims=True)
    m = inv.reshape(3, -1).T + len(v)  # midpoints of edges (01, 12, 20) per face
    a, b, c = f.T
    ab, bc, ca = m.T
    nf = np.concatenate([np.stack(x, 1) for x in ([a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca])])
    return np.concatenate([v, mid]), nf


_ICO = [_icosahedron()]
_ICO.append(_subdivide(*_ICO[0]))


def ellipsoid(centre: Sequence[float], radii: Sequence[float], subdiv: int = 1, jitter: float = 0.0,
              rng: np.random.Generator | None = None):
    """Icosphere (20 or 80 faces) scaled to ``radii``, optionally with radial vertex jitter."""
    v, f = _ICO[subdiv]
    scale = np.ones(len(v)) if rng is None or jitter == 0 else 1 + jitter * rng.uniform(-1, 1, len(v))
    return v * scale[:, None] * np.asarray(radii) + np.asarray(centre, dtype=np.float64), f


def _strip(road: Road, s: np.ndarray, d0: float, d1: float, z0: float, z1: float):
    """Quad strip along the road from lateral d0 (height z0) to d1 (height z1) over s samples.

    Returns (vertices [2n, 3] world, triangles, road texture coords [2n, 3] = (s, d, z)).
    """
    n = len(s)
    a = road.point(s, np.full(n, d0))
    b = road.point(s, np.full(n, d1))
    v = np.concatenate([np.c_[a, np.full(n, z0)], np.c_[b, np.full(n, z1)]])
    tex = np.concatenate([np.c_[s, np.full(n, d0), np.full(n, z0)], np.c_[s, np.full(n, d1), np.full(n, z1)]])
    i = np.arange(n - 1)
    tris = np.concatenate([np.stack([i, i + 1, n + i + 1], 1), np.stack([i, n + i + 1, n + i], 1)])
    return v, tris, tex


# ----------------------------------------------------------------------------- objects


def _object_parts(cls: str, l: float, w: float, h: float, paint: np.ndarray, rng: np.random.Generator):
    """Parts of one object in its box-local frame (centre origin, x forward): list of
    (verts, tris, albedo, texture). Every part lies inside [-l/2, l/2] x [-w/2, w/2] x [-h/2, h/2]."""
    zb, X, Y = -h / 2, l / 2, w / 2
    P: list = []

    def add(geom, albedo, tex=S.TEX_PAINT):
        P.append((geom[0], geom[1], tuple(float(c) for c in albedo), tex))

    def wheels(xs, r, width, y_in=0.0):
        for x in xs:
            for sy in (-1, 1):
                add(frustum((x, sy * (Y - width / 2 - y_in), zb + r), r, r, width, axis=1), TYRE, S.TEX_PLAIN)

    if cls == "car":
        r = min(0.19 * h, 0.2 * l)
        wheels((-0.32 * l, 0.32 * l), r, 0.22)
        add(box((-X, -0.98 * Y, zb + 0.6 * r), (X, 0.98 * Y, zb + 0.55 * h)), paint)
        add(box((-0.3 * l, -0.86 * Y, zb + 0.55 * h), (0.2 * l, 0.86 * Y, zb + 0.92 * h)), GLASS, S.TEX_PLAIN)
        add(box((-0.3 * l, -0.86 * Y, zb + 0.92 * h), (0.2 * l, 0.86 * Y, zb + h)), paint)
    elif cls == "truck":
        r = 0.17 * h
        wheels((-0.35 * l, -0.2 * l, 0.36 * l), r, 0.3)
        add(box((-X, -0.95 * Y, zb + 0.5 * r), (X, 0.95 * Y, zb + 1.6 * r)), (0.15, 0.15, 0.16))
        add(box((0.28 * l, -Y, zb + 1.6 * r), (X, Y, zb + 0.62 * h)), paint)
        add(box((0.3 * l, -0.95 * Y, zb + 0.62 * h), (0.48 * l, 0.95 * Y, zb + 0.85 * h)), GLASS, S.TEX_PLAIN)
        cargo = np.array([0.85, 0.85, 0.83]) if rng.random() < 0.6 else paint
        add(box((-X, -Y, zb + 1.6 * r), (0.26 * l, Y, zb + h)), cargo)
    elif cls == "bus":
        r = 0.14 * h
        wheels((-0.3 * l, 0.33 * l), r, 0.32)
        add(box((-X, -Y, zb + 0.6 * r), (X, Y, zb + 0.45 * h)), paint)
        add(box((-0.99 * X, -0.97 * Y, zb + 0.45 * h), (0.99 * X, 0.97 * Y, zb + 0.85 * h)), GLASS, S.TEX_PLAIN)
        add(box((-X, -Y, zb + 0.85 * h), (X, Y, zb + h)), paint)
    elif cls == "trailer":
        r = 0.13 * h
        wheels((-0.4 * l, -0.3 * l), r, 0.3)
        add(box((-X, -0.3 * Y, zb + 0.5 * r), (-0.25 * l, 0.3 * Y, zb + 0.28 * h)), (0.15, 0.15, 0.16))
        add(box((-X, -Y, zb + 0.28 * h), (X, Y, zb + h)), paint * 0.3 + 0.6)
    elif cls == "construction_vehicle":
        yellow = (0.9, 0.62, 0.1)
        for y0, y1 in ((-Y, -0.7 * Y), (0.7 * Y, Y)):  # tracks
            add(box((-0.4 * l, y0, zb), (0.4 * l, y1, zb + 0.22 * h)), (0.1, 0.1, 0.1), S.TEX_BANDS)
        add(box((-0.45 * l, -0.9 * Y, zb + 0.22 * h), (0.1 * l, 0.9 * Y, zb + 0.55 * h)), yellow)
        add(box((-0.2 * l, -0.9 * Y, zb + 0.55 * h), (0.12 * l, 0.05 * Y, zb + 0.92 * h)), GLASS, S.TEX_PLAIN)
        add(box((-0.2 * l, -0.9 * Y, zb + 0.92 * h), (0.12 * l, 0.05 * Y, zb + h)), yellow)
        add(box((0.1 * l, -0.12 * Y, zb + 0.35 * h), (0.42 * l, 0.12 * Y, zb + 0.8 * h)), yellow)
        add(box((0.36 * l, -0.5 * Y, zb), (X, 0.5 * Y, zb + 0.3 * h)), (0.35, 0.33, 0.3))
    elif cls == "pedestrian":
        skin = (0.85, 0.65, 0.5) if rng.random() < 0.5 else (0.45, 0.3, 0.22)
        trousers = PAINTS[rng.integers(len(PAINTS))] * 0.5
        for sy in (-1, 1):
            add(box((-0.15 * l, sy * 0.05 * w - 0.13 * w, zb), (0.15 * l, sy * 0.05 * w + 0.13 * w, zb + 0.47 * h)),
                trousers)
            arm_y = sy * 0.41 * w
            add(box((-0.1 * l, arm_y - 0.08 * w, zb + 0.46 * h), (0.1 * l, arm_y + 0.08 * w, zb + 0.8 * h)), paint)
        add(box((-0.2 * l, -0.33 * w, zb + 0.47 * h), (0.2 * l, 0.33 * w, zb + 0.82 * h)), paint)
        add(ellipsoid((0, 0, zb + 0.89 * h), (0.14 * l, 0.14 * w, 0.11 * h), subdiv=0), skin, S.TEX_PLAIN)
    elif cls == "motorcycle":
        r = min(0.22 * h, l / 4)
        for x in (-X + r, X - r):
            add(frustum((x, 0, zb + r), r, r, min(0.16, w / 2), axis=1), TYRE, S.TEX_PLAIN)
        add(box((-0.3 * l, -0.22 * Y, zb + 1.1 * r), (0.3 * l, 0.22 * Y, zb + 0.55 * h)), paint)
        add(box((-0.3 * l, -0.18 * Y, zb + 0.55 * h), (0.05 * l, 0.18 * Y, zb + 0.62 * h)), (0.08, 0.08, 0.08))
        add(box((0.26 * l, -Y, zb + 0.62 * h), (0.32 * l, Y, zb + 0.68 * h)), (0.3, 0.3, 0.3))
        add(box((-0.1 * l, -0.35 * Y, zb + 0.62 * h), (0.1 * l, 0.35 * Y, zb + h)), PAINTS[rng.integers(len(PAINTS))])
    elif cls == "bicycle":
        r = min(0.27 * h, l / 4)
        for x in (-X + r, X - r):
            add(frustum((x, 0, zb + r), r, r, 0.05, axis=1, n=10), TYRE, S.TEX_PLAIN)
        add(box((-X + r, -0.04, zb + r), (X - r, 0.04, zb + 1.45 * r)), paint)
        add(box((-0.1 * l, -0.04, zb + r), (0.0, 0.04, zb + 0.78 * h)), paint)
        add(box((-0.16 * l, -0.08, zb + 0.78 * h), (0.04 * l, 0.08, zb + 0.82 * h)), (0.08, 0.08, 0.08))
        add(box((X - r - 0.04, -Y, zb + 0.93 * h), (X - r + 0.04, Y, zb + h)), (0.3, 0.3, 0.3))
    elif cls == "traffic_cone":
        add(box((-X, -Y, zb), (X, Y, zb + 0.04 * h)), (0.1, 0.1, 0.1), S.TEX_PLAIN)
        add(frustum((0, 0, zb + 0.52 * h), 0.42 * min(l, w), 0.06 * min(l, w), 0.96 * h, n=10), (0.95, 0.4, 0.05),
            S.TEX_BANDS)
    elif cls == "barrier":
        striped = rng.random() < 0.5
        alb = (0.8, 0.15, 0.1) if striped else (0.72, 0.72, 0.7)
        tex = S.TEX_BANDS if striped else S.TEX_PLAIN
        add(box((-X, -Y, zb), (X, Y, zb + 0.3 * h)), alb, tex)
        add(box((-0.35 * l, -Y, zb + 0.3 * h), (0.35 * l, Y, zb + h)), alb, tex)
    else:  # pragma: no cover - guarded by DETECTION_CLASSES
        raise ValueError(f"cls={cls!r}: expected one of {DETECTION_CLASSES}")
    return P


# ----------------------------------------------------------------------------- layout


@dataclass
class SceneLayout:
    """Everything about a scene that does not depend on time.

    Object arrays are [O] (one row per object, instance id = row + 1):
        obj_class (detection class 0..9), obj_size [O, 3] (l, w, h), obj_s0 (arc length at t=0),
        obj_d (lateral offset), obj_base_z (ground height under the box), obj_yaw_offset
        (yaw relative to the road heading), obj_speed (signed speed along +s, m/s).
    """

    road: Road
    static_mesh: Mesh
    object_mesh: Mesh  # vertices box-local, triangle indices local to this mesh
    vert_object: np.ndarray  # [Vo] object row of each object vertex
    obj_class: np.ndarray
    obj_size: np.ndarray
    obj_s0: np.ndarray
    obj_d: np.ndarray
    obj_base_z: np.ndarray
    obj_yaw_offset: np.ndarray
    obj_speed: np.ndarray
    ego_s0: float
    ego_d: float
    ego_speed: float
    sun_world: np.ndarray  # [3] unit vector towards the sun, world frame
    # combined per-triangle attributes (static then objects) for the per-frame scene
    attributes: S.SurfaceAttributes


class _Zones:
    """1-D occupancy along s per zone; objects sharing a zone share its velocity."""

    def __init__(self) -> None:
        self.busy: dict[str, list[tuple[float, float]]] = collections.defaultdict(list)

    def free(self, zone: str, lo: float, hi: float) -> bool:
        return all(hi <= a or lo >= b for a, b in self.busy[zone])

    def take(self, zone: str, lo: float, hi: float) -> None:
        self.busy[zone].append((lo, hi))


def _make_static(road: Road, rng: np.random.Generator) -> MeshBuilder:
    """Road, sidewalks, curbs, verge, terrain, buildings and trees (world frame)."""
    mb = MeshBuilder()
    L = road.length
    ns = max(2, int(math.ceil(L / 2.0)) + 1)
    s = np.linspace(0.0, L, ns)
    lab = SEG_INDEX

    v, t, tx = _strip(road, s, -ROAD_HALF_WIDTH, ROAD_HALF_WIDTH, 0.0, 0.0)
    mb.add(v, t, lab["driveable_surface"], (0.3, 0.3, 0.32), S.TEX_ASPHALT, seed=1, tex=tx)
    for side in (-1.0, 1.0):
        sw = (0.62, 0.6, 0.57)
        v, t, tx = _strip(road, s, side * ROAD_HALF_WIDTH, side * ROAD_HALF_WIDTH, 0.0, SIDEWALK_HEIGHT)
        mb.add(v, t, lab["sidewalk"], (0.55, 0.54, 0.52), S.TEX_PLAIN, seed=2, tex=tx)  # curb face
        v, t, tx = _strip(road, s, side * ROAD_HALF_WIDTH, side * SIDEWALK_OUTER, SIDEWALK_HEIGHT, SIDEWALK_HEIGHT)
        mb.add(v, t, lab["sidewalk"], sw, S.TEX_TILES, seed=3, tex=tx)
        # verge patches alternate terrain / other_flat along s
        a = 0.0
        while a < L:
            b = min(L, a + rng.uniform(8.0, 30.0))
            sp = np.linspace(a, b, max(2, int(math.ceil((b - a) / 2.0)) + 1))
            v, t, tx = _strip(road, sp, side * SIDEWALK_OUTER, side * VERGE_OUTER, SIDEWALK_HEIGHT, SIDEWALK_HEIGHT)
            if rng.random() < 0.6:
                mb.add(v, t, lab["terrain"], (0.3, 0.45, 0.2), S.TEX_GRASS, seed=int(rng.integers(1 << 30)), tex=v)
            else:
                alb = (0.5, 0.46, 0.4) if rng.random() < 0.5 else (0.4, 0.4, 0.42)
                mb.add(v, t, lab["other_flat"], alb, S.TEX_GRAVEL, seed=int(rng.integers(1 << 30)), tex=v)
            a = b
        v, t, _ = _strip(road, s, side * VERGE_OUTER, side * TERRAIN_OUTER, SIDEWALK_HEIGHT, SIDEWALK_HEIGHT)
        mb.add(v, t, lab["terrain"], (0.33, 0.43, 0.2), S.TEX_GRASS, seed=4, tex=v)

        # buildings along the road, with gaps; some gaps become small parks (trees)
        cur = -10.0
        while cur < L + 10.0:
            cur += rng.uniform(2.0, 10.0)
            length = rng.uniform(10.0, 30.0)
            if rng.random() < 0.15:
                for _ in range(int(rng.integers(1, 4))):
                    _tree(mb, road, cur + rng.uniform(0, length), side * rng.uniform(18.0, 30.0), rng)
            else:
                setback = rng.uniform(VERGE_OUTER + 0.5, VERGE_OUTER + 3.0)
                depth, height = rng.uniform(8.0, 16.0), rng.uniform(5.0, 22.0)
                sm = cur + length / 2
                lo = np.array([-length / 2, 0.0, SIDEWALK_HEIGHT])
                hi = np.array([length / 2, depth, SIDEWALK_HEIGHT + height])
                bv, bt = box(lo, hi)
                tex = bv - np.array([lo[0], 0.0, SIDEWALK_HEIGHT])  # facade coords: along, depth, up
                local = bv.copy()
                local[:, 1] = side * (setback + bv[:, 1])
                th = float(road.heading(sm))
                c, sn = math.cos(th), math.sin(th)
                base = road.point(sm, 0.0)
                world = np.c_[base[0] + c * local[:, 0] - sn * local[:, 1],
                              base[1] + sn * local[:, 0] + c * local[:, 1], local[:, 2]]
                alb = FACADES[rng.integers(len(FACADES))] * rng.uniform(0.85, 1.1)
                mb.add(world, bt, lab["manmade"], np.clip(alb, 0, 1), S.TEX_FACADE, seed=int(rng.integers(1 << 30)),
                       tex=tex)
            cur += length
        # street trees on the sidewalk's outer edge
        cur = rng.uniform(0.0, 10.0)
        while cur < L:
            if rng.random() < 0.7:
                _tree(mb, road, cur, side * TREE_LINE, rng)
            cur += rng.uniform(8.0, 16.0)
    return mb


def _tree(mb: MeshBuilder, road: Road, s: float, d: float, rng: np.random.Generator) -> None:
    x, y = road.point(s, d)
    trunk_h, r = rng.uniform(3.0, 4.0), rng.uniform(1.4, 2.4)
    tr = rng.uniform(0.15, 0.28)
    z0 = SIDEWALK_HEIGHT
    v, t = frustum((x, y, z0 + trunk_h / 2), tr, tr * 0.7, trunk_h)
    mb.add(v, t, SEG_INDEX["vegetation"], (0.35, 0.25, 0.15), S.TEX_BARK, seed=int(rng.integers(1 << 30)))
    cz = z0 + trunk_h + 0.5 * r
    v, t = ellipsoid((x, y, cz), (r, r, 0.85 * r), subdiv=1, jitter=0.12, rng=rng)
    alb = np.array([0.2, 0.42, 0.14]) * rng.uniform(0.8, 1.2)
    mb.add(v, t, SEG_INDEX["vegetation"], np.clip(alb, 0, 1), S.TEX_FOLIAGE, seed=int(rng.integers(1 << 30)))


def generate_layout(
    seed: int,
    scene: int,
    road_length: float,
    curvature_max: float,
    straight_prob: float,
    n_objects: int,
    ego_start: float,
    ego_speed_range: Sequence[float],
) -> SceneLayout:
    """Build the time-independent layout of scene ``scene`` (pure function of its arguments)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(scene), 0x5EED_0001]))
    kappa = 0.0 if rng.random() < straight_prob else float(rng.choice([-1, 1]) * rng.uniform(0.25, 1.0) * curvature_max)
    road = Road(kappa, float(road_length))
    static_builder = _make_static(road, rng)

    ego_speed = float(rng.uniform(*ego_speed_range))
    ego_d = -LANE_INNER
    # zone: (d (signed), base z, speed along +s)
    walk_speed = {-1: rng.choice([-1, 1]) * rng.uniform(0.8, 1.6), 1: rng.choice([-1, 1]) * rng.uniform(0.8, 1.6)}
    lane_speed = {-1: ego_speed, 1: -rng.uniform(4.0, 12.0)}
    zones = _Zones()
    zones.take("lane-1", ego_start - 12.0, ego_start + 12.0)  # keep the ego's own space free (same speed as ego)

    rows: list[tuple] = []
    obj_builder = MeshBuilder()
    names = list(DETECTION_CLASSES)
    freq = np.array([CLASS_FREQ[n] for n in names])
    freq /= freq.sum()
    for k in range(int(n_objects)):
        if k < len(names):  # one guaranteed object of every class near the ego at t = 0
            cls, near = names[k], True
        else:
            cls, near = names[int(rng.choice(len(names), p=freq))], False
        l, w, h = np.array(MEAN_SIZES[cls]) * rng.uniform(0.9, 1.1, 3)
        zw = CLASS_ZONES[cls]
        order = rng.permutation(list(zw))
        order = sorted(order, key=lambda z: -zw[z] * rng.random())
        placed = None
        for zone in order:
            for _ in range(20):
                side = int(rng.choice([-1, 1]))
                s0 = ego_start + rng.uniform(-20.0, 25.0) if near else rng.uniform(0.0, road.length)
                yaw_off, speed, base_z = 0.0, 0.0, 0.0
                if zone == "lane":
                    d = side * LANE_INNER + rng.uniform(-0.2, 0.2)
                    speed = lane_speed[side]
                    yaw_off = 0.0 if speed >= 0 else math.pi
                elif zone == "park":
                    d = side * (LANE_OUTER + rng.uniform(-0.15, 0.15) + max(0.0, 1.4 - w / 2) * 0.5)
                    yaw_off = (0.0 if rng.random() < 0.5 else math.pi) + rng.uniform(-0.06, 0.06)
                elif zone == "curb":
                    d, base_z = side * CURB_BAND, SIDEWALK_HEIGHT
                    yaw_off = rng.uniform(-math.pi, math.pi) if cls in ("pedestrian", "traffic_cone") else \
                        (0.0 if rng.random() < 0.5 else math.pi)
                elif zone == "walk":
                    d, base_z = side * WALK_BAND, SIDEWALK_HEIGHT
                    speed = walk_speed[side]
                    yaw_off = 0.0 if speed >= 0 else math.pi
                else:  # verge
                    d, base_z = side * rng.uniform(VERGE_CENTRE - 0.5, VERGE_CENTRE + 0.5), SIDEWALK_HEIGHT
                    yaw_off = rng.uniform(-0.1, 0.1) + (0.0 if rng.random() < 0.5 else math.pi)
                if cls == "barrier":
                    yaw_off += math.pi / 2  # nuScenes barriers: long side is the box width
                # extent along s of the rotated footprint (+ margin)
                ext = 0.5 * (abs(l * math.cos(yaw_off)) + abs(w * math.sin(yaw_off))) + 0.5
                key = f"{zone}{side}"
                if zones.free(key, s0 - ext, s0 + ext):
                    zones.take(key, s0 - ext, s0 + ext)
                    placed = (d, base_z, yaw_off, speed, s0)
                    break
            if placed is not None:
                break
        if placed is None:
            continue
        d, base_z, yaw_off, speed, s0 = placed
        row = len(rows)
        paint = PAINTS[rng.integers(len(PAINTS))] * rng.uniform(0.85, 1.1)
        for pv, pt, alb, tex in _object_parts(cls, l, w, h, np.clip(paint, 0, 1), rng):
            obj_builder.add(pv, pt, DETECTION_TO_LIDARSEG[DET_INDEX[cls]], alb, tex, instance=row + 1,
                            seed=int(rng.integers(1 << 30)), owner=row)
        rows.append((DET_INDEX[cls], l, w, h, s0, d, base_z, yaw_off, speed))

    # bushes on the verge wherever no verge object stands
    for side in (-1, 1):
        cur = rng.uniform(0.0, 6.0)
        while cur < road.length:
            r = rng.uniform(0.5, 1.2)
            if rng.random() < 0.5 and zones.free(f"verge{side}", cur - r - 0.3, cur + r + 0.3):
                x, y = road.point(cur, side * rng.uniform(SIDEWALK_OUTER + r + 0.2, VERGE_OUTER - r - 0.2))
                v, t = ellipsoid((x, y, SIDEWALK_HEIGHT + 0.6 * r), (r, r * rng.uniform(0.7, 1.0), 0.7 * r), subdiv=1,
                                 jitter=0.15, rng=rng)
                alb = np.array([0.22, 0.4, 0.16]) * rng.uniform(0.8, 1.2)
                static_builder.add(v, t, SEG_INDEX["vegetation"], np.clip(alb, 0, 1), S.TEX_FOLIAGE,
                                   seed=int(rng.integers(1 << 30)))
            cur += rng.uniform(3.0, 9.0)

    static_mesh = static_builder.build()
    object_mesh = obj_builder.build()
    vert_object = np.concatenate(obj_builder.vert_owner) if obj_builder.vert_owner else np.zeros(0, np.int64)
    arr = np.array(rows, dtype=np.float64).reshape(-1, 9)
    sun_az, sun_el = rng.uniform(-math.pi, math.pi), rng.uniform(math.radians(25), math.radians(65))
    sun = np.array([math.cos(sun_el) * math.cos(sun_az), math.cos(sun_el) * math.sin(sun_az), math.sin(sun_el)])
    attrs = S.SurfaceAttributes.concatenate(
        [S.SurfaceAttributes.from_mesh(static_mesh),
         S.SurfaceAttributes.from_mesh(object_mesh, len(static_mesh.vertices))]
    )
    return SceneLayout(
        road=road, static_mesh=static_mesh, object_mesh=object_mesh, vert_object=vert_object,
        obj_class=arr[:, 0].astype(np.int64), obj_size=arr[:, 1:4].copy(), obj_s0=arr[:, 4].copy(),
        obj_d=arr[:, 5].copy(), obj_base_z=arr[:, 6].copy(), obj_yaw_offset=arr[:, 7].copy(),
        obj_speed=arr[:, 8].copy(), ego_s0=float(ego_start), ego_d=ego_d, ego_speed=ego_speed, sun_world=sun,
        attributes=attrs,
    )


# ----------------------------------------------------------------------------- world


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass
class FrameState:
    """The scene at one time, in the LiDAR frame of that time, before any sensor is simulated."""

    scene: S.MeshScene
    lidar2world: np.ndarray  # [4, 4] float64
    sun: np.ndarray  # [3] unit vector towards the sun, LiDAR frame
    boxes: np.ndarray  # [O, 9] float64 all objects (x, y, z, l, w, h, yaw, vx, vy), LiDAR frame
    box_labels: np.ndarray  # [O] int64
    instance_ids: np.ndarray  # [O] int64 (row + 1)


class SyntheticWorld:
    """Procedural driving world with a nuScenes-like sensor rig (LiDAR + 6 cameras).

    All arguments are plain values so Hydra can instantiate it from YAML.

    Args:
        image_size: (H, W) camera image size in pixels.
        lidar_azimuth_steps: azimuth samples per revolution.
        lidar_beams: number of LiDAR rings (elevations evenly spaced, top ring first).
        lidar_height: LiDAR height above the road in metres (road = plane z = -lidar_height).
        max_range: LiDAR max range in metres (farther hits are dropped).
        lidar_elevation_deg: (top, bottom) beam elevations in degrees.
        camera_hfov_deg: horizontal field of view of the five 70-degree-class cameras.
        back_camera_hfov_deg: horizontal field of view of CAM_BACK.
        road_length: road length in metres (the ego starts at ``ego_start`` along it).
        curvature_max: largest |road curvature| in 1/m (gently curved roads).
        straight_prob: probability that a scene's road is straight.
        n_objects: objects placed per scene along the whole road (the first 10, one per
            detection class, within ~25 m of the ego's start).
        ego_start: arc length of the ego at frame 0, metres.
        ego_speed_range: (min, max) ego speed in m/s, drawn per scene.
        dt: time between frames in seconds.
        sweeps: LiDAR sweeps per frame including the keyframe (1 = keyframe only; the paper: 10).
        sweep_dt: time between LiDAR sweeps in seconds (nuScenes' LiDAR spins at 20 Hz: 0.05).
        box_range: boxes whose centre is within this xy distance of the LiDAR are returned.
        shadows: cast shadow rays towards the sun for camera shading.
        raycast_threads: Open3D threads per cast (0 = all cores; 1 suits DataLoader workers).
        layout_cache_size: scene layouts kept in memory (per process).
    """

    def __init__(
        self,
        image_size: Sequence[int] = (96, 176),
        lidar_azimuth_steps: int = 1024,
        lidar_beams: int = 32,
        lidar_height: float = 1.84,
        max_range: float = 70.0,
        lidar_elevation_deg: Sequence[float] = (10.0, -30.0),
        camera_hfov_deg: float = 70.0,
        back_camera_hfov_deg: float = 110.0,
        road_length: float = 400.0,
        curvature_max: float = 0.004,
        straight_prob: float = 0.4,
        n_objects: int = 100,
        ego_start: float = 100.0,
        ego_speed_range: Sequence[float] = (3.0, 8.0),
        dt: float = 0.5,
        sweeps: int = 1,
        sweep_dt: float = 0.05,
        box_range: float = 60.0,
        shadows: bool = True,
        raycast_threads: int = 1,
        layout_cache_size: int = 8,
    ) -> None:
        image_size = tuple(int(v) for v in image_size)
        if len(image_size) != 2 or min(image_size) < 8:
            raise ValueError(f"image_size={list(image_size)}: expected (H, W) with both >= 8 pixels")
        for name, val, lo in (("lidar_azimuth_steps", lidar_azimuth_steps, 8), ("lidar_beams", lidar_beams, 2),
                              ("n_objects", n_objects, 0), ("layout_cache_size", layout_cache_size, 1),
                              ("raycast_threads", raycast_threads, 0), ("sweeps", sweeps, 1)):
            if int(val) != val or val < lo:
                raise ValueError(f"{name}={val}: expected an integer >= {lo}")
        for name, val in (("lidar_height", lidar_height), ("max_range", max_range), ("road_length", road_length),
                          ("dt", dt), ("sweep_dt", sweep_dt), ("box_range", box_range)):
            if not (val > 0 and math.isfinite(val)):
                raise ValueError(f"{name}={val}: expected a positive finite number")
        elev = tuple(float(v) for v in lidar_elevation_deg)
        if len(elev) != 2 or not (90 > elev[0] > elev[1] > -90):
            raise ValueError(f"lidar_elevation_deg={list(elev)}: expected (top, bottom) with 90 > top > bottom > -90")
        for name, val in (("camera_hfov_deg", camera_hfov_deg), ("back_camera_hfov_deg", back_camera_hfov_deg)):
            if not 10 <= val <= 170:
                raise ValueError(f"{name}={val}: expected a field of view in [10, 170] degrees")
        speeds = tuple(float(v) for v in ego_speed_range)
        if len(speeds) != 2 or not 0 <= speeds[0] <= speeds[1]:
            raise ValueError(f"ego_speed_range={list(speeds)}: expected (min, max) with 0 <= min <= max")
        if not 0 <= ego_start <= road_length:
            raise ValueError(f"ego_start={ego_start}: expected a position within [0, road_length={road_length}]")
        if not 0 <= curvature_max <= 0.02:
            raise ValueError(f"curvature_max={curvature_max}: expected 0 <= curvature_max <= 0.02 1/m (gentle curves)")
        if not 0 <= straight_prob <= 1:
            raise ValueError(f"straight_prob={straight_prob}: expected a probability in [0, 1]")

        self.image_size = image_size
        self.lidar_azimuth_steps = int(lidar_azimuth_steps)
        self.lidar_beams = int(lidar_beams)
        self.lidar_height = float(lidar_height)
        self.max_range = float(max_range)
        self.lidar_elevation_deg = elev
        self.camera_hfov_deg = float(camera_hfov_deg)
        self.back_camera_hfov_deg = float(back_camera_hfov_deg)
        self.road_length = float(road_length)
        self.curvature_max = float(curvature_max)
        self.straight_prob = float(straight_prob)
        self.n_objects = int(n_objects)
        self.ego_start = float(ego_start)
        self.ego_speed_range = speeds
        self.dt = float(dt)
        self.sweeps = int(sweeps)
        self.sweep_dt = float(sweep_dt)
        self.box_range = float(box_range)
        self.shadows = bool(shadows)
        self.raycast_threads = int(raycast_threads)
        self.layout_cache_size = int(layout_cache_size)

        self.lidar = S.LidarSpec.make(self.lidar_beams, self.lidar_azimuth_steps, elev[0], elev[1], self.max_range)
        self.rig = S.CameraRig.make(self.image_size, self.camera_hfov_deg, self.back_camera_hfov_deg)
        self._layouts: collections.OrderedDict[tuple[int, int], SceneLayout] = collections.OrderedDict()

    # -- identity -------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        """Constructor arguments that change the generated data (plain JSON types)."""
        return {
            "image_size": list(self.image_size), "lidar_azimuth_steps": self.lidar_azimuth_steps,
            "lidar_beams": self.lidar_beams, "lidar_height": self.lidar_height, "max_range": self.max_range,
            "lidar_elevation_deg": list(self.lidar_elevation_deg), "camera_hfov_deg": self.camera_hfov_deg,
            "back_camera_hfov_deg": self.back_camera_hfov_deg, "road_length": self.road_length,
            "curvature_max": self.curvature_max, "straight_prob": self.straight_prob, "n_objects": self.n_objects,
            "ego_start": self.ego_start, "ego_speed_range": list(self.ego_speed_range), "dt": self.dt,
            "sweeps": self.sweeps, "sweep_dt": self.sweep_dt, "box_range": self.box_range, "shadows": self.shadows, "generator_version": GENERATOR_VERSION,
        }

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.config(), sort_keys=True).encode()).hexdigest()[:16]

    def __repr__(self) -> str:
        return f"SyntheticWorld({', '.join(f'{k}={v}' for k, v in self.config().items())})"

    @property
    def camera_names(self) -> tuple[str, ...]:
        return S.CAMERA_NAMES

    @staticmethod
    def scene_name(seed: int, scene: int) -> str:
        return f"syn-{int(seed)}-{int(scene):05d}"

    # -- generation -----------------------------------------------------------

    def layout(self, seed: int, scene: int) -> SceneLayout:
        """Time-independent layout of a scene (cached per process, LRU)."""
        key = (int(seed), int(scene))
        if key in self._layouts:
            self._layouts.move_to_end(key)
            return self._layouts[key]
        lay = generate_layout(seed, scene, self.road_length, self.curvature_max, self.straight_prob, self.n_objects,
                              self.ego_start, self.ego_speed_range)
        self._layouts[key] = lay
        while len(self._layouts) > self.layout_cache_size:
            self._layouts.popitem(last=False)
        return lay

    @staticmethod
    def _check_index(name: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name}={value!r}: expected a non-negative integer")
        return int(value)

    def frame_state(self, seed: int, scene: int, frame: int) -> FrameState:
        """Place the ego and every object at t = frame * dt and build the raycasting scene."""
        seed, scene, frame = (self._check_index(n, v) for n, v in (("seed", seed), ("scene", scene), ("frame", frame)))
        return self.state_at(seed, scene, frame * self.dt, f"frame={frame}")

    def state_at(self, seed: int, scene: int, t: float, what: str | None = None) -> FrameState:
        """Place the ego and every object at time ``t`` (s, any sign; frame k is t = k * dt) and build the
        raycasting scene in the LiDAR frame of that time. ``what`` names the request in errors."""
        seed, scene = (self._check_index(n, v) for n, v in (("seed", seed), ("scene", scene)))
        lay = self.layout(seed, scene)
        ego_s = lay.ego_s0 + lay.ego_speed * t
        if not 0.0 <= ego_s <= lay.road.length:
            raise ValueError(
                f"{what or f't={t:g} s'}: the ego (at s={ego_s:.1f} m) would be off the road "
                f"(road_length={lay.road.length:g} m, ego_start={lay.ego_s0:g} m); use fewer frames or sweeps, "
                f"or a longer road"
            )
        road = lay.road
        ego_yaw = float(road.heading(ego_s))
        ego_xy = road.point(ego_s, lay.ego_d)
        rot = _yaw_matrix(ego_yaw)
        lidar2world = np.eye(4)
        lidar2world[:3, :3] = rot
        lidar2world[:3, 3] = [ego_xy[0], ego_xy[1], self.lidar_height]

        # objects at time t (they follow the road at constant speed)
        s_t = lay.obj_s0 + lay.obj_speed * t
        xy = road.point(s_t, lay.obj_d)
        yaw = road.heading(s_t) + lay.obj_yaw_offset
        z = lay.obj_base_z + lay.obj_size[:, 2] / 2
        vel = lay.obj_speed[:, None] * road.tangent(s_t)
        # object vertices: rotate box-local vertices by their object's yaw and translate
        vo = lay.vert_object
        c, sn = np.cos(yaw)[vo], np.sin(yaw)[vo]
        lv = lay.object_mesh.vertices
        ov = np.stack([xy[vo, 0] + c * lv[:, 0] - sn * lv[:, 1], xy[vo, 1] + sn * lv[:, 0] + c * lv[:, 1],
                       z[vo] + lv[:, 2]], axis=1)
        world_v = np.concatenate([lay.static_mesh.vertices, ov])
        lidar_v = (world_v - lidar2world[:3, 3]) @ rot  # R^T (p - t)
        scene_obj = S.MeshScene(lidar_v, lay.attributes, self.raycast_threads)

        centre = np.c_[xy, z] - lidar2world[:3, 3]
        centre = centre @ rot
        v_l = vel @ rot[:2, :2]
        boxes = np.c_[centre, lay.obj_size, _wrap(yaw - ego_yaw), v_l]
        return FrameState(scene_obj, lidar2world, lay.sun_world @ rot, boxes, lay.obj_class.copy(),
                          np.arange(1, len(boxes) + 1, dtype=np.int64))

    def sweep_points(self, seed: int, scene: int, frame: int, lidar2world: np.ndarray) -> list[np.ndarray]:
        """The earlier sweeps of a frame: for k = 1..sweeps-1, the LiDAR at t = frame * dt - k * sweep_dt.

        Each sweep is cast in its own LiDAR frame, loses its returns within ``SWEEP_MIN_DISTANCE``
        (|x| and |y|, like the nuScenes reader and mmdet3d), and is moved into the keyframe's LiDAR
        frame (``lidar2world`` of the keyframe) with time_lag = k * sweep_dt.

        Returns:
            sweeps-1 float32 arrays [P_k, 6] in the ``unipad.data.points`` layout, k = 1 first.
        """
        world2key = np.linalg.inv(lidar2world)
        out = []
        for k in range(1, self.sweeps):
            st = self.state_at(seed, scene, frame * self.dt - k * self.sweep_dt, f"frame={frame}, sweep {k}")
            p = S.cast_lidar(st.scene, self.lidar)["points"]
            p = p[~((np.abs(p[:, 0]) < SWEEP_MIN_DISTANCE) & (np.abs(p[:, 1]) < SWEEP_MIN_DISTANCE))]
            rel = world2key @ st.lidar2world
            p[:, :3] = (p[:, :3].astype(np.float64) @ rel[:3, :3].T + rel[:3, 3]).astype(np.float32)
            p[:, TIME_LAG] = np.float32(k * self.sweep_dt)
            out.append(p)
        return out

    def frame(self, seed: int, scene: int, frame: int, cameras: bool = True, images: bool = True) -> dict[str, Any]:
        """Simulate all sensors for one frame.

        Returns a dict of numpy arrays (LiDAR frame of this frame, metres):
            points [P, 6] float32 in the ``unipad.data.points`` layout (x, y, z, intensity 0..255,
            time_lag s, ring 0 = top beam): the keyframe's points, then the earlier sweeps (k = 1
            first) when ``sweeps`` > 1;
            point_labels [P] int64 lidarseg 1..16 for keyframe points, 0 for sweep points (as
            nuScenes: only keyframes are labelled); point_instances [P] int64 (0 = stuff or sweep);
            images [6, 3, H, W] uint8; depth_maps [6, H, W] float32 camera z (0 = sky);
            intrinsics [6, 3, 3], cam2lidar [6, 4, 4], lidar2img [6, 4, 4] float32;
            image_size (H, W) tuple of int; cam_names (list of 6 str);
            boxes [M, 9] float32 (x, y, z, l, w, h, yaw, vx, vy) with absolute velocity
            rotated into the LiDAR frame; box_labels [M] int64 0..9; box_instance_ids [M];
            num_lidar_pts [M] int64 (keyframe points only); lidar2world [4, 4] float64;
            timestamp (s, float); scene (str); scene_index, frame, seed (int).
            With ``images=False`` the cameras are not rendered: the calibrations, image_size and
            cam_names are returned, images and depth_maps are not. With ``cameras=False`` every
            camera key is omitted (LiDAR-only benchmark).
        """
        st = self.frame_state(seed, scene, frame)
        lid = S.cast_lidar(st.scene, self.lidar)
        keep = np.hypot(st.boxes[:, 0], st.boxes[:, 1]) <= self.box_range
        counts = np.bincount(lid["instances"], minlength=len(st.boxes) + 1)[1:]
        points, labels, instances = [lid["points"]], [lid["labels"]], [lid["instances"]]
        for p in self.sweep_points(seed, scene, frame, st.lidar2world):
            points.append(p)
            labels.append(np.zeros(len(p), np.int64))
            instances.append(np.zeros(len(p), np.int64))
        out: dict[str, Any] = {
            "points": np.concatenate(points),
            "point_labels": np.concatenate(labels),
            "point_instances": np.concatenate(instances),
            "boxes": st.boxes[keep].astype(np.float32),
            "box_labels": st.box_labels[keep],
            "box_instance_ids": st.instance_ids[keep],
            "num_lidar_pts": counts[keep].astype(np.int64),
            "lidar2world": st.lidar2world,
            "timestamp": float(frame * self.dt),
            "scene": self.scene_name(seed, scene),
            "scene_index": int(scene),
            "frame": int(frame),
            "seed": int(seed),
        }
        if cameras:
            out.update(intrinsics=self.rig.intrinsics.astype(np.float32), cam2lidar=self.rig.cam2lidar.astype(np.float32),
                       lidar2img=self.rig.lidar2img.astype(np.float32), cam_names=list(S.CAMERA_NAMES),
                       image_size=tuple(self.image_size))
            if images:
                out["images"], out["depth_maps"] = S.render_cameras(st.scene, self.rig, st.sun, self.shadows)
        return out


__all__ = ["SyntheticWorld", "SceneLayout", "FrameState", "Road", "Mesh", "generate_layout", "MEAN_SIZES",
           "GENERATOR_VERSION", "SWEEP_MIN_DISTANCE"]
