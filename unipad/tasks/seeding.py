"""Deterministic random streams for masks and rays.

Every step draws from a fresh ``torch.Generator`` seeded by (seed, stage, step, rank), so a
run resumed from a checkpoint at step k sees exactly the masks and rays it would have seen,
and each DDP rank samples different rays and masks.
"""
from __future__ import annotations

import torch

_STAGES = {"train": 1, "val": 2, "test": 3, "predict": 4}
_STREAMS = {"rays": 1, "mask": 2, "render": 3, "pretext": 4}  # pretext: the query draws of unipad/pretext


def step_generator(seed: int, stage: str, step: int, rank: int = 0, stream: str = "rays") -> torch.Generator:
    """A CPU generator for one (stage, step, rank, stream).

    stage: train/val/test/predict; stream: rays (ray selection), mask (input masking) or
    render (along-ray jitter). Separate streams let a visualisation re-create a batch's
    mask without replaying its ray selection.
    """
    mixed = ((int(seed) * 1_000_003 + _STAGES[stage] * 7_919 + int(step)) * 4_099 + int(rank)) * 31 + _STREAMS[stream]
    return torch.Generator().manual_seed(mixed % (2**63 - 1))
