"""Segmentation confusion-matrix metrics (against the devkit's ConfusionMatrix) and losses (known answers)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from unipad.losses.segmentation import (
    cross_entropy,
    inverse_sqrt_frequency_weights,
    lovasz_softmax,
    segmentation_losses,
)
from unipad.metrics.segmentation import (
    confusion_matrix,
    frequency_weighted_iou,
    iou_per_class,
    mean_iou,
    overall_accuracy,
    segmentation_metrics,
)


def test_confusion_matrix_and_iou_known_answer():
    target = torch.tensor([0, 0, 1, 1, 2, -1, 2])
    pred = torch.tensor([0, 1, 1, 1, 0, 2, 2])
    cm = confusion_matrix(pred, target, 4, ignore_index=-1)
    expected = torch.tensor([[1, 1, 0, 0], [0, 2, 0, 0], [1, 0, 1, 0], [0, 0, 0, 0]])
    assert torch.equal(cm, expected)
    iou = iou_per_class(cm)
    assert torch.allclose(iou[:3], torch.tensor([1 / 3, 2 / 3, 1 / 2], dtype=torch.float64))
    assert torch.isnan(iou[3])  # absent from GT and predictions: not counted
    assert mean_iou(cm).item() == pytest.approx((1 / 3 + 2 / 3 + 1 / 2) / 3)
    assert overall_accuracy(cm).item() == pytest.approx(4 / 6)
    assert frequency_weighted_iou(cm).item() == pytest.approx((2 / 6) * (1 / 3) + (2 / 6) * (2 / 3) + (2 / 6) * 0.5)
    m = segmentation_metrics(cm, ["a", "b", "c", "d"])
    assert set(m) == {"miou", "acc", "fwiou", "iou_a", "iou_b", "iou_c", "iou_d"}
    # a class predicted but never in the GT counts with IoU 0
    cm2 = confusion_matrix(torch.tensor([3, 0]), torch.tensor([0, 0]), 4)
    assert iou_per_class(cm2)[3].item() == 0.0 and mean_iou(cm2).item() == pytest.approx(0.25)


def test_matches_the_devkit_confusion_matrix():
    devkit = pytest.importorskip("nuscenes.eval.lidarseg.utils")
    g = torch.Generator().manual_seed(0)
    K = 16
    gt = torch.randint(0, K + 1, (5000,), generator=g)  # 0 = ignore, 1..16
    gt[gt == 7] = 3  # class 7 never in the GT ...
    pred = torch.randint(1, K + 1, (5000,), generator=g)
    pred[pred == 9] = 2  # ... class 9 never predicted (but in the GT)
    gt[gt == 12] = 0
    pred[pred == 12] = 5  # class 12 in neither -> NaN, excluded from the mean
    ref = devkit.ConfusionMatrix(K + 1, 0)
    ref.update(gt.numpy(), pred.numpy())
    cm = confusion_matrix(pred - 1, gt - 1, K, ignore_index=-1)
    assert np.array_equal(cm.numpy(), ref.global_cm[1:, 1:])
    ours = iou_per_class(cm).numpy()
    theirs = np.asarray(ref.get_per_class_iou())[1:]
    assert np.allclose(ours, theirs, equal_nan=True) and np.isnan(ours[11])
    assert mean_iou(cm).item() == pytest.approx(ref.get_mean_iou(), abs=1e-6)
    assert frequency_weighted_iou(cm).item() == pytest.approx(ref.get_freqweighted_iou(), abs=1e-6)


def test_confusion_matrix_rejects_bad_input():
    with pytest.raises(ValueError, match="0..3"):
        confusion_matrix(torch.tensor([4]), torch.tensor([0]), 4)
    with pytest.raises(ValueError, match=r"\[N\]"):
        confusion_matrix(torch.zeros(2, 2, dtype=torch.long), torch.zeros(2, 2, dtype=torch.long), 4)
    with pytest.raises(ValueError, match="integer"):
        confusion_matrix(torch.zeros(3), torch.zeros(3), 4)


def _hard_iou_loss(pred: torch.Tensor, target: torch.Tensor, K: int) -> float:
    iou = iou_per_class(confusion_matrix(pred, target, K))
    present = torch.bincount(target, minlength=K) > 0
    return float((1 - iou[present]).mean())


def test_lovasz_on_hard_probabilities_is_one_minus_iou():
    """On one-hot probabilities the Lovász extension equals the Jaccard loss itself: mean_c (1 - IoU_c)."""
    g = torch.Generator().manual_seed(1)
    K, N = 5, 300
    target = torch.randint(0, K - 1, (N,), generator=g)  # class K-1 is absent from the target
    pred = torch.where(torch.rand(N, generator=g) < 0.3, torch.randint(0, K, (N,), generator=g), target)
    expected = _hard_iou_loss(pred, target, K)
    probs = F.one_hot(pred, K).double()
    assert lovasz_softmax(probs, target).item() == pytest.approx(expected, abs=1e-12)
    # the extension is linear along t -> t * (error indicator): probs = (1-t) onehot(target) + t onehot(pred)
    t = 0.37
    mixed = (1 - t) * F.one_hot(target, K).double() + t * F.one_hot(pred, K).double()
    assert lovasz_softmax(mixed, target).item() == pytest.approx(t * expected, abs=1e-12)
    assert lovasz_softmax(F.one_hot(target, K).double(), target).item() == 0.0
    # ignored points do not count
    t2 = torch.cat([target, torch.full((50,), -1)])
    p2 = torch.cat([probs, torch.rand(50, K, dtype=torch.float64, generator=g).softmax(-1)])
    assert lovasz_softmax(p2, t2).item() == pytest.approx(expected, abs=1e-12)


def test_lovasz_gradient_lowers_the_loss():
    g = torch.Generator().manual_seed(2)
    target = torch.randint(0, 4, (200,), generator=g)
    logits = torch.randn(200, 4, generator=g, dtype=torch.float64, requires_grad=True)
    loss = lovasz_softmax(logits.softmax(-1), target)
    loss.backward()
    with torch.no_grad():
        stepped = lovasz_softmax((logits - 0.5 * logits.grad).softmax(-1), target)
    assert stepped < loss


def test_cross_entropy_weights_and_empty_targets():
    logits = torch.tensor([[2.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 1.0, 3.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    target = torch.tensor([0, 1, 2, -1])
    w = torch.tensor([1.0, 2.0, 0.5], dtype=torch.float64)
    nll = -logits.log_softmax(-1)[torch.arange(3), target[:3]]
    expected = (w[target[:3]] * nll).sum() / w[target[:3]].sum()
    assert cross_entropy(logits, target, w).item() == pytest.approx(expected.item(), abs=1e-12)
    assert cross_entropy(logits, target).item() == pytest.approx(nll.mean().item(), abs=1e-12)
    empty = cross_entropy(logits, torch.full((4,), -1))
    assert empty.item() == 0.0 and torch.isfinite(empty)
    terms = segmentation_losses(logits, target, lovasz=False)
    assert set(terms) == {"ce"}
    assert set(segmentation_losses(logits, target)) == {"ce", "lovasz"}


def test_inverse_sqrt_frequency_weights_known_answer():
    w = inverse_sqrt_frequency_weights(torch.tensor([100, 25, 0, 4]))
    # 1 / sqrt(freq) is proportional to 1 / sqrt(count) = [0.1, 0.2, -, 0.5]; mean 1 over the present classes
    assert torch.allclose(w, torch.tensor([0.375, 0.75, 0.0, 1.875]))
    with pytest.raises(ValueError, match="no class"):
        inverse_sqrt_frequency_weights(torch.zeros(3))
    with pytest.raises(ValueError, match="non-negative"):
        inverse_sqrt_frequency_weights(torch.tensor([1, -1]))
