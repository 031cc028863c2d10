"""The budget sweep: is a robust agent more robust at smaller budgets, or at none?

Every trained agent of a profile is evaluated under MAS and under the size-matched random control
(`random-full`), l1 and l2, at each budget of BUDGETS (`make sweep`; budget 0 is the unattacked
environment). At budgets 0 and 1 the points are the study's own evaluation cells (the same
configs: `make sweep` does not run them again). IO (`load`) reads the runs the sweep's and the
evaluation's receipts name; the rest is pure over the tidy table (kind, seed, budget, attack,
norm, episode, return_scaled).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from analysis import stats
from analysis.figures import KIND_COLORS, style
from analysis.stats import stable_seed
from analysis.loader import LoaderError, MissingRunsError, evaluation_episodes
from study import plan, tracked_run, tracking
from study.config import AGENT_KINDS, Environment, Profile, agent_name
from study.plan import SWEEP_BUDGETS, SWEEP_ENVIRONMENTS, Job

BUDGETS = tuple(float(budget) for budget in SWEEP_BUDGETS)
"""the sweep's budgets (study/plan.py's) as numbers"""
STUDY_BUDGET = 1.0
"""the evaluation's budget: its cells are the sweep's points there"""
ATTACKS = ("mas", "random-full")
NORMS = ("l1", "l2")
THRESHOLDS = (2.0, 1.0)
SNAPSHOT = "sweep_episodes.parquet"


def _points(profile: Profile, results_dir: Path) -> dict[tuple, tuple[Job, tuple[str, ...]]]:
    """{(kind, seed, budget): (the job whose receipt holds the point, its environments that are the point)}
    of every sweep point: at budgets 0 and 1 the study's evaluation (study.plan's `plan("sweep")` lists both)."""
    jobs = plan.plan("sweep", profile.name, Path(results_dir))
    evaluations = {(job.kind, job.seed): job for job in jobs if job.stage == "evaluate"}
    sweeps = {(job.kind, job.seed, float(job.budget)): job for job in jobs if job.stage == "sweep"}
    points = {}
    for kind in AGENT_KINDS:
        for seed in profile.seeds:
            for budget in BUDGETS:
                if budget == 0:
                    points[(kind, seed, budget)] = (evaluations[kind, seed], ("nominal",))
                elif budget == STUDY_BUDGET:
                    points[(kind, seed, budget)] = (evaluations[kind, seed], SWEEP_ENVIRONMENTS)
                else:
                    points[(kind, seed, budget)] = (sweeps[kind, seed, budget], SWEEP_ENVIRONMENTS)
    return points


def load(profile: Profile, results_dir: Path) -> pd.DataFrame:
    """Episodes of every sweep point of the profile, from the runs the receipts name."""
    points = _points(profile, results_dir)
    missing = [f"{agent_name(k, s)} at budget {b:g}" for (k, s, b), (job, _) in points.items() if not job.receipt.exists()]
    if missing:
        raise MissingRunsError(f"{len(missing)} of {len(points)} sweep points are missing: "
                               + ", ".join(missing[:12]) + (" ..." if len(missing) > 12 else "")
                               + f"; run `make sweep PROFILE={profile.name}` (budgets 0 and {STUDY_BUDGET:g} are "
                               "the study's evaluation)")
    store = tracking.client(results_dir)
    parts = []
    with tempfile.TemporaryDirectory() as tmp:
        for (kind, seed, budget), (job, environments) in points.items():
            for receipt, environment, frame in evaluation_episodes(store, job, tmp, environments):
                tagged = store.get_run(receipt["environments"][environment]["run_id"]).data.tags.get(
                    tracked_run.TAG_EVAL_BUDGET)
                if environment != "nominal" and tagged is not None and float(tagged) != budget:
                    raise LoaderError(f"{agent_name(kind, seed)} in {environment} ({job.receipt.name}) was evaluated "
                                      f"at budget {tagged}, not the sweep's {budget:g}")
                parsed = Environment.parse(environment)
                attack, norm = ("none", "") if parsed.attack == "nominal" else (parsed.attack, parsed.norm)
                parts.append(frame[["episode", "env_seed", "return_scaled"]].assign(
                    kind=kind, seed=seed, budget=budget, attack=attack, norm=norm))
    frame = pd.concat(parts, ignore_index=True)
    return frame[["kind", "seed", "budget", "attack", "norm", "episode", "env_seed", "return_scaled"]]


def curves(episodes: pd.DataFrame, n_resamples: int = 2000) -> pd.DataFrame:
    """Per (kind, attack, norm, budget): mean over all episodes, mean of seed means and its 95% CI.

    Budget 0 (the unattacked environment) is the first point of every (attack, norm) curve.
    """
    rows = []
    for kind in [k for k in AGENT_KINDS if k in set(episodes["kind"])]:
        for attack in ATTACKS:
            for norm in NORMS:
                for budget in BUDGETS:
                    if budget == 0:
                        cell = episodes[(episodes["kind"] == kind) & (episodes["budget"] == 0)]
                    else:
                        cell = episodes[(episodes["kind"] == kind) & (episodes["budget"] == budget)
                                        & (episodes["attack"] == attack) & (episodes["norm"] == norm)]
                    if cell.empty:
                        continue
                    seed_means = cell.groupby("seed")["return_scaled"].mean().to_numpy()
                    low, high = (stats.bootstrap_ci(seed_means, n_resamples=n_resamples,
                                                    seed=stable_seed("sweep", kind, attack, norm, budget))
                                 if len(seed_means) > 1 else (math.nan, math.nan))
                    rows.append({"kind": kind, "attack": attack, "norm": norm, "budget": budget,
                                 "n_seeds": len(seed_means), "n_episodes": len(cell),
                                 "mean": float(seed_means.mean()), "seed_ci_low": low, "seed_ci_high": high})
    return pd.DataFrame(rows)


def thresholds(curve_table: pd.DataFrame) -> pd.DataFrame:
    """Per (kind, attack, norm): the smallest budget of the grid at which the mean falls below each threshold."""
    rows = []
    for (kind, attack, norm), part in curve_table.groupby(["kind", "attack", "norm"], sort=False):
        row = {"kind": kind, "attack": attack, "norm": norm}
        for level in THRESHOLDS:
            below = part[part["mean"] < level]["budget"]
            row[f"budget_below_{level:g}"] = float(below.min()) if not below.empty else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def plot_robustness_curves(curve_table: pd.DataFrame) -> Figure:
    """Mean scaled return against budget, a line per agent kind with its 95% band over seed means;
    one panel per (attack, norm)."""
    with style():
        fig = Figure(figsize=(9.0, 6.0))
        axes = fig.subplots(len(ATTACKS), len(NORMS), sharex=True, sharey=True, squeeze=False)
        for i, attack in enumerate(ATTACKS):
            for j, norm in enumerate(NORMS):
                ax = axes[i][j]
                part = curve_table[(curve_table["attack"] == attack) & (curve_table["norm"] == norm)]
                for kind, rows in part.groupby("kind", sort=False):
                    color = KIND_COLORS.get(kind, "black")
                    ax.fill_between(rows["budget"], rows["seed_ci_low"], rows["seed_ci_high"], color=color,
                                    alpha=0.18, linewidth=0)
                    ax.plot(rows["budget"], rows["mean"], marker="o", markersize=3, color=color,
                            label=f"{kind} ({int(rows['n_seeds'].max())} seeds)")
                for level in THRESHOLDS:
                    ax.axhline(level, color="grey", linewidth=0.6, linestyle=":")
                ax.axvline(1.0, color="grey", linewidth=0.6, linestyle="--")
                ax.set_title(f"{attack} attack, {norm} ball", fontsize=9)
                if i == len(ATTACKS) - 1:
                    ax.set_xlabel("budget B (the paper: 1)")
                if j == 0:
                    ax.set_ylabel("reward / 100")
                ax.legend(loc="lower left", fontsize=7)
        fig.suptitle("Robustness curves: mean of seed means, 95% bootstrap band over seeds", fontsize=9)
    return fig


def markdown(curve_table: pd.DataFrame, threshold_table: pd.DataFrame, profile: str, preliminary: str = "") -> str:
    lines = [f"> Preliminary: {preliminary}; the full sweep's outputs are `results/{profile}/sweep.md`.", ""] if preliminary else []
    lines += [f"# Budget sweep, profile `{profile}`", "",
             "Generated by `make sweep` from the runs its receipts name. Reward / 100, mean of seed means "
             "[95% bootstrap CI over seeds]; budget 0 is the unattacked environment. Figure: "
             f"`paper_figures/{profile}/robustness-curves.png`.", "",
             "## Where each agent kind falls below 2.0 and 1.0", "",
             "The smallest budget of the grid at which the mean is below the level (- : not up to budget 2).", "",
             "| agent | attack | norm | below 2.0 at | below 1.0 at |", "|---|---|---|---|---|"]
    for row in threshold_table.itertuples():
        cells = ["-" if math.isnan(v) else f"{v:g}" for v in (row.budget_below_2, row.budget_below_1)]
        lines.append(f"| {row.kind} | {row.attack} | {row.norm} | {cells[0]} | {cells[1]} |")
    lines += ["", "## Every point", "", "| agent | attack | norm | " + " | ".join(f"B={b:g}" for b in BUDGETS) + " |",
              "|---|---|---|" + "---|" * len(BUDGETS)]
    for (kind, attack, norm), part in curve_table.groupby(["kind", "attack", "norm"], sort=False):
        values = {r.budget: r for r in part.itertuples()}
        cells = []
        for b in BUDGETS:
            r = values.get(b)
            cells.append("" if r is None else (f"{r.mean:.2f}" if math.isnan(r.seed_ci_low)
                                                else f"{r.mean:.2f} [{r.seed_ci_low:.2f}, {r.seed_ci_high:.2f}]"))
        lines.append(f"| {kind} | {attack} | {norm} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def outputs(episodes: pd.DataFrame, profile: str, preliminary: str = "") -> dict[str, object]:
    """sweep.csv, sweep.md and the robustness-curves figure; `preliminary` says which seeds a partial look has."""
    curve_table = curves(episodes)
    threshold_table = thresholds(curve_table)
    return {"sweep.csv": curve_table.merge(threshold_table, on=["kind", "attack", "norm"]),
            "sweep.md": markdown(curve_table, threshold_table, profile, preliminary),
            "robustness-curves": plot_robustness_curves(curve_table)}

