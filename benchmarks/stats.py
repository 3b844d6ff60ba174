"""Statistics of the gain study v2 (benchmarks/gain_v2.py): paired differences, a two-level bootstrap, Holm.

Pure numpy. The data of one comparison is a pair of score tables ``[R, S]`` (R replicates = pre-training seeds,
each with its own fine-tune seed and label subset; S test scenes, the same scenes for every replicate), one per
arm; the arms of a replicate share seed, subset and schedule, so the unit of analysis is the paired difference
``treated - control`` per (replicate, scene).

The bootstrap resamples the two sources of variance of the study's estimate: which pre-training / fine-tune
seeds were drawn (replicates) and which test scenes were drawn (scenes). The design is crossed (every replicate
is scored on the same scenes), so one bootstrap draw picks R replicates with replacement and then S scenes with
replacement, the same scenes for every picked replicate (a new test set for the whole study), and takes the mean
of the picked cells. Resampling scenes independently per replicate would average the test-set variance away.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

DEFAULT_BOOTSTRAP = 10_000


def as_table(values, name: str = "scores") -> np.ndarray:
    """``values`` as a finite float64 table [R, S] (a 1-D sequence is one replicate); one-line ValueError else."""
    a = np.asarray(values, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{name}: expected a non-empty [replicates, scenes] table, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: {int((~np.isfinite(a)).sum())} non-finite value(s); score every scene")
    return a


def paired_differences(control, treated, higher_is_better: bool = True) -> np.ndarray:
    """[R, S] differences ``treated - control`` signed so that positive favours ``treated`` (for a metric where
    lower is better, ``control - treated``). Both tables must have the same shape: same replicates, same scenes."""
    c, t = as_table(control, "control"), as_table(treated, "treated")
    if c.shape != t.shape:
        raise ValueError(f"control {c.shape} vs treated {t.shape}: a paired comparison needs the same replicates "
                         "and scenes in both arms")
    return t - c if higher_is_better else c - t


def bootstrap_means(table, n_boot: int = DEFAULT_BOOTSTRAP, seed: int = 0) -> np.ndarray:
    """[n_boot] means of the two-level bootstrap of a table [R, S] (see the module docstring): each draw picks R
    rows and S columns with replacement (one column draw shared by all picked rows) and averages the R x S cells."""
    d = as_table(table)
    if n_boot < 1:
        raise ValueError(f"n_boot={n_boot}: expected at least 1")
    r, s = d.shape
    rng = np.random.default_rng([int(seed), 0xB007])
    rows = rng.integers(0, r, size=(n_boot, r))
    cols = rng.integers(0, s, size=(n_boot, s))
    # mean over picked cells = mean over picked rows of (row's mean over picked columns); done in blocks
    out = np.empty(n_boot)
    block = max(1, 2_000_000 // max(1, r * s))
    for lo in range(0, n_boot, block):
        hi = min(n_boot, lo + block)
        picked = d[rows[lo:hi, :, None], cols[lo:hi, None, :]]  # [b, R, S]
        out[lo:hi] = picked.mean(axis=(1, 2))
    return out


def percentile_interval(samples, level: float = 0.95) -> tuple[float, float]:
    """The central ``level`` percentile interval of bootstrap samples."""
    if not 0 < level < 1:
        raise ValueError(f"level={level}: expected a number in (0, 1)")
    lo, hi = np.percentile(np.asarray(samples, dtype=np.float64), [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def bootstrap_p(samples) -> float:
    """Two-sided bootstrap p-value of "mean difference = 0": twice the smaller share of draws on either side of 0
    (at most 1); a side with no draw counts as one, so the smallest p of n draws is 2 / (n + 1)."""
    b = np.asarray(samples, dtype=np.float64)
    n = b.size
    tail = min(np.count_nonzero(b <= 0), np.count_nonzero(b >= 0))
    return float(min(1.0, 2 * max(tail, 1) / (n + 1)))


def compare(control, treated, higher_is_better: bool = True, n_boot: int = DEFAULT_BOOTSTRAP,
            seed: int = 0, level: float = 0.95) -> dict:
    """One paired comparison of two arms' [R, S] score tables: what a summary row needs.

    Returns:
        ``mean_diff`` (mean over replicates and scenes, positive favours ``treated``), ``ci95`` ([lo, hi], the
        two-level bootstrap percentile interval at ``level``), ``p`` (two-sided bootstrap p), ``n_replicates``,
        ``n_scenes``, ``replicate_diffs`` (each replicate's mean over scenes), ``replicates_favouring`` (how many
        of them are > 0), ``control_mean``, ``treated_mean`` (raw means, not signed).
    """
    d = paired_differences(control, treated, higher_is_better)
    boot = bootstrap_means(d, n_boot, seed)
    lo, hi = percentile_interval(boot, level)
    per_rep = d.mean(axis=1)
    return {"mean_diff": float(d.mean()), "ci95": [lo, hi], "p": bootstrap_p(boot),
            "n_replicates": int(d.shape[0]), "n_scenes": int(d.shape[1]),
            "replicate_diffs": [float(v) for v in per_rep], "replicates_favouring": int((per_rep > 0).sum()),
            "control_mean": float(as_table(control).mean()), "treated_mean": float(as_table(treated).mean())}


def arm_interval(table, n_boot: int = DEFAULT_BOOTSTRAP, seed: int = 0, level: float = 0.95) -> dict:
    """Mean and two-level bootstrap interval of one arm's [R, S] scores (the label-efficiency plot's error bars)."""
    boot = bootstrap_means(table, n_boot, seed)
    return {"mean": float(as_table(table).mean()), "ci95": list(percentile_interval(boot, level))}


def holm(p_values: Sequence[float], alpha: float = 0.05) -> tuple[list[float], list[bool]]:
    """Holm's step-down correction: (adjusted p-values, rejected at ``alpha``), both in the input order.

    Sorted ascending, the k-th smallest (k = 0..m-1) is multiplied by m - k, then made non-decreasing along the
    order and capped at 1; a hypothesis is rejected where its adjusted p is <= alpha.
    """
    p = np.asarray(p_values, dtype=np.float64)
    if p.ndim != 1 or not np.all((p >= 0) & (p <= 1)):
        raise ValueError(f"p_values={list(p_values)}: expected a list of numbers in [0, 1]")
    m = p.size
    order = np.argsort(p, kind="stable")
    adj_sorted = np.minimum(1.0, np.maximum.accumulate(p[order] * (m - np.arange(m))))
    adj = np.empty(m)
    adj[order] = adj_sorted
    return [float(v) for v in adj], [bool(v <= alpha) for v in adj]


def relative_change(before: float, after: float) -> float:
    """|after - before| / |before| (inf when ``before`` is 0 and they differ; 0 when both are 0): the budget
    selection's convergence measure."""
    if before == 0:
        return 0.0 if after == 0 else float("inf")
    return abs(after - before) / abs(before)
