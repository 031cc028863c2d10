"""The full-strength adversary's pilot (docs/method.md, section 16): which PPO setting of study.plan.EDGE_SETTINGS
the full-strength adversaries run at, chosen on the pilot victims' selection episodes only.

Each pilot job trains one adversary (the radial clip onto the closed ball, its mean started at the victim's worst
push, chosen in the job on the same 20 selection episodes) and evaluates its victim under it. Per setting, victim
and ball: the victim's selection mean under the worst push the adversary started from, under the trained
adversary, and the test mean beside them (never used in the choice). The chosen setting has the lowest mean
selection return over its (victim, ball) pairs. `pilot_rows` is the IO (receipts), the rest is pure.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from study import plan
from study.config import SELECT_ENV_SEED, Environment
from study.receipts import read_receipt, receipt_path

PROFILE = "paper"
COLUMNS = ["setting", "victim", "norm", "adversary_seed", "push", "push_selection", "learned_selection", "learned_test"]


def pilot_rows(results_dir: Path) -> pd.DataFrame:
    """COLUMNS per finished pilot job (return / 100): its setting, victim, ball, the push it started from with that
    push's selection mean, and the victim's selection and test means under the trained adversary."""
    settings = {seed: name for name, seed in plan.EDGE_PILOT_SEEDS.items()}
    rows = []
    for job in plan.edge_jobs(PROFILE, Path(results_dir)):
        if job.part != "edge-pilot" or not job.receipt.exists():
            continue
        evaluation = read_receipt(job.receipt)
        adversary = read_receipt(receipt_path(results_dir, PROFILE, "adversary", job.name))
        environment = Environment("learned", adversary["norm"], index=job.adversary_seed).name
        cells = evaluation["environments"]
        rows.append({"setting": settings[job.adversary_seed], "victim": adversary["victim"], "norm": adversary["norm"],
                     "adversary_seed": job.adversary_seed, "push": adversary["warm_start_push"],
                     "push_selection": adversary["warm_start_push_selection_return"] / 100,
                     "learned_selection": cells[f"{environment}-s{SELECT_ENV_SEED}"]["mean_return"] / 100,
                     "learned_test": cells[environment]["mean_return"] / 100})
    return pd.DataFrame(rows, columns=COLUMNS)


def with_push_tests(rows: pd.DataFrame, pushes_episodes: pd.DataFrame) -> pd.DataFrame:
    """rows with `push_test`: the test mean of the push each adversary started from, from the pushes page's snapshot
    (the same victim, ball and budget). The push's selection mean is the lowest of 16 on the same 20 episodes, so it
    is biased low against any single attack's; its test mean is not, and is the fair one to hold a learned attack's
    test mean against (shown, never used in the choice)."""
    pushed = pushes_episodes[(pushes_episodes["episodes"] == "test") & (pushes_episodes["budget"] == float(plan.EDGE_PILOT_BUDGET))]
    means = pushed.groupby(["kind", "seed", "norm", "direction"])["return_scaled"].mean()

    def test_mean(row) -> float:
        kind, seed = row.victim.rsplit("-seed", 1)
        return float(means.get((kind, int(seed), row.norm, Environment.parse(row.push).index), float("nan")))

    return rows.assign(push_test=[test_mean(row) for row in rows.itertuples(index=False)])


def choose(rows: pd.DataFrame) -> tuple[str | None, pd.DataFrame]:
    """(the chosen setting, the per-setting summary): mean selection return under the adversary over the setting's
    pairs, how many pairs it beats its starting push on (selection), and the pairs it has; the choice is the
    lowest mean, once every setting has every pair done (None before)."""
    pairs = len(plan.EDGE_PILOT_VICTIMS) * 2
    summary = (rows.assign(beats_push=rows["learned_selection"] < rows["push_selection"])
               .groupby("setting", as_index=False)
               .agg(pairs=("victim", "size"), learned_selection=("learned_selection", "mean"),
                    push_selection=("push_selection", "mean"), beats_push=("beats_push", "sum"),
                    learned_test=("learned_test", "mean"), push_test=("push_test", "mean")))
    complete = len(summary) == len(plan.EDGE_SETTINGS) and (summary["pairs"] == pairs).all()
    chosen = str(summary.sort_values("learned_selection", kind="stable").iloc[0]["setting"]) if complete else None
    return chosen, summary


def markdown(rows: pd.DataFrame, summary: pd.DataFrame, chosen: str | None) -> str:
    flags = {name: " ".join(plan.EDGE_FLAGS + flags) for name, flags in plan.EDGE_SETTINGS.items()}
    lines = ["# The full-strength adversary's pilot", "",
             "docs/method.md, section 16: each setting's adversary against the 7-seed study's "
             f"{', '.join(plan.EDGE_PILOT_VICTIMS)} in both balls at B = {plan.EDGE_PILOT_BUDGET}, 1,000,000 steps, its "
             "mean started at the victim's worst push (chosen on the 20 selection episodes). Return / 100. The choice "
             "reads the selection episodes only; the test means are shown, not used.", "",
             "The push's selection mean is the lowest of the 16 pushes' on the same 20 episodes, so it is biased low "
             "against any one attack's (a winner's curse); its test mean, from the pushes page's snapshot, is not: "
             "the test columns are the fair comparison of an adversary with the push it started from (shown, not used).", "",
             "| setting | flags | pairs | mean selection, adversary | mean selection, its push | pairs below the push "
             "(selection) | mean test, adversary | mean test, its push |",
             "|---|---|---|---|---|---|---|---|"]
    for row in summary.itertuples(index=False):
        lines.append(f"| {row.setting} | `{flags[row.setting]}` | {row.pairs} | {row.learned_selection:.2f} | "
                     f"{row.push_selection:.2f} | {row.beats_push} | {row.learned_test:.2f} | {row.push_test:.2f} |")
    lines += ["", f"Chosen: {chosen if chosen else 'none yet (not every setting has every pair done)'}.", "",
              "| setting | victim | norm | push | selection, push | selection, adversary | test, push | test, adversary |",
              "|---|---|---|---|---|---|---|---|"]
    for row in rows.sort_values(["setting", "victim", "norm"], kind="stable").itertuples(index=False):
        lines.append(f"| {row.setting} | {row.victim} | {row.norm} | {row.push} | {row.push_selection:.2f} | "
                     f"{row.learned_selection:.2f} | {row.push_test:.2f} | {row.learned_test:.2f} |")
    return "\n".join(lines) + "\n"


def outputs(rows: pd.DataFrame, pushes_episodes: pd.DataFrame) -> dict[str, object]:
    """pilot.md and pilot.csv of the pilot jobs' rows, beside the pushes page's snapshot of the same profile."""
    if rows.empty:
        raise FileNotFoundError("no pilot job is done: run `make edge-pilot-jobs PROFILE=paper` first")
    rows = with_push_tests(rows, pushes_episodes)
    chosen, summary = choose(rows)
    return {"pilot.md": markdown(rows, summary, chosen), "pilot.csv": rows.round(6)}
