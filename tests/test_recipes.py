"""The authors' agent (recipes), the buffer's log-probabilities, fine-tuning, and the diagnostics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from study import tracking, trained_agent
from study.agent import ActorCritic, gaussian_log_prob
from study.cli import build_config, main, with_recipe
from study.config import RECIPES, ConfigError, RunConfig, flat_params
from study.diagnostics import EpisodeDiagnostics, outcome, step_features
from study.optim import FlatAdam
from study.ppo import Batch, ppo_update
import study.train


def recipe_config(recipe: str, **values) -> RunConfig:
    return build_config(RunConfig, with_recipe({"recipe": recipe, "profile": "smoke", "episodes": 40, **values}))


def test_authors_recipe_sets_their_values_and_flags_override_it():
    config = recipe_config("authors")
    ppo = config.ppo
    assert (ppo.architecture, ppo.policy_head, ppo.hidden_sizes) == ("separate", "tanh-softplus", (128, 128, 128))
    assert ppo.rollout_steps * config.env.num_envs == 2048 and ppo.minibatch_size == 64 and ppo.update_epochs == 10
    assert (ppo.learning_rate, ppo.anneal_learning_rate, ppo.gamma, ppo.gae_lambda) == (3e-4, False, 0.99, 0.95)
    assert ppo.clip_coef == 0.2 and not ppo.anneal_clip_range
    assert ppo.advantage_normalization == "batch" and ppo.time_limit == "terminal" and math.isinf(ppo.max_grad_norm)
    assert flat_params(config)["recipe"] == "authors"
    assert recipe_config("authors", **{"ppo.gamma": 0.999}).ppo.gamma == 0.999
    assert recipe_config("authors-head").ppo.policy_head == "tanh-softplus"
    assert recipe_config("authors-head").ppo.architecture == "shared"
    assert flat_params(recipe_config("authors-head")) == flat_params(RunConfig(profile="smoke", episodes=40))
    assert RunConfig().recipe == "authors-head"  # the study's agent: the field defaults are its values
    assert set(RECIPES) >= {"ours", "authors-head", "authors"}
    with pytest.raises(ConfigError, match="recipe"):
        with_recipe({"recipe": "theirs"})



def test_a_recipe_is_what_it_changes_from_the_field_defaults():
    defaults = flat_params(RunConfig())
    assert RECIPES[RunConfig.recipe] == {}
    for name, recipe in RECIPES.items():
        assert all(flat_params(recipe_config(name))[key] != defaults[key] for key in recipe), name
    # the authors' agent differs from the study's in these settings and no others (docs/method.md)
    changed = {key for key in defaults if flat_params(recipe_config("authors"))[key]
               != flat_params(recipe_config("authors-head"))[key]} - {"recipe"}
    assert changed == set(RECIPES["authors"])


@pytest.mark.parametrize("architecture", ["shared", "separate"])
def test_tanh_softplus_head_stays_in_bounds_with_softplus_variance(architecture):
    torch.manual_seed(0)
    agent = ActorCritic(8, 2, (16, 16), obs_clip=5.0, init_log_std=0.0, architecture=architecture,
                        policy_head="tanh-softplus")
    with torch.no_grad():
        agent.mean_head.weight.mul_(1e4)  # drive the pre-activation far out: tanh must still bound it
        agent.var_param.copy_(torch.tensor([-1.243, -2.294]))  # the authors' released checkpoint
    mean, std = agent.distribution(torch.randn(256, 8) * 10)
    assert mean.abs().max() <= 1.0 and (mean.abs() > 0.99).any()
    expected = torch.sqrt(torch.nn.functional.softplus(torch.tensor([-1.243, -2.294], dtype=torch.float64)))
    torch.testing.assert_close(std.double(), expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(expected.numpy(), [0.50, 0.31], atol=0.01)
    fresh = ActorCritic(8, 2, (16,), 5.0, 0.0, policy_head="tanh-softplus")
    np.testing.assert_allclose(fresh.distribution(torch.zeros(1, 8))[1].numpy(), math.sqrt(math.log(2.0)), rtol=1e-6)


def test_separate_networks_do_not_share_parameters():
    agent = ActorCritic(8, 2, (128, 128, 128), 5.0, 0.0, architecture="separate", policy_head="tanh-softplus")
    obs = torch.randn(32, 8)
    value = agent.value(obs)
    value.sum().backward()
    assert all(p.grad is None for p in agent.policy_net.parameters())
    assert all(p.grad is not None for p in agent.value_net.parameters())
    assert [type(m).__name__ for m in agent.value_net][1::2] == ["ReLU"] * 3
    assert [type(m).__name__ for m in agent.policy_net][1::2] == ["Tanh"] * 3
    # the mean's last layer is initialised at scale 1e-2 (LeCun normal): tiny initial means
    assert agent.mean_head.weight.std() < 0.01


@pytest.mark.parametrize("buffer_action", ["sampled", "executed"])
def test_stored_log_prob_equals_log_pi_old_of_stored_action_at_first_minibatch(monkeypatch, buffer_action):
    """PPO's ratio must be exactly 1 at the first minibatch of an update, for either buffer option."""
    seen = []
    real_update = ppo_update

    def checking_update(agent, optimizer, batch, config, generator, clip_range=None):
        with torch.no_grad():
            mean, log_std, _ = agent.heads(batch.obs)
            recomputed = gaussian_log_prob(batch.actions, mean, log_std)
        seen.append(float((recomputed - batch.log_probs).abs().max()))
        return real_update(agent, optimizer, batch, config, generator, clip_range)

    monkeypatch.setattr(study.train, "ppo_update", checking_update)
    config = recipe_config("authors-head", agent="robust-l1", episodes=60,
                           **{"attack.buffer_action": buffer_action})
    result = study.train.train(config)
    assert seen and max(seen) < 1e-4
    if buffer_action == "executed":  # the buffer really holds executed (clipped) actions then
        assert result.episodes[-1].diagnostics["effective_perturbation_norm"] > 0


def test_robust_run_fine_tuned_from_nominal_starts_from_its_weights_and_normaliser(tmp_path, monkeypatch):
    results = tmp_path / "results"
    common = ["--profile", "smoke", "--recipe", "authors-head", "--results-dir", str(results), "--no-progress"]
    # trained with autograd's gradient and gymnasium's lander step, fine-tuned with the hand-written
    # gradient and the Python-float step: the same agent settings
    assert main(["train", "--agent", "nominal", "--seed", "0", "--ppo.gradients", "autograd",
                 "--env.lander-step", "gymnasium", *common]) == 0
    receipt = results / "smoke/receipts/train/nominal-seed0.json"
    nominal = trained_agent.load_agent(json.loads(receipt.read_text())["run_id"], results).state_dict()
    started_from = {}
    real_train = study.train.train

    def spying_train(config, on_episodes=None, initial_state=None, updates=None, initial_optimizer=None):
        started_from.update(initial_state)
        assert initial_optimizer is None  # a run of the study's own starts a fresh Adam
        return real_train(config, on_episodes, initial_state, updates, initial_optimizer)

    monkeypatch.setattr(study.train, "train", spying_train)
    assert main(["train", "--agent", "robust-l1", "--seed", "0", "--init-from-receipt", str(receipt), *common]) == 0
    assert set(started_from) == set(nominal)
    for key in nominal:
        torch.testing.assert_close(started_from[key], nominal[key])
    assert nominal["normalizer.count"] > 1000  # the normaliser came along, not a fresh one
    robust = json.loads((results / "smoke/receipts/train/robust-l1-seed0.json").read_text())
    assert tracking.get_run(robust["run_id"], results).data.params["init_from"] == json.loads(receipt.read_text())["run_id"]
    # a nominal run of another seed or recipe is refused, naming why, and nothing is trained
    for extra, named in ((["--seed", "1"], "seed"), (["--recipe", "ours"], "agent settings")):
        code = main(["train", "--agent", "robust-l1", "--seed", "0", "--init-from-receipt", str(receipt), *common, *extra])
        assert code == 2
    runs = tracking.client(results).search_runs([tracking.require_experiment("smoke", results)])
    assert len(runs) == 2


def test_diagnostics_of_a_hand_made_episode():
    """Four steps with known actions give known perturbations, engine shares and bound shares."""
    sampled = np.array([[0.5, 0.0], [2.0, -0.7], [-0.2, 0.6], [0.1, 0.1]])
    executed = np.array([[0.5, 0.0], [1.0, -0.2], [-0.2, 1.0], [-0.3, 0.4]])
    mean = np.array([[0.0, 0.0], [1.5, 0.0], [-3.0, 0.2], [0.0, -1.2]])
    diagnostics = EpisodeDiagnostics(1, norm_order=1.0)
    for t in range(4):
        diagnostics.step(sampled[t:t + 1], executed[t:t + 1], mean[t:t + 1])
    row = diagnostics.finish(0, 4, terminated=True, last_reward=100.0)
    # effective perturbation = executed - clip(sampled): (0,0), (0,0.5), (0,0.4), (-0.4,0.3)
    assert row["effective_perturbation_norm"] == pytest.approx((0 + 0.5 + 0.4 + 0.7) / 4)
    assert row["effective_perturbation_abs_main"] == pytest.approx(0.4 / 4)
    assert row["effective_perturbation_abs_lateral"] == pytest.approx(1.2 / 4)
    assert row["mean_outside_bounds_main"] == pytest.approx(2 / 4)
    assert row["mean_outside_bounds_lateral"] == pytest.approx(1 / 4)
    assert row["main_engine_share"] == pytest.approx(2 / 4)   # executed main > 0 at steps 0 and 1
    assert row["side_engine_share"] == pytest.approx(1 / 4)   # |lateral| > 0.5 only at step 2
    assert row["outcome"] == "at_rest"
    assert (outcome(True, -100.0), outcome(False, -0.3)) == ("crashed", "time_limit")
    l2 = step_features(sampled[3:], executed[3:], mean[3:], 2.0)[0, 0]
    assert l2 == pytest.approx(0.5)
    assert not diagnostics.sums.any()  # read out and reset


def test_learning_rate_and_clip_range_decay_together_and_linearly_over_the_episodes():
    """ChainerRL's PPO example decays both to 0; the update rows record what each update used."""
    cheap = {"ppo.update_epochs": 1}  # the schedules follow the episodes, not the epochs
    annealed = study.train.train(recipe_config("authors", episodes=60, **cheap, **{
        "ppo.anneal_learning_rate": True, "ppo.anneal_clip_range": True})).updates
    assert len(annealed) >= 2
    lrs = np.array([row["learning_rate"] for row in annealed])
    clips = np.array([row["clip_range"] for row in annealed])
    assert np.all(np.diff(clips) < 0) and 0 < clips[-1] < clips[0] <= 0.2
    np.testing.assert_allclose(lrs / 3e-4, clips / 0.2, rtol=1e-12)  # one schedule for both
    constant = study.train.train(recipe_config("authors", episodes=60, **cheap)).updates  # the authors' code
    assert {row["clip_range"] for row in constant} == {0.2} and {row["learning_rate"] for row in constant} == {3e-4}


def test_ppo_update_clips_at_the_range_it_is_given():
    torch.manual_seed(0)
    agent = ActorCritic(8, 2, (16,), 5.0, 0.0, policy_head="tanh-softplus")
    n = 256
    obs, actions = torch.randn(n, 8), torch.rand(n, 2) * 2 - 1
    with torch.no_grad():
        mean, log_std, _ = agent.heads(obs)
        log_probs = gaussian_log_prob(actions, mean, log_std)
    batch = Batch(obs, actions, log_probs, torch.randn(n), torch.randn(n))
    config = recipe_config("authors").ppo
    fractions = {}
    for clip in (0.0, 1e9):
        clone = ActorCritic(8, 2, (16,), 5.0, 0.0, policy_head="tanh-softplus")
        clone.load_state_dict(agent.state_dict())
        optimizer = FlatAdam(clone.parameters(), lr=3e-4, eps=1e-5)
        stats = ppo_update(clone, optimizer, batch, config, torch.Generator().manual_seed(0), clip_range=clip)
        fractions[clip] = stats["clip_fraction"]
    # Every step after the first moves the ratio off 1: all of it outside a zero range, none outside a huge one.
    assert fractions[1e9] == 0.0 and fractions[0.0] > 0.9
