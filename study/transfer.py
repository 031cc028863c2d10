"""Finished runs that travel: export a profile's runs into plain files, import them into any store.

Export (`python -m study export --profile P`): every run a receipt of the profile names (the
runs the pipeline made; stray or unfinished runs are left out) becomes a folder
`<results>/<profile>/exported-runs/<run id>/` holding `run.json` (name, status, times, params,
tags), `metrics.parquet` (every metric point: key, step, value, timestamp) and `artifacts/` (the
config, the episode tables, the weights as a tensors-only state dict, loaded with
`weights_only=True`). The receipts are exported beside them. Nothing needs unpickling. A run
tagged `study.weights_withheld` (the authors' released agent and what is trained from it) is
exported without its `model/` folder: its episodes and metrics travel, its weights do not.

Import (`python -m study import --profile P --from DIR`): each exported run becomes a run of the
profile's experiment in the current store (local SQLite or a server), with its params, tags,
artifacts, status and the metric history a person browses in the UI (`browsed_history`; every
point with `--full-history`); the tag `study.original_run_id` keeps the exported id, and tags
that name another exported run (`study.training_run_id`) are mapped to the imported ids. The
receipts are written again with the new ids, so make sees the jobs as done and a study moves to
a new machine mid-way. Importing twice imports nothing the second time.

Exported ids are the first store's: a run that was imported is exported under its original id
(and tags and receipts that name it say that id), so a study carried on on a second machine
exports only the runs made there, and its receipts stay the ones that were committed.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from study import receipts, tracked_run, tracking
from study.atomic import write_json_atomic
from study.tracked_run import TAG_HISTORY, TAG_ORIGINAL
from study.tracking import StoreError

RUN_ID_TAGS = (tracked_run.TAG_TRAINING_RUN, tracked_run.TAG_PARENT, tracked_run.TAG_ADVERSARY_RUN)
"""tags whose value is the id of another run of the study"""
IMPORT_ORDER = {"train": 0, "adversary": 1}
"""stages imported (and receipts written) first: every other run and receipt may name theirs"""
RUN_ID_RECEIPT_KEYS = ("run_id", "training_run_id", "victim_run_id", "adversary_run_id")
KEPT_MLFLOW_TAGS = ("mlflow.runName", tracked_run.TAG_PARENT)
BROWSED_POINTS = 500
"""the most points of one training curve that a default import keeps"""


def export_dir(results_dir: Path, profile: str) -> Path:
    return Path(results_dir) / profile / "exported-runs"


def _receipts(results_dir: Path, profile: str) -> list[Path]:
    return sorted(Path(receipts.receipts_root(str(results_dir), profile)).rglob("*.json"))


def _receipt_run_ids(receipt: dict) -> list[str]:
    """The run a training receipt names, or the runs of an evaluation receipt's environments."""
    return ([receipt["run_id"]] if "run_id" in receipt else []) + [
        cell["run_id"] for cell in receipt.get("environments", {}).values()]


def export_runs(profile: str, results_dir: Path) -> list[str]:
    """Export every run the profile's receipts name; returns the exported ids written (new ones only)."""
    store = tracking.client(results_dir)
    target = export_dir(results_dir, profile)
    root = receipts.receipts_root(str(results_dir), profile)
    paths = _receipts(results_dir, profile)
    if not paths:
        raise StoreError(f"no receipts under {root}: nothing to export")
    exported_ids = _original_ids(store, profile, results_dir)
    written = []
    for receipt_path in paths:
        receipt = receipts.read_receipt(receipt_path)
        relative = receipt_path.relative_to(root)
        write_json_atomic(target / "receipts" / relative, _map_receipt(receipt, exported_ids))
        for run_id in _receipt_run_ids(receipt):
            exported_id = exported_ids.get(run_id, run_id)
            if (target / exported_id / "run.json").exists():
                continue
            _export_run(store, run_id, target / exported_id, exported_ids)
            written.append(exported_id)
    return written


def _original_ids(store, profile: str, results_dir: Path) -> dict[str, str]:
    """{this store's id: the exported id it was imported from}, for every imported run of the profile."""
    experiment_id = tracking.require_experiment(profile, results_dir)
    return {run.info.run_id: run.data.tags[TAG_ORIGINAL] for run in store.search_runs(
        [experiment_id], f"tags.`{TAG_ORIGINAL}` != ''", max_results=50_000) if TAG_ORIGINAL in run.data.tags}


def _export_run(store, run_id: str, folder: Path, exported_ids: dict[str, str]) -> None:
    """One run into `folder`; ids of runs (its own, and in its run-naming tags) as `exported_ids` maps them."""
    run = store.get_run(run_id)
    if run.info.status != "FINISHED":
        raise StoreError(f"run {run_id} is {run.info.status}; only FINISHED runs are exported")
    if run.data.tags.get(TAG_HISTORY, "full") != "full":
        raise StoreError(f"run {run_id} was imported with part of its metric history "
                         f"({run.data.tags[TAG_HISTORY]}); export from the folder it came from, or import "
                         "it again with --full-history")
    folder.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder.parent) as tmp:  # the same file system: a rename
        staging = Path(tmp) / run_id
        (staging / "artifacts").mkdir(parents=True)
        rows = []
        for key in run.data.metrics:
            rows += [(key, m.step, m.value, m.timestamp) for m in store.get_metric_history(run_id, key)]
        metrics = pd.DataFrame(rows, columns=["key", "step", "value", "timestamp"])
        metrics.sort_values(["key", "step", "timestamp"], kind="stable").to_parquet(
            staging / "metrics.parquet", index=False)
        withheld = tracked_run.weights_withheld(run.data.tags)
        for item in store.list_artifacts(run_id):
            if withheld and item.path == "model":  # not ours to redistribute (the tag says why)
                continue
            if item.path == tracked_run.SNAPSHOTS_ARTIFACTS:  # tens of MB: only those a rule names leave the store
                kept = staging / "artifacts" / item.path
                kept.mkdir()
                for update in picked_snapshots(metrics):
                    store.download_artifacts(run_id, f"{item.path}/{tracked_run.snapshot_file(update)}", str(kept))
                continue
            store.download_artifacts(run_id, item.path, str(staging / "artifacts"))
        tags = {k: exported_ids.get(v, v) if k in RUN_ID_TAGS else v for k, v in run.data.tags.items()
                if k not in (TAG_ORIGINAL, TAG_HISTORY) and (not k.startswith("mlflow.") or k in KEPT_MLFLOW_TAGS)}
        info = {"run_id": exported_ids.get(run_id, run_id), "run_name": run.info.run_name, "status": run.info.status,
                "start_time": run.info.start_time, "end_time": run.info.end_time,
                "experiment": store.get_experiment(run.info.experiment_id).name,
                "params": dict(sorted(run.data.params.items())), "tags": dict(sorted(tags.items()))}
        (staging / "run.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
        try:
            os.rename(staging, folder)  # a whole folder or none
        except OSError:
            # another export of the same store wrote it first (a move would nest this copy inside)
            if not (folder / "run.json").exists():
                raise


def picked_snapshots(metrics: pd.DataFrame) -> list[int]:
    """The updates whose snapshots some rule names: for every environment a run was scored in
    (its metric `selection_return_<environment>`), the update `best-in-<environment>` picks.

    `metrics` has columns key, step, value, as exported. These snapshots go with the exported run,
    so that a fresh clone's `make import` evaluates them without retraining; the others stay in the
    local store."""
    from study.selection import pick_update, selection_metric

    scored = metrics[metrics["key"].str.startswith(selection_metric(""))]
    return sorted({pick_update(list(zip(group["step"], group["value"]))) for _, group in scored.groupby("key")})


def browsed_history(metrics: pd.DataFrame, stage: str, points: int = BROWSED_POINTS) -> pd.DataFrame:
    """The part of an exported run's metric history that a default import stores.

    `metrics` has columns key, step, value, timestamp, sorted by key, step, timestamp (as exported).
    A training run keeps every curve, each sampled to at most `points` evenly spaced points, the
    first and the last kept (the last is the value the runs table shows). An evaluation's
    per-episode values are a sample, not a curve: its run keeps the keys logged once (its
    summaries), and its episodes stay in its episodes.parquet, where the analysis reads them.
    Every value kept is an exported one, unchanged.
    """
    kept = []
    for _, group in metrics.groupby("key", sort=True):
        if stage == "train":
            kept.append(group.iloc[np.unique(np.linspace(0, len(group) - 1, min(len(group), points)).round()
                                              .astype(int))])
        elif len(group) == 1:
            kept.append(group)
    return pd.concat(kept, ignore_index=True) if kept else metrics.iloc[:0]


def import_runs(profile: str, source: Path, results_dir: Path, full_history: bool = False) -> dict[str, str]:
    """Import every exported run under `source` into the profile's experiment; returns {old id: new id}.

    Each run's metric history is `browsed_history` of the exported one, or all of it with `full_history`.
    """
    from mlflow.entities import Metric, Param

    source = Path(source)
    folders = sorted(p.parent for p in source.glob("*/run.json"))
    if not folders:
        raise StoreError(f"no exported runs under {source}")
    experiment_id = tracking.ensure_experiment(profile, results_dir)
    store = tracking.client(results_dir)
    mapping = {original: local for local, original in _original_ids(store, profile, results_dir).items()}
    infos = [json.loads((folder / "run.json").read_text()) for folder in folders]
    # training runs first, then adversaries, so that a run can name the imported run it was made from
    order = sorted(range(len(infos)), key=lambda i: IMPORT_ORDER.get(infos[i]["tags"].get(tracked_run.TAG_STAGE), 2))
    for i in order:
        info, folder = infos[i], folders[i]
        if info["run_id"] in mapping:
            continue
        tags = {k: v for k, v in info["tags"].items() if k != "mlflow.runName"}
        tags = {k: mapping.get(v, v) if k in RUN_ID_TAGS else v for k, v in tags.items()}
        tags[TAG_ORIGINAL] = info["run_id"]
        tags[TAG_HISTORY] = "full" if full_history else f"browsed-{BROWSED_POINTS}"
        run = store.create_run(experiment_id, start_time=info["start_time"], run_name=info["run_name"],
                               tags=tags)
        new_id = run.info.run_id
        params = [Param(k, v) for k, v in info["params"].items()]
        for start in range(0, len(params), 100):
            store.log_batch(new_id, params=params[start:start + 100])
        metrics = pd.read_parquet(folder / "metrics.parquet")
        if not full_history:
            metrics = browsed_history(metrics, info["tags"].get(tracked_run.TAG_STAGE, ""))
        points = [Metric(k, float(v), int(ts), int(s)) for k, s, v, ts in
                  metrics[["key", "step", "value", "timestamp"]].itertuples(index=False)]
        for start in range(0, len(points), tracked_run.METRIC_BATCH):
            store.log_batch(new_id, metrics=points[start:start + tracked_run.METRIC_BATCH])
        store.log_artifacts(new_id, str(folder / "artifacts"))
        store.set_terminated(new_id, info["status"], end_time=info["end_time"])
        mapping[info["run_id"]] = new_id
    _write_receipts(source / "receipts", Path(receipts.receipts_root(str(results_dir), profile)), mapping)
    return mapping


def _map_receipt(receipt: dict, mapping: dict[str, str]) -> dict:
    """The receipt with every run id it names mapped (ids not in `mapping` stay)."""
    receipt = json.loads(json.dumps(receipt))
    for key in RUN_ID_RECEIPT_KEYS:
        if key in receipt:
            receipt[key] = mapping.get(receipt[key], receipt[key])
    for cell in receipt.get("environments", {}).values():
        cell["run_id"] = mapping.get(cell["run_id"], cell["run_id"])
    return receipt


def _write_receipts(source: Path, target: Path, mapping: dict[str, str]) -> None:
    """Training receipts first, then adversaries': make remakes a receipt older than one it depends on."""
    for path in sorted(source.rglob("*.json"), key=lambda p: (IMPORT_ORDER.get(p.relative_to(source).parts[0], 2), p)):
        destination = target / path.relative_to(source)
        if not destination.exists():
            write_json_atomic(destination, _map_receipt(receipts.read_receipt(path), mapping))
