"""The 2D stages' losses: SparK's per-patch normalised L2 on masked patches, per-pixel cross-entropy."""
import pytest
import torch

from unipad.losses.image import patch_normalized_l2, patchify, pixel_cross_entropy


def test_patchify_known_layout():
    x = torch.arange(2 * 4 * 4, dtype=torch.float64).view(1, 2, 4, 4)
    p = patchify(x, 2)  # [1, 4 patches, 2 * 2 * 2]
    assert p.shape == (1, 4, 8)
    # patch 1 = rows 0-1, cols 2-3; entries ordered (row, col, channel)
    assert p[0, 1].tolist() == [2.0, 18.0, 3.0, 19.0, 6.0, 22.0, 7.0, 23.0]
    with pytest.raises(ValueError, match="not a multiple of the patch size 3"):
        patchify(x, 3)


def test_patch_normalized_l2_known_answer():
    torch.manual_seed(0)
    target = torch.rand(1, 3, 4, 4, dtype=torch.float64)
    visible = torch.tensor([[[[True, False], [False, True]]]])
    t = patchify(target, 2)
    norm = (t - t.mean(-1, keepdim=True)) / (t.var(-1, keepdim=True) + 1e-6).sqrt()
    # a prediction equal to the normalised target on the masked patches scores 0, whatever it is on visible ones
    pred_p = norm.clone()
    pred_p[0, 0] += 5.0
    pred = pred_p.view(1, 2, 2, 2, 2, 3).permute(0, 5, 1, 3, 2, 4).reshape(1, 3, 4, 4)
    assert torch.equal(patchify(pred, 2), pred_p)
    assert patch_normalized_l2(pred, target, visible, 2).item() == pytest.approx(0.0, abs=1e-12)
    # zero prediction: the mean over the masked patches of mean(norm^2) = (n - 1) / n * var / (var + 1e-6)
    zero = torch.zeros_like(target)
    expected = torch.stack([norm[0, 1].pow(2).mean(), norm[0, 2].pow(2).mean()]).mean()
    assert patch_normalized_l2(zero, target, visible, 2).item() == pytest.approx(expected.item(), rel=1e-7)  # the 1e-8 in the denominator
    assert expected.item() == pytest.approx(11 / 12, rel=1e-3)
    # nothing masked: 0
    assert patch_normalized_l2(zero, target, torch.ones_like(visible), 2).item() == 0.0


def test_pixel_cross_entropy_uniform_logits():
    logits = torch.zeros(2, 5, 3, 3)
    labels = torch.randint(0, 5, (2, 3, 3))
    assert pixel_cross_entropy(logits, labels).item() == pytest.approx(torch.log(torch.tensor(5.0)).item())
