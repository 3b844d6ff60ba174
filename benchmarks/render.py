"""Speed, memory and agreement of the render heads (lookup + SDF/RGB MLPs + sampling + compositing).

One step = render the rays through the volume + L1 depth (and RGB) loss + backward, the unit of
pre-training work (docs/benchmarks.md, "Render head"). Variants: fast vs reference lookup (``reference`` is the
plain-autograd path; with ``alpha=cos`` it is the official render head's computation, double
backward included), depth-only vs depth+RGB, sdf_diff vs cos alpha (``cos`` rows use the official settings
``cos_at=start depth_at=start depth_clip=frame``, as ``experiment=paper_*``, on both lookups); and the other renderers
(VolSDF with its error-bound sampler, UniSurf) on the fast lookup at the same sample counts, NeuS with the
other field MLP backends (lookup ``fast:torch`` = the blocked torch Function, ``fast:compile`` = torch.compile of
the head; ``fast`` = the default, the compiled C kernel on CPU; unipad.ops.fused_mlp), and the Gaussian
splatting head (``renderer=gaussian``: one Gaussian per sample, K = n_samples + n_importance anchors per ray; its
"alpha" column is the recompute mode, "-" = the default ``recompute=splat``) with its time and memory as a fraction
of NeuS's (fast, sdf_diff, same loss) in the same run. Shapes:

  paper  32-ch 180 x 180 x 5 volume over [-54, -54, -5, 54, 54, 3], 3072 rays x (72 + 24) samples
  cpu    32-ch 64 x 64 x 4 volume over [-32, -32, -3, 32, 32, 3], 2048 rays x (48 + 16) samples

Each variant runs in a fresh spawned process (so its peak memory is its own): time = min and
median wall clock of ``--repeats`` steps after one warm-up; memory = growth of the process's
peak RSS (``resource.getrusage(...).ru_maxrss``) over the steps, i.e. the step's peak working set
above what the inputs already hold. Also: fast vs reference outputs and volume gradients in
float64 on the same input (relative 1e-6), a torch.profiler table of the fast variants at the
paper shape, and a FLOP / byte floor estimate. The machine is shared by other developers:
timings are noisy, the minimum is the least disturbed.

Usage: python benchmarks/render.py [--threads 2] [--repeats 3] [--shapes paper cpu] [--quick]
       [--renderers neus gaussian]   (a subset of the renderers; NeuS's reference rows need neus)
       [--alphas cos]                (NeuS rows of these alphas only; "x official" needs the reference cos rows)
       python benchmarks/render.py --shapes paper --mlp-ab 5   (field MLP backends only, interleaved A/B)
Writes benchmarks/results/render.json.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's unipad: an A/B from a worktree measures its tree
RESULTS = Path(__file__).resolve().parent / "results" / "render.json"

SHAPES = {
    "paper": dict(
        pc_range=[-54.0, -54.0, -5.0, 54.0, 54.0, 3.0], voxel=[0.6, 0.6, 1.6], rays=3072, n_samples=72, n_importance=24
    ),
    "cpu": dict(
        pc_range=[-32.0, -32.0, -3.0, 32.0, 32.0, 3.0], voxel=[1.0, 1.0, 1.5], rays=2048, n_samples=48, n_importance=16
    ),
}
# (renderer, lookup, alpha, need_rgb, rgb_min_weight); the last NeuS row is the opt-in colour-where-needed mode
VARIANTS = [
    ("neus", lookup, alpha, rgb, 0.0)
    for lookup in ("fast", "reference")
    for rgb in (False, True)
    for alpha in ("sdf_diff", "cos")
] + [("neus", "fast", "sdf_diff", True, 1e-3)] + [
    ("neus", f"fast:{backend}", "sdf_diff", rgb, 0.0) for backend in ("torch", "compile") for rgb in (False, True)
] + [
    (kind, "fast", "-", rgb, 0.0) for kind in ("volsdf", "unisurf", "gaussian") for rgb in (False, True)
] + [("gaussian", "fast", "all", rgb, 0.0) for rgb in (False, True)]  # Gaussian rows: "alpha" = recompute mode


RENDERERS = ["neus", "volsdf", "unisurf", "gaussian"]
# the official render head's NeuS settings (experiment=paper_*): every "cos" row renders with them
OFFICIAL_COS = {"cos_at": "start", "depth_at": "start", "depth_clip": "frame"}


def make_inputs(shape: str, dtype=None, rays: int | None = None, channels: int = 32, seed: int = 0):
    """(VoxelVolume with requires_grad features, RayBundle) of a benchmark shape."""
    import torch

    from unipad.geometry import VolumeGrid
    from unipad.types import RayBundle, VoxelVolume

    cfg = SHAPES[shape]
    dtype = dtype or torch.float32
    grid = VolumeGrid(cfg["pc_range"], cfg["voxel"])
    g = torch.Generator().manual_seed(seed)
    r = rays or cfg["rays"]
    feat = (0.5 * torch.randn(1, channels, *grid.shape_zyx, generator=g)).to(dtype).requires_grad_()
    # camera-like rays: 6 centres around (0, 0, 1.6) m, LiDAR-like elevations
    cam = torch.randint(0, 6, (1, r), generator=g).to(dtype)
    yaw = cam * (torch.pi / 3)
    o = torch.stack([0.8 * yaw.cos(), 0.8 * yaw.sin(), torch.full_like(yaw, 1.6)], -1)
    az = yaw + (torch.rand(1, r, generator=g).to(dtype) - 0.5) * (torch.pi / 3)
    el = torch.deg2rad(torch.rand(1, r, generator=g).to(dtype) * 25.0 - 20.0)
    d = torch.stack([el.cos() * az.cos(), el.cos() * az.sin(), el.sin()], -1)
    depth = 2.0 + 40.0 * torch.rand(1, r, generator=g).to(dtype)
    ones = torch.ones(1, r, dtype=torch.bool)
    rays_ = RayBundle(o, d, depth, ones, ones, rgb=torch.rand(1, r, 3, generator=g).to(dtype))
    return VoxelVolume(feat, grid), rays_


def make_renderer(shape: str, lookup: str, alpha: str, channels: int = 32, rgb_min_weight: float = 0.0,
                  kind: str = "neus"):
    import torch

    from unipad.fields.gaussian_field import GaussianField
    from unipad.fields.sdf_field import SDFField
    from unipad.ops import fused_mlp
    from unipad.renderers.gaussian import GaussianRenderer
    from unipad.renderers.neus import NeuSRenderer
    from unipad.renderers.unisurf import UniSurfRenderer
    from unipad.renderers.volsdf import VolSDFRenderer

    cfg = SHAPES[shape]
    lookup, _, backend = lookup.partition(":")  # "fast:torch" / "fast:compile": that field MLP backend
    fused_mlp.set_backend(backend or "auto")
    torch.manual_seed(0)
    samples = {"n_samples": cfg["n_samples"], "n_importance": cfg["n_importance"]}
    if kind == "gaussian":  # alpha "all": recompute lookup + MLP + projection in backward (else the projection)
        recompute = "all" if alpha == "all" else "splat"
        return GaussianRenderer(GaussianField(in_channels=channels, lookup=lookup), recompute=recompute, **samples)
    field = SDFField(in_channels=channels, lookup=lookup)
    if kind != "neus":
        return {"volsdf": VolSDFRenderer, "unisurf": UniSurfRenderer}[kind](field, **samples)
    official = OFFICIAL_COS if alpha == "cos" else {}
    return NeuSRenderer(field, alpha=alpha, rgb_min_weight=rgb_min_weight, **official, **samples)


def step_fn(renderer, volume, rays, need_rgb: bool):
    import torch

    def step():
        out = renderer(volume, rays, need_rgb=need_rgb, generator=torch.Generator().manual_seed(1))
        loss = (out.depth - rays.depth).abs().mean()
        if need_rgb:
            loss = loss + (out.rgb - rays.rgb).abs().mean()
        loss.backward()
        volume.features.grad = None
        renderer.zero_grad(set_to_none=True)

    return step


def _worker(args) -> dict:
    """Time one variant in this (fresh) process."""
    shape, kind, lookup, alpha, rgb, min_w, threads, repeats = args
    import torch

    torch.set_num_threads(threads)
    volume, rays = make_inputs(shape)
    renderer = make_renderer(shape, lookup, alpha, rgb_min_weight=min_w, kind=kind).train()
    step = step_fn(renderer, volume, rays, rgb)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    step()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    cfg = SHAPES[shape]
    samples = cfg["rays"] * (cfg["n_samples"] + cfg["n_importance"])
    return dict(
        shape=shape,
        renderer=kind,
        lookup=lookup,
        alpha=alpha,
        rgb=rgb,
        rgb_min_weight=min_w,
        time_min_s=min(times),
        time_median_s=statistics.median(times),
        times_s=times,
        ray_samples_per_s=samples / min(times),
        peak_rss_growth_mib=(rss1 - rss0) / 1024.0,
    )


def agreement(shape: str = "cpu", rays: int = 96) -> list[dict]:
    """Fast vs reference in float64 on the same input: max relative differences."""
    import torch

    rows = []
    for kind, alpha in (("neus", "sdf_diff"), ("neus", "cos"), ("gaussian", "-")):
        for rgb in (False, True):
            res = []
            for lookup in ("fast", "reference"):
                volume, ray = make_inputs(shape, dtype=torch.float64, rays=rays)
                r = make_renderer(shape, lookup, alpha, kind=kind).double().train()
                out = r(volume, ray, need_rgb=rgb, generator=torch.Generator().manual_seed(1))
                loss = (out.depth - ray.depth).abs().mean() + ((out.rgb - ray.rgb).abs().mean() if rgb else 0)
                loss.backward()
                res.append((out, volume.features.grad, [p.grad for p in r.parameters()]))
            (a, ga, pa), (b, gb, pb) = res
            def rel(x, y):
                return float((x - y).abs().max().detach() / y.abs().max().detach().clamp_min(1e-30))

            row = dict(renderer=kind, alpha=alpha, need_rgb=rgb, depth=rel(a.depth, b.depth), volume_grad=rel(ga, gb))
            row["param_grads"] = max(rel(x, y) for x, y in zip(pa, pb) if y is not None)
            if rgb:
                row["rgb_out"] = rel(a.rgb, b.rgb)
            row["ok"] = all(v <= 1e-6 for v in row.values() if isinstance(v, float))
            rows.append(row)
    return rows


def profile_table(shape: str, alpha: str, rgb: bool, threads: int, rows: int = 18, kind: str = "neus") -> str:
    import torch
    from torch.profiler import ProfilerActivity, profile

    torch.set_num_threads(threads)
    volume, rays = make_inputs(shape)
    step = step_fn(make_renderer(shape, "fast", alpha, kind=kind).train(), volume, rays, rgb)
    step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step()
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def machine_rates(threads: int) -> dict:
    """Measured matmul throughput at the MLP's shapes and a streaming-copy bandwidth."""
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(4096, 32), torch.randn(32, 97)
    h, w = torch.randn(4096, 16), torch.randn(16, 16)
    out1, out2 = torch.empty(4096, 97), torch.empty(4096, 16)

    def rate(fn, flops, n=200):
        fn()
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return flops * n / (time.perf_counter() - t0)

    inj = rate(lambda: torch.mm(a, b, out=out1), 2 * 4096 * 32 * 97)
    hid = rate(lambda: torch.mm(h, w, out=out2), 2 * 4096 * 16 * 16)
    x = torch.randn(64 * 2**20 // 4)
    y = torch.empty_like(x)
    y.copy_(x)
    t0 = time.perf_counter()
    for _ in range(10):
        y.copy_(x)
    bw = 2 * x.numel() * 4 * 10 / (time.perf_counter() - t0)
    return dict(gflops_injection_mm=inj / 1e9, gflops_hidden_mm=hid / 1e9, copy_gb_per_s=bw / 1e9)


def flop_model(shape: str, alpha: str, rgb: bool, C=32, L=6, W=16, G=16, Lr=4, Wr=16) -> dict:
    """Matmul FLOPs and compulsory bytes of one fast step (per the fused kernel's algorithm)."""
    cfg = SHAPES[shape]
    R, S0, S1 = cfg["rays"], cfg["n_samples"], cfg["n_importance"]
    O = 1 + G if rgb else 1
    Q = (L - 1) * W + O
    sdf_fwd = 2 * C * Q + 2 * 3 * W + 2 * W * W * (L - 2) + 2 * W * O
    sdf_bwd = 2 * sdf_fwd
    normal_fwd = 2 * W * W * (L - 2) + 2 * (L - 1) * W * C + 2 * W * 3 + 2 * 3 * C
    normal_bwd = 4 * (L - 1) * W * C + 6 * W * W * (L - 2) + 4 * 3 * C
    cin = 3 + C + 3 + G
    qr = (Lr - 1) * Wr + 3
    rgb_fwd = 2 * cin * qr + 2 * 3 * Wr + 2 * Wr * Wr * (Lr - 2) + 2 * Wr * 3
    lookup = 2 * 8 * C * (2 if True else 1)  # values + splat
    jac = 2 * 24 * C + 2 * 8 * C  # Jacobian blend + the extra splat source
    normals = rgb or alpha == "cos"
    if alpha == "sdf_diff":
        n_grad, n_nograd = R * (S0 + 1 + S1), 0
    else:
        n_grad, n_nograd = R * (S0 + S1), R * (S0 + 1)
    per = sdf_fwd + sdf_bwd + lookup + (normal_fwd + normal_bwd + jac if normals else 0) + (3 * rgb_fwd if rgb else 0)
    flops = n_grad * per + n_nograd * (sdf_fwd + 2 * 8 * C)
    trans = (n_grad + n_nograd) * (L - 1) * W * 2  # sigmoid + log per hidden unit
    # compulsory bytes: 8 corner rows read per lookup and per splat source, saved activations
    saved = (L - 1) * W * (3 if normals else 2) + (3 * C if normals else 0) + ((Lr - 1) * Wr + 6 if rgb else 0)
    bytes_ = 4 * (n_grad * (8 * C * (3 if normals else 2) + 2 * saved + 2 * C) + n_nograd * 8 * C)
    return dict(
        matmul_gflop=flops / 1e9, transcendentals_m=trans / 1e6, compulsory_gb=bytes_ / 1e9, points=n_grad + n_nograd
    )


def mlp_backend_ab(shape: str, threads: int, rounds: int, backends: list[str]) -> list[dict]:
    """Field MLP backends interleaved in one process (one step of each per round, so machine drift hits all
    alike) next to the official-like reference (``reference``/cos): min and median step time per loss."""
    import torch

    from unipad.ops import fused_mlp

    torch.set_num_threads(threads)
    volume, rays = make_inputs(shape)
    rows = []
    for rgb in (False, True):
        names = [*backends, "reference"]
        steps = {}
        for name in names:
            lookup, alpha = ("reference", "cos") if name == "reference" else (f"fast:{name}", "sdf_diff")
            steps[name] = (lookup, step_fn(make_renderer(shape, lookup, alpha).train(), volume, rays, rgb))
        times: dict = {name: [] for name in names}
        for i in range(rounds + 1):  # round 0 = warm-up (torch.compile compiles there)
            for name in names:
                fused_mlp.set_backend(name if name != "reference" else "auto")
                t0 = time.perf_counter()
                steps[name][1]()
                if i:
                    times[name].append(time.perf_counter() - t0)
        ref = min(times["reference"])
        for name in names:
            t = times[name]
            rows.append({"shape": shape, "backend": name, "loss": "depth+rgb" if rgb else "depth", "time_min_s": min(t),
                         "time_median_s": statistics.median(t), "times_s": t, "x_official": ref / min(t)})
            print(f"  {rows[-1]['loss']:9s} {name:9s} min {min(t):6.3f} s  median {statistics.median(t):6.3f} s  "
                  f"x official-like {ref / min(t):5.2f}", flush=True)
    return rows


def _loss_name(r: dict) -> str:
    if not r["rgb"]:
        return "depth"
    return "depth+rgb" if not r.get("rgb_min_weight") else f"depth+rgb(w>{r['rgb_min_weight']:g})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--shapes", nargs="+", default=["paper", "cpu"], choices=list(SHAPES))
    ap.add_argument("--quick", action="store_true", help="fast variants only (no reference), 2 repeats")
    ap.add_argument("--renderers", nargs="+", default=RENDERERS, choices=RENDERERS)
    ap.add_argument("--alphas", nargs="+", default=None, choices=["sdf_diff", "cos"],
                    help="NeuS rows of these alphas only (default: all)")
    ap.add_argument("--mlp-ab", type=int, default=0, metavar="ROUNDS",
                    help="only the field MLP backends A/B (auto = C kernel, torch, compile; + official-like "
                    "reference), interleaved in one process for ROUNDS rounds; writes results/render_mlp_ab.json")
    args = ap.parse_args()
    if args.mlp_ab:
        print(f"field MLP backends, interleaved, {args.threads} threads:")
        rows = [r for shape in args.shapes for r in mlp_backend_ab(shape, args.threads, args.mlp_ab,
                                                                  ["auto", "torch", "compile"])]
        out = RESULTS.with_name("render_mlp_ab.json")
        out.parent.mkdir(parents=True, exist_ok=True)
        note = "interleaved rounds on a shared 2-core VM; min = least disturbed"
        out.write_text(json.dumps({"note": note, "threads": args.threads, "rows": rows}, indent=2))
        print(f"wrote {out}")
        return
    variants = [v for v in VARIANTS if not (args.quick and v[1] == "reference") and v[0] in args.renderers
                and (args.alphas is None or v[0] != "neus" or v[2] in args.alphas)]
    ctx = mp.get_context("spawn")
    t_start = time.time()
    results = []
    with ctx.Pool(1, maxtasksperchild=1) as pool:
        for shape in args.shapes:
            for kind, lookup, alpha, rgb, min_w in variants:
                # the reference path is slow: one step fewer
                reps = max(1, (2 if args.quick else args.repeats) - (lookup == "reference"))
                results.append(pool.apply(_worker, ((shape, kind, lookup, alpha, rgb, min_w, args.threads, reps),)))
                r = results[-1]
                print(
                    f"{shape:6s} {kind:7s} {lookup:9s} {alpha:8s} {_loss_name(r):17s} "
                    f"min {r['time_min_s']:6.3f} s  median {r['time_median_s']:6.3f} s  "
                    f"{r['ray_samples_per_s'] / 1e6:6.3f} M ray-samples/s  peak +{r['peak_rss_growth_mib']:7.0f} MiB",
                    flush=True,
                )
    base = {(r["shape"], r["alpha"], r["rgb"]): r for r in results if r["lookup"] == "reference"}  # NeuS only

    official = {(r["shape"], r["rgb"]): r for r in results if r["lookup"] == "reference" and r["alpha"] == "cos"}
    for r in results:
        ref = base.get((r["shape"], r["alpha"], r["rgb"])) if not r["rgb_min_weight"] and r["renderer"] == "neus" else None
        off = official.get((r["shape"], r["rgb"]))
        r["speedup_vs_reference_same_alpha"] = ref["time_min_s"] / r["time_min_s"] if ref else None
        r["speedup_vs_official_like"] = off["time_min_s"] / r["time_min_s"] if off else None
    neus = {(r["shape"], r["rgb"]): r for r in results if r["renderer"] == "neus" and r["lookup"] == "fast"
            and r["alpha"] == "sdf_diff" and not r["rgb_min_weight"]}
    for r in results:
        n = neus.get((r["shape"], r["rgb"])) if r["renderer"] != "neus" else None
        r["time_vs_neus"] = r["time_min_s"] / n["time_min_s"] if n else None
        r["memory_vs_neus"] = r["peak_rss_growth_mib"] / max(n["peak_rss_growth_mib"], 1e-9) if n else None

    print("\n| shape | renderer | lookup | alpha | loss | min s | median s | M ray-samples/s | peak RSS growth MiB "
          "| x official | time / NeuS | memory / NeuS |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")

    def fmt(v):
        return "-" if v is None else f"{v:.2f}"

    for r in results:
        print(
            f"| {r['shape']} | {r['renderer']} | {r['lookup']} | {r['alpha']} | {_loss_name(r)} | {r['time_min_s']:.3f} | "
            f"{r['time_median_s']:.3f} | {r['ray_samples_per_s'] / 1e6:.3f} | {r['peak_rss_growth_mib']:.0f} | "
            f"{fmt(r['speedup_vs_official_like'])} | {fmt(r['time_vs_neus'])} | {fmt(r['memory_vs_neus'])} |"
        )

    import torch  # noqa: E402  (the parent imports torch only after the spawned runs)

    agree = agreement()
    print("\nfast vs reference, float64, same input (max relative difference):")
    for row in agree:
        print("  ", {k: (f"{v:.1e}" if isinstance(v, float) else v) for k, v in row.items()})

    rates = machine_rates(args.threads)
    floors = {}
    for shape in args.shapes:
        for alpha, rgb in (("sdf_diff", False), ("sdf_diff", True), ("cos", True)):
            m = flop_model(shape, alpha, rgb)
            m["floor_s_matmul"] = m["matmul_gflop"] / rates["gflops_injection_mm"]
            m["floor_s_bytes"] = m["compulsory_gb"] / rates["copy_gb_per_s"]
            floors[f"{shape}/{alpha}/{'depth+rgb' if rgb else 'depth'}"] = m
    print(f"\nmachine: {rates}")
    print("estimated floor (matmul FLOPs at the measured MLP-shape GEMM rate; compulsory bytes at copy bandwidth):")
    for k, m in floors.items():
        print(
            f"  {k:28s} {m['matmul_gflop']:6.2f} GFLOP -> {m['floor_s_matmul']:.3f} s; "
            f"{m['compulsory_gb']:.2f} GB -> {m['floor_s_bytes']:.3f} s; {m['transcendentals_m']:.0f} M transcendentals"
        )

    profiles = {}
    if "paper" in args.shapes:
        for kind, alpha, rgb in [("neus", "sdf_diff", False), ("neus", "sdf_diff", True)] + (
            [("gaussian", "-", False), ("gaussian", "-", True)] if "gaussian" in args.renderers else []
        ):
            key = f"paper/{kind}/fast/{alpha}/{'depth+rgb' if rgb else 'depth'}"
            profiles[key] = profile_table("paper", alpha, rgb, args.threads, kind=kind)
            print(f"\nprofile {key} (one step, self CPU time):\n{profiles[key]}")

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            dict(
                note="wall clock on a shared 2-core VM (other jobs run concurrently); min = least disturbed",
                memory="growth of ru_maxrss over the timed steps in a fresh process per variant",
                machine=dict(platform=platform.platform(), threads=args.threads, torch=torch.__version__, **rates),
                shapes=SHAPES,
                results=results,
                agreement_float64=agree,
                floor_estimates=floors,
                profiles=profiles,
                total_wall_s=time.time() - t_start,
            ),
            indent=2,
        )
    )
    print(f"\nwrote {RESULTS} ({time.time() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
