"""Per-episode diagnostics that tell a robust agent from a masked attack.

What the environment felt (the effective perturbation: executed action minus the clipped
sampled action), where the Gaussian mean sat (outside the action bounds, where a clipped start
lies far from the mean and the attack's density gradient vanishes), how the engines were used,
and how the episode ended. Training and evaluation accumulate them the same way.
"""

from __future__ import annotations

import numpy as np

MAIN, LATERAL = 0, 1
SIDE_ENGINE_THRESHOLD = 0.5  # LunarLanderContinuous fires a side engine only when |lateral| > 0.5
OUTCOMES = ("at_rest", "crashed", "time_limit")
"""How an episode ends: the lander came to rest (+100), crashed or left the frame (-100), or the
1000-step limit cut it."""

STEP_FEATURES = ("effective_perturbation_norm", "effective_perturbation_abs_main",
                 "effective_perturbation_abs_lateral", "mean_outside_bounds_main",
                 "mean_outside_bounds_lateral", "main_engine_share", "side_engine_share")
"""Per-episode means of per-step quantities (shares are means of 0/1 indicators)."""


def step_features(sampled: np.ndarray, executed: np.ndarray, mean: np.ndarray, norm_order: float,
                  out: np.ndarray | None = None) -> np.ndarray:
    """One row of STEP_FEATURES per environment; all inputs (n, 2), output (n, 7) in the inputs'
    float dtype (or written into `out`, which may be wider: the values are the same)."""
    effective = executed - np.clip(sampled, -1.0, 1.0)
    magnitude = np.abs(effective)
    if norm_order == 1.0:
        norm = magnitude.sum(axis=1)
    elif norm_order == 2.0:
        norm = np.sqrt(np.square(effective).sum(axis=1))
    else:
        norm = magnitude.max(axis=1)
    if out is None:
        out = np.empty((len(norm), len(STEP_FEATURES)), dtype=norm.dtype)
    out[:, 0] = norm
    out[:, 1:3] = magnitude
    out[:, 3:5] = np.abs(mean) > 1.0
    out[:, 5] = executed[:, MAIN] > 0.0
    out[:, 6] = np.abs(executed[:, LATERAL]) > SIDE_ENGINE_THRESHOLD
    return out


def outcome(terminated: bool, last_reward: float) -> str:
    """'at_rest', 'crashed' or 'time_limit' from how the episode's last step ended."""
    if not terminated:
        return "time_limit"
    return "at_rest" if last_reward > 0 else "crashed"


class EpisodeDiagnostics:
    """Running sums of STEP_FEATURES per environment of a vector, read out when an episode ends."""

    def __init__(self, n_envs: int, norm_order: float = 2.0):
        self.norm_order = norm_order
        self.sums = np.zeros((n_envs, len(STEP_FEATURES)))
        self._features = np.zeros_like(self.sums)  # written every step, not allocated

    def step(self, sampled: np.ndarray, executed: np.ndarray, mean: np.ndarray,
             active: np.ndarray | None = None) -> None:
        features = step_features(sampled, executed, mean, self.norm_order, out=self._features)
        if active is not None:
            features *= active[:, None]
        self.sums += features

    def finish(self, env: int, length: int, terminated: bool, last_reward: float) -> dict:
        """The episode of environment `env`: mean of each feature over its `length` steps, and its outcome."""
        row = dict(zip(STEP_FEATURES, (self.sums[env] / max(length, 1)).tolist()))
        row["outcome"] = outcome(terminated, last_reward)
        self.sums[env] = 0.0
        return row
