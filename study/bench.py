"""Throughput in environment steps per second, measured in one process on this machine.

Raw stepping with random actions is the ceiling (through the study's vector, with its
Python-float LunarLander step and with gymnasium's own, and through gymnasium's SyncVectorEnv);
training (rollout, attack, PPO update, logging excluded) is reported against it, for the study's
agent (recipe authors-head, the defaults) and for the authors' whole agent (recipe authors),
whose update dominates its time; both also with autograd's backward instead of the hand-written gradient (`--ppo.gradients autograd`, the same
bits), whose speed-up they show, and with the fast update path (`--ppo.update-path fast`, other last
bits: study/fast_update.py), nominal and robust-l1 for the authors' agent, nominal and robust-l2 for
the study's; and the learned adversary's training (study/adversary_training.py) with the shares of its
time in the environments and in its victim's forward passes; and LAS's evaluation with the fast and the
exact virtual copy (study/las.py) beside MAS's; and the machine's own speed per core before and after
(`machine_probe`, also `python -m study bench --probe`, which measures nothing else). Measurements are interleaved in several short rounds (raw,
nominal, robust-l1, robust-l2, nominal with autograd, authors, authors with autograd, raw, ...)
so that a drift of the machine's speed hits every figure alike; each ratio is taken within a
round and reported as its median and range over the rounds. Results are written to
`<results>/bench.json`.
"""

from __future__ import annotations

import dataclasses
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from study.config import ConfigError, RunConfig
from study.envs import LanderVector, make_gymnasium_vector_env, make_vector_env
from study.atomic import write_json_atomic


class _Enough(Exception):
    pass


def machine_probe(calls: int = 5000) -> dict[str, float]:
    """CPU microseconds per call of the two operations the authors' recipe's update is made of: a
    64 x 128 x 128 float32 product (numpy's BLAS on one thread, as study/fast_update.py pins it) and
    a tanh over 64 x 128. CPU time, not wall time: a process that waits for a core does not count,
    so the figure is the machine's speed per core while it runs (what the rest of the machine does to
    the cache and the host to the virtual core), not a share of it."""
    from threadpoolctl import threadpool_limits

    rng = np.random.default_rng(0)
    x, w = rng.standard_normal((64, 128), dtype=np.float32), rng.standard_normal((128, 128), dtype=np.float32)
    out = np.empty((64, 128), dtype=np.float32)
    probe = {}
    with threadpool_limits(1, user_api="blas"):
        for name, call in (("blas_64x128x128_us", lambda: np.dot(x, w.T, out=out)),
                           ("tanh_64x128_us", lambda: np.tanh(x, out=out))):
            for _ in range(calls // 10):  # warm
                call()
            start = time.process_time()
            for _ in range(calls):
                call()
            probe[name] = round((time.process_time() - start) / calls * 1e6, 2)
    return probe


def raw_env_steps_per_s(config: RunConfig, steps: int, gymnasium: bool = False) -> float:
    """Random actions through the study's vector (LanderVector, with config.env's lander step) or
    gymnasium's SyncVectorEnv."""
    envs = (make_gymnasium_vector_env if gymnasium else make_vector_env)(config.env)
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


class _TimedLanderVector(LanderVector):
    """The study's vector, counting the seconds spent in its step (the environment's own work)."""

    seconds = 0.0

    def step(self, actions, skip=None):
        start = time.perf_counter()
        try:
            return super().step(actions, skip)
        finally:
            _TimedLanderVector.seconds += time.perf_counter() - start


def training_steps_per_s(config: RunConfig, steps: int) -> tuple[float, float]:
    """Steps per second of `train` over its first `steps` environment steps, updates included,
    and the same without the time spent stepping the environments (what the training code costs)."""
    import study.train
    from study.train import train

    marks: list[tuple[int, float, float]] = []

    def on_episodes(_, env_steps):
        marks.append((env_steps, time.perf_counter(), _TimedLanderVector.seconds))
        if env_steps >= steps:
            raise _Enough

    study.train.make_vector_env = lambda env_config: _TimedLanderVector(env_config.env_id, env_config.num_envs,
                                                                        lander_step=env_config.lander_step)
    try:
        train(config, on_episodes)
    except _Enough:
        pass
    finally:
        study.train.make_vector_env = make_vector_env
    (first_steps, first_time, first_env), (last_steps, last_time, last_env) = marks[0], marks[-1]
    seconds = last_time - first_time
    return (last_steps - first_steps) / seconds, (last_steps - first_steps) / (seconds - (last_env - first_env))


class _TimedVictim:
    """A frozen victim whose forward passes are timed (the learned adversary's rollout makes one a step)."""

    seconds = 0.0

    def __init__(self, agent):
        self._distribution = agent.frozen_distribution()

    def distribution(self, obs):
        start = time.perf_counter()
        try:
            return self._distribution(obs)
        finally:
            _TimedVictim.seconds += time.perf_counter() - start


def adversary_steps_per_s(steps: int) -> dict[str, float]:
    """The learned adversary's training (study/adversary_training.py, its recipe) against a fresh victim of the
    study's recipe over its first `steps` environment steps: steps per second, and the shares of its time
    spent stepping the environments and in the victim's forward passes (the rest: its own rollout and update)."""
    import study.adversary_training
    from study.adversary_training import train_adversary
    from study.agent import ActorCritic
    from study.config import ADVERSARY_RECIPE, AdversaryConfig, build_config

    marks: list[tuple[int, float, float, float]] = []

    def on_episodes(_, env_steps):
        marks.append((env_steps, time.perf_counter(), _TimedLanderVector.seconds, _TimedVictim.seconds))
        if env_steps >= steps:
            raise _Enough

    torch.manual_seed(0)
    victim = _TimedVictim(ActorCritic.from_config(RunConfig()))
    config = build_config(AdversaryConfig, {**ADVERSARY_RECIPE, "env_steps": 10**9})
    study.adversary_training.make_vector_env = lambda env_config: _TimedLanderVector(
        env_config.env_id, env_config.num_envs, lander_step=env_config.lander_step)
    try:
        train_adversary(config, victim, on_episodes)
    except _Enough:
        pass
    finally:
        study.adversary_training.make_vector_env = make_vector_env
    (first_steps, first_time, first_env, first_victim), (last_steps, last_time, last_env, last_victim) = marks[0], marks[-1]
    seconds = last_time - first_time
    return {"whole": (last_steps - first_steps) / seconds, "env_share": (last_env - first_env) / seconds,
            "victim_share": (last_victim - first_victim) / seconds}


def evaluation_seconds_per_step(environment: str, episodes: int, las_rollout: str = "fast") -> float:
    """Seconds per real environment step of an evaluation (study.evaluate, one environment per episode)
    of a fresh agent of the study's recipe in `environment`: LAS's virtual copy and planning included."""
    from study.agent import ActorCritic
    from study.config import EvalConfig
    from study.evaluate import evaluate

    torch.manual_seed(0)
    agent = ActorCritic.from_config(RunConfig())
    config = EvalConfig(environment=environment, episodes=episodes, num_envs=episodes, las_rollout=las_rollout)
    start = time.perf_counter()
    steps = sum(episode.length for episode in evaluate(agent, config))
    return (time.perf_counter() - start) / steps


LAS_BENCH = "las-h10-b3-l2"
"""the LAS setting the bench times: the authors' default H, their boxplot's smallest budget"""


def _recipe(name: str, agent: str, **flags) -> RunConfig:
    from study.config import build_config, with_recipe

    return build_config(RunConfig, with_recipe({"recipe": name, "agent": agent, "episodes": 10**9, **flags}))


def _spread(values: list[float], digits: int = 3) -> dict:
    return {"median": round(statistics.median(values), digits), "min": round(min(values), digits),
            "max": round(max(values), digits)}


def run_bench(steps: int, results_dir: Path, rounds: int = 3) -> dict:
    """`rounds` interleaved rounds of every measurement, `steps` environment steps each."""
    torch.set_num_threads(1)
    configs = {"nominal": RunConfig(agent="nominal", episodes=10**9),
               "robust_l1": RunConfig(agent="robust-l1", episodes=10**9),
               "robust_l2": RunConfig(agent="robust-l2", episodes=10**9),
               "nominal_autograd": _recipe("authors-head", "nominal", **{"ppo.gradients": "autograd"}),
               "authors_nominal": _recipe("authors", "nominal"),
               "authors_autograd_nominal": _recipe("authors", "nominal", **{"ppo.gradients": "autograd"}),
               "authors_fast_nominal": _recipe("authors", "nominal", **{"ppo.update_path": "fast"}),
               "authors_robust_l1": _recipe("authors", "robust-l1"),
               "authors_fast_robust_l1": _recipe("authors", "robust-l1", **{"ppo.update_path": "fast"}),
               "nominal_fast": _recipe("authors-head", "nominal", **{"ppo.update_path": "fast"}),
               "robust_l2_fast": _recipe("authors-head", "robust-l2", **{"ppo.update_path": "fast"})}
    # a rate is measured between the ends of two rollouts, so a measurement spans two at least
    least = 2 * max(config.ppo.rollout_steps * config.env.num_envs for config in configs.values())
    if steps < least or rounds < 1:
        raise ConfigError(f"--steps must be at least {least:,} (two rollouts of every recipe) and --rounds at "
                          f"least 1, got --steps {steps:,} --rounds {rounds}")
    gymnasium_step = dataclasses.replace(configs["nominal"], env=dataclasses.replace(
        configs["nominal"].env, lander_step="gymnasium"))
    probes = [machine_probe()]  # the machine's speed per core, before and after (it drifts: docs/performance.md)
    measured: dict[str, list[float]] = {key: [] for key in ("raw", "raw_gymnasium_step", "raw_gymnasium", *configs)}
    outside_env = {key: [] for key in configs}  # steps per second of training's own time
    adversary: dict[str, list[float]] = {"whole": [], "env_share": [], "victim_share": []}
    evaluation: dict[str, list[float]] = {"mas": [], "las_fast": [], "las_exact": []}  # seconds per step
    for _ in range(rounds):
        evaluation["mas"].append(evaluation_seconds_per_step("mas-l2", 16))
        evaluation["las_fast"].append(evaluation_seconds_per_step(LAS_BENCH, 16))
        evaluation["las_exact"].append(evaluation_seconds_per_step(LAS_BENCH, 2, las_rollout="exact"))
        for key, value in adversary_steps_per_s(steps).items():
            adversary[key].append(value)
        measured["raw"].append(raw_env_steps_per_s(configs["nominal"], steps))
        measured["raw_gymnasium_step"].append(raw_env_steps_per_s(gymnasium_step, steps))
        measured["raw_gymnasium"].append(raw_env_steps_per_s(configs["nominal"], steps, gymnasium=True))
        for key, config in configs.items():
            whole, own = training_steps_per_s(config, steps)
            measured[key].append(whole)
            outside_env[key].append(own)
    per_round = list(zip(*measured.values()))
    keys = list(measured)
    ratio = lambda a, b: [r[keys.index(a)] / r[keys.index(b)] for r in per_round]  # noqa: E731
    numbers = {
        "raw_env_steps_per_s": _spread(measured["raw"], 0),
        "raw_env_gymnasium_step_steps_per_s": _spread(measured["raw_gymnasium_step"], 0),
        "raw_gymnasium_sync_env_steps_per_s": _spread(measured["raw_gymnasium"], 0),
        "train_nominal_steps_per_s": _spread(measured["nominal"], 0),
        "train_robust_l1_steps_per_s": _spread(measured["robust_l1"], 0),
        "train_robust_l2_steps_per_s": _spread(measured["robust_l2"], 0),
        "train_nominal_vs_raw_env": _spread(ratio("nominal", "raw")),
        # against the study's vector stepping with gymnasium's own LunarLander.step (as before study/lander.py)
        "train_nominal_vs_raw_env_gymnasium_step": _spread(ratio("nominal", "raw_gymnasium_step")),
        "train_nominal_vs_raw_gymnasium_env": _spread(ratio("nominal", "raw_gymnasium")),
        "train_robust_vs_nominal_cost": _spread(ratio("nominal", "robust_l2")),
        "train_robust_l1_vs_nominal_cost": _spread(ratio("nominal", "robust_l1")),
        # Attacked actions fire the engines more, so the environment itself steps slower under the
        # attack; these two split the robust cost into the environment's part and the code's.
        "env_stepping_in_robust_l2_vs_nominal_cost": _spread(
            [(1 / r - 1 / ro) / (1 / n - 1 / no) for n, no, r, ro in zip(
                measured["nominal"], outside_env["nominal"], measured["robust_l2"], outside_env["robust_l2"])]),
        "train_robust_l2_vs_nominal_cost_outside_env": _spread(
            [n / r for n, r in zip(outside_env["nominal"], outside_env["robust_l2"])]),
        # The environments step slower inside training than under the raw measurement's uniform
        # actions; the second figure is the ratio the training code alone would give.
        "env_stepping_in_nominal_training_vs_raw_cost": _spread(
            [(1 / n - 1 / no) * raw for n, no, raw in zip(measured["nominal"], outside_env["nominal"], measured["raw"])]),
        "train_nominal_vs_raw_env_at_raw_env_speed": _spread(
            [1 / (1 + raw / no) for no, raw in zip(outside_env["nominal"], measured["raw"])]),
        "train_nominal_autograd_steps_per_s": _spread(measured["nominal_autograd"], 0),
        "train_nominal_manual_gradients_speedup": _spread(ratio("nominal", "nominal_autograd")),
        "train_authors_nominal_steps_per_s": _spread(measured["authors_nominal"], 0),
        "train_authors_autograd_nominal_steps_per_s": _spread(measured["authors_autograd_nominal"], 0),
        "train_authors_manual_gradients_speedup": _spread(ratio("authors_nominal", "authors_autograd_nominal")),
        # --ppo.update-path fast (study/fast_update.py): the goal is 2.0 times the default and 5,000 steps/s
        "train_authors_fast_nominal_steps_per_s": _spread(measured["authors_fast_nominal"], 0),
        "train_authors_fast_path_speedup": _spread(ratio("authors_fast_nominal", "authors_nominal")),
        "train_authors_robust_l1_steps_per_s": _spread(measured["authors_robust_l1"], 0),
        "train_authors_fast_robust_l1_steps_per_s": _spread(measured["authors_fast_robust_l1"], 0),
        "train_authors_fast_path_robust_l1_speedup": _spread(ratio("authors_fast_robust_l1", "authors_robust_l1")),
        # the same path on the study's own recipe (minibatch 1,024: its update was never the bottleneck)
        "train_nominal_fast_vs_raw_env": _spread(ratio("nominal_fast", "raw")),
        "train_robust_l2_fast_vs_nominal_fast_cost": _spread(ratio("nominal_fast", "robust_l2_fast")),
        # the learned adversary (study/adversary_training.py) against a victim of the study's recipe: its
        # steps per second and where its time goes (the rest is its own rollout and PPO update)
        "train_adversary_steps_per_s": _spread(adversary["whole"], 0),
        "train_adversary_vs_nominal_fast": _spread([a / n for a, n in zip(adversary["whole"], measured["nominal_fast"])]),
        "train_adversary_env_share": _spread(adversary["env_share"]),
        "train_adversary_victim_forward_share": _spread(adversary["victim_share"]),
        # LAS in the evaluation (study/las.py, LAS_BENCH) against MAS's, per real step of 16 episodes of a fresh
        # agent (about 100 steps long): the fast virtual copy costs the same at every step; the exact replay's
        # cost grows with the step's index (T^2 / 2 an episode), so its figure holds for episodes this short only
        "eval_mas_ms_per_step": _spread([1000 * s for s in evaluation["mas"]]),
        "eval_las_fast_ms_per_step": _spread([1000 * s for s in evaluation["las_fast"]]),
        "eval_las_fast_vs_mas_cost": _spread([f / m for f, m in zip(evaluation["las_fast"], evaluation["mas"])]),
        "eval_las_exact_vs_fast_cost_short_episodes": _spread(
            [e / f for e, f in zip(evaluation["las_exact"], evaluation["las_fast"])]),
    }
    probes.append(machine_probe())
    numbers.update({f"machine_probe_{key}": _spread([probe[key] for probe in probes], 2) for key in probes[0]})
    path = Path(results_dir) / "bench.json"
    write_json_atomic(path, {**numbers, "num_envs": configs["nominal"].env.num_envs, "steps_per_measurement": steps,
                             "rounds": rounds, "machine": platform.machine(), "torch_threads": 1})
    for key, value in numbers.items():
        print(f"{key:38s} median {value['median']:>10,}  range [{value['min']:,} .. {value['max']:,}]")
    print(f"written to {path}")
    return numbers
