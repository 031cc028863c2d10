"""The fast-path experiment (docs/method.md, section 11): its statistics against references computed
another way, its verdicts, its make rules from its one job list, and the whole experiment at smoke
size in process into a temporary store."""

from __future__ import annotations

import math
import shlex
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from analysis import fast_path
from analysis.cli import main as analysis_main
from analysis.stats import equivalence_verdict, mean_t_interval
from study import plan, tracking
from study.cli import main

DIRTY_OK = "--allow-dirty"


def test_the_t_interval_is_students_by_hand():
    # x = 1, 2, 3: mean 2, sd 1, t(0.975; 2 df) = 4.302653 (tables), half-width 4.302653 / sqrt(3)
    mean, low, high = mean_t_interval([1.0, 2.0, 3.0])
    assert mean == 2.0
    assert high - mean == pytest.approx(4.302653 / math.sqrt(3), rel=1e-6)
    assert mean - low == pytest.approx(high - mean)
    # against scipy's own interval of a mean
    x = np.random.default_rng(0).normal(0.3, 0.5, size=7)
    expected = sps.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=sps.sem(x))
    assert mean_t_interval(x)[1:] == pytest.approx(expected)


@pytest.mark.parametrize("low, high, verdict", [
    (-0.05, 0.08, "the same"), (-0.1, 0.1, "the same"), (0.02, 0.09, "the same"),
    (0.2, 0.9, "differs"), (-1.3, -0.01, "differs"), (-1.3, 1.2, "cannot tell"), (-0.05, 0.3, "cannot tell"),
    (math.nan, math.nan, "cannot tell")])
def test_the_verdict_reads_the_interval_against_the_margin(low, high, verdict):
    assert equivalence_verdict(low, high, 0.1) == verdict


def _endpoints(shift: float, noise: float, seeds: int = 5) -> pd.DataFrame:
    rng = np.random.default_rng(1)
    rows = []
    for kind in fast_path.OWN_ENVIRONMENT:
        for seed in range(seeds):
            base = rng.normal(1.0, 0.7)
            for path in plan.FAST_PATH_PATHS:
                value = base + (shift if path == "fast" else 0.0) + rng.normal(0, noise)
                rows.append({"path": path, "kind": kind, "seed": seed, "final return": value, "curve area": value / 2})
    return pd.DataFrame(rows)


def test_the_comparison_finds_a_shift_and_the_sameness_it_is_given():
    shifted = fast_path.comparison_table(_endpoints(shift=1.0, noise=0.01))
    assert set(shifted["verdict"]) == {"differs"}
    assert shifted["difference"].iloc[0] == pytest.approx(1.0, abs=0.02)
    same = fast_path.comparison_table(_endpoints(shift=0.0, noise=0.001))
    assert set(same["verdict"]) == {"the same"}
    wide = fast_path.comparison_table(_endpoints(shift=0.0, noise=1.0))
    assert set(wide["verdict"]) == {"cannot tell"}
    assert (wide["seeds"] == 5).all()


def test_the_make_rules_run_the_job_lists_commands():
    rules = subprocess.run([sys.executable, "-S", "-m", "study.plan", "experiment", plan.FAST_PATH, "R", "full"],
                           capture_output=True, text=True, check=True).stdout
    jobs = plan.fast_path_jobs("R")
    assert len(jobs) == 2 * 2 * len(plan.FAST_PATH_KINDS) * 5
    for job in jobs:
        assert f"{job.receipt}: {job.needs or ''} |" in rules
        assert shlex.join(job.argv) in rules
    listed = next(line for line in rules.splitlines() if line.startswith("FAST_PATH_RECEIPTS := "))
    assert listed.split(" := ")[1].split() == [str(job.receipt) for job in jobs]
    assert sum(job.stage == "train" and "--ppo.update-path fast" in shlex.join(job.argv) for job in jobs) == 10


def test_smoke_experiment_into_a_temporary_store(tmp_path):
    results, figures = tmp_path / "results", tmp_path / "figures"
    jobs = plan.fast_path_jobs(results, "smoke")
    for job in jobs:  # the plan's order: each evaluation after its training
        assert main([*job.argv, DIRTY_OK, "--results-dir", str(results), "--no-progress"]) == 0, job.name
    assert analysis_main(["fast-path", "--results-dir", str(results), "--figures-dir", str(figures), "--size", "smoke",
                          "--rebuild-snapshot"]) == 0
    store = tracking.client(results)
    experiment = tracking.require_experiment(plan.FAST_PATH, results)
    runs = [r for r in store.search_runs([experiment], "tags.`study.stage` = 'train'") if r.info.status == "FINISHED"]
    assert sorted(r.data.params["ppo.update_path"] for r in runs) == ["fast", "fast", "reference", "reference"]
    table = pd.read_csv(results / plan.FAST_PATH / "fast-path.csv")
    assert len(table) == len(fast_path.OWN_ENVIRONMENT) * len(fast_path.ENDPOINTS)
    assert (table["seeds"] == 1).all() and set(table["verdict"]) == {"cannot tell"}  # one seed has no interval
    page = (results / plan.FAST_PATH / "fast-path.md").read_text()
    assert "4 of 4 jobs evaluated" in page
    assert (figures / plan.FAST_PATH / "training-curves.png").exists()
    # the page reruns from its snapshot alone, byte for byte
    before = page
    assert analysis_main(["fast-path", "--results-dir", str(results), "--figures-dir", str(figures), "--size", "smoke"]) == 0
    assert (results / plan.FAST_PATH / "fast-path.md").read_text() == before
