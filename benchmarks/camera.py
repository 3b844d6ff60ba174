"""The camera pipeline end to end at CPU sizes, as the official one runs: 2D init -> camera pre-training -> detection.

    python benchmarks/camera.py [--work-dir outputs/camera] [--seeds 0] [--fractions 1.0 0.05] [--test-seed 4242]
        [--jobs spark2d semantic2d pretrain scratch unipad] [--parallel 2] [--extra threads=1] [--report-only]
        [--out docs/results/camera.json]
    python benchmarks/camera.py --collect-ablation NAME RUN_DIR   # one-variable runs, see below

The protocol is v5: the fine-tunes read 32 labelled scenes for 1664 steps (``FINETUNE_DATA``, ``FINETUNE_EPOCHS``;
v2; v4: below 100 % labels the same 1664 steps as a step budget, ``FINETUNE_STEPS``; v5: below 100 % the test world
scores the best-validation-NDS checkpoint, ``FINETUNE_SELECT``), and the UniPAD pre-training
reads the same 32 scenes without labels for 1280 steps (``PRETRAIN_DATA``, ``PRETRAIN_EPOCHS``; v3: v2 pre-trained
on 4 scenes for 640 steps). Earlier protocols' results are in
``docs/results/camera/v1_4scenes/`` (4 labelled scenes, 400 steps), ``v2_pool4/`` (the 4-scene pre-training and
the fine-tune from it), ``v3_5pct_84steps/`` (the 5 % arms at 13 epochs = 84 steps) and ``v4_5pct_last/`` (the 5 %
arms scored at their last step) and are not collated. ``rerun/`` and ``rerun2/`` hold the 2D stages and the
pre-trainings of seeds 1 and 2 as re-run after this machine lost its run folders (2026-12-25, twice;
``--results docs/results/camera/rerun``): the starts of the 5 % arms of seeds 1 and 2 (``rerun/`` at the torch
default thread count, ``rerun2/`` at ``threads=1``;
the collated ``spark2d.json``, ``semantic2d.json`` and ``pretrain_s*.json`` are the runs the 100 % arms and seed 0
read). A run repeats bit for bit only at the same intra-op thread count (``threads=``: it changes the order of float
reductions), so a re-run is checked by its digest, not assumed.
Every result records the digest of its weights (``export_digest``: SHA-256 of the export's tensors,
``unipad.artifacts.export.weights_digest``) and of the exports it started from (``init_digest``), so which run a job
read is in the data (results collated before 2026-12-25 lack both).

Jobs (each a real ``python train.py`` run in ``<work-dir>/<name>``, reused when its export exists; an interrupted
one resumes from its last checkpoint):
  spark2d      SparK masked image modelling of the ConvNeXt on the image pool (world seed 1000)
  semantic2d   the supervised per-pixel stand-in on the same pool
  mono3d2d     FCOS3D-style monocular 3D detection on its own labelled pool (world seed 1001; gain_v2's init arm)
  pretrain_s{S}   UniPAD camera pre-training from spark2d (``encoder.init=stage``), seed S
  scratch_f{F}_s{S}  camera detection from semantic2d (the official scratch baseline's supervised init), label
               fraction F, seed S; unipad_f{F}_s{S}: the same from pretrain_s{S}'s export (``pretrained=``)
``--parallel N`` runs up to N jobs at once (each at ``threads=1`` unless ``--extra`` sets ``threads=``), a job after
the jobs it depends on (the 2-core machine: ``--parallel 2``). Each result records ``jobs_in_parallel`` beside its
``train_wall_s`` (the wall time of the invocation that finished the job, so only the resumed part of an
interrupted one), which then includes waiting for the shared cores; ``train_s`` is the run's own training time
over all of its invocations (``metrics.json``).
Every pre-training and fine-tune is then scored by ``eval.py`` on the validation scenes of a world seed no
development run used (``--test-seed``, default 4242; ``<job>/test/metrics.json``): render depth abs-rel (all,
masked) and RGB PSNR for the pre-training, the devkit's DetectionEval (car AP, mAP, NDS) for the detectors. Each
finished job's numbers go to ``<results>/<job>.json`` (small; committed), and the report collates them with the
lift coverage (``docs/results/lift_coverage.json``) into ``--out``.

One-variable ablations (a hand-run ``train.py`` that changes one thing against a study job) are collected with
``--collect-ablation NAME RUN_DIR``: the run's stored overrides, its validation curve, and the scores ``eval.py``
wrote under ``RUN_DIR/<split>/metrics.json`` (``test``: the test world; ``train_eval``: its own training scenes)
go to ``<results>/ablation_NAME.json`` (also ``RUN_DIR/test_step<N>`` / ``train_eval_step<N>``: an earlier
checkpoint of the run scored the same way).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "camera"
BACKBONE = ["encoder=convnext_nano"]
# the schedules: pre-training until the validation render loss flattens (v1/v2: 40 epochs x 16 steps at preset=cpu,
# 4 scenes x 8 frames, batch 2; v3 below). The fine-tunes (protocol v2) read 32 labelled scenes of the synthetic nuScenes export (v1's 4
# scenes were memorised: train NDS 0.540 vs validation 0.154), 13 epochs = 1664 steps, validated every 2 epochs on
# 4 scenes; the v1 results (4 scenes, 25 epochs) are kept in <results>/v1_4scenes/ (docs/benchmarks.md)
# v3: the pre-training pool is the fine-tunes' 32 scenes (unlabelled; data=synthetic renders exactly the frames of the
# nuScenes export, docs/data.md), 10 epochs of 128 steps: on this pool the validation render loss still fell at 640
# steps (1.356 -> 1.327 over the last 128) and flattened by 1280 (1.2052 -> 1.2049; docs/benchmarks.md, protocol v3)
PRETRAIN_DATA = ["data.train_scenes=32"]
PRETRAIN_EPOCHS = 10
FINETUNE_EPOCHS = 13
FINETUNE_DATA = ["data.version=v1.0-trainval", "data.train_scenes=32", "data.val_scenes=4"]
# v4, fractions below 100 %: the 100 % arm's step budget (13 epochs x 128 steps) and validation spacing (every 2
# epochs = 256 steps) as a step budget. v3 gave them the 13 epochs too: on 5 % of the 256 frames that is 84 steps, and
# both arms stayed at the floor (test mAP 0.0003; docs/results/camera/v3_5pct_84steps/). The 100 % arm is unchanged.
FINETUNE_STEPS = 1664
FINETUNE_VAL_EVERY = 256
# v5, fractions below 100 %: the same budget, but the test world scores the checkpoint of the best validation NDS
# (checkpoints/best.ckpt), not the last one. v4's 5 % arm over-fitted its 13 frames (validation NDS highest at step 768,
# 0.152, and 0.060 at 1536; docs/results/camera/v4_5pct_last/). The rule was fixed after that run and before any
# v5 run, from the validation curve only; both arms follow it. The 100 % arm is unchanged (last checkpoint).
FINETUNE_SELECT = ["callbacks.best.monitor=val/NDS", "callbacks.best.mode=max"]
# the test world's scenes (--test-seed): pre-trainings on 4 validation scenes of 4 frames, detectors on 8 scenes
TEST_SCENES = {"pretrain": ["data.val_scenes=4", "data.val_frames_per_scene=4"],
               "detection": ["data.version=v1.0-trainval", "data.train_scenes=1", "data.val_scenes=8"]}


# the 2D stages: job name -> experiment (each on its own image pool; docs/pretexts.md "mono3d" for the last)
STAGE_EXPERIMENTS = {"spark2d": "pretrain2d_spark", "semantic2d": "pretrain2d_semantic",
                     "mono3d2d": "pretrain2d_mono3d"}


def job_overrides(name: str, work: Path) -> list[str]:
    """train.py overrides of job ``name`` (a 2D stage: spark2d, semantic2d, mono3d2d; pretrain_s0, scratch_f1.0_s0,
    unipad_f0.05_s1)."""
    if name in STAGE_EXPERIMENTS:
        return [f"experiment={STAGE_EXPERIMENTS[name]}", *BACKBONE]
    kind, _, rest = name.partition("_")
    seed = int(rest.rpartition("s")[2])
    if kind == "pretrain":
        spark = work / "spark2d" / "pretrained.pt"
        return ["modality=camera", *BACKBONE, "encoder.init=stage", f"encoder.weights={spark}", *PRETRAIN_DATA,
                f"trainer.max_epochs={PRETRAIN_EPOCHS}", "callbacks.render_maps.every_n_epochs=5", f"seed={seed}"]
    fraction = float(rest.partition("_")[0].removeprefix("f"))
    if fraction < 1.0:
        schedule = ["trainer.max_epochs=-1", f"trainer.max_steps={FINETUNE_STEPS}",
                    "trainer.check_val_every_n_epoch=null", f"trainer.val_check_interval={FINETUNE_VAL_EVERY}",
                    *FINETUNE_SELECT]
    else:
        schedule = [f"trainer.max_epochs={FINETUNE_EPOCHS}", "trainer.check_val_every_n_epoch=2"]
    common = ["task=detection", "modality=camera", "data=synthetic_nuscenes", *BACKBONE, f"seed={seed}",
              f"data.label_fraction={fraction}", *FINETUNE_DATA, *schedule]
    if kind == "scratch":
        return [*common, "encoder.init=stage", f"encoder.weights={work / 'semantic2d' / 'pretrained.pt'}"]
    if kind == "unipad":
        return [*common, f"pretrained={work / f'pretrain_s{seed}' / 'pretrained.pt'}"]
    raise ValueError(f"job {name!r}: unknown kind {kind!r}")


def depends_on(name: str) -> list[str]:
    kind, _, rest = name.partition("_")
    seed = rest.rpartition("s")[2]
    return {"pretrain": ["spark2d"], "scratch": ["semantic2d"], "unipad": [f"pretrain_s{seed}"]}.get(kind, [])


def export_of(name: str) -> str:
    return "finetuned.pt" if name.startswith(("scratch", "unipad")) else "pretrained.pt"


def scored_file(name: str) -> str:
    """What the test world scores, relative to the job's folder: the export, or (v5, fine-tunes below 100 % labels)
    the best-validation checkpoint."""
    kind, _, rest = name.partition("_")
    if kind in ("scratch", "unipad") and float(rest.partition("_")[0].removeprefix("f")) < 1.0:
        return "checkpoints/best.ckpt"
    return export_of(name)


def run(cmd: list[str], log_path: Path) -> float:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, *cmd], cwd=ROOT, capture_output=True, text=True, check=False)
    log_path.write_text(out.stdout + out.stderr)
    if out.returncode != 0:
        raise SystemExit(f"error: {cmd[0]} {cmd[1]} failed (exit {out.returncode}); log: {log_path}\n"
                         + (out.stderr.strip().splitlines() or [""])[-1])
    return time.perf_counter() - t0


def run_job(name: str, work: Path, test_seed: int, extra: list[str] = (), parallel: int = 1,
            results: Path | None = None) -> dict:
    """Train (or reuse) ``name``, score it on the test world, write and return its result JSON (in ``results``,
    default ``RESULTS``). ``extra``: overrides that do not change the job (``threads=1`` when jobs share the cores);
    ``parallel``: how many jobs shared the machine (recorded beside the wall time)."""
    results = results or RESULTS
    folder = work / name
    earlier = results / f"{name}.json"  # a re-collation keeps the wall time of the run that trained it
    before = json.loads(earlier.read_text()) if earlier.is_file() else {}
    wall, shared = before.get("train_wall_s"), before.get("jobs_in_parallel")
    if not (folder / export_of(name)).is_file():  # written at the very end of a run (summary.json is at its start)
        cmd = ["train.py", *job_overrides(name, work), *extra, f"paths.run_dir={folder}", f"hydra.run.dir={folder}",
               "resume=auto"]
        wall, shared = run(cmd, work / f"{name}.log"), parallel
    from unipad.artifacts.export import weights_digest

    metrics = json.loads((folder / "metrics.json").read_text())
    curve_keys = ("step", "val/loss", "val/depth_abs_rel", "val/rgb_psnr", "val/NDS", "val/mAP", "val/miou")
    result = {"job": name, "overrides": job_overrides(name, work), "train_wall_s": wall, "jobs_in_parallel": shared,
              "train_s": metrics.get("train_s"),  # over every invocation of a resumed job (train_wall_s: the last)
              "val": metrics.get("last", {}),
              "curve": [{k: h[k] for k in curve_keys if k in h} for h in metrics.get("history", [])],
              # which weights these are and which they started from: a re-run at another thread count gives
              # other weights, so a job names the stage run it read (``init_digest``: that stage's export_digest)
              "export_digest": weights_digest(folder / export_of(name)),
              "init_digest": {d: weights_digest(work / d / export_of(d)) for d in depends_on(name)}}
    if not name.endswith("2d"):  # the 2D stages are scored by their own validation (another world seed)
        kind = "pretrain" if name.startswith("pretrain") else "detection"
        test = folder / "test"
        if not (test / "metrics.json").is_file():
            run(["eval.py", f"ckpt={folder / scored_file(name)}", f"out={test}", f"data.seed={test_seed}",
                 *TEST_SCENES[kind], *extra], work / f"{name}.test.log")
        scored = json.loads((test / "metrics.json").read_text())
        result["test"] = scored.get("metrics", scored)
        result["test_step"] = scored.get("step")  # the step of the scored weights
        result["test_seed"] = test_seed
        result["scored"] = scored_file(name)
        if kind == "detection":  # the devkit on each test scene alone: the report's bootstrap over scenes
            import yaml
            from scene_scores import score_eval_folder

            from unipad.eval.nuscenes_detection import grid_class_range

            result["per_scene"] = score_eval_folder(test, "detection")[1]
            # the same predictions with every class range clipped to the grid (objects the volume can see; the
            # official ranges, car 50 m, reach beyond the CPU grid's 32 m): task.evaluator.class_range=grid
            radius = grid_class_range(yaml.safe_load((test / "config.yaml").read_text())["grid"]["pc_range"])
            scenes = score_eval_folder(test, "detection", max_range=radius, pooled=True)[1]
            result["test_grid_range"] = {"class_range_m": radius,
                                         **{f"val/{k}": v for k, v in scenes.pop("<all>").items()}}
            result["per_scene_grid_range"] = scenes
    from unipad.artifacts.checkpoint import atomic_path

    results.mkdir(parents=True, exist_ok=True)
    with atomic_path(results / f"{name}.json") as tmp:
        Path(tmp).write_text(json.dumps(result, indent=1, sort_keys=True))
    return result


def run_all(names: list[str], work: Path, test_seed: int, extra: list[str], parallel: int = 1,
            results: Path | None = None) -> None:
    """Every job of ``names`` (in order), at most ``parallel`` at once, each after the jobs it depends on; the
    first failure stops new starts (running jobs finish) and is raised."""
    from scheduler import run_in_order

    run_in_order(names, depends_on, lambda n: run_job(n, work, test_seed, extra, parallel, results=results), parallel,
                 on_start=lambda n: print(f"job {n}", flush=True))


def collect_ablation(name: str, folder: Path, results: Path | None = None) -> dict:
    """``<results>/ablation_<name>.json`` (default ``RESULTS``) from a finished run folder (see the module
    docstring)."""
    from omegaconf import OmegaConf

    from unipad.artifacts.checkpoint import atomic_path

    cfg = folder / "config.yaml"
    if not cfg.is_file():
        raise SystemExit(f"error: {cfg}: not found (expected a finished train.py run folder)")
    metrics = json.loads((folder / "metrics.json").read_text())
    curve_keys = ("step", "val/loss", "val/depth_abs_rel", "val/rgb_psnr", "val/NDS", "val/mAP", "val/AP_car")
    result = {"job": f"ablation_{name}", "run_dir": folder.name,
              "overrides": list(OmegaConf.load(cfg).get("command_line") or []), "val": metrics.get("last", {}),
              "curve": [{k: h[k] for k in curve_keys if k in h} for h in metrics.get("history", [])]}
    splits = sorted(d.name for d in folder.iterdir() if d.is_dir() and d.name.startswith(("test", "train_eval")))
    for split in splits:  # test, train_eval and their _step<N> variants (an earlier checkpoint scored the same way)
        scored = folder / split / "metrics.json"
        if scored.is_file():
            data = json.loads(scored.read_text())
            result[split] = data.get("metrics", data)
            result[f"{split}_step"] = data.get("step")
    results = results or RESULTS
    results.mkdir(parents=True, exist_ok=True)
    with atomic_path(results / f"ablation_{name}.json") as tmp:
        Path(tmp).write_text(json.dumps(result, indent=1, sort_keys=True))
    return result


def _metric(res: dict, *keys: str, source: str = "test") -> float | None:
    test = res.get(source, {})
    test = test.get("metrics", test)  # eval.py's metrics.json nests them
    for k in keys:
        if k in test:
            return float(test[k])
    return None


def _mean(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return statistics.fmean(vals) if vals else None


def scene_bootstrap(results: dict[str, dict], f: str, field: str = "per_scene") -> dict:
    """UniPAD - scratch at label fraction tag ``f`` (``f1.0``) over the seeds whose two arms both have per-scene
    test scores (``field``): for NDS and mAP, :func:`stats.compare`'s mean, two-level bootstrap 95 % interval
    (seeds and test scenes resampled) and p; {} when no pair has them."""
    import stats

    pairs = sorted((n.rpartition("_s")[2], results[n.replace("unipad", "scratch")], r) for n, r in results.items()
                   if n.startswith(f"unipad_{f}_") and field in r
                   and field in results.get(n.replace("unipad", "scratch"), {}))
    if not pairs:
        return {}
    scenes = sorted(set.intersection(*(set(s[field]) & set(u[field]) for _, s, u in pairs)))
    out: dict = {"bootstrap_seeds": [int(seed) for seed, _, _ in pairs], "bootstrap_scenes": len(scenes)}
    for metric in ("NDS", "mAP"):
        control = [[s[field][sc][metric] for sc in scenes] for _, s, _ in pairs]
        treated = [[u[field][sc][metric] for sc in scenes] for _, _, u in pairs]
        out[f"bootstrap_{metric}"] = stats.compare(control, treated)
    return out


def report(results: dict[str, dict], out: Path) -> dict:
    """docs/results/camera.json from the per-job results (means over the seeds present)."""
    pre = [r for n, r in results.items() if n.startswith("pretrain_")]
    summary: dict = {"pretrain": {"abs_rel": _mean([_metric(r, "val/depth_abs_rel") for r in pre]),
                                  "abs_rel_masked": _mean([_metric(r, "val/depth_abs_rel_masked") for r in pre]),
                                  "psnr": _mean([_metric(r, "val/rgb_psnr") for r in pre]),
                                  "n_seeds": len(pre)}}
    fractions = sorted({n.split("_")[1] for n in results if n.startswith(("scratch_", "unipad_"))})
    # the devkit's class ranges (official), then the same predictions with the ranges clipped to the grid
    for suffix, source, field in (("", "test", "per_scene"),
                                  ("_grid_range", "test_grid_range", "per_scene_grid_range")):
        for f in fractions:
            tag = f"{round(float(f[1:]) * 100):d}"
            for arm in ("scratch", "unipad"):
                runs = [r for n, r in results.items() if n.startswith(f"{arm}_{f}_") and source in r]
                if runs:
                    summary[f"{arm}_{tag}{suffix}"] = {
                        "car_ap": _mean([_metric(r, "val/AP_car", "val/car_AP", source=source) for r in runs]),
                        "map": _mean([_metric(r, "val/mAP", source=source) for r in runs]),
                        "nds": _mean([_metric(r, "val/NDS", source=source) for r in runs]), "n_seeds": len(runs)}
            pairs = []
            for n, r in results.items():
                if n.startswith(f"unipad_{f}_") and n.replace("unipad", "scratch") in results:
                    s = results[n.replace("unipad", "scratch")]
                    pairs.append((_metric(r, "val/NDS", source=source), _metric(s, "val/NDS", source=source)))
            diffs = [a - b for a, b in pairs if a is not None and b is not None]
            if diffs:
                summary[f"gain_{tag}{suffix}"] = {"nds_diffs": diffs, "mean_nds_diff": statistics.fmean(diffs),
                                                  **scene_bootstrap(results, f, field)}
    plot_curves(results, out.with_name("camera_curves.png"))
    cov = ROOT / "docs" / "results" / "lift_coverage.json"
    summary["coverage_cpu_min_0_32"] = json.loads(cov.read_text()).get("cpu_min_0_32") if cov.is_file() else None
    from unipad.artifacts.checkpoint import atomic_path

    with atomic_path(out) as tmp:  # two study processes may collate at once
        Path(tmp).write_text(json.dumps(summary, indent=1, sort_keys=True))
    return summary


def plot_curves(results: dict[str, dict], path: Path) -> None:
    """The validation curves the schedules were chosen from: per job kind, its metric against the step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("pretrain", "val/depth_abs_rel", "pre-training: val depth abs-rel"),
              ("pretrain", "val/rgb_psnr", "pre-training: val RGB PSNR (dB)"),
              ("scratch", "val/NDS", "detection: val NDS"), ("2d", "val/loss", "2D stages: val loss")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4))
    for ax, (kind, key, title) in zip(axes, panels):
        for name, res in sorted(results.items()):
            if (kind == "2d" and name.endswith("2d")) or name.startswith(kind) or (kind == "scratch" and
                                                                                 name.startswith("unipad")):
                pts = [(h["step"], h[key]) for h in res.get("curve", []) if key in h]
                if pts:
                    ax.plot(*zip(*pts), marker=".", label=name)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("training step")
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work-dir", type=Path, default=ROOT / "outputs" / "camera")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--fractions", type=float, nargs="+", default=[1.0, 0.05])
    ap.add_argument("--test-seed", type=int, default=4242)
    ap.add_argument("--jobs", nargs="+", default=["spark2d", "semantic2d", "pretrain", "scratch", "unipad"],
                    choices=["spark2d", "semantic2d", "pretrain", "scratch", "unipad"])
    ap.add_argument("--parallel", type=int, default=1, help="jobs at once (each with threads=1 unless --extra "
                    "sets threads=); a job starts when the jobs it depends on are done")
    ap.add_argument("--report-only", action="store_true", help="collate the committed job results only")
    ap.add_argument("--extra", nargs="*", default=[], help="overrides for every train.py / eval.py call, e.g. threads=1")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "camera.json")
    ap.add_argument("--results", type=Path, default=None, help="folder of the per-job result JSON (default "
                    "docs/results/camera; e.g. docs/results/camera/rerun for re-runs kept apart from the collated ones)")
    ap.add_argument("--collect-ablation", nargs=2, metavar=("NAME", "RUN_DIR"),
                    help="write <results>/ablation_NAME.json from a finished one-variable run folder, then stop")
    args = ap.parse_args(argv)
    results_dir = args.results.resolve() if args.results is not None else RESULTS
    if args.collect_ablation:
        name, folder = args.collect_ablation
        res = collect_ablation(name, Path(folder), results_dir)
        print(json.dumps({k: res[k] for k in ("job", "val", "test", "train_eval") if k in res}, indent=1)[:3000])
        return 0
    if args.test_seed < 1001 or args.test_seed in args.seeds:
        ap.error(f"--test-seed={args.test_seed}: expected a seed no development run uses (> 1000, not a --seeds value)")
    names = [j for j in ("spark2d", "semantic2d") if j in args.jobs]
    names += [f"pretrain_s{s}" for s in args.seeds if "pretrain" in args.jobs]
    names += [f"{arm}_f{f}_s{s}" for arm in ("scratch", "unipad") if arm in args.jobs for f in args.fractions
              for s in args.seeds]
    if not args.report_only:
        args.work_dir.mkdir(parents=True, exist_ok=True)
        for name in names:
            missing = [d for d in depends_on(name)
                       if d not in names and not (args.work_dir / d / export_of(d)).is_file()]
            if missing:
                raise SystemExit(f"error: job {name} needs {missing} first (add them to --jobs)")
        extra = [*args.extra, *(["threads=1"] if args.parallel > 1 and not any(
            e.startswith("threads=") for e in args.extra) else [])]
        run_all(names, args.work_dir.resolve(), args.test_seed, extra, args.parallel, results_dir)
    results = {p.stem: json.loads(p.read_text()) for p in sorted(results_dir.glob("*.json"))}
    print(json.dumps(report(results, args.out), indent=1, sort_keys=True))
    if args.out.resolve() == (ROOT / "docs" / "results" / "camera.json").resolve():
        subprocess.run([sys.executable, str(ROOT / "benchmarks" / "results_page.py")], check=True)  # docs/results.md
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
