"""Peak memory of one camera pre-training step per ray sampler, and its growth with rays and image size.

    python benchmarks/memory.py [--preset cpu] [--encoder convnext_nano] [--quick]

Each case runs in a fresh Python process (so peaks never leak between cases): it builds the real
composed config, loads one real batch, runs one warm-up and one measured forward + backward, and
reports the growth of the process's peak RSS during the measured step over the RSS before it
(``ru_maxrss``, CPU) or ``torch.cuda.max_memory_allocated`` (CUDA). Cases:

* samplers at the same ray budget: depth-aware, random, and dilation with the interval that gives
  the same number of rays per view (I = floor(sqrt(H W / budget)));
* dilation at the paper's I = 16 against depth-aware at the paper's 512 rays per view (the paper
  reports 1.4x), at an image size where I = 16 yields more rays than 512 (``--paper-image``);
* depth-aware with 64 .. 1024 rays per view (growth with rays);
* depth-aware at 3 image sizes (growth with image size).

Prints a table last and writes benchmarks/results/memory.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, resource, sys, torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
overrides = json.loads(sys.argv[1])
torch.set_num_threads(2)
with initialize_config_dir(config_dir=sys.argv[2], version_base="1.3"):
    cfg = compose("train", overrides=overrides)
dm = instantiate(cfg.data); dm.setup("fit")
batch = next(iter(dm.train_dataloader()))
cuda = torch.cuda.is_available()
task = instantiate(cfg.task, run_config=None).train()
if cuda:
    task, batch = task.cuda(), batch.__class__(**{k: (v.cuda() if torch.is_tensor(v) else v) for k, v in vars(batch).items()})
def step(i):
    total, terms, rays, *_ = task.shared_step(batch, "train", i)
    total.backward(); task.zero_grad(set_to_none=True)
    return int(rays.valid.sum())
step(0)
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if cuda:
    torch.cuda.reset_peak_memory_stats(); base = torch.cuda.memory_allocated()
import gc; gc.collect()
with open("/proc/self/status") as f:
    now = next(int(l.split()[1]) for l in f if l.startswith("VmRSS"))
n_rays = step(1)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
mib = (torch.cuda.max_memory_allocated() - base) / 2**20 if cuda else (peak - now) / 1024
print(json.dumps({"step_peak_mib": mib, "rays": n_rays, "image_hw": list(batch.image_hw), "warm_peak_mib": rss0 / 1024,
                  "device": "cuda" if cuda else "cpu"}))
"""


def run_case(overrides: list[str]) -> dict:
    # large blocks straight from mmap and back on free, so RSS follows the live tensors (glibc's dynamic
    # threshold would otherwise keep freed warm-up memory around and hide or inflate the step's peak)
    env = {**os.environ, "MALLOC_MMAP_THRESHOLD_": "65536", "MALLOC_TRIM_THRESHOLD_": "0"}
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(overrides), str(ROOT / "conf")], cwd=ROOT,
                         capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise SystemExit(f"error: case {overrides} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--encoder", default="convnext_nano")
    p.add_argument("--budget", type=int, default=256, help="rays per view of the same-budget comparison")
    p.add_argument("--paper-image", type=int, nargs=2, default=[288, 512], metavar=("H", "W"),
                   help="image size for the I=16 vs 512-ray comparison")
    p.add_argument("--quick", action="store_true", help="fewer cases (smoke test)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "memory.json")
    args = p.parse_args(argv)
    base = [f"preset={args.preset}", "modality=camera", f"encoder={args.encoder}", "paths.run_dir=/tmp/unipad-bench",
            "data.cache_dir=null", "data.num_workers=0", "data.batch_size=1", "data.train_scenes=1",
            "data.frames_per_scene=1", "logger=none"]
    hw = run_case(base + [f"budget.rays_per_view={args.budget}"])["image_hw"]
    interval = max(1, math.isqrt(hw[0] * hw[1] // args.budget))
    ph, pw = args.paper_image
    cases: list[tuple[str, str, list[str]]] = [
        ("same budget", f"depth_aware, {args.budget}/view", [f"budget.rays_per_view={args.budget}"]),
        ("same budget", f"random, {args.budget}/view", ["rays=random", f"budget.rays_per_view={args.budget}"]),
        ("same budget", f"dilation, I={interval}", ["rays=dilation", f"rays.interval={interval}"]),
        ("paper setting", f"depth_aware, 512/view, {ph}x{pw}",
         ["budget.rays_per_view=512", f"data.world.image_size=[{ph},{pw}]"]),
        ("paper setting", f"dilation, I=16, {ph}x{pw}",
         ["rays=dilation", "rays.interval=16", f"data.world.image_size=[{ph},{pw}]"]),
    ]
    if not args.quick:
        cases += [("rays", f"depth_aware, {r}/view", [f"budget.rays_per_view={r}"]) for r in (64, 128, 512, 1024)]
        cases += [("image size", f"depth_aware, {h}x{w}", [f"budget.rays_per_view={args.budget}",
                                                           f"data.world.image_size=[{h},{w}]"])
                  for h, w in ((64, 112), (192, 352), (288, 512))]
    rows = []
    for group, name, extra in cases:
        r = run_case(base + extra)
        rows.append({"group": group, "case": name, **r})
        print(f"  {group:13s} {name:38s} rays {r['rays']:6d}  step peak {r['step_peak_mib']:8.1f} MiB", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"preset": args.preset, "encoder": args.encoder, "rows": rows}, indent=2))
    ref = next(r for r in rows if r["case"].startswith("depth_aware, 512/view"))
    print(f"\n| group | case | image | rays (batch) | step peak MiB | x depth-aware 512 |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        ratio = r["step_peak_mib"] / ref["step_peak_mib"] if ref["step_peak_mib"] > 0 else float("nan")
        print(f"| {r['group']} | {r['case']} | {r['image_hw'][0]}x{r['image_hw'][1]} | {r['rays']} | "
              f"{r['step_peak_mib']:.0f} | {ratio:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
