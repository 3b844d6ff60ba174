"""How much RGB PSNR a colour field on the preset's voxel grid can reach: the colour detail the grid resolves.

    python benchmarks/rgb_bound.py [--overrides modality=camera ...] [--frames 4] [--out docs/results/rgb_bound.json]

The rendered colour comes from volume features trilinearly interpolated on the voxel grid (the field's MLPs take
no positional encoding), so it cannot vary much faster across the image than one voxel's projection. For the
validation frames of the composed config (default: the CPU camera pre-training preset) this script measures:

- the projected size of one voxel edge in pixels at each LiDAR-depth pixel, ``f * voxel_xy / depth`` (its
  quantiles), and
- the PSNR of the target images replaced by their own k x k block means (bilinearly upsampled), for block sizes
  k = 4 ... 32 px, over the pixels with depth (the rays the render loss uses) and over all pixels.

A renderer that gets every colour right at the resolution of k-px blocks reaches the block PSNR; a field on a
grid whose voxels project to ~k px cannot do much better than the k-px row (it can do somewhat better where a
surface is viewed obliquely, worse where one voxel holds several surfaces). Prints a table, writes JSON.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from unipad.artifacts.checkpoint import atomic_path

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = (4, 8, 12, 16, 24, 32)


def psnr(se: torch.Tensor) -> float:
    return float(-10.0 * torch.log10(se.mean().clamp_min(1e-12)))


def measure(images: torch.Tensor, depth: torch.Tensor, focal: torch.Tensor, voxel: float) -> dict:
    """images [N, 3, H, W] in [0, 1], depth [N, H, W] (0 = none), focal [N] px, voxel edge m -> the report."""
    has = depth > 0
    footprint = focal[:, None, None] * voxel / depth.clamp_min(1e-6)
    q = torch.quantile(footprint[has].double(), torch.tensor([0.1, 0.25, 0.5, 0.75, 0.9], dtype=torch.float64))
    rows = {}
    for k in BLOCKS:
        blur = F.interpolate(F.avg_pool2d(images, k, ceil_mode=True), size=images.shape[-2:], mode="bilinear",
                             align_corners=False)
        se = ((blur - images) ** 2).mean(1)
        rows[str(k)] = {"psnr_depth_pixels": psnr(se[has]), "psnr_all_pixels": psnr(se)}
    mean_colour = images.permute(0, 2, 3, 1)[has].mean(0)
    return {"voxel_footprint_px_quantiles": dict(zip(("p10", "p25", "p50", "p75", "p90"), q.tolist())),
            "block_psnr": rows,
            "psnr_of_the_mean_colour": psnr(((images.permute(0, 2, 3, 1)[has] - mean_colour) ** 2).mean(-1)),
            "pixels_with_depth": int(has.sum())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--overrides", nargs="*", default=["modality=camera", "encoder=convnext_nano"])
    ap.add_argument("--frames", type=int, default=4, help="validation frames (batches of the data module)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "rgb_bound.json")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    import unipad  # noqa: F401  (config resolvers)

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config_name="train", overrides=args.overrides)
    dm = instantiate(cfg.data)
    dm.setup("validate")
    imgs, depths, focals = [], [], []
    for i, batch in enumerate(dm.val_dataloader()):
        if i >= args.frames:
            break
        b, v = batch.images.shape[:2]
        imgs.append(batch.images.flatten(0, 1).float())
        depths.append(batch.depth_maps.flatten(0, 1).float())
        m = batch.lidar2img.flatten(0, 1)[:, :3, :3].double()  # K R: row 0 = f_x r0 + c_x r2, row 2 = r2 (unit)
        r0, r2 = m[:, 0], m[:, 2]
        focals.append((r0 - (r0 * r2).sum(-1, keepdim=True) * r2).norm(dim=-1).float())  # f_x
    voxel = float(cfg.grid.voxel_size[0])
    report = measure(torch.cat(imgs), torch.cat(depths), torch.cat(focals), voxel)
    report.update(command="python benchmarks/rgb_bound.py --overrides " + " ".join(args.overrides),
                  voxel_xy_m=voxel, image_size=list(imgs[0].shape[-2:]), date=time.strftime("%Y-%m-%d"),
                  wall_s=time.perf_counter() - t0)
    q = report["voxel_footprint_px_quantiles"]
    print(f"voxel {voxel} m projects to {q['p25']:.1f} / {q['p50']:.1f} / {q['p75']:.1f} px (p25 / median / p75) "
          f"at the {report['pixels_with_depth']} pixels with depth; mean-colour PSNR "
          f"{report['psnr_of_the_mean_colour']:.2f} dB")
    for k, r in report["block_psnr"].items():
        print(f"  {k:>2} px blocks: PSNR {r['psnr_depth_pixels']:.2f} dB at depth pixels, {r['psnr_all_pixels']:.2f} all")
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
