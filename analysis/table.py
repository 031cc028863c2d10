"""Table I of the paper, with intervals, significance tests and the random-noise controls.

Pure: functions take the loader's evaluation table (one row per episode: kind, seed,
environment, episode, return_scaled, ...) and return DataFrames or text; `analysis.cli` writes
them. Every bootstrap is seeded from the cell's name, so reruns give identical numbers.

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
from study.config import AGENT_KINDS, EVAL_ENVIRONMENTS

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
    robust, mas = f"robust-{projection}", f"mas-{projection}"
    return [("nominal", "nominal"), (robust, "nominal"), ("nominal", mas), (robust, mas)]


def _control_environments() -> list[str]:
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
        for environment in _control_environments():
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
        robust, mas = f"robust-{p}", f"mas-{p}"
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
            for control in (f"random-{p}", f"random-full-{p}"):
                out.append({"family": "controls", "projection": p, "comparison": "mas-vs-random",
                            "question": f"{agent} agent: mas-{p} vs {control} env",
                            "a": (agent, f"mas-{p}"), "b": (agent, control)})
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


# --------------------------------------------------------------------------- text outputs


def _f(value: float, digits: int = 2) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _p(value: float) -> str:
    if value is None or math.isnan(value):
        return "n/a"
    return f"{value:.2g}" if value < 0.001 else f"{value:.3f}"


def _p_pair(row) -> str:
    return f"{_p(row['p'])} ({_p(row['p_holm'])}{' *' if row['significant_holm'] else ''})"


def _mean_std(row) -> str:
    return f"{_f(row['mean'])} \u00b1 {_f(row['std'])}"


def _paper(row) -> str:
    return "n/a" if math.isnan(row["paper_mean"]) else f"{row['paper_mean']:.2f} \u00b1 {row['paper_std']:.2f}"


def _column_head(row) -> str:
    role = "nominal env" if row["environment"] == "nominal" else f"adversarial env ({row['environment']})"
    agent = "nominal agent" if row["agent"] == "nominal" else f"robust agent ({row['agent']})"
    return f"{role}, {agent}"


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def budget_mismatches(eval_df: pd.DataFrame) -> list[str]:
    """'robust-l1 in mas-l1: trained at budget 0.5, evaluated at 1.0' for every attacked cell of a
    robust agent whose training and evaluation budgets differ."""
    if "training_budget" not in eval_df:
        return []
    attacked = eval_df[(eval_df["training_budget"] != "") & (eval_df["environment"] != "nominal")]
    cells = attacked[attacked["training_budget"] != attacked["eval_budget"]]
    pairs = cells.groupby(["kind", "environment", "training_budget", "eval_budget"], sort=False).size().index
    return [f"{kind} in {env}: trained at budget {train}, evaluated at {test}" for kind, env, train, test in pairs]


def summary_markdown(summary: pd.DataFrame, tests: pd.DataFrame, profile: str, *, episodes_per_cell: int | None = None,
                     mde: dict | None = None, notes: list[str] | None = None) -> str:
    """Readable report: a Table-I-like table per projection, the controls, the tests, and what 7 seeds can see."""
    lines = [f"# Evaluation summary, profile `{profile}`", ""]
    if notes:
        lines += ["> Training and evaluation attacks differ: " + "; ".join(notes) + ".", ""]
    lines.append("Rewards are returns / 100 (the paper's scale); a landing that shuts the engine off scores 2.5 "
                 "to 3.0. Each cell pools the evaluation episodes of all seeds of an agent kind"
                 + (f" ({episodes_per_cell} episodes per seed)" if episodes_per_cell else "") + ". "
                 "95% CIs are percentile bootstraps of the mean (10,000 resamples, seeded): over episodes, and "
                 "over per-seed means (seeds are the unit of replication).")
    lines.append("")
    table1 = summary[summary["section"] == "table1"]
    for projection in PROJECTIONS:
        part = table1[table1["projection"] == projection]
        rows = list(part.itertuples(index=False))
        records = [row._asdict() for row in rows]
        header = [f"{projection} projection"] + [_column_head(r) for r in records]
        body = [
            ["reward, ours (mean \u00b1 std)"] + [_mean_std(r) for r in records],
            ["reward, paper (mean \u00b1 std)"] + [_paper(r) for r in records],
            ["95% CI of the mean, episodes"] + [f"[{_f(r['ci_low'])}, {_f(r['ci_high'])}]" for r in records],
            ["95% CI of the mean, seed means"] + [f"[{_f(r['seed_ci_low'])}, {_f(r['seed_ci_high'])}]" for r in records],
            ["median / IQM"] + [f"{_f(r['median'])} / {_f(r['iqm'])}" for r in records],
            ["share < 1.0 / 1.0-2.5 / \u2265 2.5"] + [
                f"{r['share_below_1']:.0%} / {r['share_1_to_2_5']:.0%} / {r['share_2_5_and_above']:.0%}" for r in records],
            ["episodes / seeds"] + [f"{r['n_episodes']} / {r['n_seeds']}" for r in records],
        ]
        lines += [f"## Table I, {projection} projection", ""] + _md_table(header, body) + [""]

    controls = summary[summary["section"] == "controls"]
    environments = [env for env in _control_environments() if env in set(controls["environment"])]
    lines += ["## Controls: the MAS attack beside random perturbations of the same budget", "",
              "Mean \u00b1 std [95% CI over episodes]. random-l1/l2 spend a uniformly random fraction of the budget "
              "(the authors' control), random-full-l1/l2 all of it (size-matched to MAS). If an agent loses about "
              "as much under random-full-l1/l2 as "
              "under mas-l1/l2, the drop comes from perturbing the actions at all, not from the adversary.", ""]
    body = []
    for agent in AGENT_KINDS:
        cells = []
        for environment in environments:
            row = controls[(controls["agent"] == agent) & (controls["environment"] == environment)]
            if row.empty:
                cells.append("n/a")
                continue
            r = row.iloc[0]
            cells.append(f"{_mean_std(r)} [{_f(r['ci_low'])}, {_f(r['ci_high'])}]")
        body.append([f"{agent} agent"] + cells)
    lines += _md_table(["agent"] + [f"{env} env" for env in environments], body) + [""]
    attacked = [env for env in environments if env != "nominal"]
    body = []
    for agent in AGENT_KINDS:
        cells = []
        for environment in attacked:
            row = controls[(controls["agent"] == agent) & (controls["environment"] == environment)]
            cells.append("n/a" if row.empty else _f(row.iloc[0]["attack_delta_norm"], 3))
        body.append([f"{agent} agent"] + cells)
    sizes = {method: controls.loc[controls["environment"].str.startswith(method), "attack_delta_norm"].mean()
             for method in ("mas", "random")}
    lines += [f"Same budget is not same size: the mean per-step norm of the perturbation is {_f(sizes['mas'], 3)} "
              f"under the MAS attack and {_f(sizes['random'], 3)} under the random control (per cell below, in "
              "the environment's norm).", ""]
    lines += _md_table(["agent"] + [f"{env} env" for env in attacked], body) + [""]

    n_tests = int(tests["p"].notna().sum())
    lines += ["## Significance tests", "",
              f"Differences are a minus b in scaled reward. Holm-Bonferroni adjusts all {n_tests} p-values of "
              f"this report together (tests.csv has every one); * marks adjusted p < {ALPHA}. Episode-level tests "
              "(Welch's t, Mann-Whitney U with the probability of improvement P(a > b) = U / (n m)) treat episodes "
              "as independent, although the episodes of one seed share one trained policy, so they speak about "
              "these particular agents; the exact permutation test of per-seed means (every split of the seeds) "
              "speaks about the training procedure. Effect sizes: Cliff's delta on episodes, Cohen's d on seed "
              "means. Comparisons of one agent across two environments are paired in principle (the same seeds, "
              "the same environment seeds); the tests used are unpaired, which is conservative.", ""]
    header = ["comparison (a vs b)", "difference", "Welch p (Holm)", "Mann-Whitney p (Holm)", "P(a>b)",
              "Cliff's delta", "seeds", "permutation p (Holm)", "Cohen's d (seeds)"]
    for family, title in (("table1", "Table I comparisons"), ("controls", "Controls: MAS vs random perturbation")):
        part = tests[tests["family"] == family]
        body = []
        for question in dict.fromkeys(part["question"]):
            rows = {r["test"]: r for r in part[part["question"] == question].to_dict("records")}
            welch, mw, perm = rows["welch_t"], rows["mann_whitney_u"], rows["permutation"]
            body.append([question, f"{welch['difference']:+.2f}", _p_pair(welch), _p_pair(mw),
                         _f(mw["probability_of_improvement"]), _f(mw["effect_size"]),
                         f"{perm['n_a']} vs {perm['n_b']}", _p_pair(perm), _f(perm["effect_size"])])
        lines += [f"### {title}", ""] + _md_table(header, body) + [""]

    lines += ["## What these seeds can detect", ""]
    if mde and mde.get("n_seeds", 0) >= 2 and not math.isnan(mde["mde"]):
        n = mde["n_seeds"]
        lines.append(f"With {n} seeds per agent kind, a two-sided test of seed means at alpha {ALPHA} has 80% power "
                     f"only for differences of at least {mde['mde']:.2f} pooled standard deviations of the seed means "
                     f"(the minimum detectable effect; 7 vs 7 gives 1.63). The exact permutation test of {n} vs {n} "
                     f"seeds cannot give a p-value below {mde['min_permutation_p']:.2g}. A non-significant "
                     f"difference at {n} seeds is therefore weak evidence that there is no difference: it is "
                     "compatible with effects too small for this many seeds to resolve.")
    else:
        n = mde.get("n_seeds", 1) if mde else 1
        lines.append(f"With {n} seed per agent kind there is no seed-level replication: the permutation test and "
                     "Cohen's d of seed means are uninformative (or n/a) and no minimum detectable effect exists. "
                     "With 7 seeds (the paper's protocol) a seed-level test has 80% power only for effects of at "
                     "least 1.63 pooled SDs, so a non-significant difference would still be weak evidence of no "
                     "difference.")
    lines.append("")
    return "\n".join(lines)


def _tex(text: str) -> str:
    return text.replace("\\", "\\textbackslash{}").replace("%", "\\%").replace("_", "\\_").replace("&", "\\&") \
        .replace("#", "\\#")


def _tex_pm(mean: float, std: float) -> str:
    if math.isnan(mean):
        return "--"
    return f"${mean:.2f}\\pm{std:.2f}$" if not math.isnan(std) else f"${mean:.2f}$"


def summary_latex(summary: pd.DataFrame) -> str:
    """Table I as in the paper (ours beside the paper's value, with 95% CIs), then the controls table."""
    lines = ["% Generated by `python -m analysis table`; rewards are returns / 100.",
             "\\begin{table}[t]", "\\centering",
             "\\caption{Summary statistics of the agents' rewards (mean $\\pm$ std over evaluation episodes, "
             "scaled by $1/100$): this reproduction beside the paper's Table~I, with 95\\% bootstrap CIs of the "
             "mean over episodes.}",
             "\\begin{tabular}{l l c c c c}", "\\hline\\hline"]
    table1 = summary[summary["section"] == "table1"]
    for i, projection in enumerate(PROJECTIONS):
        records = table1[table1["projection"] == projection].to_dict("records")
        label = f"$\\boldsymbol{{\\ell {projection[1:]}}}$"
        lines += [
            f"{label} & Environment & \\multicolumn{{2}}{{c}}{{Nominal}} & \\multicolumn{{2}}{{c}}{{Adversarial}} \\\\",
            " & Agent & Nominal & Robust & Nominal & Robust \\\\",
            "\\cline{2-6}",
            " & Reward (ours) & " + " & ".join(_tex_pm(r["mean"], r["std"]) for r in records) + " \\\\",
            " & 95\\% CI & " + " & ".join(f"$[{r['ci_low']:.2f}, {r['ci_high']:.2f}]$" for r in records) + " \\\\",
            " & Reward (paper) & " + " & ".join(_tex_pm(r["paper_mean"], r["paper_std"]) for r in records) + " \\\\",
            " & Episodes / seeds & " + " & ".join(f"{r['n_episodes']} / {r['n_seeds']}" for r in records) + " \\\\",
            "\\hline\\hline" if i == len(PROJECTIONS) - 1 else "\\hline",
        ]
    lines += ["\\end{tabular}", "\\label{tab:summary}", "\\end{table}", ""]

    controls = summary[summary["section"] == "controls"]
    environments = [env for env in _control_environments() if env in set(controls["environment"])]
    lines += ["\\begin{table}[t]", "\\centering",
              "\\caption{Controls: mean $\\pm$ std of the scaled reward of every agent in every environment; the "
              "random environments perturb the actions by a random vector of the same budget as the MAS attack.}",
              "\\begin{tabular}{l " + "c " * len(environments) + "}", "\\hline\\hline",
              "Agent & " + " & ".join(_tex(env) for env in environments) + " \\\\", "\\hline"]
    for agent in AGENT_KINDS:
        cells = []
        for environment in environments:
            row = controls[(controls["agent"] == agent) & (controls["environment"] == environment)]
            cells.append("--" if row.empty else _tex_pm(row.iloc[0]["mean"], row.iloc[0]["std"]))
        lines.append(f"{_tex(agent)} & " + " & ".join(cells) + " \\\\")
    lines += ["\\hline\\hline", "\\end{tabular}", "\\label{tab:controls}", "\\end{table}", ""]
    return "\n".join(lines)
