"""GT-paste (object database sampling): the training split's ground-truth objects, and the transform pasting them.

The database holds every ground-truth box of the training frames with at least ``min_points`` LiDAR points
inside it (official: 5 for every class), with those points (all columns of ``unipad.data.points``; xyz
relative to the box centre), its class, attribute and velocity flag. It is built once, from the frames as
loaded (before any transform: no augmentation, no range filter), and written atomically (temp file + rename)
to one ``.npz`` whose header is its key: the format, ``SCHEMA``, ``min_points``, ``crops`` (null, or the
cameras of the image patches) and the data's identity (the nuScenes root, sweeps and sample tokens, or the
synthetic frames' cache keys). The default file name carries a hash of that key, so other settings or other
data never read a stale file; an explicit path with another key is refused with one line naming what differs.
Processes that need the same missing database build it one at a time (an exclusive lock on ``<file>.lock``);
the others then load it.

:class:`ObjectPaste` is the train transform (official ``UnifiedObjectSample`` with the ``DataBaseSampler``
settings of ``final_uvtr_lidar_vs0.075_finetune.py``): per class, in ``sample_groups`` order, it draws
``target - (boxes of that class already in the frame)`` database objects, rejects those whose BEV box
overlaps a box of the frame or one pasted before, removes the frame's points inside the accepted boxes and
appends the objects' points (at their own recorded position: objects are not moved). The data module binds
it to its training set (:func:`attach_object_paste`), which builds or loads the database.

Image crops (``ObjectPaste(sample_2d=True)``, the official fusion fine-tune's ``sample_2d=True,
sample_method="depth", modify_points=False``; its database is UVTR's ``create_unified_gt_database.py``):

* the database also holds, per object, one image patch: in every camera of the source frame where all 8 box
  corners are in front (z > 0), the 2D box of the projected corners (truncated to integers, clipped to the
  image) is a candidate when it is over ``CROP_MIN_SIZE`` (10) pixels wide and high; the largest one is kept
  (official intent; its code never updates the running area, so the last candidate in camera order wins, and it
  tests corner 2's row instead of every corner's depth). The patches are taken from the images as loaded (no
  resize, no photometric distortion), PNG-encoded into ``<file stem>.crops`` (memory-mapped when read: the
  workers share it) beside the ``.npz``; an object seen by no camera has none (it is still pasted into the
  LiDAR). The source camera and its 2D box are recorded.
* the transform (official ``UnifiedObjectSample.unified_sample``), after the LiDAR paste, per camera of the
  frame being augmented: every box (the frame's own and the pasted ones) with all corners in front gets the 2D
  box of its corners projected with *this frame's* ``lidar2img`` (truncated, clipped, kept when over 1 pixel
  wide and high), mean corner depth; far to near, a pasted object's patch is resized (bilinear) to its box and
  written there, and a frame object's own pixels (cut before any paste) are written back, so nearer objects
  cover farther ones. As the official code, the source camera is not used at paste time: the object stays at
  its recorded LiDAR pose and its patch is stretched to wherever that pose projects in this frame's cameras
  (the same patch in every camera seeing the whole box). On the synthetic world (one rig) the box projects to
  the same pixels as in its source frame, so the patch lands unscaled where it was cut; on nuScenes the rigs
  differ slightly between vehicles. Points are not changed by the image paste (``modify_points=False``); depth
  maps, if any, are not updated. Paste where the images are the camera images: before normalisation (on
  nuScenes after ``data.image_size``'s resize, which only rescales the 2D boxes).

The last epochs without paste (the official final fine-tunes comment the transform out for their last 5 epochs):
``ObjectPaste(stop_epochs_before_end=N, max_epochs=E)`` pastes in epochs ``0 .. E-N-1`` only. The data module's
train loader hands every item's epoch (the checkpointed sampler's, so exact on resume, and in every worker) to
the step through :meth:`ObjectPaste.set_epoch`.

    from unipad.augment.gt_database import build_gt_database
    db = build_gt_database(datamodule, cache_dir=".cache/unipad/gt_database")   # or a Dataset, or out_path=FILE
"""
from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Subset

from unipad.artifacts.checkpoint import atomic_path, follow_umask
from unipad.artifacts.filelock import exclusive_lock
from unipad.boxes.coder import box_corners_bev
from unipad.boxes.iou import convex_intersection_area
from unipad.data.classes import DETECTION_CLASSES
from unipad.data.transforms import box_corners, points_in_boxes, transform_steps

log = logging.getLogger("unipad")

FORMAT = "unipad-gt-database"
SCHEMA = 2  # 2: the "crops" key (null = LiDAR only) and, with it, the crop arrays and the .crops file
# official DataBaseSampler (final_uvtr_lidar_vs0.075_finetune.py): per-frame target counts and the point minimum
OFFICIAL_SAMPLE_GROUPS = {"car": 2, "truck": 3, "construction_vehicle": 7, "bus": 4, "trailer": 6, "barrier": 2,
                          "motorcycle": 6, "bicycle": 6, "pedestrian": 2, "traffic_cone": 2}
OFFICIAL_MIN_POINTS = 5
OFFICIAL_STOP_EPOCHS = 5  # the final fine-tunes' "comment this for the last 5 epoch"
CROP_MIN_SIZE = 10  # create_unified_gt_database.find_img_crop: a patch must be over 10 pixels wide and high
PASTE_MIN_SIZE = 1  # UnifiedObjectSample.unified_sample: a 2D box must be over 1 pixel wide and high
# per-box keys of a sample (unipad.data.nuscenes.dataset) that a paste extends, with the pasted objects' values
BOX_KEYS = ("boxes", "box_labels", "box_attributes", "box_instance_ids", "num_lidar_pts", "num_radar_pts",
            "box_velocity_valid", "box_tokens")


@dataclass
class GTDatabase:
    """A loaded object database (E objects).

    Attributes:
        path: the file.
        key: its header (format, schema, min_points, crops, data identity).
        boxes: [E, 9] float64 (x, y, z, l, w, h, yaw, vx, vy), LiDAR frame of the source frame.
        labels: [E] int64 class in 0..9 (``DETECTION_CLASSES``).
        attributes: [E] int64 attribute index (-1 = none).
        velocity_valid: [E] bool.
        offsets: [E + 1] int64: object e's points are ``points[offsets[e]:offsets[e + 1]]``.
        points: [N, C] float32, xyz relative to the object's box centre, the other columns as loaded.
        crop_camera: [E] int64 camera index of the object's image patch in its source frame (-1 = none);
            None for a LiDAR-only database.
        crop_box: [E, 4] int64 (x0, y0, x1, y1) of the patch in that camera's pixels (columns x0..x1-1).
        crop_offsets: [E + 1] int64: object e's PNG is bytes ``crop_offsets[e]:crop_offsets[e + 1]`` of
            ``crops_path``.
    """

    path: Path
    key: dict
    boxes: np.ndarray
    labels: np.ndarray
    attributes: np.ndarray
    velocity_valid: np.ndarray
    offsets: np.ndarray
    points: np.ndarray
    crop_camera: np.ndarray | None = None
    crop_box: np.ndarray | None = None
    crop_offsets: np.ndarray | None = None
    _bytes: np.ndarray | None = field(default=None, repr=False, compare=False)  # this process's memory map

    def __len__(self) -> int:
        return len(self.labels)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_bytes": None}  # a worker maps the file itself (no copy through pickling)

    @property
    def has_crops(self) -> bool:
        return self.key.get("crops") is not None

    @property
    def crops_path(self) -> Path:
        return crops_path(self.path)

    def object_points(self, e: int) -> np.ndarray:
        """[n, C] points of object ``e`` at its box (xyz in the source frame's LiDAR frame)."""
        p = self.points[self.offsets[e]:self.offsets[e + 1]].copy()
        p[:, :3] += self.boxes[e, :3].astype(p.dtype)
        return p

    def crop(self, e: int) -> np.ndarray | None:
        """Object ``e``'s image patch [h, w, 3] uint8 (channels as the images were loaded), or None (no patch)."""
        if self.crop_offsets is None or self.crop_camera[e] < 0:
            return None
        if self._bytes is None:
            self._bytes = np.memmap(self.crops_path, dtype=np.uint8, mode="r")
        return cv2.imdecode(np.asarray(self._bytes[self.crop_offsets[e]:self.crop_offsets[e + 1]]),
                            cv2.IMREAD_UNCHANGED)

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


def camera_names(dataset: Any) -> list[str]:
    """The cameras whose images the training set loads (nuScenes ``cameras``, the synthetic world's rig), or a
    one-line ValueError when it loads none (the image-crop paste needs them)."""
    base, _ = _unwrap(dataset)
    names = getattr(base, "cameras", None) or getattr(getattr(base, "world", None), "camera_names", None)
    if not getattr(base, "load_images", True) or not names:
        raise ValueError("ObjectPaste(sample_2d=True): the training set loads no camera images (data.load_images="
                         "false or data.cameras=[]); the image-crop paste needs them (or sample_2d=false)")
    return [str(n) for n in names]


def raw_frames(dataset: Any, images: bool = False) -> Iterator[dict[str, Any]]:
    """The numpy samples of the training frames as loaded, before any transform (no augmentation, no filter);
    nuScenes frames without cameras unless ``images``."""
    base, indices = _unwrap(dataset)
    if hasattr(base, "load_frame"):  # synthetic: the frame before its transform
        load = base.load_frame
    elif hasattr(base, "load_sample"):  # nuScenes: the same reader without transform (and cameras)
        raw = copy.copy(base)
        raw.transform = None
        if not images:
            raw.cameras = []
        load = raw.load_sample
    else:
        raise ValueError(f"build_gt_database: {type(base).__name__}: expected load_frame or load_sample")
    for i in indices:
        yield load(i)


# ----- build / load ------------------------------------------------------------------------------------------

def database_key(dataset: Any, min_points: int, crops: bool = False) -> dict:
    crop_key = {"cameras": camera_names(dataset), "min_size": CROP_MIN_SIZE} if crops else None
    return {"format": FORMAT, "schema": SCHEMA, "min_points": int(min_points), "crops": crop_key,
            "data": data_identity(dataset)}


def default_path(cache_dir: str | Path, key: dict) -> Path:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return Path(cache_dir) / f"gt_database-{digest}.npz"


def crops_path(path: str | Path) -> Path:
    """The image-crop file of database ``path``: ``<stem>.crops`` beside it."""
    return Path(path).with_suffix(".crops")


def box_2d(boxes: np.ndarray, lidar2img: np.ndarray, image_size: tuple[int, int],
           min_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The official 2D boxes of 3D boxes in one camera.

    Args:
        boxes: [B, >=7] LiDAR frame.
        lidar2img: [4, 4] (pixel u * z, v * z, z, 1 of a LiDAR point).
        image_size: (H, W).
        min_size: keep boxes over this many pixels wide and high.
    Returns:
        (index [K] of the kept boxes: all 8 corners at z > 0, wide enough; xyxy [K, 4] int64: the corners'
        pixel min / max truncated to integers, clipped to [0, W-1] x [0, H-1], the box covering columns
        x0..x1-1 and rows y0..y1-1; depth [K] float64: mean corner z).
    """
    corners = box_corners(boxes)  # [B, 8, 3]
    m = np.asarray(lidar2img, np.float64)
    cam = corners @ m[:3, :3].T + m[:3, 3]
    z = cam[..., 2]
    front = np.flatnonzero((z > 0).all(1))
    uv = cam[front, :, :2] / z[front, :, None]
    xyxy = np.concatenate([uv.min(1), uv.max(1)], axis=1).astype(np.int64)  # truncation, as the official int()
    h, w = image_size
    xyxy[:, 0::2] = np.clip(xyxy[:, 0::2], 0, w - 1)
    xyxy[:, 1::2] = np.clip(xyxy[:, 1::2], 0, h - 1)
    ok = ((xyxy[:, 2:] - xyxy[:, :2]) > min_size).all(1)
    return front[ok], xyxy[ok], z[front[ok]].mean(1)


def _hwc_uint8(images: np.ndarray, n: int) -> np.ndarray:
    """Camera ``n`` of images [N, 3, H, W] (uint8, or float in [0, 1]) as [H, W, 3] uint8."""
    im = np.asarray(images[n]).transpose(1, 2, 0)
    return im if im.dtype == np.uint8 else np.rint(np.clip(im, 0.0, 1.0) * 255.0).astype(np.uint8)


def _best_crop(sample: dict[str, Any], box: np.ndarray) -> tuple[int, np.ndarray, np.ndarray] | None:
    """(camera, xyxy [4], patch [h, w, 3] uint8) of the largest qualifying 2D box of ``box`` [9] over the
    sample's cameras (first camera on a tie), or None."""
    images, l2i = sample["images"], np.asarray(sample["lidar2img"])
    best = None
    for n in range(len(images)):
        idx, xyxy, _ = box_2d(box[None], l2i[n], images.shape[2:], CROP_MIN_SIZE)
        if len(idx):
            x0, y0, x1, y1 = xyxy[0]
            if best is None or (x1 - x0) * (y1 - y0) > (best[1][2] - best[1][0]) * (best[1][3] - best[1][1]):
                best = (n, xyxy[0])
    if best is None:
        return None
    n, (x0, y0, x1, y1) = best
    return n, best[1], np.ascontiguousarray(_hwc_uint8(images, n)[y0:y1, x0:x1])


def _objects(sample: dict[str, Any], min_points: int) -> Iterator[tuple[int, np.ndarray]]:
    """(box index m, points [n, C] relative to the centre) of each kept object of a sample."""
    boxes = np.asarray(sample.get("boxes", np.zeros((0, 9))), dtype=np.float64).reshape(-1, 9)
    if not len(boxes):
        return
    labels = np.asarray(sample["box_labels"]).reshape(-1)
    points = np.asarray(sample["points"], dtype=np.float32)
    inside = points_in_boxes(points[:, :3], boxes)
    for m in range(len(boxes)):
        p = points[inside[:, m]]
        if len(p) >= min_points and 0 <= int(labels[m]) < len(DETECTION_CLASSES):
            p = p.copy()
            p[:, :3] -= boxes[m, :3].astype(np.float32)
            yield m, p


def _write(path: Path, key: dict, dataset: Any, min_points: int) -> None:
    crops = key.get("crops") is not None
    boxes, labels, attrs, vel_ok, pts, offsets = [], [], [], [], [], [0]
    cams, xyxys, crop_offsets = [], [], [0]
    frames = 0
    # the PNG patches stream into the .crops file (atomic: renamed into place before the .npz that needs it)
    with atomic_path(crops_path(path)) if crops else contextlib.nullcontext() as ctmp, \
            open(ctmp, "wb") if crops else contextlib.nullcontext() as fh:
        for sample in raw_frames(dataset, images=crops):
            frames += 1
            if crops and sample.get("images") is None:
                raise ValueError(f"build_gt_database: frame {frames - 1} ({sample.get('sample_token', '?')}) has no "
                                 "'images'; the image-crop database needs the camera images")
            sb = np.asarray(sample.get("boxes", np.zeros((0, 9))), dtype=np.float64).reshape(-1, 9)
            sl = np.asarray(sample.get("box_labels", np.zeros(0, np.int64))).reshape(-1)
            sa = np.asarray(sample.get("box_attributes", np.full(len(sb), -1))).reshape(-1)
            sv = np.asarray(sample.get("box_velocity_valid", np.ones(len(sb), bool))).reshape(-1)
            for m, p in _objects(sample, min_points):
                boxes.append(sb[m])
                labels.append(int(sl[m]))
                attrs.append(int(sa[m]))
                vel_ok.append(bool(sv[m]))
                pts.append(p)
                offsets.append(offsets[-1] + len(p))
                if crops:
                    found = _best_crop(sample, sb[m])
                    size = 0
                    if found is not None:
                        ok, png = cv2.imencode(".png", found[2])
                        if not ok:
                            raise ValueError(f"build_gt_database: could not PNG-encode an image patch for {path}")
                        fh.write(png.tobytes())
                        size = len(png)
                    cams.append(-1 if found is None else found[0])
                    xyxys.append(np.full(4, -1) if found is None else found[1])
                    crop_offsets.append(crop_offsets[-1] + size)
    columns = pts[0].shape[1] if pts else 6
    extra = {} if not crops else {"crop_camera": np.asarray(cams, np.int64),
                                  "crop_box": np.asarray(xyxys, np.int64).reshape(-1, 4),
                                  "crop_offsets": np.asarray(crop_offsets, np.int64)}
    with atomic_path(path) as tmp:
        np.savez(tmp, header=np.array(json.dumps(key, sort_keys=True)),
                 boxes=np.asarray(boxes, np.float64).reshape(-1, 9), labels=np.asarray(labels, np.int64),
                 attributes=np.asarray(attrs, np.int64), velocity_valid=np.asarray(vel_ok, bool),
                 offsets=np.asarray(offsets, np.int64),
                 points=np.concatenate(pts) if pts else np.zeros((0, columns), np.float32), **extra)
        follow_umask(tmp)
    patches = f" ({sum(c >= 0 for c in cams)} with an image patch, {crop_offsets[-1] / 2**20:.1f} MiB)" if crops else ""
    log.info("GT database: %d objects from %d training frames written to %s%s", len(labels), frames, path, patches)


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
    from other data or settings (or without the image crops ``key`` asks for)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        header = json.loads(str(arrays.pop("header")))
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{path}: unreadable GT database ({type(e).__name__}); delete it to rebuild") from None
    if header.get("format") != FORMAT:
        raise ValueError(f"{path}: not a GT database (format {header.get('format')!r}, expected {FORMAT!r})")
    if key is not None and key.get("crops") is not None and header.get("crops") is None:
        raise ValueError(f"{path}: GT database built without image crops (LiDAR only); ObjectPaste(sample_2d=True) "
                         "needs one built with them: delete it or choose another path")
    if key is not None and header != dict(key):
        raise ValueError(f"{path}: GT database built for other data or settings: "
                         f"{'; '.join(_differences(header, dict(key)))}; delete it or choose another path")
    db = GTDatabase(path, header, arrays["boxes"], arrays["labels"], arrays["attributes"], arrays["velocity_valid"],
                    arrays["offsets"], arrays["points"], arrays.get("crop_camera"), arrays.get("crop_box"),
                    arrays.get("crop_offsets"))
    if db.has_crops:
        size = db.crops_path.stat().st_size if db.crops_path.is_file() else None
        want = int(db.crop_offsets[-1])
        if size != want:
            got = "missing" if size is None else f"{size} bytes"
            raise ValueError(f"{db.crops_path}: image crops of GT database {path} {got}, expected {want} bytes; "
                             "delete both files to rebuild")
    return db


def build_gt_database(source: Any, out_path: str | Path | None = None, cache_dir: str | Path | None = None,
                      min_points: int = OFFICIAL_MIN_POINTS, crops: bool = False) -> GTDatabase:
    """The database of a training set, built once (then loaded).

    Args:
        source: a data module (its ``train_set`` after ``setup``) or its training data set (``Subset`` and
            class-balancing wrappers are looked through: each frame counts once).
        out_path: the file; None = ``<cache_dir>/gt_database-<hash of the key>.npz``.
        cache_dir: folder of the default file.
        min_points: objects with fewer LiDAR points inside their box are left out (official 5).
        crops: also store each object's image patch (``<stem>.crops``); the training set must load its cameras.
    """
    if isinstance(min_points, bool) or int(min_points) != min_points or min_points < 1:
        raise ValueError(f"gt_database: min_points={min_points!r}: expected an integer >= 1")
    dataset = training_set(source)
    key = database_key(dataset, int(min_points), bool(crops))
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


def _int_option(who: str, name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{who}: {name}={value!r}: expected an integer >= {low}")
    return int(value)


class ObjectPaste:
    """Paste database objects into a training frame (see the module docstring).

    Pasted boxes get instance id -1, no radar points, an empty token, and as ``num_lidar_pts`` the points
    pasted; pasted points get lidarseg label 0 (ignore). With ``sample_2d`` the objects' image patches are
    pasted into the frame's cameras too (far to near; points untouched by it).

    Args:
        sample_groups: {class name: objects per frame after pasting} (official ``OFFICIAL_SAMPLE_GROUPS``).
        min_points: database objects need at least this many points (official 5).
        database: the database file, or None = ``<cache_dir>/gt_database-<key hash>.npz``, built by the data
            module from its training set when missing.
        cache_dir: folder of the default database file.
        sample_2d: also paste image crops (official fusion fine-tune); the database then holds them (built from
            the training set's camera images).
        stop_epochs_before_end: no paste in the last N epochs of the run (official final fine-tunes: 5; 0 = every
            epoch); needs ``max_epochs`` and the epoch of each item (:meth:`set_epoch`, the train loader's).
        max_epochs: the run's epoch budget (``${trainer.max_epochs}``); a step budget (-1 / None) has no last
            epochs and is refused with ``stop_epochs_before_end`` > 0.
    """

    def __init__(self, sample_groups: Mapping[str, int] | None = None, min_points: int = OFFICIAL_MIN_POINTS,
                 database: str | None = None, cache_dir: str | None = None, sample_2d: bool = False,
                 stop_epochs_before_end: int = 0, max_epochs: int | None = None) -> None:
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
        if not isinstance(sample_2d, bool):
            raise ValueError(f"ObjectPaste: sample_2d={sample_2d!r}: expected true or false")  # noqa: TRY004
        stop = _int_option("ObjectPaste", "stop_epochs_before_end", stop_epochs_before_end, 0)
        if stop and (max_epochs is None or isinstance(max_epochs, bool) or int(max_epochs) < 1):
            raise ValueError(f"ObjectPaste: stop_epochs_before_end={stop} needs an epoch budget, got max_epochs="
                             f"{max_epochs!r} (trainer.max_epochs; a step budget, trainer.max_steps, has no last "
                             "epochs): set trainer.max_epochs or stop_epochs_before_end=0")
        self.sample_groups = {n: int(v) for n, v in groups.items()}
        self.min_points = int(min_points)
        self.database, self.cache_dir = database, cache_dir
        self.sample_2d = sample_2d
        self.stop_epochs_before_end = stop
        self.max_epochs = None if max_epochs is None else int(max_epochs)
        self.epoch: int | None = None  # the epoch of the item being loaded (set_epoch)
        if stop:
            log.info("GT-paste: on in epochs 0..%d, off in the last %d of %d", self.max_epochs - stop - 1,
                     min(stop, self.max_epochs), self.max_epochs)
            if stop >= self.max_epochs:
                log.warning("GT-paste: stop_epochs_before_end=%d >= max_epochs=%d: no epoch pastes", stop,
                            self.max_epochs)
        self.db: GTDatabase | None = None
        self._pools: dict[int, np.ndarray] = {}

    def attach(self, dataset: Any) -> GTDatabase:
        """Build (once) or load the database of ``dataset`` (the training set) and use it."""
        return self.use(build_gt_database(dataset, self.database, self.cache_dir, self.min_points, self.sample_2d))

    def use(self, db: GTDatabase) -> GTDatabase:
        if self.sample_2d and not db.has_crops:
            raise ValueError(f"ObjectPaste(sample_2d=True): GT database {db.path} was built without image crops "
                             "(LiDAR only); delete it or choose another database")
        self.db = db
        self._pools = {c: np.flatnonzero(db.labels == c) for c in range(len(DETECTION_CLASSES))}
        log.info("GT-paste: database %s (%s)", db.path, ", ".join(f"{n} {k}" for n, k in db.counts().items() if k))
        return db

    def set_epoch(self, epoch: int) -> None:
        """The epoch of the items loaded next (the data module's train loader calls it per item, in the worker)."""
        self.epoch = int(epoch)

    def pastes(self) -> bool:
        """Whether the current epoch pastes (every epoch without ``stop_epochs_before_end``)."""
        if not self.stop_epochs_before_end:
            return True
        if self.epoch is None:
            raise ValueError(f"ObjectPaste: stop_epochs_before_end={self.stop_epochs_before_end} needs each item's "
                             "epoch, and none was given (the train loader of a nuScenes-format data module gives it; "
                             "call set_epoch(epoch) when using the transform by itself)")
        return self.epoch < self.max_epochs - self.stop_epochs_before_end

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
        if not self.pastes():
            return sample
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
        if self.sample_2d:
            sample["images"] = self.paste_images(sample, boxes, chosen)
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

    def paste_images(self, sample: dict[str, Any], frame_boxes: np.ndarray, chosen: list[int]) -> np.ndarray:
        """The sample's images [N, 3, H, W] (a new array, same dtype: uint8, or float in [0, 1]) with the patches
        of database objects ``chosen`` pasted far to near among the frame's own ``frame_boxes`` [M, >=7]."""
        images, l2i = sample.get("images"), sample.get("lidar2img")
        if images is None or l2i is None:
            raise ValueError("ObjectPaste(sample_2d=True): the sample has no 'images' / 'lidar2img' (a LiDAR-only "
                             "data config?); the image-crop paste needs the camera images")
        images, l2i = np.asarray(images), np.asarray(l2i)
        if images.ndim != 4 or images.shape[1] != 3 or l2i.shape != (len(images), 4, 4):
            raise ValueError(f"ObjectPaste(sample_2d=True): sample images {list(images.shape)} / lidar2img "
                             f"{list(l2i.shape)}: expected [N, 3, H, W] / [N, 4, 4]")
        own_boxes = np.asarray(frame_boxes, np.float64)
        own_boxes = own_boxes[:, :7] if own_boxes.ndim == 2 else np.zeros((0, 7))
        n_raw = len(own_boxes)
        boxes = np.concatenate([own_boxes, self.db.boxes[chosen, :7]])
        out = images.copy()
        for n in range(len(out)):
            idx, xyxy, depth = box_2d(boxes, l2i[n], out.shape[2:], PASTE_MIN_SIZE)
            if not (idx >= n_raw).any():
                continue  # no pasted object in this camera: nothing changes
            img = out[n].transpose(1, 2, 0)  # [H, W, 3] view: writes go to out
            own = {i: img[y0:y1, x0:x1].copy() for i, (x0, y0, x1, y1) in zip(idx, xyxy) if i < n_raw}
            for j in np.argsort(-depth, kind="stable"):  # far first (official sample_method="depth")
                i, (x0, y0, x1, y1) = int(idx[j]), xyxy[j]
                if i < n_raw:
                    img[y0:y1, x0:x1] = own[i]
                    continue
                patch = self.db.crop(chosen[i - n_raw])
                if patch is None:
                    continue
                if patch.shape[:2] != (y1 - y0, x1 - x0):
                    patch = cv2.resize(patch, (int(x1 - x0), int(y1 - y0)), interpolation=cv2.INTER_LINEAR)
                img[y0:y1, x0:x1] = patch if out.dtype == np.uint8 else patch.astype(out.dtype) / 255.0
        return out

    def __repr__(self) -> str:
        return (f"ObjectPaste(sample_groups={self.sample_groups}, min_points={self.min_points}, "
                f"database={self.database!r}, cache_dir={self.cache_dir!r}, sample_2d={self.sample_2d}, "
                f"stop_epochs_before_end={self.stop_epochs_before_end}, max_epochs={self.max_epochs})")


def object_paste_transforms(dataset: Any) -> list[ObjectPaste]:
    """The :class:`ObjectPaste` steps of a training set's transform (``Compose`` or a single transform)."""
    return [s for s in transform_steps(dataset) if isinstance(s, ObjectPaste)]


def attach_object_paste(dataset: Any) -> list[GTDatabase]:
    """Build or load the database of every :class:`ObjectPaste` in ``dataset``'s transform (``prepare_data.py``
    calls it to build the file before training; the data module's train loader reaches the same ``attach``
    through :func:`unipad.data.transforms.attach_steps`, which needs no import of this module)."""
    return [t.attach(dataset) for t in object_paste_transforms(dataset)]


__all__ = ["BOX_KEYS", "CROP_MIN_SIZE", "OFFICIAL_MIN_POINTS", "OFFICIAL_SAMPLE_GROUPS", "OFFICIAL_STOP_EPOCHS",
           "PASTE_MIN_SIZE", "GTDatabase", "ObjectPaste", "attach_object_paste", "box_2d", "build_gt_database",
           "camera_names", "data_identity", "load_gt_database", "object_paste_transforms"]
