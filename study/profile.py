"""Where a training run's time goes, by phase: `python -m study.profile` (docs/performance.md).

A few PPO updates of one recipe are trained in this process with a timer around each phase's
function: the environments' step, the attack (the adversarial wrapper's step less the step inside
it), the policy's forward passes while acting, and the update's minibatch loop, split into the
networks' forward passes, the loss and its gradient, the optimizer step and the rest (shuffling,
gathering, statistics). What no timer covers (the rollout's bookkeeping: buffers, GAE, episode
records) is the remainder. The timers cost about 0.2 us a call, about 2% of an update here.
`--clock cpu` times the process's CPU time instead of the wall clock, so that a profile taken beside
running jobs counts only this process's work (a phase waiting for a core does not count).
"""

from __future__ import annotations

import argparse
import time
from contextlib import ExitStack
from unittest import mock

import torch

import study.backprop
import study.fast_update
from study.adversarial import AdversarialVectorEnv
from study.agent import ActorCritic
from study.config import RunConfig, build_config, with_recipe
from study.envs import LanderVector
from study.optim import FlatAdam

PHASES = ("env step", "attack", "policy forward (acting)", "update: networks' forward",
          "update: loss and gradient", "update: optimizer step", "update: shuffle, gather, statistics")


class _Clock:
    """Seconds per phase; `wrap` times a function, nested phases subtracted from their callers."""

    def __init__(self, timer=time.perf_counter):
        self.timer = timer
        self.seconds = dict.fromkeys(PHASES, 0.0)
        self._stack: list[list[float]] = []

    def wrap(self, phase: str, function):
        clock = self

        def timed(*args, **kwargs):
            clock._stack.append([clock.timer(), 0.0])
            try:
                return function(*args, **kwargs)
            finally:
                start, inner = clock._stack.pop()
                spent = clock.timer() - start
                clock.seconds[phase] += spent - inner
                if clock._stack:
                    clock._stack[-1][1] += spent
        return timed


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def profile_training(config: RunConfig, clock_name: str = "wall") -> tuple[dict[str, float], float, int]:
    """Train `config` (its max_updates bound the run) with every phase timed on `clock_name`
    (CLOCKS): (seconds per phase, the run's seconds on that clock, its env steps)."""
    from study.ppo import ppo_update
    from study.train import train
    import study.train

    clock = _Clock(CLOCKS[clock_name])
    patches = [
        mock.patch.object(LanderVector, "step", clock.wrap("env step", LanderVector.step)),
        mock.patch.object(AdversarialVectorEnv, "step_with_distribution",
                          clock.wrap("attack", AdversarialVectorEnv.step_with_distribution)),
        *(mock.patch.object(ActorCritic, name, clock.wrap("policy forward (acting)", getattr(ActorCritic, name)))
          for name in ("policy_mean", "mean_and_value", "value")),
        mock.patch.object(study.train, "ppo_update", clock.wrap("update: shuffle, gather, statistics", ppo_update)),
        mock.patch.object(study.fast_update.FastUpdate, "__call__",
                          clock.wrap("update: shuffle, gather, statistics", study.fast_update.FastUpdate.__call__)),
        mock.patch.object(study.backprop, "ppo_loss_gradients",
                          clock.wrap("update: loss and gradient", study.backprop.ppo_loss_gradients)),
        mock.patch.object(study.fast_update.FastUpdate, "_minibatch_step",
                          clock.wrap("update: loss and gradient", study.fast_update.FastUpdate._minibatch_step)),
        mock.patch.object(study.backprop, "_forward", clock.wrap("update: networks' forward", study.backprop._forward)),
        mock.patch.object(study.fast_update._Layer, "forward",
                          clock.wrap("update: networks' forward", study.fast_update._Layer.forward)),
        mock.patch.object(FlatAdam, "step", clock.wrap("update: optimizer step", FlatAdam.step)),
        mock.patch.object(study.fast_update.FastUpdate, "_adam_step",
                          clock.wrap("update: optimizer step", study.fast_update.FastUpdate._adam_step)),
    ]
    # ppo.py imported ppo_loss_gradients by name: time it there
    import study.ppo
    patches.append(mock.patch.object(study.ppo, "ppo_loss_gradients",
                                     clock.wrap("update: loss and gradient", study.backprop.ppo_loss_gradients)))
    with ExitStack() as stack:
        for patch in patches:
            stack.enter_context(patch)
        start = clock.timer()
        result = train(config)
        total = clock.timer() - start
    return clock.seconds, total, result.env_steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m study.profile", description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["nominal", "robust-l1"], help="agent kinds to profile")
    parser.add_argument("--updates", type=int, default=10, help="PPO updates per profile")
    parser.add_argument("--paths", nargs="+", default=["reference", "fast"], help="ppo.update_path values")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                        help="time the wall clock, or this process's CPU time (for a profile beside running jobs)")
    parser.add_argument("--flags", default="", help="train flags of the recipe (default: the fitted authors' recipe, 16 x 128)")
    args = parser.parse_args(argv)
    from study.cli import make_parser
    from study.released import CHAINERRL, combination_flags

    flags = args.flags.split() or [*CHAINERRL, *combination_flags("raw-ent0-lr3e-4-16x128")]
    torch.set_num_threads(1)
    print(f"recipe flags: {' '.join(flags)}; {args.updates} updates each; {args.clock} clock")
    for agent in args.agents:
        for path in args.paths:
            parsed = make_parser().parse_args(["train", "--agent", agent, *flags, "--ppo.update-path", path,
                                               "--max-updates", str(args.updates), "--episodes", str(10**9)])
            values = {k: v for k, v in vars(parsed).items()
                      if k not in ("command", "results_dir", "no_progress", "init_from_receipt", "source", "allow_dirty")}
            config = build_config(RunConfig, with_recipe(values))
            seconds, total, steps = profile_training(config, args.clock)
            print(f"\n{agent}, update path {path}: {steps:,} steps in {total:.2f} s ({steps / total:,.0f} steps/s)")
            rest = total - sum(seconds.values())
            for phase, spent in [*seconds.items(), ("rollout bookkeeping (untimed rest)", rest)]:
                print(f"  {phase:38s} {spent:7.2f} s {100 * spent / total:5.1f}%  {1e6 * spent / steps:6.1f} us/step")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
