"""Pure drawing functions for the render panels (numpy + cv2, no torch, no Lightning).

Every image here is RGB ``uint8`` ``[H, W, 3]`` (row 0 at the top). Maps come in at the
rendered resolution ``[h, w]`` and are upsampled by an integer factor with nearest
neighbour, so one rendered pixel stays one solid block. Depths and errors are metres.

A depth row is ``ground truth | rendered | |error|`` with one shared turbo colour bar
(metres) under the first two panels and the error's own labelled bar under the third;
pixels without ground truth are ``NO_DATA`` grey, ground truth beyond the volume (never a
target) ``OUTSIDE`` light grey, sparse ground truth (projected LiDAR points) is drawn as dots,
the masked input region is outlined (and dotted inside) on the ground-truth panel only, and with dense
ground truth the rendered pixels that have no target are dimmed.
An RGB row is ``input with mask | rendered | target``, the masked region outlined on the input only.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

NO_DATA = (80, 80, 80)  # pixels without ground truth
OUTSIDE = (185, 185, 185)  # ground truth beyond the volume's box: rendering stops there, so it is no target
OUTLINE = (255, 0, 255)  # masked-input outline: magenta reads on every turbo colour and on grey
BACKGROUND = (255, 255, 255)
TEXT = (20, 20, 20)
HATCH = ((25, 25, 25), (110, 110, 110))  # masked image patches: dark fill, lighter diagonal lines
FONT = cv2.FONT_HERSHEY_SIMPLEX
GAP = 6  # px between panels
MASK_DOTS = 6  # px between the dots marking the inside of a masked region
DIM = 0.4  # rendered pixels without a target keep this share of their colour (the rest: NO_DATA grey)


# ----- colours -------------------------------------------------------------------------------
def turbo(values: np.ndarray, vmax: float, vmin: float = 0.0) -> np.ndarray:
    """Turbo colours of ``values`` (any shape) over [vmin, vmax] -> ``[..., 3]`` uint8 RGB.

    Values are clipped to the range (NaN counts as vmin) and quantised to cv2's 256 colormap
    levels (nearest level).
    """
    values = np.nan_to_num(np.asarray(values, dtype=np.float64), nan=vmin, posinf=vmax, neginf=vmin)
    span = max(float(vmax) - float(vmin), 1e-9)
    level = np.rint(np.clip((values - vmin) / span, 0.0, 1.0) * 255).astype(np.uint8)
    bgr = cv2.applyColorMap(level.reshape(-1, 1), cv2.COLORMAP_TURBO)
    return bgr[:, 0, ::-1].reshape(*values.shape, 3).copy()


def upscale_factor(width: int, min_width: int) -> int:
    """Smallest integer factor that makes ``width`` at least ``min_width`` pixels (>= 1)."""
    if width < 1:
        raise ValueError(f"width={width}: expected a positive panel width")
    return max(1, math.ceil(int(min_width) / int(width)))


def upsample(image: np.ndarray, k: int) -> np.ndarray:
    """Nearest-neighbour upsampling of ``[h, w, ...]`` by the integer factor ``k``."""
    return image.repeat(k, axis=0).repeat(k, axis=1)


# ----- footprints of ground-truth pixels ------------------------------------------------------
def gt_footprint(valid: np.ndarray, k: int, sparse: bool, depth: np.ndarray | None = None, dot: int = 5) -> np.ndarray:
    """Which rendered pixel each upsampled pixel shows: ``[h*k, w*k]`` int64 flat index, -1 = no data.

    Args:
        valid: [h, w] bool, the pixel has ground truth.
        k: upsampling factor.
        sparse: ground truth is scattered points (projected LiDAR): when ``dot > k`` each is drawn
            as a disc of diameter ``dot`` output pixels centred on its block; where discs overlap
            the nearer point (smaller ``depth``) wins. Otherwise (and for dense ground truth) every
            pixel is its plain k x k block.
        depth: [h, w] metres, the overlap priority of sparse points (default: index order).
        dot: dot diameter in output pixels.
    """
    h, w = valid.shape
    index = np.where(valid, np.arange(h * w).reshape(h, w), -1)
    if not sparse or dot <= k:  # a k x k block is already a dot this wide
        return upsample(index, k)
    out = np.full((h * k, w * k), -1, dtype=np.int64)
    rows, cols = np.nonzero(valid)
    if not len(rows):
        return out
    d = int(dot)
    # offsets (j, i) from a block's top-left corner whose pixel centres lie in the disc
    rng = np.arange(-d, d + k)
    j, i = np.meshgrid(rng, rng, indexing="ij")
    inside = (j + 0.5 - k / 2) ** 2 + (i + 0.5 - k / 2) ** 2 <= (d / 2) ** 2
    j, i = j[inside], i[inside]
    ys = (rows[:, None] * k + j[None]).ravel()
    xs = (cols[:, None] * k + i[None]).ravel()
    src = np.repeat(rows * w + cols, len(j))
    keep = (ys >= 0) & (ys < h * k) & (xs >= 0) & (xs < w * k)
    ys, xs, src = ys[keep], xs[keep], src[keep]
    prio = (depth.ravel() if depth is not None else np.arange(h * w, dtype=np.float64))[src]
    lin = ys * (w * k) + xs
    order = np.lexsort((prio, lin))  # by output pixel, nearest first
    first = np.unique(lin[order], return_index=True)[1]
    out.ravel()[lin[order][first]] = src[order][first]
    return out


def smooth_fill(values: np.ndarray, valid: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate sparse ``values`` [h, w] (read where ``valid``) over pixels within ``radius`` px of a valid one.

    Normalised convolution: a Gaussian (sigma = radius / 2) average of the valid values around
    each pixel, so the gaps between LiDAR scan lines get a smooth surface instead of a staircase.
    Valid pixels keep their own value. Returns (filled [h, w], filled_valid [h, w] bool); pixels
    farther than ``radius`` from every valid pixel stay as they were and invalid.
    """
    if not valid.any() or radius <= 0:
        return values.copy(), valid.copy()
    w = valid.astype(np.float64)
    sigma = max(float(radius) / 2, 0.5)
    num = cv2.GaussianBlur(np.where(valid, values, 0.0).astype(np.float64), (0, 0), sigma)
    den = cv2.GaussianBlur(w, (0, 0), sigma)
    dist = cv2.distanceTransform((~valid).astype(np.uint8), cv2.DIST_L2, 5)
    near = valid | ((dist <= radius) & (den > 1e-6))
    filled = np.where(valid, values, np.where(near, num / np.maximum(den, 1e-12), values))
    return filled, near


def paint(colours: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """[h, w, 3] colours gathered through a footprint [H, W] (-1 = ``NO_DATA``) -> [H, W, 3]."""
    flat = colours.reshape(-1, 3)
    out = flat[np.clip(footprint, 0, None)]
    out[footprint < 0] = NO_DATA
    return out


# ----- overlays ---------------------------------------------------------------------------------
def outline(mask: np.ndarray, thickness: int = 2) -> np.ndarray:
    """[H, W] bool: pixels of ``mask`` within ``thickness`` px of its border (image edges count as border)."""
    m = mask.astype(np.uint8)
    inner = cv2.erode(m, np.ones((3, 3), np.uint8), iterations=int(thickness), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return mask & ~inner.astype(bool)


def draw_outline(image: np.ndarray, mask: np.ndarray | None, thickness: int = 2, dots: int = 0) -> np.ndarray:
    """``image`` with the border of the upsampled ``mask`` [H, W] drawn in ``OUTLINE`` (in place, returned).

    ``dots > 0`` also marks the inside with single ``OUTLINE`` pixels every ``dots`` px (so the
    masked side of a line is obvious while the colours stay readable).
    """
    if mask is not None and mask.any():
        image[outline(mask, thickness)] = OUTLINE
        if dots > 0:
            lattice = np.zeros(mask.shape, bool)
            lattice[dots // 2 :: dots, dots // 2 :: dots] = True
            image[mask & lattice] = OUTLINE
    return image


def hatch(image: np.ndarray, region: np.ndarray, spacing: int = 8) -> np.ndarray:
    """``image`` with ``region`` [H, W] filled dark and crossed by diagonal lines (in place, returned)."""
    H, W = region.shape
    yy, xx = np.mgrid[:H, :W]
    lines = (yy + xx) % spacing < 2
    image[region & ~lines] = HATCH[0]
    image[region & lines] = HATCH[1]
    return image


# ----- text, bars, layout -----------------------------------------------------------------------
def text_strip(width: int, text: str, height: int = 22, scale: float = 0.5, align: str = "center") -> np.ndarray:
    """A ``BACKGROUND`` strip [height, width, 3] with ``text`` drawn in ``TEXT``."""
    strip = np.full((height, width, 3), BACKGROUND, np.uint8)
    (tw, th), _ = cv2.getTextSize(text, FONT, scale, 1)
    x = max(0, (width - tw) // 2) if align == "center" else 4
    cv2.putText(strip, text, (x, (height + th) // 2), FONT, scale, TEXT, 1, cv2.LINE_AA)
    return strip


def nice_ticks(vmax: float, vmin: float = 0.0, max_ticks: int = 6) -> np.ndarray:
    """Round tick values (steps of 1, 2 or 5 x 10^n) inside [vmin, vmax], at most ``max_ticks``."""
    span = max(float(vmax) - float(vmin), 1e-9)
    raw = span / max(1, max_ticks - 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(vmin / step - 1e-9) * step
    return np.arange(first, vmax + 1e-9 * span, step)


def bar_x(value: float, vmax: float, width: int, vmin: float = 0.0) -> int:
    """Column of ``value`` in a colour bar ``width`` px wide (column 0 = vmin, width-1 = vmax)."""
    t = (float(value) - vmin) / max(float(vmax) - vmin, 1e-9)
    return round(min(max(t, 0.0), 1.0) * (width - 1))


def colour_bar(width: int, vmax: float, label: str, vmin: float = 0.0, bar_height: int = 12) -> np.ndarray:
    """A labelled horizontal turbo bar: column x has the colour of ``vmin + x / (width-1) * (vmax - vmin)``.

    Returns [bar_height + 30, width, 3]: the bar on top (rows 0..bar_height-1), then tick marks and
    labels, with ``label`` (e.g. ``"depth [m]"``) after the last tick label.
    """
    values = vmin + np.arange(width) / max(width - 1, 1) * (vmax - vmin)
    out = np.full((bar_height + 30, width, 3), BACKGROUND, np.uint8)
    out[:bar_height] = turbo(values, vmax, vmin)[None]
    ticks = nice_ticks(vmax, vmin)
    step = ticks[1] - ticks[0] if len(ticks) > 1 else 1.0
    fmt = "{:.0f}" if step >= 1 else "{:.1f}" if step >= 0.1 else "{:.2f}"
    right = 0
    for t in ticks:
        x = bar_x(t, vmax, width, vmin)
        out[bar_height : bar_height + 4, x] = TEXT
        s = fmt.format(t)
        (tw, th), _ = cv2.getTextSize(s, FONT, 0.4, 1)
        tx = min(max(0, x - tw // 2), width - tw)
        if tx >= right:  # skip a label that would overlap the previous one
            cv2.putText(out, s, (tx, bar_height + 6 + th), FONT, 0.4, TEXT, 1, cv2.LINE_AA)
            right = tx + tw + 6
    lw = cv2.getTextSize(label, FONT, 0.4, 1)[0][0]
    cv2.putText(out, label, (max(0, width - lw), bar_height + 26), FONT, 0.4, TEXT, 1, cv2.LINE_AA)
    return out


def hstack(images: list[np.ndarray], gap: int = GAP) -> np.ndarray:
    """Images side by side (tops aligned, shorter ones padded below), ``gap`` px of background between."""
    H = max(im.shape[0] for im in images)
    parts = []
    for n, im in enumerate(images):
        if n:
            parts.append(np.full((H, gap, 3), BACKGROUND, np.uint8))
        pad = np.full((H - im.shape[0], im.shape[1], 3), BACKGROUND, np.uint8)
        parts.append(np.concatenate([im, pad], axis=0))
    return np.concatenate(parts, axis=1)


def vstack(images: list[np.ndarray]) -> np.ndarray:
    """Images one above the other (left aligned, narrower ones padded right)."""
    W = max(im.shape[1] for im in images)
    pad = lambda im: np.concatenate([im, np.full((im.shape[0], W - im.shape[1], 3), BACKGROUND, np.uint8)], 1)  # noqa: E731
    return np.concatenate([pad(im) for im in images], axis=0)


def legend(width: int, items: list[tuple[str, str]], note: str = "") -> np.ndarray:
    """One line of swatches, then ``note``; [22, width, 3].

    Items are (text, style) with style ``"no_data"`` / ``"outside"`` (filled ``NO_DATA`` /
    ``OUTSIDE``), ``"outline"`` (hollow ``OUTLINE`` square, one dot inside) or ``"hatch"``.
    """
    strip = np.full((22, width, 3), BACKGROUND, np.uint8)
    x = 4
    for text, style in items:
        if style == "hatch":
            region = np.zeros(strip.shape[:2], bool)
            region[5:18, x : x + 13] = True
            hatch(strip, region, spacing=5)
        else:
            colour = {"outline": OUTLINE, "no_data": NO_DATA, "outside": OUTSIDE}[style]
            cv2.rectangle(strip, (x, 5), (x + 12, 17), colour, 2 if style == "outline" else -1)
            if style == "outline":
                strip[10:13, x + 5 : x + 8] = OUTLINE  # the inside dot
        cv2.putText(strip, text, (x + 18, 15), FONT, 0.4, TEXT, 1, cv2.LINE_AA)
        x += 18 + cv2.getTextSize(text, FONT, 0.4, 1)[0][0] + 16
    if note:
        cv2.putText(strip, note, (x, 15), FONT, 0.4, TEXT, 1, cv2.LINE_AA)
    return strip


def _titled(panel: np.ndarray, title: str) -> np.ndarray:
    return np.concatenate([text_strip(panel.shape[1], title), panel], axis=0)


# ----- rows ---------------------------------------------------------------------------------------
def depth_row(
    gt: np.ndarray,
    has_gt: np.ndarray,
    pred: np.ndarray,
    masked: np.ndarray | None = None,
    in_volume: np.ndarray | None = None,
    *,
    sparse: bool = False,
    min_width: int = 352,
    max_depth: float | None = None,
    max_error: float | None = None,
    dot: int = 5,
    caption: str = "",
) -> np.ndarray:
    """``ground truth | rendered | |error|`` depth panels with colour bars and legend, RGB uint8.

    Args:
        gt: [h, w] ground-truth distance along each pixel's ray, metres (read where ``has_gt``).
        has_gt: [h, w] bool.
        pred: [h, w] rendered distance, metres.
        masked: [h, w] bool, the pixel's 3D point lies in a masked input region (outlined on the
            ground-truth panel), or None.
        in_volume: [h, w] bool, the ground-truth point lies inside the volume's box (a training
            target); other ground truth is drawn ``OUTSIDE`` on the ground-truth and error panels.
            None: all inside.
        sparse: ground truth is projected LiDAR points (drawn as dots of ``dot`` px).
        min_width: each panel is upsampled (nearest, integer factor) to at least this width.
        max_depth: top of the shared depth scale; default the 98th percentile of the ground truth
            inside the volume.
        max_error: top of the error scale; default a quarter of the depth scale.
        caption: a line above the row (e.g. which frame, camera and epoch).
    """
    h, w = gt.shape
    if any(a is not None and a.shape != (h, w) for a in (has_gt, pred, masked, in_volume)):
        raise ValueError(f"depth_row: gt, has_gt, pred, masked and in_volume must share shape {(h, w)}")
    k = upscale_factor(w, min_width)
    outside = np.zeros((h, w), bool) if in_volume is None else has_gt & ~in_volume
    known = gt[has_gt & ~outside]
    vmax = float(max_depth or (np.percentile(known, 98) if known.size else max(float(pred.max()), 1.0)))
    emax = float(max_error or 0.25 * vmax)
    foot = gt_footprint(has_gt, k, sparse, np.where(has_gt, gt, np.inf), dot)
    gt_col, err_col = turbo(gt, vmax), turbo(np.abs(pred - gt), emax)
    gt_col[outside] = err_col[outside] = OUTSIDE
    gt_panel, err_panel = paint(gt_col, foot), paint(err_col, foot)
    pred_col = turbo(pred, vmax)
    no_target = ~has_gt | outside
    if not sparse:  # dense ground truth: a rendered pixel without a target (sky, beyond the box) is dimmed
        pred_col[no_target] = (DIM * pred_col[no_target] + (1 - DIM) * np.asarray(NO_DATA)).astype(np.uint8)
    pred_panel = upsample(pred_col, k)
    draw_outline(gt_panel, None if masked is None else upsample(masked, k), dots=MASK_DOTS)
    gt_title = "ground truth (LiDAR points)" if sparse else "ground truth"
    panels = hstack([_titled(gt_panel, gt_title), _titled(pred_panel, "rendered"), _titled(err_panel, "|error|")])
    pw = gt_panel.shape[1]
    bars = hstack([colour_bar(2 * pw + GAP, vmax, f"depth [m], 0-{vmax:.3g}"),
                   colour_bar(pw, emax, f"|error| [m], 0-{emax:.3g}")])
    items = [("no ground truth", "no_data")]
    if outside.any():
        items.append(("ground truth outside the volume (no target)", "outside"))
    if masked is not None:
        items.insert(0, ("outlined, dotted inside: masked input (left panel)", "outline"))
    note = "rendered: dimmed where there is no target" if not sparse and no_target.any() else ""
    rows = [panels, bars, legend(panels.shape[1], items, note)]
    if caption:
        rows.insert(0, text_strip(panels.shape[1], caption, align="left"))
    return vstack(rows)


def rgb_row(
    image: np.ndarray,
    pred: np.ndarray,
    visible: np.ndarray | None = None,
    masked: np.ndarray | None = None,
    *,
    min_width: int = 352,
    caption: str = "",
) -> np.ndarray:
    """``input with mask | rendered | target`` colour panels, RGB uint8.

    Args:
        image: [h, w, 3] float in [0, 1], the camera image (the target).
        pred: [h, w, 3] float in [0, 1], the rendered colour.
        visible: [h, w] bool, the encoder saw the pixel (False = masked patch, drawn hatched), or None.
        masked: [h, w] bool, outlined on the input panel (as on the depth row's ground truth), or None.
        min_width, caption: as in :func:`depth_row`.
    """
    k = upscale_factor(image.shape[1], min_width)
    to8 = lambda a: upsample((np.clip(a, 0.0, 1.0) * 255 + 0.5).astype(np.uint8), k)  # noqa: E731
    target, rendered = to8(image), to8(pred)
    seen = target.copy()
    if visible is not None:
        hatch(seen, ~upsample(visible, k))
    draw_outline(seen, None if masked is None else upsample(masked, k), dots=MASK_DOTS)
    panels = hstack([_titled(seen, "input with mask"), _titled(rendered, "rendered"), _titled(target, "target")])
    items = []
    if visible is not None:
        items.append(("hatched: masked patches (what the encoder did not see)", "hatch"))
    if masked is not None:
        items.append(("outlined, dotted inside: masked input", "outline"))
    rows = [panels, legend(panels.shape[1], items)]
    if caption:
        rows.insert(0, text_strip(panels.shape[1], caption, align="left"))
    return vstack(rows)
