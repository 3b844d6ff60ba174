import pytest
import torch

from unipad.losses.depth import depth_loss, downsample_depth

D = 10  # depth bins 1.0, 1.5, ..., 5.5 m


def test_downsample_depth_takes_the_nearest_valid_depth():
    gt = torch.zeros(1, 1, 4, 4, dtype=torch.float64)
    gt[0, 0, 0, 0], gt[0, 0, 1, 1] = 7.0, 3.0  # block (0, 0): 3 wins over 7 and the zeros
    gt[0, 0, 2, 3] = 9.0  # block (1, 1): only one valid depth
    ds = downsample_depth(gt, (2, 2))
    assert torch.equal(ds[0, 0], torch.tensor([[3.0, 0.0], [0.0, 9.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match="gt_depth"):
        downsample_depth(gt, (3, 3))


def _gt_one_pixel_per_block(bin_idx: torch.Tensor) -> torch.Tensor:
    """GT [1, 1, 4, 4] with one depth per 2x2 block: bin_idx [2, 2] -> depth 1 + 0.5 k (+0.1 off-centre)."""
    gt = torch.zeros(1, 1, 4, 4, dtype=torch.float64)
    gt[0, 0, ::2, 1::2] = 1.0 + 0.5 * bin_idx.double() + 0.1
    return gt


def test_depth_loss_is_minimal_for_the_one_hot_gt_distribution():
    bins = torch.arange(1.0, 6.0, 0.5, dtype=torch.float64)
    k = torch.tensor([[2, 5], [0, 9]])
    gt = _gt_one_pixel_per_block(k)
    onehot = torch.nn.functional.one_hot(k, D).permute(2, 0, 1)[None, None].double()  # [1, 1, D, 2, 2]
    best = depth_loss(30.0 * onehot, bins, gt)
    assert best < 1e-5
    wrong = depth_loss(30.0 * onehot.roll(1, dims=2), bins, gt)
    uniform = depth_loss(torch.zeros_like(onehot), bins, gt)
    assert best < uniform < wrong
    for _ in range(5):
        noisy = 30.0 * onehot + torch.randn_like(onehot) * 3.0
        assert depth_loss(noisy, bins, gt) >= best
    # the gradient at the uniform distribution pushes the GT bin up and every other bin down
    logits = torch.zeros_like(onehot, requires_grad=True)
    depth_loss(logits, bins, gt).backward()
    g = logits.grad[0, 0]
    assert (g[onehot[0, 0].bool()] < 0).all() and (g[~onehot[0, 0].bool()] > 0).all()


def test_depth_loss_ignores_pixels_without_depth():
    bins = torch.arange(1.0, 6.0, 0.5, dtype=torch.float64)
    gt = torch.zeros(1, 1, 4, 4, dtype=torch.float64)
    gt[0, 0, 0, 0] = 2.0  # only feature pixel (0, 0) has depth
    logits = torch.randn(1, 1, D, 2, 2, dtype=torch.float64)
    base = depth_loss(logits, bins, gt)
    changed = logits.clone()
    changed[..., 1, :] += torch.randn(D, 2, dtype=torch.float64)
    assert torch.allclose(depth_loss(changed, bins, gt), base)
    assert depth_loss(logits, bins, torch.zeros_like(gt)) == 0
