"""Where a job's receipt lives, spelled once: <results>/<profile>/receipts/<stage>/<name>.json.

A receipt is the small JSON a finished job writes as its last act (make's target). Standard library
only: the modules that list jobs for make (study/ablation.py, study/released.py) run before the
virtual environment exists. Paths are joined as text, the way make spells its targets.
"""

from __future__ import annotations

import json
from pathlib import Path

STAGES = ("train", "evaluate", "sweep")


def receipts_root(results: str, profile: str) -> str:
    return f"{results}/{profile}/receipts"


def sweep_cell(run: str, budget) -> str:
    """The job name of a cell of the budget sweep: the training run's name and the budget (`nominal-seed0/b0.5`)."""
    return f"{run}/b{float(budget):g}"


def best_snapshot(name: str) -> str:
    """The job name of the evaluation of a training run's best snapshot (`arm/nominal-seed0/best`)."""
    return f"{name}/best"


def receipt(results: str, profile: str, stage: str, name: str) -> str:
    """The receipt of job `name` (a run name: kind-seedN, arm/kind-seedN, ...) of a stage."""
    return f"{receipts_root(results, profile)}/{stage}/{name}.json"


class ReceiptError(ValueError):
    """A receipt that is missing or not JSON (the message names its path)."""


def read_receipt(path) -> dict:
    """The receipt at `path`, or ReceiptError naming it."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise ReceiptError(f"cannot read receipt {path}: {error}") from error


def receipt_path(results_dir, profile: str, stage: str, name: str) -> Path:
    """``receipt`` as a Path."""
    return Path(receipt(str(results_dir), profile, stage, name))
