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
        if key in (cfg.get("sampler") or {}) and int(cfg.sampler[key]) <= 0:
            _fail(f"sampler.{key}={cfg.sampler[key]}: expected a positive number")
    rend = cfg.get("renderer") or {}
    for key in ("n_samples", "sdf_layers", "sdf_width"):
        if key in rend and int(rend[key]) <= 0:
            _fail(f"renderer.{key}={rend[key]}: expected a positive integer")
    if "n_importance" in rend and int(rend.n_importance) < 0:
        _fail(f"renderer.n_importance={rend.n_importance}: expected >= 0")
    weights = (cfg.get("task") or {}).get("loss_weights") or {}
    for k, v in weights.items():
        if float(v) < 0:
            _fail(f"task.loss_weights.{k}={v}: expected a non-negative weight")
