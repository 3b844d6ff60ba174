"""Pictures of LiDAR segmentation results: one frame's points in bird's-eye view, by class.

Frame: the points' own frame (the LiDAR frame of the sample for the package's data), drawn with x to
the right and y up, like ``unipad.plotting.detection.bev_plot``. Colours are
``unipad.data.classes.LIDARSEG_PALETTE`` (the one used by the PLY exports of the synthetic world);
ignore-label (0) points are grey.
"""
from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from unipad.artifacts.checkpoint import atomic_path
from unipad.data.classes import LIDARSEG_CLASSES, LIDARSEG_IGNORE, LIDARSEG_PALETTE, NUM_LIDARSEG_CLASSES

WRONG_RGB = (230, 0, 0)  # error panel: a wrongly classified point
RIGHT_RGB = (200, 200, 200)  # error panel: a correct point
PANEL_INCHES = 4.5  # width of one panel
DPI = 100
_THINGS = set(range(1, 11))  # lidarseg labels of the detection classes: drawn over the ground


def _labels(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != (n,) or (n and arr.dtype.kind not in "iu"):
        raise ValueError(f"{name}: expected an integer [{n}] array (one label per point), got {arr.dtype} "
                         f"{list(arr.shape)}")
    if n and (arr.min() < 0 or arr.max() > NUM_LIDARSEG_CLASSES):
        raise ValueError(f"{name}: expected lidarseg labels in 0..{NUM_LIDARSEG_CLASSES}, got "
                         f"{int(arr.min())}..{int(arr.max())}")
    return arr.astype(np.int64)


def frame_scores(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(accuracy, mIoU) of one frame over its points whose ground truth is not ignore (NaN if none).

    mIoU averages the IoU of the classes present in that frame's ground truth or predictions (a per-frame
    summary for a title, not the benchmark's data-set mIoU)."""
    pred, gt = np.asarray(pred, dtype=np.int64), np.asarray(gt, dtype=np.int64)
    valid = gt != LIDARSEG_IGNORE
    if not valid.any():
        return float("nan"), float("nan")
    p, g = pred[valid], gt[valid]
    k = NUM_LIDARSEG_CLASSES + 1
    conf = np.bincount(g * k + p, minlength=k * k).reshape(k, k)[1:, 1:]  # ignore predictions count as wrong
    inter = np.diag(conf).astype(np.float64)
    union = np.bincount(g, minlength=k)[1:] + np.bincount(p, minlength=k)[1:] - inter
    return float((p == g).mean()), float(np.mean(inter[union > 0] / union[union > 0]))


def _layout(n_panels: int, xy_range: Sequence[float]) -> tuple[tuple[float, float], list[tuple[float, ...]]]:
    """Figure size and panel rectangles (left, bottom, width, height), inches: panels side by side with
    metres equally long along x and y (aspect clamped to 1/4..4), the legend in a column on the right."""
    x0, y0, x1, y1 = xy_range
    pw = PANEL_INCHES
    ph = pw * min(max((y1 - y0) / (x1 - x0), 0.25), 4.0)
    left, gap, right, bottom, top = 0.6, 0.45, 1.9, 0.5, 0.75
    size = (left + n_panels * pw + (n_panels - 1) * gap + right, bottom + ph + top)
    return size, [(left + i * (pw + gap), bottom, pw, ph) for i in range(n_panels)]


def segmentation_picture(
    path: str | os.PathLike,
    points_xyz: np.ndarray,
    pred: np.ndarray,
    gt: np.ndarray | None,
    xy_range: Sequence[float],
    title: str = "",
    show_errors: bool = True,
) -> np.ndarray:
    """Bird's-eye view of one frame's points coloured by predicted class, beside the ground truth.

    Panels: prediction; ground truth (if ``gt`` is given); with ``show_errors`` and ``gt`` also the
    errors (red = wrong, light grey = right, mid grey = ignore ground truth). A legend shows all 17
    labels; the title is ``title`` plus, with ``gt``, the frame's accuracy and mIoU (``frame_scores``,
    over all the points, also those outside the view).

    Args:
        path: PNG to write (atomically: temp file + ``os.replace``; folders created).
        points_xyz: [N, 3] (or [N, >=2]) point coordinates, metres, any frame (x right, y up in the picture).
        pred: [N] predicted lidarseg labels 0..16; gt: [N] ground-truth labels or None.
        xy_range: (x_min, y_min, x_max, y_max) metres of the view.

    Returns:
        the picture as an [H, W, 3] uint8 RGB array.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    xyz = np.asarray(points_xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] < 2:
        raise ValueError(f"points_xyz: expected [N, 3] coordinates, got {list(xyz.shape)}")
    n = len(xyz)
    pred = _labels("pred", pred, n)
    gt = None if gt is None else _labels("gt", gt, n)
    rng = [float(v) for v in xy_range]
    if len(rng) != 4 or not all(np.isfinite(rng)) or rng[0] >= rng[2] or rng[1] >= rng[3]:
        raise ValueError(f"xy_range={list(xy_range)}: expected (x_min, y_min, x_max, y_max) with min < max")
    x0, y0, x1, y1 = rng

    palette = np.asarray(LIDARSEG_PALETTE, dtype=np.float64) / 255.0
    inside = (xyz[:, 0] >= x0) & (xyz[:, 0] <= x1) & (xyz[:, 1] >= y0) & (xyz[:, 1] <= y1)
    panels: list[tuple[str, np.ndarray, np.ndarray]] = []  # (name, colours [N, 3], draw priority [N])

    def by_class(lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return palette[lab], np.isin(lab, list(_THINGS)).astype(np.int64)  # objects over the ground

    panels.append(("prediction", *by_class(pred)))
    if gt is not None:
        panels.append(("ground truth", *by_class(gt)))
        if show_errors:
            wrong = (pred != gt) & (gt != LIDARSEG_IGNORE)
            col = np.where(wrong[:, None], np.asarray(WRONG_RGB) / 255.0, np.asarray(RIGHT_RGB) / 255.0)
            col[gt == LIDARSEG_IGNORE] = palette[LIDARSEG_IGNORE]
            panels.append((f"errors (red: wrong, {int(wrong.sum())} points)", col, wrong.astype(np.int64)))

    (fw, fh), rects = _layout(len(panels), rng)
    fig = plt.figure(figsize=(fw, fh), dpi=DPI)
    for i, (name, col, prio) in enumerate(panels):
        ax = fig.add_axes((rects[i][0] / fw, rects[i][1] / fh, rects[i][2] / fw, rects[i][3] / fh))
        order = np.nonzero(inside)[0]
        order = order[np.argsort(prio[order], kind="stable")]
        ax.scatter(xyz[order, 0], xyz[order, 1], s=1.5, c=col[order], marker="s", linewidths=0)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("auto")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("x (m)", fontsize=8, labelpad=1)
        ax.tick_params(labelsize=7)
        if i == 0:
            ax.set_ylabel("y (m)", fontsize=8, labelpad=1)
    handles = [Patch(facecolor=palette[i], edgecolor="none", label=name) for i, name in enumerate(LIDARSEG_CLASSES)]
    fig.legend(handles=handles, loc="center right", ncol=1, fontsize=7, frameon=False, handlelength=1.5,
               bbox_to_anchor=(1.0, 0.5))
    head = title
    if gt is not None:
        acc, miou = frame_scores(pred, gt)
        head = f"{title}   " if title else ""
        head += f"accuracy {100 * acc:.1f}%, mIoU {100 * miou:.1f}% ({int((gt != LIDARSEG_IGNORE).sum())} points)"
    fig.suptitle(head, fontsize=10, y=1 - 0.12 / fh)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return img


__all__ = ["RIGHT_RGB", "WRONG_RGB", "frame_scores", "segmentation_picture"]
