"""The authors' released agent evaluated like the study's agents: its table beside the paper's and
the study's nominal agents, its histograms, and whether MAS hurts it."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis import stats
from analysis.paper import ZONES
from analysis.released.common import PAPER_NOMINAL, _ci, _interval
from analysis.table import cell_stats
from study import released
from study.config import EVAL_ENVIRONMENTS, MAS_ENVIRONMENTS, TEST_ENV_SEED, AttackConfig, Environment, RunConfig

def released_agent_table(evaluation: pd.DataFrame, study_eval: pd.DataFrame | None) -> pd.DataFrame:
    """Per environment: the released agent over its policy seeds x paired episodes (mean, std, CI over
    episodes, the range of the policy-seed means), the paper's nominal agent, and the study's nominal
    agents (`results/paper`'s snapshot: mean, CI over its seed means)."""
    agent = evaluation[(evaluation["arm"] == released.RELEASED) & (evaluation["snapshot"] == "final")]
    rows = []
    for environment in (e for e in EVAL_ENVIRONMENTS if e in set(agent["environment"])):
        cell = agent[agent["environment"] == environment]
        values = cell["return_scaled"].to_numpy()
        seed_means = cell.groupby("policy_seed")["return_scaled"].mean().to_numpy()
        low, high = _interval(values, stats.stable_seed("released", "episodes", environment))
        row = {"environment": environment, "episodes": len(values), "policy_seeds": len(seed_means),
               "mean": values.mean(), "std": values.std(ddof=1), "ci_low": low, "ci_high": high,
               "policy_seed_min": seed_means.min(), "policy_seed_max": seed_means.max(),
               "paper_nominal": PAPER_NOMINAL.get(environment, math.nan)}
        if study_eval is not None:  # as the study's own summary.md gives it
            study = cell_stats(study_eval, "nominal", environment)
            row.update({"study_nominal_seeds": study["n_seeds"], "study_nominal_mean": study["mean"],
                        "study_nominal_ci_low": study["seed_ci_low"], "study_nominal_ci_high": study["seed_ci_high"]})
        rows.append(row)
    return pd.DataFrame(rows)


def plot_released_histograms(evaluation: pd.DataFrame) -> Figure:
    """The released agent's scaled returns in the nominal, mas-l1 and mas-l2 environments (1 x 3)."""
    agent = evaluation[(evaluation["arm"] == released.RELEASED) & (evaluation["snapshot"] == "final")]
    environments = [e for e in MAS_ENVIRONMENTS if e in set(agent["environment"])]
    fig = Figure(figsize=(3.6 * len(environments), 3.0))
    axes = fig.subplots(1, len(environments), sharey=True, squeeze=False)[0]
    bins = np.linspace(min(-3.0, agent["return_scaled"].min()), max(3.2, agent["return_scaled"].max()), 57)
    for ax, environment in zip(axes, environments):
        values = agent[agent["environment"] == environment]["return_scaled"]
        for low, high, _, color in ZONES:
            ax.axvspan(max(low, bins[0]), min(high, bins[-1]), color=color, alpha=0.08, lw=0)
        ax.hist(values, bins=bins, color="#1f77b4")
        ax.axvline(values.mean(), color="k", lw=1)
        paper = PAPER_NOMINAL.get(environment)
        if paper is not None:
            ax.axvline(paper, color="k", lw=1, ls="--")
        ax.set_title(f"{environment}: mean {values.mean():.2f}" + (f" (paper {paper:.2f})" if paper else ""), fontsize=9)
        ax.set_xlabel("return / 100")
    axes[0].set_ylabel("episodes")
    policy_seeds = agent["policy_seed"].nunique()
    per_seed = len(agent[agent["environment"] == environments[0]]) // policy_seeds
    fig.suptitle(f"The authors' released agent ({policy_seeds} policy seeds x {per_seed} paired episodes)", fontsize=10)
    fig.tight_layout()
    return fig


def attack_tests(evaluation: pd.DataFrame) -> pd.DataFrame:
    """Does MAS hurt the released agent? Its policy-seed means unattacked vs under mas-l1 / mas-l2
    (exact permutation test; one agent: the policy seeds resample its action noise only)."""
    agent = evaluation[(evaluation["arm"] == released.RELEASED) & (evaluation["snapshot"] == "final")]
    means = agent.groupby(["environment", "policy_seed"])["return_scaled"].mean()
    rows = []
    for norm in ("l1", "l2"):
        if Environment("mas", norm).name not in means.index.get_level_values(0):
            continue
        attacked, nominal = means[Environment("mas", norm).name].to_numpy(), means["nominal"].to_numpy()
        rows.append({"projection": norm, "attacked": attacked.mean(), "nominal": nominal.mean(),
                     "p": stats.permutation_test_means(attacked, nominal), "policy_seeds": len(attacked)})
    return pd.DataFrame(rows)


def released_markdown(table: pd.DataFrame) -> list[str]:
    first = table.iloc[0]
    study = (f"The study's nominal agents: its {first.study_nominal_seeds} seeds of recipe `{RunConfig.recipe}`, as "
             "results/paper/summary.md gives them (CI over seed means)." if "study_nominal_seeds" in table else "")
    lines = ["## The released agent, evaluated like the study's agents", "",
             f"{first.policy_seeds} action-sampling (policy) seeds x the study's {first.episodes // first.policy_seeds} "
             f"paired episodes per environment (environment seed {TEST_ENV_SEED} + i), sampled actions, budget "
             f"{AttackConfig.budget:g}. CI: 95% bootstrap over episodes; the policy seeds "
             "only resample the action noise of one agent, so their range is not a spread over trained agents. "
             + study, "",
             "| environment | released agent: mean ± std | 95% CI | policy-seed means | paper's nominal agent "
             "| the study's nominal agents [CI] |", "|---|---|---|---|---|---|"]
    for row in table.itertuples():
        paper = "" if math.isnan(row.paper_nominal) else f"{row.paper_nominal:.2f}"
        study = ""
        if hasattr(row, "study_nominal_mean"):
            study = f"{row.study_nominal_mean:.2f} {_ci(row.study_nominal_ci_low, row.study_nominal_ci_high)}"
        lines.append(f"| {row.environment} | {row.mean:.2f} ± {row.std:.2f} | {_ci(row.ci_low, row.ci_high)} | "
                     f"{row.policy_seed_min:.2f} to {row.policy_seed_max:.2f} | {paper} | {study} |")
    return lines
