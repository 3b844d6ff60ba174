"""SpUNet-v1m1 (unipad.encoders.spunet_v1m1) against Pointcept's ``SpUNetBase``
(pointcept/models/sparse_unet/spconv_unet_v1m1_base.py): layout, counts, pooling neck, hand-off."""
from __future__ import annotations

import pytest
import torch
from torch import nn

from unipad.artifacts.export import export_pretrained
from unipad.artifacts.handoff import load_pretrained
from unipad.encoders.spunet import SparseUNet
from unipad.encoders.spunet_v1m1 import SpUNetV1m1Encoder, SpUNetV1m1UNet
from unipad.geometry import Voxels

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest: small ops run faster on one thread


def _pointcept_param_count(in_channels: int, base: int, channels, layers) -> int:
    """Parameters of Pointcept's SpUNetBase without its ``final`` conv, counted from its __init__ loops
    (no conv biases; BN = 2 per channel; a BasicBlock with C_in != C_out has a 1^3 SubM + BN shortcut)."""
    def block(c_in, c_out):
        proj = 0 if c_in == c_out else c_in * c_out + 2 * c_out
        return proj + 27 * c_in * c_out + 2 * c_out + 27 * c_out * c_out + 2 * c_out

    n = len(channels) // 2
    total = 125 * in_channels * base + 2 * base  # conv_input: SubM 5^3 + BN
    enc, dec = base, channels[-1]
    for s in range(n):
        total += 8 * enc * channels[s] + 2 * channels[s]  # down: SparseConv3d k2 + BN
        total += layers[s] * block(channels[s], channels[s])
        total += 8 * channels[len(channels) - s - 2] * dec + 2 * dec  # up: SparseInverseConv3d k2 + BN
        total += block(dec + enc, dec) + (layers[len(channels) - s - 1] - 1) * block(dec, dec)
        enc, dec = channels[s], channels[len(channels) - s - 2]
    return total


def test_pointcept_defaults_layout_and_parameter_count():
    with torch.device("meta"):  # 39 M parameters: shapes only
        enc = SpUNetV1m1Encoder((-4, -4, -2, 4, 4, 2), (2, 2, 2), (8, 8, 8), in_channels=4, backend="torch")
    # SpUNetBase(channels=(32, 64, 128, 256, 256, 128, 96, 96), layers=(2, 3, 4, 6, 2, 2, 2, 2), base_channels=32)
    assert enc.conv_input[0].kernel_size == (5, 5, 5) and enc.conv_input[0].out_channels == 32
    assert [m[0].out_channels for m in enc.down] == [32, 64, 128, 256]
    assert all(m[0].kernel_size == (2, 2, 2) and m[0].stride == (2, 2, 2) for m in enc.down)
    assert [m[0].indice_key for m in enc.down] == [m[0].indice_key for m in enc.up] == ["spconv1", "spconv2",
                                                                                       "spconv3", "spconv4"]
    assert [len(m) for m in enc.enc] == [2, 3, 4, 6]
    assert [(m[0].in_channels, m[0].out_channels) for m in enc.up][::-1] == [(256, 256), (256, 128), (128, 96),
                                                                             (96, 96)]
    assert [len(m) for m in enc.dec] == [2, 2, 2, 2]
    assert [m.block0.conv1.in_channels for m in enc.dec] == [96 + 32, 96 + 32, 128 + 64, 256 + 128]
    assert [m.block0.conv1.indice_key for m in enc.dec] == ["subm0", "subm1", "subm2", "subm3"]
    assert enc.unet_channels == 96
    # Pointcept's U-Net, plus UniPAD's SpUNetBase mask token mtoken [1, in_channels] (Pointcept has none)
    unet = sum(p.numel() for n, p in enc.named_parameters() if not n.startswith(("neck", "mtoken")))
    assert unet == _pointcept_param_count(4, 32, (32, 64, 128, 256, 256, 128, 96, 96), (2, 3, 4, 6, 2, 2, 2, 2))
    assert unet == 39_147_904
    assert enc.mtoken.shape == (1, 4)


def _tiny(neck_scales: int = 1, stride=(2, 2, 2)) -> SpUNetV1m1Encoder:
    return SpUNetV1m1Encoder((-3, -5, -1, 3, 5, 2), (2, 2, 1), stride, in_channels=4, base_channels=4,
                             channels=[4, 8, 8, 8], blocks_per_stage=[1, 2, 1, 1, 1],
                             decoder_channels=[9, 8, 8, 6, 5], decoder_blocks=[1, 1, 1, 1, 2],
                             out_channels=3, neck_scales=neck_scales, backend="torch")


def _voxels(enc: SpUNetV1m1Encoder, per_frame: int = 40, batch: int = 2) -> Voxels:
    gen = torch.Generator().manual_seed(0)
    Z, Y, X = enc.input_grid.shape_zyx  # (6, 10, 6): not multiples of 2^4 (the U-Net pads)
    keys = torch.cat([torch.randperm(Z * Y * X, generator=gen)[:per_frame] + b * Z * Y * X for b in range(batch)])
    keys = keys.sort().values
    coords = torch.stack([keys // (Z * Y * X), keys // (Y * X) % Z, keys // X % Y, keys % X], 1)
    return Voxels(torch.randn(len(keys), 4, generator=gen), coords, (Z, Y, X), batch)


def test_shallower_lists_drop_the_deepest_stages_and_every_site_survives_striding():
    enc = _tiny(neck_scales=2)
    assert [len(m) for m in enc.enc] == [1, 2, 1, 1]  # first 4 of 5 down entries
    assert [m[0].out_channels for m in enc.up][::-1] == [8, 8, 6, 5] and [len(m) for m in enc.dec] == [2, 1, 1, 1]
    vox = _voxels(enc)
    levels = enc.forward_levels(vox)
    assert torch.equal(enc.ops.coords(levels[0]), vox.coords)  # the U-Net output sits on the input rows
    for l, t in enumerate(levels):  # level l holds one site per occupied 2^l cell: none lost at the grid's edge
        cells = torch.cat([vox.coords[:, :1], vox.coords[:, 1:] // 2**l], 1).unique(dim=0)
        assert enc.ops.coords(t).shape[0] == cells.shape[0]


def test_neck_is_the_mean_of_the_unet_output_per_unified_voxel_and_backward_reaches_every_weight():
    enc = _tiny(neck_scales=1).eval()
    vox = _voxels(enc)
    vol = enc(vox)
    B, (Z, Y, X) = 2, enc.grid.shape_zyx
    assert vol.shape == (B, 3, Z, Y, X)
    f = enc.forward_unet(vox)
    cell = torch.cat([vox.coords[:, :1], vox.coords[:, 1:] // 2], 1)  # input_stride 2 on every axis
    expected = torch.zeros_like(vol)
    for c in cell.unique(dim=0):
        rows = (cell == c).all(1)
        h = enc.neck[0](f[rows].mean(0)) / (1 + 1e-3) ** 0.5  # BN at its initial running statistics
        expected[c[0], :, c[1], c[2], c[3]] = torch.relu(h)
    assert torch.allclose(vol, expected, rtol=1e-5, atol=1e-6), (vol - expected).abs().max()

    enc.train()
    (enc(vox) ** 2).sum().backward()
    missing = [n for n, p in enc.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert missing == ["mtoken"]  # the mask token only enters with masked rows (test_spunet_mask_token.py)


def test_export_loads_strictly_into_the_segmentation_unet(tmp_path):
    pre = _tiny()
    export_pretrained(tmp_path / "pretrained.pt", {"lidar_encoder": pre}, None)
    unet = SpUNetV1m1UNet(_tiny())
    assert isinstance(unet, SparseUNet)  # what SegmentationTask accepts as task.unet
    load_pretrained(tmp_path / "pretrained.pt", {"lidar_encoder": unet.encoder}, strict=True)
    assert list(unet.decoder.state_dict()) == [] and unet.out_channels == 5
    vox = _voxels(pre)
    assert torch.equal(unet.eval()(vox), pre.eval().forward_unet(vox))


def test_bad_values_fail_with_one_line():
    with pytest.raises(ValueError, match="task.unet.decoder_blocks=1: expected null"):
        SpUNetV1m1UNet(_tiny(), decoder_blocks=1)
    with pytest.raises(ValueError, match="experiment=segmentation_lidar_spunet"):  # the task file's default U-Net
        SparseUNet(_tiny())
    with pytest.raises(ValueError, match="needs encoder=spunet_v1m1"):
        SpUNetV1m1UNet(nn.Linear(1, 1))
    with pytest.raises(ValueError, match="neck_scales=3: decoder level 2"):
        _tiny(neck_scales=3)
    with pytest.raises(ValueError, match="decoder_channels=.*>= 4 of them"):
        SpUNetV1m1Encoder((-3, -5, -1, 3, 5, 2), (2, 2, 1), (2, 2, 2), channels=[4, 4, 4, 4], decoder_channels=[4])
