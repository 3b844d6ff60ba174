"""nuScenes detection: results writer (LiDAR -> global) and the devkit ``DetectionEval`` runner.

Results file (nuscenes-devkit 1.2.0)::

    {"meta": {"use_camera", "use_lidar", "use_radar", "use_map", "use_external": bool},
     "results": {sample_token: [{"sample_token", "translation" [x, y, z] global m, "size" [w, l, h] m,
                                  "rotation" [w, x, y, z] global, "velocity" [vx, vy] global m/s,
                                  "detection_name", "detection_score", "attribute_name"}, ...]}}

``results`` must hold exactly the evaluated split's samples (an empty list for a sample without
boxes); the devkit refuses anything else. Scores are computed only by the devkit: nothing here
hand-computes NDS or mAP.

Attributes: the detector predicts none; ``attribute_rule="velocity"`` derives them from the
predicted speed with the data set's own rule (``categories.attribute_for``: moving / parked,
with / without rider, moving / standing), so mAAE measures the velocity estimate;
``"default"`` writes one fixed attribute per class (mmdetection3d's ``DEFAULT_ATTRIBUTE``).
"""
from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from unipad.data.classes import DETECTION_CLASSES
from unipad.data.nuscenes.categories import ATTRIBUTE_NAMES, DEFAULT_ATTRIBUTE, attribute_for
from unipad.errors import reason

log = logging.getLogger("unipad")

MAX_BOXES_PER_SAMPLE = 500  # detection_cvpr_2019
ATTRIBUTE_RULES = ("velocity", "default")
TP_NAMES = {"trans_err": "mATE", "scale_err": "mASE", "orient_err": "mAOE", "vel_err": "mAVE", "attr_err": "mAAE"}


# ----------------------------------------------------------------------------- frames


def matrix_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices [M, 3, 3] -> unit quaternions [M, 4] (w, x, y, z) with w >= 0.

    Shepperd's method: the largest of |w|, |x|, |y|, |z| comes from the diagonal, the other three
    from off-diagonal sums/differences divided by it (stable for every rotation, 180 degrees included).
    """
    m = np.asarray(rot, dtype=np.float64).reshape(-1, 3, 3)
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    t = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], 1)  # 4 q_k^2
    s = 2.0 * np.sqrt(np.maximum(t, 1e-300))  # 4 |q_k|
    cand = np.stack([
        np.stack([s[:, 0] / 4, (m21 - m12) / s[:, 0], (m02 - m20) / s[:, 0], (m10 - m01) / s[:, 0]], 1),
        np.stack([(m21 - m12) / s[:, 1], s[:, 1] / 4, (m01 + m10) / s[:, 1], (m02 + m20) / s[:, 1]], 1),
        np.stack([(m02 - m20) / s[:, 2], (m01 + m10) / s[:, 2], s[:, 2] / 4, (m12 + m21) / s[:, 2]], 1),
        np.stack([(m10 - m01) / s[:, 3], (m02 + m20) / s[:, 3], (m12 + m21) / s[:, 3], s[:, 3] / 4], 1),
    ], 1)  # [M, case, 4]
    q = cand[np.arange(len(m)), t.argmax(1)]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@dataclass
class GlobalBoxes:
    """Boxes in the global frame, devkit conventions (float64 numpy).

    Attributes:
        translation: [M, 3] box centres, m.
        size: [M, 3] (w, l, h), m.
        rotation: [M, 4] quaternions (w, x, y, z).
        velocity: [M, 2] (vx, vy) global m/s.
    """

    translation: np.ndarray
    size: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray


def boxes_to_global(boxes: np.ndarray, lidar2global: np.ndarray) -> GlobalBoxes:
    """LiDAR-frame boxes [M, 9] (x, y, z, l, w, h, yaw, vx, vy) -> global devkit boxes.

    The box rotation is yaw about the LiDAR z axis composed with the LiDAR's global rotation; the
    velocity (absolute, expressed in LiDAR axes, vz = 0) is rotated into global axes.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 9)
    T = np.asarray(lidar2global, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"lidar2global: expected a finite [4, 4] matrix, got shape {list(T.shape)}")
    R, t = T[:3, :3], T[:3, 3]
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    yaw = np.zeros((len(b), 3, 3))
    yaw[:, 0, 0], yaw[:, 0, 1], yaw[:, 1, 0], yaw[:, 1, 1], yaw[:, 2, 2] = c, -s, s, c, 1.0
    vel = np.c_[b[:, 7:9], np.zeros(len(b))] @ R.T
    return GlobalBoxes(b[:, :3] @ R.T + t, b[:, [4, 3, 5]].copy(), matrix_to_quaternion(R[None] @ yaw), vel[:, :2])


def box_attributes(labels: np.ndarray, velocity: np.ndarray, rule: str = "velocity") -> list[str]:
    """Attribute name per box from its class (0..9) and velocity [M, 2] (m/s), by ``rule``."""
    if rule not in ATTRIBUTE_RULES:
        raise ValueError(f"attribute_rule={rule!r}: expected one of {ATTRIBUTE_RULES}")
    names = [DETECTION_CLASSES[int(c)] for c in labels]
    if rule == "default":
        return [DEFAULT_ATTRIBUTE[n] for n in names]
    speed = np.hypot(velocity[:, 0], velocity[:, 1]) if len(velocity) else np.zeros(0)
    return [attribute_for(n, float(v)) for n, v in zip(names, speed)]


def sample_results(
    sample_token: str,
    boxes: np.ndarray,
    scores: np.ndarray,
    labels: np.ndarray,
    lidar2global: np.ndarray,
    attribute_rule: str = "velocity",
    attributes: Sequence[str] | None = None,
    max_boxes: int = MAX_BOXES_PER_SAMPLE,
) -> list[dict[str, Any]]:
    """Devkit result rows of one sample (highest ``max_boxes`` scores).

    Args:
        boxes: [M, 9] LiDAR frame; scores [M] in [0, 1]; labels [M] class 0..9.
        lidar2global: [4, 4] float64 of the sample's LIDAR_TOP keyframe.
        attributes: explicit attribute names (e.g. the ground truth's); None = ``attribute_rule``.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 9)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    labels = np.asarray(labels).reshape(-1).astype(np.int64)
    if not (len(boxes) == len(scores) == len(labels)):
        raise ValueError(f"sample {sample_token}: {len(boxes)} boxes, {len(scores)} scores, {len(labels)} labels")
    if len(labels) and (labels.min() < 0 or labels.max() >= len(DETECTION_CLASSES)):
        raise ValueError(f"sample {sample_token}: labels outside 0..{len(DETECTION_CLASSES) - 1}")
    if not np.isfinite(boxes).all() or not np.isfinite(scores).all():
        raise ValueError(f"sample {sample_token}: non-finite box or score")
    order = np.argsort(-scores, kind="stable")[:max_boxes]
    boxes, scores, labels = boxes[order], scores[order], labels[order]
    g = boxes_to_global(boxes, lidar2global)
    if attributes is None:
        attrs = box_attributes(labels, g.velocity, attribute_rule)
    else:
        attrs = [str(attributes[i]) for i in order]
        bad = [a for a in attrs if a and a not in ATTRIBUTE_NAMES]
        if bad:
            raise ValueError(f"attributes: unknown name(s) {sorted(set(bad))}; expected {ATTRIBUTE_NAMES} or ''")
    size = np.maximum(g.size, 1e-3)  # the devkit asserts sizes > 0
    return [
        {
            "sample_token": sample_token,
            "translation": g.translation[i].tolist(),
            "size": size[i].tolist(),
            "rotation": g.rotation[i].tolist(),
            "velocity": g.velocity[i].tolist(),
            "detection_name": DETECTION_CLASSES[int(labels[i])],
            "detection_score": float(scores[i]),
            "attribute_name": attrs[i],
        }
        for i in range(len(boxes))
    ]


def write_results(
    path: str | os.PathLike,
    results: Mapping[str, list[dict[str, Any]]],
    sample_tokens: Sequence[str],
    meta: Mapping[str, bool] | None = None,
) -> dict[str, int]:
    """Write a devkit results JSON over exactly ``sample_tokens`` (atomic).

    Samples of the split without results get an empty list; results for samples outside the split
    are an error.

    Returns:
        {"samples", "boxes", "missing"}: samples written, boxes written, split samples with no results given.
    """
    split = list(dict.fromkeys(sample_tokens))
    extra = sorted(set(results) - set(split))
    if extra:
        raise ValueError(f"results: {len(extra)} sample(s) not in the evaluated split, e.g. {extra[:2]}")
    missing = [t for t in split if t not in results]
    out = {t: list(results.get(t, [])) for t in split}
    full_meta = {"use_camera": False, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    full_meta.update({k: bool(v) for k, v in (meta or {}).items()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps({"meta": full_meta, "results": out}))
    os.replace(tmp, path)
    return {"samples": len(out), "boxes": sum(len(v) for v in out.values()), "missing": len(missing)}


# ----------------------------------------------------------------------------- devkit


def flatten_summary(summary: Mapping[str, Any]) -> dict[str, float]:
    """Devkit ``metrics_summary`` -> flat {"NDS", "mAP", "mATE", ..., "AP/<class>"} floats."""
    out = {"NDS": float(summary["nd_score"]), "mAP": float(summary["mean_ap"])}
    out.update({TP_NAMES[k]: float(v) for k, v in summary["tp_errors"].items()})
    out.update({f"AP/{k}": float(v) for k, v in summary["mean_dist_aps"].items()})
    return out


def grid_class_range(pc_range: Sequence[float]) -> float:
    """The radius (m) of the largest circle about the LiDAR origin inside the grid's x / y range
    ``[x0, y0, z0, x1, y1, z1]``: where every object the volume covers lies (``class_range: grid``)."""
    x0, y0, _, x1, y1, _ = (float(v) for v in pc_range)
    radius = min(-x0, x1, -y0, y1)
    if not radius > 0:
        raise ValueError(f"grid.pc_range={list(pc_range)}: the LiDAR origin is not inside the x / y range, so no "
                         "class range can be clipped to it (task.evaluator.class_range=grid)")
    return radius


def detection_config(config_name: str, max_range: float | None = None):
    """The devkit's ``DetectionConfig`` ``config_name``; with ``max_range`` (m), every class range clipped to it
    (ground truth and predictions farther from the ego are not scored, as the devkit does beyond a class range)."""
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.data_classes import DetectionConfig

    cfg = config_factory(config_name)
    if max_range is None:
        return cfg
    if not float(max_range) > 0:
        raise ValueError(f"max_range={max_range}: expected a positive distance in metres")
    data = cfg.serialize()
    data["class_range"] = {k: min(float(v), float(max_range)) for k, v in data["class_range"].items()}
    return DetectionConfig.deserialize(data)


class NuScenesDetectionEvaluator:
    """Scores detections with the nuScenes devkit's ``DetectionEval``.

    Args:
        root: data root (devkit ``dataroot``).
        version: table folder, e.g. "v1.0-mini".
        eval_set: devkit split (``mini_val``, ``val``, ...) or a custom split of ``<root>/<version>/splits.json``.
        config_name: devkit detection config (``detection_cvpr_2019``).
        attribute_rule: "velocity" or "default" (see the module docstring).
        meta: the results file's ``meta`` flags (``use_lidar`` etc.).
        max_range: clip every class range of the config to this many metres (:func:`detection_config`); None =
            the config's own ranges.
    """

    def __init__(self, root: str | os.PathLike, version: str, eval_set: str,
                 config_name: str = "detection_cvpr_2019", attribute_rule: str = "velocity",
                 meta: Mapping[str, bool] | None = None, max_range: float | None = None):
        if attribute_rule not in ATTRIBUTE_RULES:
            raise ValueError(f"attribute_rule={attribute_rule!r}: expected one of {ATTRIBUTE_RULES}")
        if not isinstance(eval_set, str):
            msg = f"eval_set={eval_set!r}: expected a devkit split name (a list of scenes cannot be scored)"
            raise ValueError(msg)  # noqa: TRY004 - bad config values are ValueErrors in this project
        self.root = str(root)
        self.version = version
        self.eval_set = eval_set
        self.config_name = config_name
        self.attribute_rule = attribute_rule
        self.meta = dict(meta or {})
        self.max_range = None if max_range is None else float(max_range)
        self._nusc = None
        self._tokens: list[str] | None = None

    @property
    def nusc(self):
        if self._nusc is None:
            from nuscenes import NuScenes

            with contextlib.redirect_stdout(io.StringIO()):
                self._nusc = NuScenes(version=self.version, dataroot=self.root, verbose=False)
        return self._nusc

    @property
    def sample_tokens(self) -> list[str]:
        """Sample tokens of ``eval_set`` (the devkit's scene selection, in table order)."""
        if self._tokens is None:
            from nuscenes.utils.splits import get_scenes_of_split

            scenes = set(get_scenes_of_split(self.eval_set, self.nusc))
            nusc = self.nusc
            self._tokens = [s["token"] for s in nusc.sample if nusc.get("scene", s["scene_token"])["name"] in scenes]
            if not self._tokens:
                raise ValueError(f"eval_set={self.eval_set}: no sample of {self.root}/{self.version} is in this split")
        return self._tokens

    def results(self, sample_token: str, boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray,
                lidar2global: np.ndarray, attributes: Sequence[str] | None = None) -> list[dict[str, Any]]:
        """Result rows of one sample with this evaluator's attribute rule."""
        return sample_results(sample_token, boxes, scores, labels, lidar2global, self.attribute_rule, attributes)

    def write(self, path: str | os.PathLike, results: Mapping[str, list[dict[str, Any]]]) -> dict[str, int]:
        """Write the results JSON for this split (see ``write_results``)."""
        report = write_results(path, results, self.sample_tokens, self.meta)
        if report["missing"]:
            log.warning("detection results: %d of %d %s samples had no predictions (written as empty)",
                        report["missing"], report["samples"], self.eval_set)
        return report

    def evaluate(self, results_path: str | os.PathLike, output_dir: str | os.PathLike) -> dict[str, float]:
        """Run ``DetectionEval`` on a results file; returns ``flatten_summary`` of its metrics.

        The devkit's printed summary goes to the log at INFO; ``metrics_summary.json`` and
        ``metrics_details.json`` are written to ``output_dir``.

        Raises:
            ValueError: when the file holds no box at all (the devkit cannot score that).
        """
        from nuscenes.eval.detection.evaluate import DetectionEval

        data = json.loads(Path(results_path).read_text())
        if not any(data["results"].values()):
            raise ValueError(f"{results_path}: no detections at all; the devkit needs at least one box")
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            ev = DetectionEval(self.nusc, detection_config(self.config_name, self.max_range), str(results_path),
                               self.eval_set, str(output_dir), verbose=False)
            summary = ev.main(plot_examples=0, render_curves=False)
        ranges = "" if self.max_range is None else f", class ranges clipped to {self.max_range:g} m"
        log.info("nuScenes DetectionEval (%s, %s%s):\n%s", self.eval_set, self.config_name, ranges,
                 buf.getvalue().rstrip())
        return flatten_summary(summary)


def score_results(evaluator: Any, path: Path, results: Mapping[str, list[dict[str, Any]]],
                  output_dir: Path) -> tuple[dict[str, int], dict[str, float] | None]:
    """Write the results JSON and score it: (write report, flat metrics or None when there is no box at all).

    A failed evaluation leaves nothing behind: the results file and ``output_dir`` are removed and the
    devkit's complaint becomes one ValueError naming the file.
    """
    report = evaluator.write(path, results)
    if report["boxes"] == 0:
        return report, None
    try:
        return report, evaluator.evaluate(path, output_dir)
    except (AssertionError, ValueError, KeyError) as e:
        path.unlink(missing_ok=True)
        shutil.rmtree(output_dir, ignore_errors=True)
        raise ValueError(f"{path}: the devkit's DetectionEval failed ({reason(e)}); results file removed") from e
