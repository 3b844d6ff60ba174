"""Feature pyramid network."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from unipad.encoders.camera_convnext import ConvNeXt
from unipad.encoders.fpn import FPN


def feats(channels, sizes, bn=2, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(bn, c, h, w, generator=g, dtype=dtype) for c, (h, w) in zip(channels, sizes)]


def up(x, size):
    """Nearest upsampling written out: target row y takes source row floor(y * h / H)."""
    h, w = x.shape[-2:]
    ry = (torch.arange(size[0]) * h) // size[0]
    rx = (torch.arange(size[1]) * w) // size[1]
    return x[:, :, ry][:, :, :, rx]


def test_shapes_num_outs_and_start_level():
    sizes = [(16, 24), (8, 12), (4, 6), (2, 3)]
    fpn = FPN([16, 32, 64, 128], out_channels=24, num_outs=6, start_level=1)
    outs = fpn(feats([16, 32, 64, 128], sizes, dtype=torch.float32))
    assert [tuple(o.shape) for o in outs] == [(2, 24, 8, 12), (2, 24, 4, 6), (2, 24, 2, 3), (2, 24, 1, 2), (2, 24, 1, 1), (2, 24, 1, 1)]
    assert fpn.out_channels == [24] * 6
    assert len(FPN([8, 16], 4).lateral_convs) == 2 and FPN([8, 16], 4).num_outs == 2


def test_known_answer_identity_weights():
    """Identity laterals and centre-tap 3x3 convs: each output is the top-down sum itself."""
    C = 3
    sizes = [(9, 7), (5, 4), (3, 2)]  # odd sizes: nearest upsampling by size, not by 2
    fpn = FPN([C, C, C], out_channels=C, num_outs=4).double()
    bias = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    with torch.no_grad():
        for conv in fpn.lateral_convs:
            conv.weight.copy_(torch.eye(C, dtype=torch.float64)[:, :, None, None])
            conv.bias.copy_(bias)
        for conv in fpn.fpn_convs:
            conv.weight.zero_()
            conv.weight[:, :, 1, 1] = torch.eye(C, dtype=torch.float64)
            conv.bias.zero_()
    f = feats([C] * 3, sizes)
    outs = fpn(f)
    b = bias[None, :, None, None]
    top = f[2] + b
    mid = f[1] + b + up(top, sizes[1])
    fine = f[0] + b + up(mid, sizes[0])
    for o, e in zip(outs, [fine, mid, top, top[:, :, ::2, ::2]]):
        assert o.shape == e.shape and torch.allclose(o, e, atol=1e-12)
    # spot check: output (0, 0, 8, 6) sums the three levels' corner cells
    assert torch.allclose(outs[0][0, :, 8, 6], f[0][0, :, 8, 6] + f[1][0, :, 4, 3] + f[2][0, :, 2, 1] + 3 * bias)


def test_random_weights_match_explicit_formula():
    torch.manual_seed(0)
    fpn = FPN([4, 6], out_channels=5).double()
    f = feats([4, 6], [(6, 8), (3, 4)], seed=1)
    l0 = F.conv2d(f[0], fpn.lateral_convs[0].weight, fpn.lateral_convs[0].bias)
    l1 = F.conv2d(f[1], fpn.lateral_convs[1].weight, fpn.lateral_convs[1].bias)
    l0 = l0 + l1.repeat_interleave(2, 2).repeat_interleave(2, 3)
    ref = [F.conv2d(x, c.weight, c.bias, padding=1) for x, c in zip([l0, l1], fpn.fpn_convs)]
    for o, e in zip(fpn(f), ref):
        assert torch.allclose(o, e, atol=1e-12)


def test_on_convnext_features_and_bad_inputs():
    backbone = ConvNeXt(depths=[1, 1, 1, 1], dims=[8, 16, 32, 64])
    fpn = FPN(backbone.out_channels, out_channels=16)
    outs = fpn(backbone(torch.randn(1, 3, 64, 64)))
    assert [tuple(o.shape) for o in outs] == [(1, 16, 16, 16), (1, 16, 8, 8), (1, 16, 4, 4), (1, 16, 2, 2)]
    with pytest.raises(ValueError, match="feats: expected 4 levels"):
        fpn(outs[:3])
    with pytest.raises(ValueError, match=r"feats\[1\]: expected \[BN, 16, h, w\]"):
        fpn([torch.zeros(1, 8, 4, 4), torch.zeros(1, 15, 2, 2), torch.zeros(1, 32, 1, 1), torch.zeros(1, 64, 1, 1)])
    with pytest.raises(ValueError, match="num_outs=2"):
        FPN([8, 16, 32], num_outs=2)
    with pytest.raises(ValueError, match="start_level=3"):
        FPN([8, 16, 32], start_level=3)


def test_one_level_one_output_is_lateral_then_3x3():
    """The official camera neck: stage 4 only, [C3] -> 256 with one output (no top-down, no extra levels)."""
    torch.manual_seed(0)
    fpn = FPN([12], out_channels=5, num_outs=1).double()
    (x,) = feats([12], [(3, 6)], bn=6, seed=2)
    (out,) = fpn([x])
    lat = F.conv2d(x, fpn.lateral_convs[0].weight, fpn.lateral_convs[0].bias)
    assert torch.allclose(out, F.conv2d(lat, fpn.fpn_convs[0].weight, fpn.fpn_convs[0].bias, padding=1), atol=1e-12)
    backbone = ConvNeXt(depths=[1, 1, 1, 1], dims=[8, 16, 32, 64], out_indices=[3])
    outs = FPN(backbone.out_channels, out_channels=16, num_outs=1)(backbone(torch.randn(2, 3, 96, 192)))
    assert [tuple(o.shape) for o in outs] == [(2, 16, 3, 6)]  # 32-px cells
