"""A learned bounded adversary's world: the frozen victim flies the lander, the adversary perturbs
its actions inside the paper's ball, and the adversary's reward is minus the victim's
(docs/method.md, section 13; the authors' group's 2021 adversary, Zhang et al.'s "optimal attack").

The adversary is a policy like any other: `VictimVectorEnv` is the vector environment it acts in.
Its observation is the victim's raw observation (8), the victim's sampled action clipped to the
action box (2) and the episode's elapsed fraction of the time limit (1). Its raw output u (2) is
mapped into the ball of radius B of the norm by `to_ball` (section 13's squashing map, or the radial clip
onto the closed ball of section 16), and the victim's action is executed
as every attack of the study executes it: clip(clip(a) + delta, -1, 1). The victim is stochastic,
exactly as in every evaluation (its action sampled from its Gaussian with a generator of its own).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector.utils import batch_space

from study.adversarial import NORM_ORDERS
from study.attack import fixed_push_attack
from study.config import ADVERSARY_BALL_MAPS

OBSERVATION_SIZE = 8 + 2 + 1
"""the victim's observation, its clipped sampled action, the elapsed fraction of the time limit"""


def adversary_observation(victim_obs: np.ndarray, victim_action: np.ndarray, elapsed: np.ndarray,
                          time_limit: int) -> np.ndarray:
    """What the adversary sees, (n, OBSERVATION_SIZE): the victim's raw observation (n, 8), its
    sampled action clipped to the action box (n, 2) and the elapsed fraction of the time limit (n,)
    (with it the time limit is part of the state, so the adversary's truncation is a true end)."""
    clipped = np.clip(victim_action, -1.0, 1.0)
    return np.concatenate([victim_obs, clipped, (elapsed / time_limit)[:, None]], axis=1).astype(np.float32)


BALL_MAPS = ADVERSARY_BALL_MAPS


def to_ball(raw: torch.Tensor, norm: str, budget: float, ball_map: str = "tanh") -> torch.Tensor:
    """The adversary's raw output (n, d) -> a perturbation in the ball of radius `budget`, in the norm's own
    length; every raw output is a legal perturbation.

    'tanh' (section 13's adversaries): budget * tanh(||u||) * u / ||u|| (0 where u is 0): smooth, onto the
    open ball; it never reaches the sphere (in float32 |delta| = 0.5 needs ||u|| above about 8.5).
    'clip' (docs/method.md, section 16): u where ||u|| <= budget, else budget * u / ||u||: the radial clip
    onto the closed ball, as the box clips the executed action anyway; every point of the sphere is the
    image of its own ray beyond it, and a raw output inside the ball is its own perturbation, bit for bit."""
    if norm not in ("l1", "l2"):
        raise ValueError(f"norm must be 'l1' or 'l2', got {norm!r}")
    if not budget >= 0:
        raise ValueError(f"budget must be non-negative, got {budget!r}")
    if ball_map not in BALL_MAPS:
        raise ValueError(f"ball_map must be one of {', '.join(BALL_MAPS)}, got {ball_map!r}")
    original = raw
    raw = torch.as_tensor(raw, dtype=torch.float64)
    length = torch.linalg.vector_norm(raw, ord=NORM_ORDERS[norm], dim=-1, keepdim=True)
    if ball_map == "clip":
        inside = torch.as_tensor(original, dtype=torch.float32)
        return torch.where(length > budget, (raw * (budget / length.clamp_min(1e-300))).to(torch.float32), inside)
    scale = torch.where(length > 0, budget * torch.tanh(length) / length.clamp_min(1e-300), torch.zeros_like(length))
    return (raw * scale).to(torch.float32)


def warm_start(adversary, push: torch.Tensor) -> None:
    """Start `adversary`'s Gaussian mean at the constant `push` (d,): its mean head's weights at zero and its
    bias at the push, so that before its first update the adversary acting with its mean is that push in every
    state, and what it learns is a state-dependent part on top (docs/method.md, section 16)."""
    with torch.no_grad():
        adversary.mean_head.weight.zero_()
        adversary.mean_head.bias.copy_(torch.as_tensor(push, dtype=adversary.mean_head.bias.dtype))


class VictimVectorEnv(gym.vector.VectorEnv):
    """The adversary's vector environment around `envs` (a LanderVector) and a frozen `victim`.

    reset/step follow gymnasium's same-step autoreset as `envs` does: the step that ends an
    episode returns the next episode's first observation (with the victim's first action of it).
    info: `executed_action` (n, 2), `attack_delta_norm` (n,) the perturbation's norm before the
    box's clip, `victim_reward` (n,) the lander's reward, whose negative the adversary gets."""

    def __init__(self, envs, victim, norm: str, budget: float, generator: torch.Generator, ball_map: str = "tanh"):
        self.envs, self.norm, self.budget, self.generator, self.ball_map = envs, norm, float(budget), generator, ball_map
        self.distribution = victim.frozen_distribution() if hasattr(victim, "frozen_distribution") else victim.distribution
        self.num_envs = envs.num_envs
        self.time_limit = envs.max_episode_steps
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (OBSERVATION_SIZE,), np.float32)
        self.single_action_space = envs.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = envs.metadata
        self.render_mode = None
        self._victim_obs = self._victim_action = None
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)

    def _observe(self, victim_obs: np.ndarray) -> np.ndarray:
        """Sample the victim's action at `victim_obs` and return the adversary's observation."""
        with torch.no_grad():
            mean, std = self.distribution(torch.as_tensor(victim_obs, dtype=torch.float32))
            action = mean + std * torch.randn(mean.shape, generator=self.generator)
        self._victim_obs, self._victim_action = victim_obs, action.numpy()
        return adversary_observation(victim_obs, self._victim_action, self._elapsed, self.time_limit)

    def reset(self, *, seed=None, options=None):
        victim_obs, info = self.envs.reset(seed=seed, options=options)
        self._elapsed[:] = 0
        return self._observe(victim_obs), info

    def step(self, raw_actions):
        delta = to_ball(torch.as_tensor(raw_actions), self.norm, self.budget, self.ball_map).numpy()
        executed = np.clip(np.clip(self._victim_action, -1.0, 1.0) + delta, -1.0, 1.0).astype(np.float32)
        victim_obs, reward, terminated, truncated, info = self.envs.step(executed)
        done = terminated | truncated
        elapsed = self._elapsed + 1
        self._elapsed = np.where(done, 0, elapsed)
        info = dict(info, executed_action=executed, victim_reward=reward,
                    attack_delta_norm=np.linalg.norm(delta, ord=NORM_ORDERS[self.norm], axis=1))
        if "final_obs" in info:  # the adversary's view of a last state: the victim's observation, no next action
            final = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final[i] = np.concatenate([info["final_obs"][i], (0.0, 0.0, elapsed[i] / self.time_limit)]).astype(np.float32)
            info["final_obs"] = final
        return self._observe(victim_obs), -reward, terminated, truncated, info

    def close(self, **kwargs):
        self.envs.close(**kwargs)


class LearnedAttack:
    """A trained adversary as an attack of the evaluation (study.adversarial.AdversarialVectorEnv):
    (victim's sampled action, mean, std) -> the action executed under the adversary's perturbation.

    It acts with its Gaussian's mean (the strongest reading of a trained policy, and no random draw
    of its own), sees what it saw in training (`adversary_observation`) and keeps each environment's
    elapsed steps, which the wrapper's `observe` hook resets with the environments. Its raw output goes into
    the ball by the map it was trained with: the `ball_map` that study.trained_agent.load_adversary sets on it
    from its config ('tanh' where it has none: section 13's adversaries)."""

    def __init__(self, adversary, norm: str, budget: float, time_limit: int):
        self.distribution = adversary.frozen_distribution()
        self.norm, self.budget, self.time_limit = norm, float(budget), time_limit
        self.ball_map = getattr(adversary, "ball_map", "tanh")
        self._obs = self._elapsed = None

    def observe(self, obs: np.ndarray, reset: bool) -> None:
        """The victim's observations after a reset (all environments) or a step."""
        self._obs = obs
        self._elapsed = np.zeros(len(obs), dtype=np.int64) if reset else self._elapsed + 1

    def __call__(self, action: torch.Tensor, mean: torch.Tensor, std: torch.Tensor):
        observation = adversary_observation(self._obs, action.numpy(), self._elapsed, self.time_limit)
        raw, _ = self.distribution(torch.from_numpy(observation))
        return fixed_push_attack(action, delta=to_ball(raw, self.norm, self.budget, self.ball_map))  # clip(clip(a) + delta), as every attack
