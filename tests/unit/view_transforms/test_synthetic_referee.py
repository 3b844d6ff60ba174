"""The synthetic world as referee: exact depth -> one-hot depth distributions must lift onto surfaces."""

import pytest
import torch
import torch.nn.functional as F

from unipad.geometry import VolumeGrid
from unipad.view_transforms.bevdepth import downsample_depth
from unipad.view_transforms.lss import LSSViewTransform
from unipad.view_transforms.uvtr import UVTRViewTransform

H, W, STRIDE = 96, 176, 4


@pytest.fixture(scope="module")
def frame():
    from unipad.data.synthetic.dataset import SyntheticDataset
    from unipad.data.synthetic.world import SyntheticWorld

    world = SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=1024, n_objects=60)
    return SyntheticDataset(world, 0, [0], 1)[0]


def _occupancy(frame, grid):
    zyx, inside = grid.voxel_coords(frame["points"][:, :3].double())
    occ = torch.zeros(grid.shape_zyx, dtype=torch.bool)
    occ[tuple(zyx[inside].T)] = True
    near = F.max_pool3d(occ[None, None].double(), 3, 1, 1)[0, 0].bool()  # within one voxel of a LiDAR hit
    return occ, near


def _gt_bins(frame, lo, step, D):
    gt = downsample_depth(frame["depth_maps"][None].double(), (H // STRIDE, W // STRIDE))  # [1, 6, h, w]
    k = torch.round((gt - lo) / step).long()
    ok = (gt > 0) & (k >= 0) & (k < D)
    return k.clamp(0, D - 1), ok


def test_lss_lifts_exact_depth_onto_lidar_surfaces(frame):
    grid = VolumeGrid([-32, -32, -3, 32, 32, 3], [1.0, 1.0, 1.5])
    occ, near = _occupancy(frame, grid)
    vt = LSSViewTransform(grid, 1, 1, depth_bins=[1.0, 60.0, 0.5]).double()
    D = vt.bins.numel()
    k, ok = _gt_bins(frame, 1.0, 0.5, D)
    logits = torch.full((1, 6, D, *k.shape[-2:]), float("-inf"), dtype=torch.float64).scatter_(2, k[:, :, None], 0.0)
    vol = vt.lift_splat(logits, ok[:, :, None].double(), frame["lidar2img"][None].double(), (H, W))[0, 0]
    assert vol.sum() > 0.5 * ok.sum()  # most pixels with depth land inside the grid
    baseline = occ.double().mean()
    assert vol[occ].sum() / vol.sum() > max(0.7, 5 * baseline)  # measured 0.90 (baseline 0.07)
    assert vol[near].sum() / vol.sum() > 0.95  # measured 0.995


def test_uvtr_weights_voxels_at_the_exact_depth(frame):
    grid = VolumeGrid([-32, -32, -3, 32, 32, 3], [1.0, 1.0, 1.5])
    occ, near = _occupancy(frame, grid)
    vt = UVTRViewTransform(grid, 1, 1, levels=[0], depth_bins=[1.0, 60.0, 1.0]).double()
    D = vt.bins.numel()
    k, ok = _gt_bins(frame, 1.0, 1.0, D)
    logits = F.one_hot(k, D).permute(0, 1, 4, 2, 3).double().reshape(6, D, *k.shape[-2:]) * 80.0

    class FixedDepth(torch.nn.Module):
        def forward(self, x):
            return logits

    vt.depth_net = FixedDepth()
    vol = vt([ok[:, :, None].double()], frame["lidar2img"][None].double(), (H, W)).volume[0, 0]
    assert vol.sum() > 0
    assert vol[occ].sum() / vol.sum() > max(0.5, 5 * occ.double().mean())  # measured 0.65 (baseline 0.07)
    assert vol[near].sum() / vol.sum() > 0.9  # measured 0.96
