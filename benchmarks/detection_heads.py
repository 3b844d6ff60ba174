"""Detection fine-tune step time and memory per head (center, uvtr) and modality at a preset.

    python benchmarks/detection_heads.py [--preset cpu] [--repeats 3] [--only lidar/uvtr ...] [--threads 2]

Each case runs in a fresh Python process (so memory peaks never leak between cases): it builds the real
composed config (``task=detection head=<head> modality=<m>``), loads one real batch of the synthetic
world, runs one warm-up and ``repeats`` measured training steps (forward + loss + backward + AdamW step)
and reports the best step time, the head's own forward + loss + backward time (the head timed alone on the
step's volume, detached), and the growth of the peak RSS during the measured steps over the RSS before
them (``ru_maxrss``). Prints a table last and writes ``benchmarks/results/detection_heads.json``.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODALITIES = {"lidar": ["modality=lidar"], "camera": ["modality=camera", "encoder=convnext_nano"],
              "fusion": ["modality=fusion", "encoder=convnext_nano"]}
HEADS = ("center", "uvtr")

CHILD = r"""
import json, os, resource, sys, time, torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
overrides, conf, repeats, threads = json.loads(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
torch.set_num_threads(threads)
with initialize_config_dir(config_dir=conf, version_base="1.3"):
    cfg = compose("train", overrides=overrides)
dm = instantiate(cfg.data); dm.setup("fit")
batch = next(iter(dm.train_dataloader()))
task = instantiate(cfg.task, run_config=None).train()
opt = torch.optim.AdamW(task.parameters(), lr=1e-4)
def step():
    opt.zero_grad(set_to_none=True)
    total, *_ = task.shared_step(batch)
    total.backward()
    opt.step()
def head_only():
    with torch.no_grad():
        volume, _ = task.encode(batch)
    boxes, labels = task.training_boxes(batch)
    t0 = time.perf_counter()
    out = task.head(volume, boxes, labels)
    sum(task.head.loss(out, boxes, labels).values()).backward()
    return time.perf_counter() - t0
step()  # warm-up
before = int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")  # RSS in bytes
times = []
for _ in range(repeats):
    t0 = time.perf_counter(); step(); times.append(time.perf_counter() - t0)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
head = min(head_only() for _ in range(repeats))
print(json.dumps({"step_s": min(times), "head_s": head, "batch_size": batch.batch_size,
                  "boxes_per_frame": sum(len(b) for b in batch.boxes) / batch.batch_size,
                  "head_params_m": sum(p.numel() for p in task.head.parameters()) / 1e6,
                  "params_m": sum(p.numel() for p in task.parameters()) / 1e6,
                  "peak_rss_gib": peak / 2**20, "step_growth_gib": max(peak * 1024 - before, 0) / 2**30}))
"""


def run_case(modality: str, head: str, preset: str, repeats: int, threads: int) -> dict:
    overrides = ["task=detection", f"head={head}", *MODALITIES[modality], f"preset={preset}",
                 "paths.run_dir=/tmp/unipad-bench", "data.cache_dir=null", "data.num_workers=0", "logger=none"]
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(overrides), str(ROOT / "conf"), str(repeats),
                          str(threads)], cwd=ROOT, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"error: case {modality}/{head} failed: {(out.stderr.strip().splitlines() or [''])[-1]}")
    return {"overrides": overrides, **json.loads(out.stdout.strip().splitlines()[-1])}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--only", nargs="*", help="cases as modality/head, e.g. lidar/uvtr (default: all)")
    args = p.parse_args(argv)
    rows = {}
    for modality in MODALITIES:
        for head in HEADS:
            name = f"{modality}/{head}"
            if args.only and name not in args.only:
                continue
            rows[name] = run_case(modality, head, args.preset, args.repeats, args.threads)
            print(f"done {name}: {rows[name]['step_s']:.2f} s", file=sys.stderr)
    out = ROOT / "benchmarks" / "results" / "detection_heads.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"preset": args.preset, "threads": args.threads, "rows": rows}, indent=2))
    print(f"\ndetection fine-tune step per head, preset={args.preset}, {args.threads} threads (best of {args.repeats})")
    print("| case | batch | boxes/frame | step s | head fwd+bwd s | head params M | peak RSS GiB | step growth GiB |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['batch_size']} | {r['boxes_per_frame']:.0f} | {r['step_s']:.3f} | {r['head_s']:.3f} | "
              f"{r['head_params_m']:.2f} | {r['peak_rss_gib']:.2f} | {r['step_growth_gib']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
