"""Speed of the torch-native sparse convs and of the LiDAR encoder on this CPU.

Sections:
  chain    SubM 3^3 -> SparseConv3d k3 s2 p1 -> SparseInverseConv3d, 16 channels, 50k voxels in a
           40 x 400 x 400 grid (reference: patched spconv on CPU, 2 cores: 0.40 s
           forward + 0.47 s backward). Kernel maps are built inside the forward, as spconv does.
           Two site distributions: "uniform" (random cells) and "surface" (LiDAR-like sheets).
  encoder  LidarVoxelEncoder forward + backward on a synthetic LiDAR-like scan: the CPU preset
           (unified 1 x 1 x 1.5 m over [-32, 32] x [-32, 32] x [-3, 3], input stride 4) and the
           paper size (input 0.075 x 0.075 x 0.2 m over [-54, 54] x [-54, 54] x [-5, 3]), with
           and without the 0.8 block mask.

Usage: python benchmarks/sparse_conv.py [--threads 2 1] [--repeats 3] [--sections chain encoder]
Prints a table and writes benchmarks/results/sparse_conv.json. The machine is shared: timings
are medians and still noisy under contention.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

import torch

from unipad.encoders.lidar_voxelnet import LidarVoxelEncoder
from unipad.geometry import voxelize
from unipad.masking.point_blocks import BlockPointMask
from unipad.sparse import SparseConv3d, SparseInverseConv3d, SparseTensor, SubMConv3d
from unipad.sparse.kernel_map import build_conv_map, build_subm_map

RESULTS = Path(__file__).resolve().parent / "results" / "sparse_conv.json"
SHAPE = (40, 400, 400)


def uniform_sites(n: int, shape=SHAPE, seed: int = 0) -> torch.Tensor:
    """n distinct random cells of one frame, [n, 4] (b, z, y, x) sorted."""
    g = torch.Generator().manual_seed(seed)
    cells = shape[0] * shape[1] * shape[2]
    keys = torch.randperm(cells, generator=g)[:n].sort().values
    Z, Y, X = shape
    return torch.stack([torch.zeros_like(keys), keys // (Y * X), (keys // X) % Y, keys % X], 1)


def surface_sites(n: int, shape=SHAPE, seed: int = 0) -> torch.Tensor:
    """n distinct cells on LiDAR-like sheets (a stepped ground and vertical walls), sorted."""
    g = torch.Generator().manual_seed(seed)
    Z, Y, X = shape
    m = 4 * n
    y, x = torch.randint(0, Y, (m,), generator=g), torch.randint(0, X, (m,), generator=g)
    ground = torch.stack([(8 + x // 100).clamp(max=Z - 1), y, x], 1)
    wy, wz = torch.randint(0, Y, (m,), generator=g), torch.randint(8, min(Z, 30), (m,), generator=g)
    wall = torch.stack([wz, wy, (wy // 40) * 40 + 5], 1)
    pick = torch.rand(m, generator=g) < 0.7
    zyx = torch.where(pick[:, None], ground, wall)
    keys = torch.unique((zyx[:, 0] * Y + zyx[:, 1]) * X + zyx[:, 2])
    keys = keys[torch.randperm(keys.numel(), generator=g)[:n]].sort().values
    return torch.stack([torch.zeros_like(keys), keys // (Y * X), (keys // X) % Y, keys % X], 1)


def lidar_like_points(n_points: int, radius: float, z_ground: float, seed: int = 0, n_boxes: int = 40) -> torch.Tensor:
    """A 32-beam spinning-LiDAR-like scan [P, 5] (x, y, z, intensity, 0): ground, car boxes, building ring."""
    g = torch.Generator().manual_seed(seed)
    beams = 32
    elev = torch.linspace(math.radians(-30.0), math.radians(10.0), beams)
    az = torch.rand(max(n_points // beams, 1), generator=g) * 2 * math.pi
    E, A = torch.meshgrid(elev, az, indexing="ij")
    d = torch.stack([E.cos() * A.cos(), E.cos() * A.sin(), E.sin()], -1).reshape(-1, 3)
    t = torch.full((d.shape[0],), float("inf"))
    down = d[:, 2] < -1e-3
    t[down] = z_ground / d[down, 2]
    wall_r = radius * (0.6 + 0.3 * torch.sin(3 * A.reshape(-1)) ** 2)
    tw = wall_r / d[:, :2].norm(dim=1).clamp_min(1e-6)
    zw = tw * d[:, 2]
    t = torch.where((zw > z_ground) & (zw < z_ground + 6) & (tw < t), tw, t)
    inv = 1 / torch.where(d.abs() < 1e-9, torch.full_like(d, 1e-9), d)
    for _ in range(n_boxes):
        c = (torch.rand(2, generator=g) - 0.5) * 1.4 * radius
        if c.norm() < 3:
            continue
        lo = torch.tensor([c[0] - 2.2, c[1] - 0.9, z_ground])
        hi = torch.tensor([c[0] + 2.2, c[1] + 0.9, z_ground + 1.6])
        t0, t1 = lo * inv, hi * inv
        tn, tf = torch.minimum(t0, t1).amax(1), torch.maximum(t0, t1).amin(1)
        t = torch.where((tn <= tf) & (tn > 0) & (tn < t), tn, t)
    ok = torch.isfinite(t)
    p = d[ok] * t[ok, None] + 0.02 * torch.randn(int(ok.sum()), 3, generator=g)
    return torch.cat([p, torch.rand(len(p), 1, generator=g), torch.zeros(len(p), 1)], 1)


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def bench_chain(dist: str, repeats: int, channels: int = 16, n: int = 50_000) -> dict:
    coords = (uniform_sites if dist == "uniform" else surface_sites)(n)
    torch.manual_seed(0)
    subm = SubMConv3d(channels, channels, 3, bias=False, indice_key="s1")
    down = SparseConv3d(channels, channels, 3, 2, 1, bias=False, indice_key="d1")
    up = SparseInverseConv3d(channels, channels, 3, indice_key="d1", bias=False)
    fwd, bwd, maps = [], [], []
    for i in range(repeats + 1):
        feats = torch.randn(len(coords), channels, requires_grad=True)
        x = SparseTensor(feats, coords, SHAPE, 1)
        t0 = time.perf_counter()
        y = up(down(subm(x)))
        t1 = time.perf_counter()
        y.features.square().sum().backward()
        t2 = time.perf_counter()
        t_maps = timed(lambda: build_subm_map(coords, SHAPE, 1, (3, 3, 3))) + timed(
            lambda: build_conv_map(coords, SHAPE, 1, (3, 3, 3), (2, 2, 2), (1, 1, 1))
        )
        if i:  # first run is warm-up
            fwd.append(t1 - t0)
            bwd.append(t2 - t1)
            maps.append(t_maps)
    rec_s, rec_d = x.cache["s1"], x.cache["d1"]
    return {
        "distribution": dist,
        "voxels": len(coords),
        "channels": channels,
        "mid_sites": int(rec_d.out_coords.shape[0]),
        "pairs_subm": rec_s.kmap.num_pairs,
        "pairs_strided": rec_d.kmap.num_pairs,
        "forward_s": statistics.median(fwd),
        "backward_s": statistics.median(bwd),
        "map_build_s": statistics.median(maps),
    }


def bench_encoder(name: str, repeats: int, masked: bool) -> dict:
    if name in ("cpu_preset", "cpu_light"):
        kw = {"pc_range": [-32, -32, -3, 32, 32, 3], "voxel_size": [1.0, 1.0, 1.5], "input_stride": [4, 4, 4]}
        if name == "cpu_light":  # a cheaper variant: one residual block per level, 64 channels at the end
            kw.update(channels=[16, 32, 64, 64], blocks_per_stage=1)
        points = lidar_like_points(30_000 * 100 // 97, radius=32.0, z_ground=-1.8)
    else:
        kw = {"pc_range": [-54, -54, -5, 54, 54, 3], "voxel_size": [0.6, 0.6, 1.6], "input_stride": [8, 8, 8]}
        # about ten sweeps' worth of points so that ~35k voxels stay visible after the 0.8 mask
        points = torch.cat([lidar_like_points(110_000, radius=54.0, z_ground=-1.8, seed=s) for s in range(9)])
    torch.manual_seed(0)
    enc = LidarVoxelEncoder(**kw, in_channels=5, backend="torch")
    vox = voxelize(points, torch.zeros(len(points), dtype=torch.long), enc.input_grid, batch_size=1)
    n_all = vox.coords.shape[0]
    if masked:
        mask = BlockPointMask(0.8, list(enc.input_stride))
        vox = mask(vox, torch.Generator().manual_seed(0)).visible
    fwd, bwd = [], []
    grad = None
    for i in range(repeats + 1):
        enc.zero_grad(set_to_none=True)
        t0 = time.perf_counter()
        out = enc(vox)
        t1 = time.perf_counter()
        if grad is None:  # a fixed dense upstream gradient, as the projection conv would send
            grad = torch.randn(out.shape, generator=torch.Generator().manual_seed(0))
        out.backward(grad)
        t2 = time.perf_counter()
        if i:
            fwd.append(t1 - t0)
            bwd.append(t2 - t1)
    return {
        "config": name,
        "masked": masked,
        "points": len(points),
        "voxels_before_mask": n_all,
        "voxels": int(vox.coords.shape[0]),
        "input_grid_zyx": list(enc.input_grid.shape_zyx),
        "output": list(out.shape),
        "parameters": sum(p.numel() for p in enc.parameters()),
        "forward_s": statistics.median(fwd),
        "backward_s": statistics.median(bwd),
    }


def run(threads: int, repeats: int, sections: list[str]) -> dict:
    torch.set_num_threads(threads)
    result: dict = {"threads": threads}
    if "chain" in sections:
        result["chain"] = [bench_chain(d, repeats) for d in ("uniform", "surface")]
        print(f"\nSubM -> stride-2 -> inverse, 16 ch, grid {SHAPE}, {threads} thread(s) (spconv: 0.40 + 0.47 s)")
        print(f"{'sites':>8} {'voxels':>7} {'mid':>7} {'pairs':>14} {'fwd s':>7} {'bwd s':>7} {'maps s':>7}")
        for r in result["chain"]:
            pairs = f"{r['pairs_subm']}/{r['pairs_strided']}"
            print(f"{r['distribution']:>8} {r['voxels']:>7} {r['mid_sites']:>7} {pairs:>14} "
                  f"{r['forward_s']:7.3f} {r['backward_s']:7.3f} {r['map_build_s']:7.3f}")
    if "encoder" in sections:
        rows = []
        for name, reps in (("cpu_preset", repeats), ("cpu_light", repeats), ("paper", max(1, min(repeats, 2)))):
            for masked in (False, True):
                rows.append(bench_encoder(name, reps, masked))
        result["encoder"] = rows
        print(f"\nLidarVoxelEncoder forward + backward, batch 1, {threads} thread(s)")
        print(f"{'config':>10} {'mask':>5} {'points':>7} {'voxels':>7} {'input grid':>16} {'fwd s':>7} {'bwd s':>7}")
        for r in rows:
            grid = "x".join(map(str, r["input_grid_zyx"]))
            print(f"{r['config']:>10} {r['masked']!s:>5} {r['points']:>7} {r['voxels']:>7} {grid:>16} "
                  f"{r['forward_s']:7.3f} {r['backward_s']:7.3f}")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[2, 1])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sections", nargs="+", default=["chain", "encoder"], choices=["chain", "encoder"])
    args = parser.parse_args()
    report = {
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "note": "shared 2-core machine: medians, still noisy under contention",
        "spconv_reference_2cores": {"forward_s": 0.40, "backward_s": 0.47},
        "runs": [run(t, args.repeats, args.sections) for t in args.threads],
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {RESULTS}")


if __name__ == "__main__":
    main()
