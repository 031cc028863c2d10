"""The noise-trained control's page (analysis/noise.py, docs/method.md section 15): its verdict rules on
synthetic seed means that should read each of holds / does not hold / cannot tell / the same, and the whole
page on the faithful arm's committed snapshots with a synthetic control beside them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis import noise

ROOT = Path(__file__).resolve().parents[1]


def _means(shift: dict[str, float], spread: float = 0.05, seeds: int = 10) -> pd.DataFrame:
    """Seed means of the three trainings: nominal at 1.0, noise at 1.0 + shift['noise'], MAS at 1.0 + shift['mas']
    under every attack and norm, each seed jittered by a fixed pattern of sd about `spread`."""
    jitter = np.random.default_rng(0).normal(0, spread, seeds)
    rows = [{"training": training, "norm": norm, "seed": seed, "attack": attack,
             "mean": 1.0 + shift.get(training, 0.0) + jitter[(seed + i) % seeds]}
            for i, training in enumerate(noise.TRAININGS) for norm in noise.NORMS for attack in noise.ATTACKS
            for seed in range(seeds)]
    return pd.DataFrame(rows)


def _primary(claims: pd.DataFrame, norm: str = "l1") -> pd.Series:
    return claims[claims["primary"] & (claims["norm"] == norm)].iloc[0]


@pytest.mark.parametrize("shift, verdict, equivalence", [
    ({"mas": 1.0, "noise": 0.2}, "holds", "-"),  # MAS-trained well above noise-trained
    ({"mas": 0.0, "noise": 0.6}, "does not hold", "-"),  # noise-trained significantly better
    ({"mas": 0.0, "noise": 0.0}, "does not hold", "the same"),  # the same: no gain that matters
])
def test_the_verdict_rules_on_synthetic_seed_means(shift, verdict, equivalence):
    row = _primary(noise.claims_table(_means(shift)))
    assert (row.verdict, row.equivalence) == (verdict, equivalence)


def test_a_difference_inside_a_wide_interval_cannot_be_told():
    row = _primary(noise.claims_table(_means({"mas": 0.25}, spread=0.6)))
    assert row.verdict == "cannot tell" and row.equivalence == "-" and row.ci_low < 0 < 0.3 < row.ci_high


def test_unattacked_the_noise_control_is_read_as_no_loss_and_no_difference():
    claims = noise.claims_table(_means({"noise": -1.0}))
    loss = claims[(claims["claim"] == "noise training makes the agent robust") & (claims["attack"] == "none")]
    assert set(loss["expects"]) == {"no loss"} and set(loss["verdict"]) == {"does not hold"}
    same = claims[(claims["claim"] == "adversarial training beats noise training") & (claims["attack"] == "none")]
    assert set(same["expects"]) == {"no difference"}


def test_the_page_on_the_committed_arm_with_a_synthetic_control():
    """The noise-trained agents here are the arm's robust agents with their returns lowered by 0.5 (a stand-in
    built from real episodes, so every join of the page is exercised): the page must read MAS-trained minus
    noise-trained as +0.5 under every attack, and noise-trained minus nominal as the arm's own difference - 0.5."""
    faithful = ROOT / "results" / "faithful"
    arm = pd.read_parquet(faithful / "eval_episodes.parquet").assign(group="faithful")
    pushed = pd.read_parquet(faithful / "pushes_episodes.parquet")
    fake = arm[arm["kind"] != "nominal"].assign(group="noise", return_scaled=lambda f: f["return_scaled"] - 0.5)
    fake_pushes = pushed[(pushed["kind"] != "nominal") & (pushed["budget"].isna() | (pushed["budget"] == 0.25))]
    fake_pushes = fake_pushes.assign(group="noise", return_scaled=lambda f: f["return_scaled"] - 0.5)
    products = noise.outputs(pd.concat([arm, fake]), pd.concat([pushed, fake_pushes]), 20, "paper_figures/faithful")
    claims = products["noise.csv"]
    beats = claims[claims["claim"] == "adversarial training beats noise training"]
    np.testing.assert_allclose(beats["difference"], 0.5, atol=1e-9)
    assert set(beats[beats["attack"] == "mas"]["verdict"]) == {"holds"}  # sd 0.25 and 0.34: 0.5 is told at 10 seeds
    assert set(beats[beats["attack"] == "mas"]["seeds"]) == {"10 vs 10"}
    # 4 of the arm's agents have no pushes (study.plan.FAITHFUL_WITHOUT_SNAPSHOTS): fewer seeds under the push
    assert set(beats[beats["attack"] == "worst-push"]["seeds"]) == {"8 vs 8", "9 vs 9"}
    assert "**adversarial training beats noise training**" in products["noise.md"]
    assert set(products["noise_levels.csv"]["training"]) == set(noise.TRAININGS)
