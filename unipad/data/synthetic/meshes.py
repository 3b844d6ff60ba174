"""Triangle meshes of the synthetic world: the ``Mesh`` soup with per-triangle semantics, the
``MeshBuilder`` that assembles it, and the primitive shapes (box, frustum, ellipsoid).

Vertices are metres in whatever frame the caller builds in (world frame for static scenery,
box-local for objects); primitives return (vertices [V, 3] float64, triangles [T, 3] int).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from unipad.data.classes import SEG_INDEX

# LiDAR reflectivity per lidarseg class (fraction; x 255 x |cos incidence| = intensity).
REFLECTIVITY = {
    "barrier": 0.45, "bicycle": 0.3, "bus": 0.35, "car": 0.35, "construction_vehicle": 0.4,
    "motorcycle": 0.3, "pedestrian": 0.15, "traffic_cone": 0.6, "trailer": 0.35, "truck": 0.35,
    "driveable_surface": 0.08, "other_flat": 0.12, "sidewalk": 0.18, "terrain": 0.1,
    "manmade": 0.25, "vegetation": 0.12,
}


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


__all__ = ["Mesh", "MeshBuilder", "REFLECTIVITY", "box", "frustum", "ellipsoid"]
