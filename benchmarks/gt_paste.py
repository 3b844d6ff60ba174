"""GT-paste + CBGS (the paper's Table-1 tricks) on the LiDAR detector at CPU sizes: per-class AP with and without.

    python benchmarks/gt_paste.py [--work-dir outputs/gt_paste] [--seeds 0 1 2] [--steps 400] [--test-seed 4242]
        [--extra threads=1] [--report-only]

Two arms per seed, the same seed, data, labels and schedule (the gain study's LiDAR detection fine-tune,
``experiment=gain/default/lidar_det``: 40 labelled scenes x 8 frames of world seed 0, the centre head, every label):
  plain_s{S}   the official fine-tune augmentation (``augment_lidar=official_finetune``: rot +-0.785, scale 0.9-1.1,
               translation sigma 0.5 m, flips)
  paste_s{S}   the same + GT-paste from the training split's object database (``gt_paste=official``) + CBGS
               class-balanced resampling (``data.cbgs=true``)
Each detector is trained from scratch for ``--steps`` steps (no pre-training: the tricks are measured alone), then
scored by ``eval.py`` (devkit DetectionEval) on 8 scenes x 8 frames of a world seed no development run used
(``--test-seed``). Each finished job writes ``docs/results/gt_paste/<job>.json``; the report collates the
per-class AP of both arms and their paired differences per seed into ``docs/results/gt_paste.json``.
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from camera import run

from unipad.artifacts.checkpoint import atomic_path
from unipad.data.classes import DETECTION_CLASSES

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "gt_paste"
ARMS = {"plain": ["augment_lidar=official_finetune"],
        "paste": ["augment_lidar=official_finetune", "gt_paste=official", "data.cbgs=true"]}
# the test world: 8 held-out scenes of 8 frames of a seed no development run uses (as benchmarks/camera.py)
TEST_SCENES = ["data.version=v1.0-trainval", "data.train_scenes=1", "data.val_scenes=8"]
METRICS = ["val/NDS", "val/mAP", *(f"val/AP_{c}" for c in DETECTION_CLASSES)]


def job_overrides(name: str, steps: int) -> list[str]:
    """train.py overrides of job ``name`` (``plain_s0``, ``paste_s2``)."""
    arm, _, seed = name.partition("_s")
    if arm not in ARMS or not seed.isdigit():
        raise ValueError(f"job {name!r}: expected <arm>_s<seed> with arm one of {sorted(ARMS)}")
    return ["experiment=gain/default/lidar_det", f"seed={seed}", f"trainer.max_steps={steps}", *ARMS[arm]]


def run_job(name: str, work: Path, steps: int, test_seed: int, extra: list[str]) -> dict:
    """Train (or reuse) ``name``, score it on the test world, write and return its result JSON."""
    folder = work / name
    wall = None
    if not (folder / "finetuned.pt").is_file():
        wall = run(["train.py", *job_overrides(name, steps), *extra, f"paths.run_dir={folder}",
                    f"hydra.run.dir={folder}", "resume=auto"], work / f"{name}.log")
    test = folder / "test"
    if not (test / "metrics.json").is_file():
        run(["eval.py", f"ckpt={folder / 'finetuned.pt'}", f"out={test}", f"data.seed={test_seed}", *TEST_SCENES,
             *extra], work / f"{name}.test.log")
    scored = json.loads((test / "metrics.json").read_text())
    scored = scored.get("metrics", scored)
    result = {"job": name, "overrides": job_overrides(name, steps), "train_wall_s": wall, "test_seed": test_seed,
              "val": json.loads((folder / "metrics.json").read_text()).get("last", {}),
              "test": {k: scored[k] for k in METRICS if k in scored}}
    RESULTS.mkdir(parents=True, exist_ok=True)
    with atomic_path(RESULTS / f"{name}.json") as tmp:
        Path(tmp).write_text(json.dumps(result, indent=1, sort_keys=True))
    return result


def report(results: dict[str, dict], out: Path) -> dict:
    """Per metric: each arm's mean over seeds and the paired differences paste - plain per seed."""
    seeds = sorted({n.partition("_s")[2] for n in results if n.startswith("plain_")}
                   & {n.partition("_s")[2] for n in results if n.startswith("paste_")}, key=int)
    rows = {}
    for m in METRICS:
        pairs = [(results[f"plain_s{s}"]["test"].get(m), results[f"paste_s{s}"]["test"].get(m)) for s in seeds]
        pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
        if not pairs:
            continue
        diffs = [b - a for a, b in pairs]
        rows[m] = {"plain": statistics.fmean(a for a, _ in pairs), "paste": statistics.fmean(b for _, b in pairs),
                   "diffs": diffs, "mean_diff": statistics.fmean(diffs),
                   "std_diff": statistics.stdev(diffs) if len(diffs) > 1 else None,
                   "seeds_paste_better": sum(d > 0 for d in diffs)}
    summary = {"seeds": [int(s) for s in seeds], "metrics": rows}
    with atomic_path(out) as tmp:
        Path(tmp).write_text(json.dumps(summary, indent=1, sort_keys=True))
    return summary


def table(summary: dict) -> str:
    lines = ["| metric (test) | plain | + GT-paste + CBGS | paired diff (per seed) | seeds better |", "|---|---|---|---|---|"]
    for m, r in summary["metrics"].items():
        diffs = ", ".join(f"{d:+.3f}" for d in r["diffs"])
        lines.append(f"| {m.removeprefix('val/')} | {r['plain']:.3f} | {r['paste']:.3f} | {r['mean_diff']:+.3f} "
                     f"({diffs}) | {r['seeds_paste_better']}/{len(r['diffs'])} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work-dir", type=Path, default=ROOT / "outputs" / "gt_paste")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--test-seed", type=int, default=4242)
    ap.add_argument("--extra", nargs="*", default=[], help="overrides that do not change a job, e.g. threads=1")
    ap.add_argument("--report-only", action="store_true", help="collate the committed job results only")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "gt_paste.json")
    args = ap.parse_args(argv)
    if args.test_seed < 1001 or args.test_seed in args.seeds:
        ap.error(f"--test-seed={args.test_seed}: expected a seed no development run uses (> 1000, not a --seeds value)")
    if not args.report_only:
        args.work_dir.mkdir(parents=True, exist_ok=True)
        for seed in args.seeds:
            for arm in ARMS:
                print(f"job {arm}_s{seed}", flush=True)
                run_job(f"{arm}_s{seed}", args.work_dir.resolve(), args.steps, args.test_seed, args.extra)
    results = {p.stem: json.loads(p.read_text()) for p in sorted(RESULTS.glob("*.json"))}
    print(table(report(results, args.out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
