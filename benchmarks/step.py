"""Pre-training step time per modality at a preset (forward + backward of the whole task, one batch).

    python benchmarks/step.py [--preset cpu] [--repeats 3] [--device cpu|cuda]

Prints a table last and writes benchmarks/results/step.json. Uses the real composed config
(`conf/`) and one real batch of the synthetic world; the data loading itself is not timed
(see benchmarks/data.py).

Breakdown: forward time of each component (LiDAR sparse encoder and dense 3D stage, image backbone, FPN, view transform,
projection, render head incl. the field, ray sampler) from forward hooks / wrappers, and the
backward pass as a whole (autograd does not attribute it to modules), on the best of the repeats.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate

ROOT = Path(__file__).resolve().parents[1]
CASES = {
    "lidar": ["modality=lidar"],
    "lidar (dense3d=none)": ["modality=lidar", "dense3d=none"],
    "camera (convnext_nano, uvtr)": ["modality=camera", "encoder=convnext_nano", "fpn=default", "view_transform=uvtr"],
    "camera (convnext_nano, lss_aspp, stage 3)": ["modality=camera", "encoder=convnext_nano", "fpn=stage3",
                                                 "view_transform=lss_aspp"],
    "camera (convnext_s, uvtr)": ["modality=camera", "encoder=convnext_s", "fpn=default", "view_transform=uvtr"],
    "camera (convnext_s, lss_aspp, stage 4)": ["modality=camera", "encoder=convnext_s", "fpn=stage4",
                                              "view_transform=lss_aspp"],
    "camera (convnext_nano, bevdet)": ["modality=camera", "encoder=convnext_nano", "fpn=default",
                                       "view_transform=bevdet"],
    "fusion (convnext_nano)": ["modality=fusion", "encoder=convnext_nano"],
}


def _sync(device: str) -> float:
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return time.perf_counter()


def measure(overrides: list[str], preset: str, repeats: int, device: str = "cpu") -> dict:
    """Best-of-``repeats`` step time of the composed task on one real batch (and its breakdown)."""
    from lightning.fabric.utilities.apply_func import move_data_to_device

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"preset={preset}", "paths.run_dir=/tmp/unipad-bench", "data.cache_dir=null",
                                          "data.num_workers=0", *overrides])
    dm = instantiate(cfg.data)
    dm.setup("fit")
    batch = move_data_to_device(next(iter(dm.train_dataloader())), device)
    task = instantiate(cfg.task, run_config=None).train().to(device)
    parts = {"sampler": 0.0}
    for bname, branch in task.branches.items():
        for attr in ("encoder", "dense", "backbone", "fpn", "view_transform"):
            if isinstance(getattr(branch, attr, None), torch.nn.Module):
                _time_forward(getattr(branch, attr), f"{bname}.{attr}", parts, device)
    _time_forward(task.projection, "projection", parts, device)
    _time_forward(task.renderer, "render", parts, device)
    sampler = task.rays

    def timed_sampler(*a, **k):
        t0 = _sync(device)
        out = sampler(*a, **k)
        parts["sampler"] += _sync(device) - t0
        return out

    task.rays = timed_sampler
    times, breakdowns = [], []
    for i in range(repeats + 1):  # first step warms up
        for k in parts:
            parts[k] = 0.0
        if device.startswith("cuda"):
            torch.cuda.reset_peak_memory_stats()
        t0 = _sync(device)
        total, *_ = task.shared_step(batch, "train", i)
        t1 = _sync(device)
        total.backward()
        t2 = _sync(device)
        times.append(t2 - t0)
        breakdowns.append({**parts, "other forward": (t1 - t0) - sum(parts.values()), "backward": t2 - t1})
        task.zero_grad(set_to_none=True)
    best = min(range(1, repeats + 1), key=lambda j: times[j])
    params = sum(p.numel() for p in task.parameters())
    res = {"overrides": overrides, "batch_size": batch.batch_size, "step_s": times[best], "params_m": params / 1e6,
           "breakdown_s": breakdowns[best], "device": device,
           "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}
    if device.startswith("cuda"):
        res["peak_cuda_gib"] = torch.cuda.max_memory_allocated() / 2**30
    return res


def _time_forward(module: torch.nn.Module, name: str, acc: dict[str, float], device: str = "cpu") -> None:
    """Accumulate the wall time of ``module``'s forward calls into ``acc[name]``."""
    acc[name] = 0.0
    start: list[float] = []
    module.register_forward_pre_hook(lambda *_: start.append(_sync(device)))

    def post(*_):
        acc[name] += _sync(device) - start.pop()

    module.register_forward_hook(post)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--only", nargs="*", help="case names to run (default: all)")
    p.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    args = p.parse_args(argv)
    rows = {}
    for name, overrides in CASES.items():
        if args.only and name not in args.only:
            continue
        rows[name] = measure(overrides, args.preset, args.repeats, args.device)
        print(f"done {name}: {rows[name]['step_s']:.2f} s", file=sys.stderr)
    out = ROOT / "benchmarks" / "results" / "step.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"preset": args.preset, "threads": torch.get_num_threads(), "rows": rows}, indent=2))
    print(f"\npre-training step (forward + backward), preset={args.preset}, {torch.get_num_threads()} threads")
    print(f"{'case':42s} {'batch':>5s} {'step s':>8s} {'params M':>9s} {'peak RSS GiB':>13s}")
    for name, r in rows.items():
        print(f"{name:42s} {r['batch_size']:5d} {r['step_s']:8.2f} {r['params_m']:9.2f} {r['peak_rss_gib']:13.2f}")
    print("\nbreakdown (s; forward per component, backward whole):")
    print("| case | " + " | ".join(["component", "s", "share"]) + " |\n|---|---|---|---|")
    for name, r in rows.items():
        for part, s in r["breakdown_s"].items():
            print(f"| {name} | {part} | {s:.3f} | {100 * s / r['step_s']:.0f} % |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
