"""make status on a smoke results folder: done, running (a log that just changed) and missing jobs, and the time left."""

import json
import re
import os
import time

from study.cli import main
from study.status import report


def test_status_with_one_job_missing_and_one_running(tmp_path, capsys):
    root = tmp_path / "smoke"
    kinds = ["nominal", "robust-l1", "robust-l2"]
    for kind in kinds[:2]:  # trained: two of three
        path = root / "receipts" / "train" / f"{kind}-seed0.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"run_id": kind, "seconds": 600.0}))
    log = root / "logs" / "train-robust-l2-seed0.log"  # the third is training: its log is fresh
    log.parent.mkdir(parents=True)
    log.write_text("robust-l2-seed0:  40%|####      | 16/40\n")
    evaluated = root / "receipts" / "evaluate" / "nominal-seed0.json"
    evaluated.parent.mkdir(parents=True)
    evaluated.write_text(json.dumps({"training_run_id": "nominal", "seconds": 60.0}))
    text = report("smoke", tmp_path, cores=2)
    assert text.splitlines()[0] == "smoke: 3 of 6 jobs done"
    assert "train     done   2   running   1   missing   0" in text
    assert "evaluate  done   1   running   0   missing   2" in text
    assert "running: robust-l2-seed0" in text
    # left: the running training (600 s median, minus the ~0 s it has run) + 2 evaluations of 60 s, over 2 cores;
    # no robust-l2 training and no robust evaluation has finished, so those are timed by the other kinds'
    assert "time left: roughly 6 min on 2 cores" in text and "robust-l2 and robust-l1 timed by other kinds' jobs" in text
    old = time.time() - 3600  # a log that went quiet an hour ago is a killed job, not a running one
    os.utime(log, (old, old))
    assert "train     done   2   running   0   missing   1" in report("smoke", tmp_path, cores=2)
    assert main(["status", "--profile", "smoke", "--results-dir", str(tmp_path), "--line"]) == 0
    assert capsys.readouterr().out.startswith("smoke: 3 of 6 jobs done; time left: roughly")
    assert main(["status", "--profile", "nope", "--results-dir", str(tmp_path)]) == 2


def test_the_ablation_expects_a_job_to_last_as_long_as_its_arms_finished_ones(tmp_path):
    from study import plan

    jobs = plan.ablation_jobs(tmp_path)
    left_out = next(job for job in jobs if job.name == "authors/robust-l1-seed1" and job.stage == "train")
    for job in jobs:
        if job is not left_out:
            seconds = 3000.0 if job.name.startswith("authors/") and job.stage == "train" else 100.0
            job.receipt.parent.mkdir(parents=True, exist_ok=True)
            job.receipt.write_text(json.dumps({"run_id": job.name, "seconds": seconds}))
    # the authors arm's robust jobs take 3,000 s; the other arms' robust-l1 jobs 100 s
    assert "time left: about 25 min on 2 cores" in report("ablation", tmp_path, cores=2)


def test_a_stage_without_a_finished_job_makes_the_estimate_a_lower_bound(tmp_path):
    path = tmp_path / "smoke" / "receipts" / "train" / "nominal-seed0.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"run_id": "nominal", "seconds": 600.0}))
    text = report("smoke", tmp_path, cores=2)  # the robust trainings are timed by the nominal one
    assert "time left: roughly 10 min on 2 cores" in text and "none finished yet to time evaluate" in text
    assert "robust-l1 and robust-l2 timed by other kinds' jobs" in text
    for kind in ("nominal", "robust-l1", "robust-l2"):  # quick: seed 0 of every kind done, seed 1 left
        path = tmp_path / "quick" / "receipts" / "train" / f"{kind}-seed0.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"run_id": kind, "seconds": 600.0}))
    text = report("quick", tmp_path, cores=2)
    assert "time left: at least 15 min on 2 cores" in text and "timed by other kinds" not in text


def test_nothing_finished_yet_makes_the_time_left_unknown(tmp_path):
    assert "time left: unknown until a job of each stage has finished" in report("smoke", tmp_path, cores=2)


def test_a_fresh_clone_is_timed_by_the_committed_runs_receipts(tmp_path):
    """No receipt of its own yet, but the committed exported runs say how long each job took."""
    from pathlib import Path

    committed = Path(__file__).resolve().parents[1] / "results" / "paper" / "exported-runs" / "receipts"
    seconds = [json.loads(p.read_text())["seconds"] for stage in ("train", "evaluate")
               for p in (committed / stage).glob("*.json")]
    assert len(seconds) == 42  # the paper profile's 21 trainings and 21 evaluations
    target = tmp_path / "paper" / "exported-runs" / "receipts"
    for stage in ("train", "evaluate"):
        (target / stage).mkdir(parents=True)
        for path in (committed / stage).glob("*.json"):
            (target / stage / path.name).write_text(path.read_text())
    text = report("paper", tmp_path, cores=2)
    assert "unknown" not in text and "timed by the committed runs' receipts" in text
    assert f"time left: about {sum(seconds) / 2 / 60:.0f} min on 2 cores" in text


def test_the_released_agents_jobs_and_an_arms_robust_job_timed_by_its_other_robust_jobs(tmp_path):
    from study import plan, released

    jobs = plan.released_jobs(tmp_path)
    specs = released.job_specs(str(tmp_path))
    pushed = len(released.push_victims(str(tmp_path)))
    attacks = (pushed * len(plan.EXPERIMENT_PUSH_BUDGETS) + len(released.las_victims(str(tmp_path))) * len(plan.LAS_BUDGETS)
               + pushed * 2 * sum(len(seeds) for _, seeds in plan.SNAPSHOT_LEARNED_CELLS))
    assert len(jobs) == 2 + sum(1 + len(spec.eval_receipts) for spec in specs) + attacks  # the import and its evaluation first
    assert [job.log.name for job in jobs[:2]] == ["nominal-seed0.import.log", "nominal-seed0.evaluate.log"]
    left_out = [job for job in jobs if job.name.startswith(f"{released.PAPER_LENGTH}/robust-l2")
                and job.part not in ("pushes", "las", "learned")]
    for job in jobs:
        if job in left_out:
            continue
        long_robust = job.name.startswith(f"{released.PAPER_LENGTH}/robust-l1") and job.stage == "train"
        seconds = 7000.0 if long_robust else 60.0
        job.receipt.parent.mkdir(parents=True, exist_ok=True)
        job.receipt.write_text(json.dumps({"run_id": job.name, "seconds": seconds}))
    text = report("released", tmp_path, cores=2)
    assert text.splitlines()[0] == f"released: {len(jobs) - len(left_out)} of {len(jobs)} jobs done"
    # no robust-l2 job of the paper-length arm finished: its robust-l1 jobs (7,000 s) time its 3
    # trainings, not the robust-l2 jobs of the short arms (60 s); 6 evaluations of 60 s
    assert len(left_out) == 9 and "time left: about 178 min on 2 cores" in text
    assert re.search(r"part paper-length +18 of +27 jobs done", text) and "part calibration" in text  # make authors-*


def test_a_part_of_the_study_and_a_learned_job_timed_by_its_adversary_and_its_evaluation(tmp_path, capsys):
    from study import plan

    jobs = plan.learned_jobs("smoke", tmp_path)
    done = jobs[0]
    done.receipt.parent.mkdir(parents=True)
    done.receipt.write_text(json.dumps({"training_run_id": "x", "seconds": 20.0}))
    trained = tmp_path / "smoke" / "receipts" / "adversary" / f"{done.name}.json"
    trained.parent.mkdir(parents=True)
    trained.write_text(json.dumps({"run_id": "a", "seconds": 100.0}))
    text = report("smoke", tmp_path, cores=2, part="learned")
    assert text.splitlines()[0] == f"smoke learned: 1 of {len(jobs)} jobs done"
    assert "learned   done   1" in text and "time spent     2.0 min" in text  # 100 s training + 20 s evaluation
    assert f"time left: roughly {(len(jobs) - 1) * 120 / 2 / 60:.0f} min on 2 cores" in text
    assert report("smoke", tmp_path, cores=2).splitlines()[0] == "smoke: 0 of 6 jobs done"  # the study's own jobs
    assert main(["status", "--profile", "ablation", "--part", "pushes", "--results-dir", str(tmp_path)]) == 2
    assert "experiment 'ablation' has the parts (none)" in capsys.readouterr().err


def test_every_part_the_status_names_is_one_part_accepts(tmp_path):
    """`make status PROFILE=faithful` lists parts as `PART=<name>`; each of them is a --part that works, and a
    part it does not list is one line naming the ones it has."""
    import re

    import pytest

    from study.config import ConfigError
    from study.status import report

    for profile in ("faithful", "released", "paper"):
        text = report(profile, tmp_path)
        named = re.findall(r"PART=([\w-]+)", text)
        assert named, profile
        for part in named:
            assert report(profile, tmp_path, part=part).startswith(f"{profile} {part}:")
        with pytest.raises(ConfigError, match="has the parts"):
            report(profile, tmp_path, part="bogus")
