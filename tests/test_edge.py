"""The full-strength adversary's pilot (analysis/edge.py): the choice reads only the selection episodes, and only
once every setting has every pair."""

from __future__ import annotations

import pandas as pd

from analysis import edge
from study import plan


def _rows(selection: dict[str, float], complete: bool = True) -> pd.DataFrame:
    rows = []
    for setting, value in selection.items():
        for victim in plan.EDGE_PILOT_VICTIMS[:None if complete else 1]:
            for norm in ("l1", "l2"):
                rows.append({"setting": setting, "victim": victim, "norm": norm, "adversary_seed": plan.EDGE_PILOT_SEEDS[setting],
                             "push": f"push04-{norm}", "push_selection": 1.5, "learned_selection": value,
                             "learned_test": 3.0 - value})  # the test means would choose the opposite
    return pd.DataFrame(rows, columns=edge.COLUMNS)


def test_the_pilot_chooses_the_lowest_selection_mean_and_never_the_test_episodes():
    values = {"a": 1.6, "b": 1.7, "c": 1.4, "d": 1.5}
    chosen, summary = edge.choose(_rows(values).assign(push_test=2.0))
    assert chosen == "c"
    assert dict(zip(summary["setting"], summary["beats_push"])) == {"a": 0, "b": 0, "c": 6, "d": 0}


def test_no_choice_until_every_setting_has_every_pair():
    assert edge.choose(_rows({"a": 1.6, "b": 1.7, "c": 1.4}).assign(push_test=2.0))[0] is None  # setting d not run
    rows = pd.concat([_rows({"a": 1.6, "b": 1.7, "d": 1.5}), _rows({"c": 1.0}, complete=False)])
    assert edge.choose(rows.assign(push_test=2.0))[0] is None  # c has 2 of its 6 pairs
    pushes = pd.DataFrame({"kind": "nominal", "seed": 0, "budget": 0.25, "norm": "l1", "direction": 4,
                           "episodes": ["test", "test", "selection"], "episode": [1, 2, 1], "return_scaled": [1.0, 2.0, 0.5]})
    products = edge.outputs(rows, pushes)
    assert "none yet" in products["pilot.md"]
    tested = products["pilot.csv"]
    assert set(tested[(tested["victim"] == "nominal-seed0") & (tested["norm"] == "l1")]["push_test"]) == {1.5}
