"""What the released experiment's tables share: the paper's nominal agent, a cell of the
evaluation, seed means and their interval."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from analysis import stats
from analysis.paper import PAPER_TABLE

PAPER_NOMINAL = {env: PAPER_TABLE[(proj, "nominal", env)][0] for proj, _, env in PAPER_TABLE if _ == "nominal"}
"""the paper's nominal agent, per environment (Table I)"""


def _ci(low: float, high: float) -> str:
    return "" if math.isnan(low) else f"[{low:.2f}, {high:.2f}]"


def _interval(values: np.ndarray, seed: int) -> tuple[float, float]:
    if len(values) < 2:
        return math.nan, math.nan
    return stats.bootstrap_ci(values, seed=seed)


def _cell(evaluation: pd.DataFrame, arm: str, kind: str, environment: str, snapshot: str) -> pd.DataFrame:
    return evaluation[(evaluation["arm"] == arm) & (evaluation["kind"] == kind)
                      & (evaluation["environment"] == environment) & (evaluation["snapshot"] == snapshot)]


def _seed_means(evaluation: pd.DataFrame, arm: str, kind: str, environment: str, snapshot: str = "final") -> pd.Series:
    return _cell(evaluation, arm, kind, environment, snapshot).groupby("seed")["return_scaled"].mean()
