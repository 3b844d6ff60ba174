"""Data speed: synthetic-world generation, the nuScenes reader, and the data share of a training step.

1. Synthetic world: frames/s for LiDAR only, cameras only and a full frame.
2. nuScenes reader (``NuScenesDataset``, what ``data=nuscenes`` runs) on an export of the synthetic world in the
   nuScenes layout (the same files and tables as real nuScenes: ``.pcd.bin``, jpgs, devkit index), LiDAR only
   and with the 6 cameras, at the CPU preset's and the full 900 x 1600 image size.
3. Data share of a pre-training step: ``lightning``'s SimpleProfiler on a short real ``preset=cpu`` run
   (DataLoader workers as configured): time the loop waits for the next batch / time per training step.

4. ``--full-res``: only the paper preset's synthetic data (``conf/data/synthetic.yaml`` + ``conf/preset/
   paper/data_synthetic.yaml``: 6 x 900 x 1600 cameras, 1088 azimuth steps, 10 sweeps): a per-stage breakdown of one
   frame (self time of each step of the render path), frames/s through a torch DataLoader with 0, 1 and 2
   workers, and the time to read a cached frame (``SyntheticDataset`` with ``cache_dir``). Writes
   ``benchmarks/results/data_full_res.json``.

5. ``--prepare-ab OLD_CHECKOUT``: ``prepare_data.py``'s cache fill (the paper preset's camera frames, ``--ab-frames``
   fresh frames on ``--ab-workers`` processes) run alternately from an older checkout (e.g. ``git archive fe3bda2 |
   tar -x -C /tmp/old``) and this one, ``--ab-repeats`` times each: frames/s and the workers' CPU seconds per
   frame, medians and new/old ratios. Writes ``benchmarks/results/data_prepare_ab.json``.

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

import torch

from unipad.data.synthetic import sensors as S
from unipad.data.synthetic.world import SyntheticWorld

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PRESETS = {
    "cpu-512": {"image_size": (96, 176), "lidar_azimuth_steps": 512},
    "cpu-1024": {"image_size": (96, 176), "lidar_azimuth_steps": 1024},
    "full": {"image_size": (900, 1600), "lidar_azimuth_steps": 1088},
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
        "points": len(f["points"]), "camera_rays": 6 * H * W, "triangles": len(st.scene.attrs.triangles),
        "repeats": repeats, "layout_s": layout_s, "scene_build_s": state_s,
        "lidar_s": lidar_s, "cameras_s": cams_s, "total_s": total_s, "total_cpu_s": total_cpu_s,
        "lidar_fps": 1 / lidar_s, "cameras_fps": 1 / cams_s, "total_fps": 1 / total_s,
    }


def paper_world(**overrides) -> SyntheticWorld:
    """The ``SyntheticWorld`` of ``preset=paper data=synthetic``: the data config's world with the preset's sizes."""
    from omegaconf import OmegaConf

    base = OmegaConf.load(os.path.join(ROOT, "conf", "data", "synthetic.yaml")).world
    preset = OmegaConf.load(os.path.join(ROOT, "conf", "preset", "paper", "data_synthetic.yaml")).world
    cfg = OmegaConf.to_container(OmegaConf.merge(base, preset))
    cfg.pop("_target_")
    return SyntheticWorld(**{**cfg, **overrides})


class StageTimer:
    """Self time of wrapped functions, keyed by their call path ("cameras / shade rays / ..."), while active."""

    def __init__(self) -> None:
        self.self_s: dict[str, float] = {}
        self._stack: list[list] = []  # [path, child seconds]
        self._undo: list[tuple] = []

    def wrap(self, owner, name: str, label: str) -> None:
        fn = getattr(owner, name)

        def timed(*args, **kwargs):
            path = f"{self._stack[-1][0]} / {label}" if self._stack else label
            self._stack.append([path, 0.0])
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                child = self._stack.pop()[1]
                self.self_s[path] = self.self_s.get(path, 0.0) + dt - child
                if self._stack:
                    self._stack[-1][1] += dt

        setattr(owner, name, timed)
        self._undo.append((owner, name, fn))

    def restore(self) -> None:
        for owner, name, fn in reversed(self._undo):
            setattr(owner, name, fn)
        self._undo.clear()


# (owner, attribute, label) of every step of a frame's render path that the breakdown times (the earlier names
# too, so the breakdown runs on an older checkout)
STAGES = (
    (SyntheticWorld, "state_at", "scene build"),
    (SyntheticWorld, "sweep_points", "sweeps 2.."),
    (S, "cast_lidar", "LiDAR"),
    (S, "render_cameras", "cameras"),
    (S.CameraRig, "camera_rays", "camera rays"),
    (S.CameraRig, "pixel_rays", "camera rays"),  # the render path before 2026-12-18
    (S.MeshScene, "cast_rays", "raycast"),
    (S, "cast_cameras", "raster raycast"),  # camera_raycaster=raster (2026-12-24)
    (S, "shade_camera", "shade camera"),  # compiled shading (2026-12-24)
    (getattr(S, "SunGrid", None), "__init__", "sun grid build"),
    (getattr(S, "SunGrid", None), "occluded_rays", "shadow raycast (sun grid)"),
    (S, "shade_rays", "shade rays"),
    (S, "sky_colour", "sky"),
    (S, "shade_hits", "shade hits"),
    (S.MeshScene, "texcoords", "texcoords"),
    (S, "surface_colour", "surface_colour"),
    (S, "shadow_rays", "shadow rays"),
    (S.MeshScene, "occluded_rays", "shadow raycast"),
    (S.MeshScene, "occluded", "shadow raycast"),  # before 2026-12-18
)
STAGE_NOTE = ("self time of each step (its callees' time taken out), by call path: scene build = objects posed + "
              "Open3D scene (its BVH is built lazily, in the first LiDAR raycast); cameras = depth maps + loops; "
              "shade rays = hit/sky gathers + uint8; shade hits = facing normals + Lambert; the raycasts are Open3D")


def stage_breakdown(world: SyntheticWorld, frames: list[int]) -> dict:
    """Per-stage self seconds and the whole ``world.frame`` (wall and CPU) of the fastest of ``frames[1:]``
    (scene 0; ``frames[0]`` warms up)."""
    world.frame(0, 0, frames[0])  # warm-up (Open3D import, layout, caches)
    runs = []
    for fr in frames[1:]:
        timer = StageTimer()
        for owner, name, label in STAGES:
            if owner is not None and hasattr(owner, name):  # older revisions lack some steps
                timer.wrap(owner, name, label)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            world.frame(0, 0, fr)
        finally:
            timer.restore()
        runs.append({"stages_s": timer.self_s, "frame_s": time.perf_counter() - t0,
                     "frame_cpu_s": time.process_time() - c0})
    return {**min(runs, key=lambda r: r["frame_s"]), "frames": len(runs)}


def loader_fps(world: SyntheticWorld, workers: int, frames: int) -> dict:
    """Frames/s through a torch DataLoader (batch 1) over fresh frames, after the first batch (worker start-up)."""
    from unipad.data.synthetic.dataset import SyntheticDataset

    ds = SyntheticDataset(world, seed=0, scenes=[workers + 1], frames_per_scene=frames + 1)
    loader = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=workers)
    it = iter(loader)
    next(it)
    t0 = time.perf_counter()
    n = sum(1 for _ in it)
    dt = time.perf_counter() - t0
    return {"workers": workers, "frames": n, "seconds": dt, "fps": n / dt}


def cached_read(world: SyntheticWorld, repeats: int, work: str) -> dict:
    """Seconds to read one cached frame: ``load_frame`` (the .npz) and ``__getitem__`` (+ numpy -> torch)."""
    import shutil

    from unipad.data.synthetic.dataset import SyntheticDataset

    folder = os.path.join(work, "cache-full-res")
    shutil.rmtree(folder, ignore_errors=True)
    ds = SyntheticDataset(world, seed=0, scenes=[9], frames_per_scene=2, cache_dir=folder)
    ds.load_frame(0)  # writes the cache file
    path = ds.cache_path(9, 0)
    read = min(_median_time(lambda: ds.load_frame(0), 1) for _ in range(repeats))
    item = min(_median_time(lambda: ds[0], 1) for _ in range(repeats))
    return {"file_mb": os.path.getsize(path) / 2**20, "load_frame_s": read, "getitem_s": item}


def full_res(args) -> None:
    """``--full-res``: the paper preset's synthetic data, stage by stage, through DataLoader workers and the cache."""
    world = paper_world(raycast_threads=args.threads)
    H, W = world.image_size
    print(f"paper synthetic world: 6 x {H}x{W} cameras, {world.lidar_azimuth_steps} azimuth steps, "
          f"{world.sweeps} sweeps, raycast threads {args.threads}")
    bd = stage_breakdown(world, list(range(args.full_repeats + 1)))
    print(f"\n{'stage (self time, fastest of ' + str(bd['frames']) + ' frames)':56s} {'ms':>8s} {'share':>6s}")
    for k, v in sorted(bd["stages_s"].items(), key=lambda kv: -kv[1]):
        print(f"{k:56s} {1e3 * v:8.1f} {100 * v / bd['frame_s']:5.1f}%")
    rest = bd["frame_s"] - sum(bd["stages_s"].values())
    print(f"{'(frame dict, box counts: untimed)':56s} {1e3 * rest:8.1f}")
    print(f"{'whole frame: wall':56s} {1e3 * bd['frame_s']:8.1f}  ({1 / bd['frame_s']:.2f} frames/s)")
    print(f"{'whole frame: process CPU':56s} {1e3 * bd['frame_cpu_s']:8.1f}")
    print(STAGE_NOTE)
    loaders = [loader_fps(paper_world(raycast_threads=1), w, args.loader_frames) for w in args.workers]
    for r in loaders:
        print(f"DataLoader, {r['workers']} worker(s), raycast threads 1: {r['fps']:.2f} frames/s "
              f"({r['frames']} frames in {r['seconds']:.1f} s)")
    cached = cached_read(world, max(3, args.repeats), args.work)
    print(f"cached frame ({cached['file_mb']:.0f} MB .npz): load_frame {1e3 * cached['load_frame_s']:.1f} ms, "
          f"__getitem__ (+ torch, images to float) {1e3 * cached['getitem_s']:.1f} ms")
    out = os.path.join(os.path.dirname(args.out), "data_full_res.json")
    meta = {"threads": args.threads, "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "load_average": os.getloadavg(), "world": world.config(),
            "note": f"stages: {STAGE_NOTE}; the fastest of the frames. DataLoader: batch 1, after the first batch"}
    with open(out, "w") as fh:
        json.dump({"meta": meta, "breakdown": bd, "loaders": loaders, "cached": cached}, fh, indent=2)
    print(f"wrote {out}")


# one prepare_data.py fill from the checkout argv[1] (its own unipad) into the fresh cache argv[2]: a JSON line
_PREPARE_RUN = r"""
import json, os, resource, shutil, sys
from pathlib import Path
repo, cache, frames, workers = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
sys.path.insert(0, repo)
from unipad.app.cli import compose_train
from unipad.app.prepare_data import prepare
import unipad
assert os.path.realpath(unipad.__file__).startswith(os.path.realpath(repo)), unipad.__file__
shutil.rmtree(cache, ignore_errors=True)
ov = ["preset=paper", "data=synthetic", "modality=camera", f"data.cache_dir={cache}", "data.train_scenes=1",
      f"data.frames_per_scene={frames}", "data.val_scenes=0", f"paths.run_dir={cache}-run"]
load, c0 = os.getloadavg()[0], resource.getrusage(resource.RUSAGE_CHILDREN)
s = prepare(ov, compose_train(Path(repo) / "conf"), workers=workers)
c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
n = s["generated"]
print(json.dumps({"frames": n, "seconds": s["seconds"], "fps": n / s["seconds"], "load_start": load,
                  "worker_cpu_s_per_frame": (c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime) / n}))
shutil.rmtree(cache, ignore_errors=True)
shutil.rmtree(f"{cache}-run", ignore_errors=True)
"""


def prepare_ab(old: str, frames: int, workers: int, repeats: int, work: str) -> dict:
    """Interleaved A/B of ``prepare_data.py``'s fill: old checkout, this one, ``repeats`` times (one process each)."""
    import subprocess

    arms = {"old": os.path.abspath(old), "new": ROOT}
    runs: dict[str, list[dict]] = {"old": [], "new": []}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for i in range(repeats):
        for arm, repo in arms.items():
            cache = os.path.join(work, f"prepare-ab-{arm}")
            res = subprocess.run([sys.executable, "-c", _PREPARE_RUN, repo, cache, str(frames), str(workers)],
                                 capture_output=True, text=True, env=env, cwd=repo, check=False)
            lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
            if res.returncode or not lines:
                raise RuntimeError(f"prepare_data fill of {repo} failed: {(res.stderr or res.stdout)[-2000:]}")
            runs[arm].append(json.loads(lines[-1]))
            r = runs[arm][-1]
            print(f"run {i + 1} {arm}: {r['fps']:.3f} frames/s, worker CPU {r['worker_cpu_s_per_frame']:.2f} s/frame "
                  f"(load {r['load_start']:.1f})")
    med = {arm: {k: statistics.median(r[k] for r in rs) for k in ("fps", "worker_cpu_s_per_frame")}
           for arm, rs in runs.items()}
    return {"old": arms["old"], "frames": frames, "workers": workers, "repeats": repeats, "runs": runs,
            "median": med, "fps_ratio": med["new"]["fps"] / med["old"]["fps"],
            "cpu_ratio": med["old"]["worker_cpu_s_per_frame"] / med["new"]["worker_cpu_s_per_frame"]}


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
        s = _median_time(lambda ds=ds, idx=idx, n=n: ds[next(idx) % n], repeats)
        rows.append({"preset": f"nuscenes reader, {name}", "image_size": list(image_size), "cameras": len(dm.cameras),
                     "points": len(ds[0]["points"]), "sample_s": s, "fps": 1 / s})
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
    ap.add_argument("--full-res", action="store_true", help="only the paper preset's synthetic data: per-stage "
                    "breakdown, DataLoader workers, cached read (--full-repeats frames in the breakdown)")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2], help="--full-res: DataLoader workers")
    ap.add_argument("--loader-frames", type=int, default=4, help="--full-res: frames timed per DataLoader")
    ap.add_argument("--prepare-ab", metavar="OLD_CHECKOUT", help="only the interleaved prepare_data.py A/B between "
                    "OLD_CHECKOUT and this checkout (paper preset, camera frames)")
    ap.add_argument("--ab-frames", type=int, default=12, help="--prepare-ab: fresh frames per fill")
    ap.add_argument("--ab-workers", type=int, default=2, help="--prepare-ab: prepare_data.py workers")
    ap.add_argument("--ab-repeats", type=int, default=3, help="--prepare-ab: fills per checkout (interleaved)")
    ap.add_argument("--work", default="/tmp/unipad-bench-data", help="folder for the nuScenes-layout exports")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "data.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.prepare_ab:
        if not os.path.isfile(os.path.join(args.prepare_ab, "prepare_data.py")):
            raise SystemExit(f"error: --prepare-ab {args.prepare_ab}: expected a checkout with prepare_data.py")
        ab = prepare_ab(args.prepare_ab, args.ab_frames, args.ab_workers, args.ab_repeats, args.work)
        m = ab["median"]
        print(f"median frames/s: old {m['old']['fps']:.3f}, new {m['new']['fps']:.3f} ({ab['fps_ratio']:.2f}x); "
              f"worker CPU s/frame: old {m['old']['worker_cpu_s_per_frame']:.2f}, new "
              f"{m['new']['worker_cpu_s_per_frame']:.2f} ({ab['cpu_ratio']:.2f}x)")
        from unipad.artifacts.checkpoint import atomic_path

        out = os.path.join(os.path.dirname(args.out), "data_prepare_ab.json")
        meta = {"cpu_count": os.cpu_count(), "platform": platform.platform(), "load_average": os.getloadavg()}
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps({"meta": meta, **ab}, indent=2))
        print(f"wrote {out}")
        return
    if args.full_res:
        os.makedirs(os.path.dirname(args.out), exist_ok=True)
        full_res(args)
        return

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
