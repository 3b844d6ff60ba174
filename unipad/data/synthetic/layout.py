"""Scene layout of the synthetic world: the road, its static scenery and the placed objects.

World frame: the road frame. The road centreline starts at the origin heading along +x,
z = 0 is the road surface (an exact plane), z up.

Cross-section of the road (lateral offset d from the centreline, + = left of the driving
direction +s, metres):

    |d| <  7.0   driveable_surface, z = 0 (lanes: inner +-1.75 moving, outer +-5.25 parked)
    7.0 .. 10.0  sidewalk, raised to z = 0.15 (curb face at |d| = 7; trees at |d| = 9.5)
    10  .. 16    verge: patches of terrain / other_flat, z = 0.15 (bushes, construction, barriers)
    16  .. 60    terrain, z = 0.15, with buildings (manmade) from |d| ~ 16 outwards

Moving objects share one speed per lane / walking band, so nothing ever collides; they
follow the road at constant speed (their velocity is tangent to the road; exactly
constant on straight roads). The layout of a scene is a pure function of its arguments
(``generate_layout``); ``SyntheticWorld`` places it at a time.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from unipad.data.classes import DET_INDEX, DETECTION_CLASSES, DETECTION_TO_LIDARSEG, SEG_INDEX
from unipad.data.synthetic import sensors as S
from unipad.data.synthetic.meshes import Mesh, MeshBuilder, box, ellipsoid, frustum
from unipad.data.synthetic.objects import MEAN_SIZES, PAINTS, object_parts

# cross-section of the road (lateral offsets |d| and heights, metres; see the module docstring)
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
FACADES = np.array(
    [[0.6, 0.3, 0.22], [0.78, 0.72, 0.6], [0.55, 0.55, 0.57], [0.85, 0.83, 0.8], [0.45, 0.38, 0.32], [0.7, 0.62, 0.5]]
)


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
        for pv, pt, alb, tex in object_parts(cls, l, w, h, np.clip(paint, 0, 1), rng):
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


__all__ = ["Road", "SceneLayout", "generate_layout", "ROAD_HALF_WIDTH"]
