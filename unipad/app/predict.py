"""Predict and draw single frames with a saved model (any ``.ckpt`` or export, see :mod:`unipad.app.evaluate`).

    python predict.py ckpt=<run>/finetuned.pt frames=0,3 [out=DIR] [score=0.3] [world=true] [overrides]

``frames`` are indices into the validation set (``all`` = every frame; default 0; a repeated index is refused). Per
frame, named ``<scene>_frame<F>`` (else by its sample token) (files in ``out``, default ``<run folder>/predict_<file stem>``):

* detection: ``<name>_boxes.json`` -- every predicted box (highest 500 scores) and the ground truth in the
  devkit's result-row format, in the LiDAR frame (``boxes``) and, where the frame knows its pose, in the
  global frame (``boxes_global``: what a nuScenes results file holds; the world frame for synthetic data); ``<name>_bev.png`` -- points,
  ground truth (green) and the predictions at ``score`` or above (red; the title says how many of how many);
  ``<name>_pred_boxes.ply`` -- those predictions as a line set coloured by class (per-vertex ``score``, ``label``);
  ``<name>_overlay.ply`` -- the points (grey) with the ground truth (green) and those predictions (red) as line sets,
  all in the LiDAR frame (open in Open3D: ``o3d.io.read_line_set`` / ``read_point_cloud``).
* segmentation: ``<name>_labels.npz`` -- ``points`` [P, 3] (LiDAR frame, the points as loaded, i.e. after
  the data's point-range filter), ``pred`` and ``gt`` [P] uint8 lidarseg labels (0 = ignore);
  ``<name>_seg.png`` -- prediction | ground truth | errors, bird's-eye view, with the class legend.
* pre-training: ``<name>_render.npz`` -- rendered depth (and RGB) of one camera view with the validation
  mask, the ground truth and masks (``callbacks.render_maps.RenderMaps.render_arrays``); ``<name>_depth.png``
  (and ``_rgb.png``) -- the panels training logs.
* ``world=true`` (synthetic data: ``data=synthetic``, or ``data=synthetic_nuscenes``, whose frames are mapped
  back to the world's scene through the export's ``export_info.json``): the frame's LiDAR cloud, scenery and
  object meshes and GT boxes as PLY in ``world/``, in the same LiDAR frame
  (:mod:`unipad.data.synthetic.world_export`).
"""
from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from unipad.app.evaluate import ComposeFn, load_saved
from unipad.artifacts.checkpoint import atomic_path, write_json
from unipad.data.collate import collate_frames
from unipad.eval.nuscenes_detection import sample_results
from unipad.plotting.detection import bev_plot
from unipad.plotting.image_file import write_image
from unipad.plotting.segmentation import segmentation_picture
from unipad.tasks.detection import DetectionTask
from unipad.tasks.pretrain import PretrainTask
from unipad.tasks.segmentation import SegmentationTask
from unipad.types import SensorBatch

log = logging.getLogger("unipad")


def parse_frames(spec: str | int | Sequence[int] | None, n: int) -> list[int]:
    """Validation-set indices from ``frames=``: ``all``, one index, or a comma list; ``ValueError`` naming the value."""
    if spec is None:
        return [0] if n else []
    if isinstance(spec, str) and spec.strip() == "all":
        return list(range(n))
    items = spec if isinstance(spec, (list, tuple)) else str(spec).replace(" ", "").strip("[]").split(",")
    try:
        out = [int(i) for i in items]
    except ValueError:
        raise ValueError(f"frames={spec}: expected 'all', an index or a comma list of indices") from None
    bad = [i for i in out if not 0 <= i < n]
    if bad:
        raise ValueError(f"frames={spec}: index {bad[0]} is outside the validation set's {n} frames (0..{n - 1})")
    repeated = sorted({i for i in out if out.count(i) > 1})
    if repeated:
        raise ValueError(f"frames={spec}: index {repeated[0]} is listed twice; expected distinct indices")
    return out


def frame_name(meta: dict, index: int) -> str:
    """A file-name stem for one frame: ``<scene>_frame<F>`` (F = the keyframe's index in its scene), else its
    sample token, else ``val<index>`` (the validation-set index)."""
    if meta.get("scene") is not None and meta.get("frame") is not None:
        return f"{meta['scene']}_frame{int(meta['frame']):03d}"
    if meta.get("sample_token"):
        return str(meta["sample_token"])
    return f"val{index:05d}"


def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x)


def _save_npz(path: Path, **arrays: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, **arrays)


def _xy_range(task) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) of the model's grid (segmentation: its input grid)."""
    grid = task.input_grid if isinstance(task, SegmentationTask) else task.grid
    r = grid.pc_range
    return float(r[0]), float(r[1]), float(r[3]), float(r[4])


def world_sample(dm: Any, meta: dict) -> tuple[int, int, int]:
    """``(seed, scene index, frame)`` of a validation frame in the synthetic world (what ``world=true`` exports).

    ``data=synthetic`` frames carry them; ``data=synthetic_nuscenes`` frames carry the exported scene's name and
    the frame's index in it, mapped back through the export's ``export_info.json`` (in ``dm.root``).

    Raises:
        ValueError: one line naming the frame or file when the frame cannot be mapped to the world.
    """
    if all(k in meta for k in ("seed", "scene_index", "frame")):
        return int(meta["seed"]), int(meta["scene_index"]), int(meta["frame"])
    from unipad.data.synthetic.export_nuscenes import EXPORT_INFO

    info_path = Path(str(getattr(dm, "root", ""))) / EXPORT_INFO
    if not info_path.is_file():
        raise ValueError(f"world=true: frame {meta.get('sample_token', '?')} carries no synthetic-world seed / scene "
                         f"and {info_path} does not exist (expected data=synthetic or data=synthetic_nuscenes)")
    info = json.loads(info_path.read_text())
    scenes = {sc["name"]: int(sc["scene_index"]) for sc in info.get("scenes", [])}
    scene = meta.get("scene")
    if scene not in scenes or meta.get("frame") is None:
        raise ValueError(f"world=true: scene {scene!r} of frame {meta.get('sample_token', '?')} is not in "
                         f"{info_path} (scenes: {', '.join(sorted(scenes))})")
    return int(info["seed"]), scenes[scene], int(meta["frame"])


@torch.no_grad()
def predict_detection(task: DetectionTask, batch: SensorBatch, name: str, out: Path, score: float) -> list[Path]:
    """Boxes JSON and BEV picture of frame 0 of ``batch``."""
    head_out, _ = task(batch)
    d = task.head.decode(head_out)[0]
    meta = batch.meta[0] if batch.meta else {}
    boxes, scores, labels = _np(d.boxes), _np(d.scores), _np(d.labels)
    gt, gt_labels = _np(batch.boxes[0]), _np(batch.box_labels[0])
    token = str(meta.get("sample_token", name))
    rule = task.evaluator.attribute_rule
    rows = {"frame": "LiDAR (x forward, y left, z up, m)", "sample_token": token, "score_threshold": score,
            "boxes": sample_results(token, boxes, scores, labels, np.eye(4), rule),
            "ground_truth": sample_results(token, gt, np.ones(len(gt)), gt_labels, np.eye(4), rule)}
    pose = meta.get("lidar2global", meta.get("lidar2world"))  # nuScenes' global frame / the synthetic world's
    if pose is not None:
        rows["boxes_global"] = sample_results(token, boxes, scores, labels, _np(pose).astype(np.float64), rule)
    paths = [out / f"{name}_boxes.json", out / f"{name}_bev.png", out / f"{name}_pred_boxes.ply",
             out / f"{name}_overlay.ply"]
    write_json(paths[0], rows, indent=1)
    pts = _np(batch.points[batch.points_batch == 0, :3])
    bev_plot(paths[1], pts, gt, gt_labels, boxes, scores, labels, _xy_range(task), score, title=f"{name}")
    write_box_plys(paths[2], paths[3], name, pts, gt, boxes[scores >= score], labels[scores >= score],
                   scores[scores >= score], score)
    return paths


def write_box_plys(pred_path: Path, overlay_path: Path, name: str, points: np.ndarray, gt: np.ndarray,
                   boxes: np.ndarray, labels: np.ndarray, scores: np.ndarray, score: float) -> None:
    """The predicted boxes [N, >=7] at ``score`` or above as a PLY line set coloured by class (per-vertex
    ``score`` and ``label``), and one PLY of the points [P, 3] (grey) with the ground truth gt [M, >=7] (green)
    and the predictions (red) as line sets over them; all in the LiDAR frame (x forward, y left, z up, m)."""
    from unipad.data.classes import DETECTION_TO_LIDARSEG, LIDARSEG_PALETTE
    from unipad.data.synthetic.world_export import BOX_LINESET_NOTE, box_lineset, write_ply

    comments = [f"frame: LiDAR frame of {name} (x forward, y left, z up, metres)", BOX_LINESET_NOTE]
    palette = np.asarray(LIDARSEG_PALETTE, dtype=np.uint8)[np.asarray(DETECTION_TO_LIDARSEG, dtype=np.int64)]
    vertex, edges, edge_rgb = box_lineset(boxes, palette[labels.astype(np.int64)])
    vertex.update(score=np.repeat(scores.astype(np.float32), 8), label=np.repeat(labels.astype(np.uint8), 8))
    write_ply(pred_path, vertex, edges=edges, edge_props=edge_rgb,
              comments=[*comments, f"predicted boxes with score >= {score:g}, coloured by class"])
    n = len(points)
    grey, green, red = (np.array([[c] * 3], np.uint8) for c in (160, 0, 0))
    green[0, 1], red[0, 0] = 200, 230
    gv, ge, _ = box_lineset(gt, np.repeat(green, len(gt), 0), vertex_offset=n)
    pv, pe, _ = box_lineset(boxes, np.repeat(red, len(boxes), 0), vertex_offset=n + 8 * len(gt))
    pts = points.astype(np.float32)
    cols = {k: np.concatenate([np.full(n, grey[0, i], np.uint8), gv[k], pv[k]])
            for i, k in enumerate(("red", "green", "blue"))}
    xyz = {k: np.concatenate([pts[:, i], gv[k], pv[k]]) for i, k in enumerate("xyz")}
    edges = np.concatenate([ge, pe]).reshape(-1, 2)
    edge_cols = {k: cols[k][edges[:, 0]] for k in ("red", "green", "blue")}
    write_ply(overlay_path, {**xyz, **cols}, edges=edges, edge_props=edge_cols,
              comments=[*comments, "points grey, ground truth green, predictions red"])


@torch.no_grad()
def predict_segmentation(task: SegmentationTask, batch: SensorBatch, name: str, out: Path) -> list[Path]:
    """Per-point labels and the segmentation picture of frame 0 of ``batch``."""
    logits = task(batch.points, batch.points_batch, batch.batch_size)
    first = batch.points_batch == 0
    pred = (logits.argmax(-1) + 1)[first].to(torch.uint8).cpu().numpy()  # class k = lidarseg label k + 1
    gt = None if batch.point_labels is None else batch.point_labels[first].to(torch.uint8).cpu().numpy()
    pts = _np(batch.points[first, :3]).astype(np.float32)
    paths = [out / f"{name}_labels.npz", out / f"{name}_seg.png"]
    _save_npz(paths[0], points=pts, pred=pred, **({} if gt is None else {"gt": gt}))
    segmentation_picture(paths[1], pts, pred, gt, _xy_range(task), title=name)
    return paths


def predict_render(task: PretrainTask, batch: SensorBatch, name: str, out: Path) -> list[Path]:
    """Rendered depth (and RGB) arrays and panels of camera 0 of frame 0 of ``batch``."""
    from unipad.callbacks.render_maps import RenderMaps

    if batch.lidar2img is None:
        raise ValueError("predict: the frames have no cameras to render a view of (lidar2img is None)")
    maps = RenderMaps()
    arrays = maps.render_arrays(task, batch)
    paths = [out / f"{name}_render.npz"]
    _save_npz(paths[0], **arrays)
    for kind, img in maps.panels(arrays, caption=f"{name}, camera 0").items():
        paths.append(write_image(out / f"{name}_{kind}.png", img))
    return paths


def predict(ckpt: str | os.PathLike, overrides: Sequence[str] = (), out: str | os.PathLike | None = None,
            frames: str | None = None, score: float | None = None, world: bool = False,
            compose_fn: ComposeFn | None = None) -> list[Path]:
    """Write the predictions and pictures of ``frames`` (see the module docstring); returns the files."""
    if score is not None and not 0.0 <= float(score) <= 1.0:  # before the (slow) load
        raise ValueError(f"score={score}: expected a detection-score threshold in [0, 1]")
    loaded = load_saved(ckpt, overrides, out, compose_fn, "predict")
    task, dm, out_dir = loaded.task, loaded.datamodule, loaded.out
    if not isinstance(task, (DetectionTask, SegmentationTask, PretrainTask)):
        raise ValueError(f"ckpt={ckpt}: predict knows detection, segmentation and pre-training, not {type(task).__name__}")  # noqa: TRY004
    if isinstance(task, PretrainTask) and task.renderer is None:  # pretext=occupancy | mae | contrast | depth
        raise ValueError(f"ckpt={ckpt}: a pre-training with another objective than rendering (its pretext: "
                         f"{type(task.pretext).__name__}) has no renderer to draw depth with; score it with eval.py, "
                         f"or fine-tune it and predict with the fine-tune's finetuned.pt")
    if score is None:
        score = float(task.evaluator.quick_metric_score) if isinstance(task, DetectionTask) else 0.3
    if world and not hasattr(dm, "world"):
        raise ValueError(f"world=true: the data ({type(dm).__name__}) is not the synthetic world")
    dm.setup("validate")
    val = dm.val_set
    if val is None or len(val) == 0:
        raise ValueError("predict: the data module has no validation frames (data.val_scenes / data.val_split)")
    indices = parse_frames(frames, len(val))
    out_dir.mkdir(parents=True, exist_ok=True)
    task.eval()
    written: list[Path] = []
    for index in indices:
        batch = collate_frames([val[index]])
        meta = batch.meta[0] if batch.meta else {}
        name = frame_name(meta, index)
        if isinstance(task, DetectionTask):
            files = predict_detection(task, batch, name, out_dir, score)
        elif isinstance(task, SegmentationTask):
            files = predict_segmentation(task, batch, name, out_dir)
        else:
            files = predict_render(task, batch, name, out_dir)
        if world:
            from unipad.data.synthetic.world_export import export_world_frame

            files += export_world_frame(dm.world, *world_sample(dm, meta), out_dir / "world")
        written += files
        log.info("frame %d (%s): %s", index, name, ", ".join(p.name for p in files))
    log.info("wrote %d files to %s", len(written), out_dir)
    return written


__all__ = ["frame_name", "parse_frames", "predict", "predict_detection", "predict_render", "predict_segmentation",
           "world_sample"]
