"""Export unipad's pre-trained LiDAR encoder in mmdetection3d's key scheme (``.pth`` for ``load_checkpoint``).

Targets:

* ``sparse_encoder`` (default): mmdetection3d's ``SparseEncoder`` middle encoder with
  ``block_type='basicblock'`` (the CenterPoint nuScenes 0.075 m layout: ``encoder_channels``
  ((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128))). Our stem and levels map one to one onto
  ``conv_input`` and ``encoder_layers.encoder_layerN``. Our neck (``neck.0`` + ``neck_bn``: a 1x1x1
  projection to 256 channels on the unified grid) does not map: mmdetection3d's ``conv_out`` is a
  (3, 1, 1) kernel that strides z by 2 before the BEV collapse; those keys are left out and listed.
* ``unipad``: the official UniPAD / UVTR plugin scheme (``MaskSparseEncoderHD`` / ``SparseEncoderHD``
  with the 1x1x1 ``conv_out``, plus ``SECOND3D`` / ``SECOND3DFPN`` as ``pts_backbone`` / ``pts_neck`` when
  the file has a ``lidar_dense_encoder`` part): everything maps.

Sparse conv weights are written in spconv 1.x layout [kz, ky, kx, C_in, C_out] (mmcv's sparse ops; the
spconv 2.x loader of mmdetection3d >= 1.0 converts it) or, with ``sparse_layout="spconv2"``,
[C_out, kz, ky, kx, C_in].

Refused, with a one-line error naming the key or config value: a multi-scale neck for ``unipad``, a level
that does not halve every axis (``encoder.input_stride`` must be 2^(levels - 1) on every axis: mmdetection3d
strides every stage by 2 in z, y and x), a file without a ``lidar_encoder`` part, and an output path that
is the input file.
"""
from __future__ import annotations

import os
from pathlib import Path

import torch

import unipad
from unipad.artifacts.checkpoint import atomic_torch_save, check_not_an_input
from unipad.artifacts.export import read_pretrained
from unipad.interop.official import to_official

__all__ = ["TARGETS", "export_mmdet3d", "lidar_encoder_to_mmdet3d", "sparse_encoder_config"]

TARGETS = ("sparse_encoder", "unipad")


def _check_strides(config: dict | None, n_levels: int) -> None:
    """mmdetection3d strides every stage by 2 on every axis: so must ours (read from the run config)."""
    enc = (config or {}).get("encoder") or {}
    if "lidar_encoder" in (config or {}) and isinstance(config["lidar_encoder"], dict):
        enc = config["lidar_encoder"]  # modality=fusion names the LiDAR encoder lidar_encoder
    stride = enc.get("input_stride")
    want = [2 ** (n_levels - 1)] * 3
    if stride is not None and [int(s) for s in stride] != want:
        raise ValueError(f"encoder.input_stride={list(stride)}: the mmdet3d scheme needs {want} for {n_levels} levels "
                         "(every level halves z, y and x)")


def sparse_encoder_config(sd: dict[str, torch.Tensor], config: dict | None = None) -> dict:
    """An mmdetection3d ``SparseEncoder`` config that reproduces our sparse backbone's arithmetic.

    Channels come from the weights; ``sparse_shape`` (Z, Y, X of the input grid) from the run config when
    it has the grid. Padding 1 on every strided conv (as ours; the official UniPAD config pads z by 0 in
    the third one, on a 41-slice grid, see docs/interop.md).
    """
    levels = sorted({int(k.split(".")[1]) for k in sd if k.startswith("levels.")})
    blocks = {lv: len({k.split(".")[2] for k in sd if k.startswith(f"levels.{lv}.") and ".conv1." in k})
              for lv in levels}
    chans = [int(sd[f"levels.{lv}.{0 if lv == 0 else 1}.conv1.weight"].shape[0]) if blocks[lv] else None
             for lv in levels]
    enc_channels = [tuple([chans[lv]] * blocks[lv] + ([chans[lv + 1]] if lv + 1 < len(levels) else []))
                    for lv in levels]
    enc_paddings = [tuple([0] * blocks[lv] + ([1] if lv + 1 < len(levels) else [])) for lv in levels]
    cfg = {"type": "SparseEncoder", "in_channels": int(sd["stem.0.weight"].shape[-1]),
           "base_channels": int(sd["stem.0.weight"].shape[0]), "order": ("conv", "norm", "act"),
           "encoder_channels": tuple(enc_channels), "encoder_paddings": tuple(enc_paddings),
           "block_type": "basicblock"}
    enc = (config or {}).get("lidar_encoder") or (config or {}).get("encoder") or {}
    try:
        pc, vs, st = enc["pc_range"], enc["voxel_size"], enc["input_stride"]
        cfg["sparse_shape"] = [round((pc[5 - i] - pc[2 - i]) / (vs[2 - i] / st[2 - i])) for i in range(3)]
    except (KeyError, TypeError, IndexError):
        pass
    return cfg


def lidar_encoder_to_mmdet3d(
    sd: dict[str, torch.Tensor],
    target: str = "sparse_encoder",
    prefix: str = "pts_middle_encoder.",
    sparse_layout: str = "spconv1",
    dense: dict[str, torch.Tensor] | None = None,
    config: dict | None = None,
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Our ``lidar_encoder`` state dict -> mmdetection3d keys (under ``prefix``).

    Args:
        sd: the ``lidar_encoder`` part.
        target: "sparse_encoder" | "unipad" (see the module docstring).
        prefix: key prefix of the middle encoder in the detector (``middle_encoder.`` for a SECOND VoxelNet).
        sparse_layout: "spconv1" | "spconv2".
        dense: the ``lidar_dense_encoder`` part, written as ``pts_backbone.`` / ``pts_neck.`` for ``unipad``.
        config: the run config stored with the export (checks the input stride).

    Returns:
        (state dict, our keys left out with the reason, one line each).
    """
    if target not in TARGETS:
        raise ValueError(f"target={target!r}: expected one of {list(TARGETS)}")
    n_levels = len({k.split(".")[1] for k in sd if k.startswith("levels.")})
    _check_strides(config, n_levels)
    skipped: list[str] = []
    keep = dict(sd)
    if target == "sparse_encoder":
        for k in sorted(sd):
            if k.startswith(("neck.", "neck_bn.")):
                keep.pop(k)
                skipped.append(f"{k}: mmdet3d's SparseEncoder.conv_out is a (3, 1, 1) z-strided conv, "
                               "ours a 1x1x1 projection (not exported)")
    official = to_official({"lidar_encoder": keep}, sparse_layout)  # raises naming a key with no counterpart
    out = {prefix + k[len("pts_middle_encoder."):]: v for k, v in official.items()}
    if dense is not None:
        if target == "unipad":
            out.update(to_official({"lidar_dense_encoder": dense}, sparse_layout))
        else:
            skipped.append("lidar_dense_encoder (all keys): the dense 3D stage (UVTR's SECOND3D + SECOND3DFPN) is "
                           "not part of mmdet3d's core; use target=unipad")
    return out, skipped


def export_mmdet3d(
    pretrained: str | os.PathLike,
    out: str | os.PathLike,
    target: str = "sparse_encoder",
    prefix: str = "pts_middle_encoder.",
    sparse_layout: str = "spconv1",
) -> tuple[Path, list[str], dict]:
    """Read a unipad ``pretrained.pt`` and write ``{"state_dict": ..., "meta": ...}`` to ``out`` atomically.

    Returns (out path, skipped-key lines, meta).
    """
    check_not_an_input(out, [pretrained])  # writing it would replace the unipad export
    payload = read_pretrained(pretrained)
    parts = payload["parts"]
    if "lidar_encoder" not in parts:
        raise ValueError(f"pretrained={pretrained}: has no part 'lidar_encoder' (it has {sorted(parts)})")
    config = payload.get("config") if isinstance(payload.get("config"), dict) else None
    state, skipped = lidar_encoder_to_mmdet3d(parts["lidar_encoder"], target, prefix, sparse_layout,
                                              parts.get("lidar_dense_encoder"), config)
    meta = {"unipad_version": unipad.__version__, "source": str(pretrained), "target": target,
            "sparse_layout": sparse_layout, "skipped": skipped,
            "middle_encoder_config": sparse_encoder_config(parts["lidar_encoder"], config)}
    atomic_torch_save({"state_dict": state, "meta": meta}, out)
    return Path(out), skipped, meta
