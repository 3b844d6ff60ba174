"""Sparse U-Net on the LiDAR encoder (against a dense conv3d reference), point gathering, point head."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from unipad.encoders.lidar_voxelnet import LidarVoxelEncoder, SparseBasicBlock
from unipad.encoders.spunet import SparseUNet, describe_levels, voxelize_with_point_index
from unipad.geometry import VolumeGrid, Voxels
from unipad.heads.segmentation import PointSegHead, gather_to_points
from unipad.sparse.conv import SparseConv3d, SparseInverseConv3d, SubMConv3d

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest: small ops run faster on one thread


def _encoder(channels=(4, 6, 8), stride=(4, 4, 4), blocks=1) -> LidarVoxelEncoder:
    return LidarVoxelEncoder((-4, -4, -2, 4, 4, 2), (2, 2, 2), stride, in_channels=4, channels=channels,
                             out_channels=5, blocks_per_stage=blocks, neck_scales=1, backend="torch")


def _random_voxels(grid: VolumeGrid, batch: int, per_frame: int, gen: torch.Generator) -> Voxels:
    Z, Y, X = grid.shape_zyx
    keys = torch.cat([torch.randperm(Z * Y * X, generator=gen)[:per_frame] + b * Z * Y * X for b in range(batch)])
    keys = keys.sort().values
    coords = torch.stack([keys // (Z * Y * X), keys // (Y * X) % Z, keys // X % Y, keys % X], 1)
    feats = torch.randn(len(keys), 4, generator=gen, dtype=torch.float64)
    return Voxels(feats, coords, (Z, Y, X), batch)


def _randomise_bn(model: nn.Module, gen: torch.Generator) -> None:
    for m in model.modules():
        if isinstance(m, nn.BatchNorm1d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=gen, dtype=torch.float64) * 0.3)
            m.running_var.copy_(torch.rand(m.num_features, generator=gen, dtype=torch.float64) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=gen, dtype=torch.float64) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=gen, dtype=torch.float64) * 0.3)


# ----------------------------------------------------------------------------- dense reference (eval mode)

class Dense:
    """Dense twin of a sparse tensor: features [B, C, Z, Y, X] with an active-site mask [B, 1, Z, Y, X]."""

    def __init__(self, x: torch.Tensor, mask: torch.Tensor):
        self.x, self.mask = x * mask, mask


def _bn(d: Dense, bn: nn.BatchNorm1d) -> Dense:
    s = (1, -1, 1, 1, 1)
    y = (d.x - bn.running_mean.view(s)) / torch.sqrt(bn.running_var.view(s) + bn.eps) * bn.weight.view(s) + bn.bias.view(s)
    return Dense(y, d.mask)


def _subm(d: Dense, conv: SubMConv3d) -> Dense:
    pad = [k // 2 for k in conv.kernel_size]
    return Dense(F.conv3d(d.x, conv.weight.permute(0, 4, 1, 2, 3), conv.bias, padding=pad), d.mask)


def _down(d: Dense, conv: SparseConv3d) -> Dense:
    y = F.conv3d(d.x, conv.weight.permute(0, 4, 1, 2, 3), conv.bias, stride=conv.stride, padding=conv.padding)
    reach = F.conv3d(d.mask, torch.ones(1, 1, *conv.kernel_size, dtype=d.mask.dtype), stride=conv.stride,
                     padding=conv.padding)
    return Dense(y, (reach > 0).to(d.mask.dtype))


def _inverse(d: Dense, conv: SparseInverseConv3d, down: SparseConv3d, target: Dense) -> Dense:
    out = [(i - 1) * s - 2 * p + k for i, s, p, k in zip(d.x.shape[2:], down.stride, down.padding, down.kernel_size)]
    extra = [t - o for t, o in zip(target.x.shape[2:], out)]
    y = F.conv_transpose3d(d.x, conv.weight.permute(4, 0, 1, 2, 3), conv.bias, stride=down.stride,
                           padding=down.padding, output_padding=extra)
    return Dense(y, target.mask)


def _seq(d: Dense, seq: nn.Module, downs: dict, skip: Dense | None = None) -> Dense:
    for m in seq.children():
        if isinstance(m, SubMConv3d):
            d = _subm(d, m)
        elif isinstance(m, SparseConv3d):
            d = _down(d, m)
            downs[m.indice_key] = (m, None)
        elif isinstance(m, SparseInverseConv3d):
            down, before = downs[m.indice_key]
            d = _inverse(d, m, down, before)
        elif isinstance(m, nn.BatchNorm1d):
            d = _bn(d, m)
        elif isinstance(m, nn.ReLU):
            d = Dense(torch.relu(d.x), d.mask)
        elif isinstance(m, SparseBasicBlock):
            h = _seq(d, nn.Sequential(m.conv1, m.bn1, nn.ReLU(), m.conv2, m.bn2), downs)
            d = Dense(torch.relu(h.x + d.x), d.mask)
        else:
            d = _seq(d, m, downs)
    return d


def dense_unet(unet: SparseUNet, voxels: Voxels) -> torch.Tensor:
    """The U-Net in dense conv3d / conv_transpose3d ops, masked to the sparse sites; [B, C, Z, Y, X]."""
    B, (Z, Y, X) = voxels.batch_size, voxels.spatial_shape
    x = torch.zeros(B, voxels.features.shape[1], Z, Y, X, dtype=voxels.features.dtype)
    b, z, y, xx = voxels.coords.unbind(1)
    x[b, :, z, y, xx] = voxels.features
    mask = torch.zeros(B, 1, Z, Y, X, dtype=x.dtype)
    mask[b, :, z, y, xx] = 1.0
    downs: dict = {}
    d = _seq(Dense(x, mask), unet.encoder.stem, downs)
    stages = []
    for level in unet.encoder.levels:
        before = d
        d = _seq(d, level, downs)
        for key, (conv, inp) in list(downs.items()):
            if inp is None:
                downs[key] = (conv, before)  # the inverse conv returns to the strided conv's input sites
        stages.append(d)
    d = stages[-1]
    for i, stage in enumerate(unet.decoder.stages):
        skip = stages[len(stages) - 2 - i]
        up = _seq(d, stage.up, downs)
        cat = Dense(torch.cat([up.x, skip.x], 1), skip.mask)
        d = _seq(_seq(cat, stage.fuse, downs), stage.blocks, downs)
    return d.x


@pytest.mark.parametrize("channels,stride", [((4, 6, 8), (4, 4, 4)), ((4, 6), (2, 2, 1)), ((3, 5, 5, 7), (4, 4, 2))])
def test_unet_matches_dense_reference(channels, stride):
    gen = torch.Generator().manual_seed(0)
    enc = _encoder(channels, stride)
    unet = SparseUNet(enc, decoder_blocks=1).double().eval()
    _randomise_bn(unet, gen)
    voxels = _random_voxels(enc.input_grid, batch=2, per_frame=60, gen=gen)
    out = unet(voxels)
    assert out.shape == (voxels.coords.shape[0], unet.out_channels)
    ref = dense_unet(unet, voxels)
    b, z, y, x = voxels.coords.unbind(1)
    assert torch.allclose(out, ref[b, :, z, y, x], atol=1e-10), (out - ref[b, :, z, y, x]).abs().max()
    assert out.abs().max() > 0.1  # not a trivially zero network


def test_describe_levels_and_stages():
    enc = _encoder((4, 6, 8), (4, 4, 4))
    levels = describe_levels(enc)
    assert [lv.channels for lv in levels] == [4, 6, 8]
    assert [lv.down_key for lv in levels] == [None, "down1", "down2"]
    assert levels[1].down_kernel == (3, 3, 3) and levels[0].subm_key == "subm0"
    # a level that does not downsample (stride 2 on x/y, 1 on z: level 2 halves nothing -> widen SubM)
    enc2 = _encoder((4, 6, 8), (2, 2, 1))
    lv2 = describe_levels(enc2)
    assert [lv.down_key for lv in lv2] == [None, "down1", None] and lv2[2].subm_key == lv2[1].subm_key
    vox = _random_voxels(enc.input_grid, 1, 30, torch.Generator().manual_seed(3))
    vox = Voxels(vox.features.float(), vox.coords, vox.spatial_shape, 1)
    stages = enc.forward_stages(vox)
    assert [s.features.shape[1] for s in stages] == [4, 6, 8]
    assert torch.equal(stages[0].coords, vox.coords)
    with pytest.raises(ValueError, match="input grid"):
        enc.forward_stages(Voxels(vox.features, vox.coords, (4, 4, 4), 1))
    with pytest.raises(ValueError, match="decoder_channels"):
        SparseUNet(enc, decoder_channels=[8])


def test_gradients_reach_encoder_decoder_and_head():
    gen = torch.Generator().manual_seed(4)
    enc = _encoder()
    unet = SparseUNet(enc, decoder_channels=[5, 7])
    head = PointSegHead(unet.out_channels, 16)
    vox = _random_voxels(enc.input_grid, 2, 40, gen)
    vox = Voxels(vox.features.float(), vox.coords, vox.spatial_shape, 2)
    rows = torch.randint(0, vox.coords.shape[0], (100,), generator=gen)
    logits = head(unet(vox), rows)
    assert logits.shape == (100, 16)
    logits.logsumexp(-1).sum().backward()
    for name, p in [*unet.encoder.stem.named_parameters(), *unet.decoder.named_parameters(), *head.named_parameters()]:
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert any(p.grad is None for p in unet.encoder.neck.parameters())  # the neck is not on the U-Net's path


def test_voxelize_with_point_index_clamps_and_maps_every_point():
    grid = VolumeGrid((-2, -2, -1, 2, 2, 1), (1, 1, 0.5))
    pts = torch.tensor([
        [0.2, 0.3, 0.1, 10.0],
        [0.4, 0.1, 0.2, 20.0],   # same voxel as the first
        [-1.5, 1.5, -0.9, 5.0],
        [9.0, 0.5, 0.1, 7.0],    # beyond x1 -> clamped onto the last x voxel
        [-3.0, -7.0, 4.0, 1.0],  # beyond on every axis -> corner voxel
        [0.3, 0.2, 0.1, 3.0],    # frame 1: same place as point 0, other frame
    ])
    batch = torch.tensor([0, 0, 0, 0, 0, 1])
    voxels, rows = voxelize_with_point_index(pts, batch, grid, 2)
    assert rows.shape == (6,) and rows[0] == rows[1] and rows[0] != rows[5]
    zyx = voxels.coords[rows]
    assert zyx[3].tolist() == [0, 2, 2, 3] and zyx[4].tolist() == [0, 3, 0, 0]
    assert torch.allclose(voxels.features[rows[0]], (pts[0] + pts[1]) / 2)
    assert voxels.features[rows[3], 0].item() == pytest.approx(2 - 1e-3)  # clamped coordinate in the features
    # every point's (clamped) position lies in its voxel
    lo = torch.tensor(grid.pc_range[:3]) + voxels.coords[rows][:, [3, 2, 1]] * torch.tensor(grid.voxel_size)
    clamped = torch.maximum(torch.minimum(pts[:, :3], torch.tensor(grid.pc_range[3:]) - 1e-3), torch.tensor(grid.pc_range[:3]))
    assert ((clamped >= lo - 1e-6) & (clamped < lo + torch.tensor(grid.voxel_size))).all()
    assert int(voxels.coords[:, 0].max()) == 1 and voxels.coords.shape[0] == 5


def test_point_head_shares_voxel_logits():
    head = PointSegHead(6, 16, hidden_channels=8).eval()
    feats = torch.randn(4, 6)
    rows = torch.tensor([2, 2, 0, 3])
    out = head(feats, rows)
    assert torch.equal(out[0], out[1]) and torch.allclose(out[2], head.mlp(feats)[0])
    with pytest.raises(ValueError, match="0..3"):
        gather_to_points(feats, torch.tensor([4]))
    with pytest.raises(ValueError, match="dropout"):
        PointSegHead(6, 16, dropout=1.0)
