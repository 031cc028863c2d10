"""What can be compared between a trained agent and the authors' released one without running it:
its policy std, its critic's V(s0) in raw reward units and the size of Adam's second moments.

These are the fingerprints the calibration of `--recipe authors` holds against the released
checkpoint (docs/method.md, "The authors' released agent"); their returns come from evaluation.
"""

from __future__ import annotations

import numpy as np
import torch

from study.config import FINGERPRINT_START_SEEDS, RunConfig
from study.envs import make_vector_env


def start_observations(config: RunConfig) -> np.ndarray:
    """(100, obs) first observations of the evaluation's environment seeds."""
    envs = make_vector_env(config.env, len(FINGERPRINT_START_SEEDS))
    obs, _ = envs.reset(seed=list(FINGERPRINT_START_SEEDS))
    envs.close()
    return obs


def _flat_offsets(agent) -> dict[str, tuple[int, int]]:
    """parameter name -> (start, end) in FlatAdam's flat buffer (ActorCritic.parameters() order)."""
    offsets, start = {}, 0
    for name, parameter in agent.named_parameters():
        offsets[name] = (start, start + parameter.numel())
        start += parameter.numel()
    return offsets


@torch.no_grad()
def fingerprint(agent, optimizer_state: dict | None, config: RunConfig) -> dict[str, float]:
    """fingerprint_* metrics: policy std per action dimension, mean V(s0) / reward_scale, and
    sqrt(Adam's uncorrected second moment) of the std parameter and of the two output biases."""
    out = {f"fingerprint_policy_std_{i}": float(s) for i, s in enumerate(agent.gaussian_log_std().exp())}
    obs = torch.from_numpy(start_observations(config))
    out["fingerprint_v_s0_raw"] = float(agent.value(agent.normalizer(obs)).mean()) / config.ppo.reward_scale
    if optimizer_state is not None:
        offsets = _flat_offsets(agent)
        sqrt_v = optimizer_state["exp_avg_sq"].sqrt()
        std_param = "var_param" if agent.policy_head == "tanh-softplus" else "log_std"
        for label, name in (("std_param", std_param), ("mean_bias", "mean_head.bias"), ("value_bias", "value_head.bias")):
            start, end = offsets[name]
            for i, value in enumerate(sqrt_v[start:end]):
                out[f"fingerprint_adam_sqrt_v_{label}_{i}"] = float(value)
    return out
