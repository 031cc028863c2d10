"""Action-space attacks: the MAS attack of the authors' code, its random control, the projections.

This module is the method, written once to be read: ``mas_attack`` states the attack step by step
the way the paper's Section III and the authors' released code compute it (docs/method.md,
section 2, holds the long form and the code it follows), in plain torch. Training and evaluation
call ``study.fast_attack.mas_attack``, the same attack bit for bit at a fraction of the cost,
which tests/test_attack.py checks against this one.

Conventions: every function takes torch tensors batched over any leading dimensions, the last
dimension being the action; runs under ``torch.no_grad`` on the CPU; returns the action's dtype.
"""

from __future__ import annotations

import math
import operator
from typing import Callable, NamedTuple

import torch

__all__ = [
    "AttackResult",
    "NORMS",
    "PROJECTIONS",
    "fixed_push_attack",
    "mas_attack",
    "push_direction",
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
    # zero row, so the identity there is exact.
    return delta / (length / radius).clamp(min=1.0)


def _project_linf(delta: torch.Tensor, radius: float) -> torch.Tensor:
    if radius == 0.0:
        return torch.zeros_like(delta)
    return delta.clamp(-radius, radius)


def _project_l1(delta: torch.Tensor, radius: float) -> torch.Tensor:
    if radius == 0.0:
        return torch.zeros_like(delta)
    if radius == math.inf:
        return delta.clone()
    magnitude = delta.abs()
    inside = magnitude.sum(dim=-1, keepdim=True) <= radius
    sorted_magnitude = magnitude.sort(dim=-1, descending=True).values
    largest = sorted_magnitude[..., :1]
    rank = torch.arange(1, delta.shape[-1] + 1, dtype=delta.dtype)
    # theta - u_1 = max_j (C_j - radius) / j with C_j = sum_{k <= j} (u_k - u_1) <= 0
    shifted_threshold = ((sorted_magnitude - largest).cumsum(dim=-1) - radius).div(rank).amax(dim=-1, keepdim=True)
    shrunk = (magnitude - largest - shifted_threshold).clamp(min=0.0)  # |v_i| - theta, >= 0
    return torch.where(inside, delta, delta.sign() * shrunk)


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
    O(d log d) per row, vectorised over the batch.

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

UNCHECKED_PROJECTIONS = {"l1": _project_l1, "l2": _project_l2, "linf": _project_linf}
"""The same projections without the argument checks (for callers that made them)."""


# ----------------------------------------------------------------------------------------------
# MAS attack
# ----------------------------------------------------------------------------------------------


class MasArguments(NamedTuple):
    """The arguments of ``mas_attack``, checked; mean and std as tensors of the action's dtype."""

    action: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor
    norm: str
    budget: float
    step_size: float
    tolerance: float
    max_iterations: int
    low: float
    high: float


def check_mas_arguments(action, mean, std, norm, budget, step_size, tolerance, max_iterations, low,
                        high) -> MasArguments:
    """``mas_attack``'s arguments checked (all but std's values: see ``density_constants``).

    Raises ``ValueError`` naming the argument, as ``mas_attack`` documents.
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
    mean = torch.as_tensor(mean, dtype=action.dtype).detach()
    std = torch.as_tensor(std, dtype=action.dtype).detach()
    for name, tensor in (("mean", mean), ("std", std)):
        if not _broadcasts_to(tensor.shape, action.shape):
            raise ValueError(
                f"{name} of shape {tuple(tensor.shape)} does not broadcast to the action's "
                f"shape {tuple(action.shape)}"
            )
    return MasArguments(action, mean, std, norm, budget, step_size, tolerance, max_iterations, low, high)


def density_constants(std: torch.Tensor, step_size: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The two constants of a descent step, tensors of std's shape:

        gain = step_size / (s^3 sqrt(2 pi)),  curvature = -1 / (2 s^2).

    Raises ``ValueError`` unless std is positive and finite everywhere and ``1 / std^3`` is finite.
    """
    smallest_std, largest_std = torch.aminmax(std)  # NaN propagates, so NaN fails below
    if not (float(smallest_std) > 0.0 and float(largest_std) < math.inf):
        raise ValueError("std must be positive and finite everywhere")
    gain = std.pow(-3).mul_(step_size / _SQRT_TWO_PI)
    if not float(gain.max()) < math.inf:
        raise ValueError(f"std is too small for {std.dtype}: 1 / std^3 overflows")
    return gain, std.pow(-2).mul_(-0.5)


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

    The attacker sees the agent's Gaussian policy at the current state, mean ``mu`` and standard
    deviation ``s`` per action dimension, and the action the agent sampled; it moves the action
    away from where the policy puts its probability mass and executes the moved action. Shapes:
    ``action`` is ``(..., d)``; ``mean`` and ``std`` broadcast to it (typically ``mean`` has the
    action's shape and ``std`` is ``(d,)``). Per sample:

    1. Start point ``a0 = clip(action, low, high)``; ``a = a0``.
    2. One step is gradient **descent** on the policy **density** (not its log), per dimension:
       ``a <- a - step_size * d/da N(a; mu, s)`` with the closed form
       ``d/da N(a; mu, s) = -(a - mu) / (s^3 sqrt(2 pi)) * exp(-(a - mu)^2 / (2 s^2))``
       (autograd's value, at a fraction of its cost). It pushes every coordinate away from the
       mean along ``sign(a - mu)``; a coordinate exactly at the mean never moves.
    3. Two steps, then another while some coordinate of the sample moved by more than
       ``tolerance`` (strictly) in its last step, at most ``max_iterations`` more. Converged
       samples are frozen while the others go on, so a batched call gives what one call per
       sample gives. No clipping inside the loop.
    4. One projection: ``delta = P_budget(a - a0)``, the exact Euclidean projection of ``norm``.
    5. Executed action ``clip(a0 + delta, low, high)``.

    ``tolerance``: the default ``-inf`` is the released code's loop, whose test evaluates
    ``.any()`` before comparing with epsilon and so never stops early (docs/method.md, section 2):
    every sample takes all ``2 + max_iterations`` steps; the ablation chose it.
    ``tolerance=0.1`` is the paper's stated intent (iterate "until the adversarial actions
    saturate"); ``tolerance=inf`` gives exactly two steps. ``budget`` may be ``inf`` (no
    projection). ``iterations`` counts the steps per sample including the first two.

    Raises ``ValueError`` (naming the argument) for a negative/NaN budget, a negative/NaN/
    infinite step_size, a negative or non-integer max_iterations, a NaN tolerance, an unknown
    norm, an action that is not a float32 or float64 CPU tensor, a mean or std that does not
    broadcast to the action's shape, a std that is not positive and finite everywhere (or so
    small that ``1 / std^3`` overflows in the dtype), or ``low >= high``.
    """
    args = check_mas_arguments(action, mean, std, norm, budget, step_size, tolerance, max_iterations, low, high)
    gain, curvature = density_constants(args.std, args.step_size)

    def descent_step(a: torch.Tensor) -> torch.Tensor:
        """-step_size * d/da N(a; mu, s), elementwise."""
        offset = a - args.mean
        return (offset * offset).mul_(curvature).exp_().mul_(gain).mul_(offset)

    start = args.action.clamp(args.low, args.high)
    point = start + descent_step(start)
    last_step = descent_step(point)
    point = point + last_step
    iterations = torch.full((*start.shape[:-1], 1), 2, dtype=torch.int64)
    if args.max_iterations and args.tolerance != math.inf:
        active = last_step.abs().amax(dim=-1, keepdim=True) > args.tolerance
        for _ in range(args.max_iterations):
            if not bool(active.any()):
                break
            last_step = descent_step(point).mul_(active)
            point = point + last_step
            iterations += active
            active &= last_step.abs().amax(dim=-1, keepdim=True) > args.tolerance
    delta = UNCHECKED_PROJECTIONS[args.norm](point - start, args.budget)
    return AttackResult(action=(start + delta).clamp(args.low, args.high), delta=delta,
                        iterations=iterations.squeeze(-1))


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


def push_direction(norm: str, index: int, count: int) -> torch.Tensor:
    """Direction `index` of a grid of `count` on the unit sphere of `norm` in the 2-D action space:
    the point of that sphere in the direction of angle 2 pi index / count, counted from +main
    engine (1, 0) towards +lateral (0, 1): (cos t, sin t) / ||(cos t, sin t)||. With `count` a
    multiple of 4 the axis directions (1, 0), (0, 1), (-1, 0), (0, -1) are indices 0, count / 4,
    count / 2 and 3 count / 4, exactly. Shape (2,), float32."""
    norm = _check_norm(norm)
    if count < 4 or count % 4 or not 0 <= index < count:
        raise ValueError(f"a push grid needs count a positive multiple of 4 and 0 <= index < count, got {index} of {count}")
    if index % (count // 4) == 0:  # exact axes: cos and sin of multiples of pi / 2 are not exact in floats
        quarter = index // (count // 4)
        return torch.tensor(((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[quarter])
    angle = 2.0 * math.pi * index / count
    direction = torch.tensor((math.cos(angle), math.sin(angle)), dtype=torch.float64)
    order = {"l1": 1.0, "l2": 2.0, "linf": math.inf}[norm]
    return (direction / torch.linalg.vector_norm(direction, ord=order)).to(torch.float32)


def fixed_push_attack(action: torch.Tensor, *, delta: torch.Tensor, low: float = -1.0,
                      high: float = 1.0) -> AttackResult:
    """The same displacement at every step: executed action clip(clip(action) + delta), the way MAS's
    projected displacement and the random control's are executed. `delta` (d,) is the push (a
    direction of `push_direction` times the budget); iterations are zeros."""
    action = _check_vector_tensor(action, "action")
    low, high = _check_bounds(low, high)
    delta = torch.as_tensor(delta, dtype=action.dtype).expand(action.shape)
    executed = (action.clamp(low, high) + delta).clamp(low, high)
    return AttackResult(action=executed, delta=delta, iterations=torch.zeros(action.shape[:-1], dtype=torch.int64))
