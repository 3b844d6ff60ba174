"""Merge separately pre-trained exports into one hand-off file (the official fusion recipe).

    python -m unipad.artifacts.merge_exports camera/pretrained.pt lidar/pretrained.pt --out fusion_pretrained.pt

Parts are united by name (e.g. camera_encoder, fpn, view_transform from the first file and
lidar_encoder from the second). A part present in several inputs is an error unless
``--prefer first|last`` says which wins; each input's config is kept under its file name. Refused with
one line: an input with NaN/Inf weights, and ``--out`` naming one of the inputs.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from unipad.artifacts.checkpoint import check_not_an_input
from unipad.artifacts.export import export_payload, read_pretrained, write_export


def merge(paths: list[Path], prefer: str | None = None) -> dict:
    """The merged export of several (:mod:`unipad.artifacts.export`'s format, ``sources``: part -> input file);
    ``read_pretrained`` refuses an input with NaN/Inf weights."""
    parts, configs, sources = {}, {}, {}
    for path in paths:
        payload = read_pretrained(path)
        for name, sd in payload["parts"].items():
            if name in parts and prefer is None:
                raise ValueError(
                    f"part '{name}' is in both {sources[name]} and {path}; pass --prefer first|last to choose"
                )
            if name not in parts or prefer == "last":
                parts[name], sources[name] = sd, str(path)
        configs[str(path)] = payload.get("config")
    return export_payload(parts, {"merged_from": configs}, {}, sources=sources)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("inputs", nargs="+", type=Path, help="pretrained.pt files, merged in order")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--prefer", choices=["first", "last"], default=None, help="which input wins a part present twice")
    args = p.parse_args(argv)
    try:
        check_not_an_input(args.out, args.inputs, "--out")
        payload = merge(args.inputs, args.prefer)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    write_export(args.out, payload["parts"], payload["config"], sources=payload["sources"])
    print(f"wrote {args.out}: " + ", ".join(f"{k} <- {v}" for k, v in payload["sources"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
