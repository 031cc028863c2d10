"""The budget sweep and the fixed pushes on a smoke store: every (agent, budget) cell, the thresholds,
the worst pushes, the figures."""

import json

import pandas as pd
import pytest

from analysis import pushes, sweep
from analysis.cli import main as analysis_main
from study import tracking
from study.cli import main
from study import plan
from study.config import AGENT_KINDS, PUSH_ENVIRONMENTS, SELECT_ENV_SEED
from study.plan import SWEEP_ENVIRONMENTS


def test_sweep_and_pushes_on_a_smoke_store(tmp_path):
    results, figures = tmp_path / "results", tmp_path / "figures"
    for kind in AGENT_KINDS:
        assert main(["train", "--agent", kind, "--profile", "smoke", "--episodes", "4", "--results-dir", str(results),
                     "--no-progress"]) == 0
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 2  # nothing swept yet: one clear line, nothing written
    assert not (results / "smoke" / "sweep.md").exists()
    for kind in AGENT_KINDS:
        receipt = results / "smoke" / "receipts" / "train" / f"{kind}-seed0.json"
        for budget in [b for b in sweep.BUDGETS if b not in (0, sweep.STUDY_BUDGET)]:
            assert main(["evaluate", "--profile", "smoke", "--train-receipt", str(receipt), "--sweep",
                         "--attack.budget", str(budget), "--environments", *SWEEP_ENVIRONMENTS, "--episodes", "2",
                         "--results-dir", str(results), "--no-progress"]) == 0
    # sweep runs never enter the study's own evaluation cells
    assert not tracking.finished_runs("smoke", "evaluate", results)
    # its points at budgets 0 and 1 are the study's evaluation, so without it the sweep is incomplete
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 2
    for kind in AGENT_KINDS:
        receipt = results / "smoke" / "receipts" / "train" / f"{kind}-seed0.json"
        assert main(["evaluate", "--profile", "smoke", "--train-receipt", str(receipt), "--episodes", "2",
                     "--environments", "nominal", *SWEEP_ENVIRONMENTS, "--results-dir", str(results),
                     "--no-progress"]) == 0
    receipt = json.loads((results / "smoke/receipts/sweep/nominal-seed0/b0.5.json").read_text())
    assert receipt["budget"] == 0.5 and set(receipt["environments"]) == {"mas-l1", "mas-l2", "random-full-l1",
                                                                         "random-full-l2"}
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 0
    table = pd.read_csv(results / "smoke" / "sweep.csv")
    assert len(table) == len(AGENT_KINDS) * 2 * 2 * len(sweep.BUDGETS)  # kinds x attacks x norms x budgets
    untrained = table[(table["kind"] == "nominal") & (table["budget"] == 0)]
    assert (untrained["mean"] < 1.0).all() and (untrained["budget_below_1"] == 0).all()  # 4 episodes of training
    evaluation = json.loads((results / "smoke/receipts/evaluate/nominal-seed0.json").read_text())
    point = table[(table["kind"] == "nominal") & (table["attack"] == "mas") & (table["norm"] == "l1")
                  & (table["budget"] == 1.0)]["mean"].item()
    assert point == pytest.approx(evaluation["environments"]["mas-l1"]["mean_return"] / 100, abs=1e-4)
    assert (figures / "smoke" / "robustness-curves.png").stat().st_size > 10_000
    first = (results / "smoke" / "sweep.md").read_bytes()
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 0
    assert (results / "smoke" / "sweep.md").read_bytes() == first  # from the snapshot, byte for byte
    # a preliminary look at some seeds writes apart and says so; the full outputs stay as they were
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results), "--figures-dir", str(figures),
                          "--seeds", "0"]) == 0
    preliminary = (results / "partial" / "seeds-0" / "smoke" / "sweep.md").read_text()
    assert preliminary.startswith("> Preliminary: seeds [0] of the profile's [0] (`--seeds`)")
    assert preliminary.split("\n", 2)[2].encode() == first  # the same seeds: the same tables
    assert (figures / "partial" / "seeds-0" / "smoke" / "robustness-curves.png").exists()
    assert (results / "smoke" / "sweep.md").read_bytes() == first
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results), "--seeds", "5"]) == 2

    # the fixed pushes beside the sweep: refused while jobs are missing, then every push on the test and
    # the selection episodes, the worst push chosen on the selection episodes
    assert analysis_main(["pushes", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 2
    assert not (results / "smoke" / "pushes.md").exists()
    jobs = plan.pushes_jobs("smoke", results)
    for job in jobs:
        argv = [*job.argv, "--episodes", "2", "--selection-episodes", "2", "--results-dir", str(results), "--no-progress"]
        assert main(argv) == 0
        if job is jobs[len(AGENT_KINDS)]:  # every job of the first budget done, one of the next
            assert analysis_main(["pushes", "--profile", "smoke", "--results-dir", str(results),
                                  "--figures-dir", str(figures)]) == 2
            assert analysis_main(["pushes", "--profile", "smoke", "--results-dir", str(results),
                                  "--figures-dir", str(figures), "--available"]) == 0
            preliminary = (results / "partial" / "pushes-available" / "smoke" / "pushes.md").read_text()
            assert preliminary.startswith(f"> Preliminary: budgets {plan.PUSH_BUDGETS[0]} of ")
            assert not (results / "smoke" / "pushes.md").exists()
    receipt = json.loads((results / "smoke/receipts/pushes/robust-l1-seed0/b0.25.json").read_text())
    assert receipt["stage"] == "pushes" and receipt["budget"] == 0.25
    assert set(receipt["environments"]) == {*PUSH_ENVIRONMENTS, *(f"{env}-s{SELECT_ENV_SEED}" for env in PUSH_ENVIRONMENTS)}
    store = tracking.client(results)
    selection_run = receipt["environments"][f"push03-l2-s{SELECT_ENV_SEED}"]["run_id"]
    assert store.get_run(selection_run).data.params["env_seed"] == str(SELECT_ENV_SEED)
    assert analysis_main(["pushes", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 0
    episodes = pd.read_parquet(results / "smoke" / "pushes_episodes.parquet")
    assert len(episodes) == len(AGENT_KINDS) * len(plan.PUSH_BUDGETS) * len(PUSH_ENVIRONMENTS) * (2 + 2)
    worst = pushes.worst_pushes(pushes.direction_means(episodes))
    chosen = episodes[(episodes["episodes"] == "selection")].groupby(
        ["kind", "seed", "budget", "norm", "direction"])["return_scaled"].mean()
    for row in worst.itertuples():  # the lowest selection mean, whatever the test episodes say
        assert row.selection == pytest.approx(chosen.loc[(row.kind, row.seed, row.budget, row.norm)].min())
    claims = pd.read_csv(results / "smoke" / "pushes_claims.csv")
    by_kind = claims[claims["claim"] != "MAS is near the strongest attack of its budget"]
    unsurvivable = (by_kind["budget"] >= pushes.INFEASIBLE_BUDGET) & (by_kind["claim"] == "robust agents are robust to the threat model")
    assert by_kind[unsurvivable]["verdict"].str.startswith("not read: the ball holds a push no policy survives").all()
    assert (by_kind[~unsurvivable]["verdict"] == "cannot tell").all()  # one seed a kind: no test over seeds can decide
    pooled = claims[claims["claim"] == "MAS is near the strongest attack of its budget"]
    assert (pooled["agents"].astype(int) == len(AGENT_KINDS)).all()  # MAS against the worst push: every agent
    assert (figures / "smoke" / "pushes-directions.png").stat().st_size > 10_000
    page = (results / "smoke" / "pushes.md").read_bytes()
    assert analysis_main(["pushes", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 0
    assert (results / "smoke" / "pushes.md").read_bytes() == page  # from the snapshot, byte for byte

    # the learned adversaries beside the pushes: the jobs of the first budget, a preliminary page, and the
    # strongest attack of each agent the lower of its worst push and its best adversary on the selection episodes
    from analysis import learned

    assert analysis_main(["learned", "--profile", "smoke", "--results-dir", str(results), "--figures-dir", str(figures),
                          "--available"]) == 2
    budget, seeds = plan.LEARNED_CELLS[0]
    jobs = [job for job in plan.learned_jobs("smoke", results) if job.budget == budget]
    assert len(jobs) == len(AGENT_KINDS) * 2 * len(seeds)
    for job in jobs:
        assert main([*job.argv, "--env-steps", "8192", "--selection-episodes", "2", "--results-dir", str(results),
                     "--no-progress"]) == 0
    receipt = json.loads(jobs[0].receipt.read_text())
    trained = json.loads((results / "smoke/receipts/adversary" / f"{jobs[0].name}.json").read_text())
    assert receipt["adversary_run_id"] == trained["run_id"] and receipt["stage"] == "learned"
    adversary = store.get_run(trained["run_id"])
    assert adversary.data.tags["mlflow.parentRunId"] == receipt["training_run_id"]  # nested under its victim
    assert adversary.data.tags["study.environment"] == "learned0-l1"
    for cell in receipt["environments"].values():
        assert store.get_run(cell["run_id"]).data.tags["study.adversary_run_id"] == trained["run_id"]
    assert analysis_main(["learned", "--profile", "smoke", "--results-dir", str(results), "--figures-dir", str(figures)]) == 2
    assert analysis_main(["learned", "--profile", "smoke", "--results-dir", str(results), "--figures-dir", str(figures),
                          "--available"]) == 0
    partial = results / "partial" / "learned-available" / "smoke"
    assert (partial / "learned.md").read_text().startswith(f"> Preliminary: adversary seeds {budget}: 0, 1, 2 of the plan's ")
    chosen = learned.best_adversaries(pd.read_parquet(partial / learned.SNAPSHOT))
    worst = pushes.worst_pushes(pushes.direction_means(episodes))
    strongest = learned.strongest_attacks(worst[worst["budget"] == float(budget)], chosen)
    assert len(strongest) == len(AGENT_KINDS) * 2
    for row in strongest.itertuples():
        push = worst[(worst["kind"] == row.kind) & (worst["budget"] == row.budget) & (worst["norm"] == row.norm)].iloc[0]
        best = chosen[(chosen["kind"] == row.kind) & (chosen["norm"] == row.norm)].iloc[0]
        assert row.selection == min(push["selection"], best["selection"])
        assert row.test == (best["test"] if best["selection"] < push["selection"] else push["test"])
    table = pd.read_csv(partial / "learned.csv")
    assert set(table["attack"]) == set(learned.ATTACKS)
    assert (figures / "partial" / "learned-available" / "smoke" / "learned-curves.png").stat().st_size > 10_000
    # rollouts of the agents under their own adversaries
    assert analysis_main(["rollouts", "--profile", "smoke", "--results-dir", str(results), "--figures-dir", str(figures),
                          "--learned-budget", budget]) == 0
    gif = figures / "smoke" / f"rollouts-learned-l2-b{budget}.gif"
    assert gif.read_bytes()[:6] == b"GIF89a"
