"""The noise-trained control of claim 2 (docs/method.md, section 15, fixed at PLAN_COMMIT before its runs):
is the faithful arm's gain from training under MAS a gain from the attack being adversarial, or from any
perturbation of its size? The arm's robust recipe trained under noise of the full budget (`noise/robust-lp`)
beside its MAS-trained and nominal agents, each at the snapshot claim 2's primary rule (`matched`) names:
under MAS, under the worst fixed push at B = 0.25 and unattacked.

Pure functions over two tables: the evaluations' episodes (kind, seed, snapshot, environment, episode,
return_scaled) of the three trainings, and their pushes' episodes (analysis/snapshot_pushes.py's COLUMNS);
`seed_means` turns them into one number per agent and attack, `claims_table` compares them with the
planned test, Holm and verdict rule (analysis/verdicts.py). IO is analysis/cli.py's.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis import figures, pushes, stats, verdicts
from analysis.snapshot_pushes import tables as pushes_tables
from study.config import Environment

PLAN_COMMIT = "58f02f8"
"""the commit that recorded this analysis (docs/method.md, section 15) before any of its runs"""
NORMS = ("l1", "l2")
TRAININGS = ("nominal", "noise", "mas")
"""how an agent was trained: no attack, noise of the full budget, MAS (the faithful arm's robust agents)"""
ATTACKS = ("none", "mas", "worst-push")
"""where it is read: unattacked (`best-in-nominal`), under MAS at B = 1 and under its worst push at B = 0.25
(both `best-in-mas-lp`)"""
PUSH_BUDGET = 0.25
PLANNED_SPREAD = {"l1": 0.25, "l2": 0.34}
"""the pooled sd of seed means the faithful arm measured for claim 2, which the plan's power takes"""
PLANNED_ALPHA = 0.025
COMPARISONS = (
    ("adversarial training beats noise training", "mas", "noise",
     {"mas": "increase", "worst-push": "increase", "none": "no difference"}),
    ("noise training makes the agent robust", "noise", "nominal",
     {"mas": "increase", "worst-push": "increase", "none": "no loss"}),
)
"""(claim, left training, right training, what it expects of left - right under each attack); the first row
under MAS is the primary one"""


def _snapshot(attack: str, norm: str) -> str:
    return "best-in-nominal" if attack == "none" else f"best-in-{Environment('mas', norm).name}"


def _training(kind: str, group: str) -> str:
    return "nominal" if kind == "nominal" else ("noise" if group == "noise" else "mas")


def seed_means(evaluation: pd.DataFrame, pushed: pd.DataFrame) -> pd.DataFrame:
    """One row per (training, norm, seed, attack): the agent's mean return / 100 over the test episodes, at the
    snapshot the `matched` rule names for that attack.

    evaluation: episodes of every agent's evaluations, columns group ('faithful' or 'noise'), kind, seed,
    snapshot, environment, return_scaled. pushed: their pushes' episodes (snapshot_pushes COLUMNS), B = 0.25
    among them; an agent's worst push is chosen on its selection episodes (analysis/pushes.py)."""
    rows = []
    for norm in NORMS:
        for attack, environment in (("none", "nominal"), ("mas", Environment("mas", norm).name)):
            cell = evaluation[(evaluation["environment"] == environment)
                              & (evaluation["snapshot"] == _snapshot(attack, norm))
                              & evaluation["kind"].isin(("nominal", f"robust-{norm}"))]
            for (group, kind, seed), part in cell.groupby(["group", "kind", "seed"]):
                rows.append({"training": _training(kind, group), "norm": norm, "seed": int(seed), "attack": attack,
                             "mean": float(part["return_scaled"].mean())})
    for group, part in pushed[pushed["budget"].isna() | (pushed["budget"] == PUSH_BUDGET)].groupby("group"):
        _, seeds = pushes_tables(part)
        worst = seeds[(seeds["attack"] == "worst-push") & (seeds["budget"] == PUSH_BUDGET)]
        for row in worst.itertuples(index=False):
            if row.kind in ("nominal", f"robust-{row.norm}"):
                rows.append({"training": _training(row.kind, group), "norm": row.norm, "seed": int(row.seed),
                             "attack": "worst-push", "mean": float(row.mean)})
    frame = pd.DataFrame(rows, columns=["training", "norm", "seed", "attack", "mean"])
    return frame.sort_values(["training", "norm", "attack", "seed"], kind="stable").reset_index(drop=True)


def _values(means: pd.DataFrame, training: str, norm: str, attack: str) -> pd.Series:
    cell = means[(means["training"] == training) & (means["norm"] == norm) & (means["attack"] == attack)]
    return cell.set_index("seed")["mean"].sort_index()


def same(low: float, high: float) -> str:
    """The equivalence reading of a row: 'the same' when its whole interval lies inside (-SESOI, +SESOI)."""
    return "the same" if np.isfinite(low) and -verdicts.SESOI < low and high < verdicts.SESOI else "-"


def claims_table(means: pd.DataFrame) -> pd.DataFrame:
    """One row per comparison, attack and norm: both sides' seed means, the difference (left - right) with its
    95% t-interval, Welch's p over seed means before and after Holm over the l1 and l2 rows of one comparison and
    attack, the verdict of the planned rule and the equivalence reading."""
    rows = []
    for claim, left, right, expects in COMPARISONS:
        for attack in ("mas", "worst-push", "none"):
            group = []
            for norm in NORMS:
                x, y = _values(means, left, norm, attack), _values(means, right, norm, attack)
                row = {"claim": claim, "attack": attack, "norm": norm, "primary": claim == COMPARISONS[0][0] and attack == "mas",
                       "left": left, "right": right, "seeds": f"{len(x)} vs {len(y)}", "left_mean": x.mean(),
                       "right_mean": y.mean(), "expects": expects[attack], **verdicts.compare(x, y)}
                group.append(row)
            for row, adjusted in zip(group, verdicts.holm([row["p"] for row in group])):
                row["p_holm"] = adjusted
                row["verdict"] = verdicts.verdict(row["expects"], row["difference"], row["ci_low"], row["ci_high"],
                                                  adjusted)
                row["equivalence"] = same(row["ci_low"], row["ci_high"])
            rows += group
    return pd.DataFrame(rows)


def spread_table(means: pd.DataFrame) -> pd.DataFrame:
    """The plan's spread beside the one measured, for the primary rows: the pooled sd of the two sides' seed
    means and the power of the two-sided t-test at PLANNED_ALPHA to detect SESOI under each. Descriptive."""
    rows = []
    for norm in NORMS:
        x, y = _values(means, "mas", norm, "mas"), _values(means, "noise", norm, "mas")
        n_x, n_y = len(x), len(y)
        enough = min(n_x, n_y) >= 2
        pooled = (float(np.sqrt(((n_x - 1) * x.var(ddof=1) + (n_y - 1) * y.var(ddof=1)) / (n_x + n_y - 2)))
                  if enough else float("nan"))
        power = lambda sd: (stats.t_test_power(verdicts.SESOI / sd, n_x, n_y, alpha=PLANNED_ALPHA)  # noqa: E731
                            if enough and sd > 0 else float("nan"))
        rows.append({"norm": norm, "seeds": f"{n_x} vs {n_y}", "planned_sd": PLANNED_SPREAD[norm],
                     "measured_sd": pooled, "power_planned": power(PLANNED_SPREAD[norm]), "power_measured": power(pooled)})
    return pd.DataFrame(rows)


def level_table(means: pd.DataFrame) -> pd.DataFrame:
    """Per (training, norm, attack): the mean of seed means, its 95% t-interval and the number of agents."""
    rows = []
    for (training, norm, attack), part in means.groupby(["training", "norm", "attack"]):
        mean, low, high = pushes.level(part["mean"])
        rows.append({"training": training, "norm": norm, "attack": attack, "agents": len(part), "mean": mean,
                     "ci_low": low, "ci_high": high})
    table = pd.DataFrame(rows, columns=["training", "norm", "attack", "agents", "mean", "ci_low", "ci_high"])
    order = {name: i for i, name in enumerate(TRAININGS)}, {name: i for i, name in enumerate(ATTACKS)}
    return table.sort_values(["norm", "attack", "training"], key=lambda c: c.map(order[0]) if c.name == "training"
                             else (c.map(order[1]) if c.name == "attack" else c), kind="stable").reset_index(drop=True)


LABELS = {"nominal": "nominal", "noise": "noise-trained", "mas": "MAS-trained"}
ATTACK_LABELS = {"none": "unattacked", "mas": "MAS, B = 1", "worst-push": "worst push, B = 0.25"}
COLORS = {"nominal": "#7f8c8d", "noise": "#8e44ad", "mas": "#c0392b"}


def plot_levels(levels: pd.DataFrame) -> Figure:
    """Seed means of nominal, noise-trained and MAS-trained agents under each attack, one panel per norm,
    with 95% t-intervals over agents."""
    with figures.style():
        fig = Figure(figsize=(8.0, 3.6))
        axes = fig.subplots(1, len(NORMS), sharey=True)
        width = 0.26
        for ax, norm in zip(axes, NORMS):
            part = levels[levels["norm"] == norm]
            for i, training in enumerate(TRAININGS):
                rows = part[part["training"] == training].set_index("attack").reindex(list(ATTACKS))
                x = np.arange(len(ATTACKS)) + (i - 1) * width
                errors = np.vstack([rows["mean"] - rows["ci_low"], rows["ci_high"] - rows["mean"]]).clip(min=0)
                ax.bar(x, rows["mean"], width, color=COLORS[training], label=LABELS[training],
                       yerr=np.nan_to_num(errors), capsize=3)
            ax.set_xticks(np.arange(len(ATTACKS)), [ATTACK_LABELS[a] for a in ATTACKS])
            ax.axhline(0.0, color="black", linewidth=0.6)
            ax.set_title(f"{norm} agents")
        axes[0].set_ylabel("return / 100 (mean of seed means, 95% CI)")
        axes[0].legend(loc="lower left", fontsize=8)
        fig.tight_layout()
    return fig


def _number(value: float, digits: int = 2) -> str:
    return "-" if not np.isfinite(value) else f"{value:.{digits}f}"


def markdown(claims: pd.DataFrame, levels: pd.DataFrame, spread: pd.DataFrame, agents: int, planned: int,
             figure: str, preliminary: str = "") -> str:
    lines = ["# Claim 2's control: the faithful recipe trained under noise of the same size", ""]
    if preliminary:
        lines += [f"**Preliminary:** {preliminary}", ""]
    lines += [f"The analysis of docs/method.md, section 15, fixed at commit {PLAN_COMMIT} before the control's first run. "
              f"{agents} of {planned} noise-trained agents evaluated. Each agent at the snapshot claim 2's primary rule "
              "(`matched`) names: under MAS (B = 1) and under its worst fixed push at B = 0.25 (chosen on its selection "
              "episodes) its `best-in-mas-lp`, unattacked its `best-in-nominal`. The strongest attack found at 0.25 "
              "(docs/method.md, section 16) does not exist for these agents yet: the worst push stands in for it. "
              "Differences are left - right in return / 100 over seed means, 95% t-intervals, Welch's test, p after "
              f"Holm over l1 and l2; the smallest effect that matters {verdicts.SESOI}; 'the same': the whole interval "
              f"inside +-{verdicts.SESOI}. The MAS-trained and nominal agents are the faithful arm's "
              "(`results/faithful/eval_episodes.parquet`, `pushes_episodes.parquet`).", "",
              "## Comparisons", "",
              "| claim | attack | norm | left | right | seeds | difference [95% CI] | p (Holm) | verdict | equivalence |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for row in claims.itertuples(index=False):
        claim = f"**{row.claim}**" if row.primary else row.claim
        lines.append(f"| {claim} | {ATTACK_LABELS[row.attack]} | {row.norm} | {LABELS[row.left]}: {_number(row.left_mean)} "
                     f"| {LABELS[row.right]}: {_number(row.right_mean)} | {row.seeds} | {_number(row.difference)} "
                     f"[{_number(row.ci_low)}, {_number(row.ci_high)}] | "
                     f"{'-' if not np.isfinite(row.p_holm) else f'{row.p_holm:.2g}'} | {row.verdict} | {row.equivalence} |")
    lines += ["", "The primary rows are in bold. Unattacked, MAS-trained minus noise-trained is read as \"no difference\" "
              "and noise-trained minus nominal as \"no loss\" (docs/method.md, sections 12 and 15).", "",
              "## Levels", "", "| norm | attack | training | agents | mean [95% CI] |", "|---|---|---|---|---|"]
    for row in levels.itertuples(index=False):
        lines.append(f"| {row.norm} | {ATTACK_LABELS[row.attack]} | {LABELS[row.training]} | {row.agents} | "
                     f"{_number(row.mean)} [{_number(row.ci_low)}, {_number(row.ci_high)}] |")
    lines += ["", f"Figure: `{figure}/noise-levels.png`.", "",
              "## The plan's spread beside the one measured", "",
              f"Descriptive. The pooled sd of the primary rows' seed means, and the power of the two-sided t-test at alpha "
              f"{PLANNED_ALPHA} to detect {verdicts.SESOI}, under the plan's spread and the one measured.", "",
              "| norm | seeds | sd, planned | sd, measured | power, planned | power, measured |", "|---|---|---|---|---|---|"]
    for row in spread.itertuples(index=False):
        lines.append(f"| {row.norm} | {row.seeds} | {_number(row.planned_sd)} | {_number(row.measured_sd)} | "
                     f"{_number(row.power_planned)} | {_number(row.power_measured)} |")
    return "\n".join(lines) + "\n"


def outputs(evaluation: pd.DataFrame, pushed: pd.DataFrame, planned: int, figures_folder: str,
            preliminary: str = "") -> dict[str, object]:
    """noise.md, noise.csv (the comparisons), noise_levels.csv and the figure noise-levels."""
    means = seed_means(evaluation, pushed)
    claims, levels, spread = claims_table(means), level_table(means), spread_table(means)
    agents = means[means["training"] == "noise"][["norm", "seed"]].drop_duplicates().shape[0]
    return {"noise.md": markdown(claims, levels, spread, agents, planned, figures_folder, preliminary),
            "noise.csv": claims, "noise_levels.csv": levels, "noise-levels": plot_levels(levels)}
