"""Does `--ppo.update-path fast` learn as the reference does? The analysis written down before its
runs (docs/method.md, section 11): per agent kind, the seed-level difference fast - reference of
the final evaluation return in the kind's own environment and of the training curve's area, with
95% t-intervals over the paired seeds, judged against a margin of 0.1 in return / 100.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis import stats
from analysis.loader import agents_episodes, finished_jobs
from study import plan

MARGIN = 0.1
"""the smallest difference in return / 100 that matters, fixed before the runs"""
OWN_ENVIRONMENT = {"nominal": "nominal", "robust-l1": "mas-l1"}
"""where each kind's final return is compared: the environment it trained in"""
ENDPOINTS = {"final return": "E1: final evaluation return / 100 in the kind's own environment",
             "curve area": "E2: mean return / 100 of the run's training episodes"}
SNAPSHOT_FILES = {"train": "train_episodes.parquet", "eval": "eval_episodes.parquet"}
TRAIN_COLUMNS = ["path", "kind", "seed", "episode", "return_scaled"]
EVAL_COLUMNS = ["path", "kind", "seed", "environment", "episode", "return_scaled"]
WINDOW = 100
"""episodes of the training curves' moving average"""


# --------------------------------------------------------------------------- IO


def load(results_dir: Path, size: str = "full", available_only: bool = False) -> dict[str, pd.DataFrame]:
    """{'train': every run's training episodes, 'eval': every evaluation's episodes}, read from the
    store through the jobs' receipts (study.plan's fast_path_jobs); refuses unless every job is evaluated
    (available_only: the agents that are)."""
    jobs = finished_jobs(plan.fast_path_jobs(Path(results_dir), size), lambda job: job.name,
                         f"experiment {plan.FAST_PATH!r}", f"{plan.FAST_PATH}-jobs", available_only)
    training, evaluation = agents_episodes(results_dir, jobs, arm="path")
    return {"train": training[TRAIN_COLUMNS], "eval": evaluation[EVAL_COLUMNS]}


# --------------------------------------------------------------------------- statistics


def seed_endpoints(train: pd.DataFrame, evaluation: pd.DataFrame) -> pd.DataFrame:
    """One row per (path, kind, seed): the final return in the kind's own environment and the curve area."""
    own = evaluation[evaluation["environment"] == evaluation["kind"].map(OWN_ENVIRONMENT)]
    final = own.groupby(["path", "kind", "seed"])["return_scaled"].mean().rename("final return")
    area = train.groupby(["path", "kind", "seed"])["return_scaled"].mean().rename("curve area")
    return pd.concat([final, area], axis=1).reset_index()


def comparison_table(endpoints: pd.DataFrame) -> pd.DataFrame:
    """One row per (kind, endpoint): seeds with both paths, each path's mean over seeds, the mean paired
    difference fast - reference with its 95% t-interval, Welch's p over seed means, the verdict."""
    rows = []
    for kind in OWN_ENVIRONMENT:
        for endpoint in ENDPOINTS:
            wide = endpoints[endpoints["kind"] == kind].pivot(index="seed", columns="path", values=endpoint)
            wide = wide.dropna() if set(plan.FAST_PATH_PATHS) <= set(wide.columns) else wide.iloc[0:0]
            row = {"kind": kind, "endpoint": endpoint, "seeds": len(wide)}
            if len(wide) >= 2:
                difference = (wide["fast"] - wide["reference"]).to_numpy()
                mean, low, high = stats.mean_t_interval(difference)
                welch = stats.welch_t_test(wide["fast"], wide["reference"]).p
            else:
                mean = low = high = welch = np.nan
            row.update({"reference": float(wide["reference"].mean()) if len(wide) else np.nan,
                        "fast": float(wide["fast"].mean()) if len(wide) else np.nan,
                        "difference": mean, "ci_low": low, "ci_high": high, "welch_p": welch,
                        "verdict": stats.equivalence_verdict(low, high, MARGIN)})
            rows.append(row)
    return pd.DataFrame(rows)


def training_curves(train: pd.DataFrame) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """(path, kind) -> (episodes, the seed-mean 100-episode moving average), over the episodes every seed has."""
    curves = {}
    for (path, kind), group in train.groupby(["path", "kind"], sort=False):
        wide = group.pivot(index="episode", columns="seed", values="return_scaled").dropna()
        if len(wide) >= WINDOW:
            curves[(path, kind)] = (wide.index.to_numpy()[WINDOW - 1:],
                                    stats.moving_average(wide.to_numpy().mean(axis=1), WINDOW))
    return curves


def plot_training_curves(curves: dict) -> Figure:
    fig = Figure(figsize=(9, 3.4))
    axes = fig.subplots(1, len(OWN_ENVIRONMENT), sharey=True)
    for ax, kind in zip(axes, OWN_ENVIRONMENT):
        for path, style in zip(plan.FAST_PATH_PATHS, ("-", "--")):
            if (path, kind) in curves:
                episodes, curve = curves[(path, kind)]
                ax.plot(episodes, curve, style, label=f"update path {path}")
        ax.set_title(kind)
        ax.set_xlabel("training episode")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("return / 100")
    fig.suptitle(f"training return, {WINDOW}-episode moving average of the seed mean", fontsize="medium")
    if axes[0].lines:
        axes[0].legend(loc="lower right")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- the page


def _number(value: float) -> str:
    return "-" if not np.isfinite(value) else f"{value:.2f}"


def _counts(values: pd.Series) -> str:
    """'3,000' when every run has the same count, else its range."""
    low, high = int(values.min()), int(values.max())
    return f"{low:,}" if low == high else f"{low:,} to {high:,}"


def markdown(tables: dict[str, pd.DataFrame], table: pd.DataFrame, endpoints: pd.DataFrame, jobs: int,
             preliminary: str = "") -> str:
    seeds = sorted(endpoints["seed"].unique())
    keys = ["path", "kind", "seed"]
    evaluated = len(endpoints)
    train_episodes = _counts(tables["train"].groupby(keys)["episode"].nunique())
    eval_episodes = _counts(tables["eval"].groupby([*keys, "environment"])["episode"].nunique())
    lines = ["# The fast update path against the reference", ""]
    if preliminary:
        lines += [f"**Preliminary:** {preliminary}", ""]
    lines += [
        "Does `--ppo.update-path fast` (`study/fast_update.py`) learn as the reference path does? The analysis "
        "was written down before these runs (docs/method.md, section 11). The fitted authors' recipe "
        f"(`{plan.FAST_PATH_RECIPE}`, as the paper-length arm runs it) trained for {train_episodes} "
        f"episodes per run, agent kinds {' and '.join(OWN_ENVIRONMENT)}, each seed once per path; every final "
        f"agent evaluated on {eval_episodes} paired episodes per environment. {evaluated} of {jobs} jobs "
        f"evaluated; seeds {', '.join(map(str, seeds))}.", "",
        f"Difference: fast - reference, paired by seed; 95% t-interval over seeds. Margin: {MARGIN} in return / 100. "
        f"Verdict: \"the same\" if the interval lies inside [-{MARGIN}, {MARGIN}], \"differs\" if it excludes 0, "
        "else \"cannot tell\". Welch's p: over the seed means, unpaired.", "",
        "| kind | endpoint | seeds | reference | fast | difference [95% CI] | Welch p | verdict |",
        "|---|---|---|---|---|---|---|---|"]
    for row in table.itertuples(index=False):
        lines.append(f"| {row.kind} | {row.endpoint} | {row.seeds} | {_number(row.reference)} | {_number(row.fast)} | "
                     f"{_number(row.difference)} [{_number(row.ci_low)}, {_number(row.ci_high)}] | "
                     f"{'-' if not np.isfinite(row.welch_p) else f'{row.welch_p:.2g}'} | {row.verdict} |")
    lines += ["", "Endpoints: " + "; ".join(f"{name}: {text}" for name, text in ENDPOINTS.items()) + ".", "",
              "Per seed:", "", "| kind | seed | " + " | ".join(f"{e} ({p})" for e in ENDPOINTS for p in plan.FAST_PATH_PATHS) + " |",
              "|---|---|" + "---|" * (len(ENDPOINTS) * len(plan.FAST_PATH_PATHS))]
    for (kind, seed), group in endpoints.groupby(["kind", "seed"], sort=False):
        by_path = group.set_index("path")
        values = [_number(by_path[e].get(p, np.nan)) for e in ENDPOINTS for p in plan.FAST_PATH_PATHS]
        lines.append(f"| {kind} | {seed} | " + " | ".join(values) + " |")
    lines += ["", f"Training curves: `paper_figures/{plan.FAST_PATH}/training-curves.png`.", ""]
    return "\n".join(lines)


def outputs(tables: dict[str, pd.DataFrame], results_dir: Path, size: str = "full", preliminary: str = "") -> dict:
    """{file name: table, page text or figure} of the experiment's page."""
    endpoints = seed_endpoints(tables["train"], tables["eval"])
    table = comparison_table(endpoints)
    jobs = sum(job.stage == "train" for job in plan.fast_path_jobs(Path(results_dir), size))
    return {"fast-path.md": markdown(tables, table, endpoints, jobs, preliminary), "fast-path.csv": table,
            "training-curves": plot_training_curves(training_curves(tables["train"]))}
