"""The experiments of study/plan.py's EXPERIMENTS as data: their job lists, the snapshots the faithful
arm's rules evaluate, one receipt per job, and the make rules generated from the lists."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from study import plan


@pytest.mark.parametrize("name", list(plan.EXPERIMENTS))
def test_every_job_has_its_own_receipt_and_waits_for_the_training_it_reads(name):
    jobs = plan.EXPERIMENTS[name](Path("R"))
    receipts = [job.receipt for job in jobs]
    assert len(set(receipts)) == len(receipts)
    trains = {job.receipt for job in jobs if job.stage == "train"}
    for job in jobs:
        if job.stage == "evaluate":
            assert job.needs in trains and str(job.needs) in job.argv
    rules = subprocess.run([sys.executable, "-S", "-m", "study.plan", "experiment", name, "R", "full"],
                           capture_output=True, text=True, check=True).stdout
    assert all(shlex.join(job.argv) in rules for job in jobs)


def test_the_faithful_arm_is_the_planned_one():
    jobs = plan.faithful_jobs(Path("R"))
    trains = [job for job in jobs if job.stage == "train"]
    assert len(trains) == 3 * 10
    assert all(f"--ppo.update-path {plan.FAITHFUL_UPDATE_PATH}" in shlex.join(job.argv) for job in trains)
    assert all("--select-environments nominal mas-l1 mas-l2" in shlex.join(job.argv) for job in trains)
    snapshots = {(job.name, job.argv[job.argv.index("--snapshot") + 1]) for job in jobs if job.stage == "evaluate"}
    assert {s for n, s in snapshots if n == "nominal-seed3"} == {"final", "best-in-nominal", "best-in-mas-l1", "best-in-mas-l2"}
    assert {s for n, s in snapshots if n == "robust-l2-seed9"} == {"final", "best-in-mas-l2", "best-in-nominal"}
    assert len(snapshots) == 10 * (4 + 3 + 3)
