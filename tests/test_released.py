"""The settings that fit the authors' recipe to their released agent, snapshot selection, and the
experiment's plan (study/released.py)."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
import torch

from study import released
from study.agent import ActorCritic
from study.config import build_config, with_recipe
from study.config import ConfigError, EvalConfig, RunConfig
from study.evaluate import evaluate
from study.config import SELECT_ENV_SEED
from study.selection import selection_environment
from study.train import train


def small_authors(**overrides) -> RunConfig:
    """The authors' network on two short updates of 2 x 256 samples."""
    values = {"recipe": "authors", "profile": "smoke", "episodes": 10_000, "env.num_envs": 2,
              "ppo.rollout_steps": 256, "ppo.minibatch_size": 64, "ppo.update_epochs": 2, "max_updates": 2,
              "ppo.obs_norm_epsilon": 1e-2, **overrides}
    return build_config(RunConfig, with_recipe(values))


def test_max_updates_stops_training_there():
    result = train(small_authors())
    assert len(result.updates) == 2 and result.env_steps == 2 * 512


def test_rollout_before_epochs_is_chainerrls_order():
    """Both orders learn the normaliser from the same rollouts (the same statistics after them), and
    the old log-probabilities are the same; only what the epochs see differs, so the weights do."""
    after = train(small_authors(**{"ppo.normalizer_update": "rollout", "max_updates": 1}))
    before = train(small_authors(**{"ppo.normalizer_update": "rollout-before-epochs", "max_updates": 1}))
    for key in ("normalizer.mean", "normalizer.var", "normalizer.count"):
        assert torch.equal(after.agent.state_dict()[key], before.agent.state_dict()[key])
    assert before.episodes == after.episodes  # the first rollout acts on the same normaliser
    assert not torch.equal(after.agent.state_dict()["var_param"], before.agent.state_dict()["var_param"])


def _first_update_batch(monkeypatch, normalizer_update: str):
    """The observations the first PPO update is given, and the normaliser's statistics then."""
    import study.train as train_module

    seen = {}
    real_update = train_module.ppo_update

    def record(agent, optimizer, batch, *args, **kwargs):
        seen.setdefault("obs", batch.obs.clone().numpy().astype(np.float64))
        seen.setdefault("stats", (agent.normalizer.mean.numpy().copy(), agent.normalizer.var.numpy().copy()))
        return real_update(agent, optimizer, batch, *args, **kwargs)

    monkeypatch.setattr(train_module, "ppo_update", record)
    train(small_authors(**{"ppo.normalizer_update": normalizer_update, "max_updates": 1}))
    return seen["obs"], seen["stats"]


def test_rollout_before_epochs_update_sees_observations_normalised_anew(monkeypatch):
    """'rollout' hands the epochs the observations as the fresh normaliser saw them (mean 0, var 1);
    'rollout-before-epochs' the same raw observations through the normaliser updated on them."""
    old_obs, (old_mean, old_var) = _first_update_batch(monkeypatch, "rollout")
    new_obs, (new_mean, new_var) = _first_update_batch(monkeypatch, "rollout-before-epochs")
    assert np.all(old_mean == 0) and np.all(old_var == 1) and np.all(new_var != 1)
    eps, clip = 1e-2, 5.0
    raw = old_obs * np.sqrt(1 + eps)  # the rollout's raw observations, where the fresh normaliser did not clip
    expected = np.clip((raw - new_mean) / np.sqrt(new_var + eps), -clip, clip)
    usable = np.abs(old_obs) < clip
    assert usable.mean() > 0.95
    np.testing.assert_allclose(new_obs[usable], expected[usable], rtol=1e-5, atol=1e-5)


def test_adam_epsilon_is_used():
    base = train(small_authors(max_updates=1))
    other = train(small_authors(max_updates=1, **{"ppo.adam_epsilon": 1e-2}))
    assert not torch.equal(base.agent.state_dict()["var_param"], other.agent.state_dict()["var_param"])


@pytest.mark.parametrize("field, value", [("max_updates", -1), ("select_every", -2), ("select_episodes", 0),
                                          ("ppo.obs_norm_epsilon", 0.0), ("ppo.adam_epsilon", -1e-5),
                                          ("ppo.normalizer_update", "sometimes")])
def test_new_settings_out_of_range_are_config_errors_naming_them(field, value):
    with pytest.raises(ConfigError, match=field.split(".")[-1]):
        small_authors(**{field: value})


def test_evaluation_snapshot_and_policy_seed_are_checked():
    with pytest.raises(ConfigError, match="snapshot"):
        EvalConfig(snapshot="middle")
    with pytest.raises(ConfigError, match="policy_seed"):
        EvalConfig(policy_seed=-1)


@pytest.mark.parametrize("agent", ["nominal", "robust-l2"])
def test_selection_keeps_the_best_snapshot_and_leaves_training_as_it_was(agent):
    plain = train(small_authors(agent=agent, max_updates=3))
    config = small_authors(agent=agent, max_updates=3, select_every=1, select_episodes=3)
    selecting = train(config)
    # the selection plays episodes of its own: training's episodes and weights are untouched
    assert plain.episodes == selecting.episodes
    assert all(torch.equal(v, selecting.agent.state_dict()[k]) for k, v in plain.agent.state_dict().items())
    selection = selecting.selection
    assert [u for u, _ in selection.scores] == [1, 2, 3]
    best_update, best_score = max(selection.scores, key=lambda s: s[1])
    assert (selection.best_update, selection.best_score) == (best_update, best_score)
    # the kept snapshot scores its recorded score again, on the selection's own episodes
    snapshot = ActorCritic.from_config(config)
    snapshot.load_state_dict(selection.best_state)
    episodes = evaluate(snapshot, EvalConfig(environment=selection_environment(config), episodes=3,
                                             env_seed=SELECT_ENV_SEED, attack=config.attack), config.env)
    assert np.mean([e.env_return for e in episodes]) == pytest.approx(best_score, abs=1e-9)


def test_selection_scores_under_the_runs_own_training_attack():
    assert selection_environment(small_authors()) == "nominal"
    assert selection_environment(small_authors(agent="robust-l1")) == "mas-l1"
    assert selection_environment(small_authors(agent="robust-l2", adversary="random-full")) == "random-full-l2"


def test_combination_names_give_their_settings_flags():
    flags = released.combination_flags("raw-ent0275-lr1e-4-16x128")
    assert flags == ("--ppo.advantage-normalization", "none", "--ppo.entropy-coef", "0.0275",
                     "--ppo.learning-rate", "1e-4", "--env.num-envs", "16", "--ppo.rollout-steps", "128")
    with pytest.raises(ValueError, match="lr9"):
        released.combination_flags("raw-ent0-lr9-4-16x128")
    assert len(released.combinations()) >= 8 and all(released.combination_flags(c) for c in released.combinations())


def test_every_job_of_the_plan_parses_as_a_valid_config():
    """Each training job's flags build a RunConfig the CLI accepts (so no make run fails on a typo)."""
    from study.cli import make_parser

    parser = make_parser()
    for spec in released.job_specs("results", "full"):
        args = vars(parser.parse_args(list(spec.train_argv)))
        values = {k: v for k, v in args.items() if k not in ("command", "results_dir", "no_progress", "init_from_receipt")}
        config = build_config(RunConfig, with_recipe(values), {"episodes": 15_000})
        assert config.profile == "released" and config.ppo.obs_norm_epsilon == 1e-2 and config.ppo.reward_scale == 1
        for argv in spec.eval_argvs:
            parser.parse_args(list(argv))


def test_rules_are_generated_with_the_standard_library_alone():
    out = subprocess.run([sys.executable, "-S", "-m", "study.plan", "experiment", "released", "R", "smoke"],
                         capture_output=True, text=True, check=True, cwd=released.__file__.rsplit("/study/", 1)[0]).stdout
    assert "R/released/receipts/train/released/nominal-seed0.json:" in out
    assert "--from $(authors_agent))" in out  # the authors' files come from the folder the user names
    for part in ("AGENT", "CALIBRATION", "ROBUST", "PAPER_LENGTH"):  # a receipt list per part, a make target each
        assert f"RELEASED_{part}_RECEIPTS := R/released/receipts/train/" in out
    assert dataclasses.is_dataclass(released.Arm)


def _episodes(arm, kind, seed, environment, mean, n=20, snapshot="final", policy_seed=0):
    import pandas as pd

    values = mean + np.linspace(-0.1, 0.1, n)
    return pd.DataFrame({"arm": arm, "kind": kind, "seed": seed, "snapshot": snapshot, "environment": environment,
                         "policy_seed": policy_seed, "episode": np.arange(1, n + 1), "return_scaled": values})


def test_calibration_gap_is_zero_for_the_released_agent_and_grows_with_the_distance():
    import pandas as pd

    from analysis.released import calibration

    fingerprints = dict(zip(calibration.FINGERPRINTS, (0.5, 0.31, 63.0, 0.59, 0.66)))
    runs = pd.DataFrame([
        {"arm": "released", "kind": "nominal", "seed": 0, **fingerprints},
        *[{"arm": "cal-near", "kind": "nominal", "seed": s, **{k: v * 1.1 for k, v in fingerprints.items()}} for s in (0, 1)],
        *[{"arm": "cal-far", "kind": "nominal", "seed": s, **{k: v * 3 for k, v in fingerprints.items()}} for s in (0, 1)],
    ])
    evaluation = pd.concat([_episodes("released", "nominal", 0, "nominal", 2.0), _episodes("released", "nominal", 0, "mas-l1", 1.0),
                            *[_episodes(arm, "nominal", s, env, level * factor) for arm, factor in (("cal-near", 1.1), ("cal-far", 3))
                              for s in (0, 1) for env, level in (("nominal", 2.0), ("mas-l1", 1.0))]])
    table = calibration.calibration_table(runs, evaluation).set_index("setting")
    assert table.loc["released", "gap"] == pytest.approx(0.0, abs=1e-12)
    assert table.loc["near", "gap"] == pytest.approx(np.log(1.1), rel=1e-9)
    assert table.loc["far", "gap"] == pytest.approx(np.log(3), rel=1e-9)
    # a critic of the wrong sign counts as 1,000 times off
    runs.loc[runs["arm"] == "cal-near", "fingerprint_v_s0_raw"] = -5.0
    worse = calibration.calibration_table(runs, evaluation).set_index("setting").loc["near", "gap"]
    assert worse == pytest.approx((6 * np.log(1.1) + np.log(1000)) / 7, rel=1e-9)


def test_selection_inflation_is_the_selection_score_minus_the_picked_snapshots_fresh_score():
    import pandas as pd

    from analysis.released import selection

    runs = pd.DataFrame([{"arm": "finetune", "kind": "robust-l1", "seed": s, "selection_best_return": 150.0 + 10 * s,
                          "selection_best_update": 100 + s} for s in (0, 1, 2)])
    evaluation = pd.concat([_episodes("finetune", "robust-l1", s, "mas-l1", level, snapshot=snap)
                            for s in (0, 1, 2) for snap, level in (("best", 1.0), ("final", 0.8))])
    row = selection.selection_table(runs, evaluation).iloc[0]
    assert row["selection_score"] == pytest.approx(1.6) and row["best_snapshot_fresh"] == pytest.approx(1.0)
    assert row["inflation"] == pytest.approx(0.6) and row["best_minus_final"] == pytest.approx(0.2)
    assert row["best_updates"] == "100 101 102"


def test_robust_arms_are_tested_against_their_controls_seed_by_seed():
    import pandas as pd

    from analysis.released import arms

    evaluation = pd.concat([_episodes("finetune", kind, s, env, level + 0.01 * s)
                            for s in range(7) for kind, env, level in (
                                ("robust-l1", "mas-l1", 1.5), ("nominal", "mas-l1", 0.8),
                                ("robust-l1", "nominal", 2.0), ("nominal", "nominal", 2.0))])
    tests = arms.robust_tests(evaluation, None).set_index(["kind", "environment"])
    attacked = tests.loc[("robust-l1", "mas-l1")]
    assert attacked["p"] == pytest.approx(2 / 3432) and attacked["verdict"] == "holds: robust agent more robust"
    assert ("robust-l1", "nominal") not in tests.index  # held against the released agent, not evaluated here
    # three seeds a side cannot reach p < 0.05 (smallest p 0.1): the episodes speak for these agents only
    few = evaluation[evaluation["seed"] < 3]
    row = arms.robust_tests(few, None).set_index(["kind", "environment"]).loc[("robust-l1", "mas-l1")]
    assert row["p"] == pytest.approx(0.1) and row["verdict"].startswith("cannot tell over seeds: these robust agents better")


def test_the_fine_tuned_agents_unattacked_are_held_against_the_released_agent_not_the_collapsed_control():
    import pandas as pd

    from analysis.released import arms

    def evaluation(robust_level):
        return pd.concat([_episodes("finetune", "robust-l1", s, "nominal", robust_level + 0.01 * s) for s in range(3)]
                         + [_episodes("finetune", "nominal", s, "nominal", -1.0 + 0.01 * s) for s in range(3)]
                         + [_episodes("released", "nominal", 0, "nominal", 2.0 + 0.01 * ps, policy_seed=ps)
                            for ps in range(7)])

    kept = arms.robust_tests(evaluation(2.0), None).set_index(["kind", "environment"]).loc[("robust-l1", "nominal")]
    assert kept["control"] == "released agent" and kept["control_unit"] == "policy seeds"
    assert kept["control_seeds"] == 7 and kept["control_mean"] == pytest.approx(2.03)
    assert kept["difference"] == pytest.approx(2.01 - 2.03)  # not +3.0, the distance to the collapsed control
    assert kept["test"].startswith("Welch") and kept["p"] > 0.05
    # read as "no loss": the interval of the difference stays above -0.3, the smallest effect that matters
    assert -0.3 < kept["ci_low"] < kept["difference"] < kept["ci_high"] and kept["verdict"].startswith("holds (")
    # a fine-tuned agent that lost half a point is worse than the agent it came from, over 3 seeds
    lost = arms.robust_tests(evaluation(1.5), None).set_index(["kind", "environment"]).loc[("robust-l1", "nominal")]
    assert lost["p"] < 0.05 and lost["ci_high"] < -0.3 and lost["verdict"].startswith("does not hold (")


def test_best_snapshots_are_tested_against_their_controls_best_snapshots():
    import pandas as pd

    from analysis.released import arms

    # final agents: robust ahead of a collapsed control; best snapshots: the control ahead
    evaluation = pd.concat([_episodes(arm, kind, s, "mas-l1", level + 0.01 * s, snapshot=snapshot)
                            for s in range(3) for snapshot, arm, kind, level in (
                                ("final", "finetune", "robust-l1", 1.0), ("final", "finetune", "nominal", -3.0),
                                ("best", "finetune", "robust-l1", 1.2), ("best", "finetune", "nominal", 1.5),
                                ("final", "fitted", "robust-l1", 1.0), ("best", "fitted", "robust-l1", 1.2),
                                ("final", "cal-x", "nominal", 0.5))])
    final = arms.robust_tests(evaluation, "x", "final").set_index(["arm", "kind", "environment"])
    best = arms.robust_tests(evaluation, "x", "best").set_index(["arm", "kind", "environment"])
    assert final.loc[("finetune", "robust-l1", "mas-l1"), "difference"] == pytest.approx(4.0)
    assert best.loc[("finetune", "robust-l1", "mas-l1"), "difference"] == pytest.approx(-0.3)
    assert set(best["snapshot"]) == {"best"} and set(final["snapshot"]) == {"final"}
    # the fitted arm's control (a calibration setting) kept no best snapshot: no best-snapshot row for it
    assert ("fitted", "robust-l1", "mas-l1") not in best.index
    assert (final.reset_index()["control"] == "cal-x/nominal").any()


def test_training_curves_name_where_each_arm_peaks_and_where_it_ends():
    import pandas as pd

    from analysis.released import arms

    def run(arm, kind, seed, curve):
        return pd.DataFrame({"arm": arm, "kind": kind, "seed": seed, "episode": np.arange(1, len(curve) + 1),
                             "return_scaled": curve})

    rise_and_fall = np.concatenate([np.full(300, 2.0), np.full(300, -1.0)])  # peaks, then collapses
    train = pd.concat([run("fitted-paper-length", "nominal", s, rise_and_fall + 0.1 * s) for s in range(3)]
                      + [run("fitted", "robust-l1", s, np.full(200, 0.5)) for s in range(2)]
                      + [run("cal-x", "nominal", s, np.full(250, 1.5)) for s in range(2)]
                      + [run("cal-y", "nominal", 0, np.full(250, 9.0))])
    table = arms.curves_table(arms.arm_curves(train, "x")).set_index(["arm", "kind"])
    collapsed = table.loc[("fitted-paper-length", "nominal")]
    # the 100-episode window ending at episode 100..300 holds only the plateau: the first such is the peak
    assert collapsed["peak_level"] == pytest.approx(2.1) and collapsed["peak_episode"] == 100
    # it converges only to its fall: once its window has left the plateau (stats.convergence_episode)
    assert collapsed["final_level"] == pytest.approx(-0.9) and 300 < collapsed["convergence_episode"] <= 400
    # the fitted arm's nominal curve is its control's (setting x), not another calibration setting's
    assert table.loc[("fitted", "nominal"), "final_level"] == pytest.approx(1.5)
    assert table.loc[("fitted", "nominal"), "seeds"] == 2 and table.loc[("fitted", "robust-l1"), "episodes"] == 200


def test_an_interval_is_seeded_by_its_cell_not_by_its_position_in_the_table():
    """Each CI's bootstrap seed comes from the cell's names (stats.stable_seed): a cell's interval is the
    same whether or not the cells before it are in the table."""
    import pandas as pd

    from analysis.released.agent import released_agent_table
    from analysis.released.arms import arms_table

    rng = np.random.default_rng(0)
    def noisy(frame):
        return frame.assign(return_scaled=frame["return_scaled"] + rng.normal(0, 0.5, len(frame)))
    agent = pd.concat([noisy(_episodes(released.RELEASED, "nominal", 0, env, mean, policy_seed=p))
                       for env, mean in (("nominal", 2.0), ("mas-l1", 0.8), ("mas-l2", 0.4)) for p in range(3)])
    whole = released_agent_table(agent, None).set_index("environment")
    part = released_agent_table(agent[agent["environment"] != "nominal"], None).set_index("environment")
    pd.testing.assert_frame_equal(whole.loc[part.index], part)
    arms = pd.concat([_episodes(arm, kind, seed, "mas-l1", 1.0 + 0.3 * seed + (arm == "fitted"))
                      for arm in ("finetune", "fitted") for kind in ("nominal", "robust-l1") for seed in range(6)])
    whole = arms_table(arms).set_index(["arm", "kind"])
    part = arms_table(arms[arms["arm"] == "fitted"]).set_index(["arm", "kind"])
    pd.testing.assert_frame_equal(whole.loc[part.index], part)
