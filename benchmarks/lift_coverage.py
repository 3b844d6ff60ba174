"""Lift coverage: the fraction of in-view voxels that the camera view transform reaches, per range band.

    python benchmarks/lift_coverage.py [--presets test cpu paper] [--transforms lss_aspp ...] [--candidates]
                                       [--out docs/results/lift_coverage.json]

For each preset (``modality=camera preset=<p>``, the real composed config) and each lifting view transform it
builds the preset's camera rig (the synthetic world of the composed ``data.world`` node; no rendering), the
transform itself (``instantiate(cfg.view_transform)``) and the feature-map sizes the camera branch would hand
it (images zero-padded to ``pad_divisor``, FPN level strides from ``encoder.out_indices``), then asks the
transform's own geometry code which voxels it reaches:

- LSS family (``lss_aspp``, ``bevdet``, ``bevdepth``): ``LSSViewTransform.lift_splat`` with uniform depth
  logits and a context of ones, i.e. the real frustum (``make_frustum`` / ``unproject_frustum``) and
  ``voxel_pool``; a voxel is reached when at least one frustum point falls into it.
- UVTR: ``UVTRViewTransform.forward`` on one-channel features of ones; a voxel is reached when its centre
  is sampled by at least one camera (inside the padded image, depth inside the bins).
- BEVFormer: ``BEVFormerViewTransform.reference_points``; a voxel is reached when its reference point is
  visible in at least one camera (its learned offsets sample around that point).

In-view voxel: a voxel whose centre projects into at least one camera's real (unpadded) image,
0 <= u < W and 0 <= v < H, at a camera z-depth inside the transform's depth range: [first bin, last bin]
for the transforms with depth bins, (depth_eps, inf) for BEVFormer. Range bands are the horizontal
distance sqrt(x^2 + y^2) of the voxel centre from the LiDAR origin (the ego), half-open [lo, hi) metres.
``--candidates`` adds CPU camera preset candidates (image sizes x stride 16 / 8 / 4, lss_aspp). Prints a table
and writes every row as JSON, plus ``cpu_min_0_32``: the lowest of the 0-10, 10-20 and 20-32 m fractions
of the current ``preset=cpu`` camera default.
"""
from __future__ import annotations

import argparse
import inspect
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import HydraException
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.errors import OmegaConfBaseException

from unipad.artifacts.checkpoint import atomic_path
from unipad.encoders.camera_branch import CameraBranch
from unipad.geometry import VolumeGrid, project_points
from unipad.view_transforms.bevformer import BEVFormerViewTransform
from unipad.view_transforms.lss import LSSViewTransform
from unipad.view_transforms.uvtr import UVTRViewTransform

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "results" / "lift_coverage.json"
PRESETS = ("test", "cpu", "paper")
TRANSFORMS = ("lss_aspp", "bevdet", "bevdepth", "uvtr", "bevformer")
BANDS_M: tuple[tuple[float, float], ...] = ((0.0, 10.0), (10.0, 20.0), (20.0, 32.0), (32.0, 54.0))
TARGET_BANDS = ("0-10", "10-20", "20-32")  # the bands of cpu_min_0_32
CANDIDATE_SIZES = ((96, 176), (128, 240), (160, 288), (192, 352))
# the lifted level's stride: 16 (stage 3 alone), 8 (stages 2-4, finest output), 4 (the 4-level FPN's level 0)
CANDIDATE_FPNS = ("stage3", "stage2", "default")


def band_name(lo: float, hi: float) -> str:
    """'0-10' for (0, 10)."""
    return f"{lo:g}-{hi:g}"


# ----------------------------------------------------------------------------- geometry


def in_view_mask(grid: VolumeGrid, lidar2img: torch.Tensor, image_hw: Sequence[int],
                 depth_range: tuple[float, float]) -> torch.Tensor:
    """Voxels whose centre some camera sees inside its image and depth range.

    Args:
        grid: the voxel grid (LiDAR frame, metres).
        lidar2img: [N, 4, 4] LiDAR frame -> homogeneous pixels of the real (unpadded) images.
        image_hw: (H, W) of the real images in pixels; pixel (r, c) covers [c, c+1) x [r, r+1).
        depth_range: (lo, hi) camera z-depth in metres, inclusive.

    Returns:
        [Z, Y, X] bool.
    """
    H, W = image_hw
    lo, hi = depth_range
    centres = grid.voxel_centres(dtype=lidar2img.dtype).reshape(-1, 3)
    uv, z = project_points(centres.expand(lidar2img.shape[0], -1, -1), lidar2img)  # [N, M, 2], [N, M]
    u, v = uv[..., 0], uv[..., 1]
    seen = (z >= lo) & (z <= hi) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    return seen.any(0).view(grid.shape_zyx)


def depth_range(vt: torch.nn.Module) -> tuple[float, float]:
    """The camera z-depth range (metres) a view transform lifts to: its bin range, or BEVFormer's (eps, inf)."""
    if isinstance(vt, BEVFormerViewTransform):
        return float(vt.depth_eps), math.inf
    if isinstance(vt, (LSSViewTransform, UVTRViewTransform)):
        return float(vt.bins[0]), float(vt.bins[-1])
    raise _unknown_transform(vt)


def _unknown_transform(vt: torch.nn.Module) -> ValueError:
    return ValueError(f"view_transform: {type(vt).__name__} is not a lifting transform this benchmark knows "
                      f"(expected LSSViewTransform, UVTRViewTransform or BEVFormerViewTransform)")


@torch.no_grad()
def reached_mask(vt: torch.nn.Module, lidar2img: torch.Tensor, padded_hw: tuple[int, int],
                 feature_hws: Sequence[tuple[int, int]]) -> torch.Tensor:
    """Voxels the view transform's own geometry reaches (see the module docstring).

    Args:
        vt: an LSSViewTransform (or subclass), a UVTRViewTransform built with in_channels = out_channels = 1
            and no volume convs, or a BEVFormerViewTransform.
        lidar2img: [N, 4, 4] float32 LiDAR frame -> homogeneous pixels.
        padded_hw: (H, W) of the padded images the transform sees (its ``image_hw``).
        feature_hws: (h, w) of every FPN level the branch hands the transform.

    Returns:
        [Z, Y, X] bool on ``vt.grid``.
    """
    l2i = lidar2img[None]  # [1, N, 4, 4]
    N = lidar2img.shape[0]
    if isinstance(vt, LSSViewTransform):
        h, w = feature_hws[vt.level]
        logits = torch.zeros(1, N, vt.bins.numel(), h, w)  # uniform depth: every bin gets 1 / D
        vol = vt.lift_splat(logits, torch.ones(1, N, 1, h, w), l2i, padded_hw)
        return vol[0, 0] > 0
    if isinstance(vt, UVTRViewTransform):
        if len(list(vt.convs.parameters())) > 0:  # conv3d_stack(C, 0) is an Identity
            raise ValueError("view_transform.num_convs: expected 0 for a UVTR coverage (its volume is read as a mask)")
        # one-channel features of ones: the volume is > 0 exactly where some camera samples the voxel centre
        feats = [torch.ones(1, N, 1, h, w) for h, w in feature_hws]
        return vt(feats, l2i, padded_hw).volume[0, 0] > 0
    if isinstance(vt, BEVFormerViewTransform):
        _, visible = vt.reference_points(l2i, padded_hw)  # [1, N, V]
        return visible[0].any(0).view(vt.grid.shape_zyx)
    raise _unknown_transform(vt)


def band_stats(grid: VolumeGrid, in_view: torch.Tensor, reached: torch.Tensor,
               bands: Sequence[tuple[float, float]] = BANDS_M) -> dict:
    """Coverage overall and per horizontal range band.

    Args:
        grid: the voxel grid of both masks.
        in_view, reached: [Z, Y, X] bool.
        bands: (lo, hi) horizontal ranges from the LiDAR origin in metres, half-open.

    Returns:
        {"overall": {...}, "bands": {"0-10": {...}, ...}, "reached_outside_view": int}; each {...} is
        {"fraction": covered / in_view (None when no voxel is in view), "in_view": int, "covered": int}.
    """
    xy = grid.voxel_centres()[..., :2]
    rng = xy.norm(dim=-1)  # [Z, Y, X] metres
    covered = in_view & reached

    def stats(sel: torch.Tensor) -> dict:
        n, c = int((in_view & sel).sum()), int((covered & sel).sum())
        return {"fraction": c / n if n else None, "in_view": n, "covered": c}

    return {
        "overall": stats(torch.ones_like(in_view)),
        "bands": {band_name(lo, hi): stats((rng >= lo) & (rng < hi)) for lo, hi in bands},
        "reached_outside_view": int((reached & ~in_view).sum()),
    }


def transform_coverage(vt: torch.nn.Module, lidar2img: torch.Tensor, image_hw: tuple[int, int],
                       padded_hw: tuple[int, int], feature_hws: Sequence[tuple[int, int]]) -> dict:
    """:func:`band_stats` of one view transform on its grid (``vt.grid``), a rig and its image sizes.

    Args:
        vt: the view transform.
        lidar2img: [N, 4, 4] float32 LiDAR frame -> homogeneous pixels.
        image_hw: (H, W) real images (the in-view test); padded_hw: what the transform sees.
        feature_hws: (h, w) of every FPN level.
    """
    in_view = in_view_mask(vt.grid, lidar2img, image_hw, depth_range(vt))
    return band_stats(vt.grid, in_view, reached_mask(vt, lidar2img, padded_hw, feature_hws))


# ----------------------------------------------------------------------------- composed config


def compose_camera(overrides: Sequence[str]) -> tuple[DictConfig, dict]:
    """The composed ``train`` config for ``modality=camera`` plus ``overrides`` (as ``python train.py`` sees it)
    and Hydra's group choices (e.g. ``{"view_transform": "lss_aspp", "fpn": "stage2", ...}``)."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["modality=camera", *overrides], return_hydra_config=True)
    choices = OmegaConf.to_container(cfg.hydra.runtime.choices)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg, choices


def pad_divisor(cfg: DictConfig) -> int:
    """The camera branch's image padding multiple: ``branches.camera.pad_divisor`` or the class default."""
    value = cfg.branches.camera.get("pad_divisor")
    if value is None:
        value = inspect.signature(CameraBranch).parameters["pad_divisor"].default
    return int(value)


def level_strides(cfg: DictConfig) -> list[int]:
    """Stride (pixels) of every FPN output: backbone stage i has stride 4 * 2**i (``encoder.out_indices``),
    the FPN keeps the stages from ``fpn.start_level`` on and adds stride-2 extra levels up to ``fpn.num_outs``."""
    strides = [4 * 2 ** int(i) for i in cfg.encoder.out_indices][int(cfg.fpn.get("start_level") or 0):]
    num_outs = cfg.fpn.get("num_outs")
    for _ in range(len(strides), int(num_outs or len(strides))):
        strides.append(strides[-1] * 2)
    return strides


def level_sizes(padded_hw: tuple[int, int], strides: Sequence[int]) -> list[tuple[int, int]]:
    """(h, w) of every FPN level of a padded image: H / stride (extra levels round up, like the FPN's pooling)."""
    return [(-(-padded_hw[0] // s), -(-padded_hw[1] // s)) for s in strides]


def camera_rig(cfg: DictConfig) -> tuple[torch.Tensor, tuple[int, int]]:
    """lidar2img [N, 4, 4] float32 (as the DataModule's batches carry it) and (H, W) of the composed world."""
    world_cfg = cfg.data.get("world")
    if world_cfg is None:
        raise ValueError(f"data={cfg.data.get('_target_')}: expected the synthetic world (a data.world node) "
                         f"for its camera rig")
    world = instantiate(world_cfg)
    return torch.from_numpy(world.rig.lidar2img).float(), tuple(int(v) for v in world.rig.image_size)


def coverage(cfg_overrides: list[str]) -> dict:
    """Lift coverage of the camera view transform that ``modality=camera <cfg_overrides>`` composes.

    Args:
        cfg_overrides: Hydra overrides, e.g. ``["preset=cpu", "view_transform=uvtr"]``.

    Returns:
        One row: overrides, view_transform_option / fpn_option (the composed group options),
        view_transform (class name), strides (px of the levels the transform reads),
        image_size / padded_size (H, W) px, feature_hw of those levels, depth_range_m, grid (pc_range,
        voxel_size, shape_zyx) and :func:`band_stats`' overall, bands, reached_outside_view.
    """
    cfg, choices = compose_camera(cfg_overrides)
    lidar2img, image_hw = camera_rig(cfg)
    d = pad_divisor(cfg)
    padded_hw = (-(-image_hw[0] // d) * d, -(-image_hw[1] // d) * d)
    strides = level_strides(cfg)
    sizes = level_sizes(padded_hw, strides)
    if issubclass(get_class(cfg.view_transform._target_), UVTRViewTransform):
        vt = instantiate(cfg.view_transform, in_channels=1, out_channels=1)  # fed one-channel features of ones
    else:
        vt = instantiate(cfg.view_transform)
    if isinstance(vt, LSSViewTransform):
        used = [vt.level]
    elif isinstance(vt, UVTRViewTransform) and vt.levels is not None:
        used = vt.levels
    else:
        used = list(range(len(strides)))
    lo, hi = depth_range(vt)
    grid: VolumeGrid = vt.grid
    row = {
        "overrides": ["modality=camera", *cfg_overrides],
        "view_transform_option": choices.get("view_transform"),
        "fpn_option": choices.get("fpn"),
        "view_transform": type(vt).__name__,
        "strides": [strides[i] for i in used],
        "image_size": list(image_hw),
        "padded_size": list(padded_hw),
        "feature_hw": [list(sizes[i]) for i in used],
        "depth_range_m": [lo, None if math.isinf(hi) else hi],
        "grid": {"pc_range": list(grid.pc_range), "voxel_size": list(grid.voxel_size),
                 "shape_zyx": list(grid.shape_zyx)},
    }
    row.update(transform_coverage(vt, lidar2img, image_hw, padded_hw, sizes))
    return row


def min_target_bands(row: dict) -> float | None:
    """The lowest fraction over the 0-10, 10-20 and 20-32 m bands (None when none has in-view voxels)."""
    vals = [row["bands"][b]["fraction"] for b in TARGET_BANDS if row["bands"][b]["fraction"] is not None]
    return min(vals) if vals else None


# ----------------------------------------------------------------------------- cases, table, CLI


def cases(presets: Sequence[str], transforms: Sequence[str], candidates: bool) -> list[tuple[str, list[str]]]:
    """(preset label, overrides) of every row: presets x transforms, then the CPU candidates."""
    # the paper's lift is the paper experiment's (a preset sets sizes only); UVTR reads the 4-level FPN (fpn=default)
    base = {p: ["experiment=paper_pretrain_camera"] if p == "paper" else [] for p in presets}
    out = [(p, [f"preset={p}", *base[p], f"view_transform={t}", *(["fpn=default"] if t == "uvtr" else [])])
           for p in presets for t in transforms]
    if candidates:
        out += [("cpu candidate", ["preset=cpu", f"data.world.image_size=[{h},{w}]", f"fpn={f}",
                                   "view_transform=lss_aspp"])
                for h, w in CANDIDATE_SIZES for f in CANDIDATE_FPNS]
    return out


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def table(rows: Sequence[dict]) -> str:
    """Markdown table of the rows (fractions in percent; in-view voxel counts per band in brackets)."""
    bands = [band_name(lo, hi) for lo, hi in BANDS_M]
    head = ["preset", "overrides", "view transform (class)", "stride px", "image H x W", "overall",
            *[f"{b} m" for b in bands]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        extra = [o for o in r["overrides"] if not o.startswith(("modality=", "preset="))]
        if "error" in r:
            lines.append("| " + " | ".join([r["preset"], " ".join(extra), f"error: {r['error']}"]
                                           + [""] * (len(head) - 3)) + " |")
            continue
        cells = [r["preset"], " ".join(extra), f"{r['view_transform_option']} ({r['view_transform']})",
                 "/".join(map(str, r["strides"])), "x".join(map(str, r["image_size"])), _pct(r["overall"]["fraction"]),
                 *[f"{_pct(r['bands'][b]['fraction'])} ({r['bands'][b]['in_view']})" for b in bands]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict:
    """Run the cases, print the table, write the JSON; returns what was written."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    ap.add_argument("--transforms", nargs="+", default=list(TRANSFORMS), choices=TRANSFORMS)
    ap.add_argument("--candidates", action="store_true", help="add the CPU camera preset candidates")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    for label, overrides in cases(args.presets, args.transforms, args.candidates):
        try:
            row = {"preset": label, **coverage(overrides)}
        except (ValueError, HydraException, OmegaConfBaseException) as exc:  # a case that does not compose or build:
            # recorded with its one-line reason, the other cases still run
            row = {"preset": label, "overrides": ["modality=camera", *overrides],
                   "error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}
            print(f"{' '.join(overrides)}: error: {row['error']}", flush=True)
        else:
            print(f"{' '.join(overrides)}: overall {_pct(row['overall']['fraction'])}, "
                  + ", ".join(f"{b} m {_pct(s['fraction'])}" for b, s in row["bands"].items()), flush=True)
        rows.append(row)
    cpu_default = coverage(["preset=cpu"])  # the preset's own view transform and FPN, whatever they are now
    result = {
        "command": "python benchmarks/lift_coverage.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "date": time.strftime("%Y-%m-%d"),
        "bands_m": [list(b) for b in BANDS_M],
        "cpu_min_0_32": min_target_bands(cpu_default),
        "cpu_default": {k: cpu_default[k] for k in ("view_transform_option", "fpn_option", "view_transform", "strides",
                                                    "image_size", "overall", "bands")},
        "rows": rows,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps(result, indent=1) + "\n")
    print()
    print(table(rows))
    print(f"\ncpu_min_0_32 = {_pct(result['cpu_min_0_32'])} ({cpu_default['view_transform']}, stride "
          f"{cpu_default['strides']}, {cpu_default['image_size']}); {result['wall_s']} s; wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
