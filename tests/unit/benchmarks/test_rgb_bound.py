import torch

from benchmarks.rgb_bound import BLOCKS, measure


def test_voxel_footprint_and_block_psnr_known_answers():
    g = torch.Generator().manual_seed(0)
    images = torch.rand(2, 3, 32, 48, generator=g)
    depth = torch.full((2, 32, 48), 10.0)
    depth[:, :8] = 0  # no depth: the sky
    r = measure(images, depth, torch.tensor([100.0, 100.0]), voxel=1.0)
    assert r["voxel_footprint_px_quantiles"]["p50"] == 10.0  # f * voxel / depth
    assert r["pixels_with_depth"] == 2 * 24 * 48
    psnrs = [r["block_psnr"][str(k)]["psnr_depth_pixels"] for k in BLOCKS]
    assert psnrs == sorted(psnrs, reverse=True)  # coarser blocks keep less detail
    flat = measure(torch.full((1, 3, 32, 48), 0.25), depth[:1], torch.tensor([100.0]), 1.0)
    assert min(v["psnr_all_pixels"] for v in flat["block_psnr"].values()) > 100  # nothing to lose
