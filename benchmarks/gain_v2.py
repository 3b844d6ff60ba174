"""Gain study v2: does UniPAD pre-training buy label efficiency? Replicated, converged, scored on untouched scenes.

    python benchmarks/gain_v2.py [--study default|quick|tables_3_4|PATH.yaml] [--only seg lidar_det_uvtr ...]
        [--threads N] [--parallel N] (run the study)  |  --select-budgets  |  --score-test  |  --report  |  --list

The protocol (docs/gain_study.md) is declared in a study config, benchmarks/studies/gain_v2_<name>.yaml, before anything
runs: the development world (train pool + validation scenes), the test world (a world seed no other config uses,
>= 20 scenes), the label fractions, the replicates (pre-training seed, fine-tune seed, label-subset seed: each
replicate its own pre-training and its own nested subset, ``data.subset_seed``), the fine-tune budgets, the arms
and, per study, the fine-tune kind, its augmentation and the primary endpoint. A config may ``extends: <study>``:
that study's config with this file's top-level keys replacing its own (``tables_3_4`` extends ``default``).

Steps, each resumable job by job (a job is finished when its result JSON exists with the same config hash):
  1. ``--select-budgets``: per study and fraction, the scratch arm of replicate 0 at B = start, 2 start, ... on the
     validation scenes; the budget is the smallest B where doubling it moves the primary metric < tolerance
     (``<results>/<study>/budgets.json``, the curve). Skipped where the config declares the budgets. With
     ``--parallel N`` the (study, fraction) chains run N at once and the pre-trainings fill the free slots.
  2. the study (no flag): per replicate one pre-training per kind, then per study, fraction and replicate the arms
     ``scratch``, ``unipad`` (from that replicate's export) and ``scratch_cm`` (scratch with the pre-training's
     steps added: compute-matched), all three with the same seeds, subset and augmentation; a study's
     ``pretext_arms`` (the competing objectives of the paper's Tables 3-4: occupancy, mae, depth) add, per replicate,
     one pre-training with ``pretext=<arm>`` (same seed, data and steps as the rendering one; contrast's frozen 2D
     network is camera_init's supervised 2D stage) and its fine-tunes,
     compared with scratch and with unipad as secondary rows; a camera study's ``init_arms`` (``{mono3d:
     mono3d2d}``: Table 3's detector inits) add, per replicate, a fine-tune arm that is scratch with the image
     encoder from that 2D stage (``init2d/<stage>``, run once), with the same rows. A ``fusion_merged`` study
     (``merge: {camera: <cam_det study>, lidar: <lidar_det study>}``) is the official fusion fine-tune: per
     fraction, replicate and arm, that arm's two detectors merged (``merge/...``: ``unipad.artifacts.merge_exports
     CAM LIDAR --prefer last``), then the fusion detector fine-tuned from all of the merge
     (``pretrained_parts=all``); its detector studies' jobs run first (``--only`` adds them). ``kind_overrides``
     gives every job of a kind the same sizes (one camera width, so the camera and LiDAR detectors merge into one
     fusion model). ``--list`` prints the plan and its job counts (before ``--select-budgets`` too).
  3. ``--score-test``: refuses unless every job of the selected studies is finished; then scores each fine-tune on
     the test world (``eval.py`` with the test export) and per test scene (DetectionEval / LidarSegEval run on
     each scene's samples), ``<results>/<study>/test/<job>.json``. With ``test_scoring: on_finish`` (the default
     study's) step 2 scores each fine-tune so as soon as it finishes, while its export exists (a study that spans
     sessions may lose its run folders), and the report shows no test number until every job of the study is
     finished; step 3 then only scores what was missed.

A run folder lost between invocations (another machine, a purged scratch disk): a finished job whose export a job
still to run reads is run again (its result records the digest of its weights, ``export_digest``, and every job the
digests of the exports it read, ``input_digests``; a re-run that gives other weights keeps the earlier digests in
``earlier_export_digests`` and the report names the jobs that read a different version).
  4. ``--report``: collates whatever results exist: tables (``<results>/report.md``; per study also each arm's
     test mean and interval, its paired differences to scratch and unipad, and a study's ``paper`` rows beside
     them, for direction only), the label-efficiency plot with 95 % intervals (``label_efficiency.png``) and
     ``summary.json`` (per study: ``primary.endpoint``, ``primary.mean_diff``, ``primary.ci95``,
     ``primary.n_replicates``, ``scratch_converged``, ``arms``, ...).

Job kinds are the v1 study's experiment files (conf/experiment/gain/<preset>/<kind>.yaml, benchmarks/pretrain_gain.py);
the world, seeds, fractions, steps and augmentation are overrides from the study config.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import stats
from camera import STAGE_EXPERIMENTS
from camera import job_overrides as camera_job_overrides
from pretrain_gain import experiment, fraction_tag, previous_result, run_job
from scene_scores import score_eval_folder
from scheduler import run_in_order

ROOT = Path(__file__).resolve().parents[1]
STUDY_DIR = ROOT / "benchmarks" / "studies"

# per-scene metric name -> (the fine-tune's validation key, higher is better)
METRICS = {"NDS": ("val/NDS", True), "mAP": ("val/mAP", True), "miou": ("val/miou_devkit", True)}
DETECTION_KINDS = ("lidar_det", "cam_det", "fusion_det", "fusion_merged")
# fusion_merged: the official fusion fine-tune, from the merge of a study's fine-tuned camera and LiDAR detectors
# (``merge: {camera: <cam_det study>, lidar: <lidar_det study>}``) instead of a pre-training
MERGED_KIND, MERGE_SOURCES = "fusion_merged", {"camera": "cam_det", "lidar": "lidar_det"}
KIND_METRICS = {"seg": ("miou",), **{k: ("NDS", "mAP") for k in DETECTION_KINDS}}
PRETRAIN_KINDS = ("pretrain_lidar", "pretrain_camera", "pretrain_fusion")
ARMS = ("scratch", "unipad", "scratch_cm")
# competing pre-training objectives (conf/pretext/<arm>.yaml) -> the pre-training kinds they apply to
PRETEXT_ARMS = {"occupancy": ("pretrain_lidar",), "mae": ("pretrain_lidar",), "contrast": ("pretrain_lidar",),
                "depth": ("pretrain_camera",)}
SECONDARY = ("mAP", "per_class_AP")
# the job kinds with a ConvNeXt image encoder (``encoder``), which ``camera_init`` starts from a 2D stage
CAMERA_KINDS = ("pretrain_camera", "pretrain_fusion", "cam_det", "fusion_det")  # not fusion_merged: from the merge
# benchmarks/camera.py's 2D stages: the stand-ins of the official ImageNet checkpoints (spark2d, semantic2d) and of
# Table 3's monocular 3D detector init (mono3d2d, FCOS3D-style, docs/pretexts.md "mono3d")
STAGES_2D = tuple(STAGE_EXPERIMENTS)
RESERVED_ARMS = ("pretrain", "init2d", "merge", "budget")  # the runner's own job tags: not an init arm's name
MIN_REPLICATES, MIN_TEST_SCENES = 3, 20
# when the test scenes are scored: by --score-test once the study is finished, or as each fine-tune finishes (its
# export may not outlive the session); either way the report shows them only for a finished study
TEST_SCORING = ("after_study", "on_finish")


# ----------------------------------------------------------------------------- the study config


def study_path(name: str) -> Path:
    """``default`` -> benchmarks/studies/gain_v2_default.yaml; a path to a .yaml is taken as is."""
    p = Path(name)
    return p if p.suffix in (".yaml", ".yml") else STUDY_DIR / f"gain_v2_{name}.yaml"


def load_study(name: str) -> dict:
    """The study config, checked (one-line ValueError naming the file and key otherwise)."""
    path = study_path(name)
    if not path.is_file():
        have = sorted(p.stem.removeprefix("gain_v2_") for p in STUDY_DIR.glob("gain_v2_*.yaml"))
        raise ValueError(f"--study {name}: {path} not found (have: {', '.join(have)})")
    cfg = read_study(path)
    check_study(cfg, str(path))
    cfg["path"] = str(path)
    return cfg


def read_study(path: Path, chain: tuple[Path, ...] = ()) -> dict:
    """A study file's YAML, with ``extends: <study name or .yaml path>`` resolved: the named study's config, each
    top-level key of this file replacing that key whole (``studies`` too: the extending file lists its own).
    An extending file must name its own ``name``, ``results_dir`` and ``work_dir`` (its jobs' results and run
    folders are its own); ``cfg["extends"]`` keeps the chain of files it read, base first."""
    raw = yaml.safe_load(path.read_text())
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a mapping of study keys, got {type(raw).__name__}")  # noqa: TRY004
    base = raw.pop("extends", None)
    if base is None:
        return raw
    bpath = study_path(str(base))
    if Path(str(base)).suffix in (".yaml", ".yml") and not bpath.is_absolute():
        bpath = path.parent / bpath  # a path: relative to the extending file
    if not bpath.is_file():
        raise ValueError(f"{path}: extends: {base!r}: {bpath} not found")
    if bpath.resolve() in {p.resolve() for p in (*chain, path)}:
        raise ValueError(f"{path}: extends: {base!r}: a cycle ({' -> '.join(str(p) for p in (*chain, path, bpath))})")
    cfg = read_study(bpath, (*chain, path))
    for key in ("name", "results_dir", "work_dir"):
        if key not in raw or raw[key] == cfg.get(key):
            raise ValueError(f"{path}: {key}: {raw.get(key)!r}: a study that extends {bpath.name} needs its own "
                             f"{key} (not {cfg.get(key)!r})")
    chain_read = [*cfg.pop("extends", []), str(bpath)]
    return {**cfg, **raw, "extends": chain_read}


def check_study(cfg: dict, where: str) -> None:
    """The protocol's rules: separate worlds, >= 3 replicates with distinct seeds, >= 20 test scenes (a ``smoke``
    config may have fewer of both), an endpoint per study at a declared fraction, budgets for every fraction."""
    def fail(key: str, msg: str) -> None:
        raise ValueError(f"{where}: {key}: {msg}")

    for key in ("name", "preset", "results_dir", "work_dir", "world", "fractions", "replicates", "pretrain_steps",
                "budgets", "arms", "bootstrap", "studies"):
        if key not in cfg:
            fail(key, "missing")
    smoke = bool(cfg.get("smoke", False))
    w = cfg["world"]
    dev, test = w.get("dev") or {}, w.get("test") or {}
    for k in ("seed", "train_scenes", "val_scenes"):
        if not isinstance(dev.get(k), int) or dev[k] < 1:
            fail(f"world.dev.{k}", f"{dev.get(k)!r}: expected an integer >= 1")
    if not isinstance(test.get("seed"), int) or not isinstance(test.get("val_scenes"), int):
        fail("world.test", f"{test!r}: expected {{seed: int, val_scenes: int}}")
    if test["seed"] == dev["seed"]:
        fail("world.test.seed", f"{test['seed']} is the development world's seed; the test world must be its own")
    if not smoke and test["val_scenes"] < MIN_TEST_SCENES:
        fail("world.test.val_scenes", f"{test['val_scenes']}: expected at least {MIN_TEST_SCENES} test scenes")
    fr = cfg["fractions"]
    if not fr or not all(isinstance(f, (int, float)) and 0 < f <= 1 for f in fr) or len(set(fr)) != len(fr):
        fail("fractions", f"{fr!r}: expected distinct label fractions in (0, 1]")
    reps = cfg["replicates"]
    need = 1 if smoke else MIN_REPLICATES
    if not isinstance(reps, list) or len(reps) < need:
        fail("replicates", f"{len(reps) if isinstance(reps, list) else reps!r}: expected at least {need}")
    for k in ("pretrain_seed", "finetune_seed", "subset_seed"):
        seeds = [r.get(k) for r in reps]
        if not all(isinstance(s, int) and s >= 0 for s in seeds) or len(set(seeds)) != len(seeds):
            fail(f"replicates[*].{k}", f"{seeds}: expected a distinct integer >= 0 per replicate")
    if cfg.get("test_scoring", "after_study") not in TEST_SCORING:
        fail("test_scoring", f"{cfg['test_scoring']!r}: expected one of {list(TEST_SCORING)}")
    arms = cfg["arms"]
    if not set(arms) <= set(ARMS) or not {"scratch", "unipad"} <= set(arms):
        fail("arms", f"{arms}: expected scratch, unipad and optionally scratch_cm")
    b = cfg["budgets"]
    if b != "select" and not (isinstance(b, dict) and all(float(k) in map(float, fr) for k in b)
                              and {float(f) for f in fr} <= {float(k) for k in b}
                              and all(isinstance(v, int) and v >= 1 for v in b.values())):
        fail("budgets", f"{b!r}: expected 'select' or a map {{fraction: steps >= 1}} over every fraction")
    if b == "select":
        s = cfg.get("budget_search") or {}
        if not (isinstance(s.get("start"), int) and isinstance(s.get("max"), int) and 1 <= 2 * s["start"] <= s["max"]
                and 0 < float(s.get("tolerance", 0)) < 1):
            fail("budget_search", f"{s!r}: expected {{start: int, max: int >= 2 start, tolerance in (0, 1)}}")
    init = cfg.get("camera_init")
    if init is not None:
        if not isinstance(init, dict) or set(init) - {"pretrain", "scratch", "overrides"} or not all(
                init.get(k) in STAGES_2D for k in ("pretrain", "scratch")):
            stages = "|".join(STAGES_2D)
            fail("camera_init", f"{init!r}: expected {{pretrain: {stages}, scratch: {stages}, overrides: [...]}}")
        if not isinstance(init.get("overrides", []), list):
            fail("camera_init.overrides", f"{init.get('overrides')!r}: expected a list of overrides")
    kinds = [*PRETRAIN_KINDS, *KIND_METRICS]
    per_kind = cfg.get("kind_overrides", {})
    if not isinstance(per_kind, dict) or not all(k in kinds and isinstance(v, list) for k, v in per_kind.items()):
        fail("kind_overrides", f"{per_kind!r}: expected a map {{job kind: [overrides]}} with kinds among {kinds}")
    if not cfg["studies"]:
        fail("studies", "empty")
    seen: list[str] = []
    for name, st in cfg["studies"].items():
        seen.append(name)
        if st.get("kind") not in KIND_METRICS:
            fail(f"studies.{name}.kind", f"{st.get('kind')!r}: expected one of {sorted(KIND_METRICS)}")
        own = st.get("fractions", fr)
        if not isinstance(own, list) or not own or len(set(own)) != len(own) or not set(own) <= set(fr):
            fail(f"studies.{name}.fractions", f"{own!r}: expected distinct label fractions among fractions {fr}")
        if st["kind"] == MERGED_KIND:
            check_merged(cfg, name, seen[:-1], fail)
        elif st.get("pretrain") not in PRETRAIN_KINDS:
            fail(f"studies.{name}.pretrain", f"{st.get('pretrain')!r}: expected one of {list(PRETRAIN_KINDS)}")
        prim = st.get("primary") or {}
        if prim.get("metric") not in KIND_METRICS[st["kind"]]:
            fail(f"studies.{name}.primary.metric", f"{prim.get('metric')!r}: expected one of {KIND_METRICS[st['kind']]}")
        if prim.get("fraction") not in own:
            fail(f"studies.{name}.primary.fraction", f"{prim.get('fraction')!r}: expected one of its fractions {own}")
        for arm in st.get("pretext_arms", []):
            if arm == "contrast" and not cfg.get("camera_init"):
                fail(f"studies.{name}.pretext_arms", "contrast: its frozen 2D network is camera_init's supervised "
                     "stage (init2d/<scratch>); declare camera_init")
            if st["pretrain"] not in PRETEXT_ARMS.get(arm, ()):
                fail(f"studies.{name}.pretext_arms", f"{arm!r}: expected one of "
                     f"{[a for a, kinds in PRETEXT_ARMS.items() if st['pretrain'] in kinds]} for {st['pretrain']}")
        check_init_arms(cfg, name, fail)
        bad = [m for m in st.get("secondary", []) if m not in SECONDARY or st["kind"] == "seg"]
        if bad:
            fail(f"studies.{name}.secondary", f"{bad}: expected detection metrics among {list(SECONDARY)}")
        check_paper(cfg, name, fail)


def check_init_arms(cfg: dict, name: str, fail) -> None:
    """``init_arms: {arm: stage}`` (Table 3's detector inits): a study whose fine-tune has an image encoder, arm
    names of their own, stages among STAGES_2D and none the scratch arm's own start (that arm would be scratch)."""
    st = cfg["studies"][name]
    arms = st.get("init_arms")
    if arms is None:
        return
    key = f"studies.{name}.init_arms"
    if not isinstance(arms, dict) or not arms:
        fail(key, f"{arms!r}: expected a map {{arm: 2D stage}}, stages among {list(STAGES_2D)}")
    if st["kind"] not in CAMERA_KINDS:
        fail(key, f"{arms!r}: a 2D stage starts an image encoder; {st['kind']} has none (expected a cam_det or "
             "fusion_det study)")
    taken = {*ARMS, *PRETEXT_ARMS, *st.get("pretext_arms", []), *RESERVED_ARMS}
    for arm, stage in arms.items():
        if not (isinstance(arm, str) and arm.isidentifier() and arm.islower()) or arm in taken:
            fail(key, f"arm {arm!r}: expected a lower-case name that is not {sorted(taken)}")
        if stage not in STAGES_2D:
            fail(key, f"{arm}: {stage!r}: unknown 2D stage; expected one of {list(STAGES_2D)}")
        if stage == (cfg.get("camera_init") or {}).get("scratch"):
            fail(key, f"{arm}: {stage!r} is camera_init.scratch, the scratch arm's own start: the arm would be "
                 "the scratch arm")


def check_paper(cfg: dict, name: str, fail) -> None:
    """``paper`` (optional, printed beside the report's arm table for direction only): ``table`` (where the numbers
    are from), ``rows: {arm: {row: <the paper's row>, <metric>: number}}`` over the study's arms and metrics, and
    ``without_arm: [{row, <metric>: number, note}]``, the paper's rows that no arm of the study stands for."""
    paper = cfg["studies"][name].get("paper")
    if paper is None:
        return
    key, metrics = f"studies.{name}.paper", KIND_METRICS[cfg["studies"][name]["kind"]]
    if not isinstance(paper, dict) or set(paper) - {"table", "rows", "without_arm"} or not isinstance(
            paper.get("table"), str) or not isinstance(paper.get("rows"), dict):
        fail(key, f"{paper!r}: expected {{table: str, rows: {{arm: {{row, metric: number}}}}, without_arm: [...]}}")

    def row_ok(r: dict, extra: set) -> bool:
        return (isinstance(r, dict) and isinstance(r.get("row"), str) and set(r) - {"row"} - extra <= set(metrics)
                and all(isinstance(r[m], (int, float)) for m in metrics if m in r))

    arms = study_arms(cfg, name)
    for arm, r in paper["rows"].items():
        if arm not in arms:
            fail(f"{key}.rows", f"{arm!r}: not an arm of the study ({arms})")
        if not row_ok(r, set()):
            fail(f"{key}.rows.{arm}", f"{r!r}: expected {{row: str, <one of {list(metrics)}>: number}}")
    for r in paper.get("without_arm", []):
        if not row_ok(r, {"note"}) or not isinstance(r.get("note"), str):
            fail(f"{key}.without_arm", f"{r!r}: expected {{row: str, <metric>: number, note: why no arm}}")


def head_overrides(overrides: list[str]) -> list[str]:
    """The overrides that choose or change the detection head (``head=uvtr``, ``~head.tasks``, ``head.x=...``)."""
    return [o for o in overrides if o.lstrip("~+").split("=", 1)[0].split(".", 1)[0] == "head"]


def check_merged(cfg: dict, name: str, earlier: list[str], fail) -> None:
    """A ``fusion_merged`` study: ``merge`` names a camera and a LiDAR detection study declared before it, its head
    is the LiDAR detector's (the merge keeps the LiDAR head: the same head overrides), no pre-training of its own."""
    st = cfg["studies"][name]
    src = st.get("merge")
    if not isinstance(src, dict) or set(src) != set(MERGE_SOURCES):
        fail(f"studies.{name}.merge", f"{src!r}: expected {{camera: <a cam_det study>, lidar: <a lidar_det study>}}")
    for side, kind in MERGE_SOURCES.items():
        if src[side] not in earlier or cfg["studies"][src[side]]["kind"] != kind:
            fail(f"studies.{name}.merge.{side}", f"{src[side]!r}: expected a {kind} study declared before {name} "
                 f"(have {earlier})")
    for side in MERGE_SOURCES:
        lacking = [f for f in study_fractions(cfg, name) if f not in study_fractions(cfg, src[side])]
        if lacking:
            fail(f"studies.{name}.fractions", f"{lacking}: not fractions of {src[side]}, whose detectors it merges")
    for key in ("pretrain", "pretext_arms"):
        if key in st:
            fail(f"studies.{name}.{key}", "a fusion_merged study starts from its detectors' merge: no pre-training")
    mine, lidar = head_overrides(st.get("overrides", [])), head_overrides(cfg["studies"][src["lidar"]].get("overrides", []))
    if mine != lidar:
        fail(f"studies.{name}.overrides", f"head overrides {mine}: expected the LiDAR detector's {lidar} (study "
             f"{src['lidar']}; the merge keeps its head)")


# ----------------------------------------------------------------------------- jobs


@dataclass
class Job:
    """One train.py run. ``protocol``: the overrides that define it (hashed; paths replaced by job names);
    ``overrides``: what train.py gets (the protocol with real paths and the run's thread count)."""

    name: str  # "<study>/<arm>_f5_r0", "<study>/budget_f5_b100", "pretrain/<kind>_r0" or "merge/<cam>_<lidar>_<arm>_f5_r0"
    protocol: list[str]
    overrides: list[str]
    run_dir: Path
    study: str | None = None
    arm: str | None = None
    fraction: float | None = None
    replicate: int = 0
    steps: int = 0
    seeds: dict = field(default_factory=dict)
    after: str | None = None  # the job whose export this one loads
    merged_from: tuple[str, ...] = ()  # a merge job: the (camera, LiDAR) detector jobs it merges, in that order

    @property
    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.protocol).encode()).hexdigest()[:16]


def world_overrides(cfg: dict, which: str = "dev") -> list[str]:
    """The data overrides of the development world (train pool + validation scenes) or of the test world (its
    validation scenes; the reader needs a train split, so that export also holds the test world's scene 0 as
    its one train scene, which nothing reads)."""
    w = cfg["world"]
    part = w[which]
    train = part["train_scenes"] if which == "dev" else 1
    return [f"data.version={w['version']}", f"data.seed={part['seed']}", f"data.train_scenes={train}",
            f"data.val_scenes={part['val_scenes']}", f"data.frames_per_scene={w['frames_per_scene']}"]


def study_arms(cfg: dict, study: str) -> list[str]:
    """The arms of ``study``: the study config's ``arms``, then the study's ``pretext_arms`` and ``init_arms``; a
    merged study's: the arms both of its detector studies have (each arm's fusion starts from that arm's two
    detectors)."""
    st = cfg["studies"][study]
    if st["kind"] == MERGED_KIND:
        cam, lidar = (study_arms(cfg, st["merge"][side]) for side in MERGE_SOURCES)
        return [a for a in cam if a in lidar]
    return [*cfg["arms"], *compared_arms(st)]


def study_fractions(cfg: dict, study: str) -> list[float]:
    """The label fractions ``study`` fine-tunes at: its own ``fractions`` (a subset of the config's: the paper's
    Tables 3-4 fine-tune LiDAR on 20 % and cameras on 50 %), else the config's ``fractions``."""
    return cfg["studies"][study].get("fractions", cfg["fractions"])


def compared_arms(st: dict) -> list[str]:
    """A study's competing arms (the paper's Tables 3-4 rows): its ``pretext_arms`` (other pre-training objectives),
    then its ``init_arms`` (other 2D starts of the image encoder); each gets rows against scratch and unipad."""
    return [*st.get("pretext_arms", []), *st.get("init_arms", {})]


def with_sources(cfg: dict, studies: list[str]) -> list[str]:
    """``studies`` and the detector studies their merged studies merge, sources first, in config order."""
    need = set(studies) | {cfg["studies"][s]["merge"][side] for s in studies
                           if cfg["studies"][s]["kind"] == MERGED_KIND for side in MERGE_SOURCES}
    return [s for s in cfg["studies"] if s in need]


def kind_overrides(cfg: dict, kind: str) -> list[str]:
    """The study config's ``kind_overrides`` of a job kind: on every job of that kind (e.g. one camera width)."""
    return list(cfg.get("kind_overrides", {}).get(kind, []))


def init_name(stage: str) -> str:
    return f"init2d/{stage}"


def init_job(cfg: dict, stage: str, work: Path, extra: list[str]) -> Job:
    """A 2D stage (``spark2d`` / ``semantic2d`` / ``mono3d2d``: benchmarks/camera.py's jobs, each on its own image
    pool), the start of the study's camera encoders (``camera_init``, a study's ``init_arms``); one per study
    config, shared by its replicates as the official ImageNet checkpoints are."""
    protocol = [*camera_job_overrides(stage, work), *(cfg.get("camera_init") or {}).get("overrides", [])]
    return Job(init_name(stage), protocol, protocol + extra, work / init_name(stage), arm="init2d")


def stage_init(stage: str, work: Path) -> tuple[list[str], list[str]]:
    """(protocol, real) overrides that start an image encoder from the export of the 2D stage ``stage``."""
    name = init_name(stage)
    return (["encoder.init=stage", f"encoder.weights=<{name}>"],
            ["encoder.init=stage", f"encoder.weights={work / name / 'pretrained.pt'}"])


def camera_init(cfg: dict, kind: str, start: str, work: Path) -> tuple[list[str], list[str]]:
    """(protocol, real) overrides that start ``kind``'s image encoder from the 2D stage of ``start`` (``pretrain``
    or ``scratch``: ``camera_init``'s keys); none where the study has no ``camera_init`` or the kind no camera."""
    init = cfg.get("camera_init")
    if not init or kind not in CAMERA_KINDS:
        return [], []
    return stage_init(init[start], work)


def pretrain_name(kind: str, rep: int, pretext: str | None = None) -> str:
    return f"pretrain/{kind}_r{rep}" if pretext is None else f"pretrain/{kind}_{pretext}_r{rep}"


def pretrain_job(cfg: dict, kind: str, rep: int, work: Path, extra: list[str], pretext: str | None = None) -> Job:
    """The pre-training of ``kind`` for replicate ``rep``: rendering, or the competing objective ``pretext``."""
    r = cfg["replicates"][rep]
    name = pretrain_name(kind, rep, pretext)
    protocol = [experiment(cfg["preset"], kind), *kind_overrides(cfg, kind), f"seed={r['pretrain_seed']}",
                *world_overrides(cfg),
                f"trainer.max_steps={cfg['pretrain_steps']}", *([f"pretext={pretext}"] if pretext else [])]
    init, real = camera_init(cfg, kind, "pretrain", work)
    if pretext == "contrast":  # PPKT's frozen 2D network: the supervised 2D stand-in (as PPKT's ImageNet one)
        stage = init_name(cfg["camera_init"]["scratch"])
        init = init + [f"task.pretext.image_net.weights=<{stage}>"]
        real = real + [f"task.pretext.image_net.weights={work / stage / 'pretrained.pt'}"]
    return Job(name, protocol + init, protocol + real + extra, work / name, arm="pretrain", replicate=rep,
               steps=cfg["pretrain_steps"], seeds={"pretrain": r["pretrain_seed"]})


def finetune_name(study: str, arm: str, fraction: float, rep: int) -> str:
    return f"{study}/{arm}{fraction_tag(fraction)}_r{rep}"


def merge_name(cfg: dict, study: str, arm: str, fraction: float, rep: int) -> str:
    """The merge a merged study's ``arm`` starts from; shared by the merged studies of the same two detectors."""
    src = cfg["studies"][study]["merge"]
    return f"merge/{src['camera']}_{src['lidar']}_{arm}{fraction_tag(fraction)}_r{rep}"


def merge_job(cfg: dict, study: str, arm: str, fraction: float, rep: int, work: Path) -> Job:
    """The official fusion start of a merged study's ``arm``: the camera and the LiDAR detector of that arm, seed
    and fraction merged, camera first, the LiDAR one winning the parts both have (its projection and head):
    ``python -m unipad.artifacts.merge_exports CAM/finetuned.pt LIDAR/finetuned.pt --prefer last --out merged.pt``."""
    src = [finetune_name(cfg["studies"][study]["merge"][side], arm, fraction, rep) for side in MERGE_SOURCES]
    name = merge_name(cfg, study, arm, fraction, rep)
    protocol = ["merge_exports", *(f"<{s}>" for s in src), "--prefer", "last"]
    real = [*(str(work / s / "finetuned.pt") for s in src), "--prefer", "last", "--out", str(work / name / "merged.pt")]
    r = cfg["replicates"][rep]
    return Job(name, protocol, real, work / name, arm="merge", fraction=fraction, replicate=rep,
               seeds={"finetune": r["finetune_seed"], "subset": r["subset_seed"], "pretrain": r["pretrain_seed"]},
               merged_from=tuple(src))


def finetune_job(cfg: dict, study: str, arm: str, fraction: float, rep: int, steps: int, work: Path,
                 extra: list[str], name: str | None = None) -> Job:
    """A fine-tune of ``study`` (arm scratch / unipad / scratch_cm, a pretext arm: from that objective's
    pre-training, or an init arm: scratch with the image encoder from that arm's 2D stage) at ``fraction`` for
    replicate ``rep``: seed, subset and augmentation of the replicate, ``steps`` fine-tune steps (scratch_cm: plus
    the pre-training's). A merged study's fine-tune, in every arm, loads all of that arm's merge
    (``pretrained_parts=all``) and runs ``steps``: its scratch_cm detectors already ran the pre-trainings' steps."""
    st, r = cfg["studies"][study], cfg["replicates"][rep]
    merged = st["kind"] == MERGED_KIND
    pretrained = merged or arm == "unipad" or arm in PRETEXT_ARMS
    total = steps + (cfg["pretrain_steps"] if arm == "scratch_cm" and not merged else 0)
    aug = [f"augment_lidar={st['augment_lidar']}"] if st.get("augment_lidar") else []
    base = [experiment(cfg["preset"], st["kind"]), *kind_overrides(cfg, st["kind"]), f"seed={r['finetune_seed']}",
            *world_overrides(cfg), f"data.subset_seed={r['subset_seed']}", f"data.label_fraction={fraction:g}", *aug,
            *st.get("overrides", []), f"trainer.max_steps={total}"]
    name = name or finetune_name(study, arm, fraction, rep)
    if merged:
        pre = merge_name(cfg, study, arm, fraction, rep)
        protocol = base + [f"pretrained=<{pre}>", "pretrained_parts=all"]
        real = base + [f"pretrained={work / pre / 'merged.pt'}", "pretrained_parts=all"]
    elif pretrained:
        pre = pretrain_name(st["pretrain"], rep, arm if arm in PRETEXT_ARMS else None)
        protocol = base + [f"pretrained=<{pre}>"]
        real = base + [f"pretrained={work / pre / 'pretrained.pt'}"]
    else:  # from scratch: random, or a 2D stage for an image encoder (camera_init's scratch one, an init arm's)
        stage = st.get("init_arms", {}).get(arm)
        init, init_real = stage_init(stage, work) if stage else camera_init(cfg, st["kind"], "scratch", work)
        protocol, real = base + ["pretrained=null", *init], base + ["pretrained=null", *init_real]
        pre = init_name(stage) if stage else None
    return Job(name, protocol, real + extra, work / name, study, arm, fraction, rep, total,
               {"finetune": r["finetune_seed"], "subset": r["subset_seed"], "pretrain": r["pretrain_seed"]}, pre)


def plan(cfg: dict, studies: list[str], budgets: dict[str, dict[float, int]], work: Path,
         extra: list[str]) -> list[Job]:
    """Every job of the study: the pre-trainings its studies need (one per kind and replicate, shared by the
    studies of a kind; before them the 2D stages of ``camera_init`` when a study has an image encoder, and of its
    ``init_arms``), then per study, fraction, replicate and arm one fine-tune; last the merged studies (with the
    detector studies they merge, whose ``budgets`` must be given too): per fraction, replicate and arm the merge
    of that arm's two detectors, then the fusion fine-tune from it."""
    studies = with_sources(cfg, studies)
    merged = [s for s in studies if cfg["studies"][s]["kind"] == MERGED_KIND]
    studies = [s for s in studies if s not in merged]
    fines: list[Job] = []
    for study in studies:
        for rep in range(len(cfg["replicates"])):
            for f in study_fractions(cfg, study):
                for arm in study_arms(cfg, study):
                    fines.append(finetune_job(cfg, study, arm, f, rep, budgets[study][f], work, extra))
    merges: dict[str, Job] = {}
    for study in merged:
        for rep in range(len(cfg["replicates"])):
            for f in study_fractions(cfg, study):
                for arm in study_arms(cfg, study):
                    name = merge_name(cfg, study, arm, f, rep)
                    if name not in merges:  # two merged studies of the same detectors share their merges
                        merges[name] = merge_job(cfg, study, arm, f, rep, work)
                        fines.append(merges[name])
                    fines.append(finetune_job(cfg, study, arm, f, rep, budgets[study][f], work, extra))
    return pretrainings(cfg, studies, work, extra) + fines


def pretrainings(cfg: dict, studies: list[str], work: Path, extra: list[str]) -> list[Job]:
    """The jobs before any fine-tune of ``studies`` (merged studies excluded: they start from merges): the 2D
    stages they read (``camera_init`` where a study has an image encoder, its ``init_arms``), then one
    pre-training per kind, replicate and objective, shared by the studies of a kind. None needs the budgets."""
    pres: dict[str, Job] = {}
    init = cfg.get("camera_init") or {}
    for study in studies:  # the 2D stages the studies read, first
        st = cfg["studies"][study]
        if st["kind"] == MERGED_KIND:
            continue
        stages = [*([init["pretrain"]] if init and st["pretrain"] in CAMERA_KINDS else []),
                  *([init["scratch"]] if init and (st["kind"] in CAMERA_KINDS or "contrast" in st.get("pretext_arms", []))
                    else []),
                  *st.get("init_arms", {}).values()]
        for stage in stages:
            job = init_job(cfg, stage, work, extra)
            pres.setdefault(job.name, job)
    for study in studies:
        if cfg["studies"][study]["kind"] == MERGED_KIND:
            continue
        for rep in range(len(cfg["replicates"])):
            kind = cfg["studies"][study]["pretrain"]
            for pretext in [None, *cfg["studies"][study].get("pretext_arms", [])]:
                job = pretrain_job(cfg, kind, rep, work, extra, pretext)
                pres.setdefault(job.name, job)
    return list(pres.values())


# ----------------------------------------------------------------------------- results on disk


def results_root(cfg: dict) -> Path:
    return ROOT / cfg["results_dir"]


def result_path(cfg: dict, job: Job, test: bool = False) -> Path:
    head, _, tail = job.name.rpartition("/")
    return results_root(cfg) / head / ("test" if test else "") / f"{tail}.json"


def result_hash(cfg: dict, job: Job, test: bool = False) -> str:
    """The hash a result must carry: the job's protocol; a test score also the test world's overrides."""
    if not test:
        return job.config_hash
    return hashlib.sha256(json.dumps([job.config_hash, world_overrides(cfg, "test")]).encode()).hexdigest()[:16]


def read_result(cfg: dict, job: Job, test: bool = False) -> dict | None:
    """The job's result JSON, or None when there is none; a result made under another protocol (config hash)
    is an error: the study would mix two protocols."""
    path = result_path(cfg, job, test)
    if not path.is_file():
        return None
    res = json.loads(path.read_text())
    want = result_hash(cfg, job, test)
    if res.get("config_hash") != want:
        raise SystemExit(f"error: {path}: made with config hash {res.get('config_hash')}, this study's job "
                         f"{job.name} has {want} (the study config changed): delete the file or name a new study")
    return res


def export_file(job: Job) -> Path:
    """The file of ``job``'s run folder that later jobs read: a merge's ``merged.pt``, a pre-training's or 2D stage's
    ``pretrained.pt``, a fine-tune's ``finetuned.pt``."""
    name = {"merge": "merged.pt", "pretrain": "pretrained.pt", "init2d": "pretrained.pt"}.get(job.arm, "finetuned.pt")
    return job.run_dir / name


def write_result(cfg: dict, job: Job, metrics: dict, wall: float | None, parallel: int | None = None,
                 inputs: dict[str, Job] | None = None, earlier: dict | None = None) -> dict:
    """``parallel``: how many jobs shared the machine while this one ran (its wall time depends on it; None: not
    known, a job that finished in an earlier invocation). ``wall_s`` is the last invocation's, ``train_s`` the
    run's training time over all its invocations (``metrics.json``; None for a merge). ``export_digest``: the
    digest of the job's weights (``weights_digest``); ``input_digests``: of each export it read (``inputs``: the
    jobs it reads, by name). ``earlier``: the result this one replaces (a job run again after its run folder was
    lost): when its weights differ, its digests are kept in ``earlier_export_digests``."""
    from unipad.artifacts.checkpoint import write_json
    from unipad.artifacts.export import weights_digest
    from unipad.artifacts.run_folder import read_metrics

    def digest(j: Job) -> str | None:
        return weights_digest(export_file(j)) if export_file(j).is_file() else None

    train_s = (read_metrics(job.run_dir / "metrics.json") or {}).get("train_s")
    res = {"job": job.name, "study": job.study, "arm": job.arm, "fraction": job.fraction, "replicate": job.replicate,
           "seeds": job.seeds, "steps": job.steps, "config_hash": job.config_hash, "overrides": job.protocol,
           "wall_s": wall, "train_s": train_s, "jobs_in_parallel": parallel,
           "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
           "metrics": {k: float(v) for k, v in metrics.items() if isinstance(v, (int, float))},
           "export_digest": digest(job),
           "input_digests": {n: digest(j) for n, j in sorted((inputs or {}).items())}}
    if earlier is not None:
        kept = [*earlier.get("earlier_export_digests", []), earlier.get("export_digest")]
        kept = [d for d in kept if d is not None and d != res["export_digest"]]
        if kept:
            res["earlier_export_digests"] = sorted(set(kept), key=kept.index)
    write_json(result_path(cfg, job), res)
    return res


def run_merge(job: Job, log) -> tuple[dict, float]:
    """A merge job: ``unipad.artifacts.merge_exports`` on its two detectors' exports (``job.overrides`` is its
    argv); ({}, wall seconds). Seconds: it only copies tensors, so an interrupted one is simply redone."""
    from unipad.artifacts import merge_exports

    missing = [p for p in job.overrides[:len(job.merged_from)] if not Path(p).is_file()]
    if missing:
        raise SystemExit(f"error: merge {job.name}: {missing[0]} not found (detector jobs {list(job.merged_from)} "
                         "must have finished with their export)")
    job.run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if merge_exports.main(job.overrides) != 0:
        raise SystemExit(f"error: merge {job.name} failed: python -m unipad.artifacts.merge_exports "
                         + " ".join(job.overrides))
    log(f"  done {job.name}")
    return {}, time.perf_counter() - t0


def job_inputs(job: Job) -> list[str]:
    """The jobs whose outputs ``job`` reads: the ``<name>`` placeholders of its protocol (a pre-training's or a
    merge's export, a 2D stage's, the detectors a merge reads)."""
    return [tok[1:-1] for o in job.protocol for tok in [o.partition("=")[2] or o] if tok.startswith("<")
            and tok.endswith(">")]


def run_jobs(cfg: dict, jobs: list[Job], log, parallel: int = 1, readers: list[Job] = (), score: bool = False,
             threads: int | None = None) -> dict[str, dict]:
    """Runs the unfinished jobs, at most ``parallel`` at once, each after the jobs it reads (in plan order:
    pre-trainings first), and writes each one's result JSON as it finishes; returns every job's result. An
    interrupted job resumes from its last checkpoint (v1's ``run_job``); a run folder that finished without
    publishing its result is published, not rerun. A finished job whose export is gone (its run folder was lost)
    runs again when a job still to run, or one of ``readers`` (jobs of a later call), reads it. ``score``: each
    fine-tune of a study is also scored on the test scenes once it finishes (``test_scoring: on_finish``; one not
    yet scored counts as unfinished), ``threads`` per scoring."""
    by_name = {j.name: j for j in jobs}
    out = {j.name: read_result(cfg, j) for j in jobs}

    def scored(j: Job) -> bool:
        return not score or j.study is None or read_result(cfg, j, test=True) is not None

    todo = {j.name: j for j in jobs if out[j.name] is None or not scored(j)}
    wanted = [*todo.values(), *readers]
    while wanted:  # the finished inputs whose exports are gone, and theirs in turn
        for name in job_inputs(wanted.pop()):
            inp = by_name.get(name)
            if inp is not None and name not in todo and not export_file(inp).is_file():
                log(f"{name} finished earlier but its export {export_file(inp)} is gone: running it again")
                todo[name] = inp
                wanted.append(inp)
    todo = {j.name: j for j in jobs if j.name in todo}  # plan order: a re-run input before the jobs that read it
    count = [len(jobs) - len(todo)]

    def train(job: Job) -> dict:
        inputs, before = {n: by_name[n] for n in job_inputs(job) if n in by_name}, out[job.name]
        if job.arm == "merge":
            res = write_result(cfg, job, *run_merge(job, log), parallel, inputs, before)
        elif (prev := previous_result(job.run_dir)) is None:
            res = write_result(cfg, job, *run_job(job.name, job.overrides, job.run_dir, log), parallel, inputs, before)
        else:  # finished earlier: its wall time was recorded then (or is None)
            res = write_result(cfg, job, *prev, inputs=inputs, earlier=before)
        if before is not None and before.get("export_digest") not in (None, res["export_digest"]):
            log(f"warning: {job.name} ran again and gave other weights than before (digest "
                f"{before['export_digest'][:12]} -> {res['export_digest'][:12]}): the report names the jobs that "
                "read the earlier version")
        return res

    def run(name: str) -> dict:
        job = todo[name]
        res = out[name]
        if res is None or not export_file(job).is_file():  # never finished, or finished but its weights are gone
            res = train(job)
        if score and job.study is not None:  # scored now, or again when it ran again with other weights
            t = read_result(cfg, job, test=True)
            if t is None or t.get("export_digest") != res["export_digest"]:
                score_test_job(cfg, job, cfg["studies"][job.study]["kind"], threads, log)
        return res

    def started(name: str) -> None:
        count[0] += 1
        if previous_result(todo[name].run_dir) is None and todo[name].arm != "merge":
            log(f"[{count[0]}/{len(jobs)}] start {name}")

    out.update(run_in_order(todo, lambda n: job_inputs(todo[n]), run, parallel, on_start=started))
    return out


# ----------------------------------------------------------------------------- budget selection


def budgets_file(cfg: dict, study: str) -> Path:
    return results_root(cfg) / study / "budgets.json"


def select_budget(curve: dict[int, float], start: int, maximum: int, tolerance: float) -> tuple[int | None, bool]:
    """(budget, converged) from a {steps: metric} curve at start, 2 start, ...: the smallest B whose doubling
    moves the metric < tolerance (relative); (None, False) while the curve needs a longer budget run; the largest
    budget run, not converged, once doubling would pass ``maximum``."""
    b = start
    while 2 * b <= maximum:
        if b not in curve or 2 * b not in curve:
            return None, False
        if stats.relative_change(curve[b], curve[2 * b]) < tolerance:
            return b, True
        b *= 2
    return b, False


def select_budgets(cfg: dict, studies: list[str], work: Path, extra: list[str], log, parallel: int = 1) -> dict:
    """Runs the scratch arm of replicate 0 at growing budgets on the validation scenes until
    :func:`select_budget` decides, per study and fraction; writes ``<results>/<study>/budgets.json``. Each (study,
    fraction) is a chain of budget runs, one after another (B, 2 B, then 4 B while undecided); ``parallel`` chains
    run at once, and with ``parallel`` > 1 the studies' pre-trainings (which need no budget) run after the chains
    in the same slots, so no core idles while the last chain runs. The 2D stages the runs read run first; a merged
    study's chains come after the studies it merges (its start is their scratch detectors at their budgets)."""
    from unipad.artifacts.checkpoint import write_json

    s = cfg["budget_search"]
    tolerance = float(s["tolerance"])

    def budget_job(study: str, f: float, steps: int) -> Job:
        return finetune_job(cfg, study, "scratch", f, 0, steps, work, extra,
                            name=f"{study}/budget{fraction_tag(f)}_b{steps}")

    def chain(study: str, f: float) -> tuple[dict[int, float], int, bool]:
        val_key = METRICS[cfg["studies"][study]["primary"]["metric"]][0]
        curve: dict[int, float] = {}
        b = s["start"]
        while True:
            for steps in (b, 2 * b):
                if steps not in curve:
                    job = budget_job(study, f, steps)
                    got = run_jobs(cfg, [job], log, parallel)[job.name]["metrics"]
                    if val_key not in got:
                        raise SystemExit(f"error: budget run {job.name}: no {val_key} in its metrics "
                                         f"({sorted(got)[:6]}...): it must validate at its last step")
                    curve[steps] = got[val_key]
            budget, converged = select_budget(curve, s["start"], s["max"], tolerance)
            if budget is not None:
                log(f"{study} {100 * f:g} % labels: budget {budget} ({'converged' if converged else 'NOT converged'})")
                return curve, budget, converged
            b *= 2

    chosen = {}
    plain = [st for st in studies if cfg["studies"][st]["kind"] != MERGED_KIND]
    merged = [st for st in studies if st not in plain]
    fillers = {j.name: j for j in pretrainings(cfg, plain, work, extra) if j.arm == "pretrain"} if parallel > 1 else {}
    for group in [plain] + [[m] for m in merged]:
        keys = [(study, f) for study in group for f in study_fractions(cfg, study)]
        starts = [j for m in group if m in merged for f in study_fractions(cfg, m) for j in merge_start(cfg, m, f, work, extra)]
        probes = [budget_job(study, f, s["start"]) for study, f in keys]
        run_jobs(cfg, starts + stages_read(cfg, probes + list(fillers.values()), work, extra), log, parallel,
                 readers=probes + list(fillers.values()))
        tasks = [*keys, *fillers]  # the chains first, then the fillers
        def task(t, keys=keys, fillers=fillers):  # this group's chains and fillers (run before the loop goes on)
            return chain(*t) if t in keys else run_jobs(cfg, [fillers[t]], log, parallel)

        done = run_in_order(tasks, lambda t: [], task, parallel)
        fillers = {}
        for study in group:
            val_key = METRICS[cfg["studies"][study]["primary"]["metric"]][0]
            table = {}
            for f in study_fractions(cfg, study):
                curve, budget, converged = done[study, f]
                table[f"{f:g}"] = {"metric": val_key, "curve": [[k, curve[k]] for k in sorted(curve)],
                                   "selected": budget, "converged": converged, "tolerance": s["tolerance"]}
            write_json(budgets_file(cfg, study), table)
            chosen[study] = table
    return chosen


def merge_start(cfg: dict, study: str, fraction: float, work: Path, extra: list[str]) -> list[Job]:
    """The jobs a merged study's budget runs at ``fraction`` start from: the scratch arm of replicate 0 of both
    detector studies at their budgets (and the 2D stages they read), then their merge; the study's own jobs."""
    sources = [cfg["studies"][study]["merge"][side] for side in MERGE_SOURCES]
    steps, _ = budgets_of(cfg, sources)  # the detector studies' budgets are chosen first (config order)
    want = {finetune_name(src, "scratch", fraction, 0) for src in sources}
    jobs = [j for j in plan(cfg, sources, steps, work, extra) if j.name in want]
    return stages_read(cfg, jobs, work, extra) + jobs + [merge_job(cfg, study, "scratch", fraction, 0, work)]


def stages_read(cfg: dict, jobs: list[Job], work: Path, extra: list[str]) -> list[Job]:
    """The 2D stages that ``jobs`` read (``encoder.weights=<init2d/...>``), to run before them."""
    return [init_job(cfg, s, work, extra) for s in STAGES_2D
            if any(f"=<{init_name(s)}>" in o for j in jobs for o in j.protocol)]


def budgets_of(cfg: dict, studies: list[str], missing_ok: bool = False
               ) -> tuple[dict[str, dict[float, int] | None], dict[str, dict | None]]:
    """Fine-tune steps per study and fraction, and per study the budget selection's record (None where the config
    declares the budgets). ``budgets: select`` needs ``--select-budgets`` to have run (``missing_ok``: a study
    without its budgets.json gets None steps, for ``--list``)."""
    steps, records = {}, {}
    for study in studies:
        if cfg["budgets"] != "select":
            steps[study] = {float(k): int(v) for k, v in cfg["budgets"].items()}
            records[study] = None
            continue
        path = budgets_file(cfg, study)
        if not path.is_file() and missing_ok:
            steps[study], records[study] = None, None
            continue
        if not path.is_file():
            raise SystemExit(f"error: {path}: no budgets for study {study} (budgets: select): run --select-budgets "
                             "first")
        rec = json.loads(path.read_text())
        missing = [f for f in study_fractions(cfg, study) if f"{f:g}" not in rec]
        if missing:
            raise SystemExit(f"error: {path}: no budget for fractions {missing}: run --select-budgets again")
        steps[study] = {f: int(rec[f"{f:g}"]["selected"]) for f in study_fractions(cfg, study)}
        records[study] = rec
    return steps, records


# ----------------------------------------------------------------------------- test scenes, per scene


def score_test_job(cfg: dict, job: Job, kind: str, threads: int | None, log) -> dict:
    """``eval.py`` of the job's fine-tune on the test world, then its per-scene scores; the test result JSON."""
    from unipad.artifacts.checkpoint import write_json

    out = job.run_dir / f"test_eval_{result_hash(cfg, job, test=True)}"  # another test world: another folder
    cmd = [sys.executable, "eval.py", f"ckpt={job.run_dir / 'finetuned.pt'}", f"out={out}",
           *world_overrides(cfg, "test"), *([f"threads={threads}"] if threads else [])]
    t0 = time.perf_counter()
    if not (out / "metrics.json").is_file():
        run = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True)
        (out.parent / f"{out.name}.log").write_text(run.stdout + run.stderr)
        if run.returncode != 0:
            raise SystemExit(f"error: test scoring of {job.name} failed (exit {run.returncode}); log: "
                             f"{out.parent / out.name}.log\n" + (run.stderr.strip().splitlines() or [""])[-1])
    from unipad.artifacts.export import weights_digest

    eval_set, scenes = score_eval_folder(out, "seg" if kind == "seg" else "detection")
    pooled = json.loads((out / "metrics.json").read_text())["metrics"]
    res = {"job": job.name, "replicate": job.replicate, "config_hash": result_hash(cfg, job, test=True),
           "test_world": cfg["world"]["test"], "eval_set": eval_set, "export_digest": weights_digest(export_file(job)),
           "pooled": pooled, "per_scene": scenes, "wall_s": time.perf_counter() - t0}
    write_json(result_path(cfg, job, test=True), res)
    log(f"  test {job.name}: {len(scenes)} scenes")
    return res


def score_test(cfg: dict, jobs: list[Job], threads: int | None, log, parallel: int = 1) -> None:
    """Scores every fine-tune on the test scenes (``parallel`` at once); refuses while any job of the study is
    unfinished."""
    missing = [j.name for j in jobs if read_result(cfg, j) is None]
    if missing:
        raise SystemExit(f"error: --score-test: {len(missing)} of {len(jobs)} jobs of the study are not finished "
                         f"(e.g. {', '.join(missing[:3])}): the test scenes are scored only by the finished study")
    todo = {j.name: j for j in jobs if j.study is not None and read_result(cfg, j, test=True) is None}
    gone = [n for n, j in todo.items() if not export_file(j).is_file()]
    if gone:
        raise SystemExit(f"error: --score-test: the exports of {len(gone)} finished fine-tunes are gone (e.g. "
                         f"{export_file(todo[gone[0]])}: a lost run folder); set test_scoring: on_finish in "
                         f"{cfg['path']} and run the study again: it trains those again and scores each as it finishes")
    run_in_order(todo, lambda n: [], lambda n: score_test_job(cfg, todo[n], cfg["studies"][todo[n].study]["kind"],
                                                             threads, log), parallel)


# ----------------------------------------------------------------------------- report


def scene_table(results: dict[int, dict], metric: str, scenes: list[str] | None = None) -> list[list[float]]:
    """[R, S] scores of one arm's test results ({replicate: result}, rows in replicate order) over ``scenes``
    (default: the scenes every replicate has)."""
    if scenes is None:
        scenes = sorted(set.intersection(*(set(r["per_scene"]) for r in results.values())))
    return [[results[k]["per_scene"][s][metric] for s in scenes] for k in sorted(results)]


def study_summary(cfg: dict, study: str, jobs: list[Job], record: dict | None) -> tuple[dict, list[str]]:
    """One study's summary.json entry and its markdown table lines, from whatever results exist."""
    st = cfg["studies"][study]
    prim_metric, prim_f = st["primary"]["metric"], float(st["primary"]["fraction"])
    n_reps = len(cfg["replicates"])
    boot = cfg["bootstrap"]
    val: dict[tuple, list] = {}
    test: dict[tuple, dict[int, dict]] = {}  # (arm, fraction) -> {replicate: test result}
    own = [j for j in jobs if j.study == study]
    for job in own:
        res = read_result(cfg, job)
        if res is not None:
            val.setdefault((job.arm, job.fraction), []).append(res)
            t = read_result(cfg, job, test=True)
            if t is not None:
                test.setdefault((job.arm, job.fraction), {})[job.replicate] = t
    finished = sum(len(v) for v in val.values())
    # the test scenes are read only by a finished study (with test_scoring: on_finish they are scored earlier)
    complete = {k: v for k, v in test.items() if len(v) == n_reps} if finished == len(own) else {}
    mixed = version_mismatches(cfg, own, jobs)
    metrics = [prim_metric] + [m for m in st.get("secondary", []) if m in METRICS]
    endpoint = f"{prim_metric} at {100 * prim_f:g} % labels (unipad - scratch, test scenes)"
    start = (f"from the merged {st['merge']['camera']} + {st['merge']['lidar']} detectors" if "merge" in st
             else f"pre-training {st['pretrain']}")
    lines = [f"### {study}: {st['kind']}, {start}, primary endpoint {endpoint}", "",
             "validation scenes (development), mean ± std over replicates:", "",
             "| labels | arm | steps | " + " | ".join(metrics) + " | replicates |", "|---|---|---|" + "---|" * len(metrics) + "---|"]
    arms_here, fractions = study_arms(cfg, study), study_fractions(cfg, study)
    for f in fractions:
        for arm in arms_here:
            rs = val.get((arm, f), [])
            if not rs:
                continue
            cells = []
            for m in metrics:
                v = [r["metrics"][METRICS[m][0]] for r in rs if METRICS[m][0] in r["metrics"]]
                cells.append(f"{sum(v) / len(v):.4f} ± {(stats.as_table(v).std(ddof=1) if len(v) > 1 else 0):.4f}"
                             if v else "-")
            lines.append(f"| {100 * f:g} % | {arm} | {rs[0]['steps']} | " + " | ".join(cells) + f" | {len(rs)}/{n_reps} |")

    def compared(control: str, treated: str, f: float, metric: str) -> dict | None:
        if (control, f) not in complete or (treated, f) not in complete:
            return None
        arms = {arm: complete[(arm, f)] for arm in (control, treated)}
        scenes = sorted(set.intersection(*(set(r["per_scene"]) for rs in arms.values() for r in rs.values())))
        c, t = (scene_table(arms[a], metric, scenes) for a in (control, treated))
        row = stats.compare(c, t, METRICS.get(metric, ("", True))[1], boot["n"], boot["seed"])
        pooled_key = METRICS[metric][0] if metric in METRICS else None
        if pooled_key and all(pooled_key in r["pooled"] for rs in arms.values() for r in rs.values()):
            row["pooled_mean_diff"] = float(sum(arms[treated][k]["pooled"][pooled_key]
                                                - arms[control][k]["pooled"][pooled_key] for k in arms[control]) / n_reps)
        row.update({"control": control, "treated": treated, "fraction": f, "metric": metric})
        return row

    primary = compared("scratch", "unipad", prim_f, prim_metric)
    status = ("test scenes not scored" if finished == len(own) else
              f"test scenes sealed until the study is finished ({finished} of {len(own)} fine-tunes)")
    summary = {"primary": {"endpoint": endpoint, "metric": prim_metric, "fraction": prim_f,
                           "mean_diff": None, "ci95": None, "n_replicates": 0, "status": status},
               "version_mismatches": mixed}
    if primary is not None:
        primary["relative_gain"] = primary["mean_diff"] / primary["control_mean"] if primary["control_mean"] else None
        summary["primary"].update(primary, status="scored")
    summary["scratch_converged"] = (None if record is None else
                                    {k: v["converged"] for k, v in record.items()})
    # secondary rows: other fractions and metrics, per-class AP at the primary fraction, the compute-matched arm
    wanted = [("scratch", "unipad", f, m) for f in fractions for m in metrics if (f, m) != (prim_f, prim_metric)]
    if "scratch_cm" in cfg["arms"]:
        wanted += [("scratch_cm", "unipad", f, prim_metric) for f in fractions]
    for arm in compared_arms(st):  # does the objective / init help, and does rendering beat it (Tables 3-4)
        wanted += [("scratch", arm, f, prim_metric) for f in fractions]
        wanted += [(arm, "unipad", f, prim_metric) for f in fractions]
    if "per_class_AP" in st.get("secondary", []) and ("unipad", prim_f) in complete:
        first = next(iter(complete[("unipad", prim_f)].values()))
        classes = sorted(k for k in next(iter(first["per_scene"].values())) if k.startswith("AP_"))
        wanted += [("scratch", "unipad", prim_f, c) for c in classes]
    secondary = [row for w in wanted if (row := compared(*w)) is not None]
    if secondary:
        adj, rej = stats.holm([r["p"] for r in secondary], float(cfg.get("alpha", 0.05)))
        for r, a, j in zip(secondary, adj, rej):
            r.update(p_holm=a, significant_holm=j)
    summary["secondary"] = secondary
    summary["label_efficiency"] = {
        arm: {f"{f:g}": stats.arm_interval(scene_table(complete[(arm, f)], prim_metric), boot["n"], boot["seed"])
              for f in fractions if (arm, f) in complete} for arm in arms_here}
    lines += [f"warning: {m}" for m in mixed]
    lines += ["", "test scenes: paired differences, 95 % two-level bootstrap intervals (replicates x scenes)"
              + ("" if complete else f": {status}"), ""]
    rows = [r for r in [primary, *secondary] if r is not None]
    if rows:
        lines += ["| row | labels | metric | control | treated | mean diff | 95 % CI | p | Holm p | replicates favouring |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            holm = "primary" if r is primary else f"{r['p_holm']:.3f}"
            lines.append(f"| {'**primary**' if r is primary else 'secondary'} | {100 * r['fraction']:g} % | {r['metric']} | "
                         f"{r['control']} {r['control_mean']:.4f} | {r['treated']} {r['treated_mean']:.4f} | "
                         f"{r['mean_diff']:+.4f} | [{r['ci95'][0]:+.4f}, {r['ci95'][1]:+.4f}] | {r['p']:.3f} | {holm} | "
                         f"{r['replicates_favouring']}/{r['n_replicates']} |")
    summary["arms"], more = arm_table(cfg, study, metrics, complete, compared)
    lines += more
    if record is not None:
        lines += ["", "budget selection (scratch, replicate 0, validation scenes): steps -> metric", ""]
        lines += [f"- {100 * float(k):g} % labels: " + ", ".join(f"{b}: {m:.4f}" for b, m in v["curve"])
                  + f" -> {v['selected']} ({'converged' if v['converged'] else 'not converged'})" for k, v in record.items()]
    return summary, lines


def version_mismatches(cfg: dict, own: list[Job], jobs: list[Job]) -> list[str]:
    """The fine-tunes of ``own`` whose results mix versions of weights: one that read an export whose job has since
    run again with other weights (a lost run folder), or whose test score is of other weights than its result."""
    by_name = {j.name: j for j in jobs}
    found = []
    for job in own:
        res = read_result(cfg, job)
        if res is None:
            continue
        for name, read in (res.get("input_digests") or {}).items():
            now = read_result(cfg, by_name[name]) if name in by_name else None
            if read and now and now.get("export_digest") not in (None, read):
                found.append(f"{job.name} read {name} at weights {read[:12]}, which has since run again "
                             f"({now['export_digest'][:12]})")
        t = read_result(cfg, job, test=True)
        if t and t.get("export_digest") and res.get("export_digest") not in (None, t["export_digest"]):
            found.append(f"{job.name}: its test score is of weights {t['export_digest'][:12]}, its result of "
                         f"{res['export_digest'][:12]} (it ran again after it was scored)")
    return found


def arm_table(cfg: dict, study: str, metrics: list[str], complete: dict, compared) -> tuple[dict, list[str]]:
    """Per fraction and arm on the test scenes: each metric's mean with its 95 % two-level bootstrap interval and
    the arm's paired difference to scratch and to unipad (arm minus control, descriptive: the tested rows are
    above), beside the paper's row of that arm where the study has ``paper`` (for direction only). Every fraction
    with a scored arm has its rows; the primary fraction has them before anything is scored (the paper's numbers
    beside empty cells). Returns (summary.json's ``arms``: {fraction: {arm: ...}}, markdown lines)."""
    st, boot = cfg["studies"][study], cfg["bootstrap"]
    paper, prim_f = st.get("paper"), float(st["primary"]["fraction"])

    def ci(v: dict, key: str, signed: bool) -> str:
        sign = "+" if signed else ""
        return f"{v[key]:{sign}.4f} [{v['ci95'][0]:{sign}.4f}, {v['ci95'][1]:{sign}.4f}]"

    controls = [c for c in ("scratch", "unipad") if c in study_arms(cfg, study)]
    head = [f"{m} (95 % CI)" for m in metrics] + [f"{m} − {c}" for m in metrics for c in controls]
    lines = ["", "test scenes, per arm: mean and 95 % interval; paired difference arm − control (descriptive)", ""]
    if paper:
        lines[1] += f"; paper: {paper['table']}, for direction only (its sizes and settings are not these)"
        head.append("paper: row, " + " / ".join(metrics))
    lines += ["| labels | arm | " + " | ".join(head) + " |", "|---|---|" + "---|" * len(head)]
    out: dict = {}
    for f in study_fractions(cfg, study):
        if f != prim_f and not any((arm, f) in complete for arm in study_arms(cfg, study)):
            continue
        for arm in study_arms(cfg, study):
            row: dict = {}
            if (arm, f) in complete:
                row = {m: stats.arm_interval(scene_table(complete[(arm, f)], m), boot["n"], boot["seed"])
                       for m in metrics}
                for c in controls:
                    got = {m: compared(c, arm, f, m) for m in metrics} if c != arm else {}
                    row[f"vs_{c}"] = {m: {"mean_diff": r["mean_diff"], "ci95": r["ci95"]} for m, r in got.items()
                                      if r is not None}
                out.setdefault(f"{f:g}", {})[arm] = row
            cells = [ci(row[m], "mean", False) if m in row else "–" for m in metrics]
            cells += [ci(row[f"vs_{c}"][m], "mean_diff", True) if m in row.get(f"vs_{c}", {}) else "–"
                      for m in metrics for c in controls]
            if paper:
                r = paper["rows"].get(arm)
                cells.append(f"{r['row']}: " + " / ".join(f"{r[m]:.1f}" if m in r else "–" for m in metrics) if r else "–")
            lines.append(f"| {100 * f:g} % | {arm} | " + " | ".join(cells) + " |")
    lines += [""] if (paper or {}).get("without_arm") else []
    for r in (paper or {}).get("without_arm", []):
        lines.append(f"- paper row without an arm here: {r['row']}: "
                     + " / ".join(f"{r[m]:.1f}" if m in r else "–" for m in metrics) + f" ({r['note']})")
    return out, lines


def plot_label_efficiency(summary: dict, path: Path) -> None:
    """One panel per study: label fraction (log x) against the primary metric, each arm's mean over replicates
    and test scenes with its 95 % two-level bootstrap interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    studies = [s for s, v in summary.items() if any(v["label_efficiency"].values())]
    if not studies:
        return
    fig, axes = plt.subplots(1, len(studies), figsize=(3.8 * len(studies), 3.2), squeeze=False)
    colours = {"scratch": "#999999", "unipad": "#4C72B0", "scratch_cm": "#DD8452"}
    for ax, study in zip(axes[0], studies):
        ticks = set()
        for i, (arm, pts) in enumerate(summary[study]["label_efficiency"].items()):
            if not pts:
                continue
            x = [100 * float(f) for f in pts]
            ticks.update(x)
            y = [p["mean"] for p in pts.values()]
            err = [[m - p["ci95"][0] for m, p in zip(y, pts.values())], [p["ci95"][1] - m for m, p in zip(y, pts.values())]]
            shift = 1.04 ** (i - 1)  # arms side by side, so their intervals do not hide each other
            ax.errorbar([v * shift for v in x], y, yerr=err, marker="o", capsize=3, color=colours.get(arm), label=arm)
        ax.set_xscale("log")
        ax.set_xticks(sorted(ticks), [f"{v:g}" for v in sorted(ticks)])
        ax.minorticks_off()
        ax.set_xlabel("labelled frames (%)")
        ax.set_title(f"{study}\n{summary[study]['primary']['metric']} (test scenes, 95 % CI)", fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def report(cfg: dict, studies: list[str], jobs: list[Job], records: dict[str, dict | None]) -> dict:
    """Collates the results into ``summary.json``, ``report.md`` and ``label_efficiency.png`` under results_dir;
    returns the summary. Studies of an earlier report that are not selected now are kept."""
    from unipad.artifacts.checkpoint import write_json

    root = results_root(cfg)
    path = root / "summary.json"
    summary = json.loads(path.read_text()) if path.is_file() else {}
    lines = [f"# gain study v2: {cfg['name']} ({Path(cfg['path']).relative_to(ROOT) if Path(cfg['path']).is_relative_to(ROOT) else cfg['path']})", ""]
    for study in studies:
        summary[study], more = study_summary(cfg, study, jobs, records[study])
        lines += more + [""]
    write_json(path, summary)
    (root / "report.md").write_text("\n".join(lines))
    plot_label_efficiency({s: summary[s] for s in studies}, root / "label_efficiency.png")
    print("\n".join(lines))
    return summary


# ----------------------------------------------------------------------------- command line


def plan_listing(cfg: dict, studies: list[str], work: Path) -> list[str]:
    """``--list``: one line per job (name, steps, finished or not), then the job counts. Before
    ``--select-budgets`` a study of ``budgets: select`` lists its fine-tunes as ``budget not selected``
    (the count is the same; the budget runs come on top, 2 to log2(max / start) + 1 per study and fraction)."""
    budgets, _ = budgets_of(cfg, with_sources(cfg, studies), missing_ok=True)
    unselected = {s for s, b in budgets.items() if b is None}
    jobs = plan(cfg, studies, {s: b or dict.fromkeys(cfg["fractions"], 0) for s, b in budgets.items()}, work, [])
    lines, counts = [], {}
    for j in jobs:
        if j.study in unselected:
            lines.append(f"{j.name}\tbudget not selected\tto run")
        else:
            steps = "its recipe's steps" if j.arm == "init2d" else f"{j.steps} steps"
            state = "finished" if read_result(cfg, j) else "to run"
            if state == "finished" and j.study is not None and cfg.get("test_scoring") == "on_finish":
                state += ", test scored" if read_result(cfg, j, test=True) else ", test not scored yet"
            lines.append(f"{j.name}\t{steps}\t{state}")
        what = {"init2d": "2D stages", "pretrain": "pre-trainings", "merge": "merges"}.get(j.arm, "fine-tunes")
        counts[what] = counts.get(what, 0) + 1
    lines.append(f"# {len(jobs)} jobs: " + ", ".join(f"{n} {k}" for k, n in counts.items()))
    if unselected:
        s = cfg["budget_search"]
        most = (s["max"] // s["start"]).bit_length()  # runs at start, 2 start, ... up to max
        lines.append(f"# budgets not selected yet for {sorted(unselected)}: --select-budgets adds 2 to {most} "
                     f"scratch runs per study and fraction "
                     f"({sum(len(study_fractions(cfg, st)) for st in unselected)} of them)")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", default="default", help="benchmarks/studies/gain_v2_<name>.yaml, or a path to a study config")
    p.add_argument("--only", nargs="+", default=None, help="studies of the config to run (default: all)")
    p.add_argument("--threads", type=int, default=None, help="torch threads per job (threads=N)")
    p.add_argument("--parallel", type=int, default=1, help="jobs at once, each after the jobs it reads (the 2-core "
                   "machine: --parallel 2; each job one thread unless --threads says); results record jobs_in_parallel")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--select-budgets", action="store_true", help="choose the fine-tune budgets on validation")
    mode.add_argument("--score-test", action="store_true", help="score the finished study on the test scenes")
    mode.add_argument("--report", action="store_true", help="collate the results there are; run nothing")
    mode.add_argument("--list", action="store_true", help="print the plan (job, steps, finished or not); run nothing")
    args = p.parse_args(argv)
    try:
        cfg = load_study(args.study)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    studies = args.only or list(cfg["studies"])
    unknown = [s for s in studies if s not in cfg["studies"]]
    if unknown:
        raise SystemExit(f"error: --only {unknown}: not studies of {cfg['path']} ({', '.join(cfg['studies'])})")
    studies = [s for s in cfg["studies"] if s in studies]  # config order: a merged study after its detectors
    work = ROOT / cfg["work_dir"]
    threads = args.threads or (1 if args.parallel > 1 else None)  # jobs side by side: one thread each unless told
    extra = [f"threads={threads}"] if threads else []

    def log(msg: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

    if args.select_budgets:
        if cfg["budgets"] != "select":
            raise SystemExit(f"error: {cfg['path']}: budgets are declared ({cfg['budgets']}); --select-budgets runs "
                             "only for budgets: select")
        select_budgets(cfg, studies, work, extra, log, args.parallel)
        return 0
    if args.list:
        print("\n".join(plan_listing(cfg, studies, work)))
        return 0
    budgets, records = budgets_of(cfg, with_sources(cfg, studies))  # a merged study needs its detectors' jobs
    jobs = plan(cfg, studies, budgets, work, extra)
    if args.score_test:
        score_test(cfg, jobs, threads, log, args.parallel)
    elif not args.report:
        run_jobs(cfg, jobs, log, args.parallel, score=cfg.get("test_scoring") == "on_finish", threads=threads)
    report(cfg, studies, jobs, records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
