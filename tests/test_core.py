"""The numeric core of the agent: GAE, the Gaussian policy's log-probability and entropy; atomic writes."""

import numpy as np
import pytest
import torch

from study.agent import ActorCritic, gaussian_entropy, gaussian_log_prob
from study.ppo import compute_gae


def gae_reference(rewards, values, dones, last_values, gamma, lam):
    """A_t = sum_l (gamma lam)^l delta_{t+l}, summed explicitly (not by the recursion), in float64."""
    steps, n_envs = rewards.shape
    advantages = np.zeros((steps, n_envs))
    for env in range(n_envs):
        for t in range(steps):
            total, weight = 0.0, 1.0
            for k in range(t, steps):
                next_value = values[k + 1, env] if k + 1 < steps else last_values[env]
                not_done = 1.0 - dones[k, env]
                delta = rewards[k, env] + gamma * next_value * not_done - values[k, env]
                total += weight * delta
                if dones[k, env]:
                    break
                weight *= gamma * lam
            advantages[t, env] = total
    return advantages, advantages + values


def test_gae_matches_explicit_sum():
    rng = np.random.default_rng(0)
    rewards = rng.normal(size=(9, 4))
    values = rng.normal(size=(9, 4))
    dones = (rng.random((9, 4)) < 0.25).astype(np.float64)
    last = rng.normal(size=4)
    advantages, returns = compute_gae(rewards, values, dones, last, 0.97, 0.9)
    expected_adv, expected_ret = gae_reference(rewards, values, dones, last, 0.97, 0.9)
    np.testing.assert_allclose(advantages, expected_adv, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(returns, expected_ret, rtol=1e-12, atol=1e-12)


def test_gae_by_hand():
    # Two steps, no termination: delta0 = 1 + 0.5*2 - 1 = 1, delta1 = 0 + 0.5*4 - 2 = 0.
    advantages, _ = compute_gae(np.array([[1.0], [0.0]]), np.array([[1.0], [2.0]]), np.zeros((2, 1)),
                                np.array([4.0]), gamma=0.5, gae_lambda=0.5)
    np.testing.assert_allclose(advantages[:, 0], [1.0 + 0.25 * 0.0, 0.0])
    # A termination at step 0 cuts the bootstrap: delta0 = 1 - 1 = 0.
    advantages, _ = compute_gae(np.array([[1.0], [0.0]]), np.array([[1.0], [2.0]]), np.array([[1.0], [0.0]]),
                                np.array([4.0]), gamma=0.5, gae_lambda=0.5)
    np.testing.assert_allclose(advantages[:, 0], [0.0, 0.0])


def test_log_prob_and_entropy_match_torch_distributions():
    torch.manual_seed(0)
    mean = torch.randn(32, 2, dtype=torch.float64)
    log_std = torch.randn(2, dtype=torch.float64) * 0.5
    action = mean + torch.randn(32, 2, dtype=torch.float64) * 2
    reference = torch.distributions.Normal(mean, log_std.exp())
    torch.testing.assert_close(gaussian_log_prob(action, mean, log_std), reference.log_prob(action).sum(-1))
    torch.testing.assert_close(gaussian_entropy(log_std), reference.entropy().sum(-1)[0])


def test_observation_normalizer_matches_numpy_moments():
    agent = ActorCritic(3, 2, (8,), obs_clip=100.0, init_log_std=0.0)
    rng = np.random.default_rng(1)
    batches = [rng.normal(loc=5.0, scale=3.0, size=(n, 3)) for n in (1, 7, 16, 40)]
    for batch in batches:
        agent.normalizer.update(batch)
    everything = np.concatenate(batches)
    np.testing.assert_allclose(agent.normalizer.mean.numpy(), everything.mean(0), rtol=1e-6)
    np.testing.assert_allclose(agent.normalizer.var.numpy(), everything.var(0), rtol=1e-6)
    out = agent.normalizer(torch.tensor(everything[:5], dtype=torch.float32)).numpy()
    np.testing.assert_allclose(out, (everything[:5] - everything.mean(0)) / everything.std(0), rtol=1e-4, atol=1e-4)


def test_atomic_writes_replace_whole_files_with_opens_mode_and_leave_nothing_on_failure(tmp_path):
    import os

    from study.atomic import write_bytes_atomic, write_json_atomic

    target = tmp_path / "deep" / "receipt.json"
    write_json_atomic(target, {"b": 1, "a": [2]})
    assert target.read_text() == '{\n  "a": [\n    2\n  ],\n  "b": 1\n}\n'
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    assert (target.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777)  # what open() gives, not mkstemp's 0600

    original = target.read_bytes()
    with pytest.raises(TypeError):  # the write fails half way: the old file stays, no temporary is left
        write_bytes_atomic(target, object())
    assert target.read_bytes() == original and os.listdir(target.parent) == ["receipt.json"]
