"""Table I typeset: the summary and tests tables of `analysis.table` as markdown and LaTeX.

Pure text: functions take the DataFrames `analysis.table` computes and return strings; no statistic
is computed here (`analysis.cli` writes the files).
"""

from __future__ import annotations

import math

import pandas as pd

from analysis.paper import PROJECTIONS
from analysis.table import ALPHA, control_environments
from study.config import AGENT_KINDS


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
    environments = [env for env in control_environments() if env in set(controls["environment"])]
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
    environments = [env for env in control_environments() if env in set(controls["environment"])]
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
