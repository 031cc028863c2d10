"""What the lander feels (analysis/felt.py): per-step means weighted by the episodes' lengths, the settings
named, and the share of the budget felt."""

from __future__ import annotations

import pandas as pd
import pytest

from analysis import felt


def test_a_cells_per_step_means_weight_each_episode_by_its_steps():
    episodes = pd.DataFrame({"length": [100, 300], "attack_delta_norm": [1.0, 1.0],
                             "effective_perturbation_norm": [0.2, 0.6]})
    assert felt.cell_felt(episodes) == {"steps": 400, "charged": 1.0, "felt": pytest.approx(0.5)}


def test_the_table_names_each_setting_and_the_share_felt_of_the_per_step_budget():
    cells = pd.DataFrame([
        {"kind": "nominal", "seed": 0, "budget": 1.0, "environment": "mas-l1", "steps": 10, "charged": 1.0, "felt": 0.8},
        {"kind": "nominal", "seed": 1, "budget": 1.0, "environment": "mas-l1", "steps": 10, "charged": 1.0, "felt": 0.6},
        {"kind": "nominal", "seed": 0, "budget": 1.0, "environment": "las-h10-matched-l1", "steps": 10, "charged": 1.0,
         "felt": 0.2},
        {"kind": "nominal", "seed": 0, "budget": 1.0, "environment": "lasbox-h10-matched-l1", "steps": 10,
         "charged": 0.9, "felt": 0.9},
        {"kind": "nominal", "seed": 0, "budget": 3.0, "environment": "las-h10-b3-l1", "steps": 10, "charged": 0.3,
         "felt": 0.1}])
    table = felt.felt_table(cells)
    assert list(table["attack"][table["budget"] == 1.0]) == ["MAS", "LAS", "box-aware LAS"]
    mas = table[table["attack"] == "MAS"].iloc[0]
    assert (mas.agents, mas.felt, mas.felt_share) == (2, pytest.approx(0.7), pytest.approx(0.7))
    assert table[table["block"] == "3"]["felt_share"].isna().all()  # a block budget has no per-step budget
    page = "\n".join(felt.markdown(table))
    assert "| l1 | box-aware LAS | 10 | nominal | 1 | 0.900 | 0.900 | 0.90 |" in page
    assert "has not run" not in page
