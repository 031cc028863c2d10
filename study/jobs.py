"""Jobs: a training or evaluation computation wrapped in its MLflow run and its receipt.

The receipt is each job's last act, written atomically after the run is FINISHED; make uses it
as the job's target, so a job killed half way leaves no receipt and is redone.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from study import receipts, tracked_run, tracking, trained_agent
from study.atomic import write_json_atomic
from study.config import LEARNED_ENVIRONMENTS, EvalConfig, RunConfig, agent_name, config_hash
from study.selection import selection_metric
from study.diagnostics import OUTCOMES
from study.fingerprint import fingerprint
from study.optim import detached_state

RECENT = 100  # episodes in the "recent mean return" of progress bars and receipts


class Progress:
    """A tqdm bar over episodes showing the recent mean return and environment steps per second."""

    def __init__(self, total: int, name: str, enabled: bool):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=name, unit="ep", file=sys.stderr, disable=not enabled,
                        mininterval=1.0, dynamic_ncols=True)
        self.returns: list[float] = []
        self.start = time.perf_counter()

    def update(self, returns: list[float], env_steps: int) -> None:
        self.returns.extend(returns)
        seconds = max(time.perf_counter() - self.start, 1e-9)
        if self.returns:
            self.bar.set_postfix(ret=f"{np.mean(self.returns[-RECENT:]):.1f}", sps=f"{env_steps / seconds:,.0f}",
                                 refresh=False)
        self.bar.update(len(returns))

    def close(self) -> None:
        self.bar.close()


def episode_metrics(episodes) -> tuple[list[dict[str, float | None]], list[int]]:
    """Per-episode MLflow metrics of training or evaluation episodes, and their steps (the episode numbers).

    The outcome is a code (OUTCOMES index: 0 at rest, 1 crashed, 2 time limit); episodes.parquet
    holds it as text.
    """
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


def episodes_frame(episodes) -> pd.DataFrame:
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


def log_table(run: tracked_run.TrackedRun, frame: pd.DataFrame, name: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        frame.to_parquet(path, index=False)
        run.log_file(path)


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

    receipt: receipts.TrainReceipt = {
        "run_id": run.run_id, "run_name": config.run_name, "stage": "train", "profile": config.profile,
        "agent": config.agent, "seed": config.seed, "git_commit": tracked_run.git_commit(),
        "config_hash": config_hash(config), "episodes": len(result.episodes), "env_steps": result.env_steps,
        "seconds": round(result.seconds, 1), "final_mean_return": round(final_mean, 3) if recent else None,
    }
    if result.selection.scores:
        receipt["selection"] = {"best_update": result.selection.best_update,
                                "best_return": round(result.selection.best_score, 3), "updates": len(result.updates)}
    write_json_atomic(receipts.receipt_path(results_dir, config.profile, "train", config.run_name),
                               receipt)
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


def training_runs_to_evaluate(profile: str, results_dir: Path, agent: str | None, seed: int | None) -> list:
    """The newest FINISHED training run of each (agent, seed) of the profile, after the filters."""
    filters = {}
    if agent is not None:
        filters["agent_kind"] = agent
    if seed is not None:
        filters["seed"] = str(seed)
    runs = tracking.finished_runs(profile, "train", results_dir, **filters)
    newest = {}
    for run in runs:  # newest first
        newest.setdefault(run.info.run_name, run)
    if not newest:
        wanted = agent_name(agent or "*", "*" if seed is None else seed)
        raise tracking.StoreError(f"no FINISHED training run {wanted} in profile {profile!r}; train it first")
    return sorted(newest.values(), key=lambda run: run.info.run_name)


def evaluation_cell(config) -> str:
    """An evaluation config's key in its receipt and run name: the environment, `-p<seed>` for a
    policy seed other than 0 (analysis/released.py reads it back) and `-s<seed>` for a first
    environment seed other than the test episodes' (the selection episodes: `-s50000`)."""
    return (config.environment + (f"-p{config.policy_seed}" if config.policy_seed else "")
            + (f"-s{config.env_seed}" if config.env_seed != EvalConfig.env_seed else ""))


def evaluate_job(profile: str, configs: list, results_dir: Path, *, agent: str | None = None,
                 seed: int | None = None, run_id: str | None = None, progress: bool = True,
                 command: str | None = None) -> list[dict]:
    """Evaluate training runs in every environment of `configs`; one MLflow run per environment.

    The training runs: `run_id`'s, or the newest FINISHED one of each (agent, seed) the filters
    leave. Configs of several policy seeds give one run per (environment, policy seed), named and
    keyed `<environment>-p<seed>` for seeds other than 0. All configs evaluate one snapshot; the
    best one's runs end in `-best` and its receipt is receipts/evaluate/<run>/best.json.
    """
    return _evaluate(profile, configs, results_dir, stage="evaluate", suffix="", receipt_name=lambda name: name,
                     receipt_fields={}, agent=agent, seed=seed, run_id=run_id, progress=progress, command=command)


def budget_job(stage: str, profile: str, configs: list, results_dir: Path, *, agent: str | None = None,
               seed: int | None = None, run_id: str | None = None, progress: bool = True,
               command: str | None = None) -> list[dict]:
    """A cell of a stage of receipts.BUDGET_STAGES: `evaluate_job` at the one attack budget of `configs`, in
    that stage; its runs' names end in `-b<budget>` and its receipt is
    receipts/<stage>/<run>/b<budget>.json, holding the budget."""
    if stage not in receipts.BUDGET_STAGES:
        raise tracking.StoreError(f"unknown evaluation stage {stage!r}; known: evaluate, {', '.join(receipts.BUDGET_STAGES)}")
    budgets = {config.attack.budget for config in configs}
    if len(budgets) != 1:
        raise tracking.StoreError(f"one {stage} cell evaluates one budget, got {sorted(budgets)}")
    budget = budgets.pop()
    return _evaluate(profile, configs, results_dir, stage=stage, suffix=f"-b{budget:g}",
                     receipt_name=lambda name: receipts.sweep_cell(name, budget), receipt_fields={"budget": budget},
                     agent=agent, seed=seed, run_id=run_id, progress=progress, command=command)


def _evaluate(profile: str, configs: list, results_dir: Path, *, stage: str, suffix: str, receipt_name,
              receipt_fields: dict, agent: str | None, seed: int | None, run_id: str | None, progress: bool,
              command: str | None) -> list[dict]:
    """The evaluation both job kinds run: `stage` tags the runs, `suffix` ends their names,
    `receipt_name(run name)` names the receipt, which also holds `receipt_fields`."""
    snapshot = configs[0].snapshot
    if any(config.snapshot != snapshot for config in configs):
        raise tracking.StoreError("one evaluation job evaluates one snapshot ('final', 'best' or 'best-in-<environment>')")
    suffix += "" if snapshot == "final" else f"-{snapshot}"
    from study.evaluate import evaluate

    if run_id is not None:
        training_runs = [tracking.get_run(run_id, results_dir)]
        if training_runs[0].info.experiment_id != tracking.require_experiment(profile, results_dir):  # noqa: E501
            raise tracking.StoreError(f"run {run_id} is not in the experiment of profile {profile!r}")
        if training_runs[0].data.tags.get(tracked_run.TAG_STAGE) != "train":
            raise tracking.StoreError(f"run {run_id} is not a training run")
        if training_runs[0].info.status != "FINISHED":
            raise tracking.StoreError(f"training run {run_id} is {training_runs[0].info.status}, not FINISHED")
    else:
        training_runs = training_runs_to_evaluate(profile, results_dir, agent, seed)
    experiment_id = tracking.ensure_experiment(profile, results_dir)
    store = tracking.client(results_dir)
    written = []
    for training_run in training_runs:
        train_tags = training_run.data.tags
        name = training_run.info.run_name
        picked = trained_agent.snapshot_update(training_run.info.run_id, snapshot, results_dir)
        policy = trained_agent.load_agent(training_run.info.run_id, results_dir, snapshot, picked)
        train_config = trained_agent.load_training_config(training_run.info.run_id, results_dir)
        summary = {}
        for config in configs:
            cell = evaluation_cell(config)
            tags = tracked_run.run_tags(config, stage, command or tracked_run.command_line(), profile=profile, **{
                tracked_run.TAG_AGENT: train_tags[tracked_run.TAG_AGENT], tracked_run.TAG_SEED: train_tags[tracked_run.TAG_SEED],
                tracked_run.TAG_ENVIRONMENT: config.environment, tracked_run.TAG_TRAINING_RUN: training_run.info.run_id,
                tracked_run.TAG_PARENT: training_run.info.run_id,
                # what the agent was trained under, so that a table can say when it differs from the test
                tracked_run.TAG_TRAINING_ATTACK: train_config.attack_norm and f"{train_config.adversary}-{train_config.attack_norm}" or "none",
                tracked_run.TAG_TRAINING_BUDGET: str(train_config.attack.budget) if train_config.attack_norm else "",
                tracked_run.TAG_EVAL_BUDGET: str(config.attack.budget),
                "study.training_config_hash": train_tags.get(tracked_run.TAG_HASH, ""),
                tracked_run.TAG_SNAPSHOT: snapshot,
            })
            adversary = None
            if config.environment in LEARNED_ENVIRONMENTS:  # the adversary trained against this very agent
                adversary_run = trained_agent.find_adversary(profile, training_run.info.run_id, config.environment,
                                                             config.attack.budget, results_dir)
                adversary = trained_agent.load_adversary(adversary_run.info.run_id, results_dir)
                tags[tracked_run.TAG_ADVERSARY_RUN] = adversary_run.info.run_id
            start = time.perf_counter()
            earlier = tracking.finished_runs(profile, stage, results_dir, training_run_id=training_run.info.run_id,
                                             environment=config.environment, config_hash=tags[tracked_run.TAG_HASH])
            with tracked_run.TrackedRun(store, experiment_id, f"eval-{name}-{cell}{suffix}", tags) as run:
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
            "stage": stage, "profile": profile, "training_run_id": training_run.info.run_id,
            "seconds": round(sum(cell.pop("seconds") for cell in summary.values()), 1),
            "run_name": name, "git_commit": tracked_run.git_commit(),
            "config_hashes": {evaluation_cell(config): config_hash(config) for config in configs},
            "environments": summary,
        }
        receipt.update(receipt_fields)
        path = receipt_name(name)
        if snapshot != "final":
            path = receipts.snapshot_job(path, snapshot)
            receipt["snapshot"] = snapshot
        if picked is not None:
            receipt["snapshot_update"] = picked
        target = receipts.receipt_path(results_dir, profile, stage, path)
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


def import_chainerrl_job(folder: Path, config: RunConfig, results_dir: Path, command: str | None = None) -> dict:
    """Import a ChainerRL PPO checkpoint (study/chainerrl.py) as a FINISHED nominal training run of
    `config` (its network; docs/method.md says what is known of how it was trained); return (and
    write) its receipt. Its params name the source folder, the files' sha256 and the update count."""
    from study import chainerrl
    from study.agent import ActorCritic

    checkpoint = chainerrl.read_checkpoint(folder)  # refuses a folder that does not fit, before the store
    agent = ActorCritic.from_config(config)
    agent.load_state_dict(chainerrl.agent_state(checkpoint))
    optimizer = chainerrl.optimizer_state(checkpoint) if checkpoint.optimizer is not None else None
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
    receipt: receipts.TrainReceipt = {
        "run_id": run.run_id, "run_name": config.run_name, "stage": "train", "profile": config.profile,
        "agent": config.agent, "seed": config.seed, "git_commit": tracked_run.git_commit(),
        "config_hash": config_hash(config), "source": "chainerrl", "sha256": checkpoint.sha256,
        "updates": checkpoint.updates, "seconds": 0.0,
    }
    write_json_atomic(receipts.receipt_path(results_dir, config.profile, "train", config.run_name), receipt)
    print(f"{config.run_name}: imported {checkpoint.folder} ({checkpoint.updates} updates; "
          f"{'the authors released agent' if source['source.is_the_released_agent'] == 'True' else 'not the released files'}), "
          f"run {run.run_id}", flush=True)
    return receipt
