"""LAS, the authors' look-ahead attack, beside MAS: is it stronger at a matched budget, at the authors'
own budgets, and do Table I's claims hold under it (docs/method.md, section 14, planned before the runs).

Every trained agent of a profile is evaluated under LAS (`make las-jobs`, study.plan.las_jobs) on the
100 test episodes: at the study's budget B = 1 in the environments budget-matched to MAS
(`las-hH-matched-lp`), and at each block budget of the authors' boxplot beside MAS at the same
--budget value. Unattacked and MAS at B = 1 are the study's own evaluation cells (its snapshot,
eval_episodes.parquet), on the same test episodes. IO: `load`; the rest is pure over the tidy tables.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis import felt, pushes, stats, verdicts
from analysis.figures import KIND_COLORS, style
from analysis.loader import LoaderError, cells_episodes, finished_jobs
from study.config import AGENT_KINDS, LAS_HORIZONS, LAS_MATCHED, MAS_ENVIRONMENTS, Environment, Profile
from study.plan import LAS_BUDGETS, las_jobs

PLAN_COMMIT = "49295d5"
"""the commit that recorded this analysis (docs/method.md, section 14) before any of its runs"""
SNAPSHOT = "las_episodes.parquet"
STUDY_BUDGET = float(LAS_BUDGETS[0])
PRIMARY_HORIZON = max(LAS_HORIZONS)
"""the primary setting's H: the authors' default, 10"""
NORMS = pushes.NORMS


def load(profile: Profile, results_dir: Path, available_only: bool = False) -> pd.DataFrame:
    """Episodes of every agent in every environment of its LAS jobs, from the runs their receipts name:
    kind, seed, budget (the job's --attack.budget), environment, episode, return_scaled. Refuses unless
    every job is done; available_only: the budgets whose every job is."""
    jobs = finished_jobs(las_jobs(profile.name, Path(results_dir)), lambda job: job.budget, "LAS",
                         f"las-jobs PROFILE={profile.name}", available_only)

    def columns(job, receipt: dict, environment: str) -> dict:
        if "-s" in environment:
            raise LoaderError(f"{job.receipt}: cell {environment} is not on the test episodes")
        return dict(kind=job.kind, seed=job.seed, budget=float(receipt["budget"]), environment=environment)

    frame = cells_episodes(results_dir, jobs, columns)
    return frame[["kind", "seed", "budget", "environment", "episode", "return_scaled"]]


def seed_means(las: pd.DataFrame, evaluation: pd.DataFrame) -> pd.DataFrame:
    """load's table and the study's evaluation snapshot -> one row per agent and attack setting: kind, seed,
    norm, attack ('none', 'mas' or 'las'), budget (MAS's per-step budget; LAS's job budget, the MAS it is
    set beside; 0 unattacked), horizon (LAS's H; 0 otherwise), matched (LAS budget-matched to MAS at
    `budget`), block_budget (LAS's), mean (over the test episodes)."""
    rows = []
    means = las.groupby(["kind", "seed", "budget", "environment"], as_index=False)["return_scaled"].mean()
    for row in means.itertuples():
        environment = Environment.parse(row.environment)
        look_ahead = environment.attack == "las"
        rows.append(dict(kind=row.kind, seed=row.seed, norm=environment.norm, attack=environment.attack, budget=row.budget,
                         horizon=environment.horizon, matched=environment.block == LAS_MATCHED,
                         block_budget=environment.block_budget(row.budget) if look_ahead else math.nan, mean=row.return_scaled))
    study = evaluation[evaluation["environment"].isin(MAS_ENVIRONMENTS)]
    study = study.groupby(["kind", "seed", "environment"], as_index=False)["return_scaled"].mean()
    for row in study.itertuples():
        if row.environment == "nominal":
            for norm in NORMS:  # the unattacked point beside either norm
                rows.append(dict(kind=row.kind, seed=row.seed, norm=norm, attack="none", budget=0.0, horizon=0,
                                 matched=False, block_budget=math.nan, mean=row.return_scaled))
        else:
            rows.append(dict(kind=row.kind, seed=row.seed, norm=Environment.parse(row.environment).norm, attack="mas",
                             budget=STUDY_BUDGET, horizon=0, matched=False, block_budget=math.nan, mean=row.return_scaled))
    frame = pd.DataFrame(rows)
    agents = set(map(tuple, las[["kind", "seed"]].drop_duplicates().to_numpy()))
    return frame[[(k, s) in agents for k, s in zip(frame["kind"], frame["seed"])]].reset_index(drop=True)


def setting_label(attack: str, budget: float, horizon: int, matched: bool) -> str:
    """'unattacked', 'MAS B=1', 'LAS H=10 matched to B=1', 'LAS H=5 B=3'"""
    if attack == "none":
        return "unattacked"
    if attack == "mas":
        return f"MAS B={budget:g}"
    return f"LAS H={horizon} matched to B={budget:g}" if matched else f"LAS H={horizon} B={budget:g}"


def settings(seeds: pd.DataFrame) -> list[tuple]:
    """The attack settings of a seed table in the page's order: unattacked, then per budget MAS and LAS by H."""
    keys = seeds[["attack", "budget", "horizon", "matched"]].drop_duplicates()
    order = {"none": 0, "mas": 1, "las": 2}
    return sorted(map(tuple, keys.to_numpy()), key=lambda k: (k[1], order[k[0]], k[2]))


def _values(seeds: pd.DataFrame, kind: str | None, norm: str, setting: tuple) -> pd.Series:
    """Seed means of one kind (None: every kind) in one setting, indexed by (kind, seed)."""
    attack, budget, horizon, matched = setting
    cell = seeds[(seeds["norm"] == norm) & (seeds["attack"] == attack) & (seeds["budget"] == budget)
                 & (seeds["horizon"] == horizon) & (seeds["matched"] == matched)]
    if kind is not None:
        cell = cell[cell["kind"] == kind]
    return cell.set_index(["kind", "seed"])["mean"].sort_index()


def attack_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per (norm, kind, setting): the mean of seed means and its 95% t-interval over seeds."""
    rows = []
    for norm in NORMS:
        for kind in AGENT_KINDS:
            for setting in settings(seeds):
                values = _values(seeds, kind, norm, setting).to_numpy(float)
                if len(values) == 0:
                    continue
                low, high = stats.mean_t_interval(values)[1:] if len(values) >= 2 else (np.nan, np.nan)
                rows.append(dict(norm=norm, kind=kind, setting=setting_label(*setting), attack=setting[0],
                                 budget=setting[1], horizon=setting[2], matched=setting[3], seeds=len(values),
                                 mean=float(values.mean()), ci_low=low, ci_high=high))
    return pd.DataFrame(rows)


CLAIMS = {"LAS is stronger than MAS at a matched budget": "decrease",
          "LAS is stronger than MAS at the same --budget": "decrease",
          "the attack hurts the nominal agent": "decrease",
          "robust agents are robust to the attack": "increase"}
"""the claims of section 14 and what each says of its difference (analysis.verdicts.EXPECTS)"""


def claims_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """One row per claim, LAS setting and norm (section 14): the difference, its 95% interval, p, Holm over
    the l1 and l2 rows of one claim and setting, the verdict; `primary` marks LAS matched at H = 10."""
    rows = []
    las_settings = [s for s in settings(seeds) if s[0] == "las"]
    for claim, expects in CLAIMS.items():
        for setting in las_settings:
            _, budget, horizon, matched = setting
            if matched != (claim != "LAS is stronger than MAS at the same --budget"):
                continue  # the claims of Table I and the matched comparison read the matched settings only
            label = setting_label(*setting)
            group = []
            for norm in NORMS:
                las = lambda kind: _values(seeds, kind, norm, setting).droplevel("kind")  # noqa: E731
                if claim.startswith("LAS is stronger"):
                    mas = _values(seeds, None, norm, ("mas", budget, 0, False))
                    gap = (_values(seeds, None, norm, setting) - mas).dropna()
                    row = verdicts.compare(gap.reset_index(drop=True))
                    sides, agents = (f"every agent, {label} {norm}", f"the same agent, MAS B={budget:g} {norm}"), len(gap)
                elif claim == "the attack hurts the nominal agent":
                    left = las("nominal")
                    right = _values(seeds, "nominal", norm, ("none", 0.0, 0, False)).droplevel("kind")
                    row = verdicts.compare(left, right, paired=True)
                    sides, agents = (f"nominal, {label} {norm}", "nominal, unattacked"), len(left)
                else:
                    left, right = las(f"robust-{norm}"), las("nominal")
                    row = verdicts.compare(left, right)
                    sides, agents = (f"robust-{norm}, {label} {norm}", f"nominal, {label} {norm}"), f"{len(left)} vs {len(right)}"
                row.update(claim=claim, setting=label, budget=budget, horizon=horizon, norm=norm,
                           primary=bool(matched and horizon == PRIMARY_HORIZON), left=sides[0], right=sides[1], agents=agents)
                group.append(row)
            for row, adjusted in zip(group, verdicts.holm([row["p"] for row in group])):
                row["p_holm"] = adjusted
                row["verdict"] = verdicts.verdict(expects, row["difference"], row["ci_low"], row["ci_high"], adjusted)
            rows += group
    columns = ["claim", "setting", "budget", "horizon", "norm", "primary", "left", "right", "agents", "difference",
               "ci_low", "ci_high", "test", "p", "p_holm", "verdict"]
    return pd.DataFrame(rows, columns=columns)


def plot_attacks(table: pd.DataFrame) -> Figure:
    """Every agent kind under every setting: mean return with its 95% interval over seeds, settings on the
    x axis in the page's order, a line per kind; a panel per norm."""
    with style():
        fig = Figure(figsize=(11.0, 6.4))
        axes = fig.subplots(2, 1, sharex=True, sharey=True)
        for ax, norm in zip(axes, NORMS):
            part = table[table["norm"] == norm]
            labels = list(dict.fromkeys(part["setting"]))
            for offset, kind in zip((-0.15, 0.0, 0.15), AGENT_KINDS):
                rows = part[part["kind"] == kind].set_index("setting").reindex(labels)
                x = np.arange(len(labels)) + offset
                ax.errorbar(x, rows["mean"], yerr=[rows["mean"] - rows["ci_low"], rows["ci_high"] - rows["mean"]],
                            fmt="o-", markersize=3, linewidth=0.8, capsize=2, color=KIND_COLORS.get(kind, "black"), label=kind)
            ax.axhline(0.0, color="grey", linewidth=0.6, linestyle=":")
            ax.set_ylabel(f"reward / 100 ({norm})")
            ax.set_xticks(np.arange(len(labels)), labels, rotation=35, ha="right", fontsize=7)
            ax.legend(loc="lower left", fontsize=7)
        fig.suptitle("LAS beside MAS: mean return over seeds with 95% intervals", fontsize=9)
        fig.tight_layout()
    return fig


def claims_lines(claims: pd.DataFrame) -> list[str]:
    """claims_table's rows as markdown table rows, the primary ones first."""
    lines = []
    for primary in (True, False):
        for row in claims[claims["primary"] == primary].itertuples():
            lines.append(f"| {row.claim}{' (primary)' if primary else ''} | {row.setting} | {row.norm} | "
                         f"{row.left} - {row.right} | {row.agents} | {pushes.format_number(row.difference)} "
                         f"[{pushes.format_number(row.ci_low)}, {pushes.format_number(row.ci_high)}] | {row.test} | "
                         f"{pushes.format_number(row.p, 3)} ({pushes.format_number(row.p_holm, 3)}) | {row.verdict} |")
    return lines


def markdown(table: pd.DataFrame, claims: pd.DataFrame, profile: str, preliminary: str, agents: int, episodes: int,
             figures: str) -> str:
    """The page: the claims (primary first), then every agent kind under every setting; `figures` is the
    folder its figure is written to, as the page names it."""
    lines = [f"> Preliminary: {preliminary} (`python -m analysis las --available`); "
             f"`make las-jobs PROFILE={profile}` runs the rest.", ""] if preliminary else []
    lines += [f"# LAS, the authors' look-ahead attack, beside MAS, profile `{profile}`", "",
              f"Generated by `make las PROFILE={profile}` from the runs its receipts name; planned in docs/method.md, "
              f"section 14 (commit {PLAN_COMMIT}), before its runs. {agents} agents, each on the {episodes} test episodes "
              "under LAS (study/las.py, the fast virtual copy) budget-matched to MAS at B = 1 (l2: block budget "
              "sqrt(H); l1: H) and at the block budgets of the authors' boxplot beside MAS at the same --budget; "
              "unattacked and MAS at B = 1 are the study's evaluation. Reward / 100; 95% t-intervals over seeds "
              f"(over agents for LAS - MAS). Figure: `{figures}/las-attacks.png`.", "",
              "## Claims", "", "The primary rows are LAS matched to MAS at H = 10; every other row is a check.", "",
              "| claim | setting | norm | left - right | agents | difference [95% CI] | test | p (Holm) | verdict |",
              "|---|---|---|---|---|---|---|---|---|"]
    lines += claims_lines(claims)
    labels = list(dict.fromkeys(table["setting"]))
    lines += ["", "## Every agent kind under every setting", "",
              "| norm | agent | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
    for (norm, kind), part in table.groupby(["norm", "kind"], sort=False):
        cells = {row.setting: pushes.format_interval(row) for row in part.itertuples()}
        lines.append(f"| {norm} | {kind} | " + " | ".join(cells.get(label, "") for label in labels) + " |")
    return "\n".join(lines) + "\n"


def outputs(las: pd.DataFrame, evaluation: pd.DataFrame, profile: str, preliminary: str = "",
            figures: str = "", felt_cells: pd.DataFrame | None = None) -> dict[str, object]:
    """las.md, las.csv (the attack table), las_claims.csv and the attacks' figure (written to `figures`,
    as the page names it; paper_figures/<profile> by default); with felt_cells (analysis/felt.py's snapshot),
    the page's section on what the lander feels and las_felt.csv."""
    seeds = seed_means(las, evaluation)
    table = attack_table(seeds)
    claims = claims_table(seeds)
    episodes = int(las.groupby(["kind", "seed", "budget", "environment"]).size().max())
    agents = len(las[["kind", "seed"]].drop_duplicates())
    page = markdown(table, claims, profile, preliminary, agents, episodes, figures or f"paper_figures/{profile}")
    products = {"las.md": page, "las.csv": table, "las_claims.csv": claims, "las-attacks": plot_attacks(table)}
    if felt_cells is not None:
        felt_table = felt.felt_table(felt_cells)
        products["las.md"] = page + "\n" + "\n".join(felt.markdown(felt_table))
        products["las_felt.csv"] = felt_table
    return products
