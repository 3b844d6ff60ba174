"""The [near, far] interval of each ray inside the volume box."""
from __future__ import annotations

import torch

from unipad.geometry import VolumeGrid

__all__ = ["ray_interval"]


def ray_interval(
    grid: VolumeGrid, origins: torch.Tensor, directions: torch.Tensor, near: float = 1.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """[near, far] of each ray: from max(near, box entry) to the box exit.

    Args:
        grid: the volume grid (its box bounds the rays).
        origins: [..., 3] ray origins, metres.
        directions: [..., 3] unit directions.
        near: minimum distance, metres.

    Returns:
        (t_near [...], t_far [...], hit [...] bool). Rays that miss the box (or leave it before
        ``near``) get hit=False and a dummy interval [t_near, t_near + 1] so that shapes and
        values stay finite; renderers zero their weights.
    """
    t_in, t_out = grid.ray_clip(origins, directions)
    t_near = t_in.clamp_min(near)
    hit = t_out > t_near
    t_far = torch.where(hit, t_out, t_near + 1.0)
    return t_near, t_far, hit
