"""The fixed pushes: is MAS near the strongest attack of its budget, and are robust agents robust to
the paper's threat model or only to MAS? (docs/method.md, section 13, planned before the runs.)

Every trained agent of a profile is evaluated under the 32 pushes (16 directions on the unit sphere
of each norm, study.attack.push_direction) at each budget of PUSH_BUDGETS, on the 100 test episodes
and on the selection episodes (`make pushes-jobs`). An agent's worst push at (budget, norm) is the
direction with the lowest mean on its selection episodes; its endpoint is that direction's mean on
the test episodes. MAS, the random control and the unattacked environment come from the budget
sweep's table (sweep_episodes.parquet, the same test episodes). IO: `load`; the rest is pure over
the tidy tables.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis import stats, verdicts
from analysis.figures import KIND_COLORS, style
from analysis.loader import LoaderError, cells_episodes, finished_jobs
from study.config import AGENT_KINDS, PUSH_DIRECTIONS, SELECT_ENV_SEED, Environment, Profile
from study.plan import PUSH_BUDGETS, pushes_jobs

PLAN_COMMIT = "4597383"
"""the commit that recorded this analysis (docs/method.md, section 13) before any of its runs"""
BUDGETS = tuple(sorted(float(budget) for budget in PUSH_BUDGETS))
NORMS = ("l1", "l2")
INFEASIBLE_BUDGET = 1.0
"""from the action semantics: at B >= 1 the push (-1, 0) leaves no action that fires the main engine"""
SIDE_ENGINE_THRESHOLD = 0.5
"""gymnasium's LunarLanderContinuous fires a side engine only where the executed |a[1]| > 0.5 (and the
main engine only where a[0] > 0): a lateral push of at least 0.5 leaves no action that fires the
other side's engine"""
SNAPSHOT = "pushes_episodes.parquet"
ATTACKS = ("none", "random-full", "mas", "worst-push")
"""the columns of the attack table: unattacked, random noise of the whole budget, MAS, the worst push"""


def push_angle(direction: int) -> float:
    """The angle of push direction `direction` in degrees, from +main engine towards +lateral."""
    return 360.0 * direction / PUSH_DIRECTIONS


def test_or_selection(job, cell: str) -> tuple[Environment, str]:
    """A cell of a job's receipt (`push03-l1`, `push03-l1-s50000`) -> its environment and which
    episodes it ran: 'test' (seeds TEST_ENV_SEED + i) or 'selection' (SELECT_ENV_SEED + i)."""
    environment, _, env_seed = cell.partition("-s")
    if env_seed and int(env_seed) != SELECT_ENV_SEED:
        raise LoaderError(f"{job.receipt}: cell {cell} is neither the test nor the selection episodes")
    return Environment.parse(environment), "selection" if env_seed else "test"


def load(profile: Profile, results_dir: Path, available_only: bool = False) -> pd.DataFrame:
    """Episodes of every push of every agent and budget of the profile, from the runs the pushes'
    receipts name: kind, seed, budget, norm, direction, episodes ('test' or 'selection'), episode,
    return_scaled. Refuses unless every job is done; available_only: the budgets whose every job is."""
    jobs = finished_jobs(pushes_jobs(profile.name, Path(results_dir)), lambda job: job.budget, "pushes",
                         f"pushes-jobs PROFILE={profile.name}", available_only)

    def columns(job, receipt: dict, cell: str) -> dict:
        push, episodes = test_or_selection(job, cell)
        return dict(kind=job.kind, seed=job.seed, budget=float(receipt["budget"]), norm=push.norm,
                    direction=push.index, episodes=episodes)

    frame = cells_episodes(results_dir, jobs, columns)
    return frame[["kind", "seed", "budget", "norm", "direction", "episodes", "episode", "return_scaled"]]


def direction_means(pushes: pd.DataFrame) -> pd.DataFrame:
    """pushes (load's table) -> one row per (kind, seed, budget, norm, direction): the mean on the
    test episodes (`test`) and on the selection episodes (`selection`)."""
    means = pushes.groupby(["kind", "seed", "budget", "norm", "direction", "episodes"])["return_scaled"].mean()
    return means.unstack("episodes").reset_index()


def worst_pushes(means: pd.DataFrame) -> pd.DataFrame:
    """direction_means -> one row per (kind, seed, budget, norm): the direction with the lowest
    selection mean (the first of equal ones), its selection and test means, and the lowest test
    mean of any direction (`test_min`, what a choice on the test episodes would have reported)."""
    rows = []
    for key, part in means.groupby(["kind", "seed", "budget", "norm"], sort=False):
        worst = part.loc[part["selection"].idxmin()]
        rows.append(dict(zip(("kind", "seed", "budget", "norm"), key), direction=int(worst["direction"]),
                         selection=worst["selection"], test=worst["test"], test_min=part["test"].min()))
    return pd.DataFrame(rows)


def reference_means(sweep: pd.DataFrame) -> pd.DataFrame:
    """The sweep's episodes (analysis.sweep.load) -> seed means per (kind, seed, budget, norm, attack):
    MAS and random-full at each pushes budget, and the unattacked environment (budget 0) under both norms."""
    means = sweep.groupby(["kind", "seed", "budget", "attack", "norm"], as_index=False)["return_scaled"].mean()
    unattacked = means[means["budget"] == 0]
    rows = [means[means["budget"].isin(BUDGETS) & means["attack"].isin(("mas", "random-full"))]]
    for budget in BUDGETS:  # the unattacked point beside every budget and norm
        for norm in NORMS:
            rows.append(unattacked.assign(budget=budget, norm=norm, attack="none"))
    return pd.concat(rows, ignore_index=True).rename(columns={"return_scaled": "mean"})


def seed_table(worst: pd.DataFrame, reference: pd.DataFrame) -> pd.DataFrame:
    """One row per (kind, seed, budget, norm, attack of ATTACKS): the agent's mean over the test episodes."""
    pushed = worst[["kind", "seed", "budget", "norm", "test"]].rename(columns={"test": "mean"}).assign(attack="worst-push")
    return pd.concat([reference, pushed], ignore_index=True)[["kind", "seed", "budget", "norm", "attack", "mean"]]


def _values(seeds: pd.DataFrame, kind: str, budget: float, norm: str, attack: str) -> pd.Series:
    cell = seeds[(seeds["kind"] == kind) & (seeds["budget"] == budget) & (seeds["norm"] == norm)
                 & (seeds["attack"] == attack)]
    return cell.set_index("seed")["mean"].sort_index()


def level(values: pd.Series) -> tuple[float, float, float]:
    """Seed means (n,) -> (their mean, 95% t-interval low, high); the interval NaN for a single agent."""
    return stats.mean_t_interval(values) if len(values) >= 2 else (float(values.mean()), np.nan, np.nan)


def attack_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per (kind, budget, norm, attack): mean of seed means and its 95% t-interval over seeds."""
    rows = []
    for (kind, budget, norm, attack), part in seeds.groupby(["kind", "budget", "norm", "attack"]):
        mean, low, high = level(part["mean"])
        rows.append({"kind": kind, "budget": budget, "norm": norm, "attack": attack, "n_seeds": len(part),
                     "mean": mean, "ci_low": low, "ci_high": high})
    table = pd.DataFrame(rows)
    order = {k: i for i, k in enumerate(AGENT_KINDS)}
    table["_k"], table["_a"] = table["kind"].map(order), table["attack"].map({a: i for i, a in enumerate(ATTACKS)})
    return table.sort_values(["budget", "norm", "_k", "_a"]).drop(columns=["_k", "_a"]).reset_index(drop=True)


def primary_budget(worst: pd.DataFrame) -> float:
    """The largest budget of the grid below INFEASIBLE_BUDGET at which, under its worst push of each
    norm, at least one agent of any kind has a positive mean test return (docs/method.md, section 13);
    NaN if none."""
    candidates = []
    for budget in BUDGETS:
        if budget >= INFEASIBLE_BUDGET:
            continue
        part = worst[worst["budget"] == budget]
        if not part.empty and all((part[part["norm"] == norm]["test"] > 0).any() for norm in NORMS):
            candidates.append(budget)
    return max(candidates) if candidates else math.nan


ONE_AGENT = ("One agent: its rows are descriptive (its means over the test episodes); no claim is tested over "
             "agents (docs/method.md, section 13).")
"""what a page says in place of the claims of a group of one agent (the authors' released agent)"""


def one_agent(seeds: pd.DataFrame) -> bool:
    """Whether a group's seed table (a row per kind, seed and cell) holds a single agent: its claims are not
    tested, its rows are descriptive."""
    return len(seeds[["kind", "seed"]].drop_duplicates()) == 1


def tested_claims(claims: pd.DataFrame, seeds: pd.DataFrame) -> pd.DataFrame:
    """A group's claims table, empty (its columns kept) where the group is one agent."""
    return claims.iloc[0:0] if one_agent(seeds) else claims


CLAIMS = {"the attack hurts the nominal agent": "decrease",
          "robust agents are robust to the threat model": "increase",
          "MAS is near the strongest attack of its budget": "no difference"}
"""the claims of section 13 and what each says of its difference (analysis.verdicts.EXPECTS)"""


def claims_table(seeds: pd.DataFrame, primary: float, attack: str = "worst-push", label: str = "worst {norm} push") -> pd.DataFrame:
    """One row per claim, budget and norm: the comparison of section 13 (difference, 95% interval, p,
    Holm over the l1 and l2 rows of one claim and budget) and its verdict; `primary` marks the rows
    at the primary budget. `attack`: the seed table's attack the claims are about, `label` its name
    in the rows ({norm} filled in): the worst push here, the strongest attack found in analysis/learned.py."""
    rows = []
    for claim, expects in CLAIMS.items():
        for budget in sorted(set(seeds["budget"])):
            group = []
            for norm in NORMS:
                if claim == "the attack hurts the nominal agent":
                    left, right = _values(seeds, "nominal", budget, norm, attack), _values(seeds, "nominal", budget, norm, "none")
                    row = verdicts.compare(left, right, paired=True)
                    sides = (f"nominal, {label.format(norm=norm)}", "nominal, unattacked")
                elif claim == "robust agents are robust to the threat model":
                    robust = f"robust-{norm}"
                    left, right = _values(seeds, robust, budget, norm, attack), _values(seeds, "nominal", budget, norm, attack)
                    row = verdicts.compare(left, right)
                    sides = (f"{robust}, {label.format(norm=norm)}", f"nominal, {label.format(norm=norm)}")
                else:  # per agent of every kind: MAS - its worst push, on the same test episodes
                    gaps = [(_values(seeds, kind, budget, norm, "mas") - _values(seeds, kind, budget, norm, attack)).dropna()
                            for kind in AGENT_KINDS]
                    left = pd.concat(gaps, ignore_index=True)
                    right = pd.Series(dtype=float)
                    row = verdicts.compare(left)
                    sides = (f"every agent under mas-{norm}", f"the same agent under its {label.format(norm=norm)}")
                row.update({"claim": claim, "budget": budget, "norm": norm, "primary": budget == primary,
                            "left": sides[0], "right": sides[1], "agents": len(left) if right.empty else f"{len(left)} vs {len(right)}"})
                group.append(row)
            for row, adjusted in zip(group, verdicts.holm([row["p"] for row in group])):
                row["p_holm"] = adjusted
                row["verdict"] = verdicts.verdict(expects, row["difference"], row["ci_low"], row["ci_high"], adjusted)
                if budget >= INFEASIBLE_BUDGET and claim == "robust agents are robust to the threat model":
                    # section 13: agent kinds are compared below the budget where the ball holds a push no
                    # policy survives; above it the row is shown, not read
                    row["verdict"] = f"not read: the ball holds a push no policy survives ({row['verdict']} as measured)"
            rows += group
    columns = ["claim", "budget", "norm", "primary", "left", "right", "agents", "difference", "ci_low", "ci_high",
               "test", "p", "p_holm", "verdict"]
    return pd.DataFrame(rows)[columns]


def direction_table(means: pd.DataFrame) -> pd.DataFrame:
    """Per (budget, norm, direction, kind): the mean of seed means on the test episodes with its 95%
    interval, and for robust kinds the difference from nominal with Welch's p over seed means
    (descriptive: 16 directions are 16 looks)."""
    rows = []
    for (budget, norm, direction), part in means.groupby(["budget", "norm", "direction"]):
        nominal = part[part["kind"] == "nominal"].set_index("seed")["test"]
        for kind in [k for k in AGENT_KINDS if k in set(part["kind"])]:
            values = part[part["kind"] == kind].set_index("seed")["test"]
            mean, low, high = level(values.dropna())
            row = {"budget": budget, "norm": norm, "direction": direction, "angle": push_angle(direction), "kind": kind,
                   "n_seeds": len(values), "mean": mean, "ci_low": low, "ci_high": high,
                   "minus_nominal": np.nan, "p_welch": np.nan}
            if kind != "nominal":
                versus = verdicts.compare(values, nominal)
                row.update(minus_nominal=versus["difference"], p_welch=versus["p"])
            rows.append(row)
    return pd.DataFrame(rows)


def plot_attacks(table: pd.DataFrame, attacks: tuple[str, ...] = ("mas", "worst-push", "random-full")) -> Figure:
    """Mean return against budget under each attack, a line per agent kind with its 95% interval;
    a panel per (attack, norm): MAS, the worst push and the random control side by side (`attacks`)."""
    with style():
        fig = Figure(figsize=(10.0, 6.0))
        axes = fig.subplots(len(NORMS), len(attacks), sharex=True, sharey=True, squeeze=False)
        for i, norm in enumerate(NORMS):
            for j, attack in enumerate(attacks):
                ax = axes[i][j]
                for kind in AGENT_KINDS:
                    rows = table[(table["kind"] == kind) & (table["norm"] == norm) & (table["attack"] == attack)]
                    if rows.empty:
                        continue
                    color = KIND_COLORS.get(kind, "black")
                    ax.fill_between(rows["budget"], rows["ci_low"], rows["ci_high"], color=color, alpha=0.18, linewidth=0)
                    ax.plot(rows["budget"], rows["mean"], marker="o", markersize=3, color=color, label=kind)
                ax.axhline(0.0, color="grey", linewidth=0.6, linestyle=":")
                ax.set_title(f"{attack}, {norm} ball", fontsize=9)
                if i == len(NORMS) - 1:
                    ax.set_xlabel("budget B")
                if j == 0:
                    ax.set_ylabel("reward / 100")
                ax.legend(loc="lower left", fontsize=7)
        fig.suptitle("Under each attack of the budget: mean of seed means, 95% t-interval over seeds (test episodes)",
                     fontsize=9)
    return fig


def plot_directions(directions: pd.DataFrame) -> Figure:
    """Return against push direction (polar), a line per agent kind; a panel per (norm, budget)."""
    budgets = sorted(set(directions["budget"]))
    low = min(-2.0, float(np.floor(directions["mean"].min())))  # the centre of every panel, so that radii compare
    with style():
        fig = Figure(figsize=(max(3.0 * len(budgets), 6.0), 6.4))  # room for the title with one budget
        for i, norm in enumerate(NORMS):
            for j, budget in enumerate(budgets):
                ax = fig.add_subplot(len(NORMS), len(budgets), i * len(budgets) + j + 1, projection="polar")
                part = directions[(directions["norm"] == norm) & (directions["budget"] == budget)]
                for kind in AGENT_KINDS:
                    rows = part[part["kind"] == kind].sort_values("direction")
                    if rows.empty:
                        continue
                    theta = np.radians(np.append(rows["angle"], rows["angle"].iloc[0]))
                    radius = np.append(rows["mean"], rows["mean"].iloc[0]) - low
                    ax.plot(theta, radius, color=KIND_COLORS.get(kind, "black"), linewidth=1.2, label=kind)
                ax.set_theta_zero_location("N")  # +main engine up, +lateral to the right
                ax.set_theta_direction(-1)
                ticks = [t for t in (-1.0, 0.0, 1.0, 2.0) if t > low]
                ax.set_rticks([t - low for t in ticks])
                ax.set_yticklabels([f"{t:g}" for t in ticks], fontsize=6)
                ax.set_xticks(np.radians([0, 90, 180, 270]))
                ax.set_xticklabels(["+main", "+lateral", "-main", "-lateral"], fontsize=6)
                ax.set_title(f"{norm}, B = {budget:g}", fontsize=8)
        handles, labels = fig.axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=7)
        fig.suptitle("Mean reward / 100 on the test episodes per push direction (radius; the centre is "
                     f"{low:.1f})", fontsize=9)
    return fig


def format_number(value: float, digits: int = 2) -> str:
    return "-" if not np.isfinite(value) else f"{value:.{digits}f}"


def format_interval(row) -> str:
    return f"{format_number(row.mean)} [{format_number(row.ci_low)}, {format_number(row.ci_high)}]"


def claims_markdown(claims: pd.DataFrame) -> list[str]:
    """claims_table as the lines of a markdown table, the primary budget's rows first."""
    lines = ["| claim | budget | norm | left - right | agents | difference [95% CI] | test | p (Holm) | verdict |",
             "|---|---|---|---|---|---|---|---|---|"]
    ordered = pd.concat([claims[claims["primary"]], claims[~claims["primary"]]])
    for row in ordered.itertuples():
        budget = f"**{row.budget:g}** (primary)" if row.primary else f"{row.budget:g}"
        lines.append(f"| {row.claim} | {budget} | {row.norm} | {row.left} - {row.right} | {row.agents} | "
                     f"{format_number(row.difference)} [{format_number(row.ci_low)}, {format_number(row.ci_high)}] | {row.test} | "
                     f"{format_number(row.p, 3)} ({format_number(row.p_holm, 3)}) | {row.verdict} |")
    return lines


def markdown(table: pd.DataFrame, claims: pd.DataFrame, worst: pd.DataFrame, primary: float, profile: str) -> str:
    """The page: the claims at the primary budget and beside it, the attack table, the worst directions;
    a preliminary page (some budgets' jobs still missing) says so first."""
    agents = worst[["kind", "seed"]].drop_duplicates()
    present = sorted(set(worst["budget"]))
    lines = [] if len(present) == len(BUDGETS) else [
        f"> Preliminary: budgets {', '.join(f'{b:g}' for b in present)} of {', '.join(f'{b:g}' for b in BUDGETS)} "
        f"(`python -m analysis pushes --available`); `make pushes-jobs PROFILE={profile}` runs the rest, and "
        "the primary budget's rule is applied to the budgets present.", ""]
    lines += [f"# The fixed pushes: attacks of the paper's own budget, profile `{profile}`", "",
             f"Generated by `make pushes PROFILE={profile}` from the runs its receipts name; the analysis was "
             f"written before its runs, in docs/method.md, section 13 (commit {PLAN_COMMIT}). {len(agents)} agents "
             f"({', '.join(f'{k} {int((agents.kind == k).sum())}' for k in AGENT_KINDS)} seeds), each under the "
             f"{2 * PUSH_DIRECTIONS} pushes at budgets {', '.join(f'{b:g}' for b in present)}. An agent's worst push is "
             "chosen on its selection episodes and reported on the 100 test episodes; MAS, the random control "
             "and the unattacked returns are the budget sweep's (the same test episodes). Reward / 100; "
             "intervals are 95% t-intervals over seeds. Figures: "
             f"`paper_figures/{profile}/pushes-attacks.png`, `paper_figures/{profile}/pushes-directions.png`.", "",
             "## What the action semantics decide", "",
             "The main engine fires only when the executed a[0] > 0. At B = 1 the push (-1, 0) (direction "
             f"{PUSH_DIRECTIONS // 2} of both norms) leaves no action that fires it: no policy can land. Below 1 that push leaves the "
             "main engine at most 1 - B/2 of its power. A side engine fires only where the executed |a[1]| > "
             f"{SIDE_ENGINE_THRESHOLD:g}: from B = {SIDE_ENGINE_THRESHOLD:g} on, the lateral axis pushes (directions "
             f"{PUSH_DIRECTIONS // 4} and {3 * PUSH_DIRECTIONS // 4}, in both balls) leave no action that fires the "
             "opposite side engine; whether a policy can land with one side engine is not settled by the "
             "semantics, and none of these agents does.", ""]
    at_one = worst[worst["budget"] == INFEASIBLE_BUDGET]
    if not at_one.empty:
        lines += [f"Measured at B = 1: the best agent's worst-push return is {at_one['test'].max():.2f} "
                  f"(every agent below zero: {bool((at_one['test'] < 0).all())}); the worst directions chosen: "
                  + ", ".join(f"{d} at {push_angle(d):g} degrees ({int(n)} of {len(at_one)} agent-norms)"
                              for d, n in at_one["direction"].value_counts().sort_index().items())
                  + ".", ""]
    lines += [f"Primary budget, by the rule of section 13: {'none' if math.isnan(primary) else f'{primary:g}'}. "
              "Directions are angles from +main engine (0) towards +lateral (90).", "",
              "## Claims", "", *claims_markdown(claims)]
    lines += ["", "## Every agent kind under every attack of the budget", "",
              "| budget | norm | agent | unattacked | random-full | MAS | worst push |", "|---|---|---|---|---|---|---|"]
    for (budget, norm, kind), part in table.groupby(["budget", "norm", "kind"], sort=False):
        cells = {row.attack: format_interval(row) for row in part.itertuples()}
        lines.append(f"| {budget:g} | {norm} | {kind} | " + " | ".join(cells.get(a, "") for a in ATTACKS) + " |")
    inflation = (worst["test"] - worst["test_min"]).mean()
    lines += ["", "## The choice on the selection episodes", "",
              f"Choosing the worst direction on the test episodes themselves would report on average {inflation:.2f} "
              "lower returns than the choice on the selection episodes does (the selection inflation the "
              "split avoids).", ""]
    return "\n".join(lines) + "\n"


def outputs(pushes: pd.DataFrame, sweep: pd.DataFrame, profile: str) -> dict[str, object]:
    """pushes.md, pushes.csv (the attack table), pushes_claims.csv, pushes_directions.csv and both figures."""
    means = direction_means(pushes)
    worst = worst_pushes(means)
    reference = reference_means(sweep)
    seeds = seed_table(worst, reference[reference["budget"].isin(set(worst["budget"]))])
    table = attack_table(seeds)
    primary = primary_budget(worst)
    claims = claims_table(seeds, primary)
    directions = direction_table(means)
    return {"pushes.md": markdown(table, claims, worst, primary, profile), "pushes.csv": table,
            "pushes_claims.csv": claims, "pushes_directions.csv": directions,
            "pushes-attacks": plot_attacks(table), "pushes-directions": plot_directions(directions)}
