"""Overlap of rotated boxes: BEV intersection of convex quadrilaterals, BEV IoU (all pairs), 3D IoU (paired).

Boxes are [..., >=7] (x, y, z, l, w, h, yaw, ...) with (x, y, z) the box centre (``unipad.boxes``).
"""
from __future__ import annotations

import torch

from unipad.boxes.coder import box_corners_bev


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def quad_intersection_area(A: torch.Tensor, B: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """Area of the intersection of convex quadrilaterals, pair by pair.

    Candidate vertices of the intersection polygon are the corners of each quad inside the other
    and the 16 edge-edge crossings; the valid ones are sorted by angle around their mean and the
    shoelace formula gives the area.

    Args:
        A, B: [..., 4, 2] counter-clockwise corners, the same leading shape.
    Returns:
        [...] areas (same dtype as the inputs).
    """

    def inside(points: torch.Tensor, quad: torch.Tensor) -> torch.Tensor:
        # points [..., P, 2] inside CCW quad [..., 4, 2]: left of (or on) every edge
        edge = (quad.roll(-1, dims=-2) - quad)[..., None, :, :]  # [..., 1, 4, 2]
        rel = points[..., :, None, :] - quad[..., None, :, :]  # [..., P, 4, 2]
        return (_cross(edge, rel) >= -eps).all(-1)

    lead = A.shape[:-2]
    a_in_b = inside(A, B)
    b_in_a = inside(B, A)
    # edge crossings: A edge i (p + t r) with B edge j (q + u s)
    p = A[..., :, None, :]
    r = (A.roll(-1, dims=-2) - A)[..., :, None, :]
    q = B[..., None, :, :]
    s = (B.roll(-1, dims=-2) - B)[..., None, :, :]
    denom = _cross(r, s)  # [..., 4, 4]
    qp = q - p
    safe = torch.where(denom.abs() < eps, torch.ones_like(denom), denom)
    t = _cross(qp, s) / safe
    u = _cross(qp, r) / safe
    hit = (denom.abs() >= eps) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    cross_pts = (p + t[..., None] * r).reshape(*lead, 16, 2)
    pts = torch.cat([A, B, cross_pts], dim=-2)  # [..., 24, 2]
    valid = torch.cat([a_in_b, b_in_a, hit.reshape(*lead, 16)], dim=-1)
    n_valid = valid.sum(-1)
    w = valid.to(pts.dtype)[..., None]
    centre = (pts * w).sum(-2) / n_valid.clamp_min(1)[..., None].to(pts.dtype)
    rel = pts - centre[..., None, :]
    ang = torch.atan2(rel[..., 1], rel[..., 0])
    ang = torch.where(valid, ang, torch.full_like(ang, 10.0))  # invalid points sort last
    order = ang.argsort(dim=-1)
    pts = pts.gather(-2, order[..., None].expand_as(pts))
    valid = valid.gather(-1, order)
    first = pts[..., :1, :].expand_as(pts)
    pts = torch.where(valid[..., None], pts, first)  # invalid -> first vertex: zero shoelace terms
    area = 0.5 * _cross(pts, pts.roll(-1, dims=-2)).sum(-1).abs()
    return torch.where(n_valid >= 3, area, torch.zeros_like(area))


def convex_intersection_area(pa: torch.Tensor, pb: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """All pairs: quads pa [N, 4, 2] and pb [M, 4, 2] (counter-clockwise) -> intersection areas [N, M]."""
    N, M = pa.shape[0], pb.shape[0]
    return quad_intersection_area(pa[:, None].expand(N, M, 4, 2), pb[None].expand(N, M, 4, 2), eps)


def bev_iou(boxes_a: torch.Tensor, boxes_b: torch.Tensor) -> torch.Tensor:
    """Rotated BEV IoU of boxes [N, >=7] and [M, >=7] -> [N, M]."""
    pa, pb = box_corners_bev(boxes_a), box_corners_bev(boxes_b)
    inter = convex_intersection_area(pa, pb)
    area_a = (boxes_a[:, 3] * boxes_a[:, 4])[:, None]
    area_b = (boxes_b[:, 3] * boxes_b[:, 4])[None]
    return inter / (area_a + area_b - inter).clamp_min(1e-12)


def paired_iou_3d(boxes_a: torch.Tensor, boxes_b: torch.Tensor) -> torch.Tensor:
    """Rotated 3D IoU of box i of ``boxes_a`` with box i of ``boxes_b`` ([K, >=7] each) -> [K].

    Intersection = rotated BEV overlap x overlap of the vertical extents [z - h/2, z + h/2].
    """
    if boxes_a.shape[0] != boxes_b.shape[0]:
        raise ValueError(f"paired_iou_3d: {boxes_a.shape[0]} vs {boxes_b.shape[0]} boxes; expected pairs")
    bev = quad_intersection_area(box_corners_bev(boxes_a), box_corners_bev(boxes_b))
    za, ha, zb, hb = boxes_a[:, 2], boxes_a[:, 5], boxes_b[:, 2], boxes_b[:, 5]
    dz = (torch.minimum(za + ha / 2, zb + hb / 2) - torch.maximum(za - ha / 2, zb - hb / 2)).clamp_min(0)
    inter = bev * dz
    vol_a = boxes_a[:, 3] * boxes_a[:, 4] * ha
    vol_b = boxes_b[:, 3] * boxes_b[:, 4] * hb
    return inter / (vol_a + vol_b - inter).clamp_min(1e-12)
