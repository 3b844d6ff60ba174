"""Field values at samples along rays, as passed between a sampler and its renderer."""
from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["RaySamples", "merge_sorted"]


@dataclass
class RaySamples:
    """Field values at K samples per ray, kept aligned with their distances when sorted or merged.

    Internal to the renderers (sampler <-> renderer); what leaves a renderer is a RenderOutput.

    Attributes:
        t: [..., K] distances along the unit rays, metres (leading dims usually [B, R]).
        sdf: [..., K] the field's scalar output at the samples: SDF (NeuS, VolSDF) or occupancy
            logit (UniSurf), normalised units.
        rgb: [..., K, 3] colour in [0, 1], or None where not evaluated.
        gradients: [..., K, 3] d sdf / d x_n, or None where not evaluated.
    """

    t: torch.Tensor
    sdf: torch.Tensor
    rgb: torch.Tensor | None = None
    gradients: torch.Tensor | None = None


def merge_sorted(a: RaySamples, b: RaySamples) -> RaySamples:
    """Merge two sample sets along the sample dim, sorted by distance.

    Args:
        a, b: [..., Ka] and [..., Kb] samples with the same values present (rgb / gradients).

    Returns:
        [..., Ka + Kb] samples sorted by t, every value gathered in the same order.
    """
    t, order = torch.sort(torch.cat([a.t, b.t], -1), dim=-1)
    dim = t.dim() - 1
    merged = {"t": t}
    for name in ("sdf", "rgb", "gradients"):
        va, vb = getattr(a, name), getattr(b, name)
        if (va is None) != (vb is None):
            raise ValueError(f"merge_sorted: {name} is present in one sample set only")
        if va is None:
            merged[name] = None
            continue
        v = torch.cat([va, vb], dim)
        idx = order
        if v.dim() > t.dim():
            idx = order.reshape(*order.shape, *([1] * (v.dim() - t.dim()))).expand(*order.shape, *v.shape[t.dim() :])
        merged[name] = v.gather(dim, idx)
    return RaySamples(**merged)
