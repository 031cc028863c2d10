"""Where a job's receipt lives, spelled once: <results>/<profile>/receipts/<stage>/<name>.json.

A receipt is the small JSON a finished job writes as its last act (make's target). Standard library
only: the modules that list jobs for make (study/ablation.py, study/released.py) run before the
virtual environment exists. Paths are joined as text, the way make spells its targets.
"""

from __future__ import annotations

from pathlib import Path

STAGES = ("train", "evaluate", "sweep")


def receipts_root(results: str, profile: str) -> str:
    return f"{results}/{profile}/receipts"


def receipt(results: str, profile: str, stage: str, name: str) -> str:
    """The receipt of job `name` (a run name: kind-seedN, arm/kind-seedN, ...) of a stage."""
    return f"{receipts_root(results, profile)}/{stage}/{name}.json"


def receipt_path(results_dir, profile: str, stage: str, name: str) -> Path:
    """``receipt`` as a Path."""
    return Path(receipt(str(results_dir), profile, stage, name))
