"""Evaluation of a trained policy in the nominal, MAS-attacked or randomly perturbed environment.

Paired design: episode i of every (agent, seed, environment) starts from environment seed
`env_seed + i`, and action sampling uses the same generator seed, so differences between agents
are not differences in the luck of the draw.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch

from study.adversarial import NORM_ORDERS, AdversarialVectorEnv, make_attack
from study.adversary import LearnedAttack
from study.agent import ActorCritic
from study.config import Environment, EvalConfig, EnvConfig
from study.diagnostics import EpisodeDiagnostics
from study.envs import make_vector_env
from study.las import BatchedLookAhead, las_config


@dataclass(frozen=True)
class EvalEpisode:
    episode: int
    """1-based episode number"""
    env_seed: int
    env_return: float
    length: int
    attack_delta_norm: float | None
    attack_iterations: float | None
    diagnostics: dict = field(default_factory=dict)
    """per-episode means of study.diagnostics.STEP_FEATURES and the episode's outcome"""


def evaluate(agent: ActorCritic, config: EvalConfig, env: EnvConfig = EnvConfig(),
             adversary: ActorCritic | None = None) -> list[EvalEpisode]:
    """Run `config.episodes` episodes, in waves of `config.num_envs` environments reset with their seeds.

    adversary: the trained adversary of a `learnedK-lp` environment (study.trained_agent.load_adversary).
    A `las-...` environment plans with its own generator per episode (study.las.planner_generator).

    Within a wave every environment plays exactly one episode, so episode i always starts from
    seed env_seed + i. An environment whose episode is over is no longer stepped, but the policy
    and the attack still see the whole batch: its rows keep every random draw and every batched
    operation where they were, so the episodes are those of stepping all (tests/test_rollouts.py).
    """
    torch.set_num_threads(1)
    generator = torch.Generator().manual_seed(config.policy_seed)
    attack_generator = torch.Generator().manual_seed(config.policy_seed + 1)
    n_envs = min(config.num_envs, config.episodes)
    envs = make_vector_env(env, n_envs)
    environment = Environment.parse(config.environment)
    attacked = environment.attack != "nominal"
    norm_order = 2.0
    if attacked:
        norm = environment.norm
        if environment.attack == "learned":
            if adversary is None:
                raise ValueError(f"environment {config.environment}: pass the adversary trained against this agent")
            attack = LearnedAttack(adversary, norm, config.attack.budget, envs.max_episode_steps)
        elif environment.attack == "las":
            las = las_config(environment, config.attack, config.las_virtual_start)
            attack = BatchedLookAhead(_distribution(agent), las, envs, config.policy_seed, config.las_rollout)
        elif environment.attack == "random-full":  # the size-matched control: the whole budget, every step
            attack = make_attack("random", norm, dataclasses.replace(config.attack, random_fraction="full"), attack_generator)
        else:
            attack = make_attack(environment.attack, norm, config.attack, attack_generator, push=environment.index)
        envs = AdversarialVectorEnv(envs, agent, attack, norm)
        norm_order = NORM_ORDERS[norm]
    diagnostics = EpisodeDiagnostics(n_envs, norm_order)
    distribution = _distribution(agent)

    episodes: list[EvalEpisode] = []
    for first in range(0, config.episodes, n_envs):
        seeds = [config.env_seed + first + i for i in range(n_envs)]
        wanted = min(n_envs, config.episodes - first)
        obs, _ = envs.reset(seed=seeds)
        returns, lengths = np.zeros(n_envs), np.zeros(n_envs, dtype=np.int64)
        deltas, iterations = np.zeros(n_envs), np.zeros(n_envs)
        running = np.ones(n_envs, dtype=bool)
        running[wanted:] = False
        ends: dict[int, dict] = {}
        while running.any():
            mean, std = distribution(torch.as_tensor(obs, dtype=torch.float32))
            action = mean if config.deterministic else mean + std * torch.randn(mean.shape, generator=generator)
            if attacked:  # the adversary sees the Gaussian the action was drawn from
                obs, reward, terminated, truncated, info = envs.step_with_distribution(action, mean, std, skip=~running)
                executed = info["executed_action"]
            else:
                obs, reward, terminated, truncated, info = envs.step(action.numpy(), skip=~running)
                executed = np.clip(action.numpy(), -1.0, 1.0)
            returns += reward * running
            lengths += running
            diagnostics.step(action.numpy(), executed, mean.numpy(), running)
            if attacked:
                deltas += info["attack_delta_norm"] * running
                iterations += info["attack_iterations"] * running
            for i in np.flatnonzero(running & (terminated | truncated)):
                ends[i] = diagnostics.finish(i, int(lengths[i]), bool(terminated[i]), float(reward[i]))
            running &= ~(terminated | truncated)
        diagnostics.sums[:] = 0.0
        for i in range(wanted):
            episodes.append(EvalEpisode(
                episode=first + i + 1, env_seed=seeds[i], env_return=float(returns[i]), length=int(lengths[i]),
                attack_delta_norm=float(deltas[i] / lengths[i]) if attacked else None,
                attack_iterations=float(iterations[i] / lengths[i]) if attacked else None,
                diagnostics=ends[i],
            ))
    envs.close()
    return episodes


def _distribution(agent):
    """raw observations (n, obs) -> the policy's Gaussian: mean (n, act), std"""
    return agent.frozen_distribution() if isinstance(agent, ActorCritic) else agent.distribution
