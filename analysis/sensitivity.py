"""How much a pre-registered verdict leans on its test and on a few seeds: the same comparison of seed
means under other tests, a bootstrap interval, and every leave-one-seed-out drop (docs/method.md,
section 16, "Claim 2's sensitivity"). Added after the runs and descriptive: no verdict changes with it.

Small pure functions over arrays of seed means; `sensitivity_row` reads one comparison (two sides, or
paired sides), `holm_rows` adjusts the rows of one claim together, as the planned test is adjusted.
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.stats as sps

from analysis import stats, verdicts

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 20_261_225
EXACT_SPLITS = 200_000
"""enumerate every split up to this many (10 vs 10: C(20, 10) = 184,756)"""


def exact_sign_flip_p(differences) -> float:
    """Two-sided exact permutation p of the mean of paired differences (n,): every one of the 2^n sign
    flips, ties with the observed |mean| counted as extreme (to 1e-12)."""
    d = np.asarray(differences, dtype=float)
    signs = np.array(list(itertools.product((1.0, -1.0), repeat=d.size)))
    means = signs @ d / d.size
    observed = abs(d.mean())
    return float(np.count_nonzero(np.abs(means) >= observed - 1e-12 * max(1.0, np.abs(d).max())) / len(signs))


def bootstrap_difference_ci(x, y=None, *, n_resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                            confidence: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of mean(x) - mean(y): x (n,), y (m,) resampled each within its side;
    y None: x is already paired differences (n,), resampled as pairs. Seeded; an interval, not a test."""
    if y is None:
        return stats.bootstrap_ci(x, n_resamples=n_resamples, seed=seed, confidence=confidence)
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    rng = np.random.default_rng(seed)
    differences = (a[rng.integers(0, a.size, (n_resamples, a.size))].mean(axis=1)
                   - b[rng.integers(0, b.size, (n_resamples, b.size))].mean(axis=1))
    low, high = np.quantile(differences, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(low), float(high)


def planned_p(x, y=None) -> float:
    """The planned test's p: Welch over seed means (x (n,), y (m,)), or the paired t of differences x (y None)."""
    if y is None:
        return stats.paired_t_test(x, np.zeros_like(x)).p
    return stats.welch_t_test(x, y).p


def leave_one_out(x, y=None) -> list[tuple[float, float]]:
    """(difference, planned p) with each seed dropped in turn: each of the n + m agents (two sides), or each of
    the n seeds of paired differences (y None)."""
    a = np.asarray(x, dtype=float)
    if y is None:
        return [(float(np.delete(a, i).mean()), planned_p(np.delete(a, i))) for i in range(a.size)]
    b = np.asarray(y, dtype=float)
    drops = [(np.delete(a, i), b) for i in range(a.size)] + [(a, np.delete(b, j)) for j in range(b.size)]
    return [(float(left.mean() - right.mean()), planned_p(left, right)) for left, right in drops]


def sensitivity_row(x, y=None) -> dict:
    """One comparison under the other readings, before Holm: the planned test's p, the exact permutation p
    (every split of the 2 sides, or every sign flip of paired differences), the exact rank test's p
    (Mann-Whitney, or Wilcoxon's signed rank), the bootstrap interval, and the leave-one-out drops.

    x, y: the two sides' seed means (n,) and (m,); y None: x holds paired differences (n,)."""
    a = np.asarray(x, dtype=float)
    if y is None:
        permutation = exact_sign_flip_p(a)
        rank = float(sps.wilcoxon(a, method="exact").pvalue)
        difference = float(a.mean())
    else:
        b = np.asarray(y, dtype=float)
        permutation = stats.permutation_test_means(a, b, max_exact=EXACT_SPLITS)
        rank = float(sps.mannwhitneyu(a, b, alternative="two-sided", method="exact").pvalue)
        difference = float(a.mean() - b.mean())
    low, high = bootstrap_difference_ci(a, y)
    return {"difference": difference, "p_planned": planned_p(a, y), "p_permutation": permutation, "p_rank": rank,
            "boot_low": low, "boot_high": high, "drops": leave_one_out(a, y)}


def holm_rows(rows: list[dict]) -> list[dict]:
    """Holm over the rows of one claim (l1 and l2), for each test as the plan adjusts its own; each drop's p is
    adjusted with the other rows' undropped p. Adds p_*_holm, the drops' difference and Holm-p range, and how
    many drops leave Holm's p at or above alpha."""
    out = [dict(row) for row in rows]
    for key in ("p_planned", "p_permutation", "p_rank"):
        for row, adjusted in zip(out, verdicts.holm([row[key] for row in rows])):
            row[f"{key}_holm"] = adjusted
    for i, row in enumerate(out):
        others = [other["p_planned"] for j, other in enumerate(rows) if j != i]
        adjusted = [verdicts.holm([p, *others])[0] for _, p in row["drops"]]
        differences = [difference for difference, _ in row["drops"]]
        row.update(drop_low=min(differences), drop_high=max(differences), drop_p_low=min(adjusted),
                   drop_p_high=max(adjusted), drops_not_significant=sum(p >= verdicts.ALPHA for p in adjusted),
                   drop_count=len(adjusted))
        del row["drops"]
    return out
