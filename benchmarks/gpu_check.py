"""One prepared script for a GPU machine: checks the CUDA paths and times the paper-sized config.

    python benchmarks/gpu_check.py [--out DIR] [--sections render sparse step] [--quick] [--device cuda]

Sections (each runs on its own; a failure is recorded with its error and the others go on):
  render  the NeuS render head at the paper shape (3072 rays x (72 + 24) samples, 32-ch 180 x 180 x 5
          volume): fast vs reference lookup, sdf_diff vs cos alpha, depth vs depth+RGB; forward +
          backward time (CUDA-synchronised, min of repeats) and peak CUDA memory (lookup "fast:compile": the
          field MLP head under torch.compile, Triton on CUDA); plus fast (and fast:compile) ==
          reference in float64 on the device (max relative difference, must be <= 1e-6); the Gaussian
          splatting head (renderer=gaussian) on the same input with the torch backend and, where gsplat
          imports on CUDA, gsplat's rasteriser, with the two backends' depth / RGB difference.
  sparse  the torch-native sparse convs on the device against dense conv3d (float64, small grid),
          the spconv backend against the torch-native one where spconv is installed, and the
          SubM -> stride-2 -> inverse chain at 50k voxels (as benchmarks/sparse_conv.py) for both.
  heads   the UVTR query detection head alone at the official sizes (900 queries, 6 layers of 256, 10 denoising
          groups; 256-ch 180 x 180 x 5 volume, 40 boxes per frame, batch 2): forward + loss + backward time and
          peak CUDA memory, float32 and bf16 autocast.
  step    a whole pre-training step (benchmarks/step.py's measure) at preset=paper for LiDAR and camera
          (ConvNeXt-S), in float32 and (on CUDA) under bf16 autocast.

Prints a table last and writes gpu_check.json into --out (default: $OUT if set, else
benchmarks/results/). ``--device cpu --quick`` runs the same code at small sizes (a smoke test).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import traceback
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))


def _sync(device: str) -> float:
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return time.perf_counter()


def _peak_reset(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()


def _peak_mib(device: str) -> float | None:
    return torch.cuda.max_memory_allocated() / 2**20 if device.startswith("cuda") else None


def _to(volume, rays, device):
    from lightning.fabric.utilities.apply_func import move_data_to_device

    feat = volume.features.detach().to(device).requires_grad_()
    return volume.__class__(feat, volume.grid), move_data_to_device(rays, device)


def _time_step(step, repeats: int, device: str) -> dict:
    """One warm-up, then the min wall time of ``repeats`` steps and their peak CUDA memory."""
    step()
    _peak_reset(device)
    times = []
    for _ in range(repeats):
        t0 = _sync(device)
        step()
        times.append(_sync(device) - t0)
    return {"time_s": min(times), "peak_mib": _peak_mib(device)}


def render_section(device: str, quick: bool) -> list[dict]:
    from render import agreement, make_inputs, make_renderer, step_fn

    shape, repeats = ("cpu", 1) if quick else ("paper", 5)
    rows = []
    for lookup in ("fast", "reference"):
        for alpha in ("sdf_diff", "cos"):
            for rgb in (False, True):
                volume, rays = _to(*make_inputs(shape), device)
                step = step_fn(make_renderer(shape, lookup, alpha).to(device).train(), volume, rays, rgb)
                rows.append({"section": "render", "shape": shape, "lookup": lookup, "alpha": alpha,
                             "loss": "depth+rgb" if rgb else "depth", **_time_step(step, repeats, device)})
    # the field MLP head under torch.compile (Triton kernels on CUDA; fused_mlp backend "compile"), vs the rows above
    for rgb in (False, True):
        volume, rays = _to(*make_inputs(shape), device)
        step = step_fn(make_renderer(shape, "fast:compile", "sdf_diff").to(device).train(), volume, rays, rgb)
        rows.append({"section": "render", "shape": shape, "lookup": "fast:compile", "alpha": "sdf_diff",
                     "loss": "depth+rgb" if rgb else "depth", **_time_step(step, repeats, device)})
    rows.append({"section": "render-agreement", "lookup": "fast:compile", **_compiled_head_agreement(device, quick)})
    backends = ["torch"]
    if device.startswith("cuda"):
        try:
            import gsplat  # noqa: F401

            backends.append("gsplat")
        except ImportError as e:
            rows.append({"section": "render-gaussian", "backend": "gsplat", "skipped": f"gsplat: {e}"})
    outs = {}
    for backend in backends:
        for rgb in (False, True):
            volume, rays = _to(*make_inputs(shape), device)
            r = make_renderer(shape, "fast", "-", kind="gaussian").to(device).train()
            r.backend = backend
            rows.append({"section": "render-gaussian", "shape": shape, "backend": backend,
                         "loss": "depth+rgb" if rgb else "depth", **_time_step(step_fn(r, volume, rays, rgb), repeats, device)})
            with torch.no_grad():
                outs[(backend, rgb)] = r.eval()(volume, rays, need_rgb=rgb)
    if "gsplat" in backends:
        a, b = outs[("torch", True)], outs[("gsplat", True)]
        rows.append({"section": "render-gaussian-agreement", "depth_max_abs_m": float((a.depth - b.depth).abs().max()),
                     "rgb_max_abs": float((a.rgb - b.rgb).abs().max())})
    # float64 agreement on the device: agreement() builds CPU inputs; run it with the device as default
    prev = torch.get_default_device()
    torch.set_default_device(device)
    try:
        for r in agreement(rays=32 if quick else 96):
            rows.append({"section": "render-agreement", **r})
    finally:
        torch.set_default_device(prev)
    return rows


def _compiled_head_agreement(device: str, quick: bool) -> dict:
    """torch.compile-d field head vs the reference render head in float64 on the device (max relative diff)."""
    from render import make_inputs, make_renderer

    res = []
    for lookup in ("fast:compile", "reference"):
        volume, rays = _to(*make_inputs("cpu", dtype=torch.float64, rays=32 if quick else 96), device)
        r = make_renderer("cpu", lookup, "sdf_diff").to(device).double().train()
        out = r(volume, rays, need_rgb=True, generator=torch.Generator().manual_seed(1))
        ((out.depth - rays.depth).abs().mean() + (out.rgb - rays.rgb).abs().mean()).backward()
        res.append((out.depth.detach(), out.rgb.detach(), volume.features.grad))
    make_renderer("cpu", "fast", "sdf_diff")  # back to the default backend

    def rel(a, b):
        return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))

    (d0, c0, g0), (d1, c1, g1) = res
    row = {"depth": rel(d0, d1), "rgb_out": rel(c0, c1), "volume_grad": rel(g0, g1)}
    row["ok"] = all(v <= 1e-6 for v in row.values())
    return row


def _chain(backend):
    """SubM -> stride-2 conv -> inverse conv, 16 channels, built by a backend's layer factory."""
    return torch.nn.ModuleList([backend.subm(16, 16, 3, indice_key="s1"), backend.conv(16, 16, 3, 2, 1, indice_key="d1"),
                                backend.inverse(16, 16, 3, indice_key="d1")])


def _run_chain(backend, chain, feats, coords, shape):
    from unipad.geometry import Voxels

    x = backend.from_voxels(Voxels(feats, coords, shape, 1))
    return backend.to_dense(chain[2](chain[1](chain[0](x))))


def sparse_section(device: str, quick: bool) -> list[dict]:
    """torch-native on the device == torch-native on the CPU (which the suite tests against dense conv3d),
    spconv == torch-native with the same weights, and the chain's speed per backend."""
    from sparse_conv import SHAPE, uniform_sites

    from unipad.sparse.backend import get_sparse_backend, resolve_backend

    rows = []
    torch_b = get_sparse_backend("torch")
    names = ["torch"] + (["spconv"] if device.startswith("cuda") and resolve_backend("auto") == "spconv" else [])
    torch.manual_seed(0)
    ref_chain = _chain(torch_b)
    small = uniform_sites(2000, shape=(10, 40, 40))
    feats = torch.randn(len(small), 16)
    ref = _run_chain(torch_b, ref_chain, feats, small, (10, 40, 40))
    for name in names:
        backend = get_sparse_backend(name)
        chain = _chain(backend).to(device)
        chain.load_state_dict(ref_chain.state_dict())
        out = _run_chain(backend, chain, feats.to(device), small.to(device), (10, 40, 40)).float().cpu()
        rows.append({"section": "sparse", "check": f"{name} on {device} == torch on cpu (dense output)",
                     "max_abs_diff": float((out - ref).abs().max()), "ref_max": float(ref.abs().max())})
    n_sites = 5_000 if quick else 50_000
    sites = uniform_sites(n_sites).to(device)
    for name in names:
        backend = get_sparse_backend(name)
        chain = _chain(backend).to(device)
        times = []
        for _ in range(3 if quick else 5):
            x = torch.randn(len(sites), 16, device=device, requires_grad=True)
            t0 = _sync(device)
            _run_chain(backend, chain, x, sites, SHAPE).square().sum().backward()
            times.append(_sync(device) - t0)
        rows.append({"section": "sparse", "check": f"{name}: SubM -> s2 -> inverse fwd+bwd (incl. dense out)",
                     "sites": n_sites, "time_s": min(times[1:])})
    return rows


def step_section(device: str, quick: bool) -> list[dict]:
    from step import measure

    preset = "test" if quick else "paper"
    cases = {"lidar": ["modality=lidar"], "camera (convnext_s)": ["modality=camera", "encoder=convnext_s"]}
    rows = []
    for name, overrides in cases.items():
        for precision in ("32", "bf16") if device.startswith("cuda") else ("32",):  # CPU bf16: slow, not the point
            ctx = (torch.autocast(device_type=device.split(":")[0], dtype=torch.bfloat16) if precision == "bf16"
                   else torch.autocast(device_type="cpu", enabled=False))
            with ctx:
                r = measure(overrides, preset, 1 if quick else 3, device)
            rows.append({"section": "step", "case": name, "precision": precision, "preset": preset,
                         "step_s": r["step_s"], "peak_cuda_gib": r.get("peak_cuda_gib"),
                         "breakdown_s": r["breakdown_s"]})
    return rows


def heads_section(device: str, quick: bool) -> list[dict]:
    from unipad.boxes.hungarian import HungarianAssigner
    from unipad.heads.uvtr_head import UVTRHead

    pc_range = [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0]
    C, (Z, Y, X), Q, E, M = (16, (4, 16, 16), 30, 16, 5) if quick else (256, (5, 180, 180), 900, 256, 40)
    g = torch.Generator().manual_seed(0)
    head = UVTRHead(C, pc_range, HungarianAssigner(), embed_dims=E, num_queries=Q,
                    num_heads=2 if quick else 8, ffn_channels=2 * E).to(device).train()
    volume = torch.randn(2, C, Z, Y, X, generator=g).to(device).requires_grad_(True)
    boxes = []
    for _ in range(2):
        b = torch.zeros(M, 9)
        b[:, :2] = torch.rand(M, 2, generator=g) * 80 - 40
        b[:, 3:6] = torch.rand(M, 3, generator=g) * 3 + 0.5
        b[:, 6] = torch.rand(M, generator=g) * 6 - 3
        boxes.append(b.to(device))
    labels = [torch.randint(0, 10, (M,), generator=g).to(device) for _ in range(2)]
    rows = []
    for precision in ("32", "bf16") if device.startswith("cuda") else ("32",):
        ctx = (torch.autocast(device_type=device.split(":")[0], dtype=torch.bfloat16) if precision == "bf16"
               else torch.autocast(device_type="cpu", enabled=False))
        times = []
        for _ in range(2 if quick else 4):  # the first one warms up
            _peak_reset(device)
            t0 = _sync(device)
            with ctx:
                out = head(volume, boxes, labels)
                loss = sum(head.loss(out, boxes, labels).values())
            loss.backward()
            times.append(_sync(device) - t0)
            head.zero_grad(set_to_none=True)
            volume.grad = None
        rows.append({"section": "heads", "case": "uvtr", "precision": precision, "queries": Q, "layers": 6,
                     "embed_dims": E, "fwd_bwd_s": min(times[1:]), "peak_mib": _peak_mib(device)})
    return rows


SECTIONS = {"render": render_section, "sparse": sparse_section, "heads": heads_section, "step": step_section}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--sections", nargs="+", default=list(SECTIONS), choices=list(SECTIONS))
    p.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    p.add_argument("--out", type=Path, default=Path(os.environ["OUT"]) if os.environ.get("OUT") else HERE / "results")
    args = p.parse_args(argv)
    info = {"torch": torch.__version__, "device": args.device, "python": platform.python_version(),
            "cuda": torch.version.cuda, "threads": torch.get_num_threads()}
    if args.device.startswith("cuda"):
        info["gpu"] = torch.cuda.get_device_name()
    rows, errors = [], {}
    for name in args.sections:
        t0 = time.perf_counter()
        try:
            rows += SECTIONS[name](args.device, args.quick)
        except Exception as err:  # noqa: BLE001 -- record and go on: one broken path must not hide the others
            errors[name] = f"{type(err).__name__}: {err}"
            print(f"section {name} failed:\n{traceback.format_exc()}", file=sys.stderr)
        print(f"section {name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gpu_check.json").write_text(json.dumps({"info": info, "rows": rows, "errors": errors}, indent=2))
    print(f"\n{info}")
    for r in rows:
        print(" | ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()
                         if k != "breakdown_s"))
    for name, err in errors.items():
        print(f"FAILED {name}: {err}")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
