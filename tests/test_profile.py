"""The phase profile of a training run (study/profile.py): every phase is timed, none twice, on either clock."""

from __future__ import annotations

import pytest

from study.profile import PHASES, main, profile_training
from study.config import RunConfig, build_config, with_recipe


@pytest.mark.parametrize("clock", ["wall", "cpu"])
@pytest.mark.parametrize("path", ["reference", "fast"])
def test_the_phases_of_a_robust_run_are_timed_and_sum_to_at_most_the_run(clock, path):
    config = build_config(RunConfig, with_recipe({"agent": "robust-l1", "recipe": "authors", "max_updates": 2,
                                                  "episodes": 10**9, "ppo.update_path": path,
                                                  "env.num_envs": 2, "ppo.rollout_steps": 64}))
    seconds, total, steps = profile_training(config, clock)
    assert steps == 2 * 2 * 64
    assert set(seconds) == set(PHASES)
    assert all(seconds[phase] > 0 for phase in PHASES), seconds  # a phase left untimed would read 0
    # nested phases are subtracted from their callers, so the phases cannot add up to more than the run
    assert sum(seconds.values()) <= total


def test_an_unknown_clock_is_refused(capsys):
    with pytest.raises(SystemExit):
        main(["--clock", "gpu"])
    assert "invalid choice" in capsys.readouterr().err
