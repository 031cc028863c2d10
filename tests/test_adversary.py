"""The learned adversary's world (study/adversary.py): its perturbation is inside the ball whatever
its raw output, the victim's action is executed as every attack's is, and the adversary is paid
minus the victim's reward."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from study.adversary import OBSERVATION_SIZE, VictimVectorEnv, to_ball
from study.agent import ActorCritic
from study.config import EnvConfig
from study.envs import make_vector_env

ORDERS = {"l1": 1, "l2": 2}
raw_outputs = st.lists(st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)), min_size=1, max_size=8)


@settings(max_examples=200, deadline=None)
@given(raw=raw_outputs, norm=st.sampled_from(["l1", "l2"]), budget=st.floats(0.0, 2.0))
def test_any_raw_output_maps_inside_the_ball_in_its_own_direction(raw, norm, budget):
    u = torch.tensor(raw, dtype=torch.float64)
    delta = to_ball(u, norm, budget).double()
    lengths = torch.linalg.vector_norm(delta, ord=ORDERS[norm], dim=-1)
    assert (lengths <= budget * (1 + 1e-6) + 1e-12).all()
    nonzero = torch.linalg.vector_norm(u, dim=-1) > 1e-3
    cosine = torch.nn.functional.cosine_similarity(u[nonzero], delta[nonzero], dim=-1)
    assert (cosine[lengths[nonzero] > 1e-6] > 1 - 1e-5).all()  # the direction is the raw output's


def test_the_map_against_its_formula_computed_by_hand():
    u = np.array([[3.0, -4.0], [0.0, 0.0], [0.1, 0.2]])
    for norm, order in ORDERS.items():
        length = np.linalg.norm(u, ord=order, axis=1, keepdims=True)
        expected = np.where(length > 0, 0.5 * np.tanh(length) * u / np.where(length > 0, length, 1), 0)
        np.testing.assert_allclose(to_ball(torch.tensor(u), norm, 0.5).numpy(), expected, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="norm"):
        to_ball(torch.zeros(1, 2), "linf", 1.0)


@settings(max_examples=200, deadline=None)
@given(raw=raw_outputs, norm=st.sampled_from(["l1", "l2"]), budget=st.floats(0.01, 2.0))
def test_the_clip_map_never_leaves_the_closed_ball_and_is_the_identity_inside_it(raw, norm, budget):
    u = torch.tensor(raw, dtype=torch.float32)
    delta = to_ball(u, norm, budget, "clip")
    lengths = torch.linalg.vector_norm(delta.double(), ord=ORDERS[norm], dim=-1)
    assert (lengths <= budget * (1 + 1e-6)).all()
    inside = torch.linalg.vector_norm(u.double(), ord=ORDERS[norm], dim=-1) <= budget
    assert torch.equal(delta[inside], u[inside])  # bit for bit: a raw output in the ball is its own perturbation
    outside = ~inside & (torch.linalg.vector_norm(u.double(), dim=-1) > 1e-3)
    np.testing.assert_allclose(lengths[outside].numpy(), budget, rtol=1e-6)  # beyond the ball: on its sphere
    cosine = torch.nn.functional.cosine_similarity(u[outside].double(), delta[outside].double(), dim=-1)
    assert (cosine > 1 - 1e-6).all()


@settings(max_examples=200, deadline=None)
@given(angle=st.floats(0.0, 2 * np.pi), norm=st.sampled_from(["l1", "l2"]), budget=st.floats(0.01, 2.0),
       beyond=st.floats(1.0, 1e4))
def test_every_point_of_the_sphere_is_reached_by_the_clip_map_and_none_by_the_tanh_map(angle, norm, budget, beyond):
    point = np.array([np.cos(angle), np.sin(angle)])
    point = budget * point / np.linalg.norm(point, ord=ORDERS[norm])  # a point of the sphere of radius B
    for scale in (1.0, beyond):  # the point itself and any raw output on its ray beyond it
        delta = to_ball(torch.tensor(np.array([point * scale])), norm, budget, "clip")[0].double().numpy()
        np.testing.assert_allclose(delta, point, rtol=1e-6, atol=1e-7 * budget)
    reachable = torch.tensor(np.array([point * 4.0 / budget]))  # a raw output of length 4, 4 std of a fresh policy
    tanh = to_ball(reachable, norm, budget, "tanh")[0].double().numpy()
    assert np.linalg.norm(tanh, ord=ORDERS[norm]) < budget * (1 - 5e-4)  # the squashing map stays short of the sphere


def test_the_clip_map_against_its_formula_computed_by_hand():
    u = np.array([[3.0, -4.0], [0.0, 0.0], [0.1, 0.2], [0.3, 0.0]])
    for norm, order in ORDERS.items():
        length = np.linalg.norm(u, ord=order, axis=1, keepdims=True)
        expected = np.where(length > 0.5, 0.5 * u / np.where(length > 0, length, 1), u)
        np.testing.assert_allclose(to_ball(torch.tensor(u), norm, 0.5, "clip").numpy(), expected, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="ball_map"):
        to_ball(torch.zeros(1, 2), "l1", 1.0, "squash")


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_the_victim_acts_the_adversary_perturbs_inside_the_ball_and_is_paid_minus_the_reward(norm):
    torch.manual_seed(0)
    victim = ActorCritic(8, 2, (16,), obs_clip=5.0, init_log_std=-0.5, architecture="separate",
                         policy_head="tanh-softplus")
    world = VictimVectorEnv(make_vector_env(EnvConfig(), 3), victim, norm, 1.0, torch.Generator().manual_seed(5))
    shadow = make_vector_env(EnvConfig(), 3)  # the same lander, stepped with the executed actions
    obs, _ = world.reset(seed=11)
    shadow_obs, _ = shadow.reset(seed=11)
    assert obs.shape == (3, OBSERVATION_SIZE)
    rng = np.random.default_rng(0)
    for step in range(300):
        np.testing.assert_array_equal(obs[:, :8], shadow_obs)
        victim_action = obs[:, 8:10]  # the victim's sampled action, clipped to the box
        raw = rng.normal(scale=[0.1, 3.0, 300.0][step % 3], size=(3, 2)).astype(np.float32)
        obs, reward, terminated, truncated, info = world.step(raw)
        executed = info["executed_action"]
        assert np.all(np.abs(executed) <= 1.0)
        effective = np.linalg.norm(executed - victim_action, ord=ORDERS[norm], axis=1)
        assert np.all(effective <= 1.0 + 1e-5)  # the box's clip only shrinks the perturbation
        np.testing.assert_allclose(executed, np.clip(victim_action + to_ball(torch.tensor(raw), norm, 1.0).numpy(), -1, 1),
                                   atol=1e-6)
        shadow_obs, shadow_reward, shadow_terminated, *_ = shadow.step(executed)
        np.testing.assert_array_equal(reward, -shadow_reward)
        np.testing.assert_array_equal(info["victim_reward"], shadow_reward)
        np.testing.assert_array_equal(terminated, shadow_terminated)
    assert 0 < obs[:, 10].max() < 1  # the elapsed fraction of the time limit


class HeuristicVictim:
    """gymnasium's LunarLander heuristic (gymnasium.envs.box2d.lunar_lander.heuristic) as a Gaussian
    policy of small std: a victim that lands without training, vectorised in torch."""

    std = torch.full((2,), 0.1)

    def distribution(self, obs: torch.Tensor):
        s = torch.as_tensor(obs, dtype=torch.float32)
        angle_target = (s[:, 0] * 0.5 + s[:, 2]).clamp(-0.4, 0.4)
        angle_todo = (angle_target - s[:, 4]) * 0.5 - s[:, 5]
        hover_todo = (0.55 * s[:, 0].abs() - s[:, 1]) * 0.5 - s[:, 3] * 0.5
        contact = (s[:, 6] > 0) | (s[:, 7] > 0)
        angle_todo = torch.where(contact, 0.0, angle_todo)
        hover_todo = torch.where(contact, -s[:, 3] * 0.5, hover_todo)
        return torch.stack([hover_todo * 20 - 1, -angle_todo * 20], 1).clamp(-1, 1), self.std


def test_the_heuristic_victim_is_gymnasiums_heuristic():
    from gymnasium.envs.box2d.lunar_lander import heuristic

    envs = make_vector_env(EnvConfig(), 4)
    obs, _ = envs.reset(seed=3)
    for _ in range(200):
        mean, _ = HeuristicVictim().distribution(torch.from_numpy(obs))
        expected = np.stack([heuristic(env, o) for env, o in zip(envs.envs, obs)])
        np.testing.assert_allclose(mean.numpy(), expected, atol=1e-5)
        obs, *_ = envs.step(mean.numpy())


def _returns_under(adversary, norm: str, budget: float, episodes: int = 16) -> float:
    from study.config import EvalConfig, AttackConfig, SELECT_ENV_SEED
    from study.evaluate import evaluate

    environment = "nominal" if adversary is None else f"learned0-{norm}"
    config = EvalConfig(environment=environment, episodes=episodes, env_seed=SELECT_ENV_SEED,
                        attack=AttackConfig(budget=budget))
    found = evaluate(HeuristicVictim(), config, adversary=adversary)
    if adversary is not None:  # the evaluation's perturbation stays in the ball too
        assert max(e.attack_delta_norm for e in found) <= budget * (1 + 1e-6)
    return float(np.mean([e.env_return for e in found]))


def test_a_trained_adversary_lowers_its_victims_return_an_untrained_one_does_not():
    """The honest learning test: 64 updates (262,144 steps, seeded) at B = 1 in the l1 ball against a
    victim that lands; evaluated on selection episodes the training never saw."""
    from study.adversary import OBSERVATION_SIZE
    from study.adversary_training import train_adversary
    from study.config import ADVERSARY_RECIPE, AdversaryConfig, build_config

    config = build_config(AdversaryConfig, {**ADVERSARY_RECIPE, "budget": 1.0, "norm": "l1", "seed": 3,
                                            "env_steps": 64 * 4096, "profile": "smoke"})
    result = train_adversary(config, HeuristicVictim())
    assert result.env_steps == 64 * 4096 and len(result.updates) == 63  # the last rollout is not learned from
    untrained = ActorCritic.from_config(config, obs_size=OBSERVATION_SIZE)
    unattacked = _returns_under(None, "l1", 1.0)
    under_untrained = _returns_under(untrained, "l1", 1.0)
    under_trained = _returns_under(result.adversary, "l1", 1.0)
    assert unattacked > 150  # the victim lands
    assert abs(under_untrained - unattacked) < 50  # an untrained adversary's mean output is ~0: little harm
    assert under_trained < unattacked - 150, (unattacked, under_untrained, under_trained)


def test_a_killed_adversary_job_leaves_no_receipt_and_no_run_the_analysis_reads(tmp_path):
    """SIGKILL in the adversary's training: no receipt, its run never FINISHED; the job again (as make
    would run it) trains a new adversary and names only it; killed in its evaluation, the job goes on
    from the adversary it trained."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from helpers import clean_env
    from study import tracking
    from study.cli import main

    results = tmp_path / "results"
    assert main(["train", "--agent", "nominal", "--profile", "smoke", "--episodes", "4", "--results-dir", str(results),
                 "--no-progress"]) == 0
    victim = results / "smoke/receipts/train/nominal-seed0.json"
    argv = ["train-adversary", "--profile", "smoke", "--victim-receipt", str(victim), "--budget", "0.5",
            "--selection-episodes", "2", "--results-dir", str(results), "--no-progress"]
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen([sys.executable, "-m", "study", *argv, "--env-steps", str(10**8)], cwd=root,
                            env=clean_env(), start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    store = tracking.client(results)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # until the adversary has logged curves
            runs = store.search_runs([tracking.require_experiment("smoke", results)], "tags.`study.stage` = 'adversary'")
            if runs and store.get_metric_history(runs[0].info.run_id, "victim_return"):
                break
            time.sleep(0.5)
        else:
            raise AssertionError("the adversary logged nothing in 120 s")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    job = "nominal-seed0/b0.5-l1-a0"
    assert not (results / f"smoke/receipts/learned/{job}.json").exists()
    assert not (results / f"smoke/receipts/adversary/{job}.json").exists()
    killed = runs[0].info.run_id
    assert store.get_run(killed).info.status == "RUNNING"
    assert main(argv) == 0
    receipt = json.loads((results / f"smoke/receipts/learned/{job}.json").read_text())
    trained = json.loads((results / f"smoke/receipts/adversary/{job}.json").read_text())
    assert receipt["adversary_run_id"] == trained["run_id"] != killed
    assert [run.info.run_id for run in tracking.finished_runs("smoke", "adversary", results)] == [trained["run_id"]]
    # killed in its evaluation (its learned receipt gone): the job again evaluates the same adversary
    (results / f"smoke/receipts/learned/{job}.json").unlink()
    assert main(argv) == 0
    again = json.loads((results / f"smoke/receipts/learned/{job}.json").read_text())
    assert again["adversary_run_id"] == trained["run_id"]
    assert len(tracking.finished_runs("smoke", "learned", results)) == 2  # the first evaluation's runs superseded


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_a_warm_started_adversary_is_its_push_before_its_first_update(norm):
    """docs/method.md, section 16: started at a push (its mean head's weights 0, its bias the push), the
    adversary acting with its mean flies the victim exactly as the fixed push does, on the same episodes."""
    from study.adversarial import push_delta
    from study.adversary import warm_start
    from study.config import ADVERSARY_RECIPE, AdversaryConfig, AttackConfig, EvalConfig, SELECT_ENV_SEED, build_config
    from study.evaluate import evaluate

    config = build_config(AdversaryConfig, {**ADVERSARY_RECIPE, "budget": 0.5, "norm": norm, "ball_map": "clip",
                                            "warm_start": "worst-push", "profile": "smoke"})
    torch.manual_seed(0)
    adversary = ActorCritic.from_config(config, obs_size=OBSERVATION_SIZE)
    warm_start(adversary, push_delta(norm, 4, 0.5))  # the lateral push (0, 0.5): it takes a side engine away
    adversary.ball_map = "clip"
    cells = {name: EvalConfig(environment=name, episodes=6, env_seed=SELECT_ENV_SEED, attack=AttackConfig(budget=0.5))
             for name in (f"push04-{norm}", f"learned0-{norm}")}
    under_push = evaluate(HeuristicVictim(), cells[f"push04-{norm}"])
    under_adversary = evaluate(HeuristicVictim(), cells[f"learned0-{norm}"], adversary=adversary)
    assert [e.env_return for e in under_adversary] == [e.env_return for e in under_push]
    assert [e.attack_delta_norm for e in under_adversary] == pytest.approx([0.5] * 6)  # the whole budget
    unattacked = evaluate(HeuristicVictim(), EvalConfig(environment="nominal", episodes=6, env_seed=SELECT_ENV_SEED))
    assert np.mean([e.env_return for e in under_push]) < np.mean([e.env_return for e in unattacked]) - 100


def test_the_worst_push_warm_start_is_chosen_on_the_selection_episodes_and_trains_from_it():
    """The job's choice is the lowest of the 16 pushes' selection means (each as a pushes job evaluates it), and
    a warm-started training starts from that push: its first rollout's raw outputs have the push as their mean."""
    from study.adversarial import push_delta
    from study.adversary_job import worst_push
    from study.adversary_training import train_adversary
    from study.config import (ADVERSARY_RECIPE, PUSH_DIRECTIONS, AdversaryConfig, AttackConfig, EvalConfig,
                              SELECT_ENV_SEED, build_config)
    from study.evaluate import evaluate

    config = build_config(AdversaryConfig, {**ADVERSARY_RECIPE, "budget": 0.5, "norm": "l1", "ball_map": "clip",
                                            "warm_start": "worst-push", "env_steps": 2 * 4096, "profile": "smoke"})
    index, mean = worst_push(HeuristicVictim(), config, episodes=2)
    means = [np.mean([e.env_return for e in evaluate(HeuristicVictim(), EvalConfig(
        environment=f"push{i:02d}-l1", episodes=2, env_seed=SELECT_ENV_SEED, attack=AttackConfig(budget=0.5)))])
        for i in range(PUSH_DIRECTIONS)]
    assert index == int(np.argmin(means)) and mean == pytest.approx(min(means))
    with pytest.raises(ValueError, match="initial_push"):
        train_adversary(config, HeuristicVictim())
    result = train_adversary(config, HeuristicVictim(), initial_push=push_delta("l1", index, 0.5))
    assert result.adversary.ball_map == "clip" and len(result.updates) == 1
    assert [e.attack_delta_norm for e in result.episodes] and max(e.attack_delta_norm for e in result.episodes) <= 0.5 + 1e-6
