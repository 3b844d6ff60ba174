"""Dense 3D stage (multi-stride Conv3d backbone + 3D FPN): shapes, receptive field, structure."""
import pytest
import torch

from unipad.encoders.dense3d import DenseStage3D


def test_shapes_and_official_structure():
    stage = DenseStage3D(16, channels=[8, 16, 32], layers=[5, 5, 5], strides=[1, 2, 4], out_channels=12)
    out = stage(torch.randn(2, 16, 5, 16, 12))
    assert out.shape == (2, 12, 5, 16, 12)
    convs = [m for m in stage.stages.modules() if isinstance(m, torch.nn.Conv3d)]
    assert len(convs) == 18 and all(c.kernel_size == (1, 3, 3) for c in convs)
    assert [s[0].stride for s in stage.stages] == [(1, 1, 1), (1, 2, 2), (1, 4, 4)]
    assert all(c.in_channels == 16 for c in (s[0] for s in stage.stages))  # parallel stages read the input
    ups = [lat[0] for lat in stage.lateral]
    assert isinstance(ups[0], torch.nn.Conv3d) and ups[0].kernel_size == (1, 1, 1)
    assert [u.stride for u in ups[1:]] == [(1, 2, 2), (1, 4, 4)]
    bn = next(m for m in stage.modules() if isinstance(m, torch.nn.BatchNorm3d))
    assert bn.eps == 1e-3 and bn.momentum == 0.01


def test_cascade_strides_are_relative():
    stage = DenseStage3D(4, channels=[4, 8], layers=[0, 0], strides=[2, 2], out_channels=4, cascade=True)
    assert stage.total_strides == [2, 4]
    assert stage.stages[1][0].in_channels == 4
    assert stage(torch.randn(1, 4, 2, 8, 8)).shape == (1, 4, 2, 8, 8)


def test_information_spreads_in_xy_but_not_in_z():
    """An impulse reaches voxels several cells away in y/x (the point of the stage: filling empty and
    masked regions from context) but never another z level (kernels (1, 3, 3), no z stride)."""
    torch.manual_seed(0)
    stage = DenseStage3D(2, channels=[4, 4], layers=[2, 2], strides=[1, 2], out_channels=3).eval()
    base = torch.zeros(1, 2, 3, 16, 16)
    bump = base.clone()
    bump[0, :, 1, 8, 8] = 5.0
    diff = (stage(bump) - stage(base)).abs().sum(1)[0]  # [Z, Y, X]
    assert diff[1, 8, 12] > 0 and diff[1, 4, 8] > 0  # 4 cells away (3 convs alone reach 3)
    assert diff[0].max() == 0 and diff[2].max() == 0


def test_bad_arguments_and_inputs():
    with pytest.raises(ValueError, match="same non-zero length"):
        DenseStage3D(4, channels=[4, 8], layers=[1], strides=[1, 2])
    with pytest.raises(ValueError, match="kernel"):
        DenseStage3D(4, kernel=(1, 2, 3))
    stage = DenseStage3D(4, channels=[4, 4], layers=[0, 0], strides=[1, 4], out_channels=4)
    with pytest.raises(ValueError, match=r"\(Y, X\) = \(6, 8\) is not divisible by the largest stride 4"):
        stage(torch.randn(1, 4, 2, 6, 8))
    with pytest.raises(ValueError, match=r"expected a volume \[B, 4, Z, Y, X\]"):
        stage(torch.randn(1, 3, 2, 8, 8))
