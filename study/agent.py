"""The PPO actor-critic: a Gaussian policy with state-independent std and a value function.

The observation normaliser lives inside the module (as buffers), so saved weights carry it and
a policy loaded back from the store acts exactly like the one that was trained.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


COUNT_PRIOR = 1e-8
"""the normaliser's initial sample count: the first batch sets mean and variance almost alone"""


class ObservationNormalizer(nn.Module):
    """Running mean and variance of observations (parallel Welford), applied as
    clip((x - mu) / sqrt(var + epsilon), -clip, clip).

    epsilon: 1e-8 (the study's agents) or 1e-2 (ChainerRL's EmpiricalNormalization, the authors'
    released agent); a setting, not state: the weights do not carry it, the run's config does."""

    def __init__(self, size: int, clip: float, epsilon: float = 1e-8):
        super().__init__()
        self.clip = clip
        self.epsilon = epsilon
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(COUNT_PRIOR, dtype=torch.float64))
        self._refresh()

    def _refresh(self) -> None:
        # float32 copies so the per-step normalisation is one subtract, one multiply, one clip.
        # Stored past nn.Module.__setattr__ (slow, and these are not state: they follow the buffers).
        self.__dict__["_mean32"] = self.mean.numpy().astype(np.float32)
        self.__dict__["_inv_std32"] = (1.0 / np.sqrt(self.var.numpy() + self.epsilon)).astype(np.float32)

    @torch.no_grad()
    def update(self, batch: np.ndarray) -> None:
        """batch: (n, size) raw observations. In numpy on the buffers' memory: this runs every step.

        The batch's mean and variance are the ufunc calls of numpy's own ``mean(axis=0)`` and
        ``var(axis=0)`` in their order (so the same bits), without their Python layers, which
        cost more than the arithmetic on a (16, 8) batch; the variance reuses the mean.
        """
        batch = np.asarray(batch, dtype=np.float64)
        n = batch.shape[0]
        batch_mean = np.add.reduce(batch, axis=0, keepdims=True)
        np.true_divide(batch_mean, n, out=batch_mean)
        squares = np.subtract(batch, batch_mean)
        np.square(squares, out=squares)
        batch_var = np.add.reduce(squares, axis=0)
        np.true_divide(batch_var, n, out=batch_var)
        batch_mean = batch_mean[0]
        mean, var, count_view = self.mean.numpy(), self.var.numpy(), self.count.numpy()
        count = float(count_view)
        total = count + n
        delta = batch_mean - mean
        m2 = var * count + batch_var * n + delta**2 * (count * n / total)
        mean += delta * (n / total)
        np.divide(m2, total, out=var)
        count_view[...] = total
        self._refresh()

    def _load_from_state_dict(self, *args, **kwargs):
        super()._load_from_state_dict(*args, **kwargs)
        self._refresh()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(n, size) raw -> normalised observations; in numpy ufuncs, cheaper than torch's at this
        size and the same bits (subtraction and multiplication are correctly rounded in both)."""
        normalized = np.subtract(obs.numpy(), self._mean32)
        np.multiply(normalized, self._inv_std32, out=normalized)
        np.maximum(normalized, -self.clip, out=normalized)
        return torch.from_numpy(np.minimum(normalized, self.clip, out=normalized))


def _orthogonal(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class ActorCritic(nn.Module):
    """pi(a|s) = N(mu(s), diag(sigma)^2) with a learned state-independent sigma, and a value V(s).

    Two choices, each a config field (docs/method.md, "Agent recipes"):
    - architecture 'shared': one tanh trunk feeds the Gaussian mean and the value (the paper's
      words); 'separate': a tanh policy MLP and a ReLU value MLP with ChainerRL's LeCun-normal
      initialisation (the authors' code).
    - policy_head 'linear': mean = linear(h), std = exp(log_std) (unbounded mean; the environment
      clips); 'tanh-softplus': mean = tanh(linear(h)) inside the action bounds (-1, 1) and
      variance = softplus(var_param) (ChainerRL's FCGaussianPolicyWithStateIndependentCovariance
      with bound_mean=True, the authors' code).
    """

    def __init__(self, obs_size: int, action_size: int, hidden_sizes: tuple[int, ...],
                 obs_clip: float, init_log_std: float, *, architecture: str = "shared",
                 policy_head: str = "linear", obs_norm_epsilon: float = 1e-8):
        super().__init__()
        self.architecture = architecture
        self.policy_head = policy_head
        self.normalizer = ObservationNormalizer(obs_size, obs_clip, obs_norm_epsilon)
        if architecture == "shared":
            self.trunk = _mlp(obs_size, hidden_sizes, nn.Tanh, init="orthogonal")
            self.mean_head = _orthogonal(nn.Linear(hidden_sizes[-1], action_size), 0.01)
            self.value_head = _orthogonal(nn.Linear(hidden_sizes[-1], 1), 1.0)
        elif architecture == "separate":
            self.policy_net = _mlp(obs_size, hidden_sizes, nn.Tanh, init="lecun")
            self.mean_head = _lecun(nn.Linear(hidden_sizes[-1], action_size), 1e-2)
            self.value_net = _mlp(obs_size, hidden_sizes, nn.ReLU, init="lecun")
            self.value_head = _lecun(nn.Linear(hidden_sizes[-1], 1), 1.0)
        else:
            raise ValueError(f"architecture must be 'shared' or 'separate', got {architecture!r}")
        if policy_head == "linear":
            self.log_std = nn.Parameter(torch.full((action_size,), float(init_log_std)))
        elif policy_head == "tanh-softplus":
            # ChainerRL's var_param_init=0: variance softplus(0) = ln 2, std 0.83 at the start.
            self.var_param = nn.Parameter(torch.zeros(action_size))
        else:
            raise ValueError(f"policy_head must be 'linear' or 'tanh-softplus', got {policy_head!r}")

    @classmethod
    def from_config(cls, config, obs_size: int = 8, action_size: int = 2) -> "ActorCritic":
        ppo = config.ppo
        return cls(obs_size, action_size, tuple(ppo.hidden_sizes), ppo.obs_clip, ppo.init_log_std,
                   architecture=ppo.architecture, policy_head=ppo.policy_head,
                   obs_norm_epsilon=ppo.obs_norm_epsilon)

    def gaussian_log_std(self) -> torch.Tensor:
        """Log standard deviation of the Gaussian, (act,), whichever parameterisation the head has."""
        if self.policy_head == "linear":
            return self.log_std
        return 0.5 * torch.log(nn.functional.softplus(self.var_param))

    def _mean(self, hidden: torch.Tensor) -> torch.Tensor:
        mean = F.linear(hidden, *linear_parameters(self.mean_head))
        return torch.tanh(mean) if self.policy_head == "tanh-softplus" else mean

    def heads(self, normalized_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """normalized_obs (n, obs) -> Gaussian mean (n, act), log std (act,), value (n,)."""
        mean, value = self.mean_and_value(normalized_obs)
        return mean, self.gaussian_log_std(), value

    def mean_and_value(self, normalized_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """normalized_obs (n, obs) -> Gaussian mean (n, act), value (n,): the state-dependent heads."""
        if self.architecture == "shared":
            hidden = _forward(self.trunk, normalized_obs)
            return self._mean(hidden), self._value(hidden)
        return self.policy_mean(normalized_obs), self._value(_forward(self.value_net, normalized_obs))

    def policy_mean(self, normalized_obs: torch.Tensor) -> torch.Tensor:
        """normalized_obs (n, obs) -> Gaussian mean (n, act)."""
        net = self.trunk if self.architecture == "shared" else self.policy_net
        return self._mean(_forward(net, normalized_obs))

    def value(self, normalized_obs: torch.Tensor) -> torch.Tensor:
        """normalized_obs (n, obs) -> V (n,)."""
        net = self.trunk if self.architecture == "shared" else self.value_net
        return self._value(_forward(net, normalized_obs))

    def _value(self, hidden: torch.Tensor) -> torch.Tensor:
        return F.linear(hidden, *linear_parameters(self.value_head)).squeeze(-1)

    @torch.no_grad()
    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw observations (n, obs) -> Gaussian mean (n, act) and std (act,): what an attacker needs."""
        return self.policy_mean(self.normalizer(obs)), self.gaussian_log_std().exp()

    def frozen_distribution(self):
        """`distribution` for as long as the parameters stay as they are (an evaluation): sigma,
        which does not depend on the observation, is computed once instead of at every step."""
        with torch.no_grad():
            std = self.gaussian_log_std().exp()

        @torch.no_grad()
        def distribution(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            return self.policy_mean(self.normalizer(obs)), std

        return distribution

    @torch.no_grad()
    def act(self, obs: np.ndarray, *, deterministic: bool = False,
            generator: torch.Generator | None = None) -> np.ndarray:
        """Raw observations (n, obs) -> actions (n, act) as float32 numpy, unclipped."""
        mean, std = self.distribution(torch.as_tensor(obs, dtype=torch.float32))
        if deterministic:
            return mean.numpy()
        return (mean + std * torch.randn(mean.shape, generator=generator)).numpy()


_ACTIVATIONS = {nn.Tanh: torch.tanh, nn.ReLU: torch.relu}


def _forward(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """net(x) for an MLP of Linear and activation modules, without the module-call overhead
    (this runs 320 times per 2,048 samples in the authors' recipe); the same operations."""
    for step in mlp_steps(net):
        x = F.linear(x, *step) if isinstance(step, tuple) else step(x)
    return x


def mlp_steps(net: nn.Sequential) -> list:
    """The MLP as a list of (weight, bias) tuples and activation functions, read once and kept on
    the net: the parameters stay the same objects for the module's life (optimisers and
    load_state_dict write into them)."""
    steps = net.__dict__.get("_fast_steps")
    if steps is None:
        steps = [linear_parameters(layer) if isinstance(layer, nn.Linear) else _ACTIVATIONS[type(layer)] for layer in net]
        net.__dict__["_fast_steps"] = steps
    return steps


def linear_parameters(layer: nn.Linear) -> tuple[torch.Tensor, torch.Tensor]:
    """(weight, bias) of a Linear layer, read past nn.Module.__getattr__ once and kept on it."""
    cached = layer.__dict__.get("_fast_parameters")
    if cached is None:
        cached = layer.__dict__["_fast_parameters"] = (layer.weight, layer.bias)
    return cached


def _mlp(inputs: int, hidden_sizes: tuple[int, ...], activation, init: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = inputs
    for hidden in hidden_sizes:
        linear = nn.Linear(width, hidden)
        layers += [_orthogonal(linear, math.sqrt(2.0)) if init == "orthogonal" else _lecun(linear, 1.0),
                   activation()]
        width = hidden
    return nn.Sequential(*layers)


def _lecun(layer: nn.Linear, scale: float) -> nn.Linear:
    """Chainer's default initialiser, LeCunNormal(scale): N(0, scale^2 / fan_in), zero bias."""
    nn.init.normal_(layer.weight, 0.0, scale / math.sqrt(layer.in_features))
    nn.init.zeros_(layer.bias)
    return layer


def gaussian_log_prob(action: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Sum over action dimensions of log N(a; mu, sigma); (n, act) -> (n,)."""
    z = (action - mean) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - LOG_SQRT_2PI).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of the diagonal Gaussian, summed over action dimensions (a scalar)."""
    return (log_std + 0.5 + LOG_SQRT_2PI).sum()
