"""The study's jobs as data: the command each runs, the receipt it writes, the job it waits for.

This list is the study's shape in one place: make's rules for the study and its parts (the sweep,
the pushes, the learned adversaries, LAS) are generated from it (`python3 -m study.plan RESULTS
PROFILE`, standard library only), and those of every experiment of EXPERIMENTS (the ablation, the
fast path, the faithful arm, the released agent: `python3 -m study.plan experiment NAME RESULTS
SIZE`); `make status` counts it, the analysis reads its receipts and the Ray executor
(study/cluster.py) runs it. A job's command is `python -m study <argv> --results-dir R`; `needs`
names the training receipt whose run the job reads, by `--train-receipt` or
`--init-from-receipt` in its argv.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path

from study import ablation, released
from study.config import (ADVERSARY_NORMS, AGENT_KINDS, ATTACK_NORMS, LAS_BOX_ENVIRONMENTS, LAS_BOXPLOT_BUDGETS,
                          LAS_HORIZONS, LAS_MATCHED,
                          MAS_AND_NOISE_ENVIRONMENTS, MAS_ENVIRONMENTS, PUSH_ENVIRONMENTS, Environment, agent_name,
                          get_profile, job_eval_episodes)
from study.receipts import adversary_cell, receipt, snapshot_job, sweep_cell

SWEEP_BUDGETS = ("0", "0.1", "0.25", "0.5", "0.75", "1", "1.5", "2")
"""the budget sweep's budgets, as its receipts and run names spell them (analysis.sweep.BUDGETS: as floats)"""
SWEEP_JOB_BUDGETS = tuple(b for b in SWEEP_BUDGETS if b not in ("0", "1"))
"""the budgets the sweep runs: at 0 (the nominal environment) and 1 (the study's budget) its points are
the study's evaluation cells, of the same configs"""
SWEEP_ENVIRONMENTS = MAS_AND_NOISE_ENVIRONMENTS[1:]
PUSH_BUDGETS = ("1", "0.5", "0.25", "0.1")
"""the fixed pushes' budgets (docs/method.md, section 13): the sweep's grid up to the study's budget,
the study's budget first"""
PUSH_SELECTION_EPISODES = 20
"""selection episodes (seeds SELECT_ENV_SEED + i) per push, on which an agent's worst push is chosen"""
LEARNED_CELLS = (("0.25", (0, 1, 2)), ("0.5", (0,)), ("0.1", (0,)))
"""the learned adversaries' budgets and the adversary seeds at each (docs/method.md, section 13): three at
the largest budget where the fixed pushes leave the agents landing, one at the budget where a lateral push
already fells them (does the adversary find as much?) and one at the smallest; about 11.5 job-hours"""
LEARNED_BUDGETS = tuple(budget for budget, _ in LEARNED_CELLS)
LAS_BUDGETS = ("1", *LAS_BOXPLOT_BUDGETS)
"""the LAS jobs' --attack.budget (docs/method.md, section 14): at the study's budget, LAS budget-matched to MAS
(whose cells are the study's evaluation); at the block budgets of the authors' boxplot, LAS beside MAS at the
same --budget value; the study's budget first"""
TARGETS = ("train", "evaluate", "ablation", "sweep", "pushes", "learned", "las")
"""what a plan can be of: the study's training jobs, the study (training and evaluation), the
ablation, the budget sweep (its jobs and the study's evaluations, which need the training receipts),
the fixed pushes (their jobs), the learned adversaries (theirs), LAS (its)"""


@dataclass(frozen=True)
class Job:
    """One training or evaluation job."""

    name: str
    """run name: kind-seedN; arm/kind-seedN in the ablation; kind-seedN/bB in the sweep"""
    kind: str
    stage: str
    """train, evaluate, sweep, pushes, learned or las"""
    profile: str
    receipt: Path
    log: Path
    argv: tuple[str, ...] = ()
    """`python -m study` arguments, without --results-dir"""
    needs: Path | None = None
    """the training receipt this job reads (it must exist before the job starts)"""
    episodes: int = 0
    """training episodes (0 for an evaluation): the longest jobs start first"""
    seed: int | None = None
    """the training seed of the agent the job trains or evaluates (None where a spec does not say)"""
    budget: str | None = None
    """the attack budget of a sweep, pushes, learned or las job, as its argv spells it"""
    adversary_seed: int | None = None
    """the adversary seed of a learned job"""
    part: str = ""
    """the part of an experiment the job belongs to, where its parts are make targets of their own (the
    released experiment's agent, calibration, robust and paper-length: `make authors-<part>`; the faithful
    arm's trainings with their evaluations, `arm`; an experiment's agents under the pushes, `pushes`, under LAS,
    `las`, and under learned adversaries, `learned`)"""


def study_jobs(profile: str, results_dir: Path, train_flags: str = "", eval_flags: str = "",
               stages: tuple[str, ...] = ("train", "evaluate")) -> list[Job]:
    """Training and evaluation of 3 kinds x the profile's seeds, as `make reproduce` runs them."""
    spec = get_profile(profile)
    root = Path(results_dir) / profile
    jobs = []
    for stage in stages:
        for kind in AGENT_KINDS:
            for seed in spec.seeds:
                name = agent_name(kind, seed)
                train_receipt = Path(receipt(str(results_dir), profile, "train", name))
                if stage == "train":
                    argv = ("train", "--agent", kind, "--seed", str(seed), "--profile", profile, *shlex.split(train_flags))
                    jobs.append(Job(name, kind, stage, profile, train_receipt, root / "logs" / f"train-{name}.log", argv,
                                    episodes=spec.train_episodes, seed=seed))
                else:
                    argv = ("evaluate", "--profile", profile, "--train-receipt", str(train_receipt), *shlex.split(eval_flags))
                    jobs.append(Job(name, kind, stage, profile, Path(receipt(str(results_dir), profile, "evaluate", name)),
                                    root / "logs" / f"evaluate-{name}.log", argv, needs=train_receipt, seed=seed))
    return jobs


def ablation_jobs(results_dir: Path, size: str = "full", train_flags: str = "", eval_flags: str = "") -> list[Job]:
    """Every arm's training and evaluation jobs (study.ablation), as `make ablation` runs them."""
    root = Path(results_dir) / "ablation"
    jobs = []
    for spec in ablation.job_specs(str(results_dir), size):
        log = lambda stage: root / "logs" / f"{spec.name}.{stage}.log"  # noqa: E731
        source = Path(spec.source) if spec.source else None
        jobs.append(Job(spec.name, spec.kind, "train", "ablation", Path(spec.train_receipt), log("train"),
                        (*spec.train_argv, *shlex.split(train_flags)), needs=source, episodes=spec.episodes))
        jobs.append(Job(spec.name, spec.kind, "evaluate", "ablation", Path(spec.eval_receipt), log("evaluate"),
                        (*spec.eval_argv, *shlex.split(eval_flags)), needs=Path(spec.train_receipt)))
    return jobs


AUTHORS_AGENT = "@AUTHORS_AGENT@"
"""placeholder in the released agent's import for the folder holding the authors' files, which make's
AUTHORS_AGENT names (their repository has no licence: the files are never ours to commit)"""


def released_jobs(results_dir: Path, size: str = "full") -> list[Job]:
    """The released agent's import and evaluation, then every arm's training and evaluations
    (study.released), as `make authors-<part>` runs them; a job's log is logs/<arm/kind-seedN>.<label>.log."""
    root = Path(results_dir) / released.PROFILE
    log = lambda name, label: root / "logs" / f"{name}.{label}.log"  # noqa: E731
    agent = released.RELEASED_JOB
    agent_receipt = Path(released.released_receipt(str(results_dir)))
    jobs = [Job(agent, "nominal", "train", released.PROFILE, agent_receipt, log(agent, "import"),
                (*released.import_argv(), "--from", AUTHORS_AGENT), part="agent"),
            Job(agent, "nominal", "evaluate", released.PROFILE, Path(released.released_eval_receipt(str(results_dir))),
                log(agent, "evaluate"), released.released_eval_argv(str(results_dir), size), needs=agent_receipt,
                part="agent")]
    for spec in released.job_specs(str(results_dir), size):
        jobs.append(Job(spec.name, spec.kind, "train", released.PROFILE, Path(spec.train_receipt), log(spec.name, "train"),
                        spec.train_argv, needs=Path(spec.source) if spec.source else None, part=spec.part))
        for eval_receipt, argv, label in zip(spec.eval_receipts, spec.eval_argvs, spec.eval_labels):
            jobs.append(Job(spec.name, spec.kind, "evaluate", released.PROFILE, Path(eval_receipt),
                            log(spec.name, label), argv, needs=Path(spec.train_receipt), part=spec.part))
    trains = {job.name: job for job in jobs if job.stage == "train"}
    victim = lambda names: [(trains[name], snapshot, ATTACK_NORMS) for name, snapshot in names]  # noqa: E731
    pushed = victim(released.push_victims(str(results_dir), size))
    return (jobs + snapshot_pushes_jobs(released.PROFILE, root, pushed, size)
            + snapshot_las_jobs(released.PROFILE, root, victim(released.las_victims(str(results_dir), size)), size=size)
            + snapshot_learned_jobs(released.PROFILE, root, pushed, size))


def sweep_jobs(profile: str, results_dir: Path, eval_flags: str = "") -> list[Job]:
    """Every trained agent of the profile at every budget the sweep runs (SWEEP_JOB_BUDGETS), as
    `make sweep` runs them; its other points are the study's evaluations (`plan("sweep")` has both)."""
    root = Path(results_dir) / profile
    jobs = []
    for train in study_jobs(profile, results_dir, stages=("train",)):
        for budget in SWEEP_JOB_BUDGETS:
            # EVAL_FLAGS first: the sweep's own budget and environments win over theirs
            argv = ("evaluate", "--profile", profile, "--train-receipt", str(train.receipt), "--sweep",
                    *shlex.split(eval_flags), "--attack.budget", budget, "--environments", *SWEEP_ENVIRONMENTS)
            name = sweep_cell(train.name, budget)
            jobs.append(Job(name, train.kind, "sweep", profile, Path(receipt(str(results_dir), profile, "sweep", name)),
                            root / "logs" / "sweep" / f"{train.name}-b{budget}.log", argv, needs=train.receipt,
                            seed=train.seed, budget=budget))
    return jobs


def pushes_jobs(profile: str, results_dir: Path, eval_flags: str = "") -> list[Job]:
    """Every trained agent of the profile under all 32 fixed pushes at every budget of PUSH_BUDGETS,
    on the test and the selection episodes (docs/method.md, section 13), as `make pushes` runs them."""
    root = Path(results_dir) / profile
    jobs = []
    for budget in PUSH_BUDGETS:  # budget by budget, so that whatever is finished holds whole budgets
        for train in study_jobs(profile, results_dir, stages=("train",)):
            argv = ("evaluate", "--profile", profile, "--train-receipt", str(train.receipt), "--stage", "pushes",
                    *shlex.split(eval_flags), "--attack.budget", budget, "--environments", *PUSH_ENVIRONMENTS,
                    "--selection-episodes", str(PUSH_SELECTION_EPISODES))
            name = sweep_cell(train.name, budget)
            jobs.append(Job(name, train.kind, "pushes", profile, Path(receipt(str(results_dir), profile, "pushes", name)),
                            root / "logs" / "pushes" / f"{train.name}-b{budget}.log", argv, needs=train.receipt,
                            seed=train.seed, budget=budget))
    return jobs


def learned_jobs(profile: str, results_dir: Path) -> list[Job]:
    """A learned adversary per trained agent of the profile, norm, and (budget, adversary seed) of
    LEARNED_CELLS, each trained for the profile's adversary steps and its victim evaluated under it on the
    test and the selection episodes (docs/method.md, section 13), as `make learned` runs them; budget by
    budget, and within one the adversary seeds in turn, so that whatever is finished holds whole cells."""
    root = Path(results_dir) / profile
    jobs = []
    for budget, seeds in LEARNED_CELLS:
        for seed in seeds:
            for train in study_jobs(profile, results_dir, stages=("train",)):
                for norm in ADVERSARY_NORMS:
                    argv = ("train-adversary", "--profile", profile, "--victim-receipt", str(train.receipt),
                            "--norm", norm, "--budget", budget, "--seed", str(seed),
                            "--selection-episodes", str(PUSH_SELECTION_EPISODES))
                    name = adversary_cell(train.name, budget, norm, seed)
                    jobs.append(Job(name, train.kind, "learned", profile, Path(receipt(str(results_dir), profile, "learned", name)),
                                    root / "logs" / "learned" / f"{name.replace('/', '-')}.log", argv, needs=train.receipt,
                                    seed=train.seed, budget=budget, adversary_seed=seed))
    return jobs


EDGE_FLAGS = ("--ball-map", "clip", "--warm-start", "worst-push")
"""the full-strength adversary (docs/method.md, section 16): the radial clip onto the closed ball, its mean
started at the victim's worst push"""
EDGE_SETTINGS = {"a": (), "b": ("--ppo.gamma", "0.99", "--ppo.gae-lambda", "0.95"),
                 "c": ("--ppo.gamma", "0.99", "--ppo.gae-lambda", "0.95", "--ppo.init-log-std", "-1"),
                 "d": ("--ppo.init-log-std", "-3")}
"""its PPO settings the pilot chooses from: (a) section 13's, (b) the shorter horizon section 13's pilot found
stronger, (c) (b) with a narrower initial search around the push; (d), added after (a) and (b) left their
starting push (docs/method.md, section 16): (a) with a search of std 0.05, a fifth of the pilot's budget"""
EDGE_PILOT_SEEDS = {"a": 7, "b": 8, "c": 9, "d": 6}
"""the pilot's adversary seed of each setting: seeds no result uses (a victim's adversaries of one seed,
budget and ball supersede each other in a store, so each setting has its own)"""
EDGE_PILOT_VICTIMS = ("nominal-seed0", "robust-l1-seed0", "robust-l2-seed0")
EDGE_PILOT_BUDGET = "0.25"
EDGE_SETTING: str | None = "a"
"""the setting the pilot chose (docs/method.md, section 16; results/partial/learned-edge-pilot/pilot.md: the lowest
mean selection return over its six pairs), None until its table was committed"""
EDGE_CELLS = (("0.25", (3, 4, 5)), ("0.5", (3, 4, 5)))
"""the full-strength adversaries' budgets and seeds (seeds 0-2 are section 13's adversaries, which stay)"""


def _adversary_job(profile: str, root: Path, train: Job, budget: str, norm: str, seed: int, flags: tuple[str, ...],
                   part: str = "") -> Job:
    argv = ("train-adversary", "--profile", profile, "--victim-receipt", str(train.receipt),
            "--norm", norm, "--budget", budget, "--seed", str(seed),
            "--selection-episodes", str(PUSH_SELECTION_EPISODES), *flags)
    name = adversary_cell(train.name, budget, norm, seed)
    return Job(name, train.kind, "learned", profile, Path(receipt(str(root.parent), profile, "learned", name)),
               root / "logs" / "learned" / f"{name.replace('/', '-')}.log", argv, needs=train.receipt,
               seed=train.seed, budget=budget, adversary_seed=seed, part=part)


def edge_jobs(profile: str, results_dir: Path) -> list[Job]:
    """The full-strength adversaries of docs/method.md, section 16, against the profile's trained agents: the
    pilot (part `edge-pilot`: each setting of EDGE_SETTINGS against EDGE_PILOT_VICTIMS, both norms, at
    EDGE_PILOT_BUDGET), then, once EDGE_SETTING names the pilot's choice, every agent at every (budget, seed) of
    EDGE_CELLS, both norms (part `edge`), budget by budget and seed by seed."""
    root = Path(results_dir) / profile
    trains = study_jobs(profile, results_dir, stages=("train",))
    jobs = [_adversary_job(profile, root, train, EDGE_PILOT_BUDGET, norm, EDGE_PILOT_SEEDS[setting],
                           (*EDGE_FLAGS, *flags), "edge-pilot")
            for setting, flags in EDGE_SETTINGS.items() for train in trains if train.name in EDGE_PILOT_VICTIMS
            for norm in ADVERSARY_NORMS]
    if EDGE_SETTING is not None:
        jobs += [_adversary_job(profile, root, train, budget, norm, seed, (*EDGE_FLAGS, *EDGE_SETTINGS[EDGE_SETTING]),
                                "edge")
                 for budget, seeds in EDGE_CELLS for seed in seeds for train in trains for norm in ADVERSARY_NORMS]
    return jobs


def las_environments(budget: str) -> tuple[str, ...]:
    """A LAS job's environments at `budget` (LAS_BUDGETS): at the study's budget the budget-matched LAS; at a
    boxplot budget MAS at that budget and LAS of that block budget, both norms, every horizon."""
    las = lambda block: tuple(Environment("las", norm, horizon=horizon, block=block).name  # noqa: E731
                              for norm in ATTACK_NORMS for horizon in LAS_HORIZONS)
    if budget == LAS_BUDGETS[0]:
        return las(LAS_MATCHED)
    return (*(Environment("mas", norm).name for norm in ATTACK_NORMS), *las(budget))


def las_jobs(profile: str, results_dir: Path, eval_flags: str = "") -> list[Job]:
    """Every trained agent of the profile under LAS at every budget of LAS_BUDGETS (las_environments), on
    the test episodes (docs/method.md, section 14), as `make las` runs them; budget by budget."""
    root = Path(results_dir) / profile
    jobs = []
    for budget in LAS_BUDGETS:
        for train in study_jobs(profile, results_dir, stages=("train",)):
            argv = ("evaluate", "--profile", profile, "--train-receipt", str(train.receipt), "--stage", "las",
                    *shlex.split(eval_flags), "--attack.budget", budget, "--environments", *las_environments(budget))
            name = sweep_cell(train.name, budget)
            jobs.append(Job(name, train.kind, "las", profile, Path(receipt(str(results_dir), profile, "las", name)),
                            root / "logs" / "las" / f"{train.name}-b{budget}.log", argv, needs=train.receipt,
                            seed=train.seed, budget=budget))
    return jobs


LAS_BOX_BUDGET = LAS_BUDGETS[0]
"""the box-aware LAS budget-matched to MAS at the study's budget only (docs/method.md, section 16)"""


def las_box_jobs(profile: str, results_dir: Path, eval_flags: str = "") -> list[Job]:
    """Every trained agent of the profile under the box-aware LAS budget-matched to MAS at LAS_BOX_BUDGET, H 5
    and 10, both norms (LAS_BOX_ENVIRONMENTS), on the test episodes (part and stage `lasbox`)."""
    root = Path(results_dir) / profile
    jobs = []
    for train in study_jobs(profile, results_dir, stages=("train",)):
        argv = ("evaluate", "--profile", profile, "--train-receipt", str(train.receipt), "--stage", "lasbox",
                *shlex.split(eval_flags), "--attack.budget", LAS_BOX_BUDGET, "--environments", *LAS_BOX_ENVIRONMENTS)
        name = sweep_cell(train.name, LAS_BOX_BUDGET)
        jobs.append(Job(name, train.kind, "lasbox", profile, Path(receipt(str(results_dir), profile, "lasbox", name)),
                        root / "logs" / "lasbox" / f"{train.name}-b{LAS_BOX_BUDGET}.log", argv, needs=train.receipt,
                        seed=train.seed, budget=LAS_BOX_BUDGET, part="lasbox"))
    return jobs


def plan(target: str, profile: str, results_dir: Path, *, size: str = "full", train_flags: str = "",
         eval_flags: str = "") -> list[Job]:
    """The jobs of a make target (TARGETS): `evaluate` is the study's training and evaluation."""
    if target == "train":
        return study_jobs(profile, results_dir, train_flags, stages=("train",))
    if target == "evaluate":
        return study_jobs(profile, results_dir, train_flags, eval_flags)
    if target == "ablation":
        return ablation_jobs(results_dir, size, train_flags, eval_flags)
    if target == "sweep":
        return study_jobs(profile, results_dir, eval_flags=eval_flags, stages=("evaluate",)) + sweep_jobs(
            profile, results_dir, eval_flags)
    if target == "pushes":
        return pushes_jobs(profile, results_dir, eval_flags)
    if target == "learned":
        return learned_jobs(profile, results_dir)
    if target == "las":
        return las_jobs(profile, results_dir, eval_flags)
    raise ValueError(f"unknown target {target!r}; known: {', '.join(TARGETS)}")


FAST_PATH = "fast-path"
"""the experiment (and profile) that shows the fast update path learns as the reference does"""
FAST_PATH_PATHS = ("reference", "fast")
"""ppo.update_path of its two arms, which are also the runs' variants: fast/nominal-seed0"""
FAST_PATH_KINDS = ("nominal", "robust-l1")
FAST_PATH_ENVIRONMENTS = ("nominal", "mas-l1")
"""where its agents are evaluated: each kind's own training environment, and the other"""
FAST_PATH_RECIPE = "raw-ent0-lr3e-4-16x128"
"""the fitted authors' recipe (study.released.FITTED, its flags study.released.combination_flags)"""


def fast_path_jobs(results_dir: Path, size: str = "full") -> list[Job]:
    """Both update paths x FAST_PATH_KINDS x the profile's seeds, seed by seed (so that whatever is
    finished holds whole pairs), each trained for the profile's episodes and evaluated on the
    study's 100 paired episodes (docs/method.md, "The fast update path")."""
    if size not in released.SIZES:
        raise SystemExit(f"unknown size {size!r}; known: {', '.join(released.SIZES)}")
    profile = get_profile(FAST_PATH)
    smoke = size == "smoke"
    root = Path(results_dir) / FAST_PATH
    recipe = (*released.CHAINERRL, *released.combination_flags(FAST_PATH_RECIPE))
    jobs = []
    for seed in profile.seeds[:1] if smoke else profile.seeds:
        for kind in FAST_PATH_KINDS:
            for path in FAST_PATH_PATHS:
                name = agent_name(kind, seed, path)
                train_receipt = Path(receipt(str(results_dir), FAST_PATH, "train", name))
                argv = ("train", "--agent", kind, "--seed", str(seed), "--profile", FAST_PATH, *recipe,
                        "--ppo.update-path", path, "--variant", path, *(("--max-updates", "1") if smoke else ()))
                jobs.append(Job(name, kind, "train", FAST_PATH, train_receipt, root / "logs" / f"{name}.train.log",
                                argv, episodes=profile.train_episodes, seed=seed))
                argv = ("evaluate", "--profile", FAST_PATH, "--train-receipt", str(train_receipt), "--environments",
                        *FAST_PATH_ENVIRONMENTS, "--episodes", str(job_eval_episodes(FAST_PATH, size)))
                jobs.append(Job(name, kind, "evaluate", FAST_PATH, Path(receipt(str(results_dir), FAST_PATH, "evaluate", name)),
                                root / "logs" / f"{name}.evaluate.log", argv, needs=train_receipt, seed=seed))
    return jobs


FAITHFUL = "faithful"
"""the faithful arm: claim 2 over 10 seeds of the authors' recipe (docs/method.md, section 12)"""
FAITHFUL_UPDATE_PATH = "fast"
"""the update path of all its runs: the fast one unless the fast-path experiment reads "differs" (section 11)"""
FAITHFUL_SELECTION = ("--select-every", "50", "--select-episodes", "10", "--select-environments", *MAS_ENVIRONMENTS)
"""every 50 updates, 10 selection episodes in each environment a comparison uses"""


def faithful_snapshots(kind: str) -> tuple[str, ...]:
    """The snapshots of an agent the rules name: the final one; `own` and `matched` are each the best
    in one environment: nominal, and each attack a comparison puts this kind in."""
    if kind == "nominal":
        return ("final", "best-in-nominal", "best-in-mas-l1", "best-in-mas-l2")
    return ("final", f"best-in-mas-{kind.removeprefix('robust-')}", "best-in-nominal")


EXPERIMENT_PUSH_BUDGETS = ("0.25", "1", "0.5", "0.1")
"""the pushes budgets of an experiment's agents (the faithful arm's, the released experiment's; docs/method.md,
section 13): PUSH_BUDGETS, the primary budget of the study's agents first, then the study's budget"""


def _snapshot_job(profile: str, root: Path, stage: str, train: Job, snapshot: str, cell: str, argv: tuple[str, ...],
                  part: str = "", **fields) -> Job:
    """A job of stage `stage` on one snapshot of its trained agent `train`, in the experiment's part `part` (the
    stage's own name unless said): its receipt and log named by its cell (`nominal-seed0/b0.25`), then its
    snapshot where it is not the final one."""
    job = cell if snapshot == "final" else snapshot_job(cell, snapshot)
    return Job(train.name, train.kind, stage, profile, Path(receipt(str(root.parent), profile, stage, job)),
               root / "logs" / stage / f"{job.replace('/', '-')}.log", argv, needs=train.receipt, seed=train.seed,
               part=part or stage, **fields)


def snapshot_pushes_jobs(profile: str, root: Path, victims: list[tuple[Job, str, tuple[str, ...]]],
                         size: str = "full", budgets: tuple[str, ...] = EXPERIMENT_PUSH_BUDGETS,
                         part: str = "pushes") -> list[Job]:
    """Part `part` of an experiment: each victim (its training job, the snapshot, the norms) under MAS and
    the 16 pushes of each of its norms at every budget of `budgets` (the first at smoke size), on the test
    and the selection episodes; budget by budget (docs/method.md, section 13)."""
    smoke = size == "smoke"
    jobs = []
    for budget in budgets[:1] if smoke else budgets:
        for train, snapshot, norms in victims:
            environments = [*(Environment("mas", norm).name for norm in norms),
                            *(e for e in PUSH_ENVIRONMENTS if Environment.parse(e).norm in norms)]
            argv = ("evaluate", "--profile", profile, "--train-receipt", str(train.receipt), "--stage", "pushes",
                    "--snapshot", snapshot, "--attack.budget", budget, "--environments", *environments,
                    "--episodes", str(job_eval_episodes(profile, size)),
                    "--selection-episodes", str(2 if smoke else PUSH_SELECTION_EPISODES))
            jobs.append(_snapshot_job(profile, root, "pushes", train, snapshot, sweep_cell(train.name, budget), argv,
                                      part, budget=budget))
    return jobs


def snapshot_las_jobs(profile: str, root: Path, victims: list[tuple[Job, str, tuple[str, ...]]],
                      budgets: tuple[str, ...] = LAS_BUDGETS, size: str = "full") -> list[Job]:
    """Part `las` of an experiment: each victim (its training job, the snapshot, the norms) in the environments
    of las_environments of its norms at each of `budgets` (the first at smoke size), on the test episodes;
    budget by budget (docs/method.md, section 14)."""
    jobs = []
    for budget in budgets[:1] if size == "smoke" else budgets:
        for train, snapshot, norms in victims:
            environments = [e for e in las_environments(budget) if Environment.parse(e).norm in norms]
            argv = ("evaluate", "--profile", profile, "--train-receipt", str(train.receipt), "--stage", "las",
                    "--snapshot", snapshot, "--attack.budget", budget, "--environments", *environments,
                    "--episodes", str(job_eval_episodes(profile, size)))
            jobs.append(_snapshot_job(profile, root, "las", train, snapshot, sweep_cell(train.name, budget), argv,
                                      budget=budget))
    return jobs


SNAPSHOT_LEARNED_CELLS = (("0.25", (0, 1, 2)),)
"""the learned adversaries of an experiment's agents at their snapshots: budget and adversary seeds (docs/method.md,
section 13), LEARNED_CELLS's first, at the study's pushes' primary budget"""


def snapshot_learned_jobs(profile: str, root: Path, victims: list[tuple[Job, str, tuple[str, ...]]],
                          size: str = "full") -> list[Job]:
    """Part `learned` of an experiment: a learned adversary per victim (its training job, the snapshot, the norms),
    norm and (budget, adversary seed) of SNAPSHOT_LEARNED_CELLS (one seed at smoke size), its victim evaluated
    under it on the test and the selection episodes; adversary seed by seed."""
    jobs = []
    for budget, seeds in SNAPSHOT_LEARNED_CELLS:
        for seed in seeds[:1] if size == "smoke" else seeds:
            for train, snapshot, norms in victims:
                for norm in norms:
                    argv = ("train-adversary", "--profile", profile, "--victim-receipt", str(train.receipt),
                            "--victim-snapshot", snapshot, "--norm", norm, "--budget", budget, "--seed", str(seed),
                            "--selection-episodes", str(2 if size == "smoke" else PUSH_SELECTION_EPISODES),
                            *(("--env-steps", str(get_profile("smoke").adversary_steps)) if size == "smoke" else ()))
                    jobs.append(_snapshot_job(profile, root, "learned", train, snapshot,
                                              adversary_cell(train.name, budget, norm, seed), argv, budget=budget,
                                              adversary_seed=seed))
    return jobs


FAITHFUL_LAS_BUDGETS = LAS_BUDGETS[:1]
"""the faithful agents under LAS at the study's budget only, budget-matched to MAS (docs/method.md, section 14)"""


FAITHFUL_WITHOUT_SNAPSHOTS = ("nominal-seed0", "robust-l1-seed0", "robust-l1-seed1", "robust-l2-seed0")
"""the arm's agents exported before `make export` took scored snapshots (commit 02712be): evaluated where they were
trained, their snapshots in no store since, so no attack part can read them (docs/method.md, section 13)"""


def faithful_victims(kind: str) -> tuple[tuple[str, str], ...]:
    """(snapshot, norm) of an agent of the faithful arm under the pushes and LAS: the snapshot claim 2's primary
    rule (`matched`) judges in each ball the agent is compared in, under that ball's attacks."""
    norms = ATTACK_NORMS if kind == "nominal" else (kind.removeprefix("robust-"),)
    return tuple((f"best-in-{Environment('mas', norm).name}", norm) for norm in norms)


NOISE = "noise"
"""the noise-trained control of claim 2 (docs/method.md, section 15): the faithful arm's robust recipe trained
under noise of the full budget (`--adversary random-full`); its runs' variant and its part of the experiment"""
NOISE_KINDS = ("robust-l1", "robust-l2")
NOISE_PUSH_BUDGETS = EXPERIMENT_PUSH_BUDGETS[:1]
"""the noise-trained agents under the pushes at the faithful arm's primary pushes budget only"""


def _faithful_agent_jobs(results_dir: Path, root: Path, size: str, kind: str, seed: int, part: str,
                         extra: tuple[str, ...] = (), variant: str = "") -> list[Job]:
    """One agent of the faithful recipe: its training (scored every 50 updates) and the evaluation of every
    snapshot its rules name (faithful_snapshots) in the study's 7 environments."""
    profile = get_profile(FAITHFUL)
    recipe = (*released.CHAINERRL, *released.combination_flags(FAST_PATH_RECIPE), "--ppo.update-path", FAITHFUL_UPDATE_PATH)
    selection = FAITHFUL_SELECTION if size != "smoke" else (
        "--select-every", "1", "--select-episodes", "2", *FAITHFUL_SELECTION[4:], "--max-updates", "2")
    name = agent_name(kind, seed, variant)
    train_receipt = Path(receipt(str(results_dir), FAITHFUL, "train", name))
    argv = ("train", "--agent", kind, "--seed", str(seed), "--profile", FAITHFUL, *recipe, *selection, *extra,
            *(("--variant", variant) if variant else ()))
    jobs = [Job(name, kind, "train", FAITHFUL, train_receipt, root / "logs" / f"{name}.train.log", argv,
                episodes=profile.train_episodes, seed=seed, part=part)]
    for snapshot in faithful_snapshots(kind):
        job = name if snapshot == "final" else snapshot_job(name, snapshot)
        argv = ("evaluate", "--profile", FAITHFUL, "--train-receipt", str(train_receipt),
                "--episodes", str(job_eval_episodes(FAITHFUL, size)), "--snapshot", snapshot)
        jobs.append(Job(name, kind, "evaluate", FAITHFUL, Path(receipt(str(results_dir), FAITHFUL, "evaluate", job)),
                        root / "logs" / f"{job}.evaluate.log", argv, needs=train_receipt, seed=seed, part=part))
    return jobs


def faithful_jobs(results_dir: Path, size: str = "full") -> list[Job]:
    """3 kinds x the profile's seeds of the fitted authors' recipe for 15,000 episodes, scored every 50
    updates, each picked snapshot evaluated in the study's 7 environments; seed by seed (part `arm`).
    Then the snapshots of faithful_victims under the 16 pushes of their norm and MAS (part `pushes`,
    snapshot_pushes_jobs), under LAS (part `las`, snapshot_las_jobs) and under learned adversaries (part
    `learned`, snapshot_learned_jobs). Last the noise-trained control (part `noise`, docs/method.md,
    section 15): the robust kinds trained under noise of the full budget, their snapshots evaluated as the
    arm's, and their claim-2 snapshots under the pushes at NOISE_PUSH_BUDGETS."""
    if size not in released.SIZES:
        raise SystemExit(f"unknown size {size!r}; known: {', '.join(released.SIZES)}")
    seeds = get_profile(FAITHFUL).seeds[:1] if size == "smoke" else get_profile(FAITHFUL).seeds
    root = Path(results_dir) / FAITHFUL
    jobs = [job for seed in seeds for kind in ("robust-l1", "robust-l2", "nominal")  # the long jobs of a seed first
            for job in _faithful_agent_jobs(results_dir, root, size, kind, seed, "arm")]
    victims = [(train, snapshot, (norm,)) for train in jobs if train.stage == "train"
               and (size == "smoke" or train.name not in FAITHFUL_WITHOUT_SNAPSHOTS)
               for snapshot, norm in faithful_victims(train.kind)]
    noise = [job for seed in seeds for kind in NOISE_KINDS
             for job in _faithful_agent_jobs(results_dir, root, size, kind, seed, NOISE, ("--adversary", "random-full"),
                                             NOISE)]
    noise_victims = [(train, snapshot, (norm,)) for train in noise if train.stage == "train"
                     for snapshot, norm in faithful_victims(train.kind)]
    return (jobs + snapshot_pushes_jobs(FAITHFUL, root, victims, size)
            + snapshot_las_jobs(FAITHFUL, root, victims, FAITHFUL_LAS_BUDGETS, size)
            + snapshot_learned_jobs(FAITHFUL, root, victims, size)
            + noise + snapshot_pushes_jobs(FAITHFUL, root, noise_victims, size, NOISE_PUSH_BUDGETS, NOISE))


FEASIBILITY = "feasibility"
"""feasibility measured by training (docs/method.md, section 16): the study's recipe trained under a fixed push"""
FEASIBILITY_PUSHES = ((4, "0.5"), (12, "0.5"), (8, "0.5"), (8, "1"), (8, "0.25"), (4, "0.25"), (12, "0.25"))
"""(direction of the l1 grid, budget) of each push trained under, in the order they run: a lateral push of 0.5 to
either side, the main engine pushed down by 0.5 and by 1, then each kind's commonest worst push at 0.25 (the
study's nominal agents (-0.25, 0), robust-l1 (0, 0.25), robust-l2 (0, -0.25)). Axis pushes: the same in both balls"""


def feasibility_variant(direction: int, budget: str) -> str:
    """The run-name prefix of the agents trained under a push: push04-b050 for direction 4 at 0.5."""
    return f"push{direction:02d}-b{round(float(budget) * 100):03d}"


def feasibility_jobs(results_dir: Path, size: str = "full") -> list[Job]:
    """Each push of FEASIBILITY_PUSHES x the profile's seeds: the study's recipe (`authors-head`, the 7-seed
    study's agents') trained with the push on at every step (`--adversary push`), then evaluated unattacked and
    under the push it trained under on the test episodes; push by push, seed by seed."""
    if size not in released.SIZES:
        raise SystemExit(f"unknown size {size!r}; known: {', '.join(released.SIZES)}")
    profile, smoke = get_profile(FEASIBILITY), size == "smoke"
    root = Path(results_dir) / FEASIBILITY
    jobs = []
    for direction, budget in FEASIBILITY_PUSHES[:1] if smoke else FEASIBILITY_PUSHES:
        variant = feasibility_variant(direction, budget)
        for seed in profile.seeds[:1] if smoke else profile.seeds:
            name = agent_name("robust-l1", seed, variant)
            train_receipt = Path(receipt(str(results_dir), FEASIBILITY, "train", name))
            argv = ("train", "--agent", "robust-l1", "--seed", str(seed), "--profile", FEASIBILITY,
                    "--adversary", "push", "--push-direction", str(direction), "--attack.budget", budget,
                    "--variant", variant, *(("--episodes", "40") if smoke else ()))
            jobs.append(Job(name, "robust-l1", "train", FEASIBILITY, train_receipt, root / "logs" / f"{name}.train.log",
                            argv, episodes=40 if smoke else profile.train_episodes, seed=seed, budget=budget))
            push = Environment("push", "l1", index=direction).name
            argv = ("evaluate", "--profile", FEASIBILITY, "--train-receipt", str(train_receipt), "--attack.budget", budget,
                    "--environments", "nominal", push, "--episodes", str(job_eval_episodes(FEASIBILITY, size)))
            jobs.append(Job(name, "robust-l1", "evaluate", FEASIBILITY,
                            Path(receipt(str(results_dir), FEASIBILITY, "evaluate", name)),
                            root / "logs" / f"{name}.evaluate.log", argv, needs=train_receipt, seed=seed, budget=budget))
    return jobs


EXPERIMENTS = {"ablation": ablation_jobs, FAST_PATH: fast_path_jobs, FAITHFUL: faithful_jobs,
               released.PROFILE: released_jobs, FEASIBILITY: feasibility_jobs}
"""experiments whose make rules `experiment_rules` writes (`python3 -m study.plan experiment NAME RESULTS SIZE`):
each a function (results folder, size) -> its jobs"""


def make_command(job: Job) -> str:
    """A job's `python -m study` arguments as its make rule spells them: AUTHORS_AGENT as make's variable."""
    return shlex.join(job.argv).replace(AUTHORS_AGENT, "$(authors_agent)")


def experiment_rules(name: str, results: str, size: str = "full") -> str:
    """The make rules of an experiment of EXPERIMENTS: a rule per job (its receipt, after the receipt
    it needs, the experiment's store first) run by the Makefile's `experiment_job`, the list
    <NAME>_RECEIPTS of every receipt (NAME upper-cased, '-' as '_') and, where its jobs have parts,
    <NAME>_<PART>_RECEIPTS of each part's."""
    jobs = EXPERIMENTS[name](Path(results), size)
    variable = name.upper().replace("-", "_")
    user_flags = {"train": " $(TRAIN_FLAGS)", "evaluate": " $(EVAL_FLAGS)"}  # the user's extra flags, last
    parts = dict.fromkeys(job.part for job in jobs if job.part)
    lines = [f"# Generated from study/plan.py by `python3 -m study.plan experiment {name} {results} {size}`; do not edit.",
             "", f"{variable}_RECEIPTS := " + " ".join(str(job.receipt) for job in jobs)]
    lines += [f"{variable}_{part.upper().replace('-', '_')}_RECEIPTS := "
              + " ".join(str(job.receipt) for job in jobs if job.part == part) for part in parts]
    lines.append("")
    for job in jobs:
        lines += [f"{job.receipt}: {job.needs or ''} | {Path(results) / name / 'store.json'} $(NEED_PY)",
                  f"\t$(call experiment_job,{job.stage} {job.name},{job.profile},{job.log},"
                  f"{make_command(job)}{user_flags.get(job.argv[0], '')})"]
    return "\n".join(lines) + "\n"


TRAIN_FLAGS, EVAL_FLAGS = "@TRAIN_FLAGS@", "@EVAL_FLAGS@"
"""placeholders in the generated rules for make's variables of the same names (shlex leaves them unquoted)"""


def make_rules(results: str, profile: str) -> str:
    """The make rules of the study's and the sweep's jobs of `profile`, and the lists of their receipts.

    `results` is the results folder as the rules spell it: the Makefile passes `$(RESULTS)`, which
    make expands where it reads them. Each rule's recipe is `$(call experiment_job,<what>,<profile>,<log>,<argv>)`
    (the Makefile defines it); the user's TRAIN_FLAGS / EVAL_FLAGS go where the plan puts them.
    """
    jobs = plan("evaluate", profile, Path(results), train_flags=TRAIN_FLAGS, eval_flags=EVAL_FLAGS)
    sweep = (sweep_jobs(profile, Path(results), eval_flags=EVAL_FLAGS) + pushes_jobs(profile, Path(results), EVAL_FLAGS)
             + learned_jobs(profile, Path(results)) + las_jobs(profile, Path(results), EVAL_FLAGS)
             + edge_jobs(profile, Path(results)) + las_box_jobs(profile, Path(results), EVAL_FLAGS))
    receipts_of = lambda stage, kind=None: " ".join(  # noqa: E731
        str(job.receipt) for job in jobs + sweep if job.stage == stage and kind in (None, job.kind))
    lines = [f"# Generated from study/plan.py by `python3 -m study.plan {results} {profile}`; do not edit.", "",
             f"TRAIN_RECEIPTS := {receipts_of('train')}",
             f"EVAL_RECEIPTS := {receipts_of('evaluate')}",
             f"SWEEP_RECEIPTS := {receipts_of('sweep')}",
             f"PUSHES_RECEIPTS := {receipts_of('pushes')}",
             f"LEARNED_RECEIPTS := {receipts_of('learned')}",
             f"LAS_RECEIPTS := {receipts_of('las')}",
             *(f"{part.upper().replace('-', '_')}_RECEIPTS := " + " ".join(str(job.receipt) for job in sweep if job.part == part)
               for part in ("edge-pilot", "edge", "lasbox"))]
    lines += [f"TRAIN_RECEIPTS_{kind} := {receipts_of('train', kind)}" for kind in AGENT_KINDS]
    lines.append("")
    for job in jobs + sweep:
        argv = shlex.join(job.argv).replace(TRAIN_FLAGS, "$(TRAIN_FLAGS)").replace(EVAL_FLAGS, "$(EVAL_FLAGS)")
        lines += [f"{job.receipt}: {job.needs or ''} | $(STORE) $(NEED_PY)",
                  f"\t$(call experiment_job,{job.stage} {job.name},{job.profile},{job.log},{argv})"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["profiles"]:  # the study's own profiles (the other experiments have theirs)
        from study.config import PROFILES

        print(" ".join(name for name in PROFILES if name not in EXPERIMENTS))
    elif sys.argv[1:] == ["experiments"]:
        print(" ".join(EXPERIMENTS))
    elif sys.argv[1:2] == ["experiment"]:
        sys.stdout.write(experiment_rules(*sys.argv[2:5]))
    else:
        sys.stdout.write(make_rules(*sys.argv[1:3]))
