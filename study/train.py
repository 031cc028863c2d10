"""Training: PPO on a vector of LunarLanderContinuous, under the MAS attack for robust agents.

Read top to bottom, this is the paper's Algorithm 1: sample a_t from the policy, let the
adversary turn it into a_t + P_B(delta) (robust agents only), step the environments with that,
store a_t and its log-probability, and update the policy with PPO every `rollout_steps`.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from study.agent import ActorCritic, gaussian_log_prob
from study.config import RunConfig
from study.envs import make_vector_env
from study.ppo import Batch, compute_gae, ppo_update


@dataclass(frozen=True)
class Episode:
    """One finished training episode."""

    episode: int
    """1-based episode number, in order of completion"""
    env_return: float
    """undiscounted raw return"""
    length: int
    attack_delta_norm: float | None = None
    """mean norm of the projected perturbation over the episode's steps (robust agents)"""
    attack_iterations: float | None = None
    """mean gradient steps of the attack over the episode's steps (robust agents)"""


@dataclass(frozen=True)
class TrainResult:
    agent: ActorCritic
    episodes: list[Episode]
    env_steps: int
    seconds: float


def seed_everything(seed: int, torch_threads: int) -> torch.Generator:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(torch_threads)
    return torch.Generator().manual_seed(seed)


def build_envs(config: RunConfig, agent: ActorCritic):
    envs = make_vector_env(config.env)
    if config.attack_norm is None:
        return envs
    from study.adversarial import AdversarialVectorEnv, make_attack

    attack = make_attack("mas", config.attack_norm, config.attack)
    return AdversarialVectorEnv(envs, agent, attack, config.attack_norm)


def train(config: RunConfig, on_episodes: Callable[[list[Episode], int], None] | None = None) -> TrainResult:
    """Train until `config.episodes` episodes have finished.

    on_episodes(new_episodes, env_steps) is called after every rollout with the episodes that
    finished in it (logging and progress live there, not here).
    """
    generator = seed_everything(config.seed, config.torch_threads)
    ppo, n_envs, horizon = config.ppo, config.env.num_envs, config.ppo.rollout_steps
    agent = ActorCritic.from_config(config)
    optimizer = torch.optim.Adam(agent.parameters(), lr=ppo.learning_rate, eps=1e-5)
    envs = build_envs(config, agent)
    store_executed = config.attack_norm is not None and config.attack.buffer_action == "executed"
    attacked = config.attack_norm is not None

    obs_buf = torch.zeros((horizon, n_envs, envs.single_observation_space.shape[0]))
    action_buf = torch.zeros((horizon, n_envs, envs.single_action_space.shape[0]))
    log_prob_buf = torch.zeros((horizon, n_envs))
    value_buf = np.zeros((horizon, n_envs), dtype=np.float32)
    reward_buf = np.zeros((horizon, n_envs), dtype=np.float32)
    done_buf = np.zeros((horizon, n_envs), dtype=np.float32)

    episodes: list[Episode] = []
    running_return = np.zeros(n_envs)
    running_length = np.zeros(n_envs, dtype=np.int64)
    running_delta = np.zeros(n_envs)
    running_iterations = np.zeros(n_envs)
    env_steps = 0
    start = time.perf_counter()
    obs, _ = envs.reset(seed=config.seed * n_envs)

    while len(episodes) < config.episodes:
        finished_before = len(episodes)
        for t in range(horizon):
            agent.normalizer.update(obs)
            normalized = agent.normalizer(torch.from_numpy(obs))
            with torch.no_grad():
                mean, std, value = agent.heads(normalized)
                action = mean + std * torch.randn(mean.shape, generator=generator)
                log_prob = gaussian_log_prob(action, mean, agent.log_std)

            if attacked:  # the adversary sees the same Gaussian the action was drawn from
                obs, reward, terminated, truncated, info = envs.step_with_distribution(action, mean, std)
            else:
                obs, reward, terminated, truncated, info = envs.step(action.numpy())
            env_steps += n_envs

            obs_buf[t] = normalized
            action_buf[t] = torch.from_numpy(info["executed_action"]) if store_executed else action
            log_prob_buf[t] = log_prob
            value_buf[t] = value.numpy()
            learn_reward = reward * ppo.reward_scale
            cut = np.flatnonzero(truncated & ~terminated)
            if cut.size:
                # A time limit is not a failure: bootstrap V(s_T) where the episode was cut.
                final_obs = np.stack([info["final_obs"][i] for i in cut])
                with torch.no_grad():
                    _, _, final_value = agent.heads(agent.normalizer(torch.from_numpy(final_obs)))
                learn_reward[cut] += ppo.gamma * final_value.numpy()
            reward_buf[t] = learn_reward
            done = terminated | truncated
            done_buf[t] = done

            running_return += reward
            running_length += 1
            if attacked:
                running_delta += info["attack_delta_norm"]
                running_iterations += info["attack_iterations"]
            for i in np.flatnonzero(done):
                if len(episodes) < config.episodes:
                    length = int(running_length[i])
                    episodes.append(Episode(
                        episode=len(episodes) + 1,
                        env_return=float(running_return[i]),
                        length=length,
                        attack_delta_norm=float(running_delta[i] / length) if attacked else None,
                        attack_iterations=float(running_iterations[i] / length) if attacked else None,
                    ))
                running_return[i] = running_length[i] = running_delta[i] = running_iterations[i] = 0
            if len(episodes) >= config.episodes:
                break

        if on_episodes is not None:
            on_episodes(episodes[finished_before:], env_steps)
        if len(episodes) >= config.episodes:
            break

        with torch.no_grad():
            _, _, last_value = agent.heads(agent.normalizer(torch.from_numpy(obs)))
        advantages, returns = compute_gae(reward_buf, value_buf, done_buf, last_value.numpy(),
                                          ppo.gamma, ppo.gae_lambda)
        batch = Batch(
            obs=obs_buf.reshape(horizon * n_envs, -1),
            actions=action_buf.reshape(horizon * n_envs, -1),
            log_probs=log_prob_buf.reshape(-1),
            advantages=torch.from_numpy(advantages.reshape(-1)),
            returns=torch.from_numpy(returns.reshape(-1)),
        )
        if ppo.anneal_learning_rate:
            optimizer.param_groups[0]["lr"] = ppo.learning_rate * (1.0 - len(episodes) / config.episodes)
        ppo_update(agent, optimizer, batch, ppo, generator)

    envs.close()
    return TrainResult(agent=agent, episodes=episodes, env_steps=env_steps,
                       seconds=time.perf_counter() - start)
