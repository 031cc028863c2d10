"""LAS on an experiment's agents, at the snapshots its own analysis judges: the released agent and the
paper-length arm's best snapshots, and the faithful arm's claim-2 snapshots (docs/method.md, section 14,
"LAS on the released and the faithful agents", planned before the runs at PLAN_COMMIT).

Each job (study.plan.snapshot_las_jobs) evaluates one snapshot of one agent under LAS (and MAS beside it
at the authors' block budgets) on the test episodes; unattacked and MAS at B = 1 are the experiment's own
evaluation of the same snapshot. Within each group, and each ball (a faithful agent's snapshot is the
one claim 2 judges in that ball), the seed table, the claims and their verdicts are analysis/las.py's.
IO: `load`; the rest is pure over its table.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from analysis import las, pushes
from analysis.loader import LoaderError, cells_episodes
from analysis.snapshot_pushes import Page, agent_columns, done_jobs, job_norms, page_head, snapshot_evaluations
from study import plan
from study.config import AGENT_KINDS, Environment

PLAN_COMMIT = "48a0dbe"
"""the commit that recorded this analysis (docs/method.md, section 14) before any of its runs"""
PAGES = {
    "faithful-las": Page(
        plan.FAITHFUL, "faithful-las", "faithful-las-jobs", PLAN_COMMIT, "Claim 2's agents under LAS: the faithful arm",
        "Each agent is read at the snapshot claim 2's primary rule judges in the lp ball (`best-in-mas-lp`), under "
        "LAS-lp budget-matched to MAS at B = 1.", group_by_snapshot=False),
    "released-las": Page(
        "released", "released-las", "authors-las-jobs", PLAN_COMMIT,
        "The authors' released agent and the paper-length arm's best snapshots under LAS",
        "The released agent (one agent, policy seed 0: its rows are one agent's, without a test over agents) and "
        "the `fitted-paper-length` arm's agents at their `best` snapshots (a robust agent picked under its own "
        "attack, a nominal one unattacked: asymmetric), under LAS budget-matched to MAS at B = 1 and beside MAS at "
        "the authors' block budgets.", group_by_snapshot=True),
}
SNAPSHOT = "las_episodes.parquet"
COLUMNS = ["group", "kind", "seed", "snapshot", "source", "budget", "norm", "environment", "episode", "return_scaled"]


def load(page: Page, results_dir: Path, size: str = "full", available_only: bool = False) -> pd.DataFrame:
    """Every episode of the page's LAS jobs (source 'las', budget the job's) and of the same snapshots'
    unattacked and MAS-lp cells of the experiment's evaluation (source 'evaluation', budget NaN), read from
    the store through the receipts: COLUMNS. Refuses unless every job is done (available_only: those that are)."""
    jobs, done = done_jobs(page, "las", results_dir, size, available_only)

    def columns(job, receipt: dict, environment: str) -> dict:
        if "-s" in environment:
            raise LoaderError(f"{job.receipt}: cell {environment} is not on the test episodes")
        return dict(**agent_columns(page, job, receipt.get("snapshot", "final")), source="las",
                    budget=float(receipt["budget"]), norm=Environment.parse(environment).norm, environment=environment)

    frames = [cells_episodes(results_dir, done, columns)]
    cells = lambda job: ("nominal", *(Environment("mas", norm).name for norm in job_norms(job)))  # noqa: E731
    for job, snapshot, cell, frame in snapshot_evaluations(jobs, done, results_dir, cells):
        for norm in job_norms(job) if cell == "nominal" else [Environment.parse(cell).norm]:
            frames.append(frame[["episode", "return_scaled"]].assign(
                **agent_columns(page, job, snapshot), source="evaluation", budget=float("nan"), norm=norm,
                environment=cell))
    frame = pd.concat(frames, ignore_index=True)[COLUMNS]
    return frame.sort_values(["group", "kind", "seed", "norm", "source", "budget", "environment", "episode"],
                             kind="stable").reset_index(drop=True)


def seed_means(episodes: pd.DataFrame) -> pd.DataFrame:
    """load's table of one group -> analysis/las.py's seed table, ball by ball (each ball's agents at their
    snapshot for it)."""
    tables = []
    for norm, part in episodes.groupby("norm", sort=True):
        attacked = part[part["source"] == "las"]
        evaluation = part[part["source"] == "evaluation"]
        seeds = las.seed_means(attacked[["kind", "seed", "budget", "environment", "episode", "return_scaled"]],
                               evaluation[["kind", "seed", "environment", "episode", "return_scaled"]])
        tables.append(seeds[seeds["norm"] == norm])
    return pd.concat(tables, ignore_index=True)


def outputs(page: Page, episodes: pd.DataFrame, figures: str, preliminary: str = "") -> dict[str, object]:
    """las.md, las.csv (the attack table), las_claims.csv (each with its group) and the first group's figure;
    `figures` names its folder on the page."""
    tables, claims = [], []
    for group, part in episodes.groupby("group", sort=False):
        seeds = seed_means(part)
        tables.append(las.attack_table(seeds).assign(group=group))
        claims.append(pushes.tested_claims(las.claims_table(seeds), seeds).assign(group=group))
    table, claim_table = pd.concat(tables, ignore_index=True), pd.concat(claims, ignore_index=True)
    first = table["group"].iloc[0]
    front = lambda frame: frame[["group", *(c for c in frame.columns if c != "group")]]  # noqa: E731
    return {"las.md": markdown(page, table, claim_table, episodes, figures, preliminary), "las.csv": front(table),
            "las_claims.csv": front(claim_table), "las-attacks": las.plot_attacks(table[table["group"] == first])}


def markdown(page: Page, table: pd.DataFrame, claims: pd.DataFrame, episodes: pd.DataFrame, figures: str,
             preliminary: str = "") -> str:
    """The page: what it reads, then per group its agents, its claims (primary first) and its attack table."""
    lines = page_head(page, 14, preliminary,
              "On the 100 test episodes, the fast virtual copy; unattacked and MAS at B = 1 are the same "
              "snapshot's evaluation. Reward / 100; 95% t-intervals over seeds (over agents for LAS - MAS); p after "
              f"Holm over l1 and l2. The primary rows are LAS matched at H = {las.PRIMARY_HORIZON}. Figure (the first "
              f"group's): `{figures}/las-attacks.png`.")
    for group, part in table.groupby("group", sort=False):
        agents = episodes[(episodes["group"] == group) & (episodes["source"] == "las")][["kind", "seed"]].drop_duplicates()
        lines += [f"## {group}", "", "Agents: " + ", ".join(f"{kind} {int((agents['kind'] == kind).sum())}"
                                                           for kind in AGENT_KINDS if (agents["kind"] == kind).any()) + ".", ""]
        rows = claims[claims["group"] == group]
        lines += ["| claim | setting | norm | left - right | agents | difference [95% CI] | test | p (Holm) | verdict |",
                  "|---|---|---|---|---|---|---|---|---|", *las.claims_lines(rows)] if len(rows) else [pushes.ONE_AGENT]
        labels = list(dict.fromkeys(part["setting"]))
        lines += ["", "| norm | agent | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
        for (norm, kind), cells in part.groupby(["norm", "kind"], sort=False):
            text = {row.setting: pushes.format_interval(row) for row in cells.itertuples()}
            lines.append(f"| {norm} | {kind} | " + " | ".join(text.get(label, "") for label in labels) + " |")
        lines.append("")
    return "\n".join(lines)
