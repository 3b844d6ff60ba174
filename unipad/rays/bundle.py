"""Pieces every ray strategy shares: budget checks, picking without replacement, the padded bundle."""
from __future__ import annotations

import torch

from unipad.types import RayBundle


def check_positive(name: str, value: int) -> int:
    """``value`` as an int; a ValueError naming the ``rays.<name>`` key unless it is > 0."""
    if int(value) <= 0:
        raise ValueError(f"rays.{name}={value}: expected a positive number of rays")
    return int(value)


def choose(candidates: torch.Tensor, k: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Pick up to ``k`` entries of a [M] bool candidate mask without replacement.

    Returns (indices [k] long, valid [k] bool); missing picks are index 0, valid False.
    """
    idx = candidates.nonzero(as_tuple=True)[0]
    perm = torch.randperm(len(idx), generator=generator, device="cpu").to(idx.device)
    chosen = idx[perm[:k]]
    valid = torch.zeros(k, dtype=torch.bool, device=idx.device)
    valid[: len(chosen)] = True
    out = torch.zeros(k, dtype=torch.long, device=idx.device)
    out[: len(chosen)] = chosen
    return out, valid


def padded_bundle(origins, directions, depth, has_depth, valid, rgb=None) -> RayBundle:
    """RayBundle of [B, R] rays; padding rays (``valid`` False) get direction +x and no depth target."""
    directions = torch.where(valid[..., None], directions, torch.tensor([1.0, 0.0, 0.0], device=directions.device))
    return RayBundle(origins, directions, depth, has_depth & valid, valid, rgb)
