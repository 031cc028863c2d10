"""Table I of the paper, with intervals, significance tests and the random-noise controls.

Pure statistics: functions take the loader's evaluation table (one row per episode: kind, seed,
environment, episode, return_scaled, ...) and return DataFrames; `analysis.report` typesets
them and `analysis.cli` writes the files. Every bootstrap is seeded from the cell's name, so
reruns give identical numbers.

Units. Episodes of one seed share a policy, so episode-level tests (Welch, Mann-Whitney) speak
about these trained agents; the seed is the unit of replication for "agents trained this way",
and the seed-level test is the exact permutation test of the per-seed means (docs/method.md, "Statistics").
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from analysis import stats
from analysis.paper import CONTROL_ORDER, PAPER_TABLE, PROJECTIONS, ZONES
from analysis.stats import stable_seed
from study.config import AGENT_KINDS, EVAL_ENVIRONMENTS, Environment

ALPHA = 0.05
N_RESAMPLES = 10_000
"""bootstrap resamples of every confidence interval"""


SUMMARY_COLUMNS = [
    "section", "projection", "agent", "environment", "n_episodes", "n_seeds", "mean", "std", "median", "iqm",
    "min", "max", "ci_low", "ci_high", "seed_mean_sd", "seed_ci_low", "seed_ci_high",
    "share_below_1", "share_1_to_2_5", "share_2_5_and_above", "attack_delta_norm", "paper_mean", "paper_std",
]
TESTS_COLUMNS = [
    "family", "projection", "comparison", "question", "a_agent", "a_environment", "b_agent", "b_environment",
    "unit", "test", "n_a", "n_b", "mean_a", "mean_b", "difference", "statistic", "p", "p_holm",
    "significant_holm", "probability_of_improvement", "effect_size_name", "effect_size", "mde_cohens_d", "note",
]


def table1_cells(projection: str) -> list[tuple[str, str]]:
    """(agent, environment) in the paper's column order: nominal env (nominal, robust), adversarial env (same)."""
    robust, mas = f"robust-{projection}", Environment("mas", projection).name
    return [("nominal", "nominal"), (robust, "nominal"), ("nominal", mas), (robust, mas)]


def control_environments() -> list[str]:
    """Every evaluation environment, the MAS attack and its random control of the same norm side by side."""
    return [env for env in CONTROL_ORDER if env in EVAL_ENVIRONMENTS] + [
        env for env in EVAL_ENVIRONMENTS if env not in CONTROL_ORDER]


def _cell(eval_df: pd.DataFrame, agent: str, environment: str) -> pd.DataFrame:
    return eval_df[(eval_df["kind"] == agent) & (eval_df["environment"] == environment)]


def _seed_means(cell: pd.DataFrame) -> np.ndarray:
    return cell.groupby("seed", sort=True)["return_scaled"].mean().to_numpy()


def cell_stats(eval_df: pd.DataFrame, agent: str, environment: str, *, n_resamples: int = N_RESAMPLES) -> dict:
    """Summary of one (agent, environment) cell over all its seeds' episodes (scaled reward)."""
    cell = _cell(eval_df, agent, environment)
    if cell.empty:
        raise ValueError(f"no episodes of agent {agent!r} in environment {environment!r}")
    values = cell["return_scaled"].to_numpy()
    seed_means = _seed_means(cell)
    summary = stats.describe(values)
    ci = stats.bootstrap_ci(values, n_resamples=n_resamples, seed=stable_seed("episodes", agent, environment))
    seed_ci = stats.bootstrap_ci(seed_means, n_resamples=n_resamples, seed=stable_seed("seeds", agent, environment))
    below, middle, top = ZONES
    return {
        "agent": agent, "environment": environment,
        "n_episodes": summary.n, "n_seeds": int(seed_means.size),
        "mean": summary.mean, "std": summary.std, "median": summary.median, "iqm": summary.iqm,
        "min": summary.min, "max": summary.max, "ci_low": ci[0], "ci_high": ci[1],
        "seed_mean_sd": float(seed_means.std(ddof=1)) if seed_means.size > 1 else math.nan,
        "seed_ci_low": seed_ci[0], "seed_ci_high": seed_ci[1],
        "share_below_1": float(np.mean(values < below[1])),
        "share_1_to_2_5": float(np.mean((values >= middle[0]) & (values < middle[1]))),
        "share_2_5_and_above": float(np.mean(values >= top[0])),
        "attack_delta_norm": (float(cell["attack_delta_norm"].mean()) if "attack_delta_norm" in cell
                              and cell["attack_delta_norm"].notna().any() else math.nan),
    }


def summary_table(eval_df: pd.DataFrame, *, n_resamples: int = N_RESAMPLES) -> pd.DataFrame:
    """Rows of section 'table1' (per projection, its 4 cells in the paper's order, with the paper's
    value) and of section 'controls' (every agent x every environment)."""
    cache: dict = {}

    def cached(agent, environment):
        if (agent, environment) not in cache:
            cache[(agent, environment)] = cell_stats(eval_df, agent, environment, n_resamples=n_resamples)
        return cache[(agent, environment)]

    rows = []
    for projection in PROJECTIONS:
        for agent, environment in table1_cells(projection):
            paper = PAPER_TABLE.get((projection, agent, environment), (math.nan, math.nan))
            rows.append({"section": "table1", "projection": projection, **cached(agent, environment),
                         "paper_mean": paper[0], "paper_std": paper[1]})
    for agent in AGENT_KINDS:
        for environment in control_environments():
            rows.append({"section": "controls", "projection": "", **cached(agent, environment),
                         "paper_mean": math.nan, "paper_std": math.nan})
    return pd.DataFrame(rows)[SUMMARY_COLUMNS]


# --------------------------------------------------------------------------- tests


def comparisons() -> list[dict]:
    """Every comparison of the table, as 'a minus b'.

    table1, per projection p: robust-p vs nominal agent in the nominal and in the mas-p
    environment; mas-p vs nominal environment for the nominal and for the robust-p agent.
    controls, per agent and norm: mas-norm vs random-norm environment (adversary vs any
    perturbation of that size).
    """
    out = []
    for p in PROJECTIONS:
        robust, mas = f"robust-{p}", Environment("mas", p).name
        for environment in ("nominal", mas):
            out.append({"family": "table1", "projection": p, "comparison": "agent",
                        "question": f"{robust} vs nominal agent in {environment} env",
                        "a": (robust, environment), "b": ("nominal", environment)})
        for agent in ("nominal", robust):
            out.append({"family": "table1", "projection": p, "comparison": "environment",
                        "question": f"{agent} agent: {mas} vs nominal env",
                        "a": (agent, mas), "b": (agent, "nominal")})
    for p in PROJECTIONS:
        for agent in AGENT_KINDS:
            # the authors' control (a random fraction of the budget) and the size-matched one (all of it)
            for control in (Environment("random", p).name, Environment("random-full", p).name):
                out.append({"family": "controls", "projection": p, "comparison": "mas-vs-random",
                            "question": f"{agent} agent: mas-{p} vs {control} env",
                            "a": (agent, Environment("mas", p).name), "b": (agent, control)})
    return out


def _safe(function, *args, **kwargs):
    """function(*args) or None when the sample is too small for it (e.g. one seed)."""
    try:
        return function(*args, **kwargs)
    except ValueError:
        return None


def tests_table(eval_df: pd.DataFrame, *, alpha: float = ALPHA) -> pd.DataFrame:
    """Welch and Mann-Whitney on episodes, exact permutation on seed means, for every comparison;
    Holm-Bonferroni over all p-values of the table together."""
    rows = []
    for spec in comparisons():
        a_cell, b_cell = _cell(eval_df, *spec["a"]), _cell(eval_df, *spec["b"])
        x, y = a_cell["return_scaled"].to_numpy(), b_cell["return_scaled"].to_numpy()
        sx, sy = _seed_means(a_cell), _seed_means(b_cell)
        base = {key: spec[key] for key in ("family", "projection", "comparison", "question")}
        base.update(a_agent=spec["a"][0], a_environment=spec["a"][1], b_agent=spec["b"][0],
                    b_environment=spec["b"][1])
        across_envs = spec["comparison"] != "agent"
        episode_note = ("same agent and environment seeds in both cells: paired in principle, unpaired test used"
                        if across_envs else
                        "episodes share environment seeds across agents (common random numbers); unpaired test")
        seed_note = ("same seeds in both environments: paired in principle, unpaired permutation test used "
                     "(conservative)" if across_envs else "independent seeds per agent kind")
        delta = _safe(stats.cliffs_delta, x, y)
        welch = _safe(stats.welch_t_test, x, y)
        mw = _safe(stats.mann_whitney, x, y)
        episodes = {"unit": "episodes", "n_a": x.size, "n_b": y.size, "mean_a": float(x.mean()),
                    "mean_b": float(y.mean()), "difference": float(x.mean() - y.mean()),
                    "effect_size_name": "cliffs_delta", "effect_size": math.nan if delta is None else delta,
                    "mde_cohens_d": math.nan, "note": episode_note}
        rows.append({**base, **episodes, "test": "welch_t",
                     "statistic": math.nan if welch is None else welch.t,
                     "p": math.nan if welch is None else welch.p, "probability_of_improvement": math.nan})
        rows.append({**base, **episodes, "test": "mann_whitney_u",
                     "statistic": math.nan if mw is None else mw.u, "p": math.nan if mw is None else mw.p,
                     "probability_of_improvement": math.nan if mw is None else mw.probability_of_improvement})
        permutation = _safe(stats.permutation_test_means, sx, sy, seed=stable_seed("permutation", spec["question"]))
        d = _safe(stats.cohens_d, sx, sy)
        mde = _safe(stats.minimum_detectable_effect, sx.size, sy.size, alpha=alpha)
        rows.append({**base, "unit": "seed means", "test": "permutation", "n_a": sx.size, "n_b": sy.size,
                     "mean_a": float(sx.mean()), "mean_b": float(sy.mean()), "difference": float(sx.mean() - sy.mean()),
                     "statistic": math.nan, "p": math.nan if permutation is None else permutation,
                     "probability_of_improvement": math.nan, "effect_size_name": "cohens_d",
                     "effect_size": math.nan if d is None else d, "mde_cohens_d": math.nan if mde is None else mde,
                     "note": seed_note})
    frame = pd.DataFrame(rows)
    frame["p_holm"] = stats.holm_bonferroni(frame["p"].to_numpy(dtype=np.float64))
    frame["significant_holm"] = frame["p_holm"] < alpha
    return frame[TESTS_COLUMNS]


def minimum_detectable_effects(eval_df: pd.DataFrame, *, alpha: float = ALPHA) -> dict:
    """Seeds per agent kind and the MDE (pooled-SD units, 80% power) of a seed-level test between two kinds."""
    n_seeds = int(eval_df.groupby("kind")["seed"].nunique().min())
    mde = _safe(stats.minimum_detectable_effect, n_seeds, n_seeds, alpha=alpha)
    return {"n_seeds": n_seeds, "mde": math.nan if mde is None else mde,
            "min_permutation_p": 2 / math.comb(2 * n_seeds, n_seeds) if n_seeds >= 1 else math.nan}


def budget_mismatches(eval_df: pd.DataFrame) -> list[str]:
    """'robust-l1 in mas-l1: trained at budget 0.5, evaluated at 1.0' for every attacked cell of a
    robust agent whose training and evaluation budgets differ."""
    if "training_budget" not in eval_df:
        return []
    attacked = eval_df[(eval_df["training_budget"] != "") & (eval_df["environment"] != "nominal")]
    cells = attacked[attacked["training_budget"] != attacked["eval_budget"]]
    pairs = cells.groupby(["kind", "environment", "training_budget", "eval_budget"], sort=False).size().index
    return [f"{kind} in {env}: trained at budget {train}, evaluated at {test}" for kind, env, train, test in pairs]
