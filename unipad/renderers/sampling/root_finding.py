"""The first free-to-occupied crossing of an occupancy logit along rays, refined by regula falsi.

UniSurf (Oechsle et al. 2021) places its surface samples around this root: regula falsi is the
secant step that keeps the root bracketed.
"""
from __future__ import annotations

from collections.abc import Callable

import torch

__all__ = ["first_crossing"]


def first_crossing(
    t: torch.Tensor,
    logits: torch.Tensor,
    evaluate: Callable[[torch.Tensor], torch.Tensor],
    n_secant: int = 8,
) -> tuple[torch.Tensor, torch.Tensor]:
    """First free-to-occupied crossing (logit from < 0 to >= 0) along samples, refined by regula falsi.

    Args:
        t: [..., K] sorted sample distances (metres).
        logits: [..., K] occupancy logits there (occupied where > 0; detached).
        evaluate: t [..., 1] -> logits [..., 1] (called without autograd).
        n_secant: refinement steps; each replaces the bracket end of the same sign by the secant
            root, so the root stays bracketed (exact in one step for a logit linear along the ray).

    Returns:
        (t_root [...] metres, has_root [...] bool); rays without a crossing (including rays whose
        first sample is already occupied and never leave it) get has_root False and t_root = t[..., 0].
    """
    with torch.no_grad():
        logits = logits.detach()
        cross = (logits[..., :-1] < 0) & (logits[..., 1:] >= 0)  # [..., K-1]
        has = cross.any(-1)
        idx = cross.to(torch.uint8).argmax(-1, keepdim=True)  # first crossing (0 where none)
        t_lo, t_hi = t.gather(-1, idx), t.gather(-1, idx + 1)
        f_lo, f_hi = logits.gather(-1, idx), logits.gather(-1, idx + 1)
        for _ in range(n_secant):
            denom = torch.where(has[..., None], f_hi - f_lo, torch.ones_like(f_hi))  # > 0 on crossing rays
            t_mid = (t_lo - f_lo * (t_hi - t_lo) / denom).clamp(t_lo, t_hi)
            f_mid = evaluate(t_mid).detach()
            below = f_mid < 0
            t_lo, f_lo = torch.where(below, t_mid, t_lo), torch.where(below, f_mid, f_lo)
            t_hi, f_hi = torch.where(below, t_hi, t_mid), torch.where(below, f_hi, f_mid)
        denom = torch.where(has[..., None], f_hi - f_lo, torch.ones_like(f_hi))
        root = (t_lo - f_lo * (t_hi - t_lo) / denom).clamp(t_lo, t_hi)[..., 0]
        root = torch.where(has, root, t[..., 0])
    return root, has
