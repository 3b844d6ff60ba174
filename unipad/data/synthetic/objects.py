"""Object models of the synthetic world: the ten detection classes as part meshes in their box frame.

Box-local frame: origin at the box centre, x forward (length), y left (width), z up (height),
metres; every part of an object lies inside its box [-l/2, l/2] x [-w/2, w/2] x [-h/2, h/2].
"""
from __future__ import annotations

import numpy as np

from unipad.data.classes import DETECTION_CLASSES
from unipad.data.synthetic import sensors as S
from unipad.data.synthetic.meshes import box, ellipsoid, frustum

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

# body colours (RGB in [0, 1]) an object draws its paint from; glass and tyres are fixed
PAINTS = np.array(
    [
        [0.75, 0.08, 0.07], [0.1, 0.2, 0.55], [0.85, 0.85, 0.85], [0.08, 0.08, 0.09], [0.5, 0.52, 0.55],
        [0.15, 0.4, 0.2], [0.8, 0.6, 0.15], [0.35, 0.2, 0.12], [0.3, 0.6, 0.8], [0.6, 0.1, 0.45],
    ]
)
GLASS = (0.12, 0.15, 0.2)
TYRE = (0.05, 0.05, 0.05)


def object_parts(cls: str, l: float, w: float, h: float, paint: np.ndarray, rng: np.random.Generator):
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


__all__ = ["MEAN_SIZES", "PAINTS", "object_parts"]
