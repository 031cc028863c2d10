"""Snapshot selection, the way a researcher picks "the best agent": every `select_every` PPO
updates the agent plays `select_episodes` fixed episodes in the environment it trains in (its own
training attack, or none), and the snapshot with the best mean return is kept beside the final one.

The score is measured on the same few environment seeds every time (SELECT_ENV_SEED + i), which is
what makes it an optimistic estimate of the snapshot it picks; both snapshots are then evaluated
on the study's protocol, whose seeds (EvalConfig.env_seed + i) these never touch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from study.config import SELECT_ENV_SEED, EvalConfig, RunConfig
from study.optim import detached_state



def selection_metric(environment: str) -> str:
    """The metric of a run's selection scores in one environment, at step = update."""
    return f"selection_return_{environment}"


def selection_environment(config: RunConfig) -> str:
    """Where a run's snapshots are scored: under its own training attack, else unattacked."""
    return "nominal" if config.attack_norm is None else f"{config.adversary}-{config.attack_norm}"


@dataclass
class SnapshotSelector:
    """Scores the agent when asked and keeps a copy of the best-scoring weights."""

    config: RunConfig
    best_score: float = float("-inf")
    best_update: int = 0
    best_state: dict[str, torch.Tensor] | None = None
    scores: list[tuple[int, float]] = field(default_factory=list)
    """(update, mean return of the selection episodes) of every check"""
    scores_by_environment: list[tuple[int, str, float]] = field(default_factory=list)
    """(update, environment, mean return) of every check in every environment of config.select_environments"""
    snapshots: dict[int, dict[str, torch.Tensor]] = field(default_factory=dict)
    """every scored snapshot's weights by update, kept when config.select_environments is set"""

    def due(self, update: int) -> bool:
        return self.config.select_every > 0 and update % self.config.select_every == 0

    def _score(self, agent, environment: str) -> float:
        from study.evaluate import evaluate  # noqa: PLC0415

        eval_config = EvalConfig(environment=environment, episodes=self.config.select_episodes,
                                 env_seed=SELECT_ENV_SEED, attack=self.config.attack)
        episodes = evaluate(agent, eval_config, self.config.env)
        return sum(e.env_return for e in episodes) / len(episodes)

    def check(self, agent, update: int) -> float:
        """Score the agent in its own environment (and in config.select_environments); keep the best."""
        own = selection_environment(self.config)
        score = self._score(agent, own)
        self.scores.append((update, score))
        if self.config.select_environments:  # the episodes of each environment are the same fixed ones
            self.scores_by_environment += [(update, environment, score if environment == own else self._score(agent, environment))
                                           for environment in self.config.select_environments]
            self.snapshots[update] = detached_state(agent)
        if score > self.best_score:
            self.best_score, self.best_update = score, update
            self.best_state = detached_state(agent)
        return score


def pick_update(scores: list[tuple[int, float]]) -> int:
    """The update of the highest score in (update, score) pairs, the earliest of ties: the snapshot a
    rule `best-in-<environment>` names (`own`: the agent's training environment; `matched`: the
    comparison's, docs/method.md, section 12)."""
    if not scores:
        raise ValueError("no selection scores to pick from")
    best = max(score for _, score in scores)
    return min(update for update, score in scores if score == best)
