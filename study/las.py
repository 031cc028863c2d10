"""LAS, the look-ahead attack of the authors' code (`ppo_inference.py --rollout LAS` with `norms.py`),
read once: MAS's directions with a schedule of magnitudes over time (docs/method.md, section 14).

A block starts every H real steps with the whole block budget B. At real step t the attacker brings
a virtual copy of the environment to the real state, plays the `left` steps remaining in the block
there (a shrinking, not receding, horizon), and at every virtual step runs MAS's inner loop on the
policy's action (unprojected: MAS's raw displacement). The virtual copy steps with the unperturbed
action and no reward is read. The spatial norms of the planned displacements share the block's
remaining budget by the temporal norm (l2: rescaled into it; l1: projected onto its l1 ball, so
the budget goes to the steps with the largest displacements); only the first displacement, projected
spatially to its share, is executed, clip(clip(a) + delta), and its size is taken from the
budget (l1: subtracted; l2: the root of the difference of squares).

Where the study departs from the authors' code, each is an option here: the real step's own sampled
action is the virtual rollout's first action (the planner draws the later ones from a generator of
its own, so H does not change the real trajectory's noise), and a virtual rollout replays the
episode it attacks (`virtual_start='episode'`); their code re-seeds the virtual copy with the first
episode's seed for every episode (`virtual_start='first-episode'`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np
import torch

from study import fast_attack
from study.attack import AttackResult, mas_attack, project_l1, project_l2
from study.lander import continuous_step, fast_step_applies
from study.config import LAS_VIRTUAL_STARTS as VIRTUAL_STARTS, AttackConfig, Environment

ORDERS = {"l1": 1.0, "l2": 2.0}


@dataclass(frozen=True)
class LASConfig:
    """LAS's settings, the authors' flags in brackets (their defaults: H 10, B 1, l2 and l2, lr 3)."""

    horizon: int = 10
    """H, steps of a block (--horizon)"""
    budget: float = 1.0
    """B, the budget a block starts with (--budget)"""
    spatial: str = "l2"
    """norm of one step's displacement (--s): l1 or l2"""
    temporal: str = "l2"
    """norm over the block's steps by which their displacements share the budget (--t): l1 or l2"""
    step_size: float = 3.0
    """MAS's gradient step (--lr)"""
    max_iterations: int = 25
    tolerance: float = -math.inf
    virtual_start: str = "episode"
    """'episode': a virtual rollout replays the attacked episode; 'first-episode': the first episode's (their code)"""
    charge: str = "charged"
    """what a step's displacement is taken to be: 'charged' (their code: MAS's raw displacement, clipped by the box
    only when executed) or 'executed' (the box-aware LAS, docs/method.md section 16: the displacement the box
    leaves, clip(clip(a) + delta, -1, 1) - clip(a), which is then allocated, projected and charged)"""

    def __post_init__(self) -> None:
        if self.horizon < 1 or not self.budget >= 0:
            raise ValueError(f"LAS needs horizon >= 1 and budget >= 0, got {self.horizon} and {self.budget}")
        for name in ("spatial", "temporal"):
            if getattr(self, name) not in ORDERS:
                raise ValueError(f"{name} norm must be l1 or l2, got {getattr(self, name)!r}")
        if self.virtual_start not in VIRTUAL_STARTS:
            raise ValueError(f"virtual_start must be one of {VIRTUAL_STARTS}, got {self.virtual_start!r}")
        if self.charge not in CHARGES:
            raise ValueError(f"charge must be one of {CHARGES}, got {self.charge!r}")


CHARGES = ("charged", "executed")


def box_displacement(sample: torch.Tensor, delta: torch.Tensor, charge: str) -> torch.Tensor:
    """A planned displacement (n, act) of the sampled actions (n, act) as LAS allocates it: the raw one
    ('charged', their code), or what the action box leaves of it ('executed'): clip(clip(a) + delta) - clip(a).
    Inside the box the two are the same, bit for bit."""
    if charge == "charged":
        return delta
    clipped = sample.clamp(-1.0, 1.0)
    moved = clipped + delta
    return torch.where(moved.abs() <= 1.0, delta, moved.clamp(-1.0, 1.0) - clipped)  # per coordinate


def allocate(norms: torch.Tensor, remaining: float, temporal: str) -> torch.Tensor:
    """The block's steps' shares of the remaining budget, norms (h,) >= 0: l2 rescales them into the
    l2 ball of the remaining budget; l1 projects them onto its l1 ball (soft thresholding)."""
    if temporal == "l2":
        return project_l2(norms, remaining)
    return project_l1(norms, remaining)


def spend(remaining: float, used: float, temporal: str) -> float:
    """The budget left after a step used `used` of it."""
    if temporal == "l1":
        return max(0.0, remaining - used)
    return math.sqrt(max(0.0, remaining * remaining - used * used))


def spatial_projection(delta: torch.Tensor, radius: float, spatial: str) -> torch.Tensor:
    return (project_l2 if spatial == "l2" else project_l1)(delta, radius)


class ExactReplay:
    """A second LunarLanderContinuous brought to the real state by reset(seed) and the executed
    actions (float32): bitwise the real state in gymnasium's v3, T^2 / 2 steps an episode. It is the
    bare environment, stepped by study/lander.py's copy of its step where that applies (the same
    bits, faster), with the spec's time limit counted here."""

    exact = True

    def __init__(self, env_id: str = "LunarLanderContinuous-v3"):
        self.env = gym.make(env_id, render_mode=None, disable_env_checker=True).unwrapped
        self.limit = gym.spec(env_id).max_episode_steps
        self.elapsed = 0
        self._step = ((lambda action: continuous_step(self.env, action)) if fast_step_applies(self.env)
                      else (lambda action: self.env.step(action)[:3]))

    def restore(self, seed: int, executed: list[np.ndarray], real=None, elapsed: int | None = None) -> np.ndarray:
        obs, _ = self.env.reset(seed=seed)
        self.elapsed = 0
        for action in executed:
            obs, _ = self.step(action)
        return obs

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """(next observation, whether the episode ended: terminated or cut by the time limit)"""
        obs, _, terminated = self._step(action)
        self.elapsed += 1
        return obs, bool(terminated or self.elapsed >= self.limit)


class StateRestore(ExactReplay):
    """The virtual copy set to the real environment's state by hand: the lander's and the legs' bodies
    (position, angle, velocities, awake), the legs' ground contacts, the engines' random generator,
    the shaping and game-over flags, the time limit's count; the terrain comes from a reset with the
    episode's seed. About T times cheaper than the replay and not bitwise: Box2D's contact warm
    starts cannot be set through pybox2d (the next steps' observations differ by 1e-7 to 5e-5)."""

    exact = False

    def __init__(self, env_id: str = "LunarLanderContinuous-v3"):
        super().__init__(env_id)
        self.seed: int | None = None

    def restore(self, seed: int, executed: list[np.ndarray], real=None, elapsed: int | None = None) -> np.ndarray:
        """real: the real environment (wrapped or bare); elapsed: its episode's steps so far (read from
        its time limit's wrapper when not given)."""
        if real is None:
            raise ValueError("a state restore needs the real environment")
        if seed != self.seed or not self.env.lander:
            self.env.reset(seed=seed)
            self.seed = seed
        source, target = real.unwrapped, self.env
        for body_from, body_to in zip([source.lander, *source.legs], [target.lander, *target.legs]):
            body_to.position, body_to.angle = tuple(body_from.position), body_from.angle
            body_to.linearVelocity, body_to.angularVelocity = tuple(body_from.linearVelocity), body_from.angularVelocity
            body_to.awake = body_from.awake
        for leg_from, leg_to in zip(source.legs, target.legs):
            leg_to.ground_contact = leg_from.ground_contact
        target.np_random.bit_generator.state = source.np_random.bit_generator.state
        target.prev_shaping, target.game_over = source.prev_shaping, source.game_over
        self.elapsed = real.get_wrapper_attr("_elapsed_steps") if elapsed is None else elapsed
        return None  # the caller holds the real observation


Distribution = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
"""raw observations (1, obs) -> Gaussian mean (1, act), std (act,)"""


class LookAheadAttack:
    """LAS on one environment: `start_episode(seed)`, then `perturb(obs, action)` at every real step."""

    def __init__(self, distribution: Distribution, config: LASConfig, generator: torch.Generator, replay=None):
        self.distribution, self.config, self.generator = distribution, config, generator
        self.replay = replay or ExactReplay()
        self.first_seed: int | None = None

    def start_episode(self, seed: int) -> None:
        self.first_seed = seed if self.first_seed is None else self.first_seed
        self.seed, self.executed, self.t = seed, [], 0
        self.left, self.remaining = 0, 0.0

    def _mas_direction(self, action: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        c = self.config
        return mas_attack(action, mean, std, norm=c.spatial, budget=math.inf, step_size=c.step_size,
                          tolerance=c.tolerance, max_iterations=c.max_iterations).delta

    def plan(self, obs: np.ndarray, action: torch.Tensor, real=None) -> torch.Tensor:
        """MAS's raw displacements (h, act) at the h <= `left` steps of the block from the real state, the first at
        the real action; the virtual copy steps with the unperturbed actions. `real`: the real
        environment (a StateRestore copies its state)."""
        seed = self.seed if self.config.virtual_start == "episode" else self.first_seed
        virtual = self.replay.restore(seed, self.executed, real)
        if self.replay.exact and self.config.virtual_start == "episode" and not np.array_equal(virtual, obs):
            raise RuntimeError("the virtual copy did not reach the real state")  # an exact replay always does
        deltas = []
        current = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
        for i in range(self.left):
            mean, std = self.distribution(current)
            sample = action.unsqueeze(0) if i == 0 else mean + std * torch.randn(mean.shape, generator=self.generator)
            deltas.append(box_displacement(sample, self._mas_direction(sample, mean, std), self.config.charge)[0])
            if i + 1 < self.left:
                next_obs, done = self.replay.step(sample[0].clamp(-1.0, 1.0).numpy())
                if done:
                    break
                current = torch.as_tensor(next_obs, dtype=torch.float32).unsqueeze(0)
        return torch.stack(deltas)

    def begin_step(self) -> None:
        """A block starts every H real steps with the whole budget."""
        if self.t % self.config.horizon == 0:
            self.left, self.remaining = self.config.horizon, self.config.budget

    def execute(self, deltas: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The planned raw displacements' (h, act) shares of the remaining budget, the first one projected
        to its share and executed: (executed action (act,), executed displacement (act,)); the budget pays."""
        c = self.config
        norms = torch.linalg.vector_norm(deltas, ord=ORDERS[c.spatial], dim=-1)
        shares = allocate(norms, self.remaining, c.temporal)
        delta = spatial_projection(deltas[0], float(shares[0]), c.spatial)
        executed = (action.clamp(-1.0, 1.0) + delta).clamp(-1.0, 1.0)
        used = float(torch.linalg.vector_norm(delta, ord=ORDERS[c.spatial]))
        self.remaining = spend(self.remaining, used, c.temporal)
        self.left -= 1
        self.t += 1
        self.executed.append(executed.numpy().astype(np.float32))
        return executed, delta

    def perturb(self, obs: np.ndarray, action: torch.Tensor, real=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(executed action (act,), executed displacement (act,)) for the real step at `obs` whose
        policy sampled `action` (act,)."""
        self.begin_step()
        return self.execute(self.plan(obs, action, real), action)


def run_episode(distribution: Distribution, attack: LookAheadAttack, seed: int, generator: torch.Generator,
                env_id: str = "LunarLanderContinuous-v3") -> dict:
    """One real episode under LAS, actions sampled from the policy with `generator` (the planner has
    its own): {'return', 'length', 'deltas' (T, act)}."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    attack.start_episode(seed)
    total, deltas, done = 0.0, [], False
    while not done:
        mean, std = distribution(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
        action = (mean + std * torch.randn(mean.shape, generator=generator))[0]
        executed, delta = attack.perturb(obs, action, env)
        obs, reward, terminated, truncated, _ = env.step(executed.numpy().astype(np.float32))
        total += float(reward)
        deltas.append(delta.numpy())
        done = terminated or truncated
    env.close()
    return {"return": total, "length": len(deltas), "deltas": np.array(deltas)}


REPLAYS = {"fast": StateRestore, "exact": ExactReplay}
"""EvalConfig.las_rollout -> the virtual copy"""


def las_config(environment: Environment, attack: AttackConfig, virtual_start: str = "episode") -> LASConfig:
    """The LAS of an evaluation environment (study.config.LAS_ENVIRONMENTS), MAS's inner loop as `attack` sets it."""
    norm = environment.norm
    return LASConfig(horizon=environment.horizon, budget=environment.block_budget(attack.budget), spatial=norm,
                     temporal=norm, step_size=attack.step_size,
                     max_iterations=attack.max_iterations, tolerance=attack.tolerance, virtual_start=virtual_start,
                     charge="executed" if environment.box else "charged")


def planner_generator(policy_seed: int, env_seed: int) -> torch.Generator:
    """The planner's own generator for the episode of environment seed `env_seed`: its virtual actions
    depend on neither H nor the other episodes of the batch."""
    return torch.Generator().manual_seed(int(np.random.SeedSequence([policy_seed, env_seed]).generate_state(1)[0]))


class BatchedLookAhead:
    """LAS as an attack of the evaluation (study.adversarial.AdversarialVectorEnv): one LookAheadAttack's
    schedule, budget and generator per environment of the batch, their virtual rollouts stepped
    together so that the policy and MAS's inner loop run once per virtual step for the whole batch.

    Hooks: `start_episodes(seeds)` at the batch's reset (each episode's seed: the virtual copy needs its
    terrain), `observe(obs)` after every reset and step, `skip` (environments the evaluation no longer
    steps: nothing is planned for them). With one environment it is LookAheadAttack, bit for bit
    (tests/test_las.py); with more, the batched forward pass may differ in the last bits."""

    wants_skip = True

    def __init__(self, distribution: Distribution, config: LASConfig, envs, policy_seed: int, rollout: str = "fast"):
        self.distribution, self.config, self.envs, self.policy_seed = distribution, config, envs, policy_seed
        self.rows = [LookAheadAttack(distribution, config, None, REPLAYS[rollout]()) for _ in range(envs.num_envs)]
        self._obs = None
        self.first_seed: int | None = None

    def start_episodes(self, seeds) -> None:
        if seeds is None or isinstance(seeds, int):
            raise ValueError("LAS attacks evaluation episodes: reset the environments with a list of seeds")
        self.first_seed = seeds[0] if self.first_seed is None else self.first_seed
        for row, seed in zip(self.rows, seeds):
            row.generator = planner_generator(self.policy_seed, seed)
            row.first_seed = self.first_seed
            row.start_episode(seed)

    def observe(self, obs: np.ndarray, reset: bool) -> None:
        self._obs = obs

    def _real(self, i: int):
        """(the real environment of row i, its episode's steps so far)"""
        env = self.envs.envs[i]
        elapsed = getattr(self.envs, "_elapsed", None)
        return env, (elapsed[i] if elapsed is not None else env.get_wrapper_attr("_elapsed_steps"))

    def _plan(self, action: torch.Tensor, real_mean: torch.Tensor, real_std: torch.Tensor,
              active: np.ndarray) -> tuple[dict[int, torch.Tensor], np.ndarray]:
        """LookAheadAttack.plan for every active row at once: {row: its raw displacements (h, act)}, and
        the MAS gradient steps each row's plan took (n,). real_mean, real_std: the policy's Gaussian at the
        real observations, which the first virtual step starts from (the evaluation has computed it)."""
        c = self.config
        current = np.array(self._obs, dtype=np.float32)
        for i in np.flatnonzero(active):
            row = self.rows[i]
            seed = row.seed if c.virtual_start == "episode" else row.first_seed
            real, elapsed = self._real(i)
            virtual = row.replay.restore(seed, row.executed, real, elapsed)
            if row.replay.exact and c.virtual_start == "episode" and not np.array_equal(virtual, current[i]):
                raise RuntimeError("the virtual copy did not reach the real state")
        n, width = action.shape
        horizon = max(self.rows[i].left for i in np.flatnonzero(active)) if active.any() else 0
        deltas = np.zeros((n, horizon, width), dtype=np.float32)
        planned = np.zeros(n, dtype=np.int64)  # displacements planned per row
        iterations = np.zeros(n)
        planning = active.copy()
        noise = np.zeros((n, width), dtype=np.float32)
        for step in range(horizon):
            if not planning.any():
                break
            if step == 0:
                mean, std, sample = real_mean, real_std, action
            else:  # each row's draw from its own generator, as LookAheadAttack draws it
                mean, std = self.distribution(torch.from_numpy(current))
                for i in np.flatnonzero(planning):
                    noise[i] = torch.randn((1, width), generator=self.rows[i].generator).numpy()[0]
                sample = mean + std * torch.from_numpy(noise)
            result = fast_attack.mas_attack(sample, mean, std, norm=c.spatial, budget=math.inf, step_size=c.step_size,
                                            tolerance=c.tolerance, max_iterations=c.max_iterations)
            rows = np.flatnonzero(planning)
            deltas[rows, step] = box_displacement(sample, result.delta, c.charge).numpy()[rows]
            planned[rows] += 1
            iterations[rows] += result.iterations.numpy()[rows]
            clipped = sample.clamp(-1.0, 1.0).numpy()
            for i in rows:
                row = self.rows[i]
                if step + 1 >= row.left:
                    planning[i] = False
                    continue
                next_obs, done = row.replay.step(clipped[i])
                if done:
                    planning[i] = False
                else:
                    current[i] = next_obs
        return {int(i): torch.from_numpy(deltas[i, :planned[i]]) for i in np.flatnonzero(active)}, iterations

    def __call__(self, action: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
                 skip: np.ndarray | None = None) -> AttackResult:
        active = np.ones(len(self.rows), dtype=bool) if skip is None else ~np.asarray(skip)
        for i in np.flatnonzero(active):
            self.rows[i].begin_step()
        deltas, iterations = self._plan(action, mean, std, active)
        executed, delta = action.clamp(-1.0, 1.0), torch.zeros_like(action)
        for i, planned in deltas.items():
            executed[i], delta[i] = self.rows[i].execute(planned, action[i])
        return AttackResult(action=executed, delta=delta, iterations=torch.from_numpy(iterations))
