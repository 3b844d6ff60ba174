"""The official lift details as named choices: frustum at cell corners, depth-net context from a 1x1 input
projection (known answers on tiny inputs)."""
import pytest
import torch

from unipad.view_transforms.aspp_depth import ASPPDepthNet
from unipad.view_transforms.common import make_frustum
from unipad.view_transforms.lss import LSSViewTransform

from .rig import H, W, rig, tiny_grid

BINS = [1.0, 6.0, 0.5]  # 10 bins; bin 5 = 3.5 m


def test_frustum_corner_and_centre_columns():
    depths = torch.tensor([1.0, 2.0])
    corner = make_frustum((2, 3), (64, 96), depths, anchor="corner")  # stride 32, as arange(0, 96, 32)
    centre = make_frustum((2, 3), (64, 96), depths)
    assert corner[0, 0, :, 0].tolist() == [0.0, 32.0, 64.0] and corner[0, :, 0, 1].tolist() == [0.0, 32.0]
    assert centre[0, 0, :, 0].tolist() == [16.0, 48.0, 80.0] and centre[0, :, 0, 1].tolist() == [16.0, 48.0]
    assert corner[1, 1, 2].tolist() == [64.0, 32.0, 2.0]
    with pytest.raises(ValueError, match="frustum_anchor"):
        make_frustum((2, 3), (64, 96), depths, anchor="middle")


@pytest.mark.parametrize("anchor, voxel", [("corner", (1, 2, 2)), ("centre", (0, 1, 2))])
def test_lss_splats_the_anchor_point(anchor, voxel):
    """Front camera at x = -3 (f = 4, c = (4, 4)); feature cell (2, 2) of a 4 x 4 map at 3.5 m. Its corner
    (4, 4) px is the optical axis -> LiDAR (0.5, 0, 0), voxel (z, y, x) = (1, 2, 2); its centre (5, 5) px
    -> (0.5, -0.875, -0.875), voxel (0, 1, 2)."""
    l2i, _, _ = rig([(-3.0, True)])
    vt = LSSViewTransform(tiny_grid(), 4, 1, depth_bins=BINS, frustum_anchor=anchor).double()
    logits = torch.full((1, 1, 10, 4, 4), -1e9, dtype=torch.float64)
    logits[:, :, 5] = 0.0  # all weight at 3.5 m
    ctx = torch.zeros(1, 1, 1, 4, 4, dtype=torch.float64)
    ctx[0, 0, 0, 2, 2] = 1.0
    vol = vt.lift_splat(logits, ctx, l2i, (H, W))[0, 0]
    assert vol.sum() == 1.0 and vol[voxel] == 1.0
    with pytest.raises(ValueError, match="frustum_anchor"):
        LSSViewTransform(tiny_grid(), 4, 1, frustum_anchor="middle")


def test_depth_net_context_from_the_input_projection():
    """context = W x + b exactly, and the depth branch reads only that projection: a change of x in the
    projection's null space (channel 2 here) changes nothing; with the reduce conv's context it does."""
    small = {"mid_channels": 5, "aspp_mid_channels": 3, "num_blocks": 1, "rates": (1,), "global_pool": False}  # cheap
    net = ASPPDepthNet(3, depth_channels=4, context_channels=2, context_from="input_proj", **small).double().eval()
    assert net.reduce[0].in_channels == 2 and not hasattr(net, "context")
    with torch.no_grad():
        net.input_proj.weight.copy_(torch.tensor([[1.0, 0.0, 0.0], [0.0, -2.0, 0.0]]).view(2, 3, 1, 1))
        net.input_proj.bias.copy_(torch.tensor([0.5, 0.0]))
    x = torch.randn(2, 3, 5, 6, dtype=torch.float64)
    out = net(x)
    assert out.shape == (2, 6, 5, 6)
    torch.testing.assert_close(out[:, 4:], torch.stack([x[:, 0] + 0.5, -2.0 * x[:, 1]], 1))
    y = x.clone()
    y[:, 2] += 3.0
    torch.testing.assert_close(net(y), out)
    reduce = ASPPDepthNet(3, 4, 2, **small).double().eval()
    assert not torch.allclose(reduce(y), reduce(x))
    with pytest.raises(ValueError, match="context_from"):
        ASPPDepthNet(3, 4, 2, context_from="proj")
