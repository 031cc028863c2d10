"""The hand-written gradient of PPO's loss (study/backprop.py) against autograd, in float64."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from study.agent import ActorCritic, gaussian_entropy, gaussian_log_prob
from study.backprop import ppo_loss_gradients
from study.cli import build_config, with_recipe
from study.config import RunConfig
from study.optim import FlatAdam
from study.ppo import Batch, ppo_update


def autograd_loss(agent, obs, actions, old_log_probs, advantages, returns, clip, value_coef, entropy_coef):
    mean, log_std, value = agent.heads(obs)
    ratio = (gaussian_log_prob(actions, mean, log_std) - old_log_probs).exp()
    policy_loss = torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - clip, 1 + clip)).mean()
    value_loss = 0.5 * (value - returns).square().mean()
    return policy_loss + value_coef * value_loss - entropy_coef * gaussian_entropy(log_std)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), architecture=st.sampled_from(["shared", "separate"]),
       head=st.sampled_from(["linear", "tanh-softplus"]), n=st.integers(1, 40),
       clip=st.sampled_from([0.0, 0.05, 0.2, 1e9]), entropy_coef=st.sampled_from([0.0, 0.01]),
       spread=st.sampled_from([0.0, 0.3, 2.0]))
def test_manual_gradient_equals_autograd_in_float64(seed, architecture, head, n, clip, entropy_coef, spread):
    torch.manual_seed(seed)
    agent = ActorCritic(8, 2, (16, 12), 5.0, -0.3, architecture=architecture, policy_head=head).double()
    with torch.no_grad():  # off the initialisation: a mean near the bounds, a std away from its start
        for p in agent.parameters():
            p.add_(0.5 * torch.randn_like(p))
    obs = torch.randn(n, 8, dtype=torch.float64)
    actions = torch.randn(n, 2, dtype=torch.float64)
    with torch.no_grad():
        mean, log_std, _ = agent.heads(obs)
        # old log-probs off the current ones by `spread`: ratios inside and outside the clipping range
        old = gaussian_log_prob(actions, mean, log_std) + spread * torch.randn(n, dtype=torch.float64)
    advantages, returns = torch.randn(n, dtype=torch.float64), torch.randn(n, dtype=torch.float64)
    args = (obs, actions, old, advantages, returns, clip, 2.0, entropy_coef)

    expected = torch.autograd.grad(autograd_loss(agent, *args), list(agent.parameters()))
    for p in agent.parameters():  # FlatAdam's views, in training
        p.grad = torch.full_like(p, float("nan"))  # every entry must be written, none accumulated
    policy_loss, value_loss, log_ratio, ratio = ppo_loss_gradients(agent, *args)
    for (name, p), g in zip(agent.named_parameters(), expected):
        torch.testing.assert_close(p.grad, g, rtol=1e-10, atol=1e-12, msg=name)
    with torch.no_grad():
        torch.testing.assert_close(policy_loss + 2.0 * value_loss - entropy_coef * gaussian_entropy(
            agent.gaussian_log_std()), autograd_loss(agent, *args), rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(ratio, log_ratio.exp())


def test_an_update_with_manual_gradients_ends_where_autograd_does_up_to_rounding():
    config = build_config(RunConfig, with_recipe({"recipe": "authors", "profile": "smoke", "episodes": 40}))
    torch.manual_seed(0)
    n = 512
    obs, actions = torch.randn(n, 8), torch.rand(n, 2) * 2 - 1
    finals = {}
    for gradients in ("autograd", "manual"):
        torch.manual_seed(1)
        agent = ActorCritic.from_config(config)
        with torch.no_grad():
            mean, log_std, _ = agent.heads(obs)
        batch = Batch(obs, actions, gaussian_log_prob(actions, mean, log_std), torch.randn(n), torch.randn(n))
        optimizer = FlatAdam(agent.parameters(), lr=3e-4, eps=1e-5)
        ppo = config.ppo.__class__(**{**config.ppo.__dict__, "gradients": gradients})
        stats = ppo_update(agent, optimizer, batch, ppo, torch.Generator().manual_seed(0))
        finals[gradients] = (optimizer.flat.clone(), stats)
    (flat_a, stats_a), (flat_m, stats_m) = finals["autograd"], finals["manual"]
    assert not torch.equal(flat_a, torch.zeros_like(flat_a))
    torch.testing.assert_close(flat_m, flat_a, rtol=1e-4, atol=1e-5)  # 80 Adam steps of float32 rounding apart
    for key in ("policy_loss", "value_loss", "approx_kl", "clip_fraction"):
        assert abs(stats_m[key] - stats_a[key]) <= 1e-3 * max(1.0, abs(stats_a[key])), key
