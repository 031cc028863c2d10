"""What selecting a snapshot does to a number: the selection score, the same snapshot on fresh
episodes, and the final agent."""

from __future__ import annotations

import pandas as pd

from analysis.released.common import _seed_means
from study import released
from study.config import SELECT_ENV_SEED, TEST_ENV_SEED, Environment, RunConfig, job_eval_episodes

def selection_table(runs: pd.DataFrame, evaluation: pd.DataFrame) -> pd.DataFrame:
    """Per arm and kind with selection: the best snapshot's selection score (its few fixed episodes),
    the same snapshot on the full protocol's fresh seeds, and the final agent there, all in the
    environment it trained in; inflation = selection score - fresh score of the picked snapshot."""
    rows = []
    selected = runs[runs["selection_best_return"].notna()]
    for (arm, kind), group in selected.groupby(["arm", "kind"], sort=True):
        environment = "nominal" if kind == "nominal" else Environment("mas", kind.removeprefix("robust-")).name
        score = group.set_index("seed")["selection_best_return"] / 100.0
        best = _seed_means(evaluation, arm, kind, environment, "best")
        final = _seed_means(evaluation, arm, kind, environment, "final")
        seeds = sorted(set(score.index) & set(best.index) & set(final.index))
        if not seeds:
            continue
        inflation = (score[seeds] - best[seeds]).to_numpy()
        rows.append({"arm": arm, "kind": kind, "environment": environment, "seeds": len(seeds),
                     "selection_score": score[seeds].mean(), "best_snapshot_fresh": best[seeds].mean(),
                     "final_fresh": final[seeds].mean(), "inflation": inflation.mean(),
                     "inflation_min": inflation.min(), "inflation_max": inflation.max(),
                     "best_minus_final": (best[seeds] - final[seeds]).mean(),
                     "best_updates": " ".join(str(int(u)) for u in group.set_index("seed").loc[seeds, "selection_best_update"])})
    return pd.DataFrame(rows)


def selection_markdown(selection: pd.DataFrame) -> list[str]:
    lines = []
    if not selection.empty:
        lines += ["", "### Snapshot selection: what picking the best does to a number", "",
                  f"Every {released.SELECT_EVERY} updates ({released.PAPER_LENGTH_SELECT_EVERY} in "
                  f"`{released.PAPER_LENGTH}`) the agent played {RunConfig.select_episodes} fixed episodes "
                  f"(environment seeds {SELECT_ENV_SEED} + i) in the environment it trained in, and the best-scoring "
                  "snapshot was kept. Fresh: the same snapshot, and the final agent, on the study's "
                  f"{job_eval_episodes(released.PROFILE)} paired episodes (seeds {TEST_ENV_SEED} + i). "
                  "Inflation: selection score minus the picked snapshot's fresh score.", "",
                  "| arm | agent | environment | seeds | selection score | best snapshot, fresh | final agent, fresh "
                  "| inflation (min to max) | best - final | best at update |", "|---|---|---|---|---|---|---|---|---|---|"]
        for row in selection.itertuples():
            lines.append(f"| {row.arm} | {row.kind} | {row.environment} | {row.seeds} | {row.selection_score:.2f} | "
                         f"{row.best_snapshot_fresh:.2f} | {row.final_fresh:.2f} | {row.inflation:+.2f} "
                         f"({row.inflation_min:+.2f} to {row.inflation_max:+.2f}) | {row.best_minus_final:+.2f} | "
                         f"{row.best_updates} |")
    return lines
