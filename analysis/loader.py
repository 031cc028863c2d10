"""The one loader: FINISHED runs of a profile from the tracking store, as tidy pandas tables.

This module does the IO of the analysis (store queries, artifact downloads, the parquet
snapshot); `figures` and `table` only take DataFrames.

Cells. A training cell is (agent kind, seed), an evaluation cell (agent kind, seed, environment),
over `AGENT_KINDS x profile.seeds (x EVAL_ENVIRONMENTS)`. For every cell the loader picks one
FINISHED run (RUNNING, FAILED and KILLED runs never count):

- no FINISHED run: the cell is missing;
- the newest run's config hash is shared by another FINISHED run of the cell: a duplicate, the
  loader cannot tell which one the study means and names both run ids;
- FINISHED runs of other (older) config hashes: superseded; the newest is used and the older
  ones are named in a printed note.

An evaluation cell only counts runs that evaluated the training run selected for its
(kind, seed); evaluations of a superseded training run are stale and do not fill the cell.
Any missing or duplicate cell stops the loader with one error naming all of them.

Receipts. Every other page (the sweep, the pushes, the learned adversaries, LAS, and each experiment of
study.plan's EXPERIMENTS) reads the runs its jobs' receipts name, its jobs being study/plan.py's list:
`finished_jobs` says which are done, `training_episodes` and `evaluation_episodes` read them (an
evaluation only of the training run its job needs, every run FINISHED).

Snapshot: `results/<profile>/train_episodes.parquet` and `eval_episodes.parquet`, written
atomically. The figure and table steps read the snapshot and build it from the store only
when it is missing; `python -m analysis snapshot` rebuilds it on demand.
"""

from __future__ import annotations

import io
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from study import tracked_run, tracking
from study.config import AGENT_KINDS, EVAL_ENVIRONMENTS, Profile, agent_name, parse_agent_name
from study.atomic import write_bytes_atomic
from study.receipts import read_receipt
from study.tracking import StoreError

TRAIN_FILE = "train_episodes.parquet"
EVAL_FILE = "eval_episodes.parquet"
EPISODES_ARTIFACT = "episodes.parquet"


TRAIN_COLUMNS = ["kind", "seed", "episode", "return", "return_scaled", "length", "run_id"]
EVAL_COLUMNS = ["kind", "seed", "environment", "episode", "env_seed", "return", "return_scaled", "length",
                "attack_delta_norm", "attack_iterations", "run_id", "training_run_id", "training_budget",
                "eval_budget"]


class LoaderError(StoreError):
    """The store does not hold exactly one usable FINISHED run for every cell of the profile."""


class MissingRunsError(LoaderError):
    """Some cells of the profile have no FINISHED run (the message names every one)."""


def finished_jobs(jobs: list, cell, what: str, make_target: str, available_only: bool = False) -> list:
    """The jobs (study.plan.Job) if every one's receipt exists, else MissingRunsError naming the missing and
    the make target that runs them; available_only: the jobs of the cells (`cell(job)`, e.g. its budget) whose
    every job is done, MissingRunsError when no cell is. `what` names the jobs in the messages."""
    if available_only:
        cells = {cell(job) for job in jobs}
        whole = {key for key in cells if all(job.receipt.exists() for job in jobs if cell(job) == key)}
        if not whole:
            raise MissingRunsError(f"no cell of the plan has all its {what} jobs done; run `make {make_target}`")
        jobs = [job for job in jobs if cell(job) in whole]
    missing = [job.name for job in jobs if not job.receipt.exists()]
    if missing:
        raise MissingRunsError(f"{len(missing)} of {len(jobs)} {what} jobs are missing: " + ", ".join(missing[:8])
                               + (" ..." if len(missing) > 8 else "") + f"; run `make {make_target}`")
    return jobs


class DuplicateRunsError(LoaderError):
    """Some cells have several FINISHED runs of the same config (the message names the run ids)."""


@dataclass(frozen=True)
class RunRecord:
    """What the loader needs to know about one FINISHED run (from its tags)."""

    run_id: str
    stage: str
    kind: str
    seed: int
    environment: str | None
    config_hash: str
    training_run_id: str | None
    start_time: int
    training_budget: str = ""
    """budget of the attack the evaluated agent was trained under ('' for nominal agents)"""
    eval_budget: str = ""
    """budget of the attack in this evaluation"""

    @property
    def cell(self) -> tuple:
        return (self.kind, self.seed) if self.environment is None else (self.kind, self.seed, self.environment)


@dataclass
class Selection:
    """The run chosen for every cell, and what was set aside."""

    train: dict  # (kind, seed) -> RunRecord
    evaluate: dict  # (kind, seed, environment) -> RunRecord
    notes: list


# --------------------------------------------------------------------------- store queries


def _records(profile: str, stage: str, results_dir: Path) -> list[RunRecord]:
    """FINISHED runs of one stage, newest first, that carry the study's tags."""
    out = []
    for run in tracking.finished_runs(profile, stage, results_dir):
        tags = run.data.tags
        try:
            seed = int(tags[tracked_run.TAG_SEED])
            kind = tags[tracked_run.TAG_AGENT]
        except (KeyError, ValueError):
            continue  # not a run of the study's shape
        out.append(RunRecord(
            run_id=run.info.run_id, stage=stage, kind=kind, seed=seed,
            environment=tags.get(tracked_run.TAG_ENVIRONMENT) if stage == "evaluate" else None,
            config_hash=tags.get(tracked_run.TAG_HASH, ""),
            training_run_id=tags.get(tracked_run.TAG_TRAINING_RUN) if stage == "evaluate" else None,
            start_time=int(run.info.start_time or 0),
            training_budget=tags.get(tracked_run.TAG_TRAINING_BUDGET, ""),
            eval_budget=tags.get(tracked_run.TAG_EVAL_BUDGET, ""),
        ))
    out.sort(key=lambda r: (-r.start_time, r.run_id))
    return out


def _seed_list(seeds) -> str:
    """[0, 1, 2, 5] -> '0-2, 5'."""
    seeds = sorted(set(seeds))
    parts, start = [], None
    for i, seed in enumerate(seeds):
        if start is None:
            start = seed
        if i + 1 == len(seeds) or seeds[i + 1] != seed + 1:
            parts.append(str(start) if start == seed else f"{start}-{seed}")
            start = None
    return ", ".join(parts)


def _describe_missing(train_missing: list, eval_missing: list) -> list[str]:
    """Compact phrases: 'train robust-l1 seeds 0-6', 'evaluate nominal seed 0 in mas-l1, mas-l2'."""
    phrases = []
    by_kind: dict[str, list[int]] = {}
    for kind, seed in train_missing:
        by_kind.setdefault(kind, []).append(seed)
    for kind in sorted(by_kind, key=_kind_order):
        seeds = by_kind[kind]
        phrases.append(f"train {kind} seed{'s' if len(seeds) > 1 else ''} {_seed_list(seeds)}")
    by_kind_env: dict[tuple, list[int]] = {}
    for kind, seed, environment in eval_missing:
        by_kind_env.setdefault((kind, environment), []).append(seed)
    grouped: dict[tuple, list[str]] = {}  # (kind, seed text) -> environments
    for (kind, environment), seeds in by_kind_env.items():
        grouped.setdefault((kind, _seed_list(seeds), len(seeds)), []).append(environment)
    for (kind, seed_text, count), environments in sorted(grouped.items(), key=lambda item: _kind_order(item[0][0])):
        environments = sorted(environments, key=_env_order)
        where = "every environment" if len(environments) == len(EVAL_ENVIRONMENTS) else ", ".join(environments)
        phrases.append(f"evaluate {kind} seed{'s' if count > 1 else ''} {seed_text} in {where}")
    return phrases


def _kind_order(kind: str) -> int:
    return AGENT_KINDS.index(kind) if kind in AGENT_KINDS else len(AGENT_KINDS)


def _env_order(environment: str) -> int:
    return EVAL_ENVIRONMENTS.index(environment) if environment in EVAL_ENVIRONMENTS else len(EVAL_ENVIRONMENTS)


def _pick(cell_name: str, candidates: list[RunRecord], duplicates: list[str], notes: list[str]) -> RunRecord | None:
    """The newest run of the cell; record duplicates of its config hash and superseded older hashes."""
    if not candidates:
        return None
    newest = candidates[0]
    same = [r for r in candidates if r.config_hash == newest.config_hash]
    if len(same) > 1:
        duplicates.append(f"{cell_name} has {len(same)} FINISHED runs of config {newest.config_hash}: "
                          + ", ".join(r.run_id for r in same))
    older = [r for r in candidates if r.config_hash != newest.config_hash]
    if older:
        notes.append(f"{cell_name}: using run {newest.run_id} (config {newest.config_hash}); older config(s) "
                     "ignored: " + ", ".join(f"{r.run_id} ({r.config_hash})" for r in older))
    return newest


def select_runs(profile: Profile, store_dir: Path, *, evaluations: bool = True) -> Selection:
    """One FINISHED run per cell of the profile in the store of `store_dir`, or LoaderError naming
    every missing or duplicate cell.

    evaluations=False checks and selects the training cells only (enough for the convergence plot).
    """
    train_runs = _records(profile.name, "train", store_dir)
    eval_runs = _records(profile.name, "evaluate", store_dir) if evaluations else []
    duplicates: list[str] = []
    notes: list[str] = []
    train_missing, eval_missing = [], []
    stale: list[str] = []
    train: dict = {}
    evaluate: dict = {}

    by_cell: dict[tuple, list[RunRecord]] = {}
    for record in train_runs:
        by_cell.setdefault(record.cell, []).append(record)
    for kind in AGENT_KINDS:
        for seed in profile.seeds:
            chosen = _pick(f"train {agent_name(kind, seed)}", by_cell.get((kind, seed), []), duplicates, notes)
            if chosen is None:
                train_missing.append((kind, seed))
            else:
                train[(kind, seed)] = chosen

    if evaluations:
        by_cell = {}
        for record in eval_runs:
            by_cell.setdefault(record.cell, []).append(record)
        for kind in AGENT_KINDS:
            for seed in profile.seeds:
                training = train.get((kind, seed))
                for environment in EVAL_ENVIRONMENTS:
                    candidates = by_cell.get((kind, seed, environment), [])
                    if training is None:
                        if not candidates:  # a missing training run is reported once, above
                            eval_missing.append((kind, seed, environment))
                        continue
                    linked = [r for r in candidates if r.training_run_id == training.run_id]
                    if candidates and not linked:
                        stale.append(f"{agent_name(kind, seed)} in {environment}")
                    elif len(linked) < len(candidates):
                        notes.append(f"evaluate {agent_name(kind, seed)} in {environment}: ignored "
                                     f"{len(candidates) - len(linked)} evaluation(s) of an older training run")
                    chosen = _pick(f"evaluate {agent_name(kind, seed)} in {environment}", linked, duplicates, notes)
                    if chosen is None:
                        eval_missing.append((kind, seed, environment))
                    else:
                        evaluate[(kind, seed, environment)] = chosen

    for environment in EVAL_ENVIRONMENTS:  # the paired design assumes one evaluation config per environment
        hashes: dict[str, list[str]] = {}
        for (kind, seed, env), record in evaluate.items():
            if env == environment:
                hashes.setdefault(record.config_hash, []).append(agent_name(kind, seed))
        if len(hashes) > 1:
            notes.append(f"evaluations in {environment} use {len(hashes)} different configs ("
                         + "; ".join(f"{h}: {', '.join(cells)}" for h, cells in sorted(hashes.items()))
                         + "), so their episodes may not share environment seeds")

    if train_missing or eval_missing or duplicates:
        parts = []
        if train_missing or eval_missing:
            count = len(train_missing) + len(eval_missing)
            parts.append(f"profile {profile.name!r} lacks a FINISHED run for {count} cell{'s' if count > 1 else ''}: "
                         + "; ".join(_describe_missing(train_missing, eval_missing)))
            if stale:
                parts.append("only evaluations of an older training run exist for " + ", ".join(stale))
            parts.append(f"run `python -m study train/evaluate --profile {profile.name}` (or `make evaluate "
                         f"PROFILE={profile.name}`) first")
        if duplicates:
            parts.append("duplicate runs (delete all but one in MLflow): " + "; ".join(duplicates))
        error = MissingRunsError if (train_missing or eval_missing) else DuplicateRunsError
        raise error(". ".join(parts))
    return Selection(train=train, evaluate=evaluate, notes=notes)


# --------------------------------------------------------------------------- tables


def run_episodes(store, run_id: str, tmp: str, what: str = "") -> pd.DataFrame:
    """A run's episodes.parquet, downloaded under `tmp`: the one way the analysis reads episodes
    from the store (the study's tables, the sweep, the ablation, the released agent's page).
    `what` says in an error which run it is."""
    target = Path(tmp) / run_id
    target.mkdir(exist_ok=True)
    try:
        path = store.download_artifacts(run_id, EPISODES_ARTIFACT, str(target))
    except Exception as error:
        raise StoreError(f"run {run_id}{f' ({what})' if what else ''} has no readable {EPISODES_ARTIFACT} "
                         f"artifact: {error}") from error
    return pd.read_parquet(path)


def _download_episodes(store, record: RunRecord, tmp: str) -> pd.DataFrame:
    return run_episodes(store, record.run_id, tmp, f"{record.stage} {'/'.join(map(str, record.cell))}")


def finished_run_episodes(store, run_id: str, tmp: str) -> pd.DataFrame:
    """`run_episodes` of a run a receipt names, refusing a run that is not FINISHED."""
    run = store.get_run(run_id)
    if run.info.status != "FINISHED":
        raise LoaderError(f"run {run_id} named by a receipt is {run.info.status}, not FINISHED")
    return run_episodes(store, run_id, tmp)


def training_episodes(store, job, tmp: str) -> pd.DataFrame:
    """The episodes of the FINISHED run a training job's receipt names (job: study.plan.Job)."""
    return finished_run_episodes(store, read_receipt(job.receipt)["run_id"], tmp)


def agents_episodes(results_dir: Path, jobs: list, arm: str = "arm") -> tuple[pd.DataFrame, pd.DataFrame]:
    """The training and the evaluation episodes of a job list's agents (study.plan.Job, in the list's
    order), each row with its agent's arm (the run name's prefix, in column `arm`), kind and seed, an
    evaluation's also with its cell as `environment` (training_episodes, evaluation_episodes)."""
    store = tracking.client(results_dir)
    training, evaluations = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for job in jobs:
            prefix, kind, seed = parse_agent_name(job.name)
            agent = {arm: prefix, "kind": kind, "seed": seed}
            if job.stage == "train":
                training.append(training_episodes(store, job, tmp).assign(**agent))
                continue
            for _, cell, frame in evaluation_episodes(store, job, tmp):
                evaluations.append(frame.assign(**agent, environment=cell))
    return pd.concat(training, ignore_index=True), pd.concat(evaluations, ignore_index=True)


def cells_episodes(results_dir: Path, jobs: list, columns) -> pd.DataFrame:
    """Every cell's episodes (test and selection cells alike) of a list of evaluation jobs (study.plan.Job,
    in the list's order):
    episode, return_scaled and the columns `columns(job, receipt, cell)` names for that cell (a dict of
    column -> value), one row an episode (evaluation_episodes)."""
    store = tracking.client(results_dir)
    parts = []
    with tempfile.TemporaryDirectory() as tmp:
        for job in jobs:
            for receipt, cell, frame in evaluation_episodes(store, job, tmp):
                parts.append(frame[["episode", "return_scaled"]].assign(**columns(job, receipt, cell)))
    return pd.concat(parts, ignore_index=True)


def evaluation_episodes(store, job, tmp: str, cells: tuple[str, ...] = ()) -> Iterator[tuple[dict, str, pd.DataFrame]]:
    """Receipt -> run -> episodes of one evaluation job (study.plan.Job), the one way a page reads an
    evaluation: (its receipt, cell, that cell's episodes) per cell of the receipt (an environment, with
    `-p<seed>` for a policy seed or `-s<seed>` for other episodes), or of `cells` only, in their order; each
    from the FINISHED run the cell names. Refuses a receipt that evaluates another run than the one of the
    training receipt the job needs, and a cell the receipt does not hold."""
    receipt, trained = read_receipt(job.receipt), read_receipt(job.needs)
    if receipt["training_run_id"] != trained["run_id"]:
        raise LoaderError(f"{job.receipt} evaluates run {receipt['training_run_id']}, not the training run "
                          f"{trained['run_id']} of its job; rerun make")
    for cell in cells or receipt["environments"]:
        if cell not in receipt["environments"]:
            raise LoaderError(f"{job.receipt} has no cell {cell!r}; it has {', '.join(receipt['environments'])}")
        yield receipt, cell, finished_run_episodes(store, receipt["environments"][cell]["run_id"], tmp)


def _train_frame(store, selection: Selection, tmp: str) -> pd.DataFrame:
    frames = []
    for (kind, seed), record in sorted(selection.train.items(), key=lambda item: (_kind_order(item[0][0]), item[0][1])):
        frame = _download_episodes(store, record, tmp)
        frame.insert(0, "kind", kind)
        frame.insert(1, "seed", seed)
        frame["run_id"] = record.run_id
        frames.append(frame[TRAIN_COLUMNS])
    out = pd.concat(frames, ignore_index=True)
    return _typed(out.sort_values(["kind", "seed", "episode"], key=_sort_key, kind="stable").reset_index(drop=True))


def _eval_frame(store, selection: Selection, tmp: str) -> pd.DataFrame:
    frames = []
    for (kind, seed, environment), record in selection.evaluate.items():
        frame = _download_episodes(store, record, tmp)
        frame.insert(0, "kind", kind)
        frame.insert(1, "seed", seed)
        frame.insert(2, "environment", environment)
        for column in ("attack_delta_norm", "attack_iterations"):
            if column not in frame:
                frame[column] = float("nan")
        frame["run_id"] = record.run_id
        frame["training_run_id"] = record.training_run_id
        frame["training_budget"] = record.training_budget
        frame["eval_budget"] = record.eval_budget
        frames.append(frame[EVAL_COLUMNS])
    out = pd.concat(frames, ignore_index=True)
    order = ["kind", "seed", "environment", "episode"]
    return _typed(out.sort_values(order, key=_sort_key, kind="stable").reset_index(drop=True))


def _sort_key(column: pd.Series) -> pd.Series:
    if column.name == "kind":
        return column.map(_kind_order)
    if column.name == "environment":
        return column.map(_env_order)
    return column


def _typed(frame: pd.DataFrame) -> pd.DataFrame:
    types = {"kind": str, "seed": "int64", "environment": str, "episode": "int64", "env_seed": "int64",
             "return": "float64", "return_scaled": "float64", "length": "int64", "attack_delta_norm": "float64",
             "attack_iterations": "float64", "run_id": str, "training_run_id": str,
             "training_budget": str, "eval_budget": str}
    return frame.astype({column: kind for column, kind in types.items() if column in frame})


def build_tables(profile: Profile, store_dir: Path, *, parts: tuple[str, ...] = ("train", "eval"),
                 quiet: bool = False) -> dict[str, pd.DataFrame]:
    """Select the runs of the store of `store_dir` and download their episode tables:
    {'train': ..., 'eval': ...} (the parts asked)."""
    selection = select_runs(profile, store_dir, evaluations="eval" in parts)
    if not quiet:
        for note in selection.notes:
            print(f"note: {note}", file=sys.stderr)
    store = tracking.client(store_dir)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        if "train" in parts:
            out["train"] = _train_frame(store, selection, tmp)
        if "eval" in parts:
            out["eval"] = _eval_frame(store, selection, tmp)
    return out


# --------------------------------------------------------------------------- snapshot


def snapshot_dir(profile: str, results_dir: Path = tracking.DEFAULT_RESULTS) -> Path:
    return Path(results_dir) / profile


def snapshot_paths(profile: str, results_dir: Path = tracking.DEFAULT_RESULTS) -> dict[str, Path]:
    folder = snapshot_dir(profile, results_dir)
    return {"train": folder / TRAIN_FILE, "eval": folder / EVAL_FILE}


def write_parquet_atomic(frame: pd.DataFrame, path: Path) -> None:
    """Serialise in memory, then write atomically (temporary file beside `path`, then rename)."""
    buffer = io.BytesIO()
    frame.to_parquet(buffer, index=False)
    write_bytes_atomic(path, buffer.getvalue())


def check_complete(frame: pd.DataFrame, profile: Profile, part: str) -> None:
    """MissingRunsError unless the table covers every cell of the profile (a snapshot from elsewhere)."""
    present = set(map(tuple, frame[["kind", "seed"] + (["environment"] if part == "eval" else [])]
                      .drop_duplicates().itertuples(index=False)))
    if part == "train":
        missing = [(k, s) for k in AGENT_KINDS for s in profile.seeds if (k, s) not in present]
        phrases = _describe_missing(missing, [])
    else:
        missing = [(k, s, e) for k in AGENT_KINDS for s in profile.seeds for e in EVAL_ENVIRONMENTS
                   if (k, s, e) not in present]
        phrases = _describe_missing([], missing)
    if missing:
        raise MissingRunsError(f"the {part} snapshot of profile {profile.name!r} lacks {len(missing)} cell(s): "
                               + "; ".join(phrases) + f"; rebuild it with `python -m analysis snapshot "
                               f"--profile {profile.name}` once the runs exist")


def write_snapshot(tables: dict[str, pd.DataFrame], profile: str, results_dir: Path = tracking.DEFAULT_RESULTS) -> list[Path]:
    paths = snapshot_paths(profile, results_dir)
    written = []
    for part, frame in tables.items():
        write_parquet_atomic(frame, paths[part])
        written.append(paths[part])
    return written


def read_snapshot(profile: Profile, results_dir: Path, parts: tuple[str, ...] = ("train", "eval")) -> dict[str, pd.DataFrame]:
    """The snapshot tables asked for; FileNotFoundError if one is missing, MissingRunsError if incomplete."""
    paths = snapshot_paths(profile.name, results_dir)
    out = {}
    for part in parts:
        frame = _typed(pd.read_parquet(paths[part]))
        check_complete(frame, profile, part)
        out[part] = frame
    return out


def rebuild_snapshot(profile: Profile, results_dir: Path, store_dir: Path | None = None,
                     quiet: bool = False) -> dict[str, pd.DataFrame]:
    """Both tables from the store of `store_dir` (default: results_dir's), written as the snapshot
    in results_dir (nothing is written if any cell fails)."""
    tables = build_tables(profile, store_dir or results_dir, quiet=quiet)
    write_snapshot(tables, profile.name, results_dir)
    return tables


def load_tables(profile: Profile, results_dir: Path, parts: tuple[str, ...] = ("train", "eval"), *,
                store_dir: Path | None = None, rebuild: bool = False, quiet: bool = False) -> dict[str, pd.DataFrame]:
    """The tables asked for, from the snapshot in results_dir; the missing parts are built from the
    store of `store_dir` (default: results_dir's) and saved.

    Everything missing is built in memory first and written only if all of it succeeded, so a
    failure (MissingRunsError, DuplicateRunsError, StoreError) writes nothing.
    """
    paths = snapshot_paths(profile.name, results_dir)
    missing = tuple(part for part in parts if rebuild or not paths[part].exists())
    present = tuple(part for part in parts if part not in missing)
    out = read_snapshot(profile, results_dir, present) if present else {}
    if missing:
        built = build_tables(profile, store_dir or results_dir, parts=missing, quiet=quiet)
        write_snapshot(built, profile.name, results_dir)
        out.update(built)
    return {part: out[part] for part in parts}
