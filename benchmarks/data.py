"""Data speed: synthetic-world generation, the nuScenes reader, and the data share of a training step.

1. Synthetic world: frames/s for LiDAR only, cameras only and a full frame.
2. nuScenes reader (``NuScenesDataset``, what ``data=nuscenes`` runs) on an export of the synthetic world in the
   nuScenes layout (the same files and tables as real nuScenes: ``.pcd.bin``, jpgs, devkit index), LiDAR only
   and with the 6 cameras, at the CPU preset's and the full 900 x 1600 image size.
3. Data share of a pre-training step: ``lightning``'s SimpleProfiler on a short real ``preset=cpu`` run
   (DataLoader workers as configured): time the loop waits for the next batch / time per training step.

Run: ``python benchmarks/data.py`` (a few minutes on 2 cores). Prints a table and writes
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


def bench_nuscenes(name: str, image_size: tuple[int, int], azimuth_steps: int, repeats: int, work: str) -> list[dict]:
    """Frames/s of the nuScenes reader on a 1-scene export (LiDAR only, and with the 6 cameras)."""
    from unipad.data.nuscenes.datamodule import NuScenesDataModule
    from unipad.data.synthetic.export_nuscenes import export_nuscenes

    root = os.path.join(work, f"nusc-{name}")
    if not os.path.isdir(root):
        world = SyntheticWorld(image_size=image_size, lidar_azimuth_steps=azimuth_steps)
        export_nuscenes(root, world, train_scenes=1, val_scenes=1, frames_per_scene=max(2, repeats + 1))
    rows = []
    for cams in ([], None):
        kw = {} if cams is None else {"cameras": cams}
        dm = NuScenesDataModule(root, sweeps=1, cache_dir=None, progress=False, **kw)
        dm.setup()
        ds = dm.train_set
        ds[0]  # warm-up
        n = len(ds)
        idx = iter(range(1, 10_000))
        s = _median_time(lambda: ds[next(idx) % n], repeats)
        rows.append({"preset": f"nuscenes reader, {name}", "image_size": list(image_size), "cameras": len(dm.cameras),
                     "points": int(len(ds[0]["points"])), "sample_s": s, "fps": 1 / s})
    return rows


def data_share(steps: int = 24) -> dict:
    """Share of a preset=cpu LiDAR pre-training step spent waiting for data (SimpleProfiler)."""
    import tempfile

    import lightning as L
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate
    from lightning.pytorch.profilers import SimpleProfiler

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    run_dir = tempfile.mkdtemp(prefix="unipad-data-share-")
    with initialize_config_dir(config_dir=os.path.join(root, "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"paths.run_dir={run_dir}", "data.cache_dir=null"])
    torch.set_num_threads(2)
    dm = instantiate(cfg.data)
    task = instantiate(cfg.task, run_config=None)
    prof = SimpleProfiler()
    trainer = L.Trainer(max_steps=steps, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=0, profiler=prof, num_sanity_val_steps=0)
    trainer.fit(task, datamodule=dm)
    d = prof.recorded_durations
    wait = [v for k, vs in d.items() if k.endswith("train_dataloader_next") for v in vs][2:]  # skip worker start-up
    step = [v for k, vs in d.items() if k.endswith("run_training_batch") for v in vs][2:]
    w, s = statistics.fmean(wait), statistics.fmean(step)
    return {"preset": "cpu", "modality": "lidar", "num_workers": int(cfg.data.num_workers),
            "batch_size": int(cfg.data.batch_size), "steps": len(step), "wait_s": w, "step_s": s,
            "share": w / (w + s)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7, help="repeats for the CPU presets")
    ap.add_argument("--full-repeats", type=int, default=1, help="repeats for the 900x1600 preset")
    ap.add_argument("--threads", type=int, default=1, help="Open3D raycast threads (0 = all cores)")
    ap.add_argument("--skip-full", action="store_true")
    ap.add_argument("--work", default="/tmp/unipad-bench-data", help="folder for the nuScenes-layout exports")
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
    nusc = bench_nuscenes("cpu", (96, 176), 512, args.repeats, args.work)
    if not args.skip_full:
        nusc += bench_nuscenes("full", (900, 1600), 1088, max(3, args.full_repeats), args.work)
    print(f"\n{'reader':28s} {'HxW':>9s} {'cams':>4s} {'points':>7s} {'ms/sample':>9s} {'samples/s':>9s}")
    for r in nusc:
        print(f"{r['preset']:28s} {r['image_size'][0]:4d}x{r['image_size'][1]:<4d} {r['cameras']:4d} {r['points']:7d} "
              f"{1e3 * r['sample_s']:9.1f} {r['fps']:9.2f}")
    share = data_share()
    print(f"\ndata share of a training step (preset=cpu, lidar, {share['num_workers']} worker(s), batch "
          f"{share['batch_size']}): wait {1e3 * share['wait_s']:.1f} ms / step {1e3 * share['step_s']:.0f} ms "
          f"= {100 * share['share']:.1f} % (target < 10 %)")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    meta = {"threads": args.threads, "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "note": "median wall time per frame (total_cpu_s: process CPU time); "
            "LiDAR-only and total include the per-frame scene build (BVH), cameras excludes it"}
    with open(args.out, "w") as fh:
        json.dump({"meta": meta, "results": rows, "nuscenes_reader": nusc, "data_share": share}, fh, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
