"""How much of the devkit's ground truth a detector of a given grid can see at all: per class, the scored boxes (ego
distance below the devkit config's class range, at least one LiDAR point) and the share of them within the grid's
inscribed radius (``unipad.eval.nuscenes_detection.grid_class_range``).

    python benchmarks/gt_range.py EVAL_DIR [--out docs/results/gt_range.json]

``EVAL_DIR``: an ``eval.py`` output folder (its ``config.yaml`` names the data root, split, grid and devkit config),
e.g. a camera study job's ``<run>/test``. Distances as the devkit measures them: box centre to the ego pose, in x / y.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def gt_range(eval_dir: Path) -> dict:
    from nuscenes.eval.detection.utils import category_to_detection_name
    from scene_scores import read_eval_folder, scene_samples

    from unipad.eval.lidarseg import split_scenes
    from unipad.eval.nuscenes_detection import detection_config, grid_class_range

    cfg, eval_set, nusc, config_name = read_eval_folder(eval_dir)
    ranges = detection_config(config_name).class_range
    radius = grid_class_range(cfg["grid"]["pc_range"])
    dists: dict[str, list[float]] = {c: [] for c in ranges}
    for scene in split_scenes(nusc, eval_set):
        for token in scene_samples(nusc, scene):
            sample = nusc.get("sample", token)
            ego = nusc.get("ego_pose", nusc.get("sample_data", sample["data"]["LIDAR_TOP"])["ego_pose_token"])
            for ann_token in sample["anns"]:
                ann = nusc.get("sample_annotation", ann_token)
                name = category_to_detection_name(ann["category_name"])
                if name is None or ann["num_lidar_pts"] + ann["num_radar_pts"] == 0:
                    continue  # the devkit drops boxes without points
                dist = float(np.hypot(*(np.asarray(ann["translation"][:2]) - ego["translation"][:2])))
                if dist < ranges[name]:
                    dists[name].append(dist)
    classes = {c: {"class_range_m": ranges[c], "scored": len(v), "within_grid": int(sum(x < radius for x in v)),
                   "share_within_grid": (sum(x < radius for x in v) / len(v)) if v else None,
                   "median_distance_m": float(np.median(v)) if v else None} for c, v in dists.items()}
    total = sum(c["scored"] for c in classes.values())
    inside = sum(c["within_grid"] for c in classes.values())
    return {"eval_dir": str(eval_dir), "eval_set": eval_set, "config": config_name, "grid_radius_m": radius,
            "classes": classes, "scored": total, "within_grid": inside,
            "share_within_grid": inside / total if total else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("eval_dir", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "gt_range.json")
    args = ap.parse_args(argv)
    if not (args.eval_dir / "config.yaml").is_file():
        raise SystemExit(f"error: {args.eval_dir / 'config.yaml'}: not found (expected an eval.py output folder)")
    res = gt_range(args.eval_dir)
    print(f"grid radius {res['grid_radius_m']:g} m; {res['within_grid']} of {res['scored']} scored boxes within it")
    print("| class | class range m | scored boxes | within the grid | median distance m |")
    print("|---|---|---|---|---|")
    for c, r in res["classes"].items():
        share = "–" if r["share_within_grid"] is None else f"{r['share_within_grid']:.0%}"
        med = "–" if r["median_distance_m"] is None else f"{r['median_distance_m']:.1f}"
        print(f"| {c} | {r['class_range_m']:g} | {r['scored']} | {r['within_grid']} ({share}) | {med} |")
    from unipad.artifacts.checkpoint import write_json

    write_json(args.out, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
