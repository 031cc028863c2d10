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
