"""Synthetic-world generation speed: frames/s for LiDAR only, cameras only and a full frame.

Run: ``python benchmarks/data.py`` (about a minute on 2 cores). Prints a table and writes
``benchmarks/results/data.json``. Timings are single-threaded (``raycast_threads=1``, the
DataLoader-worker setting) unless ``--threads`` says otherwise; each number is the median
over the repeats, after one warm-up frame (layout generation is timed separately: it runs
once per scene and is cached).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import torch  # noqa: E402

from unipad.data.synthetic import sensors as S  # noqa: E402
from unipad.data.synthetic.world import SyntheticWorld  # noqa: E402

PRESETS = {
    "cpu-512": dict(image_size=(96, 176), lidar_azimuth_steps=512),
    "cpu-1024": dict(image_size=(96, 176), lidar_azimuth_steps=1024),
    "full": dict(image_size=(900, 1600), lidar_azimuth_steps=1088),
}


def _median_time(fn, repeats: int, cpu: bool = False) -> float:
    """Median wall (or process CPU) seconds of ``fn()``."""
    clock = time.process_time if cpu else time.perf_counter
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times)


def bench(name: str, kwargs: dict, repeats: int, threads: int) -> dict:
    world = SyntheticWorld(**kwargs, raycast_threads=threads)
    t0 = time.perf_counter()
    world.layout(0, 0)
    layout_s = time.perf_counter() - t0
    world.frame(0, 0, 0)  # warm-up (Open3D import, caches)
    frames = iter(range(1, 10_000))
    state_s = _median_time(lambda: world.frame_state(0, 0, next(frames)), repeats)
    lidar_s = _median_time(lambda: world.frame(0, 0, next(frames), cameras=False), repeats)
    st = world.frame_state(0, 0, 1)
    cams_s = _median_time(lambda: S.render_cameras(st.scene, world.rig, st.sun, world.shadows), repeats)
    total_s = _median_time(lambda: world.frame(0, 0, next(frames)), repeats)
    total_cpu_s = _median_time(lambda: world.frame(0, 0, next(frames)), repeats, cpu=True)
    f = world.frame(0, 0, 1)
    H, W = world.image_size
    return {
        "preset": name, "image_size": [H, W], "azimuth_steps": world.lidar_azimuth_steps,
        "points": int(len(f["points"])), "camera_rays": 6 * H * W, "triangles": int(len(st.scene.attrs.triangles)),
        "repeats": repeats, "layout_s": layout_s, "scene_build_s": state_s,
        "lidar_s": lidar_s, "cameras_s": cams_s, "total_s": total_s, "total_cpu_s": total_cpu_s,
        "lidar_fps": 1 / lidar_s, "cameras_fps": 1 / cams_s, "total_fps": 1 / total_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7, help="repeats for the CPU presets")
    ap.add_argument("--full-repeats", type=int, default=1, help="repeats for the 900x1600 preset")
    ap.add_argument("--threads", type=int, default=1, help="Open3D raycast threads (0 = all cores)")
    ap.add_argument("--skip-full", action="store_true")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "data.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)

    rows = []
    for name, kw in PRESETS.items():
        if name == "full" and args.skip_full:
            continue
        rows.append(bench(name, kw, args.full_repeats if name == "full" else args.repeats, args.threads))

    hdr = (f"{'preset':9s} {'HxW':>9s} {'az':>5s} {'points':>7s} {'tris':>6s} | {'layout s':>8s} {'place ms':>8s} | "
           f"{'LiDAR f/s':>9s} {'cams f/s':>8s} {'total f/s':>9s} {'total ms':>8s} {'CPU ms':>7s}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r['preset']:9s} {r['image_size'][0]:4d}x{r['image_size'][1]:<4d} {r['azimuth_steps']:5d} "
              f"{r['points']:7d} {r['triangles']:6d} | {r['layout_s']:8.3f} {1e3 * r['scene_build_s']:8.1f} | "
              f"{r['lidar_fps']:9.2f} {r['cameras_fps']:8.2f} {r['total_fps']:9.2f} {1e3 * r['total_s']:8.1f} "
              f"{1e3 * r['total_cpu_s']:7.1f}")
    print("layout: once per scene (cached); place: objects + ego pose + scene creation (Open3D builds the BVH "
          "lazily, so LiDAR-only and total include it); cameras: 6 views on a built scene; CPU ms: process time "
          "of a whole frame (less sensitive to other load than wall time)")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    meta = {"threads": args.threads, "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "note": "median wall time per frame (total_cpu_s: process CPU time); "
            "LiDAR-only and total include the per-frame scene build (BVH), cameras excludes it"}
    with open(args.out, "w") as fh:
        json.dump({"meta": meta, "results": rows}, fh, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
