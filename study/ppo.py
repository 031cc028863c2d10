"""The numeric core of PPO: generalised advantage estimation and the clipped-surrogate update."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from study.agent import ActorCritic, gaussian_entropy, gaussian_log_prob
from study.config import PPOConfig


def compute_gae(rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, last_values: np.ndarray,
                gamma: float, gae_lambda: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over a rollout.

    rewards, values, dones: (T, N); last_values: (N,), the value of the observation after step T-1.
    dones[t] is 1 where the episode ended at step t (termination or truncation); a truncated step
    already carries gamma * V(final observation) in its reward, so both cut the bootstrap here.
    Returns (advantages, returns), each (T, N), in the dtype of `rewards`.
    """
    steps = rewards.shape[0]
    advantages = np.zeros_like(rewards)
    next_values = last_values
    running = np.zeros_like(last_values)
    for t in reversed(range(steps)):
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_values * not_done - values[t]
        running = delta + gamma * gae_lambda * not_done * running
        advantages[t] = running
        next_values = values[t]
    return advantages, advantages + values


class Batch(NamedTuple):
    """One rollout flattened to (B, ...): normalised observations and what the update needs."""

    obs: torch.Tensor
    actions: torch.Tensor
    log_probs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor


def ppo_update(agent: ActorCritic, optimizer: torch.optim.Optimizer, batch: Batch, config: PPOConfig,
               generator: torch.Generator) -> dict[str, float]:
    """`update_epochs` passes of minibatch Adam steps on clipped surrogate + value loss - entropy bonus."""
    size = batch.obs.shape[0]
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "approx_kl": 0.0, "clip_fraction": 0.0}
    n_steps = 0
    for _ in range(config.update_epochs):
        order = torch.randperm(size, generator=generator)
        for start in range(0, size - config.minibatch_size + 1, config.minibatch_size):
            index = order[start:start + config.minibatch_size]
            mean, _, value = agent.heads(batch.obs[index])
            log_ratio = gaussian_log_prob(batch.actions[index], mean, agent.log_std) - batch.log_probs[index]
            ratio = log_ratio.exp()
            advantages = batch.advantages[index]
            if config.normalize_advantages:
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
            policy_loss = torch.max(
                -advantages * ratio,
                -advantages * ratio.clamp(1.0 - config.clip_coef, 1.0 + config.clip_coef),
            ).mean()
            value_loss = 0.5 * (value - batch.returns[index]).square().mean()
            entropy = gaussian_entropy(agent.log_std)
            loss = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy

            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(agent.parameters(), config.max_grad_norm)
            optimizer.step()

            with torch.no_grad():
                stats["policy_loss"] += float(policy_loss)
                stats["value_loss"] += float(value_loss)
                stats["approx_kl"] += float(((ratio - 1.0) - log_ratio).mean())
                stats["clip_fraction"] += float(((ratio - 1.0).abs() > config.clip_coef).float().mean())
            n_steps += 1
    return {key: value / max(n_steps, 1) for key, value in stats.items()}
