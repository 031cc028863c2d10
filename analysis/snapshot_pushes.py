"""An experiment's agents under the fixed pushes, at the snapshots its own analysis judges: the faithful
arm's claim-2 snapshots (are the agents claim 2 calls robust robust to the worst push of the same
ball?) and the released experiment's agents (is the authors' own agent fragile to a push, and do the
paper-length arm's robust agents keep their lean under the worst push?). docs/method.md, section 13,
planned before the runs at each page's PLAN_COMMIT.

Each job (study.plan.snapshot_pushes_jobs) evaluates one snapshot of one agent under MAS and the 16
pushes of each of its norms, on the test and the selection episodes; its unattacked cell is the
experiment's own evaluation of the same snapshot. Within each group of agents, the worst push, the
primary budget's rule, the claims and their verdicts are analysis/pushes.py's. IO: `load`; the rest is
pure over its table.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from analysis import pushes
from analysis.loader import MissingRunsError, cells_episodes, evaluation_episodes
from study import plan, tracking
from study.config import AGENT_KINDS, Environment, parse_agent_name


@dataclass(frozen=True)
class Page:
    """One experiment's page of its agents under an attack at their snapshots (the pushes here; LAS in
    analysis/snapshot_las.py, learned adversaries in analysis/snapshot_learned.py): what it reads and how it
    names its groups."""

    experiment: str
    """the experiment of study.plan.EXPERIMENTS whose attack part it reads"""
    command: str
    """`python -m analysis <command>`"""
    make_jobs: str
    """the make target that runs its jobs"""
    plan_commit: str
    """the commit that recorded its analysis (docs/method.md) before any of its runs"""
    title: str
    reads: str
    """what a snapshot is, in the page's words"""
    group_by_snapshot: bool
    """groups are arm and snapshot (the released experiment's), or the arm alone (the faithful arm's snapshot
    is the one claim 2 judges in each ball, so it differs by norm within one group)"""
    part: str = ""
    """the experiment's part whose jobs it reads ('': the part named as the stage, `pushes`)"""


PAGES = {
    "faithful-pushes": Page(
        plan.FAITHFUL, "faithful-pushes", "faithful-pushes-jobs", "7867369",
        "Claim 2's agents under the fixed pushes: the faithful arm",
        "Each agent is read at the snapshot claim 2's primary rule judges in the lp ball (`best-in-mas-lp`), under "
        "the 16 lp pushes and MAS-lp.", group_by_snapshot=False),
    "released-pushes": Page(
        "released", "released-pushes", "authors-pushes-jobs", "49c1ed6",
        "The authors' released agent and the paper-length arm under the fixed pushes",
        "The released agent (one agent, policy seed 0) and the `fitted-paper-length` arm's agents at their final "
        "weights and at their `best` snapshots (a robust agent picked under its own attack, a nominal one "
        "unattacked: asymmetric), each under MAS and all 32 pushes; the released agent's rows are one agent's, "
        "without a test over agents.", group_by_snapshot=True),
}
NOISE_PUSHES = Page(plan.FAITHFUL, "faithful-noise", "faithful-noise-jobs", "58f02f8",
                    "The noise-trained control's agents under the fixed pushes",
                    "Each noise-trained agent at its `best-in-mas-lp` snapshot under the 16 lp pushes and MAS-lp at B = 0.25.",
                    group_by_snapshot=False, part=plan.NOISE)
"""the noise-trained control's pushes (docs/method.md, section 15), read by analysis/noise.py's page"""
SNAPSHOT = "pushes_episodes.parquet"
ATTACKS = ("none", "mas", "worst-push")
"""the columns of its attack table: unattacked, MAS, the worst push (no random control is run)"""
COLUMNS = ["group", "kind", "seed", "snapshot", "budget", "norm", "attack", "direction", "episodes", "episode",
           "return_scaled"]


def argument(job, flag: str, default: str = "") -> str:
    """The value of `flag` in a job's argv (`default` where it is absent)."""
    argv = list(job.argv)
    return argv[argv.index(flag) + 1] if flag in argv else default


def group_name(page: Page, job, snapshot: str) -> str:
    """The group of a job's agent on a page: its arm (the experiment's name for an agent of no arm), and its
    snapshot where the page groups by it."""
    arm = parse_agent_name(job.name)[0] or page.experiment
    return f"{arm}, {snapshot}" if page.group_by_snapshot else arm


def done_jobs(page: Page, stage: str, results_dir: Path, size: str, available_only: bool) -> tuple[list, list]:
    """(every job of the page's experiment, its jobs of `stage` whose receipts exist); refuses unless every one
    of that stage is done (available_only: unless one is)."""
    jobs = plan.EXPERIMENTS[page.experiment](Path(results_dir), size)
    staged = [job for job in jobs if job.stage == stage and job.part == (page.part or stage)]
    done = [job for job in staged if job.receipt.exists()]
    if not done or (len(done) < len(staged) and not available_only):
        raise MissingRunsError(f"{len(done)} of the {len(staged)} {stage} jobs of experiment {page.experiment!r} are "
                               f"done; run `make {page.make_jobs}` first (or look at those with --available)")
    return jobs, done


def agent_columns(page: Page, job, snapshot: str) -> dict:
    """group, kind, seed and snapshot of a job's agent."""
    _, kind, seed = parse_agent_name(job.name)
    return dict(group=group_name(page, job, snapshot), kind=kind, seed=seed, snapshot=snapshot)


def job_norms(job) -> list[str]:
    """The balls of a job's attacked environments."""
    environments = job.argv[job.argv.index("--environments") + 1:job.argv.index("--episodes")]
    return sorted({Environment.parse(environment).norm for environment in environments} - {""})


def snapshot_evaluations(jobs: list, done: list, results_dir: Path, cells) -> Iterator[tuple[object, str, str, pd.DataFrame]]:
    """(an attack job, its snapshot, cell, episodes) of the experiment's own evaluation of each attacked agent at
    the same snapshot (the same test episodes), once per agent and snapshot, for the cells `cells(job)` names;
    refuses where that evaluation is missing."""
    evaluations = {(argument(job, "--train-receipt"), argument(job, "--snapshot", "final")): job
                   for job in jobs if job.stage == "evaluate"}
    victims = {(str(job.needs), argument(job, "--snapshot", "final")): job for job in done}
    store = tracking.client(results_dir)
    with tempfile.TemporaryDirectory() as tmp:
        for (train_receipt, snapshot), job in sorted(victims.items()):
            evaluation = evaluations[(train_receipt, snapshot)]
            if not evaluation.receipt.exists():
                raise MissingRunsError(f"{evaluation.receipt} is missing: the evaluation of {job.name} at {snapshot} "
                                       "that its attacks are read beside; run it first")
            for _, cell, frame in evaluation_episodes(store, evaluation, tmp, cells=tuple(cells(job))):
                yield job, snapshot, cell, frame


def load(page: Page, results_dir: Path, size: str = "full", available_only: bool = False) -> pd.DataFrame:
    """Every episode of the page's pushes jobs and of their snapshots' unattacked evaluations, read from the
    store through the receipts: COLUMNS, attack 'push', 'mas' or 'none' (budget NaN), direction -1 where it is
    not a push. Refuses unless every job is done (available_only: those that are)."""
    jobs, done = done_jobs(page, "pushes", results_dir, size, available_only)

    def columns(job, receipt: dict, cell: str) -> dict:
        environment, episodes = pushes.test_or_selection(job, cell)
        return dict(**agent_columns(page, job, receipt.get("snapshot", "final")), budget=float(receipt["budget"]),
                    norm=environment.norm, attack=environment.attack,
                    direction=environment.index if environment.attack == "push" else -1, episodes=episodes)

    frames = [cells_episodes(results_dir, done, columns)]
    for job, snapshot, _, frame in snapshot_evaluations(jobs, done, results_dir, lambda job: ("nominal",)):
        for norm in job_norms(job):  # the unattacked point beside each ball the agent is pushed in
            frames.append(frame[["episode", "return_scaled"]].assign(
                **agent_columns(page, job, snapshot), budget=float("nan"), norm=norm, attack="none", direction=-1,
                episodes="test"))
    frame = pd.concat(frames, ignore_index=True)[COLUMNS]
    return frame.sort_values(["group", "kind", "seed", "norm", "attack", "budget", "direction", "episodes", "episode"],
                             kind="stable").reset_index(drop=True)


def tables(episodes: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """load's table of one group -> (direction_means of analysis/pushes.py, its seed table: one row per
    (kind, seed, budget, norm, attack of ATTACKS), the agent's mean over the test episodes)."""
    pushed = episodes[episodes["attack"] == "push"]
    means = pushes.direction_means(pushed.drop(columns=["group", "snapshot", "attack"]))
    worst = pushes.worst_pushes(means)
    test = episodes[episodes["episodes"] == "test"]
    mas = test[test["attack"] == "mas"].groupby(["kind", "seed", "budget", "norm"], as_index=False)["return_scaled"].mean()
    unattacked = test[test["attack"] == "none"].groupby(["kind", "seed", "norm"], as_index=False)["return_scaled"].mean()
    reference = [mas.assign(attack="mas")]
    for budget in sorted(set(worst["budget"])):  # the unattacked point beside every budget
        reference.append(unattacked.assign(budget=budget, attack="none"))
    reference = pd.concat(reference, ignore_index=True).rename(columns={"return_scaled": "mean"})
    return means, pushes.seed_table(worst, reference)


def outputs(page: Page, episodes: pd.DataFrame, figures: str, preliminary: str = "") -> dict[str, object]:
    """pushes.md, pushes.csv (the attack table), pushes_claims.csv, pushes_directions.csv (each with its
    group) and both figures (the first group's); `figures` names their folder on the page."""
    parts = {"table": [], "claims": [], "directions": [], "worst": [], "primary": {}}
    for group, part in episodes.groupby("group", sort=False):
        means, seeds = tables(part)
        worst = pushes.worst_pushes(means)
        primary = pushes.primary_budget(worst)
        parts["table"].append(pushes.attack_table(seeds).assign(group=group))
        parts["claims"].append(pushes.tested_claims(pushes.claims_table(seeds, primary), seeds).assign(group=group))
        parts["directions"].append(pushes.direction_table(means).assign(group=group))
        parts["worst"].append(worst.assign(group=group))
        parts["primary"][group] = primary
    table, claims, directions, worst = (pd.concat(parts[name], ignore_index=True)
                                        for name in ("table", "claims", "directions", "worst"))
    first = table["group"].iloc[0]
    front = lambda frame: frame[["group", *(c for c in frame.columns if c != "group")]]  # noqa: E731
    return {"pushes.md": markdown(page, table, claims, worst, parts["primary"], figures, preliminary),
            "pushes.csv": front(table), "pushes_claims.csv": front(claims), "pushes_directions.csv": front(directions),
            "pushes-attacks": pushes.plot_attacks(table[table["group"] == first], ATTACKS[1:]),
            "pushes-directions": pushes.plot_directions(directions[directions["group"] == first])}


def page_head(page: Page, section: int, preliminary: str, text: str) -> list[str]:
    """A snapshot page's first lines: its title, whether it is preliminary, and a paragraph of its plan's commit,
    what it reads and `text`."""
    lines = [f"# {page.title}", ""]
    if preliminary:
        lines += [f"**Preliminary:** {preliminary}", ""]
    return lines + [f"The analysis of docs/method.md, section {section}, fixed at commit {page.plan_commit} before its "
                    f"first run. {page.reads} {text}", ""]


def claims_lines(claims: pd.DataFrame) -> list[str]:
    """A group's claims as a markdown table, or what stands in for them where the group is one agent."""
    return pushes.claims_markdown(claims) if len(claims) else [pushes.ONE_AGENT]


def markdown(page: Page, table: pd.DataFrame, claims: pd.DataFrame, worst: pd.DataFrame, primary: dict[str, float],
             figures: str, preliminary: str = "") -> str:
    """The page: what it reads, then per group its agents, its primary budget, its claims and its attack table."""
    lines = page_head(page, 13, preliminary,
              "An agent's worst push is chosen on 20 selection episodes and reported on the 100 test "
              "episodes; unattacked is the same snapshot's evaluation. Reward / 100; 95% t-intervals over seeds; p "
              f"after Holm over l1 and l2. Figures (the first group's): `{figures}/pushes-attacks.png`, "
              f"`{figures}/pushes-directions.png`.")
    for group, part in worst.groupby("group", sort=False):
        counts = part.groupby(["budget", "norm", "kind"]).size()
        chosen = primary[group]
        lines += [f"## {group}", "", "Agents per budget and norm: " + "; ".join(
                      f"B = {budget:g}, {norm}: " + ", ".join(f"{kind} {int(counts[(budget, norm, kind)])}"
                                                             for kind in AGENT_KINDS if (budget, norm, kind) in counts)
                      for budget, norm in dict.fromkeys((b, n) for b, n, _ in counts.index)) + ".", "",
                  f"Primary budget, by the rule of section 13: {'none' if pd.isna(chosen) else f'{chosen:g}'}.", "",
                  *claims_lines(claims[claims["group"] == group]), "",
                  "| budget | norm | agent | unattacked | MAS | worst push |", "|---|---|---|---|---|---|"]
        rows = table[table["group"] == group]
        for (budget, norm, kind), cells in rows.groupby(["budget", "norm", "kind"], sort=False):
            text = {row.attack: pushes.format_interval(row) for row in cells.itertuples()}
            lines.append(f"| {budget:g} | {norm} | {kind} | " + " | ".join(text.get(a, "") for a in ATTACKS) + " |")
        lines.append("")
    return "\n".join(lines)
