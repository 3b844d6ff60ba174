"""Start-of-run validation of the composed config: one-line errors that name the key."""
from __future__ import annotations

import difflib
import itertools
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf


def _fail(msg: str) -> None:
    raise ValueError(msg)


def _check_machine(cfg: DictConfig) -> None:
    """``threads`` within what the machine can use, a GPU accelerator only where torch sees one, and a word when
    there are more CPU DDP ranks than cores."""
    import os

    threads, cores = cfg.get("threads"), os.cpu_count() or 1
    if isinstance(threads, int) and threads > 4 * cores:  # (not a positive integer: _check_int names it)
        _fail(f"threads={threads}: expected 1..{4 * cores} intra-op threads (this machine has {cores} cores)")
    import torch  # run.train has it loaded already; train.py's pre-Hydra checks never come here

    accelerator = str((cfg.get("trainer") or {}).get("accelerator", "auto")).lower()
    if accelerator in ("gpu", "cuda"):
        if not torch.cuda.is_available():
            _fail(f"trainer.accelerator={accelerator}: torch sees no CUDA device here "
                  f"(torch {torch.__version__}, CUDA build: {torch.version.cuda or 'no'}); use trainer.accelerator=auto "
                  "or cpu, or install a CUDA build of torch (README: GPUs and clusters)")
    devices = (cfg.get("trainer") or {}).get("devices", "auto")
    on_cpu = accelerator == "cpu" or (accelerator == "auto" and not torch.cuda.is_available())
    if on_cpu and isinstance(devices, int) and devices > cores:  # DDP ranks as CPU processes: it runs, slowly
        import logging

        logging.getLogger("unipad").warning(
            "trainer.devices=%d: %d DDP ranks as CPU processes on a machine with %d cores share them; each step "
            "will be slower than with trainer.devices=%d (and threads=1 each)", devices, devices, cores, cores)


def check_config(cfg: DictConfig) -> None:
    """Check values whose failure would otherwise surface deep inside a run.

    Raises:
        ValueError: naming the offending key, its value and what was expected.
    """
    from unipad.geometry import VolumeGrid  # here: check_recipe_overrides runs before torch is needed

    missing = sorted(k for k in OmegaConf.missing_keys(cfg) if not k.startswith("hydra."))
    if missing:
        _fail(f"{missing[0]}: a value is required (the config has '???'); set {missing[0]}=..."
              + (f" (also missing: {', '.join(missing[1:4])})" if len(missing) > 1 else ""))
    _check_numbers("grid.pc_range", cfg.grid.pc_range, 6, positive=False)
    _check_numbers("grid.voxel_size", cfg.grid.voxel_size, 3, positive=True)
    try:
        grid = VolumeGrid(cfg.grid.pc_range, cfg.grid.voxel_size)
    except ValueError as e:
        _fail(f"grid.{e}")
    for name in ("encoder", "lidar_encoder"):  # lidar_encoder: the LiDAR backbone of modality=fusion
        enc = cfg.get(name) or {}
        if "input_stride" in enc:
            _check_input_stride(name, enc, grid)
    for name in ("mask", "lidar_mask"):
        mask = cfg.get(name)
        if mask is not None and "ratio" in mask and not 0.0 < _number(mask.ratio) < 1.0:
            _fail(f"{name}.ratio={mask.ratio}: expected a value in (0, 1)")
    _check_machine(cfg)
    lidar_mask = OmegaConf.select(cfg, "branches.lidar.mask")  # the LiDAR branch masks points (blocks or voxels)
    if lidar_mask is not None and str(lidar_mask.get("_target_", "")).endswith("ImagePatchMask"):
        _fail("mask=image_patches masks camera images: the LiDAR branch expects a point mask (mask=point_blocks or "
              "voxel_random; modality=fusion has lidar_mask for its LiDAR side)")
    _check_lidar_mask_blocks(cfg, grid)
    for key in ("rays_per_frame", "rays_per_view"):
        if key in (cfg.get("budget") or {}) and not _is_int(cfg.budget[key], 1):
            _fail(f"budget.{key}={cfg.budget[key]}: expected a positive number of rays")
    for key in ("rays_per_frame", "rays_per_view", "interval"):
        if key in (cfg.get("rays") or {}) and not _is_int(cfg.rays[key], 1):
            _fail(f"rays.{key}={cfg.rays[key]}: expected a positive number")
    rend = cfg.get("renderer") or {}
    field = rend.get("field") or {}
    for path, node, key in (("renderer", rend, "n_samples"), ("renderer.field", field, "sdf_layers"),
                            ("renderer.field", field, "sdf_width")):
        if key in node and not _is_int(node[key], 1):
            _fail(f"{path}.{key}={node[key]}: expected a positive integer")
    if "n_importance" in rend and not _is_int(rend.n_importance, 0):
        _fail(f"renderer.n_importance={rend.n_importance}: expected an integer >= 0")
    if "batch_size" in (cfg.get("data") or {}) and not _is_int(cfg.data.batch_size, 1):
        _fail(f"data.batch_size={cfg.data.batch_size}: expected an integer >= 1")
    _check_run_control(cfg)
    _check_frozen_init(cfg)
    check_memory_budget(cfg)
    data = cfg.get("data") or {}
    if "label_fraction" in data and data.label_fraction is not None and not 0.0 < _number(data.label_fraction) <= 1.0:
        _fail(f"data.label_fraction={data.label_fraction}: expected a number in (0, 1]")
    weights = (cfg.get("task") or {}).get("loss_weights") or {}
    for k, v in weights.items():
        if not _number(v) >= 0:  # NaN and non-numbers fail too
            _fail(f"task.loss_weights.{k}={v}: expected a finite non-negative weight")


# Encoders whose input_stride must be powers of two: the VoxelNet halves each axis log2(stride) times on its way to
# the unified grid (its constructor refuses the rest; the mmdet3d export has its own rule). SpUNet-v1m1 pads its
# input grid to a multiple of 2^stages and takes any positive ints (its neck_scales rule is checked below).
_POW2_STRIDE = ("unipad.encoders.lidar_voxelnet.LidarVoxelEncoder",)
_SPUNET_V1M1 = "unipad.encoders.spunet_v1m1.SpUNetV1m1Encoder"


def _check_input_stride(name: str, enc, grid) -> None:
    """``{name}.input_stride``: 3 positive ints giving a valid input grid; powers of two where the encoder needs
    them; SpUNet-v1m1's neck levels must tile it (``neck_scales``)."""
    stride = list(enc.input_stride)
    if len(stride) != 3 or not all(_is_int(s, 1) for s in stride):
        _fail(f"{name}.input_stride={stride}: expected 3 positive ints (x, y, z)")
    try:
        grid.scaled(stride)
    except ValueError as e:
        _fail(f"{name}.input_stride={stride} gives an invalid input grid: {e}")
    target = str(enc.get("_target_", ""))
    if target in _POW2_STRIDE and any(s & (s - 1) for s in stride):
        _fail(f"{name}.input_stride={stride}: expected powers of two for {target.rsplit('.', 1)[-1]} (it halves "
              "each axis per level; encoder=spunet_v1m1 takes any positive ints)")
    if target == _SPUNET_V1M1 and _is_int(enc.get("neck_scales"), 0) and OmegaConf.is_list(enc.get("channels")):
        from unipad.encoders.spunet_v1m1 import check_neck_scales

        try:
            check_neck_scales(enc.neck_scales, len(enc.channels), stride)
        except ValueError as e:
            _fail(f"{name}.{e}")


def _check_lidar_mask_blocks(cfg: DictConfig, grid) -> None:
    """The LiDAR branch's mask block (``mask`` / ``lidar_mask``.block_size) against its encoder's input stride
    and the unified grid (the branch's own rule, named by the keys the user sets)."""
    from unipad.encoders.lidar_branch import check_mask_block_size

    enc_name = "lidar_encoder" if "lidar_encoder" in cfg else "encoder"
    mask_name = "lidar_mask" if "lidar_encoder" in cfg else "mask"
    mask, enc = OmegaConf.select(cfg, "branches.lidar.mask"), cfg.get(enc_name) or {}
    if mask is None or "block_size" not in mask or "input_stride" not in enc:
        return
    block = list(mask.block_size)
    if len(block) != 3 or not all(_is_int(b, 1) for b in block):
        _fail(f"{mask_name}.block_size={block}: expected 3 positive ints (x, y, z)")
    try:
        check_mask_block_size(block, list(enc.input_stride), grid.shape_zyx, mask_name, f"{enc_name}.input_stride")
    except ValueError as e:
        _fail(str(e))


# Peak memory of the render head (forward + backward) per ray sample, measured by benchmarks/render.py at the paper
# and CPU shapes (NeuS, fast lookup): ~1.3 KiB depth-only, ~2.7 KiB with RGB; VolSDF and UniSurf within 10 %, the
# Gaussian head below. Rounded up: the estimate is a bound, not a prediction.
BYTES_PER_SAMPLE = {False: 1.4 * 2**10, True: 2.8 * 2**10}
DEFAULT_MEMORY_FRACTION = 0.5  # of the memory available at start, when budget.max_memory_gb is null


_UNLIMITED = 2**60  # cgroup v1 writes "no limit" as 2^63 rounded down to a page


def _proc_kib(path: Path, key: str) -> float | None:
    """Bytes of a ``key: N kB`` line of a /proc file (None when absent)."""
    try:
        for line in path.read_text().splitlines():
            if line.startswith(key + ":"):
                return float(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _read_bytes(path: Path) -> float | None:
    """A cgroup limit or usage file as bytes (None when absent, "max" or no limit)."""
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    if not text.isdigit() or int(text) >= _UNLIMITED:
        return None
    return float(text)


def _cgroup_limits(proc: Path, cgroup: Path) -> list[tuple[float, str]]:
    """(limit - usage, name) of this process's cgroup memory limits (v2 memory.max, v1 memory.limit_in_bytes),
    from its own cgroup up to the mount's root (a container shows its cgroup at the root)."""
    try:
        lines = (proc / "self" / "cgroup").read_text().splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        hier, controllers, rel = (line.split(":", 2) + ["", ""])[:3]
        if hier == "0" and controllers == "":
            base, limit_name, usage_name = cgroup, "memory.max", "memory.current"
        elif "memory" in controllers.split(","):
            base, limit_name, usage_name = cgroup / "memory", "memory.limit_in_bytes", "memory.usage_in_bytes"
        else:
            continue
        parts = [p for p in rel.strip().split("/") if p]
        for depth in range(len(parts), -1, -1):
            folder = base.joinpath(*parts[:depth])
            limit = _read_bytes(folder / limit_name)
            if limit is not None:
                used = _read_bytes(folder / usage_name) or 0.0
                out.append((max(limit - used, 0.0), f"the cgroup limit {folder / limit_name}"))
    return out


def memory_limits(proc: Path = Path("/proc"), cgroup: Path = Path("/sys/fs/cgroup")) -> list[tuple[float, str]]:
    """(bytes this process may still use, where the bound comes from) for every bound that applies: the machine's
    MemAvailable (else its free pages), the address-space limit RLIMIT_AS less the address space in use, and each
    cgroup memory limit less the cgroup's usage."""
    import resource

    free = _proc_kib(proc / "meminfo", "MemAvailable")
    if free is None:
        free = float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    out = [(free, "the available memory")]
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        used = _proc_kib(proc / "self" / "status", "VmSize") or 0.0
        out.append((max(float(soft) - used, 0.0), "the address space left under RLIMIT_AS (ulimit -v)"))
    return out + _cgroup_limits(proc, cgroup)


def available_memory_bytes() -> float:
    """Memory this process may still use now: the smallest of ``memory_limits``."""
    return min(memory_limits())[0]


def render_memory_estimate(cfg: DictConfig) -> tuple[float, str]:
    """(bytes, how) the render head of a pre-training step needs at most: rays x samples x bytes per sample.

    Rays per step = data.batch_size x max(budget.rays_per_frame, budget.rays_per_view x cameras); samples per ray
    = renderer.n_samples + n_importance + 1. (0, "") for tasks without a render head.
    """
    task, rend, budget = cfg.get("task") or {}, cfg.get("renderer") or {}, cfg.get("budget") or {}
    if task.get("renderer") is None or "n_samples" not in rend:  # no render head (a pretext run, a fine-tune)
        return 0.0, ""
    cams = len((cfg.get("data") or {}).get("cameras") or []) or 6
    per_frame = max(int(budget.get("rays_per_frame", 0)), int(budget.get("rays_per_view", 0)) * cams)
    batch = int((cfg.get("data") or {}).get("batch_size", 1))
    samples = int(rend.n_samples) + int(rend.get("n_importance", 0)) + 1
    rgb = float((task.get("loss_weights") or {}).get("rgb", 0.0)) > 0
    est = batch * per_frame * samples * BYTES_PER_SAMPLE[rgb]
    how = (f"{batch} frames x {per_frame} rays x {samples} samples x {BYTES_PER_SAMPLE[rgb] / 1024:.1f} KiB"
           f"{' (with RGB)' if rgb else ''}")
    return est, how


def check_memory_budget(cfg: DictConfig) -> None:
    """Refuse a run whose render head alone would exceed ``budget.max_memory_gb`` (one line with the estimate)."""
    limit_gb = (cfg.get("budget") or {}).get("max_memory_gb")
    if limit_gb is None:
        free, source = min(memory_limits())
        limit, what = DEFAULT_MEMORY_FRACTION * free, f"half {source}"
    else:
        if not _number(limit_gb) > 0:
            _fail(f"budget.max_memory_gb={limit_gb}: expected a number of GiB > 0 (or null = half the available memory)")
        limit, what = float(limit_gb) * 2**30, f"budget.max_memory_gb={limit_gb}"
    est, how = render_memory_estimate(cfg)
    if est > limit:
        _fail(f"budget.rays_per_frame={cfg.budget.rays_per_frame}, budget.rays_per_view={cfg.budget.rays_per_view}: "
              f"the render head would need ~{est / 2**30:.1f} GiB ({how}), more than {what} "
              f"({limit / 2**30:.1f} GiB); lower the ray budget or data.batch_size, or raise budget.max_memory_gb")


def _number(v) -> float:
    """float(v) for a finite number (not a bool), else NaN (so every comparison with it fails)."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return x if math.isfinite(x) and not isinstance(v, bool) else float("nan")


def _is_int(v, low: int) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= low


def _check_numbers(key: str, values, n: int, positive: bool) -> None:
    """``values`` is a list of ``n`` finite numbers (> 0 with ``positive``); else one line naming the entry."""
    if not OmegaConf.is_list(values) and not isinstance(values, (list, tuple)) or len(values) != n:
        _fail(f"{key}={values}: expected a list of {n} numbers")
    for i, v in enumerate(values):
        x = _number(v)
        if not (x > 0 if positive else math.isfinite(x)):
            what = "a finite number > 0" if positive else "a finite number"
            _fail(f"{key}[{i}]={v}: expected {what}")


def _check_int(key: str, value, low: int, high: int | None = None, allow_none: bool = False) -> None:
    """``value`` is an integer in [low, high] (or None with ``allow_none``); else one line naming the key."""
    if value is None and allow_none:
        return
    if not _is_int(value, low) or (high is not None and value > high):
        span = f">= {low}" if high is None else f"in [{low}, {high}]"
        _fail(f"{key}={value}: expected an integer {span}{' or null' if allow_none else ''}")


# Lightning's accepted values (the first seven are the ones to use)
PRECISIONS = ("32-true", "bf16-mixed", "16-mixed", "bf16-true", "16-true", "64-true", "transformer-engine",
              "transformer-engine-float16", "32", "64", "16", "bf16")


def _check_frozen_init(cfg: DictConfig) -> None:
    """A ConvNeXt with frozen stages must start from trained weights (``encoder.init`` file or stage, or a
    ``pretrained=`` hand-off): frozen random layers never learn. ``allow_frozen_random_init=true`` forces it."""
    enc = cfg.get("encoder") or {}
    frozen = enc.get("frozen_stages")
    if frozen is None or int(frozen) < 0 or cfg.get("allow_frozen_random_init", False):
        return
    if enc.get("init", "random") == "random" and cfg.get("pretrained") is None:
        _fail(f"encoder.frozen_stages={frozen} freezes the stem and stages 0..{frozen} at their random "
              f"initialisation (encoder.init=random, pretrained=null): give encoder.init=file encoder.weights=PATH "
              f"(the official recipe: an ImageNet-1k ConvNeXt), encoder.init=stage encoder.weights=RUN/pretrained.pt "
              f"or pretrained=..., or set encoder.frozen_stages=-1 (or allow_frozen_random_init=true to force it)")


def _check_run_control(cfg: DictConfig) -> None:
    """resume / checkpoint / guard / trainer keys."""
    resume = cfg.get("resume", False)
    if resume not in (False, None, "auto"):
        _fail(f"resume={resume}: expected auto or false (or name a checkpoint with ckpt_path=...)")
    k = cfg.get("checkpoint_every_n_steps", 0)
    if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k < 0):
        _fail(f"checkpoint_every_n_steps={k}: expected an integer >= 0 (0 = only at epoch ends)")
    guard = cfg.get("guard") or {}
    if "max_consecutive" in guard:
        m = guard.max_consecutive
        if isinstance(m, bool) or not isinstance(m, int) or m < 1:
            _fail(f"guard.max_consecutive={m}: expected an integer >= 1")
    trainer = cfg.get("trainer") or {}
    if "precision" in trainer and str(trainer.precision) not in PRECISIONS:
        _fail(f"trainer.precision={trainer.precision}: expected one of {', '.join(PRECISIONS[:7])}")
    for key in ("max_steps", "max_epochs"):
        v = trainer.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or (v < 0 and v != -1)):
            _fail(f"trainer.{key}={v}: expected a non-negative integer (or -1 = unlimited)")
    for key, what in (("max_steps", "steps"), ("max_epochs", "epochs")):
        if trainer.get(key) == 0:
            _fail(f"trainer.{key}=0: nothing would train and no export would be written; expected a positive "
                  f"number of {what} (or -1 = unlimited)")
    _check_int("seed", cfg.get("seed", 0), 0, 2**32 - 1)
    _check_int("threads", cfg.get("threads"), 1, allow_none=True)


# The config nodes that define the model's parameters (what a checkpoint's weights must match); the task node
# interpolates them, so its keys below are compared without the training-only ones.
MODEL_NODES = ("grid", "encoder", "lidar_encoder", "dense3d", "lidar_dense", "fpn", "view_transform", "neck", "fuser",
               "renderer", "head", "branches")
TRAINING_ONLY_TASK_KEYS = {"optimizer", "scheduler", "lr_mult", "loss_weights", "seed", "rays", "pretrained",
                           "pretrained_parts", "pretrained_strict", "class_weighting",
                           "evaluator", "pictures",  # scoring and drawing: no weights
                           "tta_flip", "tta_scales"}  # test-time augmentation: an evaluation choice


def _flatten(node, prefix: str = "") -> dict[str, object]:
    if isinstance(node, Mapping):
        out = {}
        for k, v in node.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out or {prefix: {}}
    return {prefix: node}


def model_config_diff(old: Mapping, new: Mapping, limit: int = 4) -> list[str]:
    """The model-defining keys whose values differ between two resolved run configs, as "key: old -> new".

    Compared: ``MODEL_NODES`` and the task node without ``TRAINING_ONLY_TASK_KEYS`` (schedules, budgets,
    loss weights and data may change on a resume; the model may not). Keys present on one side only count.
    """
    def model(cfg: Mapping) -> dict[str, object]:
        flat = {}
        for name in MODEL_NODES:
            if name in cfg:
                flat.update(_flatten(cfg[name], name))
        task = {k: v for k, v in (cfg.get("task") or {}).items() if k not in TRAINING_ONLY_TASK_KEYS}
        flat.update({k: v for k, v in _flatten(task, "task").items()
                     if "." in k and k.split(".")[1] not in MODEL_NODES})  # the task repeats the nodes above
        return flat

    from unipad.artifacts.run_folder import upgrade_run_config  # here: train.py imports this module before torch

    a, b = model(upgrade_run_config(old)), model(new)  # a config stored by an older unipad, as read today
    missing = object()
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k, missing) != b.get(k, missing)]
    # branches.* and task.* repeat the group nodes by interpolation: name the group keys when they differ
    own = [k for k in keys if not k.startswith(("branches.", "task."))]
    diffs = [f"{k}: {a.get(k, '(absent)')} -> {b.get(k, '(absent)')}" for k in own or keys]
    return diffs[:limit] + ([f"... {len(diffs) - limit} more"] if len(diffs) > limit else [])


# The recipe of a run: conf/experiment/<task>_<modality>.yaml, chosen by the task and modality groups (or a named
# experiment that sets them, e.g. paper_<task>_<modality> with the official schedule); its recipe.name says which.


def check_recipe(cfg: DictConfig, choices: Mapping[str, str | None], overrides: Sequence[str] | None = None) -> None:
    """The composed run uses the recipe of its task and modality, and ``preset=paper`` runs its official schedule.

    ``choices`` are Hydra's group choices of the run (``HydraConfig.get().runtime.choices``): ``task``,
    ``modality``, ``preset`` and ``experiment``. ``overrides``: the command line's (None: an ``experiment`` other than
    the task and modality's own counts as given). The experiment files name the task and modality their values are
    for in ``recipe.name``.

    Raises:
        ValueError: a recipe for another task or modality (an experiment whose task or modality was overridden), or
            preset=paper with the short-schedule recipe that no experiment= chose.
    """
    pair = f"{choices.get('task')}_{choices.get('modality')}"
    recipe = cfg.get("recipe") or {}
    official = recipe.get("schedule") == "official"
    if recipe.get("name") not in (None, pair):
        task, modality = choices.get("task"), choices.get("modality")
        use = f"experiment=paper_{pair}" if official else f"task={task} modality={modality} (the recipe follows them)"
        _fail(f"experiment={choices.get('experiment')} is the {recipe.get('schedule')}-schedule recipe of {recipe.name}, "
              f"not of task={task} modality={modality}: use {use}")
    if overrides is None:
        given = choices.get("experiment") not in (None, pair)
    else:
        given = any(o.split("=")[0].lstrip("+~") == "experiment" for o in overrides)
    if choices.get("preset") == "paper" and not official and not given:
        _fail(f"preset=paper runs the official schedule: use experiment=paper_{pair} "
              "(or give experiment=... explicitly)")
    if choices.get("pretext") not in (None, "render") and choices.get("task") != "pretrain":
        _fail(f"pretext={choices['pretext']} is a pre-training objective: expected task=pretrain, got "
              f"task={choices.get('task')}")


# Config groups of the earlier layout and their spelling now (one line instead of Hydra's "Could not find").
RENAMED_GROUPS = {"recipe": "the recipe is the experiment: experiment=NAME (conf/experiment/NAME.yaml)",
                  "preset_modality": "the sizes are the files of conf/preset/<preset>/: preset=test|cpu|paper",
                  "preset_data": "the sizes are the files of conf/preset/<preset>/: preset=test|cpu|paper",
                  "preset_head": "the sizes are the files of conf/preset/<preset>/: preset=test|cpu|paper"}


def _names(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.glob("*.yaml"))


def check_recipe_overrides(overrides: Sequence[str], conf: Path) -> None:
    """Before composition: the command line's task / modality / preset / experiment choices name an existing recipe
    (conf/experiment/<task>_<modality>.yaml) or experiment, and no group of the earlier layout (``RENAMED_GROUPS``).

    Hydra answers a missing recipe or experiment with a multi-line "Could not find ..."; this names the supported
    ones in one line. Sweeps (``task=a,b``) check every combination. What this cannot read (another primary
    config, glob or range sweeps, unparsable overrides) is left to Hydra.

    Raises:
        ValueError: naming the choice and the supported recipes (or experiments).
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    other_primary = ("-cn", "--config-name", "-cp", "--config-path", "-cd", "--config-dir")
    if any(a.split("=")[0] in other_primary for a in overrides):
        return
    listed = OmegaConf.to_container(OmegaConf.load(conf / "train.yaml").defaults)  # unresolved: ${task}_${modality}
    defaults = {k.removeprefix("optional "): v for d in listed if isinstance(d, dict) for k, v in d.items()}
    values: dict[str, list[str | None]] = {"task": [defaults["task"]], "modality": [defaults["modality"]],
                                           "preset": [defaults["preset"]], "experiment": [None]}
    parser = OverridesParser.create()
    for arg in overrides:
        if arg.startswith("-") or "=" not in arg and not arg.startswith("~"):
            continue
        try:
            (o,) = parser.parse_overrides([arg])
        except HydraException:  # a syntax error: Hydra reports it
            return
        if (old_group := o.key_or_group.lstrip("+")) in RENAMED_GROUPS:
            _fail(f"{arg}: no config group {old_group} any more; {RENAMED_GROUPS[old_group]}")
        if o.key_or_group not in values or o.package is not None:
            continue
        if o.is_delete():
            values[o.key_or_group] = [None]
        elif not o.is_sweep_override():
            values[o.key_or_group] = [o.value()]
        else:
            try:
                values[o.key_or_group] = list(o.sweep_string_iterator())
            except HydraException:  # a glob (needs Hydra's config loader) or an interval: left to Hydra
                return
    for group in ("task", "modality", "preset"):  # a typo is named as one, before it can look like a missing recipe
        options = sorted(d.name for d in (conf / group).iterdir() if d.is_dir()) if group == "preset" \
            else _names(conf / group)
        for value in values[group]:
            if value not in (None, "null") and value not in options:
                close = difflib.get_close_matches(str(value), options, n=1)
                hint = f"did you mean {close[0]}? " if close else ""
                _fail(f"unknown {group} '{value}'; {hint}({', '.join(options)})")
    experiments = [e for e in values["experiment"] if e not in (None, "null")]
    for name in experiments:
        if not (conf / "experiment" / f"{name}.yaml").is_file():
            folders = sorted(f"{d.name}/..." for d in (conf / "experiment").iterdir() if d.is_dir())
            _fail(f"experiment={name}: no conf/experiment/{name}.yaml; the experiments are "
                  f"{', '.join(_names(conf / 'experiment') + folders)}")
    recipes = [f"{t}_{m}" for t, m in itertools.product(_names(conf / "task"), _names(conf / "modality"))
               if (conf / "experiment" / f"{t}_{m}.yaml").is_file()]  # the task and modality pairs with a recipe
    pairs = {f"{t}_{m}" for t, m in itertools.product(values["task"], values["modality"])}
    for name in experiments:  # a task and modality's own recipe is chosen by them (it cannot set them itself)
        if name in recipes and pairs != {name}:
            task, modality = name.split("_")
            _fail(f"experiment={name} is the recipe that task={task} modality={modality} choose: give "
                  f"task={task} modality={modality} instead")
    if experiments:
        return  # the experiment sets the task and modality
    for task, modality in itertools.product(values["task"], values["modality"]):
        if f"{task}_{modality}" not in recipes:
            _fail(f"task={task} modality={modality}: no recipe for this pair; the supported task_modality recipes are "
                  f"{', '.join(recipes)} (or experiment=NAME, NAME in conf/experiment/)")
