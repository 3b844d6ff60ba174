"""Score a pre-training run's last checkpoint on the validation frames with a chosen ray set.

Each run validates on the rays of its own `rays` option, so runs trained with different options report
abs-rel on different rays. This scores any run on the same rays: depth-aware camera rays through the
projected LiDAR points (`camera`, the paper's rays) or rays from the LiDAR origin (`lidar`).

    python benchmarks/eval_rays.py outputs/runs/<time> --rays camera lidar
    python benchmarks/eval_rays.py <old run> --rays lidar --set renderer.depth_mode=sum

Prints, per ray set: depth abs-rel (mean |d^ - d| / d over the rays with a target) overall, on rays whose
target lies in a masked block, on the others, and by ground-truth depth bin with each bin's share of the
overall abs-rel; writes the same as JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
from itertools import pairwise
from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BINS = [0.0, 5.0, 10.0, 20.0, 30.0, 45.0, 100.0]


def ray_set(kind: str, cfg, rays_per_view: int, rays_per_frame: int):
    """The validation ray set: ``camera`` (depth-aware, no colour-only fill) or ``lidar`` (LiDAR origin)."""
    if kind == "camera":
        spec = {"_target_": "unipad.rays.camera.DepthAwareRays", "rays_per_view": rays_per_view,
                "close_radius": 3.0, "far_radius": 100.0, "max_depth": 60.0, "fill_pixels": False}
    elif kind == "lidar":
        spec = {"_target_": "unipad.rays.lidar_origin.LidarOriginRays", "rays_per_frame": rays_per_frame,
                "min_range": 1.0}
    else:
        raise ValueError(f"--rays {kind}: expected camera or lidar")
    return instantiate(OmegaConf.create({**spec, "grid": OmegaConf.to_container(cfg.grid)}))


def evaluate(task, datamodule, selection) -> dict:
    """abs-rel over every validation ray with a depth target: overall, masked / visible, per depth bin."""
    task.rays = selection
    sums = {"all": [0, 0.0], "masked": [0, 0.0], "visible": [0, 0.0]}
    bins = [[0, 0.0] for _ in BINS[:-1]]
    with torch.no_grad():
        for index, batch in enumerate(datamodule.val_dataloader()):
            _, _, rays, render, outs = task.shared_step(batch, "val", index)
            has = rays.has_depth & rays.valid
            rel = (render.depth - rays.depth).abs() / rays.depth.clamp_min(1e-6)
            masked = task.ray_masked(rays, outs)
            parts = {"all": has}
            if masked is not None:
                parts.update(masked=has & masked, visible=has & ~masked)
            for name, sel in parts.items():
                sums[name][0] += int(sel.sum())
                sums[name][1] += float(rel[sel].sum())
            for i, (lo, hi) in enumerate(pairwise(BINS)):
                sel = has & (rays.depth >= lo) & (rays.depth < hi)
                bins[i][0] += int(sel.sum())
                bins[i][1] += float(rel[sel].sum())
    if sums["all"][0] == 0:
        raise SystemExit("error: no validation ray has a depth target")
    total_rel, n_all = sums["all"][1], sums["all"][0]
    return {
        "rays": n_all,
        **{f"abs_rel_{k}": (v[1] / v[0] if v[0] else None) for k, v in sums.items()},
        "bins": [{"gt_m": [lo, hi], "rays": n, "abs_rel": (r / n if n else None), "share": r / total_rel}
                 for (lo, hi), (n, r) in zip(pairwise(BINS), bins)],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a pre-training run folder (config.yaml, checkpoints/last.ckpt)")
    p.add_argument("--rays", nargs="+", default=["camera", "lidar"], choices=["camera", "lidar"])
    p.add_argument("--rays-per-view", type=int, default=None, help="camera rays per view (default: the run's budget)")
    p.add_argument("--rays-per-frame", type=int, default=None, help="LiDAR rays per frame (default: the run's)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override the run's config (e.g. renderer.depth_mode=sum for a run older than that key)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", type=Path, default=None, help="JSON (default: <run>/eval_rays.json)")
    args = p.parse_args(argv)
    for name in ("config.yaml", "checkpoints/last.ckpt"):
        if not (args.run / name).is_file():
            raise SystemExit(f"error: {args.run / name}: not found (expected a pre-training run folder)")
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = OmegaConf.load(args.run / "config.yaml")
    cfg.merge_with_dotlist(args.set)
    # the run's own ray selection is not used (evaluate sets each ray set); runs from before the
    # `sampler` -> `rays` rename store it as task.sampler, with targets in the removed unipad.samplers.rays
    cfg.task.pop("sampler", None)
    cfg.task.rays = None
    budget = cfg.get("budget", {})
    per_view = args.rays_per_view or budget.get("rays_per_view", 256)
    per_frame = args.rays_per_frame or budget.get("rays_per_frame", 2048)
    task = instantiate(cfg.task, run_config=None, rays=ray_set(args.rays[0], cfg, per_view, per_frame))
    state = torch.load(args.run / "checkpoints" / "last.ckpt", weights_only=False, map_location="cpu")["state_dict"]
    task.load_state_dict(state)
    task.eval()
    datamodule = instantiate(cfg.data)
    datamodule.setup()
    results = {kind: evaluate(task, datamodule, ray_set(kind, cfg, per_view, per_frame)) for kind in args.rays}
    out = args.out or args.run / "eval_rays.json"
    out.write_text(json.dumps(results, indent=2))

    def fmt(v):
        return "—" if v is None else f"{v:.4f}"

    print(f"{args.run}: depth abs-rel on the validation frames")
    print("| rays | n | overall | masked | visible | " + " | ".join(f"{lo:g}-{hi:g} m (share)" for lo, hi in
                                                        pairwise(BINS)) + " |")
    for kind, r in results.items():
        cells = [f"{fmt(b['abs_rel'])} ({b['share']:.0%})" for b in r["bins"]]
        print(f"| {kind} | {r['rays']} | {fmt(r['abs_rel_all'])} | {fmt(r['abs_rel_masked'])} | "
              f"{fmt(r['abs_rel_visible'])} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
