"""Checkpoint converters (docs/interop.md).

    python convert.py from-official <official.pth> <out pretrained.pt> [--modality lidar|camera|fusion]
                                    [--experiment NAME] [--report report.txt] [--sparse-layout auto|spconv1|spconv2]
                                    [--allow-partial]
    python convert.py to-mmdet3d <pretrained.pt> <out.pth> [--target sparse_encoder|unipad] [--prefix P]
                                 [--sparse-layout spconv1|spconv2]

``from-official`` fills the paper preset's parts (``experiment=paper_pretrain_<modality>``, or ``--experiment``: a
vs0.1 camera checkpoint fills ``paper_abl_pretrain_camera``) from an official UniPAD checkpoint and prints the key
report; ``to-mmdet3d`` writes the LiDAR encoder of a unipad export in
mmdetection3d's key scheme. Bad input: one ``error: ...`` line on stderr, exit code 2 (among it: an output
path that is the input, a checkpoint that fills no encoder part of ``--modality``, NaN/Inf weights).
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

CONF = Path(__file__).resolve().parent / "conf"
EXIT_BAD_INPUT = 2


def paper_preset_modules(modality: str, overrides: list[str] | None = None, experiment: str | None = None):
    """(resolved config, part -> module) of ``experiment`` (default ``paper_pretrain_<modality>``), built on the
    meta device (shapes only, no memory): the parts each branch exports, plus the projection."""
    import torch
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    experiment = experiment or f"paper_pretrain_{modality}"
    if not experiment.replace("_", "").isalnum() or not (CONF / "experiment" / f"{experiment}.yaml").is_file():
        raise ValueError(f"--experiment={experiment}: no conf/experiment/{experiment}.yaml; expected an experiment "
                         f"name, e.g. paper_pretrain_{modality} (vs0.075) or paper_abl_pretrain_camera (vs0.1)")
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"experiment={experiment}", *(overrides or [])])
    GlobalHydra.instance().clear()
    log = logging.getLogger("unipad")
    level = log.level
    log.setLevel(logging.ERROR)  # the camera backbone warns about frozen stages without weights
    try:
        with torch.device("meta"):
            modules = {}
            for node in cfg.branches.values():
                modules.update(instantiate(node, mask=None).export_parts())
            modules["projection"] = instantiate(cfg.neck)
    finally:
        log.setLevel(level)
    # the model's nodes only: the full config interpolates Hydra's run paths, unset outside a run
    keys = ("grid", "encoder", "lidar_encoder", "dense3d", "lidar_dense", "fpn", "view_transform", "neck", "branches")
    config = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in keys if k in cfg}
    config["experiment"] = experiment
    return config, modules


def from_official_cmd(args) -> int:
    from unipad.artifacts.checkpoint import atomic_path, check_not_an_input
    from unipad.artifacts.export import write_export
    from unipad.interop.official import (
        MODALITY_PARTS,
        VIEW_TRANSFORM_UNUSED,
        from_official,
        read_official_checkpoint,
        target_shapes,
    )

    check_not_an_input(args.out, [args.official])
    if args.report:
        check_not_an_input(args.report, [args.official, args.out], "--report")
    state = read_official_checkpoint(args.official)
    config, modules = paper_preset_modules(args.modality, experiment=args.experiment)
    targets = target_shapes(modules)
    parts, report = from_official(state, targets, args.modality, args.sparse_layout)
    if args.report:
        with atomic_path(args.report) as tmp:
            tmp.write_text(report.text(targets))
    print(report.summary(targets))
    encoders = [p for p in MODALITY_PARTS[args.modality] if p.endswith("_encoder") and p in targets]
    if not any(p in parts for p in encoders):  # e.g. only the projection: an export that would fake a pre-training
        unused = sum(len(keys) for keys in report.unused.values())
        raise ValueError(f"{args.official}: no encoder part of --modality {args.modality} was filled "
                         f"({', '.join(f'{p}: 0 of {len(targets[p])} keys' for p in encoders)}; {unused} source keys "
                         "unused); not an official UniPAD checkpoint of that modality (another --modality?)")
    if not args.allow_partial:
        for why in report.unused:  # e.g. a vs0.1 checkpoint (SimpleDepth) into the vs0.075 lift: name the experiment
            if why.startswith(VIEW_TRANSFORM_UNUSED):
                raise ValueError(f"{args.official}: part 'view_transform' not converted: {why[len(VIEW_TRANSFORM_UNUSED):]}"
                                 "; --allow-partial writes the other parts")
        for part in [p for p in MODALITY_PARTS[args.modality] if p in parts or p in encoders]:
            missing = report.unfilled.get(part, [])
            if missing:
                raise ValueError(f"{args.official}: part '{part}' lacks {len(missing)} of its {len(targets[part])} keys "
                                 f"(e.g. {missing[0]}); --allow-partial writes it anyway")
        if report.mismatched:
            src, dst, got, want = report.mismatched[0]
            raise ValueError(f"{args.official}: {src} -> {dst} has shape {list(got)}, expected {list(want)} "
                             f"({len(report.mismatched)} mismatches); --allow-partial leaves them out")
    source = {"file": str(args.official), "format": "official UniPAD (mmdet3d 0.17)", "modality": args.modality}
    write_export(args.out, parts, config, converted_from=source)
    print(f"wrote {args.out}: parts {sorted(parts)}")
    return 0


def to_mmdet3d_cmd(args) -> int:
    from unipad.interop.mmdet3d import export_mmdet3d

    out, skipped, meta = export_mmdet3d(args.pretrained, args.out, args.target, args.prefix, args.sparse_layout)
    for line in skipped:
        print(f"not exported: {line}")
    print(f"wrote {out} (target {args.target}); middle encoder config: {meta['middle_encoder_config']}")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="convert.py", description="unipad checkpoint converters (docs/interop.md)")
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("from-official", help="official UniPAD checkpoint -> unipad pretrained.pt")
    a.add_argument("official")
    a.add_argument("out")
    a.add_argument("--modality", choices=["lidar", "camera", "fusion"], default="fusion")
    a.add_argument("--experiment", help="the unipad experiment whose modules are filled (default "
                   "paper_pretrain_<modality>; a vs0.1 camera checkpoint: paper_abl_pretrain_camera)")
    a.add_argument("--report", help="write the full key report here")
    a.add_argument("--sparse-layout", choices=["auto", "spconv1", "spconv2"], default="auto")
    a.add_argument("--allow-partial", action="store_true", help="write parts even with unfilled / mismatched keys")
    a.set_defaults(run=from_official_cmd)
    b = sub.add_parser("to-mmdet3d", help="unipad pretrained.pt -> mmdetection3d .pth (LiDAR encoder)")
    b.add_argument("pretrained")
    b.add_argument("out")
    b.add_argument("--target", choices=["sparse_encoder", "unipad"], default="sparse_encoder")
    b.add_argument("--prefix", default="pts_middle_encoder.")
    b.add_argument("--sparse-layout", choices=["spconv1", "spconv2"], default="spconv1")
    b.set_defaults(run=to_mmdet3d_cmd)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, FileNotFoundError, KeyError, OSError) as e:
        msg = (str(e).strip().splitlines() or [type(e).__name__])[0]
        print(f"error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    raise SystemExit(main())
