"""The ASPP depth net (BEVDepth-style, no DCN) and the LSS transform built with it."""
import pytest
import torch

from unipad.view_transforms.aspp_depth import ASPP, ASPPDepthNet
from unipad.view_transforms.lss import LSSViewTransform

from .rig import H, W, rig, tiny_grid


def _bn_identity_(module: torch.nn.Module) -> None:
    """Every BatchNorm an exact identity in eval mode (eps 0, unit variance, zero mean, no affine change)."""
    for m in module.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.eps = 0.0
            m.running_mean.zero_()
            m.running_var.fill_(1.0)
            m.weight.data.fill_(1.0)
            m.bias.data.zero_()


def _chebyshev(hw, centre):
    r = torch.arange(hw[0])[:, None].sub(centre[0]).abs()
    c = torch.arange(hw[1])[None, :].sub(centre[1]).abs()
    return torch.maximum(r, c)


def test_shapes_and_structure():
    net = ASPPDepthNet(8, depth_channels=10, context_channels=4, mid_channels=16, aspp_mid_channels=6)
    out = net(torch.randn(3, 8, 9, 13))
    assert out.shape == (3, 14, 9, 13)
    aspp = net.depth[-2]
    assert isinstance(aspp, ASPP) and aspp.rates == [1, 6, 12, 18]
    convs = [b[0] for b in aspp.branches]
    assert [c.kernel_size for c in convs] == [(1, 1), (3, 3), (3, 3), (3, 3)]
    assert [c.dilation for c in convs] == [(1, 1), (6, 6), (12, 12), (18, 18)]
    assert all(c.out_channels == 6 for c in convs) and aspp.fuse[0].in_channels == 5 * 6  # 4 rates + pooling
    assert sum(type(m).__name__ == "BasicBlock" for m in net.depth) == 3
    assert ASPPDepthNet(8, 10, 4).reduce[0].out_channels == 8  # mid width defaults to in_channels
    out.sum().backward()  # training mode: BN over 3 views x 9 x 13 cells, pooled branch without BN
    with pytest.raises(ValueError, match="rates="):
        ASPP(4, 2, rates=[])
    with pytest.raises(ValueError, match="ASPPDepthNet"):
        ASPPDepthNet(8, 0, 4)
    with pytest.raises(ValueError, match="ASPPDepthNet: expected"):
        net(torch.randn(8, 9, 13))


def test_aspp_dilated_tap_reads_rate_pixels_away():
    """Known answer: a 3x3 branch dilated by 6 with only its top-left tap set moves an impulse by (+6, +6)."""
    aspp = ASPP(1, 1, rates=(1, 6), global_pool=False, dropout=0.0).double().eval()
    _bn_identity_(aspp)
    with torch.no_grad():
        aspp.branches[0][0].weight.zero_()  # the 1x1 branch contributes nothing
        aspp.branches[1][0].weight.zero_()
        aspp.branches[1][0].weight[0, 0, 0, 0] = 2.0  # the top-left tap: output(p) = 2 * input(p - (6, 6))
        aspp.fuse[0].weight.copy_(torch.tensor([0.0, 0.5], dtype=torch.float64).view(1, 2, 1, 1))
    x = torch.zeros(1, 1, 21, 21, dtype=torch.float64)
    x[0, 0, 5, 7] = 1.0
    expected = torch.zeros_like(x)
    expected[0, 0, 11, 13] = 1.0  # 2 * 0.5, six rows and columns further on
    assert torch.equal(aspp(x), expected)


def test_receptive_field_reaches_beyond_12_pixels_through_the_atrous_branches():
    """An impulse at one cell changes depth logits 12+ cells away only with the atrous rates; context stays local."""

    def response(rates, global_pool=False):
        torch.manual_seed(0)
        net = ASPPDepthNet(4, 5, 3, mid_channels=8, aspp_mid_channels=4, rates=rates, global_pool=global_pool)
        net = net.double().eval()
        g = torch.Generator().manual_seed(1)
        x = torch.randn(1, 4, 45, 45, generator=g, dtype=torch.float64)
        x2 = x.clone()
        x2[0, :, 22, 22] += 3.0
        diff = (net(x2) - net(x)).abs()[0]  # [D + C, h, w]
        return diff[:5].amax(0), diff[5:].amax(0)

    dist = _chebyshev((45, 45), (22, 22))
    depth, context = response((1, 6, 12, 18))
    assert depth[dist >= 12].max() > 1e-6 and depth[dist >= 18].max() > 1e-6
    assert context[dist >= 2].max() == 0  # context: the 3x3 reduce conv only
    # without atrous rates: reduce (1) + 3 blocks x 2 convs (6) = radius 7, exactly nothing beyond
    local, _ = response((1,))
    assert local[dist <= 7].max() > 0 and local[dist >= 8].max() == 0
    # the image-level branch reaches every cell
    pooled, _ = response((1,), global_pool=True)
    assert pooled[dist >= 20].min() > 0


def test_lss_with_the_aspp_depth_net_lifts_and_trains():
    from functools import partial

    l2i, _, _ = rig([(-3.0, True), (3.0, False)], batch=2)
    builder = partial(ASPPDepthNet, mid_channels=6, aspp_mid_channels=4, num_blocks=1)
    vt = LSSViewTransform(tiny_grid(), 4, 3, depth_bins=[1.0, 6.0, 0.5], depth_net=builder)
    assert isinstance(vt.depth_net, ASPPDepthNet) and vt.depth_net.depth_channels == 10
    feat = torch.randn(2, 2, 4, H // 4, W // 4, requires_grad=True)  # 2 x 2 cells of 4 px
    out = vt([feat], l2i.float(), (H, W))
    assert out.volume.shape == (2, 3, 2, 4, 4) and out.depth_logits.shape == (2, 2, 10, 2, 2)
    out.volume.square().sum().backward()
    assert feat.grad.abs().sum() > 0
    assert all(p.grad is not None for p in vt.depth_net.parameters())

    class WrongWidth(torch.nn.Module):
        def __init__(self, in_channels, depth_channels, context_channels):
            super().__init__()
            self.conv = torch.nn.Conv2d(in_channels, depth_channels, 1)

        def forward(self, x):
            return self.conv(x)

    bad = LSSViewTransform(tiny_grid(), 4, 3, depth_bins=[1.0, 6.0, 0.5], depth_net=WrongWidth)
    with pytest.raises(ValueError, match="depth_net: expected 10 depth \\+ 3 context channels, got 10"):
        bad([feat.detach()], l2i.float(), (H, W))
