"""A/B of the fast render head with and without the compiled trilinear kernels (``unipad.ops.native``)
at the paper shape.

    python benchmarks/render_ab.py [--threads 1 2] [--repeats 5]

Each case (threads x kernels on/off) runs in a fresh process: NeuS, fast lookup,
``alpha=sdf_diff``, forward + backward, depth-only and depth+RGB, min of ``--repeats`` steps after a warm-up.
Prints a table last and writes benchmarks/results/render_ab.json.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "render_ab.json"


def case(threads: int, use_native: bool, repeats: int) -> dict:
    """One case in this process (called through ``--case``)."""
    import torch

    sys.path.insert(0, str(HERE))
    sys.path.insert(0, str(HERE.parent))
    from render import make_inputs, make_renderer, step_fn

    from unipad.ops import native

    torch.set_num_threads(threads)
    if not use_native:
        native.usable = lambda *t: False
    res = {"threads": threads, "native": use_native and native.available()}
    for rgb in (False, True):
        volume, rays = make_inputs("paper")
        step = step_fn(make_renderer("paper", "fast", "sdf_diff").train(), volume, rays, rgb)
        step()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            step()
            times.append(time.perf_counter() - t0)
        res["depth_rgb_s" if rgb else "depth_s"] = min(times)
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--case", nargs=2, type=int, metavar=("THREADS", "NATIVE"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.case:
        print(json.dumps(case(args.case[0], bool(args.case[1]), args.repeats)))
        return 0
    rows = []
    for t in args.threads:
        for nat in (0, 1):
            out = subprocess.run([sys.executable, __file__, "--case", str(t), str(nat), "--repeats", str(args.repeats)],
                                 capture_output=True, text=True, check=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(f"done {rows[-1]}", file=sys.stderr)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(rows, indent=2))
    print("| threads | compiled kernels | depth s | depth+RGB s |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['threads']} | {'yes' if r['native'] else 'no'} | {r['depth_s']:.3f} | {r['depth_rgb_s']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
