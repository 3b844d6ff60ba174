"""Does pre-training help? Scratch vs UniPAD-pre-trained fine-tunes on the synthetic world, scored by the devkit.

    python benchmarks/pretrain_gain.py [--preset quick|default|gpu] [--seeds 0 1 2 3 4] [--only seg lidar_det ...]
        [--fractions 0.05 0.1 0.2 1] [--pretrain-seeds 0] [--vary pretrain_lidar:mask.ratio=0.3,0.5,0.7,0.9]

Protocol (the paper's regime: a large unlabelled pool, few labels):
  1. pre-train (LiDAR; camera for the camera detector; fusion for the fusion detector) on every training frame of
     the preset's pool (``data=synthetic_nuscenes`` exported once as nuScenes, one world for every job) without
     labels; by default one pre-training (seed 0) that every fine-tune seed loads (``--pretrain-seeds``);
  2. fine-tune on a fixed, nested, seeded fraction of the labelled training frames (``data.label_fraction``: the
     same subset for every arm and seed; each smaller fraction's frames inside the larger ones'), from scratch
     and from the export of step 1, with identical schedules and seeds;
  3. evaluate on the held-out validation scenes, which no job trains on: (a) LiDAR segmentation -> mIoU by the
     devkit's LidarSegEval (``val/miou_devkit``), (b) LiDAR, (c) camera and (d) fusion detection -> NDS and mAP
     by the devkit's DetectionEval (``val/NDS``, ``val/mAP``).

Every job is a real ``python train.py experiment=gain/<preset>/<kind>`` run (its folder under the work directory
keeps all logs). Prints a table (per study, label fraction and metric: mean ± std over seeds of each arm, the
paired difference UniPAD - scratch with its std, the paired t statistic and the seeds UniPAD wins) last and writes
``results.json``, a bar plot ``pretrain_gain.png`` (lowest fraction) and, with several fractions, the
label-efficiency curve ``label_efficiency.png`` under ``benchmarks/results/pretrain_gain/<preset>/``.
``--vary KIND:KEY=V1,V2`` ablates a pre-training setting: one pre-training and one pre-trained arm per value,
the scratch arm (which no pre-training touches) once; the value ``preset`` stands for the preset's own setting
(its jobs are the plain protocol's, reused when finished); several ``KIND:KEY=...`` items vary several kinds,
e.g. ``--vary pretrain_lidar:renderer=preset,gaussian pretrain_camera:renderer=preset,gaussian``.

Presets: the folders of ``conf/experiment/gain/`` (an experiment file per job kind: the recipes, sizes and step
budgets) and ``PROTOCOLS`` below (seeds, fractions, studies). ``quick``: the smoke test (tiny sizes, 2 steps per
job, numbers meaningless, ~2 min). ``default``: the 2-core CPU preset, 40 x 8 unlabelled training frames and
4 held-out scenes, 5 seeds x 4 fractions x 3 studies (docs/benchmarks.md gives its cost). ``gpu``: paper sizes,
the official schedules and the paper's detector, fusion included, one job at a time. Re-running reuses every job
whose folder has a ``summary.json``: an interrupted run resumes job by job.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from unipad.artifacts.run_folder import read_summary

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scheduler import run_in_order

ROOT = Path(__file__).resolve().parents[1]

# name -> (pre-training job, label, [(metric, higher is better)]): the first metric is the study's score
# (from the devkit); the others are reported beside it (val/loss: the task's loss on the held-out frames)
STUDIES = {
    "seg": ("pretrain_lidar", "LiDAR segmentation", [("val/miou_devkit", True), ("val/loss", False)]),
    "lidar_det": ("pretrain_lidar", "LiDAR detection", [("val/NDS", True), ("val/mAP", True), ("val/loss", False)]),
    "cam_det": ("pretrain_camera", "camera detection", [("val/NDS", True), ("val/mAP", True), ("val/loss", False)]),
    "fusion_det": ("pretrain_fusion", "fusion detection", [("val/NDS", True), ("val/mAP", True), ("val/loss", False)]),
}
METRIC_NAMES = {"val/miou_devkit": "mIoU (LidarSegEval)", "val/NDS": "NDS (DetectionEval)",
                "val/mAP": "mAP (DetectionEval)", "val/loss": "val loss"}

# The presets: one folder of experiment files per preset, conf/experiment/gain/<preset>/<kind>.yaml, each job
# kind's recipe (conf/experiment/) with the preset's data, sizes and epochs (common.yaml: what the kinds share).
# Fine-tunes validate (and run the devkit) once, at their last step or epoch: only that score is reported, and a
# devkit evaluation per epoch would cost more than the training itself at these sizes.
GAIN = ROOT / "conf" / "experiment" / "gain"

# The protocol of each preset (what the command line does not override): fine-tune seeds, label fractions,
# pre-training seeds (None = one per fine-tune seed; [0] = one pre-training, seed 0, that every seed's
# pre-trained arm loads) and studies. The recipes (sizes, steps, schedules) are the experiment files'.
FRACTIONS = [0.05, 0.1, 0.2, 1.0]
PROTOCOLS = {
    "quick": {"seeds": [0], "pretrain_seeds": [0], "fractions": None, "studies": ["seg", "lidar_det", "cam_det"]},
    "default": {"seeds": [0, 1, 2, 3, 4], "pretrain_seeds": [0], "fractions": FRACTIONS,
                "studies": ["seg", "lidar_det", "cam_det"]},
    "gpu": {"seeds": [0, 1, 2, 3, 4], "pretrain_seeds": [0], "fractions": FRACTIONS,
            "studies": ["seg", "lidar_det", "cam_det", "fusion_det"]},
}
KINDS = tuple(sorted({pre for pre, _, _ in STUDIES.values()} | set(STUDIES)))  # pretrain_lidar, seg, ...


def presets() -> list[str]:
    """The preset names: the folders of ``conf/experiment/gain/`` that hold an experiment file per job kind and
    have a protocol."""
    return sorted(d.name for d in GAIN.iterdir()
                  if d.is_dir() and d.name in PROTOCOLS and all((d / f"{k}.yaml").is_file() for k in KINDS))


def experiment(preset: str, kind: str) -> str:
    """The override that selects the experiment file of a job kind in a preset."""
    return f"experiment=gain/{preset}/{kind}"


def previous_result(run_dir: Path) -> tuple[dict, float | None] | None:
    """(last metrics, wall seconds or None if not recorded) of a job that finished in an earlier invocation, else
    None. Finished = ``summary.json`` holds end metrics (it is rewritten with them at the very end; with
    ``validate_before_fit`` it is first written before the first step with an empty ``end``)."""
    if not (read_summary(run_dir).get("end") and (run_dir / "metrics.json").is_file()):
        return None
    info = run_dir.parent / f"{run_dir.name}.json"
    wall = json.loads(info.read_text())["wall_s"] if info.is_file() else None
    return json.loads((run_dir / "metrics.json").read_text()).get("last", {}), wall


def run_job(name: str, overrides: list[str], run_dir: Path, log) -> tuple[dict, float]:
    """``python train.py overrides`` into ``run_dir``; returns its last validation metrics and its wall seconds
    (``None`` when it finished in an earlier invocation and is reused; an unfinished one resumes)."""
    metrics_file = run_dir / "metrics.json"
    earlier = previous_result(run_dir)
    if earlier is not None:  # reused: no wall time of this invocation
        return earlier[0], None
    # resume=auto: a job interrupted in an earlier invocation continues from its last checkpoint
    cmd = [sys.executable, "train.py", *overrides, f"paths.run_dir={run_dir}", f"hydra.run.dir={run_dir}",
           "resume=auto"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True)
    (run_dir.parent / f"{run_dir.name}.log").write_text(out.stdout + out.stderr)
    if out.returncode != 0:
        raise SystemExit(f"error: job {name} failed (exit {out.returncode}); log: {run_dir.parent / run_dir.name}.log\n"
                         + (out.stderr.strip().splitlines() or [""])[-1])
    wall = time.perf_counter() - t0
    (run_dir.parent / f"{run_dir.name}.json").write_text(json.dumps({"wall_s": wall, "cmd": cmd[1:]}, indent=1))
    log(f"  done {name}: {wall:.0f} s")
    if not metrics_file.is_file():
        raise SystemExit(f"error: job {name} finished without validating (no {metrics_file}): its schedule must "
                         "reach trainer.check_val_every_n_epoch")
    return json.loads(metrics_file.read_text()).get("last", {}), wall


@dataclass
class Job:
    name: str
    overrides: list[str]
    run_dir: Path
    after: str | None = None  # name of the job whose export this one loads


def fraction_tag(fraction: float | None) -> str:
    """The job-name part of a label fraction: "" for the experiment's own, "_f5" for 5 %, "_f100" for all."""
    return "" if fraction is None else f"_f{100 * fraction:g}".replace(".", "p")


@dataclass(frozen=True)
class Variant:
    """One value of a varied pre-training setting (``--vary``): ``override`` is added to the pre-training
    kind's jobs, ``tag`` to the names of those jobs and of the pre-trained arms that load them."""
    kind: str = ""
    override: str = ""

    @property
    def tag(self) -> str:
        if not self.override:
            return ""
        key, _, value = self.override.partition("=")
        return f"_{key.rsplit('.', 1)[-1]}{value}".replace(".", "p").replace("-", "m")


def variants_of(pre: str, variants: list[Variant]) -> list[Variant]:
    """The variants that apply to a study with pre-training kind ``pre`` (the preset's own when none does)."""
    return [v for v in variants if v.kind == pre] or [Variant()]


def parse_vary(item: str) -> list[Variant]:
    """``KIND:KEY=V1,V2,...`` (KIND a pre-training kind) -> one Variant per value; one-line SystemExit otherwise."""
    kind, _, rest = item.partition(":")
    key, _, values = rest.partition("=")
    vals = [v for v in values.split(",") if v]
    pre_kinds = sorted({pre for pre, _, _ in STUDIES.values()})
    if kind not in pre_kinds or not key or not vals:
        raise SystemExit(f"error: --vary {item!r}: expected KIND:KEY=V1,V2,... with KIND one of {pre_kinds} "
                         "(the scratch arm does not depend on pre-training, so only pre-training settings vary)")
    return [Variant(kind, "" if v == "preset" else f"{key}={v}") for v in vals]


def plan(preset: str, seeds: list[int], studies: list[str], work: Path, extra: list[str],
         per_kind: dict[str, list[str]] | None = None, fractions: list[float] | None = None,
         pretrain_seeds: list[int] | None = None, variants: list[Variant] | None = None) -> list[Job]:
    """Every job of the protocol, pre-training first (they gate the pre-trained arms).

    ``preset`` names the folder of experiment files (``presets()``); ``per_kind`` maps a job kind
    (pretrain_lidar, seg, ...) to overrides appended to its jobs; ``fractions`` (label fractions in (0, 1])
    gives every fine-tune one pair of arms per fraction (``data.label_fraction``; None = the experiment's own),
    both arms of a pair with the same seed, labels and schedule. ``pretrain_seeds``: the pre-training seeds;
    fine-tune seed ``seeds[i]`` loads the export of ``pretrain_seeds[i % len(pretrain_seeds)]`` (None = one
    pre-training per fine-tune seed, with that seed). One pre-training serves every fraction. ``variants``
    (``--vary``): one pre-training per value of a pre-training setting and a pre-trained arm per value; the
    scratch arm, which no pre-training touches, runs once.
    """
    per_kind = per_kind or {}
    fracs: list[float | None] = list(fractions) if fractions else [None]
    variants = list(variants or [])
    pre_of = {seed: (pretrain_seeds[i % len(pretrain_seeds)] if pretrain_seeds else seed)
              for i, seed in enumerate(seeds)}
    pre_jobs: dict[str, Job] = {}
    fine_jobs: dict[str, Job] = {}
    for seed in seeds:
        common = [f"seed={seed}", *extra]
        for study in studies:
            pre = STUDIES[study][0]
            for vary in variants_of(pre, variants):
                pre_name = f"{pre}{vary.tag}_s{pre_of[seed]}"
                pre_over = [vary.override] if vary.override else []
                pre_jobs.setdefault(pre_name, Job(pre_name, [experiment(preset, pre), f"seed={pre_of[seed]}", *extra,
                                                             *per_kind.get(pre, []), *pre_over], work / pre_name))
                export = work / pre_name / "pretrained.pt"
                for frac in fracs:
                    label = [] if frac is None else [f"data.label_fraction={frac:g}"]
                    for arm, init, after, tag in (("scratch", "pretrained=null", None, ""),
                                                  ("pretrained", f"pretrained={export}", pre_name, vary.tag)):
                        name = f"{study}_{arm}{tag}{fraction_tag(frac)}_s{seed}"
                        overrides = [experiment(preset, study), *common, *per_kind.get(study, []), *label, init]
                        fine_jobs.setdefault(name, Job(name, overrides, work / name, after))
    return list(pre_jobs.values()) + list(fine_jobs.values())


def run_all(jobs: list[Job], n_parallel: int, log) -> dict[str, tuple[dict, float]]:
    """Runs ``jobs`` with up to ``n_parallel`` at once, each after the job it loads; the first failure starts
    nothing new and is raised once the running jobs have finished."""
    by_name = {j.name: j for j in jobs}
    return run_in_order(by_name, lambda n: [by_name[n].after] if by_name[n].after else [],
                        lambda n: run_job(n, by_name[n].overrides, by_name[n].run_dir, log), n_parallel,
                        on_start=lambda n: log(f"start {n}"))


def summarise(values: list[float]) -> tuple[float, float]:
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def paired(scratch: list[float], pretrained: list[float], higher: bool) -> dict:
    """Paired comparison over seeds: mean and sample std of the differences (UniPAD - scratch), the paired t
    statistic mean / (std / sqrt(n)) (nan with fewer than 2 seeds or no spread), and the seeds UniPAD wins."""
    diffs = [p - s for s, p in zip(scratch, pretrained)]
    mean, std = summarise(diffs)
    n = len(diffs)
    t = mean / (std / n ** 0.5) if n > 1 and std > 0 else float("nan")
    wins = sum((d > 0) == higher and d != 0 for d in diffs)
    return {"diff_mean": mean, "diff_std": std, "t": t, "pretrained_better_seeds": wins}


def versus_preset(rows: list[dict]) -> list[dict]:
    """Each varied pre-training against the preset's own (``--vary ...=preset,...``): the paired difference of
    their pre-trained arms over the same seeds, per study, fraction and metric (scratch is not involved)."""
    own = {(r["study"], r["fraction"], r["metric"]): r for r in rows if r["variant"] is None}
    out = []
    for r in rows:
        base = own.get((r["study"], r["fraction"], r["metric"]))
        if r["variant"] is not None and base is not None:
            out.append({"study": r["study"], "label": r["label"], "fraction": r["fraction"], "metric": r["metric"],
                        "variant": r["variant"], **paired(base["pretrained"], r["pretrained"], r["higher_is_better"])})
    return out


def versus_table(rows: list[dict], n_seeds: int) -> str:
    """:func:`versus_preset` rows as a markdown table."""
    lines = ["| study | labels | pre-training | metric | paired difference vs the preset's | t | seeds where it is better |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        labels = "experiment's" if r["fraction"] is None else f"{100 * r['fraction']:g} %"
        lines.append(f"| {r['label']} | {labels} | {r['variant']} | {METRIC_NAMES[r['metric']]} | "
                     f"{r['diff_mean']:+.4f} ± {r['diff_std']:.4f} | {r['t']:.2f} | {r['pretrained_better_seeds']}/{n_seeds} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(rows), figsize=(3.2 * len(rows), 3.2), squeeze=False)
    for ax, r in zip(axes[0], rows):
        means = [r["scratch_mean"], r["pretrained_mean"]]
        stds = [r["scratch_std"], r["pretrained_std"]]
        ax.bar([0, 1], means, yerr=stds, capsize=4, color=["#999999", "#4C72B0"])
        for a, b in zip(r["scratch"], r["pretrained"]):  # one line per seed: the paired comparison
            ax.plot([0, 1], [a, b], color="black", marker="o", markersize=3, linewidth=0.8, alpha=0.7)
        ax.set_xticks([0, 1], ["scratch", "UniPAD"])
        labels = "" if r["fraction"] is None else f", {100 * r['fraction']:g} % labels"
        variant = f"\n{r['variant']}" if r.get("variant") else ""
        ax.set_title(f"{r['label']}{labels}{variant}\n{METRIC_NAMES[r['metric']]}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_label_efficiency(rows: list[dict], path: Path) -> None:
    """One panel per study: label fraction (log x) against the score, both arms, mean ± std over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    studies = list(dict.fromkeys(r["study"] for r in rows))
    fig, axes = plt.subplots(1, len(studies), figsize=(3.6 * len(studies), 3.2), squeeze=False)
    for ax, study in zip(axes[0], studies):
        rs = sorted((r for r in rows if r["study"] == study), key=lambda r: r["fraction"])
        x = [100 * r["fraction"] for r in rs]
        for arm, colour, name in (("scratch", "#999999", "scratch"), ("pretrained", "#4C72B0", "UniPAD")):
            ax.errorbar(x, [r[f"{arm}_mean"] for r in rs], yerr=[r[f"{arm}_std"] for r in rs], marker="o",
                        capsize=3, color=colour, label=name)
        ax.set_xscale("log")
        ax.set_xticks(x, [f"{v:g}" for v in x])
        ax.set_xlabel("labelled frames (%)")
        ax.set_title(f"{rs[0]['label']}\n{METRIC_NAMES[rs[0]['metric']]}", fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def check_fractions(fractions: list[float] | None) -> list[float] | None:
    if fractions and not all(0 < f <= 1 for f in fractions):
        raise SystemExit(f"error: --fractions {fractions}: expected label fractions in (0, 1]")
    return sorted(set(fractions)) if fractions else None


def finished(jobs: list[Job]) -> dict[str, tuple[dict, float | None]]:
    """The jobs that finished in earlier invocations: their last metrics and wall seconds."""
    return {job.name: r for job in jobs if (r := previous_result(job.run_dir)) is not None}


def collate(done: dict[str, tuple[dict, float]], studies: list[str], seeds: list[int], fractions: list[float] | None,
            variants: list[Variant], skip_incomplete: bool = False) -> list[dict]:
    """One row per (study, pre-training variant, label fraction, metric): both arms over seeds, paired stats.
    ``skip_incomplete``: leave out the groups with an unfinished job (``--report``) instead of failing."""
    rows = []
    for study in studies:
        pre, label, metrics = STUDIES[study]
        for var in variants_of(pre, variants):
            for frac in fractions or [None]:
                ftag = fraction_tag(frac)
                arms = {"scratch": [f"{study}_scratch{ftag}_s{seed}" for seed in seeds],
                        "pretrained": [f"{study}_pretrained{var.tag}{ftag}_s{seed}" for seed in seeds]}
                if skip_incomplete and not all(n in done for names in arms.values() for n in names):
                    continue
                for metric, higher in metrics:
                    vals = {"scratch": [], "pretrained": []}
                    for arm, names in arms.items():
                        for name in names:
                            last = done[name][0]
                            if metric not in last:
                                raise SystemExit(f"error: job {name}: {metric} missing from metrics.json "
                                                 f"(has {sorted(last)[:8]}...)")
                            vals[arm].append(float(last[metric]))
                    sm, ss = summarise(vals["scratch"])
                    pm, ps = summarise(vals["pretrained"])
                    rows.append({"study": study, "metric": metric, "label": label, "higher_is_better": higher,
                                 "variant": var.override or None, "fraction": frac, "seeds": seeds,
                                 "scratch": vals["scratch"], "pretrained": vals["pretrained"],
                                 "scratch_mean": sm, "scratch_std": ss, "pretrained_mean": pm, "pretrained_std": ps,
                                 "gain": pm - sm, **paired(vals["scratch"], vals["pretrained"], higher)})
    return rows


def table(rows: list[dict], n_seeds: int) -> str:
    """The collated rows as a markdown table (a "pre-training" column only when a setting was varied)."""
    varied = any(r["variant"] for r in rows)
    head = ["study", "labels", *(["pre-training"] if varied else []), "metric", "scratch", "UniPAD", "paired gain",
            "t", "seeds where UniPAD is better"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        labels = "experiment's" if r["fraction"] is None else f"{100 * r['fraction']:g} %"
        cells = [r["label"], labels, *([r["variant"] or "preset's"] if varied else []), METRIC_NAMES[r["metric"]],
                 f"{r['scratch_mean']:.4f} ± {r['scratch_std']:.4f}",
                 f"{r['pretrained_mean']:.4f} ± {r['pretrained_std']:.4f}",
                 f"{r['diff_mean']:+.4f} ± {r['diff_std']:.4f}", f"{r['t']:.2f}",
                 f"{r['pretrained_better_seeds']}/{n_seeds}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="default", help=f"one of {', '.join(presets())} (conf/experiment/gain/)")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="fine-tune seeds (default: the preset's protocol)")
    p.add_argument("--pretrain-seeds", type=int, nargs="+", default=None,
                   help="pre-training seeds, cycled over the fine-tune seeds (default: the preset's protocol; "
                        "'--pretrain-seeds' equal to '--seeds' = one pre-training per seed)")
    p.add_argument("--only", nargs="+", choices=sorted(STUDIES), help="studies to run (default: the preset's)")
    p.add_argument("--work-dir", type=Path, default=None, help="job folders (default: outputs/pretrain_gain/<preset>)")
    p.add_argument("--out", type=Path, default=None,
                   help="results folder (default: benchmarks/results/pretrain_gain/<preset>)")
    p.add_argument("--jobs", type=int, default=None,
                   help="jobs run at once, sharing the cores (default: 2 on CPU presets, 1 for gpu)")
    p.add_argument("--extra", nargs="*", default=[], help="overrides appended to every job")
    p.add_argument("--fractions", type=float, nargs="+", default=None,
                   help="label fractions of the fine-tunes, e.g. 0.05 0.1 0.2 1 (default: the preset's protocol)")
    p.add_argument("--set", nargs="*", default=[], metavar="KIND:OVERRIDE",
                   help="an override for one job kind, e.g. pretrain_camera:trainer.max_steps=1200 "
                        "cam_det:trainer.max_steps=200")
    p.add_argument("--report", action="store_true",
                   help="run nothing: collate the finished jobs of this plan (groups with an unfinished job are left "
                        "out and counted), e.g. to merge invocations that ran different fractions per study")
    p.add_argument("--vary", nargs="+", default=None, metavar="KIND:KEY=V1,V2,...",
                   help="an ablation of a pre-training setting, e.g. pretrain_lidar:mask.ratio=0.3,0.5,0.7,0.9: one "
                        "pre-training and one pre-trained arm per value ('preset' = the preset's own setting), one "
                        "shared scratch arm; one item per pre-training kind varied")
    args = p.parse_args(argv)
    if args.preset not in presets():
        raise SystemExit(f"error: --preset {args.preset!r}: expected one of {', '.join(presets())} "
                         "(the folders of conf/experiment/gain/ with a file per job kind)")
    per_kind: dict[str, list[str]] = {}
    for item in args.set:
        kind, _, override = item.partition(":")
        if kind not in KINDS or "=" not in override:
            raise SystemExit(f"error: --set {item!r}: expected KIND:KEY=VALUE with KIND one of {sorted(KINDS)}")
        per_kind.setdefault(kind, []).append(override)
    protocol = PROTOCOLS[args.preset]
    seeds = args.seeds if args.seeds is not None else protocol["seeds"]
    pretrain_seeds = args.pretrain_seeds if args.pretrain_seeds is not None else protocol["pretrain_seeds"]
    studies = args.only or protocol["studies"]
    fractions = check_fractions(args.fractions if args.fractions is not None else protocol["fractions"])
    variants = [v for item in args.vary or [] for v in parse_vary(item)]
    work = args.work_dir or ROOT / "outputs" / "pretrain_gain" / args.preset
    out_dir = args.out or ROOT / "benchmarks" / "results" / "pretrain_gain" / args.preset
    work.mkdir(parents=True, exist_ok=True)
    out_dir.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

    # n jobs at once, each with cores // n intra-op threads: small CPU jobs scale badly past one thread
    n_jobs = args.jobs or (1 if args.preset == "gpu" else 2)
    threads = max(1, (os.cpu_count() or 1) // n_jobs)
    extra = ([f"threads={threads}"] if n_jobs > 1 else []) + args.extra
    jobs = plan(args.preset, seeds, studies, work, extra, per_kind, fractions, pretrain_seeds, variants)
    t_start = time.perf_counter()
    if args.report:
        done = finished(jobs)
        missing = [j.name for j in jobs if j.name not in done]
        if missing:
            log(f"{len(missing)} of {len(jobs)} jobs not finished (e.g. {', '.join(missing[:3])}): their groups are "
                "left out")
    else:
        done = run_all(jobs, n_jobs, log)
    rows = collate(done, studies, seeds, fractions, variants, skip_incomplete=args.report)
    if not rows:
        raise SystemExit(f"error: no finished group of jobs in {work} for this plan (--report)")
    wall = time.perf_counter() - t_start
    job_walls = {name: w for name, (_, w) in done.items()}
    overrides = {kind: [experiment(args.preset, kind)] for kind in KINDS}
    (out_dir / "results.json").write_text(json.dumps({
        "preset": args.preset, "overrides": overrides, "extra": extra, "per_kind": per_kind, "seeds": seeds,
        "pretrain_seeds": pretrain_seeds, "fractions": fractions, "vary": args.vary, "parallel_jobs": n_jobs,
        "wall_s": wall, "job_wall_s": job_walls, "rows": rows, "versus_preset": versus_preset(rows)}, indent=2))
    scores = [r for r in rows if r["metric"] == STUDIES[r["study"]][2][0][0]]
    if fractions and len(fractions) > 1 and not args.vary:
        plot_label_efficiency(scores, out_dir / "label_efficiency.png")
    lowest = {}  # each study's lowest reported fraction
    for r in scores:
        lowest.setdefault((r["study"], r["variant"]), r)
    plot(list(lowest.values()), out_dir / "pretrain_gain.png")
    shared = f", pre-training seeds {pretrain_seeds}" if pretrain_seeds else ", one pre-training per seed"
    walls = [w for w in job_walls.values() if w is not None]
    how = (f"collated from {len(done)} finished jobs (recorded job walls sum to {sum(walls) / 60:.1f} min)"
           if args.report else f"{n_jobs} jobs at once, {wall / 60:.1f} min")
    print(f"\npre-training gain, preset={args.preset}, seeds {seeds}{shared}, {how}")
    print(table(rows, len(seeds)))
    vs = versus_preset(rows)
    if vs:
        print("\nvaried pre-training against the preset's (pre-trained arms, paired over seeds):")
        print(versus_table(vs, len(seeds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
