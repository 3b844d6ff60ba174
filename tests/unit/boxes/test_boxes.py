"""Box coding, heatmap targets, rotated IoU and NMS (known answers on tiny inputs)."""
from __future__ import annotations

import math

import pytest
import torch

from unipad.boxes.coder import CenterBoxCoder, box_corners_bev
from unipad.boxes.iou import bev_iou, convex_intersection_area
from unipad.boxes.nms import CircleNMS, RotatedNMS, greedy_nms
from unipad.boxes.targets import CenterTargetAssigner, draw_gaussians, gaussian_radius
from unipad.geometry import VolumeGrid

GRID = VolumeGrid([-8.0, -6.0, -3.0, 8.0, 6.0, 3.0], [0.5, 0.5, 1.5])  # BEV 24 x 32 (Y x X)


def _boxes(dtype=torch.float64) -> torch.Tensor:
    return torch.tensor(
        [
            [1.3, -2.2, -0.8, 4.5, 1.9, 1.6, 0.3, 2.0, -1.0],
            [-7.9, 5.9, 0.2, 0.7, 0.6, 1.8, -3.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 12.0, 2.9, 3.5, math.pi / 2, -4.0, 0.5],
        ],
        dtype=dtype,
    )


def test_coder_round_trip_float64():
    coder = CenterBoxCoder(GRID)
    assert coder.shape_yx == (24, 32)
    boxes = _boxes()
    cells, inside, codes = coder.encode(boxes)
    assert inside.all()
    assert ((codes[:, :2] >= 0) & (codes[:, :2] < 1)).all()
    assert cells.tolist()[1] == [0, 23]  # (-7.9, 5.9) is in the first column, last row
    back = coder.decode(cells, codes)
    assert torch.allclose(back, boxes, atol=1e-12)
    # flat indices are row-major over [Y, X]
    assert torch.equal(coder.unflatten(coder.flat_index(cells)), cells)


def test_coder_marks_outside_boxes_and_cell_centres():
    coder = CenterBoxCoder(GRID, out_size_factor=2)
    assert coder.shape_yx == (12, 16) and coder.cell_size == (1.0, 1.0)
    b = _boxes()
    b[0, 0] = 8.0  # on the upper bound: outside ([x0, x1) cells)
    _, inside, _ = coder.encode(b)
    assert inside.tolist() == [False, True, True]
    c = coder.cell_centres(torch.float64)
    assert c.shape == (12, 16, 2) and c[0, 0].tolist() == [-7.5, -5.5]
    with pytest.raises(ValueError, match="out_size_factor=3"):
        CenterBoxCoder(GRID, out_size_factor=3)


def test_gaussian_radius_known_values():
    # square 4 x 4 cells at min_overlap 0.7 (CenterNet's value): the three cases, smallest wins
    r = gaussian_radius(torch.tensor([4.0]), torch.tensor([4.0]), 0.7)
    b1, c1 = 8.0, 16 * 0.3 / 1.7
    r1 = (b1 + math.sqrt(b1 ** 2 - 4 * c1)) / 2
    b2, c2 = 16.0, 0.3 * 16
    r2 = (b2 + math.sqrt(b2 ** 2 - 16 * c2)) / 2
    a3, b3, c3 = 2.8, -2 * 0.7 * 8, -0.3 * 16
    r3 = (b3 + math.sqrt(b3 ** 2 - 4 * a3 * c3)) / 2
    assert r.item() == pytest.approx(min(r1, r2, r3), rel=1e-6)
    big = gaussian_radius(torch.tensor([20.0]), torch.tensor([8.0]), 0.1)
    small = gaussian_radius(torch.tensor([2.0]), torch.tensor([1.0]), 0.1)
    assert big > small > 0


def test_heatmap_peaks_at_centres_and_gaussian_shape():
    coder = CenterBoxCoder(GRID)
    assigner = CenterTargetAssigner(coder, min_radius=2)
    boxes = _boxes(torch.float32)
    labels = torch.tensor([0, 5, 2])
    t = assigner([boxes, boxes[:1]], [labels, labels[:1]])
    assert t.heatmap.shape == (2, 10, 24, 32)
    cells, _, _ = coder.encode(boxes)
    for (ix, iy), c in zip(cells.tolist(), labels.tolist()):
        assert t.heatmap[0, c, iy, ix] == 1.0
        # the peak is the channel's maximum and the only 1 around it
        assert (t.heatmap[0, c] <= 1).all()
    assert int((t.heatmap[0] == 1).sum()) == 3 and int((t.heatmap[1] == 1).sum()) == 1
    # radius 2 => sigma 5/6: the direct neighbour holds exp(-1 / (2 sigma^2))
    ix, iy = cells[0].tolist()
    r = int(assigner.radius(boxes[:1]))
    sigma = (2 * r + 1) / 6
    assert t.heatmap[0, 0, iy, ix + 1].item() == pytest.approx(math.exp(-1 / (2 * sigma ** 2)), rel=1e-6)
    assert t.heatmap[0, 0, iy, ix + r + 1] == 0  # outside the window
    # empty channels stay empty
    assert t.heatmap[0, 9].sum() == 0
    assert t.batch.tolist() == [0, 0, 0, 1] and t.labels.tolist() == [0, 5, 2, 0]


def test_heatmap_overlap_keeps_max_and_max_objects():
    hm = torch.zeros(1, 1, 5, 5)
    draw_gaussians(hm, torch.tensor([0, 0]), torch.tensor([0, 0]), torch.tensor([[1, 2], [3, 2]]), torch.tensor([1, 1]))
    assert hm[0, 0, 2, 1] == 1 and hm[0, 0, 2, 3] == 1 and hm[0, 0, 2, 2] < 1
    coder = CenterBoxCoder(GRID)
    t = CenterTargetAssigner(coder, max_objects=2)([_boxes(torch.float32)], [torch.tensor([0, 1, 2])])
    assert t.labels.tolist() == [0, 1]
    with pytest.raises(ValueError, match="box_labels"):
        CenterTargetAssigner(coder)([_boxes(torch.float32)], [torch.tensor([0, 1, 12])])


def test_rotated_iou_known_answers():
    sq = torch.tensor([[0.0, 0, 0, 2, 2, 1, 0, 0, 0]], dtype=torch.float64)
    shifted = sq.clone()
    shifted[0, 0] = 1.0  # half overlap: inter 2, union 6
    assert bev_iou(sq, shifted).item() == pytest.approx(1 / 3, abs=1e-12)
    rot = sq.clone()
    rot[0, 6] = math.pi / 4  # square vs itself rotated 45 deg: octagon 8(sqrt2 - 1)
    inter = 8 * (math.sqrt(2) - 1)
    assert bev_iou(sq, rot).item() == pytest.approx(inter / (8 - inter), abs=1e-12)
    far = sq.clone()
    far[0, 0] = 5.0
    assert bev_iou(sq, far).item() == 0.0
    assert bev_iou(sq, sq).item() == pytest.approx(1.0, abs=1e-12)
    # contained box: intersection = the small box
    small = torch.tensor([[0.2, 0.1, 0, 0.5, 0.4, 1, 1.0, 0, 0]], dtype=torch.float64)
    area = convex_intersection_area(box_corners_bev(sq), box_corners_bev(small))
    assert area.item() == pytest.approx(0.2, abs=1e-12)


def test_rotated_iou_matches_shapely():
    shapely = pytest.importorskip("shapely.geometry")
    g = torch.Generator().manual_seed(0)
    b = torch.rand(30, 9, generator=g, dtype=torch.float64)
    b[:, :2] *= 3
    b[:, 3:5] = b[:, 3:5] * 3 + 0.2
    b[:, 6] = (b[:, 6] - 0.5) * 2 * math.pi
    iou = bev_iou(b, b)
    corners = box_corners_bev(b).numpy()
    for i in range(30):
        for j in range(30):
            pa, pb = shapely.Polygon(corners[i]), shapely.Polygon(corners[j])
            assert iou[i, j].item() == pytest.approx(pa.intersection(pb).area / pa.union(pb).area, abs=1e-9)


def test_greedy_nms_chain():
    # 0 suppresses 1, 1 would suppress 2 but is removed, so 2 survives (greedy, not "fast" NMS)
    s = torch.zeros(3, 3, dtype=torch.bool)
    s[0, 1] = s[1, 2] = True
    assert greedy_nms(s).tolist() == [True, False, True]


def test_circle_and_rotated_nms_are_class_aware():
    boxes = torch.tensor(
        [[0.0, 0, 0, 4, 2, 1.5, 0, 0, 0], [0.3, 0, 0, 4, 2, 1.5, 0, 0, 0], [0.3, 0.1, 0, 4, 2, 1.5, 0, 0, 0],
         [10.0, 0, 0, 4, 2, 1.5, 0, 0, 0]]
    )
    scores = torch.tensor([0.9, 0.95, 0.5, 0.3])
    labels = torch.tensor([0, 0, 1, 0])  # box 2 is another class
    keep = CircleNMS({"car": 1.0})(boxes, scores, labels)
    assert keep.tolist() == [1, 2, 3]
    keep = RotatedNMS(0.5)(boxes, scores, labels)
    assert keep.tolist() == [1, 2, 3]
    with pytest.raises(ValueError, match="unknown class"):
        CircleNMS({"lorry": 1.0})
