"""The export file: ``pretrained.pt`` of a pre-training, ``finetuned.pt`` of a fine-tune, the converters' and merges'
outputs. One format, one writer (:func:`write_export`), one reader (:func:`read_pretrained`).

Format (``format_version`` 1)::

    {"format_version": 1, "unipad_version": str, "parts": {name: state_dict (CPU tensors)},
     "config": resolved run config (dict) or None, "metrics": {..., "global_step": int}, **extra}

``extra`` records where parts came from: ``converted_from`` (``convert.py from-official``), ``sources`` (a merge:
part -> input file). Part names: ``lidar_encoder`` (sparse backbone + multi-scale neck), ``lidar_dense_encoder``,
``camera_encoder``, ``fpn``, ``view_transform``, ``projection`` (the pre-training projection convs), a fine-tune's
head or renderer (``export_modules`` of the task).
"""
from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

import unipad
from unipad.artifacts import checkpoint
from unipad.artifacts.checkpoint import check_finite, non_finite_tensors, read_torch_file

log = logging.getLogger("unipad")

FORMAT_VERSION = 1

StateDict = Mapping[str, torch.Tensor]


def export_payload(parts: Mapping[str, StateDict], config: dict | None, metrics: dict | None = None,
                   **extra: Any) -> dict:
    """The file's dict (module docstring) of ``parts`` as given (no copy, no check)."""
    return {"format_version": FORMAT_VERSION, "unipad_version": unipad.__version__, "parts": dict(parts),
            "config": config, "metrics": metrics or {}, **extra}


def write_export(path: str | os.PathLike, parts: Mapping[str, StateDict], config: dict | None,
                 metrics: dict | None = None, *, where: str | None = None, refuse: str = "write", **extra: Any) -> Path:
    """Write an export of state dicts atomically (detached CPU copies); refuses a part with NaN/Inf weights with one
    ValueError ``"<where>: part '<name>' has non-finite weights in [...]; refusing to <refuse>"`` (``where``: the
    path unless given), writing nothing."""
    clean = {name: {k: v.detach().cpu() for k, v in sd.items()} for name, sd in parts.items()}
    for name, sd in clean.items():
        bad = non_finite_tensors(sd)
        if bad:
            raise ValueError(f"{where or path}: part '{name}' has non-finite weights in {bad[:3]}; refusing to {refuse}")
    # looked up at call time: a test makes the write die here, after the run's last checkpoint
    checkpoint.atomic_torch_save(export_payload(clean, config, metrics, **extra), path)
    return Path(path)


def export_pretrained(path: str | os.PathLike, modules: Mapping[str, nn.Module], config: dict | None,
                      metrics: dict | None = None) -> Path:
    """Write the modules' state dicts as an export (the run's ``pretrained.pt`` / ``finetuned.pt``)."""
    parts = {name: m.state_dict() for name, m in modules.items()}
    return write_export(path, parts, config, metrics, where=f"export {path}", refuse="export")


def check_export(payload: Any, path: str | os.PathLike, key: str = "pretrained") -> dict:
    """``payload`` (a loaded file) as an export, or one ValueError naming ``<key>=<path>``: not format 1 with
    ``parts``, or a part with NaN/Inf weights (with its first keys)."""
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION or "parts" not in payload:
        raise ValueError(f"{key}={path}: not a unipad export (expected format_version {FORMAT_VERSION} with 'parts')")
    for name, sd in payload["parts"].items():
        check_finite(sd, f"{key}={path}: part '{name}'")
    return payload


def read_pretrained(path: str | os.PathLike, key: str = "pretrained") -> dict:
    """Load and validate an export: one-line errors naming ``<key>=<file>`` (a missing, truncated or foreign file;
    a part with NaN/Inf weights, with its first keys)."""
    path = Path(path)
    payload = read_torch_file(path, key, corrupt="truncated or corrupt file of {size} bytes, not a readable torch "
                                                 "export ({reason})")
    return check_export(payload, path, key)


def exported_step(path: str | os.PathLike) -> int | None:
    """The ``global_step`` an export was written at, memory-mapped (no weight is read); None when there is no
    readable export with a step at ``path``."""
    try:
        return int(read_torch_file(path, "export", mmap=True)["metrics"]["global_step"])
    except Exception as e:  # noqa: BLE001 - missing, truncated, foreign or without a step: not a usable export
        log.debug("no usable export at %s: %s", path, e)
        return None


def weights_digest(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of an export's weights alone: every part's tensors, by part name and key, with dtype and shape.
    Two exports of the same weights have the same digest whatever else differs (the stored config names the run
    folder, so two identical trainings give two different files); one changed value changes it."""
    import hashlib

    digest = hashlib.sha256()
    parts = read_torch_file(path, "export", mmap=True)["parts"]
    for name in sorted(parts):
        for key in sorted(parts[name]):
            t = parts[name][key].detach().cpu()
            digest.update(f"{name}/{key}:{t.dtype}:{tuple(t.shape)};".encode())
            digest.update(t.contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


__all__ = ["FORMAT_VERSION", "check_export", "export_payload", "export_pretrained", "exported_step",
           "read_pretrained", "weights_digest", "write_export"]
