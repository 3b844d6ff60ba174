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
from unipad.renderers.base import FieldRenderer, RenderQuery
from unipad.renderers.compositing import weights_from_log_one_minus_alpha
from unipad.renderers.sampling.root_finding import first_crossing
from unipad.renderers.sampling.samples import RaySamples, merge_sorted
from unipad.renderers.sampling.stratified import stratified_points
from unipad.renderers.sampling.surface_interval import surface_interval, unisurf_delta
from unipad.types import RenderOutput

__all__ = ["UniSurfRenderer", "render_unisurf"]


def render_unisurf(
    query: RenderQuery,
    delta: torch.Tensor | float,
    n_samples: int = 72,
    n_importance: int = 24,
    n_march: int = 0,
    n_secant: int = 8,
    near: float = 1.0,
) -> RenderOutput:
    """Render rays through an occupancy field with UniSurf sampling and compositing.

    Args:
        query: the field (its ``sdf`` is the occupancy logit, occupied > 0), rays and outputs to
            render; colour queries the logit's gradient for the RGB MLP.
        delta: interval half-width around the surface, normalised units (float or scalar tensor).
        n_samples: uniform points over the ray; n_importance: points in the surface interval.
        n_march: 0 = root search on the uniform points; > 0 = on that many extra evenly spaced points.
        n_secant: regula-falsi refinement steps of the root.
        near: minimum ray distance, metres.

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
    field_fn, need_rgb, need_gradients = query.field_fn, query.need_rgb, query.need_gradients
    t_near, t_far, mask = query.interval(near)

    def evaluate(t: torch.Tensor) -> RaySamples:
        out = field_fn(query.points(t), query.directions, need_gradients, need_rgb)
        return RaySamples(t, out.sdf, out.rgb if need_rgb else None, out.gradients if need_gradients else None)

    def logit_at(t: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return field_fn(query.points(t), query.directions, False, False).sdf

    uniform = evaluate(stratified_points(t_near, t_far, n_samples, **query.rand))
    samples = uniform
    if n_importance > 0:
        if n_march > 0:
            t_coarse = stratified_points(t_near, t_far, n_march)
            coarse = logit_at(t_coarse)
        else:
            t_coarse, coarse = uniform.t, uniform.sdf.detach()
        t_root, has_root = first_crossing(t_coarse, coarse, logit_at, n_secant)
        half = torch.as_tensor(delta, dtype=t_near.dtype, device=t_near.device) / query.grid.scene_scale  # metres
        lo, hi = surface_interval(t_root, has_root, half, t_near, t_far)
        samples = merge_sorted(uniform, evaluate(stratified_points(lo, hi, n_importance, **query.rand)))
    weights, _ = weights_from_log_one_minus_alpha(F.logsigmoid(-samples.sdf))  # log(1 - sigmoid(l)) = logsigmoid(-l)
    weights = weights * mask[..., None].to(weights.dtype)
    return query.output(weights, samples.t, samples.rgb, samples.gradients)


class UniSurfRenderer(FieldRenderer):
    """UniSurf renderer of its field (the field's scalar output is read as occupancy logit).

    Args:
        field, near, single_jitter, depth_mode: the field (its scalar output is the occupancy
            logit) and the shared sampling arguments (see :class:`FieldRenderer`).
        n_samples: uniform points per ray.
        n_importance: points in the surface interval (S = n_samples + n_importance).
        n_march: 0 = root search on the uniform points; > 0 = extra no-gradient march points.
        n_secant: regula-falsi steps refining the root.
        delta_max, delta_min, delta_decay: interval half-width schedule (normalised units, per step).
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
        return {"delta": self.delta(), "n_march": self.n_march, "n_secant": self.n_secant}

    def advance(self) -> None:
        """One training forward done: the schedule's step k = ``steps_seen`` advances by one."""
        self.steps_seen += 1
