"""The PPO actor-critic: a shared tanh trunk, a Gaussian actor head, a value head.

The observation normaliser lives inside the module (as buffers), so saved weights carry it and
a policy loaded back from the store acts exactly like the one that was trained.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


class ObservationNormalizer(nn.Module):
    """Running mean and variance of observations (parallel Welford), applied as clip((x - mu) / sigma)."""

    def __init__(self, size: int, clip: float, epsilon: float = 1e-8):
        super().__init__()
        self.clip = clip
        self.epsilon = epsilon
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(epsilon, dtype=torch.float64))
        self._refresh()

    def _refresh(self) -> None:
        # float32 copies so the per-step normalisation is one subtract, one multiply, one clamp.
        self._mean32 = self.mean.float()
        self._inv_std32 = (self.var + self.epsilon).rsqrt().float()

    @torch.no_grad()
    def update(self, batch: np.ndarray) -> None:
        """batch: (n, size) raw observations."""
        batch = np.asarray(batch, dtype=np.float64)
        n = batch.shape[0]
        batch_mean = batch.mean(axis=0)
        batch_var = batch.var(axis=0)
        mean, var, count = self.mean.numpy(), self.var.numpy(), float(self.count)
        total = count + n
        delta = batch_mean - mean
        new_mean = mean + delta * (n / total)
        m2 = var * count + batch_var * n + delta**2 * (count * n / total)
        self.mean.copy_(torch.from_numpy(new_mean))
        self.var.copy_(torch.from_numpy(m2 / total))
        self.count.fill_(total)
        self._refresh()

    def _load_from_state_dict(self, *args, **kwargs):
        super()._load_from_state_dict(*args, **kwargs)
        self._refresh()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return ((obs - self._mean32) * self._inv_std32).clamp_(-self.clip, self.clip)


def _orthogonal(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class ActorCritic(nn.Module):
    """pi(a|s) = N(mu(s), diag(sigma)^2) with a learned state-independent sigma; V(s) from the same trunk."""

    def __init__(self, obs_size: int, action_size: int, hidden_sizes: tuple[int, ...],
                 obs_clip: float, init_log_std: float):
        super().__init__()
        self.normalizer = ObservationNormalizer(obs_size, obs_clip)
        layers: list[nn.Module] = []
        width = obs_size
        for hidden in hidden_sizes:
            layers += [_orthogonal(nn.Linear(width, hidden), math.sqrt(2.0)), nn.Tanh()]
            width = hidden
        self.trunk = nn.Sequential(*layers)
        self.mean_head = _orthogonal(nn.Linear(width, action_size), 0.01)
        self.value_head = _orthogonal(nn.Linear(width, 1), 1.0)
        self.log_std = nn.Parameter(torch.full((action_size,), float(init_log_std)))

    @classmethod
    def from_config(cls, config, obs_size: int = 8, action_size: int = 2) -> "ActorCritic":
        ppo = config.ppo
        return cls(obs_size, action_size, tuple(ppo.hidden_sizes), ppo.obs_clip, ppo.init_log_std)

    def heads(self, normalized_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """normalized_obs (n, obs) -> Gaussian mean (n, act), std (act,), value (n,)."""
        hidden = self.trunk(normalized_obs)
        return self.mean_head(hidden), self.log_std.exp(), self.value_head(hidden).squeeze(-1)

    @torch.no_grad()
    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw observations (n, obs) -> Gaussian mean (n, act) and std (act,): what an attacker needs."""
        hidden = self.trunk(self.normalizer(obs))
        return self.mean_head(hidden), self.log_std.exp()

    @torch.no_grad()
    def act(self, obs: np.ndarray, *, deterministic: bool = False,
            generator: torch.Generator | None = None) -> np.ndarray:
        """Raw observations (n, obs) -> actions (n, act) as float32 numpy, unclipped."""
        mean, std = self.distribution(torch.as_tensor(obs, dtype=torch.float32))
        if deterministic:
            return mean.numpy()
        return (mean + std * torch.randn(mean.shape, generator=generator)).numpy()


def gaussian_log_prob(action: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Sum over action dimensions of log N(a; mu, sigma); (n, act) -> (n,)."""
    z = (action - mean) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - LOG_SQRT_2PI).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of the diagonal Gaussian, summed over action dimensions (a scalar)."""
    return (log_std + 0.5 + LOG_SQRT_2PI).sum()
