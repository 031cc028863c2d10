"""The MAS attack of ``study.attack``, computed fast: what training and evaluation call.

``mas_attack`` here takes the same arguments, makes the same checks and returns the same bits as
``study.attack.mas_attack`` (tests/test_attack.py compares the two on random batches of every
shape, norm, tolerance and dtype); only its cost differs. Why it is faster: the attack's 27
gradient steps are seven elementwise operations each on a (16, 2) batch, so torch's per-call
overhead, not the arithmetic, was their cost. Here they are numpy ufuncs on preallocated
arrays, which give torch's bits wherever the operation is exact or correctly rounded
(subtraction, multiplication, addition, clipping, division, sorting). Two operations are
borrowed from torch because numpy's differ in the last bit: the exponential (``exp_`` on a tensor
sharing the array's memory; numpy's differs for about a quarter of float32 inputs) and the l2
norm (torch's float32 norm of a 2-vector is sqrt(fma(x1, x1, x0 * x0)), which numpy has no ufunc
for). The step's constants are kept for the last std seen: std changes only when the policy is
updated, and the attack runs at every environment step.
"""

from __future__ import annotations

import inspect
import math

import numpy as np
import torch

from study import attack
from study.attack import AttackResult, UNCHECKED_PROJECTIONS, check_mas_arguments, density_constants

__all__ = ["mas_attack"]

_DEFAULT = {name: parameter.default for name, parameter in inspect.signature(attack.mas_attack).parameters.items()
            if parameter.default is not parameter.empty}
"""the reference's defaults (the authors' step size, loop and action bounds), written there once"""


@torch.no_grad()
def mas_attack(action: torch.Tensor, mean, std, *, norm: str, budget: float,
               step_size: float = _DEFAULT["step_size"], tolerance: float = _DEFAULT["tolerance"],
               max_iterations: int = _DEFAULT["max_iterations"], low: float = _DEFAULT["low"],
               high: float = _DEFAULT["high"]) -> AttackResult:
    """``study.attack.mas_attack``: the same arguments, defaults, errors and result, bit for bit, faster."""
    args = check_mas_arguments(action, mean, std, norm, budget, step_size, tolerance, max_iterations, low, high)
    gain, curvature = _density_constants(args.std, args.step_size)
    start = np.minimum(np.maximum(args.action.detach().numpy(), args.low), args.high)
    with np.errstate(over="ignore", invalid="ignore"):  # as silent as torch, for points far out
        point, iterations = _descend(start, args.mean.numpy(), gain, curvature, tolerance=args.tolerance,
                                     max_iterations=args.max_iterations)
    delta = PROJECTIONS[args.norm](torch.from_numpy(point - start), args.budget)
    executed = np.minimum(np.maximum(start + delta.numpy(), args.low), args.high)
    return AttackResult(action=torch.from_numpy(executed), delta=delta, iterations=torch.from_numpy(iterations))


_last_constants: list = [None, None]  # [key, (gain, curvature)] of the last std seen


def _density_constants(std: torch.Tensor, step_size: float) -> tuple[np.ndarray, np.ndarray]:
    """``study.attack.density_constants`` (and its checks) as read-only numpy arrays, kept for the last std."""
    key = (std.numpy().tobytes(), std.shape, std.dtype, step_size)
    if _last_constants[0] == key:
        return _last_constants[1]
    constants = tuple(tensor.numpy() for tensor in density_constants(std, step_size))
    for array in constants:
        array.flags.writeable = False
    _last_constants[:] = [key, constants]
    return constants


def _filled(shape: tuple, values: np.ndarray) -> np.ndarray:
    """A new array of `shape` holding `values` broadcast (np.broadcast_to(...).copy() costs more)."""
    array = np.empty(shape, dtype=values.dtype)
    array[...] = values
    return array


def _descend(start: np.ndarray, mean: np.ndarray, gain: np.ndarray, curvature: np.ndarray, *,
             tolerance: float, max_iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """The attack's gradient steps from ``start`` (``(..., d)``): the end point and the steps per
    sample (int64, ``start.shape[:-1]``); steps 2 and 3 of ``study.attack.mas_attack``.

    Why numpy: a step is seven elementwise operations on a few dozen numbers, and the attack takes
    27 of them per environment step, so the per-call overhead is the whole cost; numpy's in-place
    ufuncs on preallocated arrays cost a fraction of torch's. The exponential alone is torch's
    (``exp_`` on a tensor sharing the array's memory): numpy's differs from it in the last bit for
    about a quarter of the inputs, and the attacks must stay the ones the study's runs were made
    with. Subtraction, multiplication and addition are correctly rounded in both, so the result
    is bit for bit what the same steps in torch give (tests/test_attack.py).
    """
    point = np.array(start)  # a copy, in start's dtype
    offset, step = np.empty_like(point), np.empty_like(point)
    exp_in_place = torch.from_numpy(step).exp_
    # the constants at the point's shape: ufuncs of equal shapes take numpy's fastest loop
    mean, gain, curvature = (_filled(point.shape, a) for a in (mean, gain, curvature))

    def take_step() -> np.ndarray:
        """step = -step_size * d/da N(a; mean, std) at point, elementwise; point += step."""
        np.subtract(point, mean, out=offset)
        np.multiply(offset, offset, out=step)
        np.multiply(step, curvature, out=step)
        exp_in_place()
        np.multiply(step, gain, out=step)
        np.multiply(step, offset, out=step)
        return step

    batch_shape = point.shape[:-1]
    np.add(point, take_step(), out=point)
    np.add(point, take_step(), out=point)
    if max_iterations == 0 or tolerance == math.inf:
        return point, np.full(batch_shape, 2, dtype=np.int64)
    if tolerance == -math.inf:
        # Faithful-to-code: every sample takes every step, so no mask and no early exit.
        for _ in range(max_iterations):
            np.add(point, take_step(), out=point)
        return point, np.full(batch_shape, 2 + max_iterations, dtype=np.int64)
    # active: (..., 1) bool, the samples whose last step moved a coordinate by > tolerance.
    active = np.abs(step).max(axis=-1, keepdims=True) > tolerance
    iterations = np.full((*batch_shape, 1), 2, dtype=np.int64)
    for _ in range(max_iterations):
        if not active.any():  # early exit
            break
        # Steps are finite (gain is), so zeroing the converged rows' steps freezes them.
        np.multiply(take_step(), active, out=step)
        np.add(point, step, out=point)
        iterations += active
        active &= np.abs(step).max(axis=-1, keepdims=True) > tolerance
    return point, iterations.squeeze(-1)


# ----------------------------------------------------------------------------------------------
# projections
# ----------------------------------------------------------------------------------------------


def _project_l2(delta: torch.Tensor, radius: float) -> torch.Tensor:
    """``study.attack``'s l2 projection with its division in numpy (a fifth of the cost on (16, 2))."""
    if radius == 0.0 or radius < torch.finfo(delta.dtype).tiny:
        return UNCHECKED_PROJECTIONS["l2"](delta, radius)
    # the norm is torch's (numpy sums in another order); the division and the maximum are
    # correctly rounded or exact
    scale = torch.linalg.vector_norm(delta, dim=-1, keepdim=True).numpy()
    with np.errstate(over="ignore", invalid="ignore"):  # torch's silence for huge or inf rows
        np.true_divide(scale, radius, out=scale)
        np.maximum(scale, 1.0, out=scale)
        return torch.from_numpy(np.divide(delta.numpy(), scale))


def _project_l1(delta: torch.Tensor, radius: float) -> torch.Tensor:
    if radius == 0.0:
        return torch.zeros_like(delta)
    with np.errstate(invalid="ignore", over="ignore"):  # torch's silence for inf entries
        return torch.from_numpy(_project_l1_array(delta.numpy(), radius))


def _project_l1_array(delta: np.ndarray, radius: float) -> np.ndarray:
    """``study.attack``'s l1 projection in numpy (its sixteen operations on a (16, 2) batch cost a third of
    torch's). The same bits as in torch: the prefix sums run in float64 as torch's cumsum does
    for float32, and the rest is sorting, comparing and correctly rounded arithmetic."""
    if radius == math.inf:
        return delta.copy()
    magnitude = np.abs(delta)
    inside = np.add.reduce(magnitude, axis=-1, keepdims=True) <= radius
    sorted_magnitude = np.sort(magnitude, axis=-1)[..., ::-1]
    largest = sorted_magnitude[..., :1]
    rank = np.arange(1, delta.shape[-1] + 1, dtype=delta.dtype)
    # theta - u_1 = max_j (C_j - radius) / j with C_j = sum_{k <= j} (u_k - u_1) <= 0
    shifted = np.cumsum(sorted_magnitude - largest, axis=-1, dtype=np.float64).astype(delta.dtype)
    np.subtract(shifted, radius, out=shifted)
    np.divide(shifted, rank, out=shifted)
    shifted_threshold = np.maximum.reduce(shifted, axis=-1, keepdims=True)
    shrunk = np.subtract(magnitude, largest)  # |v_i| - theta, >= 0, below
    np.subtract(shrunk, shifted_threshold, out=shrunk)
    np.maximum(shrunk, 0.0, out=shrunk)
    return np.where(inside, delta, np.sign(delta) * shrunk)



PROJECTIONS = {"l1": _project_l1, "l2": _project_l2, "linf": UNCHECKED_PROJECTIONS["linf"]}
"""The unchecked projections by norm, the same bits as ``study.attack``'s."""
