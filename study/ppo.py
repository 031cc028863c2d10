"""The numeric core of PPO: generalised advantage estimation and the clipped-surrogate update."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from study.agent import ActorCritic, gaussian_entropy, gaussian_log_prob
from study.backprop import ppo_loss_gradients
from study.config import PPOConfig
from study.optim import FlatAdam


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


def ppo_update(agent: ActorCritic, optimizer: FlatAdam, batch: Batch, config: PPOConfig,
               generator: torch.Generator, clip_range: float | None = None) -> dict[str, float]:
    """`update_epochs` passes of minibatch Adam steps on clipped surrogate + value loss - entropy bonus.

    clip_range: the surrogate's clipping range for this update (None: `config.clip_coef`); the
    training loop passes a decayed one with `anneal_clip_range`.

    Returns the update's mean statistics: policy and value loss, approximate KL(old || new),
    clip fraction, and the policy's entropy and std per action dimension after the update.
    """
    size = batch.obs.shape[0]
    advantages_all = batch.advantages
    if config.advantage_normalization == "batch":  # ChainerRL: once, over the whole batch
        advantages_all = (advantages_all - advantages_all.mean()) / (advantages_all.std() + 1e-8)
    per_minibatch = config.advantage_normalization == "minibatch"
    clip_grad = math.isfinite(config.max_grad_norm)
    clip = config.clip_coef if clip_range is None else clip_range
    manual = config.gradients == "manual"  # autograd's gradient, bit for bit, without the graph (study/backprop.py)
    sums = torch.zeros(4)  # policy loss, value loss, approx KL, clip fraction
    n_steps = 0
    for _ in range(config.update_epochs):
        order = torch.randperm(size, generator=generator)
        # one gather per epoch; the minibatches are then slices (views), not gathers
        obs, actions, old_log_probs = batch.obs[order], batch.actions[order], batch.log_probs[order]
        epoch_advantages, returns = advantages_all[order], batch.returns[order]
        for start in range(0, size - config.minibatch_size + 1, config.minibatch_size):
            index = slice(start, start + config.minibatch_size)
            advantages = epoch_advantages[index]
            if per_minibatch:
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
            if manual:
                policy_loss, value_loss, log_ratio, ratio = ppo_loss_gradients(
                    agent, obs[index], actions[index], old_log_probs[index], advantages, returns[index],
                    clip, config.value_coef, config.entropy_coef)
            else:
                mean, log_std, value = agent.heads(obs[index])
                log_ratio = gaussian_log_prob(actions[index], mean, log_std) - old_log_probs[index]
                ratio = log_ratio.exp()
                policy_loss = torch.max(
                    -advantages * ratio,
                    -advantages * ratio.clamp(1.0 - clip, 1.0 + clip),
                ).mean()
                value_loss = 0.5 * (value - returns[index]).square().mean()
                loss = policy_loss + config.value_coef * value_loss
                if config.entropy_coef:
                    loss = loss - config.entropy_coef * gaussian_entropy(log_std)
                optimizer.zero_grad()
                loss.backward()
            if clip_grad:
                optimizer.clip_grad_norm_(config.max_grad_norm)
            optimizer.step()

            with torch.no_grad():  # summed as tensors: one float() per update, not four per step
                excess = ratio - 1.0
                sums += torch.stack([policy_loss, value_loss, (excess - log_ratio).mean(),
                                     (excess.abs() > clip).float().mean()])
            n_steps += 1
    means = (sums / max(n_steps, 1)).tolist()
    with torch.no_grad():
        log_std = agent.gaussian_log_std()
        stats = {"policy_loss": means[0], "value_loss": means[1], "approx_kl": means[2],
                 "clip_fraction": means[3], "entropy": float(gaussian_entropy(log_std))}
        stats.update({f"policy_std_{i}": float(s) for i, s in enumerate(log_std.exp())})
    return stats
