"""The hand-written gradient of PPO's loss (study/backprop.py) against autograd: the same bits."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from study.agent import ActorCritic, gaussian_entropy, gaussian_log_prob
from study.backprop import ppo_loss_gradients
from study.config import build_config, with_recipe
from study.config import RunConfig
from study.optim import FlatAdam
from study.train import train


def autograd_loss(agent, obs, actions, old_log_probs, advantages, returns, clip, value_coef, entropy_coef):
    """study.ppo.ppo_update's loss, operation for operation (its autograd branch)."""
    mean, log_std, value = agent.heads(obs)
    log_ratio = gaussian_log_prob(actions, mean, log_std) - old_log_probs
    ratio = log_ratio.exp()
    policy_loss = torch.max(-advantages * ratio, -advantages * ratio.clamp(1.0 - clip, 1.0 + clip)).mean()
    value_loss = 0.5 * (value - returns).square().mean()
    loss = policy_loss + value_coef * value_loss
    if entropy_coef:
        loss = loss - entropy_coef * gaussian_entropy(log_std)
    return loss, policy_loss, value_loss, log_ratio, ratio


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), architecture=st.sampled_from(["shared", "separate"]),
       head=st.sampled_from(["linear", "tanh-softplus"]), hidden=st.sampled_from([(16, 12), (64, 64), (128, 128, 128)]),
       n=st.sampled_from([1, 7, 64, 100, 1024]), clip=st.sampled_from([0.0, 0.05, 0.2, 1e9]),
       value_coef=st.sampled_from([0.5, 2.0, 0.3]), entropy_coef=st.sampled_from([0.0, 0.01]),
       spread=st.sampled_from([0.0, 0.3, 2.0]), dtype=st.sampled_from([torch.float32, torch.float64]))
def test_manual_gradient_is_autograds_bit_for_bit(seed, architecture, head, hidden, n, clip, value_coef, entropy_coef,
                                                  spread, dtype):
    torch.manual_seed(seed)
    agent = ActorCritic(8, 2, hidden, 5.0, -0.3, architecture=architecture, policy_head=head).to(dtype)
    with torch.no_grad():  # off the initialisation: a mean near the bounds, a std away from its start
        for p in agent.parameters():
            p.add_(0.5 * torch.randn_like(p))
    obs = torch.randn(n, 8, dtype=dtype)
    actions = torch.randn(n, 2, dtype=dtype)
    with torch.no_grad():
        mean, log_std, _ = agent.heads(obs)
        # old log-probs off the current ones by `spread`: ratios inside and outside the clipping range
        old = gaussian_log_prob(actions, mean, log_std) + spread * torch.randn(n, dtype=dtype)
    advantages, returns = torch.randn(n, dtype=dtype), torch.randn(n, dtype=dtype)
    args = (obs, actions, old, advantages, returns, clip, value_coef, entropy_coef)
    if dtype == torch.float32:  # gradients into FlatAdam's views of one buffer, as in training
        FlatAdam(agent.parameters(), lr=1e-3).zero_grad()
    else:
        for p in agent.parameters():
            p.grad = torch.zeros_like(p)

    loss, *expected_values = autograd_loss(agent, *args)
    loss.backward()
    expected = {name: p.grad.clone() for name, p in agent.named_parameters()}
    for p in agent.parameters():
        p.grad.fill_(float("nan"))  # every entry must be written, none accumulated
    values = ppo_loss_gradients(agent, *args)
    for name, p in agent.named_parameters():
        assert torch.equal(p.grad, expected[name]), name
    for got, want in zip(values, expected_values):
        assert torch.equal(got, want.detach())


@pytest.mark.parametrize("recipe, agent, episodes", [
    ("authors-head", "nominal", 70), ("authors-head", "robust-l2", 50), ("authors", "nominal", 30), ("ours", "robust-l1", 50)])
def test_training_with_manual_gradients_is_training_with_autograd_bit_for_bit(recipe, agent, episodes):
    runs = {}
    for gradients in ("autograd", "manual"):
        config = build_config(RunConfig, with_recipe({"recipe": recipe, "agent": agent, "profile": "smoke",
                                                      "episodes": episodes, "ppo.gradients": gradients}))
        runs[gradients] = train(config)
    autograd, manual = runs["autograd"], runs["manual"]
    assert len(autograd.updates) >= 1 and len(autograd.episodes) == episodes
    # the episodes after the first update are flown by the updated policy
    assert [dataclasses.astuple(e) for e in manual.episodes] == [dataclasses.astuple(e) for e in autograd.episodes]
    assert manual.updates == autograd.updates
    state = autograd.agent.state_dict()
    assert all(torch.equal(value, state[key]) for key, value in manual.agent.state_dict().items())
