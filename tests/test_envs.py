"""LanderVector against gymnasium's SyncVectorEnv: identical transitions, seed for seed, across resets and time limits."""

import numpy as np

from study.config import EnvConfig
from study.envs import LanderVector, make_gymnasium_vector_env


def test_lander_vector_equals_gymnasium_sync_vector_env():
    config = EnvConfig()
    # a short time limit (the same on both sides) so that truncations happen as well as landings and crashes
    ours = LanderVector(config.env_id, 6, max_episode_steps=150)
    reference = make_gymnasium_vector_env(config, 6, max_episode_steps=150)
    rng = np.random.default_rng(0)
    for seed in (7, [100, 101, 5, 9, 2, 3]):
        obs_a, _ = ours.reset(seed=seed)
        obs_b, _ = reference.reset(seed=seed)
        np.testing.assert_array_equal(obs_a, obs_b)
        ends = truncations = 0
        for t in range(1500):
            # mostly hover (long episodes reach the 1000-step limit), sometimes random (crashes)
            action = rng.uniform(-1, 1, size=(6, 2)).astype(np.float32)
            if t % 400 < 300:
                action[:, 0] = 0.05 + 0.02 * rng.standard_normal(6)
            a, b = ours.step(action), reference.step(action)
            for x, y in zip(a[:4], b[:4]):
                np.testing.assert_array_equal(x, y)
            assert a[1].dtype == b[1].dtype and a[0].dtype == b[0].dtype
            done = a[2] | a[3]
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(a[4]["final_obs"][i], b[4]["final_obs"][i])
            ends += int(done.sum())
            truncations += int(a[3].sum())
        assert ends > 10 and truncations > 0  # both kinds of episode end were exercised
    ours.close()
    reference.close()


def test_the_python_float_step_is_gymnasiums_step_bit_for_bit():
    """study/lander.py against LunarLander.step itself: twin environments, the same actions (edge
    values included: 0, -0, the side engine's 0.5 threshold, the bounds, far outside them), every
    observation, reward, termination and random draw equal, over crashes, flights off the screen
    and landings that come to rest."""
    import gymnasium as gym
    from gymnasium.envs.box2d.lunar_lander import heuristic

    from study.lander import continuous_step, fast_step_applies

    ours, reference = (gym.make("LunarLanderContinuous-v3", render_mode=None).unwrapped for _ in range(2))
    assert fast_step_applies(ours)
    rng = np.random.default_rng(1)
    edges = np.array([0.0, -0.0, 0.5, -0.5, np.nextafter(0.5, 1), -np.nextafter(0.5, 1), 1.0, -1.0, 1.5, -3.0, 1e9],
                     dtype=np.float32)
    rewards = {"crash or off screen": 0, "at rest": 0}
    for episode in range(60):
        seed = 1000 + episode
        expected_obs = reference.reset(seed=seed)[0]
        np.testing.assert_array_equal(ours.reset(seed=seed)[0], expected_obs)
        style = episode % 3  # random thrust; edge values; gymnasium's landing controller (it comes to rest)
        for _ in range(1000):
            if style == 0:
                action = rng.uniform(-1.2, 1.2, 2).astype(np.float32)
            elif style == 1:
                action = rng.choice(edges, 2)
            else:
                action = np.asarray(heuristic(reference, expected_obs), dtype=np.float32)
            obs, reward, terminated = continuous_step(ours, action)
            expected_obs, expected_reward, expected_terminated, _, _ = reference.step(action)
            assert obs.dtype == expected_obs.dtype and obs.tobytes() == expected_obs.tobytes()
            assert reward == expected_reward and terminated == expected_terminated
            assert ours.np_random.bit_generator.state == reference.np_random.bit_generator.state
            if terminated:
                rewards["at rest" if reward == 100 else "crash or off screen"] += 1
                break
    assert all(count >= 3 for count in rewards.values()), rewards


def test_training_and_evaluation_with_gymnasiums_own_step_are_the_same_runs():
    """`--env.lander-step gymnasium`, the faithful value one flag away, changes nothing but the time."""
    import dataclasses

    import pytest
    import torch

    from study.cli import build_config, with_recipe
    from study.config import ConfigError, EvalConfig, RunConfig
    from study.evaluate import evaluate
    from study.train import train

    runs = {}
    for step in ("python", "gymnasium"):
        config = build_config(RunConfig, with_recipe({"agent": "robust-l1", "profile": "smoke", "episodes": 40,
                                                      "env.lander_step": step}))
        result = train(config)
        runs[step] = (result, evaluate(result.agent, EvalConfig(environment="mas-l2", episodes=16), config.env))
    (ours, ours_eval), (reference, reference_eval) = runs["python"], runs["gymnasium"]
    assert [dataclasses.astuple(e) for e in ours.episodes] == [dataclasses.astuple(e) for e in reference.episodes]
    state = reference.agent.state_dict()
    assert all(torch.equal(value, state[key]) for key, value in ours.agent.state_dict().items())
    assert ours_eval == reference_eval
    with pytest.raises(ConfigError, match="lander_step"):
        build_config(RunConfig, with_recipe({"env.lander_step": "numba"}))


def test_the_lander_step_flag_chooses_whose_step_runs():
    calls = {}
    for step in ("python", "gymnasium"):
        vector = LanderVector(EnvConfig().env_id, 2, lander_step=step)
        vector.reset(seed=0)
        env = vector.envs[0]
        real_step = env.step
        calls[step] = 0

        def counting_step(action, real_step=real_step, step=step):
            calls[step] += 1
            return real_step(action)

        env.step = counting_step
        for _ in range(5):
            vector.step(np.zeros((2, 2), dtype=np.float32))
    assert calls == {"python": 0, "gymnasium": 5}


def test_another_gymnasium_release_runs_its_own_step(monkeypatch):
    """The Python-float step copies gymnasium 1.4's; under another release gymnasium's step runs."""
    import gymnasium as gym

    from study.lander import fast_step_applies

    env = gym.make("LunarLanderContinuous-v3", render_mode=None).unwrapped
    assert fast_step_applies(env)
    assert not fast_step_applies(gym.make("LunarLander-v3", render_mode=None).unwrapped)  # the discrete lander
    assert not fast_step_applies(gym.make("LunarLanderContinuous-v3", render_mode="rgb_array").unwrapped)
    monkeypatch.setattr(gym, "__version__", "1.5.0")
    assert not fast_step_applies(env)
