"""The synthetic world as referee: exact depth -> one-hot depth distributions must lift onto surfaces."""

import pytest
import torch
import torch.nn.functional as F

from unipad.geometry import VolumeGrid
from unipad.losses.depth import downsample_depth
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


def test_paper_lifting_splats_each_stage4_cell_into_the_voxel_of_its_surface_point(frame):
    """The configured paper lifting (view_transform=lss_aspp on stride-32 cells, bins [1, 60) step 0.5):
    a one-hot depth at a cell's true depth splats that cell's context into the voxel holding the surface
    point its centre ray hits."""
    from hydra.utils import instantiate

    from tests.conftest import compose_config

    cfg = compose_config(["modality=camera", "fpn=stage4", "view_transform=lss_aspp", "encoder=convnext_nano"])
    assert list(cfg.view_transform.depth_bins) == [1.0, 60.0, 0.5] and cfg.fpn.num_outs == 1
    grid = instantiate(cfg.grid)
    Hp, Wp = 96, 192  # padded to a multiple of 32 (as the camera branch does): 3 x 6 cells of 32 px per view
    h, w = Hp // 32, Wp // 32
    cells = 6 * h * w
    cfg.view_transform.in_channels = 1
    cfg.view_transform.out_channels = cells  # context = one-hot cell id, to follow every cell separately
    vt = instantiate(cfg.view_transform).double()
    D = vt.bins.numel()
    l2i = frame["lidar2img"][None].double()
    # true z-depth at each cell centre (16 + 32 j, 16 + 32 i): the pixel there (centre +0.5 px; exact depth
    # maps); the padded columns beyond the image have no depth
    depth = F.pad(frame["depth_maps"].double(), (0, Wp - W, 0, Hp - H))
    rows, cols = torch.arange(h) * 32 + 16, torch.arange(w) * 32 + 16
    gt = depth[:, rows][:, :, cols]  # [6, h, w]
    k = torch.round((gt - 1.0) / 0.5).long()
    ok = (gt > 0) & (k >= 0) & (k < D)
    logits = torch.full((1, 6, D, h, w), float("-inf"), dtype=torch.float64)
    logits.scatter_(2, k.clamp(0, D - 1)[None, :, None], 0.0)
    ctx = torch.eye(cells, dtype=torch.float64).reshape(cells, 6, h, w).permute(1, 0, 2, 3)[None] * ok[None, :, None]
    vol = vt.lift_splat(logits, ctx, l2i, (Hp, Wp))[0]  # [cells, Z, Y, X]

    # the surface point of each cell: its centre pixel's ray at the exact depth, back to the LiDAR frame
    u = (cols.double() + 0.5).view(1, w).expand(6, h, w)
    v = (rows.double() + 0.5).view(h, 1).expand(6, h, w)
    homo = torch.stack([u * gt, v * gt, gt, torch.ones_like(gt)], -1).reshape(6, -1, 4)
    surf = (homo @ torch.linalg.inv(l2i[0]).transpose(-1, -2))[..., :3]  # [6, h * w, 3]
    zyx, inside = grid.voxel_coords(surf)
    flat = vol.reshape(cells, -1)
    has = ok.reshape(-1) & inside.reshape(-1) & (flat.sum(1) > 0.5)
    assert has.sum() >= 0.5 * ok.sum()  # most cells with a depth land inside the grid
    Z, Y, X = grid.shape_zyx
    hit = torch.stack([flat.argmax(1) // (Y * X), flat.argmax(1) // X % Y, flat.argmax(1) % X], -1)  # [cells, 3]
    true = zyx.reshape(-1, 3)
    same = (hit == true).all(-1)[has]
    off = (hit - true).abs().amax(-1)[has]
    assert torch.allclose(flat.sum(1)[has], torch.ones(int(has.sum()), dtype=torch.float64))  # one point per cell
    # measured 0.88 (0.12 with the frustum half a cell off); misses come from the bin rounding (<= 0.25 m)
    assert same.double().mean() > 0.8 and off.max() <= 1
