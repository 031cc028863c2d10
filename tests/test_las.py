"""LAS (study/las.py) on the real environment with a small agent: the block's budget is never
overspent in either temporal norm, the exact replay reaches the real state at every step, the
shares of the budget are the stated projections, and the planner never draws from the real
trajectory's generator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from study.agent import ActorCritic
from study.las import LASConfig, LookAheadAttack, allocate, run_episode, spend


@pytest.fixture(scope="module")
def distribution():
    torch.manual_seed(4)
    agent = ActorCritic(8, 2, (16, 16), 5.0, 0.0, architecture="separate", policy_head="tanh-softplus")
    return agent.frozen_distribution()


def test_the_shares_of_the_budget_are_the_stated_projections():
    assert allocate(torch.tensor([3.0, 4.0]), 1.0, "l2").tolist() == pytest.approx([0.6, 0.8])
    assert allocate(torch.tensor([0.3, 0.4]), 1.0, "l2").tolist() == pytest.approx([0.3, 0.4])  # inside: kept
    assert allocate(torch.tensor([3.0, 1.0, 0.5]), 2.0, "l1").tolist() == pytest.approx([2.0, 0.0, 0.0])
    assert allocate(torch.tensor([1.0, 0.8]), 1.0, "l1").tolist() == pytest.approx([0.6, 0.4])
    assert spend(1.0, 0.6, "l2") == pytest.approx(0.8) and spend(1.0, 0.6, "l1") == pytest.approx(0.4)
    assert spend(0.5, 0.7, "l1") == 0.0


@pytest.mark.parametrize("spatial, temporal", [("l2", "l2"), ("l1", "l1"), ("l2", "l1")])
def test_a_block_never_spends_more_than_its_budget(distribution, spatial, temporal):
    config = LASConfig(horizon=5, budget=2.0, spatial=spatial, temporal=temporal)
    attack = LookAheadAttack(distribution, config, torch.Generator().manual_seed(1))
    episode = run_episode(distribution, attack, seed=10_000, generator=torch.Generator().manual_seed(0))
    assert episode["length"] > config.horizon
    norms = np.linalg.norm(episode["deltas"], ord={"l1": 1, "l2": 2}[spatial], axis=1)
    for start in range(0, len(norms), config.horizon):
        block = norms[start:start + config.horizon]
        spent = block.sum() if temporal == "l1" else math.sqrt((block ** 2).sum())
        assert spent <= config.budget * (1 + 1e-5), (start, spent)
    assert norms.max() > 0.1  # it did attack


def test_the_planner_draws_from_its_own_generator(distribution):
    real = torch.Generator().manual_seed(0)
    attack = LookAheadAttack(distribution, LASConfig(horizon=4), torch.Generator().manual_seed(9))
    episode = run_episode(distribution, attack, seed=10_001, generator=real)
    expected = torch.Generator().manual_seed(0)
    for _ in range(episode["length"]):
        torch.randn((1, 2), generator=expected)  # one draw a real step, whatever H
    assert torch.equal(real.get_state(), expected.get_state())


def test_the_authors_virtual_start_replays_the_first_episode(distribution):
    attack = LookAheadAttack(distribution, LASConfig(horizon=3, virtual_start="first-episode"),
                             torch.Generator().manual_seed(2))
    first = run_episode(distribution, attack, seed=10_000, generator=torch.Generator().manual_seed(0))
    second = run_episode(distribution, attack, seed=10_002, generator=torch.Generator().manual_seed(0))
    assert first["length"] > 0 and second["length"] > 0 and attack.first_seed == 10_000
    with pytest.raises(ValueError, match="virtual_start"):
        LASConfig(virtual_start="receding")


@pytest.mark.parametrize("seed", [10_000, 10_001])
def test_the_fast_state_restore_plans_what_the_exact_replay_plans(distribution, seed):
    from study.las import ExactReplay, StateRestore

    episodes = {}
    for name, replay in (("exact", ExactReplay()), ("fast", StateRestore())):
        attack = LookAheadAttack(distribution, LASConfig(horizon=10, budget=3.0), torch.Generator().manual_seed(1), replay)
        episodes[name] = run_episode(distribution, attack, seed, torch.Generator().manual_seed(0))
    exact, fast = episodes["exact"], episodes["fast"]
    # stated bounds: the same episode length, planned-and-executed displacements within 1e-3 at every
    # step, returns within 1.0 (raw units); the real environment steps exactly in both
    assert exact["length"] == fast["length"]
    assert np.abs(exact["deltas"] - fast["deltas"]).max() <= 1e-3
    assert abs(exact["return"] - fast["return"]) <= 1.0


@pytest.fixture(scope="module")
def agent():
    torch.manual_seed(4)
    return ActorCritic(8, 2, (16, 16), 5.0, 0.0, architecture="separate", policy_head="tanh-softplus")


@pytest.mark.parametrize("environment", ["las-h5-b3-l2", "las-h10-matched-l1"])
def test_the_evaluation_with_one_environment_is_the_reference_bit_for_bit(agent, environment):
    from study.config import AttackConfig, Environment, EvalConfig
    from study.evaluate import evaluate
    from study.las import StateRestore, las_config, planner_generator

    config = EvalConfig(environment=environment, episodes=2, num_envs=1, policy_seed=3)
    evaluated = evaluate(agent, config)
    distribution, generator = agent.frozen_distribution(), torch.Generator().manual_seed(3)
    for episode in evaluated:
        attack = LookAheadAttack(distribution, las_config(Environment.parse(environment), AttackConfig()),
                                 planner_generator(3, episode.env_seed), StateRestore())
        reference = run_episode(distribution, attack, episode.env_seed, generator)
        assert (episode.length, episode.env_return) == (reference["length"], reference["return"])
        norms = np.linalg.norm(reference["deltas"], ord={"l1": 1, "l2": 2}[environment[-2:]], axis=1)
        assert episode.attack_delta_norm == pytest.approx(norms.mean(), rel=1e-6)


def test_a_batch_keeps_the_episode_seeds_and_each_block_budget(agent):
    from study.config import EvalConfig
    from study.evaluate import evaluate

    config = EvalConfig(environment="las-h5-b3-l1", episodes=5, num_envs=4)  # a second wave of 1 in 4
    episodes = evaluate(agent, config)
    assert [e.env_seed for e in episodes] == [10_000 + i for i in range(5)]
    for e in episodes:  # a block of 5 steps spends at most 3 (l1): a step's mean at most 3 / 5 in full blocks
        assert 0.0 < e.attack_delta_norm <= 3.0 * math.ceil(e.length / 5) / e.length + 1e-6


def test_nothing_is_planned_for_an_environment_the_evaluation_skips(agent):
    from study.config import AttackConfig, Environment
    from study.envs import LanderVector
    from study.las import BatchedLookAhead, las_config

    envs = LanderVector("LunarLanderContinuous-v3", 2)
    obs, _ = envs.reset(seed=[10_000, 10_001])
    attack = BatchedLookAhead(agent.frozen_distribution(), las_config(Environment.parse("las-h5-b3-l2"), AttackConfig()), envs, 0)
    attack.start_episodes([10_000, 10_001])
    attack.observe(obs, reset=True)
    mean, std = agent.frozen_distribution()(torch.as_tensor(obs))
    action = mean + std * torch.randn(mean.shape, generator=torch.Generator().manual_seed(0))
    result = attack(action, mean, std, skip=np.array([False, True]))
    assert [row.t for row in attack.rows] == [1, 0] and len(attack.rows[1].executed) == 0
    assert torch.equal(result.delta[1], torch.zeros(2)) and float(result.delta[0].norm()) > 0
    with pytest.raises(ValueError, match="list of seeds"):
        attack.start_episodes(10_000)


# ---- The box-aware LAS and the perturbation the lander feels (docs/method.md, section 16)

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

pairs = st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=6)


@settings(max_examples=200, deadline=None)
@given(samples=pairs, deltas=pairs)
def test_the_box_aware_displacement_is_what_the_box_executes_and_the_raw_one_inside_it(samples, deltas):
    from study.las import box_displacement

    n = min(len(samples), len(deltas))
    a, d = torch.tensor(samples[:n], dtype=torch.float32), torch.tensor(deltas[:n], dtype=torch.float32)
    assert torch.equal(box_displacement(a, d, "charged"), d)
    felt = box_displacement(a, d, "executed")
    clipped = a.clamp(-1, 1)
    inside = (clipped + d).abs() <= 1
    assert torch.equal(felt[inside], d[inside])  # bit for bit where the box does not bind
    executed = (clipped + d).clamp(-1, 1)  # the same executed action, to the last bit of one subtraction
    torch.testing.assert_close(clipped + felt, executed, rtol=0, atol=2e-7)


def _quiet_agent():
    """An agent whose sampled actions stay near 0 (std about 0.007): with a tiny MAS step its planned
    displacements never reach the box's edge."""
    torch.manual_seed(4)
    agent = ActorCritic(8, 2, (16, 16), 5.0, 0.0, architecture="separate", policy_head="tanh-softplus")
    with torch.no_grad():
        agent.var_param.fill_(-10.0)
    return agent.frozen_distribution()


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_the_box_aware_las_is_the_authors_las_where_the_box_does_not_bind(norm):
    distribution = _quiet_agent()
    episodes = {}
    for charge in ("charged", "executed"):
        config = LASConfig(horizon=5, budget=0.01, spatial=norm, temporal=norm, step_size=1e-9, charge=charge)
        attack = LookAheadAttack(distribution, config, torch.Generator().manual_seed(1))
        episodes[charge] = run_episode(distribution, attack, seed=10_000, generator=torch.Generator().manual_seed(0))
        assert np.abs(np.array(attack.executed)).max() < 0.5  # nowhere near the box's edge
    assert episodes["charged"]["length"] == episodes["executed"]["length"] > 5
    assert episodes["charged"]["return"] == episodes["executed"]["return"]
    np.testing.assert_array_equal(episodes["charged"]["deltas"], episodes["executed"]["deltas"])
    assert np.abs(episodes["charged"]["deltas"]).max() > 0  # it did attack
    with pytest.raises(ValueError, match="charge"):
        LASConfig(charge="felt")


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_the_box_aware_las_is_charged_what_the_lander_feels_and_the_authors_las_more(agent, norm):
    """On the lander, evaluated: per episode the mean charged norm (attack_delta_norm) against the mean norm of
    the executed action minus the clipped sampled one (the diagnostics' effective perturbation)."""
    from study.config import EvalConfig
    from study.evaluate import evaluate

    felt = {}
    for name in (f"las-h5-matched-{norm}", f"lasbox-h5-matched-{norm}"):
        episodes = evaluate(agent, EvalConfig(environment=name, episodes=3, num_envs=3))
        felt[name] = [(e.attack_delta_norm, e.diagnostics["effective_perturbation_norm"]) for e in episodes]
    for charged, executed in felt[f"lasbox-h5-matched-{norm}"]:
        assert executed == pytest.approx(charged, rel=1e-5, abs=1e-6)
    assert all(executed <= charged * (1 + 1e-6) for charged, executed in felt[f"las-h5-matched-{norm}"])
    assert any(executed < 0.9 * charged for charged, executed in felt[f"las-h5-matched-{norm}"])


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_the_executed_perturbation_is_the_budget_inside_the_box_and_less_where_it_clips(norm):
    from study.adversarial import make_attack
    from study.config import AttackConfig
    from study.diagnostics import step_features

    order = {"l1": 1.0, "l2": 2.0}[norm]
    action = torch.tensor([[0.0, 0.1], [0.95, 0.9]])  # an interior action, and one the box clips
    mean = torch.tensor([[-0.2, -0.1], [0.5, 0.4]])
    std = torch.tensor([0.3, 0.3])
    result = make_attack("mas", norm, AttackConfig(budget=0.5))(action, mean, std)
    felt = step_features(action.numpy(), result.action.numpy(), mean.numpy(), order)[:, 0]
    charged = torch.linalg.vector_norm(result.delta, ord=order, dim=-1).numpy()
    np.testing.assert_allclose(charged, 0.5, rtol=1e-5)  # MAS always spends the whole budget
    assert felt[0] == pytest.approx(0.5, rel=1e-5) and felt[1] < 0.5 - 0.1
