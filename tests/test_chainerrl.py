"""The authors' released agent's format: a ChainerRL PPO checkpoint, loaded into the study's agent.

The released files are not the project's to commit, so these tests write synthetic checkpoints
of the same layout (random weights) and hold the loaded agent against ChainerRL's formulas in
float64 numpy (study.chainerrl.reference_forward) and against an independent forward pass here.
"""

import json
import pickle
import tempfile

import numpy as np
import pytest
import torch

from study import chainerrl, tracked_run, tracking, trained_agent
from study.agent import ActorCritic
from study.cli import main
from study.optim import FlatAdam
from study.train import train

RELEASED_FLAGS = ["--allow-dirty", "--recipe", "authors", "--ppo.obs-norm-epsilon", "0.01", "--env.num-envs", "2",
                  "--ppo.rollout-steps", "1024", "--ppo.reward-scale", "1", "--ppo.normalizer-update", "rollout-before-epochs",
                  "--ppo.adam-epsilon", "1e-05"]


def released_architecture() -> ActorCritic:
    return ActorCritic(8, 2, (128, 128, 128), 5.0, 0.0, architecture="separate", policy_head="tanh-softplus",
                       obs_norm_epsilon=1e-2)


def _chainer_forward_by_hand(folder, obs):
    """ChainerRL's forward written once more, from the files alone (no study code)."""
    model = dict(np.load(folder / "model.npz"))
    norm = dict(np.load(folder / "obs_normalizer.npz"))
    x = np.clip((obs - norm["_mean"]) / np.sqrt(norm["_var"] + 0.01), -5, 5).astype(np.float64)
    layer = lambda h, name: h @ model[f"{name}/W"].T.astype(np.float64) + model[f"{name}/b"]  # noqa: E731
    h = x
    for i in range(3):
        h = np.tanh(layer(h, f"pi/hidden_layers/{i}"))
    mean = np.tanh(layer(h, "pi/hidden_layers/3"))
    h = x
    for i in range(3):
        h = np.maximum(layer(h, f"v/hidden_layers/{i}"), 0)
    return mean, np.sqrt(np.log1p(np.exp(model["pi/var_param"].astype(np.float64)))), layer(h, "v/output")[:, 0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_loaded_agent_computes_chainerrls_formulas_to_float_rounding(tmp_path, seed):
    folder = chainerrl.write_synthetic(tmp_path / "ckpt", seed)
    checkpoint = chainerrl.read_checkpoint(folder)
    agent = released_architecture()
    agent.load_state_dict(chainerrl.agent_state(checkpoint))
    rng = np.random.default_rng(seed)
    obs = (3 * rng.standard_normal((400, 8))).astype(np.float32)  # wide enough that the clip at 5 binds
    with torch.no_grad():
        normalized = agent.normalizer(torch.from_numpy(obs))
        mean, value = agent.mean_and_value(normalized)
        std = agent.gaussian_log_std().exp()
    assert (normalized.abs() == 5).any()
    for reference in (chainerrl.reference_forward(checkpoint, obs), _chainer_forward_by_hand(folder, obs)):
        ref_mean, ref_std, ref_value = reference
        np.testing.assert_allclose(mean.numpy(), ref_mean, rtol=0, atol=2e-5)
        np.testing.assert_allclose(std.numpy(), ref_std, rtol=1e-6)
        np.testing.assert_allclose(value.numpy(), ref_value, rtol=1e-4, atol=1e-4)


def test_the_normalisers_epsilon_matters_so_the_test_above_can_fail(tmp_path):
    folder = chainerrl.write_synthetic(tmp_path / "ckpt", 3)
    checkpoint = chainerrl.read_checkpoint(folder)
    agent = ActorCritic(8, 2, (128, 128, 128), 5.0, 0.0, architecture="separate", policy_head="tanh-softplus")
    agent.load_state_dict(chainerrl.agent_state(checkpoint))  # eps 1e-8, not ChainerRL's 1e-2
    obs = np.random.default_rng(3).standard_normal((50, 8)).astype(np.float32)
    with torch.no_grad():
        mean = agent.policy_mean(agent.normalizer(torch.from_numpy(obs)))
    assert np.abs(mean.numpy() - chainerrl.reference_forward(checkpoint, obs)[0]).max() > 1e-3


def test_optimizer_state_is_flat_in_the_agents_parameter_order(tmp_path):
    folder = chainerrl.write_synthetic(tmp_path / "ckpt", 4)
    checkpoint = chainerrl.read_checkpoint(folder)
    agent = released_architecture()
    state = chainerrl.optimizer_state(checkpoint)
    assert int(state["steps"]) == 94_080
    chainer_name = {ours: chainer for chainer, ours in chainerrl.PARAMETERS}
    offset = 0
    for name, parameter in agent.named_parameters():
        n = parameter.numel()
        for key, moment in (("exp_avg", "m"), ("exp_avg_sq", "v")):
            expected = checkpoint.optimizer[f"{chainer_name[name]}/{moment}"].ravel()
            np.testing.assert_array_equal(state[key][offset:offset + n].numpy(), expected)
        offset += n
    assert offset == state["exp_avg"].numel()
    adam = FlatAdam(agent.parameters(), lr=3e-4, eps=1e-5)
    adam.load_state_dict(state)
    assert adam.steps == 94_080 and torch.equal(adam.exp_avg_sq, state["exp_avg_sq"])


def _rewrite(folder, name, drop=(), reshape=None, extra=None):
    data = dict(np.load(folder / name))
    for key in drop:
        del data[key]
    if reshape:
        data[reshape] = data[reshape][..., :-1]
    data.update(extra or {})
    np.savez(folder / name, **data)


def _rename(folder, name, old, new):
    data = dict(np.load(folder / name))
    data[new] = data.pop(old)
    np.savez(folder / name, **data)


@pytest.mark.parametrize("change, named", [
    (lambda f: _rewrite(f, "model.npz", drop=["pi/var_param", "v/output/b"]), ["pi/var_param", "v/output/b"]),
    (lambda f: _rewrite(f, "model.npz", reshape="pi/hidden_layers/1/W"), ["pi/hidden_layers/1/W", "(128, 127)"]),
    (lambda f: _rewrite(f, "obs_normalizer.npz", drop=["count"]), ["obs_normalizer.npz", "count"]),
    (lambda f: _rewrite(f, "optimizer.npz", drop=["v/output/W/v"]), ["optimizer.npz", "v/output/W/v"]),
    (lambda f: (f / "model.npz").unlink(), ["no model.npz there or in a subfolder"]),
    (lambda f: (f / "model.npz").write_bytes(b"not a zip"), ["model.npz", "not an .npz"]),
    (lambda f: (f / "model.npz").write_bytes((f / "model.npz").read_bytes()[:5000]), ["model.npz", "cut short"]),
    (lambda f: (f / "model.npz").write_bytes(pickle.dumps({"pi/var_param": 1})), ["model.npz", "pickle", "refused"]),
    (lambda f: _rename(f, "model.npz", "pi/var_param", "pi/var_param_renamed"),
     ["missing pi/var_param", "unexpected pi/var_param_renamed"]),
    (lambda f: _rename(f, "obs_normalizer.npz", "count", "n"), ["obs_normalizer.npz", "missing count", "unexpected n"]),
    (lambda f: _rewrite(f, "model.npz", extra={"pi/var_param": np.array([object()] * 2, dtype=object)}),
     ["model.npz"]),
])
def test_a_folder_that_does_not_fit_is_refused_naming_what_is_wrong(tmp_path, change, named):
    folder = chainerrl.write_synthetic(tmp_path / "ckpt", 5)
    change(folder)
    with pytest.raises(chainerrl.CheckpointError) as error:
        chainerrl.read_checkpoint(folder)
    for text in named:
        assert text in str(error.value)


def test_a_checkpoint_one_folder_down_is_found_and_none_is_refused_saying_where_it_looked(tmp_path):
    chainerrl.write_synthetic(tmp_path / "repo" / "PPOLunarLanderContinuous-v2", 5)
    assert chainerrl.read_checkpoint(tmp_path / "repo").folder == tmp_path / "repo" / "PPOLunarLanderContinuous-v2"
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    with pytest.raises(chainerrl.CheckpointError, match="no model.npz there or in a subfolder"):
        chainerrl.read_checkpoint(tmp_path / "empty")
    chainerrl.write_synthetic(tmp_path / "repo" / "another", 6)
    with pytest.raises(chainerrl.CheckpointError, match="2 subfolders hold one"):
        chainerrl.read_checkpoint(tmp_path / "repo")


@pytest.mark.parametrize("flags, named", [
    (["--ppo.reward-scale", "0.01"], "--ppo.reward-scale 0.01"),
    (["--ppo.normalizer-update", "rollout"], "--ppo.normalizer-update rollout"),
    (["--recipe", "ours"], "--recipe ours"),
    (["--ppo.hidden-sizes", "64", "64"], "--ppo.hidden-sizes"),
])
def test_import_takes_the_checkpoints_settings_and_refuses_a_flag_that_contradicts_them(tmp_path, capsys, flags, named):
    folder = chainerrl.write_synthetic(tmp_path / "ckpt", 6)
    results = tmp_path / "r"
    code = main(["import-chainerrl", "--from", str(folder), "--profile", "released", "--allow-dirty", *flags,
                 "--results-dir", str(results)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and named in err, err
    assert not results.exists()


def test_import_with_no_flags_builds_the_checkpoints_agent(tmp_path):
    folder = chainerrl.write_synthetic(tmp_path / "ckpt", 6)
    results = tmp_path / "r"
    assert main(["import-chainerrl", "--from", str(folder), "--profile", "released", "--allow-dirty",
                 "--results-dir", str(results)]) == 0
    receipt = json.loads((results / "released/receipts/train/nominal-seed0.json").read_text())
    config = trained_agent.load_training_config(receipt["run_id"], results)
    assert (config.recipe, config.ppo.obs_norm_epsilon, config.ppo.normalizer_update, config.ppo.reward_scale,
            config.ppo.adam_epsilon, config.ppo.hidden_sizes) == (
        "authors", 0.01, "rollout-before-epochs", 1.0, 1e-5, (128, 128, 128))


def test_import_refuses_a_broken_folder_in_one_line_and_writes_nothing(tmp_path, capsys):
    folder = chainerrl.write_synthetic(tmp_path / "ckpt", 6)
    _rewrite(folder, "model.npz", drop=["pi/var_param"])
    results = tmp_path / "r"
    code = main(["import-chainerrl", "--from", str(folder), "--profile", "released", *RELEASED_FLAGS,
                 "--results-dir", str(results)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "pi/var_param" in err
    assert not results.exists()


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """A synthetic checkpoint imported into a fresh store, then fine-tuned for one update under MAS-l1."""
    root = tmp_path_factory.mktemp("imported")
    folder = chainerrl.write_synthetic(root / "ckpt", 7)
    results = root / "results"
    assert main(["import-chainerrl", "--from", str(folder), "--profile", "released", "--variant", "released",
                 *RELEASED_FLAGS, "--results-dir", str(results)]) == 0
    receipt_path = results / "released/receipts/train/released/nominal-seed0.json"
    assert main(["train", "--agent", "robust-l1", "--seed", "2", "--profile", "released", "--variant", "ft",
                 *RELEASED_FLAGS, "--max-updates", "1", "--select-every", "1", "--select-episodes", "2",
                 "--init-from-receipt", str(receipt_path), "--results-dir", str(results), "--no-progress"]) == 0
    return folder, results, json.loads(receipt_path.read_text())


def test_an_imported_agent_is_a_finished_nominal_run_that_says_where_it_came_from(imported):
    folder, results, receipt = imported
    run = tracking.get_run(receipt["run_id"], results)
    assert run.info.status == "FINISHED"
    assert run.data.tags[tracked_run.TAG_SOURCE] == "chainerrl" and run.data.tags[tracked_run.TAG_AGENT] == "nominal"
    params = run.data.params
    assert params["source.updates"] == "294" and params["source.adam_steps"] == "94080"
    assert params["source.sha256.model.npz"] == chainerrl.sha256(folder / "model.npz")
    assert params["source.is_the_released_agent"] == "False"  # random weights, not the authors' files
    assert receipt["updates"] == 294 and set(receipt["sha256"]) == set(chainerrl.FILES)
    agent = trained_agent.load_agent(receipt["run_id"], results)
    obs = np.random.default_rng(0).standard_normal((30, 8)).astype(np.float32)
    with torch.no_grad():
        mean = agent.policy_mean(agent.normalizer(torch.from_numpy(obs)))
    np.testing.assert_allclose(mean.numpy(), chainerrl.reference_forward(chainerrl.read_checkpoint(folder), obs)[0],
                               atol=2e-5)


def test_fine_tuning_an_imported_agent_goes_on_with_its_adam_state(imported):
    """The fine-tuned run equals train() from the checkpoint's weights and Adam state, bit for bit,
    and differs from the same training with a fresh Adam."""
    folder, results, _ = imported
    finetuned = [r for r in tracking.finished_runs("released", "train", results) if r.info.run_name == "ft/robust-l1-seed2"]
    assert len(finetuned) == 1
    run_id = finetuned[0].info.run_id
    config = trained_agent.load_training_config(run_id, results)
    checkpoint = chainerrl.read_checkpoint(folder)
    with_adam = train(config, initial_state=chainerrl.agent_state(checkpoint),
                      initial_optimizer=chainerrl.optimizer_state(checkpoint))
    fresh_adam = train(config, initial_state=chainerrl.agent_state(checkpoint))
    stored = trained_agent.load_agent(run_id, results).state_dict()
    assert all(torch.equal(stored[k], v) for k, v in with_adam.agent.state_dict().items())
    assert not torch.equal(stored["var_param"], fresh_adam.agent.state_dict()["var_param"])
    assert int(with_adam.optimizer_state["steps"]) == 94_080 + 320


def test_an_imported_agent_cannot_seed_a_run_of_another_network(imported, capsys):
    _, results, receipt = imported
    code = main(["train", "--agent", "robust-l1", "--seed", "0", "--profile", "released", "--recipe", "authors", "--allow-dirty",
                 "--init-from", receipt["run_id"], "--max-updates", "1", "--results-dir", str(results), "--no-progress"])
    assert code == 2 and "ppo.obs_norm_epsilon" in capsys.readouterr().err


def test_export_leaves_out_the_weights_of_the_released_agent_and_of_what_is_trained_from_it(imported, tmp_path):
    from study.transfer import export_runs

    folder, results, receipt = imported
    export_runs("released", results)
    exported = results / "released/exported-runs"
    runs = {json.loads(p.read_text())["run_name"]: p.parent for p in exported.glob("*/run.json")}
    assert {"released/nominal-seed0", "ft/robust-l1-seed2"} <= set(runs)
    for name in ("released/nominal-seed0", "ft/robust-l1-seed2"):
        assert (runs[name] / "artifacts/episodes.parquet").exists() or name == "released/nominal-seed0"
        assert not (runs[name] / "artifacts/model").exists()
        assert json.loads((runs[name] / "run.json").read_text())["tags"][tracked_run.TAG_WEIGHTS_WITHHELD]
    assert not list(exported.rglob("*.pt"))


def test_the_released_page_reads_a_job_back_from_the_store_with_its_training_episodes(imported):
    """A smoke job of the experiment (its own argv, as make runs it) trained from the imported agent
    and evaluated at both snapshots; `analysis.released.load` finds it through its receipts."""
    from analysis.released import arms, load
    from analysis.loader import finished_run_episodes
    from study import released
    from study.receipts import read_receipt

    _, results, _ = imported
    spec = next(s for s in released.job_specs(str(results), "smoke") if s.name == "finetune/robust-l1-seed0")
    for argv in (spec.train_argv, *spec.eval_argvs):
        assert main([*argv, "--results-dir", str(results), "--allow-dirty", "--no-progress"]) == 0
    tables = load(results, "smoke", available_only=True)
    train = tables["train"]
    assert set(train["arm"]) == {"finetune"}  # the imported agent brings no training episodes
    run_id = read_receipt(spec.train_receipt)["run_id"]
    store = tracking.client(results)
    with tempfile.TemporaryDirectory() as tmp:
        episodes = finished_run_episodes(store, run_id, tmp)
    np.testing.assert_array_equal(train["return_scaled"].to_numpy(), episodes["return_scaled"].to_numpy())
    evaluation = tables["eval"]
    assert set(evaluation["snapshot"]) == {"final", "best"} and set(evaluation["arm"]) == {"finetune"}
    assert arms.curves_table(arms.arm_curves(train, None)).iloc[0]["episodes"] == len(episodes)


def test_a_store_that_imported_the_committed_runs_gets_the_withheld_weights_back_from_the_files_only(imported, tmp_path,
                                                                                                      capsys):
    from study.transfer import export_runs, import_runs

    folder, results, receipt = imported
    export_runs("released", results)
    fresh = tmp_path / "fresh"
    mapping = import_runs("released", results / "released/exported-runs", fresh)
    run_id = mapping[receipt["run_id"]]
    with pytest.raises(tracking.StoreError, match="make authors-weights AUTHORS_AGENT="):
        trained_agent.load_agent(run_id, fresh)  # committed without its weights: the error says how to get them
    other = chainerrl.write_synthetic(tmp_path / "other", 8)  # files of another agent
    assert main(["restore-weights", "--from", str(other), "--results-dir", str(fresh)]) == 2
    assert "no imported agent of profile 'released' came from files with the sha256" in capsys.readouterr().err
    with pytest.raises(tracking.StoreError):
        trained_agent.load_agent(run_id, fresh)  # the refusal wrote nothing

    assert main(["restore-weights", "--from", str(folder), "--results-dir", str(fresh)]) == 0
    restored, original = trained_agent.load_agent(run_id, fresh), trained_agent.load_agent(receipt["run_id"], results)
    for key, value in original.state_dict().items():
        assert torch.equal(restored.state_dict()[key], value), key  # the same weights and normaliser, bit for bit
    assert trained_agent.load_optimizer_state(run_id, fresh) is not None
    assert main(["restore-weights", "--from", str(folder), "--results-dir", str(fresh)]) == 0  # a second call: nothing
    assert "nothing to restore" in capsys.readouterr().out
