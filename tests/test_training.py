"""Training into a real temporary MLflow store: config validation, the tracked run, reload, determinism."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from study import load_agent, tracking
from study.cli import main
from study.agent import ActorCritic
from study.config import RunConfig, get_profile
from study.train import train


@pytest.mark.parametrize("argv, named", [
    (["--profile", "nope"], "nope"),
    (["--agent", "robust-l7"], "robust-l7"),
    (["--episodes", "0"], "episodes"),
    (["--episodes", "-5"], "episodes"),
    (["--seed", "-1"], "seed"),
    (["--seed", "three"], "three"),
    (["--ppo.gamma", "1.5"], "ppo.gamma"),
    (["--ppo.learning-rate", "fast"], "fast"),
    (["--attack.budget", "-1"], "attack.budget"),
    (["--attack.buffer-action", "both"], "both"),
    (["--no-such-flag", "1"], "--no-such-flag"),
])
def test_bad_config_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, argv, named):
    with pytest.raises(SystemExit) as exited:
        code = main(["train", "--profile", "smoke", *argv, "--results-dir", str(tmp_path / "r")])
        raise SystemExit(code)
    assert exited.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv, named", [(["--steps", "5000"], "--steps"), (["--rounds", "0"], "--rounds")])
def test_a_bench_too_short_to_measure_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, argv, named):
    """A rate is taken between two rollouts' ends: fewer steps than two rollouts measure nothing."""
    assert main(["bench", *argv, "--results-dir", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err and "8,192" in err
    assert not (tmp_path / "r").exists()


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    results = tmp_path_factory.mktemp("store") / "results"
    assert main(["train", "--agent", "nominal", "--seed", "3", "--profile", "smoke",
                 "--results-dir", str(results), "--no-progress"]) == 0
    receipt = json.loads((results / "smoke/receipts/train/nominal-seed3.json").read_text())
    return results, receipt


def test_smoke_run_is_fully_tracked(smoke_run):
    results, receipt = smoke_run
    store = tracking.client(results)
    run = store.get_run(receipt["run_id"])
    assert run.info.status == "FINISHED" and run.info.run_name == "nominal-seed3"
    assert store.get_experiment(run.info.experiment_id).name == "mas-robust-rl-smoke"
    tags = run.data.tags
    assert tags["study.agent_kind"] == "nominal" and tags["study.seed"] == "3"
    assert tags["study.profile"] == "smoke" and tags["study.config_hash"] == receipt["config_hash"]
    assert tags["study.command"].startswith("python -m study train --agent nominal --seed 3 --profile smoke")
    assert tags["study.git_commit"]
    # what decides the run's last bits besides its code: the libraries and the CPU's vector kernels
    import torch
    assert tags["study.platform"].startswith(f"torch {torch.__version__} {torch.backends.cpu.get_cpu_capability()};")
    assert f"numpy {np.__version__}" in tags["study.platform"] and "gymnasium " in tags["study.platform"]
    # what its seconds mean: CPU microseconds of the probe's two calls, positive numbers
    speed = dict(item.split(" ") for item in tags["study.machine_speed"].split("; "))
    assert set(speed) == {"blas_64x128x128_us", "tanh_64x128_us"} and all(float(v) > 0 for v in speed.values())
    assert run.data.params["ppo.gamma"] == str(RunConfig().ppo.gamma)
    assert run.data.params["episodes"] == str(get_profile("smoke").train_episodes)

    episodes = get_profile("smoke").train_episodes
    history = store.get_metric_history(run.info.run_id, "episode_return")
    assert [m.step for m in history] == list(range(1, episodes + 1))
    scaled = store.get_metric_history(run.info.run_id, "episode_return_scaled")
    np.testing.assert_allclose([m.value for m in scaled], [m.value / 100 for m in history])
    lengths = store.get_metric_history(run.info.run_id, "episode_length")
    assert all(m.value >= 1 for m in lengths)

    artifacts = {a.path for a in store.list_artifacts(run.info.run_id)}
    assert {"config.json", "episodes.parquet", "model"} <= artifacts
    table = pd.read_parquet(store.download_artifacts(run.info.run_id, "episodes.parquet", str(results / "dl")))
    np.testing.assert_allclose(table["return"], [m.value for m in history])
    assert receipt["final_mean_return"] == pytest.approx(table["return"].mean(), abs=1e-3)
    weights = torch.load(store.download_artifacts(run.info.run_id, "model/weights.pt", str(results / "dl")),
                         weights_only=True)
    assert "var_param" in weights and "normalizer.mean" in weights  # the authors' softplus variance


def test_loaded_agent_acts_like_the_trained_one_and_training_is_deterministic(smoke_run):
    results, receipt = smoke_run
    config = RunConfig(agent="nominal", seed=3, profile="smoke", episodes=get_profile("smoke").train_episodes)
    retrained = train(config)  # same seed and config, so it must be the same agent
    store = tracking.client(results)
    logged = [m.value for m in store.get_metric_history(receipt["run_id"], "episode_return")]
    assert [e.env_return for e in retrained.episodes] == logged

    torch.manual_seed(config.seed)
    fresh = ActorCritic.from_config(config)  # the initial weights of the run
    assert not torch.equal(fresh.trunk[0].weight, retrained.agent.trunk[0].weight), "no PPO update happened"

    loaded = load_agent(receipt["run_id"], results)
    obs = np.random.default_rng(0).normal(size=(64, 8)).astype(np.float32)
    np.testing.assert_array_equal(loaded.act(obs, deterministic=True), retrained.agent.act(obs, deterministic=True))
    sampled = [agent.act(obs, generator=torch.Generator().manual_seed(5)) for agent in (loaded, retrained.agent)]
    np.testing.assert_array_equal(*sampled)


def test_different_seeds_give_different_runs():
    runs = [train(RunConfig(seed=seed, profile="smoke", episodes=6)) for seed in (0, 1)]
    assert [e.env_return for e in runs[0].episodes] != [e.env_return for e in runs[1].episodes]


def test_failed_run_is_not_finished_and_writes_no_receipt(tmp_path, monkeypatch):
    import study.train

    def explode(config, *args, **kwargs):
        raise RuntimeError("simulated crash mid-training")

    monkeypatch.setattr(study.train, "train", explode)
    with pytest.raises(RuntimeError):
        main(["train", "--profile", "smoke", "--results-dir", str(tmp_path), "--no-progress"])
    runs = tracking.client(tmp_path).search_runs([tracking.require_experiment("smoke", tmp_path)])
    assert [run.info.status for run in runs] == ["FAILED"]
    assert not list(Path(tmp_path).rglob("receipts/train/*.json"))


@pytest.mark.parametrize("command", [["train", "--profile", "smoke", "--no-progress"],
                                     ["evaluate", "--profile", "smoke"], ["init-store", "--profile", "smoke"]])
def test_a_broken_store_is_one_clear_line(tmp_path, capsys, command):
    (tmp_path / "mlflow.db").write_text("not a database")
    assert main([*command, "--results-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot open the tracking store" in err
    assert (tmp_path / "mlflow.db").read_text() == "not a database"


def test_evaluate_refuses_a_run_of_another_profile(smoke_run, capsys):
    results, receipt = smoke_run
    assert main(["init-store", "--profile", "quick", "--results-dir", str(results)]) == 0
    code = main(["evaluate", "--profile", "quick", "--run-id", receipt["run_id"], "--results-dir", str(results),
                 "--no-progress"])
    assert code == 2
    assert f"run {receipt['run_id']} is not in the experiment of profile 'quick'" in capsys.readouterr().err
    assert not tracking.finished_runs("quick", "evaluate", results)


@pytest.mark.parametrize("direction, budget", [(4, 0.5), (8, 1.0)])
def test_a_push_trained_agents_environment_applies_the_push_at_every_step(direction, budget):
    """Feasibility by training (docs/method.md, section 16): with `--adversary push` the training environment
    executes clip(clip(a) + push) at every step, whatever the policy samples; the lander stepped with those
    actions by hand sees the same observations."""
    from study.adversarial import push_delta
    from study.config import ConfigError, EnvConfig, build_config
    from study.envs import make_vector_env
    from study.train import build_envs

    config = build_config(RunConfig, {"agent": "robust-l1", "adversary": "push", "push_direction": direction,
                                      "attack.budget": budget, "profile": "smoke"})
    agent = ActorCritic.from_config(config)
    envs, shadow = build_envs(config, agent), make_vector_env(EnvConfig(), config.env.num_envs)
    obs, _ = envs.reset(seed=5)
    shadow_obs, _ = shadow.reset(seed=5)
    push = push_delta("l1", direction, budget).numpy()
    rng = np.random.default_rng(0)
    for _ in range(200):
        np.testing.assert_array_equal(obs, shadow_obs)
        action = rng.normal(scale=1.5, size=(config.env.num_envs, 2)).astype(np.float32)
        mean, std = agent.distribution(torch.as_tensor(obs))
        obs, reward, *_, info = envs.step_with_distribution(action, mean, std)
        expected = np.clip(np.clip(action, -1, 1) + push, -1, 1)
        np.testing.assert_array_equal(info["executed_action"], expected)
        shadow_obs, *_ = shadow.step(expected)
    for bad in ({"adversary": "push"}, {"adversary": "mas", "push_direction": 3},
                {"adversary": "push", "push_direction": 16}, {"agent": "nominal", "adversary": "push", "push_direction": 0}):
        with pytest.raises(ConfigError, match="push"):
            build_config(RunConfig, {"agent": "robust-l1", "profile": "smoke", **bad})


def test_the_feasibility_experiment_trains_each_push_and_evaluates_it_under_that_push():
    from study import plan

    jobs = plan.feasibility_jobs(Path("R"))
    trains = [job for job in jobs if job.stage == "train"]
    assert len(trains) == len(plan.FEASIBILITY_PUSHES) * 3
    for job in jobs:
        argv = list(job.argv)
        direction = int(job.name.split("/")[0][4:6])
        assert argv[argv.index("--attack.budget") + 1] == job.budget
        if job.stage == "train":
            assert argv[argv.index("--push-direction") + 1] == str(direction) and "--adversary" in argv
        else:
            environments = argv[argv.index("--environments") + 1:argv.index("--episodes")]
            assert environments == ["nominal", f"push{direction:02d}-l1"] and job.needs in {t.receipt for t in trains}


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_the_noise_control_perturbs_by_the_full_budget_at_every_step_whatever_the_policy(norm):
    """docs/method.md, section 15: `--adversary random-full` draws delta uniform on the sphere of radius B at every
    training step, from a generator of its own: the same deltas for any policy, and the whole budget each time."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from study.config import build_config
    from study.train import build_envs

    @settings(max_examples=10, deadline=None)
    @given(budget=st.floats(0.05, 2.0), seed=st.integers(0, 50))
    def check(budget, seed):
        config = build_config(RunConfig, {"agent": f"robust-{norm}", "adversary": "random-full", "seed": seed,
                                          "attack.budget": budget, "profile": "smoke", "env.num_envs": 4})
        norms, executed = [], []
        for weights_seed in (0, 1):  # two different policies
            torch.manual_seed(weights_seed)
            agent = ActorCritic.from_config(config)
            envs = build_envs(config, agent)
            obs, _ = envs.reset(seed=3)
            actions = np.zeros((4, 2), dtype=np.float32)  # the same sampled actions for both policies
            rows, moves = [], []
            for _ in range(20):
                mean, std = agent.distribution(torch.as_tensor(obs))
                obs, *_, info = envs.step_with_distribution(actions, mean, std)
                rows.append(info["attack_delta_norm"])
                moves.append(info["executed_action"])
            norms.append(np.array(rows))
            executed.append(np.array(moves))
        np.testing.assert_allclose(norms[0], budget, rtol=1e-5)  # the whole budget at every step
        np.testing.assert_array_equal(executed[0], executed[1])  # the same perturbation whatever the policy

    check()
