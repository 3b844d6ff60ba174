"""ALSO's query points and labels, voxel offsets, the MAE targets and the balanced BCE on hand-made cases."""
import math

import pytest
import torch

from unipad.geometry import VolumeGrid
from unipad.pretext.mae import balanced_bce, masked_voxel_targets
from unipad.pretext.occupancy import ray_queries, voxel_offsets
from unipad.types import VoxelVolume

GRID = VolumeGrid([-16, -16, -4, 16, 16, 4], [2, 2, 2])


def _points(xyz, intensity=51.0):
    xyz = torch.tensor(xyz, dtype=torch.float32)
    return torch.cat([xyz, torch.full((len(xyz), 1), intensity)], 1)


def test_queries_behind_before_and_in_front_of_the_returns():
    # 6 returns in one frame, 6 queries: query k behind (occupied), just before, anywhere in front for k mod 3
    pts = _points([[10, 0, 0], [0, 8, 1], [-6, -6, 0], [5, 5, -1], [0, -12, 2], [3, -3, 0]])
    q = ray_queries(pts, torch.zeros(6, dtype=torch.long), 1, 6, 0.5, torch.Generator().manual_seed(0), GRID)
    assert q.occupied[0].tolist() == [True, False, False, True, False, False]
    assert q.valid.all()
    dirs = pts[:, :3] / pts[:, :3].norm(dim=1, keepdim=True)  # no two returns share a ray
    used = []
    for k in range(6):
        p = q.points[0, k]
        # every query is on the ray from the origin to one return
        i = int((dirs @ (p / p.norm())).argmax())
        r = pts[i, :3]
        assert torch.linalg.cross(p, r).norm() < 1e-4 and torch.dot(p, r) > 0
        used.append(i)
        t = p.norm() - r.norm()  # signed distance beyond the return along the ray
        if k % 3 == 0:
            assert 0 <= t <= 0.5 + 1e-5 and q.intensity[0, k].item() == pytest.approx(0.2)
        elif k % 3 == 1:
            assert -0.5 - 1e-5 <= t <= 0 and q.intensity[0, k].item() == pytest.approx(0.2)
        else:
            assert t <= 0 and q.intensity[0, k].item() == -1.0
    assert sorted(used) == list(range(6))  # the 6 returns are used once each


def test_query_padding_range_and_box():
    # frame 0: one usable return, one too close, one outside the box; frame 1: a return whose "behind" point
    # leaves the box (z = 3.9 + up to 0.5 along +z)
    pts = _points([[10, 0, 0], [0.5, 0, 0], [30, 0, 0], [0, 0, 3.9]])
    batch = torch.tensor([0, 0, 0, 1])
    q = ray_queries(pts, batch, 2, 3, 0.5, torch.Generator().manual_seed(1), GRID)
    assert q.valid[0].tolist() == [True, False, False]  # only the first slot has a return (the others: padding)
    assert torch.allclose(torch.linalg.cross(q.points[0, 0], torch.tensor([1.0, 0, 0])), torch.zeros(3), atol=1e-5)
    behind = q.points[1, 0]
    assert q.valid[1, 0].item() == bool(behind[2] < 4.0)


def test_bad_query_settings_are_refused():
    pts, b = _points([[10, 0, 0]]), torch.zeros(1, dtype=torch.long)
    with pytest.raises(ValueError, match="queries_per_frame=2"):
        ray_queries(pts, b, 1, 2, 0.1, torch.Generator())
    with pytest.raises(ValueError, match="delta=0"):
        ray_queries(pts, b, 1, 3, 0.0, torch.Generator())


def test_voxel_offsets():
    # voxel x in [0, 2) has its centre at 1: x = 1 -> 0, x = 1.5 -> 0.25, x = 0.1 -> -0.45; z = 2.5 in [2, 4) -> -0.25
    xyz = torch.tensor([[1.0, 1.0, 1.0], [1.5, 1.0, 1.0], [0.1, -1.0, 2.5]])
    assert torch.allclose(voxel_offsets(GRID, xyz),
                          torch.tensor([[0.0, 0, 0], [0.25, 0, 0], [-0.45, 0, -0.25]]), atol=1e-6)


def test_masked_voxel_targets_in_voxel_units():
    grid = VolumeGrid([0, 0, 0, 4, 2, 2], [2, 2, 2])  # X = 2, Y = 1, Z = 1
    vol = VoxelVolume(torch.zeros(2, 1, 1, 1, 2), grid)
    masked = torch.tensor([[[[False, True]]], [[[True, False]]]])
    # frame 0: two points in the masked voxel x in [2, 4), one in the visible one; frame 1: one in the visible voxel
    pts = _points([[3, 1, 1], [2.5, 0.5, 1.5], [1, 1, 1], [3, 1, 1]])
    b = torch.tensor([0, 0, 0, 1])
    coords, tgt, tmask, occ = masked_voxel_targets(pts, b, masked, vol, 8, torch.Generator().manual_seed(0))
    assert coords.tolist() == [[0, 0, 0, 1]]  # frame 1's masked voxel holds no point
    assert tmask.tolist() == [[True, True]]
    got = sorted(map(tuple, tgt[0].tolist()))
    assert got == [pytest.approx((-0.25, -0.25, 0.25)), pytest.approx((0.0, 0.0, 0.0))]
    assert occ.flatten().tolist() == [True, True, False, True]
    # a cap of one point keeps one of the two
    _, tgt1, tmask1, _ = masked_voxel_targets(pts, b, masked, vol, 1, torch.Generator().manual_seed(0))
    assert tmask1.shape == (1, 1) and tuple(tgt1[0, 0].tolist()) in [tuple(t) for t in tgt[0].tolist()]


def test_balanced_bce():
    logits = torch.tensor([0.0, 0.0, 0.0, math.log(3.0)])
    labels = torch.tensor([True, False, False, False])
    # positives: -log 0.5; negatives: (2 * log 2 + log 4) / 3 = 4/3 log 2
    assert balanced_bce(logits, labels).item() == pytest.approx((math.log(2) + 4 / 3 * math.log(2)) / 2)
