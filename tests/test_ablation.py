"""The ablation end to end at smoke size, its jobs called in process in the plan's order (make runs the
same commands: tests/test_cluster.py): every arm trains and evaluates into its own experiment, the
fine-tuned arm starts from its reference nominal run, the tables come out."""

from __future__ import annotations

import json

import pandas as pd

from analysis.cli import main as analysis_main
from study import ablation, plan, tracking
from study.cli import main

DIRTY_OK = "--allow-dirty"
"""a committed profile's jobs refuse a tree with uncommitted changes; a test runs on whatever tree it has"""


def run_in_order(jobs: list[plan.Job], results) -> None:
    """Every job once the training receipt it reads exists, as make would order them."""
    pending = list(jobs)
    while pending:
        ready = [job for job in pending if job.needs is None or job.needs.exists()]
        assert ready, [job.name for job in pending]
        for job in ready:
            assert main([*job.argv, "--results-dir", str(results), "--no-progress"]) == 0, job.name
            pending.remove(job)


def test_smoke_ablation_into_a_temporary_store(tmp_path):
    results, figures = tmp_path / "results", tmp_path / "figures"
    run_in_order(plan.ablation_jobs(results, "smoke", train_flags=DIRTY_OK, eval_flags=DIRTY_OK), results)
    assert analysis_main(["ablation", "--results-dir", str(results), "--figures-dir", str(figures), "--size", "smoke",
                          "--rebuild-snapshot"]) == 0
    jobs = ablation.jobs("smoke")
    assert len(jobs) == sum(len(ablation.arm(name).kinds) for name in ablation.SMOKE_ARMS)  # one seed each
    store = tracking.client(results)
    experiment = tracking.require_experiment("ablation", results)
    finished = [r for r in store.search_runs([experiment], "tags.`study.stage` = 'train'")
                if r.info.status == "FINISHED"]
    assert len(finished) == len(jobs)
    receipts = results / "ablation" / "receipts"
    nominal = json.loads((receipts / "train/authors-head/nominal-seed0.json").read_text())
    finetuned = json.loads((receipts / "train/authors-head-finetune/robust-l1-seed0.json").read_text())
    assert store.get_run(finetuned["run_id"]).data.params["init_from"] == nominal["run_id"]
    noise = store.get_run(json.loads((receipts / "train/authors-head-noise/robust-l1-seed0.json").read_text())["run_id"])
    assert noise.data.params["adversary"] == "random-full"
    arms = pd.read_csv(results / "ablation" / "ablation.csv")
    assert set(arms["arm"]) == set(ablation.SMOKE_ARMS)
    tests = pd.read_csv(results / "ablation" / "ablation_tests.csv")
    assert len(tests) == sum(kind != "nominal" for _, kind, _ in jobs)
    diagnostics = pd.read_csv(results / "ablation" / "diagnostics.csv")
    assert len(diagnostics) == len(jobs) * len(ablation.ENVIRONMENTS)
    assert (figures / "ablation" / "training-curves.png").exists()
