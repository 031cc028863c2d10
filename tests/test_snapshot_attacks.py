"""An experiment's agents under the fixed pushes and LAS (docs/method.md, sections 13 and 14): each faithful
agent attacked at the snapshot claim 2 judges in that ball, the released agent and the paper-length arm at
their final and best snapshots, the worst push chosen on the selection episodes, the unattacked and MAS
cells the same snapshot's evaluation; and the faithful experiment end to end at smoke size, trainings,
evaluations, pushes, LAS, learned adversaries against snapshots and its four pages, from a real store."""

from __future__ import annotations

from pathlib import Path

import json

import numpy as np
import pandas as pd
import pytest

import matplotlib.pyplot as plt

from analysis import pushes, snapshot_las, snapshot_learned, snapshot_pushes
from analysis.cli import main as analysis_main
from analysis.loader import MissingRunsError
from study import plan, released, tracked_run, tracking, trained_agent
from study.cli import main
from study.config import PUSH_DIRECTIONS, Environment

DIRTY_OK = "--allow-dirty"
"""the faithful profile is committed: its jobs refuse an uncommitted tree, and a test runs on whatever tree it has"""


def test_each_agent_is_pushed_at_the_snapshot_claim_2_judges_in_that_ball():
    jobs = [job for job in plan.faithful_jobs(Path("R")) if job.stage == "pushes" and job.part == "pushes"]
    assert len(jobs) == len(plan.EXPERIMENT_PUSH_BUDGETS) * (10 * (2 + 1 + 1) - 2 - 1 - 1 - 1)  # 4 agents without snapshots
    assert not {job.name for job in jobs} & set(plan.FAITHFUL_WITHOUT_SNAPSHOTS)
    assert {job.part for job in jobs} == {"pushes"} and jobs[0].budget == "0.25"
    for job in jobs:
        argv = list(job.argv)
        snapshot = argv[argv.index("--snapshot") + 1]
        environments = argv[argv.index("--environments") + 1:argv.index("--episodes")]
        norm = Environment.parse(environments[0]).norm
        assert environments[0] == f"mas-{norm}" and snapshot == f"best-in-mas-{norm}"
        assert list(environments[1:]) == [Environment("push", norm, index=i).name for i in range(PUSH_DIRECTIONS)]
        assert snapshot in plan.faithful_snapshots(job.kind)  # so its unattacked cell is evaluated
        assert job.kind == "nominal" or job.kind == f"robust-{norm}"
        assert job.needs == Path("R/faithful/receipts/train") / f"{job.name}.json"
    seen = {(job.name, job.budget, snapshot) for job in jobs for snapshot in [job.argv[job.argv.index("--snapshot") + 1]]}
    assert len(seen) == len(jobs)


def test_the_released_agent_and_the_paper_length_arm_are_pushed_at_their_final_and_best_snapshots():
    jobs = [job for job in plan.released_jobs(Path("R")) if job.stage == "pushes"]
    victims = {(job.name, job.argv[job.argv.index("--snapshot") + 1]) for job in jobs}
    arm = {f"{released.PAPER_LENGTH}/{kind}-seed{seed}" for kind in ("nominal", "robust-l1", "robust-l2") for seed in range(3)}
    assert victims == {(released.RELEASED_JOB, "final")} | {(name, s) for name in arm for s in ("final", "best")}
    assert len(jobs) == len(victims) * len(plan.EXPERIMENT_PUSH_BUDGETS) and {job.part for job in jobs} == {"pushes"}
    evaluated = {(job.argv[job.argv.index("--train-receipt") + 1],
                  job.argv[job.argv.index("--snapshot") + 1] if "--snapshot" in job.argv else "final")
                 for job in plan.released_jobs(Path("R")) if job.stage == "evaluate"}
    for job in jobs:  # every snapshot pushed has its unattacked evaluation, and both balls' pushes
        environments = job.argv[job.argv.index("--environments") + 1:job.argv.index("--episodes")]
        assert (str(job.needs), job.argv[job.argv.index("--snapshot") + 1]) in evaluated
        assert list(environments[:2]) == ["mas-l1", "mas-l2"] and len(environments) == 2 + 2 * PUSH_DIRECTIONS


def test_las_reads_the_released_best_snapshots_at_every_budget_and_the_faithful_ones_matched_at_one():
    faithful = [job for job in plan.faithful_jobs(Path("R")) if job.stage == "las"]
    assert len(faithful) == 35 and {job.budget for job in faithful} == {"1"} and {job.part for job in faithful} == {"las"}
    for job in faithful:
        snapshot = job.argv[job.argv.index("--snapshot") + 1]
        norm = snapshot.removeprefix("best-in-mas-")
        assert job.argv[job.argv.index("--environments") + 1:job.argv.index("--episodes")] == (
            f"las-h5-matched-{norm}", f"las-h10-matched-{norm}")
    jobs = plan.released_jobs(Path("R"))
    released_las = [job for job in jobs if job.stage == "las"]
    victims = {(job.name, job.argv[job.argv.index("--snapshot") + 1]) for job in released_las}
    assert victims == set(released.las_victims("R")) and len(victims) == 10
    assert {job.budget for job in released_las} == set(plan.LAS_BUDGETS) and len(released_las) == 10 * len(plan.LAS_BUDGETS)
    evaluated = {(job.argv[job.argv.index("--train-receipt") + 1],
                  job.argv[job.argv.index("--snapshot") + 1] if "--snapshot" in job.argv else "final")
                 for job in jobs if job.stage == "evaluate"}
    assert all((str(job.needs), job.argv[job.argv.index("--snapshot") + 1]) in evaluated for job in released_las)


def _episodes(worst_on_selection: int, worst_on_test: int) -> pd.DataFrame:
    """Two nominal and two robust-l1 agents at B 0.25, l1: every push returns 1, except the two named."""
    rows = []
    for kind in ("nominal", "robust-l1"):
        for seed in (0, 1):
            for direction in range(PUSH_DIRECTIONS):
                for episodes, count in (("test", 4), ("selection", 2)):
                    value = 1.0 - (3.0 if direction == worst_on_selection and episodes == "selection" else 0.0) \
                        - (5.0 if direction == worst_on_test and episodes == "test" else 0.0)
                    rows += [dict(group="faithful", kind=kind, seed=seed, snapshot="best-in-mas-l1", budget=0.25, norm="l1", attack="push",
                                  direction=direction, episodes=episodes, episode=i, return_scaled=value + seed)
                             for i in range(count)]
            rows += [dict(group="faithful", kind=kind, seed=seed, snapshot="best-in-mas-l1", budget=0.25, norm="l1", attack="mas",
                          direction=-1, episodes="test", episode=i, return_scaled=0.5) for i in range(4)]
            rows += [dict(group="faithful", kind=kind, seed=seed, snapshot="best-in-mas-l1", budget=np.nan, norm="l1", attack="none",
                          direction=-1, episodes="test", episode=i, return_scaled=2.0 + seed) for i in range(4)]
    return pd.DataFrame(rows)[snapshot_pushes.COLUMNS]


def test_the_worst_push_is_chosen_on_the_selection_episodes_and_reported_on_the_test_ones():
    _, seeds = snapshot_pushes.tables(_episodes(worst_on_selection=3, worst_on_test=5))
    worst = seeds[seeds["attack"] == "worst-push"].set_index(["kind", "seed"])["mean"]
    assert (worst == [1.0, 2.0, 1.0, 2.0]).all()  # direction 3's test mean, not direction 5's -4
    unattacked = seeds[seeds["attack"] == "none"]
    assert set(unattacked["budget"]) == {0.25} and (unattacked.set_index("seed")["mean"] == [2.0, 3.0, 2.0, 3.0]).all()
    assert (seeds[seeds["attack"] == "mas"]["mean"] == 0.5).all()


def test_a_group_of_one_agent_is_described_and_its_claims_are_not_tested():
    faithful = _episodes(worst_on_selection=3, worst_on_test=5)
    one = faithful[(faithful["kind"] == "nominal") & (faithful["seed"] == 0)].assign(group="released")
    outputs = snapshot_pushes.outputs(snapshot_pushes.PAGES["released-pushes"], pd.concat([one, faithful]), "figs")
    plt.close("all")
    claims = outputs["pushes_claims.csv"]
    assert set(claims["group"]) == {"faithful"} and len(claims) == len(pushes.CLAIMS) * len(pushes.NORMS)
    released, tested = outputs["pushes.md"].split("## faithful")
    assert pushes.ONE_AGENT in released and "| claim |" not in released
    assert "| 0.25 | l1 | nominal | 2.00 [-, -] | 0.50 [-, -] | 1.00 [-, -] |" in released  # its rows, described
    assert pushes.ONE_AGENT not in tested and "| robust agents are robust to the threat model |" in tested
    directions = outputs["pushes_directions.csv"].set_index(["group", "direction"])
    assert directions.loc[("released", 3), "mean"] == 1.0 and directions.loc[("released", 5), "mean"] == 1.0 - 5.0  # test episodes
    assert directions.loc["released", "ci_low"].isna().all()  # one agent: its means, no interval


def test_a_preliminary_learned_page_reads_only_the_cells_whose_every_job_is_done(tmp_path):
    """An agent's learned attack is the strongest of its adversaries: agents that met more adversary seeds would
    look more fragile, so a preliminary page keeps a (group, budget, norm, seed) cell only when it is complete."""
    page = snapshot_learned.PAGES["released-learned"]
    jobs = [job for job in plan.EXPERIMENTS[page.experiment](tmp_path, "full") if job.stage == "learned"]
    best = lambda job: job.argv[job.argv.index("--victim-snapshot") + 1] == "best"  # noqa: E731
    first = [job for job in jobs if job.adversary_seed == 0]
    second_best = [job for job in jobs if job.adversary_seed == 1 and best(job)]
    assert len(first) == 19 * 2 and len(second_best) == 9 * 2  # both balls of every agent-snapshot
    some_of_third = [job for job in jobs if job.adversary_seed == 2 and best(job)][:5]  # 9 agents a cell
    kept = snapshot_learned.complete_cells(page, jobs, first + second_best + some_of_third)
    assert kept == first + second_best  # seed 2 has jobs left in every cell it touches
    missing_one = first[1:]  # one job missing: its whole cell goes, the other cells stay
    dropped = snapshot_learned.cell(page, first[0])
    assert snapshot_learned.complete_cells(page, jobs, missing_one) == [
        job for job in missing_one if snapshot_learned.cell(page, job) != dropped]
    with pytest.raises(MissingRunsError, match="no .* cell"):
        snapshot_learned.complete_cells(page, jobs, some_of_third)


def test_the_faithful_experiment_end_to_end_at_smoke_size(tmp_path):
    results, figures = tmp_path / "results", tmp_path / "figures"
    pending = plan.faithful_jobs(results, "smoke")
    while pending:
        ready = [job for job in pending if job.needs is None or job.needs.exists()]
        assert ready, [job.name for job in pending]
        for job in ready:
            assert main([*job.argv, DIRTY_OK, "--results-dir", str(results), "--no-progress"]) == 0, job.receipt
            pending.remove(job)
    for page in ("faithful", "faithful-pushes", "faithful-las", "faithful-learned", "faithful-noise"):
        assert analysis_main([page, "--results-dir", str(results), "--figures-dir", str(figures), "--size", "smoke",
                              "--rebuild-snapshot"]) == 0, page
    noise_page = (results / "faithful" / "noise.md").read_text()  # the noise-trained control beside the arm
    assert "**adversarial training beats noise training**" in noise_page and "58f02f8" in noise_page
    noise_eval = pd.read_parquet(results / "faithful" / "noise_eval_episodes.parquet")
    assert set(noise_eval["kind"]) == {"robust-l1", "robust-l2"} and len(noise_eval)
    noise_pushes = pd.read_parquet(results / "faithful" / "noise_pushes_episodes.parquet")
    assert set(noise_pushes["group"]) == {"noise"} and set(noise_pushes["budget"].dropna()) == {0.25}
    levels = pd.read_csv(results / "faithful" / "noise_levels.csv")
    assert set(levels["training"]) == {"nominal", "noise", "mas"} and (figures / "faithful" / "noise-levels.png").exists()
    for train in (job for job in plan.faithful_jobs(results, "smoke") if job.part == plan.NOISE and job.stage == "train"):
        run = tracking.get_run(json.loads(train.receipt.read_text())["run_id"], results)
        assert run.data.params["adversary"] == "random-full" and run.info.run_name.startswith("noise/")
    episodes = pd.read_parquet(results / "faithful" / snapshot_pushes.SNAPSHOT)
    evaluation = pd.read_parquet(results / "faithful" / "eval_episodes.parquet")
    victims = [(kind, snapshot, norm) for kind in ("nominal", "robust-l1", "robust-l2")
               for snapshot, norm in plan.faithful_victims(kind)]
    for kind, snapshot, norm in victims:  # the unattacked cell is the same snapshot's evaluation, episode for episode
        none = episodes[(episodes["kind"] == kind) & (episodes["attack"] == "none") & (episodes["norm"] == norm)]
        same = evaluation[(evaluation["kind"] == kind) & (evaluation["snapshot"] == snapshot)
                          & (evaluation["environment"] == "nominal")]
        assert set(none["snapshot"]) == {snapshot} and len(none) > 0
        assert none["return_scaled"].tolist() == same["return_scaled"].tolist()
        pushed = episodes[(episodes["kind"] == kind) & (episodes["attack"] == "push") & (episodes["norm"] == norm)]
        assert set(pushed["episodes"]) == {"test", "selection"} and pushed["direction"].nunique() == PUSH_DIRECTIONS
    claims = pd.read_csv(results / "faithful" / "pushes_claims.csv")
    assert len(claims) == 3 * 2 and set(claims["budget"]) == {float(plan.EXPERIMENT_PUSH_BUDGETS[0])}
    page = (results / "faithful" / "pushes.md").read_text()
    assert snapshot_pushes.PAGES["faithful-pushes"].plan_commit in page and "robust agents are robust to the threat model" in page
    assert (figures / "faithful" / "pushes-directions.png").exists()
    attacked = pd.read_parquet(results / "faithful" / snapshot_las.SNAPSHOT)
    for kind, snapshot, norm in victims:  # unattacked and MAS beside LAS: the same snapshot's evaluation
        for environment in ("nominal", f"mas-{norm}"):
            cell = attacked[(attacked["kind"] == kind) & (attacked["norm"] == norm) & (attacked["environment"] == environment)]
            same = evaluation[(evaluation["kind"] == kind) & (evaluation["snapshot"] == snapshot)
                              & (evaluation["environment"] == environment)]
            assert set(cell["source"]) == {"evaluation"} and cell["return_scaled"].tolist() == same["return_scaled"].tolist()
    las_claims = pd.read_csv(results / "faithful" / "las_claims.csv")
    assert set(las_claims["setting"]) == {"LAS H=5 matched to B=1", "LAS H=10 matched to B=1"}
    assert las_claims["primary"].sum() == 3 * 2  # matched at H = 10: three claims, two norms
    assert snapshot_las.PLAN_COMMIT in (results / "faithful" / "las.md").read_text()
    store = tracking.client(results)
    learned = [job for job in plan.faithful_jobs(results, "smoke") if job.stage == "learned"]
    assert len(learned) == 4
    for job in learned:  # each adversary attacked the snapshot its victim is read at, and says so
        snapshot = job.argv[job.argv.index("--victim-snapshot") + 1]
        evaluated = json.loads(job.receipt.read_text())
        adversary = json.loads(Path(str(job.receipt).replace("/learned/", "/adversary/")).read_text())
        assert evaluated["snapshot"] == adversary["victim_snapshot"] == snapshot
        assert evaluated["adversary_run_id"] == adversary["run_id"]
        assert store.get_run(adversary["run_id"]).data.tags[tracked_run.TAG_SNAPSHOT] == snapshot
        trained = json.loads(job.needs.read_text())
        picked = [r for r in tracking.finished_runs("faithful", "evaluate", results, training_run_id=trained["run_id"],
                                                    snapshot=snapshot)]
        assert picked and evaluated["snapshot_update"] == json.loads(
            (results / "faithful/receipts/evaluate" / job.name / f"{snapshot}.json").read_text())["snapshot_update"]
    # the same victim run, ball, budget and seed at its final weights: another adversary, found apart
    nominal = next(job for job in learned if job.kind == "nominal" and "--norm" in job.argv
                   and job.argv[job.argv.index("--norm") + 1] == "l1")
    final = [*nominal.argv[:nominal.argv.index("--victim-snapshot")], *nominal.argv[nominal.argv.index("--norm"):]]
    assert main([*final, DIRTY_OK, "--results-dir", str(results), "--no-progress"]) == 0
    run_id = json.loads(nominal.needs.read_text())["run_id"]
    found = {snapshot: trained_agent.find_adversary("faithful", run_id, "learned0-l1", 0.25, results, snapshot).info.run_id
             for snapshot in ("final", "best-in-mas-l1")}
    assert found["best-in-mas-l1"] == json.loads(Path(str(nominal.receipt).replace("/learned/", "/adversary/")).read_text())["run_id"]
    assert found["final"] != found["best-in-mas-l1"]
    assert json.loads((results / "faithful/receipts/learned/nominal-seed0/b0.25-l1-a0.json").read_text())[
        "adversary_run_id"] == found["final"]
    curves = pd.read_parquet(results / "faithful" / "learned_curves.parquet")  # every adversary's curve, named by its job
    named = curves[["kind", "seed", "snapshot", "norm", "adversary"]].drop_duplicates()
    assert len(named) == len(learned) and set(named["snapshot"]) == {"best-in-mas-l1", "best-in-mas-l2"}
    assert curves.groupby(["kind", "norm", "adversary"])["env_steps"].is_monotonic_increasing.all()
    assert "| 0.25 | l1 | nominal |" in (results / "faithful" / "learned.md").read_text().split("first bin")[1]
    learned_claims = pd.read_csv(results / "faithful" / "learned_claims.csv")
    assert len(learned_claims) == 3 * 2 and set(learned_claims["left"]) >= {"nominal, strongest l1 attack"}
    table = pd.read_csv(results / "faithful" / "learned.csv")
    strongest = table[table["attack"] == "strongest"].set_index(["kind", "norm"])["mean"]
    chosen = table[table["attack"].isin(("learned", "worst-push"))].groupby(["kind", "norm"])["mean"]
    assert all(strongest[key] in set(values) for key, values in chosen)  # one agent a kind: its learned or its push
    # a preliminary look at the adversaries reads the whole pushes page once it exists (there is no preliminary one)
    assert not (results / "partial" / "faithful-pushes").exists()
    assert analysis_main(["faithful-learned", "--available", "--results-dir", str(results), "--figures-dir", str(figures),
                          "--size", "smoke"]) == 0
    assert pd.read_csv(results / "partial" / "faithful-learned" / "learned.csv").equals(table)
