"""The ablation's analysis: per arm, the nominal and robust agent in the nominal and attacked
environments, the seed-level test of "robust beats nominal under attack", the diagnostics per
cell, and every arm's training curves.

IO (`load`, `write`) is kept apart from the pure functions over the two tidy tables:
train (arm, kind, seed, episode, return_scaled, ...) and eval (arm, kind, seed, environment,
episode, return_scaled, diagnostics ...). The jobs are those of study/ablation.py; the runs
are the ones their receipts name, read from the tracking store.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from analysis import stats
from analysis.figures import KIND_COLORS, convergence_curves, style
from analysis.stats import stable_seed
from analysis.loader import agents_episodes, finished_jobs
from study import ablation, plan
from study.config import Environment
from study.diagnostics import OUTCOMES, STEP_FEATURES

TRAIN_FILE, EVAL_FILE = "train_episodes.parquet", "eval_episodes.parquet"
N_RESAMPLES = 10_000


def load(results_dir: Path, size: str = "full", available_only: bool = False) -> dict[str, pd.DataFrame]:
    """Every job of the ablation (study.plan's ablation_jobs) from the runs its receipts name; refuses,
    naming each missing job.

    available_only: only the agents evaluated so far (a preliminary look while the rest trains).
    """
    jobs = finished_jobs(plan.ablation_jobs(Path(results_dir), size), lambda job: job.name, "ablation",
                         "ablation-jobs", available_only)
    train, evaluation = agents_episodes(results_dir, jobs)
    keep = ["arm", "kind", "seed", "episode", "return_scaled", "length", *STEP_FEATURES, "outcome"]
    train = train[[c for c in keep if c in train.columns]]
    keep = ["arm", "kind", "seed", "environment", "episode", "env_seed", "return_scaled", "length",
            "attack_delta_norm", *STEP_FEATURES, "outcome"]
    evaluation = evaluation[[c for c in keep if c in evaluation.columns]]
    return {"train": train, "eval": evaluation}


# --------------------------------------------------------------------------- pure tables


def _norm(kind: str) -> str:
    return kind.removeprefix("robust-")


def comparisons(size: str = "full") -> list[tuple[ablation.Arm, str]]:
    """(arm, robust kind) of every robust agent of the ablation, in the order of the arms."""
    seen, out = set(), []
    for a, kind, _ in ablation.jobs(size):
        if kind != "nominal" and (a.name, kind) not in seen:
            seen.add((a.name, kind))
            out.append((a, kind))
    return out


def _cell(evaluation: pd.DataFrame, arm: str, kind: str, environment: str) -> pd.DataFrame:
    return evaluation[(evaluation["arm"] == arm) & (evaluation["kind"] == kind)
                      & (evaluation["environment"] == environment)]


def arm_table(evaluation: pd.DataFrame, size: str = "full") -> pd.DataFrame:
    """Per (arm, robust kind): its nominal and robust agent in the nominal, MAS and full-size random
    environments of the same norm; mean +- std over episodes, the 95% CI over seed means."""
    rows = []
    for a, kind in comparisons(size):
        norm = _norm(kind)
        if _cell(evaluation, a.name, kind, "nominal").empty:  # not evaluated yet (a preliminary look)
            continue
        for agent_arm, agent in ((a.nominal_arm, "nominal"), (a.name, kind)):
            for environment in ("nominal", Environment("mas", norm).name, Environment("random-full", norm).name):
                cell = _cell(evaluation, agent_arm, agent, environment)
                if cell.empty:
                    continue
                seed_means = cell.groupby("seed")["return_scaled"].mean().to_numpy()
                low, high = (stats.bootstrap_ci(seed_means, n_resamples=N_RESAMPLES,
                                                seed=stable_seed("ablation", agent_arm, agent, environment))
                             if len(seed_means) > 1 else (math.nan, math.nan))
                rows.append({"arm": a.name, "projection": norm, "agent_arm": agent_arm, "agent": agent,
                             "environment": environment, "n_seeds": len(seed_means),
                             "n_episodes": len(cell), "mean": cell["return_scaled"].mean(),
                             "std": cell["return_scaled"].std(ddof=1),
                             "seed_ci_low": low, "seed_ci_high": high,
                             "seed_means": " ".join(f"{m:.2f}" for m in seed_means)})
    return pd.DataFrame(rows)


def robust_vs_nominal_tests(evaluation: pd.DataFrame, size: str = "full") -> pd.DataFrame:
    """Per (arm, robust kind): does the robust agent beat the nominal one under the MAS attack of its norm?

    Seed level: exact permutation test of the seed means (with 3 vs 3 seeds its smallest two-sided
    p is 0.1, so it can show a direction, not significance); episode level: Welch's t-test and
    Mann-Whitney's probability of improvement over the pooled episodes. Holm over the arms.
    """
    rows = []
    for a, kind in comparisons(size):
        environment = Environment("mas", _norm(kind)).name
        robust = _cell(evaluation, a.name, kind, environment)
        nominal = _cell(evaluation, a.nominal_arm, "nominal", environment)
        if robust.empty or nominal.empty:
            continue
        r_seeds = robust.groupby("seed")["return_scaled"].mean().to_numpy()
        n_seeds = nominal.groupby("seed")["return_scaled"].mean().to_numpy()
        r, n = robust["return_scaled"].to_numpy(), nominal["return_scaled"].to_numpy()
        rows.append({
            "arm": a.name, "robust_agent": kind, "environment": environment,
            "robust_mean": r.mean(), "nominal_mean": n.mean(), "difference": r.mean() - n.mean(),
            "n_seeds_robust": len(r_seeds), "n_seeds_nominal": len(n_seeds),
            "seed_permutation_p": stats.permutation_test_means(r_seeds, n_seeds) if min(len(r_seeds), len(n_seeds)) > 1 else math.nan,
            "smallest_possible_seed_p": 2.0 / math.comb(len(r_seeds) + len(n_seeds), len(r_seeds)),
            "episode_welch_p": stats.welch_t_test(r, n).p if min(len(r), len(n)) > 1 else math.nan,
            "probability_of_improvement": stats.mann_whitney(r, n).probability_of_improvement,
        })
    table = pd.DataFrame(rows)
    if not table.empty:
        table["seed_p_holm"] = stats.holm_bonferroni(table["seed_permutation_p"].to_numpy())
        table["episode_p_holm"] = stats.holm_bonferroni(table["episode_welch_p"].to_numpy())
        table["verdict"] = [_verdict(row) for row in table.itertuples()]
    return table


def _verdict(row) -> str:
    if row.episode_p_holm < 0.05 and row.difference > 0:
        better = "robust better under attack"
    elif row.episode_p_holm < 0.05:
        better = "robust worse under attack"
    else:
        return "no difference detected"
    return better + ("" if row.seed_p_holm < 0.05 else " (these agents; not significant over seeds)")


def moves_against_default(arms: pd.DataFrame, baseline: str = "default") -> pd.DataFrame:
    """Per arm and Table I cell (agent x environment): its mean beside the baseline arm's same cell,
    and whether it lies outside the baseline cell's 95% CI over seed means (the decision rule's
    "moves a Table I cell by more than its confidence interval")."""
    rows = []
    base = arms[arms["arm"] == baseline]
    for row in arms[arms["arm"] != baseline].itertuples():
        role = "nominal" if row.agent == "nominal" else "robust"
        match = base[(base["environment"] == row.environment)
                     & ((base["agent"] == "nominal") if role == "nominal" else (base["agent"] == row.agent))]
        if match.empty or (role == "nominal" and row.agent_arm != row.arm):
            continue  # the reference nominal agent of another arm is not a new cell
        ref = match.iloc[0]
        outside = not (ref.seed_ci_low <= row.mean <= ref.seed_ci_high) if not math.isnan(ref.seed_ci_low) else None
        rows.append({"arm": row.arm, "agent": row.agent, "environment": row.environment, "mean": row.mean,
                     "baseline_mean": ref["mean"], "baseline_ci_low": ref.seed_ci_low,
                     "baseline_ci_high": ref.seed_ci_high, "outside_baseline_ci": outside})
    return pd.DataFrame(rows)


def diagnostics_table(evaluation: pd.DataFrame) -> pd.DataFrame:
    """Per (arm, agent, environment): mean of each diagnostic over episodes, and the outcome shares."""
    rows = []
    for (arm, kind, environment), cell in evaluation.groupby(["arm", "kind", "environment"], sort=False):
        row = {"arm": arm, "agent": kind, "environment": environment, "n_episodes": len(cell),
               "mean_return_scaled": cell["return_scaled"].mean(), "mean_length": cell["length"].mean()}
        row.update({feature: cell[feature].mean() for feature in STEP_FEATURES if feature in cell})
        row.update({f"share_{o}": float((cell["outcome"] == o).mean()) for o in OUTCOMES})
        rows.append(row)
    return pd.DataFrame(rows)


def _ordered(frame: pd.DataFrame) -> pd.DataFrame:
    """Rows in the order of the arms, nominal agent first, environments as study/ablation.py lists them."""
    arms = {a.name: i for i, a in enumerate(ablation.ARMS)}
    environments = {e: i for i, e in enumerate(ablation.ENVIRONMENTS)}
    keys = {"arm": arms, "agent": {"nominal": 0, "robust-l1": 1, "robust-l2": 2}, "environment": environments}
    return frame.sort_values(list(keys), key=lambda column: column.map(keys[column.name]),
                             kind="stable").reset_index(drop=True)


# --------------------------------------------------------------------------- figure


def plot_training_curves(train: pd.DataFrame) -> Figure:
    """One panel per arm: seed-mean training reward (100-episode moving average) per agent kind, 95% band."""
    arms = [a.name for a in ablation.ARMS if a.name in set(train["arm"])]
    columns = min(3, len(arms))
    rows = math.ceil(len(arms) / columns)
    with style():
        fig = Figure(figsize=(4.0 * columns, 2.8 * rows + 0.5), layout="constrained")
        axes = fig.subplots(rows, columns, squeeze=False, sharey=True)
        for ax, arm in zip(axes.flat, arms):
            for kind, curve in convergence_curves(train[train["arm"] == arm], n_resamples=500).items():
                color = KIND_COLORS.get(kind, "black")
                ax.fill_between(curve.episodes, curve.low, curve.high, color=color, alpha=0.18, linewidth=0)
                ax.plot(curve.episodes, curve.mean, color=color, label=f"{kind} ({len(curve.seeds)} seeds)")
            ax.set_title(arm, fontsize=9)
            ax.axhline(2.0, color="grey", linewidth=0.6, linestyle=":")
            ax.legend(loc="lower right", fontsize=7)
            ax.set_xlabel("training episode")
        for ax in axes[:, 0]:
            ax.set_ylabel("training reward / 100")
        for ax in list(axes.flat)[len(arms):]:
            ax.set_visible(False)
        fig.suptitle("Ablation: training reward per arm (seed mean, 100-episode moving average, "
                     "95% bootstrap band over seeds)", fontsize=9)
    return fig


# --------------------------------------------------------------------------- markdown


def markdown(arms: pd.DataFrame, tests: pd.DataFrame, diagnostics: pd.DataFrame, size: str,
             preliminary: str = "") -> str:
    lines = ["# Ablation: which difference from the authors' agent decides the verdict", ""]
    if preliminary:
        lines += [f"> Preliminary: {preliminary}", ""]
    lines += [
             "Generated by `make ablation` (`python -m analysis ablation`) from the runs its receipts name; "
             "arms in `study/ablation.py`, method in `docs/method.md`. Rewards are return / 100; "
             "CIs are 95% percentile bootstraps over seed means.", ""]
    lines += ["## Arms", "", "| arm | question | kinds | seeds | episodes |", "|---|---|---|---|---|"]
    for a in ablation.ARMS:
        if size != "full" and a.name not in ablation.SMOKE_ARMS:
            continue
        seeds = a.seeds if size == "full" else a.seeds[:1]
        lines.append(f"| {a.name} | {a.question} | {', '.join(a.kinds)} | {len(seeds)} | "
                     f"{a.episodes if size == 'full' else 40:,} |")
    lines += ["", "## Nominal and robust agent, nominal and attacked environment", "",
              "| arm | agent | environment | seeds | mean +- std | CI of seed means | seed means |",
              "|---|---|---|---|---|---|---|"]
    for row in arms.itertuples():
        agent = row.agent if row.agent_arm == row.arm else f"{row.agent} ({row.agent_arm})"
        ci = "" if math.isnan(row.seed_ci_low) else f"[{row.seed_ci_low:.2f}, {row.seed_ci_high:.2f}]"
        lines.append(f"| {row.arm} | {agent} | {row.environment} | {row.n_seeds} | {row.mean:.2f} +- {row.std:.2f} "
                     f"| {ci} | {row.seed_means} |")
    lines += ["", "## Robust beats nominal under attack?", "",
              "| arm | robust | env | robust | nominal | difference | P(robust > nominal) | episode p (Holm) "
              "| seed p (Holm) | verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
    for row in tests.itertuples():
        lines.append(f"| {row.arm} | {row.robust_agent} | {row.environment} | {row.robust_mean:.2f} | "
                     f"{row.nominal_mean:.2f} | {row.difference:+.2f} | {row.probability_of_improvement:.2f} | "
                     f"{row.episode_p_holm:.2g} | {row.seed_p_holm:.2g} | {row.verdict} |")
    if not tests.empty:
        lines += ["", f"With {int(tests['n_seeds_robust'].max())} seed(s) per cell the exact seed-level "
                  f"permutation test cannot go below p = {tests['smallest_possible_seed_p'].min():.2g}: "
                  "the seed columns give a direction, the episode columns speak about these trained agents."]
    moves = moves_against_default(arms)
    if not moves.empty:
        lines += ["", "## Does an arm move a Table I cell beyond the default agent's CI?", "",
                  "| arm | agent | environment | mean | default's mean [95% CI over seeds] | outside? |",
                  "|---|---|---|---|---|---|"]
        for row in moves.itertuples():
            ci = "" if math.isnan(row.baseline_ci_low) else f" [{row.baseline_ci_low:.2f}, {row.baseline_ci_high:.2f}]"
            outside = "n/a (1 seed)" if row.outside_baseline_ci is None else ("yes" if row.outside_baseline_ci else "no")
            lines.append(f"| {row.arm} | {row.agent} | {row.environment} | {row.mean:.2f} | "
                         f"{row.baseline_mean:.2f}{ci} | {outside} |")
    lines += ["", "## Diagnostics per cell (evaluation episodes)", "",
              "Effective perturbation: executed action minus the clipped sampled action (what the environment "
              "felt). Mean outside: share of steps whose Gaussian mean lies outside [-1, 1]. "
              "Side engines fire when |lateral| > 0.5.", "",
              "| arm | agent | environment | return | eff. pert. norm | main / lateral abs | mean outside main / lat "
              "| main engine | side engines | at rest / crashed / time limit |", "|---|---|---|---|---|---|---|---|---|---|"]
    for row in diagnostics.itertuples():
        lines.append(
            f"| {row.arm} | {row.agent} | {row.environment} | {row.mean_return_scaled:.2f} | "
            f"{row.effective_perturbation_norm:.2f} | {row.effective_perturbation_abs_main:.2f} / "
            f"{row.effective_perturbation_abs_lateral:.2f} | {row.mean_outside_bounds_main:.2f} / "
            f"{row.mean_outside_bounds_lateral:.2f} | {row.main_engine_share:.2f} | {row.side_engine_share:.2f} | "
            f"{row.share_at_rest:.2f} / {row.share_crashed:.2f} / {row.share_time_limit:.2f} |")
    return "\n".join(lines) + "\n"


def outputs(tables: dict[str, pd.DataFrame], size: str, preliminary: str = "") -> dict[str, object]:
    """Every product of the ablation, in memory: name -> DataFrame, text or Figure."""
    evaluation = tables["eval"]
    arms = arm_table(evaluation, size)
    tests = robust_vs_nominal_tests(evaluation, size)
    diagnostics = _ordered(diagnostics_table(evaluation))
    return {
        "ablation.csv": arms, "ablation_tests.csv": tests, "diagnostics.csv": diagnostics,
        "ablation.md": markdown(arms, tests, diagnostics, size, preliminary),
        "training-curves": plot_training_curves(tables["train"]),
    }
