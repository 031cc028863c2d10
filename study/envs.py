"""Vectorised LunarLanderContinuous, built the way the traps in DESIGN.md section 3 require."""

from __future__ import annotations

import gymnasium as gym

from study.config import EnvConfig


def make_vector_env(config: EnvConfig, num_envs: int | None = None) -> gym.vector.VectorEnv:
    """A synchronous vector of `num_envs` environments (default: config.num_envs).

    `render_mode=None`: with any render mode LunarLander accumulates particles and slows down
    50-fold within an episode. Same-step autoreset: the step that ends an episode returns the
    next episode's first observation and keeps the true last one in `info["final_obs"]`, so every
    transition of the batch is a real one and nothing has to be masked.
    """
    return gym.make_vec(
        config.env_id,
        num_envs=num_envs or config.num_envs,
        vectorization_mode="sync",
        render_mode=None,
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
    )
