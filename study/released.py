"""The authors' released agent in the study: its import, the calibration of their recipe against
it, and the robust agents made as their code would make them; profile `released`, its own
MLflow experiment (docs/method.md, "The authors' released agent").

This module is the experiment's arms and what their jobs run; study/plan.py's `released_jobs` is
its job list, whose make rules `python3 -m study.plan experiment released <results> <size>` prints.
Like study/ablation.py it uses only the standard library, so that make can do so before the virtual
environment exists.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from study.config import MAS_AND_NOISE_ENVIRONMENTS, agent_name, get_profile, job_eval_episodes
from study.receipts import best_snapshot, receipt

PROFILE = "released"
RELEASED = "released"
"""the run-name prefix (variant) of the imported agent: released/nominal-seed0"""
RELEASED_JOB = f"{RELEASED}/nominal-seed0"
"""the imported agent's job name (its receipts' and logs' name)"""

CHAINERRL = ("--recipe", "authors", "--ppo.obs-norm-epsilon", "0.01", "--ppo.normalizer-update",
             "rollout-before-epochs", "--ppo.adam-epsilon", "1e-05", "--ppo.reward-scale", "1")
"""What the released files and ChainerRL's source fix beyond `--recipe authors`: the normaliser's
eps 1e-2 and its update after the batch's log-probabilities, Adam's eps 1e-5, rewards unscaled
(the released critic predicts raw returns)."""
ONE_ENV = ("--env.num-envs", "1", "--ppo.rollout-steps", "2048")
"""one environment x 2,048 steps per update, as the authors' scripts run it"""
RELEASED_UPDATES = 294
"""PPO updates behind the released agent (602,112 normaliser samples / 2,048)"""

SETTINGS = {
    "advantages": {"std": ("--ppo.advantage-normalization", "batch"), "raw": ("--ppo.advantage-normalization", "none")},
    "entropy": {"ent0": ("--ppo.entropy-coef", "0"), "ent0275": ("--ppo.entropy-coef", "0.0275")},
    "lr": {"lr3e-4": ("--ppo.learning-rate", "3e-4"), "lr1e-4": ("--ppo.learning-rate", "1e-4")},
    "layout": {"1x2048": ONE_ENV, "16x128": ("--env.num-envs", "16", "--ppo.rollout-steps", "128")},
}
"""The settings the evidence leaves open, each with its flags: advantages standardised over the
batch or raw, entropy coefficient 0 (the authors' inference script) or 0.0275 (their training
script), lr 3e-4 or 1e-4 (the same two), 1 x 2,048 or 16 x 128 samples per update."""

CALIBRATION_SEEDS = (0, 1)
"""seeds of the screen: every combination of SETTINGS on 16 environments x 128 steps (the same
samples per update; its recorded runs, two sharing 2 cores, stepped at 822 to 2,153 steps/s against
about 1,300 for 1 x 2,048: faster on the whole, not by a fixed factor); the chosen one
then runs on FITTED_SEEDS, and on one environment x 2,048 steps (the authors' scripts) on
ONE_ENV_SEEDS, to check that the layout does not change the fit"""
ONE_ENV_SEEDS = (0, 1)
FITTED: str | None = "raw-ent0-lr3e-4-16x128"
"""the calibration's choice, the recipe of the arms below: of the screen's eight settings it is
nearest the released agent of the 16 x 128 screen (its gap, 0.22 on 3 seeds, and every other
setting's: results/released/released.md, "Their recipe, calibrated"): advantages not standardised,
no entropy bonus, lr 3e-4"""
FITTED_SEEDS = (0, 1, 2)
"""seeds of the chosen setting's nominal agents: as many as each robust arm has (they are the `fitted`
arm's controls); 7 where compute allows"""

ENVIRONMENTS = MAS_AND_NOISE_ENVIRONMENTS
"""where the arms' agents are evaluated (the ablation's set: unattacked, MAS, noise of the same size)"""
CALIBRATION_ENVIRONMENTS = ("nominal", "mas-l1")
"""where the calibration's agents are evaluated (the chosen setting's in ENVIRONMENTS: they are the
`fitted` arm's controls)"""
RELEASED_POLICY_SEEDS = tuple(range(7))
"""the released agent is one agent: its evaluation repeats the paired episodes with 7 action-sampling seeds"""
SELECT_EVERY = 10
"""updates between two selection scores of the arms' agents (study/selection.py)"""
FINETUNE_UPDATES = 294
"""fine-tuning from the released agent: as many updates again as it had"""
FINETUNE_SEEDS = (0, 1, 2)
PAPER_LENGTH = "fitted-paper-length"
"""the arm trained for the paper's 15,000 episodes: hours per job (`make authors-paper-length`)"""
PAPER_LENGTH_EPISODES = get_profile(PROFILE).train_episodes
"""the paper's training length, the released profile's (15,000 episodes)"""
PAPER_LENGTH_SELECT_EVERY = 50


def combination_flags(name: str) -> tuple[str, ...]:
    """'raw-ent0-lr3e-4-1x2048' -> the flags of those settings."""
    parts = name.split("-")
    labels = [parts[0], parts[1], f"{parts[2]}-{parts[3]}", parts[4]]
    flags: list[str] = []
    for (setting, choices), label in zip(SETTINGS.items(), labels):
        if label not in choices:
            raise ValueError(f"{name}: {setting} has no choice {label!r}; known: {', '.join(choices)}")
        flags += choices[label]
    return tuple(flags)


def combinations(fitted: str | None = FITTED) -> list[str]:
    """The screen's combinations (layout 16x128), then the chosen one on 1x2048."""
    open_settings = [list(choices) for choices in SETTINGS.values()]
    open_settings[-1] = ["16x128"]
    screen = ["-".join(labels) for labels in itertools.product(*open_settings)]
    return screen + ([fitted.replace("-16x128", "-1x2048")] if fitted else [])


@dataclass(frozen=True)
class Arm:
    """One group of training jobs of the experiment."""

    name: str
    """run-name prefix and `study.variant` of its runs"""
    question: str
    part: str
    """the part of the experiment it is in, which `make authors-<part>` runs: calibration, robust, paper-length"""
    flags: tuple[str, ...]
    kinds: tuple[str, ...]
    seeds: tuple[int, ...]
    environments: tuple[str, ...] = ENVIRONMENTS
    from_released: bool = False
    """start from the imported released agent (its weights, normaliser and Adam state)"""
    select: bool = False
    """score snapshots during training and evaluate the best one too"""


def _calibration_seeds(name: str, fitted: str | None) -> tuple[int, ...]:
    if name == fitted:
        return FITTED_SEEDS
    return ONE_ENV_SEEDS if name.endswith("-1x2048") else CALIBRATION_SEEDS


def arms(fitted_setting: str | None = FITTED) -> list[Arm]:
    """The calibration's arms, then (once a setting is chosen) the robust arms with it."""
    out = [Arm(f"cal-{name}", f"calibration: {name}", "calibration",
               (*CHAINERRL, *combination_flags(name), "--max-updates", str(RELEASED_UPDATES)),
               ("nominal",), _calibration_seeds(name, fitted_setting),
               ENVIRONMENTS if name == fitted_setting else CALIBRATION_ENVIRONMENTS)
           for name in combinations(fitted_setting)]
    if fitted_setting is None:
        return out
    fitted = (*CHAINERRL, *combination_flags(fitted_setting))
    selecting = ("--select-every", str(SELECT_EVERY))
    out += [
        Arm("finetune", "the released agent trained on, under MAS (robust) or without attack (the control)", "robust",
            (*fitted, "--max-updates", str(FINETUNE_UPDATES), *selecting), ("nominal", "robust-l1", "robust-l2"),
            FINETUNE_SEEDS, from_released=True, select=True),
        Arm("fitted", "the fitted recipe from scratch for the released agent's length", "robust",
            (*fitted, "--max-updates", str(RELEASED_UPDATES), *selecting), ("robust-l1", "robust-l2"),
            FINETUNE_SEEDS, select=True),
        Arm(PAPER_LENGTH, "the fitted recipe from scratch for the paper's 15,000 episodes (Algorithm 1 as written)",
            "paper-length",
            (*fitted, "--episodes", str(PAPER_LENGTH_EPISODES), "--select-every", str(PAPER_LENGTH_SELECT_EVERY)),
            ("nominal", "robust-l1", "robust-l2"), FINETUNE_SEEDS, select=True),
    ]
    return out


@dataclass(frozen=True)
class JobSpec:
    name: str
    """arm/kind-seedN"""
    kind: str
    part: str
    """its arm's part"""
    train_receipt: str
    eval_receipts: tuple[str, ...]
    """final snapshot's; with selection, the best's after it"""
    source: str
    train_argv: tuple[str, ...]
    eval_argvs: tuple[tuple[str, ...], ...]
    eval_labels: tuple[str, ...]
    """how each evaluation's log is named (`logs/<name>.<label>.log`): 'evaluate', 'evaluate-best'"""


SIZES = ("full", "smoke")


def released_receipt(results: str) -> str:
    return receipt(results, PROFILE, "train", RELEASED_JOB)


def released_eval_receipt(results: str) -> str:
    return receipt(results, PROFILE, "evaluate", RELEASED_JOB)


def released_eval_argv(results: str, size: str = "full") -> tuple[str, ...]:
    """`python -m study` arguments that evaluate the imported agent: one agent, so once per policy seed."""
    return ("evaluate", "--profile", PROFILE, "--train-receipt", released_receipt(results), "--policy-seeds",
            *map(str, RELEASED_POLICY_SEEDS), "--episodes", str(job_eval_episodes(PROFILE, size)))


def import_argv() -> tuple[str, ...]:
    """`python -m study` arguments that import the released agent (without --from): its network
    and what its files fix of its training (CHAINERRL, ONE_ENV); the rest is recorded as unknown."""
    return ("import-chainerrl", "--agent", "nominal", "--seed", "0", "--profile", PROFILE, "--variant", RELEASED,
            *CHAINERRL, *ONE_ENV, "--max-updates", str(RELEASED_UPDATES))


def push_victims(results: str = "results", size: str = "full") -> list[tuple[str, str]]:
    """(agent, snapshot) of the released experiment under the fixed pushes (docs/method.md, section 13): the
    released agent, then the paper-length arm's agents at their final weights and at their best snapshots."""
    arm = [spec.name for spec in job_specs(results, size) if spec.part == "paper-length"]
    return [(RELEASED_JOB, "final"), *((name, snapshot) for snapshot in ("final", "best") for name in arm)]


def las_victims(results: str = "results", size: str = "full") -> list[tuple[str, str]]:
    """(agent, snapshot) of the released experiment under LAS (docs/method.md, section 14): the released
    agent, then the paper-length arm's agents at their best snapshots."""
    return [victim for victim in push_victims(results, size) if victim[0] == RELEASED_JOB or victim[1] == "best"]


def job_specs(results: str = "results", size: str = "full") -> list[JobSpec]:
    """The experiment's training jobs with their evaluations, calibration first."""
    if size not in SIZES:
        raise SystemExit(f"unknown size {size!r}; known: {', '.join(SIZES)}")
    smoke = size == "smoke"
    specs = []
    smoke_setting = FITTED or combinations()[0]  # a smoke run has every kind of arm, chosen or not
    for a in (arms(smoke_setting) if smoke else arms()):
        if smoke and a.name not in (f"cal-{smoke_setting}", "finetune", "fitted", PAPER_LENGTH):
            continue
        for seed in a.seeds[:1] if smoke else a.seeds:
            for kind in a.kinds:
                name = agent_name(kind, seed, a.name)
                train = receipt(results, PROFILE, "train", name)
                flags = list(a.flags)
                if smoke:  # one short update of 2,048 samples, a selection score after it
                    flags += ["--max-updates", "1"] + (["--select-every", "1", "--select-episodes", "2"] if a.select else [])
                argv = ("train", "--agent", kind, "--seed", str(seed), "--profile", PROFILE, *flags,
                        "--variant", a.name, *(("--init-from-receipt", released_receipt(results)) if a.from_released else ()))
                evals = [("evaluate", "--profile", PROFILE, "--train-receipt", train, "--environments", *a.environments,
                          "--episodes", str(job_eval_episodes(PROFILE, size)))]
                receipts = [receipt(results, PROFILE, "evaluate", name)]
                labels = ["evaluate"]
                if a.select:
                    evals.append((*evals[0], "--snapshot", "best"))
                    receipts.append(receipt(results, PROFILE, "evaluate", best_snapshot(name)))
                    labels.append("evaluate-best")
                specs.append(JobSpec(name, kind, a.part, train, tuple(receipts),
                                     released_receipt(results) if a.from_released else "", argv,
                                     tuple(evals), tuple(labels)))
    return specs
