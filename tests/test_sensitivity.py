"""Claim 2's sensitivity (analysis/sensitivity.py): each reading against a reference computed another way,
and the table recomputed from the faithful arm's committed snapshot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.stats as sps

from analysis import faithful, sensitivity, stats

ROOT = Path(__file__).resolve().parents[1]


def test_the_exact_sign_flip_test_is_scipys_exact_paired_permutation_test():
    d = np.random.default_rng(0).normal(0.4, 1.0, 9)
    reference = sps.permutation_test((d,), np.mean, permutation_type="samples", n_resamples=np.inf,
                                     alternative="two-sided").pvalue
    assert sensitivity.exact_sign_flip_p(d) == pytest.approx(reference, abs=1e-12)


def test_the_exact_two_sample_test_is_scipys_exact_independent_permutation_test():
    """Equal sides, so that scipy's two-sided p (twice the smaller tail) is the |difference| count used here."""
    rng = np.random.default_rng(1)
    x, y = rng.normal(0.5, 1, 7), rng.normal(0, 1, 7)
    reference = sps.permutation_test((x, y), lambda a, b: np.mean(a) - np.mean(b), permutation_type="independent",
                                     n_resamples=np.inf, alternative="two-sided").pvalue
    assert sensitivity.sensitivity_row(x, y)["p_permutation"] == pytest.approx(reference, abs=1e-12)


def test_each_drop_is_the_planned_test_on_the_agents_left():
    rng = np.random.default_rng(2)
    x, y = rng.normal(0.3, 0.2, 5), rng.normal(0, 0.2, 4)
    drops = sensitivity.leave_one_out(x, y)
    assert len(drops) == 9
    assert drops[0] == pytest.approx((x[1:].mean() - y.mean(), stats.welch_t_test(x[1:], y).p))
    assert drops[5] == pytest.approx((x.mean() - y[1:].mean(), stats.welch_t_test(x, y[1:]).p))
    paired = sensitivity.leave_one_out(x)
    assert len(paired) == 5 and paired[2] == pytest.approx((np.delete(x, 2).mean(), sps.ttest_1samp(np.delete(x, 2), 0).pvalue))


def test_the_bootstrap_interval_is_seeded_and_brackets_the_difference():
    rng = np.random.default_rng(3)
    x, y = rng.normal(1, 0.3, 10), rng.normal(0, 0.3, 10)
    first, again = sensitivity.bootstrap_difference_ci(x, y), sensitivity.bootstrap_difference_ci(x, y)
    assert first == again and first[0] < x.mean() - y.mean() < first[1]
    assert sensitivity.bootstrap_difference_ci(x, y, seed=4) != first


def test_holm_adjusts_each_test_over_the_rows_of_a_claim_and_counts_the_drops():
    rng = np.random.default_rng(5)
    rows = [sensitivity.sensitivity_row(rng.normal(0.3, 0.2, 6), rng.normal(0, 0.2, 6)) for _ in range(2)]
    adjusted = sensitivity.holm_rows(rows)
    for key in ("p_planned", "p_permutation", "p_rank"):
        expected = stats.holm_bonferroni([row[key] for row in rows])
        assert [row[f"{key}_holm"] for row in adjusted] == pytest.approx(list(expected))
    assert all(row["drop_count"] == 12 and "drops" not in row for row in adjusted)
    assert all(row["drop_p_low"] <= row["drop_p_high"] and row["drop_low"] <= row["difference"] <= row["drop_high"]
               for row in adjusted)


def test_the_faithful_l1_headline_recomputed_from_the_committed_snapshot():
    """The numbers the page states for claim 2's l1 row: Welch's Holm p 0.042, the exact permutation test's 0.047,
    the exact Mann-Whitney's 0.105, and each of the 20 agents dropped in turn: Holm p 0.010 to 0.091, at or above
    0.05 in 13 drops."""
    means = faithful.seed_means(pd.read_parquet(ROOT / "results" / "faithful" / "eval_episodes.parquet"))
    table = faithful.sensitivity_table(means)
    row = table[(table["claim"] == "adversarial training makes the agent robust") & (table["projection"] == "l1")].iloc[0]
    assert (round(row.p_planned_holm, 3), round(row.p_permutation_holm, 3), round(row.p_rank_holm, 3)) == (0.042, 0.047, 0.105)
    assert (round(row.drop_p_low, 3), round(row.drop_p_high, 3), row.drops_not_significant, row.drop_count) == (0.010, 0.091, 13, 20)
    assert row.boot_low < row.difference < row.boot_high
