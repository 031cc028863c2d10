"""Adam over one flat buffer: torch.optim.Adam's arithmetic, bit for bit, in six tensor operations.

torch.optim.Adam on the CPU updates parameter by parameter (six small operations each, 17
parameters in the authors' networks), and its first call imports torch._dynamo (about 2 s per
process). Here every parameter and its gradient are views into two contiguous buffers, so one
step is six operations on the whole model and the import never happens. The arithmetic is the
same elementwise formula as torch's single-tensor Adam (tests/test_optim.py checks equality).
"""

from __future__ import annotations

import torch
from torch import nn


class FlatAdam:
    """Adam(lr, betas, eps), no weight decay, over `parameters`, which become views of one buffer."""

    def __init__(self, parameters, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.parameters = [p for p in parameters if p.requires_grad]
        self.lr = float(lr)
        self.beta1, self.beta2 = betas
        self.eps = eps
        total = sum(p.numel() for p in self.parameters)
        self.flat = torch.zeros(total)
        self.grad = torch.zeros(total)
        self._grads = []
        offset = 0
        for p in self.parameters:
            n = p.numel()
            self.flat[offset:offset + n].copy_(p.detach().reshape(-1))
            p.data = self.flat[offset:offset + n].view_as(p)
            p.grad = self.grad[offset:offset + n].view_as(p)  # backward accumulates into these views
            self._grads.append(p.grad)
            offset += n
        self.exp_avg = torch.zeros(total)
        self.exp_avg_sq = torch.zeros(total)
        self.steps = 0

    def zero_grad(self) -> None:
        self.grad.zero_()

    @torch.no_grad()
    def clip_grad_norm_(self, max_norm: float) -> torch.Tensor:
        """torch.nn.utils.clip_grad_norm_(parameters, max_norm): the norm of the per-parameter norms."""
        total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(self._grads, 2.0)), 2.0)
        self.grad.mul_(torch.clamp(max_norm / (total + 1e-6), max=1.0))
        return total

    @torch.no_grad()
    def step(self) -> None:
        self.steps += 1
        self.exp_avg.lerp_(self.grad, 1 - self.beta1)
        self.exp_avg_sq.mul_(self.beta2).addcmul_(self.grad, self.grad, value=1 - self.beta2)
        bias_correction1 = 1 - self.beta1 ** float(self.steps)
        bias_correction2 = 1 - self.beta2 ** float(self.steps)
        step_size = self.lr / bias_correction1
        denom = self.exp_avg_sq.sqrt().div_(bias_correction2 ** 0.5).add_(self.eps)
        self.flat.addcdiv_(self.exp_avg, denom, value=-step_size)


    def state_dict(self) -> dict[str, torch.Tensor]:
        """Adam's moments (flat, in the order of `parameters`) and its step count, as tensors."""
        return {"exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone(),
                "steps": torch.tensor(self.steps, dtype=torch.int64)}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Go on from `state_dict()`'s output (of an optimizer over parameters of the same shapes)."""
        for key in ("exp_avg", "exp_avg_sq"):
            if state[key].shape != self.exp_avg.shape:
                raise ValueError(f"optimizer state {key} has shape {tuple(state[key].shape)}, "
                                 f"expected {tuple(self.exp_avg.shape)}")
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.steps = int(state["steps"])


def detached_state(module: nn.Module) -> dict[str, torch.Tensor]:
    """module.state_dict() with every tensor in storage of its own (not a view of FlatAdam's buffer)."""
    return {key: value.detach().clone() for key, value in module.state_dict().items()}
