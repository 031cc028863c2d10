"""The study's command line: `python -m study <command> [flags]` (`--help` lists the commands).

Every config field becomes a flag whose help is the field's docstring (`--ppo.gamma 0.99`).
Bad input prints one line naming the value and exits with status 2 before the store is touched.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from study.config import (ADVERSARY_RECIPE, AGENT_KINDS, EVAL_ENVIRONMENTS, AdversaryConfig, KNOWN_ENVIRONMENTS, PROFILES, PUSH_ENVIRONMENTS, SELECT_ENV_SEED,
                          ConfigError, EvalConfig, RunConfig,
                          build_config, field_docs, get_profile, with_recipe)
from study.oneline import OneLineParser
from study.receipts import BUDGET_STAGES, ReceiptError, read_receipt
from study.status import PARTS
from study.tracked_run import command_line
from study.tracking import DEFAULT_RESULTS, StoreError

SIZE_FIELDS = {"episodes", "env_steps"}  # set by the profile unless given
FLAG_CHOICES = {"profile": tuple(PROFILES)}
"""config flags whose help lists their choices from the definitions (study.config.PROFILES)"""


def _flag_type(annotation: str):
    if annotation == "int":
        return {"type": int}
    if annotation == "float":
        return {"type": float}
    if annotation == "bool":
        return {"action": argparse.BooleanOptionalAction}
    if annotation.startswith("tuple[int"):
        return {"type": int, "nargs": "+"}
    if annotation.startswith("tuple[str"):
        return {"type": str, "nargs": "+"}
    return {"type": str}


def add_config_flags(parser: argparse.ArgumentParser, cls, prefix: str = "", skip: tuple[str, ...] = ()) -> None:
    """One flag per (nested) field, default None so that only what the user gives overrides."""
    docs = field_docs(cls)
    group = parser.add_argument_group(prefix.rstrip(".") or cls.__name__) if prefix else parser
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        if isinstance(f.type, str) and f.type in ("EnvConfig", "PPOConfig", "AttackConfig"):
            add_config_flags(parser, f.default_factory, f"{prefix}{f.name}.")
            continue
        name = f"{prefix}{f.name}"
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        help_text = docs.get(f.name, "")
        if name in FLAG_CHOICES:  # choices that grow with the study, listed from where they are defined
            help_text += f": one of {', '.join(FLAG_CHOICES[name])}"
        if name not in SIZE_FIELDS:
            help_text += f" (default: {default})"
        group.add_argument(f"--{name.replace('_', '-')}", dest=name, default=None, help=help_text,
                           **_flag_type(f.type))


def with_checkpoint_settings(values: dict) -> dict:
    """The flags of an import, on top of what a ChainerRL checkpoint fixes of its agent (study.released.
    CHAINERRL: recipe authors, the normaliser's eps and update order, Adam's eps, rewards unscaled);
    ConfigError naming a flag that contradicts them."""
    from study.released import CHAINERRL

    parsed = vars(make_parser().parse_args(["import-chainerrl", "--from", ".", *CHAINERRL]))
    fixed = {key: value for key, value in parsed.items() if value is not None and key in values
             and key not in ("command", "source", "results_dir", "no_progress", "allow_dirty")}
    clashes = [f"--{key.replace('_', '-')} {values[key]} (the checkpoint's: {value})" for key, value in fixed.items()
               if values.get(key) is not None and values[key] != value]
    if clashes:
        raise ConfigError("a ChainerRL checkpoint fixes these settings; leave out " + ", ".join(clashes))
    return {**values, **fixed}


def require_clean_tree(profile, allow_dirty: bool) -> None:
    """A job of a committed profile starts only from a commit (its runs' code must be checkable out)."""
    if profile.committed and not allow_dirty:
        from study.tracked_run import git_commit

        commit = git_commit()
        if commit.endswith("-dirty"):
            raise ConfigError(f"the tree has uncommitted changes ({commit}): a run of profile {profile.name!r} is "
                              "committed and must come from a commit; commit them, or pass --allow-dirty")



def make_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="python -m study", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    def common(sub, job: bool = False):
        sub.add_argument("--results-dir", type=Path, default=DEFAULT_RESULTS,
                         help="folder of the SQLite store, receipts and logs (default: results)")
        sub.add_argument("--no-progress", action="store_true", help="no progress bar")
        if job:
            sub.add_argument("--allow-dirty", action="store_true",
                             help="run a job of a committed profile (paper, ablation, released) from a tree with "
                                  "uncommitted changes; its commit tag then ends in -dirty")

    init = commands.add_parser("init-store", help="create the store and the profile's experiment once")
    init.add_argument("--profile", default="paper", help=f"one of {', '.join(PROFILES)}")
    common(init)

    train = commands.add_parser("train", help="train one agent and log it to MLflow")
    add_config_flags(train, RunConfig)
    train.add_argument("--init-from-receipt", type=Path,
                       help="start from the nominal run this training receipt names (sets --init-from)")
    common(train, job=True)

    adversary = commands.add_parser("train-adversary", help="train a learned bounded adversary against one trained "
                                    "agent and evaluate the agent under it (docs/method.md, section 13)")
    add_config_flags(adversary, AdversaryConfig)
    adversary.add_argument("--victim-receipt", type=Path, help="attack the training run this receipt names (sets --victim-run-id)")
    adversary.add_argument("--selection-episodes", type=int, default=20, metavar="N",
                           help="selection episodes of the evaluation under the adversary (default: 20; the test "
                           "episodes are the profile's)")
    common(adversary, job=True)

    evaluate = commands.add_parser("evaluate", help="evaluate finished training runs in every environment")
    evaluate.add_argument("--profile", default="paper", help=f"one of {', '.join(PROFILES)}")
    evaluate.add_argument("--agent", choices=AGENT_KINDS, help="only this agent kind")
    evaluate.add_argument("--seed", type=int, help="only this seed")
    evaluate.add_argument("--train-receipt", type=Path, help="only the training run named by this receipt")
    evaluate.add_argument("--run-id", help="only this training run")
    evaluate.add_argument("--environments", nargs="+", choices=KNOWN_ENVIRONMENTS, default=list(EVAL_ENVIRONMENTS),
                          metavar="ENV", help=f"environments to evaluate in: {', '.join(EVAL_ENVIRONMENTS)} (the "
                          f"default: all seven), the fixed pushes {PUSH_ENVIRONMENTS[0]} ... {PUSH_ENVIRONMENTS[-1]} "
                          "(study.config.PUSH_ENVIRONMENTS), the learned adversaries learnedK-lp or LAS las-hH-bB-lp, "
                          "las-hH-matched-lp (study.config.LAS_ENVIRONMENTS)")
    evaluate.add_argument("--policy-seeds", type=int, nargs="+",
                          help="evaluate once per action-sampling seed (runs <environment>-p<seed>); default: --policy-seed")
    evaluate.add_argument("--stage", choices=("evaluate", *BUDGET_STAGES), default="evaluate",
                          help="evaluate: the study's evaluation; sweep: a cell of the budget sweep (make sweep); "
                          "pushes: a cell of the fixed pushes (make pushes); las: a cell of LAS (make las); the last "
                          "three have a receipt per budget")
    evaluate.add_argument("--sweep", dest="stage", action="store_const", const="sweep", help="--stage sweep")
    evaluate.add_argument("--selection-episodes", type=int, default=0, metavar="N",
                          help="also evaluate every environment on N selection episodes (environment seeds "
                          f"{SELECT_ENV_SEED:,} + i, which the test episodes never use): cells <environment>-s{SELECT_ENV_SEED}")
    add_config_flags(evaluate, EvalConfig, skip=("environment",))
    common(evaluate, job=True)

    chainer = commands.add_parser("import-chainerrl",
                                  help="import a ChainerRL PPO checkpoint (the authors' released agent) as a nominal training run")
    chainer.add_argument("--from", dest="source", type=Path, required=True,
                         help="folder of model.npz, obs_normalizer.npz and optionally optimizer.npz")
    add_config_flags(chainer, RunConfig)
    common(chainer, job=True)

    restore = commands.add_parser("restore-weights",
                                  help="put the withheld weights of imported ChainerRL agents back into this store, from their files")
    restore.add_argument("--from", dest="source", type=Path, required=True,
                         help="folder of the checkpoint the agents were imported from (model.npz, obs_normalizer.npz, ...)")
    restore.add_argument("--profile", default="released", help=f"one of {', '.join(PROFILES)} (default: released)")
    common(restore)

    export = commands.add_parser("export", help="write the profile's finished runs to <results>/<profile>/exported-runs/")
    export.add_argument("--profile", default="paper", help=f"one of {', '.join(PROFILES)}")
    common(export)
    imports = commands.add_parser("import", help="import exported runs into the current store")
    imports.add_argument("--profile", default="paper", help=f"one of {', '.join(PROFILES)}")
    imports.add_argument("--from", dest="source", type=Path,
                         help="folder of exported runs (default: <results>/<profile>/exported-runs)")
    imports.add_argument("--full-history", action="store_true",
                         help="every exported metric point (default: the training curves sampled, evaluations' summaries)")
    common(imports)

    status = commands.add_parser("status", help="jobs done, running and missing, time spent and left")
    status.add_argument("--profile", default="paper", help=f"one of {', '.join(PROFILES)}")
    status.add_argument("--line", action="store_true", help="one line: jobs done and the time left")
    status.add_argument("--of-stage", metavar="STAGE",
                        help="the part a job of this stage belongs to (its progress line after a job: make's); overrides --part")
    status.add_argument("--part", default="study",
                        help=f"which jobs: of a study profile one of {', '.join(PARTS)} (the study itself by default); of "
                             "an experiment one of the parts its status lists (the faithful experiment's arm, pushes, ...)")
    common(status)

    bench = commands.add_parser("bench", help="environment and training throughput, to results/bench.json")
    bench.add_argument("--steps", type=int, default=60_000, help="environment steps per measurement")
    bench.add_argument("--rounds", type=int, default=5, help="interleaved rounds of every measurement")
    bench.add_argument("--probe", action="store_true",
                       help="print the machine's speed per core (CPU microseconds of a 64 x 128 x 128 product and a "
                            "tanh) and measure nothing else: a second, beside running jobs")
    common(bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    command = command_line(argv)
    values = {key: value for key, value in vars(args).items()
              if key not in ("command", "results_dir", "no_progress", "init_from_receipt", "source", "allow_dirty",
                             "victim_receipt")}
    try:
        if args.command == "init-store":
            from study.tracking import ensure_experiment

            experiment_id = ensure_experiment(get_profile(args.profile).name, args.results_dir)
            print(f"store ready: experiment {experiment_id} for profile {args.profile}")
            return 0
        # The config is checked before the job's modules (torch, MLflow: seconds) are imported,
        # so a bad flag fails at once.
        if args.command == "train":
            profile = get_profile(values.get("profile") or "paper")
            fixed = {"episodes": profile.train_episodes}
            if args.init_from_receipt is not None:
                values["init_from"] = read_receipt(args.init_from_receipt)["run_id"]
            config = build_config(RunConfig, with_recipe(values), fixed)
            require_clean_tree(profile, args.allow_dirty)
            from study.jobs import train_job

            train_job(config, args.results_dir, progress=not args.no_progress, command=command)
            return 0
        if args.command == "train-adversary":
            profile = get_profile(values.get("profile") or "paper")
            if args.victim_receipt is not None:
                values["victim_run_id"] = read_receipt(args.victim_receipt)["run_id"]
            selection_episodes = values.pop("selection_episodes")
            if selection_episodes <= 0:
                raise ConfigError(f"--selection-episodes must be positive, got {selection_episodes}")
            config = build_config(AdversaryConfig, {**ADVERSARY_RECIPE, **values}, {"env_steps": profile.adversary_steps})
            if not config.victim_run_id:
                raise ConfigError("name the victim: --victim-run-id or --victim-receipt")
            require_clean_tree(profile, args.allow_dirty)
            from study.adversary_job import adversary_job

            adversary_job(config, args.results_dir, eval_episodes=profile.eval_episodes,
                          selection_episodes=selection_episodes, progress=not args.no_progress, command=command)
            return 0
        if args.command == "evaluate":
            profile = get_profile(args.profile)
            if args.seed is not None and args.seed < 0:
                raise ConfigError(f"seed must be non-negative, got {args.seed}")
            run_id = args.run_id
            if args.train_receipt is not None:
                run_id = read_receipt(args.train_receipt)["run_id"]
            eval_values = {k: v for k, v in values.items()
                           if k not in ("profile", "agent", "seed", "environments", "train_receipt", "run_id", "stage",
                                        "policy_seeds", "selection_episodes")}
            single_policy_seed = eval_values.pop("policy_seed")
            policy_seeds = args.policy_seeds or [single_policy_seed]
            configs = [build_config(EvalConfig, {**eval_values, "policy_seed": policy_seed},
                                    {"environment": env, "episodes": profile.eval_episodes})
                       for env in args.environments for policy_seed in policy_seeds]
            if args.selection_episodes < 0:
                raise ConfigError(f"--selection-episodes must be non-negative, got {args.selection_episodes}")
            if args.selection_episodes:
                configs += [dataclasses.replace(config, env_seed=SELECT_ENV_SEED, episodes=args.selection_episodes)
                            for config in configs]
            require_clean_tree(profile, args.allow_dirty)
            from study.jobs import EvaluationJob, run_evaluation

            job = EvaluationJob(profile.name, tuple(configs), args.stage, agent=args.agent, seed=args.seed, run_id=run_id)
            run_evaluation(job, args.results_dir, progress=not args.no_progress, command=command)
            return 0
        if args.command == "import-chainerrl":
            profile = get_profile(values.get("profile") or "paper")
            values = with_checkpoint_settings(values)
            config = build_config(RunConfig, with_recipe(values), {"episodes": profile.train_episodes})
            from study.chainerrl import CheckpointError, check_network
            from study.jobs import import_chainerrl_job

            try:
                check_network(config)
                require_clean_tree(profile, args.allow_dirty)
                import_chainerrl_job(args.source, config, args.results_dir, command=command)
            except CheckpointError as error:
                raise ConfigError(str(error)) from error
            return 0
        if args.command == "restore-weights":
            from study.chainerrl import CheckpointError
            from study.jobs import restore_withheld_weights

            try:
                restored = restore_withheld_weights(args.source, get_profile(args.profile).name, args.results_dir)
            except CheckpointError as error:
                raise ConfigError(str(error)) from error
            print(f"{len(restored)} run(s) restored" if restored else "nothing to restore: every matching agent has its weights")
            return 0
        if args.command == "export":
            from study.transfer import export_dir, export_runs

            written = export_runs(get_profile(args.profile).name, args.results_dir)
            print(f"exported {len(written)} new runs to {export_dir(args.results_dir, args.profile)}")
            return 0
        if args.command == "import":
            from study.transfer import export_dir, import_runs

            source = args.source or export_dir(args.results_dir, args.profile)
            mapping = import_runs(get_profile(args.profile).name, source, args.results_dir, args.full_history)
            print(f"{len(mapping)} runs of {source} are in the store (experiment of profile {args.profile})")
            return 0
        if args.command == "status":
            from study.status import parts_of, report

            if args.profile != "ablation":
                get_profile(args.profile)
            part = args.part if args.of_stage is None else (
                args.of_stage if args.of_stage in parts_of(args.profile, args.results_dir) else "study")
            print(report(args.profile, args.results_dir, one_line=args.line, part=part))
            return 0
        if args.command == "bench":
            from study.bench import machine_probe, run_bench

            if args.probe:
                print(json.dumps(machine_probe()))
                return 0
            run_bench(args.steps, args.results_dir, args.rounds)
            return 0
    except (ConfigError, StoreError, ReceiptError) as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    return 2
