"""Attack an agent this repository did not train: a stable-baselines3 Gaussian policy as a GaussianPolicy.

The attack and the evaluation only need `distribution(obs) -> (mean, std)` of the policy at raw
observations (study.adversarial.GaussianPolicy). This adapter reads both from an SB3 model's
`policy.get_distribution`, so `study.evaluate.evaluate(SB3Policy(model), EvalConfig(environment=
"mas-l1"))` measures an SB3 agent's MAS robustness exactly as this study measures its own. An
agent trained on normalised observations (VecNormalize) must be given that normaliser.
Needs the optional extra: `pip install -e '.[sb3]'`.
"""

from __future__ import annotations

import numpy as np
import torch


class SB3Policy:
    """Gaussian policy of a stable-baselines3 model (PPO, A2C, ...) with a diagonal Gaussian action distribution."""

    def __init__(self, model, obs_normalizer=None):
        from stable_baselines3.common.distributions import DiagGaussianDistribution

        self.policy = model.policy if hasattr(model, "policy") else model
        self.obs_normalizer = obs_normalizer
        """optional: a VecNormalize whose `normalize_obs` the model was trained with"""
        if not isinstance(self.policy.action_dist, DiagGaussianDistribution):
            raise ValueError(f"the MAS attack needs a diagonal Gaussian policy, this one has "
                             f"{type(self.policy.action_dist).__name__}")
        self.policy.set_training_mode(False)

    @torch.no_grad()
    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw observations (n, obs) -> Gaussian mean (n, act) and std (n, act), float32 on the CPU."""
        array = np.asarray(obs, dtype=np.float32)
        if self.obs_normalizer is not None:
            array = self.obs_normalizer.normalize_obs(array)
        tensor, _ = self.policy.obs_to_tensor(array)
        gaussian = self.policy.get_distribution(tensor).distribution
        return gaussian.mean.float().cpu(), gaussian.stddev.float().cpu()
