"""FlatAdam against torch.optim.Adam + clip_grad_norm_: the same weights, bit for bit, after real PPO updates."""

import torch

from study.agent import ActorCritic
from study.optim import FlatAdam


def _losses(agent, obs, targets):
    mean, log_std, value = agent.heads(obs)
    return (mean - targets[:, :2]).square().mean() + (value - targets[:, 2]).square().mean() + log_std.sum()


def test_flat_adam_equals_torch_adam_bit_for_bit():
    for architecture, head, clip in (("shared", "linear", 0.5), ("separate", "tanh-softplus", None)):
        torch.manual_seed(0)
        reference = ActorCritic(8, 2, (64, 64), 5.0, 0.0, architecture=architecture, policy_head=head)
        flat_agent = ActorCritic(8, 2, (64, 64), 5.0, 0.0, architecture=architecture, policy_head=head)
        flat_agent.load_state_dict(reference.state_dict())
        torch_adam = torch.optim.Adam(reference.parameters(), lr=1e-3, eps=1e-5)
        flat_adam = FlatAdam(flat_agent.parameters(), lr=1e-3, eps=1e-5)
        generator = torch.Generator().manual_seed(1)
        for step in range(60):
            obs = torch.randn(64, 8, generator=generator) * 3
            targets = torch.randn(64, 3, generator=generator)
            if step == 30:  # a changed learning rate (annealing) is honoured the same way
                torch_adam.param_groups[0]["lr"] = flat_adam.lr = 3e-4
            torch_adam.zero_grad(set_to_none=True)
            _losses(reference, obs, targets).backward()
            flat_adam.zero_grad()
            _losses(flat_agent, obs, targets).backward()
            if clip is not None:
                norm = torch.nn.utils.clip_grad_norm_(reference.parameters(), clip)
                assert torch.equal(flat_adam.clip_grad_norm_(clip), norm)
            torch_adam.step()
            flat_adam.step()
        for (name, a), b in zip(reference.state_dict().items(), flat_agent.state_dict().values()):
            assert torch.equal(a, b), name
        assert flat_adam.steps == 60
