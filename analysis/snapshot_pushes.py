"""Are the agents claim 2 calls robust robust to the worst push of the same ball? The faithful arm's
agents under the fixed pushes (docs/method.md, section 13, "The faithful arm's agents under the
pushes", planned before the runs at commit PLAN_COMMIT).

Each agent of the faithful arm is read at the snapshot claim 2's primary rule judges in the lp ball
(study.plan.faithful_push_victims) under the 16 lp pushes and MAS-lp at each budget, on the test and
the selection episodes; its unattacked cell is the faithful evaluation of the same snapshot. The worst
push, the primary budget's rule, the claims and their verdicts are analysis/pushes.py's, over these
agents. IO: `load`; the rest is pure over its table.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pandas as pd

from analysis import pushes
from analysis.loader import MissingRunsError, cells_episodes, evaluation_episodes
from study import plan, tracking
from study.config import AGENT_KINDS, Environment

PLAN_COMMIT = "7867369"
"""the commit that recorded this analysis (docs/method.md, section 13) before any of its runs"""
SNAPSHOT = "pushes_episodes.parquet"
ATTACKS = ("none", "mas", "worst-push")
"""the columns of its attack table: unattacked, MAS, the worst push (no random control is run)"""
COLUMNS = ["kind", "seed", "snapshot", "budget", "norm", "attack", "direction", "episodes", "episode", "return_scaled"]


def pushes_jobs(results_dir: Path, size: str = "full") -> list:
    return [job for job in plan.faithful_jobs(Path(results_dir), size) if job.stage == "pushes"]


def load(results_dir: Path, size: str = "full", available_only: bool = False) -> pd.DataFrame:
    """Every episode of the faithful agents' pushes jobs and of their snapshots' unattacked evaluations,
    read from the store through the receipts: COLUMNS, attack 'push', 'mas' or 'none' (budget NaN),
    direction -1 where it is not a push. Refuses unless every job is done (available_only: those that are)."""
    jobs = pushes_jobs(results_dir, size)
    done = [job for job in jobs if job.receipt.exists()]
    if not done or (len(done) < len(jobs) and not available_only):
        raise MissingRunsError(f"{len(done)} of the {len(jobs)} pushes jobs of experiment {plan.FAITHFUL!r} are done; "
                               f"run `make {plan.FAITHFUL}-pushes-jobs` first (or look at those with --available)")

    def columns(job, receipt: dict, cell: str) -> dict:
        environment, episodes = pushes.test_or_selection(job, cell)
        return dict(kind=job.kind, seed=job.seed, snapshot=receipt["snapshot"], budget=float(receipt["budget"]),
                    norm=environment.norm, attack=environment.attack,
                    direction=environment.index if environment.attack == "push" else -1, episodes=episodes)

    frames = [cells_episodes(results_dir, done, columns)]
    evaluations = {(job.name, job.receipt.stem): job for job in plan.faithful_jobs(Path(results_dir), size)
                   if job.stage == "evaluate"}  # a snapshot's evaluation receipt is evaluate/<agent>/<snapshot>.json
    store = tracking.client(results_dir)
    with tempfile.TemporaryDirectory() as tmp:
        for name, kind, seed, snapshot, norm in sorted(set(map(_victim, done))):
            evaluation = evaluations[(name, snapshot)]
            if not evaluation.receipt.exists():
                raise MissingRunsError(f"{evaluation.receipt} is missing: the unattacked cell of {name} at {snapshot}; "
                                       f"run `make {plan.FAITHFUL}-jobs` first")
            for _, _, frame in evaluation_episodes(store, evaluation, tmp, cells=("nominal",)):
                frames.append(frame[["episode", "return_scaled"]].assign(
                    kind=kind, seed=seed, snapshot=snapshot, budget=float("nan"), norm=norm, attack="none",
                    direction=-1, episodes="test"))
    frame = pd.concat(frames, ignore_index=True)[COLUMNS]
    return frame.sort_values(["kind", "seed", "norm", "attack", "budget", "direction", "episodes", "episode"],
                             kind="stable").reset_index(drop=True)


def _victim(job) -> tuple[str, str, int, str, str]:
    """(agent, kind, seed, snapshot, norm) of a pushes job, from its argv (its first environment is MAS)."""
    argv = list(job.argv)
    mas = Environment.parse(argv[argv.index("--environments") + 1])
    return job.name, job.kind, job.seed, argv[argv.index("--snapshot") + 1], mas.norm


def tables(episodes: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """load's table -> (direction_means of analysis/pushes.py, its seed table: one row per (kind, seed,
    budget, norm, attack of ATTACKS), the agent's mean over the test episodes)."""
    pushed = episodes[episodes["attack"] == "push"]
    means = pushes.direction_means(pushed.drop(columns=["snapshot", "attack"]))
    worst = pushes.worst_pushes(means)
    test = episodes[episodes["episodes"] == "test"]
    mas = test[test["attack"] == "mas"].groupby(["kind", "seed", "budget", "norm"], as_index=False)["return_scaled"].mean()
    unattacked = test[test["attack"] == "none"].groupby(["kind", "seed", "norm"], as_index=False)["return_scaled"].mean()
    reference = [mas.assign(attack="mas")]
    for budget in sorted(set(worst["budget"])):  # the unattacked point beside every budget
        reference.append(unattacked.assign(budget=budget, attack="none"))
    reference = pd.concat(reference, ignore_index=True).rename(columns={"return_scaled": "mean"})
    return means, pushes.seed_table(worst, reference)


def outputs(episodes: pd.DataFrame, figures: str = "paper_figures/faithful", preliminary: str = "") -> dict[str, object]:
    """pushes.md, pushes.csv (the attack table), pushes_claims.csv, pushes_directions.csv and both figures."""
    means, seeds = tables(episodes)
    worst = pushes.worst_pushes(means)
    table = pushes.attack_table(seeds)
    primary = pushes.primary_budget(worst)
    claims = pushes.claims_table(seeds, primary)
    directions = pushes.direction_table(means)
    return {"pushes.md": markdown(table, claims, worst, primary, figures, preliminary), "pushes.csv": table,
            "pushes_claims.csv": claims, "pushes_directions.csv": directions,
            "pushes-attacks": pushes.plot_attacks(table, ATTACKS[1:]), "pushes-directions": pushes.plot_directions(directions)}


def markdown(table: pd.DataFrame, claims: pd.DataFrame, worst: pd.DataFrame, primary: float, figures: str,
             preliminary: str = "") -> str:
    """The page: what it reads, the claims at the primary budget and beside it, the attack table; `figures`
    names the folder of its figures."""
    counts = worst.groupby(["budget", "norm", "kind"]).size()
    lines = ["# Claim 2's agents under the fixed pushes: the faithful arm", ""]
    if preliminary:
        lines += [f"**Preliminary:** {preliminary}", ""]
    lines += [f"The analysis of docs/method.md, section 13 (\"The faithful arm's agents under the pushes\"), fixed at "
              f"commit {PLAN_COMMIT} before its first run. Each agent is read at the snapshot claim 2's primary rule "
              "judges in the lp ball (`best-in-mas-lp`), under the 16 lp pushes and MAS-lp; its worst push is chosen "
              "on 20 selection episodes and reported on the 100 test episodes; unattacked is the same snapshot's "
              "evaluation. Reward / 100; 95% t-intervals over seeds; p after Holm over l1 and l2. Figures: "
              f"`{figures}/pushes-attacks.png`, `{figures}/pushes-directions.png`.", "",
              "Agents per budget and norm: " + "; ".join(
                  f"B = {budget:g}, {norm}: " + ", ".join(f"{kind} {int(counts.get((budget, norm, kind), 0))}"
                                                         for kind in AGENT_KINDS if (budget, norm, kind) in counts)
                  for budget, norm in dict.fromkeys((b, n) for b, n, _ in counts.index)) + ".", "",
              f"Primary budget, by the rule of section 13: {'none' if pd.isna(primary) else f'{primary:g}'}.", "",
              "## Claims", "", *pushes.claims_markdown(claims), "",
              "## Every agent kind under every attack of the budget", "",
              "| budget | norm | agent | unattacked | MAS | worst push |", "|---|---|---|---|---|---|"]
    for (budget, norm, kind), part in table.groupby(["budget", "norm", "kind"], sort=False):
        cells = {row.attack: pushes.format_interval(row) for row in part.itertuples()}
        lines.append(f"| {budget:g} | {norm} | {kind} | " + " | ".join(cells.get(a, "") for a in ATTACKS) + " |")
    return "\n".join(lines) + "\n"
