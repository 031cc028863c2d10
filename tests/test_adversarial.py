"""The adversarial environment, adversarial training and evaluation, on real environments and stores."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from study import tracking
from study.adversarial import AdversarialVectorEnv, make_attack
from study.agent import ActorCritic
from study.attack import mas_attack, project_l1
from study.cli import main
from study import evaluate as evaluate_module
from study.config import EVAL_ENVIRONMENTS, AttackConfig, EnvConfig, EvalConfig, get_profile
from study.envs import LanderVector, make_vector_env
from study.evaluate import evaluate


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_wrapper_executes_clipped_start_plus_projected_delta(norm):
    torch.manual_seed(0)
    agent = ActorCritic(8, 2, (16,), obs_clip=5.0, init_log_std=-0.5)
    config = AttackConfig()
    attacked = AdversarialVectorEnv(make_vector_env(EnvConfig(), 4), agent, make_attack("mas", norm, config), norm)
    shadow = make_vector_env(EnvConfig(), 4)  # the same environments, stepped with the executed actions
    obs, _ = attacked.reset(seed=7)
    shadow_obs, _ = shadow.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(40):
        action = rng.normal(scale=1.5, size=(4, 2)).astype(np.float32)  # often outside [-1, 1]
        mean, std = agent.distribution(torch.from_numpy(obs))
        expected = mas_attack(torch.from_numpy(action), mean, std, norm=norm, budget=config.budget)
        start = np.clip(action, -1, 1)
        obs, reward, terminated, truncated, info = attacked.step(action)
        executed = info["executed_action"]
        np.testing.assert_allclose(executed, np.clip(start + expected.delta.numpy(), -1, 1), atol=1e-6)
        assert np.all(np.abs(executed) <= 1.0)
        order = 1 if norm == "l1" else 2
        assert np.all(np.linalg.norm(expected.delta.numpy(), ord=order, axis=-1) <= config.budget + 1e-5)
        np.testing.assert_allclose(info["attack_delta_norm"],
                                   np.linalg.norm(expected.delta.numpy(), ord=order, axis=-1), atol=1e-5)
        shadow_obs, shadow_reward, *_ = shadow.step(executed)
        np.testing.assert_array_equal(obs, shadow_obs)
        np.testing.assert_array_equal(reward, shadow_reward)


def test_l1_attack_mostly_moves_one_actuator():
    # docs/method.md, "The MAS attack": with alpha = 3 the raw displacement is far outside the unit ball, and
    # the l1 projection of a long 2-D vector often zeroes its smaller coordinate.
    delta = project_l1(torch.tensor([[3.0, 1.5], [-4.0, 0.5]]), 1.0)
    torch.testing.assert_close(delta, torch.tensor([[1.0, 0.0], [-1.0, 0.0]]))


@pytest.fixture(scope="module")
def smoke_store(tmp_path_factory):
    results = tmp_path_factory.mktemp("adv") / "results"
    for agent in ("nominal", "robust-l2"):
        assert main(["train", "--agent", agent, "--seed", "0", "--profile", "smoke", "--results-dir", str(results),
                     "--no-progress"]) == 0
    assert main(["evaluate", "--profile", "smoke", "--results-dir", str(results), "--no-progress"]) == 0
    return results


def test_adversarial_training_logs_attack_statistics(smoke_store):
    receipt = json.loads((smoke_store / "smoke/receipts/train/robust-l2-seed0.json").read_text())
    store = tracking.client(smoke_store)
    run = store.get_run(receipt["run_id"])
    assert run.data.tags["study.agent_kind"] == "robust-l2" and run.data.params["attack.budget"] == "1.0"
    norms = [m.value for m in store.get_metric_history(receipt["run_id"], "attack_delta_norm")]
    iterations = [m.value for m in store.get_metric_history(receipt["run_id"], "attack_iterations")]
    assert len(norms) == len(iterations) == get_profile("smoke").train_episodes
    assert all(0.0 < value <= 1.0 + 1e-6 for value in norms)
    assert all(2.0 <= value <= 27.0 for value in iterations)


def test_evaluation_runs_cover_every_environment_with_paired_seeds(smoke_store):
    store = tracking.client(smoke_store)
    runs = tracking.finished_runs("smoke", "evaluate", smoke_store)
    cells = {(r.data.tags["study.agent_kind"], r.data.tags["study.environment"]) for r in runs}
    assert cells == {(a, e) for a in ("nominal", "robust-l2")
                     for e in EVAL_ENVIRONMENTS}
    seeds = set()
    for run in runs:
        training = store.get_run(run.data.tags["study.training_run_id"])
        assert training.data.tags["study.stage"] == "train"
        assert training.data.tags["study.agent_kind"] == run.data.tags["study.agent_kind"]
        table = pd.read_parquet(store.download_artifacts(run.info.run_id, "episodes.parquet",
                                                          str(smoke_store / f"dl-{run.info.run_id}")))
        assert len(table) == get_profile("smoke").eval_episodes
        seeds.add(tuple(table["env_seed"]))
        returns = [m.value for m in store.get_metric_history(run.info.run_id, "episode_return")]
        np.testing.assert_allclose(returns, table["return"])
    assert len(seeds) == 1  # every agent and environment saw the same environment seeds
    for name in ("nominal-seed0", "robust-l2-seed0"):
        receipt = json.loads((smoke_store / f"smoke/receipts/evaluate/{name}.json").read_text())
        assert set(receipt["environments"]) == set(EVAL_ENVIRONMENTS)


def test_attacked_environments_really_differ(smoke_store):
    # Not a claim about trained agents: only that the attacked environments really differ.
    means = {}
    for run in tracking.finished_runs("smoke", "evaluate", smoke_store, agent_kind="nominal"):
        means[run.data.tags["study.environment"]] = run.data.metrics["mean_return"]
    assert len(set(np.round(list(means.values()), 6))) > 1


def test_evaluating_a_missing_or_unfinished_run_is_a_clear_error(smoke_store, tmp_path, capsys):
    assert main(["evaluate", "--profile", "smoke", "--results-dir", str(smoke_store), "--run-id", "0" * 32]) == 2
    assert "no run" in capsys.readouterr().err
    store = tracking.client(smoke_store)
    unfinished = store.create_run(tracking.require_experiment("smoke", smoke_store), run_name="nominal-seed9",
                                  tags={"study.stage": "train"})
    assert main(["evaluate", "--profile", "smoke", "--results-dir", str(smoke_store),
                 "--run-id", unfinished.info.run_id]) == 2
    assert "not FINISHED" in capsys.readouterr().err
    store.delete_run(unfinished.info.run_id)
    assert main(["evaluate", "--profile", "smoke", "--results-dir", str(tmp_path / "empty")]) == 2
    assert "no tracking store" in capsys.readouterr().err


def test_step_with_a_given_distribution_equals_step():
    torch.manual_seed(1)
    agent = ActorCritic(8, 2, (16,), obs_clip=5.0, init_log_std=-0.5)
    attack = make_attack("mas", "l2", AttackConfig())
    envs = [AdversarialVectorEnv(make_vector_env(EnvConfig(), 3), agent, attack, "l2") for _ in range(2)]
    obs = [env.reset(seed=11)[0] for env in envs]
    rng = np.random.default_rng(2)
    for _ in range(30):
        action = rng.normal(size=(3, 2)).astype(np.float32)
        mean, std = agent.distribution(torch.from_numpy(obs[1]))
        first = envs[0].step(action)
        second = envs[1].step_with_distribution(torch.from_numpy(action), mean, std)
        obs = [first[0], second[0]]
        np.testing.assert_array_equal(first[0], second[0])
        np.testing.assert_array_equal(first[4]["executed_action"], second[4]["executed_action"])


class _SteppingEveryEnvironment(LanderVector):
    """The reference: every environment stepped on every step, as evaluation did before it skipped."""

    def step(self, actions, skip=None):
        return super().step(actions)


@pytest.mark.parametrize("environment", ["nominal", "mas-l1", "random-full-l2"])
def test_evaluation_that_skips_finished_environments_equals_stepping_them_all(environment, monkeypatch):
    torch.manual_seed(3)
    agent = ActorCritic(8, 2, (16,), obs_clip=5.0, init_log_std=-0.5)
    config = EvalConfig(environment=environment, episodes=7, num_envs=4)  # a full wave and one of 3 in 4
    skipping = evaluate(agent, config)
    assert len({e.length for e in skipping}) > 3  # episodes of different lengths: environments did wait
    monkeypatch.setattr(evaluate_module, "make_vector_env",
                        lambda env, n: _SteppingEveryEnvironment(env.env_id, n))
    assert evaluate(agent, config) == skipping


def test_a_skipped_environment_keeps_its_observation_and_the_others_step_as_usual():
    vector, reference = make_vector_env(EnvConfig(), 3), make_vector_env(EnvConfig(), 3)
    obs, _ = vector.reset(seed=11)
    reference.reset(seed=11)
    actions = np.full((3, 2), 0.5, dtype=np.float32)
    skip = np.array([False, True, False])
    stepped, reward, terminated, truncated, _ = vector.step(actions, skip=skip)
    expected, expected_reward, *_ = reference.step(actions)
    np.testing.assert_array_equal(stepped[~skip], expected[~skip])
    np.testing.assert_array_equal(reward[~skip], expected_reward[~skip])
    np.testing.assert_array_equal(stepped[1], obs[1])
    assert reward[1] == 0.0 and not terminated[1] and not truncated[1]
