"""The README's quickstart, run as written, timed: what a new user sees at each step.

    python benchmarks/quickstart.py [--work-dir outputs/quickstart] [--out docs/results/quickstart.json]
        [--extra threads=1]

Steps (each a real command in its own run folder under ``--work-dir``; a finished step is reused):
  1. pretrain   ``python train.py``                      (LiDAR pre-training at preset=cpu: what ``make train`` runs)
  2. finetune   ``python train.py task=detection data=synthetic_nuscenes pretrained=<1>/pretrained.pt``
  3. eval       ``python eval.py ckpt=<2>/finetuned.pt``
  4. predict    ``python predict.py ckpt=<2>/finetuned.pt frames=0 world=true``
Writes per step the command, wall time (seconds, this machine, as measured: say in the docs whether it was
quiet), the run's main metrics start -> end (``summary.json``) or the evaluation's metrics, and the files written;
``benchmarks/results_page.py`` turns the JSON into docs/results.md.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from unipad.artifacts.checkpoint import atomic_path

ROOT = Path(__file__).resolve().parents[1]
KEEP = ("val/depth_abs_rel", "val/depth_abs_rel_masked", "val/depth_l1", "val/NDS", "val/mAP", "val/AP_car",
        "val/mATE", "val/loss")


def steps(work: Path) -> list[tuple[str, list[str], Path]]:
    """(name, argv after python, the folder whose files show the result) of each quickstart step."""
    pre, det = work / "pretrain", work / "finetune"
    return [
        ("pretrain", ["train.py", f"hydra.run.dir={pre}"], pre),
        ("finetune", ["train.py", "task=detection", "data=synthetic_nuscenes", f"pretrained={pre / 'pretrained.pt'}",
                      f"hydra.run.dir={det}"], det),
        ("eval", ["eval.py", f"ckpt={det / 'finetuned.pt'}"], det / "eval_finetuned"),
        ("predict", ["predict.py", f"ckpt={det / 'finetuned.pt'}", "frames=0", "world=true"], det / "predict_finetuned"),
    ]


def done(name: str, folder: Path) -> bool:
    marker = {"pretrain": "pretrained.pt", "finetune": "finetuned.pt", "eval": "metrics.json"}.get(name)
    return (folder / marker).is_file() if marker else folder.is_dir() and any(folder.glob("*_boxes.json"))


def result_of(name: str, folder: Path) -> dict:
    """The numbers a user reads at the end of a step."""
    if name in ("pretrain", "finetune"):
        summary = json.loads((folder / "summary.json").read_text())
        return {part: {k: v for k, v in summary.get(part, {}).items() if k in KEEP} for part in ("start", "end")}
    if name == "eval":
        metrics = json.loads((folder / "metrics.json").read_text())["metrics"]
        return {"metrics": {k: v for k, v in metrics.items() if k in KEEP}}
    return {"files": sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work-dir", type=Path, default=ROOT / "outputs" / "quickstart")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "quickstart.json")
    ap.add_argument("--extra", nargs="*", default=[], help="overrides added to every command (threads=1)")
    args = ap.parse_args(argv)
    work = args.work_dir.resolve()
    previous = json.loads(args.out.read_text()) if args.out.is_file() else {}
    rows = []
    for name, cmd, folder in steps(work):
        wall = None
        if not done(name, folder):
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, *cmd, *args.extra], cwd=ROOT, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if out.returncode != 0:
                print(out.stdout[-3000:], out.stderr[-3000:], sep="\n", file=sys.stderr)
                raise SystemExit(f"error: step {name} failed (exit {out.returncode}): python {' '.join(cmd)}")
        else:  # reused: keep the wall time measured when it ran
            wall = next((r["wall_s"] for r in previous.get("steps", []) if r["step"] == name), None)
        shown = [c.replace(str(work), "RUNS") for c in cmd]
        rows.append({"step": name, "command": "python " + " ".join(shown), "wall_s": wall, **result_of(name, folder)})
        print(f"{name:9s} {'-' if wall is None else f'{wall:7.1f} s'}  python {' '.join(shown)}")
    report = {"steps": rows, "extra": args.extra, "date": time.strftime("%Y-%m-%d"),
              "total_wall_s": sum(r["wall_s"] or 0.0 for r in rows)}
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    print(f"wrote {args.out}")
    if args.out.resolve() == (ROOT / "docs" / "results" / "quickstart.json").resolve():
        subprocess.run([sys.executable, str(ROOT / "benchmarks" / "results_page.py")], check=True)  # docs/results.md
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
