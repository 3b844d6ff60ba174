"""Bird's-eye-view picture of one detection frame: LiDAR points, ground-truth and predicted boxes.

Frame: the LiDAR frame of the sample (x right, y up in the picture), metres; boxes are
[M, 9] (x, y, z, l, w, h, yaw, vx, vy) as the heads decode them.
"""
from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from unipad.artifacts.checkpoint import atomic_path
from unipad.data.classes import DETECTION_CLASSES


def bev_plot(
    path: str | os.PathLike,
    points: np.ndarray | None,
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    pred_boxes: np.ndarray,
    pred_scores: np.ndarray,
    pred_labels: np.ndarray,
    xy_range: Sequence[float],
    score_threshold: float = 0.3,
    title: str = "",
) -> np.ndarray:
    """Bird's-eye view of one frame: points (grey), ground truth (green), predictions (red, alpha = score).

    Only predictions with ``score >= score_threshold`` are drawn; the title says how many of how many.

    Writes a PNG at ``path`` (atomically) and returns it as an [H, W, 3] uint8 RGB array (LiDAR frame, x right, y up).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    import torch

    from unipad.boxes.coder import box_corners_bev

    def corners(b: np.ndarray) -> np.ndarray:
        return box_corners_bev(torch.as_tensor(np.asarray(b, dtype=np.float64).reshape(-1, 9))).numpy()

    x0, y0, x1, y1 = (float(v) for v in xy_range)
    fig, ax = plt.subplots(figsize=(7, 7), dpi=100)
    if points is not None and len(points):
        p = np.asarray(points)[:, :2]
        inside = (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
        ax.scatter(p[inside, 0], p[inside, 1], s=0.6, c="0.35", linewidths=0)
    for c, lab in zip(corners(gt_boxes), np.asarray(gt_labels).reshape(-1)):
        ax.fill(c[:, 0], c[:, 1], fill=False, ec="tab:green", lw=1.2)
        ax.text(c[:, 0].mean(), c[:, 1].mean(), DETECTION_CLASSES[int(lab)], color="tab:green", fontsize=5)
    sc = np.asarray(pred_scores).reshape(-1)
    keep = sc >= score_threshold
    pb = np.asarray(pred_boxes).reshape(-1, 9)[keep]
    for c, b, s in zip(corners(pb), pb, sc[keep]):
        ax.fill(c[:, 0], c[:, 1], fill=False, ec="tab:red", lw=1.0, alpha=float(np.clip(s, 0.2, 1.0)))
        ax.plot([b[0], b[0] + 0.5 * b[3] * np.cos(b[6])], [b[1], b[1] + 0.5 * b[3] * np.sin(b[6])], c="tab:red", lw=0.8)
    from matplotlib.lines import Line2D

    ax.legend(handles=[Line2D([], [], color="tab:green", lw=1.2, label="ground truth (class name inside)"),
                       Line2D([], [], color="tab:red", lw=1.0, label=f"prediction, score >= {score_threshold:g} "
                              "(opacity = score, tick = heading)"),
                       Line2D([], [], color="0.35", marker=".", lw=0, label="LiDAR points")],
              loc="upper right", fontsize=6, framealpha=0.8)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, LiDAR)")
    ax.set_ylabel("y (m)")
    # the threshold and how many predictions it hides are always stated (a plot must not hide boxes silently)
    shown = f"red: {int(keep.sum())} of {len(sc)} predictions with score >= {score_threshold:g}"
    ax.set_title(f"{title}\n{shown}; green: {len(np.asarray(gt_labels).reshape(-1))} ground-truth boxes"
                 if title else f"{shown}; green: ground truth", fontsize=8)
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.08, top=0.93)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    try:
        with atomic_path(path) as tmp:  # folders created; readers never see a partial PNG
            fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return img


__all__ = ["bev_plot"]
