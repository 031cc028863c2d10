"""Claim 2 over agents: the faithful arm's analysis, as docs/method.md section 12 fixed it before the
runs (commit PLAN_COMMIT). Per claim, projection and snapshot rule: the seed-level difference, its
95% t-interval, the test over seeds (paired for claim 1, Welch for claims 2 and 3), Holm over the l1
and l2 rows of a claim and rule, and the verdict of the pre-registered rule with the smallest effect
that matters, SESOI. Pure functions over a table of seed means; `load` is the IO.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import sensitivity, verdicts
from analysis.loader import MissingRunsError, cells_episodes
from analysis.stats import t_test_power
from study import plan
from study.config import Environment

PLAN_COMMIT = "e17d76d"
"""the commit that recorded this analysis (docs/method.md, section 12) before any run of the arm"""
SESOI = verdicts.SESOI
PRIMARY = {"the attack hurts the nominal agent": "own",
           "adversarial training makes the agent robust": "matched",
           "robust agents keep their nominal performance": "matched"}
"""each claim's primary rule; the other rules are its checks"""
RULES = ("matched", "own", "final")
PROJECTIONS = ("l1", "l2")
EXPECTS = {"the attack hurts the nominal agent": "decrease",
           "adversarial training makes the agent robust": "increase",
           "robust agents keep their nominal performance": "no loss"}
"""what each claim says of its difference (analysis.verdicts.EXPECTS)"""
PLANNED_SPREAD = 0.2
"""the standard deviation of seed means that the plan's power calculation took (docs/method.md, section 12)"""
PLANNED_ALPHA = 0.025
"""the level of Holm's first step over two rows, at which the plan computed its power"""


@dataclass(frozen=True)
class Side:
    """One side of a comparison: an agent kind in an environment, at the snapshot a rule names."""

    kind: str
    environment: str
    snapshot: str


def sides(claim: str, projection: str, rule: str) -> tuple[Side, Side]:
    """The two cells a claim compares under a rule (docs/method.md, section 12): (left, right), the
    difference being left - right."""
    attack, robust = Environment("mas", projection).name, f"robust-{projection}"
    best = lambda environment: "final" if rule == "final" else f"best-in-{environment}"  # noqa: E731
    if claim == "the attack hurts the nominal agent":  # the same agents unattacked and attacked
        attacked = best("nominal") if rule == "own" else best(attack)
        return Side("nominal", attack, attacked), Side("nominal", "nominal", best("nominal"))
    if claim == "adversarial training makes the agent robust":
        nominal_pick = best("nominal") if rule == "own" else best(attack)
        return Side(robust, attack, best(attack)), Side("nominal", attack, nominal_pick)
    if claim == "robust agents keep their nominal performance":
        robust_pick = best(attack) if rule == "own" else best("nominal")
        return Side(robust, "nominal", robust_pick), Side("nominal", "nominal", best("nominal"))
    raise ValueError(f"unknown claim {claim!r}; known: {', '.join(PRIMARY)}")


def _values(means: pd.DataFrame, side: Side) -> pd.Series:
    cell = means[(means["kind"] == side.kind) & (means["environment"] == side.environment)
                 & (means["snapshot"] == side.snapshot)]
    return cell.set_index("seed")["return_scaled"].sort_index()


def verdict(claim: str, difference: float, low: float, high: float, p_holm: float) -> str:
    """The pre-registered reading of one row (docs/method.md, section 12)."""
    return verdicts.verdict(EXPECTS[claim], difference, low, high, p_holm)


def claims_table(means: pd.DataFrame) -> pd.DataFrame:
    """One row per claim, rule and projection: both sides' seed means, the difference with its 95%
    interval, the test's p before and after Holm over the projections, and the verdict.

    means: columns kind, seed, snapshot, environment, return_scaled (a seed's mean over its episodes)."""
    rows = []
    for claim, primary in PRIMARY.items():
        for rule in (primary, *(r for r in RULES if r != primary)):
            group = []
            for projection in PROJECTIONS:
                left, right = sides(claim, projection, rule)
                x, y = _values(means, left), _values(means, right)
                row = {"claim": claim, "rule": rule, "primary": rule == primary, "projection": projection,
                       "left": f"{left.kind} in {left.environment} ({left.snapshot})",
                       "right": f"{right.kind} in {right.environment} ({right.snapshot})",
                       "seeds": f"{len(x)} vs {len(y)}", "left_mean": x.mean(), "right_mean": y.mean()}
                # the same agents attacked and not: paired by seed; two kinds: Welch over seed means
                row.update(verdicts.compare(x, y, paired=claim == "the attack hurts the nominal agent"))
                group.append(row)
            for row, adjusted in zip(group, verdicts.holm([row["p"] for row in group])):
                row["p_holm"] = adjusted
            for row in group:
                row["verdict"] = verdict(claim, row["difference"], row["ci_low"], row["ci_high"], row["p_holm"])
            rows += group
    return pd.DataFrame(rows)


def power_table(means: pd.DataFrame) -> pd.DataFrame:
    """The plan's power beside the spread measured: per primary Welch row (claims 2 and 3), the pooled
    standard deviation of the two sides' seed means, and the power of a two-sided t-test at
    PLANNED_ALPHA to detect the smallest effect that matters, under the plan's spread and under the
    one measured. Descriptive: it says how much a "cannot tell" of that row weighs, and changes no verdict.

    means: as claims_table's."""
    rows = []
    for claim, rule in PRIMARY.items():
        if claim == "the attack hurts the nominal agent":  # paired: its spread is that of the differences
            continue
        for projection in PROJECTIONS:
            x, y = (_values(means, side) for side in sides(claim, projection, rule))
            n_x, n_y = len(x), len(y)
            enough = min(n_x, n_y) >= 2  # a spread needs two seeds a side (the smoke size has one)
            pooled = (float(np.sqrt(((n_x - 1) * x.var(ddof=1) + (n_y - 1) * y.var(ddof=1)) / (n_x + n_y - 2)))
                      if enough else float("nan"))
            power = lambda sd: (t_test_power(SESOI / sd, n_x, n_y, alpha=PLANNED_ALPHA)  # noqa: E731
                                if enough and sd > 0 else float("nan"))
            rows.append({"claim": claim, "projection": projection, "rule": rule, "seeds": f"{n_x} vs {n_y}",
                         "planned_sd": PLANNED_SPREAD, "measured_sd": pooled,
                         "power_planned": power(PLANNED_SPREAD), "power_measured": power(pooled)})
    return pd.DataFrame(rows)


def sensitivity_table(means: pd.DataFrame) -> pd.DataFrame:
    """The primary rows under other readings (analysis.sensitivity; docs/method.md, section 16): the exact
    permutation and rank tests, a bootstrap interval and the leave-one-seed-out range of the difference and
    of Holm's p, each test adjusted over l1 and l2 as the plan's is. Added after the runs and descriptive.

    means: as claims_table's."""
    rows = []
    for claim, rule in PRIMARY.items():
        group = []
        for projection in PROJECTIONS:
            x, y = (_values(means, side) for side in sides(claim, projection, rule))
            if claim == "the attack hurts the nominal agent":  # paired by seed, as its planned test
                both = pd.concat([x, y], axis=1, keys=["x", "y"]).dropna()
                group.append(sensitivity.sensitivity_row((both["x"] - both["y"]).to_numpy()))
            else:
                group.append(sensitivity.sensitivity_row(x.to_numpy(), y.to_numpy()))
        rows += [{"claim": claim, "projection": projection, "rule": rule, **row}
                 for projection, row in zip(PROJECTIONS, sensitivity.holm_rows(group))]
    return pd.DataFrame(rows)


def seed_means(evaluation: pd.DataFrame) -> pd.DataFrame:
    """evaluation: one row per episode (kind, seed, snapshot, environment, return_scaled) -> seed means."""
    return (evaluation.groupby(["kind", "seed", "snapshot", "environment"], as_index=False)["return_scaled"].mean())


def load(results_dir: Path, size: str = "full", available_only: bool = False, part: str = "arm") -> pd.DataFrame:
    """Every evaluation's episodes of the experiment's part `part` (the arm, or the noise-trained control),
    read from the store through its receipts; refuses unless every job is evaluated (available_only: those
    that are)."""
    jobs = [job for job in plan.faithful_jobs(Path(results_dir), size) if job.stage == "evaluate" and job.part == part]
    done = [job for job in jobs if job.receipt.exists()]
    if not done or (len(done) < len(jobs) and not available_only):
        target = f"{plan.FAITHFUL}-jobs" if part == "arm" else f"{plan.FAITHFUL}-{part}-jobs"
        raise MissingRunsError(f"{len(done)} of the {len(jobs)} evaluations of part {part!r} of experiment "
                               f"{plan.FAITHFUL!r} are done; `make import PROFILE={plan.FAITHFUL}` loads the committed ones (minutes), `make "
                               f"{target}` trains the rest (hours), or look at those done with --available")

    def columns(job, receipt: dict, environment: str) -> dict:
        return dict(kind=job.kind, seed=job.seed, environment=environment, snapshot=receipt.get("snapshot", "final"))

    frame = cells_episodes(results_dir, done, columns)
    return frame[["kind", "seed", "snapshot", "environment", "episode", "return_scaled"]]


SNAPSHOT_FILES = {"eval": "eval_episodes.parquet"}


def _number(value: float, digits: int = 2) -> str:
    return "-" if not np.isfinite(value) else f"{value:.{digits}f}"


def _p(value: float) -> str:
    return "-" if not np.isfinite(value) else f"{value:.2g}"


def sensitivity_markdown(table: pd.DataFrame) -> list[str]:
    """The page's section of sensitivity_table."""
    lines = ["## Sensitivity of the primary rows (added after the runs, descriptive)", "",
             "Not part of the plan: no verdict above changes with it (docs/method.md, section 16). The same seed means "
             "under an exact permutation test (every split of the agents; every sign flip for the paired claim 1), an "
             "exact rank test (Mann-Whitney; Wilcoxon's signed rank for claim 1), each with Holm over l1 and l2; a "
             f"percentile bootstrap interval ({sensitivity.BOOTSTRAP_RESAMPLES:,} resamples of the seeds, seeded); and "
             "each seed dropped in turn: the range of the difference and of the planned test's Holm p, and in how "
             f"many drops that p is at or above {verdicts.ALPHA}.", "",
             "| claim | projection | rule | difference | planned test, p (Holm) | permutation, p (Holm) | rank test, "
             "p (Holm) | bootstrap 95% interval | leave one out: difference | leave one out: p (Holm) | "
             "drops not significant |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in table.itertuples(index=False):
        lines.append(f"| {row.claim} | {row.projection} | {row.rule} | {_number(row.difference)} | "
                     f"{_p(row.p_planned_holm)} | {_p(row.p_permutation_holm)} | {_p(row.p_rank_holm)} | "
                     f"[{_number(row.boot_low)}, {_number(row.boot_high)}] | {_number(row.drop_low)} to "
                     f"{_number(row.drop_high)} | {_p(row.drop_p_low)} to {_p(row.drop_p_high)} | "
                     f"{row.drops_not_significant} of {row.drop_count} |")
    return lines + [""]


def markdown(table: pd.DataFrame, evaluation: pd.DataFrame, jobs: int, preliminary: str = "",
             power: pd.DataFrame | None = None, sensitive: pd.DataFrame | None = None) -> str:
    """The page: the primary rows first (one headline per claim and projection), every check below, then
    the plan's power beside the spread measured (power_table) and the primary rows' sensitivity
    (sensitivity_table), where there are seeds enough for them."""
    seeds = sorted(evaluation["seed"].unique())
    evaluated = evaluation[["kind", "seed", "snapshot"]].drop_duplicates().shape[0]
    lines = ["# Claim 2 over agents: the faithful arm", ""]
    if preliminary:
        lines += [f"**Preliminary:** {preliminary}", ""]
    lines += [f"The analysis of docs/method.md, section 12, fixed at commit {PLAN_COMMIT} before the arm's first run. "
              f"{evaluated} of {jobs} evaluations done; seeds {', '.join(map(str, seeds))}. Differences are left - right "
              f"in return / 100 over seed means, 95% t-intervals; p after Holm over l1 and l2; the smallest effect that "
              f"matters {SESOI}.", ""]
    for title, primary in (("Primary analysis", True), ("Checks: the other snapshot rules", False)):
        lines += [f"## {title}", "", "| claim | projection | rule | left | right | seeds | difference [95% CI] | test | "
                  "p (Holm) | verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
        for row in table[table["primary"] == primary].itertuples(index=False):
            lines.append(f"| {row.claim} | {row.projection} | {row.rule} | {row.left}: {_number(row.left_mean)} | "
                         f"{row.right}: {_number(row.right_mean)} | {row.seeds} | {_number(row.difference)} "
                         f"[{_number(row.ci_low)}, {_number(row.ci_high)}] | {row.test} | "
                         f"{'-' if not np.isfinite(row.p_holm) else f'{row.p_holm:.2g}'} | {row.verdict} |")
        lines.append("")
    if power is not None and len(power):
        lines += ["## The plan's power beside the spread measured", "",
                  f"Descriptive; no verdict changes with it. The pooled standard deviation of the two sides' seed means, "
                  f"and the power of the two-sided t-test at alpha {PLANNED_ALPHA} (Holm's first step) to detect a "
                  f"difference of {SESOI}, under the plan's spread and under the one measured.", "",
                  "| claim | projection | rule | seeds | sd, planned | sd, measured | power, planned | power, measured |",
                  "|---|---|---|---|---|---|---|---|"]
        for row in power.itertuples(index=False):
            lines.append(f"| {row.claim} | {row.projection} | {row.rule} | {row.seeds} | {_number(row.planned_sd)} | "
                         f"{_number(row.measured_sd)} | {_number(row.power_planned)} | {_number(row.power_measured)} |")
        lines.append("")
    if sensitive is not None and len(sensitive):
        lines += sensitivity_markdown(sensitive)
    return "\n".join(lines)


def outputs(evaluation: pd.DataFrame, results_dir: Path, size: str = "full", preliminary: str = "") -> dict:
    means = seed_means(evaluation)
    table = claims_table(means)
    jobs = sum(job.stage == "evaluate" and job.part == "arm" for job in plan.faithful_jobs(Path(results_dir), size))
    enough = means.groupby(["kind", "snapshot", "environment"])["seed"].nunique().min() >= 3  # not the smoke size
    sensitive = sensitivity_table(means) if enough else None
    return {"faithful.md": markdown(table, evaluation, jobs, preliminary, power_table(means), sensitive),
            "faithful.csv": table}
