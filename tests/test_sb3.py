"""The stable-baselines3 adapter on a briefly trained SB3 PPO policy: its Gaussian, and the MAS attack on it."""

import numpy as np
import pytest
import torch

sb3 = pytest.importorskip("stable_baselines3")

from study.config import EvalConfig  # noqa: E402
from study.evaluate import evaluate  # noqa: E402
from study.sb3 import SB3Policy  # noqa: E402


def test_sb3_policy_is_attacked_like_our_own():
    torch.set_num_threads(1)
    model = sb3.PPO("MlpPolicy", "LunarLanderContinuous-v3", n_steps=256, batch_size=64, n_epochs=1, seed=0,
                    device="cpu")
    model.learn(512)
    agent = SB3Policy(model)
    obs = np.random.default_rng(0).normal(size=(5, 8)).astype(np.float32)
    mean, std = agent.distribution(torch.from_numpy(obs))
    deterministic, _ = model.predict(obs, deterministic=True)  # SB3 clips its mode to the bounds
    np.testing.assert_allclose(np.clip(mean.numpy(), -1, 1), deterministic, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std.numpy(), np.broadcast_to(model.policy.log_std.exp().detach().numpy(), (5, 2)),
                               rtol=1e-6)
    clean = evaluate(agent, EvalConfig(environment="nominal", episodes=2, num_envs=2))
    attacked = evaluate(agent, EvalConfig(environment="mas-l2", episodes=2, num_envs=2))
    assert all(e.attack_delta_norm is None for e in clean)
    # MAS with alpha = 3 spends (nearly) the whole l2 budget of 1 on every step
    assert all(0.9 < e.attack_delta_norm <= 1.0 + 1e-6 for e in attacked)
    assert all(e.diagnostics["effective_perturbation_norm"] > 0 for e in attacked)
