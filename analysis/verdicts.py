"""Comparisons over seeds and the words of their verdicts, one rule for every page that says
"holds", "does not hold" or "cannot tell" (docs/method.md, sections 12 and 13).

A comparison is of seed means: one number per agent, so that the unit of the test is the agent and
never the episode. `compare` gives the difference, its 95% t-interval and the test's p; `holm`
adjusts the p of the rows of one claim; `verdict` reads a row by the direction the claim expects.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from analysis import stats

SESOI = 0.3
"""the smallest difference in return / 100 that matters"""
ALPHA = 0.05
EXPECTS = ("increase", "decrease", "no loss", "no difference")
"""what a claim says of its difference (left - right): it is positive; negative; not below -SESOI;
inside (-SESOI, +SESOI)"""


def compare(x: pd.Series, y: pd.Series | None = None, *, paired: bool = False) -> dict:
    """Seed means x (and y) -> {difference, ci_low, ci_high, p, test}: x - y with its 95% t-interval and
    two-sided p; Welch over seed means, the paired t over the seeds x and y share (`paired`), or the
    one-sample t of x against 0 (y None: x is already a per-agent difference). NaN where a side has
    fewer than 2 agents. x, y: indexed by seed (paired) or anything (Welch)."""
    if y is None:
        values = pd.Series(x).dropna().to_numpy(float)
        ok = len(values) >= 2
        difference, low, high = stats.mean_t_interval(values) if ok else (np.nan,) * 3
        p = stats.paired_t_test(values, np.zeros_like(values)).p if ok else np.nan
        return {"difference": difference, "ci_low": low, "ci_high": high, "p": p, "test": "one-sample t over agents"}
    if paired:
        both = pd.concat([x, y], axis=1, keys=["x", "y"]).dropna()
        ok = len(both) >= 2
        difference, low, high = stats.mean_t_interval(both["x"] - both["y"]) if ok else (np.nan,) * 3
        p = stats.paired_t_test(both["x"], both["y"]).p if ok else np.nan
        return {"difference": difference, "ci_low": low, "ci_high": high, "p": p, "test": "paired t over seeds"}
    x, y = pd.Series(x).dropna(), pd.Series(y).dropna()
    ok = len(x) >= 2 and len(y) >= 2
    difference, low, high = stats.welch_interval(x, y) if ok else (np.nan,) * 3
    p = stats.welch_t_test(x, y).p if ok else np.nan
    return {"difference": difference, "ci_low": low, "ci_high": high, "p": p, "test": "Welch over seed means"}


def holm(p_values) -> list[float]:
    """Holm's adjustment of the finite p of one claim's rows; NaN stays NaN."""
    p_values = [float(p) for p in p_values]
    finite = [i for i, p in enumerate(p_values) if np.isfinite(p)]
    adjusted = [np.nan] * len(p_values)
    for i, value in zip(finite, stats.holm_bonferroni([p_values[i] for i in finite]) if finite else []):
        adjusted[i] = float(value)
    return adjusted


def verdict(expects: str, difference: float, low: float, high: float, p_holm: float) -> str:
    """The reading of one row whose claim `expects` (EXPECTS) its difference, by the rules of
    docs/method.md, section 12 (section 13 for "no difference")."""
    if expects == "no difference":
        if not np.isfinite(low):
            return "cannot tell"
        if -SESOI < low and high < SESOI:
            return "holds"
        if low > SESOI or high < -SESOI:
            return "does not hold"
        return "cannot tell"
    if not np.isfinite(p_holm):
        return "cannot tell"
    if expects == "no loss":
        if low > -SESOI:
            return "holds"
        if p_holm < ALPHA and difference < -SESOI:
            return "does not hold"
        return "cannot tell"
    if expects not in EXPECTS:
        raise ValueError(f"unknown expectation {expects!r}; known: {', '.join(EXPECTS)}")
    sign = 1.0 if expects == "increase" else -1.0
    if p_holm < ALPHA and sign * difference > 0:
        return "holds"
    if (p_holm < ALPHA and sign * difference < 0) or (sign > 0 and high < SESOI) or (sign < 0 and low > -SESOI):
        return "does not hold"
    return "cannot tell"
