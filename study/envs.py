"""Vectorised LunarLanderContinuous, built the way the traps in docs/method.md require."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from study.config import LANDER_STEPS, EnvConfig
from study.lander import continuous_step, fast_step_applies


def make_vector_env(config: EnvConfig, num_envs: int | None = None) -> gym.vector.VectorEnv:
    """A synchronous vector of `num_envs` environments (default: config.num_envs): `LanderVector`."""
    return LanderVector(config.env_id, num_envs or config.num_envs, lander_step=config.lander_step)


def make_gymnasium_vector_env(config: EnvConfig, num_envs: int | None = None, **env_kwargs) -> gym.vector.VectorEnv:
    """gymnasium's own SyncVectorEnv with the same semantics (the reference LanderVector is tested against)."""
    return gym.make_vec(
        config.env_id,
        num_envs=num_envs or config.num_envs,
        vectorization_mode="sync",
        render_mode=None,
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
        **env_kwargs,
    )


class LanderVector(gym.vector.VectorEnv):
    """N environments stepped in one loop, exactly as gymnasium's SyncVectorEnv in same-step autoreset.

    `render_mode=None`: with any render mode LunarLander accumulates particles and slows down
    50-fold within an episode. Same-step autoreset: the step that ends an episode returns the
    next episode's first observation and keeps the true last one in `info["final_obs"]`, so every
    transition of the batch is a real one and nothing has to be masked. The time limit of the
    environment's spec (1000 steps) truncates.

    Why not gymnasium's SyncVectorEnv: its generic per-step machinery (action iteration, info
    merging, observation concatenation and copies, three wrappers per environment) costs about a
    fifth of the stepping time; here each environment is the bare Box2D environment, stepped by
    study/lander.py's Python-float copy of its step where that applies (1.7 times faster), and the
    loop does only what this study needs. Observations, rewards, terminations, truncations and
    final observations are identical to SyncVectorEnv's, seed for seed (tests/test_envs.py).
    """

    def __init__(self, env_id: str, num_envs: int, max_episode_steps: int | None = None, lander_step: str = "python"):
        if lander_step not in LANDER_STEPS:
            raise ValueError(f"lander_step must be one of {LANDER_STEPS}, got {lander_step!r}")
        spec = gym.spec(env_id)
        self.envs = [gym.make(env_id, render_mode=None, disable_env_checker=True).unwrapped for _ in range(num_envs)]
        self.max_episode_steps = max_episode_steps or spec.max_episode_steps
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.metadata = dict(self.envs[0].metadata, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        self.render_mode = None
        self.spec = spec
        self._elapsed = [0] * num_envs  # steps into each environment's episode
        self._obs = np.zeros((num_envs,) + self.single_observation_space.shape, dtype=np.float32)
        # the same step on Python floats where it applies (study/lander.py), else gymnasium's
        self._steps = [(lambda action, env=env: continuous_step(env, action))
                       if lander_step == "python" and fast_step_applies(env)
                       else (lambda action, env=env: env.step(action)[:3]) for env in self.envs]

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """seed: an int (environment i gets seed + i, as SyncVectorEnv), a list of seeds, or None."""
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
        for i, env in enumerate(self.envs):
            self._obs[i], _ = env.reset(seed=seeds[i], options=options)
        self._elapsed = [0] * self.num_envs
        return self._obs.copy(), {}

    def step(self, actions, skip: np.ndarray | None = None):
        """skip: (num_envs,) bool, environments left as they are this step (observation kept, reward
        0, not done): evaluation stops stepping the environments whose episode it already has."""
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        stepped = range(self.num_envs) if skip is None else np.flatnonzero(~skip).tolist()
        # Python ints and bools inside the loop: it runs 16 times per step, numpy scalars cost more
        elapsed, limit, envs, steps, observations = self._elapsed, self.max_episode_steps, self.envs, self._steps, self._obs
        final_obs = None
        for i in stepped:
            env = envs[i]
            obs, rewards[i], terminal = steps[i](actions[i])
            elapsed[i] += 1
            cut = elapsed[i] >= limit
            if terminal or cut:
                terminated[i], truncated[i] = terminal, cut
                if final_obs is None:
                    final_obs = np.full(self.num_envs, None, dtype=object)
                final_obs[i] = obs
                obs, _ = env.reset()
                elapsed[i] = 0
            observations[i] = obs
        infos = {} if final_obs is None else {"final_obs": final_obs}
        return self._obs.copy(), rewards, terminated, truncated, infos

    def close_extras(self, **kwargs) -> None:
        for env in self.envs:
            env.close()
