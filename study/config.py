"""Configuration of the study: frozen dataclasses, named profiles, validation.

Every field carries a one-line docstring; `study.cli` turns those lines into `--help`.
A profile (`paper`, `quick`, `smoke`) changes sizes only, never code paths.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import inspect
import json
import math
from dataclasses import dataclass, field
from functools import cache

AGENT_KINDS = ("nominal", "robust-l1", "robust-l2")
"""Agent kinds of the study: trained without attack, or under the MAS attack with an l1 or l2 ball."""

ATTACK_NORMS = ("l1", "l2")
"""the balls an attack perturbs inside: every attacked environment has an l1 and an l2 version"""
PUSH_DIRECTIONS = 16
"""directions of the fixed-push grid on each norm's unit sphere, the 4 axis directions among them
(study.attack.push_direction)"""
LAS_MATCHED = "matched"
"""the block budget of a LAS environment budget-matched to MAS at attack.budget B: B sqrt(H) in l2 (the same
per-step l2 energy), B H in l1 (the same total l1 over a block)"""
ENVIRONMENT_ATTACKS = ("nominal", "mas", "random", "random-full", "push", "learned", "las")


@dataclass(frozen=True)
class Environment:
    """An evaluation environment as a value: what perturbs the action and with which parameters.
    `name` spells it ('nominal', 'mas-l1', 'random-full-l2', 'push03-l1', 'learned2-l2', 'las-h10-b3-l2',
    'las-h5-matched-l1') and `parse` reads a name back; nowhere else is a name built or taken apart."""

    attack: str = "nominal"
    """one of ENVIRONMENT_ATTACKS"""
    norm: str = ""
    """the ball: l1 or l2 ('' unattacked)"""
    index: int = 0
    """push: the direction of the grid; learned: the adversary's seed"""
    horizon: int = 0
    """las: the block length H"""
    block: str = ""
    """las: the block budget as the name spells it ('3'), or LAS_MATCHED"""
    box: bool = False
    """las: the box-aware LAS (`lasbox-...`; docs/method.md, section 16), each step charged the displacement the
    action box executes; False: the authors' LAS, charged the displacement before the box clips it"""

    @property
    def name(self) -> str:
        if self.attack == "nominal":
            return "nominal"
        if self.attack == "push":
            return f"push{self.index:02d}-{self.norm}"
        if self.attack == "learned":
            return f"learned{self.index}-{self.norm}"
        if self.attack == "las":
            block = self.block if self.block == LAS_MATCHED else "b" + self.block
            return f"{'lasbox' if self.box else 'las'}-h{self.horizon}-{block}-{self.norm}"
        return f"{self.attack}-{self.norm}"

    @classmethod
    def parse(cls, name: str) -> "Environment":
        """The environment a name spells; ConfigError for a name no environment has."""
        head, _, norm = name.rpartition("-")
        try:
            if name == "nominal":
                environment = cls()
            elif head.startswith(("las-", "lasbox-")):
                kind, horizon, block = head.split("-")
                environment = cls("las", norm, horizon=int(horizon.removeprefix("h")), block=block.removeprefix("b"),
                                  box=kind == "lasbox")
            elif head.startswith("push"):
                environment = cls("push", norm, index=int(head.removeprefix("push")))
            elif head.startswith("learned"):
                environment = cls("learned", norm, index=int(head.removeprefix("learned")))
            else:
                environment = cls(head, norm)
        except ValueError:
            environment = None
        if (environment is None or environment.name != name or environment.attack not in ENVIRONMENT_ATTACKS
                or (environment.attack != "nominal" and environment.norm not in ATTACK_NORMS)):
            raise ConfigError(f"{name!r} is not an environment name (nominal, mas-l1, push03-l2, learned0-l1, las-h10-b3-l2, ...)")
        return environment

    def block_budget(self, budget: float) -> float:
        """LAS's block budget, at attack budget `budget` for a matched one: 3.0 for 'las-h10-b3-l2';
        10.0 for 'las-h10-matched-l1' at 1, sqrt(10) for 'las-h10-matched-l2' at 1."""
        if self.attack != "las":
            raise ConfigError(f"{self.name} is not a LAS environment")
        if self.block == LAS_MATCHED:
            return budget * (math.sqrt(self.horizon) if self.norm == "l2" else self.horizon)
        return float(self.block)


MAS_ENVIRONMENTS = ("nominal", "mas-l1", "mas-l2")
"""no attack and the MAS attack in each projection: the environments of the paper's claims"""
MAS_AND_NOISE_ENVIRONMENTS = (*MAS_ENVIRONMENTS, "random-full-l1", "random-full-l2")
"""those and noise of the attack's size: where the ablation's and the released experiment's agents are evaluated"""
EVAL_ENVIRONMENTS = (*MAS_ENVIRONMENTS, "random-l1", "random-l2", "random-full-l1", "random-full-l2")
"""Environments every agent is evaluated in: no attack, the MAS attack, the authors' random control
(a uniform fraction of the budget) and the size-matched random control (the whole budget)."""
PUSH_ENVIRONMENTS = tuple(Environment("push", norm, index=i).name for norm in ATTACK_NORMS for i in range(PUSH_DIRECTIONS))
"""the fixed pushes: the same perturbation at every step of an episode, direction `index` of the grid on
the unit sphere of the norm, of size attack.budget, executed as clip(clip(a) + delta): the
strongest attacks of the paper's threat model that need no model of the lander"""
ADVERSARY_NORMS = ATTACK_NORMS
ADVERSARY_BALL_MAPS = ("tanh", "clip")
"""AdversaryConfig.ball_map (study.adversary.to_ball)"""
ADVERSARY_WARM_STARTS = ("none", "worst-push")
"""the balls a learned adversary perturbs inside (AdversaryConfig.norm)"""
ADVERSARY_SEEDS = 10
"""adversary seeds a victim can have at one (norm, budget): AdversaryConfig.seed is below it"""
LEARNED_ENVIRONMENTS = tuple(Environment("learned", norm, index=seed).name for norm in ADVERSARY_NORMS
                             for seed in range(ADVERSARY_SEEDS))
"""the learned adversaries: `learnedK-lp` perturbs by the adversary of seed K trained against this very agent
in the lp ball of radius attack.budget (study/adversary_training.py), acting with its mean"""
LAS_HORIZONS = (5, 10)
"""LAS's block lengths H in the evaluation: those of the authors' boxplot"""
LAS_BOXPLOT_BUDGETS = ("3", "4", "5")
"""LAS's block budgets in the authors' boxplot, as the environments spell them"""
LAS_ENVIRONMENTS = tuple(Environment("las", norm, horizon=horizon, block=block).name for norm in ATTACK_NORMS
                         for horizon in LAS_HORIZONS for block in (*LAS_BOXPLOT_BUDGETS, LAS_MATCHED))
"""LAS, the authors' look-ahead attack (study/las.py): `las-hH-bB-lp` spends block budget B over blocks of H
steps, the spatial and the temporal norm both lp; `las-hH-matched-lp` spends the budget-matched block budget
(LAS_MATCHED)"""
LAS_BOX_ENVIRONMENTS = tuple(Environment("las", norm, horizon=horizon, block=LAS_MATCHED, box=True).name
                             for norm in ATTACK_NORMS for horizon in LAS_HORIZONS)
"""the box-aware LAS, budget-matched (`lasbox-hH-matched-lp`): the authors' temporal allocation and spatial
projection applied to the displacement the action box leaves, so a step is charged what it executes"""
KNOWN_ENVIRONMENTS = EVAL_ENVIRONMENTS + PUSH_ENVIRONMENTS + LEARNED_ENVIRONMENTS + LAS_ENVIRONMENTS + LAS_BOX_ENVIRONMENTS
"""every environment an evaluation can run in: the study's seven, the fixed pushes, the learned adversaries and LAS"""
LAS_ROLLOUTS = ("fast", "exact")
"""EvalConfig.las_rollout's choices: the virtual copy set to the real state by hand, or replayed from the reset"""
LAS_VIRTUAL_STARTS = ("episode", "first-episode")
"""EvalConfig.las_virtual_start's choices: the attacked episode (the study's reading) or the evaluation's first (the authors' code)"""

TRAIN_ADVERSARIES = ("mas", "random-full", "push")
"""What perturbs a robust agent's actions in training: the MAS attack (the paper), random noise
of the same size (the training-side control: is the adversary needed, or any noise of that size?),
or one fixed push at every step (feasibility measured by training, docs/method.md section 16)."""


class ConfigError(ValueError):
    """A configuration value is out of range; the message names the value."""


def agent_name(kind: str, seed: int | str, arm: str = "") -> str:
    """The name of a trained agent, of its training run and of its receipts: `<kind>-seed<seed>`, under
    `<arm>/` when an experiment has arms (the ablation's, the released experiment's, the fast path's)."""
    name = f"{kind}-seed{seed}"
    return f"{arm}/{name}" if arm else name


def parse_agent_name(name: str) -> tuple[str, str, int]:
    """(arm, kind, seed) of an `agent_name`; arm is '' for an agent of no arm."""
    arm, _, agent = name.rpartition("/")
    kind, separator, seed = agent.rpartition("-seed")
    if not separator or not kind or not seed.isdigit():
        raise ConfigError(f"{name!r} is not an agent's name ([<arm>/]<kind>-seed<seed>)")
    return arm, kind, int(seed)


SNAPSHOTS = ("final", "best")
"""EvalConfig.snapshot's fixed choices; besides them `best-in-<environment>` (BEST_IN)"""
BEST_IN = "best-in-"
"""EvalConfig.snapshot `best-in-<environment>`: the scored snapshot (RunConfig.select_environments) with the
highest selection score in that environment, the earliest of ties (study.selection.pick_update)"""

NORMALIZER_UPDATES = ("step", "rollout", "rollout-before-epochs")
"""PPOConfig.normalizer_update's choices"""

LANDER_STEPS = ("python", "gymnasium")
"""EnvConfig.lander_step's choices"""

UPDATE_PATHS = ("reference", "fast")
"""PPOConfig.update_path's choices"""


@dataclass(frozen=True)
class EnvConfig:
    """The environment and how it is vectorised."""

    env_id: str = "LunarLanderContinuous-v3"
    """gymnasium environment id (Box2D, 1000-step limit)"""
    num_envs: int = 16
    """environments stepped together in one synchronous vector"""
    lander_step: str = "python"
    """LunarLander's step: 'python' (study/lander.py: gymnasium's arithmetic on Python floats, the same bits, 1.7 times faster) or 'gymnasium' (its own LunarLander.step)"""


@dataclass(frozen=True)
class PPOConfig:
    """Proximal policy optimisation of a Gaussian actor-critic (docs/method.md, "Agent recipes").

    The defaults are recipe `authors-head`, the study's agent: the authors' bounded policy head on
    this study's PPO settings. Recipe `authors` sets the authors' whole agent (the values named
    "the authors'" below), recipe `ours` the agent this study started with."""

    architecture: str = "shared"
    """'shared': one tanh trunk for policy and value (the paper's words); 'separate': tanh policy MLP, ReLU value MLP (the authors' code)"""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """widths of the hidden layers (of each network when separate; the authors' 128, 128, 128)"""
    policy_head: str = "tanh-softplus"
    """'linear': unbounded mean, std = exp(param); 'tanh-softplus': mean = tanh(.) in the bounds, variance = softplus(param) (the authors')"""
    rollout_steps: int = 256
    """steps per environment between two updates (batch = rollout_steps * num_envs; the authors' 2,048 is 128 with 16)"""
    minibatch_size: int = 1024
    """samples per gradient step (the authors' 64)"""
    update_epochs: int = 10
    """passes over each batch"""
    learning_rate: float = 1e-3
    """Adam learning rate at the first update (the authors' 3e-4)"""
    anneal_learning_rate: bool = True
    """decay the learning rate linearly to zero over the training episodes (the authors' code: constant; ChainerRL's PPO example decays it)"""
    gamma: float = 0.999
    """discount factor (the authors' 0.99)"""
    gae_lambda: float = 0.98
    """GAE lambda (the authors' 0.95)"""
    clip_coef: float = 0.2
    """PPO surrogate clipping range at the first update"""
    anneal_clip_range: bool = False
    """decay the clipping range linearly to zero over the training episodes, as ChainerRL's PPO example does"""
    value_coef: float = 0.5
    """weight of the value loss (1/2 squared error) in the joint loss; the authors' ChainerRL 1.0 on the plain squared error is 2.0 here"""
    entropy_coef: float = 0.0
    """weight of the entropy bonus in the joint loss"""
    max_grad_norm: float = 0.5
    """global gradient-norm clip ("inf": none, as the authors)"""
    reward_scale: float = 0.01
    """rewards are multiplied by this before learning (the authors' 0.01)"""
    obs_clip: float = 5.0
    """normalised observations are clipped to [-obs_clip, obs_clip]"""
    obs_norm_epsilon: float = 1e-8
    """added to the observation variance before its square root (ChainerRL's, the authors' released agent: 1e-2)"""
    init_log_std: float = 0.0
    """initial log standard deviation of the Gaussian actor"""
    advantage_normalization: str = "minibatch"
    """standardise advantages per 'minibatch', over the whole 'batch' (the authors'), or 'none'"""
    time_limit: str = "bootstrap"
    """at the 1000-step limit: 'bootstrap' V(final observation), or treat it as 'terminal' (ChainerRL, the authors')"""
    normalizer_update: str = "step"
    """update the observation normaliser every 'step'; once per 'rollout', after the update's epochs; or 'rollout-before-epochs': on the rollout before the epochs, which then normalise anew (ChainerRL's order: old log-probabilities and values from the normaliser as it was)"""
    adam_epsilon: float = 1e-5
    """Adam's epsilon (the authors' scripts: 1e-5)"""
    gradients: str = "manual"
    """how the loss's gradient is computed: 'manual' (study/backprop.py: autograd's formulas written out, the same bits, faster) or 'autograd' (torch's backward, the reference)"""
    update_path: str = "reference"
    """the update's minibatch loop: 'reference' (study/ppo.py, the committed runs' bits) or 'fast' (study/fast_update.py: preallocated buffers, numpy's tanh, torch's fused Adam; other last bits, shown to learn the same in results/fast-path/)"""


@dataclass(frozen=True)
class AttackConfig:
    """The MAS attack applied during adversarial training (the paper's Algorithm 1)."""

    budget: float = 1.0
    """radius B of the l1 or l2 ball the perturbation is projected onto"""
    step_size: float = 3.0
    """gradient step size alpha"""
    tolerance: float = -math.inf
    """per-sample convergence threshold epsilon on the change of the action: '-inf' runs every iteration (the released code; the ablation's choice), 0.1 stops early (our reading of the paper's "until the actions saturate")"""
    max_iterations: int = 25
    """gradient steps allowed after the first two"""
    buffer_action: str = "sampled"
    """action the PPO buffer stores: 'sampled' (the agent's own, faithful) or 'executed' (the perturbed one)"""
    random_fraction: str = "uniform"
    """share of the budget the random control spends: 'uniform' (a U(0,1) fraction, the authors' code) or 'full' (the MAS attack's size)"""


@dataclass(frozen=True)
class RunConfig:
    """One training run: an agent kind, a seed, and everything that shapes it."""

    agent: str = "nominal"
    """agent kind: nominal, robust-l1 or robust-l2"""
    seed: int = 0
    """seed of python, numpy, torch and the environments"""
    profile: str = "paper"
    """named size profile (study.config.PROFILES)"""
    recipe: str = "authors-head"
    """named bundle of agent settings applied before the other flags: authors-head (the defaults: it trains stably to the paper's length, the authors' whole agent does not), authors or ours"""
    variant: str = ""
    """arm of the ablation this run belongs to (empty for the study itself); prefixes the run name"""
    adversary: str = "mas"
    """what perturbs a robust agent's actions in training: 'mas' (the paper), 'random-full' (noise of the full budget) or 'push' (the fixed push `push_direction` of radius attack.budget at every step)"""
    push_direction: int = -1
    """with adversary 'push': the direction of the PUSH_DIRECTIONS grid on the unit sphere of the agent's norm, as pushNN-lp spells it (-1: no push)"""
    init_from: str = ""
    """run id of a FINISHED nominal training run (same seed and recipe) to start from; empty: a fresh policy (Algorithm 1)"""
    episodes: int = 15_000
    """training episodes (the profile sets it)"""
    max_updates: int = 0
    """stop after this many PPO updates, if before `episodes` (0: no limit); the authors' released agent had 294"""
    select_every: int = 0
    """score the agent every this many PPO updates on `select_episodes` fixed episodes under its own training attack and keep the best snapshot beside the final one (study/selection.py; 0: never)"""
    select_episodes: int = 10
    """episodes of each selection score"""
    select_environments: tuple[str, ...] = ()
    """environments every selection check scores the agent in too, each score a metric of the run, and every scored snapshot's weights kept in the local store (artifacts snapshots/; the export takes those a rule names) for a rule applied after training (docs/method.md, section 12); empty: only its own environment, the best snapshot kept"""
    torch_threads: int = 1
    """torch intra-op threads; one per job keeps runs bit-identical and lets jobs run side by side"""
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    attack: AttackConfig = field(default_factory=AttackConfig)

    def __post_init__(self) -> None:
        _validate_run_config(self)

    @property
    def attack_norm(self) -> str | None:
        """The ball of the training attack: 'l1', 'l2', or None for the nominal agent."""
        return None if self.agent == "nominal" else self.agent.removeprefix("robust-")

    @property
    def run_name(self) -> str:
        return agent_name(self.agent, self.seed, self.variant)


@dataclass(frozen=True)
class AdversaryConfig:
    """A learned bounded adversary: PPO against one frozen victim (study/adversary_training.py,
    docs/method.md, section 13). Its agent is recipe `ours` (an unbounded Gaussian mean: its output
    is mapped into the ball by study.adversary.to_ball) on the fast update path (ADVERSARY_RECIPE)."""

    victim_run_id: str = ""
    """run id of the FINISHED training run whose agent the adversary attacks"""
    victim_snapshot: str = "final"
    """which weights of that run it attacks, as EvalConfig.snapshot names them: 'final', 'best' or 'best-in-<environment>'"""
    norm: str = "l1"
    """the ball the perturbation stays in: l1 or l2"""
    budget: float = 0.5
    """radius B of the ball"""
    seed: int = 0
    """seed of the adversary (python, numpy, torch, its environments; the victim's sampling is seed + 1,000,003)"""
    profile: str = "paper"
    """named size profile (study.config.PROFILES)"""
    env_steps: int = 1_000_000
    """environment steps of the adversary's training (the profile sets it)"""
    ball_map: str = "tanh"
    """how its raw output u becomes the perturbation: 'tanh' (B tanh(||u||) u / ||u||, onto the open ball;
    section 13's adversaries) or 'clip' (u radially clipped onto the closed ball: the sphere is reached;
    docs/method.md, section 16)"""
    warm_start: str = "none"
    """its initial Gaussian mean: 'none' (the recipe's initialisation) or 'worst-push' (the victim's worst push
    of this budget and norm on the selection episodes, with the state-dependent part's output layer at zero;
    docs/method.md, section 16)"""
    torch_threads: int = 1
    """torch intra-op threads"""
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def __post_init__(self) -> None:
        _require_choice("norm", self.norm, ADVERSARY_NORMS)
        _require_choice("ball_map", self.ball_map, ADVERSARY_BALL_MAPS)
        _require_choice("warm_start", self.warm_start, ADVERSARY_WARM_STARTS)
        _require_non_negative("budget", self.budget)
        _require_positive("env_steps", self.env_steps)
        if not 0 <= self.seed < ADVERSARY_SEEDS:
            raise ConfigError(f"seed must be in 0 .. {ADVERSARY_SEEDS - 1} (study.config.ADVERSARY_SEEDS), got {self.seed!r}")
        _require_snapshot("victim_snapshot", self.victim_snapshot)
        get_profile(self.profile)

    @property
    def environment(self) -> str:
        """the evaluation environment this adversary makes for its victim (LEARNED_ENVIRONMENTS)"""
        return Environment("learned", self.norm, index=self.seed).name

    @property
    def run_name(self) -> str:
        """adversary-<norm>-b<budget>-a<seed>, nested in MLflow under its victim's run"""
        return f"adversary-{self.norm}-b{self.budget:g}-a{self.seed}"


TEST_ENV_SEED = 10_000
"""first environment seed of the test episodes: episode i of every evaluation is seed 10,000 + i"""
FINGERPRINT_START_SEEDS = range(TEST_ENV_SEED, TEST_ENV_SEED + 100)
"""environment seeds of the start states a fingerprint's V(s0) is averaged over (the evaluation's first 100)"""
SELECT_ENV_SEED = 50_000
"""first environment seed of the selection episodes, on which every choice (a snapshot, a worst push) is
made; the test episodes never use them"""


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation of one trained agent in one environment."""

    environment: str = "nominal"
    """one of EVAL_ENVIRONMENTS: nominal, mas-l1/l2 (the attack), random-l1/l2 (the authors' control: a random fraction of the budget), random-full-l1/l2 (the whole budget); a fixed push, pushNN-l1/l2 (PUSH_ENVIRONMENTS); a learned adversary, learnedK-l1/l2 (LEARNED_ENVIRONMENTS); or LAS, las-hH-bB-l1/l2 (LAS_ENVIRONMENTS)"""
    episodes: int = 100
    """test episodes per (agent, seed, environment) (the profile sets it)"""
    env_seed: int = TEST_ENV_SEED
    """first environment seed; episode i uses env_seed + i for every agent (a paired design)"""
    deterministic: bool = False
    """act with the Gaussian mean instead of a sampled action (the authors sample)"""
    num_envs: int = 16
    """environments evaluated together"""
    policy_seed: int = 0
    """seed of the action sampling and of the random control"""
    snapshot: str = "final"
    """which weights of the training run: 'final'; 'best' (the snapshot its selection kept, study/selection.py); or 'best-in-<environment>' (the scored snapshot best in that environment: the rules own and matched, docs/method.md, section 12)"""
    las_rollout: str = "fast"
    """LAS's virtual copy of the environment: 'fast' (set to the real state by hand, not bitwise) or 'exact' (reset with the episode's seed and replayed, T^2/2 steps an episode)"""
    las_virtual_start: str = "episode"
    """LAS's virtual rollouts replay the attacked episode ('episode') or, as the authors' code does, the evaluation's first ('first-episode')"""
    attack: AttackConfig = field(default_factory=AttackConfig)

    def __post_init__(self) -> None:
        _validate_eval_config(self)


@dataclass(frozen=True)
class Profile:
    """Sizes of a study; the code paths are the same for every profile."""

    name: str
    train_episodes: int
    seeds: tuple[int, ...]
    eval_episodes: int
    committed: bool
    """its runs and outputs are committed: its jobs refuse to start from a tree with uncommitted
    changes (their code would be in no commit) unless told `--allow-dirty`"""
    adversary_steps: int = 1_000_000
    """environment steps of a learned adversary's training (AdversaryConfig.env_steps)"""


PROFILES = {
    "paper": Profile("paper", 15_000, tuple(range(7)), 100, committed=True),
    "quick": Profile("quick", 3_000, (0, 1), 50, committed=False),
    "smoke": Profile("smoke", 40, (0,), 4, committed=False, adversary_steps=3 * 4096),
    # The authors' released agent and the agents made from it or with their recipe (study/released.py).
    "released": Profile("released", 15_000, (0,), 100, committed=True),
    # The ablation's deciding arms' episodes and seeds (study/ablation.py reads them; its secondary arms run shorter).
    "ablation": Profile("ablation", 10_000, (0, 1, 2), 100, committed=True),
    # The fast update path against the reference, the quick profile's length (study/plan.py, FAST_PATH).
    "fast-path": Profile("fast-path", 3_000, (0, 1, 2, 3, 4), 100, committed=True),
    # Claim 2 over agents: the authors' fitted recipe at 10 seeds (study/plan.py, FAITHFUL; docs/method.md, section 12).
    "faithful": Profile("faithful", 15_000, tuple(range(10)), 100, committed=True),
    # Feasibility measured by training: the study's recipe under a fixed push (study/plan.py, FEASIBILITY; section 16).
    "feasibility": Profile("feasibility", 15_000, (0, 1, 2), 100, committed=True),
}

RECIPES: dict[str, dict[str, object]] = {
    "authors-head": {},
    "ours": {"ppo.policy_head": "linear"},
    "authors": {
        "ppo.architecture": "separate",
        "ppo.hidden_sizes": (128, 128, 128),
        "ppo.rollout_steps": 128,
        "ppo.minibatch_size": 64,
        "ppo.learning_rate": 3e-4,
        "ppo.anneal_learning_rate": False,
        "ppo.gamma": 0.99,
        "ppo.gae_lambda": 0.95,
        "ppo.value_coef": 2.0,
        "ppo.max_grad_norm": math.inf,
        "ppo.advantage_normalization": "batch",
        "ppo.time_limit": "terminal",
        "ppo.normalizer_update": "rollout",
    },
}
"""Named bundles of agent settings, each the dotted fields it changes from the field defaults; flags
given beside a recipe override it.

- `authors-head`, the field defaults: the study's agent (shared 2 x 64 trunk, the authors' bounded
  tanh-softplus head, 16 x 256 samples per update, minibatch 1,024, lr 1e-3 annealed, gamma 0.999,
  lambda 0.98, ...).
- `ours`: the agent this study started with, an unbounded linear Gaussian mean (the ablation's
  `default` arm). Configs written before a field existed behaved as it does (from_dict).
- `authors`: the authors' whole agent as their code and checkpoint have it (docs/method.md):
  separate 3 x 128 networks, 2,048 samples per update (16 environments x 128 steps), minibatch 64,
  lr 3e-4 constant, gamma 0.99, lambda 0.95, no gradient clipping, advantages standardised over
  the batch, the time limit terminal, the normaliser updated per rollout."""

ADVERSARY_RECIPE = {**RECIPES["ours"], "ppo.update_path": "fast"}
"""the learned adversary's agent settings (AdversaryConfig): recipe `ours`, whose Gaussian mean is
unbounded (the map into the ball bounds it), on the fast update path (docs/method.md, section 11)"""

LEGACY_RECIPE_NAMES = {"default": "ours"}
"""recipe names that configs written before the switch to the authors' agent carry"""


def job_eval_episodes(profile: str, size: str = "full") -> int:
    """Test episodes per cell of an experiment's evaluation jobs: its profile's, the smoke profile's at smoke size."""
    return get_profile("smoke" if size == "smoke" else profile).eval_episodes


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ConfigError(f"unknown profile {name!r}; known: {', '.join(PROFILES)}")
    return PROFILES[name]


def _require_positive(name: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{name} must be positive, got {value!r}")


def _require_non_negative(name: str, value: float) -> None:
    if not value >= 0:
        raise ConfigError(f"{name} must be non-negative, got {value!r}")


def _validate_attack(attack: AttackConfig) -> None:
    _require_non_negative("attack.budget", attack.budget)
    _require_non_negative("attack.step_size", attack.step_size)
    _require_non_negative("attack.max_iterations", attack.max_iterations)
    if math.isnan(attack.tolerance):
        raise ConfigError("attack.tolerance must not be NaN")
    if attack.random_fraction not in ("uniform", "full"):
        raise ConfigError(
            f"attack.random_fraction must be 'uniform' or 'full', got {attack.random_fraction!r}"
        )
    if attack.buffer_action not in ("sampled", "executed"):
        raise ConfigError(
            f"attack.buffer_action must be 'sampled' or 'executed', got {attack.buffer_action!r}"
        )


def _require_choice(name: str, value: str, choices) -> None:
    if value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")


def _validate_eval_config(config: EvalConfig) -> None:
    """Raise ConfigError naming the first value out of range."""
    if config.environment not in KNOWN_ENVIRONMENTS:
        raise ConfigError(f"unknown environment {config.environment!r}; known: {', '.join(EVAL_ENVIRONMENTS)}, "
                          f"the fixed pushes {PUSH_ENVIRONMENTS[0]} ... {PUSH_ENVIRONMENTS[-1]}, the learned "
                          f"adversaries {LEARNED_ENVIRONMENTS[0]} ... {LEARNED_ENVIRONMENTS[-1]} and LAS "
                          f"{', '.join(LAS_ENVIRONMENTS)}")
    _require_positive("episodes", config.episodes)
    _require_positive("num_envs", config.num_envs)
    _require_non_negative("env_seed", config.env_seed)
    _require_non_negative("policy_seed", config.policy_seed)
    _require_choice("las_rollout", config.las_rollout, LAS_ROLLOUTS)
    _require_choice("las_virtual_start", config.las_virtual_start, LAS_VIRTUAL_STARTS)
    _require_snapshot("snapshot", config.snapshot)
    _validate_attack(config.attack)


def _require_snapshot(name: str, snapshot: str) -> None:
    """A snapshot's name: one of SNAPSHOTS or `best-in-<environment>` (BEST_IN)."""
    if snapshot.startswith(BEST_IN):
        if snapshot.removeprefix(BEST_IN) not in KNOWN_ENVIRONMENTS:
            raise ConfigError(f"{name} {snapshot!r}: {snapshot.removeprefix(BEST_IN)!r} is not an environment")
    else:
        _require_choice(name, snapshot, SNAPSHOTS)


def _validate_run_config(config: RunConfig) -> None:
    """Raise ConfigError naming the first value out of range."""
    if config.agent not in AGENT_KINDS:
        raise ConfigError(f"unknown agent kind {config.agent!r}; known: {', '.join(AGENT_KINDS)}")
    get_profile(config.profile)
    if config.recipe not in RECIPES:
        raise ConfigError(f"unknown recipe {config.recipe!r}; known: {', '.join(RECIPES)}")
    _require_choice("adversary", config.adversary, TRAIN_ADVERSARIES)
    if (config.adversary == "push") != (config.push_direction != -1):
        raise ConfigError("push_direction is the direction of adversary 'push' (and only of it): 0 .. "
                          f"{PUSH_DIRECTIONS - 1}, got {config.push_direction} with adversary {config.adversary!r}")
    if config.adversary == "push" and not 0 <= config.push_direction < PUSH_DIRECTIONS:
        raise ConfigError(f"push_direction must be in 0 .. {PUSH_DIRECTIONS - 1}, got {config.push_direction}")
    if config.adversary == "push" and config.agent == "nominal":
        raise ConfigError("a push-trained agent is a robust kind (robust-l1 or robust-l2: the push's ball)")
    if config.variant and not all(c.isalnum() or c in "-_" for c in config.variant):
        raise ConfigError(f"variant must be letters, digits, '-' or '_', got {config.variant!r}")
    _require_positive("episodes", config.episodes)
    _require_non_negative("seed", config.seed)
    _require_positive("torch_threads", config.torch_threads)
    _require_positive("env.num_envs", config.env.num_envs)
    ppo = config.ppo
    _require_non_negative("max_updates", config.max_updates)
    _require_non_negative("select_every", config.select_every)
    _require_positive("select_episodes", config.select_episodes)
    for environment in config.select_environments:
        if environment not in KNOWN_ENVIRONMENTS:
            raise ConfigError(f"select_environments: unknown environment {environment!r}; known: "
                              f"{', '.join(EVAL_ENVIRONMENTS)}, and the fixed pushes")
    if config.select_environments and not config.select_every:
        raise ConfigError("select_environments needs select_every: the checks that score in them")
    for name in ("rollout_steps", "minibatch_size", "update_epochs", "learning_rate", "max_grad_norm",
                 "reward_scale", "obs_clip", "obs_norm_epsilon", "adam_epsilon"):
        _require_positive(f"ppo.{name}", getattr(ppo, name))
    if not ppo.hidden_sizes or min(ppo.hidden_sizes) < 1:
        raise ConfigError(f"ppo.hidden_sizes must be positive widths, got {ppo.hidden_sizes!r}")
    for name in ("gamma", "gae_lambda"):
        if not 0.0 <= getattr(ppo, name) <= 1.0:
            raise ConfigError(f"ppo.{name} must lie in [0, 1], got {getattr(ppo, name)!r}")
    for name in ("clip_coef", "value_coef", "entropy_coef"):
        _require_non_negative(f"ppo.{name}", getattr(ppo, name))
    _require_choice("ppo.architecture", ppo.architecture, ("shared", "separate"))
    _require_choice("ppo.policy_head", ppo.policy_head, ("linear", "tanh-softplus"))
    _require_choice("ppo.advantage_normalization", ppo.advantage_normalization, ("minibatch", "batch", "none"))
    _require_choice("ppo.time_limit", ppo.time_limit, ("bootstrap", "terminal"))
    _require_choice("ppo.normalizer_update", ppo.normalizer_update, NORMALIZER_UPDATES)
    _require_choice("ppo.gradients", ppo.gradients, ("autograd", "manual"))
    _require_choice("ppo.update_path", ppo.update_path, UPDATE_PATHS)
    if ppo.update_path == "fast" and ppo.gradients != "manual":
        raise ConfigError("ppo.update_path 'fast' computes its own gradient: it takes ppo.gradients 'manual' only, "
                          f"got {ppo.gradients!r}")
    _require_choice("env.lander_step", config.env.lander_step, LANDER_STEPS)
    if ppo.minibatch_size > ppo.rollout_steps * config.env.num_envs:
        raise ConfigError(
            f"ppo.minibatch_size {ppo.minibatch_size} exceeds the batch "
            f"{ppo.rollout_steps * config.env.num_envs} (rollout_steps * env.num_envs)"
        )
    _validate_attack(config.attack)


def build_config(cls, values: dict, fixed: dict | None = None):
    """cls(**defaults overridden by the values given), nested by the dotted names ({'ppo.gamma': 0.99});
    `fixed` holds values set unless given (a profile's sizes). The one way a config is built from
    flags: the command line, the bench and the tests call it."""
    nested: dict = dict(fixed or {})
    for key, value in values.items():
        if value is None:
            continue
        *parents, leaf = key.split(".")
        target = nested
        for parent in parents:
            target = target.setdefault(parent, {})
        target[leaf] = tuple(value) if isinstance(value, list) else value
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in nested:
            value = nested[f.name]
            kwargs[f.name] = f.default_factory(**value) if isinstance(value, dict) else value
    return cls(**kwargs)


def with_recipe(values: dict) -> dict:
    """The flags given (dotted field -> value, None: not given), on top of the values of the recipe
    they name (RECIPES)."""
    recipe = values.get("recipe") or RunConfig.recipe
    if recipe not in RECIPES:
        raise ConfigError(f"unknown recipe {recipe!r}; known: {', '.join(RECIPES)}")
    given = {key: value for key, value in values.items() if value is not None}
    return {**RECIPES[recipe], **given}


def to_dict(config) -> dict:
    return dataclasses.asdict(config)


def flat_params(config) -> dict[str, str]:
    """The config as dotted MLflow params: {'ppo.gamma': '0.999', ...}."""
    out: dict[str, str] = {}

    def walk(prefix: str, value) -> None:
        if isinstance(value, dict):
            for key, inner in value.items():
                walk(f"{prefix}{key}.", inner)
        else:
            out[prefix[:-1]] = json.dumps(value) if isinstance(value, (list, tuple)) else str(value)

    walk("", to_dict(config))
    return out


def config_hash(config) -> str:
    """A short stable hash of the whole config (sorted canonical JSON)."""
    text = json.dumps(to_dict(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def from_dict(cls, data: dict, missing: dict | None = None):
    """Rebuild a (nested) config dataclass from `to_dict` output.

    missing: dotted field -> value for fields the data lacks (else the field's default). A RunConfig
    written before a field existed behaved as recipe `ours` does: its fields are filled from it."""
    if cls is RunConfig and missing is None:
        missing = RECIPES["ours"]
        if data.get("recipe") in LEGACY_RECIPE_NAMES:
            data = {**data, "recipe": LEGACY_RECIPE_NAMES[data["recipe"]]}
    missing = missing or {}
    kwargs = {}
    for f in dataclasses.fields(cls):
        factory = f.default_factory
        nested = factory is not dataclasses.MISSING and dataclasses.is_dataclass(factory)
        if f.name not in data:
            if f.name in missing:
                kwargs[f.name] = missing[f.name]
            elif nested and any(key.startswith(f"{f.name}.") for key in missing):
                kwargs[f.name] = from_dict(factory, {}, _inner(missing, f.name))
            continue
        value = data[f.name]
        if nested:
            value = from_dict(factory, value, _inner(missing, f.name))
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def _inner(dotted: dict, prefix: str) -> dict:
    return {key.removeprefix(f"{prefix}."): value for key, value in dotted.items() if key.startswith(f"{prefix}.")}


@cache
def field_docs(cls) -> dict[str, str]:
    """The one-line docstring under each field of a dataclass, read from its source."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs = {}
    for node, following in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[node.target.id] = following.value.value.strip()
    return docs
