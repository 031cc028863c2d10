"""Tests of study.attack against independent references.

The projections are checked against references computed another way in float64 (bisection on the
soft threshold for l1, rescaling for l2, clipping for l-infinity) and against the optimality
conditions of a Euclidean projection. The MAS attack is checked against a plain scalar python
re-implementation of the authors' loop (math module, one sample at a time). The fast path that
training and evaluation call (study.fast_attack) is checked bit for bit against study.attack.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from study import fast_attack
from study.attack import (
    PROJECTIONS,
    AttackResult,
    mas_attack,
    project_l1,
    project_l2,
    project_linf,
    random_attack,
)

NORMS = ("l1", "l2", "linf")
ORD = {"l1": 1.0, "l2": 2.0, "linf": math.inf}
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ----------------------------------------------------------------------------------------------
# references
# ----------------------------------------------------------------------------------------------


def reference_project_l1(v: list[float], r: float) -> list[float]:
    """Bisection on the soft threshold theta: sum_i max(|v_i| - theta, 0) = r."""
    if r == 0.0:
        return [0.0] * len(v)
    if sum(abs(x) for x in v) <= r:
        return list(v)
    lo, hi = 0.0, max(abs(x) for x in v)  # excess(lo) > r >= excess(hi) = 0
    for _ in range(2000):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if sum(max(abs(x) - mid, 0.0) for x in v) > r:
            lo = mid
        else:
            hi = mid
    theta = 0.5 * (lo + hi)
    return [math.copysign(max(abs(x) - theta, 0.0), x) for x in v]


def reference_project_l2(v: list[float], r: float) -> list[float]:
    length = math.sqrt(sum(x * x for x in v))
    if length <= r:
        return list(v)
    return [x * (r / length) for x in v]


def reference_project_linf(v: list[float], r: float) -> list[float]:
    return [min(max(x, -r), r) for x in v]


REFERENCE_PROJECTIONS = {
    "l1": reference_project_l1,
    "l2": reference_project_l2,
    "linf": reference_project_linf,
}


def reference_mas(
    action, mean, std, *, norm, budget, step_size=3.0, tolerance=float("-inf"), max_iterations=25,
    low=-1.0, high=1.0,
):
    """One sample, plain python: returns (executed action, delta, iterations)."""
    start = [min(max(x, low), high) for x in action]

    def descend(point):
        new_point, moved = [], 0.0
        for x, mu, s in zip(point, mean, std):
            density_gradient = (
                -(x - mu) / (s**3 * math.sqrt(2.0 * math.pi))
                * math.exp(-((x - mu) ** 2) / (2.0 * s**2))
            )
            step = -step_size * density_gradient
            new_point.append(x + step)
            moved = max(moved, abs(step))
        return new_point, moved

    point, _ = descend(start)
    point, moved = descend(point)
    iterations = 2
    for _ in range(max_iterations):
        if not moved > tolerance:
            break
        point, moved = descend(point)
        iterations += 1
    delta = REFERENCE_PROJECTIONS[norm]([x - x0 for x, x0 in zip(point, start)], budget)
    executed = [min(max(x0 + d, low), high) for x0, d in zip(start, delta)]
    return executed, delta, iterations


def reference_mas_batch(action, mean, std, **kwargs):
    """Reference over the rows of (n, d) arrays, mean/std broadcast to (n, d)."""
    action = np.asarray(action, dtype=np.float64)
    mean = np.broadcast_to(np.asarray(mean, dtype=np.float64), action.shape)
    std = np.broadcast_to(np.asarray(std, dtype=np.float64), action.shape)
    rows = [
        reference_mas(list(a), list(m), list(s), **kwargs)
        for a, m, s in zip(action.tolist(), mean.tolist(), std.tolist())
    ]
    executed = np.array([r[0] for r in rows])
    delta = np.array([r[1] for r in rows])
    iterations = np.array([r[2] for r in rows])
    return executed, delta, iterations


def mixed_batch(seed: int, n: int = 48, d: int = 2):
    """Samples that converge at different iterations: stds from 0.1 to 1.5 and start offsets from
    the mean from 1e-4 to 1 (log-uniform, random sign), plus rows at the mean and outside bounds."""
    rng = np.random.default_rng(seed)
    mean = rng.uniform(-0.9, 0.9, size=(n, d))
    std = np.exp(rng.uniform(math.log(0.1), math.log(1.5), size=(n, d)))
    offset = np.exp(rng.uniform(math.log(1e-4), 0.0, size=(n, d))) * rng.choice([-1.0, 1.0], (n, d))
    action = mean + offset
    action[0] = mean[0]  # exactly at the mean: no gradient
    action[1] = 1.7  # outside the bounds: clipped first
    action[2] = -2.5
    return action, mean, std


def lp_norm(x: torch.Tensor, norm: str) -> torch.Tensor:
    return torch.linalg.vector_norm(x, ord=ORD[norm], dim=-1)


# ----------------------------------------------------------------------------------------------
# projections
# ----------------------------------------------------------------------------------------------

TIE_VALUES = [0.0, 0.5, -0.5, 1.0, -1.0, 2.0, -2.0, 1e-3, -1e-3]
coordinate = st.one_of(
    st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False),
    st.sampled_from(TIE_VALUES),
)


@st.composite
def projection_case(draw):
    """(batch of vectors as a float64 array (n, d), radius, norm)."""
    norm = draw(st.sampled_from(NORMS))
    d = draw(st.integers(1, 6))
    n = draw(st.integers(1, 4))
    rows = draw(st.lists(st.lists(coordinate, min_size=d, max_size=d), min_size=n, max_size=n))
    if draw(st.booleans()):  # repeated magnitudes within a row
        rows[0] = [draw(st.sampled_from([1.0, -1.0])) * abs(rows[0][0])] * d
    array = np.array(rows, dtype=np.float64)
    kind = draw(st.sampled_from(["random", "zero", "boundary", "inside", "small"]))
    first_norm = float(np.linalg.norm(array[0], ord={"l1": 1, "l2": 2, "linf": np.inf}[norm]))
    if kind == "zero":
        radius = 0.0
    elif kind == "boundary":
        radius = first_norm
    elif kind == "inside":
        radius = first_norm * 2.0 + 1.0
    elif kind == "small":
        radius = draw(st.floats(1e-6, 1e-2))
    else:
        radius = draw(st.floats(0.0, 20.0))
    return array, radius, norm


def reference_rows(array: np.ndarray, radius: float, norm: str) -> np.ndarray:
    return np.array([REFERENCE_PROJECTIONS[norm](list(row), radius) for row in array.tolist()])


@SETTINGS
@given(projection_case())
def test_projection_matches_reference(case):
    array, radius, norm = case
    result = PROJECTIONS[norm](torch.from_numpy(array), radius)
    assert result.dtype == torch.float64 and result.shape == array.shape
    np.testing.assert_allclose(result.numpy(), reference_rows(array, radius, norm), rtol=0, atol=1e-10)


@SETTINGS
@given(projection_case())
def test_projection_properties(case):
    array, radius, norm = case
    project = PROJECTIONS[norm]
    v = torch.from_numpy(array)
    p = project(v, radius)
    # inside the ball
    assert bool((lp_norm(p, norm) <= radius * (1 + 1e-12) + 1e-12).all())
    # idempotent
    torch.testing.assert_close(project(p, radius), p, rtol=0, atol=1e-12)
    # identity inside the ball (exactly), zeros for radius 0
    if radius == 0.0:
        assert bool((p == 0).all())
    else:
        # exact in the interior; on the boundary the norm's rounding decides, so within rounding
        interior = lp_norm(v, norm) <= radius * (1 - 1e-12)
        assert torch.equal(p[interior], v[interior])
        boundary = lp_norm(v, norm) <= radius
        torch.testing.assert_close(p[boundary], v[boundary], rtol=1e-13, atol=1e-13)
    # Optimality certificate: p is the projection iff <v - p, y - p> <= 0 for every y in the ball,
    # i.e. support_function(v - p) = radius * dual_norm(v - p) <= <v - p, p>.
    g = v - p
    dual = {"l1": math.inf, "l2": 2.0, "linf": 1.0}[norm]
    support = radius * torch.linalg.vector_norm(g, ord=dual, dim=-1)
    scale = 1.0 + v.abs().amax(dim=-1) ** 2 + radius**2
    assert bool((support - (g * p).sum(-1) <= 1e-10 * scale).all())
    # and directly: no random point of the ball is closer to v than p
    gen = torch.Generator().manual_seed(0)
    for _ in range(8):
        y = random_attack(torch.zeros_like(v), norm=norm, budget=radius, generator=gen).delta
        assert bool(((v - p).norm(dim=-1) <= (v - y).norm(dim=-1) + 1e-9).all())


@SETTINGS
@given(projection_case())
def test_l1_projection_optimality_condition(case):
    """Outside the ball: ||p||_1 = r, and there is theta >= 0 with p_i = sign(v_i)(|v_i| - theta)
    on the support and |v_i| <= theta off it."""
    array, radius, norm = case
    v = torch.from_numpy(array)
    p = project_l1(v, radius)
    for v_row, p_row in zip(v, p):
        if v_row.abs().sum() <= radius or radius == 0.0:
            continue
        tol = 1e-10 * (1.0 + float(v_row.abs().max()))
        assert abs(float(p_row.abs().sum()) - radius) <= tol * len(v_row)
        support = p_row != 0
        if radius <= tol:  # radius below the resolution of v: p may round to 0
            continue
        assert bool(support.any())
        theta = (v_row[support].abs() - p_row[support].abs())
        assert float(theta.max() - theta.min()) <= tol and float(theta.min()) >= -tol
        assert bool((torch.sign(p_row[support]) == torch.sign(v_row[support])).all())
        if bool((~support).any()):
            assert float(v_row[~support].abs().max()) <= float(theta.mean()) + tol


def test_projection_examples_and_shapes():
    v = torch.tensor([3.0, 1.0], dtype=torch.float64)
    # l1 in 2-D zeroes the smaller coordinate when the gap exceeds the radius
    torch.testing.assert_close(project_l1(v, 1.0), torch.tensor([1.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(project_l1(v, 3.0), torch.tensor([2.5, 0.5], dtype=torch.float64))
    torch.testing.assert_close(project_l2(v, 1.0), v / math.sqrt(10.0))
    torch.testing.assert_close(project_linf(v, 2.0), torch.tensor([2.0, 1.0], dtype=torch.float64))
    # ties
    tied = torch.tensor([-2.0, 2.0, 2.0], dtype=torch.float64)
    torch.testing.assert_close(project_l1(tied, 3.0), torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64))
    # any leading dims, float32 kept
    batch = torch.randn(2, 3, 4, generator=torch.Generator().manual_seed(1))
    for norm, project in PROJECTIONS.items():
        out = project(batch, 0.7)
        assert out.shape == batch.shape and out.dtype == torch.float32
        ref = reference_rows(batch.double().reshape(-1, 4).numpy(), 0.7, norm).reshape(2, 3, 4)
        np.testing.assert_allclose(out.numpy(), ref, rtol=0, atol=1e-6)
        assert torch.equal(project(torch.zeros(3, 4), 0.5), torch.zeros(3, 4))
        assert torch.equal(project(batch, 0.0), torch.zeros_like(batch))
        assert torch.equal(project(batch, math.inf), batch)


@pytest.mark.parametrize("norm", NORMS)
def test_projection_of_long_vectors_is_accurate_in_float32(norm):
    """The MAS displacement is often 10-100x the budget: no cancellation error of order
    eps * ||v||, the result is accurate to order eps * radius."""
    gen = torch.Generator().manual_seed(2)
    v = torch.randn(200, 2, generator=gen) * 40.0
    v[:20, 1] = v[:20, 0] * (1 - 1e-3)  # nearly tied magnitudes: both coordinates survive in l1
    v[20:40] = torch.tensor([1000.0, -999.9])
    radius = 0.0168
    p = PROJECTIONS[norm](v, radius)
    reference = reference_rows(v.double().numpy(), float(np.float32(radius)), norm)
    np.testing.assert_allclose(p.double().numpy(), reference, rtol=0, atol=4e-7 * radius)
    if norm == "l1":  # a single surviving coordinate gets exactly the radius
        single = (p != 0).sum(-1) == 1
        assert bool(single.any())
        assert bool((p[single].abs().sum(-1) == torch.tensor(radius)).all())


# ----------------------------------------------------------------------------------------------
# MAS attack against the scalar reference
# ----------------------------------------------------------------------------------------------

MAS_CASES = [
    dict(norm="l2", budget=1.0),
    dict(norm="l2", budget=1.0, tolerance=0.1),
    dict(norm="l1", budget=1.0, tolerance=0.1),
    dict(norm="linf", budget=0.5),
    dict(norm="l1", budget=0.3, tolerance=0.01),
    dict(norm="l2", budget=2.0, tolerance=0.3, max_iterations=3),
    dict(norm="l2", budget=1.0, tolerance=float("-inf"), max_iterations=25),
    dict(norm="l1", budget=1.0, step_size=0.5, low=-2.0, high=0.5),
]


@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("case", MAS_CASES)
def test_mas_matches_scalar_reference_float64(case, d):
    action, mean, std = mixed_batch(seed=10 * d + len(case), d=d)
    result = mas_attack(torch.from_numpy(action), torch.from_numpy(mean), torch.from_numpy(std), **case)
    executed, delta, iterations = reference_mas_batch(action, mean, std, **case)
    assert isinstance(result, AttackResult)
    assert result.action.dtype == torch.float64 and result.iterations.dtype == torch.int64
    assert result.iterations.shape == (action.shape[0],)
    np.testing.assert_array_equal(result.iterations.numpy(), iterations)
    np.testing.assert_allclose(result.delta.numpy(), delta, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(result.action.numpy(), executed, rtol=1e-12, atol=1e-12)
    if case.get("tolerance", float("-inf")) != float("-inf") and case.get("max_iterations", 25) == 25:
        assert len(set(iterations.tolist())) >= 4, "test batch should converge at varied iterations"


@pytest.mark.parametrize("case", MAS_CASES[:4])
def test_mas_matches_scalar_reference_float32(case):
    action, mean, std = mixed_batch(seed=7)
    action32, mean32, std32 = (torch.from_numpy(x).float() for x in (action, mean, std))
    result = mas_attack(action32, mean32, std32, **case)
    assert result.action.dtype == torch.float32 and result.delta.dtype == torch.float32
    executed, delta, iterations = reference_mas_batch(
        action32.double().numpy(), mean32.double().numpy(), std32.double().numpy(), **case
    )
    agree = result.iterations.numpy() == iterations
    assert agree.mean() >= 0.9
    np.testing.assert_allclose(result.action.numpy()[agree], executed[agree], rtol=0, atol=2e-5)
    np.testing.assert_allclose(result.delta.numpy()[agree], delta[agree], rtol=0, atol=2e-5)


def test_mas_state_independent_std_and_broadcast_mean():
    action, mean, _ = mixed_batch(seed=3)
    std = np.array([0.4, 0.9])
    result = mas_attack(torch.from_numpy(action), torch.from_numpy(mean), torch.from_numpy(std), norm="l2", budget=1.0)
    executed, delta, iterations = reference_mas_batch(action, mean, std, norm="l2", budget=1.0)
    np.testing.assert_array_equal(result.iterations.numpy(), iterations)
    np.testing.assert_allclose(result.action.numpy(), executed, rtol=1e-12, atol=1e-12)
    # a python float std and a (d,) mean broadcast too
    single = mas_attack(torch.from_numpy(action), torch.from_numpy(mean[0]), 0.5, norm="l1", budget=1.0)
    executed, _, iterations = reference_mas_batch(action, mean[0], 0.5, norm="l1", budget=1.0)
    np.testing.assert_array_equal(single.iterations.numpy(), iterations)
    np.testing.assert_allclose(single.action.numpy(), executed, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("norm", NORMS)
def test_mas_batched_equals_per_sample(norm):
    action, mean, std = mixed_batch(seed=5, n=24, d=2)
    action, mean, std = (torch.from_numpy(x) for x in (action, mean, std))
    batched = mas_attack(action, mean, std, norm=norm, budget=1.0)
    for i in range(action.shape[0]):
        single = mas_attack(action[i], mean[i], std[i], norm=norm, budget=1.0)
        assert single.iterations.shape == ()
        assert int(single.iterations) == int(batched.iterations[i])
        torch.testing.assert_close(single.action, batched.action[i], rtol=1e-13, atol=1e-13)
        torch.testing.assert_close(single.delta, batched.delta[i], rtol=1e-13, atol=1e-13)
    # several leading dimensions equal the flattened batch
    nested = mas_attack(action.reshape(4, 6, 2), mean.reshape(4, 6, 2), std.reshape(4, 6, 2), norm=norm, budget=1.0)
    assert nested.iterations.shape == (4, 6)
    torch.testing.assert_close(nested.action.reshape(24, 2), batched.action, rtol=1e-13, atol=1e-13)
    assert torch.equal(nested.iterations.reshape(24), batched.iterations)


@pytest.mark.parametrize("max_iterations", [0, 3, 25])
def test_mas_minus_inf_tolerance_runs_every_step(max_iterations):
    action, mean, std = mixed_batch(seed=11)
    kwargs = dict(norm="l2", budget=1.0, tolerance=float("-inf"), max_iterations=max_iterations)
    result = mas_attack(torch.from_numpy(action), torch.from_numpy(mean), torch.from_numpy(std), **kwargs)
    assert bool((result.iterations == 2 + max_iterations).all())
    executed, _, iterations = reference_mas_batch(action, mean, std, **kwargs)
    assert (iterations == 2 + max_iterations).all()
    np.testing.assert_allclose(result.action.numpy(), executed, rtol=1e-12, atol=1e-12)
    infinite = mas_attack(torch.from_numpy(action), torch.from_numpy(mean), torch.from_numpy(std), norm="l2", budget=1.0, tolerance=math.inf)
    assert bool((infinite.iterations == 2).all())


@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    norm=st.sampled_from(NORMS),
    budget=st.one_of(st.just(0.0), st.floats(0.0, 3.0)),
    bounds=st.sampled_from([(-1.0, 1.0), (-2.0, 0.5), (0.0, 1.0)]),
    dtype=st.sampled_from([torch.float32, torch.float64]),
)
def test_mas_invariants(seed, norm, budget, bounds, dtype):
    low, high = bounds
    action, mean, std = mixed_batch(seed=seed, n=12, d=2)
    action, mean, std = (torch.from_numpy(x).to(dtype) for x in (action, mean, std))
    result = mas_attack(action, mean, std, norm=norm, budget=budget, low=low, high=high)
    start = action.clamp(low, high)
    assert bool(((result.action >= low) & (result.action <= high)).all())
    assert torch.equal(result.action, (start + result.delta).clamp(low, high))
    assert bool((lp_norm(result.delta, norm) <= budget * (1 + 1e-5) + 1e-7).all())
    assert bool(((result.iterations >= 2) & (result.iterations <= 27)).all())
    if budget == 0.0:
        assert bool((result.delta == 0).all()) and torch.equal(result.action, start)


@pytest.mark.parametrize("tolerance", [0.1, float("-inf")])
@pytest.mark.parametrize("norm", NORMS)
def test_mas_action_at_mean_does_nothing(norm, tolerance):
    mean = torch.tensor([[0.3, -0.2], [0.0, 0.9]], dtype=torch.float64)
    result = mas_attack(mean.clone(), mean, torch.tensor([0.5, 0.1]), norm=norm, budget=1.0, tolerance=tolerance)
    assert bool((result.delta == 0).all())
    assert torch.equal(result.action, mean)
    # one coordinate at the mean stays put (the density gradient is zero there)
    action = torch.tensor([0.3, 0.0], dtype=torch.float64)
    one = mas_attack(action, torch.tensor([0.3, -0.2], dtype=torch.float64), 0.5, norm="l2", budget=1.0)
    assert float(one.delta[0]) == 0.0 and float(one.delta[1]) > 0.0


def test_mas_pushes_away_from_mean_and_budget_binds():
    """alpha = 3 makes the raw displacement much larger than B = 1, so the projection binds."""
    gen = torch.Generator().manual_seed(0)
    mean = torch.rand(64, 2, generator=gen) * 1.2 - 0.6
    std = torch.tensor([0.5, 0.5])
    action = mean + std * torch.randn(64, 2, generator=gen)
    result = mas_attack(action, mean, std, norm="l2", budget=1.0)
    start = action.clamp(-1, 1)
    moved = result.delta != 0
    assert bool((torch.sign(result.delta[moved]) == torch.sign(start - mean)[moved]).all())
    assert float((lp_norm(result.delta, "l2") > 0.999).float().mean()) > 0.9


def test_mas_no_grad_and_dtype():
    action = torch.tensor([[0.1, -0.2]], requires_grad=True)
    mean = torch.zeros(1, 2, requires_grad=True)
    result = mas_attack(action, mean, torch.tensor([0.5, 0.5]), norm="l1", budget=1.0)
    assert not result.action.requires_grad and not result.delta.requires_grad
    assert result.action.dtype == torch.float32



@SETTINGS
@given(
    norm=st.sampled_from(["l1", "l2"]),
    seed=st.integers(0, 2**31 - 1),
    batch=st.integers(1, 40),
    d=st.integers(1, 4),
    scale=st.sampled_from([1e-6, 0.3, 1.0, 3.0, 1e4]),
    radius=st.sampled_from([0.0, 1e-40, 1e-3, 0.1, 0.5, 1.0, 2.0, math.inf]),
    ties=st.booleans(),
    dtype=st.sampled_from([torch.float32, torch.float64]),
)
def test_fast_projections_equal_the_reference_bit_for_bit(norm, seed, batch, d, scale, radius, ties, dtype):
    gen = torch.Generator().manual_seed(seed)
    delta = torch.randn(batch, d, generator=gen, dtype=dtype) * scale
    if ties:  # equal magnitudes and exact zeros, where a sort or a sum could tell orders apart
        delta[:, -1] = -delta[:, 0]
        delta[0] = 0.0
    expected = PROJECTIONS[norm](delta.clone(), radius)
    projected = fast_attack.PROJECTIONS[norm](delta, radius)
    assert torch.equal(projected, expected) and projected.dtype == dtype
    assert torch.equal(torch.signbit(projected), torch.signbit(expected))

@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    batch=st.integers(1, 40),
    d=st.integers(1, 3),
    norm=st.sampled_from(NORMS),
    budget=st.sampled_from([0.0, 0.3, 1.0, math.inf]),
    tolerance=st.sampled_from([-math.inf, 0.0, 0.01, 0.1, math.inf]),
    max_iterations=st.sampled_from([0, 1, 5, 25]),
    dtype=st.sampled_from([torch.float32, torch.float64]),
)
def test_fast_mas_equals_the_reference_bit_for_bit(seed, batch, d, norm, budget, tolerance, max_iterations, dtype):
    """study.fast_attack changes the attack's cost, not one bit of its result: batch sizes that are
    and are not multiples of a SIMD width, every norm, loop and dtype."""
    gen = torch.Generator().manual_seed(seed)
    mean = torch.randn(batch, d, generator=gen, dtype=dtype)
    std = torch.rand(d, generator=gen, dtype=dtype) * 1.2 + 0.05
    action = mean + std * torch.randn(batch, d, generator=gen, dtype=dtype) * 3.0
    kwargs = dict(norm=norm, budget=budget, tolerance=tolerance, max_iterations=max_iterations)
    fast, reference = fast_attack.mas_attack(action, mean, std, **kwargs), mas_attack(action, mean, std, **kwargs)
    for name in AttackResult._fields:
        assert torch.equal(getattr(fast, name), getattr(reference, name)), name
        assert torch.equal(torch.signbit(getattr(fast, name)), torch.signbit(getattr(reference, name))), name
    assert fast.action.dtype == fast.delta.dtype == dtype


# ----------------------------------------------------------------------------------------------
# random control
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("norm", NORMS)
def test_random_attack_budget_reproducibility_and_spread(norm):
    gen_state = torch.Generator().manual_seed(1)
    action = torch.rand(4000, 2, generator=gen_state, dtype=torch.float64) * 3 - 1.5
    budget = 1.0
    first = random_attack(action, norm=norm, budget=budget, generator=torch.Generator().manual_seed(42))
    again = random_attack(action, norm=norm, budget=budget, generator=torch.Generator().manual_seed(42))
    other = random_attack(action, norm=norm, budget=budget, generator=torch.Generator().manual_seed(43))
    assert torch.equal(first.delta, again.delta) and torch.equal(first.action, again.action)
    assert not torch.equal(first.delta, other.delta)
    assert bool((first.iterations == 0).all()) and first.iterations.shape == (4000,)
    length = lp_norm(first.delta, norm)
    assert bool((length <= budget * (1 + 1e-12)).all())
    # norms spread over (0, budget), roughly uniformly
    assert bool((length > 0).all()) and float(length.min()) < 0.01 and float(length.max()) > 0.99
    assert abs(float(length.mean()) - 0.5) < 0.03
    counts = torch.histc(length, bins=10, min=0.0, max=1.0)
    assert float(counts.min()) > 300
    assert torch.equal(first.action, (action.clamp(-1, 1) + first.delta).clamp(-1, 1))
    assert bool(((first.action >= -1) & (first.action <= 1)).all())


@pytest.mark.parametrize("norm", NORMS)
def test_full_fraction_random_attack_spends_the_whole_budget(norm):
    action = torch.rand(500, 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 2 - 1
    full = random_attack(action, norm=norm, budget=0.8, fraction="full", generator=torch.Generator().manual_seed(4))
    torch.testing.assert_close(lp_norm(full.delta, norm), torch.full((500,), 0.8, dtype=torch.float64))
    uniform = random_attack(action, norm=norm, budget=0.8, generator=torch.Generator().manual_seed(4))
    assert float(lp_norm(uniform.delta, norm).mean()) < 0.5
    with pytest.raises(ValueError, match="fraction"):
        random_attack(action, norm=norm, budget=0.8, fraction="half", generator=torch.Generator())


def test_random_attack_directions_are_uniform_on_the_sphere():
    n = 8000
    zeros = torch.zeros(n, 2, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    # l2: angle uniform
    l2 = random_attack(zeros, norm="l2", budget=1.0, generator=gen).delta
    angle_counts = torch.histc(torch.atan2(l2[:, 1], l2[:, 0]), bins=8, min=-math.pi, max=math.pi)
    assert float((angle_counts - n / 8).abs().max()) < 0.1 * n / 8
    # l1: the first coordinate of the unit direction is uniform on [-1, 1] in 2-D
    l1 = random_attack(zeros, norm="l1", budget=1.0, generator=gen).delta
    direction = l1 / lp_norm(l1, "l1").unsqueeze(-1)
    counts = torch.histc(direction[:, 0], bins=8, min=-1.0, max=1.0)
    assert float((counts - n / 8).abs().max()) < 0.1 * n / 8
    # linf: each of the 2d faces equally likely, free coordinate uniform
    linf = random_attack(torch.zeros(n, 3, dtype=torch.float64), norm="linf", budget=1.0, generator=gen).delta
    direction = linf / lp_norm(linf, "linf").unsqueeze(-1)
    face = direction.abs().argmax(-1) * 2 + (direction.gather(-1, direction.abs().argmax(-1, keepdim=True)).squeeze(-1) > 0)
    face_counts = torch.bincount(face, minlength=6).double()
    assert float((face_counts - n / 6).abs().max()) < 0.1 * n / 6


def test_random_attack_shapes_and_bounds():
    gen = torch.Generator().manual_seed(3)
    action = torch.rand(3, 5, 2, generator=gen)
    result = random_attack(action, norm="l1", budget=0.5, generator=gen, low=0.0, high=1.0)
    assert result.action.shape == (3, 5, 2) and result.iterations.shape == (3, 5)
    assert result.action.dtype == torch.float32
    assert bool(((result.action >= 0) & (result.action <= 1)).all())
    zero = random_attack(action, norm="l2", budget=0.0, generator=gen)
    assert torch.equal(zero.action, action.clamp(-1, 1))


# ----------------------------------------------------------------------------------------------
# bad arguments
# ----------------------------------------------------------------------------------------------

A = torch.zeros(4, 2)
M = torch.zeros(4, 2)
S = torch.tensor([0.5, 0.5])
G = torch.Generator().manual_seed(0)
nan = float("nan")

BAD_CALLS = [
    ("budget", lambda: mas_attack(A, M, S, norm="l2", budget=-1.0)),
    ("budget", lambda: mas_attack(A, M, S, norm="l2", budget=nan)),
    ("step_size", lambda: mas_attack(A, M, S, norm="l2", budget=1.0, step_size=-0.1)),
    ("step_size", lambda: mas_attack(A, M, S, norm="l2", budget=1.0, step_size=nan)),
    ("max_iterations", lambda: mas_attack(A, M, S, norm="l2", budget=1.0, max_iterations=-1)),
    ("max_iterations", lambda: mas_attack(A, M, S, norm="l2", budget=1.0, max_iterations=2.5)),
    ("tolerance", lambda: mas_attack(A, M, S, norm="l2", budget=1.0, tolerance=nan)),
    ("norm", lambda: mas_attack(A, M, S, norm="l3", budget=1.0)),
    ("mean", lambda: mas_attack(A, torch.zeros(3, 2), S, norm="l2", budget=1.0)),
    ("mean", lambda: mas_attack(A, torch.zeros(2, 4, 2), S, norm="l2", budget=1.0)),
    ("std", lambda: mas_attack(A, M, torch.ones(3), norm="l2", budget=1.0)),
    ("std", lambda: mas_attack(A, M, torch.tensor([0.5, 0.0]), norm="l2", budget=1.0)),
    ("std", lambda: mas_attack(A, M, torch.tensor([0.5, -1.0]), norm="l2", budget=1.0)),
    ("std", lambda: mas_attack(A, M, torch.tensor([0.5, math.inf]), norm="l2", budget=1.0)),
    ("std", lambda: mas_attack(A, M, torch.tensor([0.5, nan]), norm="l2", budget=1.0)),
    ("low", lambda: mas_attack(A, M, S, norm="l2", budget=1.0, low=1.0, high=1.0)),
    ("low", lambda: mas_attack(A, M, S, norm="l2", budget=1.0, low=2.0, high=1.0)),
    ("action", lambda: mas_attack(torch.zeros(4, 2, dtype=torch.int64), M, S, norm="l2", budget=1.0)),
    ("action", lambda: mas_attack(torch.zeros(4, 2, dtype=torch.bfloat16), M, S, norm="l2", budget=1.0)),
    ("std", lambda: mas_attack(A, M, torch.tensor([1e-30, 0.5]), norm="l2", budget=1.0)),
    ("budget", lambda: random_attack(A, norm="l1", budget=-0.5, generator=G)),
    ("budget", lambda: random_attack(A, norm="l1", budget=nan, generator=G)),
    ("norm", lambda: random_attack(A, norm="L2", budget=1.0, generator=G)),
    ("low", lambda: random_attack(A, norm="l2", budget=1.0, generator=G, low=0.0, high=-1.0)),
    ("generator", lambda: random_attack(A, norm="l2", budget=1.0, generator=0)),
    ("radius", lambda: project_l1(A, -1.0)),
    ("radius", lambda: project_l2(A, nan)),
    ("radius", lambda: project_linf(A, -0.1)),
]


@pytest.mark.parametrize("name,call", BAD_CALLS, ids=[f"{i}-{name}" for i, (name, _) in enumerate(BAD_CALLS)])
@pytest.mark.parametrize("mas", [mas_attack, fast_attack.mas_attack], ids=["reference", "fast"])
def test_bad_arguments_raise_value_error_naming_the_argument(name, call, mas, monkeypatch):
    monkeypatch.setitem(globals(), "mas_attack", mas)  # the calls above look mas_attack up when they run
    with pytest.raises(ValueError, match=name):
        call()
