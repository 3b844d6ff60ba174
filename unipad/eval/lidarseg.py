"""nuScenes-lidarseg results writer and the devkit's ``LidarSegEval`` runner.

Results layout (what ``LidarSegEval`` and ``validate_submission`` read)::

    RESULTS/lidarseg/<eval_set>/<lidar sample_data token>_lidarseg.bin   uint8 [P] predictions 1..16
    RESULTS/<eval_set>/submission.json                                  {"meta": {5 bools}}

One ``.bin`` per LIDAR_TOP keyframe, one value per point in the order of the ``.pcd.bin`` file.
The devkit checks nothing about lengths before it fails on a broadcast, so ``run_lidarseg_eval``
checks that every sample of the split has a prediction file of the right length first.

Command line (re-score a results folder)::

    python -m unipad.eval.lidarseg --results DIR --dataroot ROOT --version v1.0-mini --eval-set mini_val
"""
from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import torch

from unipad.artifacts.checkpoint import write_json
from unipad.data.classes import LIDARSEG_CLASSES, NUM_LIDARSEG_CLASSES

SUBMISSION_META_KEYS = ("use_camera", "use_lidar", "use_radar", "use_map", "use_external")


def eval_set_for(version: str, split: str = "val") -> str:
    """The devkit split name of our ``split`` ("train" / "val" / "test") for a data-set ``version``.

    v1.0-mini -> mini_train / mini_val; v1.0-trainval -> train / val; v1.0-test -> test.
    """
    if split not in ("train", "val", "test"):
        raise ValueError(f"split={split!r}: expected 'train', 'val' or 'test'")
    if version.endswith("mini"):
        if split == "test":
            raise ValueError(f"split='test': v1.0-mini has no test split (version={version!r})")
        return f"mini_{split}"
    if version.endswith("trainval"):
        if split == "test":
            raise ValueError(f"split='test': needs v1.0-test, not version={version!r}")
        return split
    if version.endswith("test"):
        return "test"
    raise ValueError(f"version={version!r}: expected one of v1.0-mini, v1.0-trainval, v1.0-test")


def prediction_path(results_dir: str | os.PathLike, eval_set: str, lidar_token: str) -> Path:
    """``results_dir/lidarseg/<eval_set>/<lidar_token>_lidarseg.bin``."""
    return Path(results_dir) / "lidarseg" / eval_set / f"{lidar_token}_lidarseg.bin"


class LidarsegResultsWriter:
    """Writes per-cloud predictions and the submission meta in the devkit layout.

    Args:
        results_dir: the results folder (``RESULTS`` above).
        eval_set: devkit split name, e.g. "mini_val" or "val".
        meta: submission meta flags (default: LiDAR only, nothing else).
    """

    def __init__(self, results_dir: str | os.PathLike, eval_set: str, meta: dict[str, bool] | None = None):
        self.results_dir = Path(results_dir)
        self.eval_set = str(eval_set)
        meta = dict(meta or {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False,
                             "use_external": False})
        if set(meta) != set(SUBMISSION_META_KEYS) or not all(isinstance(v, bool) for v in meta.values()):
            raise ValueError(f"meta={meta}: expected bools for exactly {list(SUBMISSION_META_KEYS)}")
        self.meta = meta
        self.written: set[str] = set()
        (self.results_dir / "lidarseg" / self.eval_set).mkdir(parents=True, exist_ok=True)

    def write(self, lidar_token: str, labels: np.ndarray | torch.Tensor) -> Path:
        """Write one cloud's predictions (labels [P] integers in 1..16) as uint8; returns the path."""
        if torch.is_tensor(labels):
            labels = labels.detach().cpu().numpy()
        labels = np.asarray(labels)
        if labels.ndim != 1 or labels.size == 0 or labels.dtype.kind not in "iu":
            raise ValueError(f"labels for {lidar_token}: expected a non-empty integer [P] array, got "
                             f"{labels.dtype} {list(labels.shape)}")
        lo, hi = int(labels.min()), int(labels.max())
        if lo < 1 or hi > NUM_LIDARSEG_CLASSES:
            raise ValueError(f"labels for {lidar_token}: expected values in 1..{NUM_LIDARSEG_CLASSES}, got {lo}..{hi}")
        path = prediction_path(self.results_dir, self.eval_set, lidar_token)
        tmp = path.with_suffix(".bin.tmp")
        labels.astype(np.uint8).tofile(tmp)
        os.replace(tmp, path)
        self.written.add(str(lidar_token))
        return path

    def write_submission(self) -> Path:
        """``results_dir/<eval_set>/submission.json`` with the meta flags."""
        path = self.results_dir / self.eval_set / "submission.json"
        write_json(path, {"meta": self.meta})  # atomic
        return path


def load_nuscenes(dataroot: str | os.PathLike, version: str):
    """A devkit ``NuScenes`` object (quiet); one-line errors for a missing devkit or data root."""
    try:
        from nuscenes import NuScenes
    except ImportError as e:  # pragma: no cover - the [nuscenes] extra is installed in dev
        raise ValueError("nuscenes-devkit is not installed (pip install 'unipad[nuscenes]')") from e
    if not (Path(dataroot) / version).is_dir():
        raise FileNotFoundError(f"dataroot={dataroot}: has no '{version}' folder")
    return NuScenes(version=version, dataroot=str(dataroot), verbose=False)


def split_scenes(nusc, eval_set: str) -> list[str]:
    """Scene names of ``eval_set``: a predefined devkit split or a custom one of ``<root>/<version>/splits.json``
    (read by the devkit's own ``get_scenes_of_split``).

    Raises:
        ValueError: neither a predefined split nor one of the data set's custom splits.
    """
    from nuscenes.utils.splits import create_splits_scenes, get_scenes_of_split, is_predefined_split

    if is_predefined_split(eval_set):
        return list(create_splits_scenes(verbose=False)[eval_set])
    try:
        return list(get_scenes_of_split(eval_set, nusc))
    except (ValueError, AssertionError) as e:
        raise ValueError(f"eval_set={eval_set!r}: not a predefined devkit split ({sorted(create_splits_scenes())}) "
                         f"nor a custom split of {Path(nusc.dataroot) / nusc.version / 'splits.json'} ({e})") from None


def eval_samples(nusc, eval_set: str) -> list[str]:
    """Sample tokens of the split ``eval_set`` in the order LidarSegEval walks them (each scene from its first
    sample along ``next``); a custom split's scenes are walked exactly as the devkit walks a predefined one's."""
    from nuscenes.eval.lidarseg.utils import get_samples_in_eval_set
    from nuscenes.utils.splits import is_predefined_split

    if is_predefined_split(eval_set):
        return list(get_samples_in_eval_set(nusc, eval_set))
    by_name = {sc["name"]: sc for sc in nusc.scene}
    samples = []
    for name in split_scenes(nusc, eval_set):
        if name not in by_name:
            raise ValueError(f"eval_set={eval_set}: scene {name} of the split is not in the data set")
        scene, token = by_name[name], by_name[name]["first_sample_token"]
        walked = []
        while token:
            walked.append(token)
            token = nusc.get("sample", token)["next"]
        if len(walked) != scene["nbr_samples"]:
            raise ValueError(f"scene {name}: {len(walked)} samples linked but nbr_samples={scene['nbr_samples']}")
        samples += walked
    return samples


def missing_split_scenes(nusc, eval_set: str) -> list[str]:
    """Scenes of the split ``eval_set`` (predefined or custom) that the data set lacks (LidarSegEval needs all).

    Raises:
        ValueError: ``eval_set`` is neither a predefined devkit split nor a custom split of the data set.
    """
    have = {sc["name"] for sc in nusc.scene}
    return [name for name in split_scenes(nusc, eval_set) if name not in have]


def lidar_token_of(nusc, sample_token: str) -> str:
    """The LIDAR_TOP sample_data token of a sample (the name of its prediction file)."""
    return nusc.get("sample", sample_token)["data"]["LIDAR_TOP"]


def check_predictions(nusc, results_dir: str | os.PathLike, eval_set: str) -> None:
    """Every sample of ``eval_set`` has a prediction file as long as its label file, values 1..16.

    Raises:
        ValueError: one line naming the first bad sample (or the split's first missing scene).
    """
    missing = missing_split_scenes(nusc, eval_set)
    if missing:
        raise ValueError(f"eval_set={eval_set}: the data set lacks {len(missing)} of its scenes (e.g. {missing[0]}); "
                         "LidarSegEval scores every scene of the split")
    for sample_token in eval_samples(nusc, eval_set):
        sd = lidar_token_of(nusc, sample_token)
        path = prediction_path(results_dir, eval_set, sd)
        if not path.is_file():
            raise ValueError(f"{path}: missing prediction for sample {sample_token} of eval_set={eval_set}")
        pred = np.fromfile(path, dtype=np.uint8)
        gt_path = Path(nusc.dataroot) / nusc.get("lidarseg", sd)["filename"]
        n_gt = np.fromfile(gt_path, dtype=np.uint8).size
        if pred.size != n_gt:
            raise ValueError(f"{path}: {pred.size} predictions but the cloud has {n_gt} labelled points")
        if pred.size and (pred.min() < 1 or pred.max() > NUM_LIDARSEG_CLASSES):
            raise ValueError(f"{path}: predictions must lie in 1..{NUM_LIDARSEG_CLASSES}")


def run_lidarseg_eval(
    results_dir: str | os.PathLike,
    eval_set: str,
    nusc=None,
    dataroot: str | os.PathLike | None = None,
    version: str | None = None,
) -> dict[str, Any]:
    """Score a results folder with nuscenes-devkit's ``LidarSegEval`` (the official number).

    Args:
        results_dir: folder written by ``LidarsegResultsWriter``.
        eval_set: devkit split, e.g. "mini_val", or a custom split of ``<root>/<version>/splits.json``.
        nusc: a loaded ``NuScenes``; or give ``dataroot`` and ``version``.

    Returns:
        {"miou": float, "fwiou": float, "iou": {class name: float (NaN = class absent)}} from the devkit.
    """
    if nusc is None:
        if dataroot is None or version is None:
            raise ValueError("run_lidarseg_eval: pass nusc, or both dataroot and version")
        nusc = load_nuscenes(dataroot, version)
    from nuscenes.eval.lidarseg import evaluate as devkit
    from nuscenes.utils.splits import is_predefined_split

    check_predictions(nusc, results_dir, eval_set)
    if is_predefined_split(eval_set):
        res = devkit.LidarSegEval(nusc, str(results_dir), eval_set=eval_set, verbose=False).evaluate()
    else:
        # nuscenes-devkit 1.2.0 reads custom splits (splits.json) in DetectionEval but LidarSegEval looks the
        # name up in the predefined splits only (KeyError). Its sample list is the one thing swapped: the same
        # walk over the custom split's scenes; class mapping, confusion matrix and mIoU stay the devkit's.
        with mock.patch.object(devkit, "get_samples_in_eval_set", eval_samples):
            res = devkit.LidarSegEval(nusc, str(results_dir), eval_set=eval_set, verbose=False).evaluate()
    iou = {name: float(res["iou_per_class"][name]) for name in LIDARSEG_CLASSES[1:]}
    return {"miou": float(res["miou"]), "fwiou": float(res["freq_weighted_iou"]), "iou": iou}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Score a lidarseg results folder with nuscenes-devkit.")
    parser.add_argument("--results", required=True, help="results folder (holds lidarseg/<eval_set>/)")
    parser.add_argument("--dataroot", required=True)
    parser.add_argument("--version", default="v1.0-mini")
    parser.add_argument("--eval-set", default=None, help="devkit split (default: the version's val split)")
    args = parser.parse_args(argv)
    eval_set = args.eval_set or eval_set_for(args.version, "val")
    try:
        res = run_lidarseg_eval(args.results, eval_set, dataroot=args.dataroot, version=args.version)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}")
        return 2
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
