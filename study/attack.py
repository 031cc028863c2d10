"""Action-space attacks: the MAS attack of the authors' code, its random control, projections.

Method
------
The attacker sees the agent's Gaussian policy at the current state, mean ``mu`` and standard
deviation ``s`` (per action dimension), and the action ``a_t`` the agent sampled from it. It
moves the action away from where the policy puts its probability mass and executes the moved
action instead. As in the authors' released code (ChainerRL ``ppo_inference.py`` / ``norms.py``,
see docs/method.md, "The MAS attack"):

1. Start point: ``a0 = clip(a_t, low, high)``.
2. Objective: the policy **density** (not its log), one action dimension at a time. Its gradient
   has the closed form

       d/da N(a; mu, s) = -(a - mu) / (s^3 sqrt(2 pi)) * exp(-(a - mu)^2 / (2 s^2)),

   which is what autograd of the density gives; we use the closed form because it is much
   cheaper. The attack does gradient **descent**, ``a <- a - alpha * grad``, which pushes every
   coordinate away from the mean along ``sign(a - mu)``. A coordinate exactly at the mean never
   moves.
3. Loop: two steps, then more steps while the sample's last step moved some coordinate by more
   than ``tolerance``, at most ``max_iterations`` more. The iterate is not clipped in the loop.
4. Projection, once: ``delta = P_B(a_K - a0)`` onto the l1, l2 or l-infinity ball of radius
   ``B`` (the budget), by the exact Euclidean projections below.
5. Executed action: ``clip(a0 + delta, low, high)``.

The random control (``random_attack``) spends the same budget in a random direction: a direction
uniform on the unit sphere of the chosen norm, scaled to a uniformly random fraction of ``B``.

Conventions: all functions take torch tensors batched over any leading dimensions; the last
dimension is the action. They run under ``torch.no_grad`` on the CPU and return the action's dtype
(float32 or float64; the numpy arithmetic inside is the same bits as torch's).
"""

from __future__ import annotations

import math
import operator
from typing import Callable, NamedTuple

import numpy as np
import torch

__all__ = [
    "AttackResult",
    "NORMS",
    "PROJECTIONS",
    "mas_attack",
    "project_l1",
    "project_l2",
    "project_linf",
    "random_attack",
]

NORMS = ("l1", "l2", "linf")
_SQRT_TWO_PI = math.sqrt(2.0 * math.pi)


class AttackResult(NamedTuple):
    """Outcome of one attack on a batch of actions.

    action:     executed (perturbed) action, same shape as the input action, inside [low, high].
    delta:      the projected displacement from the clipped start action, same shape; its norm
                is at most the budget. ``action == clip(clip(input_action) + delta)``.
    iterations: int64 tensor of shape ``input_action.shape[:-1]``: gradient steps taken per
                sample, counting the first two (so between 2 and 2 + max_iterations for MAS,
                and 0 for the random control).
    """

    action: torch.Tensor
    delta: torch.Tensor
    iterations: torch.Tensor


# ----------------------------------------------------------------------------------------------
# argument checks
# ----------------------------------------------------------------------------------------------


def _check_radius(value, name: str, *, allow_inf: bool = True) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a non-negative number, got {value!r}") from None
    if math.isnan(value) or value < 0.0 or (not allow_inf and math.isinf(value)):
        kind = "a non-negative number" if allow_inf else "a finite non-negative number"
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return value


def _check_norm(norm) -> str:
    if not isinstance(norm, str) or norm not in NORMS:
        raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
    return norm


def _check_bounds(low, high) -> tuple[float, float]:
    try:
        low, high = float(low), float(high)
    except (TypeError, ValueError):
        raise ValueError(f"low and high must be numbers, got low={low!r}, high={high!r}") from None
    if not low < high:  # also rejects NaN
        raise ValueError(f"low must be smaller than high, got low={low!r}, high={high!r}")
    return low, high


def _check_vector_tensor(tensor, name: str) -> torch.Tensor:
    if not isinstance(tensor, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(tensor).__name__}")
    if tensor.ndim < 1 or tensor.shape[-1] < 1:
        raise ValueError(
            f"{name} must have at least one dimension (the last is the action), "
            f"got shape {tuple(tensor.shape)}"
        )
    if not tensor.is_floating_point():
        raise ValueError(f"{name} must have a floating-point dtype, got {tensor.dtype}")
    return tensor


def _broadcasts_to(shape: torch.Size, target: torch.Size) -> bool:
    """True when ``shape`` broadcasts to ``target`` without changing it (numpy rules)."""
    if len(shape) > len(target):
        return False
    return all(size in (1, goal) for size, goal in zip(reversed(shape), reversed(target)))


# ----------------------------------------------------------------------------------------------
# projections
# ----------------------------------------------------------------------------------------------


def _project_l2(delta: torch.Tensor, radius: float) -> torch.Tensor:
    if radius == 0.0:
        return torch.zeros_like(delta)
    length = torch.linalg.vector_norm(delta, dim=-1, keepdim=True)
    if radius < torch.finfo(delta.dtype).tiny:
        # The radius may round to 0 in this dtype (0 / 0 below): rescale only the rows outside.
        outside = length > radius
        return torch.where(outside, delta * (radius / length.where(outside, 1.0)), delta)
    # Divide by max(1, length / radius): exactly 1 inside the ball, on its boundary and for a
    # zero row, so the identity there is exact. The norm is torch's (numpy sums in another order);
    # the division and the maximum are correctly rounded or exact, so numpy gives torch's bits at
    # a fifth of the cost on the attack's (16, 2) batch.
    scale = length.detach().numpy()
    with np.errstate(over="ignore", invalid="ignore"):  # torch's silence for huge or inf rows
        np.true_divide(scale, radius, out=scale)
        np.maximum(scale, 1.0, out=scale)
        return torch.from_numpy(np.divide(delta.detach().numpy(), scale))


def _project_linf(delta: torch.Tensor, radius: float) -> torch.Tensor:
    if radius == 0.0:
        return torch.zeros_like(delta)
    return delta.clamp(-radius, radius)


def _project_l1(delta: torch.Tensor, radius: float) -> torch.Tensor:
    if radius == 0.0:
        return torch.zeros_like(delta)
    with np.errstate(invalid="ignore", over="ignore"):  # torch's silence for inf entries
        return torch.from_numpy(_project_l1_array(delta.detach().numpy(), radius))


def _project_l1_array(delta: np.ndarray, radius: float) -> np.ndarray:
    """The l1 projection in numpy (its sixteen operations on a (16, 2) batch cost a third of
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


def project_l2(delta: torch.Tensor, radius: float) -> torch.Tensor:
    """Euclidean projection of each row of ``delta`` (last dim) onto the l2 ball of ``radius``.

    ``P(v) = v * min(1, radius / ||v||_2)``: identity inside the ball, radial rescaling outside.
    ``delta`` is ``(..., d)``, the result has its shape and dtype. ``radius`` is a float >= 0
    (``inf`` allowed); ``radius == 0`` returns zeros.
    """
    delta = _check_vector_tensor(delta, "delta")
    radius = _check_radius(radius, "radius")
    with torch.no_grad():
        return _project_l2(delta, radius)


def project_linf(delta: torch.Tensor, radius: float) -> torch.Tensor:
    """Euclidean projection onto the l-infinity ball of ``radius``: clip every coordinate to
    ``[-radius, radius]`` (the box is a product of intervals, so the projection separates).
    Shapes and radius as in ``project_l2``."""
    delta = _check_vector_tensor(delta, "delta")
    radius = _check_radius(radius, "radius")
    with torch.no_grad():
        return _project_linf(delta, radius)


def project_l1(delta: torch.Tensor, radius: float) -> torch.Tensor:
    """Exact Euclidean projection onto the l1 ball of ``radius`` (Duchi et al., ICML 2008).

    Outside the ball the projection soft-thresholds,
    ``P(v)_i = sign(v_i) * max(|v_i| - theta, 0)``, with the unique ``theta > 0`` that puts the
    result on the sphere, ``sum_i max(|v_i| - theta, 0) = radius``; inside it is the identity
    (``theta = 0``). ``theta`` comes from sorting: with ``u`` the magnitudes in decreasing order
    and ``c_j = u_1 + ... + u_j``, Duchi et al. take ``theta = (c_rho - radius) / rho`` with
    ``rho = max{j : u_j > (c_j - radius) / j}``. We use the equivalent closed form
    ``theta = max_j (c_j - radius) / j``: ``g(j) = (c_j - radius) / j`` increases from ``j`` to
    ``j + 1`` exactly when ``j + 1`` satisfies Duchi's condition, which holds on a prefix
    ``1..rho``, so the maximum of ``g`` is at ``rho`` (no gather, and no reliance on the prefix
    property in floating point). To avoid cancellation when the vector is much longer than the
    radius (the MAS displacement typically is), everything is computed relative to the largest
    magnitude ``u_1``: ``theta - u_1 = max_j (C_j - radius) / j`` with
    ``C_j = sum_{k<=j} (u_k - u_1)``, and ``|v_i| - theta = (|v_i| - u_1) - (theta - u_1)``. The
    support's magnitudes lie within ``radius`` of ``u_1``, so the rounding error is of the order
    of ``eps * radius`` rather than ``eps * ||v||``; when only one coordinate survives it gets
    exactly ``radius``. Rows with ``||v||_1 <= radius`` are returned unchanged, exactly.
    O(d log d) per row, vectorised over the batch; computed in numpy, so ``delta`` is a CPU tensor.

    In 2-D this often zeroes the smaller coordinate, so l1 attacks tend to spend the whole budget
    on one actuator. Shapes and radius as in ``project_l2``; ``radius == 0`` returns zeros.
    """
    delta = _check_vector_tensor(delta, "delta")
    radius = _check_radius(radius, "radius")
    with torch.no_grad():
        return _project_l1(delta, radius)


PROJECTIONS: dict[str, Callable[[torch.Tensor, float], torch.Tensor]] = {
    "l1": project_l1,
    "l2": project_l2,
    "linf": project_linf,
}
"""Public, checked projections by norm name: ``PROJECTIONS[norm](delta, radius)``."""

_UNCHECKED_PROJECTIONS = {"l1": _project_l1, "l2": _project_l2, "linf": _project_linf}


# ----------------------------------------------------------------------------------------------
# MAS attack
# ----------------------------------------------------------------------------------------------


@torch.no_grad()
def mas_attack(
    action: torch.Tensor,
    mean,
    std,
    *,
    norm: str,
    budget: float,
    step_size: float = 3.0,
    tolerance: float = -math.inf,
    max_iterations: int = 25,
    low: float = -1.0,
    high: float = 1.0,
) -> AttackResult:
    """MAS attack (Lee et al. 2020) as the authors' released code computes it.

    Shapes: ``action`` is ``(..., d)``; ``mean`` and ``std`` broadcast to it (typically ``mean``
    has the action's shape and ``std`` is ``(d,)``, a state-independent standard deviation).
    They are cast to the action's dtype and device.

    Per sample:

    1. ``a0 = clip(action, low, high)``, ``a = a0``.
    2. One step is gradient descent on the Gaussian density, per dimension:
       ``a <- a - step_size * grad``, ``grad = -(a - mu) / (s^3 sqrt(2 pi)) *
       exp(-(a - mu)^2 / (2 s^2))``. The constants ``step_size / (s^3 sqrt(2 pi))`` and
       ``-1 / (2 s^2)`` are computed once, before the loop.
    3. Two steps are always taken. Then, while some coordinate of the sample moved by more than
       ``tolerance`` (strictly) in its last step, another step is taken, at most
       ``max_iterations`` more. In a batch, converged samples are frozen (masked) while the
       others go on, so a batched call gives what one call per sample gives; the loop exits as
       soon as no sample is active. No clipping inside the loop.
    4. ``delta = P_budget(a - a0)`` with the exact projection of ``norm`` (``PROJECTIONS``).
    5. Executed action ``clip(a0 + delta, low, high)``.

    ``tolerance`` may be any non-NaN float. The default ``-inf`` is the released code's loop:
    it evaluates ``.any()`` before comparing with epsilon, so its test is a boolean against 0.1
    and in practice never stops early (docs/method.md, "The MAS attack"); every sample then takes
    all ``2 + max_iterations`` steps (this path needs no mask and no host sync). The ablation
    chose it (a robust agent trained under it moves beyond the CIs of one trained with 0.1).
    ``tolerance=0.1`` follows the paper's stated intent (iterate "until the adversarial actions
    saturate", stop once no coordinate moves by more than 0.1).
    ``tolerance=inf`` gives exactly two steps.

    ``budget`` may be ``inf`` (no projection). Returns ``AttackResult(action, delta,
    iterations)``; ``iterations`` (int64, shape ``action.shape[:-1]``) counts the steps per
    sample including the first two. Runs under ``torch.no_grad`` in the action's dtype, on the
    CPU (the steps run in numpy, see ``_descend``).

    Raises ``ValueError`` (naming the argument) for a negative/NaN budget, a negative/NaN/
    infinite step_size, a negative or non-integer max_iterations, a NaN tolerance, an unknown
    norm, an action that is not a float32 or float64 CPU tensor, a mean or std that does not
    broadcast to the action's shape, a std that is not positive and finite everywhere (or so
    small that ``1 / std^3`` overflows in the dtype), or ``low >= high``.
    """
    action = _check_vector_tensor(action, "action")
    norm = _check_norm(norm)
    budget = _check_radius(budget, "budget")
    step_size = _check_radius(step_size, "step_size", allow_inf=False)
    try:
        max_iterations = operator.index(max_iterations)
    except TypeError:
        raise ValueError(f"max_iterations must be an integer, got {max_iterations!r}") from None
    if max_iterations < 0:
        raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
    try:
        tolerance = float(tolerance)
    except (TypeError, ValueError):
        raise ValueError(f"tolerance must be a number, got {tolerance!r}") from None
    if math.isnan(tolerance):
        raise ValueError("tolerance must not be NaN")
    low, high = _check_bounds(low, high)
    if action.device.type != "cpu" or action.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"action must be a float32 or float64 CPU tensor, got {action.dtype} "
                         f"on {action.device}")

    dtype = action.dtype
    mean = torch.as_tensor(mean, dtype=dtype).detach()
    std = torch.as_tensor(std, dtype=dtype).detach()
    for name, tensor in (("mean", mean), ("std", std)):
        if not _broadcasts_to(tensor.shape, action.shape):
            raise ValueError(
                f"{name} of shape {tuple(tensor.shape)} does not broadcast to the action's "
                f"shape {tuple(action.shape)}"
            )
    gain, curvature = _density_constants(std, step_size)

    # clip, subtract, add: exact or correctly rounded, so numpy gives torch's bits (see _descend)
    start = np.minimum(np.maximum(action.detach().numpy(), low), high)
    with np.errstate(over="ignore", invalid="ignore"):  # as silent as torch, for points far out
        point, iterations = _descend(start, mean.numpy(), gain, curvature, tolerance=tolerance,
                                     max_iterations=max_iterations)
    delta = _UNCHECKED_PROJECTIONS[norm](torch.from_numpy(point - start), budget)
    executed = np.minimum(np.maximum(start + delta.numpy(), low), high)
    return AttackResult(action=torch.from_numpy(executed), delta=delta,
                        iterations=torch.from_numpy(iterations))


_last_constants: list = [None, None]  # [key, (gain, curvature)] of the last std seen


def _density_constants(std: torch.Tensor, step_size: float) -> tuple[np.ndarray, np.ndarray]:
    """The constants of one descent step (see ``_descend``), read-only numpy arrays of std's shape:

        gain = step_size / (s^3 sqrt(2 pi)),  curvature = -1 / (2 s^2).

    Raises ``ValueError`` unless std is positive and finite everywhere and ``1 / std^3`` is
    finite. The constants of the last std are kept: std changes only when the policy is updated,
    and the attack runs at every environment step.
    """
    key = (std.numpy().tobytes(), std.shape, std.dtype, step_size)
    if _last_constants[0] == key:
        return _last_constants[1]
    smallest_std, largest_std = torch.aminmax(std)  # NaN propagates, so NaN fails below
    if not (float(smallest_std) > 0.0 and float(largest_std) < math.inf):
        raise ValueError("std must be positive and finite everywhere")
    gain = std.pow(-3).mul_(step_size / _SQRT_TWO_PI)
    if not float(gain.max()) < math.inf:
        raise ValueError(f"std is too small for {std.dtype}: 1 / std^3 overflows")
    curvature = std.pow(-2).mul_(-0.5)
    constants = (gain.numpy(), curvature.numpy())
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
    sample (int64, ``start.shape[:-1]``); the loop of ``mas_attack``, steps 2 and 3.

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
# random control
# ----------------------------------------------------------------------------------------------


def _unit_sphere_direction(
    shape: torch.Size, norm: str, generator: torch.Generator, dtype, device
) -> torch.Tensor:
    """Directions uniform on the unit sphere of ``norm`` (surface measure), shape ``(..., d)``.

    l2:   a standard Gaussian vector divided by its l2 norm (rotation invariance).
    l1:   i.i.d. Laplace coordinates (exponential magnitudes with random signs) divided by their
          l1 norm: normalised exponentials are uniform on the simplex (Dirichlet(1, ..., 1)), and
          the 2^d signed simplices are the equal-area faces of the l1 sphere.
    linf: pick one of the 2d faces of the cube uniformly (a coordinate and a sign; all faces have
          equal area), set that coordinate to +-1 and draw the others uniform on [-1, 1].
    """
    d = shape[-1]
    if norm == "l2":
        gaussian = torch.randn(shape, generator=generator, dtype=dtype, device=device)
        return gaussian / torch.linalg.vector_norm(gaussian, dim=-1, keepdim=True)
    if norm == "l1":
        magnitude = torch.empty(shape, dtype=dtype, device=device).exponential_(generator=generator)
        sign = torch.randint(0, 2, shape, generator=generator, device=device).to(dtype) * 2 - 1
        return sign * magnitude / magnitude.sum(dim=-1, keepdim=True)
    # linf
    direction = torch.rand(shape, generator=generator, dtype=dtype, device=device) * 2 - 1
    face = torch.randint(0, d, (*shape[:-1], 1), generator=generator, device=device)
    face_sign = torch.randint(0, 2, (*shape[:-1], 1), generator=generator, device=device)
    return direction.scatter(-1, face, face_sign.to(dtype) * 2 - 1)


@torch.no_grad()
def random_attack(
    action: torch.Tensor,
    *,
    norm: str,
    budget: float,
    generator: torch.Generator,
    fraction: str = "uniform",
    low: float = -1.0,
    high: float = 1.0,
) -> AttackResult:
    """Random control of the same budget and norm, as in the authors' code.

    Per sample (``action`` is ``(..., d)``): a direction ``u`` uniform on the unit sphere of
    ``norm`` (see ``_unit_sphere_direction``), a fraction ``f ~ U[0, 1)``, one per sample
    (``fraction="uniform"``, the authors' code; ``fraction="full"`` takes ``f = 1``, a control
    of the same size as the MAS attack, whose projection nearly always binds),
    ``delta = f * budget * u`` (so ``||delta|| = f * budget``), executed action
    ``clip(clip(action, low, high) + delta, low, high)``. ``iterations`` is all zeros. All draws
    come from ``generator`` (a ``torch.Generator`` on the action's device), so a seeded
    generator reproduces the attack.

    ``budget`` must be finite and >= 0. Raises ``ValueError`` naming the bad argument.
    """
    action = _check_vector_tensor(action, "action")
    norm = _check_norm(norm)
    budget = _check_radius(budget, "budget", allow_inf=False)
    low, high = _check_bounds(low, high)
    if not isinstance(generator, torch.Generator):
        raise ValueError(f"generator must be a torch.Generator, got {type(generator).__name__}")

    if fraction not in ("uniform", "full"):
        raise ValueError(f"fraction must be 'uniform' or 'full', got {fraction!r}")

    dtype, device = action.dtype, action.device
    direction = _unit_sphere_direction(action.shape, norm, generator, dtype, device)
    if fraction == "uniform":
        scale = torch.rand((*action.shape[:-1], 1), generator=generator, dtype=dtype, device=device) * budget
    else:
        scale = budget
    delta = direction * scale
    start = action.clamp(low, high)
    executed = (start + delta).clamp(low, high)
    iterations = torch.zeros(action.shape[:-1], dtype=torch.int64, device=device)
    return AttackResult(action=executed, delta=delta, iterations=iterations)
