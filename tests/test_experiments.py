"""The experiments of study/plan.py's EXPERIMENTS as data: their job lists, the snapshots the faithful
arm's rules evaluate, one receipt per job, and the make rules generated from the lists."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from study import plan
from study.config import AGENT_KINDS, ConfigError, agent_name, parse_agent_name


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
    assert all(plan.make_command(job) in rules for job in jobs)


def test_the_faithful_arm_is_the_planned_one():
    jobs = [job for job in plan.faithful_jobs(Path("R")) if job.part == "arm"]
    trains = [job for job in jobs if job.stage == "train"]
    assert len(trains) == 3 * 10
    assert all(f"--ppo.update-path {plan.FAITHFUL_UPDATE_PATH}" in shlex.join(job.argv) for job in trains)
    assert all("--select-environments nominal mas-l1 mas-l2" in shlex.join(job.argv) for job in trains)
    snapshots = {(job.name, job.argv[job.argv.index("--snapshot") + 1]) for job in jobs if job.stage == "evaluate"}
    assert {s for n, s in snapshots if n == "nominal-seed3"} == {"final", "best-in-nominal", "best-in-mas-l1", "best-in-mas-l2"}
    assert {s for n, s in snapshots if n == "robust-l2-seed9"} == {"final", "best-in-mas-l2", "best-in-nominal"}
    assert len(snapshots) == 10 * (4 + 3 + 3)


def test_the_noise_control_is_the_arm_s_robust_recipe_under_noise_of_the_full_budget():
    """docs/method.md, section 15: the robust agents' argv with `--adversary random-full` and its own variant,
    every snapshot the rules name evaluated as the arm's, the claim-2 snapshot under the pushes at 0.25."""
    jobs = plan.faithful_jobs(Path("R"))
    arm = {job.name: job for job in jobs if job.part == "arm" and job.stage == "train"}
    noise = [job for job in jobs if job.part == plan.NOISE]
    trains = [job for job in noise if job.stage == "train"]
    assert len(trains) == 2 * 10 and {job.kind for job in trains} == {"robust-l1", "robust-l2"}
    for job in trains:
        assert job.name == f"noise/{job.kind}-seed{job.seed}"
        mas_trained = arm[f"{job.kind}-seed{job.seed}"].argv
        assert job.argv == (*mas_trained, "--adversary", "random-full", "--variant", "noise")
    evaluations = [job for job in noise if job.stage == "evaluate"]
    assert len(evaluations) == 20 * 3 and all(job.needs in {t.receipt for t in trains} for job in evaluations)
    pushes = [job for job in noise if job.stage == "pushes"]
    assert len(pushes) == 20 and {job.budget for job in pushes} == {"0.25"}
    assert {job.argv[job.argv.index("--snapshot") + 1] for job in pushes} == {"best-in-mas-l1", "best-in-mas-l2"}
    assert len({job.receipt for job in jobs}) == len(jobs)  # no receipt of the control is one of the arm's



@pytest.mark.parametrize("name", list(plan.EXPERIMENTS))
def test_every_trained_agent_is_named_by_agent_name_and_read_back_by_its_parser(name):
    trains = [job for job in plan.EXPERIMENTS[name](Path("R")) if job.stage == "train"]
    assert trains
    for job in trains:
        arm, kind, seed = parse_agent_name(job.name)
        assert agent_name(kind, seed, arm) == job.name and kind in AGENT_KINDS
    assert parse_agent_name(agent_name("robust-l1", 12, "fast")) == ("fast", "robust-l1", 12)
    for bad in ("nominal", "nominal-seedx", "-seed1", "arm/"):
        with pytest.raises(ConfigError, match="not an agent's name"):
            parse_agent_name(bad)
