"""Robust agents as the authors' code would make them: each arm beside its control, the tests over
seeds and episodes, and the training curves."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from analysis import stats, verdicts
from analysis.figures import PAPER_CONVERGENCE, Curve, convergence_curves
from analysis.released.common import _cell, _ci, _interval, _seed_means
from study import released
from study.config import EVAL_ENVIRONMENTS, Environment

def arms_table(evaluation: pd.DataFrame) -> pd.DataFrame:
    """Per (arm, kind, snapshot, environment) of the robust arms: mean over seed means and its CI."""
    rows = []
    cells = evaluation[~evaluation["arm"].str.startswith("cal-") & (evaluation["arm"] != released.RELEASED)]
    keys = cells[["arm", "kind", "snapshot"]].drop_duplicates().itertuples(index=False)
    for arm, kind, snapshot in sorted(keys, key=lambda k: (k[0], k[1], k[2] != "final")):
        for environment in [e for e in EVAL_ENVIRONMENTS if e in set(cells["environment"])]:
            means = _seed_means(evaluation, arm, kind, environment, snapshot).to_numpy()
            low, high = _interval(means, stats.stable_seed("released", "seeds", arm, kind, snapshot, environment))
            rows.append({"arm": arm, "kind": kind, "snapshot": snapshot, "environment": environment,
                         "seeds": len(means), "mean": means.mean(), "ci_low": low, "ci_high": high,
                         "seed_means": " ".join(f"{m:.2f}" for m in means)})
    return pd.DataFrame(rows)


def controls(fitted_setting: str | None) -> list[tuple[str, str, str, str]]:
    """(robust arm, robust kind, control arm, control kind): each robust agent beside the agent that
    had the same training without the attack."""
    fitted_control = f"cal-{fitted_setting}"
    pairs = []
    for kind in ("robust-l1", "robust-l2"):
        pairs.append(("finetune", kind, "finetune", "nominal"))
        pairs.append(("fitted", kind, fitted_control, "nominal"))
        pairs.append((released.PAPER_LENGTH, kind, released.PAPER_LENGTH, "nominal"))
    return pairs


ROBUST_ARMS = ("finetune", "fitted", released.PAPER_LENGTH)


def arm_curves(train: pd.DataFrame, fitted_setting: str | None) -> dict[str, dict[str, Curve]]:
    """Per robust arm: each kind's training curve (figures.convergence_curves: seed mean of the
    100-episode moving average, seeds cut to their common length); the `fitted` arm's nominal curve
    is its control's, the calibration's agents of the fitted setting."""
    curves = {}
    for arm in ROBUST_ARMS:
        rows = train[train["arm"] == arm]
        if arm == "fitted" and fitted_setting:
            rows = pd.concat([rows, train[(train["arm"] == f"cal-{fitted_setting}") & (train["kind"] == "nominal")]])
        if not rows.empty:
            curves[arm] = convergence_curves(rows)
    return curves


def curves_table(curves: dict[str, dict[str, Curve]]) -> pd.DataFrame:
    """One row per (arm, kind): where the seed-mean training curve converges (stays within 5% of its
    final level), its final level, and its peak (a curve that collapses converges only to its fall)."""
    rows = []
    for arm, kinds in curves.items():
        for kind, curve in kinds.items():
            peak = int(np.argmax(curve.mean))
            rows.append({"arm": arm, "kind": kind, "seeds": len(curve.seeds), "episodes": curve.n_episodes,
                         "convergence_episode": curve.convergence_episode, "final_level": float(curve.mean[-1]),
                         "peak_level": float(curve.mean[peak]), "peak_episode": int(curve.episodes[peak]),
                         "paper_convergence_episode": PAPER_CONVERGENCE.get(kind, math.nan)})
    return pd.DataFrame(rows)


def robust_tests(evaluation: pd.DataFrame, fitted_setting: str | None, snapshot: str = "final") -> pd.DataFrame:
    """Robust vs its control, both at the same snapshot ('final', or 'best': each run's picked
    snapshot), in its own attack and unattacked.

    Seed level: exact permutation test of the seed means (3 vs 3 seeds cannot go below p = 0.1: a
    direction, not significance); episode level: Welch's t-test over the pooled episodes (these
    trained agents). Each Holm-adjusted over the rows of this snapshot.

    One row has another control: the fine-tuned agents unattacked are held against the released agent
    they were fine-tuned from (the claim is that they keep its performance), not against the control of
    more training, whose agents collapsed. That agent is one agent: its policy-seed means (the action
    noise resampled) are not exchangeable with trained agents' seed means, so the seed-level test there
    is Welch's, of the robust seed means against them, and the row is read by the rule of "no loss"
    (analysis/verdicts.py: it holds if the 95% interval of the difference stays above minus the
    smallest effect that matters). Without the released agent's evaluation the row is left out."""
    rows = []
    released_agent = _cell(evaluation, released.RELEASED, "nominal", "nominal", "final")
    for arm, kind, control_arm, control_kind in controls(fitted_setting):
        if snapshot != "final" and control_arm.startswith("cal-"):
            continue  # the calibration's agents kept no best snapshot
        norm = kind.removeprefix("robust-")
        for environment in (Environment("mas", norm).name, "nominal"):
            robust = _seed_means(evaluation, arm, kind, environment, snapshot).to_numpy()
            r_episodes = _cell(evaluation, arm, kind, environment, snapshot)["return_scaled"].to_numpy()
            if arm == "finetune" and environment == "nominal":
                control = released_agent.groupby("policy_seed")["return_scaled"].mean().to_numpy()
                c_episodes = released_agent["return_scaled"].to_numpy()
                labels = {"control": "released agent", "control_unit": "policy seeds",
                          "test": "Welch: seed means vs the released agent's policy-seed means"}
            else:
                control = _seed_means(evaluation, control_arm, control_kind, environment, snapshot).to_numpy()
                c_episodes = _cell(evaluation, control_arm, control_kind, environment, snapshot)["return_scaled"].to_numpy()
                labels = {"control": f"{control_arm}/{control_kind}", "control_unit": "seeds",
                          "test": "permutation of seed means"}
            if len(robust) == 0 or len(control) == 0:
                continue
            if min(len(robust), len(control)) < 2:
                p, smallest = math.nan, math.nan
            elif labels["control_unit"] == "seeds":
                p = stats.permutation_test_means(robust, control)
                smallest = 2 / math.comb(len(robust) + len(control), len(robust))
            else:
                compared = verdicts.compare(pd.Series(robust), pd.Series(control))
                p, smallest = compared["p"], 0.0
                labels.update(ci_low=compared["ci_low"], ci_high=compared["ci_high"])
            rows.append({"arm": arm, "kind": kind, "snapshot": snapshot, **labels, "environment": environment,
                         "robust_seeds": len(robust), "control_seeds": len(control), "robust_mean": robust.mean(),
                         "control_mean": control.mean(), "difference": robust.mean() - control.mean(), "p": p,
                         "smallest_possible_p": smallest, "episode_p": stats.welch_t_test(r_episodes, c_episodes).p})
    table = pd.DataFrame(rows)
    if not table.empty:
        table["p_holm"] = stats.holm_bonferroni(table["p"].to_numpy())
        table["episode_p_holm"] = stats.holm_bonferroni(table["episode_p"].to_numpy())
        table["verdict"] = [_verdict(row) for _, row in table.iterrows()]
    return table


def _verdict(row) -> str:
    if row["control_unit"] != "seeds":  # the fine-tuned agents against the released agent: "no loss"
        said = verdicts.verdict("no loss", row["difference"], row["ci_low"], row["ci_high"], row["p_holm"])
        return (f"{said} (the rule of no loss, margin {verdicts.SESOI}: difference {row['difference']:+.2f} "
                f"[{row['ci_low']:+.2f}, {row['ci_high']:+.2f}])")
    attacked = row["environment"] != "nominal"
    seed_level = not math.isnan(row["p_holm"]) and row["p_holm"] < 0.05
    if seed_level:
        better = row["difference"] > 0
        if attacked:
            return "holds: robust agent more robust" if better else "does not hold: robust agent less robust"
        return "robust agent better unattacked" if better else "does not hold: robust agent worse unattacked"
    if row["episode_p_holm"] < 0.05:
        direction = "better" if row["difference"] > 0 else "worse"
        where = "under attack" if attacked else "unattacked"
        reach = (f"; {row['robust_seeds']} vs {row['control_seeds']} {row['control_unit']} cannot reach p < 0.05"
                 if row["smallest_possible_p"] > 0.05 else "; not significant over seeds")
        return f"cannot tell over seeds: these robust agents {direction} {where} (episodes{reach})"
    return "no difference detected"


def arms_markdown(arms: pd.DataFrame, tests: pd.DataFrame) -> list[str]:
    lines = ["## Robust agents as the authors' code would make them", "",
             "`finetune`: the released agent trained on for as many updates again as it had, under MAS-l1 or MAS-l2, "
             "or without attack (the control for \"more training\"), from its weights, normaliser and Adam state. "
             "`fitted`: the fitted recipe from scratch for the released agent's length; its control is the "
             "calibration's nominal agents of that setting. `fitted-paper-length`: the same for the paper's "
             f"{released.PAPER_LENGTH_EPISODES:,} "
             "episodes, with its own nominal agents. Means of seed means, 95% CI over seeds.", "",
             "| arm | agent | snapshot | environment | seeds | mean [CI] | seed means |", "|---|---|---|---|---|---|---|"]
    for row in arms.itertuples():
        lines.append(f"| {row.arm} | {row.kind} | {row.snapshot} | {row.environment} | {row.seeds} | "
                     f"{row.mean:.2f} {_ci(row.ci_low, row.ci_high)} | {row.seed_means} |")
    titles = {"final": ("final agents", ""),
              "best": ("best snapshots", "Each robust run's picked snapshot (see the selection below) against its "
                       "control's, Holm-adjusted over these rows; the `fitted` arm's control, the calibration's "
                       "agents, kept no snapshot.")}
    for snapshot, (title, text) in titles.items():
        rows = tests[tests["snapshot"] == snapshot] if not tests.empty else tests
        if rows.empty:
            continue
        lines += ["", f"### Robust vs its control ({title})", "", *([text, ""] if text else []),
                  *(["The fine-tuned agents unattacked are held against the released agent itself (its "
                     "policy-seed means; Welch's test, they are not exchangeable with trained agents' seed means).",
                     ""] if (rows["control_unit"] != "seeds").any() else []),
                  "| arm | robust | control | environment | robust | control | difference | seed p (Holm) "
                  "| episode p (Holm) | verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
        for row in rows.itertuples():
            lines.append(f"| {row.arm} | {row.kind} | {row.control} | {row.environment} | {row.robust_mean:.2f} | "
                         f"{row.control_mean:.2f} | {row.difference:+.2f} | {row.p_holm:.2g} | "
                         f"{row.episode_p_holm:.2g} | {row.verdict} |")
    return lines


def curves_markdown(table: pd.DataFrame) -> list[str]:
    lines = ["### Training curves", "",
             "The training reward (return / 100 of the episodes the agent trained on, under its own attack) as "
             "the seed mean of each seed's 100-episode moving average; seeds cut to their common length. "
             "Converged: the first episode from which the curve stays within 5% of its final level. The "
             "`fitted` arm's nominal row is its control, the calibration's agents of the fitted setting. Figures: "
             "`paper_figures/released/convergence-<arm>.png`.", "",
             "| arm | agent | seeds | episodes | converged at | final level | peak (at episode) | paper: converged at |",
             "|---|---|---|---|---|---|---|---|"]
    for row in table.itertuples():
        paper = "" if math.isnan(row.paper_convergence_episode) else f"{row.paper_convergence_episode:,.0f}"
        lines.append(f"| {row.arm} | {row.kind} | {row.seeds} | {row.episodes:,} | {row.convergence_episode:,} | "
                     f"{row.final_level:.2f} | {row.peak_level:.2f} ({row.peak_episode:,}) | {paper} |")
    return lines
