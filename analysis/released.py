"""The authors' released agent in the study (profile `released`, study/released.py): its table
beside the paper's and the study's nominal agents, the calibration of their recipe against its
fingerprints, the robust arms against their controls, and what selecting a snapshot does.

`load` does the IO (receipts -> runs -> episodes and metrics); every other function is a pure
table over its frames. Rewards are return / 100.
"""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis import stats
from analysis.figures import PAPER_CONVERGENCE, Curve, convergence_curves, plot_convergence
from analysis.loader import LoaderError, MissingRunsError, finished_run_episodes
from analysis.paper import PAPER_TABLE, ZONES
from analysis.table import cell_stats
from study import released, tracking
from study.config import EVAL_ENVIRONMENTS, Environment, agent_name, parse_agent_name
from study.receipts import read_receipt

N_RESAMPLES = 10_000
SNAPSHOT_FILES = {"eval": "eval_episodes.parquet", "train": "train_episodes.parquet", "runs": "runs.parquet",
                  "sections": "sections.parquet"}
"""the experiment's snapshot: each table `load` returns, and the file it is kept in"""
PAPER_NOMINAL = {env: PAPER_TABLE[(proj, "nominal", env)][0] for proj, _, env in PAPER_TABLE if _ == "nominal"}
"""the paper's nominal agent, per environment (Table I)"""
FINGERPRINTS = ("fingerprint_policy_std_0", "fingerprint_policy_std_1", "fingerprint_v_s0_raw",
                "fingerprint_adam_sqrt_v_std_param_0", "fingerprint_adam_sqrt_v_std_param_1")
"""what a trained agent is held against the released one by, besides its returns"""
RETURN_FINGERPRINTS = ("nominal", "mas-l1")
EVAL_COLUMNS = ["arm", "kind", "seed", "snapshot", "environment", "policy_seed", "episode", "env_seed",
                "return_scaled", "length", "attack_delta_norm", "outcome"]
TRAIN_COLUMNS = ["arm", "kind", "seed", "episode", "return_scaled"]
TARGETS = {"released agent": "agent", "calibration": "calibration", "robust arms": "robust",
           "paper length": "paper-length"}
_CELL = re.compile(  # read back what study.jobs.evaluation_cell writes
    r"^(?P<environment>.+?)(?:-p(?P<policy_seed>\d+))?$")


# --------------------------------------------------------------------------- IO


def _jobs(results_dir: Path, size: str) -> list[tuple[str, str, int, str, tuple[str, ...]]]:
    """(arm, kind, seed, training receipt, evaluation receipts) of every job, the released agent first."""
    results = str(results_dir)
    jobs = [(released.RELEASED, "nominal", 0, released.released_receipt(results),
             (released.released_eval_receipt(results),))]
    for spec in released.job_specs(results, size):
        arm, kind, seed = parse_agent_name(spec.name)
        jobs.append((arm, kind, seed, spec.train_receipt, spec.eval_receipts))
    return jobs


SECTIONS = ("released agent", "calibration", "robust arms", "paper length")
"""the page's parts, each written once all its jobs are evaluated (`make authors-agent`,
`authors-calibration`, `authors-robust`)"""


def _section(arm: str) -> str:
    if arm == released.RELEASED:
        return SECTIONS[0]
    if arm == released.PAPER_LENGTH:
        return SECTIONS[3]
    return SECTIONS[1] if arm.startswith("cal-") else SECTIONS[2]


def load(results_dir: Path, size: str = "full", available_only: bool = False) -> dict[str, pd.DataFrame]:
    """{'eval': episodes of every evaluation, 'train': the training episodes of every trained run (the
    released agent has none here), 'runs': one row per training run with its metrics, 'sections':
    each part's jobs and how many are evaluated}.

    A part is loaded once every one of its jobs is evaluated (available_only: whatever is evaluated,
    a preliminary look); refuses, naming what to run, when no part is."""
    jobs = _jobs(results_dir, size)
    evaluated = {job[:3]: all(Path(r).exists() for r in job[4]) for job in jobs}
    sections = []
    for name in SECTIONS:
        part = [job for job in jobs if _section(job[0]) == name]
        done = sum(evaluated[job[:3]] for job in part)
        sections.append({"section": name, "jobs": len(part), "evaluated": done})
    complete = {row["section"] for row in sections if row["jobs"] and row["evaluated"] == row["jobs"]}
    wanted = [job for job in jobs if evaluated[job[:3]] and (available_only or _section(job[0]) in complete)]
    if not wanted:
        raise MissingRunsError("no part of profile 'released' is evaluated yet: " + "; ".join(
            f"{row['section']} {row['evaluated']} of {row['jobs']} jobs" for row in sections)
            + "; run `make authors-agent AUTHORS_AGENT=<folder>` first")
    store = tracking.client(results_dir)
    runs, episodes, training = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for arm, kind, seed, train_receipt, eval_receipts in wanted:
            trained = read_receipt(train_receipt)
            run = store.get_run(trained["run_id"])
            if run.info.status != "FINISHED":
                raise LoaderError(f"{agent_name(kind, seed, arm)}: training run {trained['run_id']} is {run.info.status}")
            if arm != released.RELEASED:
                frame = finished_run_episodes(store, trained["run_id"], tmp)
                training.append(frame.assign(arm=arm, kind=kind, seed=seed)[TRAIN_COLUMNS])
            metrics = run.data.metrics
            runs.append({"arm": arm, "kind": kind, "seed": seed, "run_id": trained["run_id"],
                         **{key: metrics.get(key, math.nan) for key in
                            (*FINGERPRINTS, "selection_best_return", "selection_best_update", "env_steps")}})
            for path in eval_receipts:
                receipt = read_receipt(path)
                if receipt["training_run_id"] != trained["run_id"]:
                    raise LoaderError(f"{path} evaluates run {receipt['training_run_id']}, not the training run "
                                      f"{trained['run_id']} of its job; rerun make")
                snapshot = receipt.get("snapshot", "final")
                for cell, entry in receipt["environments"].items():
                    match = _CELL.match(cell)
                    frame = finished_run_episodes(store, entry["run_id"], tmp)
                    episodes.append(frame.assign(arm=arm, kind=kind, seed=seed, snapshot=snapshot,
                                                 environment=match["environment"],
                                                 policy_seed=int(match["policy_seed"] or 0)))
    evaluation = pd.concat(episodes, ignore_index=True)
    evaluation = evaluation[[c for c in EVAL_COLUMNS if c in evaluation.columns]]
    train = pd.concat(training, ignore_index=True) if training else pd.DataFrame(columns=TRAIN_COLUMNS)
    return {"eval": evaluation, "train": train, "runs": pd.DataFrame(runs), "sections": pd.DataFrame(sections)}


# --------------------------------------------------------------------------- the released agent


def _interval(values: np.ndarray, seed: int) -> tuple[float, float]:
    if len(values) < 2:
        return math.nan, math.nan
    return stats.bootstrap_ci(values, n_resamples=N_RESAMPLES, seed=seed)


def released_agent_table(evaluation: pd.DataFrame, study_eval: pd.DataFrame | None) -> pd.DataFrame:
    """Per environment: the released agent over its policy seeds x paired episodes (mean, std, CI over
    episodes, the range of the policy-seed means), the paper's nominal agent, and the study's nominal
    agents (`results/paper`'s snapshot: mean, CI over its 7 seed means)."""
    agent = evaluation[(evaluation["arm"] == released.RELEASED) & (evaluation["snapshot"] == "final")]
    rows = []
    for i, environment in enumerate(e for e in EVAL_ENVIRONMENTS if e in set(agent["environment"])):
        cell = agent[agent["environment"] == environment]
        values = cell["return_scaled"].to_numpy()
        seed_means = cell.groupby("policy_seed")["return_scaled"].mean().to_numpy()
        low, high = _interval(values, i)
        row = {"environment": environment, "episodes": len(values), "policy_seeds": len(seed_means),
               "mean": values.mean(), "std": values.std(ddof=1), "ci_low": low, "ci_high": high,
               "policy_seed_min": seed_means.min(), "policy_seed_max": seed_means.max(),
               "paper_nominal": PAPER_NOMINAL.get(environment, math.nan)}
        if study_eval is not None:  # as the study's own summary.md gives it
            study = cell_stats(study_eval, "nominal", environment)
            row.update({"study_nominal_seeds": study["n_seeds"], "study_nominal_mean": study["mean"],
                        "study_nominal_ci_low": study["seed_ci_low"], "study_nominal_ci_high": study["seed_ci_high"]})
        rows.append(row)
    return pd.DataFrame(rows)


def plot_released_histograms(evaluation: pd.DataFrame) -> Figure:
    """The released agent's scaled returns in the nominal, mas-l1 and mas-l2 environments (1 x 3)."""
    agent = evaluation[(evaluation["arm"] == released.RELEASED) & (evaluation["snapshot"] == "final")]
    environments = [e for e in ("nominal", "mas-l1", "mas-l2") if e in set(agent["environment"])]
    fig = Figure(figsize=(3.6 * len(environments), 3.0))
    axes = fig.subplots(1, len(environments), sharey=True, squeeze=False)[0]
    bins = np.linspace(min(-3.0, agent["return_scaled"].min()), max(3.2, agent["return_scaled"].max()), 57)
    for ax, environment in zip(axes, environments):
        values = agent[agent["environment"] == environment]["return_scaled"]
        for low, high, _, color in ZONES:
            ax.axvspan(max(low, bins[0]), min(high, bins[-1]), color=color, alpha=0.08, lw=0)
        ax.hist(values, bins=bins, color="#1f77b4")
        ax.axvline(values.mean(), color="k", lw=1)
        paper = PAPER_NOMINAL.get(environment)
        if paper is not None:
            ax.axvline(paper, color="k", lw=1, ls="--")
        ax.set_title(f"{environment}: mean {values.mean():.2f}" + (f" (paper {paper:.2f})" if paper else ""), fontsize=9)
        ax.set_xlabel("return / 100")
    axes[0].set_ylabel("episodes")
    fig.suptitle("The authors' released agent (7 policy seeds x 100 paired episodes)", fontsize=10)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- calibration


def _log_gap(value: float, reference: float) -> float:
    """|log(value / reference)|, with a value of the wrong sign (or none) counted as 1,000 times off."""
    if not (value > 0 and reference > 0):
        return math.log(1000.0)
    return abs(math.log(value / reference))


def calibration_table(runs: pd.DataFrame, evaluation: pd.DataFrame) -> pd.DataFrame:
    """One row per setting (the released agent first): seed means of every fingerprint and of the
    returns unattacked and under mas-l1, and the gap to the released agent: the mean over the
    seven of |log(value / released value)| (0: equal; 0.1: about 10% off)."""
    means = (evaluation[evaluation["snapshot"] == "final"]
             .groupby(["arm", "seed", "environment"])["return_scaled"].mean().unstack("environment"))
    rows = []
    arms = [released.RELEASED] + sorted(a for a in runs["arm"].unique() if a.startswith("cal-"))
    for arm in arms:
        group = runs[runs["arm"] == arm]
        if group.empty:
            continue
        row = {"setting": arm.removeprefix("cal-"), "seeds": len(group)}
        for key in FINGERPRINTS:
            row[key.removeprefix("fingerprint_")] = group[key].mean()
        for environment in RETURN_FINGERPRINTS:
            seed_values = [means.loc[(arm, seed), environment] for seed in group["seed"]
                           if (arm, seed) in means.index and environment in means.columns]
            row[f"return_{environment}"] = float(np.mean(seed_values)) if seed_values else math.nan
            row[f"return_{environment}_std"] = float(np.std(seed_values, ddof=1)) if len(seed_values) > 1 else math.nan
        rows.append(row)
    table = pd.DataFrame(rows)
    reference = table.iloc[0]
    compared = [k.removeprefix("fingerprint_") for k in FINGERPRINTS] + [f"return_{e}" for e in RETURN_FINGERPRINTS]
    table["gap"] = [float(np.mean([_log_gap(row[c], reference[c]) for c in compared])) for _, row in table.iterrows()]
    return table


# --------------------------------------------------------------------------- the robust arms


def _cell(evaluation: pd.DataFrame, arm: str, kind: str, environment: str, snapshot: str) -> pd.DataFrame:
    return evaluation[(evaluation["arm"] == arm) & (evaluation["kind"] == kind)
                      & (evaluation["environment"] == environment) & (evaluation["snapshot"] == snapshot)]


def _seed_means(evaluation: pd.DataFrame, arm: str, kind: str, environment: str, snapshot: str = "final") -> pd.Series:
    return _cell(evaluation, arm, kind, environment, snapshot).groupby("seed")["return_scaled"].mean()


def arms_table(evaluation: pd.DataFrame) -> pd.DataFrame:
    """Per (arm, kind, snapshot, environment) of the robust arms: mean over seed means and its CI."""
    rows = []
    cells = evaluation[~evaluation["arm"].str.startswith("cal-") & (evaluation["arm"] != released.RELEASED)]
    keys = cells[["arm", "kind", "snapshot"]].drop_duplicates().itertuples(index=False)
    for i, (arm, kind, snapshot) in enumerate(sorted(keys, key=lambda k: (k[0], k[1], k[2] != "final"))):
        for environment in [e for e in EVAL_ENVIRONMENTS if e in set(cells["environment"])]:
            means = _seed_means(evaluation, arm, kind, environment, snapshot).to_numpy()
            low, high = _interval(means, 1000 + i)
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
    trained agents). Each Holm-adjusted over the rows of this snapshot."""
    rows = []
    for arm, kind, control_arm, control_kind in controls(fitted_setting):
        if snapshot != "final" and control_arm.startswith("cal-"):
            continue  # the calibration's agents kept no best snapshot
        norm = kind.removeprefix("robust-")
        for environment in (Environment("mas", norm).name, "nominal"):
            robust = _seed_means(evaluation, arm, kind, environment, snapshot).to_numpy()
            control = _seed_means(evaluation, control_arm, control_kind, environment, snapshot).to_numpy()
            if len(robust) == 0 or len(control) == 0:
                continue
            r_episodes = _cell(evaluation, arm, kind, environment, snapshot)["return_scaled"].to_numpy()
            c_episodes = _cell(evaluation, control_arm, control_kind, environment, snapshot)["return_scaled"].to_numpy()
            p = stats.permutation_test_means(robust, control) if min(len(robust), len(control)) > 1 else math.nan
            rows.append({"arm": arm, "kind": kind, "snapshot": snapshot, "control": f"{control_arm}/{control_kind}",
                         "environment": environment,
                         "robust_seeds": len(robust), "control_seeds": len(control), "robust_mean": robust.mean(),
                         "control_mean": control.mean(), "difference": robust.mean() - control.mean(), "p": p,
                         "smallest_possible_p": 2 / math.comb(len(robust) + len(control), len(robust)),
                         "episode_p": stats.welch_t_test(r_episodes, c_episodes).p})
    table = pd.DataFrame(rows)
    if not table.empty:
        table["p_holm"] = stats.holm_bonferroni(table["p"].to_numpy())
        table["episode_p_holm"] = stats.holm_bonferroni(table["episode_p"].to_numpy())
        table["verdict"] = [_verdict(row) for _, row in table.iterrows()]
    return table


def _verdict(row) -> str:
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
        reach = (f"; {row['robust_seeds']} vs {row['control_seeds']} seeds cannot reach p < 0.05"
                 if row["smallest_possible_p"] > 0.05 else "; not significant over seeds")
        return f"cannot tell over seeds: these robust agents {direction} {where} (episodes{reach})"
    return "no difference detected"


def attack_tests(evaluation: pd.DataFrame) -> pd.DataFrame:
    """Does MAS hurt the released agent? Its 7 policy-seed means unattacked vs under mas-l1 / mas-l2
    (exact permutation test; one agent: the policy seeds resample its action noise only)."""
    agent = evaluation[(evaluation["arm"] == released.RELEASED) & (evaluation["snapshot"] == "final")]
    means = agent.groupby(["environment", "policy_seed"])["return_scaled"].mean()
    rows = []
    for norm in ("l1", "l2"):
        if Environment("mas", norm).name not in means.index.get_level_values(0):
            continue
        attacked, nominal = means[Environment("mas", norm).name].to_numpy(), means["nominal"].to_numpy()
        rows.append({"projection": norm, "attacked": attacked.mean(), "nominal": nominal.mean(),
                     "p": stats.permutation_test_means(attacked, nominal), "policy_seeds": len(attacked)})
    return pd.DataFrame(rows)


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


# --------------------------------------------------------------------------- markdown


def _ci(low: float, high: float) -> str:
    return "" if math.isnan(low) else f"[{low:.2f}, {high:.2f}]"


def findings_markdown(attacks: pd.DataFrame, tests: pd.DataFrame | None) -> list[str]:
    """The paper's claims on the authors' own agent: a line per claim, its test and verdict."""
    lines = ["## Findings", "",
             "The paper's claims with the authors' released agent in them. Rewards are return / 100; p: exact "
             "permutation test (of policy-seed means for the released agent itself, of seed means for trained "
             "agents, Holm-adjusted over the robust rows), and Welch's test over episodes where the seeds are too few.", "",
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
                  released.PAPER_LENGTH: "adversarial training with the fitted recipe (15,000 episodes) makes the agent robust"}
        keeps = {"finetune": "the fine-tuned robust agent keeps the released agent's nominal performance",
                 "fitted": "robust agents of the fitted recipe keep their nominal performance",
                 released.PAPER_LENGTH: "robust agents of the fitted recipe (15,000 episodes) keep their nominal performance"}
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
                         f"{row.control}: {row.control_mean:.2f} ({row.robust_seeds} vs {row.control_seeds} seeds) | "
                         f"{paper} | {p} | {row.verdict} |")
    return lines


def released_markdown(table: pd.DataFrame) -> list[str]:
    lines = ["## The released agent, evaluated like the study's agents", "",
             "7 action-sampling (policy) seeds x the study's 100 paired episodes per environment (environment "
             "seed 10000 + i), sampled actions, budget 1. CI: 95% bootstrap over episodes; the policy seeds "
             "only resample the action noise of one agent, so their range is not a spread over trained agents. "
             "The study's nominal agents: its 7 seeds of recipe `authors-head`, as results/paper/summary.md gives them (CI over seed means).", "",
             "| environment | released agent: mean ± std | 95% CI | policy-seed means | paper's nominal agent "
             "| the study's nominal agents [CI] |", "|---|---|---|---|---|---|"]
    for row in table.itertuples():
        paper = "" if math.isnan(row.paper_nominal) else f"{row.paper_nominal:.2f}"
        study = ""
        if hasattr(row, "study_nominal_mean"):
            study = f"{row.study_nominal_mean:.2f} {_ci(row.study_nominal_ci_low, row.study_nominal_ci_high)}"
        lines.append(f"| {row.environment} | {row.mean:.2f} ± {row.std:.2f} | {_ci(row.ci_low, row.ci_high)} | "
                     f"{row.policy_seed_min:.2f} to {row.policy_seed_max:.2f} | {paper} | {study} |")
    return lines


def calibration_markdown(table: pd.DataFrame) -> list[str]:
    lines = ["## Their recipe, calibrated against the released agent", "",
             f"Each setting trained as a nominal agent for the released agent's {released.RELEASED_UPDATES} updates "
             "(on top of `--recipe authors` with ChainerRL's normaliser eps 1e-2 and order, Adam eps 1e-5, rewards "
             "unscaled), evaluated on 100 paired episodes unattacked and under mas-l1. Gap: the mean over the seven "
             "numbers of |log(value / released value)|; a return of the wrong sign counts as 1,000 times off. "
             "Std: the policy's; V(s0): the critic's mean over 100 start states, raw reward units; sqrt v: Adam's "
             "uncorrected second moment of the std parameter.", "",
             "| setting | seeds | std main | std lateral | V(s0) | sqrt v main | sqrt v lateral | return nominal "
             "| return mas-l1 | gap |", "|---|---|---|---|---|---|---|---|---|---|"]
    order = [table.iloc[0]] + sorted((row for _, row in table.iloc[1:].iterrows()), key=lambda r: r["gap"])
    for row in order:
        def ret(env):
            std = row[f"return_{env}_std"]
            return f"{row[f'return_{env}']:.2f}" + ("" if math.isnan(std) else f" ± {std:.2f}")
        lines.append(f"| {row['setting']} | {row['seeds']} | {row['policy_std_0']:.3f} | {row['policy_std_1']:.3f} | "
                     f"{row['v_s0_raw']:.1f} | {row['adam_sqrt_v_std_param_0']:.3f} | {row['adam_sqrt_v_std_param_1']:.3f} | "
                     f"{ret('nominal')} | {ret('mas-l1')} | {row['gap']:.2f} |")
    chosen = f"`{released.FITTED}`" if released.FITTED else "none yet (study/released.py, FITTED)"
    lines += ["", f"The setting the arms below use: {chosen}."]
    return lines


def arms_markdown(arms: pd.DataFrame, tests: pd.DataFrame, selection: pd.DataFrame) -> list[str]:
    lines = ["## Robust agents as the authors' code would make them", "",
             "`finetune`: the released agent trained on for as many updates again as it had, under MAS-l1 or MAS-l2, "
             "or without attack (the control for \"more training\"), from its weights, normaliser and Adam state. "
             "`fitted`: the fitted recipe from scratch for the released agent's length; its control is the "
             "calibration's nominal agents of that setting. `fitted-paper-length`: the same for the paper's 15,000 "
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
                  "| arm | robust | control | environment | robust | control | difference | seed p (Holm) "
                  "| episode p (Holm) | verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
        for row in rows.itertuples():
            lines.append(f"| {row.arm} | {row.kind} | {row.control} | {row.environment} | {row.robust_mean:.2f} | "
                         f"{row.control_mean:.2f} | {row.difference:+.2f} | {row.p_holm:.2g} | "
                         f"{row.episode_p_holm:.2g} | {row.verdict} |")
    if not selection.empty:
        lines += ["", "### Snapshot selection: what picking the best does to a number", "",
                  f"Every {released.SELECT_EVERY} updates ({released.PAPER_LENGTH_SELECT_EVERY} in "
                  f"`{released.PAPER_LENGTH}`) the agent played 10 fixed episodes (environment seeds "
                  "50000 + i) in the environment it trained in, and the best-scoring snapshot was kept. Fresh: the "
                  "same snapshot, and the final agent, on the study's 100 paired episodes (seeds 10000 + i). "
                  "Inflation: selection score minus the picked snapshot's fresh score.", "",
                  "| arm | agent | environment | seeds | selection score | best snapshot, fresh | final agent, fresh "
                  "| inflation (min to max) | best - final | best at update |", "|---|---|---|---|---|---|---|---|---|---|"]
        for row in selection.itertuples():
            lines.append(f"| {row.arm} | {row.kind} | {row.environment} | {row.seeds} | {row.selection_score:.2f} | "
                         f"{row.best_snapshot_fresh:.2f} | {row.final_fresh:.2f} | {row.inflation:+.2f} "
                         f"({row.inflation_min:+.2f} to {row.inflation_max:+.2f}) | {row.best_minus_final:+.2f} | "
                         f"{row.best_updates} |")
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
        lines += arms_markdown(arms, tests, selection) + [""]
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
