"""Throughput in environment steps per second, measured in one process on this machine.

Raw stepping with random actions is the ceiling; training (rollout, attack, PPO update, logging
excluded) is reported against it. Results merge into `<results>/bench.json`.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from study.config import RunConfig
from study.envs import make_vector_env
from study.tracking import write_json_atomic


class _Enough(Exception):
    pass


def raw_env_steps_per_s(config: RunConfig, steps: int) -> float:
    envs = make_vector_env(config.env)
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    n = config.env.num_envs
    actions = rng.uniform(-1.0, 1.0, size=(steps // n + 1, n, 2)).astype(np.float32)
    start = time.perf_counter()
    for action in actions:
        envs.step(action)
    seconds = time.perf_counter() - start
    envs.close()
    return len(actions) * n / seconds


def training_steps_per_s(config: RunConfig, steps: int) -> float:
    """Steps per second of `train` over its first `steps` environment steps, updates included."""
    from study.train import train

    marks: list[tuple[int, float]] = []

    def on_episodes(_, env_steps):
        marks.append((env_steps, time.perf_counter()))
        if env_steps >= steps:
            raise _Enough

    try:
        train(config, on_episodes)
    except _Enough:
        pass
    (first_steps, first_time), (last_steps, last_time) = marks[0], marks[-1]
    return (last_steps - first_steps) / (last_time - first_time)


def run_bench(steps: int, results_dir: Path) -> dict:
    torch.set_num_threads(1)
    nominal = RunConfig(agent="nominal", episodes=10**9)
    robust = RunConfig(agent="robust-l2", episodes=10**9)
    raw = raw_env_steps_per_s(nominal, steps)
    train_nominal = training_steps_per_s(nominal, steps)
    train_robust = training_steps_per_s(robust, steps)
    numbers = {
        "raw_env_steps_per_s": round(raw),
        "train_nominal_steps_per_s": round(train_nominal),
        "train_nominal_vs_raw_env": round(train_nominal / raw, 3),
        "train_robust_l2_steps_per_s": round(train_robust),
        "train_robust_vs_nominal": round(train_nominal / train_robust, 3),
    }
    path = Path(results_dir) / "bench.json"
    previous = json.loads(path.read_text()) if path.exists() else {}
    write_json_atomic(path, {**previous, **numbers, "num_envs": nominal.env.num_envs, "steps": steps,
                             "machine": platform.machine(), "torch_threads": 1})
    print(f"raw env stepping        {raw:10,.0f} steps/s  ({nominal.env.num_envs} envs, random actions)")
    print(f"nominal training        {train_nominal:10,.0f} steps/s  = {train_nominal / raw:.0%} of raw")
    print(f"robust-l2 training      {train_robust:10,.0f} steps/s  (cost {train_nominal / train_robust:.2f}x nominal per step)")
    print(f"written to {path}")
    return numbers
