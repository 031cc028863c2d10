"""A run of the study in MLflow: its lifecycle (FINISHED only if its job completes), its tags, what it logs.

Tags under the `study.` prefix say what a run is; they are named here once.
"""

from __future__ import annotations

import functools
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from study.config import Environment, RunConfig, config_hash, flat_params, to_dict

PROJECT_ROOT = Path(__file__).resolve().parent.parent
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
TAG_ADVERSARY_RUN = "study.adversary_run_id"  # on an evaluation under a learned adversary: the adversary's run
TAG_SUPERSEDED_BY = "study.superseded_by"  # on a run its job's rerun replaced (and marked KILLED)
TAG_SOURCE = "study.source"  # on an imported agent: where its weights came from ('chainerrl:<folder>')
TAG_WEIGHTS_WITHHELD = "study.weights_withheld"  # why `make export` leaves this run's model/ out ('' or absent: it exports them)
TAG_SNAPSHOT = "study.snapshot"  # on evaluation runs: which weights of the training run ('final' or 'best')
TAG_PARENT = "mlflow.parentRunId"  # evaluation runs nest under the training run they evaluated
TAG_ORIGINAL = "study.original_run_id"  # on an imported run: its id in the store it was exported from
TAG_HISTORY = "study.imported_history"  # on an imported run: 'full', or 'browsed-<points>' (study/transfer.py)
TAG_PLATFORM = "study.platform"  # what decides a run's last bits besides its code (`platform()`)
TAG_MACHINE_SPEED = "study.machine_speed"  # what its seconds mean: the machine's speed per core (`machine_speed()`)


def weights_withheld(tags: dict[str, str]) -> str:
    """Why a run's weights may not be redistributed ('' if they may): its own tag, or being an
    imported agent (runs imported before the tag existed carry only study.source)."""
    if tags.get(TAG_WEIGHTS_WITHHELD):
        return tags[TAG_WEIGHTS_WITHHELD]
    return f"imported ({tags[TAG_SOURCE]}): not the study's to redistribute" if tags.get(TAG_SOURCE) else ""


@functools.cache  # once per process: the code a job runs is the code it loaded at its start
def git_commit() -> str:
    """The commit of the project's tree, '-dirty' if tracked files had uncommitted changes ('unknown' outside
    git); read once per process (`git status` costs about 0.3 s in a tree of this size, and every run's tags
    and every receipt carry it)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT_ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=PROJECT_ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("-dirty" if dirty else "")


@functools.cache  # one process, one platform
def platform() -> str:
    """The libraries and CPU vector instructions a run's numbers depend on, e.g. 'torch 2.13.0+cpu AVX2;
    numpy 2.4.6 X86_V3; gymnasium 1.4.0; Box2D 2.3.10; python 3.11.7'.

    torch and numpy pick their kernels by the CPU's vector instructions (AVX2, AVX-512), and the
    kernels round differently in the last bit, so the same code and seed give the same episodes
    only on the same kind of CPU (docs/method.md, section 8).
    """
    from importlib import metadata

    import numpy
    import torch

    try:  # numpy >= 2; numpy 1.26 keeps it in numpy.core
        from numpy._core._multiarray_umath import __cpu_features__ as found
    except ImportError:
        from numpy.core._multiarray_umath import __cpu_features__ as found
    simd = max((level for level in ("X86_V2", "X86_V3", "X86_V4") if found.get(level)), default="")
    versions = []
    for package in ("gymnasium", "Box2D"):
        try:
            versions.append(f"{package} {metadata.version(package)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{package} absent")
    return "; ".join([f"torch {torch.__version__} {torch.backends.cpu.get_cpu_capability()}",
                      f"numpy {numpy.__version__} {simd}".rstrip(), *versions,
                      f"python {sys.version.split()[0]}"])


def command_line(argv: list[str] | None = None) -> str:
    """The command that started this job, as a shell line (argv defaults to this process's)."""
    return shlex.join(["python", "-m", "study", *(sys.argv[1:] if argv is None else argv)])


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


@functools.cache  # one process, one reading
def machine_speed() -> str:
    """The machine's speed per core when the process started, e.g. 'blas_64x128x128_us 27.2;
    tanh_64x128_us 22.1' (study.bench.machine_probe, CPU microseconds per call).

    Machines of one kind here differ by up to 8 times in these figures, and jobs' seconds with
    them (docs/performance.md): the tag tells a slow run from a slow machine."""
    from study.bench import machine_probe

    return "; ".join(f"{key} {value}" for key, value in machine_probe(calls=1000).items())


def run_tags(config, stage: str, command: str, **extra: str) -> dict[str, str]:
    tags = {
        TAG_STAGE: stage,
        TAG_PROFILE: config.profile if hasattr(config, "profile") else extra.pop("profile"),
        TAG_HASH: config_hash(config),
        TAG_COMMIT: git_commit(),
        TAG_COMMAND: command,
        TAG_PLATFORM: platform(),
        TAG_MACHINE_SPEED: machine_speed(),
    }
    tags.update(extra)
    return tags


def training_tags(config: RunConfig, command: str) -> dict[str, str]:
    return run_tags(config, "train", command, **{TAG_AGENT: config.agent, TAG_SEED: str(config.seed),
                                                 TAG_RECIPE: config.recipe, TAG_VARIANT: config.variant})


def evaluation_tags(config, stage: str, command: str, profile: str, training_run, train_config: RunConfig,
                    snapshot: str) -> dict[str, str]:
    """The tags of an evaluation run of `config` (an EvalConfig) of the agent `training_run` trained
    (an MLflow run of config `train_config`), its weights `snapshot`: nested under that run, with
    what the agent was trained under, so that a table can say when it differs from the test."""
    train_tags = training_run.data.tags
    trained_under = f"{train_config.adversary}-{train_config.attack_norm}" if train_config.attack_norm else "none"
    if train_config.adversary == "push":
        trained_under = Environment("push", train_config.attack_norm, index=train_config.push_direction).name
    return run_tags(config, stage, command, profile=profile, **{
        TAG_AGENT: train_tags[TAG_AGENT], TAG_SEED: train_tags[TAG_SEED], TAG_ENVIRONMENT: config.environment,
        TAG_TRAINING_RUN: training_run.info.run_id, TAG_PARENT: training_run.info.run_id,
        TAG_TRAINING_ATTACK: trained_under,
        TAG_TRAINING_BUDGET: str(train_config.attack.budget) if train_config.attack_norm else "",
        TAG_EVAL_BUDGET: str(config.attack.budget),
        "study.training_config_hash": train_tags.get(TAG_HASH, ""),
        TAG_SNAPSHOT: snapshot,
    })


def episode_metrics(episodes) -> tuple[list[dict[str, float | None]], list[int]]:
    """Per-episode MLflow metrics of training or evaluation episodes, and their steps (the episode numbers).

    The outcome is a code (OUTCOMES index: 0 at rest, 1 crashed, 2 time limit); episodes.parquet
    holds it as text.
    """
    from study.diagnostics import OUTCOMES

    rows = []
    for e in episodes:
        row = {"episode_return": e.env_return, "episode_return_scaled": e.env_return / 100.0,
               "episode_length": e.length, "attack_delta_norm": e.attack_delta_norm,
               "attack_iterations": e.attack_iterations}
        row.update({key: value for key, value in e.diagnostics.items() if key != "outcome"})
        if "outcome" in e.diagnostics:
            row["outcome_code"] = OUTCOMES.index(e.diagnostics["outcome"])
        rows.append(row)
    return rows, [e.episode for e in episodes]


def episodes_frame(episodes):
    """Training or evaluation episodes as the table a run keeps (episodes.parquet): one row each."""
    import pandas as pd

    if not episodes:  # a run stopped by --max-updates before any episode ended
        return pd.DataFrame({"episode": pd.Series(dtype="int64"), "return": pd.Series(dtype="float64"),
                             "length": pd.Series(dtype="int64"), "return_scaled": pd.Series(dtype="float64")})
    rows = []
    for e in episodes:
        row = {key: value for key, value in vars(e).items() if key != "diagnostics"}
        row.update(e.diagnostics)
        rows.append(row)
    frame = pd.DataFrame(rows).rename(columns={"env_return": "return"})
    frame["return_scaled"] = frame["return"] / 100.0
    return frame.dropna(axis=1, how="all")


def log_table(run: TrackedRun, frame, name: str) -> None:
    """A pandas table as the run's artifact `name` (parquet)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        frame.to_parquet(path, index=False)
        run.log_file(path)


def log_config(run: TrackedRun, config) -> None:
    run.log_params(flat_params(config))
    run.log_json(to_dict(config), "config.json")


SNAPSHOTS_ARTIFACTS = "snapshots"
"""a training run's artifact folder of its scored snapshots (RunConfig.select_environments): kept in
the local store; `make export` takes only those a rule names (study.transfer.picked_snapshots)"""


def snapshot_file(update: int) -> str:
    """The scored snapshot of `update` under SNAPSHOTS_ARTIFACTS."""
    return f"update-{update:05d}.pt"


def save_weights(run: TrackedRun, state_dict: dict, name: str = "weights.pt", folder: str = "model") -> None:
    """A dict of tensors alone under `folder`/, so it loads with torch.load(weights_only=True):
    model/weights.pt the final agent, model/best.pt the selection's best snapshot, model/optimizer.pt
    Adam's state, snapshots/update-NNNNN.pt every scored snapshot (RunConfig.select_environments)."""
    log_weights(run.store, run.run_id, state_dict, name, folder)


def log_weights(store, run_id: str, state_dict: dict, name: str = "weights.pt", folder: str = "model") -> None:
    """save_weights into any run of the store, a finished one too (study.jobs.restore_withheld_weights)."""
    import torch  # here, not at the top: `python -m study --help`, a bad flag and `status` need no torch

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        torch.save(state_dict, path)
        store.log_artifact(run_id, str(path), folder)


def supersede(store, runs: list, replacement_id: str) -> None:
    """Mark `runs` KILLED, tagged with the run that replaces them, so that no table counts them again.

    A job killed between two of its runs leaves FINISHED runs and no receipt; make then reruns the
    whole job, and without this the cell would hold two FINISHED runs of one config, which the
    analysis refuses as duplicates. The runs stay in the store, browsable.
    """
    for run in runs:
        store.set_tag(run.info.run_id, TAG_SUPERSEDED_BY, replacement_id)
        store.set_terminated(run.info.run_id, "KILLED")
