"""Jobs: a training or evaluation computation wrapped in its MLflow run and its receipt.

The receipt is each job's last act, written atomically after the run is FINISHED; make uses it
as the job's target, so a job killed half way leaves no receipt and is redone.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from study import receipts, tracked_run, tracking, trained_agent
from study.atomic import write_json_atomic
from study.config import LEARNED_ENVIRONMENTS, EvalConfig, RunConfig, config_hash
from study.fingerprint import fingerprint
from study.optim import detached_state
from study.progress import RECENT, Progress
from study.selection import selection_metric
from study.tracked_run import episode_metrics, episodes_frame, log_table

def train_job(config: RunConfig, results_dir: Path, progress: bool = True, command: str | None = None) -> dict:
    """Train one agent inside a tracked run; return (and write) its receipt."""
    from study.train import train

    experiment_id = tracking.ensure_experiment(config.profile, results_dir)
    initial_state, initial_optimizer = None, None
    if config.init_from:
        initial_state, initial_optimizer = initial_agent_state(config, experiment_id, results_dir)
    store = tracking.client(results_dir)
    tags = tracked_run.training_tags(config, command or tracked_run.command_line())
    if config.init_from:  # weights that may not be redistributed stay so in what is trained from them
        withheld = tracked_run.weights_withheld(tracking.get_run(config.init_from, results_dir).data.tags)
        if withheld:
            tags[tracked_run.TAG_WEIGHTS_WITHHELD] = withheld
    with tracked_run.TrackedRun(store, experiment_id, config.run_name, tags) as run:
        tracked_run.log_config(run, config)
        bar = Progress(config.episodes, config.run_name, progress)
        logged_updates = 0

        def on_episodes(new, env_steps):
            nonlocal logged_updates
            run.log_metrics(*episode_metrics(new))
            new_updates = result_updates[logged_updates:]
            run.log_metrics([{f"update_{k}": v for k, v in u.items() if k != "update"} for u in new_updates],
                            [u["update"] for u in new_updates])
            logged_updates += len(new_updates)
            bar.update([e.env_return for e in new], env_steps)

        result_updates: list[dict] = []
        result = train(config, on_episodes, initial_state, updates=result_updates,
                       initial_optimizer=initial_optimizer)
        bar.close()
        recent = [e.env_return for e in result.episodes[-RECENT:]]
        final_mean = float(np.mean(recent)) if recent else float("nan")
        run.log_metrics([{"final_mean_return": final_mean, "env_steps": result.env_steps,
                          "train_seconds": result.seconds,
                          "steps_per_second": result.env_steps / result.seconds}], [len(result.episodes)])
        log_table(run, episodes_frame(result.episodes), "episodes.parquet")
        log_table(run, pd.DataFrame(result.updates), "updates.parquet")
        tracked_run.save_weights(run, detached_state(result.agent))
        run.log_metrics([fingerprint(result.agent, result.optimizer_state, config)], [len(result.updates)])
        selection = result.selection
        if selection.scores:
            run.log_metrics([{"selection_return": score} for _, score in selection.scores],
                            [update for update, _ in selection.scores])
            run.log_metrics([{"selection_best_return": selection.best_score,
                              "selection_best_update": selection.best_update}], [len(result.updates)])
            tracked_run.save_weights(run, selection.best_state, "best.pt")
        if selection.scores_by_environment:  # every score a metric; every scored snapshot in the local store
            run.log_metrics([{selection_metric(environment): score}
                             for _, environment, score in selection.scores_by_environment],
                            [update for update, _, _ in selection.scores_by_environment])
            for update, state in selection.snapshots.items():
                tracked_run.save_weights(run, state, tracked_run.snapshot_file(update), tracked_run.SNAPSHOTS_ARTIFACTS)

    receipt = receipts.train_receipt(
        config, run.run_id, tracked_run.git_commit(), config_hash(config), episodes=len(result.episodes),
        env_steps=result.env_steps, seconds=round(result.seconds, 1),
        final_mean_return=round(final_mean, 3) if recent else None)
    if result.selection.scores:
        receipt["selection"] = {"best_update": result.selection.best_update,
                                "best_return": round(result.selection.best_score, 3), "updates": len(result.updates)}
    write_json_atomic(receipts.receipt_path(results_dir, config.profile, "train", config.run_name), receipt)
    print(f"{config.run_name}: {len(result.episodes)} episodes, {result.env_steps:,} steps in "
          f"{result.seconds:.0f} s ({result.env_steps / result.seconds:,.0f} steps/s), "
          f"last-{RECENT} mean return {final_mean:.1f}, run {run.run_id}", flush=True)
    return receipt


WITHHELD_REASON = "the authors' released agent or trained from it: their repository has no licence to redistribute it"


NETWORK_FIELDS = ("architecture", "hidden_sizes", "policy_head", "obs_clip", "obs_norm_epsilon")
"""the ppo.* fields that shape the network: all an imported agent (study/chainerrl.py) must share"""


def initial_agent_state(config: RunConfig, experiment_id: str, results_dir: Path) -> tuple[dict, dict | None]:
    """Weights and normaliser of the nominal run `config.init_from`, and its Adam state where it has
    one, after checking it is the right run: a FINISHED nominal training run of the same experiment,
    seed, recipe and agent settings; for an imported agent (the authors' released one, which has no
    seed and whose training settings are not known) the same experiment and network."""
    source = tracking.get_run(config.init_from, results_dir)
    tags = source.data.tags
    problems = []
    if source.info.experiment_id != experiment_id:
        problems.append(f"it belongs to another experiment than profile {config.profile!r}")
    if tags.get(tracked_run.TAG_STAGE) != "train" or tags.get(tracked_run.TAG_AGENT) != "nominal":
        problems.append("it is not a nominal training run")
    if source.info.status != "FINISHED":
        problems.append(f"it is {source.info.status}, not FINISHED")
    imported = tags.get(tracked_run.TAG_SOURCE, "") != ""
    source_config = None if problems else trained_agent.load_training_config(config.init_from, results_dir)
    if source_config is not None and imported:
        if any(getattr(source_config.ppo, f) != getattr(config.ppo, f) for f in NETWORK_FIELDS):
            problems.append(f"its network ({', '.join(f'ppo.{f}' for f in NETWORK_FIELDS)}) differs from this run's")
    elif source_config is not None:
        if source_config.seed != config.seed:
            problems.append(f"its seed is {source_config.seed}, not {config.seed}")
        # how the gradient, the update's loop and the lander's step are computed are not agent
        # settings (the first and last give the same bits; the update path is recorded on its own)
        source_ppo = dataclasses.replace(source_config.ppo, gradients=config.ppo.gradients,
                                         update_path=config.ppo.update_path)
        source_env = dataclasses.replace(source_config.env, lander_step=config.env.lander_step)
        if source_ppo != config.ppo or source_env != config.env:
            problems.append("its agent settings (ppo.*, env.*) differ from this run's")
    if problems:
        raise tracking.StoreError(f"init_from {config.init_from}: " + "; ".join(problems))
    # An imported agent goes on with the Adam state it was saved with (the authors' code would);
    # a run of the study's starts a fresh Adam, as fine-tuning always has here.
    optimizer = trained_agent.load_optimizer_state(config.init_from, results_dir) if imported else None
    return trained_agent.load_agent(config.init_from, results_dir).state_dict(), optimizer


def evaluation_cell(config) -> str:
    """An evaluation config's key in its receipt and run name: the environment, `-p<seed>` for a
    policy seed other than 0 (analysis/released/runs.py reads it back) and `-s<seed>` for a first
    environment seed other than the test episodes' (the selection episodes: `-s50000`)."""
    return (config.environment + (f"-p{config.policy_seed}" if config.policy_seed else "")
            + (f"-s{config.env_seed}" if config.env_seed != EvalConfig.env_seed else ""))


@dataclass(frozen=True)
class EvaluationJob:
    """One evaluation job: which agents, in which environments (one MLflow run each), under which
    stage, and the receipt it ends in.

    The agents: `run_id`'s training run, or the newest FINISHED one of each (agent, seed) the filters
    leave. Configs of several policy seeds give one run per (environment, policy seed), keyed
    `<environment>-p<seed>` for seeds other than 0. All configs evaluate one snapshot; one other than
    the final agent's ends the runs' names in `-<snapshot>` and the receipt's in `/<snapshot>`.
    """

    profile: str
    configs: tuple[EvalConfig, ...]
    stage: str = "evaluate"
    """`evaluate`, a stage of receipts.BUDGET_STAGES (one budget per job) or `learned`"""
    agent: str | None = None
    seed: int | None = None
    run_id: str | None = None
    receipt_name: str = ""
    """the receipt's name if not the training run's (`evaluate`) or `<run>/b<budget>` (a budget stage)"""
    receipt_fields: tuple[tuple[str, object], ...] = ()
    """what the receipt holds besides the evaluation (a learned adversary's run)"""

    def __post_init__(self) -> None:
        if self.stage not in ("evaluate", "learned", *receipts.BUDGET_STAGES):
            raise tracking.StoreError(f"unknown evaluation stage {self.stage!r}; known: evaluate, "
                                      f"{', '.join(receipts.BUDGET_STAGES)}")
        if len({config.snapshot for config in self.configs}) != 1:
            raise tracking.StoreError("one evaluation job evaluates one snapshot ('final', 'best' or "
                                      "'best-in-<environment>')")
        if self.stage != "evaluate" and len({config.attack.budget for config in self.configs}) != 1:
            raise tracking.StoreError(f"one {self.stage} cell evaluates one budget, got "
                                      f"{sorted({config.attack.budget for config in self.configs})}")

    @property
    def snapshot(self) -> str:
        return self.configs[0].snapshot

    @property
    def budget(self) -> float | None:
        """the one attack budget of a cell of a budget stage; None for `evaluate`"""
        return None if self.stage == "evaluate" else self.configs[0].attack.budget

    def run_name(self, training_run_name: str, config: EvalConfig) -> str:
        """`eval-<run>-<cell>`, then `-b<budget>` in a budget stage and `-<snapshot>` for a snapshot's."""
        return (f"eval-{training_run_name}-{evaluation_cell(config)}"
                + ("" if self.budget is None else f"-b{self.budget:g}")
                + ("" if self.snapshot == "final" else f"-{self.snapshot}"))

    def receipt(self, training_run_name: str) -> str:
        """the job name of the receipt for one training run"""
        name = self.receipt_name or (training_run_name if self.budget is None
                                     else receipts.sweep_cell(training_run_name, self.budget))
        return name if self.snapshot == "final" else receipts.snapshot_job(name, self.snapshot)


def run_evaluation(job: EvaluationJob, results_dir: Path, progress: bool = True, command: str | None = None) -> list[dict]:
    """Evaluate every agent of `job` in every environment of its configs; write and return the receipts."""
    from study.evaluate import evaluate

    training_runs = ([trained_agent.training_run(job.run_id, job.profile, results_dir)] if job.run_id is not None
                     else trained_agent.newest_training_runs(job.profile, results_dir, job.agent, job.seed))
    experiment_id = tracking.ensure_experiment(job.profile, results_dir)
    store = tracking.client(results_dir)
    written = []
    for training_run in training_runs:
        name, training_run_id = training_run.info.run_name, training_run.info.run_id
        picked = trained_agent.snapshot_update(training_run_id, job.snapshot, results_dir)
        policy = trained_agent.load_agent(training_run_id, results_dir, job.snapshot, picked)
        train_config = trained_agent.load_training_config(training_run_id, results_dir)
        summary = {}
        for config in job.configs:
            cell = evaluation_cell(config)
            tags = tracked_run.evaluation_tags(config, job.stage, command or tracked_run.command_line(), job.profile,
                                               training_run, train_config, job.snapshot)
            adversary = None
            if config.environment in LEARNED_ENVIRONMENTS:  # the adversary trained against this very agent
                adversary_run = trained_agent.find_adversary(job.profile, training_run_id, config.environment,
                                                             config.attack.budget, results_dir, job.snapshot)
                adversary = trained_agent.load_adversary(adversary_run.info.run_id, results_dir)
                tags[tracked_run.TAG_ADVERSARY_RUN] = adversary_run.info.run_id
            start = time.perf_counter()
            earlier = tracking.finished_runs(job.profile, job.stage, results_dir, training_run_id=training_run_id,
                                             environment=config.environment, config_hash=tags[tracked_run.TAG_HASH])
            with tracked_run.TrackedRun(store, experiment_id, job.run_name(name, config), tags) as run:
                tracked_run.supersede(store, earlier, run.run_id)  # left by an earlier attempt of this job
                tracked_run.log_config(run, config)
                episodes = evaluate(policy, config, train_config.env, adversary)
                run.log_metrics(*episode_metrics(episodes))
                mean_return = float(np.mean([e.env_return for e in episodes]))
                run.log_metrics([{"mean_return": mean_return}], [len(episodes)])
                log_table(run, episodes_frame(episodes), "episodes.parquet")
            summary[cell] = {"run_id": run.run_id, "mean_return": round(mean_return, 3),
                             "episodes": len(episodes), "seconds": time.perf_counter() - start}
            if progress:
                print(f"  {name} in {cell}: mean return {mean_return:.1f} over {len(episodes)} "
                      f"episodes ({summary[cell]['seconds']:.1f} s)", file=sys.stderr, flush=True)
        receipt: receipts.EvaluationReceipt = {
            "stage": job.stage, "profile": job.profile, "training_run_id": training_run_id,
            "seconds": round(sum(cell.pop("seconds") for cell in summary.values()), 1),
            "run_name": name, "git_commit": tracked_run.git_commit(),
            "config_hashes": {evaluation_cell(config): config_hash(config) for config in job.configs},
            "environments": summary,
        }
        if job.budget is not None:
            receipt["budget"] = job.budget
        receipt.update(dict(job.receipt_fields))
        if job.snapshot != "final":
            receipt["snapshot"] = job.snapshot
        if picked is not None:
            receipt["snapshot_update"] = picked
        target = receipts.receipt_path(results_dir, job.profile, job.stage, job.receipt(name))
        try:
            earlier = receipts.read_receipt(target) if target.exists() else None
        except receipts.ReceiptError:  # a broken receipt is replaced
            earlier = None
        receipt = receipts.merge_evaluation(earlier, receipt)
        write_json_atomic(target, receipt)
        print(f"eval {name}: " + ", ".join(f"{env} {cell['mean_return']:.1f}" for env, cell in summary.items()),
              flush=True)
        written.append(receipt)
    return written


def _checkpoint_agent(checkpoint, config: RunConfig):
    """(the agent of `config` with a ChainerRL checkpoint's weights and normaliser, its Adam state or None)"""
    from study import chainerrl
    from study.agent import ActorCritic

    agent = ActorCritic.from_config(config)
    agent.load_state_dict(chainerrl.agent_state(checkpoint))
    return agent, chainerrl.optimizer_state(checkpoint) if checkpoint.optimizer is not None else None


def import_chainerrl_job(folder: Path, config: RunConfig, results_dir: Path, command: str | None = None) -> dict:
    """Import a ChainerRL PPO checkpoint (study/chainerrl.py) as a FINISHED nominal training run of
    `config` (its network; docs/method.md says what is known of how it was trained); return (and
    write) its receipt. Its params name the source folder, the files' sha256 and the update count."""
    from study import chainerrl

    checkpoint = chainerrl.read_checkpoint(folder)  # refuses a folder that does not fit, before the store
    agent, optimizer = _checkpoint_agent(checkpoint, config)
    experiment_id = tracking.ensure_experiment(config.profile, results_dir)
    store = tracking.client(results_dir)
    tags = tracked_run.training_tags(config, command or tracked_run.command_line())
    tags[tracked_run.TAG_SOURCE] = "chainerrl"
    tags[tracked_run.TAG_WEIGHTS_WITHHELD] = WITHHELD_REASON
    source = {"source.folder": str(checkpoint.folder.resolve()), "source.format": "chainerrl-0.7-ppo",
              "source.updates": str(checkpoint.updates), "source.normalizer_count": str(int(checkpoint.normalizer["count"])),
              "source.adam_steps": str(int(checkpoint.optimizer["t"])) if optimizer is not None else "",
              "source.is_the_released_agent": str(checkpoint.sha256 == {k: chainerrl.RELEASED_SHA256[k]
                                                                        for k in checkpoint.sha256})}
    source.update({f"source.sha256.{name}": digest for name, digest in checkpoint.sha256.items()})
    with tracked_run.TrackedRun(store, experiment_id, config.run_name, tags) as run:
        tracked_run.log_config(run, config)
        run.log_params(source)
        run.log_metrics([fingerprint(agent, optimizer, config)], [checkpoint.updates or 0])
        tracked_run.save_weights(run, detached_state(agent))
        if optimizer is not None:
            tracked_run.save_weights(run, optimizer, "optimizer.pt")
    receipt = receipts.train_receipt(config, run.run_id, tracked_run.git_commit(), config_hash(config),
                                     source="chainerrl", sha256=checkpoint.sha256, updates=checkpoint.updates,
                                     seconds=0.0)
    write_json_atomic(receipts.receipt_path(results_dir, config.profile, "train", config.run_name), receipt)
    print(f"{config.run_name}: imported {checkpoint.folder} ({checkpoint.updates} updates; "
          f"{'the authors released agent' if source['source.is_the_released_agent'] == 'True' else 'not the released files'}), "
          f"run {run.run_id}", flush=True)
    return receipt


def restore_withheld_weights(folder: Path, profile: str, results_dir: Path) -> list[str]:
    """Put back the weights `make export` withheld from the imported ChainerRL agents of `profile`
    (study.transfer: never committed) into a store that imported the committed runs: for every
    FINISHED run imported by import_chainerrl_job from files with the sha256 of the checkpoint in
    `folder`, rebuild its agent (and Adam's state) from those files, check it against the fingerprint
    the import logged, and log model/weights.pt (model/optimizer.pt) into that run. Returns the runs
    restored; agents trained from it keep theirs withheld (their weights are not in the files)."""
    from study import chainerrl

    checkpoint = chainerrl.read_checkpoint(folder)
    store = tracking.client(results_dir)
    imported = tracking.finished_runs(profile, "train", results_dir, source="chainerrl")
    matching = [run for run in imported if all(run.data.params.get(f"source.sha256.{name}") == digest
                                                 for name, digest in checkpoint.sha256.items())]
    if not matching:
        raise tracking.StoreError(f"no imported agent of profile {profile!r} came from files with the sha256 of "
                                  f"{checkpoint.folder} ({len(imported)} imported agents, from other files)")
    restored = []
    for run in matching:
        artifacts = {item.path for item in store.list_artifacts(run.info.run_id, "model")}
        if "model/weights.pt" in artifacts:
            continue
        config = trained_agent.load_training_config(run.info.run_id, results_dir)
        agent, optimizer = _checkpoint_agent(checkpoint, config)
        logged = {key: value for key, value in run.data.metrics.items() if key.startswith("fingerprint_")}
        if fingerprint(agent, optimizer, config) != logged:
            raise tracking.StoreError(f"run {run.info.run_id}: the agent rebuilt from {checkpoint.folder} does not "
                                      "have the fingerprint its import logged; nothing restored")
        tracked_run.log_weights(store, run.info.run_id, detached_state(agent))
        if optimizer is not None:
            tracked_run.log_weights(store, run.info.run_id, optimizer, "optimizer.pt")
        restored.append(run.info.run_id)
        print(f"{run.info.run_name}: weights restored from {checkpoint.folder}, run {run.info.run_id}", flush=True)
    return restored
