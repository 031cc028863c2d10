"""No target rewrites a committed output from a store that lacks part of what it shows: on a fresh
clone whose store holds only some jobs, the targets that end in an analysis refuse in one line and
`git status` stays clean."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from helpers import clean_env
from study import chainerrl

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def clone(tmp_path_factory) -> Path:
    target = tmp_path_factory.mktemp("clone") / "repo"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(target)], check=True)
    return target


def _status(clone: Path) -> str:
    return subprocess.run(["git", "status", "--porcelain"], cwd=clone, capture_output=True, text=True,
                          check=True).stdout


def test_the_released_page_is_not_rebuilt_from_a_store_holding_only_the_released_agent(clone, tmp_path):
    folder = chainerrl.write_synthetic(tmp_path / "authors" / "PPOLunarLanderContinuous-v2", 3)
    done = subprocess.run(["make", "--no-print-directory", "authors-agent", "RELEASED_SIZE=smoke",
                           f"AUTHORS_AGENT={folder.parent}", f"PY={sys.executable}"],
                          cwd=clone, env=clean_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode != 0, done.stdout
    assert "rebuilding would drop" in done.stdout + done.stderr
    assert (clone / "results/released/receipts/evaluate/released/nominal-seed0.json").exists()  # the jobs ran
    assert _status(clone) == ""


def test_an_experiment_page_is_not_rebuilt_from_an_empty_store(clone):
    for command in (["released", "--rebuild-snapshot"], ["ablation", "--rebuild-snapshot"],
                    ["fast-path", "--rebuild-snapshot"], ["faithful", "--rebuild-snapshot"]):
        done = subprocess.run([sys.executable, "-m", "analysis", *command], cwd=clone, env=clean_env(),
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, (command, done.stderr)
    assert _status(clone) == ""
