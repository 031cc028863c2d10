"""Training a learned bounded adversary: PPO whose environment is the frozen victim flying the lander.

Read top to bottom, this is the attack of the paper's threat model at its strongest that the study
tries: at every step the victim samples its action a_t (stochastic, as in every evaluation), the
adversary sees (s_t, clip(a_t), t / T) and outputs u_t, the lander executes
clip(clip(a_t) + to_ball(u_t), -1, 1) (to_ball: config.ball_map), and the adversary is paid minus the victim's reward
(study/adversary.py, VictimVectorEnv). Its PPO is the study's (study/ppo.py, study/fast_update.py) on
recipe `ours` (study.config.ADVERSARY_RECIPE); the learning rate decays linearly over its
environment steps. With config.warm_start 'worst-push' its mean starts at the victim's worst push
(docs/method.md, section 16). Its episodes end where the victim's do; the time limit is a true end for it,
since the elapsed fraction is in its observation, so nothing is bootstrapped there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from study.adversary import OBSERVATION_SIZE, VictimVectorEnv, warm_start
from study.agent import ActorCritic, gaussian_log_prob
from study.config import AdversaryConfig
from study.envs import make_vector_env
from study.fast_update import FastUpdate
from study.memory import release_freed_memory
from study.optim import FlatAdam
from study.ppo import Batch, compute_gae, ppo_update
from study.train import seed_everything

VICTIM_SEED_OFFSET = 1_000_003
"""the victim's action sampling is seeded config.seed + this: its own stream, apart from the adversary's"""


@dataclass(frozen=True)
class AdversaryEpisode:
    """One finished episode of the victim under the adversary in training."""

    episode: int
    """1-based, in order of completion"""
    victim_return: float
    """the victim's undiscounted raw return (the adversary's is its negative)"""
    length: int
    attack_delta_norm: float
    """mean norm of the perturbation over the episode's steps, in the ball's norm"""


@dataclass(frozen=True)
class AdversaryResult:
    adversary: ActorCritic
    episodes: list[AdversaryEpisode]
    env_steps: int
    seconds: float
    updates: list[dict]
    """statistics of every PPO update (study.ppo.ppo_update), with its env_steps"""


def train_adversary(config: AdversaryConfig, victim,
                    on_episodes: Callable[[list[AdversaryEpisode], int], None] | None = None,
                    initial_push: torch.Tensor | None = None) -> AdversaryResult:
    """Train an adversary against `victim` (an ActorCritic, or anything with `distribution(obs)`)
    for config.env_steps environment steps. on_episodes(new_episodes, env_steps) is called after every
    rollout with the episodes that finished in it. initial_push (d,): where config.warm_start is
    'worst-push', the push its Gaussian mean starts at (study.adversary.warm_start)."""
    if config.ppo.normalizer_update != "step":
        raise ValueError("the adversary's observation normaliser learns every step (ppo.normalizer_update 'step')")
    if (config.warm_start == "worst-push") != (initial_push is not None):
        raise ValueError("pass initial_push exactly when config.warm_start is 'worst-push'")
    generator = seed_everything(config.seed, config.torch_threads)
    ppo, n_envs, horizon = config.ppo, config.env.num_envs, config.ppo.rollout_steps
    adversary = ActorCritic.from_config(config, obs_size=OBSERVATION_SIZE)
    if initial_push is not None:
        warm_start(adversary, initial_push)
    adversary.ball_map = config.ball_map
    optimizer = FlatAdam(adversary.parameters(), lr=ppo.learning_rate, eps=ppo.adam_epsilon)
    envs = VictimVectorEnv(make_vector_env(config.env), victim, config.norm, config.budget,
                           torch.Generator().manual_seed(config.seed + VICTIM_SEED_OFFSET), config.ball_map)
    fast_update = FastUpdate(adversary, optimizer, ppo, horizon * n_envs, OBSERVATION_SIZE) if ppo.update_path == "fast" else None

    obs_buf = torch.zeros((horizon, n_envs, OBSERVATION_SIZE))
    action_buf = torch.zeros((horizon, n_envs, 2))
    mean_buf = torch.zeros((horizon, n_envs, 2))
    value_buf = np.zeros((horizon, n_envs), dtype=np.float32)
    reward_buf = np.zeros((horizon, n_envs), dtype=np.float32)
    done_buf = np.zeros((horizon, n_envs), dtype=np.float32)

    episodes: list[AdversaryEpisode] = []
    updates: list[dict] = []
    running_return, running_delta = np.zeros(n_envs), np.zeros(n_envs)
    running_length = np.zeros(n_envs, dtype=np.int64)
    env_steps = 0
    start = time.perf_counter()
    obs, _ = envs.reset(seed=config.seed * n_envs)

    while env_steps < config.env_steps:
        finished_before = len(episodes)
        with torch.no_grad():
            std = adversary.gaussian_log_std().exp()
        for t in range(horizon):
            adversary.normalizer.update(obs)
            normalized = adversary.normalizer(torch.from_numpy(obs))
            with torch.no_grad():
                mean, value = adversary.mean_and_value(normalized)
                raw = mean + std * torch.randn(mean.shape, generator=generator)
            obs, reward, terminated, truncated, info = envs.step(raw.numpy())
            env_steps += n_envs

            obs_buf[t], action_buf[t], mean_buf[t] = normalized, raw, mean
            value_buf[t] = value.numpy()
            reward_buf[t] = reward * ppo.reward_scale  # reward = minus the victim's
            done = terminated | truncated
            done_buf[t] = done

            running_return += info["victim_reward"]
            running_delta += info["attack_delta_norm"]
            running_length += 1
            for i in np.flatnonzero(done):
                episodes.append(AdversaryEpisode(len(episodes) + 1, float(running_return[i]), int(running_length[i]),
                                                 float(running_delta[i] / running_length[i])))
                running_return[i] = running_delta[i] = running_length[i] = 0

        if on_episodes is not None:
            on_episodes(episodes[finished_before:], env_steps)
        if env_steps >= config.env_steps:
            break

        with torch.no_grad():
            last_value = adversary.value(adversary.normalizer(torch.from_numpy(obs)))
            log_prob_buf = gaussian_log_prob(action_buf, mean_buf, adversary.gaussian_log_std())
        advantages, returns = compute_gae(reward_buf, value_buf, done_buf, last_value.numpy(), ppo.gamma, ppo.gae_lambda)
        batch = Batch(obs=obs_buf.reshape(horizon * n_envs, -1), actions=action_buf.reshape(horizon * n_envs, -1),
                      log_probs=log_prob_buf.reshape(-1), advantages=torch.from_numpy(advantages.reshape(-1)),
                      returns=torch.from_numpy(returns.reshape(-1)))
        remaining = max(0.0, 1.0 - env_steps / config.env_steps)
        if ppo.anneal_learning_rate:
            optimizer.lr = ppo.learning_rate * remaining
        clip_range = ppo.clip_coef * remaining if ppo.anneal_clip_range else ppo.clip_coef
        stats = (fast_update or ppo_update)(adversary, optimizer, batch, ppo, generator, clip_range)
        release_freed_memory()
        updates.append({"update": len(updates) + 1, "env_steps": env_steps, "learning_rate": optimizer.lr,
                        "clip_range": clip_range, **stats})

    envs.close()
    return AdversaryResult(adversary=adversary, episodes=episodes, env_steps=env_steps,
                           seconds=time.perf_counter() - start, updates=updates)
