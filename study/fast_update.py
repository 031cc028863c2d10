"""The PPO update's minibatch loop on preallocated buffers: `--ppo.update-path fast`.

The authors' recipe takes 320 minibatch steps of 64 samples per 2,048 through two 3 x 128
networks. At that size the reference path (study/ppo.py with study/backprop.py) spends about
two thirds of a step outside the matrix products (docs/performance.md, "Where the authors'
recipe spends its time"): about 120 small torch operations, each a few microseconds of dispatch
on a few kilobytes, torch's tanh (30-40 us on 64 x 128 here, where numpy's vectorised one takes
5), and seven passes of Adam over the 68,741 parameters. This path computes the same loss and
the same gradient formulas (study/backprop.py) with:

- every intermediate array allocated once per run, and the whole step in numpy on them and on
  the parameters' and gradients' own memory: matrix products with `out=` (numpy's OpenBLAS,
  which at 64 x 128 x 128 takes about 26 us here where torch's MKL call takes 34, and at the
  small head shapes 1-3 us against 2-11), the activations, the loss and its small derivatives
  as ufuncs (numpy's SIMD tanh; a ufunc on 64 x 2 floats costs a fraction of a torch call);
- Adam as torch's fused kernel (the one behind `torch.optim.Adam(fused=True)`): one pass over
  the flat parameter buffer instead of seven.

The minibatch order draws from the same generator in the same way, so a run's random streams
are the reference's; the arithmetic is not the same in its last bits (numpy's tanh and the
fused Adam round differently, and the differences grow over a run as any two float orders do).
Hence a named option, recorded in every run's config, `reference` by default, and shown to learn
the same before any study used it (results/fast-path/fast-path.md).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from study.agent import LOG_SQRT_2PI, ActorCritic, linear_parameters, mlp_steps
from study.config import PPOConfig
from study.optim import FlatAdam


class _Layer:
    """One Linear + activation of an MLP with its buffers: output (after the activation) and
    the gradient with respect to the pre-activation, (minibatch, width) each, as numpy arrays on
    the parameters' own memory (Adam updates them in place)."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, activation: str, rows: int):
        self.activation = activation
        self.weight, self.bias = weight.detach().numpy(), bias.detach().numpy()
        self.weight_grad, self.bias_grad = weight.grad.numpy(), bias.grad.numpy()
        width = self.weight.shape[0]
        self.out = np.empty((rows, width), dtype=np.float32)
        self.d_pre = np.empty((rows, width), dtype=np.float32)
        self.scratch = np.empty((rows, width), dtype=np.float32)

    def forward(self, x: np.ndarray) -> np.ndarray:
        np.dot(x, self.weight.T, out=self.out)
        self.out += self.bias
        if self.activation == "tanh":
            np.tanh(self.out, out=self.out)
        elif self.activation == "relu":
            np.maximum(self.out, 0.0, out=self.out)
        return self.out

    def backward(self, d_out: np.ndarray, x: np.ndarray) -> None:
        """d_out: d loss / d output (rows, width); writes the parameters' gradients and leaves
        d loss / d pre-activation in self.d_pre."""
        if self.activation == "tanh":  # 1 - tanh^2
            np.multiply(self.out, self.out, out=self.scratch)
            np.subtract(1.0, self.scratch, out=self.scratch)
            np.multiply(d_out, self.scratch, out=self.d_pre)
        elif self.activation == "relu":  # 1[out > 0], which is sign(out) for out = relu(.) >= 0
            np.sign(self.out, out=self.scratch)
            np.multiply(d_out, self.scratch, out=self.d_pre)
        else:
            self.d_pre[...] = d_out
        np.dot(self.d_pre.T, x, out=self.weight_grad)
        np.add.reduce(self.d_pre, axis=0, out=self.bias_grad)


def _mlp_layers(net: torch.nn.Sequential, rows: int) -> list[_Layer]:
    steps = mlp_steps(net)
    names = {torch.tanh: "tanh", torch.relu: "relu"}
    return [_Layer(weight, bias, names[activation], rows) for (weight, bias), activation in zip(steps[::2], steps[1::2])]


def _backward_mlp(layers: list[_Layer], d_out: np.ndarray, inputs: np.ndarray, d_buffers: list[np.ndarray]) -> None:
    """Back through an MLP, last layer first; d_buffers[i] receives d loss / d output of layer i."""
    for depth in range(len(layers) - 1, -1, -1):
        layer = layers[depth]
        layer.backward(d_out, layers[depth - 1].out if depth else inputs)
        if depth:
            d_out = np.dot(layer.d_pre, layer.weight, out=d_buffers[depth - 1])


class FastUpdate:
    """`ppo_update` for one agent and optimizer over batches of `batch_size` samples, on buffers
    allocated here once. Call it as ppo_update is called (study/ppo.py)."""

    def __init__(self, agent: ActorCritic, optimizer: FlatAdam, config: PPOConfig, batch_size: int, obs_size: int = 8):
        self.agent, self.optimizer, self.config = agent, optimizer, config
        # numpy's BLAS on one thread, as torch's (RunConfig.torch_threads): two jobs share two cores,
        # and a second BLAS thread made a 64 x 128 x 128 product slower here, not faster
        threadpool_limits(1, user_api="blas")
        rows = config.minibatch_size
        self.rows = rows
        self.shared = agent.architecture == "shared"
        self.bounded = agent.policy_head == "tanh-softplus"
        if self.shared:
            self.trunk = _mlp_layers(agent.trunk, rows)
            self.policy_layers = self.value_layers = self.trunk
        else:
            self.policy_layers = _mlp_layers(agent.policy_net, rows)
            self.value_layers = _mlp_layers(agent.value_net, rows)
        self.mean_head = _Layer(*linear_parameters(agent.mean_head), "tanh" if self.bounded else "none", rows)
        self.value_head = _Layer(*linear_parameters(agent.value_head), "none", rows)
        self.d_policy = [np.empty_like(layer.out) for layer in self.policy_layers]
        self.d_value = [np.empty_like(layer.out) for layer in self.value_layers]
        self.d_hidden = np.empty_like(self.policy_layers[-1].out)
        self.d_hidden_value = np.empty_like(self.d_hidden)
        std_param = agent.var_param if self.bounded else agent.log_std
        self.std_param, self.std_grad = std_param.detach().numpy(), std_param.grad.numpy()
        # the epoch's shuffled copy of the batch, and the minibatch's view of it
        self.epoch = {name: np.empty((batch_size, *shape), dtype=np.float32)
                      for name, shape in (("obs", (obs_size,)), ("actions", (agent.mean_head.out_features,)),
                                          ("log_probs", ()), ("advantages", ()), ("returns", ()))}
        # the keys are study.ppo.Batch's fields
        self.step_count = torch.zeros((), dtype=torch.float32)

    def __call__(self, agent, optimizer, batch, config: PPOConfig, generator: torch.Generator,
                 clip_range: float | None = None) -> dict[str, float]:
        size = batch.obs.shape[0]
        rows = self.rows
        advantages_all = batch.advantages
        if config.advantage_normalization == "batch":  # as the reference: once, over the whole batch
            advantages_all = (advantages_all - advantages_all.mean()) / (advantages_all.std() + 1e-8)
        sources = {name: value.detach().numpy() for name, value in
                   batch._replace(advantages=advantages_all)._asdict().items()}
        clip = config.clip_coef if clip_range is None else clip_range
        clip_grad = math.isfinite(config.max_grad_norm)
        sums = [0.0] * 4  # policy loss, value loss, approx KL, clip fraction
        n_steps = 0
        for _ in range(config.update_epochs):
            order = torch.randperm(size, generator=generator).numpy()  # the reference's draw
            for name, source in sources.items():
                np.take(source, order, axis=0, out=self.epoch[name])
            for start in range(0, size - rows + 1, rows):
                sums = [a + b for a, b in zip(sums, self._minibatch_step(slice(start, start + rows), clip, config))]
                if clip_grad:
                    optimizer.clip_grad_norm_(config.max_grad_norm)
                self._adam_step(optimizer)
                n_steps += 1
        means = [value / max(n_steps, 1) for value in sums]
        with torch.no_grad():
            log_std = agent.gaussian_log_std()
            stats = {"policy_loss": float(means[0]), "value_loss": float(means[1]), "approx_kl": float(means[2]),
                     "clip_fraction": float(means[3]),
                     "entropy": float((log_std + 0.5 + LOG_SQRT_2PI).sum())}
            stats.update({f"policy_std_{i}": float(s) for i, s in enumerate(log_std.exp())})
        return stats

    def _minibatch_step(self, index: slice, clip: float, config: PPOConfig) -> tuple[float, float, float, float]:
        """Forward, loss and gradient of one minibatch (the gradient lands in optimizer.grad);
        returns (policy loss, value loss, approx KL, clip fraction)."""
        obs = self.epoch["obs"][index]
        actions, old_log_probs = self.epoch["actions"][index], self.epoch["log_probs"][index]
        advantages, returns = self.epoch["advantages"][index], self.epoch["returns"][index]
        n = actions.shape[0]
        if config.advantage_normalization == "minibatch":
            advantages = (advantages - advantages.mean()) / (advantages.std(ddof=1) + np.float32(1e-8))

        # forward
        x = obs
        for layer in self.policy_layers:
            x = layer.forward(x)
        policy_hidden = x
        if not self.shared:
            x = obs
            for layer in self.value_layers:
                x = layer.forward(x)
        value_hidden = x
        mean = self.mean_head.forward(policy_hidden)
        value = self.value_head.forward(value_hidden)[:, 0]
        param = self.std_param
        if self.bounded:  # log_std = 0.5 log softplus(v), torch's softplus (threshold 20)
            variance = np.where(param > 20.0, param, np.log1p(np.exp(np.minimum(param, 20.0))))
            log_std = 0.5 * np.log(variance)
        else:
            log_std = param
        inv_std = np.exp(-log_std)

        # the loss: study.backprop.ppo_loss_gradients', term for term
        difference = actions - mean
        z = difference * inv_std
        log_ratio = (-0.5 * z * z - log_std - np.float32(LOG_SQRT_2PI)).sum(-1) - old_log_probs
        ratio = np.exp(log_ratio)
        clipped_ratio = np.minimum(np.maximum(ratio, 1.0 - clip), 1.0 + clip)
        unclipped, clipped = -advantages * ratio, -advantages * clipped_ratio
        policy_loss = np.add.reduce(np.maximum(unclipped, clipped)) / n
        value_error = value - returns
        value_loss = 0.5 * np.add.reduce(value_error * value_error) / n

        # backward: the gradient passes where the unclipped term is the max or the ratio is inside
        # its range (a tie gives halves that sum to the whole, as in the reference)
        passes = (unclipped >= clipped) | (clipped_ratio == ratio)
        d_log_prob = np.where(passes, -advantages, 0.0).astype(np.float32) * ratio / np.float32(n)
        d_z = -d_log_prob[:, None] * z
        d_mean = -(d_z * inv_std)
        d_log_std = -d_log_prob.sum() - (d_z * difference).sum(0) * inv_std
        if config.entropy_coef:
            d_log_std = d_log_std - np.float32(config.entropy_coef)
        if self.bounded:  # softplus'(v) = sigmoid(v)
            sigmoid = np.where(param > 20.0, 1.0, 1.0 / (1.0 + np.exp(-param)))
            self.std_grad[...] = d_log_std * 0.5 / variance * sigmoid
        else:
            self.std_grad[...] = d_log_std
        d_value = (np.float32(config.value_coef) / np.float32(n)) * value_error

        self.mean_head.backward(d_mean, policy_hidden)
        self.value_head.backward(d_value[:, None], value_hidden)
        np.dot(self.mean_head.d_pre, self.mean_head.weight, out=self.d_hidden)
        if self.shared:  # the trunk gets both heads' gradients
            self.d_hidden += np.dot(self.value_head.d_pre, self.value_head.weight, out=self.d_hidden_value)
            _backward_mlp(self.trunk, self.d_hidden, obs, self.d_policy)
        else:
            _backward_mlp(self.policy_layers, self.d_hidden, obs, self.d_policy)
            np.dot(self.value_head.d_pre, self.value_head.weight, out=self.d_hidden_value)
            _backward_mlp(self.value_layers, self.d_hidden_value, obs, self.d_value)

        excess = ratio - 1.0
        return (float(policy_loss), float(value_loss), float(np.add.reduce(excess - log_ratio)) / n,
                float(np.count_nonzero(np.abs(excess) > clip)) / n)

    def _adam_step(self, optimizer: FlatAdam) -> None:
        """One Adam step over the flat buffer with torch's fused kernel (Adam(fused=True))."""
        optimizer.steps += 1
        self.step_count.fill_(optimizer.steps)
        torch._fused_adam_([optimizer.flat], [optimizer.grad], [optimizer.exp_avg], [optimizer.exp_avg_sq], [],
                           [self.step_count], lr=optimizer.lr, beta1=optimizer.beta1, beta2=optimizer.beta2,
                           weight_decay=0.0, eps=optimizer.eps, amsgrad=False, maximize=False)
