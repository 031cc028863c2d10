"""The MLflow store of the study: where it is, its experiments (one per profile), finding runs in it.

Store: the embedded SQLite file `<results>/mlflow.db` unless MLFLOW_TRACKING_URI names another.
A run's lifecycle and its tags are in study/tracked_run.py; receipts in study/receipts.py.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from study.config import get_profile
from study.tracked_run import TAG_STAGE

DEFAULT_RESULTS = Path(os.environ.get("STUDY_RESULTS_DIR", "results"))
EXPERIMENT_KIND_TAG, EXPERIMENT_KIND = "mlflow.experimentKind", "custom_model_development"


class StoreError(RuntimeError):
    """The tracking store is missing, broken, or lacks the run asked for."""


def tracking_uri(results_dir: Path = DEFAULT_RESULTS) -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{(Path(results_dir) / 'mlflow.db').resolve()}"


def experiment_name(profile: str) -> str:
    return f"mas-robust-rl-{profile}"


def client(results_dir: Path = DEFAULT_RESULTS):
    from mlflow.tracking import MlflowClient

    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # no bars in job logs
    uri = tracking_uri(results_dir)
    if uri.startswith("sqlite:///"):
        Path(uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    try:
        return MlflowClient(tracking_uri=uri)  # opens the store: a corrupt file fails here
    except Exception as error:
        raise StoreError(f"cannot open the tracking store at {uri}: {_first_line(error)}") from error


def ensure_experiment(profile: str, results_dir: Path = DEFAULT_RESULTS) -> str:
    """Create the store (schema migrations) and the profile's experiment if missing; return its id.

    MLflow's migrations and experiment creation race when several processes do them at once on a
    fresh SQLite file ("table _alembic_tmp_experiments already exists"): two `make` calls started
    side by side on one results folder did. On SQLite the processes of this machine take turns
    here, under an exclusive lock on `mlflow.db.lock` beside the store.
    """
    get_profile(profile)
    uri = tracking_uri(results_dir)
    if not uri.startswith("sqlite:///"):
        return _ensure_experiment(profile, results_dir)
    lock_path = Path(uri.removeprefix("sqlite:///") + ".lock")
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, also if this process dies
        return _ensure_experiment(profile, results_dir)


def _ensure_experiment(profile: str, results_dir: Path) -> str:
    store = client(results_dir)
    name = experiment_name(profile)
    try:
        experiment = store.get_experiment_by_name(name)
    except Exception as error:  # a corrupt or foreign file
        raise StoreError(f"cannot read the tracking store at {tracking_uri(results_dir)}: "
                         f"{_first_line(error)}") from error
    if experiment is not None:
        if EXPERIMENT_KIND_TAG not in experiment.tags:  # made by an older version of the study
            store.set_experiment_tag(experiment.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
        return experiment.experiment_id
    artifact_location = None
    if tracking_uri(results_dir).startswith("sqlite:"):
        artifact_location = (Path(results_dir).resolve() / "artifacts" / profile).as_uri()
    try:
        # Tagged as model development: MLflow 3's UI otherwise opens on its GenAI pages.
        return store.create_experiment(name, artifact_location=artifact_location,
                                       tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND})
    except Exception:
        experiment = store.get_experiment_by_name(name)  # another process won the race
        if experiment is None:
            raise
        return experiment.experiment_id


def runs_table_links(base_url: str, results_dir: Path = DEFAULT_RESULTS) -> list[str]:
    """'<experiment>: <base_url>/#/experiments/<id>/runs' for every experiment of the study in the store."""
    store = client(results_dir)
    experiments = store.search_experiments(filter_string=f"name LIKE '{experiment_name('')}%'")
    return [f"{e.name}: {base_url}/#/experiments/{e.experiment_id}/runs" for e in
            sorted(experiments, key=lambda e: e.name)]


def _first_line(error: Exception) -> str:
    return (str(error).strip().splitlines() or [type(error).__name__])[0]


def require_experiment(profile: str, results_dir: Path = DEFAULT_RESULTS) -> str:
    """The profile's experiment id, or StoreError saying how to create it (reads never create)."""
    uri = tracking_uri(results_dir)
    if uri.startswith("sqlite:///") and not Path(uri.removeprefix("sqlite:///")).exists():
        raise StoreError(f"no tracking store at {uri}; run `make train PROFILE={profile}` first")
    store = client(results_dir)
    try:
        experiment = store.get_experiment_by_name(experiment_name(profile))
    except Exception as error:  # a corrupt or foreign file
        raise StoreError(f"cannot read the tracking store at {uri}: {_first_line(error)}") from error
    if experiment is None:
        raise StoreError(f"the store at {uri} has no experiment {experiment_name(profile)!r}; "
                         f"run `make train PROFILE={profile}` first")
    return experiment.experiment_id


def finished_runs(profile: str, stage: str, results_dir: Path = DEFAULT_RESULTS, **tags: str) -> list:
    """FINISHED runs of a stage in the profile's experiment, newest first, filtered by study tags."""
    experiment_id = require_experiment(profile, results_dir)
    query = [f"tags.`{TAG_STAGE}` = '{stage}'", "attributes.status = 'FINISHED'"]
    query += [f"tags.`study.{key}` = '{value}'" for key, value in tags.items()]
    return client(results_dir).search_runs(
        [experiment_id], " and ".join(query), max_results=50_000, order_by=["attributes.start_time DESC"]
    )


def get_run(run_id: str, results_dir: Path = DEFAULT_RESULTS):
    try:
        return client(results_dir).get_run(run_id)
    except Exception as error:
        raise StoreError(f"no run {run_id!r} in the store at {tracking_uri(results_dir)}") from error
