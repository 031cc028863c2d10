"""What the lander feels of an attack (docs/method.md, section 16, "LAS as the lander feels it").

An attack's budget pays for its displacement delta before the action box clips clip(clip(a) + delta, -1, 1);
what the environment executes is the effective perturbation, the executed action minus the clipped sampled
one (section 5's diagnostics, logged for every episode). Per cell the two are read per step, weighted by the
episodes' lengths, in the attack's own norm: `charged` and `felt`, and the share of the per-step budget the
lander feels (B for MAS; for LAS budget-matched at B, a block of H steps holds B H in l1 and B sqrt(H) in l2,
B a step either way). The box-aware LAS (`lasbox-...`) is charged what it executes, so its two agree.

`cell_felt` is pure over one cell's episodes; `load` is the IO (receipt -> run -> episodes); `felt_table`
summarises the cells per kind, attack setting and budget.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.loader import evaluation_episodes
from study import tracking
from study.config import Environment

SNAPSHOT = "las_felt.parquet"
COLUMNS = ["kind", "seed", "budget", "environment", "steps", "charged", "felt"]


def cell_felt(episodes: pd.DataFrame) -> dict:
    """One cell's episodes (length, attack_delta_norm, effective_perturbation_norm: per-episode means of the
    per-step norms) -> {steps, charged, felt}: the per-step means over all its steps."""
    steps = episodes["length"].to_numpy(float)
    total = steps.sum()
    per_step = lambda column: float((episodes[column].to_numpy(float) * steps).sum() / total)  # noqa: E731
    return {"steps": int(total), "charged": per_step("attack_delta_norm"), "felt": per_step("effective_perturbation_norm")}


def load(results_dir: Path, jobs: list, budget_of) -> pd.DataFrame:
    """COLUMNS for every attacked test cell of `jobs` (study.plan.Job evaluations whose receipts exist): MAS, LAS
    and the box-aware LAS cells; budget_of(job, receipt) -> the attack budget of its cells."""
    store = tracking.client(results_dir)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for job in jobs:
            for receipt, cell, frame in evaluation_episodes(store, job, tmp):
                environment = Environment.parse(cell) if "-s" not in cell and "-p" not in cell else None
                if environment is None or environment.attack not in ("mas", "las"):
                    continue
                rows.append({"kind": job.kind, "seed": job.seed, "budget": float(budget_of(job, receipt)),
                             "environment": cell, **cell_felt(frame)})
    frame = pd.DataFrame(rows, columns=COLUMNS).drop_duplicates(["kind", "seed", "budget", "environment"])
    return frame.sort_values(["kind", "seed", "budget", "environment"], kind="stable").reset_index(drop=True)


def setting(environment: str) -> tuple[str, str, int]:
    """(attack label, norm, H) of a cell: 'MAS', 'LAS' (the authors', charged before the box) or 'box-aware LAS'."""
    parsed = Environment.parse(environment)
    if parsed.attack == "mas":
        return "MAS", parsed.norm, 0
    return ("box-aware LAS" if parsed.box else "LAS"), parsed.norm, parsed.horizon


def felt_table(cells: pd.DataFrame) -> pd.DataFrame:
    """Per (budget, norm, attack, H, block, kind): the mean over agents of the per-step charged and felt
    perturbation and the share of the per-step budget felt (felt / B), with the number of agents."""
    rows = []
    for row in cells.itertuples(index=False):
        attack, norm, horizon = setting(row.environment)
        block = Environment.parse(row.environment).block if attack != "MAS" else ""
        rows.append({"budget": row.budget, "norm": norm, "attack": attack, "horizon": horizon, "block": block,
                     "kind": row.kind, "seed": row.seed, "charged": row.charged, "felt": row.felt})
    frame = pd.DataFrame(rows)
    keys = ["budget", "norm", "attack", "horizon", "block", "kind"]
    table = frame.groupby(keys, as_index=False, sort=False).agg(agents=("seed", "nunique"), charged=("charged", "mean"),
                                                                  felt=("felt", "mean"))
    per_step_budget = np.where(table["block"].isin(("matched", "")), table["budget"], np.nan)
    table["felt_share"] = table["felt"] / per_step_budget
    order = {"MAS": 0, "LAS": 1, "box-aware LAS": 2}
    return table.sort_values(["budget", "norm", "attack", "horizon", "kind"],
                             key=lambda c: c.map(order) if c.name == "attack" else c, kind="stable").reset_index(drop=True)


def markdown(table: pd.DataFrame) -> list[str]:
    """The LAS pages' section of felt_table, at the matched budget (B = 1)."""
    matched = table[(table["budget"] == 1.0) & table["block"].isin(("matched", ""))]
    lines = ["## What the lander feels", "",
             "Descriptive (docs/method.md, section 16). Per step, in the attack's norm, mean over agents: the "
             "perturbation the budget is charged for (before the action box clips it) and the one the lander executes "
             "(executed action minus the clipped sampled action), and the share of the per-step budget felt (B = 1 a "
             "step for MAS and for LAS matched to it). The authors' LAS is charged before the box: in l1 its temporal "
             "allocation piles a block's budget onto a few large displacements that the box cuts away, so 'LAS is "
             "weaker than MAS at a matched budget' is mostly that. The box-aware LAS is charged what it executes.", "",
             "| norm | attack | H | kind | agents | charged a step | felt a step | share of the budget felt |",
             "|---|---|---|---|---|---|---|---|"]
    for row in matched.itertuples(index=False):
        lines.append(f"| {row.norm} | {row.attack} | {row.horizon or '-'} | {row.kind} | {row.agents} | "
                     f"{row.charged:.3f} | {row.felt:.3f} | {row.felt_share:.2f} |")
    attacks = set(matched["attack"])
    if "box-aware LAS" not in attacks:
        lines += ["", "The box-aware LAS has not run for these agents (`make lasbox-jobs`)."]
    return lines + [""]
