"""The learned adversary's job: train it against a frozen victim in its MLflow run (stage `adversary`),
then evaluate the victim under it on the test and the selection episodes (stage `learned`).

The adversary's run nests under its victim's training run (mlflow.parentRunId), carries the victim's
kind and seed, the environment it makes (`learnedK-lp`) and its budget as tags, its curves (the
victim's return per episode, the update statistics), config and weights; its receipt is
receipts/adversary/<victim>/b<B>-<norm>-a<seed>.json. The evaluation's receipt, the same name under
receipts/learned/, is the job's last act and make's target: a job killed in training leaves a run that
is never FINISHED and no receipt; one killed in its evaluation goes on from the trained adversary.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from study import receipts, tracked_run, tracking, trained_agent
from study.atomic import write_json_atomic
from study.adversarial import push_delta
from study.config import PUSH_DIRECTIONS, SELECT_ENV_SEED, AdversaryConfig, AttackConfig, Environment, EvalConfig, config_hash
from study.jobs import EvaluationJob, run_evaluation
from study.progress import RECENT, Progress
from study.tracked_run import log_table
from study.optim import detached_state

STAGE = "adversary"
"""the adversary's training runs; their evaluations are stage `learned` (study.receipts.BUDGET_STAGES)"""


def victim_run(config: AdversaryConfig, results_dir: Path):
    """The victim's training run: FINISHED, stage train, in the profile's experiment (StoreError else)."""
    run = tracking.get_run(config.victim_run_id, results_dir)
    if run.info.experiment_id != tracking.require_experiment(config.profile, results_dir):
        raise tracking.StoreError(f"run {config.victim_run_id} is not in the experiment of profile {config.profile!r}")
    if run.data.tags.get(tracked_run.TAG_STAGE) != "train" or run.info.status != "FINISHED":
        raise tracking.StoreError(f"run {config.victim_run_id} is not a FINISHED training run")
    return run


def adversary_job(config: AdversaryConfig, results_dir: Path, *, eval_episodes: int, selection_episodes: int,
                  progress: bool = True, command: str | None = None) -> dict:
    """Train the adversary of `config` (or take the one its receipt names, if that run is FINISHED with
    this config), evaluate its victim under it, and return the evaluation's receipt (the job's target)."""
    victim = victim_run(config, results_dir)
    job = receipts.adversary_cell(victim.info.run_name, config.budget, config.norm, config.seed)
    trained = receipts.receipt_path(results_dir, config.profile, STAGE, adversary_job_name(victim.info.run_name, config))
    adversary = (_finished_adversary(trained, config, results_dir)
                 or train_job(config, victim, results_dir, progress, command, selection_episodes))
    attack = AttackConfig(budget=config.budget)
    snapshot = config.victim_snapshot  # the evaluation's receipt name ends in it, as the adversary's does
    cells = [EvalConfig(environment=config.environment, episodes=eval_episodes, attack=attack, snapshot=snapshot),
             EvalConfig(environment=config.environment, episodes=selection_episodes, env_seed=SELECT_ENV_SEED,
                        attack=attack, snapshot=snapshot)]
    evaluation, = run_evaluation(EvaluationJob(config.profile, tuple(cells), "learned", run_id=victim.info.run_id,
                                               receipt_name=job,
                                               receipt_fields=(("adversary_run_id", adversary["run_id"]),)),
                                 results_dir, progress, command)
    return evaluation


def adversary_job_name(victim: str, config: AdversaryConfig) -> str:
    """The job name of an adversary (its receipt's, under receipts/adversary/): the victim's adversary cell, then
    its snapshot where it is not the final one (`nominal-seed0/b0.25-l1-a0/best-in-mas-l1`)."""
    cell = receipts.adversary_cell(victim, config.budget, config.norm, config.seed)
    return cell if config.victim_snapshot == "final" else receipts.snapshot_job(cell, config.victim_snapshot)


def _finished_adversary(path: Path, config: AdversaryConfig, results_dir: Path) -> dict | None:
    """The adversary receipt at `path` if its run is FINISHED and of this very config (a job killed in its
    evaluation goes on from there), else None."""
    if not path.exists():
        return None
    try:
        receipt = receipts.read_receipt(path)
        run = tracking.get_run(receipt["run_id"], results_dir)
    except (receipts.ReceiptError, tracking.StoreError):
        return None
    fresh = run.info.status == "FINISHED" and receipt.get("config_hash") == config_hash(config)
    return receipt if fresh and not run.data.tags.get(tracked_run.TAG_SUPERSEDED_BY) else None


def worst_push(victim_agent, config: AdversaryConfig, episodes: int) -> tuple[int, float]:
    """The victim's worst push of the adversary's ball and budget: (its index in the grid, its mean return) on
    `episodes` selection episodes (seeds SELECT_ENV_SEED + i), each push evaluated as a pushes job evaluates it
    (docs/method.md, sections 13 and 16)."""
    from study.evaluate import evaluate

    means = []
    for index in range(PUSH_DIRECTIONS):
        cell = EvalConfig(environment=Environment("push", config.norm, index=index).name, episodes=episodes,
                          env_seed=SELECT_ENV_SEED, attack=AttackConfig(budget=config.budget))
        means.append(float(np.mean([episode.env_return for episode in evaluate(victim_agent, cell)])))
    index = int(np.argmin(means))
    return index, means[index]


def train_job(config: AdversaryConfig, victim, results_dir: Path, progress: bool, command: str | None,
              selection_episodes: int = 20) -> dict:
    """Train the adversary inside its tracked run (from its victim's worst push on `selection_episodes`
    selection episodes where config.warm_start says so); write and return its receipt."""
    from study.adversary_training import train_adversary

    victim_tags, victim_name = victim.data.tags, victim.info.run_name
    experiment_id = tracking.ensure_experiment(config.profile, results_dir)
    store = tracking.client(results_dir)
    tags = tracked_run.run_tags(config, STAGE, command or tracked_run.command_line(), **{
        tracked_run.TAG_AGENT: victim_tags[tracked_run.TAG_AGENT], tracked_run.TAG_SEED: victim_tags[tracked_run.TAG_SEED],
        tracked_run.TAG_TRAINING_RUN: victim.info.run_id, tracked_run.TAG_PARENT: victim.info.run_id,
        tracked_run.TAG_ENVIRONMENT: config.environment, tracked_run.TAG_EVAL_BUDGET: str(float(config.budget)),
        "study.adversary_seed": str(config.seed), tracked_run.TAG_SNAPSHOT: config.victim_snapshot,
    })
    earlier = trained_agent.adversaries_of(config.profile, victim.info.run_id, config.environment, config.budget,
                                           config.victim_snapshot, results_dir)
    name = f"{victim_name}/{config.run_name}" + ("" if config.victim_snapshot == "final" else f"-{config.victim_snapshot}")
    with tracked_run.TrackedRun(store, experiment_id, name, tags) as run:
        tracked_run.supersede(store, earlier, run.run_id)  # left by an earlier attempt of this job
        tracked_run.log_config(run, config)
        bar = Progress(None, name, progress)

        def on_episodes(new, env_steps):
            run.log_metrics([{"victim_return": e.victim_return, "episode_length": e.length,
                              "attack_delta_norm": e.attack_delta_norm} for e in new], [e.episode for e in new])
            bar.update([e.victim_return for e in new], env_steps)

        victim_agent = trained_agent.load_agent(victim.info.run_id, results_dir, config.victim_snapshot)
        push, warm = None, {}
        if config.warm_start == "worst-push":
            index, selection_mean = worst_push(victim_agent, config, selection_episodes)
            push = push_delta(config.norm, index, config.budget)
            warm = {"warm_start_push": Environment("push", config.norm, index=index).name,
                    "warm_start_push_selection_return": round(selection_mean, 3)}
            store.set_tag(run.run_id, "study.warm_start_push", warm["warm_start_push"])
            run.log_metrics([{"warm_start_push_selection_return": selection_mean}], [0])
        result = train_adversary(config, victim_agent, on_episodes, push)
        bar.close()
        run.log_metrics([{f"update_{k}": v for k, v in u.items() if k != "update"} for u in result.updates],
                        [u["update"] for u in result.updates])
        recent = [e.victim_return for e in result.episodes[-RECENT:]]
        final_mean = float(np.mean(recent)) if recent else float("nan")
        run.log_metrics([{"final_victim_return": final_mean, "env_steps": result.env_steps,
                          "train_seconds": result.seconds, "steps_per_second": result.env_steps / result.seconds}],
                        [len(result.episodes)])
        log_table(run, pd.DataFrame([dataclasses.asdict(e) for e in result.episodes]), "episodes.parquet")
        log_table(run, pd.DataFrame(result.updates), "updates.parquet")
        tracked_run.save_weights(run, detached_state(result.adversary))

    receipt = {
        "run_id": run.run_id, "run_name": name, "stage": STAGE, "profile": config.profile,
        "victim_run_id": victim.info.run_id, "victim": victim_name, "victim_snapshot": config.victim_snapshot,
        "environment": config.environment,
        "norm": config.norm, "budget": config.budget, "seed": config.seed, "git_commit": tracked_run.git_commit(),
        "config_hash": config_hash(config), "env_steps": result.env_steps, "episodes": len(result.episodes),
        "seconds": round(result.seconds, 1), "final_victim_return": round(final_mean, 3) if recent else None, **warm,
    }
    write_json_atomic(receipts.receipt_path(results_dir, config.profile, STAGE, adversary_job_name(victim_name, config)),
                      receipt)
    print(f"{name}: {result.env_steps:,} steps in {result.seconds:.0f} s "
          f"({result.env_steps / result.seconds:,.0f} steps/s), last-{RECENT} victim return {final_mean:.1f}",
          flush=True)
    return receipt
