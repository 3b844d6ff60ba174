"""Per-voxel random mask (unipad.masking.voxel_random): exact counts, determinism, both modes, the masked map."""
from __future__ import annotations

import pytest
import torch

from unipad.geometry import VolumeGrid, Voxels, voxelize
from unipad.masking.voxel_random import RandomVoxelMask, random_subset

GRID = VolumeGrid([-8, -8, -2, 8, 8, 2], [0.25, 0.25, 0.5])  # input grid 64 x 64 x 8 (X, Y, Z)
CELL = [4, 4, 2]  # x, y, z -> map grid 16 x 16 x 4


def _voxels(counts=(3000, 500, 7)):
    g = torch.Generator().manual_seed(0)
    pts, batch = [], []
    for b, n in enumerate(counts):
        xyz = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([16.0, 16.0, 4.0]) * (0.3 + 0.7 * b / 2)
        pts.append(torch.cat([xyz, torch.rand(n, 1, generator=g)], 1))
        batch.append(torch.full((n,), b))
    return voxelize(torch.cat(pts), torch.cat(batch), GRID, batch_size=len(counts) + 1)  # the last frame: empty


@pytest.mark.parametrize("ratio", [0.8, 0.3])
def test_exactly_round_ratio_voxels_per_frame_and_drop_mode_keeps_the_rest_in_order(ratio):
    vox = _voxels()
    res = RandomVoxelMask(ratio, CELL, keep_masked=False)(vox, torch.Generator().manual_seed(1))
    n = torch.bincount(vox.coords[:, 0].long(), minlength=4)
    masked = torch.bincount(vox.coords[~res.voxel_keep, 0].long(), minlength=4)
    assert n[0] > 1000 and n[3] == 0
    assert masked.tolist() == [round(ratio * int(k)) for k in n.tolist()]
    assert torch.equal(res.visible.coords, vox.coords[res.voxel_keep])
    assert torch.equal(res.visible.features, vox.features[res.voxel_keep])
    assert res.token_rows is None and res.block_shape == (4, 16, 16)


def test_keep_mode_marks_the_same_voxels_and_keeps_every_row():
    vox = _voxels()
    dropped = RandomVoxelMask(0.8, CELL, keep_masked=False)(vox, torch.Generator().manual_seed(3))
    kept = RandomVoxelMask(0.8, CELL, keep_masked=True)(vox, torch.Generator().manual_seed(3))
    assert torch.equal(kept.visible.coords, vox.coords) and torch.equal(kept.visible.features, vox.features)
    assert kept.voxel_keep.all() and torch.equal(kept.token_rows, ~dropped.voxel_keep)
    assert torch.equal(kept.masked_blocks, dropped.masked_blocks)


def test_deterministic_under_a_seed_and_different_across_seeds():
    vox = _voxels()
    mask = RandomVoxelMask(0.5, CELL)
    a, b = (mask(vox, torch.Generator().manual_seed(7)).token_rows for _ in range(2))
    c = mask(vox, torch.Generator().manual_seed(8)).token_rows
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_masked_map_marks_cells_whose_every_voxel_is_masked():
    # frame 0: cell (0, 0, 0) holds 2 voxels, cell (0, 0, 1) holds 1; ratio 2/3 of 3 voxels masks exactly 2
    coords = torch.tensor([[0, 0, 0, 0], [0, 1, 3, 3], [0, 0, 0, 4]])
    vox = Voxels(torch.zeros(3, 4), coords, (8, 64, 64), 1)
    seen = set()
    for seed in range(12):
        res = RandomVoxelMask(2 / 3, CELL)(vox, torch.Generator().manual_seed(seed))
        rows = res.token_rows.tolist()
        assert sum(rows) == 2
        expected = torch.zeros(1, 4, 16, 16, dtype=torch.bool)
        expected[0, 0, 0, 0] = rows[0] and rows[1]  # both voxels of the first cell masked
        expected[0, 0, 0, 1] = rows[2]
        assert torch.equal(res.masked_blocks, expected), (seed, rows)
        seen.add(tuple(rows))
    assert len(seen) == 3  # every 2-of-3 subset is drawn


def test_random_subset_is_uniform_within_each_frame():
    frame = torch.tensor([0] * 4 + [1] * 6)
    hits = torch.zeros(10)
    for seed in range(400):
        hits += random_subset(frame, 2, 0.5, torch.Generator().manual_seed(seed)).float()
    assert torch.allclose(hits[:4] / 400, torch.full((4,), 0.5), atol=0.1)
    assert torch.allclose(hits[4:] / 400, torch.full((6,), 0.5), atol=0.1)


def test_bad_values_fail_with_one_line():
    with pytest.raises(ValueError, match=r"mask.ratio=1.0: expected a value in \(0, 1\)"):
        RandomVoxelMask(1.0)
    with pytest.raises(ValueError, match="mask.keep_masked=yes: expected true or false"):
        RandomVoxelMask(0.5, keep_masked="yes")
    with pytest.raises(ValueError, match="mask.block_size=.*must divide the input grid"):
        RandomVoxelMask(0.5, [5, 4, 2])(_voxels(), torch.Generator().manual_seed(0))
