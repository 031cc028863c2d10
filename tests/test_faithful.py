"""The faithful arm's pre-registered analysis (analysis/faithful.py) on synthetic seed means: the cells
each rule compares, the tests against scipy, Holm, and every verdict of the rule."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from analysis import faithful
from analysis.stats import paired_t_test, welch_interval
from study import plan
from study.config import AGENT_KINDS


def test_the_rules_pick_the_planned_snapshots():
    claim2 = "adversarial training makes the agent robust"
    left, right = faithful.sides(claim2, "l1", "matched")
    assert (left.snapshot, right.snapshot) == ("best-in-mas-l1", "best-in-mas-l1")  # both on the compared number
    left, right = faithful.sides(claim2, "l2", "own")
    assert (left.snapshot, right.snapshot) == ("best-in-mas-l2", "best-in-nominal")  # the old, asymmetric one
    left, right = faithful.sides("the attack hurts the nominal agent", "l1", "own")
    assert left.snapshot == right.snapshot == "best-in-nominal" and left.environment == "mas-l1"
    for claim in faithful.PRIMARY:
        for rule in faithful.RULES:
            for projection in faithful.PROJECTIONS:
                for side in faithful.sides(claim, projection, rule):
                    assert side.snapshot in plan.faithful_snapshots(side.kind), (claim, rule, side)  # evaluated


def test_the_interval_and_the_paired_test_are_scipys():
    rng = np.random.default_rng(3)
    x, y = rng.normal(1, 0.3, 10), rng.normal(0.6, 0.5, 10)
    difference, low, high = welch_interval(x, y)
    va, vb = x.var(ddof=1) / 10, y.var(ddof=1) / 10
    df = (va + vb) ** 2 / (va ** 2 / 9 + vb ** 2 / 9)
    assert (low, high) == pytest.approx(sps.t.interval(0.95, df, loc=x.mean() - y.mean(), scale=np.sqrt(va + vb)))
    assert paired_t_test(x, y).p == pytest.approx(sps.ttest_1samp(x - y, 0.0).pvalue)


def _means(effect_l1: float, effect_l2: float, noise: float = 0.05, seeds: int = 10) -> pd.DataFrame:
    """Nominal agents at 2.5 unattacked and 1.0 attacked; robust ones `effect` better under attack."""
    rng = np.random.default_rng(0)
    rows = []
    for seed in range(seeds):
        for kind in AGENT_KINDS:
            for snapshot in plan.faithful_snapshots(kind):
                for environment in ("nominal", "mas-l1", "mas-l2"):
                    value = 2.5 if environment == "nominal" else 1.0
                    if kind != "nominal" and environment == f"mas-{kind[-2:]}":
                        value += {"l1": effect_l1, "l2": effect_l2}[kind[-2:]]
                    rows.append({"kind": kind, "seed": seed, "snapshot": snapshot, "environment": environment,
                                 "return_scaled": value + rng.normal(0, noise)})
    return pd.DataFrame(rows)


def _primary(table, claim):
    rows = table[(table["claim"] == claim) & table["primary"]]
    return dict(zip(rows["projection"], rows["verdict"]))


def test_verdicts_follow_the_rule():
    table = faithful.claims_table(_means(effect_l1=1.0, effect_l2=0.0))
    assert _primary(table, "the attack hurts the nominal agent") == {"l1": "holds", "l2": "holds"}
    assert _primary(table, "adversarial training makes the agent robust") == {"l1": "holds", "l2": "does not hold"}
    assert _primary(table, "robust agents keep their nominal performance") == {"l1": "holds", "l2": "holds"}
    noisy = faithful.claims_table(_means(effect_l1=0.3, effect_l2=-0.2, noise=2.0))
    assert set(_primary(noisy, "adversarial training makes the agent robust").values()) == {"cannot tell"}
    # Holm over the two projections of a claim and rule
    rows = table[(table["claim"] == "adversarial training makes the agent robust") & (table["rule"] == "final")]
    p = sorted(rows["p"])
    assert sorted(rows["p_holm"]) == pytest.approx([min(1, 2 * p[0]), min(1, max(2 * p[0], p[1]))])
    assert len(table) == 3 * len(faithful.RULES) * 2


def test_the_page_leads_with_the_primary_rows_and_names_the_plans_commit():
    episodes = _means(effect_l1=1.0, effect_l2=0.0).assign(episode=1)
    products = faithful.outputs(episodes, results_dir=__import__("pathlib").Path("R"))
    page = products["faithful.md"]
    primary, checks = page.split("## Checks")
    assert faithful.PLAN_COMMIT in page and "## Primary analysis" in primary
    for claim, rule in faithful.PRIMARY.items():
        assert f"| {claim} | l1 | {rule} |" in primary and f"| {claim} | l2 | {rule} |" in primary
    assert "100 of 100 evaluations done" in page  # counted from the data: 10 seeds x 10 snapshots
    assert len(products["faithful.csv"]) == 3 * len(faithful.RULES) * 2


def test_the_power_table_pools_the_spread_and_reproduces_the_plans_power():
    means = _means(effect_l1=1.0, effect_l2=0.0, noise=0.3)
    power = faithful.power_table(means)
    assert set(power["claim"]) == set(faithful.PRIMARY) - {"the attack hurts the nominal agent"}  # Welch rows only
    row = power[(power["claim"] == "adversarial training makes the agent robust") & (power["projection"] == "l2")].iloc[0]
    left, right = (faithful._values(means, side).to_numpy() for side in faithful.sides(row.claim, "l2", "matched"))
    residuals = np.concatenate([left - left.mean(), right - right.mean()])
    assert row.measured_sd == pytest.approx(np.sqrt(residuals @ residuals / (len(residuals) - 2)))
    # the plan's number (docs/method.md, section 12): power 0.81 at 10 seeds a kind, spread 0.2, alpha 0.025
    assert round(row.power_planned, 2) == 0.81
    # by simulation, the power under the measured spread: the pooled t-test, 10 vs 10, at the smallest effect
    rng = np.random.default_rng(1)
    draws = rng.normal(0, row.measured_sd, (4000, 2, 10))
    p = sps.ttest_ind(draws[:, 0] + faithful.SESOI, draws[:, 1], axis=1).pvalue
    assert row.power_measured == pytest.approx((p < faithful.PLANNED_ALPHA).mean(), abs=0.03)
    page = faithful.outputs(means.assign(episode=1), results_dir=__import__("pathlib").Path("R"))["faithful.md"]
    assert "## The plan's power beside the spread measured" in page.split("## Checks")[1]


def test_the_power_table_of_one_seed_a_kind_has_no_spread_and_does_not_fail():
    power = faithful.power_table(_means(effect_l1=1.0, effect_l2=0.0, seeds=1))  # the smoke size
    assert len(power) == 4 and power["measured_sd"].isna().all() and power["power_measured"].isna().all()
    page = faithful.outputs(_means(1.0, 0.0, seeds=1).assign(episode=1), results_dir=__import__("pathlib").Path("R"))
    assert "| 1 vs 1 | 0.20 | - | - | - |" in page["faithful.md"]
