"""Rollouts to look at: per norm, a 2 x 2 animation like the histograms (nominal and robust agent,
nominal and attacked environment), every panel from the same environment seed.

`python -m analysis rollouts --profile P` loads the profile's nominal and robust agents of its
first seed from the store and writes `<figures>/<P>/rollouts-l1.gif` and `rollouts-l2.gif`.
Frames come from the environment's `rgb_array` rendering (a render mode slows LunarLander down
as particles accumulate; fine for four episodes, never used in training).
"""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import torch
from PIL import Image, ImageDraw

from study.adversarial import make_attack
from study.adversary import LearnedAttack
from study.config import AttackConfig, Environment, EnvConfig, EvalConfig

TILE = (240, 160)
"""width, height of one panel in pixels"""
EVERY = 4
"""keep one frame in EVERY environment steps"""
MAX_STEPS = 600
"""steps rendered per episode (the animation holds the last frame of a shorter episode)"""
FRAME_MS = 80


def rollout_frames(agent, environment: str, *, env_id: str = EnvConfig.env_id, env_seed: int = EvalConfig.env_seed,
                   policy_seed: int = 0, max_steps: int = MAX_STEPS, every: int = EVERY,
                   attack: AttackConfig = AttackConfig(), learned=None) -> tuple[list[np.ndarray], float]:
    """One episode of `agent` in `environment` ('nominal', 'mas-l1', ... or 'learnedK-lp' with the trained
    adversary `learned`): (frames, return).

    Actions are sampled as in the evaluation; the attacks are the evaluation's, at attack.budget. Frames
    are the environment's rgb_array images at steps 0, every, 2 every, ... and the last step.
    """
    env = gym.make(env_id, render_mode="rgb_array")
    generator = torch.Generator().manual_seed(policy_seed)
    parsed = Environment.parse(environment)
    norm = parsed.norm
    if parsed.attack == "nominal":
        adversary = None
    elif parsed.attack == "learned":
        adversary = LearnedAttack(learned, norm, attack.budget, env.spec.max_episode_steps)
    else:
        adversary = make_attack("mas", norm, attack)
    obs, _ = env.reset(seed=env_seed)
    if hasattr(adversary, "observe"):
        adversary.observe(obs[None], reset=True)
    frames, total = [env.render()], 0.0
    for step in range(1, max_steps + 1):
        mean, std = agent.distribution(torch.as_tensor(obs[None], dtype=torch.float32))
        action = mean + std * torch.randn(mean.shape, generator=generator)
        executed = action if adversary is None else adversary(action, mean, std).action
        obs, reward, terminated, truncated, _ = env.step(executed[0].numpy())
        if hasattr(adversary, "observe"):
            adversary.observe(obs[None], reset=False)
        total += float(reward)
        done = terminated or truncated
        if step % every == 0 or done:
            frames.append(env.render())
        if done:
            break
    env.close()
    return frames, total


def _tile(frame: np.ndarray, label: str) -> Image.Image:
    image = Image.fromarray(frame).resize(TILE, Image.Resampling.BILINEAR)
    ImageDraw.Draw(image).text((4, 3), label, fill=(255, 255, 255))
    return image


def grid_frames(panels: list[tuple[list[np.ndarray], str]], columns: int = 2) -> list[Image.Image]:
    """Panels (frames, label), laid out `columns` wide; shorter episodes hold their last frame."""
    length = max(len(frames) for frames, _ in panels)
    rows = -(-len(panels) // columns)
    out = []
    for t in range(length):
        canvas = Image.new("RGB", (TILE[0] * columns, TILE[1] * rows))
        for k, (frames, label) in enumerate(panels):
            canvas.paste(_tile(frames[min(t, len(frames) - 1)], label), ((k % columns) * TILE[0], (k // columns) * TILE[1]))
        out.append(canvas)
    return out


def gif_bytes(frames: list[Image.Image], frame_ms: int = FRAME_MS) -> bytes:
    """An looping animated GIF of the frames (an adaptive palette each), without timestamps."""
    buffer = io.BytesIO()
    paletted = [frame.convert("P", palette=Image.Palette.ADAPTIVE, colors=64) for frame in frames]
    paletted[0].save(buffer, format="GIF", save_all=True, append_images=paletted[1:], duration=frame_ms,
                     loop=0, optimize=True)
    return buffer.getvalue()


def rollout_gif(nominal_agent, robust_agent, norm: str, *, env_seed: int = EvalConfig.env_seed, env_id: str = EnvConfig.env_id,
                max_steps: int = MAX_STEPS, adversaries: tuple | None = None, budget: float = AttackConfig.budget) -> bytes:
    """The 2 x 2 animation of one norm: rows nominal / robust agent, columns nominal / attacked env: MAS,
    or with `adversaries` (each agent's own trained adversary, in the same order) the learned one, at `budget`."""
    panels = []
    attacked = Environment("mas" if adversaries is None else "learned", norm).name
    for (name, agent), learned in zip((("nominal", nominal_agent), (f"robust-{norm}", robust_agent)), adversaries or (None, None)):
        for environment in ("nominal", attacked):
            frames, total = rollout_frames(agent, environment, env_id=env_id, env_seed=env_seed, max_steps=max_steps,
                                           attack=AttackConfig(budget=budget), learned=learned)
            label = environment if environment == "nominal" or adversaries is None else f"its adversary ({norm}, B {budget:g})"
            panels.append((frames, f"{name} agent, {label}: {total / 100:.2f}"))
    return gif_bytes(grid_frames(panels))
