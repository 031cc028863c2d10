"""Everything the study writes to or reads from MLflow, and its receipt files.

Store: the embedded SQLite file `<results>/mlflow.db` unless MLFLOW_TRACKING_URI names another.
One experiment per profile. Tags under the `study.` prefix say what a run is.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

from study import receipts
from study.config import RunConfig, config_hash, flat_params, from_dict, get_profile, to_dict

PROJECT_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RESULTS = Path(os.environ.get("STUDY_RESULTS_DIR", "results"))
METRIC_BATCH = 1000  # MLflow's log_batch accepts at most 1000 metrics a call

TAG_STAGE = "study.stage"
TAG_PROFILE = "study.profile"
TAG_AGENT = "study.agent_kind"
TAG_SEED = "study.seed"
TAG_HASH = "study.config_hash"
TAG_COMMIT = "study.git_commit"
TAG_COMMAND = "study.command"
TAG_ENVIRONMENT = "study.environment"
TAG_TRAINING_RUN = "study.training_run_id"
TAG_RECIPE = "study.recipe"
TAG_VARIANT = "study.variant"  # the ablation arm ('' in the study itself)
TAG_TRAINING_ATTACK = "study.training_attack"  # on evaluation runs: 'none', 'mas-l1', 'random-full-l2', ...
TAG_TRAINING_BUDGET = "study.training_budget"
TAG_EVAL_BUDGET = "study.eval_budget"
TAG_SUPERSEDED_BY = "study.superseded_by"  # on a run its job's rerun replaced (and marked KILLED)
TAG_SOURCE = "study.source"  # on an imported agent: where its weights came from ('chainerrl:<folder>')
TAG_WEIGHTS_WITHHELD = "study.weights_withheld"  # why `make export` leaves this run's model/ out ('' or absent: it exports them)
TAG_SNAPSHOT = "study.snapshot"  # on evaluation runs: which weights of the training run ('final' or 'best')
TAG_PARENT = "mlflow.parentRunId"  # evaluation runs nest under the training run they evaluated
EXPERIMENT_KIND_TAG, EXPERIMENT_KIND = "mlflow.experimentKind", "custom_model_development"


def weights_withheld(tags: dict[str, str]) -> str:
    """Why a run's weights may not be redistributed ('' if they may): its own tag, or being an
    imported agent (runs imported before the tag existed carry only study.source)."""
    if tags.get(TAG_WEIGHTS_WITHHELD):
        return tags[TAG_WEIGHTS_WITHHELD]
    return f"imported ({tags[TAG_SOURCE]}): not the study's to redistribute" if tags.get(TAG_SOURCE) else ""


class StoreError(RuntimeError):
    """The tracking store is missing, broken, or lacks the run asked for."""


def tracking_uri(results_dir: Path = DEFAULT_RESULTS) -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{(Path(results_dir) / 'mlflow.db').resolve()}"


def experiment_name(profile: str) -> str:
    return f"mas-robust-rl-{profile}"


def client(results_dir: Path = DEFAULT_RESULTS):
    from mlflow.tracking import MlflowClient

    uri = tracking_uri(results_dir)
    if uri.startswith("sqlite:///"):
        Path(uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    try:
        return MlflowClient(tracking_uri=uri)  # opens the store: a corrupt file fails here
    except Exception as error:
        raise StoreError(f"cannot open the tracking store at {uri}: {_first_line(error)}") from error


def ensure_experiment(profile: str, results_dir: Path = DEFAULT_RESULTS) -> str:
    """Create the store (schema migrations) and the profile's experiment if missing; return its id.

    Run it once before parallel jobs start: MLflow's migrations and experiment creation race
    when several processes do them at once on a fresh SQLite file.
    """
    get_profile(profile)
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


def git_commit() -> str:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT_ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=PROJECT_ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("-dirty" if dirty else "")


def command_line(argv: list[str] | None = None) -> str:
    """The command that started this job, as a shell line (argv defaults to this process's)."""
    return shlex.join(["python", "-m", "study", *(sys.argv[1:] if argv is None else argv)])


def receipt_path(results_dir: Path, profile: str, stage: str, name: str) -> Path:
    return Path(receipts.receipt(str(results_dir), profile, stage, name))


class TrackedRun:
    """An MLflow run that is FINISHED only if the block inside `with` completes.

    Metrics are buffered and sent with log_batch; an exception (or Ctrl-C) marks the run
    FAILED or KILLED, and a SIGKILL leaves it RUNNING: never FINISHED either way.
    """

    def __init__(self, store, experiment_id: str, run_name: str, tags: dict[str, str]):
        self.store = store
        self.run = store.create_run(experiment_id, run_name=run_name, tags=tags)
        self.run_id = self.run.info.run_id
        self._metrics: list = []

    def __enter__(self) -> "TrackedRun":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.flush()
            self.store.set_terminated(self.run_id, "FINISHED")
        else:
            self.store.set_terminated(self.run_id, "KILLED" if exc_type is KeyboardInterrupt else "FAILED")

    def log_params(self, params: dict[str, str]) -> None:
        from mlflow.entities import Param

        items = [Param(key, value) for key, value in params.items()]
        for start in range(0, len(items), 100):
            self.store.log_batch(self.run_id, params=items[start:start + 100])

    def log_metrics(self, rows: list[dict[str, float]], steps: list[int]) -> None:
        """Queue one point per (row, key): rows[i][key] at step steps[i]."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        for row, step in zip(rows, steps):
            for key, value in row.items():
                if value is not None:
                    self._metrics.append(Metric(key, float(value), now, int(step)))
        if len(self._metrics) >= METRIC_BATCH:
            self.flush()

    def flush(self) -> None:
        while self._metrics:
            chunk, self._metrics = self._metrics[:METRIC_BATCH], self._metrics[METRIC_BATCH:]
            self.store.log_batch(self.run_id, metrics=chunk)

    def log_json(self, data: dict, artifact_file: str) -> None:
        self.store.log_dict(self.run_id, data, artifact_file)

    def log_file(self, path: Path, artifact_path: str | None = None) -> None:
        self.store.log_artifact(self.run_id, str(path), artifact_path)


def run_tags(config, stage: str, command: str, **extra: str) -> dict[str, str]:
    tags = {
        TAG_STAGE: stage,
        TAG_PROFILE: config.profile if hasattr(config, "profile") else extra.pop("profile"),
        TAG_HASH: config_hash(config),
        TAG_COMMIT: git_commit(),
        TAG_COMMAND: command,
    }
    tags.update(extra)
    return tags


def training_tags(config: RunConfig, command: str) -> dict[str, str]:
    return run_tags(config, "train", command, **{TAG_AGENT: config.agent, TAG_SEED: str(config.seed),
                                                 TAG_RECIPE: config.recipe, TAG_VARIANT: config.variant})


def log_config(run: TrackedRun, config) -> None:
    run.log_params(flat_params(config))
    run.log_json(to_dict(config), "config.json")


def save_weights(run: TrackedRun, state_dict: dict[str, torch.Tensor], name: str = "weights.pt") -> None:
    """A dict of tensors alone under model/, so it loads with torch.load(weights_only=True):
    weights.pt the final agent, best.pt the selection's best snapshot, optimizer.pt Adam's state."""
    import torch  # here, not at the top: `python -m study --help`, a bad flag and `status` need no torch

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        torch.save(state_dict, path)
        run.log_file(path, "model")


def finished_runs(profile: str, stage: str, results_dir: Path = DEFAULT_RESULTS, **tags: str) -> list:
    """FINISHED runs of a stage in the profile's experiment, newest first, filtered by study tags."""
    experiment_id = require_experiment(profile, results_dir)
    query = [f"tags.`{TAG_STAGE}` = '{stage}'", "attributes.status = 'FINISHED'"]
    query += [f"tags.`study.{key}` = '{value}'" for key, value in tags.items()]
    return client(results_dir).search_runs(
        [experiment_id], " and ".join(query), max_results=50_000, order_by=["attributes.start_time DESC"]
    )


def supersede(store, runs: list, replacement_id: str) -> None:
    """Mark `runs` KILLED, tagged with the run that replaces them, so that no table counts them again.

    A job killed between two of its runs leaves FINISHED runs and no receipt; make then reruns the
    whole job, and without this the cell would hold two FINISHED runs of one config, which the
    analysis refuses as duplicates. The runs stay in the store, browsable.
    """
    for run in runs:
        store.set_tag(run.info.run_id, TAG_SUPERSEDED_BY, replacement_id)
        store.set_terminated(run.info.run_id, "KILLED")


def get_run(run_id: str, results_dir: Path = DEFAULT_RESULTS):
    try:
        return client(results_dir).get_run(run_id)
    except Exception as error:
        raise StoreError(f"no run {run_id!r} in the store at {tracking_uri(results_dir)}") from error


def load_training_config(run_id: str, results_dir: Path = DEFAULT_RESULTS) -> RunConfig:
    with tempfile.TemporaryDirectory() as tmp:
        path = client(results_dir).download_artifacts(run_id, "config.json", tmp)
        return from_dict(RunConfig, json.loads(Path(path).read_text()))


def load_agent(run_id: str, results_dir: Path = DEFAULT_RESULTS, snapshot: str = "final"):
    """Rebuild the trained policy of a training run from the store (no unpickling of code).

    snapshot: 'final' (model/weights.pt) or 'best' (model/best.pt, the selection's best snapshot)."""
    import torch

    from study.agent import ActorCritic

    get_run(run_id, results_dir)
    config = load_training_config(run_id, results_dir)
    agent = ActorCritic.from_config(config)
    artifact = "model/best.pt" if snapshot == "best" else "model/weights.pt"
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = client(results_dir).download_artifacts(run_id, artifact, tmp)
        except Exception as error:
            raise StoreError(f"run {run_id} has no {artifact}"
                             + (" (it was trained without --select-every)" if snapshot == "best" else "")) from error
        agent.load_state_dict(torch.load(path, weights_only=True))
    agent.eval()
    return agent


def load_optimizer_state(run_id: str, results_dir: Path = DEFAULT_RESULTS) -> dict | None:
    """Adam's state saved with a training run (model/optimizer.pt), or None if it has none."""
    import torch

    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = client(results_dir).download_artifacts(run_id, "model/optimizer.pt", tmp)
        except Exception:
            return None
        return torch.load(path, weights_only=True)
