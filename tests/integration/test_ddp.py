"""Pre-training on two DDP ranks (CPU, gloo): distinct rays and masks per rank, synced metrics, reproducible."""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch

from unipad.tasks.seeding import step_generator

# imported by the `python train.py` rank processes: no tests.conftest import here (it sets torch threads)
ROOT = Path(__file__).resolve().parents[2]


class RankProbe(L.Callback):
    """Test helper: per rank and step, record the frames, a hash of the rays the task rendered and the seeds
    of the generators the task handed to the ray sampler and to the masking branch; at the end, the metrics
    this rank sees and a hash of its weights. Writes ``<out>/rank<r>.jsonl``."""

    def __init__(self, out: str):
        self.out = Path(out)
        self.step: dict = {}

    def setup(self, trainer, pl_module, stage):
        sampler, encode = pl_module.rays, pl_module.encode

        def recording_sampler(batch, generator):
            rays = sampler(batch, generator)
            self.step["rays_seed"] = generator.initial_seed()
            self.step["rays_hash"] = hashlib.sha1(rays.directions.detach().numpy().tobytes()).hexdigest()[:16]
            return rays

        def recording_encode(batch, generator):
            self.step["mask_seed"] = generator.initial_seed()
            return encode(batch, generator)

        pl_module.rays, pl_module.encode = recording_sampler, recording_encode

    def _write(self, trainer, row: dict) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        with open(self.out / f"rank{trainer.global_rank}.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.step = {"step": trainer.global_step, "rank": trainer.global_rank,
                     "frames": [[m["scene"], int(m["frame"])] for m in batch.meta]}

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.step["train_loss_logged"] = float(trainer.callback_metrics["train/loss"])
        self._write(trainer, self.step)

    def on_train_end(self, trainer, pl_module):
        digest = hashlib.sha1()
        for k, v in sorted(pl_module.state_dict().items()):
            digest.update(k.encode() + v.detach().cpu().numpy().tobytes())
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
        self._write(trainer, {"end": True, "rank": trainer.global_rank, "weights": digest.hexdigest(),
                              "world_size": trainer.world_size, "metrics": metrics})


def _run_ddp(tmp: Path, name: str) -> tuple[Path, dict[int, list[dict]]]:
    run_dir, probe = tmp / name, tmp / f"{name}_probe"
    args = [
        "preset=test", "trainer=ddp_cpu", "threads=1", "data.frames_per_scene=4", "logger=none",
        "callbacks.render_maps=null", "validate_before_fit=false", "trainer.enable_progress_bar=false",
        f"hydra.run.dir={run_dir}", f"+callbacks.probe._target_={__name__}.RankProbe", f"+callbacks.probe.out={probe}",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "train.py", *args], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=400, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = {r: [json.loads(x) for x in (probe / f"rank{r}.jsonl").read_text().splitlines()] for r in (0, 1)}
    return run_dir, rows


@pytest.mark.slow
def test_two_rank_pretraining_distinct_streams_synced_and_reproducible(tmp_path):
    run_a, rows = _run_ddp(tmp_path, "a")
    steps = {r: [x for x in rows[r] if "end" not in x] for r in (0, 1)}
    ends = {r: next(x for x in rows[r] if "end" in x) for r in (0, 1)}
    assert ends[0]["world_size"] == ends[1]["world_size"] == 2
    assert [s["step"] for s in steps[0]] == [s["step"] for s in steps[1]] == [0, 1]  # 4 frames / 2 ranks / batch 1

    for s0, s1 in zip(steps[0], steps[1]):
        # the distributed sampler shards the frames ...
        assert not {tuple(f) for f in s0["frames"]} & {tuple(f) for f in s1["frames"]}
        # ... and every rank draws its own rays and masks, from the (seed, stage, step, rank) streams
        assert s0["rays_hash"] != s1["rays_hash"]
        for s in (s0, s1):
            assert s["rays_seed"] == step_generator(0, "train", s["step"], s["rank"], "rays").initial_seed()
            assert s["mask_seed"] == step_generator(0, "train", s["step"], s["rank"], "mask").initial_seed()
        assert s0["mask_seed"] != s1["mask_seed"]
        # logged train values are reduced over ranks: both ranks log the same mean
        assert s0["train_loss_logged"] == pytest.approx(s1["train_loss_logged"], rel=1e-6)
    # every frame of the epoch was seen exactly once over the two ranks
    seen = [tuple(f) for r in (0, 1) for s in steps[r] for f in s["frames"]]
    assert len(seen) == len(set(seen)) == 4

    # validation metrics are reduced over ranks (identical on both), the replicas stay identical
    assert ends[0]["metrics"] and ends[0]["metrics"] == ends[1]["metrics"]
    assert "val/loss_depth" in ends[0]["metrics"]
    assert ends[0]["weights"] == ends[1]["weights"]
    assert (run_a / "pretrained.pt").is_file() and (run_a / "checkpoints" / "last.ckpt").is_file()

    # a second run gives bit-identical weights
    run_b, rows_b = _run_ddp(tmp_path, "b")
    assert next(x for x in rows_b[0] if "end" in x)["weights"] == ends[0]["weights"]
    a = torch.load(run_a / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    b = torch.load(run_b / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
