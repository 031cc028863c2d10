"""LAS in the study on a smoke store: the plan's jobs (study.plan.las_jobs) run as make runs them, the
page refuses while jobs are missing, a preliminary page reads the finished budgets, and the full page
compares LAS with the MAS of the study's own evaluation on the same agents."""

import json

import pandas as pd
import pytest

from analysis import las
from analysis.cli import main as analysis_main
from study import plan
from study.cli import main
from study.config import AGENT_KINDS, LAS_ENVIRONMENTS


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    results = tmp_path_factory.mktemp("las") / "results"
    for kind in AGENT_KINDS:
        assert main(["train", "--agent", kind, "--profile", "smoke", "--episodes", "4", "--results-dir", str(results),
                     "--no-progress"]) == 0
        receipt = results / "smoke" / "receipts" / "train" / f"{kind}-seed0.json"
        assert main(["evaluate", "--profile", "smoke", "--train-receipt", str(receipt), "--results-dir", str(results),
                     "--no-progress"]) == 0
    assert analysis_main(["snapshot", "--profile", "smoke", "--results-dir", str(results)]) == 0
    return results


def test_the_plan_covers_every_las_environment_once_per_agent():
    jobs = plan.las_jobs("paper", "results")
    assert len(jobs) == 21 * len(plan.LAS_BUDGETS) and [job.budget for job in jobs[:21]] == ["1"] * 21
    per_agent = [env for job in jobs if job.name.startswith("nominal-seed0/") for env in
                 job.argv[job.argv.index("--environments") + 1:] if env.startswith("las")]
    assert sorted(per_agent) == sorted(LAS_ENVIRONMENTS)
    assert all(job.receipt.as_posix() == f"results/paper/receipts/las/{job.name}.json" for job in jobs)
    assert "LAS_RECEIPTS := results/paper/receipts/las/nominal-seed0/b1.json" in plan.make_rules("results", "paper")


def test_las_beside_mas_on_a_smoke_store(store, tmp_path):
    results, figures = store, tmp_path / "figures"
    args = ["--profile", "smoke", "--results-dir", str(results), "--figures-dir", str(figures)]
    assert analysis_main(["las", *args]) == 2  # no job done: one line, nothing written
    assert not (results / "smoke" / "las.md").exists()
    jobs = plan.las_jobs("smoke", results)
    for job in jobs:
        if job.budget == "1":
            assert main([*job.argv, "--episodes", "2", "--results-dir", str(results), "--no-progress"]) == 0
    assert analysis_main(["las", *args]) == 2
    assert analysis_main(["las", *args, "--available"]) == 0
    partial = results / "partial" / "las-available" / "smoke"
    assert (partial / "las.md").read_text().startswith("> Preliminary: budgets 1 of the plan's 1, 3, 4, 5")
    for job in jobs:
        if job.budget != "1":
            assert main([*job.argv, "--episodes", "2", "--results-dir", str(results), "--no-progress"]) == 0
    receipt = json.loads((results / "smoke/receipts/las/robust-l2-seed0/b3.json").read_text())
    assert receipt["stage"] == "las" and receipt["budget"] == 3.0
    assert set(receipt["environments"]) == {"mas-l1", "mas-l2", *(e for e in LAS_ENVIRONMENTS if "-b3-" in e)}
    assert analysis_main(["las", *args]) == 0
    episodes = pd.read_parquet(results / "smoke" / las.SNAPSHOT)
    assert len(episodes) == len(AGENT_KINDS) * (len(LAS_ENVIRONMENTS) + 2 * 3) * 2  # agents x cells x episodes
    seeds = las.seed_means(episodes, pd.read_parquet(results / "smoke" / "eval_episodes.parquet"))
    evaluation = json.loads((results / "smoke/receipts/evaluate/nominal-seed0.json").read_text())
    mas = seeds[(seeds["kind"] == "nominal") & (seeds["attack"] == "mas") & (seeds["budget"] == 1.0) & (seeds["norm"] == "l1")]
    assert mas["mean"].item() == pytest.approx(evaluation["environments"]["mas-l1"]["mean_return"] / 100, abs=1e-4)
    matched = las.setting_label("las", 1.0, 10, True)
    assert matched == "LAS H=10 matched to B=1"
    claims = pd.read_csv(results / "smoke" / "las_claims.csv")
    primary = claims[claims["primary"]]
    assert set(primary["setting"]) == {matched} and len(primary) == len(las.CLAIMS) * 2 - 2  # the boxplot claim has no matched row
    boxplot = claims[claims["claim"] == "LAS is stronger than MAS at the same --budget"]
    assert len(boxplot) == 3 * 2 * 2 and not boxplot["primary"].any()  # budgets x horizons x norms
    # one agent a kind: no interval over seeds, so Table I's claims read "cannot tell", never a guess; LAS - MAS
    # is over the 3 agents, and its verdict follows its interval
    table_one = claims[claims["claim"].isin(("the attack hurts the nominal agent", "robust agents are robust to the attack"))]
    assert set(table_one["verdict"]) == {"cannot tell"} and table_one["ci_low"].isna().all()
    versus = claims[claims["claim"].str.startswith("LAS is stronger")]
    assert (versus["agents"].astype(int) == 3).all() and versus["ci_low"].notna().all()
    assert (figures / "smoke" / "las-attacks.png").stat().st_size > 10_000
    page = (results / "smoke" / "las.md").read_bytes()
    assert analysis_main(["las", "--profile", "smoke", "--results-dir", str(results), "--figures-dir", str(figures)]) == 0
    assert (results / "smoke" / "las.md").read_bytes() == page  # from the snapshot, byte for byte
