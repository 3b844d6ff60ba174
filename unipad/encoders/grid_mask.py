"""GridMask image augmentation (Chen et al. 2020) as the official UVTR / BEVFormer / DETR3D detectors apply it.

The official camera fine-tunes build ``GridMask(use_h=True, use_w=True, rotate=1, offset=False, ratio=0.5, mode=1,
prob=0.7)`` and, in training only, apply it to the normalised and padded images ``[B*N, 3, H, W]`` before the
backbone. One forward call:

1. with probability ``1 - prob`` the images pass unchanged;
2. a period ``d`` is drawn uniformly from the integers [2, H) (H = image height, as the official module; not
   min(H, W)), the stripe length is ``l = min(max(int(d * ratio + 0.5), 1), d - 1)`` and two phases
   ``st_h, st_w`` from [0, d);
3. on a canvas of ``int(1.5 H) x int(1.5 W)`` pixels, row stripes [d i + st_h, d i + st_h + l) for
   i = 0 .. canvas_h // d - 1 (``use_h``) and the same column stripes (``use_w``) are marked;
   ``base`` = 1 off every stripe, 0 on one;
4. ``base`` is rotated by an angle drawn from the integer degrees [0, rotate) (nearest neighbour about the canvas
   centre, 0 outside, as PIL's ``Image.rotate``; ``rotate=1`` always draws 0: no rotation), then the central H x W
   window is cut out;
5. ``mode=1`` inverts it: pixels on a stripe are kept and the (d - l) x (d - l) squares between stripes are
   zeroed, about (1 - ratio)^2 of the image (1/4 at ratio 0.5; more when a large period leaves the window's edge
   without a stripe: 0.28 on average over the draws at 928 x 1600; mode 0 zeroes the stripes instead);
6. kept pixels are unchanged, the others become 0 (``offset=True``: a uniform value in [-1, 1) per pixel instead).

One mask is drawn per call and shared by every image and channel of the batch (as the official module).
Randomness comes only from the given ``torch.Generator`` (or torch's global generator when None).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class GridMaskDraw:
    """The random draw of one GridMask call (pixels; degrees)."""

    d: int
    st_h: int
    st_w: int
    angle: int = 0


def _stripes(n: int, d: int, start: int, length: int, device: torch.device) -> torch.Tensor:
    """[n] bool: index k lies in [d i + start, d i + start + length) for some i in [0, n // d)."""
    k = torch.arange(n, device=device) - start
    return (k >= 0) & (k % d < length) & (torch.div(k, d, rounding_mode="floor") < n // d)


def rotate_nearest(mask: torch.Tensor, degrees: float) -> torch.Tensor:
    """Rotate a [h, w] mask counter-clockwise by ``degrees`` about its centre, nearest neighbour, 0 outside.

    The pixel-centre inverse mapping of PIL's ``Image.rotate`` (resample NEAREST, expand=False): output pixel
    (x, y) reads the input at floor of (cos t (x + .5 - cx) - sin t (y + .5 - cy) + cx,
    sin t (x + .5 - cx) + cos t (y + .5 - cy) + cy) with (cx, cy) = (w / 2, h / 2). PIL accumulates these
    coordinates incrementally, so a source coordinate that falls on a pixel boundary can round the other way
    there (under 1 % of the pixels at 45 degrees, none at multiples of 90 on a square mask).
    """
    if degrees % 360 == 0:
        return mask.clone()
    h, w = mask.shape
    t = math.radians(degrees)
    c, s = round(math.cos(t), 15), round(math.sin(t), 15)  # PIL rounds its matrix to 15 digits
    x = torch.arange(w, dtype=torch.float64, device=mask.device) + 0.5 - w / 2
    y = torch.arange(h, dtype=torch.float64, device=mask.device)[:, None] + 0.5 - h / 2
    xs = torch.floor(c * x - s * y + w / 2).long()
    ys = torch.floor(s * x + c * y + h / 2).long()
    inside = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    out = mask[ys.clamp(0, h - 1), xs.clamp(0, w - 1)]
    return torch.where(inside, out, torch.zeros((), dtype=mask.dtype, device=mask.device))


class GridMask(nn.Module):
    """Zero a rotated grid of squares of the normalised images in training; the identity in eval mode.

    Args:
        use_h: mark row stripes.
        use_w: mark column stripes.
        rotate: the angle is drawn from the integer degrees [0, rotate); 1 = never rotated (official).
        offset: replace the zeroed pixels by uniform noise in [-1, 1) instead of 0.
        ratio: stripe length as a fraction of the period (official 0.5), in (0, 1).
        mode: 0 = zero the stripes, 1 = zero the squares between them (official).
        prob: probability that a training call masks at all (official 0.7).
    """

    def __init__(self, use_h: bool = True, use_w: bool = True, rotate: int = 1, offset: bool = False,
                 ratio: float = 0.5, mode: int = 1, prob: float = 0.7) -> None:
        super().__init__()
        for name, v in (("use_h", use_h), ("use_w", use_w), ("offset", offset)):
            if not isinstance(v, bool):
                raise ValueError(f"GridMask: {name}={v!r}: expected true or false")
        if isinstance(rotate, bool) or int(rotate) != rotate or rotate < 1:
            raise ValueError(f"GridMask: rotate={rotate!r}: expected an integer >= 1 (degrees drawn from [0, rotate))")
        if not 0.0 < float(ratio) < 1.0:
            raise ValueError(f"GridMask: ratio={ratio}: expected a value in (0, 1)")
        if mode not in (0, 1):
            raise ValueError(f"GridMask: mode={mode!r}: expected 0 (zero the stripes) or 1 (zero the squares)")
        if not 0.0 <= float(prob) <= 1.0:
            raise ValueError(f"GridMask: prob={prob}: expected a probability in [0, 1]")
        self.use_h, self.use_w, self.offset = use_h, use_w, offset
        self.rotate, self.ratio, self.mode, self.prob = int(rotate), float(ratio), int(mode), float(prob)

    def length(self, d: int) -> int:
        """Stripe length in pixels for period ``d`` (the official rounding, clamped to [1, d - 1])."""
        return min(max(int(d * self.ratio + 0.5), 1), d - 1)

    def draw(self, height: int, generator: torch.Generator | None = None) -> GridMaskDraw | None:
        """The draw of one training call on images of ``height`` rows, or None (unmasked, probability 1 - prob)."""
        if height < 3:
            raise ValueError(f"GridMask: image height {height}: expected at least 3 rows (period drawn from [2, H))")
        if float(torch.rand((), generator=generator)) > self.prob:
            return None
        d = int(torch.randint(2, height, (), generator=generator))
        st_h = int(torch.randint(0, d, (), generator=generator))
        st_w = int(torch.randint(0, d, (), generator=generator))
        angle = int(torch.randint(0, self.rotate, (), generator=generator)) if self.rotate > 1 else 0
        return GridMaskDraw(d, st_h, st_w, angle)

    def keep_mask(self, hw: tuple[int, int], draw: GridMaskDraw, device: torch.device | str = "cpu") -> torch.Tensor:
        """[H, W] float32 mask of one draw: 1 = pixel kept, 0 = masked (the construction in the module docstring)."""
        h, w = int(hw[0]), int(hw[1])
        hh, ww = int(1.5 * h), int(1.5 * w)
        length = self.length(draw.d)
        rows = _stripes(hh, draw.d, draw.st_h, length, device) if self.use_h else torch.zeros(hh, dtype=torch.bool, device=device)
        cols = _stripes(ww, draw.d, draw.st_w, length, device) if self.use_w else torch.zeros(ww, dtype=torch.bool, device=device)
        base = (~(rows[:, None] | cols[None, :])).float()  # 1 off the stripes
        base = rotate_nearest(base, draw.angle)
        top, left = (hh - h) // 2, (ww - w) // 2
        base = base[top:top + h, left:left + w]
        return 1.0 - base if self.mode == 1 else base

    def forward(self, images: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Mask ``images`` [..., H, W] (normalised) in training; return them unchanged in eval mode."""
        if not self.training:
            return images
        if images.dim() < 2:
            raise ValueError(f"GridMask: images: expected [..., H, W], got shape {tuple(images.shape)}")
        h, w = images.shape[-2:]
        draw = self.draw(h, generator)
        if draw is None:
            return images
        keep = self.keep_mask((h, w), draw, images.device).to(images.dtype)
        if not self.offset:
            return images * keep
        noise = (2 * torch.rand(h, w, generator=generator) - 1).to(images.device, images.dtype)
        return images * keep + noise * (1 - keep)

    def extra_repr(self) -> str:
        return (f"use_h={self.use_h}, use_w={self.use_w}, rotate={self.rotate}, offset={self.offset}, "
                f"ratio={self.ratio}, mode={self.mode}, prob={self.prob}")
