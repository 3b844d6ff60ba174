"""The 2D stages' pretext heads on a tiny ConvNeXt: shapes, mask tokens where masked, confusion counts."""
import pytest
import torch

from unipad.encoders.camera_convnext import ConvNeXt
from unipad.heads.image_pretext import SemanticPretext, SparKPretext
from unipad.masking.image_patches import ImagePatchMask

DIMS = [8, 16, 32, 64]


@pytest.fixture(scope="module")
def backbone():
    torch.manual_seed(0)
    return ConvNeXt(depths=[1, 1, 1, 1], dims=DIMS, out_indices=[0, 1, 2, 3]).eval()


def test_spark_reconstructs_the_padded_image_and_scores_masked_patches_only(backbone):
    mask = ImagePatchMask(ratio=0.5, patch_size=32)
    head = SparKPretext(DIMS, mask)
    images = torch.randn(2, 3, 64, 96)
    visible = mask(2, (64, 96), torch.Generator().manual_seed(1))
    levels = backbone(images, visible)
    out = head(levels, images, visible)
    assert out["reconstruction"].shape == images.shape
    assert out["loss"].ndim == 0 and torch.isfinite(out["loss"])
    out["loss"].backward()
    assert head.mask_tokens[0].grad is not None and head.mask_tokens[0].grad.abs().sum() > 0
    with pytest.raises(ValueError, match="needs the patch mask"):
        head(levels, images, None)


def test_spark_densify_puts_the_mask_token_at_masked_positions(backbone):
    mask = ImagePatchMask(ratio=0.5, patch_size=32)
    head = SparKPretext(DIMS, mask).eval()
    head.proj = torch.nn.ModuleList(torch.nn.Identity() for _ in head.proj)  # look at the filled features
    images = torch.randn(1, 3, 64, 64)
    visible = torch.tensor([[[[True, False], [False, True]]]])
    dens = head.densify(backbone(images, visible), visible)
    coarse = dens[0]  # stride 32: one cell per patch
    token = head.mask_tokens[0].view(-1)
    assert torch.equal(coarse[0, :, 0, 1], token) and torch.equal(coarse[0, :, 1, 0], token)
    assert not torch.equal(coarse[0, :, 0, 0], token)
    fine = dens[3]  # stride 4: 8 x 8 cells per patch
    assert torch.equal(fine[0, :, 0, 8], head.mask_tokens[3].view(-1))


def test_spark_refuses_wrong_levels_and_width():
    with pytest.raises(ValueError, match="multiple of 32"):
        SparKPretext(DIMS, ImagePatchMask(0.6, 32), width=48)
    head = SparKPretext(DIMS, ImagePatchMask(0.6, 32))
    with pytest.raises(ValueError, match="expected 4 backbone levels"):
        head([torch.zeros(1, 8, 16, 16)], torch.zeros(1, 3, 64, 64), torch.ones(1, 1, 2, 2, dtype=torch.bool))


def test_semantic_head_confusion_counts(backbone):
    head = SemanticPretext(DIMS, num_classes=3, width=8)
    images = torch.randn(2, 3, 64, 64)
    labels = torch.randint(0, 3, (2, 60, 62))  # the unpadded image: the padding is not scored
    out = head(backbone(images), images, None, labels)
    pred = out["logits"].argmax(1)
    assert out["logits"].shape == (2, 3, 60, 62)
    expected = torch.zeros(3, 3, dtype=torch.long)
    for g, p in zip(labels.reshape(-1).tolist(), pred.reshape(-1).tolist()):
        expected[g, p] += 1
    assert torch.equal(out["confusion"], expected)
    with pytest.raises(ValueError, match=r"labels in \[3, 3\], expected 0..2"):
        head(backbone(images), images, None, torch.full((2, 60, 62), 3))
