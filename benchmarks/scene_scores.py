"""Per-scene scores of an ``eval.py`` run: the devkit's metrics on each test scene alone, for the studies' bootstrap
over scenes (``benchmarks/stats.py``). Used by ``gain_v2.py`` and ``camera.py``."""
from __future__ import annotations

import copy
from pathlib import Path

import yaml


def scene_samples(nusc, scene_name: str) -> list[str]:
    """Sample tokens of one scene, along ``next`` from its first sample."""
    scene = next(s for s in nusc.scene if s["name"] == scene_name)
    tokens, token = [], scene["first_sample_token"]
    while token:
        tokens.append(token)
        token = nusc.get("sample", token)["next"]
    return tokens


def per_scene_detection(nusc, eval_set: str, results_path: Path, config_name: str, tmp: Path,
                        max_range: float | None = None, pooled: bool = False) -> dict[str, dict]:
    """{scene: {NDS, mAP, AP_<class>}}: the devkit's DetectionEval on each scene's samples. The split's boxes
    are loaded and range-filtered once; each scene's evaluation is the devkit's ``evaluate`` on that scene's
    ground truth and predictions (a class absent from a scene scores the devkit's AP of no ground truth).
    ``max_range``: every class range clipped to it (``unipad.eval.nuscenes_detection.detection_config``);
    ``pooled``: also ``"<all>"``, the whole split in one evaluation (NDS, mAP, AP_<class>, mATE ... mAAE)."""
    import contextlib
    import io

    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.detection.evaluate import DetectionEval

    from unipad.eval.lidarseg import split_scenes
    from unipad.eval.nuscenes_detection import detection_config, flatten_summary

    # the devkit prints tables and progress bars
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        ev = DetectionEval(nusc, detection_config(config_name, max_range), str(results_path), eval_set, str(tmp),
                           verbose=False)

    def only(boxes, tokens):
        sub = EvalBoxes()
        for t in tokens:
            sub.add_boxes(t, boxes[t])
        return sub

    out = {}
    for scene in split_scenes(nusc, eval_set):
        tokens = scene_samples(nusc, scene)
        one = copy.copy(ev)
        one.gt_boxes, one.pred_boxes, one.sample_tokens = only(ev.gt_boxes, tokens), only(ev.pred_boxes, tokens), tokens
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            metrics, _ = one.evaluate()
        out[scene] = {"NDS": float(metrics.nd_score), "mAP": float(metrics.mean_ap),
                      **{f"AP_{c}": float(v) for c, v in metrics.mean_dist_aps.items()}}
    if pooled:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            flat = flatten_summary(ev.evaluate()[0].serialize())  # the keys eval.py logs (without "val/")
        out["<all>"] = {k.replace("AP/", "AP_"): v for k, v in flat.items()}
    return out


def per_scene_segmentation(nusc, eval_set: str, results_dir: Path) -> dict[str, dict]:
    """{scene: {miou}}: the devkit's LidarSegEval (class mapping, confusion matrix, mIoU) on each scene's samples."""
    from unittest import mock

    from nuscenes.eval.lidarseg import evaluate as devkit
    from nuscenes.eval.lidarseg.utils import ConfusionMatrix

    from unipad.eval.lidarseg import check_predictions, eval_samples, split_scenes

    check_predictions(nusc, results_dir, eval_set)
    with mock.patch.object(devkit, "get_samples_in_eval_set", eval_samples):  # custom splits, as run_lidarseg_eval
        ev = devkit.LidarSegEval(nusc, str(results_dir), eval_set=eval_set, verbose=False)
    out = {}
    for scene in split_scenes(nusc, eval_set):
        ev.sample_tokens = scene_samples(nusc, scene)
        ev.global_cm = ConfusionMatrix(ev.num_classes, ev.ignore_idx)
        out[scene] = {"miou": float(ev.evaluate()["miou"])}
    return out


def test_data_root(eval_cfg: dict) -> Path:
    """The data root of the export an eval run read (its config.yaml's data node)."""
    from hydra.utils import instantiate

    from unipad.data.synthetic.nuscenes_datamodule import ensure_export

    d = eval_cfg["data"]
    return ensure_export(instantiate(d["world"]), d["export_dir"], d["seed"], d["train_scenes"], d["val_scenes"],
                         d["frames_per_scene"], d["version"])


def read_eval_folder(out: Path):
    """(run config, eval split, devkit tables, devkit detection config name) of the ``eval.py`` output folder."""
    from unipad.eval.lidarseg import load_nuscenes

    eval_cfg = yaml.safe_load((out / "config.yaml").read_text())
    d = eval_cfg["data"]
    eval_set = d["val_split"] or d["splits"][d["version"]]["val"]
    evaluator = eval_cfg["task"].get("evaluator") or {}
    config_name = evaluator.get("eval_config") or eval_cfg["task"].get("eval_config", "detection_cvpr_2019")
    return eval_cfg, eval_set, load_nuscenes(test_data_root(eval_cfg), d["version"]), config_name


def score_eval_folder(out: Path, kind: str, max_range: float | None = None,
                      pooled: bool = False) -> tuple[str, dict[str, dict]]:
    """(eval split, {scene: metrics}) of the ``eval.py`` output folder ``out``: ``kind`` ``detection`` scores its
    results JSON per scene with DetectionEval (``max_range``, ``pooled``: :func:`per_scene_detection`'s; no
    ``max_range`` = the run's own ``task.evaluator.class_range``), ``seg`` its lidarseg predictions with LidarSegEval."""
    eval_cfg, eval_set, nusc, config_name = read_eval_folder(out)
    if kind == "seg":
        return eval_set, per_scene_segmentation(nusc, eval_set, out / "lidarseg_results")
    results = sorted((out / "detection").glob("results_*.json"))
    if not results:
        raise SystemExit(f"error: {out / 'detection'}: no results JSON (no box above the score threshold?)")
    if max_range is None and (eval_cfg["task"].get("evaluator") or {}).get("class_range") == "grid":
        from unipad.eval.nuscenes_detection import grid_class_range  # the pooled score's ranges, per scene too

        max_range = grid_class_range(eval_cfg["grid"]["pc_range"])
    return eval_set, per_scene_detection(nusc, eval_set, results[-1], config_name, out / "per_scene", max_range,
                                         pooled)
