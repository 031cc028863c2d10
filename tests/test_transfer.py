"""Export of finished runs to files and import into a fresh store: the agents act exactly as before."""

import json
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

from study import tracked_run, tracking, trained_agent
from study.cli import main
from study.tracking import StoreError
from study.tracked_run import TAG_HISTORY, TAG_ORIGINAL
from study.transfer import BROWSED_POINTS, _export_run, browsed_history, export_dir, export_runs


def test_export_import_round_trip_on_a_fresh_store(tmp_path):
    source, fresh = tmp_path / "source", tmp_path / "fresh"
    common = ["--profile", "smoke", "--no-progress"]
    assert main(["train", "--agent", "nominal", "--seed", "0", "--results-dir", str(source), *common]) == 0
    receipt = source / "smoke/receipts/train/nominal-seed0.json"
    assert main(["evaluate", "--train-receipt", str(receipt), "--environments", "nominal", "mas-l1",
                 "--results-dir", str(source), *common]) == 0
    assert main(["export", "--profile", "smoke", "--results-dir", str(source)]) == 0
    exported = export_dir(source, "smoke")
    assert len(list(exported.glob("*/run.json"))) == 3  # one training and two evaluation runs
    # a store that is not the source's: the runs arrive under new ids with the old ones as tags
    assert main(["import", "--profile", "smoke", "--from", str(exported), "--results-dir", str(fresh)]) == 0
    original_id = json.loads(receipt.read_text())["run_id"]
    imported_receipt = json.loads((fresh / "smoke/receipts/train/nominal-seed0.json").read_text())
    new_id = imported_receipt["run_id"]
    assert new_id != original_id
    store = tracking.client(fresh)
    run = store.get_run(new_id)
    assert run.info.status == "FINISHED" and run.data.tags[TAG_ORIGINAL] == original_id
    assert run.data.params == tracking.client(source).get_run(original_id).data.params
    history = [m.value for m in store.get_metric_history(new_id, "episode_return")]
    assert history == [m.value for m in tracking.client(source).get_metric_history(original_id, "episode_return")]
    assert run.data.tags[TAG_HISTORY] == f"browsed-{BROWSED_POINTS}"
    # the imported agent acts exactly like the original one
    original, copy = trained_agent.load_agent(original_id, source), trained_agent.load_agent(new_id, fresh)
    obs = np.random.default_rng(0).normal(size=(32, 8)).astype(np.float32)
    a = original.act(obs, generator=torch.Generator().manual_seed(5))
    b = copy.act(obs, generator=torch.Generator().manual_seed(5))
    np.testing.assert_array_equal(a, b)
    # evaluations point at the imported training run, in their tags and their receipt
    evaluations = tracking.finished_runs("smoke", "evaluate", fresh)
    assert {r.data.tags[tracked_run.TAG_TRAINING_RUN] for r in evaluations} == {new_id}
    for evaluation in evaluations:  # its summary; its episodes are in episodes.parquet
        assert set(evaluation.data.metrics) == {"mean_return"}
    # an import with a sampled history is not a record to export from
    with pytest.raises(StoreError, match="--full-history"):
        export_runs("smoke", fresh)
    # --full-history: every exported point, each metric's history as the source has it
    full = tmp_path / "full"
    assert main(["import", "--profile", "smoke", "--from", str(exported), "--results-dir", str(full),
                 "--full-history"]) == 0
    for run in tracking.finished_runs("smoke", "evaluate", full):
        original = tracking.client(source).get_run(run.data.tags[TAG_ORIGINAL])
        assert run.data.metrics == original.data.metrics and run.data.tags[TAG_HISTORY] == "full"
        for key in original.data.metrics:
            assert ([(m.step, m.value) for m in tracking.client(full).get_metric_history(run.info.run_id, key)]
                    == [(m.step, m.value) for m in tracking.client(source).get_metric_history(
                        original.info.run_id, key)]), key
    eval_receipt = json.loads((fresh / "smoke/receipts/evaluate/nominal-seed0.json").read_text())
    assert eval_receipt["training_run_id"] == new_id
    # written after the training receipt it depends on, or make would evaluate again
    train_time = (fresh / "smoke/receipts/train/nominal-seed0.json").stat().st_mtime_ns
    assert (fresh / "smoke/receipts/evaluate/nominal-seed0.json").stat().st_mtime_ns >= train_time
    # a second import adds nothing
    assert main(["import", "--profile", "smoke", "--from", str(exported), "--results-dir", str(fresh)]) == 0
    assert len(store.search_runs([tracking.require_experiment("smoke", fresh)])) == 3


def test_a_study_carried_on_elsewhere_exports_only_its_new_runs_under_the_first_stores_ids(tmp_path):
    source, second = tmp_path / "source", tmp_path / "second"
    common = ["--profile", "smoke", "--no-progress"]
    assert main(["train", "--agent", "nominal", "--seed", "0", "--results-dir", str(source), *common]) == 0
    assert main(["export", "--profile", "smoke", "--results-dir", str(source)]) == 0
    original_id = json.loads((source / "smoke/receipts/train/nominal-seed0.json").read_text())["run_id"]
    # the second machine: the committed folder in its place, imported, then one more job
    committed = export_dir(second, "smoke")
    shutil.copytree(export_dir(source, "smoke"), committed)
    before = {p: p.read_bytes() for p in committed.rglob("*") if p.is_file()}
    assert main(["import", "--profile", "smoke", "--from", str(committed), "--results-dir", str(second)]) == 0
    receipt = second / "smoke/receipts/train/nominal-seed0.json"
    assert json.loads(receipt.read_text())["run_id"] != original_id
    assert main(["evaluate", "--train-receipt", str(receipt), "--sweep", "--attack.budget", "0.5",
                 "--environments", "mas-l1", "--results-dir", str(second), *common]) == 0
    assert main(["export", "--profile", "smoke", "--results-dir", str(second)]) == 0
    after = {p: p.read_bytes() for p in committed.rglob("*") if p.is_file()}
    assert {p: after[p] for p in before} == before  # the committed runs and receipts, byte for byte
    new_runs = [json.loads(p.read_text()) for p in committed.glob("*/run.json") if p.parent.name != original_id]
    assert len(new_runs) == 1 and new_runs[0]["tags"][tracked_run.TAG_TRAINING_RUN] == original_id
    assert TAG_ORIGINAL not in new_runs[0]["tags"]
    sweep_receipt = json.loads((committed / "receipts/sweep/nominal-seed0/b0.5.json").read_text())
    assert sweep_receipt["training_run_id"] == original_id
    assert sweep_receipt["environments"]["mas-l1"]["run_id"] == new_runs[0]["run_id"]


def test_a_browsed_history_keeps_exported_points_the_first_and_last_of_each_curve_and_evaluation_summaries():
    rng = np.random.default_rng(3)
    curve = pd.DataFrame({"key": "episode_return", "step": np.arange(1, 1201), "value": rng.normal(size=1200),
                          "timestamp": np.arange(1200) + 10})
    short = pd.DataFrame({"key": "update_approx_kl", "step": np.arange(1, 41), "value": rng.normal(size=40),
                          "timestamp": np.arange(40)})
    summary = pd.DataFrame({"key": "mean_return", "step": [1200], "value": [1.5], "timestamp": [99]})
    metrics = pd.concat([curve, summary, short], ignore_index=True).sort_values(["key", "step", "timestamp"])
    kept = browsed_history(metrics, "train", points=100)
    sampled = kept[kept.key == "episode_return"]
    assert len(sampled) == 100 and sampled.step.iloc[0] == 1 and sampled.step.iloc[-1] == 1200
    assert np.all(np.diff(sampled.step) >= 12) and np.all(np.diff(sampled.step) <= 13)  # evenly spaced
    merged = sampled.merge(curve, on=["key", "step"], suffixes=("", "_exported"))
    assert len(merged) == 100 and (merged.value == merged.value_exported).all()  # exported values, unchanged
    assert kept[kept.key == "update_approx_kl"].step.tolist() == list(range(1, 41))  # shorter: all of it
    assert kept[kept.key == "mean_return"].value.tolist() == [1.5]
    evaluation = browsed_history(metrics, "evaluate", points=100)
    assert evaluation.key.tolist() == ["mean_return"]


def test_an_export_that_finds_its_run_written_by_another_export_leaves_that_copy_whole(tmp_path):
    """Two exports of one store, racing: the second finds the folder there and neither nests nor fails."""
    assert main(["train", "--agent", "nominal", "--seed", "0", "--results-dir", str(tmp_path),
                 "--profile", "smoke", "--no-progress"]) == 0
    assert main(["export", "--profile", "smoke", "--results-dir", str(tmp_path)]) == 0
    run_id = json.loads((tmp_path / "smoke/receipts/train/nominal-seed0.json").read_text())["run_id"]
    folder = export_dir(tmp_path, "smoke") / run_id
    before = {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    # the other export's write lands between this one's check for the folder and its move
    _export_run(tracking.client(tmp_path), run_id, folder, {})
    assert {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in export_dir(tmp_path, "smoke").iterdir()) == sorted([run_id, "receipts"])
