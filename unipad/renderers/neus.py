"""NeuS volume rendering of an SDF field on the unified volume (the UniPAD decoder).

Per ray: [near, far] = [max(near, box entry), box exit]; ``n_samples`` stratified intervals;
NeuS importance upsampling adds ``n_importance`` edges near the surface (fixed variance
64 * 2**step); opacities from the SDF with the learnable sharpness s = exp(10 v); weights
w = T * alpha; depth = sum w t (metres, t: see below), colour = sum w c, accumulation = sum w.

Two opacity estimators (``alpha``):

* ``"sdf_diff"`` (default): the paper's alpha_j = max((sig(s f_j) - sig(s f_{j+1})) / sig(s f_j), 0)
  from SDF values at the interval edges. Needs no SDF gradient, so depth-only pre-training skips
  normals entirely; the edges evaluated for upsampling are reused for rendering (each sample is
  evaluated once, with gradients tracked). Colour of an interval = mean of its two edge colours.
* ``"cos"``: the official NeuS estimator from the SDF and the cosine between ray and SDF gradient
  (cos_anneal_ratio = 1); always needs normals. The upsampler's SDF evaluations then run without
  gradient and the field is evaluated afterwards at one point per interval: ``cos_at="mid"`` (default)
  its midpoint, ``cos_at="start"`` its start, whose SDF and gradient then stand for the interval's
  midpoint (the official field: SDF, gradient and colour at the sample starts). The log-space
  opacity is the exact ratio p / c; the official (p + 1e-5) / (c + 1e-5) (c = sig(s prev)) is larger
  by 1e-5 (1 - alpha) / (c + 1e-5): < 1e-5 in front of a surface (c near 1), and tends to 1 far
  behind it (c near 0), where the transmittance is already near 0.

Depth (``depth_mode="normalized"``) is composited from the interval midpoints (``depth_at="mid"``,
default) or starts (``depth_at="start"``, the official ``DepthRenderer``) and clipped to the ray's
own samples (``depth_clip="ray"``, default) or to all samples of the frame's rays (``depth_clip="frame"``,
the official clip over the ray bundle of one frame; in :meth:`render_chunked`, of one chunk, as the
official head's 8192-ray test chunks). ``RenderOutput.t_mid`` holds the midpoints in every case.

Colour (sdf_diff) is by default evaluated at every edge, with the SDF. Opt-in
``rgb_min_weight > 0`` evaluates it (and the normals it needs) only at the edges of intervals
whose detached weight exceeds that value, after the SDF-only pass: an approximation that drops
at most S * rgb_min_weight of the colour's weight mass (and the colour gradient of those
near-transparent intervals), for a large saving once the weights are concentrated.

:func:`render_neus` is the pure function behind the module: its :class:`RenderQuery` takes any
``field_fn`` (the neural field or an analytic SDF), so its sampling and compositing can be tested
against known answers.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from unipad.fields.sdf_field import SDFField
from unipad.renderers.base import FieldFn, FieldRenderer, RenderQuery
from unipad.renderers.compositing import (
    DEPTH_CLIPS,
    interval_midpoints,
    neus_cos_log_one_minus_alpha,
    neus_log_one_minus_alpha,
    weights_from_log_one_minus_alpha,
)
from unipad.renderers.sampling.neus_upsampling import neus_upsample
from unipad.renderers.sampling.samples import RaySamples
from unipad.renderers.sampling.stratified import stratified_edges
from unipad.types import RenderOutput

__all__ = ["ALPHA_MODES", "NeuSRenderer", "render_neus"]

ALPHA_MODES = ("sdf_diff", "cos")
SAMPLE_POINTS = ("mid", "start")  # where in an interval cos_at / depth_at take their value


def render_neus(
    query: RenderQuery,
    inv_s: torch.Tensor | float,
    n_samples: int = 72,
    n_importance: int = 24,
    up_sample_steps: int = 1,
    base_variance: float = 64.0,
    near: float = 1.0,
    alpha: str = "sdf_diff",
    rgb_min_weight: float = 0.0,
    cos_at: str = "mid",
    depth_at: str = "mid",
    depth_clip: str = "ray",
) -> RenderOutput:
    """Render rays through an SDF field with NeuS sampling and compositing.

    Args:
        query: the field (``sdf``: SDF, normalised units), rays and outputs to render.
        inv_s: NeuS sharpness s.
        n_samples, n_importance, up_sample_steps, base_variance, near: sampling (see module doc).
        alpha: "sdf_diff" or "cos".
        rgb_min_weight: 0 = colour at every sample (exact); > 0 = only where the interval weight
            exceeds it (sdf_diff only, see module doc).
        cos_at: "mid" or "start": the point of each interval where the field is evaluated (cos only).
        depth_at: "mid" or "start": the distance of each interval the depth is composited from.
        depth_clip: "ray" or "frame": the range the normalised depth is clipped to (module doc).

    Returns:
        RenderOutput: depth [B, R] (metres), weights [B, R, S], accumulation [B, R], t_mid [B, R, S],
        rgb [B, R, 3] or None, gradients [B, R, S, 3] or None, with S = n_samples + n_importance.
        Rays that miss the grid box (or are not valid) have all weights 0.
    """
    _check_choices(alpha, cos_at, depth_at)
    field_fn, directions = query.field_fn, query.directions
    need_rgb, need_gradients = query.need_rgb, query.need_gradients
    scale = query.grid.scene_scale
    t_near, t_far, mask = query.interval(near)
    edges0 = stratified_edges(t_near, t_far, n_samples, **query.rand)
    up = dict(n_importance=n_importance, up_sample_steps=up_sample_steps, base_variance=base_variance,
              scene_scale=scale, **query.rand)  # fmt: skip
    if alpha == "sdf_diff":
        inline_rgb = need_rgb and rgb_min_weight <= 0
        track = need_gradients or inline_rgb

        def evaluate(t: torch.Tensor) -> RaySamples:
            out = field_fn(query.points(t), directions, track, inline_rgb)
            return RaySamples(t, out.sdf, out.rgb if inline_rgb else None, out.gradients if track else None)

        edges, samples = neus_upsample(evaluate(edges0), evaluate, **up)
        t_mid, _ = interval_midpoints(edges)
        sdf = samples.sdf
        log1m = neus_log_one_minus_alpha(sdf[..., :-1], sdf[..., 1:], inv_s)
        grads = samples.gradients[..., :-1, :] if need_gradients else None
    else:

        def evaluate_sdf(t: torch.Tensor) -> RaySamples:
            with torch.no_grad():
                return RaySamples(t, field_fn(query.points(t), directions, False, False).sdf)

        edges, _ = neus_upsample(evaluate_sdf(edges0), evaluate_sdf, evaluate_last=False, **up)
        t_mid, deltas = interval_midpoints(edges)
        t_eval = t_mid if cos_at == "mid" else edges[..., :-1]
        out = field_fn(query.points(t_eval), directions, True, need_rgb)
        cos = (out.gradients * directions[..., None, :]).sum(-1)
        log1m = neus_cos_log_one_minus_alpha(out.sdf, cos, deltas * scale, inv_s)
        rgb_samples = out.rgb if need_rgb else None
        grads = out.gradients if need_gradients else None
    weights, _ = weights_from_log_one_minus_alpha(log1m)
    weights = weights * mask[..., None].to(weights.dtype)
    if alpha == "sdf_diff" and need_rgb:
        if inline_rgb:
            rgb_edges = samples.rgb
        else:
            keep = weights.detach() > rgb_min_weight  # [B, R, S] intervals whose colour counts
            keep = F.pad(keep, (0, 1)) | F.pad(keep, (1, 0))  # -> their edges [B, R, S+1]
            rgb_edges = _colour_at(field_fn, query.origins, directions, edges, keep)
        rgb_samples = 0.5 * (rgb_edges[..., :-1, :] + rgb_edges[..., 1:, :])
    t_depth = t_mid if depth_at == "mid" else edges[..., :-1]
    return query.output(weights, t_mid, rgb_samples if need_rgb else None, grads, t_depth, depth_clip, mask)


def _check_choices(alpha: str, cos_at: str, depth_at: str) -> None:
    """One-line ValueError for an unknown alpha / cos_at / depth_at."""
    if alpha not in ALPHA_MODES:
        raise ValueError(f"alpha={alpha!r}: expected one of {ALPHA_MODES}")
    for key, value in (("cos_at", cos_at), ("depth_at", depth_at)):
        if value not in SAMPLE_POINTS:
            raise ValueError(f"{key}={value!r}: expected one of {SAMPLE_POINTS}")


def _colour_at(
    field_fn: FieldFn, origins: torch.Tensor, directions: torch.Tensor, t: torch.Tensor, keep: torch.Tensor
) -> torch.Tensor:
    """Colour [B, R, K, 3] at the samples t [B, R, K] where keep [B, R, K] (zero elsewhere).

    The kept samples are packed per frame into [B, M, 1] (M = most kept in a frame; padding
    slots evaluate the ray origin and are discarded) and evaluated in one field call.
    """
    B, R, K = t.shape
    out = t.new_zeros(B, R, K, 3)
    nz = keep.nonzero()  # [M_total, 3] (b, r, k), sorted by frame
    if nz.numel() == 0:
        return out
    b, r, k = nz.unbind(1)
    counts = torch.bincount(b, minlength=B)
    slot = torch.arange(b.numel(), device=t.device) - (torch.cumsum(counts, 0) - counts)[b]
    m = int(counts.max())
    pts = origins.new_zeros(B, m, 3)
    dirs = directions.new_zeros(B, m, 3)
    dirs[..., 0] = 1.0
    d = directions[b, r]
    pts[b, slot] = origins[b, r] + t[b, r, k, None] * d
    dirs[b, slot] = d
    rgb = field_fn(pts[:, :, None, :], dirs, True, True).rgb[:, :, 0]
    return out.index_put((b, r, k), rgb[b, slot])


class NeuSRenderer(FieldRenderer):
    """NeuS renderer of its field, with a learnable variance.

    Args:
        field, near, single_jitter, depth_mode: the field (an SDF) and the shared sampling
            arguments (see :class:`FieldRenderer`).
        n_samples: stratified intervals per ray.
        n_importance: edges added by NeuS upsampling.
        up_sample_steps: upsampling steps.
        base_variance: fixed sharpness of the first upsampling step (normalised units).
        init_variance: initial v; s = exp(10 v) clipped to [1e-6, 1e6].
        alpha: "sdf_diff" (paper formula, default) or "cos" (official NeuS estimator).
        rgb_min_weight: 0 (default) = colour at every sample; > 0 = colour (and its normals)
            only for intervals heavier than this (opt-in approximation, sdf_diff only).
        cos_at: "mid" (default) or "start" (official): where the cos estimator evaluates the field.
        depth_at: "mid" (default) or "start" (official): the interval distance the depth uses.
        depth_clip: "ray" (default) or "frame" (official): the depth's clip range (module doc).
    """

    def __init__(
        self,
        field: SDFField,
        n_samples: int = 72,
        n_importance: int = 24,
        up_sample_steps: int = 1,
        base_variance: float = 64.0,
        near: float = 1.0,
        init_variance: float = 0.3,
        alpha: str = "sdf_diff",
        single_jitter: bool = True,
        depth_mode: str = "normalized",
        rgb_min_weight: float = 0.0,
        cos_at: str = "mid",
        depth_at: str = "mid",
        depth_clip: str = "ray",
    ):
        if not 0.0 <= rgb_min_weight < 1.0:
            raise ValueError(f"rgb_min_weight={rgb_min_weight}: expected a weight in [0, 1)")
        _check_choices(alpha, cos_at, depth_at)
        if depth_clip not in DEPTH_CLIPS:
            raise ValueError(f"depth_clip={depth_clip!r}: expected one of {DEPTH_CLIPS}")
        if n_importance > 0 and up_sample_steps < 1:
            raise ValueError(f"up_sample_steps={up_sample_steps}: expected >= 1 when n_importance > 0")
        super().__init__(field, n_samples, n_importance, near, single_jitter, depth_mode)
        self.variance = nn.Parameter(torch.tensor(float(init_variance)))
        self.up_sample_steps, self.base_variance, self.alpha = up_sample_steps, float(base_variance), alpha
        self.rgb_min_weight = float(rgb_min_weight)
        self.cos_at, self.depth_at, self.depth_clip = cos_at, depth_at, depth_clip

    def inv_s(self) -> torch.Tensor:
        """NeuS sharpness s = exp(10 v), clipped to [1e-6, 1e6] (scalar tensor)."""
        return torch.exp(self.variance * 10.0).clamp(1e-6, 1e6)

    render_fn = staticmethod(render_neus)

    def render_args(self) -> dict:
        """Keyword arguments of ``render_neus`` set by this module (sampling, sharpness)."""
        return {
            "inv_s": self.inv_s(),
            "up_sample_steps": self.up_sample_steps,
            "base_variance": self.base_variance,
            "alpha": self.alpha,
            "rgb_min_weight": self.rgb_min_weight,
            "cos_at": self.cos_at,
            "depth_at": self.depth_at,
            "depth_clip": self.depth_clip,
        }



