"""A job's receipt: where it lives, spelled once (<results>/<profile>/receipts/<stage>/<name>.json),
and what it holds.

A receipt is the small JSON a finished job writes as its last act (make's target): the run it
made and what make, `make status`, export/import and the analysis need to know of it. Standard
library only: the modules that list jobs for make (study/plan.py, study/ablation.py,
study/released.py) run before the virtual environment exists. Paths are joined as text, the way
make spells its targets.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TypedDict

BUDGET_STAGES = ("sweep", "pushes", "las", "lasbox")
"""evaluation stages of one budget per job: the budget sweep (MAS and random noise, `make sweep`), the
fixed pushes (`make pushes`), LAS (`make las`) and the box-aware LAS (`make lasbox-jobs`); the study's tables
count none of them"""
ADVERSARY_STAGES = ("adversary", "learned")
"""a learned adversary's training (receipts/adversary/<victim>/b<B>-<norm>-a<seed>.json) and its victim's
evaluation under it (receipts/learned/<the same name>.json, the job's target)"""
STAGES = ("train", "evaluate", *BUDGET_STAGES, *ADVERSARY_STAGES)


class TrainReceipt(TypedDict, total=False):
    """receipts/train/<run name>.json: one training run (or an imported agent)."""

    run_id: str  # the MLflow run
    run_name: str
    stage: str  # "train"
    profile: str
    agent: str
    seed: int
    git_commit: str  # the code that made it; "-dirty" if the tree had uncommitted changes
    config_hash: str
    seconds: float  # how long the job took (make status estimates from it)
    episodes: int
    env_steps: int
    final_mean_return: float | None
    selection: dict  # best_update, best_return, updates: the snapshot selection, if it ran
    source: str  # an imported agent: "chainerrl", with sha256 (of its files) and updates
    sha256: dict
    updates: int


class CellReceipt(TypedDict):
    """One environment of an evaluation: its run and mean return."""

    run_id: str
    mean_return: float
    episodes: int


class EvaluationReceipt(TypedDict, total=False):
    """receipts/evaluate/<run name>.json (and .../best.json), receipts/<sweep|pushes|las>/<run name>/b<budget>.json:
    one trained agent evaluated in several environments (one run each)."""

    stage: str  # "evaluate", or one of BUDGET_STAGES
    profile: str
    training_run_id: str
    run_name: str
    git_commit: str
    seconds: float
    config_hashes: dict  # {cell: config hash}
    environments: dict  # {cell: CellReceipt}; a cell is the environment, `-p<seed>` for another policy seed
    snapshot: str  # "best" (the selection's snapshot) or "best-in-<environment>" (absent: the final agent)
    snapshot_update: int  # the update a best-in-<environment> snapshot was taken at
    budget: float  # a sweep cell's attack budget


def train_receipt(config, run_id: str, git_commit: str, config_hash: str, **fields) -> TrainReceipt:
    """The receipt of a training run of `config` (a RunConfig): what every training receipt holds,
    then `fields` (a trained agent's episodes, steps and return; an imported agent's source)."""
    return {"run_id": run_id, "run_name": config.run_name, "stage": "train", "profile": config.profile,
            "agent": config.agent, "seed": config.seed, "git_commit": git_commit, "config_hash": config_hash,
            **fields}


REQUIRED = {"train": ("run_id", "run_name", "stage", "profile"),
            "evaluate": ("training_run_id", "run_name", "stage", "profile", "environments")}
"""the keys every receipt of a kind has (read_receipt checks them)"""


def receipts_root(results: str, profile: str) -> str:
    return f"{results}/{profile}/receipts"


def sweep_cell(run: str, budget) -> str:
    """The job name of a cell of the budget sweep: the training run's name and the budget (`nominal-seed0/b0.5`)."""
    return f"{run}/b{float(budget):g}"


def adversary_cell(run: str, budget, norm: str, seed: int) -> str:
    """The job name of a learned adversary of a training run (`nominal-seed0/b0.5-l1-a0`): its receipt
    under receipts/adversary/ and its victim's evaluation under it, under receipts/learned/."""
    return f"{run}/b{float(budget):g}-{norm}-a{seed}"


def best_snapshot(name: str) -> str:
    """The job name of the evaluation of a training run's best snapshot (`arm/nominal-seed0/best`)."""
    return snapshot_job(name, "best")


def snapshot_job(name: str, snapshot: str) -> str:
    """The job name of the evaluation of a snapshot other than the final one (`nominal-seed0/best-in-mas-l1`)."""
    return f"{name}/{snapshot}"


def receipt(results: str, profile: str, stage: str, name: str) -> str:
    """The receipt of job `name` (a run name: kind-seedN, arm/kind-seedN, ...) of a stage."""
    return f"{receipts_root(results, profile)}/{stage}/{name}.json"


class ReceiptError(ValueError):
    """A receipt that is missing, not JSON or lacks a key (the message names its path)."""


def read_receipt(path) -> TrainReceipt | EvaluationReceipt:
    """The receipt at `path` (a training receipt if it names a `run_id`, else an evaluation's),
    or ReceiptError naming it and what is wrong."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise ReceiptError(f"cannot read receipt {path}: {error}") from error
    if not isinstance(data, dict):
        raise ReceiptError(f"receipt {path} is not a JSON object")
    missing = [key for key in REQUIRED["train" if "run_id" in data else "evaluate"] if key not in data]
    if missing:
        raise ReceiptError(f"receipt {path} lacks {', '.join(missing)}")
    return data


def receipt_path(results_dir, profile: str, stage: str, name: str) -> Path:
    """``receipt`` as a Path."""
    return Path(receipt(str(results_dir), profile, stage, name))


def merge_evaluation(earlier: EvaluationReceipt | None, new: EvaluationReceipt) -> EvaluationReceipt:
    """The receipt an evaluation job writes where `earlier` already is: `new`, keeping the cells of
    `earlier` that `new` did not evaluate again, if both evaluated the same training run.

    A job of make evaluates every cell, so this changes nothing there; an evaluation by hand of some
    environments (`--environments nominal`) would otherwise drop the other cells from the receipt,
    and with them the runs that make, `make status` and `make export` know of.
    """
    if not earlier or earlier.get("training_run_id") != new["training_run_id"] \
            or earlier.get("snapshot") != new.get("snapshot") \
            or set(earlier.get("environments", {})) <= set(new["environments"]):  # a whole job again
        return new
    merged = dict(new)
    merged["environments"] = {**earlier.get("environments", {}), **new["environments"]}
    merged["config_hashes"] = {**earlier.get("config_hashes", {}), **new.get("config_hashes", {})}
    merged["seconds"] = round(earlier.get("seconds", 0.0) + new.get("seconds", 0.0), 1)
    return merged
