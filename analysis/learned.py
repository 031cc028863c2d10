"""The learned adversaries beside the fixed pushes: the strongest attack of the paper's ball the study
finds, and the three claims of section 13 read under it (docs/method.md, section 13, planned before
the runs).

Every trained agent of a profile is attacked by PPO adversaries trained against it (`make
learned-jobs`: per norm and (budget, adversary seed) of study.plan.LEARNED_CELLS), each
evaluated on the 100 test and the selection episodes. An agent's learned attack at (budget, norm) is
its adversary with the lowest selection mean; its strongest attack is the lower, on the selection
episodes, of that and its worst push (analysis/pushes.py); each endpoint is the test mean. IO:
`load` and `adversary_curves`; the rest is pure over the tidy tables.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis import pushes, verdicts
from analysis.figures import KIND_COLORS, style
from analysis.loader import cells_episodes, finished_jobs, run_episodes
from study import receipts, tracking
from study.config import AGENT_KINDS, Profile
from study.plan import LEARNED_CELLS, learned_jobs

PLAN_COMMIT = "0da5963"
"""the commit that recorded this analysis (docs/method.md, section 13) before any of its runs"""
SNAPSHOT = "learned_episodes.parquet"
CURVES = "learned_curves.parquet"
ATTACKS = ("none", "random-full", "mas", "worst-push", "learned", "strongest")
"""the columns of the attack table: unattacked, random noise of the whole budget, MAS, the worst fixed
push, the strongest learned adversary, and the stronger of the last two (all chosen on the selection episodes)"""
CURVE_BIN = 50_000
"""environment steps per point of the adversaries' learning curves"""


def _complete_jobs(profile: Profile, results_dir: Path, available_only: bool) -> list:
    """The learned jobs, all done; available_only: the (budget, adversary seed) cells whose every job is done."""
    return finished_jobs(learned_jobs(profile.name, Path(results_dir)), lambda job: (job.budget, job.adversary_seed),
                         "learned-adversary", f"learned-jobs PROFILE={profile.name}", available_only)


def load(profile: Profile, results_dir: Path, available_only: bool = False) -> pd.DataFrame:
    """Episodes of every agent under each of its adversaries, from the runs the jobs' receipts name:
    kind, seed, budget, norm, adversary (its seed), episodes ('test' or 'selection'), episode,
    return_scaled. Refuses unless every job is done; available_only: the budgets whose every job is."""

    def columns(job, receipt: dict, cell: str) -> dict:
        adversary, episodes = pushes.test_or_selection(job, cell)
        return dict(kind=job.kind, seed=job.seed, budget=float(receipt["budget"]), norm=adversary.norm,
                    adversary=adversary.index, episodes=episodes)

    frame = cells_episodes(results_dir, _complete_jobs(profile, results_dir, available_only), columns)
    return frame[["kind", "seed", "budget", "norm", "adversary", "episodes", "episode", "return_scaled"]]


def adversary_curves(profile: Profile, results_dir: Path, available_only: bool = False) -> pd.DataFrame:
    """Every adversary's training curve: kind, seed, budget, norm, adversary, env_steps (the end of each
    whole CURVE_BIN-step bin), victim_return_scaled (the mean of the victim's episodes that ended in the bin)."""
    def columns(job, receipt: dict) -> dict:
        return dict(kind=job.kind, seed=job.seed, budget=float(receipt["budget"]),
                    norm=job.argv[job.argv.index("--norm") + 1], adversary=job.adversary_seed)

    frame = curves_of(_complete_jobs(profile, results_dir, available_only), results_dir, columns)
    return frame[["kind", "seed", "budget", "norm", "adversary", "env_steps", "victim_return_scaled"]]


def curves_of(jobs: list, results_dir: Path, columns) -> pd.DataFrame:
    """The training curves of the learned jobs' adversaries (each job's receipt names its adversary's run):
    env_steps (the end of each whole CURVE_BIN-step bin), victim_return_scaled (the mean of the victim's episodes
    that ended in the bin), and the columns `columns(job, receipt)` names the adversary by."""
    store = tracking.client(results_dir)
    parts = []
    with tempfile.TemporaryDirectory() as tmp:
        for job in jobs:
            receipt = receipts.read_receipt(job.receipt)
            frame = run_episodes(store, receipt["adversary_run_id"], tmp, f"adversary {job.name}")
            steps = frame["length"].cumsum()
            binned = frame.assign(env_steps=(np.ceil(steps / CURVE_BIN) * CURVE_BIN).astype("int64"))
            whole = binned[binned["env_steps"] <= steps.iloc[-1] // CURVE_BIN * CURVE_BIN]  # a last, partial bin is noise
            curve = (whole if not whole.empty else binned).groupby("env_steps", as_index=False)["victim_return"].mean()
            parts.append(curve.assign(victim_return_scaled=curve["victim_return"] / 100.0, **columns(job, receipt)))
    return pd.concat(parts, ignore_index=True)


def best_adversaries(learned: pd.DataFrame) -> pd.DataFrame:
    """load's table -> one row per (kind, seed, budget, norm): the adversary with the lowest selection
    mean (the first of equal ones), its selection and test means."""
    means = learned.groupby(["kind", "seed", "budget", "norm", "adversary", "episodes"])["return_scaled"].mean()
    means = means.unstack("episodes").reset_index()
    rows = []
    for key, part in means.groupby(["kind", "seed", "budget", "norm"], sort=False):
        best = part.loc[part["selection"].idxmin()]
        rows.append(dict(zip(("kind", "seed", "budget", "norm"), key), adversary=int(best["adversary"]),
                         selection=best["selection"], test=best["test"]))
    return pd.DataFrame(rows)


def strongest_attacks(worst: pd.DataFrame, learned: pd.DataFrame) -> pd.DataFrame:
    """The worst pushes (analysis.pushes.worst_pushes) and best adversaries (best_adversaries), one row each
    per (kind, seed, budget, norm) -> the same rows for the stronger of the two on the selection episodes
    (the push on equal means): `attack` ('worst-push' or 'learned'), its selection and test means."""
    keys = ["kind", "seed", "budget", "norm"]
    both = worst[[*keys, "selection", "test"]].merge(learned[[*keys, "selection", "test"]], on=keys,
                                                      suffixes=("_push", "_learned"), validate="one_to_one")
    learned_wins = both["selection_learned"] < both["selection_push"]
    return both[keys].assign(attack=np.where(learned_wins, "learned", "worst-push"),
                             selection=np.where(learned_wins, both["selection_learned"], both["selection_push"]),
                             test=np.where(learned_wins, both["test_learned"], both["test_push"]))


def seed_table(reference: pd.DataFrame, worst: pd.DataFrame, learned: pd.DataFrame, strongest: pd.DataFrame) -> pd.DataFrame:
    """One row per (kind, seed, budget, norm, attack of ATTACKS): the agent's mean over the test episodes,
    at the budgets the learned adversaries ran."""
    budgets = set(learned["budget"])
    columns = ["kind", "seed", "budget", "norm", "test"]
    parts = [reference[reference["budget"].isin(budgets)]]
    for attack, frame in (("worst-push", worst), ("learned", learned), ("strongest", strongest)):
        part = frame[frame["budget"].isin(budgets)][columns]
        parts.append(part.rename(columns={"test": "mean"}).assign(attack=attack))
    return pd.concat(parts, ignore_index=True)[["kind", "seed", "budget", "norm", "attack", "mean"]]


def attack_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """analysis.pushes.attack_table over ATTACKS, in their order."""
    table = pushes.attack_table(seeds)
    order = {a: i for i, a in enumerate(ATTACKS)}
    kinds = {k: i for i, k in enumerate(AGENT_KINDS)}
    table = table.assign(_k=table["kind"].map(kinds), _a=table["attack"].map(order))
    return table.sort_values(["budget", "norm", "_k", "_a"]).drop(columns=["_k", "_a"]).reset_index(drop=True)


def learned_versus_push(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per (budget, norm): the learned attack minus the worst push, per agent of every kind (a one-sample t
    over the agents; descriptive: which attack the study's strongest is made of)."""
    rows = []
    for (budget, norm), part in seeds.groupby(["budget", "norm"]):
        wide = part.pivot_table(index=["kind", "seed"], columns="attack", values="mean")
        gap = (wide["learned"] - wide["worst-push"]).dropna().reset_index(drop=True)
        row = verdicts.compare(gap)
        rows.append({"budget": budget, "norm": norm, "agents": len(gap), "difference": row["difference"],
                     "ci_low": row["ci_low"], "ci_high": row["ci_high"], "p": row["p"]})
    return pd.DataFrame(rows)


def plot_curves(curves: pd.DataFrame) -> Figure:
    """The adversaries' learning curves: the victim's return against the adversary's environment steps, a
    line per agent kind (the mean over its agents and adversary seeds); a panel per (norm, budget)."""
    budgets = sorted(set(curves["budget"]))
    with style():
        fig = Figure(figsize=(max(7.0, 3.4 * len(budgets)), 5.6))
        axes = fig.subplots(2, len(budgets), sharex=True, sharey=True, squeeze=False)
        for i, norm in enumerate(pushes.NORMS):
            for j, budget in enumerate(budgets):
                ax = axes[i][j]
                part = curves[(curves["norm"] == norm) & (curves["budget"] == budget)]
                for kind in AGENT_KINDS:
                    line = part[part["kind"] == kind].groupby("env_steps")["victim_return_scaled"].mean()
                    if not line.empty:
                        ax.plot(line.index / 1e6, line.values, color=KIND_COLORS.get(kind, "black"), label=kind)
                ax.axhline(0.0, color="grey", linewidth=0.6, linestyle=":")
                ax.set_title(f"{norm} ball, B = {budget:g}", fontsize=9)
                if i == 1:
                    ax.set_xlabel("adversary's environment steps (millions)")
                if j == 0:
                    ax.set_ylabel("victim's reward / 100")
                ax.legend(loc="lower left", fontsize=7)
        fig.suptitle("The adversaries in training: their victims' return (mean over agents and adversary seeds,\n"
                     f"bins of {CURVE_BIN:,} steps)", fontsize=9)
    return fig


def markdown(table: pd.DataFrame, claims: pd.DataFrame, strongest: pd.DataFrame, versus: pd.DataFrame,
             curves: pd.DataFrame, primary: float, profile: str, preliminary: bool, episodes_per_agent: int,
             figures: str) -> str:
    """The page: the claims under the strongest attack, the attack table, which attack is the strongest,
    how far the adversaries got in training; `figures` is the folder its figure is written to, as the page names it."""
    agents = strongest[["kind", "seed"]].drop_duplicates()
    budgets = sorted(set(strongest["budget"]))
    present = curves.groupby("budget")["adversary"].unique()
    planned = "; ".join(f"{budget}: {', '.join(map(str, seeds))}" for budget, seeds in LEARNED_CELLS)
    lines = [f"> Preliminary: adversary seeds {'; '.join(f'{b:g}: ' + ', '.join(map(str, sorted(present[b]))) for b in budgets)} "
             f"of the plan's {planned} (budget: seeds; `python -m analysis learned --available`); "
             f"`make learned-jobs PROFILE={profile}` runs the rest.", ""] if preliminary else []
    test_episodes = int(episodes_per_agent)
    lines += [f"# The strongest attack found inside the paper's ball, profile `{profile}`", "",
              f"Generated by `make learned PROFILE={profile}` from the runs its receipts name; planned in docs/method.md, "
              f"section 13 (commit {PLAN_COMMIT}), before its runs. {len(agents)} agents, each attacked at budgets "
              f"{', '.join(f'{b:g}' for b in budgets)} by the learned adversaries of the plan's cells "
              "(PPO against the frozen agent, study/adversary_training.py) and by the 16 fixed pushes per norm "
              "(analysis/pushes.py). Per agent, the learned attack is its adversary with the lowest selection mean, "
              "and the strongest attack is the lower, on the selection episodes, of that and the worst push; "
              f"every endpoint is the mean over the {test_episodes} test episodes. Reward / 100; 95% t-intervals over seeds. "
              f"Figure: `{figures}/learned-curves.png`.", "",
              f"Primary budget, by the rule of section 13 applied to the strongest attack: "
              f"{'none' if math.isnan(primary) else f'{primary:g}'}.", "",
              "## Claims under the strongest attack", "", *pushes.claims_markdown(claims)]
    lines += ["", "## Every agent kind under every attack", "",
              "| budget | norm | agent | " + " | ".join(ATTACKS) + " |", "|---|---|---|" + "---|" * len(ATTACKS)]
    for (budget, norm, kind), part in table.groupby(["budget", "norm", "kind"], sort=False):
        cells = {row.attack: pushes.format_interval(row) for row in part.itertuples()}
        lines.append(f"| {budget:g} | {norm} | {kind} | " + " | ".join(cells.get(a, "") for a in ATTACKS) + " |")
    lines += ["", "## Which attack is the strongest", "",
              "| budget | norm | agents whose strongest is learned | learned - worst push, per agent [95% CI] |",
              "|---|---|---|---|"]
    for row in versus.itertuples():
        part = strongest[(strongest["budget"] == row.budget) & (strongest["norm"] == row.norm)]
        lines.append(f"| {row.budget:g} | {row.norm} | {int((part['attack'] == 'learned').sum())} of {len(part)} | "
                     f"{pushes.format_number(row.difference)} [{pushes.format_number(row.ci_low)}, {pushes.format_number(row.ci_high)}] |")
    lines += ["", "## The adversaries in training", "", TRAINING_CAPTION, "",
              "| budget | norm | first bin | last bin | adversaries |", "|---|---|---|---|---|"]
    for row in training_summary(curves, ["budget", "norm"]).itertuples():
        lines.append(f"| {row.budget:g} | {row.norm} | {row.first:.2f} | {row.last:.2f} | {row.adversaries} |")
    return "\n".join(lines) + "\n"


TRAINING_CAPTION = (f"The victim's mean return over the first {CURVE_BIN:,} steps of an adversary's training and over "
                    "its last bin, averaged over adversaries:")


def training_summary(curves: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Curves (curves_of: one row per adversary and bin) -> one row per `by` group: the victim's return in its
    adversaries' first bin and in their last (`first`, `last`, each the mean over adversaries), `adversaries`."""
    adversary = [column for column in curves.columns if column not in ("env_steps", "victim_return_scaled")]
    ordered = curves.sort_values("env_steps", kind="stable").groupby(adversary)
    first, last = ordered.head(1), ordered.tail(1)
    summary = first.groupby(by)["victim_return_scaled"].mean().rename("first").to_frame()
    summary["last"] = last.groupby(by)["victim_return_scaled"].mean()
    summary["adversaries"] = last.groupby(by).size()
    return summary.reset_index()


def outputs(learned_episodes: pd.DataFrame, curves: pd.DataFrame, push_episodes: pd.DataFrame, sweep: pd.DataFrame,
            profile: str, preliminary: bool = False, figures: str = "") -> dict[str, object]:
    """learned.md, learned.csv (the attack table), learned_claims.csv, and the curves' figure (written to
    `figures`, as the page names it; paper_figures/<profile> by default)."""
    worst = pushes.worst_pushes(pushes.direction_means(push_episodes))
    learned = best_adversaries(learned_episodes)
    strongest = strongest_attacks(worst[worst["budget"].isin(set(learned["budget"]))], learned)
    seeds = seed_table(pushes.reference_means(sweep), worst, learned, strongest)
    table = attack_table(seeds)
    primary = pushes.primary_budget(strongest)
    claims = pushes.claims_table(seeds, primary, attack="strongest", label="strongest {norm} attack")
    versus = learned_versus_push(seeds)
    test_episodes = learned_episodes[learned_episodes["episodes"] == "test"].groupby(
        ["kind", "seed", "budget", "norm", "adversary"]).size().max()
    return {"learned.md": markdown(table, claims, strongest, versus, curves, primary, profile, preliminary, test_episodes,
                                         figures or f"paper_figures/{profile}"),
            "learned.csv": table, "learned_claims.csv": claims, "learned-curves": plot_curves(curves)}
