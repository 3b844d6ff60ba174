"""Block-wise point mask."""
from __future__ import annotations

import pytest
import torch

from unipad.geometry import VolumeGrid, points_in_voxel_mask, voxelize
from unipad.masking.point_blocks import BlockPointMask

GRID = VolumeGrid([-8, -8, -2, 8, 8, 2], [0.25, 0.25, 0.5])  # input grid 64 x 64 x 8 (X, Y, Z)
BLOCK = [4, 4, 2]  # x, y, z -> block grid 16 x 16 x 4


def make_points(seed: int, counts=(3000, 500, 7)):
    g = torch.Generator().manual_seed(seed)
    pts, batch = [], []
    for b, n in enumerate(counts):
        xyz = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([16.0, 16.0, 4.0]) * (0.3 + 0.7 * b / 2)
        pts.append(torch.cat([xyz, torch.rand(n, 2, generator=g)], 1))
        batch.append(torch.full((n,), b))
    return torch.cat(pts), torch.cat(batch)


def nonempty_blocks(coords, block_zyx, shape_b):
    blk = torch.cat([coords[:, :1], coords[:, 1:] // torch.tensor(block_zyx)], 1)
    occ = torch.zeros(shape_b, dtype=torch.bool)
    occ[blk[:, 0], blk[:, 1], blk[:, 2], blk[:, 3]] = True
    return occ


@pytest.mark.parametrize("ratio", [0.8, 0.5, 0.3])
def test_ratio_per_frame_and_no_visible_voxel_in_masked_blocks(ratio):
    pts, batch = make_points(0)
    vox = voxelize(pts, batch, GRID, batch_size=4)  # frame 3 has no points at all
    res = BlockPointMask(ratio, BLOCK)(vox, torch.Generator().manual_seed(1))
    assert res.block_shape == (4, 16, 16) and res.masked_blocks.shape == (4, 4, 16, 16)
    occ = nonempty_blocks(vox.coords, (2, 4, 4), res.masked_blocks.shape)
    n_nonempty = occ.flatten(1).sum(1)
    assert n_nonempty[0] > 50 and n_nonempty[3] == 0
    for b in range(4):
        assert int(res.masked_blocks[b].sum()) == round(ratio * int(n_nonempty[b]))
    assert not (res.masked_blocks & ~occ).any()  # only non-empty blocks are masked
    vis = res.visible.coords
    assert not res.masked_blocks[vis[:, 0], vis[:, 1] // 2, vis[:, 2] // 4, vis[:, 3] // 4].any()
    # every dropped voxel was in a masked block; visible = kept rows, in order
    dropped = vox.coords[~res.voxel_keep]
    assert res.masked_blocks[dropped[:, 0], dropped[:, 1] // 2, dropped[:, 2] // 4, dropped[:, 3] // 4].all()
    assert torch.equal(res.visible.features, vox.features[res.voxel_keep])
    assert res.visible.spatial_shape == vox.spatial_shape and res.visible.batch_size == 4


def test_deterministic_given_generator_and_varies_with_seed():
    vox = voxelize(*make_points(2), GRID, batch_size=3)
    mask = BlockPointMask(0.8, BLOCK)
    a = mask(vox, torch.Generator().manual_seed(7))
    b = mask(vox, torch.Generator().manual_seed(7))
    c = mask(vox, torch.Generator().manual_seed(8))
    assert torch.equal(a.masked_blocks, b.masked_blocks) and torch.equal(a.visible.coords, b.visible.coords)
    assert not torch.equal(a.masked_blocks, c.masked_blocks)


def test_points_in_voxel_mask():
    pts, batch = make_points(3)
    vox = voxelize(pts, batch, GRID, batch_size=3)
    res = BlockPointMask(0.5, BLOCK)(vox, torch.Generator().manual_seed(0))
    block_grid = GRID.coarsened(BLOCK)
    inside_pts = torch.cat([pts, torch.tensor([[100.0, 0, 0, 0, 0]])])
    inside_batch = torch.cat([batch, torch.tensor([0])])
    flags = points_in_voxel_mask(inside_pts, inside_batch, res.masked_blocks, block_grid)
    assert flags.shape == (len(pts) + 1,) and not flags[-1]  # outside the grid -> False
    # a point is flagged iff its voxel was dropped by the mask
    zyx, inside = GRID.voxel_coords(pts[:, :3])

    def key(b, c):
        return ((b * 8 + c[:, 0]) * 64 + c[:, 1]) * 64 + c[:, 2]

    dropped = set(key(vox.coords[:, 0], vox.coords[:, 1:])[~res.voxel_keep].tolist())
    expect = torch.tensor([int(k) in dropped for k in key(batch, zyx).tolist()]) & inside
    assert torch.equal(flags[:-1], expect) and flags.any()
    with pytest.raises(ValueError, match="grid: shape"):
        points_in_voxel_mask(pts, batch, res.masked_blocks, GRID)


def test_bad_arguments():
    with pytest.raises(ValueError, match=r"mask.ratio=1.0: expected a value in \(0, 1\)"):
        BlockPointMask(1.0)
    with pytest.raises(ValueError, match="mask.ratio=0.0"):
        BlockPointMask(0.0)
    vox = voxelize(*make_points(4), GRID, batch_size=3)
    with pytest.raises(ValueError, match="block_size"):
        BlockPointMask(0.5, [3, 4, 2])(vox, torch.Generator())
