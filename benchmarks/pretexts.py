"""Does every pre-training objective learn at CPU sizes? Each arm's own validation loss before and after training.

    python benchmarks/pretexts.py [--work-dir outputs/pretexts] [--arms lidar/render lidar/occupancy ...]
        [--lidar-steps 160] [--camera-steps 160] [--stage2d-steps 96] [--extra threads=1]
        [--out docs/results/pretexts.json] [--report-only]

Arms (``ARMS``; conf/pretext/<objective>.yaml, docs/pretexts.md): rendering (UniPAD), occupancy (ALSO), mae
(GD-MAE / Voxel-MAE) and contrast (PPKT) on the LiDAR encoder; depth (DD3D) and rendering on the camera preset's
default encoder (convnext_nano, lss_aspp). Every arm of a modality is a real ``python train.py preset=cpu
modality=M pretext=O trainer.max_steps=N`` run into ``<work-dir>/<modality>_<objective>``: the same data (the
preset's synthetic world), seed, recipe and step budget (``--lidar-steps``: 160 = ``make train``'s 10 epochs x 16
steps; ``--camera-steps``), from the same random initialisation of the encoders. Contrast's frozen 2D network is
the export of a short ``experiment=pretrain2d_semantic encoder=convnext_nano`` run (``stage2d``, its own image
pool, ``--stage2d-steps``), made first: benchmarks/camera.py's ``semantic2d`` job with a step budget.

Per arm the objective's own validation loss (``optimized_metric``) and a readable metric (``METRIC``) are read from
the run's ``summary.json``: ``start`` = the validation before the first step (``validate_before_fit``, the randomly
initialised network), ``end`` = the last validation; the validation curve from ``metrics.json``. The entries (start,
end, steps, wall time, command) go to ``--out`` atomically (arms not run this time keep their earlier entry), and a
table is printed. A run folder whose ``pretrained.pt`` exists is reused whatever its budget was (the ``steps``
column says); an interrupted one resumes (resume=auto).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from camera import job_overrides as camera_job_overrides
from camera import run

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "pretexts.json"
# arm -> (modality, pretext option); the camera arms run on the camera preset's default encoder
ARMS = {
    "lidar/render": ("lidar", "render"),
    "lidar/occupancy": ("lidar", "occupancy"),
    "lidar/mae": ("lidar", "mae"),
    "lidar/contrast": ("lidar", "contrast"),
    "camera/depth": ("camera", "depth"),
    "camera/render": ("camera", "render"),
}
MODALITY = {"lidar": ["modality=lidar"], "camera": ["modality=camera", "encoder=convnext_nano"]}
# objective -> (readable validation metric, higher is better); the loss compared is the run's optimized_metric
METRIC = {"render": ("val/depth_abs_rel", False), "occupancy": ("val/occupancy_acc", True),
          "mae": ("val/chamfer_m", False), "contrast": ("val/contrast_top1", True), "depth": ("val/depth_abs_rel", False)}
STAGE2D = "stage2d"  # the run folder of contrast's 2D network


def arm_dir(work: Path, arm: str) -> Path:
    return work / arm.replace("/", "_")


def arm_overrides(arm: str, steps: int, work: Path) -> list[str]:
    """train.py overrides of ``arm`` (a key of ARMS) with a budget of ``steps`` optimizer steps."""
    if arm not in ARMS:
        raise ValueError(f"arm {arm!r}: expected one of {', '.join(ARMS)}")
    modality, pretext = ARMS[arm]
    # max_epochs high: the step budget decides (validation stays once per epoch)
    over = ["preset=cpu", *MODALITY[modality], f"pretext={pretext}", f"trainer.max_steps={steps}",
            "trainer.max_epochs=1000"]
    if pretext == "contrast":
        over.append(f"task.pretext.image_net.weights={arm_dir(work, STAGE2D) / 'pretrained.pt'}")
    return over


def stage2d_overrides(steps: int) -> list[str]:
    """The 2D stage of contrast's frozen network: benchmarks/camera.py's semantic2d job, ``steps`` steps."""
    return ["preset=cpu", *camera_job_overrides("semantic2d", ROOT), f"trainer.max_steps={steps}",
            "trainer.max_epochs=1000"]


def train(name: str, overrides: list[str], folder: Path, extra: list[str]) -> tuple[float | None, list[str]]:
    """Run (or reuse: its export exists) ``train.py overrides`` into ``folder``; (wall seconds or None, command)."""
    cmd = ["train.py", *overrides, *extra, f"paths.run_dir={folder}", f"hydra.run.dir={folder}", "resume=auto"]
    if (folder / "pretrained.pt").is_file():  # written at the very end of a run
        return None, cmd
    folder.parent.mkdir(parents=True, exist_ok=True)
    print(f"job {name}: python {' '.join(cmd)}", flush=True)
    return run(cmd, folder.parent / f"{folder.name}.log"), cmd


def entry(arm: str, folder: Path, wall_s: float | None, cmd: list[str]) -> dict:
    """The result of a finished arm run in ``folder``: its loss and metric at start and end, steps, curve."""
    summary = json.loads((folder / "summary.json").read_text())
    start, end = summary.get("start") or {}, summary.get("end") or {}
    if not start or not end:
        raise SystemExit(f"error: {folder / 'summary.json'}: expected 'start' and 'end' metrics (validate_before_fit "
                         "and a finished run)")
    history = json.loads((folder / "metrics.json").read_text()).get("history", [])
    loss = yaml.safe_load((folder / "config.yaml").read_text()).get("optimized_metric") or "val/loss"
    metric, higher = METRIC[ARMS[arm][1]]
    for key in (loss, metric):
        if key not in start or key not in end:
            raise SystemExit(f"error: {folder / 'summary.json'}: no {key} at start or end")
    return {"arm": arm, "modality": ARMS[arm][0], "pretext": ARMS[arm][1], "loss": loss,
            "start": start[loss], "end": end[loss], "improved": end[loss] < start[loss],
            "metric": metric, "metric_higher_is_better": higher, "metric_start": start[metric],
            "metric_end": end[metric],
            "metric_improved": end[metric] > start[metric] if higher else end[metric] < start[metric],
            "steps": int(history[-1]["step"]) if history else None, "wall_s": wall_s,
            "command": "python " + " ".join(str(c).replace(str(ROOT) + "/", "") for c in cmd),
            "curve": [{k: h[k] for k in ("step", loss, metric) if k in h} for h in history]}


def stage2d_entry(folder: Path, wall_s: float | None, cmd: list[str]) -> dict:
    """The 2D stage's own validation (per-pixel classes: ``val/miou``) at start and end, its wall time, command."""
    summary = json.loads((folder / "summary.json").read_text())
    start, end = summary.get("start") or {}, summary.get("end") or {}
    history = json.loads((folder / "metrics.json").read_text()).get("history", [])
    return {"metric": "val/miou", "start": start.get("val/miou"), "end": end.get("val/miou"),
            "steps": int(history[-1]["step"]) if history else None, "wall_s": wall_s,
            "command": "python " + " ".join(str(c).replace(str(ROOT) + "/", "") for c in cmd)}


def table(entries: dict[str, dict]) -> str:
    """Markdown table of the entries (one row per arm)."""
    rows = ["| arm | loss | start | end | beats start | metric | start | end | steps | wall s |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for arm, e in entries.items():
        wall = "-" if e.get("wall_s") is None else f"{e['wall_s']:.0f}"
        rows.append(f"| {arm} | `{e['loss']}` | {e['start']:.4g} | {e['end']:.4g} | {'yes' if e['improved'] else 'NO'} "
                    f"| `{e['metric']}` | {e['metric_start']:.4g} | {e['metric_end']:.4g} | {e['steps']} | {wall} |")
    return "\n".join(rows)


def write(out: Path, entries: dict[str, dict], meta: dict) -> None:
    from unipad.artifacts.checkpoint import write_json

    old = json.loads(out.read_text()).get("arms", {}) if out.is_file() else {}
    arms = {a: e for a, e in {**old, **entries}.items() if a in ARMS}
    write_json(out, {**meta, "arms": {a: arms[a] for a in ARMS if a in arms}}, indent=1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work-dir", type=Path, default=ROOT / "outputs" / "pretexts")
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    ap.add_argument("--lidar-steps", type=int, default=160)
    ap.add_argument("--camera-steps", type=int, default=160)
    ap.add_argument("--stage2d-steps", type=int, default=96)
    ap.add_argument("--extra", nargs="*", default=["threads=1"], help="overrides for every train.py call")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--report-only", action="store_true", help="print the table of --out")
    args = ap.parse_args(argv)
    if args.report_only:
        if not args.out.is_file():
            ap.error(f"--out {args.out}: not found (run the arms first)")
        print(table(json.loads(args.out.read_text())["arms"]))
        return 0
    work = args.work_dir.resolve()
    steps = {"lidar": args.lidar_steps, "camera": args.camera_steps}
    entries = {}
    earlier = json.loads(args.out.read_text()) if args.out.is_file() else {}
    meta = {"preset": "cpu", "extra": args.extra, "steps": steps, "stage2d": earlier.get("stage2d")}
    for arm in args.arms:
        if ARMS[arm][1] == "contrast":
            folder = arm_dir(work, STAGE2D)
            wall, cmd = train(STAGE2D, stage2d_overrides(args.stage2d_steps), folder, args.extra)
            meta["stage2d"] = {**stage2d_entry(folder, wall, cmd),
                               **({} if wall is not None else {"wall_s": (meta["stage2d"] or {}).get("wall_s")})}
        folder = arm_dir(work, arm)
        wall, cmd = train(arm, arm_overrides(arm, steps[ARMS[arm][0]], work), folder, args.extra)
        entries[arm] = entry(arm, folder, wall, cmd)
        if wall is None:  # reused: keep the wall time of the run that made it
            entries[arm]["wall_s"] = earlier.get("arms", {}).get(arm, {}).get("wall_s")
        write(args.out, {arm: entries[arm]}, meta)
    print(table(entries))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
