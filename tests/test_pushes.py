"""The fixed pushes (study.attack.push_direction, fixed_push_attack): directions of the exact norm that
cover the sphere, the axis pushes exact, the executed perturbation inside the ball and clipped as MAS's
is, and an evaluation in a push environment end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from study.agent import ActorCritic
from study.attack import fixed_push_attack, push_direction
from study.config import PUSH_DIRECTIONS, PUSH_ENVIRONMENTS, ConfigError, EvalConfig
from study.evaluate import evaluate

ORDERS = {"l1": 1.0, "l2": 2.0, "linf": math.inf}


@pytest.mark.parametrize("norm", ["l1", "l2", "linf"])
def test_push_directions_have_the_exact_norm_and_cover_the_sphere_evenly(norm):
    directions = torch.stack([push_direction(norm, i, PUSH_DIRECTIONS) for i in range(PUSH_DIRECTIONS)])
    norms = torch.linalg.vector_norm(directions.double(), ord=ORDERS[norm], dim=-1)
    assert torch.allclose(norms, torch.ones(PUSH_DIRECTIONS, dtype=torch.float64), atol=1e-7)
    angles = np.unwrap(np.arctan2(directions[:, 1].double().numpy(), directions[:, 0].double().numpy()))
    assert np.allclose(np.diff(angles), 2 * math.pi / PUSH_DIRECTIONS, atol=1e-6)  # one per angle step, in order
    axes = {0: (1.0, 0.0), 4: (0.0, 1.0), 8: (-1.0, 0.0), 12: (0.0, -1.0)}
    for index, expected in axes.items():
        assert push_direction(norm, index, PUSH_DIRECTIONS).tolist() == list(expected)  # exactly


def test_a_bad_grid_is_refused():
    for index, count in ((0, 6), (16, 16), (-1, 16)):
        with pytest.raises(ValueError, match="push grid"):
            push_direction("l2", index, count)


@settings(max_examples=200, deadline=None)
@given(norm=st.sampled_from(["l1", "l2"]), index=st.integers(0, PUSH_DIRECTIONS - 1),
       budget=st.sampled_from([0.1, 0.25, 0.5, 1.0, 2.0]),
       action=st.lists(st.floats(-3, 3, allow_nan=False, width=32), min_size=2, max_size=2))
def test_the_executed_perturbation_is_inside_the_ball_and_clipped_as_mas(norm, index, budget, action):
    a = torch.tensor([action], dtype=torch.float32)
    delta = budget * push_direction(norm, index, PUSH_DIRECTIONS)
    result = fixed_push_attack(a, delta=delta)
    start = a.clamp(-1, 1)
    assert torch.equal(result.action, (start + delta).clamp(-1, 1))
    assert result.action.abs().max() <= 1.0
    moved = torch.linalg.vector_norm((result.action - start).double(), ord=ORDERS[norm], dim=-1)
    assert float(moved) <= budget * (1 + 1e-6)  # clipping to the box only shortens the displacement
    assert torch.equal(result.iterations, torch.zeros(1, dtype=torch.int64))


def test_the_push_down_the_main_axis_at_budget_one_never_fires_the_main_engine():
    # LunarLanderContinuous fires the main engine only for an executed a[0] > 0
    actions = torch.rand(1000, 2) * 6 - 3
    executed = fixed_push_attack(actions, delta=push_direction("l1", 8, PUSH_DIRECTIONS)).action
    assert (executed[:, 0] <= 0).all()


def test_an_agent_is_evaluated_under_a_push_and_the_push_is_not_nominal():
    torch.manual_seed(0)
    agent = ActorCritic(8, 2, (16, 16), 5.0, -0.5, architecture="separate", policy_head="tanh-softplus")
    runs = {env: evaluate(agent, EvalConfig(environment=env, episodes=2, num_envs=2))
            for env in ("nominal", "push08-l2", "push04-l1")}
    assert all(len(episodes) == 2 for episodes in runs.values())
    assert runs["push08-l2"][0].attack_delta_norm == pytest.approx(1.0)
    assert [e.env_return for e in runs["push08-l2"]] != [e.env_return for e in runs["nominal"]]
    assert len(PUSH_ENVIRONMENTS) == 2 * PUSH_DIRECTIONS
    with pytest.raises(ConfigError, match="fixed pushes"):
        EvalConfig(environment="push99-l3")
