"""Training: PPO on a vector of LunarLanderContinuous, under the MAS attack for robust agents.

Read top to bottom, this is the paper's Algorithm 1: sample a_t from the policy, let the
adversary turn it into a_t + P_B(delta) (robust agents only), step the environments with that,
store a_t and its log-probability, and update the policy with PPO every `rollout_steps`.
"""

from __future__ import annotations

import dataclasses
import random
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from study.adversarial import NORM_ORDERS
from study.agent import ActorCritic, gaussian_log_prob
from study.config import RunConfig
from study.diagnostics import EpisodeDiagnostics
from study.envs import make_vector_env
from study.fast_update import FastUpdate
from study.memory import release_freed_memory
from study.optim import FlatAdam
from study.ppo import Batch, compute_gae, ppo_update
from study.selection import SnapshotSelector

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
    diagnostics: dict = field(default_factory=dict)
    """per-episode means of study.diagnostics.STEP_FEATURES and the episode's outcome"""


@dataclass(frozen=True)
class TrainResult:
    agent: ActorCritic
    episodes: list[Episode]
    env_steps: int
    seconds: float
    updates: list[dict]
    """statistics of every PPO update (study.ppo.ppo_update), with its env_steps"""
    optimizer_state: dict[str, torch.Tensor]
    """Adam's state at the end (study.optim.FlatAdam.state_dict; its fingerprint is logged, study/fingerprint.py)"""
    selection: SnapshotSelector
    """the selection's scores and best snapshot (none kept unless config.select_every)"""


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
    from study.adversarial import AdversarialVectorEnv, make_attack  # noqa: PLC0415

    if config.adversary == "mas":
        attack = make_attack("mas", config.attack_norm, config.attack)
    elif config.adversary == "push":  # feasibility by training: the same push at every step, as pushNN-lp
        attack = make_attack("push", config.attack_norm, config.attack, push=config.push_direction)
    else:  # the training-side control: noise of the attack's full size, its own generator
        full = dataclasses.replace(config.attack, random_fraction="full")
        attack = make_attack("random", config.attack_norm, full,
                             torch.Generator().manual_seed(1_000_003 + config.seed))
    return AdversarialVectorEnv(envs, agent, attack, config.attack_norm)


def train(config: RunConfig, on_episodes: Callable[[list[Episode], int], None] | None = None,
          initial_state: dict[str, torch.Tensor] | None = None,
          updates: list[dict] | None = None,
          initial_optimizer: dict[str, torch.Tensor] | None = None) -> TrainResult:
    """Train until `config.episodes` episodes have finished.

    on_episodes(new_episodes, env_steps) is called after every rollout with the episodes that
    finished in it (logging and progress live there, not here). initial_state: a state dict
    (weights and observation normaliser) to start from instead of a fresh policy. updates: a list
    the statistics of each PPO update are appended to as they happen (a new one by default).
    initial_optimizer: Adam's state to go on from (FlatAdam.state_dict; a fresh Adam by default).
    """
    generator = seed_everything(config.seed, config.torch_threads)
    ppo, n_envs, horizon = config.ppo, config.env.num_envs, config.ppo.rollout_steps
    agent = ActorCritic.from_config(config)
    if initial_state is not None:
        agent.load_state_dict(initial_state)
    optimizer = FlatAdam(agent.parameters(), lr=ppo.learning_rate, eps=ppo.adam_epsilon)
    if initial_optimizer is not None:
        optimizer.load_state_dict(initial_optimizer)
    envs = build_envs(config, agent)
    # the update's minibatch loop: study/ppo.py (the reference) or study/fast_update.py's buffers
    fast_update = FastUpdate(agent, optimizer, ppo, horizon * n_envs) if ppo.update_path == "fast" else None
    attacked = config.attack_norm is not None
    store_executed = attacked and config.attack.buffer_action == "executed"
    normalize_every_step = ppo.normalizer_update == "step"
    bootstrap_time_limit = ppo.time_limit == "bootstrap"
    obs_size, action_size = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]

    obs_buf = torch.zeros((horizon, n_envs, obs_size))
    raw_obs_buf = np.zeros((horizon, n_envs, obs_size))
    action_buf = torch.zeros((horizon, n_envs, action_size))
    mean_buf = torch.zeros((horizon, n_envs, action_size))
    value_buf = np.zeros((horizon, n_envs), dtype=np.float32)
    # Separate value networks are not needed to act: their values are computed for the whole
    # rollout at once after it (one batched forward pass instead of one per step).
    values_after_rollout = agent.architecture == "separate"
    reward_buf = np.zeros((horizon, n_envs), dtype=np.float32)
    done_buf = np.zeros((horizon, n_envs), dtype=np.float32)

    episodes: list[Episode] = []
    updates = [] if updates is None else updates
    selector = SnapshotSelector(config)
    diagnostics = EpisodeDiagnostics(n_envs, NORM_ORDERS.get(config.attack_norm, 2.0))
    running_return = np.zeros(n_envs)
    running_length = np.zeros(n_envs, dtype=np.int64)
    running_delta = np.zeros(n_envs)
    running_iterations = np.zeros(n_envs)
    env_steps = 0
    start = time.perf_counter()
    obs, _ = envs.reset(seed=config.seed * n_envs)

    while len(episodes) < config.episodes:
        finished_before = len(episodes)
        with torch.no_grad():  # sigma is a parameter: the same for every step of the rollout
            std = agent.gaussian_log_std().exp()
        for t in range(horizon):
            if normalize_every_step:
                agent.normalizer.update(obs)
            else:
                raw_obs_buf[t] = obs
            normalized = agent.normalizer(torch.from_numpy(obs))
            with torch.no_grad():
                if values_after_rollout:
                    mean = agent.policy_mean(normalized)
                else:
                    mean, value = agent.mean_and_value(normalized)
                    value_buf[t] = value.numpy()
                action = mean + std * torch.randn(mean.shape, generator=generator)

            if attacked:  # the adversary sees the same Gaussian the action was drawn from
                obs, reward, terminated, truncated, info = envs.step_with_distribution(action, mean, std)
                executed = info["executed_action"]
            else:
                obs, reward, terminated, truncated, info = envs.step(action.numpy())
                executed = np.clip(action.numpy(), -1.0, 1.0)  # what the environment applies
            env_steps += n_envs

            obs_buf[t] = normalized
            action_buf[t] = torch.from_numpy(executed) if store_executed else action
            mean_buf[t] = mean
            learn_reward = reward * ppo.reward_scale
            cut = np.flatnonzero(truncated & ~terminated) if bootstrap_time_limit else ()
            if len(cut):
                # A time limit is not a failure: bootstrap V(s_T) where the episode was cut.
                final_obs = np.stack([info["final_obs"][i] for i in cut])
                with torch.no_grad():
                    final_value = agent.value(agent.normalizer(torch.from_numpy(final_obs)))
                learn_reward[cut] += ppo.gamma * final_value.numpy()
            reward_buf[t] = learn_reward
            done = terminated | truncated
            done_buf[t] = done

            running_return += reward
            running_length += 1
            diagnostics.step(action.numpy(), executed, mean.numpy())
            if attacked:
                running_delta += info["attack_delta_norm"]
                running_iterations += info["attack_iterations"]
            for i in np.flatnonzero(done):
                length = int(running_length[i])
                row = diagnostics.finish(i, length, bool(terminated[i]), float(reward[i]))
                if len(episodes) < config.episodes:
                    episodes.append(Episode(
                        episode=len(episodes) + 1,
                        env_return=float(running_return[i]),
                        length=length,
                        attack_delta_norm=float(running_delta[i] / length) if attacked else None,
                        attack_iterations=float(running_iterations[i] / length) if attacked else None,
                        diagnostics=row,
                    ))
                running_return[i] = running_length[i] = running_delta[i] = running_iterations[i] = 0
            if len(episodes) >= config.episodes:
                break

        if on_episodes is not None:
            on_episodes(episodes[finished_before:], env_steps)
        if len(episodes) >= config.episodes:
            break

        with torch.no_grad():
            last_value = agent.value(agent.normalizer(torch.from_numpy(obs)))
            if values_after_rollout:
                value_buf[:] = agent.value(obs_buf.reshape(horizon * n_envs, -1)).reshape(horizon, n_envs).numpy()
            # PPO's ratio needs the log-probability of the very action the buffer holds
            # (log_std is the same for every step of a rollout).
            log_prob_buf = gaussian_log_prob(action_buf, mean_buf, agent.gaussian_log_std())
        advantages, returns = compute_gae(reward_buf, value_buf, done_buf, last_value.numpy(),
                                          ppo.gamma, ppo.gae_lambda)
        batch = Batch(
            obs=obs_buf.reshape(horizon * n_envs, -1),
            actions=action_buf.reshape(horizon * n_envs, -1),
            log_probs=log_prob_buf.reshape(-1),
            advantages=torch.from_numpy(advantages.reshape(-1)),
            returns=torch.from_numpy(returns.reshape(-1)),
        )
        remaining = 1.0 - len(episodes) / config.episodes  # ChainerRL's linear decay, over episodes here
        if ppo.anneal_learning_rate:
            optimizer.lr = ppo.learning_rate * remaining
        clip_range = ppo.clip_coef * remaining if ppo.anneal_clip_range else ppo.clip_coef
        if ppo.normalizer_update == "rollout-before-epochs":
            # ChainerRL: the old log-probabilities and values came from the normaliser as it was;
            # it learns from the rollout now, and the epochs see the observations normalised anew.
            raw_obs = raw_obs_buf.reshape(horizon * n_envs, -1)
            agent.normalizer.update(raw_obs)
            batch = batch._replace(obs=agent.normalizer(torch.from_numpy(raw_obs.astype(np.float32))))
        stats = (fast_update or ppo_update)(agent, optimizer, batch, ppo, generator, clip_range)
        release_freed_memory()  # else glibc keeps what each update freed, and a long run grows to GBs
        if ppo.normalizer_update == "rollout":  # the normaliser learns from the rollout after the epochs
            agent.normalizer.update(raw_obs_buf.reshape(horizon * n_envs, -1))
        updates.append({"update": len(updates) + 1, "env_steps": env_steps, "learning_rate": optimizer.lr,
                        "clip_range": clip_range, **stats})
        if selector.due(len(updates)):  # plays episodes of its own: training's random streams are untouched
            selector.check(agent, len(updates))
        if config.max_updates and len(updates) >= config.max_updates:
            break

    envs.close()
    return TrainResult(agent=agent, episodes=episodes, env_steps=env_steps,
                       seconds=time.perf_counter() - start, updates=updates,
                       optimizer_state=optimizer.state_dict(), selection=selector)
