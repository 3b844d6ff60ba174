"""The low-label protocol: a fixed, seeded subset of the labelled training frames.

The subset depends only on (number of frames, fraction, seed), never on the model seed, so
scratch and pre-trained fine-tunes see the same frames. Subsets are nested: the frames kept at
fraction 0.1 are also kept at 0.2, 0.5 and 1.0 (one permutation, cut at different lengths).
"""
from __future__ import annotations

import math

import numpy as np


def check_label_fraction(label_fraction: float) -> float:
    """``label_fraction`` as a float in (0, 1], or a one-line ValueError."""
    try:
        f = float(label_fraction)
    except (TypeError, ValueError):
        raise ValueError(f"label_fraction={label_fraction!r}: expected a number in (0, 1]") from None
    if not 0.0 < f <= 1.0:
        raise ValueError(f"label_fraction={label_fraction!r}: expected a number in (0, 1]")
    return f


def label_subset(num_frames: int, label_fraction: float, seed: int) -> list[int]:
    """Sorted indices of the ``ceil(fraction * num_frames)`` (at least 1) frames kept.

    Args:
        num_frames: size of the full training split (>= 1).
        label_fraction: fraction in (0, 1].
        seed: data seed (the split's seed, not the model's).
    """
    f = check_label_fraction(label_fraction)
    if num_frames < 1:
        raise ValueError(f"num_frames={num_frames}: expected at least one training frame")
    if f == 1.0:
        return list(range(num_frames))
    keep = max(1, math.ceil(f * num_frames - 1e-9))
    order = np.random.default_rng([int(seed), 0x1ABE1]).permutation(num_frames)
    return sorted(int(i) for i in order[:keep])


def describe_subset(what: str, num_frames: int, label_fraction: float, kept: int, unit: str = "frames") -> str:
    """The one log line of a label subset, e.g. ``synthetic train: data.label_fraction=0.5 keeps 4 frames of 8``;
    where the fraction rounds to fewer than one frame it says that the run trains on the minimum of one."""
    noun = unit if kept != 1 else unit[:-1]
    line = f"{what}: data.label_fraction={label_fraction:g} keeps {kept} {noun} of {num_frames}"
    if label_fraction * num_frames < 1:
        line += f" ({label_fraction:g} x {num_frames} = {label_fraction * num_frames:.3g} rounds up to 1: " \
                "training on a single labelled frame)"
    return line
