"""Progress of a whole study: jobs done, running and missing per stage, time spent, time left.

A job is done when its receipt exists, running when its log changed in the last two minutes
(a killed job's log goes quiet), missing otherwise. The estimate of the time left sums the
expected duration of every job not done (the median of the finished jobs of the same stage, arm
and kind, else of the arm's jobs as alike (robust ones, or nominal), else of the same stage and
kind, else of the stage, which the text then says), minus what the running ones already spent,
over the cores make uses.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from pathlib import Path

from study import plan
from study.config import ConfigError
from study.plan import Job
from study.receipts import receipts_root

RUNNING_WINDOW = 120.0  # seconds since a log last changed for its job to count as running
PARTS = {"study": lambda profile, results_dir: plan.study_jobs(profile, results_dir),
         "sweep": plan.sweep_jobs, "pushes": plan.pushes_jobs, "learned": plan.learned_jobs, "las": plan.las_jobs,
         "edge": plan.edge_jobs, "lasbox": plan.las_box_jobs}
"""the parts of a study profile `status --part` reports on: the study itself (training and evaluation), the
budget sweep, the fixed pushes, the learned adversaries, LAS, the full-strength adversaries (with their pilot)
and the box-aware LAS (study/plan.py's job lists)"""


def parts_of(profile: str, results_dir: Path) -> list[str]:
    """The parts `--part` takes for a profile: PARTS for a study profile, the parts its jobs name for an experiment."""
    if profile in plan.EXPERIMENTS:
        return ["study", *dict.fromkeys(job.part for job in plan.EXPERIMENTS[profile](results_dir) if job.part)]
    return list(PARTS)


def jobs(profile: str, results_dir: Path, part: str = "study") -> list[Job]:
    """The jobs of a profile, or of one of its parts: of a study profile, a part of PARTS; of an experiment, a
    part its jobs name (study.plan.Job.part: the faithful experiment's `arm`, `pushes`, `noise`, ...)."""
    if profile in plan.EXPERIMENTS:
        every = plan.EXPERIMENTS[profile](results_dir)
        if part == "study":
            return every
        parts = list(dict.fromkeys(job.part for job in every if job.part))
        if part not in parts:
            raise ConfigError(f"--part {part!r}: experiment {profile!r} has the parts "
                              f"{', '.join(parts) if parts else '(none)'}")
        return [job for job in every if job.part == part]
    if part not in PARTS:
        raise ConfigError(f"--part {part!r}: a study profile has the parts {', '.join(PARTS)}")
    return PARTS[part](profile, results_dir) if part != "study" else plan.study_jobs(profile, results_dir)


def _arm(job: Job) -> str:
    """the arm of an ablation or released-agent job ('' in the study)"""
    return job.name.split("/")[0] if job.profile in plan.EXPERIMENTS else ""


def _attacked(job: Job) -> bool:
    return job.kind.startswith("robust")


def _state(job: Job, now: float) -> str:
    if job.receipt.exists():
        return "done"
    if job.log.exists() and now - job.log.stat().st_mtime < RUNNING_WINDOW:
        return "running"
    return "missing"


def _duration(job: Job, receipt: Path | None = None) -> float | None:
    """The seconds a job's receipt records; a learned-adversary job's are its evaluation's plus its
    adversary's training (receipts/adversary/ beside receipts/learned/)."""
    receipt = receipt or job.receipt
    try:
        seconds = float(json.loads(receipt.read_text())["seconds"])
        if job.stage == "learned":
            trained = Path(str(receipt).replace("/receipts/learned/", "/receipts/adversary/"))
            seconds += float(json.loads(trained.read_text())["seconds"])
        return seconds
    except (OSError, ValueError, KeyError):
        return None


def _committed_duration(job: Job, results_dir: Path) -> float | None:
    """How long the job took when the committed runs were made: its receipt under exported-runs/."""
    root = Path(results_dir) / job.profile
    try:
        relative = job.receipt.relative_to(receipts_root(str(results_dir), job.profile))
    except ValueError:
        return None
    return _duration(job, root / "exported-runs" / "receipts" / relative)


SCALED_FROM = "paper"
"""the profile whose committed receipts time a smaller study profile's jobs (quick, smoke: the same jobs, fewer episodes)"""


def _scaled_committed_duration(job: Job, results_dir: Path) -> float | None:
    """A study profile's job timed by the committed receipt of the same job of SCALED_FROM, scaled by
    the profiles' episodes (training or evaluation): a rough guide, since later episodes are longer."""
    from study.config import get_profile

    if job.profile in (SCALED_FROM, *plan.EXPERIMENTS):
        return None
    relative = job.receipt.relative_to(receipts_root(str(results_dir), job.profile))
    seconds = _duration(job, Path(results_dir) / SCALED_FROM / "exported-runs" / "receipts" / relative)
    if seconds is None:
        return None
    ours, theirs = get_profile(job.profile), get_profile(SCALED_FROM)
    ratio = (ours.train_episodes / theirs.train_episodes if job.stage == "train"
             else ours.eval_episodes / theirs.eval_episodes)
    return seconds * ratio


def _part_lines(profile: str, results_dir: Path, part: str, states: dict) -> list[str]:
    """The breakdown by part: of an experiment whose jobs have parts (study.plan.Job.part), each part's
    jobs done; of a study profile, each other part of PARTS (its jobs done; `--part` gives its stages)."""
    if profile in plan.EXPERIMENTS:
        parts = dict.fromkeys(job.part for job in states if job.part)
        return [f"  part {name:13s} {sum(states[j] == 'done' for j in states if j.part == name):4d} of "
                f"{sum(j.part == name for j in states):4d} jobs done (PART={name}: its stages and time)" for name in parts]
    if part != "study":
        return []
    lines = []
    for name, part_jobs in PARTS.items():
        if name != "study":
            listed = part_jobs(profile, results_dir)
            lines.append(f"  part {name:13s} {sum(job.receipt.exists() for job in listed):4d} of {len(listed):4d} "
                         f"jobs done (PART={name}: its stages and time)")
    return lines


def committed_jobs(profile: str, results_dir: Path) -> int:
    """Jobs of the profile whose runs are committed (their receipts under exported-runs/): `make import` loads them."""
    return sum(_committed_duration(job, results_dir) is not None for job in jobs(profile, results_dir))


def report(profile: str, results_dir: Path, cores: int | None = None, now: float | None = None,
           one_line: bool = False, part: str = "study") -> str:
    """The status text of a profile (or the ablation), or of one part of PARTS of a study profile; one_line:
    its first and last lines, joined."""
    now = time.time() if now is None else now
    cores = cores or len(os.sched_getaffinity(0))
    all_jobs = jobs(profile, results_dir, part)
    states = {job: _state(job, now) for job in all_jobs}
    durations = {job: _duration(job) for job in all_jobs if states[job] == "done"}
    # a fresh clone has no receipts of its own: the committed runs' receipts say how long each job took
    committed = {job: _committed_duration(job, results_dir) for job in all_jobs if states[job] != "done"}
    importable = sum(value is not None for value in committed.values())
    scaled = {job: _scaled_committed_duration(job, results_dir) for job, value in committed.items() if value is None}
    by_committed = by_scaled = False
    lines = [f"{profile}{'' if part == 'study' else f' {part}'}: {sum(s == 'done' for s in states.values())} of "
             f"{len(all_jobs)} jobs done"
             + (f"; {importable} not done here are committed (results/{profile}/exported-runs): `make import "
                f"PROFILE={profile}` loads their runs, no training" if importable else "")]
    left = 0.0
    unknown: list[str] = []  # stages with jobs to do and none finished to time them by
    proxied: list[str] = []  # kinds with jobs to do and none finished: timed by their stage's other kinds
    for stage in dict.fromkeys(job.stage for job in all_jobs):  # in the order of the job list
        stage_jobs = [job for job in all_jobs if job.stage == stage]
        counts = {state: sum(states[job] == state for job in stage_jobs) for state in ("done", "running", "missing")}
        spent = sum(d for job, d in durations.items() if job.stage == stage and d is not None)
        lines.append(f"  {stage:9s} done {counts['done']:3d}   running {counts['running']:3d}   "
                     f"missing {counts['missing']:3d}   time spent {spent / 60:7.1f} min")
        for job in stage_jobs:
            if states[job] == "running":
                lines.append(f"    running: {job.name} (log {job.log})")
        finished = [d for job, d in durations.items() if job.stage == stage and d is not None]
        for job in stage_jobs:
            if states[job] == "done":
                continue
            alike = [d for j, d in durations.items() if j.stage == stage and _arm(j) == _arm(job) and j.kind == job.kind]
            # an arm's robust-l1 and robust-l2 jobs both run the attack at every step: alike in cost
            arm_attacked = [d for j, d in durations.items() if j.stage == stage and _arm(j) == _arm(job)
                            and _attacked(j) == _attacked(job)] if _arm(job) else []
            same_kind = [d for j, d in durations.items() if j.stage == stage and j.kind == job.kind]
            known = [d for d in (alike or arm_attacked or same_kind or finished) if d is not None]
            if known and not (alike or same_kind) and job.kind not in proxied:
                proxied.append(job.kind)
            expected = statistics.median(known) if known else None
            if expected is None and committed.get(job) is not None:
                expected, by_committed = committed[job], True
            if expected is None and scaled.get(job) is not None:
                expected, by_scaled = scaled[job], True
            if expected is None:
                if stage not in unknown:
                    unknown.append(stage)
                continue
            if states[job] == "running":
                expected = max(expected - (now - job.log.stat().st_ctime), 0.0)
            left += expected
    lines += _part_lines(profile, results_dir, part, states)
    if any(states[job] != "done" for job in all_jobs):
        if unknown and not left:
            lines.append(f"  time left: unknown until a job of each stage has finished (none yet of {' and '.join(unknown)})")
        else:
            # a stage nobody can time makes the sum a lower bound; a kind timed by others, a rough one
            word = "roughly" if proxied else "at least" if unknown else "about"
            bound = f"{word} {left / cores / 60:.0f} min"
            notes = [f"none finished yet to time {' and '.join(unknown)}"] if unknown else []
            if proxied:
                notes.append(f"{' and '.join(proxied)} timed by other kinds' jobs")
            if by_scaled:
                notes.append(f"timed by profile {SCALED_FROM}'s committed receipts of the same jobs, scaled by "
                             "episodes (a rough guide)")
            if by_committed:
                notes.append("jobs none of whose kind finished here timed by the committed runs' receipts "
                             "(their machine's speed, not this one's)")
            lines.append(f"  time left: {bound} on {cores} cores (median duration of the finished jobs of each stage, "
                         "arm and kind" + "".join(f"; {note}" for note in notes) + ")")
    if one_line:
        left_line = [line.strip() for line in lines if line.startswith("  time left")]
        return lines[0] + ("; " + left_line[0] if left_line else "")
    return "\n".join(lines)
