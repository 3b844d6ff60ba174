"""3D Gaussian splatting at sampled pixels: per-ray projection, 2D footprints, depth-sorted compositing.

Pure functions (the Gaussian renderer's lowest layer). Each ray is the optical axis of its own pinhole
camera: the ray frame has rows (e1, e2, d) (a rotation, world -> ray camera), the camera centre is the
ray origin, the focal length is 1 (image coordinates are tangents of the angle off the ray) and the ray's
pixel sits at the principal point (0, 0). In that camera a Gaussian projects as in 3D Gaussian splatting
(EWA splatting, the formulas of gsplat's pinhole projection): mean (x/z, y/z), covariance
J Sigma_c J^T + eps2d I with J the Jacobian of the projection at the mean. Its opacity at the ray's
pixel is o * exp(-1/2 d^T Sigma2d^-1 d), d = pixel - mean, and the Gaussians composite front to back in
order of the depth z of their means with gsplat's rasteriser rules (alpha capped at 0.999, alphas
below 1/255 skipped, compositing stops before the transmittance would fall to 1e-4).

Shapes: leading dims [...] are usually [B, R, K] (K Gaussians per ray); lengths in metres.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "ALPHA_MAX",
    "ALPHA_MIN",
    "T_MIN",
    "composite_sorted",
    "footprint_alpha",
    "project",
    "quat_to_rotmat",
    "ray_frames",
    "splat_alpha",
]

ALPHA_MAX = 0.999  # gsplat: alpha = min(0.999, o * exp(-sigma))
ALPHA_MIN = 1.0 / 255.0  # gsplat: a Gaussian below this alpha is skipped
T_MIN = 1e-4  # gsplat: stop before the transmittance would reach this


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [..., 3, 3] from quaternions [..., 4] (w, x, y, z; normalised here)."""
    r = _rotation_entries(quats)
    return torch.stack([torch.stack(row, -1) for row in r], -2)


def ray_frames(directions: torch.Tensor) -> torch.Tensor:
    """World -> ray-camera rotations [..., 3, 3] with rows (e1, e2, d) for unit directions d [..., 3].

    e1 is horizontal (perpendicular to d and to world z) unless d is near vertical, where it is
    perpendicular to world x instead; e2 = d x e1, so the frame is right-handed (det = +1).
    """
    d = directions
    up = torch.zeros_like(d)
    vertical = d[..., 2].abs() > 0.9
    up[..., 2] = (~vertical).to(d.dtype)
    up[..., 0] = vertical.to(d.dtype)
    e1 = F.normalize(torch.linalg.cross(up, d, dim=-1), dim=-1)
    e2 = torch.linalg.cross(d, e1, dim=-1)
    return torch.stack([e1, e2, d], -2)


def project(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    origins: torch.Tensor,
    frames: torch.Tensor,
    eps2d: float,
    fov_clip: float = 0.65,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project Gaussians into their rays' cameras (gsplat's pinhole projection at focal length 1).

    The 2D covariance J W Sigma W^T J^T (W the ray frame, Sigma = R S S^T R^T) is evaluated as V V^T with
    V = (J W) R S, written out per component: no batched 3 x 3 matrix products.

    Args:
        means: [B, R, K, 3] Gaussian centres, metres (world).
        quats: [B, R, K, 4] rotations (w, x, y, z), Gaussian axes -> world.
        scales: [B, R, K, 3] standard deviations along the Gaussian's axes, metres.
        origins: [B, R, 3] ray origins (camera centres), metres.
        frames: [B, R, 3, 3] world -> ray-camera rotations (:func:`ray_frames`).
        eps2d: dilation added to the 2D covariance (image units^2 = rad^2 near the axis): the low-pass filter of
            3D Gaussian splatting (gsplat: 0.3 px^2 at the image's focal length f -> 0.3 / f^2).
        fov_clip: |x/z|, |y/z| are clamped to this in the Jacobian only (gsplat clamps to the field of
            view + 30 %; 0.65 is its value for a one-pixel image at focal length 1).

    Returns:
        (means2d [B, R, K, 2] image coordinates (tangents), conics [B, R, K, 3] upper triangle
        (a, b, c) of the inverse 2D covariance, depths [B, R, K] z of the means in metres).
    """
    # structure of arrays: every quantity is a [B, R, K] (or per-ray [B, R, 1]) tensor of one component;
    # elementwise ops on those are several times faster on CPU than small reductions over [..., 3] tensors
    (e1x, e1y, e1z), (e2x, e2y, e2z), (dx, dy, dz) = (frames[:, :, i, None, :].unbind(-1) for i in range(3))
    ox, oy, oz = origins[:, :, None, :].unbind(-1)
    mx, my, mz = means.unbind(-1)
    rx, ry, rz = mx - ox, my - oy, mz - oz
    x = rx * e1x + ry * e1y + rz * e1z
    y = rx * e2x + ry * e2y + rz * e2z
    z = rx * dx + ry * dy + rz * dz
    inv_z = 1.0 / z
    ux, uy = x * inv_z, y * inv_z
    # rows of J W (world vectors): (e1 - clamp(x/z) d) / z and (e2 - clamp(y/z) d) / z
    cx, cy = torch.clamp(ux, -fov_clip, fov_clip), torch.clamp(uy, -fov_clip, fov_clip)
    a0 = ((e1x - cx * dx) * inv_z, (e1y - cx * dy) * inv_z, (e1z - cx * dz) * inv_z)
    a1 = ((e2x - cy * dx) * inv_z, (e2y - cy * dy) * inv_z, (e2z - cy * dz) * inv_z)
    r = _rotation_entries(quats)  # r[k][j]: world component k of the Gaussian's axis j
    sx, sy, sz = scales.unbind(-1)

    def row(a):  # (a^T R) S: the row of V = (J W) R S
        return tuple((a[0] * r[0][j] + a[1] * r[1][j] + a[2] * r[2][j]) * s_j for j, s_j in enumerate((sx, sy, sz)))

    v0, v1 = row(a0), row(a1)
    a = v0[0] * v0[0] + v0[1] * v0[1] + v0[2] * v0[2] + eps2d
    c = v1[0] * v1[0] + v1[1] * v1[1] + v1[2] * v1[2] + eps2d
    b = v0[0] * v1[0] + v0[1] * v1[1] + v0[2] * v1[2]
    inv_det = 1.0 / (a * c - b * b).clamp_min(1e-30)
    conics = torch.stack([c * inv_det, -b * inv_det, a * inv_det], -1)
    return torch.stack([ux, uy], -1), conics, z


def _rotation_entries(quats: torch.Tensor) -> tuple[tuple[torch.Tensor, ...], ...]:
    """The rotation matrix of quaternions [..., 4] (w, x, y, z; normalised here) as 3 x 3 nested tuples of [...]."""
    w, x, y, z = F.normalize(quats, dim=-1).unbind(-1)
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def footprint_alpha(means2d: torch.Tensor, conics: torch.Tensor, opacities: torch.Tensor) -> torch.Tensor:
    """Opacity [...] of each Gaussian at its ray's pixel (0, 0): min(ALPHA_MAX, o * exp(-sigma)).

    sigma = 1/2 (a dx^2 + c dy^2) + b dx dy with (dx, dy) = pixel - mean; means2d [..., 2],
    conics [..., 3] (a, b, c), opacities [...] in [0, 1].
    """
    dx, dy = (-means2d).unbind(-1)
    a, b, c = conics.unbind(-1)
    sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    return torch.clamp_max(opacities * torch.exp(-sigma), ALPHA_MAX)


def splat_alpha(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    origins: torch.Tensor,
    frames: torch.Tensor,
    eps2d: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(alphas [B, R, K] at the rays' pixels, depths [B, R, K] metres): :func:`project` + :func:`footprint_alpha`."""
    means2d, conics, depths = project(means, quats, scales, origins, frames, eps2d)
    return footprint_alpha(means2d, conics, opacities), depths


def composite_sorted(
    alphas: torch.Tensor, depths: torch.Tensor, valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Front-to-back compositing of each ray's Gaussians in order of depth, with gsplat's rules.

    Args:
        alphas: [..., K] footprint opacities at the pixel (:func:`footprint_alpha`).
        depths: [..., K] depths z of the means (metres); the sort key.
        valid: [..., K] bool; invalid Gaussians (behind the near plane, padding rays) are skipped.

    Returns:
        (weights [..., K] = T_i alpha_i in depth order, sorted depths [..., K], order [..., K]: the
        index of the Gaussian in each sorted slot, for gathering colours).
    """
    order = torch.argsort(depths.detach(), dim=-1)
    z = depths.gather(-1, order)
    a = alphas.gather(-1, order)
    keep = valid.gather(-1, order) & (a.detach() >= ALPHA_MIN)
    a = torch.where(keep, a, torch.zeros_like(a))
    after = torch.cumprod(1.0 - a, dim=-1)  # transmittance after each Gaussian
    before = torch.cat([torch.ones_like(after[..., :1]), after[..., :-1]], -1)
    # gsplat stops at the first Gaussian whose composite would leave T <= T_MIN (it is not added);
    # T only falls, so that leaves a prefix of the sorted Gaussians
    live = after.detach() > T_MIN
    return torch.where(live, before * a, torch.zeros_like(a)), z, order
