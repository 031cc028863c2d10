"""The released experiment's runs read back: receipts -> runs -> episodes and metrics (the only IO)."""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path

import pandas as pd

from analysis.loader import LoaderError, MissingRunsError, evaluation_episodes, training_episodes
from analysis.released.calibration import FINGERPRINTS
from study import plan, released, tracked_run, tracking
from study.config import parse_agent_name
from study.receipts import read_receipt

SNAPSHOT_FILES = {"eval": "eval_episodes.parquet", "train": "train_episodes.parquet", "runs": "runs.parquet",
                  "sections": "sections.parquet"}
"""the experiment's snapshot: each table `load` returns, and the file it is kept in"""
EVAL_COLUMNS = ["arm", "kind", "seed", "snapshot", "environment", "policy_seed", "episode", "env_seed",
                "return_scaled", "length", "attack_delta_norm", "outcome"]
TRAIN_COLUMNS = ["arm", "kind", "seed", "episode", "return_scaled"]
_CELL = re.compile(  # read back what study.jobs.evaluation_cell writes
    r"^(?P<environment>.+?)(?:-p(?P<policy_seed>\d+))?$")


SECTIONS = {"agent": "released agent", "calibration": "calibration", "robust": "robust arms",
            "paper-length": "paper length"}
"""the page's parts (study.plan's parts of the released jobs) by their names on the page, each written
once all its jobs are evaluated (`make authors-<part>`)"""


def load(results_dir: Path, size: str = "full", available_only: bool = False) -> dict[str, pd.DataFrame]:
    """{'eval': episodes of every evaluation, 'train': the training episodes of every trained run (the
    released agent has none here), 'runs': one row per training run with its metrics, 'sections':
    each part's agents and how many are evaluated}.

    A part is loaded once every one of its jobs (study.plan's released_jobs) is done (available_only:
    every agent whose jobs are, a preliminary look); refuses, naming what to run, when no part is."""
    jobs = [job for job in plan.released_jobs(Path(results_dir), size) if job.part in SECTIONS]  # not its pushes' page
    agents = {}  # (part, name) -> whether every job of the agent is done
    for job in jobs:
        agents[job.part, job.name] = agents.get((job.part, job.name), True) and job.receipt.exists()
    sections = [{"section": SECTIONS[part], "jobs": sum(p == part for p, _ in agents),
                 "evaluated": sum(done for (p, _), done in agents.items() if p == part)} for part in SECTIONS]
    complete = {part for part, row in zip(SECTIONS, sections) if row["jobs"] and row["evaluated"] == row["jobs"]}
    wanted = [job for job in jobs if agents[job.part, job.name] and (available_only or job.part in complete)]
    if not wanted:
        raise MissingRunsError("no part of profile 'released' is evaluated yet: " + "; ".join(
            f"{row['section']} {row['evaluated']} of {row['jobs']} jobs" for row in sections)
            + "; run `make authors-agent AUTHORS_AGENT=<folder>` first")
    store = tracking.client(results_dir)
    runs, episodes, training = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for job in wanted:
            arm, kind, seed = parse_agent_name(job.name)
            if job.stage == "train":
                trained = read_receipt(job.receipt)
                run = store.get_run(trained["run_id"])
                if run.info.status != "FINISHED":
                    raise LoaderError(f"{job.name}: training run {trained['run_id']} is {run.info.status}")
                if arm != released.RELEASED:
                    frame = training_episodes(store, job, tmp)
                    training.append(frame.assign(arm=arm, kind=kind, seed=seed)[TRAIN_COLUMNS])
                metrics = run.data.metrics
                # the run's id where it was made (an imported run's tag keeps it): the same from every store
                runs.append({"arm": arm, "kind": kind, "seed": seed,
                             "run_id": run.data.tags.get(tracked_run.TAG_ORIGINAL, run.info.run_id),
                             **{key: metrics.get(key, math.nan) for key in
                                (*FINGERPRINTS, "selection_best_return", "selection_best_update", "env_steps")}})
                continue
            for receipt, cell, frame in evaluation_episodes(store, job, tmp):
                match = _CELL.match(cell)
                episodes.append(frame.assign(arm=arm, kind=kind, seed=seed, snapshot=receipt.get("snapshot", "final"),
                                             environment=match["environment"],
                                             policy_seed=int(match["policy_seed"] or 0)))
    evaluation = pd.concat(episodes, ignore_index=True)
    evaluation = evaluation[[c for c in EVAL_COLUMNS if c in evaluation.columns]]
    train = pd.concat(training, ignore_index=True) if training else pd.DataFrame(columns=TRAIN_COLUMNS)
    return {"eval": evaluation, "train": train, "runs": pd.DataFrame(runs), "sections": pd.DataFrame(sections)}
