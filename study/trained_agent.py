"""A trained agent read back from its training run in the store: its config, weights and Adam's state.

Weights load with `torch.load(weights_only=True)`: tensors only, no code unpickled.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from study import tracked_run, tracking
from study.config import RunConfig, agent_name, from_dict
from study.tracking import DEFAULT_RESULTS, StoreError, client, get_run


def training_run(run_id: str, profile: str, results_dir: Path = DEFAULT_RESULTS):
    """The MLflow run `run_id`, after checking it is a FINISHED training run of the profile's experiment."""
    run = get_run(run_id, results_dir)
    if run.info.experiment_id != tracking.require_experiment(profile, results_dir):
        raise StoreError(f"run {run_id} is not in the experiment of profile {profile!r}")
    if run.data.tags.get(tracked_run.TAG_STAGE) != "train":
        raise StoreError(f"run {run_id} is not a training run")
    if run.info.status != "FINISHED":
        raise StoreError(f"training run {run_id} is {run.info.status}, not FINISHED")
    return run


def newest_training_runs(profile: str, results_dir: Path, agent: str | None, seed: int | None) -> list:
    """The newest FINISHED training run of each (agent, seed) of the profile, after the filters, by name."""
    filters = {}
    if agent is not None:
        filters["agent_kind"] = agent
    if seed is not None:
        filters["seed"] = str(seed)
    newest = {}
    for run in tracking.finished_runs(profile, "train", results_dir, **filters):  # newest first
        newest.setdefault(run.info.run_name, run)
    if not newest:
        wanted = agent_name(agent or "*", "*" if seed is None else seed)
        raise StoreError(f"no FINISHED training run {wanted} in profile {profile!r}; train it first")
    return sorted(newest.values(), key=lambda run: run.info.run_name)


def load_training_config(run_id: str, results_dir: Path = DEFAULT_RESULTS) -> RunConfig:
    """The config a training run recorded (its config.json)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = client(results_dir).download_artifacts(run_id, "config.json", tmp)
        return from_dict(RunConfig, json.loads(Path(path).read_text()))


def snapshot_update(run_id: str, snapshot: str, results_dir: Path = DEFAULT_RESULTS) -> int | None:
    """The update a `best-in-<environment>` snapshot names (from the run's selection scores in that
    environment); None for 'final' and 'best'. StoreError when the run scored none there."""
    from study.config import BEST_IN
    from study.selection import pick_update, selection_metric

    if not snapshot.startswith(BEST_IN):
        return None
    environment = snapshot.removeprefix(BEST_IN)
    history = client(results_dir).get_metric_history(run_id, selection_metric(environment))
    if not history:
        raise StoreError(f"run {run_id} has no selection scores in {environment} (train it with --select-every and "
                         f"--select-environments {environment})")
    return pick_update([(m.step, m.value) for m in history])


def load_agent(run_id: str, results_dir: Path = DEFAULT_RESULTS, snapshot: str = "final", update: int | None = None):
    """Rebuild the trained policy of a training run from the store (no unpickling of code).

    snapshot: 'final' (model/weights.pt), 'best' (model/best.pt, the selection's best snapshot) or
    'best-in-<environment>' (snapshots/update-NNNNN.pt of the update snapshot_update names; `update`:
    that update, when the caller has looked it up already)."""
    import torch

    from study.agent import ActorCritic
    from study.tracked_run import SNAPSHOTS_ARTIFACTS, snapshot_file

    run = get_run(run_id, results_dir)
    config = load_training_config(run_id, results_dir)
    agent = ActorCritic.from_config(config)
    if update is None:
        update = snapshot_update(run_id, snapshot, results_dir)
    artifact = ("model/best.pt" if snapshot == "best" else "model/weights.pt" if update is None
                else f"{SNAPSHOTS_ARTIFACTS}/{snapshot_file(update)}")
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = client(results_dir).download_artifacts(run_id, artifact, tmp)
        except Exception as error:
            withheld = tracked_run.weights_withheld(run.data.tags)
            raise StoreError(f"run {run_id} has no {artifact}"
                             + (" (it was trained without --select-every)" if snapshot == "best" else "")
                             + (f": its weights are not committed ({withheld}); put the released agent's back with "
                                "`make authors-weights AUTHORS_AGENT=<folder of its files>`" if withheld else "")) from error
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


def adversaries_of(profile: str, victim_run_id: str, environment: str, budget: float, snapshot: str = "final",
                   results_dir: Path = DEFAULT_RESULTS) -> list:
    """The FINISHED adversary runs (stage `adversary`), newest first, that make `environment` (`learnedK-lp`) at
    `budget` for the snapshot `snapshot` of the victim `victim_run_id` (a run without a snapshot tag, made
    before adversaries had one, attacked the final weights)."""
    from study.tracked_run import TAG_SNAPSHOT
    from study.tracking import finished_runs

    runs = finished_runs(profile, "adversary", results_dir, training_run_id=victim_run_id, environment=environment,
                         eval_budget=str(float(budget)))
    return [run for run in runs if run.data.tags.get(TAG_SNAPSHOT, "final") == snapshot]


def find_adversary(profile: str, victim_run_id: str, environment: str, budget: float,
                   results_dir: Path = DEFAULT_RESULTS, snapshot: str = "final"):
    """The newest of adversaries_of; StoreError if none has been trained."""
    runs = adversaries_of(profile, victim_run_id, environment, budget, snapshot, results_dir)
    if not runs:
        raise StoreError(f"no FINISHED adversary {environment} at budget {budget:g} against run {victim_run_id}"
                         f"{'' if snapshot == 'final' else f' ({snapshot})'} in profile {profile!r}; train it first "
                         "(python -m study train-adversary)")
    return runs[0]


def load_adversary(run_id: str, results_dir: Path = DEFAULT_RESULTS):
    """The trained adversary of an adversary run (its config.json and model/weights.pt; no unpickling)."""
    import torch

    from study.adversary import OBSERVATION_SIZE
    from study.agent import ActorCritic
    from study.config import AdversaryConfig

    with tempfile.TemporaryDirectory() as tmp:
        config = from_dict(AdversaryConfig, json.loads(Path(client(results_dir).download_artifacts(
            run_id, "config.json", tmp)).read_text()))
        adversary = ActorCritic.from_config(config, obs_size=OBSERVATION_SIZE)
        adversary.load_state_dict(torch.load(client(results_dir).download_artifacts(run_id, "model/weights.pt", tmp),
                                             weights_only=True))
    adversary.eval()
    adversary.ball_map = config.ball_map  # how its raw output goes into the ball (study.adversary.LearnedAttack)
    return adversary
