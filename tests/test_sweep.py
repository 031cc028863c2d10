"""The budget sweep on a smoke store: every (agent, budget) cell, the thresholds, the figure."""

import json

import pandas as pd
import pytest

from analysis import sweep
from analysis.cli import main as analysis_main
from study import tracking
from study.cli import main
from study.config import AGENT_KINDS
from study.plan import SWEEP_ENVIRONMENTS


def test_sweep_on_a_smoke_store(tmp_path):
    results, figures = tmp_path / "results", tmp_path / "figures"
    for kind in AGENT_KINDS:
        assert main(["train", "--agent", kind, "--profile", "smoke", "--episodes", "4", "--results-dir", str(results),
                     "--no-progress"]) == 0
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 2  # nothing swept yet: one clear line, nothing written
    assert not (results / "smoke" / "sweep.md").exists()
    for kind in AGENT_KINDS:
        receipt = results / "smoke" / "receipts" / "train" / f"{kind}-seed0.json"
        for budget in [b for b in sweep.BUDGETS if b not in (0, sweep.STUDY_BUDGET)]:
            assert main(["evaluate", "--profile", "smoke", "--train-receipt", str(receipt), "--sweep",
                         "--attack.budget", str(budget), "--environments", *SWEEP_ENVIRONMENTS, "--episodes", "2",
                         "--results-dir", str(results), "--no-progress"]) == 0
    # sweep runs never enter the study's own evaluation cells
    assert not tracking.finished_runs("smoke", "evaluate", results)
    # its points at budgets 0 and 1 are the study's evaluation, so without it the sweep is incomplete
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 2
    for kind in AGENT_KINDS:
        receipt = results / "smoke" / "receipts" / "train" / f"{kind}-seed0.json"
        assert main(["evaluate", "--profile", "smoke", "--train-receipt", str(receipt), "--episodes", "2",
                     "--environments", "nominal", *SWEEP_ENVIRONMENTS, "--results-dir", str(results),
                     "--no-progress"]) == 0
    receipt = json.loads((results / "smoke/receipts/sweep/nominal-seed0/b0.5.json").read_text())
    assert receipt["budget"] == 0.5 and set(receipt["environments"]) == {"mas-l1", "mas-l2", "random-full-l1",
                                                                         "random-full-l2"}
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 0
    table = pd.read_csv(results / "smoke" / "sweep.csv")
    assert len(table) == len(AGENT_KINDS) * 2 * 2 * len(sweep.BUDGETS)  # kinds x attacks x norms x budgets
    untrained = table[(table["kind"] == "nominal") & (table["budget"] == 0)]
    assert (untrained["mean"] < 1.0).all() and (untrained["budget_below_1"] == 0).all()  # 4 episodes of training
    evaluation = json.loads((results / "smoke/receipts/evaluate/nominal-seed0.json").read_text())
    point = table[(table["kind"] == "nominal") & (table["attack"] == "mas") & (table["norm"] == "l1")
                  & (table["budget"] == 1.0)]["mean"].item()
    assert point == pytest.approx(evaluation["environments"]["mas-l1"]["mean_return"] / 100, abs=1e-4)
    assert (figures / "smoke" / "robustness-curves.png").stat().st_size > 10_000
    first = (results / "smoke" / "sweep.md").read_bytes()
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results),
                          "--figures-dir", str(figures)]) == 0
    assert (results / "smoke" / "sweep.md").read_bytes() == first  # from the snapshot, byte for byte
    # a preliminary look at some seeds writes apart and says so; the full outputs stay as they were
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results), "--figures-dir", str(figures),
                          "--seeds", "0"]) == 0
    preliminary = (results / "partial" / "seeds-0" / "smoke" / "sweep.md").read_text()
    assert preliminary.startswith("> Preliminary: seeds [0] of the profile's [0] (`--seeds`)")
    assert preliminary.split("\n", 2)[2].encode() == first  # the same seeds: the same tables
    assert (figures / "partial" / "seeds-0" / "smoke" / "robustness-curves.png").exists()
    assert (results / "smoke" / "sweep.md").read_bytes() == first
    assert analysis_main(["sweep", "--profile", "smoke", "--results-dir", str(results), "--seeds", "5"]) == 2
