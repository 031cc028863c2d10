"""The released experiment's page: the findings, then each part that has its runs."""

from __future__ import annotations

import math

import pandas as pd

from analysis.figures import plot_convergence
from analysis.paper import PAPER_TABLE
from analysis.released.agent import attack_tests, plot_released_histograms, released_agent_table, released_markdown
from analysis.released.arms import arm_curves, arms_markdown, arms_table, curves_markdown, curves_table, robust_tests
from analysis.released.calibration import calibration_markdown, calibration_table
from analysis.released.common import PAPER_NOMINAL
from analysis.released.selection import selection_markdown, selection_table
from study import released

TARGETS = {"released agent": "agent", "calibration": "calibration", "robust arms": "robust",
           "paper length": "paper-length"}


def findings_markdown(attacks: pd.DataFrame, tests: pd.DataFrame | None) -> list[str]:
    """The paper's claims on the authors' own agent: a line per claim, its test and verdict."""
    lines = ["## Findings", "",
             "The paper's claims with the authors' released agent in them. Rewards are return / 100; p: exact "
             "permutation test (of policy-seed means for the released agent itself, of seed means for trained "
             "agents, Holm-adjusted over the robust rows; Welch's test of the fine-tuned agents' seed means against "
             "the released agent's policy-seed means where they are held against it), and Welch's test over "
             "episodes where the seeds are too few.", "",
             "| claim | projection | measured | paper | p | verdict |", "|---|---|---|---|---|---|"]
    for row in attacks.itertuples():
        paper = f"{PAPER_NOMINAL[f'mas-{row.projection}']:.2f} vs {PAPER_NOMINAL['nominal']:.2f}"
        verdict = "holds" if row.p < 0.05 and row.attacked < row.nominal else "cannot tell"
        lines.append(f"| the attack hurts the authors' released agent | {row.projection} | released agent in "
                     f"mas-{row.projection}: {row.attacked:.2f} vs unattacked: {row.nominal:.2f} ({row.policy_seeds} "
                     f"policy seeds) | {paper} | {row.p:.2g} | {verdict} |")
    if tests is not None and not tests.empty:
        claims = {"finetune": "adversarial fine-tuning of the released agent makes it robust",
                  "fitted": "adversarial training with the fitted recipe (released agent's length) makes the agent robust",
                  released.PAPER_LENGTH: f"adversarial training with the fitted recipe ({released.PAPER_LENGTH_EPISODES:,} episodes) makes the agent robust"}
        keeps = {"finetune": "the fine-tuned robust agent keeps the released agent's nominal performance",
                 "fitted": "robust agents of the fitted recipe keep their nominal performance",
                 released.PAPER_LENGTH: f"robust agents of the fitted recipe ({released.PAPER_LENGTH_EPISODES:,} episodes) keep their nominal performance"}
        for row in tests.itertuples():
            norm = row.kind.removeprefix("robust-")
            attacked = row.environment != "nominal"
            if row.snapshot != "final" and not attacked:
                continue  # the page's best-snapshot table has them; the claim is about robustness
            claim = (claims if attacked else keeps)[row.arm] + ("" if row.snapshot == "final" else ", best snapshots")
            key = ("l1" if norm == "l1" else "l2", row.kind, row.environment)
            paper_robust = PAPER_TABLE.get(key, (math.nan,))[0]
            paper_control = PAPER_NOMINAL.get(row.environment, math.nan)
            paper = "" if math.isnan(paper_robust) else f"{paper_robust:.2f} vs {paper_control:.2f}"
            p = f"{row.p_holm:.2g}" + ("" if row.p_holm < 0.05 else f" (episodes {row.episode_p_holm:.2g})")
            lines.append(f"| {claim} | {norm} | {row.kind} ({row.arm}) in {row.environment}: {row.robust_mean:.2f} vs "
                         f"{row.control}: {row.control_mean:.2f} ({_seeds(row)}) | "
                         f"{paper} | {p} | {row.verdict} |")
    return lines


def _seeds(row) -> str:
    """'3 vs 3 seeds', or '3 seeds vs 7 policy seeds' where the control is the released agent."""
    if row.control_unit == "seeds":
        return f"{row.robust_seeds} vs {row.control_seeds} seeds"
    return f"{row.robust_seeds} seeds vs {row.control_seeds} {row.control_unit}"


def outputs(tables: dict[str, pd.DataFrame], study_eval: pd.DataFrame | None, preliminary: str = "",
            size: str = "full") -> dict[str, object]:
    """Every product of the experiment, in memory: name -> DataFrame, text or Figure."""
    fitted_setting = released.FITTED or (released.combinations()[0] if size == "smoke" else None)
    evaluation, runs = tables["eval"], tables["runs"]
    products: dict[str, object] = {}
    lines = ["# The authors' released agent in the study", ""]
    if preliminary:
        lines += [f"> Preliminary: {preliminary}", ""]
    lines += ["Generated by `python -m analysis released` from the runs of profile `released` (jobs in "
              "`study/released.py`, method in `docs/method.md`, \"The authors' released agent\"). "
              "Rewards are return / 100.", ""]
    arms = arms_table(evaluation)
    tests = None
    if not arms.empty:
        per_snapshot = [robust_tests(evaluation, fitted_setting, snapshot) for snapshot in ("final", "best")]
        tests = pd.concat([t for t in per_snapshot if not t.empty] or [pd.DataFrame()], ignore_index=True)
    if (evaluation["arm"] == released.RELEASED).any():
        attacks = attack_tests(evaluation)
        products["attack_tests.csv"] = attacks
        lines += findings_markdown(attacks, tests) + [""]
        table = released_agent_table(evaluation, study_eval)
        products["released_agent.csv"] = table
        products["histograms-released"] = plot_released_histograms(evaluation)
        lines += released_markdown(table) + [""]
    if runs["arm"].str.startswith("cal-").any():
        calibration = calibration_table(runs, evaluation)
        products["calibration.csv"] = calibration
        lines += calibration_markdown(calibration) + [""]
    if not arms.empty:
        selection = selection_table(runs, evaluation)
        products.update({"arms.csv": arms, "arms_tests.csv": tests, "selection.csv": selection})
        lines += arms_markdown(arms, tests) + selection_markdown(selection) + [""]
        curves = arm_curves(tables["train"], fitted_setting)
        if curves:
            table = curves_table(curves)
            products["curves.csv"] = table
            for arm, kinds in curves.items():
                products[f"convergence-{arm}"] = plot_convergence(kinds, title=f"{arm}, training reward")
            lines += curves_markdown(table) + [""]
    pending = [row for row in tables["sections"].itertuples() if row.evaluated < row.jobs or not row.jobs]
    if pending and not preliminary:
        lines += ["## Not run yet", ""] + [
            f"- {row.section}: {row.evaluated} of {row.jobs} jobs evaluated (`make authors-{TARGETS[row.section]}`)"
            if row.jobs else f"- {row.section}: planned once the calibration has chosen a setting "
            "(`FITTED` in study/released.py)" for row in pending] + [""]
    products["released.md"] = "\n".join(lines).rstrip() + "\n"
    return products
