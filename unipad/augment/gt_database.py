"""GT-paste (object database sampling): the training split's ground-truth objects, and the transform pasting them.

The database holds every ground-truth box of the training frames with at least ``min_points`` LiDAR points
inside it (official: 5 for every class), with those points (all columns of ``unipad.data.points``; xyz
relative to the box centre), its class, attribute and velocity flag. It is built once, from the frames as
loaded (before any transform: no augmentation, no range filter), and written atomically (temp file + rename)
to one ``.npz`` whose header is its key: the format, ``SCHEMA``, ``min_points`` and the data's identity
(the nuScenes root, sweeps and sample tokens, or the synthetic frames' cache keys). The default file name
carries a hash of that key, so other settings or other data never read a stale file; an explicit path with
another key is refused with one line naming what differs. Processes that need the same missing database
build it one at a time (an exclusive lock on ``<file>.lock``); the others then load it.

:class:`ObjectPaste` is the train transform (official ``UnifiedObjectSample`` with the ``DataBaseSampler``
settings of ``final_uvtr_lidar_vs0.075_finetune.py``): per class, in ``sample_groups`` order, it draws
``target - (boxes of that class already in the frame)`` database objects, rejects those whose BEV box
overlaps a box of the frame or one pasted before, removes the frame's points inside the accepted boxes and
appends the objects' points (at their own recorded position: objects are not moved). The data module binds
it to its training set (:func:`attach_object_paste`), which builds or loads the database.

    from unipad.augment.gt_database import build_gt_database
    db = build_gt_database(datamodule, cache_dir=".cache/unipad/gt_database")   # or a Dataset, or out_path=FILE
"""
from __future__ import annotations

import copy
import hashlib
import json
import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Subset

from unipad.artifacts.checkpoint import atomic_path, follow_umask
from unipad.artifacts.filelock import exclusive_lock
from unipad.boxes.coder import box_corners_bev
from unipad.boxes.iou import convex_intersection_area
from unipad.data.classes import DETECTION_CLASSES
from unipad.data.transforms import Compose, points_in_boxes

log = logging.getLogger("unipad")

FORMAT = "unipad-gt-database"
SCHEMA = 1
# official DataBaseSampler (final_uvtr_lidar_vs0.075_finetune.py): per-frame target counts and the point minimum
OFFICIAL_SAMPLE_GROUPS = {"car": 2, "truck": 3, "construction_vehicle": 7, "bus": 4, "trailer": 6, "barrier": 2,
                          "motorcycle": 6, "bicycle": 6, "pedestrian": 2, "traffic_cone": 2}
OFFICIAL_MIN_POINTS = 5
# per-box keys of a sample (unipad.data.nuscenes.dataset) that a paste extends, with the pasted objects' values
BOX_KEYS = ("boxes", "box_labels", "box_attributes", "box_instance_ids", "num_lidar_pts", "num_radar_pts",
            "box_velocity_valid", "box_tokens")


@dataclass
class GTDatabase:
    """A loaded object database (E objects).

    Attributes:
        path: the file.
        key: its header (format, schema, min_points, data identity).
        boxes: [E, 9] float64 (x, y, z, l, w, h, yaw, vx, vy), LiDAR frame of the source frame.
        labels: [E] int64 class in 0..9 (``DETECTION_CLASSES``).
        attributes: [E] int64 attribute index (-1 = none).
        velocity_valid: [E] bool.
        offsets: [E + 1] int64: object e's points are ``points[offsets[e]:offsets[e + 1]]``.
        points: [N, C] float32, xyz relative to the object's box centre, the other columns as loaded.
    """

    path: Path
    key: dict
    boxes: np.ndarray
    labels: np.ndarray
    attributes: np.ndarray
    velocity_valid: np.ndarray
    offsets: np.ndarray
    points: np.ndarray

    def __len__(self) -> int:
        return len(self.labels)

    def object_points(self, e: int) -> np.ndarray:
        """[n, C] points of object ``e`` at its box (xyz in the source frame's LiDAR frame)."""
        p = self.points[self.offsets[e]:self.offsets[e + 1]].copy()
        p[:, :3] += self.boxes[e, :3].astype(p.dtype)
        return p

    def counts(self) -> dict[str, int]:
        """Objects per class name."""
        return {n: int((self.labels == c).sum()) for c, n in enumerate(DETECTION_CLASSES)}


# ----- the training set behind a data module / wrapper -------------------------------------------------------

def _unwrap(dataset: Any) -> tuple[Any, list[int]]:
    """(base data set, its indices) behind ``Subset`` and class-balancing wrappers (unique frames only)."""
    indices: list[int] | None = None
    while True:
        if isinstance(dataset, Subset):
            inner = list(dataset.indices)
            indices = inner if indices is None else [inner[i] for i in indices]
            dataset = dataset.dataset
        elif hasattr(dataset, "balanced_dataset"):  # samplers.CBGSDataset: the frames it duplicates
            dataset = dataset.balanced_dataset
        else:
            break
    return dataset, sorted(set(range(len(dataset)) if indices is None else indices))


def training_set(source: Any) -> Any:
    """The training data set of a data module (``setup`` then ``train_set``), or ``source`` itself."""
    if hasattr(source, "train_set") and hasattr(source, "setup"):
        source.setup("fit")
        if source.train_set is None:
            raise ValueError(f"build_gt_database: {type(source).__name__} has no training set")
        return source.train_set
    return source


def data_identity(dataset: Any) -> dict:
    """What the database is built from: the data set's kind and a hash of the frames it reads."""
    base, indices = _unwrap(dataset)
    if hasattr(base, "records") and hasattr(base, "root"):  # nuScenes reader
        frames = "\n".join(f"{base.records[i]['sample_token']} {base.records[i]['lidar_path']}" for i in indices)
        ident = {"source": "nuscenes", "root": str(base.root), "sweeps": int(base.sweeps),
                 "sweep_min_distance": float(base.sweep_min_distance)}
    elif hasattr(base, "cache_key") and hasattr(base, "locate"):  # synthetic world
        frames = "\n".join(base.cache_key(*base.locate(i)) for i in indices)
        ident = {"source": "synthetic"}
    else:
        raise ValueError(f"build_gt_database: {type(base).__name__}: expected a nuScenes or synthetic data set "
                         "(records + root, or cache_key + locate)")
    ident.update(frames=len(indices), frames_sha256=hashlib.sha256(frames.encode()).hexdigest())
    return ident


def raw_frames(dataset: Any) -> Iterator[dict[str, Any]]:
    """The numpy samples of the training frames as loaded, before any transform (no augmentation, no filter)."""
    base, indices = _unwrap(dataset)
    if hasattr(base, "load_frame"):  # synthetic: the frame before its transform
        load = base.load_frame
    elif hasattr(base, "load_sample"):  # nuScenes: the same reader without transform and cameras
        raw = copy.copy(base)
        raw.transform, raw.cameras = None, []
        load = raw.load_sample
    else:
        raise ValueError(f"build_gt_database: {type(base).__name__}: expected load_frame or load_sample")
    for i in indices:
        yield load(i)


# ----- build / load ------------------------------------------------------------------------------------------

def database_key(dataset: Any, min_points: int) -> dict:
    return {"format": FORMAT, "schema": SCHEMA, "min_points": int(min_points), "data": data_identity(dataset)}


def default_path(cache_dir: str | Path, key: dict) -> Path:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return Path(cache_dir) / f"gt_database-{digest}.npz"


def _objects(sample: dict[str, Any], min_points: int) -> Iterator[tuple[np.ndarray, int, int, bool, np.ndarray]]:
    """(box [9], label, attribute, velocity valid, points [n, C] relative to the centre) of each kept object."""
    boxes = np.asarray(sample.get("boxes", np.zeros((0, 9))), dtype=np.float64).reshape(-1, 9)
    if not len(boxes):
        return
    labels = np.asarray(sample["box_labels"]).reshape(-1)
    attrs = np.asarray(sample.get("box_attributes", np.full(len(boxes), -1))).reshape(-1)
    vel_ok = np.asarray(sample.get("box_velocity_valid", np.ones(len(boxes), bool))).reshape(-1)
    points = np.asarray(sample["points"], dtype=np.float32)
    inside = points_in_boxes(points[:, :3], boxes)
    for m in range(len(boxes)):
        p = points[inside[:, m]]
        if len(p) >= min_points and 0 <= int(labels[m]) < len(DETECTION_CLASSES):
            p = p.copy()
            p[:, :3] -= boxes[m, :3].astype(np.float32)
            yield boxes[m], int(labels[m]), int(attrs[m]), bool(vel_ok[m]), p


def _write(path: Path, key: dict, dataset: Any, min_points: int) -> None:
    boxes, labels, attrs, vel_ok, pts, offsets = [], [], [], [], [], [0]
    frames = 0
    for sample in raw_frames(dataset):
        frames += 1
        for box, label, attr, ok, p in _objects(sample, min_points):
            boxes.append(box)
            labels.append(label)
            attrs.append(attr)
            vel_ok.append(ok)
            pts.append(p)
            offsets.append(offsets[-1] + len(p))
    columns = pts[0].shape[1] if pts else 6
    with atomic_path(path) as tmp:
        np.savez(tmp, header=np.array(json.dumps(key, sort_keys=True)),
                 boxes=np.asarray(boxes, np.float64).reshape(-1, 9), labels=np.asarray(labels, np.int64),
                 attributes=np.asarray(attrs, np.int64), velocity_valid=np.asarray(vel_ok, bool),
                 offsets=np.asarray(offsets, np.int64),
                 points=np.concatenate(pts) if pts else np.zeros((0, columns), np.float32))
        follow_umask(tmp)
    log.info("GT database: %d objects from %d training frames written to %s", len(labels), frames, path)


def _differences(found: dict, want: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(found) | set(want)):
        a, b = found.get(k), want.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}={a!r} (expected {b!r})")
    return out


def load_gt_database(path: str | Path, key: Mapping | None = None) -> GTDatabase:
    """Read a database file; with ``key``, a one-line ValueError naming the file and what differs when it was built
    from other data or settings."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        header = json.loads(str(arrays.pop("header")))
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{path}: unreadable GT database ({type(e).__name__}); delete it to rebuild") from None
    if header.get("format") != FORMAT:
        raise ValueError(f"{path}: not a GT database (format {header.get('format')!r}, expected {FORMAT!r})")
    if key is not None and header != dict(key):
        raise ValueError(f"{path}: GT database built for other data or settings: "
                         f"{'; '.join(_differences(header, dict(key)))}; delete it or choose another path")
    return GTDatabase(path, header, arrays["boxes"], arrays["labels"], arrays["attributes"],
                      arrays["velocity_valid"], arrays["offsets"], arrays["points"])


def build_gt_database(source: Any, out_path: str | Path | None = None, cache_dir: str | Path | None = None,
                      min_points: int = OFFICIAL_MIN_POINTS) -> GTDatabase:
    """The database of a training set, built once (then loaded).

    Args:
        source: a data module (its ``train_set`` after ``setup``) or its training data set (``Subset`` and
            class-balancing wrappers are looked through: each frame counts once).
        out_path: the file; None = ``<cache_dir>/gt_database-<hash of the key>.npz``.
        cache_dir: folder of the default file.
        min_points: objects with fewer LiDAR points inside their box are left out (official 5).
    """
    if isinstance(min_points, bool) or int(min_points) != min_points or min_points < 1:
        raise ValueError(f"gt_database: min_points={min_points!r}: expected an integer >= 1")
    dataset = training_set(source)
    key = database_key(dataset, int(min_points))
    if out_path is None:
        if cache_dir is None:
            raise ValueError("build_gt_database: give out_path or cache_dir (where the database file goes)")
        out_path = default_path(cache_dir, key)
    path = Path(out_path)
    if not path.is_file():
        with exclusive_lock(f"{path}.lock", what=f"GT database {path}"):
            if not path.is_file():  # another process may have written it while this one waited
                _write(path, key, dataset, int(min_points))
    return load_gt_database(path, key)


# ----- the transform -----------------------------------------------------------------------------------------

def _bev_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[A, B] bool: the rotated BEV rectangles of boxes a [A, >=7] and b [B, >=7] overlap (positive area)."""
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)), dtype=bool)
    ca = box_corners_bev(torch.from_numpy(np.asarray(a, np.float64)))
    cb = box_corners_bev(torch.from_numpy(np.asarray(b, np.float64)))
    return (convex_intersection_area(ca, cb) > 1e-6).numpy()


class ObjectPaste:
    """Paste database objects into a training frame (see the module docstring); LiDAR only.

    Camera images are not changed (the official fusion fine-tune also pastes image crops: not done here), so
    keep it to LiDAR fine-tunes. Pasted boxes get instance id -1, no radar points, an empty token, and as
    ``num_lidar_pts`` the points pasted; pasted points get lidarseg label 0 (ignore).

    Args:
        sample_groups: {class name: objects per frame after pasting} (official ``OFFICIAL_SAMPLE_GROUPS``).
        min_points: database objects need at least this many points (official 5).
        database: the database file, or None = ``<cache_dir>/gt_database-<key hash>.npz``, built by the data
            module from its training set when missing.
        cache_dir: folder of the default database file.
    """

    def __init__(self, sample_groups: Mapping[str, int] | None = None, min_points: int = OFFICIAL_MIN_POINTS,
                 database: str | None = None, cache_dir: str | None = None) -> None:
        groups = dict(OFFICIAL_SAMPLE_GROUPS if sample_groups is None else sample_groups)
        unknown = [n for n in groups if n not in DETECTION_CLASSES]
        if unknown:
            raise ValueError(f"ObjectPaste: sample_groups: unknown class(es) {unknown}; expected names from "
                             f"{list(DETECTION_CLASSES)}")
        for name, n in groups.items():
            if isinstance(n, bool) or int(n) != n or n < 0:
                raise ValueError(f"ObjectPaste: sample_groups.{name}={n!r}: expected an integer >= 0")
        if database is None and cache_dir is None:
            raise ValueError("ObjectPaste: give database (a file) or cache_dir (where the database is kept)")
        self.sample_groups = {n: int(v) for n, v in groups.items()}
        self.min_points = int(min_points)
        self.database, self.cache_dir = database, cache_dir
        self.db: GTDatabase | None = None
        self._pools: dict[int, np.ndarray] = {}

    def attach(self, dataset: Any) -> GTDatabase:
        """Build (once) or load the database of ``dataset`` (the training set) and use it."""
        return self.use(build_gt_database(dataset, self.database, self.cache_dir, self.min_points))

    def use(self, db: GTDatabase) -> GTDatabase:
        self.db = db
        self._pools = {c: np.flatnonzero(db.labels == c) for c in range(len(DETECTION_CLASSES))}
        log.info("GT-paste: database %s (%s)", db.path, ", ".join(f"{n} {k}" for n, k in db.counts().items() if k))
        return db

    def draw(self, boxes: np.ndarray, labels: np.ndarray, rng: np.random.Generator) -> list[int]:
        """Database indices to paste into a frame with ``boxes`` [M, >=7] / ``labels`` [M] (collision-free)."""
        if self.db is None:
            raise ValueError("ObjectPaste: no database attached (the data module attaches it to the training set; "
                             "call attach(dataset) when using the transform by itself)")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"ObjectPaste: rng: expected a numpy.random.Generator, got {type(rng).__name__}")  # noqa: TRY004
        taken = np.asarray(boxes, np.float64)[:, :7] if len(boxes) else np.zeros((0, 7))
        chosen: list[int] = []
        for name, target in self.sample_groups.items():
            c = DETECTION_CLASSES.index(name)
            want = target - int((labels == c).sum())
            pool = self._pools.get(c, np.zeros(0, np.int64))
            if want <= 0 or not len(pool):
                continue
            for e in rng.choice(pool, size=min(want, len(pool)), replace=False):
                box = self.db.boxes[e:e + 1, :7]
                if _bev_overlap(box, taken).any():  # the frame's boxes and every object pasted before
                    continue
                chosen.append(int(e))
                taken = np.concatenate([taken, box])
        return chosen

    def __call__(self, sample: dict[str, Any], rng: np.random.Generator | None = None) -> dict[str, Any]:
        sample = dict(sample)
        boxes = np.asarray(sample.get("boxes", np.zeros((0, 9))))
        labels = np.asarray(sample.get("box_labels", np.zeros(0, np.int64))).reshape(-1)
        chosen = self.draw(boxes, labels, rng)
        if not chosen:
            return sample
        db = self.db
        points = np.asarray(sample["points"])
        if points.shape[1] != db.points.shape[1]:
            raise ValueError(f"ObjectPaste: sample points have {points.shape[1]} columns, the database {db.path} "
                             f"{db.points.shape[1]}; rebuild it for this data")
        new_boxes = db.boxes[chosen]
        keep = ~points_in_boxes(points[:, :3], new_boxes).any(1)
        pasted = [db.object_points(e) for e in chosen]
        counts = np.array([len(p) for p in pasted], np.int64)
        sample["points"] = np.concatenate([points[keep]] + pasted).astype(points.dtype, copy=False)
        for k, fill in (("point_labels", 0), ("point_instances", -1)):
            if sample.get(k) is not None:
                v = np.asarray(sample[k])
                sample[k] = np.concatenate([v[keep], np.full(int(counts.sum()), fill, v.dtype)])
        added = {"boxes": new_boxes, "box_labels": db.labels[chosen], "box_attributes": db.attributes[chosen],
                 "box_instance_ids": np.full(len(chosen), -1), "num_lidar_pts": counts,
                 "num_radar_pts": np.zeros(len(chosen)), "box_velocity_valid": db.velocity_valid[chosen]}
        for k in BOX_KEYS:
            if sample.get(k) is None:
                continue
            v = sample[k]
            if len(v) != len(boxes):
                raise ValueError(f"ObjectPaste: sample key '{k}' has {len(v)} entries for {len(boxes)} boxes")
            if k == "box_tokens":
                sample[k] = list(v) + [""] * len(chosen)
            else:
                v = np.asarray(v)
                sample[k] = np.concatenate([v, added[k].astype(v.dtype).reshape(-1, *v.shape[1:])])
        return sample

    def __repr__(self) -> str:
        return (f"ObjectPaste(sample_groups={self.sample_groups}, min_points={self.min_points}, "
                f"database={self.database!r}, cache_dir={self.cache_dir!r})")


def object_paste_transforms(dataset: Any) -> list[ObjectPaste]:
    """The :class:`ObjectPaste` steps of a training set's transform (``Compose`` or a single transform)."""
    base, _ = _unwrap(dataset)
    t = getattr(base, "transform", None)
    steps = t.transforms if isinstance(t, Compose) else [t]
    return [s for s in steps if isinstance(s, ObjectPaste)]


def attach_object_paste(dataset: Any) -> list[GTDatabase]:
    """Build or load the database of every :class:`ObjectPaste` in ``dataset``'s transform (``prepare_data.py``
    calls it to build the file before training; the data module's train loader reaches the same ``attach``
    through :func:`unipad.data.transforms.attach_steps`, which needs no import of this module)."""
    return [t.attach(dataset) for t in object_paste_transforms(dataset)]


__all__ = ["BOX_KEYS", "OFFICIAL_MIN_POINTS", "OFFICIAL_SAMPLE_GROUPS", "GTDatabase", "ObjectPaste",
           "attach_object_paste", "build_gt_database", "data_identity", "load_gt_database", "object_paste_transforms"]
