"""nuScenes devkit -> plain keyframe records (the rows of the info cache).

One record per LIDAR_TOP keyframe (``sample``), holding only plain Python values and numpy
arrays, so the cache never needs the devkit at training time. Frames and conventions:

* every 4x4 matrix is float64 and maps column vectors: ``x_dst = T @ x_src``;
* ``lidar2ego`` = LIDAR_TOP calibrated_sensor, ``ego2global`` = the LiDAR keyframe's ego_pose;
* sweep ``sensor2lidar`` = inv(lidar2ego_key) inv(ego2global_key) ego2global_sweep lidar2ego_sweep
  (motion compensation of an earlier LiDAR sweep into the keyframe LiDAR frame);
* camera ``cam2lidar`` = inv(lidar2ego_key) inv(ego2global_key) ego2global_cam cam2ego; the
  nuScenes camera frame (x right, y down, z forward) is the OpenCV frame;
* boxes [M, 9] = (x, y, z, l, w, h, yaw, vx, vy) in the keyframe LiDAR frame: the devkit's
  ``size`` is (w, l, h), yaw is the heading about LiDAR +z from +x, velocity is
  ``nusc.box_velocity`` (global frame, centred difference) rotated into the LiDAR frame;
  where the devkit returns NaN (a single annotation, or too long a gap) the velocity is 0 and
  ``box_velocity_valid`` is False;
* only categories with a detection class are kept (``CATEGORY_TO_DETECTION_CLASS``); boxes
  with zero LiDAR points are kept, with ``num_lidar_pts`` for later filtering.
"""
from __future__ import annotations

import contextlib
import io
import math
import os
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from unipad.data.cameras import CAMERA_NAMES
from unipad.data.classes import DET_INDEX
from unipad.data.nuscenes.categories import ATTRIBUTE_NAMES, CATEGORY_TO_DETECTION_CLASS, FINE_TO_LIDARSEG16

LIDAR_CHANNEL = "LIDAR_TOP"
POINT_DIM = 5  # float32 values per point in a .pcd.bin: x, y, z, intensity, ring
VERSIONS = ("v1.0-mini", "v1.0-trainval", "v1.0-test")
ATTRIBUTE_INDEX: dict[str, int] = {name: i for i, name in enumerate(ATTRIBUTE_NAMES)}


class CalibrationError(ValueError):
    """A calibration or pose record that cannot be turned into a rigid transform."""


# ----------------------------------------------------------------------------- root / devkit


def check_root(root: str | os.PathLike, version: str) -> Path:
    """The data root as an absolute ``Path``, or a one-line ValueError.

    Raises:
        ValueError: the root does not exist, or has no ``<version>`` table folder.
    """
    if not isinstance(version, str) or not version:
        raise ValueError(f"data.version={version!r}: expected a nuScenes version such as 'v1.0-mini'")
    if root is None or str(root) in ("", "???"):
        raise ValueError("data.root: missing; pass data.root=/path/to/nuscenes")
    path = Path(os.path.expanduser(str(root))).resolve()
    if not path.is_dir():
        raise ValueError(f"data.root={root}: not a folder (expected the nuScenes data root)")
    if not (path / version).is_dir():
        found = sorted(p.name for p in path.iterdir() if p.is_dir() and p.name.startswith("v1.0"))
        hint = f" (found: {', '.join(found)})" if found else ""
        raise ValueError(f"data.root={root}: no table folder '{version}' for data.version={version}{hint}")
    return path


def load_devkit(root: str | os.PathLike, version: str) -> Any:
    """``nuscenes.NuScenes`` for (root, version), quiet; devkit errors become one-line ValueErrors, naming the table
    file where one is missing, empty, not JSON, not a list of records with a ``token``, or (a needed one) empty."""
    path = check_root(root, version)
    try:
        from nuscenes import NuScenes
    except ImportError as e:  # pragma: no cover - the [nuscenes] extra is missing
        raise ValueError(f"data=nuscenes needs nuscenes-devkit ({e}); pip install 'unipad[nuscenes]'") from None
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            nusc = NuScenes(version=version, dataroot=str(path), verbose=False)
    except (AssertionError, KeyError, IndexError, FileNotFoundError, ValueError, TypeError, AttributeError) as e:
        problem = table_problem(path, version)  # the devkit's message rarely names the file
        if problem:
            raise ValueError(f"data.root={path}: {problem}") from None
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"data.root={path}: the devkit cannot load {version}: {msg}") from None
    for name in TABLES:  # what the devkit accepted without a word ({} for a list, no scene at all)
        problem = _rows_problem(getattr(nusc, name, None), f"table {version}/{name}.json", name in NEEDED_TABLES)
        if problem:
            raise ValueError(f"data.root={path}: {problem}")
    return nusc


# the tables the devkit reads (lidarseg.json only when present); the first ones must hold records (a test split
# has no annotations)
TABLES = ("scene", "sample", "sample_data", "calibrated_sensor", "ego_pose", "sensor", "log", "category",
          "attribute", "instance", "map", "sample_annotation", "visibility")
NEEDED_TABLES = TABLES[:8]


def _rows_problem(rows: Any, where: str, needed: bool) -> str | None:
    """Why a parsed table is unusable (not a list of objects with a ``token``, or empty where ``needed``), or None."""
    if not isinstance(rows, list):
        return f"{where} holds a JSON {type(rows).__name__}; expected a list of records"
    bad = next((i for i, r in enumerate(rows) if not isinstance(r, dict) or "token" not in r), None)
    if bad is not None:
        return f"{where}: record {bad} is not an object with a 'token'"
    return f"{where} holds no records" if needed and not rows else None


def table_problem(root: Path, version: str) -> str | None:
    """The first table of ``<root>/<version>`` that is missing, empty, not JSON, or not a list of records with a
    ``token`` (one line naming it), or None. Run after the devkit failed, to say which file it choked on."""
    import json

    names = list(TABLES) + (["lidarseg"] if (root / version / "lidarseg.json").is_file() else [])
    empty = []
    for name in names:
        p = root / version / f"{name}.json"
        where = f"table {version}/{name}.json"
        if not p.is_file():
            return f"{where} is missing"
        if p.stat().st_size == 0:
            return f"{where} is empty (0 bytes); expected a JSON list of records"
        try:
            rows = json.loads(p.read_bytes())
        except ValueError as e:
            return f"{where} is not valid JSON ({str(e).splitlines()[0]})"
        problem = _rows_problem(rows, where, needed=False)
        if problem:
            return problem
        if not rows:
            empty.append(f"{where} holds no records")
    return empty[0] if empty else None  # a well-formed but empty table is the next suspect


# ----------------------------------------------------------------------------- splits


def predefined_splits() -> dict[str, list[str]]:
    """The devkit's hard-coded scene splits (train, val, test, mini_train, mini_val, ...)."""
    from nuscenes.utils.splits import create_splits_scenes

    return create_splits_scenes()


def resolve_split(split: str | Sequence[str], available: Sequence[str], root: Path, version: str,
                  key: str = "split") -> list[str]:
    """Scene names of ``split`` that exist in the data set, in the data set's order.

    Args:
        split: a devkit split name (``mini_train``, ``val``, ...), a custom split name from
            ``<root>/<version>/splits.json``, or an explicit list of scene names.
        available: scene names present in the data set.
        root: data root (for ``splits.json``).
        version: table version.
        key: config key for error messages (``data.train_split``).
    Raises:
        ValueError: unknown split name, a listed scene missing from the data set, or no scene left.
    """
    avail = set(available)
    if isinstance(split, str):
        pre = predefined_splits()
        if split in pre:
            want = pre[split]
            if split.startswith("mini") != version.endswith("mini"):
                raise ValueError(f"{key}={split}: the devkit split '{split}' does not belong to version {version}")
        else:
            custom = root / version / "splits.json"
            names: dict[str, Any] = {}
            if custom.is_file():
                import json

                names = json.loads(custom.read_text())
            if split not in names:
                raise ValueError(f"{key}={split}: not a devkit split ({', '.join(sorted(pre))}) nor a custom split "
                                 f"in {custom}")
            want = list(names[split])
        out = [s for s in available if s in set(want)]  # devkit behaviour: absent split scenes are skipped
        if not out:
            raise ValueError(f"{key}={split}: none of its {len(want)} scenes is in {root / version}")
        return out
    want = [str(s) for s in split]
    if not want:
        raise ValueError(f"{key}=[]: expected a split name or a non-empty list of scene names")
    missing = [s for s in want if s not in avail]
    if missing:
        raise ValueError(f"{key}: scene(s) {missing[:5]} not found in {root / version}")
    return [s for s in available if s in set(want)]


# ----------------------------------------------------------------------------- geometry


def quaternion_matrix(q: Sequence[float], where: str) -> np.ndarray:
    """Rotation matrix [3, 3] float64 of a unit quaternion (w, x, y, z).

    Raises:
        CalibrationError: wrong length, non-finite, or a norm far from 1 (naming ``where``).
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise CalibrationError(f"{where}: rotation {q.tolist()}: expected a finite quaternion (w, x, y, z)")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        raise CalibrationError(f"{where}: rotation {q.tolist()} has norm {n:.4g}, expected a unit quaternion")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rigid_transform(translation: Sequence[float], rotation: Sequence[float], where: str) -> np.ndarray:
    """4x4 float64 transform from a devkit (translation [3], rotation wxyz [4]) pair."""
    t = np.asarray(translation, dtype=np.float64)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise CalibrationError(f"{where}: translation {t.tolist()}: expected 3 finite numbers")
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(rotation, where)
    m[:3, 3] = t
    return m


def rigid_inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (R^T, -R^T t)."""
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def check_intrinsic(k: Any, where: str) -> np.ndarray:
    """Camera matrix [3, 3] float64, or a CalibrationError (wrong shape, non-finite, singular, not pinhole)."""
    k = np.asarray(k, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise CalibrationError(f"{where}: camera_intrinsic of shape {list(k.shape)}: expected a finite 3x3 matrix")
    if not (k[0, 0] > 0 and k[1, 1] > 0) or abs(np.linalg.det(k)) < 1e-9:
        raise CalibrationError(f"{where}: camera_intrinsic {k.tolist()} is singular (expected fx, fy > 0)")
    if not np.allclose(k[2], [0.0, 0.0, 1.0]) or k[1, 0] != 0.0:
        raise CalibrationError(f"{where}: camera_intrinsic {k.tolist()}: expected "
                               f"[[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    return k


def _finite3(v: Any, name: str, where: str) -> np.ndarray:
    """[3] float64 of an annotation field, or a CalibrationError naming the record, field and value."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.full(0, np.nan)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise CalibrationError(f"{where}: {name} {v}: expected 3 finite numbers")
    return a


def _annotation_size(ann: dict, where: str) -> tuple[float, float, float]:
    """(w, l, h) metres of an annotation, all finite and > 0 (the devkit's DetectionEval asserts it)."""
    size = _finite3(ann["size"], "size", where)
    if np.any(size <= 0):
        raise CalibrationError(f"{where}: size {ann['size']}: expected width, length, height > 0 (metres)")
    return float(size[0]), float(size[1]), float(size[2])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------- records


def _calibrated(nusc: Any, sd: dict, version: str, what: str) -> tuple[np.ndarray, np.ndarray, dict]:
    """(sensor2ego, ego2global, calibrated_sensor record) of a sample_data record."""
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    s2e = rigid_transform(cs["translation"], cs["rotation"],
                          f"{version}/calibrated_sensor.json token {cs['token']} ({what})")
    e2g = rigid_transform(pose["translation"], pose["rotation"],
                          f"{version}/ego_pose.json token {pose['token']} ({what})")
    return s2e, e2g, cs


def sample_record(nusc: Any, sample: dict, scene: dict, frame: int, max_sweeps: int,
                  lidarseg_tokens: set[str] | None = None) -> dict[str, Any]:
    """The record of one keyframe (see the module docstring for frames).

    Args:
        nusc: the loaded devkit.
        sample: its ``sample`` row.
        scene: the sample's ``scene`` row.
        frame: index of the sample within its scene (0 = first).
        max_sweeps: earlier LiDAR sweeps to record (walking ``prev``, newest first).
        lidarseg_tokens: LIDAR_TOP sample_data tokens that have a lidarseg row (None = no lidarseg).
    Returns:
        dict with sample_token, scene_name, scene_token, frame, timestamp (int, us), lidar_token,
        lidar_path (relative to the root), lidar2ego / ego2global / lidar2global [4, 4],
        lidarseg_path (relative, or None), sweeps (list of {path, timestamp, sensor2lidar [4, 4]}),
        cams (dict name -> {token, path, width, height, timestamp, intrinsic [3, 3],
        cam2ego / ego2global / cam2lidar [4, 4]}), boxes [M, 9] float64, box_labels / box_attributes
        (-1 = none) / box_instance_ids (instance row + 1) / num_lidar_pts / num_radar_pts [M] int64,
        box_velocity_valid [M] bool, box_tokens (list of M str).
    Raises:
        CalibrationError: a bad calibration or pose (one line naming the table and token).
        ValueError: no LIDAR_TOP keyframe.
    """
    version = nusc.version
    tok = sample["token"]
    if LIDAR_CHANNEL not in sample["data"]:
        raise ValueError(f"{version}/sample.json token {tok}: no {LIDAR_CHANNEL} keyframe")
    lidar_sd = nusc.get("sample_data", sample["data"][LIDAR_CHANNEL])
    l2e, e2g, _ = _calibrated(nusc, lidar_sd, version, f"{LIDAR_CHANNEL} of sample {tok}")
    l2g = e2g @ l2e
    g2l = rigid_inverse(l2g)

    sweeps = []
    sd = lidar_sd
    while len(sweeps) < max_sweeps and sd["prev"]:
        sd = nusc.get("sample_data", sd["prev"])
        s2e, s_e2g, _ = _calibrated(nusc, sd, version, f"{LIDAR_CHANNEL} sweep {sd['token']}")
        sweeps.append({"token": sd["token"], "path": sd["filename"], "timestamp": int(sd["timestamp"]),
                       "sensor2lidar": g2l @ s_e2g @ s2e})

    cams: dict[str, dict[str, Any]] = {}
    for name in CAMERA_NAMES:
        if name not in sample["data"]:
            continue
        csd = nusc.get("sample_data", sample["data"][name])
        c2e, c_e2g, cs = _calibrated(nusc, csd, version, f"{name} of sample {tok}")
        k = check_intrinsic(cs["camera_intrinsic"], f"{version}/calibrated_sensor.json token {cs['token']} ({name})")
        cams[name] = {"token": csd["token"], "path": csd["filename"], "width": int(csd["width"]),
                      "height": int(csd["height"]), "timestamp": int(csd["timestamp"]), "intrinsic": k,
                      "cam2ego": c2e, "ego2global": c_e2g, "cam2lidar": g2l @ c_e2g @ c2e}

    boxes, labels, attrs, inst, n_lidar, n_radar, v_ok, tokens = [], [], [], [], [], [], [], []
    for ann_tok in sample["anns"]:
        ann = nusc.get("sample_annotation", ann_tok)
        det = CATEGORY_TO_DETECTION_CLASS.get(ann["category_name"])
        if det is None:
            continue
        where = f"{version}/sample_annotation.json token {ann_tok}"
        centre = g2l[:3, :3] @ _finite3(ann["translation"], "translation", where) + g2l[:3, 3]
        rot = g2l[:3, :3] @ quaternion_matrix(ann["rotation"], where)
        w, length, h = _annotation_size(ann, where)  # devkit size = (w, l, h)
        vel = nusc.box_velocity(ann_tok)
        ok = bool(np.all(np.isfinite(vel[:2])))
        v_l = g2l[:3, :3] @ np.asarray(vel, dtype=np.float64) if ok else np.zeros(3)  # NaN -> 0, flagged
        boxes.append([*centre, length, w, h, _wrap(math.atan2(rot[1, 0], rot[0, 0])), v_l[0], v_l[1]])
        labels.append(DET_INDEX[det])
        a = [nusc.get("attribute", t)["name"] for t in ann["attribute_tokens"]]
        attrs.append(ATTRIBUTE_INDEX.get(a[0], -1) if a else -1)
        inst.append(nusc.getind("instance", ann["instance_token"]) + 1)
        n_lidar.append(int(ann["num_lidar_pts"]))
        n_radar.append(int(ann["num_radar_pts"]))
        v_ok.append(ok)
        tokens.append(ann_tok)

    seg_path = None
    if lidarseg_tokens is not None and lidar_sd["token"] in lidarseg_tokens:
        seg_path = nusc.get("lidarseg", lidar_sd["token"])["filename"]
    return {
        "sample_token": tok,
        "scene_name": scene["name"],
        "scene_token": scene["token"],
        "frame": int(frame),
        "timestamp": int(sample["timestamp"]),
        "lidar_token": lidar_sd["token"],
        "lidar_path": lidar_sd["filename"],
        "lidar2ego": l2e,
        "ego2global": e2g,
        "lidar2global": l2g,
        "lidarseg_path": seg_path,
        "sweeps": sweeps,
        "cams": cams,
        "boxes": np.asarray(boxes, dtype=np.float64).reshape(-1, 9),
        "box_labels": np.asarray(labels, dtype=np.int64),
        "box_attributes": np.asarray(attrs, dtype=np.int64),
        "box_instance_ids": np.asarray(inst, dtype=np.int64),
        "num_lidar_pts": np.asarray(n_lidar, dtype=np.int64),
        "num_radar_pts": np.asarray(n_radar, dtype=np.int64),
        "box_velocity_valid": np.asarray(v_ok, dtype=bool),
        "box_tokens": tokens,
    }


def scene_samples(nusc: Any, scene: dict) -> Iterator[tuple[int, dict]]:
    """(frame index, sample row) of a scene in time order (walking ``next`` from the first sample)."""
    tok, frame = scene["first_sample_token"], 0
    while tok:
        sample = nusc.get("sample", tok)
        yield frame, sample
        tok, frame = sample["next"], frame + 1


NOT_A_CATEGORY = 255  # lidarseg_lookup's entry for a label index the category table does not have


def lidarseg_tokens(nusc: Any) -> set[str] | None:
    """LIDAR_TOP sample_data tokens with lidarseg labels, or None when the set has no lidarseg."""
    rows = getattr(nusc, "lidarseg", None)
    return None if rows is None else {r["token"] for r in rows}


def lidarseg_lookup(nusc: Any) -> np.ndarray | None:
    """uint8 [256] map from the data set's fine lidarseg index to our labels 0..16 (None without lidarseg).

    Built from the data set's own ``category.index`` (so a category.json with another order still maps
    right); an index that is no category of it maps to ``NOT_A_CATEGORY`` (the dataset refuses such a label
    file, naming the file and the value).
    """
    if getattr(nusc, "lidarseg", None) is None:
        return None
    lut = np.full(256, NOT_A_CATEGORY, dtype=np.uint8)
    for idx, name in nusc.lidarseg_idx2name_mapping.items():
        if not 0 <= int(idx) < 256:
            raise ValueError(f"{nusc.version}/category.json: category '{name}' has lidarseg index {idx}, "
                             f"expected 0..255")
        lut[int(idx)] = FINE_TO_LIDARSEG16.get(name, 0)
    return lut


__all__ = ["CAMERA_NAMES", "LIDAR_CHANNEL", "NOT_A_CATEGORY", "POINT_DIM", "NEEDED_TABLES", "TABLES", "VERSIONS", "CalibrationError",
           "check_root", "load_devkit", "table_problem",
           "predefined_splits", "resolve_split", "quaternion_matrix", "rigid_transform", "rigid_inverse",
           "check_intrinsic", "sample_record", "scene_samples", "lidarseg_tokens", "lidarseg_lookup"]
