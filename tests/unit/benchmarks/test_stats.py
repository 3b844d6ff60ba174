"""benchmarks/stats.py: known answers of the gain study's paired differences, two-level bootstrap and Holm."""
import itertools
import sys

import numpy as np
import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import stats


def test_paired_differences_sign_follows_the_metric_direction():
    c, t = [[1.0, 2.0], [3.0, 5.0]], [[2.0, 2.5], [3.0, 4.0]]
    np.testing.assert_allclose(stats.paired_differences(c, t), [[1.0, 0.5], [0.0, -1.0]])
    np.testing.assert_allclose(stats.paired_differences(c, t, higher_is_better=False), [[-1.0, -0.5], [0.0, 1.0]])
    with pytest.raises(ValueError, match="same replicates"):
        stats.paired_differences([[1.0, 2.0]], [[1.0, 2.0, 3.0]])
    with pytest.raises(ValueError, match="non-finite"):
        stats.paired_differences([[1.0, float("nan")]], [[1.0, 2.0]])


def test_bootstrap_matches_the_exact_two_level_distribution():
    # R = 2 replicates x S = 2 scenes: every (rows, cols) draw is equally likely, 2^2 x 2^2 = 16 of them
    d = np.array([[0.0, 1.0], [2.0, 5.0]])
    exact = sorted(d[np.ix_(r, c)].mean() for r in itertools.product(range(2), repeat=2)
                   for c in itertools.product(range(2), repeat=2))
    boot = stats.bootstrap_means(d, n_boot=40_000, seed=3)
    values, counts = np.unique(np.round(boot, 9), return_counts=True)
    want_values, want_counts = np.unique(np.round(exact, 9), return_counts=True)
    np.testing.assert_allclose(values, want_values)
    np.testing.assert_allclose(counts / counts.sum(), want_counts / 16, atol=0.01)
    # one scene draw is shared by the picked replicates: a mean of exactly 1 comes from rows {0, 1} x scenes (0, 0)
    # (2 of 16) or rows (0, 0) x scenes (1, 1) (1 of 16): p 3/16; drawing scenes per replicate would give 3/64
    assert np.mean(np.isclose(boot, 1.0)) == pytest.approx(3 / 16, abs=0.01)


def test_bootstrap_is_seeded_and_constant_tables_have_a_point_interval():
    d = np.random.default_rng(0).normal(size=(3, 24))
    np.testing.assert_array_equal(stats.bootstrap_means(d, 500, seed=7), stats.bootstrap_means(d, 500, seed=7))
    assert not np.array_equal(stats.bootstrap_means(d, 500, seed=7), stats.bootstrap_means(d, 500, seed=8))
    row = stats.compare(np.zeros((3, 5)), np.full((3, 5), 0.25), n_boot=200)
    assert row["mean_diff"] == pytest.approx(0.25) and row["ci95"] == pytest.approx([0.25, 0.25])
    assert row["n_replicates"] == 3 and row["n_scenes"] == 5 and row["replicates_favouring"] == 3
    assert row["p"] == pytest.approx(2 / 201)  # every draw above zero: the smallest p of 200 draws


def test_compare_interval_covers_the_mean_and_excludes_zero_for_a_clear_gain():
    rng = np.random.default_rng(1)
    control = rng.normal(0.3, 0.05, size=(3, 24))
    treated = control + 0.1 + rng.normal(0, 0.02, size=(3, 24))
    row = stats.compare(control, treated, n_boot=2000, seed=0)
    lo, hi = row["ci95"]
    assert lo < row["mean_diff"] < hi and lo > 0
    null = stats.compare(control, control + rng.normal(0, 0.02, size=(3, 24)), n_boot=2000, seed=0)
    assert null["ci95"][0] < 0 < null["ci95"][1] and null["p"] > 0.05


def test_holm_known_answer():
    adj, rej = stats.holm([0.01, 0.04, 0.03, 0.005])
    # sorted 0.005, 0.01, 0.03, 0.04 x 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04 -> running max 0.02, 0.03, 0.06, 0.06
    assert adj == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert rej == [True, False, False, True]
    assert stats.holm([0.5, 0.9])[0] == pytest.approx([1.0, 1.0])
    with pytest.raises(ValueError, match="p_values"):
        stats.holm([0.1, 1.5])


def test_relative_change():
    assert stats.relative_change(0.2, 0.21) == pytest.approx(0.05)
    assert stats.relative_change(0.0, 0.0) == 0.0 and stats.relative_change(0.0, 0.1) == float("inf")
