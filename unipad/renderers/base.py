"""What every renderer shares: the call contract, chunked rendering, input checks.

A renderer receives its neural field (``self.field``, the ``field`` config group:
:class:`unipad.fields.sdf_field.SDFField`, or the Gaussian renderer's
:class:`unipad.fields.gaussian_field.GaussianField`) and names its pure render function (``render_fn``)
and the keyword arguments it sets (``render_args``); this base turns that into ``forward(volume, rays, ...)``
and ``render_chunked`` with identical behaviour for NeuS, VolSDF, UniSurf and the Gaussian renderer.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from unipad.fields.sdf_field import PreparedVolume
from unipad.geometry import VolumeGrid
from unipad.renderers.compositing import DEPTH_MODES, composite, expected_depth
from unipad.renderers.sampling.interval import ray_interval
from unipad.types import FieldOutput, RayBundle, RenderOutput, VoxelVolume

__all__ = ["FieldFn", "FieldRenderer", "RenderQuery", "check_rays"]

# field_fn(points [B, R', K, 3] metres, view dirs [B, R', 3], need_gradients, need_rgb) -> FieldOutput
FieldFn = Callable[[torch.Tensor, torch.Tensor, bool, bool], FieldOutput]


@dataclass
class RenderQuery:
    """What a pure render function (``render_neus``, ``render_volsdf``, ``render_unisurf``, ``render_gaussian``)
    renders.

    Attributes:
        field_fn: for the SDF renderers a :data:`FieldFn`: (points [B, R', K, 3] metres, view directions
            [B, R', 3], need_gradients, need_rgb)
            -> FieldOutput with sdf [B, R', K] (normalised units: SDF, or UniSurf's occupancy logit),
            gradients [B, R', K, 3] (d sdf / d x_n) and rgb [B, R', K, 3] when requested (R' = R, or
            packed samples): the neural field or an analytic one in tests. The Gaussian renderer's is a
            ``GaussianFn`` (see :mod:`unipad.renderers.gaussian`).
        grid: the volume grid (rays are clipped to its box; its scene_scale normalises lengths).
        origins: [B, R, 3] metres; directions: [B, R, 3] unit vectors.
        valid: [B, R] bool, False rays render zero weights (padding); None = all valid.
        need_rgb: composite colour.
        need_gradients: also return the field gradients at the samples (eikonal term).
        jitter, generator, single_jitter: random sample positions (training), their random stream,
            one offset per ray instead of one per sample.
        depth_mode: "normalized" (official: sum(w t) / sum(w), clipped to the ray's samples) or "sum"
            (see :func:`unipad.renderers.compositing.expected_depth`).
    """

    field_fn: FieldFn
    grid: VolumeGrid
    origins: torch.Tensor
    directions: torch.Tensor
    valid: torch.Tensor | None = None
    need_rgb: bool = False
    need_gradients: bool = False
    jitter: bool = False
    generator: torch.Generator | None = None
    single_jitter: bool = True
    depth_mode: str = "normalized"

    @property
    def rand(self) -> dict:
        """The jitter keyword arguments of the samplers."""
        return {"jitter": self.jitter, "generator": self.generator, "single_jitter": self.single_jitter}

    def interval(self, near: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(t_near [B, R], t_far [B, R] metres, mask [B, R]): the rays' box interval; mask = hit and valid."""
        t_near, t_far, hit = ray_interval(self.grid, self.origins, self.directions, near)
        return t_near, t_far, hit if self.valid is None else hit & self.valid

    def points(self, t: torch.Tensor) -> torch.Tensor:
        """Sample points [B, R, K, 3] (metres) at distances t [B, R, K]."""
        return self.origins[..., None, :] + t[..., None] * self.directions[..., None, :]

    def output(
        self,
        weights: torch.Tensor,
        t: torch.Tensor,
        rgb: torch.Tensor | None,
        gradients: torch.Tensor | None,
        t_depth: torch.Tensor | None = None,
        depth_clip: str = "ray",
        rays: torch.Tensor | None = None,
    ) -> RenderOutput:
        """RenderOutput from weights [B, R, S] (zero on masked rays) at t [B, R, S], with the sample
        colours [B, R, S, 3] composited and gradients [B, R, S, 3] kept where the query asks for them.

        The depth is composited from ``t_depth`` [B, R, S] (None: t) and clipped per ``depth_clip``
        ("ray" or "frame", over the rays where ``rays`` [B, R] is True; see
        :func:`unipad.renderers.compositing.expected_depth`).
        """
        t_d = t if t_depth is None else t_depth
        return RenderOutput(
            depth=expected_depth(weights, t_d, self.depth_mode, depth_clip, rays),
            weights=weights,
            accumulation=weights.sum(-1),
            t_mid=t,
            rgb=composite(weights, rgb) if self.need_rgb else None,
            gradients=gradients if self.need_gradients else None,
        )


def check_rays(volume: VoxelVolume, rays: RayBundle) -> None:
    """One-line ValueError unless rays are [B, R, 3] origins and directions for the volume's batch."""
    b = volume.features.shape[0]
    if rays.origins.dim() != 3 or rays.origins.shape[0] != b or rays.origins.shape[-1] != 3:
        raise ValueError(f"rays.origins: expected [B={b}, R, 3], got {tuple(rays.origins.shape)}")
    if rays.directions.shape != rays.origins.shape:
        raise ValueError(f"rays.directions: expected {tuple(rays.origins.shape)}, got {tuple(rays.directions.shape)}")


class FieldRenderer(nn.Module):
    """Base of the renderers: holds the field and the sampling arguments every renderer shares.

    Subclasses set ``render_fn`` and ``render_args``.

    Args:
        field: the neural field queried at the samples (the ``field`` config group; ``prepare(volume)``
            and ``query(prepared, ...)``), kept as
            ``self.field``: its parameters are the ``field.*`` entries of the renderer's state_dict.
        n_samples: stratified samples per ray (>= 1).
        n_importance: samples added near the surface (>= 0).
        near: minimum ray distance, metres.
        single_jitter: one stratified jitter per ray instead of one per sample.
        depth_mode: "normalized" (official) or "sum" (the paper's plain sum of w t).
    """

    def __init__(
        self,
        field: nn.Module,
        n_samples: int,
        n_importance: int,
        near: float,
        single_jitter: bool,
        depth_mode: str,
    ) -> None:
        super().__init__()
        if n_samples < 1:
            raise ValueError(f"n_samples={n_samples}: expected >= 1")
        if n_importance < 0:
            raise ValueError(f"n_importance={n_importance}: expected >= 0")
        if near < 0 or not math.isfinite(near):
            raise ValueError(f"near={near}: expected a finite distance >= 0 (metres)")
        if depth_mode not in DEPTH_MODES:
            raise ValueError(f"depth_mode={depth_mode!r}: expected one of {DEPTH_MODES}")
        self.field = field
        self.n_samples, self.n_importance, self.near = int(n_samples), int(n_importance), float(near)
        self.single_jitter = bool(single_jitter)
        self.depth_mode = depth_mode

    def field_fn(self, prepared: PreparedVolume) -> FieldFn:
        """The field as a pure function of sample points (what the ``render_*`` functions take)."""

        def fn(pts: torch.Tensor, dirs: torch.Tensor, grads: bool, rgb: bool) -> FieldOutput:
            return self.field.query(prepared, pts, dirs if rgb else None, grads, rgb)

        return fn

    # the module's pure render function: render_fn(query, n_samples=, n_importance=, near=,
    # **render_args()) -> RenderOutput
    render_fn: Callable[..., RenderOutput]

    def render_args(self) -> dict:
        """The renderer's own keyword arguments of ``render_fn`` (sharpness, sampler settings, ...)."""
        raise NotImplementedError

    def advance(self) -> None:
        """Called after every training-mode forward (a step of a schedule); nothing by default."""

    def _render(
        self,
        prepared: PreparedVolume,
        origins: torch.Tensor,
        directions: torch.Tensor,
        valid: torch.Tensor | None,
        need_rgb: bool,
        need_gradients: bool,
        generator: torch.Generator | None,
    ) -> RenderOutput:
        """Render origins/directions [B, R, 3] (valid [B, R]) through the prepared volume."""
        query = RenderQuery(
            self.field_fn(prepared), prepared.grid, origins, directions, valid=valid, need_rgb=need_rgb,
            need_gradients=need_gradients, jitter=self.training, generator=generator,
            single_jitter=self.single_jitter, depth_mode=self.depth_mode,
        )  # fmt: skip
        return type(self).render_fn(
            query, n_samples=self.n_samples, n_importance=self.n_importance, near=self.near, **self.render_args()
        )

    def forward(
        self,
        volume: VoxelVolume,
        rays: RayBundle,
        need_rgb: bool = False,
        generator: torch.Generator | None = None,
        need_gradients: bool = False,
    ) -> RenderOutput:
        """Render ``rays`` through ``volume``; in training mode, then :meth:`advance`.

        Args:
            volume: features [B, C, Z, Y, X] on its grid.
            rays: origins/directions [B, R, 3] (LiDAR frame, metres, unit directions), valid [B, R].
            need_rgb: composite colour (the RGB MLP needs the field's gradient).
            generator: random stream of the sampling jitter (training mode only; evaluation mode
                samples deterministically).
            need_gradients: also return field gradients at the samples (eikonal term).

        Returns:
            RenderOutput with depth [B, R] metres, weights/t_mid [B, R, S], accumulation [B, R],
            rgb [B, R, 3] when requested.
        """
        check_rays(volume, rays)
        prepared = self.field.prepare(volume)
        out = self._render(prepared, rays.origins, rays.directions, rays.valid, need_rgb, need_gradients, generator)
        if self.training:
            self.advance()
        return out

    @torch.no_grad()
    def render_chunked(
        self, volume: VoxelVolume, rays: RayBundle, chunk_rays: int = 8192, need_rgb: bool = False
    ) -> RenderOutput:
        """Deterministic rendering of many rays in chunks of ``chunk_rays`` (no autograd graph).

        Used for full-image visualisation; returns the same fields as :meth:`forward`
        (``gradients`` None); runs in evaluation mode and restores the training flag.
        """
        if chunk_rays < 1:
            raise ValueError(f"chunk_rays={chunk_rays}: expected >= 1")
        check_rays(volume, rays)
        prepared = self.field.prepare(volume)
        was_training = self.training
        self.eval()
        try:
            outs = []
            n = rays.origins.shape[1]
            for start in range(0, n, chunk_rays):
                sl = slice(start, min(n, start + chunk_rays))
                outs.append(self._render(prepared, rays.origins[:, sl], rays.directions[:, sl], rays.valid[:, sl],
                                         need_rgb, False, None))
        finally:
            self.train(was_training)

        def cat(name: str) -> torch.Tensor:
            return torch.cat([getattr(o, name) for o in outs], 1)

        return RenderOutput(depth=cat("depth"), weights=cat("weights"), accumulation=cat("accumulation"),
                            t_mid=cat("t_mid"), rgb=cat("rgb") if need_rgb else None)
