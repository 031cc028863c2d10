"""Reference tests for analysis/stats.py: answers known by hand or computed another way."""

import itertools
import math
import os
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as sps

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from analysis import stats as S  # noqa: E402

FAST = settings(max_examples=60, deadline=None)
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
small_ints = st.integers(-5, 5)


# --------------------------------------------------------------------------- moving average


def test_moving_average_matches_python_loop():
    x = np.random.default_rng(0).normal(size=37)
    for window in (1, 2, 5, 37):
        expected = [sum(x[i : i + window]) / window for i in range(len(x) - window + 1)]
        got = S.moving_average(x, window)
        assert got.shape == (len(x) - window + 1,)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_moving_average_hand_and_2d():
    np.testing.assert_allclose(S.moving_average([1, 2, 3, 4, 5], 2), [1.5, 2.5, 3.5, 4.5])
    x = np.arange(12.0).reshape(3, 4)
    got = S.moving_average(x, 3)
    assert got.shape == (3, 2)
    np.testing.assert_allclose(got, [[1, 2], [5, 6], [9, 10]])
    for row_in, row_out in zip(x, got):
        np.testing.assert_allclose(S.moving_average(row_in, 3), row_out)


@pytest.mark.parametrize("window", [0, -1, 6])
def test_moving_average_bad_window(window):
    with pytest.raises(ValueError):
        S.moving_average(np.ones(5), window)


@FAST
@given(st.lists(finite, min_size=1, max_size=40), st.data())
def test_moving_average_bounds(xs, data):
    window = data.draw(st.integers(1, len(xs)))
    got = S.moving_average(xs, window)
    assert got.shape == (len(xs) - window + 1,)
    slack = 1e-9 * (1 + max(abs(v) for v in xs))
    assert np.all(got >= min(xs) - slack) and np.all(got <= max(xs) + slack)


# --------------------------------------------------------------------------- IQM, describe


def test_iqm_hand_example():
    assert S.iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx(4.5)
    assert S.iqm([10, 0, 3, 1]) == pytest.approx(2.0)


@pytest.mark.parametrize("n", [4, 8, 28, 100])
def test_iqm_sort_and_slice(n):
    x = np.random.default_rng(n).standard_cauchy(n)
    s = np.sort(x)
    assert S.iqm(x) == pytest.approx(s[n // 4 : 3 * n // 4].mean(), rel=1e-12)


def test_iqm_axis():
    x = np.random.default_rng(3).normal(size=(5, 8))
    np.testing.assert_allclose(S.iqm(x, axis=1), [S.iqm(r) for r in x])


def test_describe():
    d = S.describe([1.0, 2.0, 3.0, 4.0])
    assert d.n == 4 and d.mean == 2.5 and d.median == 2.5 and d.iqm == 2.5
    assert d.std == pytest.approx(math.sqrt(5 / 3))
    assert (d.min, d.max) == (1.0, 4.0)
    assert math.isnan(S.describe([2.0]).std)


# --------------------------------------------------------------------------- bootstrap


def test_bootstrap_ci_deterministic_and_contains_mean():
    x = np.random.default_rng(1).normal(2.0, 1.0, size=30)
    a = S.bootstrap_ci(x, n_resamples=2000, seed=7)
    assert a == S.bootstrap_ci(x, n_resamples=2000, seed=7)
    assert a == S.bootstrap_ci(x, n_resamples=2000, seed=np.random.default_rng(7))
    assert a != S.bootstrap_ci(x, n_resamples=2000, seed=8)
    assert a[0] < x.mean() < a[1]


def test_bootstrap_ci_matches_naive_resampling():
    x = np.random.default_rng(2).exponential(size=12)
    rng = np.random.default_rng(5)
    means = x[rng.integers(0, 12, size=(500, 12))].mean(axis=1)
    expected = tuple(np.quantile(means, [0.05, 0.95]))
    assert S.bootstrap_ci(x, n_resamples=500, confidence=0.9, seed=5) == pytest.approx(expected)


def test_bootstrap_ci_narrows_with_n():
    rng = np.random.default_rng(4)
    widths = []
    for n in (10, 100, 1000):
        lo, hi = S.bootstrap_ci(rng.normal(size=n), n_resamples=2000, seed=0)
        widths.append(hi - lo)
    assert widths[0] > widths[1] > widths[2]
    assert widths[2] == pytest.approx(2 * 1.96 / math.sqrt(1000), rel=0.2)


def test_bootstrap_ci_statistic_without_axis():
    x = np.random.default_rng(6).normal(size=15)
    lo, hi = S.bootstrap_ci(x, lambda v: float(np.median(v)), n_resamples=500, seed=1)
    assert (lo, hi) == pytest.approx(S.bootstrap_ci(x, np.median, n_resamples=500, seed=1))
    assert lo <= np.median(x) <= hi


def test_bootstrap_refuses_none_seed():
    with pytest.raises(ValueError):
        S.bootstrap_ci([1.0, 2.0], seed=None)


def test_bootstrap_curve_band():
    rng = np.random.default_rng(0)
    curves = rng.normal(size=(7, 50)).cumsum(axis=1)
    lo, hi = S.bootstrap_curve_band(curves, n_resamples=1000, seed=3)
    assert lo.shape == hi.shape == (50,)
    mean = curves.mean(axis=0)
    assert np.all(lo <= mean + 1e-12) and np.all(mean <= hi + 1e-12)
    lo2, hi2 = S.bootstrap_curve_band(curves, n_resamples=1000, seed=3)
    np.testing.assert_array_equal(lo, lo2)
    np.testing.assert_array_equal(hi, hi2)
    # Same draws, computed the naive way (index rows, average, quantile per point).
    idx = np.random.default_rng(3).integers(0, 7, size=(1000, 7))
    naive = curves[idx].mean(axis=1)
    np.testing.assert_allclose(lo, np.quantile(naive, 0.025, axis=0), atol=1e-10)
    np.testing.assert_allclose(hi, np.quantile(naive, 0.975, axis=0), atol=1e-10)


def test_curve_band_single_point_matches_bootstrap_of_mean():
    col = np.random.default_rng(9).normal(size=7)
    lo, hi = S.bootstrap_curve_band(col[:, None], n_resamples=800, seed=2)
    assert (lo[0], hi[0]) == pytest.approx(S.bootstrap_ci(col, n_resamples=800, seed=2))


# --------------------------------------------------------------------------- Welch


def test_welch_against_hand_formula():
    x = np.array([2.1, 2.5, 1.9, 2.8, 2.2, 2.6, 3.0])
    y = np.array([0.5, 1.9, -0.8, 1.2, 0.3, 2.4, 0.1])
    n, m = len(x), len(y)
    vx, vy = x.var(ddof=1) / n, y.var(ddof=1) / m
    t = (x.mean() - y.mean()) / math.sqrt(vx + vy)
    df = (vx + vy) ** 2 / (vx**2 / (n - 1) + vy**2 / (m - 1))
    p = 2 * sps.t.sf(abs(t), df)
    res = S.welch_t_test(x, y)
    assert res.t == pytest.approx(t, rel=1e-12)
    assert res.p == pytest.approx(p, rel=1e-10)
    t_, p_ = S.welch_t_test(y, x)
    assert t_ == pytest.approx(-t) and p_ == pytest.approx(p)


# --------------------------------------------------------------------------- Mann-Whitney


def brute_u(x, y):
    return sum((a > b) + 0.5 * (a == b) for a in x for b in y)


def test_mann_whitney_u_with_ties():
    x, y = [1, 2, 2, 3, 5], [2, 2, 4, 0]
    res = S.mann_whitney(x, y)
    # x=1: 1 win; each x=2: 1 win + 2 ties; x=3: 3 wins; x=5: 4 wins -> 1 + 2*2 + 3 + 4 = 12
    assert res.u == brute_u(x, y) == 12.0
    assert res.probability_of_improvement == pytest.approx(12.0 / 20)
    assert res.p == pytest.approx(sps.mannwhitneyu(x, y, method="asymptotic").pvalue)


@FAST
@given(st.lists(small_ints, min_size=1, max_size=12), st.lists(small_ints, min_size=1, max_size=12))
def test_mann_whitney_u_brute_force(x, y):
    res = S.mann_whitney(x, y)
    assert res.u == brute_u(x, y)
    assert 0.0 <= res.p <= 1.0


@pytest.mark.parametrize(
    "x, y",
    [([0.3, 1.7, 2.2], [0.1, 0.9, 1.1, 3.4]), ([5.0, 6.0, 7.0, 8.0], [1.0, 2.0, 3.0]),
     ([1.5, 4.5, 2.5, 3.3, 0.2], [0.7, 2.9, 3.9, 1.2, 0.4])],
)
def test_mann_whitney_p_exact_permutation(x, y):
    z, n = x + y, len(x)
    us = []
    for chosen in itertools.combinations(range(len(z)), n):
        xs = [z[i] for i in chosen]
        ys = [z[i] for i in range(len(z)) if i not in chosen]
        us.append(brute_u(xs, ys))
    us = np.array(us)
    u = brute_u(x, y)
    p = min(1.0, 2 * min(np.mean(us >= u), np.mean(us <= u)))
    res = S.mann_whitney(x, y)
    assert res.p == pytest.approx(p, rel=1e-9)
    assert res.p == pytest.approx(sps.mannwhitneyu(x, y, method="exact").pvalue)


# --------------------------------------------------------------------------- permutation test


def brute_permutation_p(x, y):
    z, n, m = list(x) + list(y), len(x), len(y)
    obs = abs(sum(x) / n - sum(y) / m)
    count = total = 0
    for chosen in itertools.combinations(range(n + m), n):
        chosen_set = set(chosen)
        xs = [z[i] for i in chosen]
        ys = [z[i] for i in range(n + m) if i not in chosen_set]
        total += 1
        count += abs(sum(xs) / n - sum(ys) / m) >= obs - 1e-12
    return count / total


@pytest.mark.parametrize(
    "x, y",
    [([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]), ([0.0, 0.0, 1.0], [1.0, 2.0]),
     ([2.1, 2.5, 1.9, 2.8, 2.2, 2.6, 3.0], [0.5, 1.9, -0.8, 1.2, 0.3, 2.4, 0.1]),
     ([1, 2, 2, 3, 3, 3, 4], [2, 3, 3, 4, 4, 5, 5])],
)
def test_permutation_exact_against_brute_force(x, y):
    assert S.permutation_test_means(x, y) == pytest.approx(brute_permutation_p(x, y), abs=1e-15)


def test_permutation_hand_values():
    assert S.permutation_test_means([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]) == 1.0
    # Totally separated 7 vs 7: only the observed split and its mirror are as extreme.
    x, y = np.arange(7.0) + 100, np.arange(7.0)
    assert S.permutation_test_means(x, y) == pytest.approx(2 / 3432)


def test_permutation_monte_carlo_close_to_exact():
    rng = np.random.default_rng(11)
    x, y = rng.normal(size=7), rng.normal(0.8, 1, size=7)
    exact = S.permutation_test_means(x, y)
    mc = S.permutation_test_means(x, y, n_resamples=20_000, seed=1, max_exact=100)
    assert mc == pytest.approx(exact, abs=0.015)
    assert mc == S.permutation_test_means(x, y, n_resamples=20_000, seed=1, max_exact=100)
    separated = S.permutation_test_means(np.arange(7.0) + 100, np.arange(7.0), n_resamples=999, max_exact=0)
    assert 0 < separated <= 3 / 1000


# --------------------------------------------------------------------------- Holm


def test_holm_hand_example():
    np.testing.assert_allclose(S.holm_bonferroni([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
    got = S.holm_bonferroni([0.01, np.nan, 0.04, 0.03, 0.005])
    assert np.isnan(got[1])
    np.testing.assert_allclose(got[[0, 2, 3, 4]], [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(S.holm_bonferroni([0.5, 0.6]), [1.0, 1.0])
    assert S.holm_bonferroni([]).shape == (0,)


@FAST
@given(st.lists(st.one_of(st.floats(0, 1), st.just(float("nan"))), min_size=1, max_size=20))
def test_holm_properties(ps):
    p = np.array(ps)
    adj = S.holm_bonferroni(p)
    nan = np.isnan(p)
    np.testing.assert_array_equal(np.isnan(adj), nan)
    assert np.all(adj[~nan] >= p[~nan]) and np.all(adj[~nan] <= 1.0)
    order = np.argsort(p[~nan], kind="stable")
    assert np.all(np.diff(adj[~nan][order]) >= 0)  # monotone in the raw p-values
    m = int((~nan).sum())
    assert np.all(adj[~nan] <= np.minimum(1.0, m * p[~nan]) + 1e-15)  # never beyond Bonferroni


# --------------------------------------------------------------------------- effect sizes


def test_cohens_d_hand():
    # means 3 and 5, both variances 2.5 (ddof=1): pooled sd sqrt(2.5).
    assert S.cohens_d([1, 2, 3, 4, 5], [3, 4, 5, 6, 7]) == pytest.approx(-2 / math.sqrt(2.5))
    # unequal sizes: x var 1 (n=3), y var 8 (n=2): pooled sqrt((2*1 + 1*8)/3) = sqrt(10/3).
    assert S.cohens_d([1, 2, 3], [6, 10]) == pytest.approx((2 - 8) / math.sqrt(10 / 3))


def test_cliffs_delta_hand():
    assert S.cliffs_delta([1, 2, 3], [1, 2, 3]) == 0.0
    assert S.cliffs_delta([4, 5], [1, 2, 3]) == 1.0
    # pairs: x=2 vs (1,2,3): +1,0,-1; x=3: +1,+1,0 -> (3 - 1)/6
    assert S.cliffs_delta([2, 3], [1, 2, 3]) == pytest.approx(2 / 6)


@FAST
@given(st.lists(small_ints, min_size=1, max_size=15), st.lists(small_ints, min_size=1, max_size=15))
def test_cliffs_delta_antisymmetric_and_consistent(x, y):
    d = S.cliffs_delta(x, y)
    assert d == pytest.approx(-S.cliffs_delta(y, x), abs=1e-15)
    assert -1 <= d <= 1
    brute = sum(np.sign(a - b) for a in x for b in y) / (len(x) * len(y))
    assert d == pytest.approx(brute, abs=1e-12)
    # probability of improvement = (1 + delta) / 2
    assert S.mann_whitney(x, y).probability_of_improvement == pytest.approx((1 + d) / 2, abs=1e-12)


# --------------------------------------------------------------------------- power


def test_mde_seven_vs_seven():
    d = S.minimum_detectable_effect(7, 7)
    assert 1.55 <= d <= 1.70
    df, nc = 12, d * math.sqrt(7 * 7 / 14)
    crit = sps.t.ppf(0.975, df)
    assert sps.nct.sf(crit, df, nc) + sps.nct.cdf(-crit, df, nc) == pytest.approx(0.8, abs=1e-8)
    assert S.t_test_power(d, 7, 7) == pytest.approx(0.8, abs=1e-8)


def test_mde_by_simulation():
    d = S.minimum_detectable_effect(7, 7)
    rng = np.random.default_rng(0)
    reps = 20_000
    x = rng.normal(d, 1, size=(reps, 7))
    y = rng.normal(0, 1, size=(reps, 7))
    p = sps.ttest_ind(x, y, axis=1).pvalue
    assert np.mean(p < 0.05) == pytest.approx(0.8, abs=0.012)


def test_mde_decreases_with_n_and_power_sane():
    mdes = [S.minimum_detectable_effect(n, n) for n in (3, 5, 7, 10, 20, 50)]
    assert all(a > b for a, b in zip(mdes, mdes[1:]))
    assert S.minimum_detectable_effect(50, 50) == pytest.approx(2.8 / math.sqrt(25), rel=0.03)
    assert S.minimum_detectable_effect(7, 7, power=0.9) > S.minimum_detectable_effect(7, 7)
    assert S.t_test_power(0.0, 7, 7) == pytest.approx(0.05)


# --------------------------------------------------------------------------- convergence


def test_convergence_episode_hand():
    curve = np.array([0.0, 1.0, 2.0, 1.9, 2.4, 2.05, 1.96, 2.0])
    episodes = np.arange(100, 900, 100)
    # final 2.0, band +-0.1: index 4 (2.4) is the last point outside -> index 5 -> episode 600
    assert S.convergence_episode(curve, episodes) == 600
    assert S.convergence_episode(curve, episodes, tolerance=0.25) == 300
    assert S.convergence_episode(np.full(5, 3.0), np.arange(5)) == 0
    assert S.convergence_episode([1.0, 5.0], [10, 20]) == 20
    with pytest.raises(ValueError):
        S.convergence_episode([1.0, 2.0], [1, 2, 3])


def test_convergence_on_moving_average_of_noisy_curve():
    rng = np.random.default_rng(0)
    episodes = np.arange(1, 3001)
    true = 2.5 * (1 - np.exp(-episodes / 300.0))
    smooth = S.moving_average(true + rng.normal(0, 0.05, size=true.size), 100)
    ep = S.convergence_episode(smooth, episodes[99:])
    # noiseless level is within 5% of 2.5 from about episode 300 * ln(20) + window lag ~ 950
    assert 700 <= ep <= 1300
