"""3D Gaussian splatting of the unified volume at the sampled pixels (the ``renderer=gaussian`` option).

Per ray: K = ``n_samples + n_importance`` anchor points, stratified over [max(near, box entry), box exit]
(the same sample budget as NeuS; Gaussians need no importance pass, so all anchors are stratified).
The :class:`~unipad.fields.gaussian_field.GaussianField` predicts one Gaussian per anchor from the
trilinearly looked-up volume feature: offset, scale, rotation, opacity and colour. The Gaussians
project into the ray's own pinhole camera (axis = the ray, focal length 1), their 2D footprints are
evaluated at the ray's pixel and composited front to back in order of depth, as in 3D Gaussian
splatting (:mod:`unipad.renderers.splatting`). Depth = sum w z / sum w over the Gaussians' depths z,
colour = sum w c (the same contract and losses as the SDF renderers).

Named approximation: a ray composites the Gaussians anchored on it. In a full-image rasteriser
a Gaussian also covers neighbouring pixels; with sparse sampled pixels (a few thousand of a
frame's millions) the neighbours' Gaussians lie many footprints away and would contribute little.

Backends: ``"torch"`` (default, any device; autograd, with the projection, or with ``recompute="all"`` the
whole forward, recomputed in backward chunk by chunk of rays to save memory) and ``"gsplat"`` (CUDA only:
gsplat's rasteriser with one 1 x 1-pixel camera per ray, focal length 1 px, the pixel centre on the ray).
The gsplat backend returns the composited depth and colour but not per-Gaussian weights:
``weights`` and ``t_mid`` are then [B, R, 1] (the accumulation and the depth).
"""
from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch.utils.checkpoint import checkpoint

from unipad.fields.gaussian_field import GaussianField, GaussianParams
from unipad.fields.sdf_field import PreparedVolume
from unipad.renderers.base import FieldRenderer, RenderQuery
from unipad.renderers.compositing import interval_midpoints
from unipad.renderers.sampling.stratified import stratified_edges
from unipad.renderers.splatting import composite_sorted, ray_frames, splat_alpha
from unipad.types import RenderOutput

__all__ = ["BACKENDS", "RECOMPUTE", "GaussianFn", "GaussianRenderer", "render_gaussian"]

BACKENDS = ("torch", "gsplat")

# gaussian_fn(anchors [B, R, K, 3] metres, view dirs [B, R, 3], need_rgb) -> GaussianParams
GaussianFn = Callable[[torch.Tensor, torch.Tensor, bool], GaussianParams]


def render_gaussian(
    query: RenderQuery,
    n_samples: int = 72,
    n_importance: int = 24,
    near: float = 1.0,
    eps2d: float = 1e-6,
    near_plane: float = 0.01,
    backend: str = "torch",
    recompute: str = "splat",
) -> RenderOutput:
    """Render rays by splatting the Gaussians predicted at their anchors.

    Args:
        query: ``field_fn`` is a :data:`GaussianFn`; rays and outputs to render (``need_gradients``
            is not supported: Gaussians have no SDF).
        n_samples, n_importance: K = n_samples + n_importance stratified anchors per ray.
        near: minimum ray distance of the anchors, metres.
        eps2d: 2D dilation of every footprint, rad^2 (see :func:`unipad.renderers.splatting.project`).
        near_plane: Gaussians whose depth is below this (metres) are skipped.
        backend: "torch" or "gsplat" (CUDA).
        recompute: what the torch backend recomputes in backward instead of keeping: "splat" (the
            projection) or "all" (lookup, MLP and projection; least memory, the forward runs twice).

    Returns:
        RenderOutput: depth [B, R] metres, weights [B, R, K] and t_mid [B, R, K] (the Gaussians' weights
        and depths in depth order), accumulation [B, R], rgb [B, R, 3] or None. Rays that miss the
        grid box (or are not valid) have all weights 0 and depth 0.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}: expected one of {BACKENDS}")
    if recompute not in RECOMPUTE:
        raise ValueError(f"recompute={recompute!r}: expected one of {RECOMPUTE}")
    if query.need_gradients:
        raise ValueError("need_gradients: the Gaussian renderer has no SDF gradients (no eikonal term)")
    t_near, t_far, mask = query.interval(near)
    t, _ = interval_midpoints(stratified_edges(t_near, t_far, n_samples + n_importance, **query.rand))
    if backend == "gsplat":
        return _render_gsplat(query, query.field_fn(query.points(t), query.directions, query.need_rgb), mask, eps2d,
                              near_plane)
    alphas, depths, colours = _splat(query, t, eps2d, recompute)
    weights, z, order = composite_sorted(alphas, depths, (depths > near_plane) & mask[..., None])
    rgb = None
    if query.need_rgb:
        rgb = colours.gather(-2, order[..., None].expand(*order.shape, 3))
    return query.output(weights, z, rgb, None)


RECOMPUTE = ("splat", "all")
CHUNK_RAYS = 512  # rays per chunk recomputed in backward


def _splat(
    query: RenderQuery, t: torch.Tensor, eps2d: float, recompute: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """(alphas [B, R, K] at the pixels, depths [B, R, K] metres, colours [B, R, K, 3] or None) of the Gaussians
    predicted at distances t [B, R, K] along the rays.

    Under autograd, intermediates are recomputed in backward chunk by chunk of ``CHUNK_RAYS`` rays instead of
    kept: ``recompute="splat"`` the projection's ~100 elementwise [B, R, K] intermediates (the field's
    activations are kept), ``"all"`` also the lookup and the field's MLP (only the volume is kept; the
    forward runs twice).
    """
    frames = ray_frames(query.directions)

    def field(sl: slice) -> GaussianParams:
        pts = query.origins[:, sl, None, :] + t[:, sl, :, None] * query.directions[:, sl, None, :]
        return query.field_fn(pts, query.directions[:, sl], query.need_rgb)

    def splat(g: GaussianParams, sl: slice) -> tuple[torch.Tensor, torch.Tensor]:
        return splat_alpha(g.means, g.quats, g.scales, g.opacities, query.origins[:, sl], frames[:, sl], eps2d)

    def both(sl: slice) -> tuple[torch.Tensor, ...]:
        g = field(sl)
        return (*splat(g, sl), *(() if g.rgb is None else (g.rgb,)))

    everything = slice(None)
    if not torch.is_grad_enabled():
        outs = [both(everything)]
    else:
        chunks = [slice(i, i + CHUNK_RAYS) for i in range(0, t.shape[1], CHUNK_RAYS)]
        if recompute == "all":
            outs = [checkpoint(both, sl, use_reentrant=False) for sl in chunks]
        else:
            g = field(everything)

            def splat_chunk(means, quats, scales, opacities, sl):
                return splat(GaussianParams(means, scales, quats, opacities), sl)

            outs = [(*checkpoint(splat_chunk, g.means[:, sl], g.quats[:, sl], g.scales[:, sl], g.opacities[:, sl],
                                 sl, use_reentrant=False), *(() if g.rgb is None else (g.rgb[:, sl],)))
                    for sl in chunks]
    cat = [torch.cat(parts, 1) for parts in zip(*outs)]
    return cat[0], cat[1], cat[2] if query.need_rgb else None


def _render_gsplat(
    query: RenderQuery, gauss: GaussianParams, mask: torch.Tensor, eps2d: float, near_plane: float
) -> RenderOutput:
    """The same splatting through gsplat's CUDA rasteriser: every ray is a 1 x 1 image of its own camera."""
    if not gauss.means.is_cuda:
        raise ValueError("renderer.backend=gsplat: needs CUDA tensors; use backend=torch on CPU")
    try:
        from gsplat import rasterization
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise ImportError("renderer.backend=gsplat: the gsplat package is not installed (pip install gsplat)") from e
    B, R, K, _ = gauss.means.shape
    frames = ray_frames(query.directions).reshape(B * R, 3, 3)
    view = torch.zeros(B * R, 1, 4, 4, dtype=frames.dtype, device=frames.device)
    view[:, 0, :3, :3] = frames
    view[:, 0, :3, 3] = -(frames @ query.origins.reshape(B * R, 3, 1))[..., 0]
    view[:, 0, 3, 3] = 1.0
    ks = torch.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]], dtype=frames.dtype, device=frames.device)
    opac = gauss.opacities * mask[..., None].to(gauss.opacities.dtype)  # missed rays: nothing to composite
    colours = gauss.rgb if query.need_rgb else torch.zeros_like(gauss.means)
    out, alpha, _ = rasterization(
        gauss.means.reshape(B * R, K, 3), gauss.quats.reshape(B * R, K, 4), gauss.scales.reshape(B * R, K, 3),
        opac.reshape(B * R, K), colours.reshape(B * R, K, 3), view, ks.expand(B * R, 1, 3, 3), width=1, height=1,
        near_plane=near_plane, eps2d=eps2d, render_mode="RGB+ED" if query.need_rgb else "ED", packed=False,
    )  # fmt: skip
    out, acc = out.reshape(B, R, -1), alpha.reshape(B, R)
    depth = torch.where(acc > 0, out[..., -1], torch.zeros_like(acc))
    return RenderOutput(
        depth=depth, weights=acc[..., None], accumulation=acc, t_mid=depth[..., None],
        rgb=out[..., :3] if query.need_rgb else None,
    )  # fmt: skip


class GaussianRenderer(FieldRenderer):
    """Gaussian splatting renderer of its Gaussian field.

    Args:
        field: the :class:`GaussianField` (the ``field`` group's ``gaussian`` option).
        n_samples, n_importance: K = n_samples + n_importance anchors per ray (both stratified).
        near: minimum ray distance, metres.
        eps2d: footprint dilation, rad^2 (> 0): the low-pass filter of 3D Gaussian splatting.
        single_jitter: one stratified jitter per ray instead of one per anchor.
        depth_mode: "normalized" (sum(w z) / sum(w), as gsplat's expected depth) or "sum".
        backend: "torch" (any device), "gsplat" (CUDA: gsplat's rasteriser) or "auto" (gsplat
            on CUDA when it imports, torch otherwise).
        recompute: "splat" or "all": what the torch backend recomputes in backward (see :func:`render_gaussian`).
    """

    def __init__(
        self,
        field: GaussianField,
        n_samples: int = 72,
        n_importance: int = 24,
        near: float = 1.0,
        eps2d: float = 1e-6,
        single_jitter: bool = True,
        depth_mode: str = "normalized",
        backend: str = "torch",
        recompute: str = "splat",
    ):
        if recompute not in RECOMPUTE:
            raise ValueError(f"recompute={recompute!r}: expected one of {RECOMPUTE}")
        if not (eps2d > 0 and math.isfinite(eps2d)):
            raise ValueError(f"eps2d={eps2d}: expected a finite dilation > 0 (rad^2)")
        if backend not in (*BACKENDS, "auto"):
            raise ValueError(f"backend={backend!r}: expected one of {(*BACKENDS, 'auto')}")
        super().__init__(field, n_samples, n_importance, near, single_jitter, depth_mode)
        self.eps2d, self.backend, self.recompute = float(eps2d), backend, recompute

    def field_fn(self, prepared: PreparedVolume) -> GaussianFn:
        """The Gaussian field as a pure function of anchor points."""

        def fn(anchors: torch.Tensor, dirs: torch.Tensor, rgb: bool) -> GaussianParams:
            return self.field.query(prepared, anchors, dirs if rgb else None, rgb)

        return fn

    render_fn = staticmethod(render_gaussian)

    def resolved_backend(self, device: torch.device) -> str:
        """The backend used on ``device`` ("auto" -> gsplat on CUDA when importable)."""
        if self.backend != "auto":
            return self.backend
        if device.type != "cuda":
            return "torch"
        try:
            import gsplat  # noqa: F401
        except ImportError:
            return "torch"
        return "gsplat"

    def render_args(self) -> dict:
        """Keyword arguments of ``render_gaussian`` set by this module."""
        device = next(self.field.parameters()).device
        return {"eps2d": self.eps2d, "backend": self.resolved_backend(device), "recompute": self.recompute}
