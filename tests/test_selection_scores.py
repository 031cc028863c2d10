"""Selection as a measurement (RunConfig.select_environments; docs/method.md, section 12): every check
scores the agent in every environment asked, each score a metric of the run, every scored snapshot
kept in the local store and those a rule names exported with the run; the run's own training and its
best snapshot are what they are without it."""

from __future__ import annotations

import json

import pytest
import torch

from study import tracked_run, tracking
from study.cli import main
from study.config import ConfigError, RunConfig, build_config, with_recipe
from study import trained_agent
from study.selection import pick_update, selection_metric
from study.transfer import export_runs

ENVIRONMENTS = ("nominal", "mas-l1", "mas-l2")


def _train(results, *extra):
    argv = ["train", "--agent", "robust-l1", "--seed", "0", "--profile", "smoke", "--episodes", "60",
            "--env.num-envs", "4", "--ppo.rollout-steps", "64", "--ppo.minibatch-size", "64",
            "--select-every", "1", "--select-episodes", "2", *extra, "--results-dir", str(results), "--no-progress"]
    assert main(argv) == 0
    receipt = json.loads((results / "smoke/receipts/train/robust-l1-seed0.json").read_text())
    return tracking.client(results), receipt


def test_every_check_scores_every_environment_and_keeps_its_snapshot(tmp_path):
    store, receipt = _train(tmp_path / "with", "--select-environments", *ENVIRONMENTS)
    run_id = receipt["run_id"]
    updates = [m.step for m in store.get_metric_history(run_id, "selection_return")]
    assert len(updates) >= 2
    for environment in ENVIRONMENTS:
        history = store.get_metric_history(run_id, selection_metric(environment))
        assert [m.step for m in history] == updates, environment
    own = {m.step: m.value for m in store.get_metric_history(run_id, "selection_return")}
    assert {m.step: m.value for m in store.get_metric_history(run_id, selection_metric("mas-l1"))} == own
    kept = {item.path for item in store.list_artifacts(run_id, tracked_run.SNAPSHOTS_ARTIFACTS)}
    assert kept == {f"{tracked_run.SNAPSHOTS_ARTIFACTS}/{tracked_run.snapshot_file(u)}" for u in updates}
    path = store.download_artifacts(run_id, f"{tracked_run.SNAPSHOTS_ARTIFACTS}/{tracked_run.snapshot_file(updates[0])}",
                                    str(tmp_path))
    assert "var_param" in torch.load(path, weights_only=True)
    # the run itself is the one without the extra scores: the same training, the same best snapshot
    plain_store, plain = _train(tmp_path / "without")
    for key in ("final_mean_return", "env_steps", "selection"):
        assert plain[key] == receipt[key], key
    assert [m.value for m in plain_store.get_metric_history(plain["run_id"], "selection_return")] == list(own.values())
    # the export takes the snapshots a rule names, one per environment's best score, and no other
    export_runs("smoke", tmp_path / "with")
    exported = tmp_path / "with/smoke/exported-runs" / run_id / "artifacts"
    picked = {pick_update([(m.step, m.value) for m in store.get_metric_history(run_id, selection_metric(e))])
              for e in ENVIRONMENTS}
    assert (exported / "model").exists()
    assert {p.name for p in (exported / tracked_run.SNAPSHOTS_ARTIFACTS).iterdir()} == {
        tracked_run.snapshot_file(u) for u in picked}


def test_a_rule_picks_the_best_scored_snapshot_of_an_environment_and_evaluates_it(tmp_path):
    results = tmp_path / "r"
    store, trained = _train(results, "--select-environments", *ENVIRONMENTS)
    scores = [(m.step, m.value) for m in store.get_metric_history(trained["run_id"], selection_metric("mas-l2"))]
    picked = pick_update(scores)
    train_receipt = results / "smoke/receipts/train/robust-l1-seed0.json"
    assert main(["evaluate", "--profile", "smoke", "--train-receipt", str(train_receipt), "--environments", "nominal",
                 "--episodes", "2", "--snapshot", "best-in-mas-l2", "--results-dir", str(results), "--no-progress"]) == 0
    receipt = json.loads((results / "smoke/receipts/evaluate/robust-l1-seed0/best-in-mas-l2.json").read_text())
    assert receipt["snapshot"] == "best-in-mas-l2" and receipt["snapshot_update"] == picked
    path = store.download_artifacts(trained["run_id"], f"{tracked_run.SNAPSHOTS_ARTIFACTS}/{tracked_run.snapshot_file(picked)}",
                                    str(tmp_path))
    expected = torch.load(path, weights_only=True)
    loaded = trained_agent.load_agent(trained["run_id"], results, "best-in-mas-l2").state_dict()
    assert all(torch.equal(loaded[key], value) for key, value in expected.items())
    assert store.get_run(receipt["environments"]["nominal"]["run_id"]).info.run_name.endswith("-best-in-mas-l2")
    # a fresh store made from the export alone has the snapshot, bit for bit, and evaluates it
    export_runs("smoke", results)
    fresh = tmp_path / "fresh"
    assert main(["import", "--profile", "smoke", "--from", str(results / "smoke/exported-runs"),
                 "--results-dir", str(fresh)]) == 0
    imported = json.loads((fresh / "smoke/receipts/train/robust-l1-seed0.json").read_text())["run_id"]
    copy = trained_agent.load_agent(imported, fresh, "best-in-mas-l2").state_dict()
    assert all(torch.equal(copy[key], value) for key, value in expected.items())


def test_the_pick_is_the_highest_score_and_the_earliest_of_ties():
    assert pick_update([(10, 1.0), (20, 3.0), (30, 3.0), (40, 2.0)]) == 20
    with pytest.raises(ValueError):
        pick_update([])


def test_scoring_environments_are_checked():
    with pytest.raises(ConfigError, match="unknown environment 'mas-l3'"):
        build_config(RunConfig, with_recipe({"select_every": 1, "select_environments": ("mas-l3",)}))
    with pytest.raises(ConfigError, match="needs select_every"):
        build_config(RunConfig, with_recipe({"select_environments": ("nominal",)}))
