"""The adversarial environment: a vector wrapper that perturbs every action before the step.

It attacks any agent whose Gaussian is available: `policy.distribution(obs)` must return the
mean (n, act) and std (act,) or (n, act) of the action distribution at raw observations.
"""

from __future__ import annotations

from functools import partial
from typing import Callable, Protocol

import gymnasium as gym
import numpy as np
import torch

from study.attack import AttackResult, fixed_push_attack, push_direction, random_attack
from study.fast_attack import mas_attack
from study.config import PUSH_DIRECTIONS, AttackConfig

NORM_ORDERS = {"l1": 1.0, "l2": 2.0, "linf": float("inf")}

Attack = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], AttackResult]
"""(sampled action, mean, std) -> AttackResult."""


class GaussianPolicy(Protocol):
    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


def make_attack(method: str, norm: str, config: AttackConfig, generator: torch.Generator | None = None,
                push: int = 0) -> Attack:
    """The MAS attack ('mas'), its random control of the same budget ('random') or a fixed push
    ('push': direction `push` of the PUSH_DIRECTIONS grid on the norm's unit sphere) as a callable."""
    if method == "push":
        return partial(_push, delta=push_delta(norm, push, config.budget))
    if method == "mas":
        return partial(_mas, norm=norm, config=config)
    if method == "random":
        if generator is None:
            raise ValueError("generator: the random attack needs a torch.Generator")
        return partial(_random, norm=norm, budget=config.budget, fraction=config.random_fraction,
                       generator=generator)
    raise ValueError(f"method must be 'mas', 'random' or 'push', got {method!r}")


def push_delta(norm: str, index: int, budget: float) -> torch.Tensor:
    """Fixed push `index` of the norm's grid at radius `budget` (2,), float32: the displacement of `pushNN-lp`."""
    return budget * push_direction(norm, index, PUSH_DIRECTIONS)


def _mas(action, mean, std, *, norm: str, config: AttackConfig) -> AttackResult:
    return mas_attack(action, mean, std, norm=norm, budget=config.budget, step_size=config.step_size,
                      tolerance=config.tolerance, max_iterations=config.max_iterations)


def _push(action, mean, std, *, delta: torch.Tensor) -> AttackResult:
    return fixed_push_attack(action, delta=delta)


def _random(action, mean, std, *, norm: str, budget: float, fraction: str,
            generator: torch.Generator) -> AttackResult:
    return random_attack(action, norm=norm, budget=budget, fraction=fraction, generator=generator)


class AdversarialVectorEnv(gym.vector.VectorWrapper):
    """Executes attack(a, mu(s), sigma) instead of a.

    `info` gains, per environment, the executed action, the norm of the projected displacement
    (in the attack's own norm) and the number of gradient steps the attack took.
    """

    def __init__(self, env: gym.vector.VectorEnv, policy: GaussianPolicy, attack: Attack, norm: str):
        super().__init__(env)
        self.policy = policy
        self.attack = attack
        self.norm_order = NORM_ORDERS[norm]
        self._obs: np.ndarray | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        if hasattr(self.attack, "start_episodes"):  # an attack that replays each episode (study.las.BatchedLookAhead)
            self.attack.start_episodes(kwargs.get("seed"))
        if hasattr(self.attack, "observe"):  # an attack that sees the state (study.adversary.LearnedAttack)
            self.attack.observe(obs, reset=True)
        return obs, info

    def step(self, actions):
        mean, std = self.policy.distribution(torch.as_tensor(self._obs, dtype=torch.float32))
        return self.step_with_distribution(actions, mean, std)

    def step_with_distribution(self, actions, mean: torch.Tensor, std: torch.Tensor, **step_kwargs):
        """`step`, for a caller that already holds the policy's Gaussian at the current observations
        (the training loop): saves recomputing it on every step. step_kwargs go to the inner step
        (LanderVector's `skip`)."""
        action = torch.as_tensor(actions, dtype=torch.float32)
        if getattr(self.attack, "wants_skip", False):  # it plans nothing for the environments left as they are
            result = self.attack(action, mean, std, skip=step_kwargs.get("skip"))
        else:
            result = self.attack(action, mean, std)
        executed = result.action.numpy()
        obs, reward, terminated, truncated, info = self.env.step(executed, **step_kwargs)
        self._obs = obs
        if hasattr(self.attack, "observe"):
            self.attack.observe(obs, reset=False)
        info["executed_action"] = executed
        info["attack_delta_norm"] = torch.linalg.vector_norm(result.delta, ord=self.norm_order, dim=-1).numpy()
        info["attack_iterations"] = result.iterations.numpy()
        return obs, reward, terminated, truncated, info
