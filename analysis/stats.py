"""Statistics for the reproduction study, as small pure functions over numpy arrays.

Style follows rliable: shapes in the docstrings, every random procedure takes an
explicit ``seed`` (an int, a ``numpy.random.SeedSequence`` or a
``numpy.random.Generator``), nothing touches the global RNG, no IO, no plotting.

With 7 seeds per agent kind, the seed is the unit of replication: seed-level
comparisons use the exact permutation test of seed means (C(14, 7) = 3432 splits); Welch's
t-test and Mann-Whitney U compare pooled episodes (these trained agents, not the method);
the percentile bootstrap gives intervals, not tests (see docs/method.md, "Statistics"), and
``minimum_detectable_effect`` states what 7 vs 7 can resolve at all.
"""

from __future__ import annotations

import itertools
import math
import zlib
from typing import Callable, NamedTuple, Union

import numpy as np
from scipy import optimize
from scipy import stats as sps

SeedLike = Union[int, np.integer, np.random.SeedSequence, np.random.Generator]

# Upper bound on the number of float64 elements materialised at once by the
# resampling routines (2**22 elements = 32 MiB).
_CHUNK_ELEMENTS = 2**22


# --------------------------------------------------------------------------- helpers


def _rng(seed: SeedLike) -> np.random.Generator:
    """A Generator from an explicit seed; ``None`` is refused (results must be reproducible)."""
    if seed is None:
        raise ValueError("seed must be given explicitly (int, SeedSequence or Generator), not None")
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def _sample(x, name: str = "x", min_size: int = 1) -> np.ndarray:
    """x as a finite 1-D float64 array of at least ``min_size`` elements."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if a.size < min_size:
        raise ValueError(f"{name} needs at least {min_size} element(s), got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return a


def _check_confidence(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    return float(confidence)


def _chunks(total: int, size_each: int):
    """Consecutive (start, stop) blocks of ``total`` items, each block <= _CHUNK_ELEMENTS elements."""
    step = max(1, _CHUNK_ELEMENTS // max(1, size_each))
    for start in range(0, total, step):
        yield start, min(total, start + step)


def _count_less_ties(x: np.ndarray, y: np.ndarray) -> tuple[int, int, int]:
    """(#pairs x > y, #pairs x == y, #pairs x < y) over all n*m pairs, by sorting y."""
    ys = np.sort(y)
    left = np.searchsorted(ys, x, side="left")  # per x_i: number of y < x_i
    right = np.searchsorted(ys, x, side="right")  # per x_i: number of y <= x_i
    greater = int(left.sum())
    ties = int((right - left).sum())
    less = x.size * y.size - greater - ties
    return greater, ties, less


# --------------------------------------------------------------------------- curves


def moving_average(x, window: int) -> np.ndarray:
    """Trailing moving average in 'valid' mode along the last axis.

    x: shape (n,) or (k, n) (any leading shape works). Returns shape (..., n - window + 1)
    whose element i is mean(x[..., i : i + window]). Raises ValueError unless 1 <= window <= n.
    """
    a = np.asarray(x, dtype=np.float64)
    if a.ndim < 1:
        raise ValueError("x must have at least one dimension")
    if isinstance(window, bool) or int(window) != window:
        raise ValueError(f"window must be an integer, got {window!r}")
    window = int(window)
    n = a.shape[-1]
    if window < 1 or window > n:
        raise ValueError(f"window must satisfy 1 <= window <= n = {n}, got {window}")
    return np.lib.stride_tricks.sliding_window_view(a, window, axis=-1).mean(axis=-1)


def convergence_episode(curve, episodes, *, tolerance: float = 0.05):
    """First episode from which the curve stays within tolerance * |final| of its final level.

    curve, episodes: shape (n,). final = curve[-1]. Returns episodes[i] for the smallest i with
    all(|curve[i:] - final| <= tolerance * |final|). Since the last point always qualifies, the
    answer exists; if final == 0 the band has zero width and only exact equality counts.
    Typically ``curve`` is the seed-mean training reward after ``moving_average(., 100)`` and
    ``episodes`` the episode index of each window's last episode.
    """
    c = _sample(curve, "curve")
    e = np.asarray(episodes)
    if e.shape != c.shape:
        raise ValueError(f"curve and episodes must have equal shape, got {c.shape} and {e.shape}")
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    final = c[-1]
    outside = np.flatnonzero(np.abs(c - final) > tolerance * abs(final))
    i = 0 if outside.size == 0 else int(outside[-1]) + 1
    return e[i].item()


def bootstrap_curve_band(
    curves, *, n_resamples: int = 2000, confidence: float = 0.95, seed: SeedLike = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Pointwise percentile bootstrap band for the seed-mean of a family of curves.

    curves: shape (n_seeds, n_points). Each resample draws n_seeds seeds (rows) with
    replacement and averages them; the band is the (1 - confidence)/2 and (1 + confidence)/2
    quantiles across resamples at every point. Returns (low, high), each shape (n_points,).
    Vectorised: the resamples are a (n_resamples, n_seeds) weight matrix applied to blocks of
    columns, so there is no python loop over points.
    """
    c = np.asarray(curves, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] < 1:
        raise ValueError(f"curves must have shape (n_seeds, n_points), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("curves contain NaN or infinite values")
    q = _check_confidence(confidence)
    k, p = c.shape
    idx = _rng(seed).integers(0, k, size=(n_resamples, k))
    weights = (idx[:, :, None] == np.arange(k)).sum(axis=1) / k  # (n_resamples, n_seeds)
    low, high = np.empty(p), np.empty(p)
    for start, stop in _chunks(p, n_resamples):
        means = weights @ c[:, start:stop]  # (n_resamples, block)
        low[start:stop], high[start:stop] = np.quantile(means, [(1 - q) / 2, (1 + q) / 2], axis=0)
    return low, high


# --------------------------------------------------------------------------- summaries


def iqm(x, axis=None):
    """Interquartile mean: mean of the middle 50% (scipy.stats.trim_mean(x, 0.25), as rliable).

    x: any shape; axis=None flattens (rliable's convention), otherwise reduces that axis.
    int(0.25 * n) values are trimmed from each end.
    """
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        raise ValueError("iqm of an empty array")
    return sps.trim_mean(a, 0.25, axis=axis)


class Summary(NamedTuple):
    n: int
    mean: float
    std: float  # ddof=1; NaN for n == 1
    median: float
    iqm: float
    min: float
    max: float


def describe(x) -> Summary:
    """n, mean, std (ddof=1), median, IQM, min and max of a 1-D sample x of shape (n,)."""
    a = _sample(x)
    std = float(a.std(ddof=1)) if a.size > 1 else math.nan
    return Summary(
        n=int(a.size),
        mean=float(a.mean()),
        std=std,
        median=float(np.median(a)),
        iqm=float(iqm(a)),
        min=float(a.min()),
        max=float(a.max()),
    )


def bootstrap_ci(
    x,
    statistic: Callable = np.mean,
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: SeedLike = 0,
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval (low, high) of statistic(x), x of shape (n,).

    Resamples x with replacement n_resamples times. ``statistic`` is called as
    statistic(samples, axis=-1) on a (rows, n) block when it accepts ``axis`` (numpy reductions,
    ``iqm``), otherwise once per resample on shape (n,). Deterministic given ``seed``.
    An interval, not a test: "the CI excludes 0" over-rejects at 7 seeds (docs/method.md, "Statistics").
    """
    a = _sample(x)
    q = _check_confidence(confidence)
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    rng = _rng(seed)
    n = a.size
    values = np.empty(n_resamples)
    for start, stop in _chunks(n_resamples, n):
        samples = a[rng.integers(0, n, size=(stop - start, n))]
        try:
            v = np.asarray(statistic(samples, axis=-1), dtype=np.float64)
            if v.shape != (stop - start,):
                raise TypeError
        except TypeError:
            v = np.array([statistic(row) for row in samples], dtype=np.float64)
        values[start:stop] = v
    low, high = np.quantile(values, [(1 - q) / 2, (1 + q) / 2])
    return float(low), float(high)


# --------------------------------------------------------------------------- tests


class TTestResult(NamedTuple):
    t: float
    p: float


def welch_t_test(x, y) -> TTestResult:
    """Welch's two-sided t-test (unequal variances), x shape (n,), y shape (m,), n, m >= 2."""
    a, b = _sample(x, "x", 2), _sample(y, "y", 2)
    res = sps.ttest_ind(a, b, equal_var=False)
    return TTestResult(float(res.statistic), float(res.pvalue))


def mean_t_interval(x, *, confidence: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high) of x (n,), n >= 2: Student's t-interval of the mean (n - 1 degrees of
    freedom), e.g. of paired differences over seeds."""
    a = _sample(x, "x", 2)
    half = float(sps.t.ppf(0.5 + _check_confidence(confidence) / 2, a.size - 1) * a.std(ddof=1) / np.sqrt(a.size))
    mean = float(a.mean())
    return mean, mean - half, mean + half


def welch_interval(x, y, *, confidence: float = 0.95) -> tuple[float, float, float]:
    """(mean(x) - mean(y), low, high): the Welch-Satterthwaite t-interval of a difference of means,
    x (n,), y (m,), n, m >= 2 (the interval that goes with welch_t_test)."""
    a, b = _sample(x, "x", 2), _sample(y, "y", 2)
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = float(np.sqrt(va + vb))
    df = (va + vb) ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1)) if se > 0 else float(a.size + b.size - 2)
    half = float(sps.t.ppf(0.5 + _check_confidence(confidence) / 2, df)) * se
    difference = float(a.mean() - b.mean())
    return difference, difference - half, difference + half


def paired_t_test(x, y) -> TTestResult:
    """The two-sided paired t-test of x - y, x and y (n,) paired by position, n >= 2."""
    a, b = _sample(x, "x", 2), _sample(y, "y", 2)
    if a.shape != b.shape:
        raise ValueError(f"paired samples need the same length, got {a.size} and {b.size}")
    res = sps.ttest_rel(a, b)
    return TTestResult(float(res.statistic), float(res.pvalue))


def equivalence_verdict(low: float, high: float, margin: float) -> str:
    """The verdict of an interval [low, high] of a difference against a margin (docs/method.md,
    section 11): 'the same' inside [-margin, margin], 'differs' when it excludes 0, else 'cannot tell'."""
    if not (np.isfinite(low) and np.isfinite(high)):
        return "cannot tell"
    if -margin <= low and high <= margin:
        return "the same"
    if low > 0 or high < 0:
        return "differs"
    return "cannot tell"


class MannWhitneyResult(NamedTuple):
    u: float  # pairs with x > y, plus half the ties
    p: float  # two-sided, scipy.stats.mannwhitneyu(method='auto')
    probability_of_improvement: float  # u / (n m) = P(X > Y) + P(X = Y) / 2


def mann_whitney(x, y) -> MannWhitneyResult:
    """Mann-Whitney U of x (n,) against y (m,), with the probability of improvement of x over y.

    scipy's 'auto' method is exact when min(n, m) <= 8 and there are no ties, asymptotic
    (tie-corrected, continuity-corrected) otherwise.
    """
    a, b = _sample(x, "x"), _sample(y, "y")
    greater, ties, _ = _count_less_ties(a, b)
    u = greater + 0.5 * ties
    p = float(sps.mannwhitneyu(a, b, alternative="two-sided", method="auto").pvalue)
    return MannWhitneyResult(float(u), p, float(u / (a.size * b.size)))


def permutation_test_means(
    x, y, *, n_resamples: int = 100_000, seed: SeedLike = 0, max_exact: int = 100_000
) -> float:
    """Two-sided permutation p-value for mean(x) - mean(y); x shape (n,), y shape (m,).

    If C(n+m, n) <= max_exact every split of the pooled sample into groups of n and m is
    enumerated (7 vs 7: 3432 splits) and p = count / C(n+m, n); otherwise n_resamples random
    permutations give p = (count + 1) / (n_resamples + 1). A split counts when
    |diff| >= |observed| - tol (ties are extreme), tol = 1e-12 * max(1, max |pooled|) so that
    rounding of equal sums taken in a different order never decides the count.
    """
    a, b = _sample(x, "x"), _sample(y, "y")
    n, m = a.size, b.size
    z = np.concatenate([a, b])
    total_sum = z.sum()
    observed = a.mean() - b.mean()
    tol = 1e-12 * max(1.0, float(np.abs(z).max()))

    def extreme(sum_x: np.ndarray) -> int:
        diff = sum_x / n - (total_sum - sum_x) / m
        return int(np.count_nonzero(np.abs(diff) >= abs(observed) - tol))

    n_splits = math.comb(n + m, n)
    if n_splits <= max_exact:
        flat = itertools.chain.from_iterable(itertools.combinations(range(n + m), n))
        idx = np.fromiter(flat, dtype=np.intp, count=n_splits * n).reshape(n_splits, n)
        return extreme(z[idx].sum(axis=1)) / n_splits
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    rng = _rng(seed)
    count = 0
    for start, stop in _chunks(n_resamples, n + m):
        perm = rng.permuted(np.broadcast_to(z, (stop - start, n + m)), axis=1)
        count += extreme(perm[:, :n].sum(axis=1))
    return (count + 1) / (n_resamples + 1)


def holm_bonferroni(p_values) -> np.ndarray:
    """Holm step-down adjusted p-values, same shape and order as p_values.

    The k-th smallest of the m non-NaN p-values is multiplied by (m - k + 1), a running
    maximum makes the sequence monotone, and values are capped at 1. NaN entries stay NaN and
    do not count towards m.
    """
    p = np.asarray(p_values, dtype=np.float64)
    flat = p.ravel()
    valid = ~np.isnan(flat)
    pv = flat[valid]
    if np.any((pv < 0) | (pv > 1)):
        raise ValueError("p-values must lie in [0, 1] (or be NaN)")
    m = pv.size
    order = np.argsort(pv, kind="stable")
    adjusted_sorted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * pv[order]))
    adjusted = np.empty(m)
    adjusted[order] = adjusted_sorted
    out = np.full(flat.shape, np.nan)
    out[valid] = adjusted
    return out.reshape(p.shape)


# --------------------------------------------------------------------------- effect sizes


def cohens_d(x, y) -> float:
    """(mean x - mean y) / pooled SD, pooled SD = sqrt(((n-1) s_x^2 + (m-1) s_y^2) / (n+m-2)).

    x shape (n,), y shape (m,), n + m > 2. A zero pooled SD gives +-inf (means differ) or NaN.
    """
    a, b = _sample(x, "x"), _sample(y, "y")
    n, m = a.size, b.size
    if n + m <= 2:
        raise ValueError("cohens_d needs n + m > 2")
    ss = ((a - a.mean()) ** 2).sum() + ((b - b.mean()) ** 2).sum()
    pooled = np.sqrt(ss / (n + m - 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.float64(a.mean() - b.mean()) / pooled)


def cliffs_delta(x, y) -> float:
    """Cliff's delta P(X > Y) - P(X < Y) over all pairs, x shape (n,), y shape (m,); in [-1, 1]."""
    a, b = _sample(x, "x"), _sample(y, "y")
    greater, _, less = _count_less_ties(a, b)
    return (greater - less) / (a.size * b.size)


# --------------------------------------------------------------------------- power


def t_test_power(effect: float, n_x: int, n_y: int, *, alpha: float = 0.05) -> float:
    """Power of the two-sided two-sample (pooled-variance) t-test at a standardized effect.

    effect in pooled-SD units; noncentrality effect * sqrt(n_x n_y / (n_x + n_y)),
    df = n_x + n_y - 2; power = P(|T'| > t_{1 - alpha/2, df}) under the noncentral t.
    """
    df = n_x + n_y - 2
    if n_x < 1 or n_y < 1 or df < 1:
        raise ValueError("need n_x, n_y >= 1 and n_x + n_y > 2")
    crit = sps.t.ppf(1 - alpha / 2, df)
    nc = effect * math.sqrt(n_x * n_y / (n_x + n_y))
    return float(sps.nct.sf(crit, df, nc) + sps.nct.cdf(-crit, df, nc))


def minimum_detectable_effect(n_x: int, n_y: int, *, alpha: float = 0.05, power: float = 0.8) -> float:
    """Smallest standardized effect (pooled-SD units) detected with the given power.

    Solves t_test_power(d, n_x, n_y, alpha=alpha) = power for d > 0 with Brent's method.
    7 vs 7 at alpha 0.05, power 0.8: about 1.63.
    """
    if not 0 < alpha < 1 or not alpha < power < 1:
        raise ValueError("need 0 < alpha < power < 1")

    def gap(d: float) -> float:
        return t_test_power(d, n_x, n_y, alpha=alpha) - power

    upper = 1.0
    while gap(upper) < 0:
        upper *= 2.0
    return float(optimize.brentq(gap, 0.0, upper, xtol=1e-10))


def stable_seed(*parts) -> int:
    """A seed from names (crc32), the same in every process and independent of call order."""
    return zlib.crc32("/".join(map(str, parts)).encode())
