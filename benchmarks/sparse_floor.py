"""How close the LiDAR fine-tune's sparse convs run to this CPU's matrix-multiply speed (issue #37's "floor").

    python benchmarks/sparse_floor.py [--experiment gain/default/lidar_det] [--preset cpu] [--threads 1]
        [--repeats 3] [--out benchmarks/results/sparse_floor.json]

Builds the fine-tune's task from the composed config (``experiment=<--experiment> preset=<--preset>``), takes one
real batch of the synthetic world and times every torch-native sparse conv (``unipad.sparse.functional``'s
gather -> per-tap matmul -> scatter) in the forward and in the backward of ``--repeats`` training steps (best
per layer). Useful work per layer: 2 x pairs x C_in x C_out FLOP forward (pairs = input-output site pairs over all
taps, incl. the centre tap), twice that backward (input and weight gradients). In the same run, on the same
threads: a square 1024^3 GEMM (the CPU's practical peak) and, per layer, a GEMM of the layer's own shape (all its
pairs as rows of one [pairs, C_in] x [C_in, C_out] product: what the convolution would cost with free gather and
scatter). Prints one row per layer and the totals.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def gemm_gflops(m: int, k: int, n: int, repeats: int = 5) -> float:
    """Best GFLOP/s of ``[m, k] @ [k, n]`` (float32)."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    out = torch.empty(m, n)
    torch.mm(a, b, out=out)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(a, b, out=out)
        best = min(best, time.perf_counter() - t0)
    return 2 * m * k * n / best / 1e9


def measure(experiment: str, preset: str, repeats: int) -> dict:
    import step
    from hydra.utils import instantiate

    import unipad.sparse.functional as sparse_fn

    cfg = step._compose([f"preset={preset}", f"experiment={experiment}"])
    dm = instantiate(cfg.data)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    task = instantiate(cfg.task).train()
    optimizer = task.optimizer_factory(params=task.param_groups())

    fn = sparse_fn._GatherMatmulScatter
    fwd_orig, bwd_orig = fn.forward, fn.backward
    layers: list[dict] = []  # in forward order, per step
    pending: list[dict] = []

    def forward(ctx, features, weight, src, dst, bounds, num_out, identity_offset):
        t0 = time.perf_counter()
        out = fwd_orig(ctx, features, weight, src, dst, bounds, num_out, identity_offset)
        dt = time.perf_counter() - t0
        pairs = src.numel() + (features.shape[0] if identity_offset is not None else 0)
        row = {"pairs": pairs, "c_in": int(weight.shape[-1]), "c_out": int(weight.shape[0]),
               "taps": len(bounds) - 1, "fwd_s": dt, "bwd_s": None}
        ctx.floor_row = row
        pending.append(row)
        return out

    def backward(ctx, grad_out):
        t0 = time.perf_counter()
        grads = bwd_orig(ctx, grad_out)
        ctx.floor_row["bwd_s"] = time.perf_counter() - t0
        return grads

    fn.forward, fn.backward = staticmethod(forward), staticmethod(backward)
    try:
        steps = []
        for i in range(repeats + 1):  # the first step warms up
            pending.clear()
            loss = step.step_loss(task, batch, i)
            loss.backward()
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)
            steps.append(list(pending))
    finally:
        fn.forward, fn.backward = fwd_orig, bwd_orig
    measured = steps[1:]
    for j in range(len(measured[0])):  # best time per layer over the measured steps
        rows = [s[j] for s in measured]
        layers.append({**rows[0], "fwd_s": min(r["fwd_s"] for r in rows), "bwd_s": min(r["bwd_s"] for r in rows)})
    peak = gemm_gflops(1024, 1024, 1024)
    for r in layers:
        flop = 2 * r["pairs"] * r["c_in"] * r["c_out"]
        r["fwd_gflops"] = flop / r["fwd_s"] / 1e9
        r["bwd_gflops"] = 2 * flop / r["bwd_s"] / 1e9
        r["own_shape_gemm_gflops"] = gemm_gflops(r["pairs"], r["c_in"], r["c_out"])
    flop = sum(2 * r["pairs"] * r["c_in"] * r["c_out"] for r in layers)
    t_fwd, t_bwd = sum(r["fwd_s"] for r in layers), sum(r["bwd_s"] for r in layers)
    return {"experiment": experiment, "preset": preset, "threads": torch.get_num_threads(), "layers": layers,
            "square_gemm_gflops": peak, "forward": {"s": t_fwd, "gflop": flop / 1e9, "gflops": flop / t_fwd / 1e9},
            "backward": {"s": t_bwd, "gflop": 2 * flop / 1e9, "gflops": 2 * flop / t_bwd / 1e9}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--experiment", default="gain/default/lidar_det")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "sparse_floor.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    res = measure(args.experiment, args.preset, args.repeats)
    print("| layer | pairs | C_in -> C_out | fwd ms (GFLOP/s) | bwd ms (GFLOP/s) | own-shape GEMM GFLOP/s |")
    print("|---|---|---|---|---|---|")
    for i, r in enumerate(res["layers"]):
        print(f"| {i} | {r['pairs']} | {r['c_in']} -> {r['c_out']} | {1e3 * r['fwd_s']:.1f} ({r['fwd_gflops']:.1f}) | "
              f"{1e3 * r['bwd_s']:.1f} ({r['bwd_gflops']:.1f}) | {r['own_shape_gemm_gflops']:.1f} |")
    f, b = res["forward"], res["backward"]
    print(f"\nsparse convs: forward {f['s']:.3f} s for {f['gflop']:.2f} GFLOP ({f['gflops']:.1f} GFLOP/s), backward "
          f"{b['s']:.3f} s for {b['gflop']:.2f} GFLOP ({b['gflops']:.1f} GFLOP/s); square 1024^3 GEMM "
          f"{res['square_gemm_gflops']:.1f} GFLOP/s ({args.threads} thread(s), {args.experiment}, "
          f"preset={args.preset})")
    from unipad.artifacts.checkpoint import write_json

    write_json(args.out, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
