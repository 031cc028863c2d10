"""The rollout writer: a valid looping GIF with the expected frames and size, from a real episode."""

import io

import torch
from PIL import Image

from analysis.rollouts import TILE, gif_bytes, grid_frames, rollout_frames
from study.agent import ActorCritic


def test_rollout_gif_of_one_short_episode():
    torch.manual_seed(0)
    agent = ActorCritic(8, 2, (16,), 5.0, 0.0)
    frames, total = rollout_frames(agent, "mas-l1", max_steps=12, every=4)
    assert len(frames) == 1 + 3 and frames[0].shape == (400, 600, 3)  # steps 0, 4, 8, 12
    assert isinstance(total, float)
    short, _ = rollout_frames(agent, "nominal", max_steps=4, every=4)
    data = gif_bytes(grid_frames([(frames, "a"), (frames, "b"), (short, "c"), (frames, "d")]))
    image = Image.open(io.BytesIO(data))
    assert image.format == "GIF" and image.size == (2 * TILE[0], 2 * TILE[1])
    assert image.n_frames == 4 and image.info.get("loop") == 0
