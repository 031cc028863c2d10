"""Their recipe calibrated against the released agent: each setting's fingerprints and returns, and
its gap to the released agent's."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from study import released
from study.config import FINGERPRINT_START_SEEDS, job_eval_episodes

FINGERPRINTS = ("fingerprint_policy_std_0", "fingerprint_policy_std_1", "fingerprint_v_s0_raw",
                "fingerprint_adam_sqrt_v_std_param_0", "fingerprint_adam_sqrt_v_std_param_1")
"""what a trained agent is held against the released one by, besides its returns"""
RETURN_FINGERPRINTS = ("nominal", "mas-l1")


def _log_gap(value: float, reference: float) -> float:
    """|log(value / reference)|, with a value of the wrong sign (or none) counted as 1,000 times off."""
    if not (value > 0 and reference > 0):
        return math.log(1000.0)
    return abs(math.log(value / reference))


def calibration_table(runs: pd.DataFrame, evaluation: pd.DataFrame) -> pd.DataFrame:
    """One row per setting (the released agent first): seed means of every fingerprint and of the
    returns unattacked and under mas-l1, and the gap to the released agent: the mean over the
    FINGERPRINTS and RETURN_FINGERPRINTS of |log(value / released value)| (0: equal; 0.1: about 10% off)."""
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


def calibration_markdown(table: pd.DataFrame) -> list[str]:
    lines = ["## Their recipe, calibrated against the released agent", "",
             f"Each setting trained as a nominal agent for the released agent's {released.RELEASED_UPDATES} updates "
             "(on top of `--recipe authors` with ChainerRL's normaliser eps 1e-2 and order, Adam eps 1e-5, rewards "
             f"unscaled), evaluated on {job_eval_episodes(released.PROFILE)} paired episodes unattacked and under mas-l1. "
             f"Gap: the mean over the {len(FINGERPRINTS) + len(RETURN_FINGERPRINTS)} "
             "numbers of |log(value / released value)|; a return of the wrong sign counts as 1,000 times off. "
             f"Std: the policy's; V(s0): the critic's mean over {len(FINGERPRINT_START_SEEDS)} start states, raw reward units; "
             "sqrt v: Adam's "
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
