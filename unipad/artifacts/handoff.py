"""The stage hand-off: named parts of an export (:mod:`unipad.artifacts.export`) loaded into modules.

:func:`load_pretrained` loads parts into ``{part name: nn.Module}`` and reports key by key (:class:`LoadReport`).
The tasks reach it through :func:`unipad.tasks.handoff.load_handoff` (their ``pretrained`` / ``pretrained_parts``);
the camera backbone's ``encoder.init=stage`` calls it directly.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from torch import nn

from unipad.artifacts.export import read_pretrained


@dataclass
class LoadReport:
    """What a hand-off load did, per part: missing and unexpected keys, shape mismatches, and the keys
    that are new at fine-tuning (``fresh``: missing but named optional by the module, kept at their init)."""

    loaded: list[str] = field(default_factory=list)
    missing: dict[str, list[str]] = field(default_factory=dict)
    fresh: dict[str, list[str]] = field(default_factory=dict)
    unexpected: dict[str, list[str]] = field(default_factory=dict)
    mismatched: dict[str, list[str]] = field(default_factory=dict)

    def summary(self) -> str:
        lines = [f"loaded parts: {', '.join(self.loaded) or 'none'}"]
        for title, d in (("missing", self.missing), ("new at fine-tuning (kept at init)", self.fresh),
                         ("unexpected", self.unexpected), ("shape mismatch", self.mismatched)):
            for part, keys in d.items():
                if keys:
                    lines.append(f"  {part}: {len(keys)} {title} key(s), e.g. {keys[:3]}")
        return "\n".join(lines)


def load_pretrained(
    path: str | os.PathLike, modules: dict[str, nn.Module], parts: list[str] | None = None, strict: bool = True
) -> LoadReport:
    """Load selected parts of a hand-off file into ``modules`` (name -> module).

    A module may name key prefixes that exist only at fine-tuning (``handoff_optional_prefixes``, e.g. the
    view transforms' volume convs: ``("convs.",)``); such keys are reported as ``fresh``, never as missing.

    Args:
        parts: part names to load (default: every name in ``modules``).
        strict: fail on missing keys or shape mismatches (unexpected keys are reported only).
    """
    payload = read_pretrained(path)
    report = LoadReport()
    for name in parts if parts is not None else list(modules):
        if name not in modules:
            raise ValueError(f"pretrained.parts: unknown part '{name}'; this model has {sorted(modules)}")
        if name not in payload["parts"]:
            raise ValueError(f"pretrained={path}: has no part '{name}' (it has {sorted(payload['parts'])})")
        src, module = payload["parts"][name], modules[name]
        own = module.state_dict()
        optional = tuple(getattr(module, "handoff_optional_prefixes", ()))
        absent = sorted(set(own) - set(src))
        report.fresh[name] = [k for k in absent if optional and k.startswith(optional)]
        report.missing[name] = [k for k in absent if not (optional and k.startswith(optional))]
        report.unexpected[name] = sorted(set(src) - set(own))
        report.mismatched[name] = sorted(k for k in set(own) & set(src) if own[k].shape != src[k].shape)
        if strict and (report.missing[name] or report.mismatched[name]):
            raise ValueError(
                f"pretrained={path}: part '{name}' has {len(report.missing[name])} missing and "
                f"{len(report.mismatched[name])} shape-mismatched keys (e.g. "
                f"{(report.missing[name] + report.mismatched[name])[:3]}); set pretrained_strict=false to load anyway"
            )
        usable = {k: v for k, v in src.items() if k in own and own[k].shape == v.shape}
        module.load_state_dict(usable, strict=False)
        report.loaded.append(name)
    return report


__all__ = ["LoadReport", "load_pretrained"]
