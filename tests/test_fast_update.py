"""The fast update path (study/fast_update.py) against the reference (study/ppo.py, study/backprop.py):
the same gradient to float32 rounding, the same update to rounding, the same random streams, and
runs of its own that repeat bit for bit."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from study.agent import ActorCritic, gaussian_log_prob
from study.backprop import ppo_loss_gradients
from study.config import ConfigError, RunConfig, build_config, with_recipe
from study.fast_update import FastUpdate
from study.optim import FlatAdam
from study.ppo import Batch, ppo_update
from study.train import train


def _agent_and_batch(seed: int, architecture: str, head: str, hidden: tuple[int, ...], size: int, spread: float,
                     perturbation: float):
    torch.manual_seed(seed)
    agent = ActorCritic(8, 2, hidden, 5.0, -0.3, architecture=architecture, policy_head=head)
    # off the initialisation: a mean nearer the bounds, a std away from its start. (Not so far that
    # the tanh layers saturate: there 1 - tanh^2 of a rounded tanh near 1 is off by whole percents
    # in both paths, and 320 Adam steps of such gradients part them by as much.)
    with torch.no_grad():
        for p in agent.parameters():
            p.add_(perturbation * torch.randn_like(p))
    obs, actions = torch.randn(size, 8), torch.randn(size, 2)
    with torch.no_grad():
        mean, log_std, _ = agent.heads(obs)
        old = gaussian_log_prob(actions, mean, log_std) + spread * torch.randn(size)
    return agent, Batch(obs, actions, old, torch.randn(size), torch.randn(size))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), architecture=st.sampled_from(["shared", "separate"]),
       head=st.sampled_from(["linear", "tanh-softplus"]), hidden=st.sampled_from([(16, 12), (128, 128, 128)]),
       clip=st.sampled_from([0.05, 0.2, 1e9]), value_coef=st.sampled_from([0.5, 2.0]),
       entropy_coef=st.sampled_from([0.0, 0.01]), spread=st.sampled_from([0.0, 0.3, 2.0]),
       advantages=st.sampled_from(["none", "minibatch"]))
def test_the_fast_minibatch_gradient_is_the_references_to_rounding(seed, architecture, head, hidden, clip, value_coef,
                                                                    entropy_coef, spread, advantages):
    # (a clipping range of 0 is left out: there a ratio of 1 +- one rounding decides whether a
    # sample's gradient passes, so the two paths may differ by whole samples)
    n = 64
    agent, batch = _agent_and_batch(seed, architecture, head, hidden, n, spread, 0.1)
    fast_agent, exact_agent = copy.deepcopy(agent), copy.deepcopy(agent).double()
    config = dataclasses.replace(RunConfig().ppo, architecture=architecture, policy_head=head, hidden_sizes=hidden,
                                 minibatch_size=n, value_coef=value_coef, entropy_coef=entropy_coef,
                                 advantage_normalization=advantages, clip_coef=clip)
    adv = batch.advantages
    if advantages == "minibatch":
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    args = (batch.obs, batch.actions, batch.log_probs, adv, batch.returns)
    FlatAdam(agent.parameters(), lr=1e-3).zero_grad()
    expected = ppo_loss_gradients(agent, *args, clip, value_coef, entropy_coef)
    for p in exact_agent.parameters():  # the same formulas in float64: what both float32 paths approximate
        p.grad = torch.zeros_like(p)
    ppo_loss_gradients(exact_agent, *(a.double() for a in args), clip, value_coef, entropy_coef)
    optimizer = FlatAdam(fast_agent.parameters(), lr=1e-3)
    optimizer.grad.fill_(float("nan"))  # every entry must be written
    update = FastUpdate(fast_agent, optimizer, config, n)
    for name, source in batch._asdict().items():
        update.epoch[name][...] = source.numpy()
    policy_loss, value_loss, _, _ = update._minibatch_step(slice(0, n), clip, config)
    # a sum of n float32 terms is off by up to about n * 2^-24 of its terms' size, whatever the order:
    # the largest entry of the whole gradient stands for that size, so that a parameter whose
    # gradient cancels to almost nothing (a value bias: the mean of n residuals) is not judged
    # relative to the little that is left
    accumulation = n * 2.0 ** -24 * max(float(exact.grad.abs().max()) for exact in exact_agent.parameters())
    for (name, p), q, exact in zip(agent.named_parameters(), fast_agent.parameters(), exact_agent.parameters()):
        scale = float(exact.grad.abs().max()) + 1e-6
        reference_error = float((p.grad.double() - exact.grad).abs().max())
        fast_error = float((q.grad.double() - exact.grad).abs().max())
        # as close to the float64 gradient as the reference is (a policy gradient's sums cancel:
        # both float32 paths are off by up to about 1e-4 of its largest entry)
        assert fast_error <= 4 * reference_error + 3e-5 * scale + accumulation, (name, fast_error, reference_error, scale)
    # ratios up to e^6 (spread 2) carry the log-ratio's rounding into the loss
    assert policy_loss == pytest.approx(float(expected[0]), rel=2e-4, abs=1e-5)
    assert value_loss == pytest.approx(float(expected[1]), rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("recipe", ["authors", "authors-head"])
def test_a_fast_update_moves_the_weights_as_the_reference_does_with_the_same_minibatches(recipe):
    config = build_config(RunConfig, with_recipe({"recipe": recipe, "ppo.advantage_normalization": "batch"}))
    size = config.ppo.rollout_steps * config.env.num_envs
    agent, batch = _agent_and_batch(3, config.ppo.architecture, config.ppo.policy_head, config.ppo.hidden_sizes,
                                    size, 0.3, 0.0)
    fast_agent = copy.deepcopy(agent)
    reference_opt, fast_opt = (FlatAdam(a.parameters(), lr=3e-4, eps=1e-5) for a in (agent, fast_agent))
    start = reference_opt.flat.clone()
    generators = [torch.Generator().manual_seed(7) for _ in range(2)]
    reference = ppo_update(agent, reference_opt, batch, config.ppo, generators[0])
    fast = FastUpdate(fast_agent, fast_opt, config.ppo, size)(fast_agent, fast_opt, batch, config.ppo, generators[1])
    moved = torch.linalg.vector_norm(reference_opt.flat - start)
    assert moved > 1e-2  # the update did move the weights
    # 320 Adam steps divide by sqrt(v): where a gradient is near 0 its rounding moves a weight by
    # up to lr a step, so the two paths agree as a whole, not in every entry
    assert torch.linalg.vector_norm(fast_opt.flat - reference_opt.flat) < 1e-2 * moved
    assert fast_opt.steps == reference_opt.steps == config.ppo.update_epochs * (size // config.ppo.minibatch_size)
    assert torch.equal(generators[0].get_state(), generators[1].get_state())  # the same draws, as many
    for key in reference:
        assert fast[key] == pytest.approx(reference[key], rel=1e-3, abs=1e-5), key


def test_a_fast_run_repeats_bit_for_bit_and_its_first_update_is_the_references():
    def run(path, updates):
        return train(build_config(RunConfig, with_recipe({
            "recipe": "authors", "agent": "robust-l1", "profile": "smoke", "episodes": 40, "env.num_envs": 4,
            "ppo.rollout_steps": 256, "ppo.update_path": path, "max_updates": updates})))

    first, second = run("fast", 3), run("fast", 3)
    assert [dataclasses.astuple(e) for e in first.episodes] == [dataclasses.astuple(e) for e in second.episodes]
    assert first.updates == second.updates and len(first.updates) == 3
    assert first.agent.state_dict().keys() == second.agent.state_dict().keys()
    assert all(torch.equal(v, second.agent.state_dict()[k]) for k, v in first.agent.state_dict().items())
    # one update from the same rollout: the same episodes before it, the same statistics after it
    fast, reference = run("fast", 1), run("reference", 1)
    assert fast.episodes == reference.episodes
    for key, value in reference.updates[0].items():
        assert fast.updates[0][key] == pytest.approx(value, rel=1e-3, abs=1e-6), key


def test_the_fast_path_refuses_autograd_gradients():
    with pytest.raises(ConfigError, match="update_path 'fast'"):
        build_config(RunConfig, with_recipe({"ppo.update_path": "fast", "ppo.gradients": "autograd"}))
    with pytest.raises(ConfigError, match="update_path"):
        build_config(RunConfig, with_recipe({"ppo.update_path": "compiled"}))
