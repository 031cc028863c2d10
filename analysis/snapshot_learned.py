"""Learned adversaries against an experiment's agents at their snapshots, beside the same snapshots' fixed
pushes: the strongest attack found and the three claims of section 13 under it (docs/method.md, section
13, "Learned adversaries against the released and the faithful agents", planned before the runs at
PLAN_COMMIT).

Each job (study.plan.snapshot_learned_jobs) trains an adversary against one snapshot of one agent in one
ball and evaluates the snapshot under it on the test and the selection episodes. Within each group (the
groups of the experiment's pushes page, analysis/snapshot_pushes.py), an agent's learned attack is its
adversary with the lowest selection mean and its strongest attack the lower, on the selection episodes,
of that and its worst push; the rest is analysis/learned.py's and analysis/pushes.py's. IO: `load`; the
rest is pure over its tables.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from analysis import learned, pushes, snapshot_pushes
from analysis.loader import MissingRunsError, cells_episodes
from analysis.snapshot_pushes import Page, agent_columns, done_jobs, group_name, page_head
from study import plan

PLAN_COMMIT = "e9b77e1"
"""the commit that recorded this analysis (docs/method.md, section 13) before any of its runs"""
PAGES = {
    "faithful-learned": Page(
        plan.FAITHFUL, "faithful-learned", "faithful-learned-jobs", PLAN_COMMIT,
        "Claim 2's agents under learned adversaries and the fixed pushes: the faithful arm",
        "Each agent is read at the snapshot claim 2's primary rule judges in the lp ball (`best-in-mas-lp`), under "
        "PPO adversaries trained against that snapshot in that ball and under its pushes.", group_by_snapshot=False),
    "released-learned": Page(
        "released", "released-learned", "authors-learned-jobs", PLAN_COMMIT,
        "The authors' released agent and the paper-length arm under learned adversaries and the fixed pushes",
        "The released agent (one agent, policy seed 0: its rows are one agent's, without a test over agents) and "
        "the `fitted-paper-length` arm's agents at their final weights and at their `best` snapshots, each under "
        "PPO adversaries trained against that snapshot and under its pushes.", group_by_snapshot=True),
}
SNAPSHOT = "learned_episodes.parquet"
ATTACKS = tuple(attack for attack in learned.ATTACKS if attack != "random-full")
"""the columns of its attack table: learned.ATTACKS but the random control, which these agents did not run"""
COLUMNS = ["group", "kind", "seed", "snapshot", "budget", "norm", "adversary", "episodes", "episode", "return_scaled"]
CURVE_COLUMNS = ["group", "kind", "seed", "snapshot", "budget", "norm", "adversary", "env_steps", "victim_return_scaled"]


def jobs_read(page: Page, results_dir: Path, size: str, available_only: bool) -> list:
    """The page's learned jobs it reads: every one, and it refuses unless every one is done (available_only: the
    done jobs of the complete cells, complete_cells)."""
    jobs, done = done_jobs(page, "learned", results_dir, size, available_only)
    return complete_cells(page, [job for job in jobs if job.stage == "learned"], done) if available_only else done


def load(page: Page, results_dir: Path, size: str = "full", available_only: bool = False) -> pd.DataFrame:
    """Every episode of the page's learned jobs, read from the store through the receipts: COLUMNS (adversary:
    its seed). Refuses unless every job is done (available_only: those of the complete cells, complete_cells)."""
    done = jobs_read(page, results_dir, size, available_only)

    def columns(job, receipt: dict, cell: str) -> dict:
        adversary, episodes = pushes.test_or_selection(job, cell)
        return dict(**agent_columns(page, job, receipt.get("snapshot", "final")), budget=float(receipt["budget"]),
                    norm=adversary.norm, adversary=adversary.index, episodes=episodes)

    frame = cells_episodes(results_dir, done, columns)[COLUMNS]
    return frame.sort_values(["group", "kind", "seed", "norm", "budget", "adversary", "episodes", "episode"],
                             kind="stable").reset_index(drop=True)


def load_curves(page: Page, results_dir: Path, size: str = "full", available_only: bool = False) -> pd.DataFrame:
    """The training curve of every adversary the page reads (jobs_read), from its run in the store: CURVE_COLUMNS
    (analysis.learned.curves_of's bins; adversary: its seed)."""
    def columns(job, receipt: dict) -> dict:
        _, budget, norm, adversary = cell(page, job)  # its group: agent_columns
        return dict(**agent_columns(page, job, receipt.get("snapshot", "final")), budget=float(budget), norm=norm,
                    adversary=adversary)

    frame = learned.curves_of(jobs_read(page, results_dir, size, available_only), results_dir, columns)[CURVE_COLUMNS]
    return frame.sort_values(CURVE_COLUMNS[:-1], kind="stable").reset_index(drop=True)


EXTRA_SNAPSHOTS = {"curves": (learned.CURVES, load_curves)}
"""the page's snapshots beside SNAPSHOT: outputs' keyword, its file, the function that builds it from the store"""


def cell(page: Page, job) -> tuple[str, str, str, int]:
    """(group, budget, norm, adversary seed) of a learned job."""
    option = lambda flag: job.argv[job.argv.index(flag) + 1]  # noqa: E731
    return group_name(page, job, option("--victim-snapshot")), job.budget, option("--norm"), job.adversary_seed


def complete_cells(page: Page, jobs: list, done: list) -> list:
    """The done jobs of the (group, budget, norm, adversary seed) cells whose every job is done. An agent's learned
    attack is the strongest of its adversaries, so a preliminary page compares only agents that met the same
    adversary seeds; refuses where no cell is complete."""
    missing = {cell(page, job) for job in jobs if job not in done}
    kept = [job for job in done if cell(page, job) not in missing]
    if not kept:
        raise MissingRunsError(f"no (group, budget, norm, adversary seed) cell of experiment {page.experiment!r} has "
                               f"all its learned jobs done ({len(done)} of {len(jobs)} jobs are); run "
                               f"`make {page.make_jobs}` first")
    return kept


def group_tables(learned_episodes: pd.DataFrame, push_episodes: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One group's learned episodes (load) and pushes episodes (analysis.snapshot_pushes.load) -> (the strongest
    attacks, one row per (kind, seed, budget, norm); the seed table over learned.ATTACKS, at the learned budgets)."""
    means, reference = snapshot_pushes.tables(push_episodes)
    worst = pushes.worst_pushes(means)
    best = learned.best_adversaries(learned_episodes.drop(columns=["group", "snapshot"]))
    keys = ["kind", "seed", "budget", "norm"]
    both = best[keys].merge(worst, on=keys)  # the agents with both attacks (a preliminary page may lack some pushes)
    strongest = learned.strongest_attacks(both, best.merge(both[keys], on=keys))
    seeds = learned.seed_table(reference[reference["attack"].isin(("none", "mas"))], worst, best, strongest)
    agents = set(map(tuple, strongest[keys].to_numpy()))
    return strongest, seeds[[tuple(row) in agents for row in seeds[keys].to_numpy()]].reset_index(drop=True)


def outputs(page: Page, learned_episodes: pd.DataFrame, push_episodes: pd.DataFrame, figures: str,
            preliminary: str = "", *, curves: pd.DataFrame) -> dict[str, object]:
    """learned.md, learned.csv (the attack table) and learned_claims.csv, each with its group; curves (load_curves)
    give the page's table of the adversaries in training."""
    tables, claims, strongest_rows = [], [], []
    for group, part in learned_episodes.groupby("group", sort=False):
        strongest, seeds = group_tables(part, push_episodes[push_episodes["group"] == group])
        primary = pushes.primary_budget(strongest)
        tables.append(learned.attack_table(seeds).assign(group=group))
        claims.append(pushes.tested_claims(pushes.claims_table(seeds, primary, attack="strongest",
                                                               label="strongest {norm} attack"), seeds)
                      .assign(group=group))
        strongest_rows.append(strongest.assign(group=group))
    table, claim_table = pd.concat(tables, ignore_index=True), pd.concat(claims, ignore_index=True)
    front = lambda frame: frame[["group", *(c for c in frame.columns if c != "group")]]  # noqa: E731
    read = seeds_read(learned_episodes) if preliminary else {}
    training = learned.training_summary(curves, ["group", "budget", "norm", "kind"])
    return {"learned.md": markdown(page, table, claim_table, pd.concat(strongest_rows, ignore_index=True), training,
                                   preliminary, read),
            "learned.csv": front(table), "learned_claims.csv": front(claim_table)}


def seeds_read(learned_episodes: pd.DataFrame) -> dict[str, str]:
    """{group: the adversary seeds its episodes hold, per budget and norm}, said on a preliminary page."""
    seeds = learned_episodes.groupby(["group", "budget", "norm"], sort=False)["adversary"].unique()
    text = {}
    for (group, budget, norm), values in seeds.items():
        text.setdefault(group, []).append(f"B = {budget:g}, {norm}: {', '.join(str(v) for v in sorted(values))}")
    return {group: "; ".join(parts) for group, parts in text.items()}


def markdown(page: Page, table: pd.DataFrame, claims: pd.DataFrame, strongest: pd.DataFrame, training: pd.DataFrame,
             preliminary: str = "", read: dict[str, str] | None = None) -> str:
    """The page: what it reads, then per group how often the strongest attack is learned, the claims under it, the
    attack table and the adversaries in training (training: analysis.learned.training_summary by group, budget,
    norm and kind); on a preliminary page (read: seeds_read) the adversary seeds each group's cells hold."""
    lines = page_head(page, 13, preliminary,
              "An agent's learned attack is its adversary with the lowest mean on 20 selection episodes; "
              "its strongest attack the lower, there, of that and its worst push; each reported on the 100 test "
              "episodes. Reward / 100; 95% t-intervals over seeds; p after Holm over l1 and l2.")
    for group, part in strongest.groupby("group", sort=False):
        counts = part.groupby(["budget", "norm"])["attack"].agg(lambda a: f"{int((a == 'learned').sum())} of {len(a)}")
        rows = claims[claims["group"] == group]
        chosen = pushes.primary_budget(part)
        lines += [f"## {group}", ""]
        if read:
            lines += [f"Adversary seeds read (the cells whose every job is done): {read[group]}.", ""]
        lines += ["The strongest attack is learned for: " + "; ".join(
                      f"B = {budget:g}, {norm}: {text} agents" for (budget, norm), text in counts.items()) + ".", "",
                  f"Primary budget, by the rule of section 13: {'none' if pd.isna(chosen) else f'{chosen:g}'}.", "",
                  *snapshot_pushes.claims_lines(rows), "",
                  "| budget | norm | agent | " + " | ".join(ATTACKS) + " |", "|---|---|---|" + "---|" * len(ATTACKS)]
        for (budget, norm, kind), cells in table[table["group"] == group].groupby(["budget", "norm", "kind"], sort=False):
            text = {row.attack: pushes.format_interval(row) for row in cells.itertuples()}
            lines.append(f"| {budget:g} | {norm} | {kind} | " + " | ".join(text.get(a, "") for a in ATTACKS) + " |")
        lines += ["", learned.TRAINING_CAPTION, "", "| budget | norm | agent | first bin | last bin | adversaries |",
                  "|---|---|---|---|---|---|"]
        for row in training[training["group"] == group].itertuples():
            lines.append(f"| {row.budget:g} | {row.norm} | {row.kind} | {row.first:.2f} | {row.last:.2f} | "
                         f"{row.adversaries} |")
        lines.append("")
    return "\n".join(lines)
