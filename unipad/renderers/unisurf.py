"""UniSurf volume rendering of an occupancy field on the unified volume (Oechsle et al. 2021).

The field's scalar output (``FieldOutput.sdf``) is read as an occupancy logit: occupancy
o(x) = sigmoid(logit), occupied where the logit is > 0. Each sample is a point with opacity
alpha_i = o(x_i) (no interval length), weights w_i = alpha_i * prod_{j<i} (1 - alpha_j) (computed in
log space), depth = sum w t (metres), colour = sum w c, accumulation = sum w. ``t_mid`` holds the
sample distances. Colour comes from the field's RGB MLP, which takes the logit's gradient as normal.

Surface-guided sampling per ray, in [near, far] = [max(near, box entry), box exit]:

1. ``n_samples`` stratified points over the whole ray (bin centres in evaluation, one random
   position per bin in training).
2. Root search on coarse points: the uniform points themselves (``n_march=0``, default: their
   logits are evaluated once and reused for rendering) or ``n_march`` extra evenly spaced points
   evaluated without gradient. The first free-to-occupied crossing (logit < 0 then >= 0) is
   refined with ``n_secant`` regula-falsi steps (no gradient) to t_s.
3. ``n_importance`` stratified points in [t_s - delta, t_s + delta] (clipped to [near, far]); rays
   without a crossing put them uniformly over the whole ray instead.

delta (normalised units, metres * grid.scene_scale) follows UniSurf's schedule
delta_k = max(delta_max * exp(-k * delta_decay), delta_min). The module keeps k in a persistent
buffer ``steps_seen`` (part of ``state_dict``, so a resumed run continues the schedule) that each
training-mode forward increments by one after using it; evaluation-mode calls (validation,
:meth:`UniSurfRenderer.render_chunked`) use it without incrementing. The task calls the renderer
once per optimiser step, so k counts optimiser steps (with gradient accumulation it counts
micro-batches). A buffer keeps the renderer's call signature identical to the other renderers;
:func:`render_unisurf` takes delta explicitly.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from unipad.fields.sdf_field import SDFField
from unipad.geometry import VolumeGrid
from unipad.renderers.base import FieldFn, FieldRenderer
from unipad.renderers.compositing import composite, expected_depth, weights_from_log_one_minus_alpha
from unipad.renderers.sampling.interval import ray_interval
from unipad.renderers.sampling.root_finding import first_crossing
from unipad.renderers.sampling.samples import RaySamples, merge_sorted
from unipad.renderers.sampling.stratified import stratified_points
from unipad.renderers.sampling.surface_interval import surface_interval, unisurf_delta
from unipad.types import RayBundle, RenderOutput, VoxelVolume

__all__ = ["UniSurfRenderer", "render_unisurf"]


def render_unisurf(
    field_fn: FieldFn,
    grid: VolumeGrid,
    origins: torch.Tensor,
    directions: torch.Tensor,
    delta: torch.Tensor | float,
    valid: torch.Tensor | None = None,
    n_samples: int = 72,
    n_importance: int = 24,
    n_march: int = 0,
    n_secant: int = 8,
    near: float = 1.0,
    need_rgb: bool = False,
    need_gradients: bool = False,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    single_jitter: bool = True,
    depth_mode: str = "normalized",
) -> RenderOutput:
    """Render rays through an occupancy field with UniSurf sampling and compositing.

    Args:
        field_fn: (points [B, R, K, 3] metres, view directions [B, R, 3], need_gradients, need_rgb)
            -> FieldOutput whose ``sdf`` [B, R, K] is the occupancy logit (occupied > 0), with
            gradients and rgb [B, R, K, 3] when requested.
        grid: the volume grid (rays are clipped to its box; its scene_scale converts delta).
        origins: [B, R, 3] metres; directions: [B, R, 3] unit vectors.
        delta: interval half-width around the surface, normalised units (float or scalar tensor).
        valid: [B, R] bool, False rays render zero weights (padding); None = all valid.
        n_samples: uniform points over the ray; n_importance: points in the surface interval.
        n_march: 0 = root search on the uniform points; > 0 = on that many extra evenly spaced points.
        n_secant: regula-falsi refinement steps of the root.
        near: minimum ray distance, metres.
        need_rgb: composite colour (queries normals for the RGB MLP).
        need_gradients: also return logit gradients at the samples.
        jitter, generator, single_jitter: stratified jitter (training).
        depth_mode: "normalized" (official: sum(w t) / sum(w), clipped to the ray's samples) or "sum"
            (see :func:`unipad.renderers.compositing.expected_depth`).

    Returns:
        RenderOutput: depth [B, R] (metres), weights [B, R, S], accumulation [B, R], t_mid [B, R, S]
        (sample distances), rgb [B, R, 3] or None, gradients [B, R, S, 3] or None, with
        S = n_samples + n_importance. Rays that miss the grid box (or are not valid) have all weights 0.
    """
    if n_samples < 1 or n_importance < 0 or n_march < 0 or n_secant < 0:
        raise ValueError(
            f"n_samples={n_samples}, n_importance={n_importance}, n_march={n_march}, n_secant={n_secant}: "
            "expected n_samples >= 1 and the others >= 0"
        )
    scale = grid.scene_scale
    t_near, t_far, hit = ray_interval(grid, origins, directions, near)
    mask = hit if valid is None else hit & valid
    o, d = origins[..., None, :], directions[..., None, :]
    rand = {"jitter": jitter, "generator": generator, "single_jitter": single_jitter}

    def evaluate(t: torch.Tensor) -> RaySamples:
        out = field_fn(o + t[..., None] * d, directions, need_gradients, need_rgb)
        return RaySamples(t, out.sdf, out.rgb if need_rgb else None, out.gradients if need_gradients else None)

    def logit_at(t: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return field_fn(o + t[..., None] * d, directions, False, False).sdf

    uniform = evaluate(stratified_points(t_near, t_far, n_samples, **rand))
    samples = uniform
    if n_importance > 0:
        if n_march > 0:
            t_coarse = stratified_points(t_near, t_far, n_march)
            coarse = logit_at(t_coarse)
        else:
            t_coarse, coarse = uniform.t, uniform.sdf.detach()
        t_root, has_root = first_crossing(t_coarse, coarse, logit_at, n_secant)
        half = torch.as_tensor(delta, dtype=t_near.dtype, device=t_near.device) / scale  # metres
        lo, hi = surface_interval(t_root, has_root, half, t_near, t_far)
        samples = merge_sorted(uniform, evaluate(stratified_points(lo, hi, n_importance, **rand)))
    t = samples.t
    weights, _ = weights_from_log_one_minus_alpha(F.logsigmoid(-samples.sdf))  # log(1 - sigmoid(l)) = logsigmoid(-l)
    weights = weights * mask[..., None].to(weights.dtype)
    return RenderOutput(
        depth=expected_depth(weights, t, depth_mode),
        weights=weights,
        accumulation=weights.sum(-1),
        t_mid=t,
        rgb=composite(weights, samples.rgb) if need_rgb else None,
        gradients=samples.gradients if need_gradients else None,
    )


class UniSurfRenderer(FieldRenderer):
    """UniSurf renderer of its field (the field's scalar output is read as occupancy logit).

    Args:
        field: the field (``field`` config group); its scalar output is the occupancy logit.
        n_samples: uniform points per ray.
        n_importance: points in the surface interval (S = n_samples + n_importance).
        n_march: 0 = root search on the uniform points; > 0 = extra no-gradient march points.
        n_secant: regula-falsi steps refining the root.
        near: minimum ray distance, metres.
        delta_max, delta_min, delta_decay: interval half-width schedule (normalised units, per step).
        single_jitter: one stratified jitter per ray.
        depth_mode: "normalized" (default, official) or "sum" (the paper's plain sum of w t).
    """

    def __init__(
        self,
        field: SDFField,
        n_samples: int = 72,
        n_importance: int = 24,
        n_march: int = 0,
        n_secant: int = 8,
        near: float = 1.0,
        delta_max: float = 1.0,
        delta_min: float = 0.05,
        delta_decay: float = 1.5e-5,
        single_jitter: bool = True,
        depth_mode: str = "normalized",
    ):
        for name, v in {"n_march": n_march, "n_secant": n_secant}.items():
            if v < 0:
                raise ValueError(f"{name}={v}: expected >= 0")
        if not 0 < delta_min <= delta_max:
            raise ValueError(f"delta_min={delta_min}, delta_max={delta_max}: expected 0 < delta_min <= delta_max")
        if delta_decay < 0:
            raise ValueError(f"delta_decay={delta_decay}: expected >= 0")
        super().__init__(field, n_samples, n_importance, near, single_jitter, depth_mode)
        self.n_march, self.n_secant = n_march, n_secant
        self.delta_max, self.delta_min, self.delta_decay = float(delta_max), float(delta_min), float(delta_decay)
        # training forwards so far: the schedule's step k (saved and restored with the state_dict)
        self.register_buffer("steps_seen", torch.zeros((), dtype=torch.long))

    def delta(self) -> torch.Tensor:
        """Current interval half-width (normalised units, float64 scalar tensor) at k = ``steps_seen``."""
        return unisurf_delta(self.steps_seen, self.delta_max, self.delta_min, self.delta_decay)

    render_fn = staticmethod(render_unisurf)

    def render_args(self) -> dict:
        """Keyword arguments of ``render_unisurf`` set by this module (sampling, sharpness)."""
        return {
            "delta": self.delta(),
            "n_samples": self.n_samples,
            "n_importance": self.n_importance,
            "n_march": self.n_march,
            "n_secant": self.n_secant,
            "near": self.near,
            "single_jitter": self.single_jitter,
        }

    def forward(
        self,
        volume: VoxelVolume,
        rays: RayBundle,
        need_rgb: bool = False,
        generator: torch.Generator | None = None,
        need_gradients: bool = False,
    ) -> RenderOutput:
        """Render ``rays`` through ``volume``; in training mode, then advance ``steps_seen`` by one.

        Args:
            volume: features [B, C, Z, Y, X] on its grid.
            rays: origins/directions [B, R, 3] (LiDAR frame, metres, unit directions), valid [B, R].
            need_rgb: composite colour (needs the logit gradient for the RGB MLP).
            generator: random stream of the stratified jitter (training mode only; evaluation
                mode samples deterministically).
            need_gradients: also return logit gradients at the samples.

        Returns:
            RenderOutput with depth [B, R] metres, weights/t_mid [B, R, S], accumulation [B, R],
            rgb [B, R, 3] when requested.
        """
        out = super().forward(volume, rays, need_rgb, generator, need_gradients)
        if self.training:
            self.steps_seen += 1
        return out

