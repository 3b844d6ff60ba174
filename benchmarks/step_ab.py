"""Interleaved A/B of whole training steps against an older checkout: the same job kinds, each tree's own code and
configs, one sitting.

    git worktree add --detach ../old COMMIT
    python benchmarks/step_ab.py --old ../old [--rounds 2] [--repeats 5] [--preset cpu] [--only NAME ...]
        [--new-precision bf16-mixed]

For each round, for each case of ``CASES``, the old tree then this one: a fresh process (``cwd`` and ``PYTHONPATH``
the tree, so it imports that tree's ``unipad`` and composes its ``conf/``) builds the task at ``--preset``, takes one
real batch of the synthetic world (no loader workers) and times ``--repeats`` steps after a warm-up: the training
loss as each task's ``training_step`` computes it, backward, AdamW step (lr 1e-5 on every trainable parameter: the
same optimizer cost in both trees, not the recipes' param groups). Best and median per tree, the ratio old / new of
the best over rounds. Needs only that both trees compose the case's overrides and have the same task methods
(``PretrainTask.shared_step``, ``DetectionTask.shared_step``, ``SegmentationTask.losses``; true since fe3bda2).

The cases run each tree's own preset: where a preset changed between the trees (the camera preset's 96 x 176 -> 192
x 352 images), the row compares different work, and the table says so only through the configs (compare them with
``python train.py ... --cfg job`` in both trees). ``--new-precision bf16-mixed`` runs this tree's steps under
``torch.autocast("cpu", torch.bfloat16)`` around the loss, as Lightning's ``trainer.precision=bf16-mixed`` does
(the old tree stays float32): the opt-in's speed against the old default. Prints a markdown table; ``--out`` writes
the rows as JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the fine-tunes without their training augmentation (fe3bda2 had none; the official fine-tune augmentations came
# later), so both trees step on the same frames where their data settings agree
NO_AUG = "data.train_transforms=[]"
CASES = {
    "LiDAR pre-training": ["modality=lidar"],
    "camera pre-training (convnext_nano)": ["modality=camera", "encoder=convnext_nano"],
    "LiDAR detection (center, gain lidar_det)": ["experiment=gain/default/lidar_det", NO_AUG],
    "LiDAR detection (uvtr)": ["task=detection", "modality=lidar", "data=synthetic_nuscenes", "head=uvtr", NO_AUG],
    "camera detection (center, gain cam_det)": ["experiment=gain/default/cam_det", NO_AUG],
    # the default centre head (six task groups, 36 sub-heads), as benchmarks/camera.py's fine-tunes run it
    "camera detection (center, 6 task groups: camera.py)": ["task=detection", "modality=camera",
                                                            "data=synthetic_nuscenes", "encoder=convnext_nano", NO_AUG],
    "LiDAR detection (center, 6 task groups)": ["task=detection", "modality=lidar", "data=synthetic_nuscenes", NO_AUG],
    "fusion detection (center, gain fusion_det)": ["experiment=gain/default/fusion_det", NO_AUG],
    "LiDAR segmentation (gain seg)": ["experiment=gain/default/seg", NO_AUG],
}


def measure(tree: Path, overrides: list[str], preset: str, repeats: int, bf16: bool = False) -> dict:
    """In this process, with ``tree``'s ``unipad`` imported: best / median step seconds and peak RSS of one case
    (``bf16``: the loss under bf16 autocast, backward and optimizer outside it)."""
    import resource

    import torch
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate

    import unipad  # registers the config resolvers

    GlobalHydra.instance().clear()
    # this tree's step.py for the per-task loss; imported after ``unipad``, so unipad's submodules still come from
    # ``tree`` (step.py puts its own tree first on sys.path, but a package's submodules follow its __path__)
    from step import step_loss
    with initialize_config_dir(config_dir=str(Path(tree).resolve() / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"preset={preset}", "paths.run_dir=/tmp/unipad-step-ab",
                                          "data.num_workers=0", "data.cache_dir=null", *overrides])
    dm = instantiate(cfg.data)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    task = instantiate(cfg.task).train()

    opt = torch.optim.AdamW([p for p in task.parameters() if p.requires_grad], lr=1e-5)
    times = []
    for i in range(repeats + 1):  # the first step warms up
        t0 = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = step_loss(task, batch, i)
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        times.append(time.perf_counter() - t0)
    timed = sorted(times[1:])
    return {"best_s": timed[0], "median_s": timed[len(timed) // 2], "threads": torch.get_num_threads(),
            "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
            "unipad": str(Path(unipad.__file__).resolve().parent), "bf16": bf16}


def run_case(tree: Path, overrides: list[str], preset: str, repeats: int, bf16: bool = False) -> dict:
    """``measure`` in a fresh process that imports ``tree``'s code (the script itself is this tree's)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", str(tree), json.dumps(overrides),
                          preset, str(repeats), str(int(bf16))], cwd=tree, env=env, capture_output=True, text=True,
                         check=False)
    if out.returncode != 0:
        raise SystemExit(f"error: step_ab: {tree} {overrides}: {(out.stderr.strip().splitlines() or [''])[-1]}")
    row = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(row["unipad"]) != (tree / "unipad").resolve():  # the case must have measured that tree's code
        raise SystemExit(f"error: step_ab: {tree} imported unipad from {row['unipad']}")
    return row


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        tree, overrides, preset, repeats, bf16 = argv[1:6]
        sys.path.insert(0, tree)
        print(json.dumps(measure(Path(tree), json.loads(overrides), preset, int(repeats), bool(int(bf16)))))
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", type=Path, required=True, help="the older checkout (a detached worktree)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--only", nargs="*", help=f"case names (default: all): {', '.join(CASES)}")
    p.add_argument("--out", type=Path, help="write the rows as JSON")
    p.add_argument("--new-precision", choices=("32-true", "bf16-mixed"), default="32-true",
                   help="this tree's steps in float32 or under bf16 autocast (the old tree: float32)")
    args = p.parse_args(argv)
    bf16 = args.new_precision == "bf16-mixed"
    old = args.old.resolve()
    if not (old / "unipad").is_dir() or not (old / "conf").is_dir():
        p.error(f"--old {args.old}: expected a checkout of this project (with unipad/ and conf/)")
    unknown = sorted(set(args.only or []) - set(CASES))
    if unknown:
        p.error(f"--only {unknown}: unknown case(s); expected names of CASES")
    cases = {k: v for k, v in CASES.items() if not args.only or k in args.only}
    rows: dict[str, dict[str, list[dict]]] = {name: {"old": [], "new": []} for name in cases}
    for _ in range(args.rounds):
        for name, overrides in cases.items():
            for side, tree in (("old", old), ("new", ROOT)):
                rows[name][side].append(run_case(tree, overrides, args.preset, args.repeats, bf16 and side == "new"))
                print(f"{name} {side}: {rows[name][side][-1]['best_s']:.3f} s", file=sys.stderr)
    print(f"\nstep A/B, preset={args.preset}, best of {args.repeats} per round, {args.rounds} rounds interleaved "
          f"(old = {old}, new = {ROOT}, new precision {args.new_precision})")
    print("| case | old best s (rounds) | new best s (rounds) | old / new | old / new peak RSS GiB |\n|---|---|---|---|---|")
    for name, r in rows.items():
        ob, nb = (min(x["best_s"] for x in r[s]) for s in ("old", "new"))
        old_s, new_s = (" / ".join(f"{x['best_s']:.3f}" for x in r[side]) for side in ("old", "new"))
        rss = "{:.2f} / {:.2f}".format(*(max(x["peak_rss_gib"] for x in r[s]) for s in ("old", "new")))
        print(f"| {name} | {old_s} | {new_s} | {ob / nb:.2f} | {rss} |")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"old": str(old), "new": str(ROOT), "preset": args.preset,
                                        "repeats": args.repeats, "new_precision": args.new_precision, "rows": rows},
                                       indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
