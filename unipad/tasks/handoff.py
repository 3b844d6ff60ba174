"""Loading a pre-training export into a fine-tuning model (the stage hand-off), as the tasks ask for it.

The file and the key-by-key load are :mod:`unipad.artifacts.handoff`'s; here the tasks' ``pretrained_parts`` are
expanded and the report is logged.

Part names are those of the export (``lidar_encoder``, ``camera_encoder``, ``fpn``,
``view_transform``, ``projection``). ``encoder`` is accepted as shorthand for every
``*_encoder`` part the model has, so the paper's Table 16 rows read
``pretrained_parts=[encoder]``, ``[encoder,fpn]``, ``[encoder,fpn,view_transform]``. ``all`` loads every part the
model has, ``projection`` and a detector's ``head`` included: the official fusion fine-tune's start, a merge of the
fine-tuned LiDAR and camera detectors (``python -m unipad.artifacts.merge_exports cam/finetuned.pt
lidar/finetuned.pt --prefer last --out merged.pt``, then ``pretrained=merged.pt pretrained_parts=all``).
"""
from __future__ import annotations

import logging
from collections.abc import Sequence

from torch import nn

from unipad.artifacts.handoff import LoadReport, load_pretrained

log = logging.getLogger("unipad")


FINETUNE_ONLY = ("projection", "head")  # parts a plain hand-off leaves fresh


def resolve_parts(parts: Sequence[str] | None, available: Sequence[str]) -> list[str]:
    """Expand the ``encoder`` and ``all`` shorthands; None = every available part except ``projection`` and ``head``.

    The pre-training projection is not loaded by default: the fine-tune has its own (paper),
    and ``share_projection`` / an explicit ``projection`` part asks for it; a detector's ``head`` comes only from a
    fine-tuned export, asked for by name or by ``all``.
    """
    if parts is None:
        return [p for p in available if p not in FINETUNE_ONLY]
    if isinstance(parts, str):
        parts = [parts]
    if list(parts) == ["all"]:
        return list(available)
    out: list[str] = []
    for p in parts:
        names = [a for a in available if a.endswith("_encoder")] if p == "encoder" else [p]
        if not names:
            raise ValueError(f"pretrained_parts: 'encoder' matches no encoder part of this model ({sorted(available)})")
        for n in names:
            if n not in available:
                raise ValueError(f"pretrained_parts: unknown part '{n}'; this model has {sorted(available)}")
            if n not in out:
                out.append(n)
    return out


def load_handoff(
    path: str | None, modules: dict[str, nn.Module], parts: Sequence[str] | None = None, strict: bool = True
) -> LoadReport | None:
    """Load ``parts`` of the export at ``path`` into ``modules`` (name -> module) and log the report.

    Returns None when ``path`` is None (training from scratch).
    """
    if path is None:
        return None
    names = resolve_parts(parts, list(modules))
    report = load_pretrained(path, modules, parts=names, strict=strict)
    log.info("pretrained %s\n%s", path, report.summary())
    return report
