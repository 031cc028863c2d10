"""The gradient of PPO's minibatch loss written out by hand: `--ppo.gradients manual`, the default.

The authors' recipe takes 320 minibatch steps per 2,048 samples on two 3 x 128 networks, and
autograd's graph and engine cost as much as the arithmetic at that size. Here the forward pass
keeps each layer's input and output and the backward pass is the chain rule of the same loss:

    loss = mean_i max(-A_i r_i, -A_i clip(r_i, 1 - c, 1 + c))      (policy)
         + value_coef * 0.5 * mean_i (V(s_i) - R_i)^2               (value)
         - entropy_coef * H(pi)                                     (entropy)

with r_i = exp(log pi(a_i|s_i) - log pi_old(a_i|s_i)). Each derivative is the formula autograd
uses (torch's derivatives.yaml: a tie in the max splits the gradient in halves, the mean's
gradient is 1/n expanded, a sum's is computed by the same reduction), taken in the order its
engine takes them, so the gradient is autograd's bit for bit and a run equals one with
`--ppo.gradients autograd` (tests/test_backprop.py checks both, the gradient and whole trainings).
A change to the loss in study/ppo.py's autograd branch must be made here too; that test fails
until it is.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from study.agent import LOG_SQRT_2PI, ActorCritic, linear_parameters, mlp_steps


def _forward(net: torch.nn.Sequential, x: torch.Tensor) -> tuple[torch.Tensor, list[tuple]]:
    """The MLP's output and, per Linear + activation pair, (weight, bias, input, activation, output)."""
    layers = []
    steps = mlp_steps(net)
    for (weight, bias), activation in zip(steps[::2], steps[1::2]):
        out = activation(F.linear(x, weight, bias))
        layers.append((weight, bias, x, activation, out))
        x = out
    return x, layers


def _backward(layers: list[tuple], d_out: torch.Tensor) -> None:
    """Write d loss / d (weight, bias) of every layer into its .grad, given d loss / d output."""
    for depth in range(len(layers) - 1, -1, -1):
        weight, bias, x, activation, out = layers[depth]
        # autograd's own kernels for these two derivatives (from the output: 1 - tanh^2, 1[relu > 0])
        d_pre = (torch.ops.aten.tanh_backward(d_out, out) if activation is torch.tanh
                 else torch.ops.aten.threshold_backward(d_out, out, 0.0))
        _linear_grads(weight, bias, x, d_pre)
        if depth:
            d_out = d_pre @ weight


def _linear_grads(weight: torch.Tensor, bias: torch.Tensor, x: torch.Tensor, d_pre: torch.Tensor) -> None:
    # The product into a fresh tensor, copied, as autograd accumulates it: written with out= into
    # FlatAdam's view of its buffer it rounds differently at some offsets (the BLAS picks its
    # kernel by alignment; tests/test_backprop.py catches it). The sum has no such dependence.
    weight.grad.copy_(torch.mm(d_pre.t(), x))
    torch.sum(d_pre, 0, out=bias.grad)


def ppo_loss_gradients(agent: ActorCritic, obs: torch.Tensor, actions: torch.Tensor, old_log_probs: torch.Tensor,
                       advantages: torch.Tensor, returns: torch.Tensor, clip: float, value_coef: float,
                       entropy_coef: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Write the gradient of the minibatch loss into every parameter's .grad (which must exist,
    as FlatAdam's views do); return (policy loss, value loss, log ratio (n,), ratio (n,)).

    obs (n, obs) normalised; actions (n, act); old_log_probs, advantages, returns (n,)."""
    n = obs.shape[0]
    with torch.no_grad():
        shared = agent.architecture == "shared"
        if shared:
            hidden, trunk = _forward(agent.trunk, obs)
            policy_hidden = value_hidden = hidden
        else:
            policy_hidden, policy_layers = _forward(agent.policy_net, obs)
            value_hidden, value_layers = _forward(agent.value_net, obs)
        mean_weight, mean_bias = linear_parameters(agent.mean_head)
        mean = F.linear(policy_hidden, mean_weight, mean_bias)
        bounded = agent.policy_head == "tanh-softplus"
        if bounded:
            mean = torch.tanh(mean)
            variance = F.softplus(agent.var_param)
            log_std = 0.5 * torch.log(variance)
        else:
            log_std = agent.log_std
        value_weight, value_bias = linear_parameters(agent.value_head)
        value = F.linear(value_hidden, value_weight, value_bias).squeeze(-1)

        # forward: study.agent.gaussian_log_prob and study.ppo.ppo_update's loss, operation for operation
        difference = actions - mean
        inv_std = torch.exp(-log_std)
        z = difference * inv_std
        log_ratio = (-0.5 * z.square() - log_std - LOG_SQRT_2PI).sum(-1) - old_log_probs
        ratio = log_ratio.exp()
        minus_advantages = -advantages
        clipped_ratio = ratio.clamp(1.0 - clip, 1.0 + clip)
        unclipped, clipped = minus_advantages * ratio, minus_advantages * clipped_ratio
        policy_loss = torch.max(unclipped, clipped).mean()
        value_error = value - returns
        value_loss = 0.5 * value_error.square().mean()

        # backward: autograd's derivative formulas (derivatives.yaml), in its order
        one = torch.ones((), dtype=obs.dtype)
        d_policy_mean = one.expand(n) / n  # mean: expand, then divide by the count
        ties = unclipped == clipped  # maximum: a tie splits the gradient in halves
        d_max = torch.where(ties, d_policy_mean / 2, d_policy_mean)
        d_unclipped = d_max.masked_fill(unclipped < clipped, 0)
        d_clipped = d_max.masked_fill(unclipped > clipped, 0)
        outside = clipped_ratio != ratio  # clamp passes its gradient inside its range, ends included
        d_ratio = d_unclipped * minus_advantages + (d_clipped * minus_advantages).masked_fill_(outside, 0.0)
        d_log_prob = (d_ratio * ratio).unsqueeze(-1).expand(n, mean.shape[1])  # exp; sum over actions
        d_z = (d_log_prob * -0.5) * (2.0 * z)  # -0.5 z^2
        d_mean = -(d_z * inv_std)
        d_inv_std = (d_z * difference).sum(0, keepdim=True).view(-1)
        d_log_std = (-d_log_prob).sum(0, keepdim=True).view(-1)  # - log_std
        if entropy_coef:  # its gradient reaches log_std first (the entropy was the last term built)
            d_log_std = (one * -entropy_coef).expand(d_log_std.shape) + d_log_std
        d_log_std = d_log_std + -(d_inv_std * inv_std)  # exp(-log_std)
        if bounded:  # log_std = 0.5 log softplus(v)
            agent.var_param.grad.copy_(torch.ops.aten.softplus_backward(
                (d_log_std * 0.5) / variance, agent.var_param, 1.0, 20.0))
            d_mean = torch.ops.aten.tanh_backward(d_mean, mean)
        else:
            agent.log_std.grad.copy_(d_log_std)
        d_value = (((one * value_coef) * 0.5).expand(n) / n) * (2.0 * value_error)

        _linear_grads(mean_weight, mean_bias, policy_hidden, d_mean)
        d_value = d_value.unsqueeze(-1)
        _linear_grads(value_weight, value_bias, value_hidden, d_value)
        if shared:
            _backward(trunk, d_mean @ mean_weight + d_value @ value_weight)
        else:
            _backward(policy_layers, d_mean @ mean_weight)
            _backward(value_layers, d_value @ value_weight)
    return policy_loss, value_loss, log_ratio, ratio
