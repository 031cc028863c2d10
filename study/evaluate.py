"""Evaluation of a trained policy in the nominal, MAS-attacked or randomly perturbed environment.

Paired design: episode i of every (agent, seed, environment) starts from environment seed
`env_seed + i`, and action sampling uses the same generator seed, so differences between agents
are not differences in the luck of the draw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from study.adversarial import AdversarialVectorEnv, make_attack
from study.agent import ActorCritic
from study.config import EvalConfig, EnvConfig
from study.envs import make_vector_env


@dataclass(frozen=True)
class EvalEpisode:
    episode: int
    """1-based episode number"""
    env_seed: int
    env_return: float
    length: int
    attack_delta_norm: float | None
    attack_iterations: float | None


def environment_attack(environment: str) -> tuple[str, str] | None:
    """'mas-l1' -> ('mas', 'l1'); 'nominal' -> None."""
    if environment == "nominal":
        return None
    method, norm = environment.split("-")
    return method, norm


def evaluate(agent: ActorCritic, config: EvalConfig, env: EnvConfig = EnvConfig()) -> list[EvalEpisode]:
    """Run `config.episodes` episodes, in waves of `config.num_envs` environments reset with their seeds.

    Within a wave every environment plays exactly one episode (the steps of an environment that
    has already finished are discarded), so episode i always starts from seed env_seed + i.
    """
    torch.set_num_threads(1)
    generator = torch.Generator().manual_seed(config.policy_seed)
    attack_generator = torch.Generator().manual_seed(config.policy_seed + 1)
    n_envs = min(config.num_envs, config.episodes)
    envs = make_vector_env(env, n_envs)
    attack_spec = environment_attack(config.environment)
    if attack_spec is not None:
        method, norm = attack_spec
        envs = AdversarialVectorEnv(envs, agent, make_attack(method, norm, config.attack, attack_generator), norm)

    episodes: list[EvalEpisode] = []
    for first in range(0, config.episodes, n_envs):
        seeds = [config.env_seed + first + i for i in range(n_envs)]
        wanted = min(n_envs, config.episodes - first)
        obs, _ = envs.reset(seed=seeds)
        returns, lengths = np.zeros(n_envs), np.zeros(n_envs, dtype=np.int64)
        deltas, iterations = np.zeros(n_envs), np.zeros(n_envs)
        running = np.ones(n_envs, dtype=bool)
        running[wanted:] = False
        while running.any():
            action = agent.act(obs, deterministic=config.deterministic, generator=generator)
            obs, reward, terminated, truncated, info = envs.step(action)
            returns += reward * running
            lengths += running
            if attack_spec is not None:
                deltas += info["attack_delta_norm"] * running
                iterations += info["attack_iterations"] * running
            running &= ~(terminated | truncated)
        for i in range(wanted):
            episodes.append(EvalEpisode(
                episode=first + i + 1, env_seed=seeds[i], env_return=float(returns[i]), length=int(lengths[i]),
                attack_delta_norm=float(deltas[i] / lengths[i]) if attack_spec else None,
                attack_iterations=float(iterations[i] / lengths[i]) if attack_spec else None,
            ))
    envs.close()
    return episodes
