"""Interleaved A/B of the camera lift: this checkout's LSS view transform against the one of a base commit.

    python benchmarks/lift.py [--base 5c4763e] [--preset cpu] [--repeats 7] [--threads 1] [--batch 2]
                              [--overrides experiment=gain/default/cam_det ...] [--out benchmarks/results/lift.json]

Both arms are the composed ``view_transform`` (``modality=camera preset=<p>`` plus ``--overrides``) built with the
same weights: "base" from ``unipad/view_transforms/lss.py`` as committed at ``--base`` (``git show``, loaded as a
module beside the checkout's other code), "new" from the working tree. Inputs: the preset's camera rig (its
``lidar2img``, repeated ``--batch`` times), random features of the lifted FPN level's size
(padded image / stride). Per repeat, in alternating order (base first on even repeats), each arm times:

- ``lift``: ``lift_splat`` forward + backward (depth softmax x context -> voxels) on fixed logits and context;
- ``view transform``: the whole module, forward + backward (depth net + lift + volume convs), train mode;
- new arm only, ``lift, new cameras``: ``lift_splat`` with ``lidar2img`` changed every call (a rig under
  augmentation: the frustum's voxel rows are rebuilt);
- ``depth net`` (the same code in both arms, timed once): forward + backward, with its conv FLOPs as achieved
  GFLOP/s beside a GEMM of its 3x3 convs' im2col shape timed in the same loop.

Prints per case the medians, min-max and the median of the per-repeat ratios, and first checks the arms agree
(volume and gradients at the real shape). Writes the rows as JSON (atomically).

``--steps``: instead, the whole training step (``benchmarks/step.py``'s ``measure``: one real batch, forward +
backward + optimizer, the breakdown per stage) of the camera pre-training and camera detection cases (``STEP_CASES``),
base and new alternately, ``--repeats`` times each: one warm-up and one timed step per build. The new arm rebuilds
the frustum's voxel rows in every step (as a run whose cameras change with augmentation; a fixed rig reuses them).
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from lift_coverage import camera_rig, compose_camera, level_sizes, level_strides, pad_divisor

from unipad.artifacts.checkpoint import write_json

STEP_CASES = ("camera (convnext_nano, lss_aspp, stride 8: the preset default)",
              "finetune: camera detection (center, gain cam_det)")
DEFAULT_BASE = "5c4763e"  # the commit before the fused lift kernels
LSS = "unipad/view_transforms/lss.py"


def base_module_dir(base: str, folder: Path) -> str:
    """Write ``lss.py`` as committed at ``base`` to ``folder/lss_base.py``; returns its module name."""
    res = subprocess.run(["git", "-C", str(ROOT), "show", f"{base}:{LSS}"], capture_output=True, text=True,
                         check=False)
    if res.returncode != 0:
        raise SystemExit(f"error: --base {base}: git show {base}:{LSS} failed: {res.stderr.strip()}")
    (folder / "lss_base.py").write_text(res.stdout)
    sys.path.insert(0, str(folder))
    return "lss_base"


def build_arms(cfg, module: str) -> dict[str, torch.nn.Module]:
    """{"base", "new"}: the composed view transform from the base module and from the checkout, equal weights."""
    new = instantiate(cfg.view_transform)
    node = OmegaConf.to_container(cfg.view_transform, resolve=True)
    node["_target_"] = f"{module}.LSSViewTransform"
    base = instantiate(OmegaConf.create(node))
    base.load_state_dict(new.state_dict())
    return {"base": base.train(), "new": new.train()}


def step_ab(base_cls, preset: str, repeats: int) -> list[dict]:
    """Whole-step A/B rows of ``STEP_CASES`` (see the module docstring): ``unipad.view_transforms.lss``'s class is
    swapped for the base one while the base arm builds its task (Hydra resolves ``_target_`` at build time)."""
    import step as step_bench

    from unipad.view_transforms import lss

    class Rebuilding(lss.LSSViewTransform):  # the new lift without reuse of the frustum rows between steps
        def frustum_index(self, *args):
            self._index_cache = None
            return super().frustum_index(*args)

    new_cls = lss.LSSViewTransform
    arms = {"base": base_cls, "new": Rebuilding}
    cases = {**step_bench.CASES, **step_bench.FINETUNE_CASES}
    rows = []
    for case in STEP_CASES:
        runs: dict[str, list[dict]] = {a: [] for a in arms}
        for r in range(repeats):
            for a in (("base", "new") if r % 2 == 0 else ("new", "base")):
                lss.LSSViewTransform = arms[a]
                try:
                    res = step_bench.measure(cases[case], preset, 1, data=False)
                finally:
                    lss.LSSViewTransform = new_cls
                fwd, bwd = res["breakdown"]["forward"], res["breakdown"]["backward"]
                vt = sum(v for k, v in [*fwd.items(), *bwd.items()] if "view_transform" in k)
                runs[a].append({"step_s": res["step_s"], "view_transform_s": vt})
                print(f"{case} {a}: step {res['step_s']:.3f} s, view transform {vt:.3f} s", file=sys.stderr)
        row = {"case": case}
        for a, rs in runs.items():
            row[a] = {k: {"median_s": statistics.median(x[k] for x in rs), "min_s": min(x[k] for x in rs),
                          "max_s": max(x[k] for x in rs), "runs_s": [x[k] for x in rs]}
                      for k in ("step_s", "view_transform_s")}
        row["step_speedup_of_medians"] = row["base"]["step_s"]["median_s"] / row["new"]["step_s"]["median_s"]
        row["step_speedup_median_of_pairs"] = statistics.median(
            b["step_s"] / n["step_s"] for b, n in zip(runs["base"], runs["new"]))
        rows.append(row)
    print(f"\nwhole training step, preset={preset}, {torch.get_num_threads()} thread(s), {repeats} builds per arm")
    print(f"{'case':<58} {'base step s':>22} {'new step s':>22} {'speed-up':>9} {'view transform base -> new':>28}")
    for row in rows:
        b, n = row["base"], row["new"]
        print(f"{row['case']:<58} {b['step_s']['median_s']:.3f} ({b['step_s']['min_s']:.2f}-{b['step_s']['max_s']:.2f})"
              f"   {n['step_s']['median_s']:.3f} ({n['step_s']['min_s']:.2f}-{n['step_s']['max_s']:.2f})"
              f" {row['step_speedup_median_of_pairs']:>8.2f}x"
              f"   {b['view_transform_s']['median_s']:.3f} -> {n['view_transform_s']['median_s']:.3f} s")
    return rows


def conv_flops(module: torch.nn.Module, x: torch.Tensor) -> float:
    """Forward FLOPs of the Conv2d layers of ``module`` on ``x`` (2 per multiply-add, padding taps included)."""
    total = [0.0]

    def hook(conv, _inputs, out):
        total[0] += 2.0 * out.numel() * (conv.in_channels // conv.groups) * conv.kernel_size[0] * conv.kernel_size[1]

    handles = [m.register_forward_hook(hook) for m in module.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.no_grad():
        module(x)
    for hd in handles:
        hd.remove()
    return total[0]


def _fwd_bwd(fn, inputs, gout) -> float:
    t0 = time.perf_counter()
    out = fn()
    out.backward(gout)
    for x in inputs:
        x.grad = None
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default=DEFAULT_BASE)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--overrides", nargs="*", default=[])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--steps", action="store_true", help="the whole-step A/B of STEP_CASES instead")
    ap.add_argument("--out", default=None, help="JSON of the rows (default benchmarks/results/lift[_steps].json)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        raise SystemExit(f"error: --repeats {args.repeats}: expected >= 1")
    torch.set_num_threads(args.threads)
    out = args.out or str(ROOT / "benchmarks" / "results" / ("lift_steps.json" if args.steps else "lift.json"))
    if args.steps:
        with tempfile.TemporaryDirectory() as tmp:
            module = base_module_dir(args.base, Path(tmp))
            base_cls = __import__(module).LSSViewTransform
        rows = step_ab(base_cls, args.preset, args.repeats)
        write_json(out, {"base": args.base, "preset": args.preset, "threads": args.threads, "rows": rows,
                         "date": time.strftime("%Y-%m-%d %H:%M")})
        print(f"wrote {out}")
        return 0
    cfg, choices = compose_camera([f"preset={args.preset}", *args.overrides])
    if not cfg.view_transform._target_.endswith("lss.LSSViewTransform"):
        raise SystemExit(f"error: view_transform={choices.get('view_transform')}: expected an LSS lift "
                         f"(unipad.view_transforms.lss.LSSViewTransform), got {cfg.view_transform._target_}")
    l2i, image_hw = camera_rig(cfg)
    d = pad_divisor(cfg)
    padded = (-(-image_hw[0] // d) * d, -(-image_hw[1] // d) * d)
    with tempfile.TemporaryDirectory() as tmp:
        arms = build_arms(cfg, base_module_dir(args.base, Path(tmp)))
    new = arms["new"]
    h, w = level_sizes(padded, level_strides(cfg))[new.level]
    B, N, D, C = args.batch, l2i.shape[0], new.bins.numel(), new.out_channels
    Ci = cfg.view_transform.in_channels
    gen = torch.Generator().manual_seed(0)
    L = l2i[None].expand(B, -1, -1, -1).contiguous()
    logits = torch.randn(B, N, D, h, w, generator=gen, requires_grad=True)
    ctx = torch.randn(B, N, C, h, w, generator=gen, requires_grad=True)
    feat = torch.randn(B, N, Ci, h, w, generator=gen, requires_grad=True)
    gvol = torch.randn(B, C, *new.grid.shape_zyx, generator=gen)

    # the arms agree at the real shape (the forward bit for bit; the backward up to summation order)
    got = {}
    for name, vt in arms.items():
        vol = vt.lift_splat(logits, ctx, L, padded)
        got[name] = (vol.detach(), *torch.autograd.grad(vol, (logits, ctx), gvol))
    agree = {"volume_bit_identical": bool(torch.equal(got["base"][0], got["new"][0])),
             "max_abs_diff": {k: float((a - b).abs().max()) for k, a, b in
                              zip(("volume", "d_logits", "d_context"), got["base"], got["new"])}}
    print(f"agreement: {agree}")

    def moved():  # another rig every call: the pixel offsets of lidar2img (rows u z, v z) changed
        m = L.clone()
        m[..., :2, 3] += torch.rand(B, N, 2, generator=gen) - 0.5
        return m

    cases = {
        "lift": lambda vt: _fwd_bwd(lambda: vt.lift_splat(logits, ctx, L, padded), (logits, ctx), gvol),
        "view transform": lambda vt: _fwd_bwd(lambda: vt([feat], L, padded).volume, [feat, *vt.parameters()], gvol),
    }
    times = {(c, a): [] for c in cases for a in arms}
    times[("lift, new cameras", "new")] = []
    # the depth net (the same code in both arms): its conv FLOPs against a GEMM of its im2col shape, same run
    times[("depth net", "new")] = []
    feat2d = feat.detach().reshape(B * N, Ci, h, w).requires_grad_()
    flops = conv_flops(new.depth_net, feat2d)
    gdepth = torch.randn(B * N, D + C, h, w, generator=gen)
    gemm_a, gemm_b, gemm_s = torch.randn(B * N * h * w, 9 * Ci), torch.randn(9 * Ci, 96), []
    for c, fn in cases.items():  # warm-up
        for vt in arms.values():
            fn(vt)
    for r in range(args.repeats):
        order = ("base", "new") if r % 2 == 0 else ("new", "base")
        for c, fn in cases.items():
            for a in order:
                times[(c, a)].append(fn(arms[a]))
        m = moved()
        times[("lift, new cameras", "new")].append(
            _fwd_bwd(lambda m=m: new.lift_splat(logits, ctx, m, padded), (logits, ctx), gvol))
        times[("depth net", "new")].append(_fwd_bwd(lambda: new.depth_net(feat2d), [feat2d, *new.parameters()],
                                                    gdepth))
        t0 = time.perf_counter()
        torch.mm(gemm_a, gemm_b)
        gemm_s.append(time.perf_counter() - t0)

    rows = []
    for c in [*cases, "lift, new cameras", "depth net"]:
        row = {"case": c}
        for a in arms:
            ts = times.get((c, a))
            if ts:
                row[a] = {"median_s": statistics.median(ts), "min_s": min(ts), "max_s": max(ts), "runs_s": ts}
        if "base" in row and "new" in row:
            row["speedup_of_medians"] = row["base"]["median_s"] / row["new"]["median_s"]
            row["speedup_median_of_pairs"] = statistics.median(
                b / n for b, n in zip(times[(c, "base")], times[(c, "new")]))
        rows.append(row)
    print(f"\npreset={args.preset} {' '.join(args.overrides)}: B={B} x N={N} cameras, lifted {h} x {w} cells, "
          f"D={D} bins, C={C}, grid {tuple(new.grid.shape_zyx)}, {args.threads} thread(s), {args.repeats} repeats, "
          f"base {args.base}")
    print(f"{'case':<20} {'base median (min-max) s':>26} {'new median (min-max) s':>26} {'speed-up':>9}")
    base_lift = rows[0]["base"]["median_s"]
    for row in rows:
        cells = []
        for a in arms:
            s = row.get(a)
            cells.append(f"{s['median_s']:.4f} ({s['min_s']:.4f}-{s['max_s']:.4f})" if s else "-")
        sp = row.get("speedup_median_of_pairs")
        if sp is None and row["case"] == "lift, new cameras":
            sp = base_lift / row["new"]["median_s"]  # against the base lift (which has no cache)
        print(f"{row['case']:<20} {cells[0]:>26} {cells[1]:>26} " + (f"{sp:>8.1f}x" if sp else f"{'-':>9}"))
    dn_rate = 3 * flops / rows[-1]["new"]["median_s"] / 1e9  # forward + input and weight gradients
    gemm_rate = 2 * gemm_a.shape[0] * gemm_a.shape[1] * gemm_b.shape[1] / statistics.median(gemm_s) / 1e9
    print(f"depth net: {flops / 1e9:.2f} GFLOP of convs forward, forward + backward at {dn_rate:.0f} GFLOP/s; "
          f"a GEMM [{gemm_a.shape[0]}, {gemm_a.shape[1]}] x [{gemm_b.shape[1]}] in the same run "
          f"{gemm_rate:.0f} GFLOP/s")
    rows[-1]["conv_gflop_forward"] = flops / 1e9
    rows[-1]["gflops_achieved"] = dn_rate
    rows[-1]["gemm_gflops_same_run"] = gemm_rate
    write_json(out, {"base": args.base, "preset": args.preset, "overrides": args.overrides,
                          "threads": args.threads, "batch": B, "cameras": N, "feature_hw": [h, w], "depth_bins": D,
                          "channels": C, "grid_zyx": list(new.grid.shape_zyx), "agreement": agree, "rows": rows,
                          "date": time.strftime("%Y-%m-%d %H:%M")})
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
