"""A converted official checkpoint gives the official volume: random official-shaped state dicts converted by
``from_official``, loaded into the project's lift, against the official formulas written out here in float64.

The official code (Nightmare-n/UniPAD, projects/mmdet3d_plugin/): vs0.075 = detectors/uvtr_ssl.py ``UVTRSSL``
(``input_proj``, ``pred_depth``: softmax over the DepthNet's bins) + models/utils/uni3d_voxelpooldepth.py
``Uni3DVoxelPoolDepth`` (``coord_preparing``: frustum ``meshgrid(arange(range_min, range_max, size))`` (u, v, d),
``inverse(lidar2img)``, voxel = ``((p - pc_range[:3]) / voxel_size).int()``, in-grid mask; ``feat_sampling``:
context x depth summed per voxel by ops/voxel_pool (a sum per interval of sorted ranks), per camera, out
[B, X, Y, Z, C]; ``feat_encoding``: cameras summed, ``num_convs=0``). vs0.1 = the same ``UVTRSSL`` with
``SimpleDepth`` + models/utils/uni3d_viewtrans.py ``Uni3DViewTrans``. LiDAR = mmcv ``Voxelization`` (hard,
first-come) + mmdet3d ``HardSimpleVFE``. Every case also checks that the comparison can fail.
"""
from __future__ import annotations

import math
from functools import partial
from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F

from tests.unit.interop.official_keys import depth_net_shapes, make_state, simple_depth_shapes
from tests.unit.interop.test_official_view_transform import official_forward
from unipad.encoders.camera_branch import CameraBranch
from unipad.encoders.lidar_branch import LidarBranch
from unipad.geometry import VolumeGrid, voxelize
from unipad.interop.official import from_official, target_shapes
from unipad.ops.lift import voxel_index
from unipad.types import SensorBatch
from unipad.view_transforms.aspp_depth import ASPPDepthNet
from unipad.view_transforms.common import truncate_below_grid
from unipad.view_transforms.lss import LSSViewTransform
from unipad.view_transforms.uvtr_official import UVTROfficialViewTransform

f64 = torch.float64
C_IN, C_OUT, ASPP_MID = 6, 8, 3
IMG_HW, STRIDE = (32, 48), 8                                 # a 4 x 6 feature map
PC_RANGE, VOXEL = [-4.0, -4.0, -2.0, 4.0, 4.0, 2.0], [1.0, 0.5, 1.0]   # X, Y, Z = 8, 16, 4
FRUSTUM_RANGE, FRUSTUM_SIZE = [0.0, 0.0, 1.0, IMG_HW[1], IMG_HW[0], 6.0], [STRIDE, STRIDE, 0.5]  # 10 bins


def _look(forward: str, position, f=(12.3, 11.7), c=(23.1, 11.6)) -> torch.Tensor:
    """lidar2img [4, 4] of a pinhole camera at ``position`` looking along +x or -y (OpenCV axes), z up."""
    rot = {"+x": [[0, -1, 0], [0, 0, -1], [1, 0, 0]], "-y": [[-1, 0, 0], [0, 0, -1], [0, -1, 0]]}[forward]
    R = torch.tensor(rot, dtype=f64)
    ext = torch.eye(4, dtype=f64)
    ext[:3, :3], ext[:3, 3] = R, -R @ torch.tensor(position, dtype=f64)
    K = torch.eye(4, dtype=f64)
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = *f, *c
    return K @ ext


def rig() -> torch.Tensor:
    """[B=2, N=2, 4, 4]: two cameras; the second frame's rig yawed by 0.4 rad. Positions off the voxel faces, so no
    frustum point sits on a face (where 1-ulp differences of the two unprojections would pick another voxel)."""
    cams = torch.stack([_look("+x", (-3.73, 0.21, 0.37)), _look("-y", (0.43, 3.61, 0.29))])
    a = 0.4
    yaw = torch.eye(4, dtype=f64)
    yaw[:2, :2] = torch.tensor([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]], dtype=f64)
    return torch.stack([cams, cams @ yaw])


def _scaled(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """float64, conv weights scaled so activations stay O(1)."""
    return {k: (v.double() * (0.3 if v.dim() == 4 else 1.0)) if v.is_floating_point() else v for k, v in state.items()}


def _converted(vt: torch.nn.Module, state: dict[str, torch.Tensor]) -> torch.nn.Module:
    parts, report = from_official(state, target_shapes({"view_transform": vt}), "camera")
    assert not report.unused and not report.mismatched and not report.unfilled["view_transform"]
    vt.load_state_dict(parts["view_transform"], strict=True)
    return vt.eval()


def _official_bins(frustum_range, frustum_size) -> torch.Tensor:
    return torch.arange(frustum_range[2], frustum_range[5], frustum_size[2], dtype=f64)


# ------------------------------------------------------------------------------------------- vs0.075 (LSS)

def official_voxelpool_volume(state, feats, lidar2img, pc_range=PC_RANGE, voxel_size=VOXEL,
                              frustum_range=FRUSTUM_RANGE, frustum_size=FRUSTUM_SIZE) -> torch.Tensor:
    """UVTRSSL (input_proj, DepthNet, softmax) + Uni3DVoxelPoolDepth with one sweep, sweep_sum, num_convs=0.
    feats [B, N, C_IN, h, w], lidar2img [B, N, 4, 4] -> volume [B, C, Z, Y, X]."""
    B, N = lidar2img.shape[:2]
    logits, img_feats = official_forward(state, feats.flatten(0, 1))       # [BN, D, h, w], [BN, C, h, w]
    img_depth = logits.softmax(dim=1)
    voxel_shape = [int((pc_range[i + 3] - pc_range[i]) / voxel_size[i]) for i in range(3)]  # (X, Y, Z)
    # coord_preparing
    frustum = torch.stack(torch.meshgrid(
        [torch.arange(frustum_range[i], frustum_range[i + 3], frustum_size[i], dtype=f64) for i in range(3)],
        indexing="ij"), dim=-1)                                              # (W, H, D, 3)
    W, H, D = frustum.shape[:3]
    frustum = torch.cat([frustum, torch.ones_like(frustum[..., :1])], -1).flatten(0, 2)[None, None]  # [1, 1, WHD, 4]
    frustum[..., :2] *= frustum[..., 2:3]
    l2i = lidar2img.view(B, N, 4, 4)                                          # (sweep, cam) flattened: 1 sweep
    pts = torch.matmul(torch.inverse(l2i).unsqueeze(2), frustum.unsqueeze(-1)).squeeze(-1)  # [B, N, WHD, 4]
    coords = ((pts[..., :3] - pts.new_tensor(pc_range[:3])) / pts.new_tensor(voxel_size)).int()
    batch_ix = torch.arange(B, dtype=coords.dtype).view(B, 1, 1, 1).expand(B, N, coords.shape[2], 1)
    coords = torch.cat([batch_ix, coords], -1).view(B, 1, N, W, H, D, 4).permute(0, 1, 2, 5, 4, 3, 6)
    mask = ((coords[..., 1] >= 0) & (coords[..., 1] < voxel_shape[0]) & (coords[..., 2] >= 0)
            & (coords[..., 2] < voxel_shape[1]) & (coords[..., 3] >= 0) & (coords[..., 3] < voxel_shape[2]))
    # feat_sampling
    lifted = img_feats.unsqueeze(-3) * img_depth.unsqueeze(1)               # [BN, C, D, h, w]
    lifted = lifted.view(B, 1, N, lifted.shape[1], -1).permute(2, 0, 1, 4, 3)  # [N, B, 1, Dhw, C]
    coords = coords.reshape(B, 1, N, -1, 4).permute(2, 0, 1, 3, 4)
    mask = mask.reshape(B, 1, N, -1).permute(2, 0, 1, 3)
    volumes = []
    for cur_vox, cur_mask, cur_feat in zip(coords, mask, lifted):
        f, c = cur_feat[cur_mask], cur_vox[cur_mask].long()
        out = f.new_zeros(B, *voxel_shape, f.shape[-1])                    # voxel_pool: sums, [B, X, Y, Z, C]
        out.index_put_((c[:, 0], c[:, 1], c[:, 2], c[:, 3]), f, accumulate=True)
        volumes.append(out)
    volume = torch.stack(volumes, dim=1).permute(0, 1, 5, 4, 3, 2)         # [B, N, C, Z, Y, X]
    return volume.sum(1)                                                     # feat_encoding: sweep_sum, no convs


def lss_official(voxel_rounding: str) -> LSSViewTransform:
    net = partial(ASPPDepthNet, mid_channels=C_OUT, aspp_mid_channels=ASPP_MID, context_from="input_proj")
    bins = (FRUSTUM_RANGE[2], FRUSTUM_RANGE[5], FRUSTUM_SIZE[2])  # [min, max, step] = the official depth axis
    return LSSViewTransform(VolumeGrid(PC_RANGE, VOXEL), C_IN, C_OUT, depth_bins=bins, depth_net=net,
                            frustum_anchor="corner", voxel_rounding=voxel_rounding).double()


def _rel(got: torch.Tensor, want: torch.Tensor) -> tuple[float, float]:
    err = (got - want).abs().max().item()
    return err, err / want.abs().max().item()


def test_converted_depth_net_gives_the_official_voxel_pool_volume():
    """vs0.075: DepthNet + input_proj converted into view_transform=lss_aspp_official (corner frustum,
    voxel_rounding=trunc), the volume [B, C, Z, Y, X] of 2 frames x 2 cameras against the official formula."""
    D = round((FRUSTUM_RANGE[5] - FRUSTUM_RANGE[2]) / FRUSTUM_SIZE[2])
    state = _scaled(make_state(depth_net_shapes(C_IN, C_OUT, depth=D, aspp_mid=ASPP_MID), seed=5))
    feats = torch.randn(2, 2, C_IN, IMG_HW[0] // STRIDE, IMG_HW[1] // STRIDE, dtype=f64,
                        generator=torch.Generator().manual_seed(6))
    l2i = rig()
    want = official_voxelpool_volume({k: v.clone() for k, v in state.items()}, feats, l2i)
    assert want.shape == (2, C_OUT, 4, 16, 8)
    vt = _converted(lss_official("trunc"), state)
    assert torch.equal(vt.bins.double(), _official_bins(FRUSTUM_RANGE, FRUSTUM_SIZE))  # arange(1, 6, 0.5)
    with torch.no_grad():
        got = vt([feats], l2i, IMG_HW).volume
    err, rel = _rel(got, want)
    assert rel < 1e-12, (err, rel)
    # the official truncation is what makes them agree: the floor index drops the frustum points less than a voxel
    # below the grid's lower bounds, which the official code keeps (here 49 of the 500 in-grid points, most at z < -2)
    with torch.no_grad():
        floor = _converted(lss_official("floor"), state)([feats], l2i, IMG_HW).volume
    assert _rel(floor, want)[1] > 1e-3
    assert torch.equal(floor[:, :, 1:, 1:, 1:], got[:, :, 1:, 1:, 1:])  # only the first slice of some axis differs


def test_voxel_rounding_trunc_is_the_official_integer_cast():
    """truncate_below_grid + the floor index = ``.int()`` of (p - min) / size, at and around every lower face."""
    grid = VolumeGrid(PC_RANGE, VOXEL)
    vt = lss_official("trunc")
    t = torch.tensor([-1.5, -1.0, -0.999, -0.5, -1e-9, 0.0, 0.5, 7.999, 8.0, 8.5], dtype=f64)
    pts = torch.stack(torch.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    pts = pts * pts.new_tensor(VOXEL) + pts.new_tensor(PC_RANGE[:3])
    got = voxel_index(truncate_below_grid(pts, grid)[None], grid)[0]
    c = ((pts - pts.new_tensor(PC_RANGE[:3])) / pts.new_tensor(VOXEL)).int().long()  # the official cast
    X, Y, Z = grid.shape_xyz
    inside = (c >= 0).all(-1) & (c[:, 0] < X) & (c[:, 1] < Y) & (c[:, 2] < Z)
    want = torch.where(inside, (c[:, 2] * Y + c[:, 1]) * X + c[:, 0], torch.full_like(c[:, 0], -1))
    assert torch.equal(got, want) and (want >= 0).sum() > (voxel_index(pts[None], grid)[0] >= 0).sum()
    with pytest.raises(ValueError, match=r"^voxel_rounding='round': expected one of \('floor', 'trunc'\)$"):
        LSSViewTransform(grid, 4, 2, voxel_rounding="round")
    assert vt.voxel_rounding == "trunc"


# ------------------------------------------------------------------------------------------- vs0.1 (UVTR)

def official_uvtr_volume(state, levels, lidar2img, img_hw, pc_range, voxel_size, frustum_range, frustum_size,
                         geometry: str = "official") -> torch.Tensor:
    """UVTRSSL (input_proj on every level, SimpleDepth, softmax) + Uni3DViewTrans (one sweep, sweep_sum, no convs).
    levels: [B, N, C_IN, h_l, w_l] each -> [B, C, Z, Y, X]. "official" is Uni3DViewTrans as written (img_hw: its
    img_shape, the padded size); ``geometry="unipad"`` swaps in the project's sampling geometry (uvtr_official.py
    ``sampling_geometry=project``: voxel centres, align_corners=False with border padding, bin k at min + k * step,
    z > 0.1 m, u in [0, W))."""
    B, N = lidar2img.shape[:2]
    proj = [F.conv2d(f.flatten(0, 1), state["input_proj.weight"], state["input_proj.bias"]) for f in levels]
    depth = [F.conv2d(p, state["depth_net.weight"], state["depth_net.bias"]).softmax(dim=1) for p in proj]
    D = depth[0].shape[1]
    axes = [torch.arange(pc_range[i], pc_range[i + 3], voxel_size[i], dtype=f64) for i in range(3)]
    if geometry == "unipad":
        axes = [a + s / 2 for a, s in zip(axes, voxel_size)]
    ref = torch.stack(torch.meshgrid(axes, indexing="ij"), -1)               # (X, Y, Z, 3)
    shape = ref.shape[:3]
    ref = torch.cat([ref, torch.ones_like(ref[..., :1])], -1).flatten(0, 2)  # [M, 4]
    cam = torch.matmul(lidar2img.view(B, N, 1, 4, 4), ref[:, :, None]).squeeze(-1)  # [B, N, M, 4]
    z = cam[..., 2:3]
    uv = cam[..., :2] / torch.maximum(z, torch.full_like(z, 1e-5))
    H, W = img_hw
    uvn = torch.stack([uv[..., 0] / W, uv[..., 1] / H], -1) * 2 - 1
    if geometry == "official":
        dn = (z - frustum_range[2]) / (frustum_range[5] - frustum_range[2]) * 2 - 1
        mask = (z > 1e-5) & (uvn.abs() < 1.0).all(-1, keepdim=True) & (dn.abs() < 1.0)
        corners, pad = True, "zeros"
    else:
        k = (z - frustum_range[2]) / frustum_size[2]
        dn = (2 * k + 1) / D - 1
        mask = (z > 0.1) & (uvn >= -1.0).all(-1, keepdim=True) & (uvn < 1.0).all(-1, keepdim=True) \
            & (k >= 0) & (k <= D - 1)
        corners, pad = False, "border"
    grid3 = torch.cat([uvn, dn], -1).flatten(0, 1)                          # [BN, M, 3]
    total = 0
    for p, d in zip(proj, depth):
        f = F.grid_sample(p, grid3[:, :, None, :2], align_corners=corners, padding_mode=pad).squeeze(-1)  # [BN, C, M]
        w = F.grid_sample(d[:, None], grid3[:, None, :, None], align_corners=corners, padding_mode=pad)
        total = total + f * w.view(B * N, 1, -1)
    total = total.view(B, N, -1, total.shape[-1]) * mask.view(B, N, 1, -1)
    return total.sum(1).view(B, -1, *shape).permute(0, 1, 4, 3, 2)          # [B, C, Z, Y, X]


UVTR_CASE = ([-4.0, -4.0, -2.0, 4.0, 4.0, 2.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 48, 32, 8.0], [8, 8, 1.0])


def _uvtr_case():
    """(state, levels, pc, vs, fr, fs): official-shaped input_proj + SimpleDepth (8 bins over [0, 8] m), two FPN
    levels [2, 2, C_IN, h, w] at strides 8 and 16 of a 32 x 48 image, an 8 x 8 x 4 grid."""
    pc, vs, fr, fs = UVTR_CASE
    D = round((fr[5] - fr[2]) / fs[2])
    state = _scaled(make_state(simple_depth_shapes(C_IN, C_OUT, depth=D), seed=7))
    g = torch.Generator().manual_seed(8)
    levels = [torch.randn(2, 2, C_IN, h, w, dtype=f64, generator=g) for h, w in ((4, 6), (2, 3))]
    return state, levels, pc, vs, fr, fs


def uvtr_official(state, geometry: str) -> UVTROfficialViewTransform:
    pc, vs, fr, fs = UVTR_CASE
    vt = UVTROfficialViewTransform(VolumeGrid(pc, vs), C_IN, C_OUT, levels=None, depth_bins=(fr[2], fr[5], fs[2]),
                                   sampling_geometry=geometry)
    return _converted(vt.double(), state)


def test_converted_simple_depth_gives_the_official_uvtr_volume():
    """vs0.1: input_proj + SimpleDepth converted into view_transform=uvtr_official, two FPN levels, 2 x 2 cameras.
    ``sampling_geometry=official`` (experiment=paper_abl_*): exact against Uni3DViewTrans as written (min corners,
    align_corners=True, [min, max] spread over the D bins); ``project`` (the default): exact against the same
    structure with the project's geometry, and another volume than the official one (measured)."""
    state, levels, pc, vs, fr, fs = _uvtr_case()
    l2i = rig()
    official = official_uvtr_volume(state, levels, l2i, IMG_HW, pc, vs, fr, fs, geometry="official")
    project = official_uvtr_volume(state, levels, l2i, IMG_HW, pc, vs, fr, fs, geometry="unipad")
    with torch.no_grad():
        out = uvtr_official(state, "official")(levels, l2i, IMG_HW)
        got_project = uvtr_official(state, "project")(levels, l2i, IMG_HW).volume
    assert out.volume.shape == official.shape == (2, C_OUT, 4, 8, 8)
    assert (official != 0).sum() > 3000  # seen by some camera: 3872 of the 2 x 8 x 256 entries
    err, rel = _rel(out.volume, official)
    assert rel < 1e-12, (err, rel)
    err, rel = _rel(got_project, project)
    assert rel < 1e-12, (err, rel)
    assert _rel(got_project, official)[1] > 1e-2 and _rel(out.volume, project)[1] > 1e-2  # the geometries differ
    with torch.no_grad():  # float32, as the official model runs: rounding only
        f32 = uvtr_official(state, "official").float()([lv.float() for lv in levels], l2i.float(), IMG_HW).volume
    assert _rel(f32.double(), official)[1] < 1e-5
    # the depth each bin is read at: [0, 8] m over 8 bins (official), k m (project)
    assert torch.allclose(out.depth_bins, torch.linspace(0.0, 8.0, 8, dtype=f64), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match=r"^sampling_geometry='centre': expected one of \('project', 'official'\)$"):
        UVTROfficialViewTransform(VolumeGrid(pc, vs), C_IN, C_OUT, sampling_geometry="centre")


class _GivenLevels(torch.nn.Module):  # a backbone returning fixed levels [BN, C, h, w]; keeps its input's size
    def __init__(self, levels):
        super().__init__()
        self.levels = levels

    def forward(self, images, visible=None):
        self.seen_hw = tuple(images.shape[-2:])
        return [lv.flatten(0, 1) for lv in self.levels]


def test_official_uvtr_normalises_by_the_padded_image_size():
    """The official ``img_shape`` is the padded shape (datasets/pipelines/transform_3d.py ``PadMultiViewImage``:
    ``results["img_shape"] = [img.shape for img in padded_img]``; the unpadded one is ``pad_before_shape``), and
    the camera branch gives the view transform the padded size: 30 x 44 px images padded to 32 x 48 give the
    official volume at img_shape 32 x 48, not at 30 x 44."""
    state, levels, pc, vs, fr, fs = _uvtr_case()
    l2i = rig()
    vt = uvtr_official(state, "official")
    branch = CameraBranch(VolumeGrid(pc, vs), _GivenLevels(levels), torch.nn.Identity(), vt, pad_divisor=16)
    batch = SensorBatch(points=torch.zeros(0, 3), points_batch=torch.zeros(0, dtype=torch.long),
                        images=torch.rand(2, 2, 3, 30, 44), lidar2img=l2i)
    with torch.no_grad():
        got = branch.eval()(batch).volume.features
    assert branch.backbone.seen_hw == IMG_HW
    padded = official_uvtr_volume(state, levels, l2i, IMG_HW, pc, vs, fr, fs, geometry="official")
    err, rel = _rel(got, padded)
    assert rel < 1e-12, (err, rel)
    unpadded = official_uvtr_volume(state, levels, l2i, (30, 44), pc, vs, fr, fs, geometry="official")
    assert _rel(got, unpadded)[1] > 1e-2


# ------------------------------------------------------------------------------------------- LiDAR

def mmcv_hard_voxelize(points, lo, size, grid_xyz, max_points, max_voxels):
    """mmcv Voxelization (hard, deterministic) on one frame [P, F]: a point's voxel is floor((p - min) / size),
    outside the grid dropped; voxels numbered in order of their first point, a new voxel past max_voxels dropped
    (its points too), at most max_points points per voxel (the first ones). -> (voxels [V, T, F], coors [V, 3]
    (z, y, x), num_points [V])."""
    slots: dict[tuple, int] = {}
    voxels, coors, num = [], [], []
    for p in points:
        c = [math.floor((p[j].item() - lo[j]) / size[j]) for j in range(3)]
        if any(c[j] < 0 or c[j] >= grid_xyz[j] for j in range(3)):
            continue
        key = (c[2], c[1], c[0])
        if key not in slots:
            if len(slots) >= max_voxels:
                continue
            slots[key] = len(slots)
            voxels.append(torch.zeros(max_points, points.shape[1], dtype=points.dtype))
            coors.append(key)
            num.append(0)
        i = slots[key]
        if num[i] < max_points:
            voxels[i][num[i]] = p
            num[i] += 1
    return torch.stack(voxels), torch.tensor(coors), torch.tensor(num)


class _Capture(torch.nn.Module):  # stands in for the sparse encoder: keeps the voxels it is given
    out_channels = 1

    def __init__(self, grid: VolumeGrid):
        super().__init__()
        self.shape_zyx = grid.shape_zyx

    def forward(self, voxels):
        self.seen = voxels
        return torch.zeros(voxels.batch_size, 1, *self.shape_zyx, dtype=voxels.features.dtype)


@pytest.mark.parametrize("caps", [(3, (7, 11)), (10, (120000, 160000))])
def test_lidar_branch_voxels_are_the_mmcv_hard_voxels_with_the_mean_vfe(caps):
    """Two shuffled frames of 5-column points, dense enough that voxels overflow ``max_points``, some outside the
    range; tiny caps that bind (3 points, 7 / 11 voxels for training / evaluation) and the official 10 / 120k / 160k.
    The branch's voxels (its caps per mode) = per frame, mmcv's hard voxels with HardSimpleVFE(num_features=5)."""
    max_points, max_voxels = caps
    unified = VolumeGrid([-2.0, -2.0, -1.0, 2.0, 2.0, 1.0], [1.0, 1.0, 1.0])
    branch = LidarBranch(unified, _Capture(unified), [2, 2, 2], point_features=5, max_points_per_voxel=max_points,
                         max_voxels=list(max_voxels)).double()
    g = torch.Generator().manual_seed(9)
    frames = []
    for n in (300, 200):
        xyz = torch.randn(n, 3, dtype=f64, generator=g) * torch.tensor([0.9, 0.9, 0.5], dtype=f64)
        xyz[:30] = 0.2 + 0.05 * torch.rand(30, 3, dtype=f64, generator=g)  # 30 points in one voxel
        xyz = xyz[torch.randperm(n, generator=g)]                         # the official PointShuffle
        frames.append(torch.cat([xyz, torch.rand(n, 2, dtype=f64, generator=g)], 1))
    points = torch.cat(frames + [torch.zeros(0, 5, dtype=f64)])
    batch = SimpleNamespace(points=torch.cat([points, torch.ones(len(points), 1, dtype=f64)], 1),  # a 6th column
                            points_batch=torch.cat([torch.full((len(f),), b) for b, f in enumerate(frames)]),
                            batch_size=len(frames))
    grid = branch.input_grid
    for training in (True, False):
        branch.train(training)
        branch(batch)
        seen = branch.encoder.seen
        cap = max_voxels[0 if training else 1]
        want_feats, want_coords = [], []
        for b, f in enumerate(frames):
            vox, coors, num = mmcv_hard_voxelize(f, grid.pc_range[:3], grid.voxel_size, grid.shape_xyz,
                                                 max_points, cap)
            want_feats.append(vox[:, :, :5].sum(1) / num[:, None].to(f64))  # HardSimpleVFE
            want_coords.append(torch.cat([torch.full((len(coors), 1), b), coors], 1))
            assert int(num.max()) == max_points and (len(coors) == cap) == (max_points == 3)  # which caps bind
        want_feats, want_coords = torch.cat(want_feats), torch.cat(want_coords)
        order = torch.sort(((want_coords[:, 0] * 100 + want_coords[:, 1]) * 100 + want_coords[:, 2]) * 100
                           + want_coords[:, 3]).indices               # ours are sorted by (b, z, y, x)
        assert torch.equal(seen.coords, want_coords[order])
        # (torch.testing.assert_close's first call imports torch.distributed: seconds; a plain bound instead)
        assert (seen.features - want_feats[order]).abs().max().item() < 1e-14
    # and it can fail: without the caps the voxels (or their means) differ
    plain = voxelize(batch.points[:, :5], batch.points_batch, grid, 2)
    assert len(plain.coords) > len(want_coords) or not torch.allclose(plain.features, want_feats[order])
