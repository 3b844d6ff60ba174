"""VolSDF volume rendering of an SDF field on the unified volume (Yariv et al. 2021).

Density from the SDF: sigma = alpha_d * Psi_beta(-sdf) with alpha_d = 1 / beta and Psi_beta the
Laplace CDF (:func:`unipad.renderers.compositing.laplace_density`). beta is learnable,
beta = beta_min + |b|, in the normalised scene frame (metres * grid.scene_scale; the paper's
init 0.1 is 5.4 m at the paper grid's 1/54, 1.6 m at the cpu preset's 1/32).

Per ray: [near, far] = [max(near, box entry), box exit]; ``n_samples`` stratified intervals; their
``n_samples + 1`` edges are evaluated without gradient and the sampler adds ``n_importance``
edges (``sampling``):

* ``"error_bound"`` (default): VolSDF's error-bounded sampler: ``upsample_iters`` rounds of
  ``n_eval_samples`` new samples where the opacity error bound accumulates, a per-ray sampling
  beta+ >= beta found by bisection so that the bound is <= ``eps``, then ``n_importance`` samples
  by inverse CDF of the beta+ opacity. Differences from the paper: the initial set is the
  renderer's stratified edges (not a separate 128-sample set) and the final set is those edges plus
  the importance samples (instead of the importance samples plus random picks from the sampler's
  set), so every ray keeps uniform coverage; every ray runs all rounds (no early stop, so a ray's
  samples do not depend on its batch); intervals are evaluated at their midpoints. Defaults
  (32 samples x 3 rounds, VolSDF: 128 x up to 4) were chosen on analytic planes, where they
  match the continuous integral as closely as 64 x 4 (a few mm) with 96 instead of 256 extra
  no-gradient field evaluations per ray.
* ``"uniform_importance"``: the faithful simplification: no upsampling rounds; one bisection on the
  stratified edges picks the sampling beta+ (the error-bound-driven beta schedule), then the same
  inverse-CDF step. Cheaper (no extra field evaluations), coarser importance samples while beta is
  small compared with the stratified spacing.

Rendering: the S = n_samples + n_importance intervals between the sorted edges are evaluated at
their midpoints (with gradients tracked; colour and normals when asked), alpha_i = 1 - exp(-sigma_i
delta_i) (midpoint rule, delta in normalised units), weights w = T * alpha; depth = sum w t_mid
(metres), colour = sum w c, accumulation = sum w. Colour comes from the field's RGB MLP, which
takes the SDF gradient, so ``need_rgb`` queries normals.

:func:`render_volsdf` is the pure function behind the module: its :class:`RenderQuery` takes any
``field_fn`` (the neural field or an analytic SDF), so sampling and compositing can be tested
against known answers.
"""
from __future__ import annotations

import torch
from torch import nn

from unipad.fields.sdf_field import SDFField
from unipad.renderers.base import FieldRenderer, RenderQuery
from unipad.renderers.compositing import interval_midpoints, laplace_density, weights_from_log_one_minus_alpha
from unipad.renderers.sampling.error_bounded import error_bounded_samples
from unipad.renderers.sampling.stratified import stratified_edges
from unipad.types import RenderOutput

__all__ = ["SAMPLING_MODES", "VolSDFRenderer", "render_volsdf"]

SAMPLING_MODES = ("error_bound", "uniform_importance")


def render_volsdf(
    query: RenderQuery,
    beta: torch.Tensor | float,
    n_samples: int = 72,
    n_importance: int = 24,
    near: float = 1.0,
    sampling: str = "error_bound",
    n_eval_samples: int = 32,
    eps: float = 0.1,
    upsample_iters: int = 3,
    beta_iters: int = 10,
) -> RenderOutput:
    """Render rays through an SDF field with VolSDF density, sampling and compositing.

    Args:
        query: the field (``sdf``: SDF, normalised units, positive outside), rays and outputs to
            render; colour queries normals for the RGB MLP, gradients are taken at the interval
            midpoints.
        beta: Laplace scale, normalised units (scalar tensor for gradients, or float).
        n_samples: stratified intervals; n_importance: edges added by the sampler (>= 0).
        near: minimum ray distance, metres.
        sampling: "error_bound" or "uniform_importance" (module doc).
        n_eval_samples, eps, upsample_iters, beta_iters: error-bounded sampler settings.

    Returns:
        RenderOutput: depth [B, R] (metres), weights [B, R, S], accumulation [B, R], t_mid [B, R, S],
        rgb [B, R, 3] or None, gradients [B, R, S, 3] or None, with S = n_samples + n_importance.
        Rays that miss the grid box (or are not valid) have all weights 0.
    """
    if sampling not in SAMPLING_MODES:
        raise ValueError(f"sampling={sampling!r}: expected one of {SAMPLING_MODES}")
    scale = query.grid.scene_scale
    beta_t = torch.as_tensor(beta, dtype=query.origins.dtype, device=query.origins.device)
    t_near, t_far, mask = query.interval(near)
    edges = stratified_edges(t_near, t_far, n_samples, **query.rand)

    if n_importance > 0:

        def sdf_at(t: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                return query.field_fn(query.points(t), query.directions, False, False).sdf

        iters = upsample_iters if sampling == "error_bound" else 0
        extra, _ = error_bounded_samples(
            edges, sdf_at(edges), sdf_at, beta_t, n_importance, scale,
            n_eval=n_eval_samples, eps=eps, upsample_iters=iters, beta_iters=beta_iters, **query.rand,
        )  # fmt: skip
        edges = torch.sort(torch.cat([edges, extra], -1), dim=-1)[0]
    t_mid, deltas = interval_midpoints(edges)
    out = query.field_fn(query.points(t_mid), query.directions, query.need_gradients, query.need_rgb)
    sigma = laplace_density(out.sdf, beta_t)
    weights, _ = weights_from_log_one_minus_alpha(-sigma * (deltas * scale))
    weights = weights * mask[..., None].to(weights.dtype)
    return query.output(weights, t_mid, out.rgb, out.gradients)


class VolSDFRenderer(FieldRenderer):
    """VolSDF renderer of its field, with a learnable Laplace scale beta.

    Args:
        field, near, single_jitter, depth_mode: the field (an SDF) and the shared sampling
            arguments (see :class:`FieldRenderer`).
        n_samples: stratified intervals per ray.
        n_importance: edges added by the sampler (S = n_samples + n_importance intervals).
        init_beta: initial beta, normalised units (VolSDF: 0.1).
        beta_min: floor of beta = beta_min + |b| (normalised units, > 0).
        sampling: "error_bound" (VolSDF's sampler) or "uniform_importance" (module doc).
        n_eval_samples: samples added per error-bound upsampling round.
        eps: opacity error bound of the sampler.
        upsample_iters: upsampling rounds ("error_bound" only; every ray runs all of them).
        beta_iters: bisection steps for the sampling beta.
    """

    def __init__(
        self,
        field: SDFField,
        n_samples: int = 72,
        n_importance: int = 24,
        near: float = 1.0,
        init_beta: float = 0.1,
        beta_min: float = 1e-4,
        sampling: str = "error_bound",
        n_eval_samples: int = 32,
        eps: float = 0.1,
        upsample_iters: int = 3,
        beta_iters: int = 10,
        single_jitter: bool = True,
        depth_mode: str = "normalized",
    ):
        if sampling not in SAMPLING_MODES:
            raise ValueError(f"sampling={sampling!r}: expected one of {SAMPLING_MODES}")
        if not beta_min > 0:
            raise ValueError(f"beta_min={beta_min}: expected > 0 (normalised units)")
        if not init_beta > beta_min:
            raise ValueError(f"init_beta={init_beta}: expected > beta_min={beta_min}")
        if not eps > 0:
            raise ValueError(f"eps={eps}: expected an error bound > 0")
        for name, v in {"n_eval_samples": n_eval_samples, "beta_iters": beta_iters}.items():
            if v < 1:
                raise ValueError(f"{name}={v}: expected >= 1")
        if upsample_iters < 0:
            raise ValueError(f"upsample_iters={upsample_iters}: expected >= 0")
        super().__init__(field, n_samples, n_importance, near, single_jitter, depth_mode)
        self.beta_min = float(beta_min)
        self.beta_offset = nn.Parameter(torch.tensor(float(init_beta) - self.beta_min))  # b of beta_min + |b|
        self.sampling, self.n_eval_samples, self.eps = sampling, n_eval_samples, float(eps)
        self.upsample_iters, self.beta_iters = upsample_iters, beta_iters

    def beta(self) -> torch.Tensor:
        """Laplace scale beta = beta_min + |b|, normalised units (scalar tensor)."""
        return self.beta_min + self.beta_offset.abs()

    render_fn = staticmethod(render_volsdf)

    def render_args(self) -> dict:
        """Keyword arguments of ``render_volsdf`` set by this module (sampling, sharpness)."""
        return {
            "beta": self.beta(),
            "sampling": self.sampling,
            "n_eval_samples": self.n_eval_samples,
            "eps": self.eps,
            "upsample_iters": self.upsample_iters,
            "beta_iters": self.beta_iters,
        }


