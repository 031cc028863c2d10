"""The ablation: which difference between this study's agent and the authors' decides the verdict.

Each arm is a recipe (study.config.RECIPES) plus flags, trained for some agent kinds and seeds
and evaluated in the same environments, all in the `ablation` profile's own MLflow experiment.
The arms are listed in the order make runs them: what decides the study first (recipe `ours`,
the agent this study started with, beside the authors' bounded head, nominal and robust-l1, 3 seeds), the rest after.

This module is the one list of arms. It uses only the standard library, so that make can turn it
into rules before the virtual environment exists: study/plan.py's `ablation_jobs` lists its jobs,
and `python3 -m study.plan experiment ablation RESULTS SIZE` prints their rules.
"""

from __future__ import annotations

from dataclasses import dataclass

from study.config import MAS_AND_NOISE_ENVIRONMENTS, PROFILES, agent_name, job_eval_episodes
from study.receipts import receipt

EPISODES = PROFILES["ablation"].train_episodes
"""Training episodes of the deciding arms (the paper's l1 agents converge by about 4,500)."""
SHORT_EPISODES = 5_000
"""Training episodes of the secondary arms."""
SEEDS = PROFILES["ablation"].seeds
RAN_WITH = ("--attack.tolerance", "0.1")
"""The attack loop the ablation ran with: it ran before its decision made the released code's
always-25 loop the default, so its jobs pin the early stop (training, except the arm that tests the
loop, and evaluation): the committed runs are reproduced by these commands, not by today's defaults."""
ENVIRONMENTS = MAS_AND_NOISE_ENVIRONMENTS
"""Where every ablation agent is evaluated: unattacked, under MAS, and under noise of the same size."""


@dataclass(frozen=True)
class Arm:
    """One variant of the ablation."""

    name: str
    """the run-name prefix and the `study.variant` of its runs"""
    question: str
    """what the arm asks, in a line"""
    flags: tuple[str, ...]
    """flags of every training job (a recipe and overrides)"""
    kinds: tuple[str, ...]
    seeds: tuple[int, ...] = SEEDS
    episodes: int = EPISODES
    init_from: str | None = None
    """arm whose nominal agent (same seed) robust training starts from; None: a fresh policy"""
    deciding: bool = False
    """one of the arms that decide the study: their jobs run first, seed by seed"""
    reference: str | None = None
    """arm whose nominal agents the robust ones are compared with; None: the arm's own"""

    @property
    def nominal_arm(self) -> str:
        return self.reference or self.name


ARMS = (
    Arm("default", "the study's first agent (recipe ours): shared trunk, unbounded mean, our PPO settings",
        ("--recipe", "ours", *RAN_WITH), ("nominal", "robust-l1"), deciding=True),
    Arm("authors-head", "the authors' bounded tanh mean and softplus variance, nothing else",
        ("--recipe", "authors-head", *RAN_WITH), ("nominal", "robust-l1"), deciding=True),
    Arm("authors-head-finetune", "(authors-head) with robust training started from its nominal agent",
        ("--recipe", "authors-head", *RAN_WITH), ("robust-l1",), episodes=SHORT_EPISODES, init_from="authors-head",
        reference="authors-head"),
    Arm("authors-head-noise", "(authors-head) trained under random noise of the full budget instead of MAS",
        ("--recipe", "authors-head", *RAN_WITH, "--adversary", "random-full"), ("robust-l1",), seeds=(0, 1),
        episodes=SHORT_EPISODES, reference="authors-head"),
    Arm("authors", "the authors' whole agent: separate 3x128 networks, their PPO settings, time limit terminal",
        ("--recipe", "authors", *RAN_WITH), ("nominal", "robust-l1"), episodes=SHORT_EPISODES),
    Arm("authors-head-l2", "(authors-head) trained under the l2 attack",
        ("--recipe", "authors-head", *RAN_WITH), ("robust-l2",), seeds=(0, 1), episodes=SHORT_EPISODES,
        reference="authors-head"),
    Arm("authors-head-always25", "(authors-head) with the released code's always-25-iterations attack loop",
        ("--recipe", "authors-head", "--attack.tolerance=-inf"), ("robust-l1",),
        episodes=SHORT_EPISODES, reference="authors-head"),
)
"""The arms, in the order make runs them after the deciding ones. What was cut, and why: the
secondary arms train 5,000 episodes (the deciding ones 10,000; the paper 15,000, its l1 curves
plateau by 4,500) on 2 or 3 seeds, so that the ablation fits in a few sittings on 2 cores. The
authors' whole recipe is the slowest per step (320 Adam steps per 2,048 samples) but its first
seed reversed the authors-head arm's verdict, so it runs on 3 seeds like the deciding arms; so
does the always-25 loop, whose first seed moved the robust agent's cells beyond their CIs."""


def arm(name: str) -> Arm:
    for candidate in ARMS:
        if candidate.name == name:
            return candidate
    raise KeyError(f"no ablation arm {name!r}; known: {', '.join(a.name for a in ARMS)}")


def runs(selected: tuple[Arm, ...] = ARMS) -> list[tuple[Arm, str, int]]:
    """(arm, kind, seed) of every training job: the deciding arms first, seed by seed, then the others."""
    jobs = [(a, kind, seed) for a in selected for seed in a.seeds for kind in a.kinds]
    order = {a.name: i for i, a in enumerate(selected)}
    return sorted(jobs, key=lambda job: (not job[0].deciding, job[2] if job[0].deciding else 0,
                                         order[job[0].name], job[2], job[0].kinds.index(job[1])))


SIZES = ("full", "smoke")
"""`full`: the arms as listed; `smoke`: test size (40 episodes, seed 0, 4 test episodes) of SMOKE_ARMS."""
SMOKE_ARMS = ("default", "authors-head", "authors-head-finetune", "authors-head-noise", "authors")
"""the arms a smoke ablation runs: every recipe, the fine-tuning dependency and the training adversary;
the other arms differ from these by flags only"""


def jobs(size: str = "full") -> list[tuple[Arm, str, int]]:
    """The training jobs of one size of the ablation, in the order make runs them."""
    if size not in SIZES:
        raise ValueError(f"unknown ablation size {size!r}; known: {', '.join(SIZES)}")
    return [(a, kind, seed) for a, kind, seed in runs()
            if size == "full" or (seed == a.seeds[0] and a.name in SMOKE_ARMS)]


@dataclass(frozen=True)
class JobSpec:
    """One (arm, kind, seed) of the ablation: its training and evaluation commands and receipts."""

    name: str
    """arm/kind-seedN"""
    kind: str
    episodes: int
    train_receipt: str
    eval_receipt: str
    source: str
    """training receipt of the nominal run robust training starts from ('' for a fresh policy)"""
    train_argv: tuple[str, ...]
    """`python -m study` arguments of the training job, without --results-dir"""
    eval_argv: tuple[str, ...]


def job_specs(results: str = "results", size: str = "full") -> list[JobSpec]:
    """The ablation's jobs, in the order make runs them (study.plan's ablation_jobs: make's rules and the Ray executor)."""
    if size not in SIZES:
        raise SystemExit(f"unknown ablation size {size!r}; known: {', '.join(SIZES)}")
    smoke = size == "smoke"
    specs = []
    for a, kind, seed in jobs(size):
        name = agent_name(kind, seed, a.name)
        train = receipt(results, "ablation", "train", name)
        episodes = 40 if smoke else a.episodes
        train_argv = ["train", "--agent", kind, "--seed", str(seed), "--profile", "ablation", *a.flags,
                      "--episodes", str(episodes), "--variant", a.name]
        source = ""
        if a.init_from is not None and kind != "nominal":
            source = receipt(results, "ablation", "train", agent_name("nominal", seed, a.init_from))
            train_argv += ["--init-from-receipt", source]
        eval_argv = ("evaluate", "--profile", "ablation", "--train-receipt", train, "--environments", *ENVIRONMENTS,
                     "--episodes", str(job_eval_episodes("ablation", size)), *RAN_WITH)
        specs.append(JobSpec(name, kind, episodes, train, receipt(results, "ablation", "evaluate", name), source,
                             tuple(train_argv), eval_argv))
    return specs
