"""The ablation end to end at smoke size through real `make`: every arm trains and evaluates into its
own experiment, the fine-tuned arm starts from its reference nominal run, the tables come out."""

from __future__ import annotations

import json

import pandas as pd

from study import ablation, tracking
from test_make import make  # the same make runner, without the user's make state

DIRTY_OK = ("TRAIN_FLAGS=--allow-dirty", "EVAL_FLAGS=--allow-dirty")
"""a committed profile's jobs refuse a tree with uncommitted changes; a test runs on whatever tree it has"""


def test_smoke_make_ablation_into_a_temporary_store(tmp_path, job_python):
    results, figures = tmp_path / "results", tmp_path / "figures"
    done = make("ablation", "ABLATION_SIZE=smoke", f"RESULTS={results}", f"FIGURES={figures}", f"PY={job_python}",
                *DIRTY_OK, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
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
    again = make("ablation", "ABLATION_SIZE=smoke", f"RESULTS={results}", f"FIGURES={figures}", f"PY={job_python}",
                *DIRTY_OK, timeout=600)
    assert again.returncode == 0 and "train " not in again.stdout  # resumable: nothing left to do
