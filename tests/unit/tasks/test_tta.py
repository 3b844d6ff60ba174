"""Flip / scale test-time augmentation: the variants' frames, mapping boxes back, the official box merge."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tests.unit.data.test_transforms import rig_sample
from unipad.heads.base import Detections
from unipad.tasks.tta import augment_batch, boxes_back, boxes_to, merge_detections, tta_detect, variants
from unipad.types import SensorBatch

SCALES = (1.0, 1.06, 0.96)


def _batch() -> SensorBatch:
    """Two frames of far-apart points (4 and 3), the rig's cameras on both."""
    pts = torch.tensor([[10.0, 2.0, 0.5], [-12.0, 7.0, -0.2], [3.0, -15.0, 0.1], [-6.0, -9.0, 0.3],
                        [20.0, 20.0, 0.0], [-20.0, 5.0, 1.0], [5.0, -25.0, -1.0]], dtype=torch.float64)
    pts = torch.cat([pts, torch.arange(7, dtype=torch.float64)[:, None]], 1)  # a feature column
    rig = rig_sample()
    two = lambda k: torch.from_numpy(np.stack([rig[k]] * 2))
    return SensorBatch(points=pts, points_batch=torch.tensor([0, 0, 0, 0, 1, 1, 1]), lidar2img=two("lidar2img"),
                       cam2lidar=two("cam2lidar"), image_size=(32, 56),
                       boxes=[torch.tensor([[1.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.3, 1.0, -0.5]], dtype=torch.float64)] * 2,
                       box_labels=[torch.tensor([0])] * 2, meta=[{}, {}])


def toy_detect(batch: SensorBatch) -> list[Detections]:
    """Flip- and scale-equivariant: one box per point, sized by its range, heading and velocity along its bearing;
    scores and classes from the point's feature (unchanged by the maps)."""
    out = []
    for f in range(2):
        p = batch.points[batch.points_batch == f]
        r = p[:, :2].norm(dim=1, keepdim=True)
        yaw = torch.atan2(p[:, 1], p[:, 0])[:, None]
        boxes = torch.cat([p[:, :3], 0.1 * r, 0.05 * r, 0.02 * r, yaw, 0.1 * p[:, :2]], 1)
        out.append(Detections(boxes, 1.0 / (1.0 + p[:, 3]), (p[:, 3] % 2).long()))
    return out


def _sorted(d: Detections):
    order = d.scores.argsort(descending=True)
    return d.boxes[order], d.scores[order], d.labels[order]


def test_an_equivariant_detector_gives_its_own_boxes_after_the_merge():
    batch = _batch()
    original = toy_detect(batch)
    for flip, scales in ((True, (1.0,)), (True, SCALES), (False, SCALES)):
        merged = tta_detect(toy_detect, batch, original, flip, scales)
        for m, o in zip(merged, original):
            (mb, ms, ml), (ob, os_, ol) = _sorted(m), _sorted(o)
            assert torch.equal(ms, os_) and torch.equal(ml, ol)  # every variant's duplicate was merged away
            yaw = torch.atan2(torch.sin(mb[:, 6] - ob[:, 6]), torch.cos(mb[:, 6] - ob[:, 6]))
            torch.testing.assert_close(mb[:, [0, 1, 2, 3, 4, 5, 7, 8]], ob[:, [0, 1, 2, 3, 4, 5, 7, 8]], rtol=0,
                                       atol=1e-9)
            assert yaw.abs().max() < 1e-9


def test_variants_and_the_round_trip_of_boxes():
    assert variants(False) == [] and len(variants(True)) == 3 and len(variants(True, SCALES)) == 11
    assert variants(False, (1.0, 2.0)) == [(2.0, False, False)]
    with pytest.raises(ValueError, match=r"task.tta_scales=\[1.0, 0.0\]: expected positive"):
        variants(True, (1.0, 0.0))
    b = _batch().boxes[0]
    for v in variants(True, SCALES):
        torch.testing.assert_close(boxes_back(boxes_to(b, v), v), b, rtol=0, atol=1e-12)
    # x mirrored, scale 2: centre (1, 2) -> (-2, 4), size x2, yaw 0.3 -> pi - 0.3, velocity (1, -0.5) -> (-2, -1)
    got = boxes_to(b, (2.0, True, False))[0]
    torch.testing.assert_close(got, torch.tensor([-2.0, 4.0, 0.0, 8.0, 4.0, 3.0, math.pi - 0.3, -2.0, -1.0],
                                                 dtype=torch.float64))


def test_a_variant_keeps_every_point_on_its_pixel():
    batch = _batch()
    v = augment_batch(batch, (1.06, True, True))
    torch.testing.assert_close(v.points[:, :2], -1.06 * batch.points[:, :2])
    torch.testing.assert_close(v.points[:, 3], batch.points[:, 3])

    def pixels(b):
        h = torch.cat([b.points[:, :3], torch.ones(len(b.points), 1, dtype=b.points.dtype)], 1)
        q = torch.einsum("nij,pj->npi", b.lidar2img[0], h)
        return q[..., :2] / q[..., 2:3], q[..., 2]

    (uv0, z0), (uv1, z1) = pixels(batch), pixels(v)
    torch.testing.assert_close(uv1, uv0)
    torch.testing.assert_close(z1, 1.06 * z0)


def test_merge_is_a_per_class_rotated_nms_then_the_best_boxes():
    box = lambda x, y: [x, y, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]
    a = Detections(torch.tensor([box(0, 0), box(10, 0)], dtype=torch.float64), torch.tensor([0.9, 0.5]),
                   torch.tensor([0, 0]))
    # 0.5 m along x: IoU 3.5 / 4.5 > 0.1 with a's first box (dropped); same place, other class (kept);
    # 3.8 m along x: IoU 0.2 / 7.8 < 0.1 (kept)
    b = Detections(torch.tensor([box(0.5, 0), box(0, 0), box(13.8, 0)], dtype=torch.float64),
                   torch.tensor([0.8, 0.7, 0.6]), torch.tensor([0, 1, 0]))
    m = merge_detections([a, b])
    assert m.scores.tolist() == pytest.approx([0.9, 0.7, 0.6, 0.5]) and m.labels.tolist() == [0, 1, 0, 0]
    torch.testing.assert_close(m.boxes[:, 0], torch.tensor([0.0, 0.0, 13.8, 10.0], dtype=torch.float64))
    top = merge_detections([a, b], max_boxes=2)
    assert top.scores.tolist() == pytest.approx([0.9, 0.7])
    none = merge_detections([Detections(torch.zeros(0, 9), torch.zeros(0), torch.zeros(0, dtype=torch.long))] * 2)
    assert none.boxes.shape == (0, 9)
