"""The released experiment's runs read back: receipts -> runs -> episodes and metrics (the only IO)."""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path

import pandas as pd

from analysis.loader import LoaderError, MissingRunsError, finished_run_episodes
from analysis.released.calibration import FINGERPRINTS
from study import released, tracking
from study.config import agent_name, parse_agent_name
from study.receipts import read_receipt

SNAPSHOT_FILES = {"eval": "eval_episodes.parquet", "train": "train_episodes.parquet", "runs": "runs.parquet",
                  "sections": "sections.parquet"}
"""the experiment's snapshot: each table `load` returns, and the file it is kept in"""
EVAL_COLUMNS = ["arm", "kind", "seed", "snapshot", "environment", "policy_seed", "episode", "env_seed",
                "return_scaled", "length", "attack_delta_norm", "outcome"]
TRAIN_COLUMNS = ["arm", "kind", "seed", "episode", "return_scaled"]
_CELL = re.compile(  # read back what study.jobs.evaluation_cell writes
    r"^(?P<environment>.+?)(?:-p(?P<policy_seed>\d+))?$")


def _jobs(results_dir: Path, size: str) -> list[tuple[str, str, int, str, tuple[str, ...]]]:
    """(arm, kind, seed, training receipt, evaluation receipts) of every job, the released agent first."""
    results = str(results_dir)
    jobs = [(released.RELEASED, "nominal", 0, released.released_receipt(results),
             (released.released_eval_receipt(results),))]
    for spec in released.job_specs(results, size):
        arm, kind, seed = parse_agent_name(spec.name)
        jobs.append((arm, kind, seed, spec.train_receipt, spec.eval_receipts))
    return jobs


SECTIONS = ("released agent", "calibration", "robust arms", "paper length")
"""the page's parts, each written once all its jobs are evaluated (`make authors-agent`,
`authors-calibration`, `authors-robust`)"""


def _section(arm: str) -> str:
    if arm == released.RELEASED:
        return SECTIONS[0]
    if arm == released.PAPER_LENGTH:
        return SECTIONS[3]
    return SECTIONS[1] if arm.startswith("cal-") else SECTIONS[2]


def load(results_dir: Path, size: str = "full", available_only: bool = False) -> dict[str, pd.DataFrame]:
    """{'eval': episodes of every evaluation, 'train': the training episodes of every trained run (the
    released agent has none here), 'runs': one row per training run with its metrics, 'sections':
    each part's jobs and how many are evaluated}.

    A part is loaded once every one of its jobs is evaluated (available_only: whatever is evaluated,
    a preliminary look); refuses, naming what to run, when no part is."""
    jobs = _jobs(results_dir, size)
    evaluated = {job[:3]: all(Path(r).exists() for r in job[4]) for job in jobs}
    sections = []
    for name in SECTIONS:
        part = [job for job in jobs if _section(job[0]) == name]
        done = sum(evaluated[job[:3]] for job in part)
        sections.append({"section": name, "jobs": len(part), "evaluated": done})
    complete = {row["section"] for row in sections if row["jobs"] and row["evaluated"] == row["jobs"]}
    wanted = [job for job in jobs if evaluated[job[:3]] and (available_only or _section(job[0]) in complete)]
    if not wanted:
        raise MissingRunsError("no part of profile 'released' is evaluated yet: " + "; ".join(
            f"{row['section']} {row['evaluated']} of {row['jobs']} jobs" for row in sections)
            + "; run `make authors-agent AUTHORS_AGENT=<folder>` first")
    store = tracking.client(results_dir)
    runs, episodes, training = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for arm, kind, seed, train_receipt, eval_receipts in wanted:
            trained = read_receipt(train_receipt)
            run = store.get_run(trained["run_id"])
            if run.info.status != "FINISHED":
                raise LoaderError(f"{agent_name(kind, seed, arm)}: training run {trained['run_id']} is {run.info.status}")
            if arm != released.RELEASED:
                frame = finished_run_episodes(store, trained["run_id"], tmp)
                training.append(frame.assign(arm=arm, kind=kind, seed=seed)[TRAIN_COLUMNS])
            metrics = run.data.metrics
            runs.append({"arm": arm, "kind": kind, "seed": seed, "run_id": trained["run_id"],
                         **{key: metrics.get(key, math.nan) for key in
                            (*FINGERPRINTS, "selection_best_return", "selection_best_update", "env_steps")}})
            for path in eval_receipts:
                receipt = read_receipt(path)
                if receipt["training_run_id"] != trained["run_id"]:
                    raise LoaderError(f"{path} evaluates run {receipt['training_run_id']}, not the training run "
                                      f"{trained['run_id']} of its job; rerun make")
                snapshot = receipt.get("snapshot", "final")
                for cell, entry in receipt["environments"].items():
                    match = _CELL.match(cell)
                    frame = finished_run_episodes(store, entry["run_id"], tmp)
                    episodes.append(frame.assign(arm=arm, kind=kind, seed=seed, snapshot=snapshot,
                                                 environment=match["environment"],
                                                 policy_seed=int(match["policy_seed"] or 0)))
    evaluation = pd.concat(episodes, ignore_index=True)
    evaluation = evaluation[[c for c in EVAL_COLUMNS if c in evaluation.columns]]
    train = pd.concat(training, ignore_index=True) if training else pd.DataFrame(columns=TRAIN_COLUMNS)
    return {"eval": evaluation, "train": train, "runs": pd.DataFrame(runs), "sections": pd.DataFrame(sections)}
