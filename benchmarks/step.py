"""Step time of every job kind at a preset, and where it goes (one batch, forward + backward + optimizer).

Pre-training per modality (the cases of ``CASES``), the gain study's fine-tunes (``FINETUNE_CASES``: LiDAR,
camera and fusion detection with the centre head, LiDAR detection with the UVTR head, segmentation) and the
competing pre-training objectives (``PRETEXT_CASES``: occupancy, mae, contrast on the LiDAR case's encoder, depth on
the camera preset's default one; docs/pretexts.md).

    python benchmarks/step.py [--preset cpu] [--repeats 3] [--device cpu|cuda] [--only CASE ...] [--no-data]
        [--finetunes] [--pretexts] [--one-process]

Each case runs in a fresh (spawned) process, so its peak RSS is its own (``--one-process``: all in this one, the
peak then cumulative).

Prints tables last and writes benchmarks/results/step.json (``--out docs/results/step.json``: the committed rows
that docs/results.md shows). Uses the real composed config (`conf/`, the preset's
own data settings: workers, on-disk cache) and one real batch of the synthetic world. Breakdown, on the best of
the repeats: forward time per stage from module hooks (LiDAR sparse encoder and dense 3D stage, image backbone,
FPN, view transform, projection, render head without its field = sampling and compositing, the field = trilinear
lookup + SDF / RGB MLPs, ray selection, a pretext's head (its decoder and loss; contrast's frozen 2D network
apart), the rest = voxelisation, masks, loss); backward time per stage from the
moments the gradient first reaches each stage's outputs (:class:`StageClock`); the optimizer step; and, beside
the step, the train loader's time per batch with the preset's workers (cache warm after a first run).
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
sys.path.insert(0, str(ROOT))  # this checkout's unipad, not the installed one: an A/B from a worktree measures its tree
CASES = {
    "lidar": ["modality=lidar"],
    "lidar (dense3d=none)": ["modality=lidar", "dense3d=none"],
    "camera (convnext_nano, uvtr)": ["modality=camera", "encoder=convnext_nano", "fpn=default", "view_transform=uvtr"],
    "camera (convnext_nano, lss_aspp, stride 8: the preset default)": ["modality=camera", "encoder=convnext_nano"],
    "camera (convnext_nano, lss_aspp, stage 3)": ["modality=camera", "encoder=convnext_nano", "fpn=stage3",
                                                 "view_transform=lss_aspp"],
    "camera (convnext_s, uvtr)": ["modality=camera", "encoder=convnext_s", "fpn=default", "view_transform=uvtr"],
    "camera (convnext_s, lss_aspp, stage 4)": ["modality=camera", "encoder=convnext_s", "fpn=stage4",
                                              "view_transform=lss_aspp"],
    "camera (convnext_nano, bevdet)": ["modality=camera", "encoder=convnext_nano", "fpn=default",
                                       "view_transform=bevdet"],
    "fusion (convnext_nano)": ["modality=fusion", "encoder=convnext_nano"],
}
# the gain study's fine-tune kinds (conf/experiment/gain/default/<kind>.yaml; their head and data choices)
FINETUNE_CASES = {
    "finetune: lidar detection (center, gain lidar_det)": ["experiment=gain/default/lidar_det"],
    "finetune: lidar detection (uvtr, the paper's head)": ["task=detection", "modality=lidar", "data=synthetic_nuscenes",
                                                        "head=uvtr"],
    "finetune: camera detection (center, gain cam_det)": ["experiment=gain/default/cam_det"],
    "finetune: fusion detection (center, gain fusion_det)": ["experiment=gain/default/fusion_det"],
    "finetune: lidar segmentation (gain seg)": ["experiment=gain/default/seg"],
    "finetune: lidar segmentation (spunet_v1m1)": ["experiment=segmentation_lidar_spunet"],
}
# the competing pre-training objectives (conf/pretext/): the "lidar" case's encoder and the camera preset's default
# one ("camera (convnext_nano, lss_aspp, stride 8: ...)"). Contrast's frozen 2D network must hold a 2D stage's
# weights (init=random is refused); the step time does not depend on their values, so STAGE_2D stands for a
# random-weight export made once per process (:func:`timing_stage_export`): timing only, not a study arm.
STAGE_2D = "<random 2D stage export>"
PRETEXT_CASES = {
    "pretext: lidar occupancy": ["modality=lidar", "pretext=occupancy"],
    "pretext: lidar mae": ["modality=lidar", "pretext=mae"],
    "pretext: lidar contrast": ["modality=lidar", "pretext=contrast", f"task.pretext.image_net.weights={STAGE_2D}"],
    "pretext: camera depth (convnext_nano, lss_aspp)": ["modality=camera", "encoder=convnext_nano", "pretext=depth"],
}


def _sync(device: str) -> float:
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return time.perf_counter()


def _tensors(obj, depth: int = 0) -> list[torch.Tensor]:
    """Every grad-requiring tensor inside a module output (tensors, sequences, dicts, dataclass-like objects)."""
    if torch.is_tensor(obj):
        return [obj] if obj.requires_grad else []
    if depth > 3:
        return []
    if isinstance(obj, (list, tuple)):
        return [t for o in obj for t in _tensors(o, depth + 1)]
    if isinstance(obj, dict):
        return [t for o in obj.values() for t in _tensors(o, depth + 1)]
    if hasattr(obj, "__dict__"):
        return [t for o in vars(obj).values() for t in _tensors(o, depth + 1)]
    return []


class StageClock:
    """Forward time per stage (module hooks) and backward time per stage (when gradients reach its outputs).

    Backward runs the stages in reverse: the gradient reaches the render head's outputs first, then the
    projection's, then the encoders'. A stage's backward is the time from the first gradient at its outputs
    to the first gradient at the outputs of the next stage reached (the last stage reached: to the end of
    ``backward()``). Parallel branches (fusion) interleave, so their split is approximate.
    """

    def __init__(self, device: str):
        self.device = device
        self.forward: dict[str, float] = {}
        self.arrival: dict[str, float] = {}

    def reset(self) -> None:
        self.forward = {k: 0.0 for k in self.forward}
        self.arrival = {}

    def watch(self, module: torch.nn.Module, name: str) -> None:
        self.forward[name] = 0.0
        start: list[float] = []
        module.register_forward_pre_hook(lambda *_: start.append(_sync(self.device)))

        def post(_module, _inputs, output):
            self.forward[name] += _sync(self.device) - start.pop()
            for t in _tensors(output):
                t.register_hook(lambda g, n=name: self._arrived(n))

        module.register_forward_hook(post)

    def wrap(self, obj, attr: str, name: str) -> None:
        """Time calls of ``obj.attr`` (a method, not a module) like :meth:`watch` times a module."""
        self.forward[name] = 0.0
        real = getattr(obj, attr)

        def timed(*a, **k):
            t0 = _sync(self.device)
            out = real(*a, **k)
            self.forward[name] += _sync(self.device) - t0
            for t in _tensors(out):
                t.register_hook(lambda g, n=name: self._arrived(n))
            return out

        setattr(obj, attr, timed)

    def _arrived(self, name: str) -> None:
        self.arrival.setdefault(name, _sync(self.device))

    def backward_split(self, t_start: float, t_end: float) -> dict[str, float]:
        order = sorted(self.arrival.items(), key=lambda kv: kv[1])
        out = {"loss, to the first stage's outputs": (order[0][1] if order else t_end) - t_start}
        for i, (name, t) in enumerate(order):
            nxt = order[i + 1][1] if i + 1 < len(order) else t_end
            out[name] = out.get(name, 0.0) + nxt - t
        return out


def data_seconds(dm, batches: int = 4) -> float:
    """Mean seconds per batch the train loader takes to hand over a batch (its configured workers and cache)."""
    it = iter(dm.train_dataloader())
    next(it)  # workers start, first batch
    t0 = time.perf_counter()
    n = 0
    for _ in range(batches):
        try:
            next(it)
        except StopIteration:
            break
        n += 1
    return (time.perf_counter() - t0) / max(n, 1)


def step_loss(task, batch, i: int) -> torch.Tensor:
    """The training loss of one batch, as each task's ``training_step`` computes it (without its logging)."""
    from unipad.tasks.detection import DetectionTask
    from unipad.tasks.pretrain import PretrainTask
    from unipad.tasks.segmentation import SegmentationTask

    if isinstance(task, PretrainTask):
        return task.shared_step(batch, "train", i)[0]
    if isinstance(task, DetectionTask):
        return task.shared_step(batch)[0]
    if isinstance(task, SegmentationTask):
        logits = task(batch.points, batch.points_batch, batch.batch_size)
        return task.losses(logits, task.targets(batch))[0]
    raise ValueError(f"step.py: no training loss for {type(task).__name__}")


def _compose(overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("train", overrides=["paths.run_dir=/tmp/unipad-bench", *overrides])


_STAGE_EXPORTS: dict[str, str] = {}


def timing_stage_export(overrides: list[str]) -> str:
    """A 2D stage export (``camera_encoder`` part) of the composed ``task.pretext.image_net`` with random weights,
    written once per process (and architecture) into a temp dir removed at exit: contrast's 2D network for a
    timing-only case (its path)."""
    import atexit
    import shutil
    import tempfile

    from omegaconf import OmegaConf

    from unipad.artifacts.export import export_pretrained

    cfg = _compose([*overrides, "task.pretext.image_net.init=random", "task.pretext.image_net.weights=null"])
    key = OmegaConf.to_yaml(cfg.task.pretext.image_net, resolve=True)
    if key not in _STAGE_EXPORTS:
        folder = Path(tempfile.mkdtemp(prefix="unipad-step-2d-"))
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
        net = instantiate(cfg.task.pretext.image_net)
        _STAGE_EXPORTS[key] = str(export_pretrained(folder / "pretrained.pt", {"camera_encoder": net}, None))
    return _STAGE_EXPORTS[key]


def resolve(overrides: list[str], preset: str) -> list[str]:
    """``overrides`` with :data:`STAGE_2D` replaced by :func:`timing_stage_export`'s path at ``preset``."""
    if not any(STAGE_2D in o for o in overrides):
        return list(overrides)
    path = timing_stage_export([f"preset={preset}", *(o for o in overrides if STAGE_2D not in o)])
    return [o.replace(STAGE_2D, path) for o in overrides]


def measure(overrides: list[str], preset: str, repeats: int, device: str = "cpu", data: bool = True) -> dict:
    """Best-of-``repeats`` step time of the composed task on one real batch, and its breakdown."""
    from lightning.fabric.utilities.apply_func import move_data_to_device

    cfg = _compose([f"preset={preset}", *resolve(overrides, preset)])
    dm = instantiate(cfg.data)
    dm.setup("fit")
    data_s = data_seconds(dm) if data else None
    batch = move_data_to_device(next(iter(dm.train_dataloader())), device)
    task = instantiate(cfg.task).train().to(device)
    clock = StageClock(device)
    for bname, branch in getattr(task, "branches", {}).items():
        for attr in ("encoder", "dense", "backbone", "fpn", "view_transform"):
            if isinstance(getattr(branch, attr, None), torch.nn.Module):
                clock.watch(getattr(branch, attr), f"{bname}.{attr}")
        depth_net = getattr(getattr(branch, "view_transform", None), "depth_net", None)
        if isinstance(depth_net, torch.nn.Module):  # LSS-family: the depth net apart from the lift (splat)
            clock.watch(depth_net, f"{bname}.view_transform: depth net")
    if isinstance(getattr(task, "projection", None), torch.nn.Module):
        clock.watch(task.projection, "projection")
    renderer = getattr(task, "renderer", None)
    if renderer is not None:
        clock.watch(renderer, "render head")
        clock.wrap(renderer.field, "query", "render head: field (lookup + MLPs)")
    pretext = getattr(task, "pretext", None)
    if isinstance(pretext, torch.nn.Module):  # a competing objective's decoder + loss in place of the render head
        clock.watch(pretext, "pretext head")
        if isinstance(getattr(pretext, "image_net", None), torch.nn.Module):  # contrast: frozen, no backward
            clock.watch(pretext.image_net, "pretext head: frozen 2D network")
    if isinstance(getattr(task, "unet", None), torch.nn.Module):  # segmentation: the U-Net (it calls the encoder's
        clock.watch(task.unet, "unet (encoder + decoder)")       # layers itself, so the two are not apart)
    if isinstance(getattr(task, "head", None), torch.nn.Module):
        clock.watch(task.head, "head")
    sampler = getattr(task, "rays", None)
    sampler_s = [0.0]

    def timed_sampler(*a, **k):
        t0 = _sync(device)
        out = sampler(*a, **k)
        sampler_s[0] += _sync(device) - t0
        return out

    if sampler is not None:
        task.rays = timed_sampler
    optimizer = task.optimizer_factory(params=task.param_groups())
    times, breakdowns = [], []
    for i in range(repeats + 1):  # first step warms up
        clock.reset()
        sampler_s[0] = 0.0
        if device.startswith("cuda"):
            torch.cuda.reset_peak_memory_stats()
        t0 = _sync(device)
        total = step_loss(task, batch, i)
        t1 = _sync(device)
        total.backward()
        t2 = _sync(device)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        t3 = _sync(device)
        fwd = dict(clock.forward)
        if "render head" in fwd:
            field = fwd.pop("render head: field (lookup + MLPs)")
            fwd["render head"] -= field  # the field's calls happen inside the render head's forward
            fwd["render head: field (lookup + MLPs)"] = field
        if "pretext head: frozen 2D network" in fwd:  # called inside the pretext head's forward
            fwd["pretext head"] -= fwd["pretext head: frozen 2D network"]
        for key in [k for k in fwd if k.endswith(".view_transform: depth net")]:  # called inside the transform
            fwd[key.removesuffix(": depth net")] -= fwd[key]
        if sampler is not None:
            fwd["ray selection"] = sampler_s[0]
        fwd["other forward (voxelise, masks, targets, loss)"] = (t1 - t0) - sum(fwd.values())
        bwd = clock.backward_split(t1, t2)
        times.append(t3 - t0)
        breakdowns.append({"forward": fwd, "backward": bwd, "optimizer": t3 - t2, "forward_s": t1 - t0,
                           "backward_s": t2 - t1})
    best = min(range(1, repeats + 1), key=lambda j: times[j])
    params = sum(p.numel() for p in task.parameters())
    res = {"overrides": overrides, "batch_size": batch.batch_size, "step_s": times[best], "params_m": params / 1e6,
           "breakdown": breakdowns[best], "data_s_per_batch": data_s, "num_workers": dm.num_workers,
           "device": device, "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}
    if device.startswith("cuda"):
        res["peak_cuda_gib"] = torch.cuda.max_memory_allocated() / 2**30
    return res


def measure_apart(*args) -> dict:
    """:func:`measure` in a fresh (spawned) process: its peak RSS is that case's alone."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(measure, *args).result()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--only", nargs="*", help="case names to run (default: all)")
    p.add_argument("--finetunes", action="store_true", help="also the gain study's fine-tune kinds (FINETUNE_CASES)")
    p.add_argument("--pretexts", action="store_true", help="also the competing pre-training objectives (PRETEXT_CASES)")
    p.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    p.add_argument("--no-data", action="store_true", help="skip timing the train loader")
    p.add_argument("--one-process", action="store_true",
                   help="every case in this process (peak RSS then cumulative); default: each in a fresh process, "
                        "so peak RSS is the case's own")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "step.json",
                   help="JSON of the rows (docs/results/step.json: the committed one docs/results.md shows)")
    args = p.parse_args(argv)
    rows = {}
    cases = {**CASES, **(FINETUNE_CASES if args.finetunes or args.only else {}),
             **(PRETEXT_CASES if args.pretexts or args.only else {})}
    unknown = sorted(set(args.only or []) - set(cases))
    if unknown:
        p.error(f"--only {unknown}: unknown case(s); expected names of CASES, FINETUNE_CASES or PRETEXT_CASES")
    for name, overrides in cases.items():
        if args.only and name not in args.only:
            continue
        # the 2D export made here, not in the case's process (whose exit skips atexit): removed when this one ends
        job = (resolve(overrides, args.preset), args.preset, args.repeats, args.device, not args.no_data)
        rows[name] = measure(*job) if args.one_process else measure_apart(*job)
        print(f"done {name}: {rows[name]['step_s']:.2f} s", file=sys.stderr)
    out = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"preset": args.preset, "threads": torch.get_num_threads(), "rows": rows,
                               "peak_rss": "cumulative" if args.one_process else "per case"}, indent=2))
    print(f"\ntraining step (forward + backward + optimizer), preset={args.preset}, {torch.get_num_threads()} threads")
    print(f"{'case':42s} {'batch':>5s} {'step s':>8s} {'params M':>9s} {'peak RSS GiB':>13s}")
    for name, r in rows.items():
        print(f"{name:42s} {r['batch_size']:5d} {r['step_s']:8.2f} {r['params_m']:9.2f} {r['peak_rss_gib']:13.2f}")
    print("\nbreakdown (s, share of the step incl. the optimizer; the data loader's time per batch beside it):")
    print("| case | phase | stage | s | share |\n|---|---|---|---|---|")
    for name, r in rows.items():
        b = r["breakdown"]
        for phase in ("forward", "backward"):
            for part, sec in b[phase].items():
                print(f"| {name} | {phase} | {part} | {sec:.3f} | {100 * sec / r['step_s']:.0f} % |")
        print(f"| {name} | optimizer | AdamW step + zero_grad | {b['optimizer']:.3f} | "
              f"{100 * b['optimizer'] / r['step_s']:.0f} % |")
        if r["data_s_per_batch"] is not None:
            print(f"| {name} | data | train loader, {r['num_workers']} workers, per batch | {r['data_s_per_batch']:.3f} | "
                  f"{100 * r['data_s_per_batch'] / r['step_s']:.0f} % of a step |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
