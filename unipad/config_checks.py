"""Start-of-run validation of the composed config: one-line errors that name the key."""
from __future__ import annotations

from omegaconf import DictConfig

from unipad.geometry import VolumeGrid


def _fail(msg: str) -> None:
    raise ValueError(msg)


def check_config(cfg: DictConfig) -> None:
    """Check values whose failure would otherwise surface deep inside a run.

    Raises:
        ValueError: naming the offending key, its value and what was expected.
    """
    try:
        grid = VolumeGrid(cfg.grid.pc_range, cfg.grid.voxel_size)
    except ValueError as e:
        _fail(f"grid.{e}")
    for name in ("encoder", "lidar_encoder"):  # lidar_encoder: the LiDAR backbone of modality=fusion
        enc = cfg.get(name) or {}
        if "input_stride" in enc:
            try:
                grid.scaled(enc.input_stride)
            except ValueError as e:
                _fail(f"{name}.input_stride={list(enc.input_stride)} gives an invalid input grid: {e}")
            if any(int(s) < 1 or (int(s) & (int(s) - 1)) for s in enc.input_stride):
                _fail(f"{name}.input_stride={list(enc.input_stride)}: expected powers of two")
    for name in ("mask", "lidar_mask"):
        mask = cfg.get(name)
        if mask is not None and "ratio" in mask and not 0.0 < float(mask.ratio) < 1.0:
            _fail(f"{name}.ratio={mask.ratio}: expected a value in (0, 1)")
    for key in ("rays_per_frame", "rays_per_view"):
        if key in (cfg.get("budget") or {}) and int(cfg.budget[key]) <= 0:
            _fail(f"budget.{key}={cfg.budget[key]}: expected a positive number of rays")
    for key in ("rays_per_frame", "rays_per_view", "interval"):
        if key in (cfg.get("rays") or {}) and int(cfg.rays[key]) <= 0:
            _fail(f"rays.{key}={cfg.rays[key]}: expected a positive number")
    rend = cfg.get("renderer") or {}
    for key in ("n_samples", "sdf_layers", "sdf_width"):
        if key in rend and int(rend[key]) <= 0:
            _fail(f"renderer.{key}={rend[key]}: expected a positive integer")
    if "n_importance" in rend and int(rend.n_importance) < 0:
        _fail(f"renderer.n_importance={rend.n_importance}: expected >= 0")
    _check_run_control(cfg)
    data = cfg.get("data") or {}
    if "label_fraction" in data and data.label_fraction is not None:
        try:
            fraction = float(data.label_fraction)
        except (TypeError, ValueError):
            fraction = float("nan")
        if not 0.0 < fraction <= 1.0:
            _fail(f"data.label_fraction={data.label_fraction}: expected a number in (0, 1]")
    weights = (cfg.get("task") or {}).get("loss_weights") or {}
    for k, v in weights.items():
        if float(v) < 0:
            _fail(f"task.loss_weights.{k}={v}: expected a non-negative weight")


# Lightning's accepted values (the first seven are the ones to use)
PRECISIONS = ("32-true", "bf16-mixed", "16-mixed", "bf16-true", "16-true", "64-true", "transformer-engine",
              "transformer-engine-float16", "32", "64", "16", "bf16")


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
